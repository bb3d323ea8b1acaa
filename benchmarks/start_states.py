"""Why a recorded move does not start where the evaluation starts it, taken apart by the bench's slow states.

An evaluation target starts from rest: ``evaluate.precondition_s`` at its ``p_before_w``, then its ``p_from_w`` for the
move's duration (:func:`pipeline.control.evaluation.precondition`). A recorded move starts wherever its session has
brought the specimen: after every earlier pair, with their creep, their hysteresis memory and the room's drifts.
``benchmarks/power_gap.py`` measures the consequence on tracked data. This diagnosis runs the physics alone (true
displacement, no camera, no tracking). For every move of the training recording (levels c → a → b, each held one
dwell), it compares the recording's own run with the same move run as the evaluation runs it: from rest, as old as the
whole recording makes the specimen, ``--eval-runs`` noise draws averaged. Two numbers per move:

- **start shift**: the recording's displacement when b is commanded, minus the evaluation's (mm);
- **end shift**: where the recorded power b has brought the load when its dwell ends, the recording's run minus the
  evaluation's (mm). A learner that reproduced the recorded labels exactly would miss the evaluation's move by this
  much; the oracle floor knows the evaluation's state and does not.

Each bench configuration switches one or more slow states off by a bench override (``params.yaml``'s own
overrides first), and the recording is replayed ``--replicates`` times. Replicate 0 uses the pipeline's own session
seeds; replicate r uses ``acquire.seed + r``, another recording, with another order of pairs and other drifts. A
session's drift is one draw, so the mean shift of one replicate is one draw of that session's room. The
replicates' spread says how much of a mean is the draw. This explains, it chooses nothing: no stage reads it.

Run: ``.venv/bin/python benchmarks/start_states.py [--material nylon] [--replicates 3] [--eval-runs 2]
[--configs default "no creep" …]``.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass

import numpy as np
from _common import machine, save

from pipeline.bench import BenchError, build_bench, protocols
from pipeline.bench.recorder import session_streams
from pipeline.bench.simulate import simulate
from pipeline.config import Params, load_params
from pipeline.control.evaluation import Target, precondition, true_runs
from pipeline.control.virtual_rig import VirtualRig

CREEP = {"strain.creep_fast_fraction": 0.0, "strain.creep_fraction": 0.0, "strain.creep_slow_fraction": 0.0}
HYSTERESIS = {"strain.hysteresis_width_k": 0.0}
DRIFTS = {"variability.ambient_drift_k": 0.0, "variability.gain_jitter": 0.0, "variability.convection_jitter": 0.0,
          "variability.air_current_jitter": 0.0}
AGEING = {"ageing.dose_scale_j": 0.0}
CONFIGS: dict[str, dict[str, float]] = {
    "default": {},
    "no slow creep": {"strain.creep_slow_fraction": 0.0},
    "no creep": CREEP,
    "no hysteresis": HYSTERESIS,
    "no creep, no hysteresis": {**CREEP, **HYSTERESIS},
    "no ambient drift": {"variability.ambient_drift_k": 0.0},
    "no convection jitter": {"variability.convection_jitter": 0.0},
    "no air currents": {"variability.air_current_jitter": 0.0},
    "no gain jitter": {"variability.gain_jitter": 0.0},
    "no drifts": DRIFTS,
    "no ageing": AGEING,
    "drifts only": {**CREEP, **HYSTERESIS, **AGEING},
    "all off": {**CREEP, **HYSTERESIS, **DRIFTS, **AGEING},
}


@dataclass(frozen=True)
class Move:
    session: str
    position: float  # where in its session the move lies (0: first, 1: last)
    heating: bool  # b > a
    start_shift_mm: float
    end_shift_mm: float


def session_moves(params: Params, actuator, camera, acquire_seed: int, eval_runs: int, replicate: int,
                  session_transitions: int | None = None) -> list[Move]:
    """Every documented move of one recording (sessions replayed with their own physics streams) against the same move
    run from rest as the evaluation runs it; ``session_transitions`` replaces ``acquire.session_transitions``."""
    update: dict = {"seed": acquire_seed}
    if session_transitions is not None:
        update["session_transitions"] = session_transitions
    acq = params.acquire.model_copy(update=update)
    sessions = protocols.recording_plan(acq)
    old = protocols.recording_dose_j(acq)  # the evaluated specimen is as old as the whole recording made it
    rig = VirtualRig(actuator, camera, max_power_w=math.inf)
    hold_s, dt = params.evaluate.precondition_s, 1.0 / camera.fps
    moves, dose = [], 0.0
    for si, session in enumerate(sessions):
        run = simulate(actuator, session.schedule, dt, session_streams(session.seed)[0], start_dose_j=dose)
        recorded = run.displacement_mm - run.displacement_mm[0]
        ends = np.cumsum(session.schedule.durations_s)
        levels = session.schedule.levels
        for k in range(2, len(levels)):  # the first two holds have no documented predecessor pair
            command, end = (min(int(round(ends[i] / dt)), len(recorded) - 1) for i in (k - 1, k))
            c, a, b = (float(levels[i]) for i in (k - 2, k - 1, k))
            target = Target(f"{session.name}:{k}", "validation", 0, c, a, math.nan, session.dwell_s)
            seeds = [np.random.SeedSequence([replicate, si, k, r]) for r in range(eval_runs)]
            pre = precondition(rig, target, eval_runs, hold_s, seeds, start_dose_j=old)
            evaluated_end = [float(x[-1]) for x in true_runs(rig, pre, b, session.dwell_s, seeds)]
            moves.append(Move(session.name, k / len(levels), b > a,
                              float(recorded[command] - np.mean(pre.start_mm)),
                              float(recorded[end] - np.mean(evaluated_end))))
        dose += protocols.energy_j(session.schedule)
    return moves


def summary(moves: list[Move]) -> dict:
    start = np.array([m.start_shift_mm for m in moves])
    end = np.array([m.end_shift_mm for m in moves])
    position = np.array([m.position for m in moves])
    heating = np.array([m.heating for m in moves])

    def r(x: float) -> float:
        return round(float(x), 4)

    return {"moves": len(moves), "start_shift_mean_mm": r(start.mean()),
            "start_shift_rms_mm": r(np.sqrt(np.mean(start ** 2))),
            "start_shift_mean_by_quarter_mm": [r(start[(position >= q / 4) & (position < (q + 1) / 4)].mean())
                                               for q in range(4)],
            "start_shift_mean_heating_mm": r(start[heating].mean()),
            "start_shift_mean_cooling_mm": r(start[~heating].mean()),
            "end_shift_mean_mm": r(end.mean()), "end_shift_rms_mm": r(np.sqrt(np.mean(end ** 2))),
            "end_shift_sd_mm": r(end.std())}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--material", default="nylon")
    ap.add_argument("--replicates", type=int, default=3)
    ap.add_argument("--eval-runs", type=int, default=2)
    ap.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    ap.add_argument("--session-transitions", type=int, help="replaces acquire.session_transitions (0: one session "
                    "per dwell)")
    args = ap.parse_args()
    params = load_params(material=args.material)
    bench = params.bench
    t0 = time.perf_counter()
    results: dict[str, dict] = {}
    for name in args.configs:
        try:
            actuator, camera = build_bench(bench.material, {**bench.overrides, **CONFIGS[name]}, bench.camera,
                                           bench.plugin, bench.profile, bench.specimen)
        except BenchError as exc:  # a state this material does not have (nitinol has no play operators)
            print(f"{name}: skipped ({exc})")
            continue
        per = [summary(session_moves(params, actuator, camera, params.acquire.seed + r, args.eval_runs, r,
                                     args.session_transitions))
               for r in range(args.replicates)]
        keys = ("start_shift_mean_mm", "start_shift_rms_mm", "end_shift_mean_mm", "end_shift_rms_mm")
        results[name] = {"replicates": per,
                         "mean_over_replicates": {k: round(float(np.mean([p[k] for p in per])), 4) for k in keys},
                         "sd_over_replicates": {k: round(float(np.std([p[k] for p in per], ddof=1)), 4)
                                                for k in keys} if len(per) > 1 else {}}
        m, sd = results[name]["mean_over_replicates"], results[name]["sd_over_replicates"]
        print(f"{name:24s} start mean {m['start_shift_mean_mm']:+.3f} (sd {sd.get('start_shift_mean_mm', 0):.3f}) "
              f"rms {m['start_shift_rms_mm']:.3f} | end mean {m['end_shift_mean_mm']:+.3f} "
              f"(sd {sd.get('end_shift_mean_mm', 0):.3f}) rms {m['end_shift_rms_mm']:.3f} mm   "
              f"quarters of replicate 0 {per[0]['start_shift_mean_by_quarter_mm']}", flush=True)
    transitions = params.acquire.session_transitions if args.session_transitions is None \
        else args.session_transitions
    out = {"material": args.material, "replicates": args.replicates, "eval_runs": args.eval_runs,
           "session_transitions": transitions,
           "precondition_s": params.evaluate.precondition_s, "configs": results,
           "seconds": round(time.perf_counter() - t0, 1), "machine": machine(),
           "command": f"benchmarks/start_states.py --material {args.material} --replicates {args.replicates} "
                      f"--eval-runs {args.eval_runs} --session-transitions {transitions}"}
    suffix = f"-{transitions}" if transitions else ""
    print(f"saved {save(f'start_states_{args.material}{suffix}', out)} ({out['seconds']} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
