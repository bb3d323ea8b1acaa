"""characterize: the bench's actuator characterization (paper Fig. 1A and 1B) and the source comparison.

(a) a fresh sample trained with 30 s constant-power steps from 0.1 W to 1…6 W, resistance logged (Fig. 1A);
(b) the trained sample on a 0 → 6 → 0 W staircase, strain vs power loop and its hysteresis width (Fig. 1B);
plus constant power vs constant voltage vs constant current at the same initial power
(``characterize.sources``). Writes PNG figures, DVC plot data and ``metrics/nylon/characterize.json``
(``hysteresis_w``, ``stroke_mm``).
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
import pandas as pd

from pipeline.bench import build_bench, protocols
from pipeline.bench.characterization import compare_sources, hysteresis_width_w, staircase_loop
from pipeline.bench.materials.nylon import NylonActuator
from pipeline.bench.simulate import simulate
from pipeline.config import Params
from pipeline.errors import StageError
from pipeline.io import atomic_path, write_json
from pipeline.paths import MaterialPaths
from pipeline.plots import characterize as figures
from pipeline.plots import save
from pipeline.stages._cli import run_stage


def characterize(params: Params, paths: MaterialPaths) -> dict:
    cfg = params.characterize
    actuator, camera = build_bench(params.bench.material, params.bench.overrides, params.bench.camera,
                                   params.bench.plugin)
    if not isinstance(actuator, NylonActuator):
        raise StageError(f"characterize reproduces the paper's Fig. 1 of the nylon muscle; the {params.bench.material} "
                         "bench is calibrated by python -m pipeline.bench.calibrate_nitinol")
    dt = 1.0 / camera.fps
    seeds = np.random.SeedSequence(cfg.seed).spawn(3)

    # (a) a fresh (untrained) sample on the training protocol
    fresh = dataclasses.replace(actuator, trained=False)
    training = protocols.sample_training(cfg.training.base_w, tuple(cfg.training.amplitudes_w), cfg.training.step_s)
    run_a = simulate(fresh, training, dt, np.random.default_rng(seeds[0]))

    # (b) the trained sample on repeated staircases; the last one is the loop
    one = protocols.characterization(cfg.cycle.max_w, cfg.cycle.step_w, cfg.cycle.dwell_s)
    stairs = protocols.Schedule(np.tile(one.levels, cfg.cycle.cycles), np.tile(one.durations_s, cfg.cycle.cycles))
    run_b = simulate(actuator, stairs, dt, np.random.default_rng(seeds[1]))
    loop = staircase_loop(run_b, stairs, cfg.cycle.cycles)
    width = hysteresis_width_w(loop)
    stroke = float(loop.displacement_mm.max() - loop.displacement_mm.min())

    sources = compare_sources(actuator, cfg.sources.power_w, cfg.sources.duration_s, dt,
                              int(seeds[2].generate_state(1)[0]))

    out = paths.plots("characterize")
    every = max(1, int(round(0.5 / dt)))  # DVC plot data at 2 Hz
    fig1a = {"t_s": run_a.t_s[::every], "resistance_ohm": run_a.resistance_ohm[::every],
             "power_w": run_a.power_w[::every], "displacement_mm": run_a.displacement_mm[::every]}
    for name, frame in (("fig1a_resistance.csv", pd.DataFrame(fig1a)), ("fig1b_loop.csv", loop.frame()),
                        ("sources.csv", sources.iloc[::every])):
        with atomic_path(out / name) as tmp:
            frame.to_csv(tmp, index=False, float_format="%.6g")
    save(figures.fig1a_resistance(run_a.t_s, run_a.resistance_ohm, run_a.setpoint), out / "fig1a_resistance.png",
         dpi=120)
    save(figures.fig1b_loop(loop, width, one), out / "fig1b_loop.png", dpi=120)
    save(figures.sources(sources), out / "sources.png", dpi=120)

    final = sources.groupby("source", sort=False).temperature_c.last()
    metrics = {"hysteresis_w": round(width, 4), "stroke_mm": round(stroke, 4),
               "fresh_resistance_rise_ohm": round(float(run_a.resistance_ohm.max() - run_a.resistance_ohm[0]), 3),
               "final_temperature_c": {k: round(float(v), 2) for k, v in final.items()},
               "overheated": bool(run_a.overheated or run_b.overheated)}
    write_json(paths.metrics("characterize"), metrics)
    return metrics


def main(argv: list[str] | None = None) -> int:
    def body(params: Params, paths: MaterialPaths, args: argparse.Namespace) -> None:
        m = characterize(params, paths)
        print(f"characterize: hysteresis {m['hysteresis_w']} W, stroke {m['stroke_mm']} mm")

    return run_stage("characterize", __doc__.split("\n")[0], body, argv)


if __name__ == "__main__":
    raise SystemExit(main())
