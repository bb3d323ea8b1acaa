"""Model selection, not speed: the ensemble's inputs, loss and L2 weight chosen on the inner validation set.

Trains the full ensemble (``params.yaml: train``) once per candidate — every combination of ``--inputs`` (each a
comma-separated list of input kinds), ``--loss``, ``--l2`` (``train.l2_mean``, with ``l2_std`` equal to it) and
``--prior`` (residual learning; ``gp``, the correction to the ``gp`` baseline's power, is measured here before a
bundle can carry it: the fit rows' GP powers cross-fitted by power pair, so the network learns out-of-sample
residuals, and the GP fitted on every fit row for the inner and validation rows) — on
the split's ``fit`` rows and scores each on the ``inner`` rows, the set every model choice is made on. The score is
the first-order displacement error on the inner set (mm: power errors times the training data's dD/dP), what the
user feels whatever the loss; the power RMSE is reported beside it. With ``train.bootstrap: pair`` every fit move
is also scored by the members that left its pair out (``selection_rmse_mm``, inner + out-of-bag moves: the moves the
train stage chooses its stack weight on, stacked toward a target that never saw the move's pair), and every
candidate is compared with the first on those same moves, paired (BCa 95 %). The held-out validation set and the
evaluation's targets play no part in the choice; the validation errors are printed only to show what the choice
would have looked like there. Needs the split stage's output (``dvc repro split@nylon``). Writes
``benchmarks/results/model_sweep-<material>.json``.

Run: .venv/bin/python benchmarks/model_sweep.py [--root .] [--material nylon] [--inputs paper compact,history]
     [--loss power displacement] [--l2 1.2e-3] [--prior none branch gp] [--epochs N | --schedule 10000:2000 8000:1600]
"""

from __future__ import annotations

import argparse
import itertools
import time
from pathlib import Path
from typing import Any

import numpy as np
from _common import machine, save

from pipeline.config import load_params
from pipeline.control.statistics import paired_difference_ci
from pipeline.model import training
from pipeline.paths import MaterialPaths

REPO = Path(__file__).resolve().parents[1]


