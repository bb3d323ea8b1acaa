"""Cost of stacking the ensemble with a baseline: the gp baseline's Gaussian process (``train.stack: gp``, nylon's
default) or the branch baseline's curves (``finetune.stack: branch``, nitinol's).

Training: the target on the model's fit rows and its cross-fitted twin the weight is chosen with (ten GPs by pair,
or one set of curves per pair left out), timed here beside the networks' own fit time that ``metrics/<m>/train.json``
records for the same workspace (``train_seconds``: the networks alone; nylon); and for a GP, the whole target
(``stack.gp_target``) asked twice on the same rows, as the finetune stage asks once per candidate: fitted, then
reused (the first fit is kept for the process). Inference: the deployed path's
``NumpyEnsemble.predict`` on one move described as the runner describes it (a dict of scalars), with the bundle's
stack and with its ``stack_*`` arrays removed, in this process on the same move, as a ratio (the runner's budget is
1 ms per move); and the stacked one given a DataFrame row, as the registered model is.

Run: ``PYTHONPATH=<ws> .venv/bin/python benchmarks/stack.py --root <workspace> [--material nylon] [--repeats 200]``
on a workspace whose model for that material is stacked.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from _common import machine, save

from pipeline.config import load_params
from pipeline.dataset import pair_key, read_dataset
from pipeline.model import stack
from pipeline.model.numpy_ensemble import NumpyEnsemble, stack_kind


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--root", type=Path, required=True, help="an evaluated workspace (a clone after dvc repro)")
    ap.add_argument("--material", default="nylon")
    ap.add_argument("--repeats", type=int, default=200, help="single-move predictions timed per variant")
    args = ap.parse_args()
    cfg = load_params(args.root / "params.yaml", material=args.material).train
    data = args.root / "data/processed" / args.material / "dataset"
    model_dir = args.root / "models" / args.material
    with np.load(model_dir / "ensemble.npz") as bundle:
        arrays = {k: bundle[k] for k in bundle.files}
    kind = stack_kind(arrays)
    if kind == "none":
        raise SystemExit(f"{args.material}'s ensemble is not stacked (stack: none): nothing to time")
    train = read_dataset(data / "train.parquet")
    ids = json.loads((model_dir / "metadata.json").read_text()).get("data_ids")
    if ids:  # a fine-tuned model saw its fraction only
        train = train.rows(train.context.sample_id.isin(set(ids)))
    fit_rows = train.fold("fit")
    val = read_dataset(data / "val.parquet")
    groups = pair_key(fit_rows.context).to_numpy()

    started = time.perf_counter()
    if kind == "gp":
        stack.fit_gp(fit_rows.context, cfg.stack_restarts, cfg.seed)
    else:
        stack.branch_target(fit_rows, None)
    target_s = time.perf_counter() - started
    started = time.perf_counter()
    if kind == "gp":
        stack.cross_fitted(fit_rows.context, groups, cfg.stack_restarts)
    else:
        stack.branch_target(fit_rows, groups)
    cross_s = time.perf_counter() - started
    reuse: dict[str, float] = {}
    if kind == "gp":  # the whole target as training asks for it, once per candidate: fitted, then reused
        stack._GP_TARGETS.clear()
        for name in ("gp_target_first_s", "gp_target_reused_s"):
            started = time.perf_counter()
            stack.gp_target(fit_rows.context, groups, cfg.stack_restarts, cfg.seed)
            reuse[name] = round(time.perf_counter() - started, 4)
        reuse["gp_target_ratio"] = round(reuse["gp_target_first_s"] / max(reuse["gp_target_reused_s"], 1e-9), 1)

    stacked = NumpyEnsemble(arrays)
    plain = NumpyEnsemble({k: v for k, v in arrays.items() if not k.startswith("stack_")})
    x, row = val.matrix(cfg.inputs)[:1], val.context.iloc[:1]
    # the runner's form: a dict of the move's scalars (EnsemblePower.move); the registered model's: a DataFrame row
    move = {k: row[k].iloc[0] for k in ("di_mm", "df_mm", "duration_s", "tau_s", "delay_s", "prev_direction")}

    def per_move_ms(model: NumpyEnsemble, description: object) -> float:
        model.predict(x, description)  # warm
        started = time.perf_counter()
        for _ in range(args.repeats):
            model.predict(x, description)
        return (time.perf_counter() - started) / args.repeats * 1e3

    plain_ms, stacked_ms, frame_ms = per_move_ms(plain, move), per_move_ms(stacked, move), per_move_ms(stacked, row)
    train_json = args.root / "metrics" / args.material / "train.json"
    recorded = json.loads(train_json.read_text()) if train_json.exists() else {}
    result = {"benchmark": "stack", "machine": machine(),
              "command": f"benchmarks/stack.py --root {args.root} --material {args.material}",
              "material": args.material, "stack": kind, "fit_rows": len(fit_rows), "target_fit_s": round(target_s, 3),
              "cross_fitted_s": round(cross_s, 3), "stack_training_s": round(target_s + cross_s, 3), **reuse,
              "train_seconds_recorded": recorded.get("train_seconds"),
              "predict_ms_plain": round(plain_ms, 4), "predict_ms_stacked": round(stacked_ms, 4),
              "predict_ratio": round(stacked_ms / plain_ms, 2), "predict_ms_stacked_dataframe_row": round(frame_ms, 4)}
    for key, value in result.items():
        if key != "machine":
            print(f"{key}: {value}")
    print(f"saved {save(f'stack-{args.material}', result)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
