"""The network's dataset: each accepted transition as 100 uniformly spaced (time, displacement) points of its
denoised trajectory, with the power that produced it.

Parquet schema of ``train.parquet`` / ``val.parquet`` (one row per transition):

| column | type | meaning |
| --- | --- | --- |
| ``sample_id`` | str | ``<session>/<index>`` |
| ``session``, ``index`` | str, int | where the transition comes from |
| ``dwell_s`` | float | the session's excitation/relaxation time |
| ``direction`` | str | ``heating`` or ``cooling`` |
| ``p_from_w`` | float | power before the step |
| ``p_before_w``, ``prev_direction`` | float, str | the level before that, and the previous move's direction
  (``heating``, ``cooling``, or ``rest`` for a session's first transition): the branch the actuator is on |
| ``di_mm``, ``df_mm``, ``tau_s``, ``delay_s`` | float | the fitted trajectory (see :mod:`pipeline.fit`) |
| ``duration_s`` | float | the transition's duration (the time span of the 100 points) |
| ``target_power_w`` | float | the power that produced the trajectory (the network's target) |
| ``time_s`` | list<float64>[points] | from 0 to ``duration_s`` |
| ``displacement_mm`` | list<float64>[points] | the denoised trajectory at those times |
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
from sklearn.model_selection import train_test_split

from pipeline.config import SplitSection
from pipeline.errors import PipelineError
from pipeline.fit import exponential
from pipeline.io import read_checked_parquet

CONTEXT_COLUMNS = ("sample_id", "session", "index", "dwell_s", "direction", "p_before_w", "p_from_w", "prev_direction",
                   "di_mm", "df_mm", "tau_s",
                   "delay_s", "duration_s", "target_power_w")
DATASET_COLUMNS = CONTEXT_COLUMNS + ("time_s", "displacement_mm")


class DatasetError(PipelineError):
    """A dataset file does not follow the schema above."""


def trajectory(di: float, df: float, tau: float, duration: float, points: int,
               delay: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """``points`` uniformly spaced times over ``duration`` and the model trajectory at them."""
    t = np.linspace(0.0, duration, points)
    return t, exponential(t, di, df, tau, delay)


def make_samples(segments: pd.DataFrame, points: int) -> pd.DataFrame:
    """Dataset rows from the accepted rows of ``segments.parquet``."""
    ok = segments[segments.status == "ok"]
    rows = []
    for seg in ok.itertuples(index=False):
        t, d = trajectory(seg.di_mm, seg.df_mm, seg.tau_s, seg.duration_s, points, seg.delay_s)
        rows.append({"sample_id": f"{seg.session}/{seg.index}", "session": seg.session, "index": int(seg.index),
                     "dwell_s": float(seg.dwell_s), "direction": seg.direction,
                     "p_before_w": float(seg.p_before_w), "p_from_w": float(seg.p_from_w),
                     "prev_direction": seg.prev_direction,
                     "di_mm": float(seg.di_mm), "df_mm": float(seg.df_mm), "tau_s": float(seg.tau_s),
                     "delay_s": float(seg.delay_s),
                     "duration_s": float(seg.duration_s), "target_power_w": float(seg.p_to_w),
                     "time_s": t, "displacement_mm": d})
    return pd.DataFrame(rows, columns=list(DATASET_COLUMNS))


def write_dataset(path: Path, samples: pd.DataFrame, points: int) -> None:
    """Write with fixed-size list columns (pyarrow), so readers know the trajectory length from the schema."""
    arrays = {c: pa.array(samples[c].tolist()) for c in CONTEXT_COLUMNS}
    for c in ("time_s", "displacement_mm"):
        flat = np.concatenate(samples[c].to_numpy()) if len(samples) else np.empty(0)
        arrays[c] = pa.FixedSizeListArray.from_arrays(pa.array(flat, pa.float64()), points)
    table = pa.table(arrays)
    pq.write_table(table, path)


@dataclass(frozen=True)
class Dataset:
    """``inputs``: (n, points, 2) time/displacement; ``targets``: (n,) power in W; ``context``: the other columns."""

    inputs: np.ndarray
    targets: np.ndarray
    context: pd.DataFrame

    def __len__(self) -> int:
        return len(self.targets)


def read_dataset(path: str | Path) -> Dataset:
    """Read and validate a dataset file (schema in the module docstring)."""
    table = read_checked_parquet(path, DATASET_COLUMNS, "run the split stage", DatasetError)
    n = table.num_rows
    try:
        t = np.asarray(table["time_s"].combine_chunks().flatten(), dtype=float).reshape(n, -1) \
            if n else np.empty((0, 0))
        d = np.asarray(table["displacement_mm"].combine_chunks().flatten(), dtype=float).reshape(n, -1) \
            if n else np.empty((0, 0))
    except (ValueError, pa.ArrowInvalid) as exc:
        raise DatasetError(f"{path}: time_s and displacement_mm must be equal-length lists of numbers ({exc})") from exc
    if t.shape != d.shape:
        raise DatasetError(f"{path}: time_s and displacement_mm have different lengths")
    context = table.select(list(CONTEXT_COLUMNS)).to_pandas()
    targets = context["target_power_w"].to_numpy(dtype=float)
    return Dataset(np.stack([t, d], axis=-1) if n else np.empty((0, 0, 2)), targets, context)


def split_samples(samples: pd.DataFrame, cfg: SplitSection) -> tuple[pd.DataFrame, pd.DataFrame]:
    """A deterministic, disjoint train/validation split; stratified by direction × dwell when asked."""
    if len(samples) < 4:
        raise DatasetError(f"only {len(samples)} accepted transitions: too few to split into training and validation")
    strata = samples.direction + "@" + samples.dwell_s.map("{:g}".format) if cfg.stratify else None
    if strata is not None:
        counts = strata.value_counts()
        n_val = int(round(cfg.val_fraction * len(samples)))
        if counts.min() < 2 or n_val < len(counts) or len(samples) - n_val < len(counts):
            raise DatasetError(f"cannot stratify {len(samples)} transitions over {len(counts)} direction × dwell "
                               f"groups (smallest has {counts.min()}); set split.stratify: false or record more "
                               "transitions")
    train, val = train_test_split(samples, test_size=cfg.val_fraction, random_state=cfg.seed, stratify=strata)
    return train.sort_values("sample_id").reset_index(drop=True), val.sort_values("sample_id").reset_index(drop=True)
