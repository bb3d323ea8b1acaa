"""Carry-over on the rig: does a run of the same target before (then the rest) change where the next run starts, or
how it moves from there? On the noise-free nylon bench, through the virtual rig (the runner's executor on the sim
driver), for the plan's targets: each target's static run from the bench's rest state, against the same run after a
run of that target with the ensemble's, static's or branch's power and the rest (``--rest-s``, the runner's default
for nylon's moves).

Needs an evaluation plan (``data/processed/nylon/evaluate/evaluation_plan.json`` of an evaluated workspace).
Run: ``.venv/bin/python benchmarks/carry_over.py [--plan …] [--targets 24] [--rest-s 200] [--dose-j 19800]``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from _common import machine, save

from pipeline.bench import build_bench
from pipeline.control.virtual_rig import VirtualRig, holds

REPO = Path(__file__).resolve().parents[1]
QUIET = {"variability.ambient_drift_k": 0.0, "variability.gain_jitter": 0.0, "variability.convection_jitter": 0.0,
         "variability.air_current_jitter": 0.0}
BEFORE = ("ensemble", "static", "branch")


def session(rig: VirtualRig, target: dict, powers: list[float], precondition_s: float, rest_s: float,
            dose_j: float) -> list[tuple[float, np.ndarray]]:
    """Rest, the target's preconditioning and its move at each power in turn: per run, the start (relative to the
    rest's last second) and the move relative to that start."""
    snap, out = rig.at_rest(dose_j), []
    for power in powers:
        run = rig.run(snap, holds([0.0, target["p_before_w"], target["p_from_w"], power],
                                  [rest_s, precondition_s, target["duration_s"], target["duration_s"]]),
                      physics=np.random.SeedSequence(0))
        snap = run.end
        t0 = rest_s + precondition_s + target["duration_s"]
        reference = float(run.at(np.linspace(rest_s - 1.0, rest_s, 30)).mean())
        start = float(run.at(np.array([t0]))[0]) - reference
        out.append((start, run.at(t0 + np.asarray(target["times_s"])) - reference - start))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--plan", type=Path, default=REPO / "data/processed/nylon/evaluate/evaluation_plan.json")
    ap.add_argument("--targets", type=int, default=24)
    ap.add_argument("--rest-s", type=float, default=200.0)
    ap.add_argument("--dose-j", type=float, default=19800.0, help="the specimen's age (a trained coil's)")
    args = ap.parse_args()
    plan = json.loads(args.plan.read_text())
    rig = VirtualRig(*build_bench("nylon", QUIET), 10.0)
    rows = []
    for target in plan["targets"][:args.targets]:
        powers = target["powers_w"]
        fresh = session(rig, target, [powers["static"]], plan["precondition_s"], args.rest_s, args.dose_j)[0]
        for before in BEFORE:
            after = session(rig, target, [powers[before], powers["static"]], plan["precondition_s"], args.rest_s,
                            args.dose_j)[1]
            diff = after[1] - fresh[1]
            rows.append({"target": target["name"], "before": before, "start_shift_mm": after[0] - fresh[0],
                         "move_diff_rms_mm": float(np.sqrt(np.mean(diff**2))), "final_diff_mm": float(diff[-1])})
    summary = {}
    for before in BEFORE:
        sel = [r for r in rows if r["before"] == before]
        def rms(key: str) -> float:
            return round(float(np.sqrt(np.mean([r[key] ** 2 for r in sel]))), 5)  # noqa: B023 (used at once)

        summary[before] = {"start_shift_rms_mm": rms("start_shift_mm"), "move_diff_rms_mm": rms("move_diff_rms_mm"),
                           "move_diff_max_mm": round(max(r["move_diff_rms_mm"] for r in sel), 5)}
        print(before, summary[before])
    result = {"benchmark": "carry_over", "command": f"python benchmarks/carry_over.py --plan {args.plan} --targets "
              f"{args.targets} --rest-s {args.rest_s:g} --dose-j {args.dose_j:g}", "machine": machine(),
              "summary": summary, "rows": rows}
    print(f"saved {save('carry_over', result)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
