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
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.dataset import Dataset
from pipeline.model.numpy_ensemble import MEMBER_ARRAYS, take_members

if TYPE_CHECKING:
    from pipeline.model.training import Metric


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
    fit_subsets: np.ndarray  # (fit rows, points) bool: which fit rows are in each point's subset

    def columns(self, k: int) -> slice:
        """The members of point ``k``."""
        return slice(k * self.members, (k + 1) * self.members)


def stack(train: Dataset, points: list[CurvePoint], members: int, seed: int,
          row_weights: Any = None, units: np.ndarray | None = None) -> Stack:
    """Counts and inner weights for every point's members over ``train`` (fit and inner rows together).

    ``row_weights(subset) -> weights`` (one per row of the point's subset, in its order) weighs each point's rows,
    e.g. the displacement loss from that point's own data; by default every row weighs 1. ``units`` (one label per
    row of ``train``, e.g. :func:`pipeline.model.training.bootstrap_units`) makes every member resample whole units
    of its point's fit rows, as :func:`pipeline.model.ensemble.bootstrap_counts` does; by default single rows.
    """
    from pipeline.model.ensemble import bootstrap_counts

    is_fit = (train.context.fold == "fit").to_numpy()
    fit_rows, inner_rows = np.flatnonzero(is_fit), np.flatnonzero(~is_fit)
    counts = np.zeros((len(fit_rows), len(points) * members))
    inner = np.zeros((len(inner_rows), len(points) * members))
    subsets = np.zeros((len(fit_rows), len(points)), dtype=bool)
    seeds = np.random.SeedSequence(seed)
    for k, (point, child) in enumerate(zip(points, seeds.spawn(len(points)))):
        mask = subset_mask(train, point.fraction, point.seed)
        weights = np.ones(int(mask.sum())) if row_weights is None else np.asarray(row_weights(train.rows(mask)))
        own_fit = is_fit[mask]  # which of the subset's rows are fit rows (the subset keeps the original order)
        mine = np.flatnonzero(mask[fit_rows])  # the subset's fit rows, as positions among all fit rows
        subsets[mine, k] = True
        for m, draw in enumerate(child.spawn(members)):
            col = np.zeros(len(fit_rows))
            if len(mine):
                col[mine] = bootstrap_counts(len(mine), 1, [draw], None if units is None else
                                             units[fit_rows[mine]])[:, 0] * weights[own_fit]
            counts[:, k * members + m] = col
        in_inner = np.zeros(len(inner_rows))
        in_inner[np.flatnonzero(mask[inner_rows])] = weights[~own_fit]
        inner[:, k * members:(k + 1) * members] = in_inner[:, None]
    return Stack(points, members, counts, inner, subsets)


def tile_members(arrays: dict[str, np.ndarray], members: int, copies: int) -> dict[str, np.ndarray]:
    """The first ``members`` members of an ensemble's arrays, repeated ``copies`` times along the member axis: every
    curve point's fine-tuning starts from the same source members."""
    out = dict(arrays)
    for key, value in arrays.items():
        if key.startswith(MEMBER_ARRAYS):
            out[key] = np.concatenate([np.asarray(value)[:members]] * copies, axis=0)
    return out


def selection_scores(st: Stack, members_inner: dict[str, np.ndarray | None], inner_targets: np.ndarray,
                     score: Metric,
                     members_fit: dict[str, np.ndarray] | None = None,
                     fit_targets: np.ndarray | None = None, inner_heating: np.ndarray | None = None,
                     fit_heating: np.ndarray | None = None) -> tuple[dict[float, dict[str, float]], dict[float, int]]:
    """Per fraction and strategy: ``score(predicted, targets, heating)`` on the moves no judging member saw (with
    ``inner_heating`` and ``fit_heating``, whether each inner and fit row heats; None: unknown), pooled over the
    fraction's seeds, as the deployed candidate is chosen (:func:`pipeline.model.training.selection_moves`): every
    point's inner moves (those its members' early stopping saw: ``st.inner_weights`` > 0; the point's ensemble mean)
    and, with ``members_fit``, every fit row of the point's subset that one of its members left out (the mean of
    those members; with a pair bootstrap such a member saw none of the row's pair). A 2-member point has few inner
    moves, so the out-of-bag ones carry most of the choice. NaN where a fraction has no such move.

    ``members_inner`` / ``members_fit``: each strategy's (inner / fit rows, points × members) powers (None without an
    inner set); every strategy trains on the same ``st``, so all are scored on the same moves. Also returns each
    fraction's number of moves scored."""
    from pipeline.model.training import out_of_bag_means

    scores: dict[float, dict[str, float]] = {}
    moves: dict[float, int] = {}
    for fraction in sorted({p.fraction for p in st.points}):
        ks = [k for k, p in enumerate(st.points) if p.fraction == fraction]
        inner = [st.inner_weights[:, k * st.members] > 0 for k in ks]
        truth = [inner_targets[m] for m in inner]
        heats = [inner_heating[m] for m in inner] if inner_heating is not None else None
        left_out: list[np.ndarray] = []  # each point's fit rows of its own subset that one of its members left out
        if members_fit is not None and fit_targets is not None:
            for k in ks:
                rows = np.flatnonzero(st.fit_subsets[:, k])
                left_out.append(rows[(st.counts[rows][:, st.columns(k)] == 0).any(axis=1)])
                truth.append(fit_targets[left_out[-1]])
                if heats is not None and fit_heating is not None:
                    heats.append(fit_heating[left_out[-1]])
        moves[fraction] = sum(len(t) for t in truth)
        scores[fraction] = {}
        for strategy, powers in members_inner.items():
            predicted = [] if powers is None else [powers[m, st.columns(k)].mean(axis=1) for k, m in zip(ks, inner)]
            if members_fit is not None:
                predicted += [out_of_bag_means(members_fit[strategy][rows][:, st.columns(k)],
                                               st.counts[rows][:, st.columns(k)], min_members=1)[1]
                              for k, rows in zip(ks, left_out)]
            values = np.concatenate(predicted) if predicted else np.zeros(0)
            heating = np.concatenate(heats) if heats is not None and len(heats) == len(truth) else None
            scores[fraction][strategy] = float(score(values, np.concatenate(truth), heating)) \
                if moves[fraction] and len(values) == moves[fraction] else float("nan")
    return scores, moves


