"""What limits the floor ratio: how much of the oracle's floor is fitted to the very noise it is scored on.

The evaluation's floor (``oracle``) is, per target, the constant power that minimizes the error of the mean of the
same five runs it is then scored on: the same states *and the same noise*. No constant power can beat it on those
runs, which makes it the right lower bound, but part of its advantage is the noise it has seen, which no controller
(open-loop, deciding before the runs) can know. This benchmark separates the two on the evaluation's own targets:

- every target is evaluated as the stage does (:func:`pipeline.control.comparison.evaluate_target`, noise A);
- the same five preconditioned states are run again with fresh noise B (same physics, other seeds), every
  deployable controller sending the power it sent under A (its decision does not depend on the runs' noise);
- ``oracle_in``: the floor searched on B and scored on B (what the evaluation's floor is, on B);
- ``oracle_out``: the power the floor chose on A, scored on B: the best constant power for the true state, chosen
  without knowing the runs' noise. A controller that knew the actuator's state exactly could do no better on
  average; this is the floor an open-loop controller can approach.

Reported per material: every RMSE on B, the ensemble's ratio to each floor, and the paired differences (BCa 95 %,
targets resampled) of the ensemble against both floors and against each baseline on B. The gate and the goal keep
the evaluation's floor (``oracle_in``); this is a diagnosis, not a substitute.

Needs an evaluated workspace (``dvc repro evaluate@<material>``).
Run: ``.venv/bin/python benchmarks/floor_optimism.py [--root .] [--material nylon] [--targets N] [--workers 0]``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np
from _common import machine, save

from pipeline.bench import protocols
from pipeline.config import load_params
from pipeline.control.comparison import DEPLOYABLE, TargetJob, evaluate_target, target_rig
from pipeline.control.evaluation import child_seed, oracle_power, precondition, run_power
from pipeline.control.statistics import paired_difference_ci, rms, target_error
from pipeline.parallel import run_parallel
from pipeline.paths import MaterialPaths
from pipeline.stages.evaluate import setup

REPO = Path(__file__).resolve().parents[1]
FRESH_NOISE = 2000  # the fresh runs' seeds: children 2000 + r of the target's root (the evaluation's are 1000 + r)


def fresh_noise_target(job: TargetJob, progress: Any = None) -> dict:
    """One target: the evaluation's experiment (noise A), then the same states with fresh noise B."""
    a = evaluate_target(job)
    cfg, target = job.cfg, job.target
    rig = target_rig(job)
    root = np.random.SeedSequence([job.seed, job.index])  # as evaluate_target draws them: the same five states
    pre_seeds = [child_seed(root, r) for r in range(cfg.runs)]
    fresh = [child_seed(root, FRESH_NOISE + r) for r in range(cfg.runs)]
    measured = None if cfg.measure == "direct" else job.error_model
    pre = precondition(rig, target, cfg.runs, cfg.precondition_s, pre_seeds, measured, job.start_dose_j)
    times, desired = a["times_s"], a["desired_mm"]
    truths: dict = {}

    def scored(power: Any) -> float:
        runs = run_power(rig, pre, power, target.duration_s, times, fresh, cfg.measure, job.tracker,
                         job.error_model, truths)
        return target_error(desired, runs)

    def direct(power: float) -> float:
        return target_error(desired, run_power(rig, pre, power, target.duration_s, times, fresh, "direct",
                                               job.tracker, truths=truths))

    out = {"a": {name: a[f"{name}_error_mm"] for name in (*DEPLOYABLE, "oracle")},
           "b": {name: scored(a[f"{name}_run_powers_w"]) for name in DEPLOYABLE}}
    lo, hi = job.power_range_w
    p_in, _ = oracle_power(direct, (lo, hi), cfg.oracle_tolerance * (hi - lo),
                           candidates=[a[f"{name}_power_w"] for name in DEPLOYABLE])
    out["b"]["oracle_in"] = scored(p_in)
    out["b"]["oracle_out"] = scored(a["oracle_power_w"])
    out["powers_w"] = {"oracle_a": a["oracle_power_w"], "oracle_b": p_in, "ensemble": a["ensemble_power_w"]}
    if progress is not None:
        progress(1)
    return out


