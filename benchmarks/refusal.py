"""What a move the ensemble is unsure of should become, chosen on the inner set (never the held-out moves or the
bench): hold the power before it (a plain refusal), play the branch-aware fallback (its heating and cooling curves
fitted on the fit rows alone, so the inner moves are new to it), blend the two by their precisions, or play the
ensemble anyway.

The blend weighs the ensemble's mean by w = σ_b² / (σ_b² + σ²), σ the move's calibrated std and σ_b the fallback's
own error, measured leaving each fit pair out of the curves in turn (``training.fallback_error_w``: on the fit rows,
not here; the bundle carries it as ``envelope.json: fallback.error_w``):
``blend`` on the flagged moves only, ``blend_all`` on every move.

Each policy's first-order displacement error (power error × the training data's dD/dP, mm) on the inner moves of a
trained workspace, with the moves whose calibrated std exceeds ``deploy.max_std_w`` flagged, and the paired
difference of the policies over all inner moves (BCa 95 %). ``deploy.on_uncertain`` chooses between hold (refuse),
fallback and blend; the threshold itself is a user's bound and is not chosen here.

Run: ``.venv/bin/python benchmarks/refusal.py [--root WORKSPACE] [--material nylon] [--max-std-w 0.3]``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from _common import machine, save

from pipeline.config import load_params
from pipeline.control.statistics import paired_difference_ci
from pipeline.dataset import read_dataset
from pipeline.model.artifact import ControllerArtifact
from pipeline.model.numpy_ensemble import branch_power
from pipeline.model.training import fallback_curves, heating_moves, sensitivity

REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", type=Path, default=REPO, help="a workspace whose train stage has run")
    ap.add_argument("--material", default="nylon")
    ap.add_argument("--max-std-w", type=float, default=None, help="default: the workspace's deploy.max_std_w")
    args = ap.parse_args()
    params = load_params(args.root / "params.yaml", material=args.material)
    max_std = params.deploy.max_std_w if args.max_std_w is None else args.max_std_w
    train = read_dataset(args.root / "data/processed" / args.material / "dataset/train.parquet")
    model = ControllerArtifact.load(args.root / "models" / args.material)
    ids = model.metadata.get("data_ids")
    if ids:  # the rows the model had (a fine-tuned one: its fraction)
        train = train.rows(train.context.sample_id.isin(set(ids)).to_numpy())
    fold = train.context.fold.to_numpy()
    fit, inner = train.rows(fold == "fit"), train.rows(fold == "inner")
    if not len(inner):
        raise SystemExit(f"{args.material}: the training set holds no inner moves")
    ctx = inner.context
    inputs = model.envelope.get("inputs", ["paper"])
    move = {"di_mm": ctx.di_mm.to_numpy(), "df_mm": ctx.df_mm.to_numpy()}
    mean, std = model.ensemble.predict(inner.matrix(inputs), move)
    curves = fallback_curves(fit)
    if curves is None:
        raise SystemExit(f"{args.material}: the fit rows lack a heating or a cooling move (no fallback)")
    fallback = branch_power({k: np.asarray(v) for k, v in curves.items() if k != "kind"}, ctx.di_mm, ctx.df_mm)
    truth, flagged = inner.targets, std > max_std
    slope = sensitivity(params.train, train).at(truth, heating_moves(ctx))
    sigma_b = curves["error_w"]  # training.fallback_error_w: leave one fit pair out at a time
    weight = sigma_b ** 2 / (sigma_b ** 2 + std ** 2)
    blended = weight * mean + (1 - weight) * fallback
    policies = {"act": mean, "fallback": np.where(flagged, fallback, mean),
                "hold": np.where(flagged, ctx.p_from_w.to_numpy(float), mean),
                "blend": np.where(flagged, blended, mean), "blend_all": blended}
    errors = {k: np.abs(slope * (p - truth)) for k, p in policies.items()}

    def rms(e: np.ndarray) -> float:
        return round(float(np.sqrt(np.mean(e ** 2))), 4) if len(e) else float("nan")

    result = {"machine": machine(), "root": str(args.root), "material": args.material, "max_std_w": max_std,
              "inner_moves": len(truth), "flagged": int(flagged.sum()),
              "std_w_range": [round(float(std.min()), 4), round(float(std.max()), 4)],
              "fallback_error_w": round(sigma_b, 4),
              "blend_weight_flagged": [round(float(w), 3) for w in weight[flagged]],
              "policies_rmse_mm": {k: rms(e) for k, e in errors.items()},
              "flagged_rmse_mm": {"ensemble": rms(errors["act"][flagged]),
                                  **{k: rms(errors[k][flagged]) for k in policies if k != "act"}},
              "paired_mm": {}}
    for a, b in (("hold", "fallback"), ("fallback", "act"), ("fallback", "blend"), ("blend", "act"),
                 ("blend_all", "act"),
                 ("blend_all", "blend")):
        d = paired_difference_ci(errors[a], errors[b], 0.95, 9999, seed=0)
        result["paired_mm"][f"{a} - {b}"] = {"value": round(d.value, 4), "ci": d.as_list()}
    print(f"{args.material}: {len(truth)} inner moves, {int(flagged.sum())} with calibrated std > {max_std:g} W")
    for k, v in result["policies_rmse_mm"].items():
        print(f"  policy {k:9s} {v:.3f} mm over all inner moves; flagged moves "
              f"{result['flagged_rmse_mm']['ensemble' if k == 'act' else k]:.3f} mm")
    for k, v in result["paired_mm"].items():
        print(f"  {k}: {v['value']:+.4f} [{v['ci'][0]:+.4f}, {v['ci'][1]:+.4f}] mm")
    print(f"saved {save(f'refusal_{args.material}', result)}")


if __name__ == "__main__":
    main()
