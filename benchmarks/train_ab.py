"""A/B of the training loop's speed: the ensemble fit of the code in ``--root`` (a checkout of any commit, e.g. a
``git worktree``) for ``--epochs`` on a workspace's nylon dataset, so two commits can be timed in the same window on
the same machine (run it once per commit, one after the other). Prints the fit's seconds.

Run: git worktree add /tmp/old <commit>
     .venv/bin/python benchmarks/train_ab.py --root /tmp/old --params /tmp/old/params.yaml --data /path/to/workspace
     .venv/bin/python benchmarks/train_ab.py --root . --params params.yaml --data /path/to/workspace
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--root", type=Path, required=True, help="the checkout whose pipeline package is timed")
    ap.add_argument("--params", type=Path, required=True, help="that checkout's params.yaml")
    ap.add_argument("--data", type=Path, required=True, help="a workspace holding data/processed/nylon/dataset")
    ap.add_argument("--epochs", type=int, default=1000)
    args = ap.parse_args()
    sys.path.insert(0, str(args.root.resolve()))  # that checkout's package, before the installed one
    from pipeline.config import load_params
    from pipeline.dataset import read_dataset
    from pipeline.model import training

    cfg = load_params(args.params, material="nylon").train.model_copy(update={"epochs": args.epochs})
    folder = args.data / "data/processed/nylon/dataset"
    train, val = read_dataset(folder / "train.parquet"), read_dataset(folder / "val.parquet")
    fit, inner = train.fold("fit"), train.fold("inner")
    training.setup_tensorflow(cfg)
    members = training.draw_members(cfg, fit, cfg.seed)
    model = training.fresh_model(cfg, fit, members.l2, cfg.seed)
    fitted = training.fit(model, fit, val, members.counts, cfg, cfg.epochs, cfg.learning_rate, "a/b", False,
                          inner=inner)
    print(f"{args.root}: {cfg.members} members × {cfg.epochs} epochs in {fitted.seconds:.2f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
