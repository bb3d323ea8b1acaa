"""characterize: the bench's actuator characterization (paper Fig. 1A and 1B) and the source comparison.

(a) a fresh sample trained with 30 s constant-power steps from 0.1 W to 1…6 W, resistance logged (Fig. 1A; the
resistance rises and then falls in the highest step); (b) the trained sample on a 0 → 6 → 0 W staircase, strain vs
power loop and its hysteresis width (Fig. 1B); constant power vs constant voltage vs constant current at the same
initial power, and at the paper's high power, where constant voltage runs away (``characterize.sources``); and how
non-deterministic the bench is (``characterize.variability``): the run-to-run spread of five repeats of a 4 mm
move, the camera-measured jitter of a held position, and the stroke's variation between specimens of the batch.
Writes PNG figures, DVC plot data and ``metrics/nylon/characterize.json``.
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
import pandas as pd

from pipeline.bench import bench_for, protocols
from pipeline.bench.characterization import (
    compare_sources,
    hold_jitter,
    hysteresis_width_w,
    repeat_spread,
    response_tau,
    rise_then_fall,
    source_runaway,
    specimen_stroke_cv,
    staircase_loop,
)
from pipeline.bench.materials.nylon import NylonActuator
from pipeline.bench.simulate import simulate
from pipeline.config import Params
from pipeline.control.evaluation import camera_track
from pipeline.errors import StageError
from pipeline.io import atomic_path, write_json
from pipeline.paths import MaterialPaths
from pipeline.plots import characterize as figures
from pipeline.plots import save
from pipeline.stages._cli import run_stage


def characterize(params: Params, paths: MaterialPaths) -> dict:
    cfg = params.characterize
    actuator, bench_camera = bench_for(params.bench)
    if not isinstance(actuator, NylonActuator):
        raise StageError(f"characterize reproduces the paper's Fig. 1 of the nylon muscle; the {params.bench.material} "
                         "bench is calibrated by python -m pipeline.bench.calibrate_nitinol")
    dt = 1.0 / bench_camera.fps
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
    runaway = source_runaway(actuator, cfg.sources.high_power_w, cfg.sources.duration_s, dt, cfg.seed)
    tau = response_tau(actuator, params.denoise, dt)
    v = cfg.variability
    spread = repeat_spread(actuator, v.move_mm, v.p_from_w, cfg.training.amplitudes_w[-1], v.precondition_s,
                           v.dwell_s, v.runs, dt, cfg.seed)

    def camera(rest_mm: float, displacement_mm: np.ndarray, seed: int) -> np.ndarray:
        return camera_track(camera_params, rest_mm, displacement_mm, seed, params.track, actuator.load)

    camera_params = bench_camera
    jitter = hold_jitter(actuator, camera, v.hold_power_w, v.precondition_s, v.hold_s, dt, cfg.seed)
    strokes = specimen_stroke_cv(params.bench.material, lambda k: bench_for(params.bench, k)[0], v.specimens,
                                 v.stroke_power_w, 4 * v.dwell_s, dt) if params.bench.profile == "realistic" else None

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
    fig1a_shape = rise_then_fall(run_a, training)
    metrics = {"hysteresis_w": round(width, 4), "stroke_mm": round(stroke, 4),
               "fresh_resistance_rise_ohm": round(float(run_a.resistance_ohm.max() - run_a.resistance_ohm[0]), 3),
               "fig1a_rise_then_fall": fig1a_shape["rise_then_fall"], "fig1a_highest_step": fig1a_shape,
               "final_temperature_c": {k: round(float(v), 2) for k, v in final.items()},
               "cv_runaway": runaway["cv_runaway"], "high_power_sources": runaway,
               "tau_s": tau, "repeat_spread_fraction": spread["repeat_spread_fraction"], "repeat_move": spread,
               "hold_jitter_um": jitter["hold_jitter_um"], "hold": jitter,
               "specimen_stroke_cv": strokes["specimen_stroke_cv"] if strokes else None, "specimens": strokes,
               "bench_profile": params.bench.profile, "specimen": params.bench.specimen,
               "overheated": bool(run_a.overheated or run_b.overheated)}
    write_json(paths.metrics("characterize"), metrics)
    return metrics


def main(argv: list[str] | None = None) -> int:
    def body(params: Params, paths: MaterialPaths, args: argparse.Namespace) -> None:
        m = characterize(params, paths)
        print(f"characterize: hysteresis {m['hysteresis_w']} W, stroke {m['stroke_mm']} mm, "
              f"τ {m['tau_s']['median_s']} s, constant-voltage runaway at {m['high_power_sources']['power_w']:g} W: "
              f"{m['cv_runaway']}, Fig. 1A "
              f"rise then fall: {m['fig1a_rise_then_fall']}; repeat spread {m['repeat_spread_fraction']:.3f} of the "
              f"move, hold jitter {m['hold_jitter_um']} µm, specimen stroke CV {m['specimen_stroke_cv']}")

    return run_stage("characterize", __doc__.split("\n")[0], body, argv)


if __name__ == "__main__":
    raise SystemExit(main())
