"""A learning curve of transfer, not one point: fine-tuned against from-scratch ensembles at several data fractions
and subset seeds, every curve point's members trained together in one vectorized model.

A curve point is (fraction, seed): a seeded share of the new material's training transitions
(:func:`subset_mask`, the same draw the finetune stage makes). All points' members sit in one stacked ensemble,
exactly as the members of one ensemble already do: a member's bootstrap counts are zero outside its point's subset,
and its early stopping sees only its point's inner rows (per-member inner weights). The members never interact
(the loss is a sum of per-member losses, Adam is elementwise, each member's L2 touches only its own kernels), so
the stack trains each point as if alone, for the cost of one model (a test checks it against separately trained
ensembles).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.dataset import Dataset


@dataclass(frozen=True)
class CurvePoint:
    fraction: float
    seed: int


def subset_mask(data: Dataset, fraction: float, seed: int) -> np.ndarray:
    """A seeded share of the transitions, in the same heating/cooling proportions as the whole set (bool mask)."""
    rng = np.random.default_rng(seed)
    keep: list[int] = []
    for _, idx in sorted(data.context.groupby("direction").indices.items()):
        n = max(1, int(round(fraction * len(idx))))
        keep.extend(rng.choice(idx, n, replace=False).tolist())
    chosen = np.zeros(len(data), dtype=bool)
    chosen[np.asarray(keep, dtype=int)] = True
    return chosen


@dataclass
class Stack:
    """The stacked members' data: bootstrap counts on the fit rows and inner weights, (rows, points × members)."""

    points: list[CurvePoint]
    members: int
    counts: np.ndarray
    inner_weights: np.ndarray

    def columns(self, k: int) -> slice:
        """The members of point ``k``."""
        return slice(k * self.members, (k + 1) * self.members)


def stack(train: Dataset, points: list[CurvePoint], members: int, seed: int,
          row_weights: Any = None) -> Stack:
    """Counts and inner weights for every point's members over ``train`` (fit and inner rows together).

    ``row_weights(subset) -> weights`` (one per row of the point's subset, in its order) weighs each point's rows,
    e.g. the displacement loss from that point's own data; by default every row weighs 1.
    """
    is_fit = (train.context.fold == "fit").to_numpy()
    fit_rows, inner_rows = np.flatnonzero(is_fit), np.flatnonzero(~is_fit)
    counts = np.zeros((len(fit_rows), len(points) * members))
    inner = np.zeros((len(inner_rows), len(points) * members))
    seeds = np.random.SeedSequence(seed)
    for k, (point, child) in enumerate(zip(points, seeds.spawn(len(points)))):
        mask = subset_mask(train, point.fraction, point.seed)
        weights = np.ones(int(mask.sum())) if row_weights is None else np.asarray(row_weights(train.rows(mask)))
        own_fit = is_fit[mask]  # which of the subset's rows are fit rows (the subset keeps the original order)
        mine = np.flatnonzero(mask[fit_rows])  # the subset's fit rows, as positions among all fit rows
        for m, draw in enumerate(child.spawn(members)):
            col = np.zeros(len(fit_rows))
            if len(mine):
                np.add.at(col, mine[np.random.default_rng(draw).integers(0, len(mine), len(mine))], 1.0)
                col[mine] *= weights[own_fit]
            counts[:, k * members + m] = col
        in_inner = np.zeros(len(inner_rows))
        in_inner[np.flatnonzero(mask[inner_rows])] = weights[~own_fit]
        inner[:, k * members:(k + 1) * members] = in_inner[:, None]
    return Stack(points, members, counts, inner)


def tile_members(arrays: dict[str, np.ndarray], members: int, copies: int) -> dict[str, np.ndarray]:
    """The first ``members`` members of an ensemble's arrays, repeated ``copies`` times along the member axis: every
    curve point's fine-tuning starts from the same source members."""
    out = dict(arrays)
    for key, value in arrays.items():
        if key.startswith(("kernel_", "bias_")):
            out[key] = np.concatenate([np.asarray(value)[:members]] * copies, axis=0)
    return out


def point_metrics(members_val: np.ndarray, targets: np.ndarray, slope_mm_per_w: np.ndarray, st: Stack,
                  confidence: float, resamples: int, seed: int) -> list[dict]:
    """Per point: the validation RMSE of its ensemble mean (W, and first-order mm with the full data's dD/dP),
    each with a bootstrap CI over the validation moves."""
    from scipy.stats import bootstrap

    rows = []
    for k, point in enumerate(st.points):
        mean = members_val[:, st.columns(k)].mean(axis=1)
        err_w = mean - targets
        err_mm = slope_mm_per_w * err_w
        out: dict[str, Any] = {"fraction": point.fraction, "seed": point.seed}
        for name, err in (("val_rmse_w", err_w), ("val_rmse_mm_first_order", err_mm)):
            ci = bootstrap((err**2,), lambda x, axis: np.sqrt(np.mean(x, axis=axis)), confidence_level=confidence,
                           n_resamples=resamples, method="percentile", random_state=seed + k)
            out[name] = round(float(np.sqrt(np.mean(err**2))), 6)
            out[f"{name}_ci"] = [round(float(ci.confidence_interval.low), 6),
                                 round(float(ci.confidence_interval.high), 6)]
        rows.append(out)
    return rows


def paired_by_fraction(fine_val: np.ndarray, scratch_val: np.ndarray, targets: np.ndarray, fine: Stack,
                       scratch: Stack, confidence: float, resamples: int, seed: int) -> list[dict]:
    """Per fraction: scratch − fine-tuned validation RMSE (W), averaged over the fraction's seeds, with a paired
    bootstrap CI over the validation moves (positive: fine-tuning is better)."""
    from scipy.stats import bootstrap

    out = []
    for fraction in sorted({p.fraction for p in fine.points}):
        ks = [k for k, p in enumerate(fine.points) if p.fraction == fraction]
        f_sq = np.stack([(fine_val[:, fine.columns(k)].mean(axis=1) - targets) ** 2 for k in ks])
        s_sq = np.stack([(scratch_val[:, scratch.columns(k)].mean(axis=1) - targets) ** 2 for k in ks])

        def gap(fs: np.ndarray, ss: np.ndarray, axis: int = -1) -> np.ndarray:
            return np.mean(np.sqrt(np.mean(ss, axis=axis)) - np.sqrt(np.mean(fs, axis=axis)), axis=0)

        ci = bootstrap((f_sq, s_sq), gap, paired=True, vectorized=True, axis=-1, confidence_level=confidence,
                       n_resamples=resamples, method="percentile", random_state=seed)
        out.append({"fraction": fraction, "seeds": len(ks),
                    "scratch_minus_finetune_w": round(float(gap(f_sq, s_sq)), 6),
                    "ci_w": [round(float(ci.confidence_interval.low), 6),
                             round(float(ci.confidence_interval.high), 6)]})
    return out
