"""Benchmark: one bench-evaluation target's experiment (``evaluate_target``: every controller's five runs, the
oracle's search, the camera check), with the bench's true runs computed once per power against recomputing them at
every use (the earlier code), in the same process, on one core.

The two must agree exactly: the same powers applied to the same states with the same noise give the same truth, so
every error, power and run of the target compares equal. The result says so (``identical``).

Needs an evaluated workspace (the split, the trained model and the denoise/resample outputs the baselines are fitted
on: ``dvc repro evaluate@nylon``).
Run: ``.venv/bin/python benchmarks/evaluate_target.py [--root .] [--material nylon] [--targets 4]``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"  # one core, as each of the stage's worker processes runs

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np
from _common import machine, save

from pipeline.config import load_params
from pipeline.control import comparison
from pipeline.control.comparison import TargetJob, evaluate_target
from pipeline.paths import MaterialPaths
from pipeline.stages.evaluate import setup

REPO = Path(__file__).resolve().parents[1]


def _same(a: dict, b: dict) -> bool:
    timing = {"controllers_s", "oracle_s", "camera_check_s"}
    if set(a) != set(b):
        return False
    for key in set(a) - timing:
        x, y = a[key], b[key]
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True):
                return False
        elif x != y and not (isinstance(x, float) and np.isnan(x) and np.isnan(y)):
            return False
    return True


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--root", type=Path, default=REPO)
    ap.add_argument("--material", default="nylon")
    ap.add_argument("--targets", type=int, default=4, help="targets timed (the first half with the camera check)")
    args = ap.parse_args()
    params = load_params(args.root / "params.yaml", material=args.material)
    prepared = setup(params, MaterialPaths(args.material, args.root))
    exp, cfg = prepared.exp, params.evaluate
    jobs = [TargetJob(i, t, params.bench, params.bench.specimen, 0.0, exp.bundle, exp.baselines, cfg, params.track,
                      exp.error_model, exp.power_range, camera_check=i < args.targets // 2, seed=t.seed)
            for i, t in enumerate(prepared.targets[:args.targets])]
    original = comparison.run_power

    def uncached(*a: Any, truths: Any = None, **k: Any) -> Any:  # every call simulates anew, as before
        if len(a) > 9:  # truths given by position
            a = a[:9]
        return original(*a, **k)

    rows = []
    for job in jobs:
        started = time.perf_counter()
        cached = evaluate_target(job)
        t_cached = time.perf_counter() - started
        comparison.run_power = uncached  # type: ignore[assignment]
        try:
            started = time.perf_counter()
            baseline = evaluate_target(job)
            t_base = time.perf_counter() - started
        finally:
            comparison.run_power = original  # type: ignore[assignment]
        rows.append({"target": job.target.name, "camera_check": job.camera_check, "cached_s": round(t_cached, 3),
                     "recomputed_s": round(t_base, 3), "ratio": round(t_base / t_cached, 3),
                     "identical": _same(cached, baseline)})
        print(rows[-1], flush=True)
    total_cached, total_base = sum(r["cached_s"] for r in rows), sum(r["recomputed_s"] for r in rows)
    result = {"benchmark": "evaluate_target", "command": f"python benchmarks/evaluate_target.py --material "
              f"{args.material} --targets {args.targets}", "machine": machine(), "material": args.material,
              "rows": rows, "cached_s": round(total_cached, 2), "recomputed_s": round(total_base, 2),
              "speedup": round(total_base / total_cached, 3), "identical": all(r["identical"] for r in rows)}
    path = save(f"evaluate_target-{args.material}", result)
    print(f"{len(rows)} targets: {total_cached:.1f} s with the truths kept, {total_base:.1f} s recomputed "
          f"({result['speedup']:.2f}×), identical: {result['identical']}; saved {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
