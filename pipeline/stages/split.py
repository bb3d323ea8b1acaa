"""split: the network's dataset, 100 points of every accepted transition's denoised trajectory → its power,
divided 70/30 into training and validation sets with a fixed seed.

Reads ``data/processed/<material>/denoise/segments.parquet``; writes ``data/processed/<material>/train.parquet``
and ``val.parquet`` (schema in :mod:`pipeline.dataset`) and ``metrics/<material>/split.json``.
"""

from __future__ import annotations

import argparse

import pandas as pd
from sklearn.model_selection import train_test_split

from pipeline.config import Params, SplitSection
from pipeline.dataset import make_samples, write_dataset
from pipeline.io import atomic_dir, read_checked_parquet, write_json
from pipeline.paths import PROCESSED_DIR, metrics_file
from pipeline.stages._cli import StageError, run_stage
from pipeline.stages.denoise import SEGMENT_COLUMNS


def split_samples(samples: pd.DataFrame, cfg: SplitSection) -> tuple[pd.DataFrame, pd.DataFrame]:
    """A deterministic, disjoint train/validation split; stratified by direction × dwell when asked."""
    if len(samples) < 4:
        raise StageError(f"only {len(samples)} accepted transitions: too few to split into training and validation")
    strata = samples.direction + "@" + samples.dwell_s.map("{:g}".format) if cfg.stratify else None
    if strata is not None:
        counts = strata.value_counts()
        n_val = int(round(cfg.val_fraction * len(samples)))
        if counts.min() < 2 or n_val < len(counts) or len(samples) - n_val < len(counts):
            raise StageError(f"cannot stratify {len(samples)} transitions over {len(counts)} direction × dwell groups "
                             f"(smallest has {counts.min()}); set split.stratify: false or record more transitions")
    train, val = train_test_split(samples, test_size=cfg.val_fraction, random_state=cfg.seed, stratify=strata)
    return train.sort_values("sample_id").reset_index(drop=True), val.sort_values("sample_id").reset_index(drop=True)


def split(params: Params) -> dict:
    material, cfg = params.bench.material, params.split
    path = PROCESSED_DIR / material / "denoise" / "segments.parquet"
    segments = read_checked_parquet(path, SEGMENT_COLUMNS, "run the denoise stage first", StageError).to_pandas()
    samples = make_samples(segments, cfg.points)
    train, val = split_samples(samples, cfg)
    with atomic_dir(PROCESSED_DIR / material / "dataset") as out:
        write_dataset(out / "train.parquet", train, cfg.points)
        write_dataset(out / "val.parquet", val, cfg.points)
    groups = lambda f: {k: int(v) for k, v in f.groupby(["direction", "dwell_s"]).size().items()}  # noqa: E731
    metrics = {"material": material, "points": cfg.points, "train": len(train), "val": len(val),
               "train_groups": {f"{d}@{w:g}s": n for (d, w), n in groups(train).items()},
               "val_groups": {f"{d}@{w:g}s": n for (d, w), n in groups(val).items()},
               "target_power_range_w": [float(samples.target_power_w.min()), float(samples.target_power_w.max())]}
    write_json(metrics_file(material, "split"), metrics)
    return metrics


def main(argv: list[str] | None = None) -> int:
    def body(params: Params, args: argparse.Namespace) -> None:
        m = split(params)
        print(f"split: {m['train']} training and {m['val']} validation trajectories of {m['points']} points")

    return run_stage("split", __doc__.split("\n")[0], body, argv)


if __name__ == "__main__":
    raise SystemExit(main())
