"""transfer_report: did fine-tuning pay off? ``metrics/finetune.json`` from the finetune and evaluate stages.

The goal (issue 8): the controller fine-tuned on ``finetune.data_fraction`` of the new material's data validates no
worse than one trained from scratch on all of it, and on the new material's bench beats the static-inverse baseline
by at least ``transfer_report.baseline_factor``. The learning curve's goals (issue 15) compare like with like: its
fine-tuned points at ``finetune.learning_curve.goal_fraction`` against its from-scratch points on all the data. The
report says which parts of the goal were met, with the measured numbers, never a verdict without them.
"""

from __future__ import annotations

import argparse
import json

from pipeline.config import Params
from pipeline.errors import StageError
from pipeline.io import write_json
from pipeline.paths import MaterialPaths
from pipeline.stages._cli import run_stage


def report(params: Params, paths: MaterialPaths) -> dict:
    material, factor = params.bench.material, params.transfer_report.baseline_factor
    try:
        fine = json.loads(paths.metrics("finetune").read_text())
        ev = json.loads(paths.metrics("evaluate").read_text())
    except (OSError, ValueError) as exc:
        raise StageError(f"{exc} (run the finetune and evaluate stages for {material} first)") from None
    out = {key: fine[key] for key in ("finetune_val_rmse_w", "scratch_same_data_val_rmse_w",
                                      "scratch_all_data_val_rmse_w", "data_fraction")}
    out.update({"material": material, "source_model": f"{fine['source_model']} v{fine['source_version']}",
                f"{material}_rmse_mm": ev["rmse_mm"],
                f"{material}_baseline_static_rmse_mm": ev["baseline_static_rmse_mm"],
                f"{material}_baseline_branch_rmse_mm": ev["baseline_branch_rmse_mm"], f"{material}_ratio": ev["ratio"],
                f"{material}_gate_passed": ev["gate_passed"]})
    # what the first two goals compare: the deployed model (stacked with finetune.stack, its full ensemble) against
    # from-scratch ensembles that may be the learning curve's small unstacked points; the curve's goals compare like
    # with like
    variants, stack = fine.get("variants", {}), fine.get("stack", "none")
    out["compared"] = {"finetune": f"the deployed ensemble (stack: {stack})",
                       **{k: variants.get(k, {}).get("from", f"a full ensemble (stack: {stack})")
                          for k in ("scratch_same_data", "scratch_all_data")}}
    goals = {"no_worse_than_scratch_all_data": fine["finetune_val_rmse_w"] <= fine["scratch_all_data_val_rmse_w"],
             "beats_scratch_same_data": fine["finetune_val_rmse_w"] < fine["scratch_same_data_val_rmse_w"],
             f"beats_static_baseline_{factor:g}x": ev["baseline_static_rmse_mm"] >= factor * ev["rmse_mm"]}
    curve = fine.get("learning_curve")
    if curve:
        # issue 15: at every fraction fine-tuning beats from scratch (the paired CI above zero), and fine-tuned on
        # the goal's fraction validates no worse than from scratch on all the data (validation RMSE, W)
        goals["curve_finetune_beats_scratch_at_every_fraction"] = all(r["ci_w"][0] > 0 for r in curve["paired"])

        def mean_at(arm: str, fraction: float) -> float | None:
            values = [p["val_rmse_w"] for p in curve["points"][arm] if abs(p["fraction"] - fraction) < 1e-9]
            return float(sum(values) / len(values)) if values else None

        goal = curve.get("goal_fraction", fine["data_fraction"])  # finetune.learning_curve.goal_fraction
        out["goal_fraction"] = goal
        few, full = mean_at("finetune", goal), mean_at("scratch", 1.0)
        if few is not None and full is not None:  # like for like: the curve's own ensembles on both sides
            goals["curve_finetune_at_fraction_no_worse_than_scratch_all"] = few <= full
        out["learning_curve_paired"] = curve["paired"]
    bench = ev.get("learning_curve")
    if bench:
        # the same goals on the bench (the curve's points run on the evaluation's targets, paired CIs in mm)
        goals["curve_bench_finetune_beats_scratch_at_every_fraction"] = all(r["ci_mm"][0] > 0
                                                                            for r in bench["paired"])
        versus = bench.get("finetune_fraction_vs_scratch_all")
        if versus is not None:  # no worse: the CI of scratch(100 %) − fine-tuned(fraction) does not lie below 0
            goals["curve_bench_finetune_at_fraction_no_worse_than_scratch_all"] = versus["ci_mm"][1] >= 0
        out["learning_curve_bench"] = {k: bench[k] for k in ("paired", "finetune_fraction_vs_scratch_all", "targets")
                                       if k in bench}
    out["goals"] = goals
    out["goal_met"] = goals["no_worse_than_scratch_all_data"] and goals[f"beats_static_baseline_{factor:g}x"]
    write_json(paths.transfer_report, out)
    return out


def main(argv: list[str] | None = None) -> int:
    def body(params: Params, paths: MaterialPaths, args: argparse.Namespace) -> None:
        out = report(params, paths)
        m = out["material"]
        print(f"transfer_report: {m} fine-tuned on {out['data_fraction']:.0%}: {out['finetune_val_rmse_w']:.4f} W "
              f"(scratch, same data {out['scratch_same_data_val_rmse_w']:.4f} W; all data "
              f"{out['scratch_all_data_val_rmse_w']:.4f} W); bench rmse {out[f'{m}_rmse_mm']:.3f} mm vs static "
              f"{out[f'{m}_baseline_static_rmse_mm']:.3f} mm; goal {'met' if out['goal_met'] else 'NOT met'}: "
              f"{out['goals']}")

    return run_stage("transfer_report", __doc__.split("\n")[0], body, argv)


if __name__ == "__main__":
    raise SystemExit(main())
