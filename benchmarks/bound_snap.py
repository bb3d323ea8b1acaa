"""Can the selection moves choose an output rule such as "saturate at the supply's bounds"? Measured, not a speed test.

The floor-ratio diagnosis (benchmarks/floor_regimes.py) found that where the oracle sits at the highest trained
power, the saturating baselines beat the ensemble, which asks a little less than the top level. The obvious rule, a
power within m of a bound becomes the bound, could only be chosen on the moves every model choice is made on: the
inner moves and the out-of-bag fit moves (``training.selection_moves``, what the stack weight is chosen on). This
script trains the configured ensemble once (``params.yaml: train`` on the split's fit rows) and rescores those moves'
(stacked) powers under each rule, against what the runner sends without one (the power clamped to [0, P_max]):

- ``snap``: a power within m of 0 W or of P_max becomes that bound (each bound alone, and both);
- ``round``: a power within m of any trained level becomes that level. It has no physical ground between the bounds
  and is here as the control: the selection moves' targets *are* the trained levels (the recording protocol's power
  grid), so any rule that pulls powers toward the levels scores well on them, whether or not it would help on a
  continuous target (the evaluation's, or a user's). If ``round`` gains as much as ``snap``, these moves cannot
  tell a rule that helps from the grid they were recorded on, and the rule is not chosen on them.

Each rule against the clamp, paired BCa 95 % over the moves, first-order mm (power errors × the training data's
dD/dP). The held-out validation and the evaluation's targets play no part. Needs the split stage's output.
Writes ``benchmarks/results/bound_snap-<material>.json``.

Run: ``.venv/bin/python benchmarks/bound_snap.py [--root .] [--material nylon] [--margins 0.05 0.1 0.15 0.2]``
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from _common import machine, save

from pipeline.config import load_params
from pipeline.control.statistics import paired_difference_ci
from pipeline.model import training
from pipeline.paths import MaterialPaths

REPO = Path(__file__).resolve().parents[1]


def snapped(power: np.ndarray, grid: np.ndarray, margin: float, bounds: np.ndarray) -> np.ndarray:
    """``power`` with every value within ``margin`` of a point of ``grid`` moved onto the nearest one, then clamped to
    ``bounds`` (what the runner sends)."""
    nearest = grid[np.argmin(np.abs(power[:, None] - grid[None, :]), axis=1)]
    moved = np.where(np.abs(power - nearest) <= margin, nearest, power)
    return np.clip(moved, bounds[0], bounds[1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--root", type=Path, default=REPO, help="the workspace whose split output is used")
    ap.add_argument("--material", default="nylon")
    ap.add_argument("--margins", type=float, nargs="+", default=[0.05, 0.1, 0.15, 0.2], help="m (W)")
    args = ap.parse_args()
    cfg = load_params(args.root / "params.yaml", material=args.material).train
    train_set, val_set = training.load_datasets(MaterialPaths(args.material, args.root).dataset)
    fit_set, inner_set = train_set.fold("fit"), train_set.fold("inner")
    training.check_datasets(fit_set, val_set, cfg.members, cfg.inputs)
    training.setup_tensorflow(cfg)
    members = training.draw_members(cfg, fit_set, cfg.seed)
    started = time.perf_counter()
    fitted = training.fit(training.fresh_model(cfg, fit_set, members.l2, cfg.seed), fit_set, val_set, members.counts,
                          cfg, cfg.epochs, cfg.learning_rate, "train", True, inner=inner_set)
    power, target, heating = fitted.selection_power_w, fitted.selection_target_w, fitted.selection_heating
    if not len(target):
        raise SystemExit("no selection moves (no inner rows and no pair bootstrap): nothing to score")
    sens = training.sensitivity(cfg, fit_set)
    levels = np.unique(np.round(fit_set.targets, 6))
    bounds = np.array([levels.min(), levels.max()])

    clamped = np.clip(power, bounds[0], bounds[1])
    clamp = sens.errors_mm(clamped, target, heating)
    rows: list[dict] = [{"rule": "none (the ensemble's own power, unclamped: what the stack weight is scored on)",
                         "rmse_mm": round(sens.rmse_mm(power, target, heating), 5)},
                        {"rule": "clamp (the reference: what the runner sends)",
                         "rmse_mm": round(float(np.sqrt(np.mean(clamp ** 2))), 5)}]
    for m in args.margins:
        for name, grid in (("snap to 0 W", bounds[:1]), (f"snap to {bounds[1]:g} W", bounds[1:]),
                           ("snap to both bounds", bounds), ("round to the nearest trained level", levels)):
            sent = snapped(power, grid, m, bounds)
            e = sens.errors_mm(sent, target, heating)
            diff = paired_difference_ci(clamp, e, 0.95, 9999, seed=1)  # positive: the rule is better
            rows.append({"rule": name, "margin_w": m, "moved": int(np.sum(~np.isclose(sent, clamped))),
                         "rmse_mm": round(float(np.sqrt(np.mean(e ** 2))), 5),
                         "clamp_minus_rule_mm": [round(diff.value, 5), round(diff.low, 5), round(diff.high, 5)]})
            print(f"{name:36s} m {m:4.2f} W: moves {rows[-1]['moved']:3d}, {rows[-1]['rmse_mm']:.4f} mm, clamp − rule "
                  f"{diff.value:+.4f} [{diff.low:+.4f}, {diff.high:+.4f}]", flush=True)
    top = np.isclose(target, bounds[1])
    result = {"benchmark": "bound_snap", "machine": machine(), "material": args.material,
              "command": f"python benchmarks/bound_snap.py --material {args.material} --margins "
                         + " ".join(f"{m:g}" for m in args.margins),
              "selection_moves": int(len(target)), "levels_w": levels.tolist(),
              "moves_at_the_top_level": int(top.sum()),
              "mean_power_below_the_top_level_there_w": round(float(np.mean(bounds[1] - power[top])), 4),
              "top_level_share_of_squared_error": round(float(np.sum(clamp[top] ** 2) / np.sum(clamp ** 2)), 3),
              "rows": rows, "seconds": round(time.perf_counter() - started, 1)}
    path = save(f"bound_snap-{args.material}", result)
    share, below = result["top_level_share_of_squared_error"], result["mean_power_below_the_top_level_there_w"]
    print(f"{len(target)} selection moves, {top.sum()} at the top level ({share:.0%} of the squared error, the "
          f"ensemble {below:.3f} W below it on average); saved {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
