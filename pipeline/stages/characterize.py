"""characterize: the bench's actuator characterization (paper Fig. 1A and 1B) and the source comparison.

(a) a fresh sample trained with 30 s constant-power steps from 0.1 W to 1…6 W, resistance logged (Fig. 1A);
(b) the trained sample on a 0 → 6 → 0 W staircase, strain vs power loop and its hysteresis width (Fig. 1B);
plus constant power vs constant voltage vs constant current at the same initial power. Writes PNG figures,
DVC plot data and ``metrics/nylon/characterize.json`` (``hysteresis_w``, ``stroke_mm``).
"""

from __future__ import annotations

import argparse
import dataclasses

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from pipeline.bench import build_bench, protocols  # noqa: E402
from pipeline.bench.characterization import compare_sources, hysteresis_width_w, staircase_loop  # noqa: E402
from pipeline.bench.simulate import simulate  # noqa: E402
from pipeline.config import Params  # noqa: E402
from pipeline.io import atomic_path, write_json  # noqa: E402
from pipeline.paths import metrics_file, plots_dir  # noqa: E402
from pipeline.stages._cli import StageError, run_stage  # noqa: E402

OUT = plots_dir("nylon", "characterize")  # the paper's Fig. 1 is of the nylon muscle


def _save(fig: plt.Figure, name: str) -> None:
    with atomic_path(OUT / name) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)


def characterize(params: Params) -> dict:
    cfg = params.characterize
    if params.bench.material != "nylon":
        raise StageError(f"characterize reproduces the paper's Fig. 1 of the nylon muscle; the {params.bench.material} "
                         "bench is calibrated by python -m pipeline.bench.calibrate_nitinol")
    actuator, camera = build_bench(params.bench.material, params.bench.overrides, params.bench.camera)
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

    sources = compare_sources(actuator, 2.0, 120.0, dt, int(seeds[2].generate_state(1)[0]))

    # DVC plot data
    every = max(1, int(round(0.5 / dt)))
    fig1a = {"t_s": run_a.t_s[::every], "resistance_ohm": run_a.resistance_ohm[::every],
             "power_w": run_a.power_w[::every], "displacement_mm": run_a.displacement_mm[::every]}
    import pandas as pd

    for name, frame in (("fig1a_resistance.csv", pd.DataFrame(fig1a)), ("fig1b_loop.csv", loop.frame()),
                        ("sources.csv", sources.iloc[::every])):
        with atomic_path(OUT / name) as tmp:
            frame.to_csv(tmp, index=False, float_format="%.6g")

    fig, ax = plt.subplots(figsize=(8, 3.6))
    ax.plot(run_a.t_s, run_a.resistance_ohm, color="tab:red", lw=1)
    ax.set(xlabel="time (s)", ylabel="resistance (Ω)", title="Fig. 1A: fresh sample trained with constant power")
    ax2 = ax.twinx()
    ax2.plot(run_a.t_s, run_a.setpoint, color="0.5", lw=0.8, ls="--")
    ax2.set_ylabel("set power (W)")
    fig.tight_layout()
    _save(fig, "fig1a_resistance.png")

    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    for branch, marker in (("heating", "o-"), ("cooling", "s--")):
        sel = loop.branch == branch
        ax.plot(loop.power_w[sel], loop.displacement_mm[sel], marker, ms=3, label=branch)
    ax.set(xlabel="power (W)", ylabel="displacement (mm)",
           title=f"Fig. 1B: strain vs power, hysteresis {width:.2f} W")
    ax.legend(loc="upper left")
    inset = ax.inset_axes([0.62, 0.1, 0.35, 0.3])
    inset.step(np.concatenate([[0], np.cumsum(one.durations_s)]), np.concatenate([one.levels[:1], one.levels]),
               color="0.3", lw=0.8)
    inset.set_xticks([])
    inset.set_title("power cycle", fontsize=7)
    inset.tick_params(labelsize=6)
    fig.tight_layout()
    _save(fig, "fig1b_loop.png")

    fig, (ax_t, ax_p) = plt.subplots(1, 2, figsize=(9, 3.4))
    for label, grp in sources.groupby("source", sort=False):
        ax_t.plot(grp.t_s, grp.temperature_c, label=label)
        ax_p.plot(grp.t_s, grp.power_w, label=label)
    ax_t.set(xlabel="time (s)", ylabel="temperature (°C)", title="same power at ambient")
    ax_p.set(xlabel="time (s)", ylabel="delivered power (W)")
    ax_t.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, "sources.png")

    final = sources.groupby("source", sort=False).temperature_c.last()
    metrics = {"hysteresis_w": round(width, 4), "stroke_mm": round(stroke, 4),
               "fresh_resistance_rise_ohm": round(float(run_a.resistance_ohm.max() - run_a.resistance_ohm[0]), 3),
               "final_temperature_c": {k: round(float(v), 2) for k, v in final.items()},
               "overheated": bool(run_a.overheated or run_b.overheated)}
    write_json(metrics_file("nylon", "characterize"), metrics)
    return metrics


def main(argv: list[str] | None = None) -> int:
    def body(params: Params, args: argparse.Namespace) -> None:
        m = characterize(params)
        print(f"characterize: hysteresis {m['hysteresis_w']} W, stroke {m['stroke_mm']} mm")

    return run_stage("characterize", __doc__.split("\n")[0], body, argv)


if __name__ == "__main__":
    raise SystemExit(main())
