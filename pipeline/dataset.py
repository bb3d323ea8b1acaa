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
| ``fold`` | str | ``fit`` or ``inner`` (training rows: learned from, or the inner validation set that every model
  choice is made on), ``val`` (the held-out validation set, never used to choose anything) |
| ``r_start_ohm``, ``r_prev_start_ohm``, ``r_rest_ohm`` | float | the resistance the supply read just before this
  command, before the previous one, and at rest (it carries the temperature, the coil contact, nitinol's phase) |
| ``history_w``, ``history_s`` | list<float> | the holds before this command, most recent first (power W, seconds) |
| ``time_s`` | list<float64>[points] | from 0 to ``duration_s`` |
| ``displacement_mm`` | list<float64>[points] | the denoised trajectory at those times |
"""

from __future__ import annotations

from collections.abc import Sequence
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

CONTEXT_COLUMNS = ("sample_id", "session", "index", "dwell_s", "direction", "p_before_w", "p_from_w",
                   "prev_direction", "di_mm", "df_mm", "tau_s", "delay_s", "duration_s", "target_power_w", "fold",
                   "r_start_ohm", "r_prev_start_ohm", "r_rest_ohm", "history_w", "history_s")
FOLDS = ("fit", "inner", "val")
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
                     "duration_s": float(seg.duration_s), "target_power_w": float(seg.p_to_w), "fold": "fit",
                     "r_start_ohm": float(seg.r_start_ohm), "r_prev_start_ohm": float(seg.r_prev_start_ohm),
                     "r_rest_ohm": float(seg.r_rest_ohm),
                     "history_w": [float(v) for v in seg.history_w], "history_s": [float(v) for v in seg.history_s],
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

    def rows(self, mask: np.ndarray | pd.Series) -> Dataset:
        """The samples where ``mask`` holds."""
        keep = np.flatnonzero(np.asarray(mask, dtype=bool))
        return Dataset(self.inputs[keep], self.targets[keep], self.context.iloc[keep].reset_index(drop=True))

    def fold(self, *names: str) -> Dataset:
        """The samples of the named folds (``fit``, ``inner``, ``val``)."""
        return self.rows(self.context.fold.isin(names))

    def plus(self, other: Dataset) -> Dataset:
        """These samples, then ``other``'s (e.g. the fit rows and the inner ones: a model's whole training set)."""
        return Dataset(np.concatenate([self.inputs, other.inputs]), np.concatenate([self.targets, other.targets]),
                       pd.concat([self.context, other.context], ignore_index=True))

    @property
    def sample_ids(self) -> list[str]:
        return self.context.sample_id.tolist()

    @property
    def history_moves(self) -> int:
        """How many earlier holds each sample records (``history_w``)."""
        return len(self.context.history_w.iloc[0]) if len(self) else 0

    def matrix(self, inputs: Sequence[str] = ("paper",)) -> np.ndarray:
        """(n, features): the chosen kinds of input (:func:`pipeline.model.numpy_ensemble.move_inputs`)."""
        from pipeline.model.numpy_ensemble import move_inputs

        return move_inputs(list(inputs), self.context, self.inputs)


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
    unknown = sorted(set(context.fold) - set(FOLDS))
    if unknown:
        raise DatasetError(f"{path}: fold holds {unknown}; expected {list(FOLDS)}")
    targets = context["target_power_w"].to_numpy(dtype=float)
    return Dataset(np.stack([t, d], axis=-1) if n else np.empty((0, 0, 2)), targets, context)


def pair_key(samples: pd.DataFrame) -> pd.Series:
    """The (P_from, P_to) pair of each transition, as a string key (``"0.4>2.8"``)."""
    return samples.p_from_w.round(6).map("{:g}".format) + ">" + samples.target_power_w.round(6).map("{:g}".format)


def _split_groups(samples: pd.DataFrame, fraction: float, seed: int, stratify: bool,
                  what: str) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Whole (P_from, P_to) pairs to one side or the other: ``fraction`` of the pairs of each direction (when
    stratified) go to the second set."""
    pairs = pair_key(samples)
    rng = np.random.default_rng(seed)
    strata = samples.direction if stratify else pd.Series("all", index=samples.index)
    chosen: list[str] = []
    for stratum in sorted(strata.unique()):
        keys = np.array(sorted(pairs[strata == stratum].unique()))
        n = int(round(fraction * len(keys)))
        if len(keys) >= 2:
            n = min(max(n, 1), len(keys) - 1)
        elif stratify:
            raise DatasetError(f"only {len(keys)} {stratum} (P_from, P_to) pair(s): too few to hold out whole pairs "
                               f"for the {what} set (record more power levels, or set split.group: none)")
        chosen += rng.permutation(keys)[:n].tolist()
    second = pairs.isin(chosen)
    return samples[~second], samples[second]


def _split_transitions(samples: pd.DataFrame, fraction: float, seed: int, stratify: bool,
                       what: str) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The paper's split, by transition; stratified by direction × dwell when asked."""
    strata = samples.direction + "@" + samples.dwell_s.map("{:g}".format) if stratify else None
    if strata is not None:
        counts = strata.value_counts()
        n_second = int(round(fraction * len(samples)))
        if counts.min() < 2 or n_second < len(counts) or len(samples) - n_second < len(counts):
            raise DatasetError(f"cannot stratify {len(samples)} transitions over {len(counts)} direction × dwell "
                               f"groups for the {what} set (smallest has {counts.min()}); set split.stratify: false "
                               "or record more transitions")
    first, second = train_test_split(samples, test_size=fraction, random_state=seed, stratify=strata)
    return first, second


def split_samples(samples: pd.DataFrame, cfg: SplitSection) -> tuple[pd.DataFrame, pd.DataFrame]:
    """A deterministic, disjoint train/validation split, and the inner validation set within training (``fold``).

    ``cfg.group`` decides what is held out: whole (P_from, P_to) pairs (``pair``) or transitions (``none``).
    """
    if len(samples) < 4:
        raise DatasetError(f"only {len(samples)} accepted transitions: too few to split into training and validation")
    cut = _split_groups if cfg.group == "pair" else _split_transitions
    train, val = cut(samples, cfg.val_fraction, cfg.seed, cfg.stratify, "validation")
    train, val = train.copy(), val.copy()
    val["fold"] = "val"
    train["fold"] = "fit"
    if cfg.inner_fraction > 0:
        _, inner = cut(train, cfg.inner_fraction, cfg.seed + 1, cfg.stratify, "inner validation")
        train.loc[inner.index, "fold"] = "inner"
    if not (train.fold == "fit").any():
        raise DatasetError("the split leaves no transitions to train on; lower split.val_fraction or inner_fraction")
    return train.sort_values("sample_id").reset_index(drop=True), val.sort_values("sample_id").reset_index(drop=True)
