"""Model selection, not speed: the ensemble's L2 weight chosen on the inner validation set.

Trains the full ensemble (``params.yaml: train``) once per candidate ``train.l2_mean`` (with ``l2_std`` equal to
it) on the split's ``fit`` rows and scores each on the ``inner`` rows, the set every model choice is made on. The
held-out validation set and the evaluation's targets play no part in the choice; the validation RMSE is printed
beside it only to show what the choice would have looked like there. Needs the split stage's output
(``dvc repro split@nylon``). Writes ``benchmarks/results/l2_sweep.json``.

Run: .venv/bin/python benchmarks/l2_sweep.py [--material nylon] [--l2 2e-4 6e-4 1.2e-3 2.4e-3]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from _common import machine, save

from pipeline.config import load_params
from pipeline.model import training
from pipeline.paths import MaterialPaths

REPO = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--material", default="nylon")
    ap.add_argument("--l2", type=float, nargs="+", default=[2e-4, 6e-4, 1.2e-3, 2.4e-3])
    args = ap.parse_args()
    params = load_params(REPO / "params.yaml", material=args.material)
    paths = MaterialPaths(args.material, REPO)
    train_set, val_set = training.load_datasets(paths.dataset)
    fit_set, inner_set = train_set.fold("fit"), train_set.fold("inner")
    if len(inner_set) == 0:
        raise SystemExit("the split has no inner rows (split.inner_fraction is 0): nothing to choose on")
    rows = []
    for l2 in args.l2:
        cfg = params.train.model_copy(update={"l2_mean": l2, "l2_std": l2})
        training.setup_tensorflow(cfg.seed, cfg.deterministic)
        members = training.draw_members(cfg, len(fit_set), cfg.seed)
        model = training.fresh_model(cfg, fit_set, members.l2, cfg.seed)
        started = time.perf_counter()
        fitted = training.fit(model, fit_set, val_set, members.counts, cfg, cfg.epochs, cfg.learning_rate,
                              f"l2 {l2:g}", True, inner=inner_set)
        rows.append({"l2_mean": l2, "inner_rmse_w": round(fitted.metrics["inner_rmse_w"], 5),
                     "val_rmse_w": round(fitted.metrics["val_rmse_w"], 5),
                     "val_within_2sigma": round(fitted.metrics["val_within_2sigma"], 4),
                     "seconds": round(time.perf_counter() - started, 1)})
        print(rows[-1])
    best = min(rows, key=lambda r: r["inner_rmse_w"])
    result = {"benchmark": "l2_sweep", "command": "python benchmarks/l2_sweep.py", "machine": machine(),
              "material": args.material, "fit_samples": len(fit_set), "inner_samples": len(inner_set),
              "epochs": params.train.epochs, "members": params.train.members, "rows": rows,
              "chosen_on_inner": best["l2_mean"], "configured": params.train.l2_mean}
    path = save("l2_sweep", result)
    print(f"chosen on the inner set: l2_mean = {best['l2_mean']:g} (inner RMSE {best['inner_rmse_w']:.4f} W); "
          f"params.yaml has {params.train.l2_mean:g}; saved {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
