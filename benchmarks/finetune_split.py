"""A frozen-body fine-tuning's training, through the whole model every step against the head alone on the body's
features computed once (``train_ensemble(split_frozen=...)``), in the same process on the same data: seconds, the
ratio (the median of ``--repeats`` alternating pairs), how far the two trainings' head weights end apart (the body's
features differ in the last float bit, and 3000 Adam steps on a fresh draw grow that), and the validation RMSE each
reaches.

The rows are a workspace's dataset (``--data``: nitinol's, as fine-tuning sees them; all its fit rows, i.e.
``finetune.data_fraction: 1.0``), the network the train section's shape with ``--members`` members from a fresh draw
(the weights do not change the time), the schedule fine-tuning's (``finetune.epochs``, learning rate, decay).

Run: .venv/bin/python benchmarks/finetune_split.py --data /path/to/workspace [--material nitinol]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks._common import machine, save, workspace_arguments, workspace_datasets


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    workspace_arguments(ap, repeats_help="pairs of trainings, alternating (a shared host's speed drifts: the median "
                                         "pair's ratio is reported)")
    ap.add_argument("--members", type=int, default=20)
    ap.add_argument("--epochs", type=int, default=None, help="default finetune.epochs")
    args = ap.parse_args()
    from pipeline.config import load_params
    from pipeline.model import training
    from pipeline.model.ensemble import (
        build_ensemble,
        draw_l2,
        ensemble_from_arrays,
        export_arrays,
        freeze_body,
        frozen_split,
        train_ensemble,
    )
    from pipeline.model.numpy_ensemble import NumpyEnsemble

    params = load_params(args.params, material=args.material)
    cfg, tcfg = params.finetune, params.train
    epochs = args.epochs or cfg.epochs
    train, val = workspace_datasets(args)
    fit, inner = train.fold("fit"), train.fold("inner")
    training.setup_tensorflow(tcfg)
    x, y = fit.matrix(tcfg.inputs), fit.targets
    l2 = draw_l2(args.members, tcfg.l2_mean, tcfg.l2_std, tcfg.seed)
    start = export_arrays(build_ensemble(args.members, x.shape[1], tcfg.widths, l2, x.mean(axis=0), x.var(axis=0),
                                         float(y.mean()), float(y.std()), tcfg.seed))
    counts = np.ones((len(x), args.members))
    seconds: dict[bool, list[float]] = {False: [], True: []}
    heads, val_rmse = {}, {}
    for split in [False, True] * args.repeats:
        model = ensemble_from_arrays(start, l2, tcfg.seed)
        freeze_body(model, cfg.head_layers)
        frozen = len(frozen_split(model)[0])
        began = time.perf_counter()
        train_ensemble(model, x, y, counts, val.matrix(tcfg.inputs), val.targets, epochs, tcfg.batch_size or None,
                       cfg.learning_rate, tcfg.lr_decay_rate, cfg.lr_decay_epochs, tcfg.log_every, tcfg.seed,
                       jit_compile=training.xla_steps(tcfg), inner=(inner.matrix(tcfg.inputs), inner.targets, None),
                       split_frozen=split)
        seconds[split].append(time.perf_counter() - began)
        heads[split] = export_arrays(model)
        val_rmse[split] = training.ensemble_metrics(
            NumpyEnsemble(heads[split]).predict_members(val.matrix(tcfg.inputs)), val.targets)["val_rmse_w"]
    head_keys = [f"{kind}_{i}" for i in range(frozen, len(tcfg.widths) + 1) for kind in ("kernel", "bias")]
    body_same = all(np.array_equal(heads[False][k], heads[True][k]) for k in heads[True]
                    if k.startswith(("kernel_", "bias_")) and k not in head_keys)
    result = {
        "command": " ".join(sys.argv), "machine": machine(), "material": args.material, "rows": len(x),
        "members": args.members, "epochs": epochs, "head_layers": cfg.head_layers,
        "whole_model_s": [round(t, 2) for t in seconds[False]], "head_alone_s": [round(t, 2) for t in seconds[True]],
        "speedup_by_pair": [round(w / h, 2) for w, h in zip(seconds[False], seconds[True])],
        "speedup": round(float(np.median([w / h for w, h in zip(seconds[False], seconds[True])])), 2),
        "body_unchanged_in_both": body_same,
        "val_rmse_w": {"whole_model": round(val_rmse[False], 6), "head_alone": round(val_rmse[True], 6)},
        "head_max_abs_difference": {k: float(np.max(np.abs(heads[False][k] - heads[True][k]))) for k in head_keys},
    }
    path = save(f"finetune_split_{args.material}", result)
    print(f"{args.material}: {len(x)} rows × {args.members} members × {epochs} epochs, frozen body: whole model "
          f"{np.median(seconds[False]):.1f} s, head alone {np.median(seconds[True]):.1f} s (median of "
          f"{args.repeats}; {result['speedup']:.2f}× faster, the median of the pairs {result['speedup_by_pair']}); "
          f"body unchanged in both: {body_same}; largest head difference "
          f"{max(result['head_max_abs_difference'].values()):.2e}; validation RMSE {val_rmse[False]:.5f} / "
          f"{val_rmse[True]:.5f} W → {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
