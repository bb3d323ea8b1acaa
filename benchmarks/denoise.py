"""Benchmark: τ-fitting all transitions of the default protocol (≈330), against a naive curve_fit loop.

Goal (issue 4): ≤ 2 s on this machine. In the same run, a per-segment ``scipy.optimize.curve_fit`` loop with
generic initial guesses (first sample, last sample, dwell/5) on the paper's 3-parameter model, for the ratio, and
our fit restricted to that same model. Uses ``data/interim/<material>/timeseries`` (made by ``dvc repro resample``,
which this script runs when it is missing). Run: ``.venv/bin/python benchmarks/denoise.py``.
"""

from __future__ import annotations

import subprocess
import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy as np
import pandas as pd
from _common import machine, save
from scipy.optimize import OptimizeWarning, curve_fit

from pipeline.config import load_params
from pipeline.fit import exponential, fit_segments, split_transitions

REPO = Path(__file__).resolve().parents[1]
GOAL_S = 2.0


def naive(segments) -> tuple[float, int]:
    failures = 0
    start = time.perf_counter()
    for seg in segments:
        ok = np.isfinite(seg.y)
        t, y = seg.t[ok], seg.y[ok]
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", OptimizeWarning)
                curve_fit(lambda t, a, b, c: exponential(t, a, b, c), t, y, p0=[y[0], y[-1], t[-1] / 5],
                          bounds=([-np.inf, -np.inf, 0.1], [np.inf, np.inf, 200.0]), maxfev=5000)
        except (RuntimeError, ValueError):
            failures += 1
    return time.perf_counter() - start, failures


def main() -> int:
    params = load_params(REPO / "params.yaml")
    folder = REPO / "data/interim" / params.bench.material / "timeseries"
    if not list(folder.glob("*.parquet")):
        subprocess.run([sys.executable, "-m", "dvc", "repro", "resample"], cwd=REPO, check=True)
    segments = []
    for path in sorted(folder.glob("*.parquet")):
        s = pd.read_parquet(path)
        segments += split_transitions(s.t_s.to_numpy(), s.set_power_w.to_numpy(),
                                      s.displacement_mm.where(s.valid).to_numpy(), path.stem)
    settings = params.denoise
    fit_segments(segments[:8], settings)  # warm-up: imports and first-call overheads
    runs = []
    for _ in range(3):
        start = time.perf_counter()
        results = fit_segments(segments, settings)
        runs.append(time.perf_counter() - start)
    ours = min(runs)
    paper_settings = settings.model_copy(update={"max_delay_s": 0.0})
    start = time.perf_counter()
    fit_segments(segments, paper_settings)
    ours_paper = time.perf_counter() - start
    naive_s, naive_failures = naive(segments)
    result = {"benchmark": "denoise", "command": "python benchmarks/denoise.py", "machine": machine(),
              "transitions": len(segments), "accepted": sum(r.status == "ok" for r in results),
              "fit_s": round(ours, 3), "fit_runs_s": [round(r, 3) for r in runs],
              "fit_paper_model_s": round(ours_paper, 3), "naive_curve_fit_s": round(naive_s, 3),
              "naive_failures": naive_failures, "ratio_naive_over_paper_model": round(naive_s / ours_paper, 2),
              "goal_s": GOAL_S, "meets_goal": bool(ours <= GOAL_S)}
    save("denoise", result)
    print(f"denoise: {len(segments)} transitions fitted in {ours:.3f} s (4-parameter model with dead time; best of 3), "
          f"{ours_paper:.3f} s with the paper's 3-parameter model")
    print(f"naive curve_fit loop (3 parameters): {naive_s:.3f} s, {naive_failures} failures; "
          f"ratio {result['ratio_naive_over_paper_model']}× for the same model")
    print(f"goal ≤ {GOAL_S} s: {'met' if result['meets_goal'] else 'MISSED'}")
    return 0 if result["meets_goal"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