def summarize(rows: list[dict], confidence: float, resamples: int) -> dict:
    """RMSE per controller on each noise, the ensemble's floor ratios and its paired differences on B."""
    def errors(side: str, name: str) -> np.ndarray:
        return np.array([r[side][name] for r in rows])

    ens = errors("b", "ensemble")
    result: dict[str, Any] = {
        "targets": len(rows),
        "rmse_mm_noise_a": {k: round(float(rms(errors("a", k))), 5) for k in rows[0]["a"]},
        "rmse_mm_noise_b": {k: round(float(rms(errors("b", k))), 5) for k in rows[0]["b"]},
        "oracle_power_shift_w_rms": round(float(rms(np.array([r["powers_w"]["oracle_b"] - r["powers_w"]["oracle_a"]
                                                              for r in rows]))), 5),
        "paired_mm_noise_b": {}}
    b = result["rmse_mm_noise_b"]
    result["floor_ratio_in"] = round(b["ensemble"] / b["oracle_in"], 4)
    result["floor_ratio_out"] = round(b["ensemble"] / b["oracle_out"], 4)
    result["optimism_share_of_gap"] = round((b["oracle_out"] - b["oracle_in"]) / (b["ensemble"] - b["oracle_in"]), 4)
    for name in rows[0]["b"]:
        if name == "ensemble":
            continue
        d = paired_difference_ci(errors("b", name), ens, confidence, resamples, seed=0)
        result["paired_mm_noise_b"][f"{name} - ensemble"] = {"value": round(d.value, 5), "ci": d.as_list()}
    return result


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--root", type=Path, default=REPO, help="an evaluated workspace")
    ap.add_argument("--material", default="nylon")
    ap.add_argument("--targets", type=int, default=0, help="the first N of the evaluation's targets (0: all)")
    ap.add_argument("--workers", type=int, default=0, help="processes (0: one per core)")
    args = ap.parse_args()
    params = load_params(args.root / "params.yaml", material=args.material)
    prepared = setup(params, MaterialPaths(args.material, args.root))
    exp, cfg = prepared.exp, params.evaluate
    targets = prepared.targets[:args.targets] if args.targets else prepared.targets
    # the evaluated specimen at the evaluation's age, as the stage runs it (run_specimen), without the camera check
    dose = protocols.recording_dose_j(params.acquire) if params.acquire.source == "bench" else 0.0
    specimen = params.bench.specimen
    jobs = [TargetJob(i, t, params.bench, specimen, dose, exp.bundle, exp.baselines, cfg, params.track,
                      exp.error_model, exp.power_range, seed=t.seed + 1000 * specimen)
            for i, t in enumerate(targets)]
    started = time.perf_counter()
    rows = run_parallel(fresh_noise_target, jobs, len(jobs), f"{args.material} fresh noise", "target", args.workers)
    result = {"benchmark": "floor_optimism", "machine": machine(), "root": str(args.root), "material": args.material,
              "command": f".venv/bin/python benchmarks/floor_optimism.py --material {args.material}"
                         + (f" --targets {args.targets}" if args.targets else ""),
              "seconds": round(time.perf_counter() - started, 1),
              **summarize(rows, cfg.gate.confidence, cfg.gate.resamples)}
    b = result["rmse_mm_noise_b"]
    print(f"{args.material}: {result['targets']} targets, fresh noise B on the evaluation's states")
    print("  RMSE on B (mm): " + ", ".join(f"{k} {v:.3f}" for k, v in b.items()))
    print(f"  ensemble / oracle_in {result['floor_ratio_in']:.3f} (the evaluation's floor, searched on the runs it "
          f"is scored on); / oracle_out {result['floor_ratio_out']:.3f} (chosen on other noise)")
    print(f"  the floor's noise fitting is {result['optimism_share_of_gap']:.0%} of the ensemble's gap to it")
    for k, v in result["paired_mm_noise_b"].items():
        print(f"  {k}: {v['value']:+.4f} [{v['ci'][0]:+.4f}, {v['ci'][1]:+.4f}] mm")
    print(f"saved {save(f'floor_optimism_{args.material}', result)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