def gp_offsets(fit_set: Any, others: list[Any], restarts: int, folds: int = 10) -> tuple[np.ndarray, list[np.ndarray]]:
    """The ``gp`` baseline's power for every fit row, cross-fitted by power pair (each from a GP that never saw its
    pair), and for every row of ``others`` from the GP fitted on all the fit rows."""
    from pipeline.dataset import pair_key
    from pipeline.model.stack import cross_fitted, fit_gp, move_state

    fit_power = cross_fitted(fit_set.context, pair_key(fit_set.context).to_numpy(), restarts, folds)
    full = fit_gp(fit_set.context, restarts)  # the evaluation's GP (evaluate.gp_restarts)
    return fit_power, [full.predict(move_state(o.context, len(o))) if len(o) else np.zeros(0) for o in others]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--root", type=Path, default=REPO, help="the workspace whose split output is swept")
    ap.add_argument("--material", default="nylon")
    ap.add_argument("--inputs", nargs="+", default=None, help="candidates, e.g. paper compact,history")
    ap.add_argument("--loss", nargs="+", default=None, choices=("power", "displacement"))
    ap.add_argument("--l2", type=float, nargs="+", default=None)
    ap.add_argument("--prior", nargs="+", default=None, choices=("none", "branch", "gp"),
                    help="residual learning: the network predicts the correction to this prior's power")
    ap.add_argument("--epochs", type=int, default=None, help="override train.epochs (a quicker, rougher sweep)")
    ap.add_argument("--schedule", nargs="+", default=None, metavar="EPOCHS:DECAY_EPOCHS",
                    help="training schedules, e.g. 10000:2000 8000:1600 (the learning rate halves every DECAY_EPOCHS: "
                         "the same decay compressed into fewer epochs); the one-SE rule then prefers the shortest")
    args = ap.parse_args()
    params = load_params(args.root / "params.yaml", material=args.material)
    base = params.train
    paths = MaterialPaths(args.material, args.root)
    train_set, val_set = training.load_datasets(paths.dataset)
    fit_set, inner_set = train_set.fold("fit"), train_set.fold("inner")
    if len(inner_set) == 0:
        raise SystemExit("the split has no inner rows (split.inner_fraction is 0): nothing to choose on")
    schedules = [tuple(int(v) for v in s.split(":")) for s in args.schedule] if args.schedule else \
        [(args.epochs or base.epochs, base.lr_decay_epochs)]
    grid = itertools.product([s.split(",") for s in args.inputs] if args.inputs else [base.inputs],
                             args.loss or [base.loss], args.l2 or [base.l2_mean], args.prior or [base.prior],
                             schedules)
    sens = training.sensitivity(base, fit_set)
    inner_heating, val_heating = training.heating_moves(inner_set.context), training.heating_moves(val_set.context)
    gp_fit, (gp_val, gp_inner) = (None, (None, None))
    if "gp" in (args.prior or []):
        gp_fit, (gp_val, gp_inner) = gp_offsets(fit_set, [val_set, inner_set], params.evaluate.gp_restarts)
    rows: list[dict] = []
    errors: dict[int, np.ndarray] = {}  # row → |first-order error| (mm) on the inner moves, then the out-of-bag ones
    for inputs, loss, l2, prior, (epochs, decay) in grid:
        # a gp prior is not a train.prior the config or a bundle knows: the network is built and trained on the
        # offsets, and its predictions get the GP's power back
        offsets = (gp_fit, gp_val, gp_inner) if prior == "gp" else None
        cfg = base.model_copy(update={"inputs": inputs, "loss": loss, "l2_mean": l2, "l2_std": l2,
                                      "prior": "none" if prior == "gp" else prior,
                                      "stack": "none" if prior == "gp" else base.stack,
                                      "epochs": epochs, "lr_decay_epochs": decay})
        training.check_datasets(fit_set, val_set, cfg.members, cfg.inputs)
        training.setup_tensorflow(cfg)
        members = training.draw_members(cfg, fit_set, cfg.seed)
        model = training.fresh_model(cfg, fit_set, members.l2, cfg.seed, offsets[0] if offsets else None)
        started = time.perf_counter()
        fitted = training.fit(model, fit_set, val_set, members.counts, cfg, cfg.epochs, cfg.learning_rate,
                              f"{'+'.join(inputs)} {loss} l2 {l2:g} prior {prior} {epochs}:{decay}", True,
                              inner=inner_set, offsets=offsets)
        from pipeline.model.numpy_ensemble import NumpyEnsemble

        network = NumpyEnsemble(fitted.arrays)
        inner_mean = network.predict_members(inner_set.matrix(cfg.inputs), inner_set.context).mean(axis=1) + \
            (gp_inner if offsets else 0.0)
        squared = sens.errors_mm(inner_mean, inner_set.targets, inner_heating) ** 2
        rmse = float(np.sqrt(squared.mean()))
        # the moves train and finetune choose on (training.selection_moves): the inner ones, and every fit move
        # judged by the members that left its pair out, against a stack target and a prior that never saw the pair
        # (until session 20 this script stacked the fit rows toward a GP fitted on every fit row, their own labels
        # included, which favoured a low stack weight). A gp residual's fit-row priors are cross-fitted, but its
        # neighbours' were fitted with it: read its score beside the inner set's
        if cfg.bootstrap == "pair" and len(fitted.selection_errors_mm):
            errors[len(rows)] = fitted.selection_errors_mm
        rows.append({"inputs": inputs, "loss": loss, "l2_mean": l2, "prior": prior, "epochs": epochs,
                     "lr_decay_epochs": decay, "train_seconds": round(fitted.seconds, 1),
                     "features": int(fitted.arrays["x_mean"].size),
                     "inner_rmse_mm": round(rmse, 5),
                     # the delta method: SE(√MSE) = SE(MSE) / (2√MSE)
                     "inner_rmse_se_mm": round(float(squared.std(ddof=1) / np.sqrt(len(squared)) / (2 * rmse)), 5),
                     "inner_rmse_w": round(fitted.metrics["inner_rmse_w"], 5),
                     **({"selection_moves": int(len(errors[len(rows)])),
                         "selection_rmse_mm": round(float(np.sqrt(np.mean(errors[len(rows)] ** 2))), 5)}
                        if len(rows) in errors else {}),
                     "val_rmse_mm": round(fitted.metrics["val_rmse_mm_priced"], 5),
                     "val_rmse_w": round(fitted.metrics["val_rmse_w"], 5),
                     "val_within_2sigma": round(fitted.metrics["val_within_2sigma"], 4),
                     "seconds": round(time.perf_counter() - started, 1)})
        print(rows[-1], flush=True)
    # the branch-aware baseline alone, on the same rows: what a residual network starts from
    curves = training.prior_curves("branch", fit_set)
    alone = training.prior_offsets(curves, inner_set)
    branch_alone = {"inner_rmse_mm": round(sens.rmse_mm(alone, inner_set.targets, inner_heating), 5),
                    "inner_rmse_w": round(float(np.sqrt(np.mean((alone - inner_set.targets) ** 2))), 5),
                    "val_rmse_mm": round(sens.rmse_mm(training.prior_offsets(curves, val_set), val_set.targets,
                                                      val_heating), 5)}
    print(f"branch baseline alone: {branch_alone}", flush=True)
    gp_alone = {"inner_rmse_mm": round(sens.rmse_mm(gp_inner, inner_set.targets, inner_heating), 5),
                "inner_rmse_w": round(float(np.sqrt(np.mean((gp_inner - inner_set.targets) ** 2))), 5),
                "val_rmse_mm": round(sens.rmse_mm(gp_val, val_set.targets, val_heating), 5)} \
        if gp_inner is not None else None
    if gp_alone:
        print(f"gp baseline alone (fitted on the fit rows): {gp_alone}", flush=True)
    if len(errors) > 1:  # every candidate against the first, on the same inner + out-of-bag moves (BCa 95 %)
        first = min(errors)
        for k, e in errors.items():
            if k != first:
                d = paired_difference_ci(e, errors[first], 0.95, 9999, seed=k)
                rows[k]["selection_paired_vs_first_mm"] = {"value": round(d.value, 5), "ci": d.as_list()}
                print(f"{rows[k]['inputs']} {rows[k]['loss']} − {rows[first]['inputs']} {rows[first]['loss']}: "
                      f"{d.value:+.4f} [{d.low:+.4f}, {d.high:+.4f}] mm on {len(e)} inner + out-of-bag moves")
    lowest = min(rows, key=lambda r: r["inner_rmse_mm"])
    within = [r for r in rows if r["inner_rmse_mm"] <= lowest["inner_rmse_mm"] + lowest["inner_rmse_se_mm"]]
    best = min(within, key=lambda r: (r["features"], r["epochs"], r["inner_rmse_mm"]))  # the simplest, then cheapest
    keys = ("inputs", "loss", "l2_mean", "prior", "epochs", "lr_decay_epochs")
    result = {"benchmark": "model_sweep", "command": "python benchmarks/model_sweep.py " + " ".join(
                  f"--{k} {' '.join(map(str, v)) if isinstance(v, list) else v}" for k, v in vars(args).items()
                  if v is not None and k != "root"),
              "machine": machine(), "material": args.material, "fit_samples": len(fit_set),
              "inner_samples": len(inner_set), "members": base.members,
              "rows": rows, "branch_alone": branch_alone, "gp_alone": gp_alone, "rule": "one standard error",
              "lowest_on_inner": {k: lowest[k] for k in keys}, "chosen_on_inner": {k: best[k] for k in keys},
              "configured": {"inputs": base.inputs, "loss": base.loss, "l2_mean": base.l2_mean, "prior": base.prior,
                             "epochs": base.epochs, "lr_decay_epochs": base.lr_decay_epochs}}
    path = save(f"model_sweep-{args.material}", result)
    print(f"chosen on the inner set: {result['chosen_on_inner']} (inner {best['inner_rmse_mm']:.4f} mm, "
          f"{best['inner_rmse_w']:.4f} W); params.yaml has {result['configured']}; saved {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
