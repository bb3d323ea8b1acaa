"""Is the branch-aware baseline as sturdy as its data allow? Its curves (``numpy_ensemble.steady_curve``: the end
points Df averaged per power level, made non-decreasing by a running maximum) against the least-squares monotone fit
of the same moves, a count-weighted isotonic regression (scikit-learn's ``IsotonicRegression`` on the per-level means,
each weighed by its number of moves: a one-move level pulls as one move does, not as a level does).

Scored where neither saw the move (never the held-out moves or the bench, so nothing here is chosen on what judges):
every training pair's moves inverted on the curves of every other pair (leave one pair out, as
``training.fallback_error_w``), in W and to first order in mm (the power error × the training data's dD/dP), with
the paired difference over those moves (BCa 95 %). The held-out validation moves are reported beside them, for
reference only.

Run: ``.venv/bin/python benchmarks/branch_curves.py [--root WORKSPACE] [--material nylon nitinol]``.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
from _common import machine, save
from sklearn.isotonic import IsotonicRegression

from pipeline.control.statistics import paired_difference_ci
from pipeline.dataset import pair_key, read_dataset
from pipeline.model.numpy_ensemble import branch_curves, branch_power, steady_curve
from pipeline.model.sensitivity import Sensitivity

REPO = Path(__file__).resolve().parents[1]
Curve = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


def isotonic_curve(power_w: np.ndarray, df_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The least-squares non-decreasing fit of Df on the power levels, each level weighed by its moves."""
    levels, index = np.unique(np.round(np.asarray(power_w, float), 6), return_inverse=True)
    n = np.bincount(index)
    mean = np.bincount(index, weights=np.asarray(df_mm, float)) / n
    return levels, IsotonicRegression().fit(levels, mean, sample_weight=n).predict(levels)


def curves(context: pd.DataFrame, curve: Curve) -> dict[str, np.ndarray] | None:
    """The heating and cooling curves of ``context``'s moves, each made by ``curve``; None when a direction has
    none."""
    try:
        return branch_curves(context.direction, context.target_power_w, context.df_mm, curve)
    except ValueError:
        return None


def left_out_power(context: pd.DataFrame, curve: Curve) -> np.ndarray:
    """Every move's power from the curves of the other pairs (NaN where leaving its pair out empties a direction)."""
    pairs = pair_key(context).to_numpy()
    out = np.full(len(context), np.nan)
    for pair in np.unique(pairs):
        own = pairs == pair
        fitted = curves(context[~own], curve)
        if fitted is not None:
            out[own] = branch_power(fitted, context.di_mm.to_numpy(float)[own], context.df_mm.to_numpy(float)[own])
    return out


def compare(train: pd.DataFrame, val: pd.DataFrame, sens: Sensitivity, seed: int) -> dict:
    ways: dict[str, Curve] = {"running_max": steady_curve, "count_weighted_isotonic": isotonic_curve}
    target = train.target_power_w.to_numpy(float)
    left = {name: left_out_power(train, way) for name, way in ways.items()}
    keep = np.all([np.isfinite(p) for p in left.values()], axis=0)
    mm = {name: sens.errors_mm(p[keep], target[keep]) for name, p in left.items()}
    diff = paired_difference_ci(mm["running_max"], mm["count_weighted_isotonic"], seed=seed)
    out: dict = {"left_out_moves": int(keep.sum()), "paired_running_max_minus_isotonic_mm":
                 {"diff": round(diff.value, 5), "ci": diff.as_list()}}
    for name, way in ways.items():
        fitted = curves(train, way)
        assert fitted is not None
        val_p = branch_power(fitted, val.di_mm.to_numpy(float), val.df_mm.to_numpy(float))
        val_target = val.target_power_w.to_numpy(float)
        out[name] = {"left_out_rmse_w": round(float(np.sqrt(np.mean((left[name][keep] - target[keep]) ** 2))), 5),
                     "left_out_rmse_mm_first_order": round(float(np.sqrt(np.mean(mm[name] ** 2))), 5),
                     "val_rmse_mm_first_order (reference only)": round(sens.rmse_mm(val_p, val_target), 5)}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", type=Path, default=REPO, help="a workspace whose split stage has run")
    ap.add_argument("--material", nargs="+", default=["nylon", "nitinol"])
    args = ap.parse_args()
    result: dict = {"machine": machine(), "root": str(args.root), "materials": {}}
    for i, material in enumerate(args.material):
        folder = args.root / "data/processed" / material / "dataset"
        train, val = read_dataset(folder / "train.parquet"), read_dataset(folder / "val.parquet")
        result["materials"][material] = row = compare(train.context, val.context, Sensitivity.from_dataset(train), i)
        print(f"{material}: leave one pair out over {row['left_out_moves']} moves, first-order mm: running max "
              f"{row['running_max']['left_out_rmse_mm_first_order']}, count-weighted isotonic "
              f"{row['count_weighted_isotonic']['left_out_rmse_mm_first_order']} (paired "
              f"{row['paired_running_max_minus_isotonic_mm']['diff']:+} "
              f"{row['paired_running_max_minus_isotonic_mm']['ci']})")
    print(f"→ {save('branch_curves', result)}")


if __name__ == "__main__":
    main()
