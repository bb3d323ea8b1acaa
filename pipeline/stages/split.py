"""split: the network's dataset, 100 points of every accepted transition's denoised trajectory → its power,
divided 70/30 into training and validation sets with a fixed seed.

Reads ``data/processed/<material>/denoise/segments.parquet``; writes
``data/processed/<material>/dataset/{train,val}.parquet`` (schema in :mod:`pipeline.dataset`) and
``metrics/<material>/split.json``.
"""

from __future__ import annotations

import argparse

import pandas as pd

from pipeline.config import Params
from pipeline.dataset import make_samples, split_samples, write_dataset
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

    metrics = {"material": material, "points": cfg.points, "train": len(train), "val": len(val),
               "train_groups": {f"{d}@{w:g}s": n for (d, w), n in groups(train).items()},
               "val_groups": {f"{d}@{w:g}s": n for (d, w), n in groups(val).items()},
               "target_power_range_w": [float(samples.target_power_w.min()), float(samples.target_power_w.max())]}
    write_json(paths.metrics("split"), metrics)
    return metrics


def main(argv: list[str] | None = None) -> int:
    def body(params: Params, paths: MaterialPaths, args: argparse.Namespace) -> None:
        m = split(params, paths)
        print(f"split: {m['train']} training and {m['val']} validation trajectories of {m['points']} points")

    return run_stage("split", __doc__.split("\n")[0], body, argv)


if __name__ == "__main__":
    raise SystemExit(main())
