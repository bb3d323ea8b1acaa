"""Benchmark: how non-deterministic the realistic bench is, with the figures docs/bench.md cites.

- ``repeat_spread_fraction``: five repeats of a 4 mm move (each from rest through the same preconditioning, each
  with its own noise), the RMS over the move of the std across runs, over the move (goal 0.02–0.05);
- ``hold_jitter_um``: a held position rendered at 30 fps with the load's own motion and tracked, RMS about a linear
  trend (goal 10–30 µm);
- ``specimen_stroke_cv``: the stroke at 4 W of specimens of one batch, std over mean.

The characterize stage computes the same numbers with the same functions (pipeline/bench/characterization.py) and
writes them to metrics/nylon/characterize.json; this script measures them on their own, over several seeds, and
reports the spread of the estimates too.

    .venv/bin/python benchmarks/bench_variability.py [--seeds 3]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np
from _common import machine, save

from pipeline.bench import bench_for
from pipeline.bench.characterization import hold_jitter, repeat_spread, specimen_stroke_cv
from pipeline.config import load_params
from pipeline.control.evaluation import camera_track

REPO = Path(__file__).resolve().parents[1]
GOALS = {"repeat_spread_fraction": (0.02, 0.05), "hold_jitter_um": (10.0, 30.0)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=3, help="independent estimates of each figure")
    args = parser.parse_args()
    params = load_params(REPO / "params.yaml", "nylon")
    actuator, camera = bench_for(params.bench)
    cfg, dt = params.characterize.variability, 1.0 / camera.fps
    start = time.perf_counter()
    spreads, jitters = [], []
    for seed in range(args.seeds):
        move = repeat_spread(actuator, cfg.move_mm, cfg.p_from_w, params.characterize.training.amplitudes_w[-1],
                             cfg.precondition_s, cfg.dwell_s, cfg.runs, dt, 100 + seed)
        spreads.append(move["repeat_spread_fraction"])

        def measure(rest: float, displacement: np.ndarray, s: int) -> np.ndarray:
            return camera_track(camera, rest, displacement, s, params.track, actuator.load)

        jitters.append(hold_jitter(actuator, measure, cfg.hold_power_w, cfg.precondition_s, cfg.hold_s, dt,
                                   200 + seed)["hold_jitter_um"])
    strokes = specimen_stroke_cv("nylon", lambda k: bench_for(params.bench, k)[0], cfg.specimens, cfg.stroke_power_w,
                                 4 * cfg.dwell_s, dt)
    result = {"benchmark": "bench_variability", "command": "python benchmarks/bench_variability.py",
              "machine": machine(), "seconds": round(time.perf_counter() - start, 1),
              "repeat_spread_fraction": {"mean": round(float(np.mean(spreads)), 4), "each": spreads},
              "hold_jitter_um": {"mean": round(float(np.mean(jitters)), 2), "each": jitters},
              "specimen_stroke_cv": strokes["specimen_stroke_cv"], "specimen_strokes_mm": strokes["strokes_mm"],
              "goals": {k: list(v) for k, v in GOALS.items()}}
    result["meets_goal"] = all(lo <= result[k]["mean"] <= hi for k, (lo, hi) in GOALS.items())
    path = save("bench_variability", result)
    print(f"repeat spread {result['repeat_spread_fraction']['mean']:.3f} of the move (each {spreads}); hold jitter "
          f"{result['hold_jitter_um']['mean']:.1f} µm (each {jitters}); specimen stroke CV "
          f"{result['specimen_stroke_cv']:.3f}; goals {GOALS}: {'met' if result['meets_goal'] else 'MISSED'}; {path}")
    return 0 if result["meets_goal"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
