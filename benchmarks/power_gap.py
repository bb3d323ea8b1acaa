"""What limits the floor ratio, in power: how far each controller's power is from the floor's, and what the same
learner reaches from the same move description with clean labels, with the recorded ones, and with more data.

Per evaluation target the floor (``oracle``) found the constant power that best tracks the planned trajectory on the
true states. Every controller's power error to it (W) is reported, with its bias and the share a linear function of
(Di, Df) explains. The references are one learner (scikit-learn's ``ExtraTreesRegressor``) given what the runner
knows of a move (measured Di, Df, direction, duration; optionally the preconditioning's two powers, the power
history), trained three ways:

- on the *floor's own powers* of the other targets, cross-fitted by move (every draw of the same validation move in
  one fold, so no move is predicted from itself). Not deployable: its labels come from the floor's search, which no
  rig can run. Its labels are clean (the best power over five runs) and current (the evaluated specimen at its age);
- on the recorded training labels of the rows the evaluated model had (its ``data_ids``: a fine-tuned model's
  fraction), and on every training row. These are deployable learners on the data contract's labels.

Read together they separate the limits: a clean-label learner far ahead of the recorded-label one on as many moves
points at the labels; a recorded-label learner that gains with every training row points at the amount of data;
all of them level with the ensemble says the move description is what limits it. The run-to-run spread divided by
the mean |dD/dP| (stroke over power range) is printed beside them: the label noise one recording carries.

Every reference and controller is paired with the ensemble over the targets (difference of RMS power errors, BCa
95 %, targets resampled together). Reads only the evaluation's per-target output and the training set; it chooses
nothing (the held-out targets never choose a model).
Run: ``.venv/bin/python benchmarks/power_gap.py [--root .] [--material nylon]``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd
from _common import machine, save
from sklearn.ensemble import ExtraTreesRegressor
from sklearn.model_selection import GroupKFold, cross_val_predict

from pipeline.control.comparison import DEPLOYABLE
from pipeline.control.statistics import paired_difference_ci, rms
from pipeline.dataset import read_dataset

REPO = Path(__file__).resolve().parents[1]
DESCRIPTIONS = {"move": ["di_mm", "df_mm", "heating", "duration_s"],
                "move+history": ["di_mm", "df_mm", "heating", "duration_s", "p_before_w", "p_from_w"]}


def learner(seed: int = 0) -> ExtraTreesRegressor:
    """The one learner every reference is: the same trees, whatever its labels."""
    return ExtraTreesRegressor(n_estimators=400, min_samples_leaf=2, random_state=seed)


def move_groups(targets: pd.DataFrame) -> np.ndarray:
    """One group per distinct move (its documented start state, target and duration): a validation move drawn by
    several seeds is one group."""
    key = targets[["p_before_w", "p_from_w", "duration_s", "df_mm"]].round(4).astype(str).agg("|".join, axis=1)
    return pd.factorize(key)[0]


def clean_label_errors(targets: pd.DataFrame, columns: list[str], folds: int, seed: int = 0) -> np.ndarray:
    """The cross-fitted learner's power error (W) per target, trained on the floor's powers of the other moves."""
    x, y = targets[columns].to_numpy(float), targets["oracle_power_w"].to_numpy(float)
    predicted = cross_val_predict(learner(seed), x, y, cv=GroupKFold(folds), groups=move_groups(targets))
    return predicted - y


def recorded_label_errors(train: pd.DataFrame, targets: pd.DataFrame, columns: list[str], seed: int = 0) -> np.ndarray:
    """The learner trained on the recorded labels (the applied power) of ``train``: its power error (W) per target."""
    fitted = learner(seed).fit(train[columns].to_numpy(float), train["target_power_w"].to_numpy(float))
    return fitted.predict(targets[columns].to_numpy(float)) - targets["oracle_power_w"].to_numpy(float)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--root", type=Path, default=REPO, help="an evaluated workspace")
    ap.add_argument("--material", default="nylon")
    ap.add_argument("--folds", type=int, nargs="+", default=[3, 10])
    args = ap.parse_args()
    path = args.root / "data/processed" / args.material / "evaluate/targets.parquet"
    targets = pd.read_parquet(path)
    targets["heating"] = (targets["direction"] == "heating").astype(float)
    floor = targets["oracle_power_w"].to_numpy(float)
    design = np.column_stack([np.ones(len(targets)), targets["di_mm"], targets["df_mm"]])
    result: dict = {"benchmark": "power_gap", "machine": machine(), "root": str(args.root),
                    "material": args.material, "targets": len(targets),
                    "moves": int(move_groups(targets).max() + 1),
                    "command": f".venv/bin/python benchmarks/power_gap.py --material {args.material}",
                    "controllers": {}, "clean_label_learner_w": {}}
    errors: dict[str, np.ndarray] = {}  # every controller's and reference's power error per target (W)
    for name in DEPLOYABLE:
        error = errors[name] = targets[f"{name}_power_w"].to_numpy(float) - floor
        fitted = design @ np.linalg.lstsq(design, error, rcond=None)[0]
        result["controllers"][name] = {
            "power_error_rms_w": round(float(rms(error)), 5), "bias_w": round(float(error.mean()), 5),
            "linear_in_di_df_r2": round(float(1 - np.sum((error - fitted) ** 2) / np.sum((error - error.mean()) ** 2)),
                                        4)}
    for label, columns in DESCRIPTIONS.items():
        for folds in args.folds:
            key = f"learner on the floor's labels ({label}, {folds} folds)"
            errors[key] = clean_label_errors(targets, columns, folds)
            result["clean_label_learner_w"][f"{label}, {folds} folds"] = round(float(rms(errors[key])), 5)
    train = read_dataset(args.root / "data/processed" / args.material / "dataset/train.parquet").context.copy()
    train["heating"] = (train["direction"] == "heating").astype(float)
    ids = json.loads((args.root / "models" / args.material / "metadata.json").read_text()).get("data_ids")
    own = train[train["sample_id"].isin(set(ids))] if ids else train
    result["recorded_label_learner_w"] = {}
    for label, rows in (("the model's rows", own), ("every training row", train)):
        key = f"learner on the recorded labels of {label} ({len(rows)})"
        errors[key] = recorded_label_errors(rows, targets, DESCRIPTIONS["move"])
        result["recorded_label_learner_w"][f"{label} ({len(rows)})"] = round(float(rms(errors[key])), 5)
    # each against the ensemble on the same targets: RMS power error difference, targets resampled together (BCa)
    result["paired_vs_ensemble_w"] = {}
    for key, error in errors.items():
        if key != "ensemble":
            d = paired_difference_ci(np.abs(error), np.abs(errors["ensemble"]), 0.95, 9999, seed=0)
            result["paired_vs_ensemble_w"][key] = {"value": round(d.value, 5), "ci": d.as_list()}
    # one recording's label noise: the run-to-run spread over the mean sensitivity (stroke / power range)
    spread = float(rms(targets["oracle_spread_mm"].to_numpy(float)))
    result["run_spread_mm"] = round(spread, 4)
    result["stroke_per_power_mm_per_w"] = round(float(np.ptp(targets["df_mm"]) / np.ptp(floor)), 3)
    result["label_noise_w"] = round(spread / result["stroke_per_power_mm_per_w"], 5)
    print(f"{args.material}: {len(targets)} targets ({result['moves']} distinct moves), power error to the floor")
    for name, row in result["controllers"].items():
        print(f"  {name:9s} {row['power_error_rms_w']:.4f} W (bias {row['bias_w']:+.4f}, linear in Di/Df "
              f"R² {row['linear_in_di_df_r2']:.2f})")
    for label, value in result["clean_label_learner_w"].items():
        print(f"  learner on the floor's own powers ({label}, cross-fitted by move: {result['moves']} moves in all): "
              f"{value:.4f} W")
    for label, value in result["recorded_label_learner_w"].items():
        print(f"  learner on the recorded labels of {label}: {value:.4f} W")
    print(f"  one recording's label noise ≈ run spread {spread:.3f} mm / {result['stroke_per_power_mm_per_w']:.2f} "
          f"mm/W (stroke over power range) = {result['label_noise_w']:.4f} W")
    for key, d in result["paired_vs_ensemble_w"].items():
        print(f"  {key} − ensemble: {d['value']:+.4f} [{d['ci'][0]:+.4f}, {d['ci'][1]:+.4f}] W")
    print(f"saved {save(f'power_gap_{args.material}', result)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
