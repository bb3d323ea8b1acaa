"""Speed of the bench's time step (``pipeline.bench.simulate``), the cost of most of the recording and the evaluation.

The baseline is the loop as it was before it ran over Python floats (numpy scalars per element, and the nitinol
wire's branch functions through numpy's array calls on scalars): its source is read from git at ``--baseline``
(default ``98389fd``) and run in this process on the same runs, so the ratio is like for like, and every output is
compared for bit-identity.

Run: ``.venv/bin/python benchmarks/simulate.py [--baseline 98389fd] [--repeats 5]``.
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path
from types import ModuleType

import numpy as np
from _common import machine, save

from pipeline.bench import build_bench, sma
from pipeline.bench import simulate as current
from pipeline.bench.protocols import Schedule

REPO = Path(__file__).resolve().parents[1]
LEVELS = {"nylon": [1.0, 3.0, 0.0, 2.0], "nitinol": [0.1, 0.25, 0.06, 0.2]}


def module_at(commit: str, path: str, name: str) -> ModuleType:
    """The module ``path`` as it was at ``commit``, imported under ``name``."""
    source = subprocess.run(["git", "-C", str(REPO), "show", f"{commit}:{path}"], check=True, capture_output=True,
                            text=True).stdout
    folder = Path(tempfile.mkdtemp())
    (folder / f"{name}.py").write_text(source)
    spec = importlib.util.spec_from_file_location(name, folder / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


@contextmanager
def baseline_branches(old_sma: ModuleType):
    """The wire's transformation step as it was (numpy's array functions on scalars)."""
    kept = sma.Transformation.update
    sma.Transformation.update = old_sma.Transformation.update  # type: ignore[method-assign]
    try:
        yield
    finally:
        sma.Transformation.update = kept  # type: ignore[method-assign]


def runs(simulate, material: str, repeats: int) -> tuple[float, list[np.ndarray]]:
    """Best per-frame time (µs) over ``repeats`` of ten 80 s runs, and the runs' outputs."""
    actuator, _ = build_bench(material)
    schedule = Schedule(np.array(LEVELS[material]), np.full(4, 20.0))
    outputs: list[np.ndarray] = []
    best = float("inf")
    for _ in range(repeats):
        outputs = []
        started = time.perf_counter()
        for seed in range(10):
            run = simulate(actuator, schedule, 1 / 30, np.random.default_rng(seed), start_dose_j=1000.0)
            outputs += [run.displacement_mm, run.voltage_v, run.current_a, run.resistance_ohm, run.temperature_c]
        frames = 10 * len(run.t_s)
        best = min(best, (time.perf_counter() - started) / frames * 1e6)
    return best, outputs


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--baseline", default="98389fd", help="the commit whose loop is the baseline")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    old_simulate = module_at(args.baseline, "pipeline/bench/simulate.py", "baseline_simulate")
    old_sma = module_at(args.baseline, "pipeline/bench/sma.py", "baseline_sma")
    rows = {}
    for material in LEVELS:
        now_us, now_out = runs(current.simulate, material, args.repeats)
        with baseline_branches(old_sma):
            then_us, then_out = runs(old_simulate.simulate, material, args.repeats)
        identical = all(np.array_equal(a, b) for a, b in zip(now_out, then_out))
        rows[material] = {"us_per_frame": round(now_us, 2), "baseline_us_per_frame": round(then_us, 2),
                          "speedup": round(then_us / now_us, 2), "bit_identical": identical}
        print(material, rows[material], flush=True)
    result = {"benchmark": "simulate", "command": f"python benchmarks/simulate.py --baseline {args.baseline} "
              f"--repeats {args.repeats}", "machine": machine(), "rows": rows}
    print(f"saved {save('simulate', result)}")
    return 0 if all(r["bit_identical"] for r in rows.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
