"""split: the network's dataset, 100 points of every accepted transition's denoised trajectory → its power,
divided 70/30 into training and validation sets with a fixed seed, by whole (P_from, P_to) pairs (``split.group``),
with an inner validation set carved out of training the same way (``fold``: fit, inner, val).

Reads ``data/processed/<material>/denoise/segments.parquet``; writes
``data/processed/<material>/dataset/{train,val}.parquet`` (schema in :mod:`pipeline.dataset`) and
``metrics/<material>/split.json``.
"""

from __future__ import annotations

import argparse

import pandas as pd

from pipeline.config import Params
from pipeline.dataset import make_samples, pair_key, split_samples, write_dataset
from pipeline.errors import StageError
from pipeline.fit import SEGMENT_COLUMNS
from pipeline.io import atomic_dir, read_checked_parquet, write_json
from pipeline.paths import MaterialPaths
from pipeline.stages._cli import run_stage


def split(params: Params, paths: MaterialPaths) -> dict:
    material, cfg = params.bench.material, params.split
    path = paths.denoise / "segments.parquet"
    segments = read_checked_parquet(path, SEGMENT_COLUMNS, "run the denoise stage first", StageError).to_pandas()
    samples = make_samples(segments, cfg.points)
    train, val = split_samples(samples, cfg)
    with atomic_dir(paths.dataset) as out:
        write_dataset(out / "train.parquet", train, cfg.points)
        write_dataset(out / "val.parquet", val, cfg.points)
    def groups(frame: pd.DataFrame) -> dict:
        return {k: int(v) for k, v in frame.groupby(["direction", "dwell_s"]).size().items()}

    train_pairs, val_pairs = set(pair_key(train)), set(pair_key(val))
    metrics = {"material": material, "points": cfg.points, "group": cfg.group, "train": len(train), "val": len(val),
               "fit": int((train.fold == "fit").sum()), "inner": int((train.fold == "inner").sum()),
               "train_pairs": len(train_pairs), "val_pairs": len(val_pairs),
               # the share of validation moves whose pair is also in training, at another dwell (0 when by pair)
               "val_pair_seen_in_train": round(float(pair_key(val).isin(train_pairs).mean()), 4) if len(val) else 0.0,
               "train_groups": {f"{d}@{w:g}s": n for (d, w), n in groups(train).items()},
               "val_groups": {f"{d}@{w:g}s": n for (d, w), n in groups(val).items()},
               "target_power_range_w": [float(samples.target_power_w.min()), float(samples.target_power_w.max())]}
    write_json(paths.metrics("split"), metrics)
    return metrics


def main(argv: list[str] | None = None) -> int:
    def body(params: Params, paths: MaterialPaths, args: argparse.Namespace) -> None:
        m = split(params, paths)
        print(f"split: {m['train']} training ({m['inner']} of them the inner validation set) and {m['val']} "
              f"validation trajectories of {m['points']} points, by {m['group']}; {m['val_pair_seen_in_train']:.0%} of "
              "validation moves have their pair in training")

    return run_stage("split", __doc__.split("\n")[0], body, argv)


if __name__ == "__main__":
    raise SystemExit(main())
