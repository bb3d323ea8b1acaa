"""Model selection's second look: each candidate configuration trained and evaluated on the bench, as the pipeline
would (the train and evaluate stages' own functions), for the comparison table of input and loss choices.

``benchmarks/model_sweep.py`` chooses on the inner set; this script shows what each choice does where it matters:
validation RMSE (W, and mm priced by ``train.sensitivity``), the bench RMSE with its CI, the paired differences
against every baseline, the paired difference against the first configuration's ensemble (the evaluation draws the
same targets, states and noise for every configuration, so the pairs are exact), the floor ratio, the refused targets
and those played by the fallback, and the sequence RMSE. It never chooses anything. Each ``--config`` is
``inputs[/loss[/stack[/prior]]]``, e.g. ``paper``, ``paper/displacement``, ``compact,history,resistance/power``,
``paper/displacement/none`` (``train.stack``; the same seed trains the same networks, so ``paper//gp`` against
``paper//none`` isolates the stack), ``paper//branch/branch`` (``train.prior``: a residual on the branch curves,
stacked with them). With ``--material nitinol`` the train stage's own code trains from scratch on all the
material's data (the pipeline fine-tunes nitinol instead). Runs in a
scratch workspace (``--root``, holding the split stage's output and a ``params.yaml``): it overwrites that
workspace's ``models/``, metrics and MLflow store. Writes ``benchmarks/results/model_bench-<material>.json``.

Run: .venv/bin/python benchmarks/model_bench.py --root /tmp/ws --material nylon --config paper paper/displacement
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import pandas as pd
from _common import machine, save

from pipeline.config import load_params
from pipeline.control.statistics import paired_difference_ci
from pipeline.paths import MaterialPaths


def headline(ev: dict, tr: dict) -> dict:
    """The table's row: what training and the evaluation measured."""
    return {"val_rmse_w": tr["val_rmse_w"], "val_rmse_mm_priced": tr.get("val_rmse_mm_priced"),
            "val_within_2sigma": tr["val_within_2sigma"], "bench_rmse_mm": ev["rmse_mm"],
            "bench_rmse_ci_mm": ev["rmse_ci_mm"], "floor_ratio": ev["floor_ratio"], "gate_passed": ev["gate_passed"],
            "refused_targets": ev["refused"], "fallback_targets": ev.get("fallback"),
            "paired_diff_mm": {c: [b["paired_diff_mm"], b["paired_diff_ci_mm"]] for c, b in ev["baselines"].items()
                               if c != "oracle"},
            "sequence_rmse_mm": ev["sequence"].get("ensemble", {}).get("rmse_mm"),
            "sequence_final_mm": ev["sequence"].get("ensemble", {}).get("final_error_rms_mm"),
            "sequence_refused": ev["sequence"].get("ensemble", {}).get("refused"),
            "sequence_fallback": ev["sequence"].get("ensemble", {}).get("fallback"),
            "twin_rmse_mm": (ev.get("specimen_transfer") or {}).get("rmse_mm")}


def main() -> int:
    import json

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--root", type=Path, required=True)
    ap.add_argument("--material", default="nylon")
    ap.add_argument("--reference", type=Path, help="a targets.parquet of another evaluation on the same targets (e.g. "
                                                   "the pipeline's own, fine-tuned model): every configuration is "
                                                   "also paired against its ensemble")
    ap.add_argument("--config", nargs="+", required=True,
                    help="inputs[/loss[/stack[/prior]]], e.g. paper compact,history/displacement paper//none")
    args = ap.parse_args()
    from pipeline.stages.evaluate import evaluate
    from pipeline.stages.train import train

    base = load_params(args.root / "params.yaml", material=args.material)
    paths = MaterialPaths(args.material, args.root)
    rows = []
    first: pd.Series | None = None  # the first configuration's per-target ensemble errors, the pairs' reference
    reference = pd.read_parquet(args.reference).set_index("target").ensemble_error_mm if args.reference else None
    for config in args.config:
        inputs, loss, stack, prior = (config.split("/") + ["", "", ""])[:4]
        chosen = base.train.model_validate({**base.train.model_dump(), "inputs": inputs.split(","),
                                            "loss": loss or base.train.loss, "stack": stack or base.train.stack,
                                            "prior": prior or base.train.prior})  # validated: a bad kind is refused
        params = base.model_copy(update={"train": chosen})
        started = time.perf_counter()
        train(params, paths, show_progress=False)
        tr = json.loads(paths.metrics("train").read_text())
        ev = evaluate(params, paths, show_progress=False)
        errors = pd.read_parquet(paths.evaluate / "targets.parquet").set_index("target").ensemble_error_mm
        row = {"config": config, "inputs": params.train.inputs, "loss": params.train.loss,
               "stack": params.train.stack, "prior": params.train.prior, "stack_weight": tr.get("stack_weight"),
               **headline(ev, tr)}
        if first is None:
            first = errors
        else:  # positive: this configuration is worse than the first
            diff = paired_difference_ci(errors.loc[first.index].to_numpy(), first.to_numpy())
            row["minus_first_mm"] = [round(diff.value, 5), [round(diff.low, 5), round(diff.high, 5)]]
        if reference is not None:  # positive: this configuration is worse than the reference's ensemble
            diff = paired_difference_ci(errors.loc[reference.index].to_numpy(), reference.to_numpy())
            row["minus_reference_mm"] = [round(diff.value, 5), [round(diff.low, 5), round(diff.high, 5)]]
        rows.append({**row, "seconds": round(time.perf_counter() - started, 1)})
        print(json.dumps(rows[-1]), flush=True)
    path = save(f"model_bench-{args.material}", {
        "benchmark": "model_bench", "command": f"python benchmarks/model_bench.py --material {args.material} "
                                              f"--config {' '.join(args.config)}"
                                              + (f" --reference {args.reference}" if args.reference else ""),
        "machine": machine(), "material": args.material, "rows": rows})
    print(f"saved {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