def choose_by_fraction(scores: dict[float, dict[str, float]], default: str) -> dict[float, str]:
    """Each fraction's strategy of lowest score (ties: the first listed); ``default`` where none is finite."""
    chosen = {}
    for fraction, by_strategy in scores.items():
        finite = {s: v for s, v in by_strategy.items() if np.isfinite(v)}
        chosen[fraction] = min(finite, key=lambda s: round(finite[s], 12)) if finite else default
    return chosen


def compose_val(st: Stack, chosen: dict[float, str], members_val: dict[str, np.ndarray]) -> np.ndarray:
    """One arm's validation powers out of several stacks trained on the same :class:`Stack`: point ``k``'s members'
    columns from the option chosen at its fraction."""
    val = np.array(next(iter(members_val.values())))
    for k, point in enumerate(st.points):
        cols = st.columns(k)
        val[:, cols] = members_val[chosen[point.fraction]][:, cols]
    return val


def compose(st: Stack, chosen: dict[float, str], members_val: dict[str, np.ndarray],
            arrays: dict[str, dict[str, np.ndarray]]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """One arm out of several stacks trained on the same :class:`Stack`: point ``k``'s members (their validation
    powers, :func:`compose_val`, and weights) from the strategy chosen at its fraction; the shared arrays (the
    scaling) are the first's, so the stacks must share their scaling (stacks of different priors do not: take each
    point's arrays from its own, :func:`point_arrays`)."""
    first = next(iter(arrays.values()))
    out = {key: np.array(value) for key, value in first.items()}
    for k, point in enumerate(st.points):
        strategy, cols = chosen[point.fraction], st.columns(k)
        for key in out:
            if key.startswith(MEMBER_ARRAYS):
                out[key][cols] = np.asarray(arrays[strategy][key])[cols]
    return compose_val(st, chosen, members_val), out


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
    out = []
    for fraction in sorted({p.fraction for p in fine.points}):
        ks = [k for k, p in enumerate(fine.points) if p.fraction == fraction]
        f_sq = np.stack([(fine_val[:, fine.columns(k)].mean(axis=1) - targets) ** 2 for k in ks])
        s_sq = np.stack([(scratch_val[:, scratch.columns(k)].mean(axis=1) - targets) ** 2 for k in ks])
        value, low, high = paired_gap(f_sq, s_sq, confidence, resamples, seed)
        out.append({"fraction": fraction, "seeds": len(ks), "scratch_minus_finetune_w": round(value, 6),
                    "ci_w": [round(low, 6), round(high, 6)]})
    return out


def _seed_mean_gap(fine_sq: np.ndarray, scratch_sq: np.ndarray, axis: int = -1) -> np.ndarray:
    """RMSE(scratch) − RMSE(fine-tuned) per seed (rows), averaged over the seeds."""
    return np.mean(np.sqrt(np.mean(scratch_sq, axis=axis)) - np.sqrt(np.mean(fine_sq, axis=axis)), axis=0)


def paired_gap(fine_sq: np.ndarray, scratch_sq: np.ndarray, confidence: float, resamples: int,
               seed: int) -> tuple[float, float, float]:
    """The seeds' mean of RMSE(scratch) − RMSE(fine-tuned) from squared errors (seeds, cases), and its paired
    percentile-bootstrap CI, the cases (validation moves, bench targets) resampled together for every seed and arm
    (a degenerate interval with fewer than three cases or no difference)."""
    from scipy.stats import bootstrap

    value = float(_seed_mean_gap(fine_sq, scratch_sq))
    if fine_sq.shape[-1] < 3 or np.ptp(fine_sq - scratch_sq) == 0:
        return value, value, value
    res = bootstrap((fine_sq, scratch_sq), _seed_mean_gap, paired=True, vectorized=True, axis=-1,
                    confidence_level=confidence, n_resamples=resamples, method="percentile", random_state=seed)
    return value, float(res.confidence_interval.low), float(res.confidence_interval.high)


# ------------------------------------------------------------------------------------------------ on the bench

#: ``models/<material>/curve/``: every curve point's ensemble, so the evaluate stage can run it on the bench
CURVE_DIR, CURVE_INDEX = "curve", "index.json"


def point_name(arm: str, point: CurvePoint) -> str:
    """A curve point's ensemble's name: ``finetune:0.25:7``."""
    return f"{arm}:{point.fraction:g}:{point.seed}"


def point_arrays(stacked: dict[str, np.ndarray], k: int, members: int,
                 curves: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Point ``k``'s ensemble out of a stack's arrays: its members' weights, the shared scaling and the prior's
    curves fitted on its own subset (``curves``; the stack trained with them as per-member offsets). The stack is
    not calibrated (its spread is the members' raw one)."""
    out = take_members({key: value for key, value in stacked.items() if key != "std_scale"},
                       slice(k * members, (k + 1) * members))
    out.update(curves)
    return out


def save_points(folder: Any, arms: dict[str, tuple[Stack, list[dict[str, np.ndarray]]]]) -> list[dict]:
    """Write every arm's point ensembles (``<arm>-<fraction>-<seed>.npz``; each arm's list holds point ``k``'s
    arrays, :func:`point_arrays`) and an index of them into ``folder``. Returns the index."""
    import json
    from pathlib import Path

    folder = Path(folder)
    index = []
    for arm, (st, per_point) in arms.items():
        if len(per_point) != len(st.points):
            raise ValueError(f"the {arm} arm has {len(per_point)} ensembles for {len(st.points)} points")
        for k, point in enumerate(st.points):
            file = f"{arm}-{point.fraction:g}-{point.seed}.npz"
            np.savez(folder / file, allow_pickle=False, **per_point[k])
            index.append({"name": point_name(arm, point), "arm": arm, "fraction": point.fraction,
                          "seed": point.seed, "file": file})
    (folder / CURVE_INDEX).write_text(json.dumps(index, indent=2) + "\n")
    return index


def load_points(folder: Any) -> list[dict]:
    """The index of a model folder's curve ensembles, each entry with its ``arrays`` loaded (empty without one)."""
    import json
    from pathlib import Path

    folder = Path(folder) / CURVE_DIR
    if not (folder / CURVE_INDEX).is_file():
        return []
    index = json.loads((folder / CURVE_INDEX).read_text())
    for entry in index:
        with np.load(folder / entry["file"]) as npz:
            entry["arrays"] = {key: npz[key] for key in npz.files}
    return index


def bench_points(errors: dict[str, np.ndarray], index: list[dict], confidence: float, resamples: int,
                 fraction: float | None = None, seed: int = 0) -> dict:
    """The curve on the bench: every point's RMSE over the targets it ran (mm, with its CI), and per fraction the
    scratch − fine-tuned difference, averaged over the seeds, with a paired bootstrap CI over the targets (positive:
    fine-tuning is better), and fine-tuned at ``fraction`` (the deployed model's data fraction) against from scratch
    on all the data. ``errors[name]`` holds point ``name``'s per-target errors, every point on the same targets in
    the same order."""
    from pipeline.control.statistics import score_ci

    points: dict[str, list[dict]] = {}
    for i, entry in enumerate(index):
        ci = score_ci(errors[entry["name"]], confidence, resamples, seed=seed + i)
        points.setdefault(entry["arm"], []).append({"fraction": entry["fraction"], "seed": entry["seed"],
                                                    "bench_rmse_mm": round(ci.value, 5),
                                                    "bench_rmse_mm_ci": ci.as_list()})

    def squared(arm: str, fraction: float) -> np.ndarray | None:
        rows = [errors[e["name"]] ** 2 for e in index if e["arm"] == arm and abs(e["fraction"] - fraction) < 1e-9]
        return np.stack(rows) if rows else None

    def compared(fine_sq: np.ndarray, scratch_sq: np.ndarray) -> dict:
        value, low, high = paired_gap(fine_sq, scratch_sq, confidence, resamples, seed)
        return {"seeds": len(fine_sq), "targets": int(fine_sq.shape[-1]), "scratch_minus_finetune_mm": round(value, 5),
                "ci_mm": [round(low, 5), round(high, 5)]}

    paired = []
    for at in sorted({e["fraction"] for e in index}):
        f_sq, s_sq = squared("finetune", at), squared("scratch", at)
        if f_sq is not None and s_sq is not None and len(f_sq) == len(s_sq):
            paired.append({"fraction": at, **compared(f_sq, s_sq)})
    out: dict[str, Any] = {"points": points, "paired": paired}
    few, full = (squared("finetune", fraction) if fraction is not None else None), squared("scratch", 1.0)
    if few is not None and full is not None and len(few) == len(full):
        # the transfer goal on the bench: fine-tuned on the data fraction against from scratch on all the data
        out["finetune_fraction_vs_scratch_all"] = {"fraction": fraction, **compared(few, full)}
    return out
