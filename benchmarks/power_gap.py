"""What limits the floor ratio, in power: how far each controller's power is from the floor's, and what the same
learner reaches from the same move description with clean labels, with the recorded ones, and with more data.

Per evaluation target the floor (``oracle``) found the constant power that best tracks the planned trajectory on the
true states. Every controller's power error to it (W) is reported, with its bias and the share a linear function of
(Di, Df) explains. The references are two learners given what the runner knows of a move (measured Di, Df,
direction, duration; optionally the preconditioning's two powers, the power history): extra trees (scikit-learn's
``ExtraTreesRegressor``), and a smooth one, a Gaussian process (anisotropic RBF plus noise on standardized inputs,
as the ``gp`` baseline's), each trained three ways:

- on the *floor's own powers* of the other targets, cross-fitted by move (every draw of the same validation move in
  one fold, so no move is predicted from itself). Not deployable: its labels come from the floor's search, which no
  rig can run. Its labels are clean (the best power over five runs) and current (the evaluated specimen at its age,
  started as the evaluation starts every target);
- on the recorded training labels of the rows the evaluated model had (its ``data_ids``: a fine-tuned model's
  fraction), and on every training row. These are deployable learners on the data contract's labels.

Read together they separate the limits: a clean-label learner far ahead of the recorded-label one on as many moves
points at the labels; a recorded-label learner that gains with every training row points at the amount of data;
all of them level with the ensemble says the move description is what limits it. A learner that is weak on clean
labels says nothing about the ceiling: the smooth learner is there because the trees turned out to be one.

The labels are also measured directly: a validation target *is* a recorded move (a held-out pair), so its recorded
power against the floor's power for the same documented move is one recording's label error, beside how far the
evaluation's start state is from the recording's (recorded Di − the true Di the target starts from). The run-to-run
spread divided by the mean |dD/dP| (stroke over power range) is printed too: the share of it repeatability alone
explains.

A bias that changes sign with the direction hides in a pooled mean, so every controller's and the labels' mean
error to the floor is also given per direction, beside the branch-aware curves (of the model's rows, and of every
training row) against the validation moves' recorded labels from their recorded starts: a bias there is the curves'
own, with no evaluation state involved, and a controller shrunk toward them inherits it.

Every reference and controller is paired with the ensemble over the targets (difference of RMS power errors, BCa
95 %, targets resampled together). Reads only the evaluation's per-target output and the training and validation
sets; it chooses nothing (the held-out targets never choose a model).
Run: ``.venv/bin/python benchmarks/power_gap.py [--root .] [--material nylon]``.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from _common import machine, save
from scipy import stats
from sklearn.ensemble import ExtraTreesRegressor
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel
from sklearn.model_selection import GroupKFold, cross_val_predict
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import StandardScaler

from pipeline.control.baselines import planned_end_mm
from pipeline.control.comparison import DEPLOYABLE
from pipeline.control.statistics import paired_difference_ci, rms
from pipeline.dataset import pair_key, read_dataset
from pipeline.model.numpy_ensemble import branch_curves, branch_power

REPO = Path(__file__).resolve().parents[1]
DESCRIPTIONS = {"move": ["di_mm", "df_mm", "heating", "duration_s"],
                "move+history": ["di_mm", "df_mm", "heating", "duration_s", "p_before_w", "p_from_w"],
                # the planned displacement when the move's time is up (the gp baseline's feature): a recorded Df is
                # the fitted asymptote, an extrapolation for a move short against its τ
                "move+end": ["di_mm", "df_mm", "heating", "duration_s", "end_mm"]}


def trees(seed: int = 0) -> ExtraTreesRegressor:
    """Extra trees: flexible, but piecewise constant between a hundred moves."""
    return ExtraTreesRegressor(n_estimators=400, min_samples_leaf=2, random_state=seed)


def smooth(seed: int = 0) -> Pipeline:
    """A Gaussian process on standardized inputs (the ``gp`` baseline's kernel: anisotropic RBF plus noise, its
    hyperparameters by marginal likelihood on the training labels alone)."""
    kernel = ConstantKernel(1.0, (1e-3, 1e3)) * RBF(1.0, (1e-2, 1e3)) + WhiteKernel(1e-2, (1e-6, 1.0))
    return Pipeline([("scale", StandardScaler()), ("gp", GaussianProcessRegressor(
        kernel, normalize_y=True, n_restarts_optimizer=1, random_state=seed))])


LEARNERS: dict[str, Callable[[int], Any]] = {"trees": trees, "gp": smooth}


def anisotropic(model: Any, features: int) -> Any:
    """``model`` with one RBF length scale per feature where it is the GP (the kernel is built before the width is
    known)."""
    if isinstance(model, Pipeline):
        gp = model.named_steps["gp"]
        gp.kernel = ConstantKernel(1.0, (1e-3, 1e3)) * RBF(np.ones(features), (1e-2, 1e3)) \
            + WhiteKernel(1e-2, (1e-6, 1.0))
    return model


def move_groups(targets: pd.DataFrame) -> np.ndarray:
    """One group per distinct move (its documented start state, target and duration): a validation move drawn by
    several seeds is one group."""
    key = targets[["p_before_w", "p_from_w", "duration_s", "df_mm"]].round(4).astype(str).agg("|".join, axis=1)
    return pd.factorize(key)[0]


def clean_label_errors(targets: pd.DataFrame, columns: list[str], folds: int, kind: str = "trees",
                       seed: int = 0) -> np.ndarray:
    """The cross-fitted learner's power error (W) per target, trained on the floor's powers of the other moves."""
    x, y = targets[columns].to_numpy(float), targets["oracle_power_w"].to_numpy(float)
    model = anisotropic(LEARNERS[kind](seed), len(columns))
    predicted = cross_val_predict(model, x, y, cv=GroupKFold(folds), groups=move_groups(targets))
    return predicted - y


def recorded_label_errors(train: pd.DataFrame, targets: pd.DataFrame, columns: list[str], kind: str = "trees",
                          seed: int = 0) -> np.ndarray:
    """The learner trained on the recorded labels (the applied power) of ``train``: its power error (W) per target."""
    model = anisotropic(LEARNERS[kind](seed), len(columns))
    fitted = model.fit(train[columns].to_numpy(float), train["target_power_w"].to_numpy(float))
    return fitted.predict(targets[columns].to_numpy(float)) - targets["oracle_power_w"].to_numpy(float)


def recorded_label_curve(train: pd.DataFrame, targets: pd.DataFrame, fractions: tuple[float, ...] = (0.25, 0.5, 0.75),
                         subsets: int = 5) -> dict[str, dict[str, float]]:
    """The GP on the recorded labels (move+end) of a share of the training pairs (whole (P_from, P_to) pairs,
    ``subsets`` draws each): its power error (W) to the floor, mean and std over the draws. Flat in the share means
    that more of the same recording would not help: what is left of the labels' error is systematic, not noise that
    more rows average out."""
    pairs = pair_key(train).to_numpy()
    unique = np.unique(pairs)
    curve = {}
    for fraction in fractions:
        scores, rows = [], []
        for seed in range(subsets):
            chosen = np.random.default_rng(seed).choice(unique, max(1, round(fraction * len(unique))), replace=False)
            keep = np.isin(pairs, chosen)
            rows.append(int(keep.sum()))
            scores.append(rms(recorded_label_errors(train[keep], targets, DESCRIPTIONS["move+end"], "gp")))
        curve[f"{fraction:g}"] = {"rows": round(float(np.mean(rows))), "mean_w": round(float(np.mean(scores)), 5),
                                  "std_w": round(float(np.std(scores)), 5)}
    return curve


def recorded_moves(targets: pd.DataFrame, val: pd.DataFrame) -> pd.DataFrame:
    """The validation targets joined with the recorded moves they document (``_rec``: the recording's columns)."""
    chosen = targets[targets["kind"] == "validation"].assign(sample_id=lambda t: t["target"].str.split(":").str[-1])
    joined = chosen.merge(val, on="sample_id", suffixes=("", "_rec"))
    if len(joined) != len(chosen):
        raise SystemExit(f"{len(chosen) - len(joined)} validation targets have no recorded move in val.parquet "
                         "(a stale evaluation: run dvc repro)")
    return joined


def mean_ci(values: np.ndarray) -> list[float]:
    """The 95 % BCa interval of a mean (scipy.stats.bootstrap)."""
    ci = stats.bootstrap((np.asarray(values, float),), np.mean, confidence_level=0.95, n_resamples=9999,
                         method="BCa", random_state=0).confidence_interval
    return [round(float(ci.low), 5), round(float(ci.high), 5)]


def by_direction(error: np.ndarray, direction: np.ndarray) -> dict:
    """The mean of ``error`` per move direction, with its 95 % BCa interval and the count: a bias that changes
    sign with the direction is invisible in the pooled mean."""
    return {str(d): {"n": int(np.sum(direction == d)), "mean": round(float(error[direction == d].mean()), 5),
                     "ci": mean_ci(error[direction == d])}
            for d in ("heating", "cooling") if np.sum(direction == d) >= 2}


def label_error(targets: pd.DataFrame, val: pd.DataFrame) -> dict:
    """One recording's label against the floor, per documented validation move: recorded power − the floor's, and
    the recording's start (Di) against the evaluation's true start, overall and per recording session. A move drawn
    by several seeds counts once (its targets' floor powers and starts averaged), so the intervals resample moves."""
    joined = recorded_moves(targets, val)
    moves = joined.groupby("sample_id", as_index=False).agg(
        target_power_w=("target_power_w", "first"), oracle_power_w=("oracle_power_w", "mean"),
        di_mm_rec=("di_mm_rec", "first"), true_di_mm=("true_di_mm", "mean"), session=("session", "first"))
    per_target = (joined["target_power_w"] - joined["oracle_power_w"]).to_numpy(float)
    error = (moves["target_power_w"] - moves["oracle_power_w"]).to_numpy(float)
    shift = (moves["di_mm_rec"] - moves["true_di_mm"]).to_numpy(float)
    return {"moves": len(moves), "targets": len(joined), "label_minus_floor_rms_w": round(float(rms(error)), 5),
            "label_minus_floor_mean_w": round(float(error.mean()), 5), "label_minus_floor_mean_ci_w": mean_ci(error),
            "start_shift_rms_mm": round(float(rms(shift)), 4), "start_shift_mean_mm": round(float(shift.mean()), 4),
            "start_shift_mean_ci_mm": mean_ci(shift),
            "corr_label_error_start_shift": round(float(np.corrcoef(error, shift)[0, 1]), 3),
            # per target, as the controllers' split is (a move drawn by several seeds counts for each)
            "label_minus_floor_by_direction_w": by_direction(per_target, joined["direction"].to_numpy(str)),
            "start_shift_mean_mm_by_session": {str(k): round(float(v), 4)
                                               for k, v in pd.Series(shift).groupby(moves["session"].to_numpy()).mean()
                                               .items()}}


def curve_bias(rows: pd.DataFrame, val: pd.DataFrame) -> dict:
    """The branch-aware curves of ``rows`` against the recorded labels of the validation moves, from their recorded
    start (no evaluation state involved): power − label per direction. A bias here is the curves' own (the few rows
    per power level of a fraction), which every controller shrunk toward them inherits."""
    curves = branch_curves(rows["direction"], rows["target_power_w"], rows["df_mm"])
    error = branch_power(curves, val["di_mm"], val["df_mm"]) - val["target_power_w"].to_numpy(float)
    return by_direction(error, val["direction"].to_numpy(str))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--root", type=Path, default=REPO, help="an evaluated workspace")
    ap.add_argument("--material", default="nylon")
    ap.add_argument("--folds", type=int, nargs="+", default=[3, 10])
    args = ap.parse_args()
    path = args.root / "data/processed" / args.material / "evaluate/targets.parquet"
    targets = pd.read_parquet(path)
    targets["heating"] = (targets["direction"] == "heating").astype(float)
    targets["end_mm"] = planned_end_mm(targets)  # the plan's τ and delay: the end of the trajectory asked for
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
                                        4),
            "bias_by_direction_w": by_direction(error, targets["direction"].to_numpy(str))}
    for kind in LEARNERS:
        for label, columns in DESCRIPTIONS.items():
            for folds in args.folds:
                key = f"{kind} on the floor's labels ({label}, {folds} folds)"
                errors[key] = clean_label_errors(targets, columns, folds, kind)
                result["clean_label_learner_w"][f"{kind}, {label}, {folds} folds"] = round(float(rms(errors[key])), 5)
    train = read_dataset(args.root / "data/processed" / args.material / "dataset/train.parquet").context.copy()
    train["heating"] = (train["direction"] == "heating").astype(float)
    train["end_mm"] = planned_end_mm(train)
    ids = json.loads((args.root / "models" / args.material / "metadata.json").read_text()).get("data_ids")
    own = train[train["sample_id"].isin(set(ids))] if ids else train
    result["recorded_label_learner_w"] = {}
    for kind in LEARNERS:
        for description in ("move", "move+end"):
            for label, rows in (("the model's rows", own), ("every training row", train)):
                key = f"{kind} on the recorded labels of {label} ({description}, {len(rows)})"
                errors[key] = recorded_label_errors(rows, targets, DESCRIPTIONS[description], kind)
                result["recorded_label_learner_w"][f"{kind}, {label} ({description}, {len(rows)})"] = \
                    round(float(rms(errors[key])), 5)
    result["recorded_label_curve_gp_w"] = {**recorded_label_curve(train, targets),
                                           "1": {"rows": len(train), "mean_w": result["recorded_label_learner_w"][
                                               f"gp, every training row (move+end, {len(train)})"], "std_w": 0.0}}
    val = read_dataset(args.root / "data/processed" / args.material / "dataset/val.parquet").context
    result["label_error"] = label_error(targets, val)
    result["branch_curves_minus_recorded_label_w"] = {f"the model's rows ({len(own)})": curve_bias(own, val),
                                                      f"every training row ({len(train)})": curve_bias(train, val)}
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
    print("  mean power error to the floor by direction (95 % BCa), controllers and recorded labels:")
    directional = {**{name: row["bias_by_direction_w"] for name, row in result["controllers"].items()},
                   "label": result["label_error"]["label_minus_floor_by_direction_w"]}
    for name, split in directional.items():
        print(f"    {name:9s} " + "; ".join(f"{d} {v['mean']:+.4f} [{v['ci'][0]:+.4f}, {v['ci'][1]:+.4f}] (n {v['n']})"
                                        for d, v in split.items()))
    print("  the branch curves against the validation moves' recorded labels, from their recorded starts:")
    for rows, split in result["branch_curves_minus_recorded_label_w"].items():
        print(f"    curves of {rows}: " + "; ".join(f"{d} {v['mean']:+.4f} [{v['ci'][0]:+.4f}, {v['ci'][1]:+.4f}]"
                                                   for d, v in split.items()))
    for label, value in result["clean_label_learner_w"].items():
        kind, description = label.split(", ", 1)
        print(f"  {kind} on the floor's own powers ({description}, cross-fitted by move: {result['moves']} moves in "
              f"all): {value:.4f} W")
    for label, value in result["recorded_label_learner_w"].items():
        kind, rows = label.split(", ", 1)
        print(f"  {kind} on the recorded labels of {rows}: {value:.4f} W")
    print("  gp on the recorded labels (move+end) of a share of the training pairs (5 draws): " + ", ".join(
        f"{share} ({row['rows']} rows) {row['mean_w']:.4f} ± {row['std_w']:.4f} W"
        for share, row in result["recorded_label_curve_gp_w"].items()))
    le = result["label_error"]
    print(f"  one recording's label against the floor, {le['moves']} distinct validation moves ({le['targets']} "
          f"targets): recorded − floor RMS "
          f"{le['label_minus_floor_rms_w']:.4f} W, mean {le['label_minus_floor_mean_w']:+.4f} "
          f"[{le['label_minus_floor_mean_ci_w'][0]:+.4f}, {le['label_minus_floor_mean_ci_w'][1]:+.4f}] W; the "
          f"recording's start − the evaluation's: RMS {le['start_shift_rms_mm']:.3f} mm, mean "
          f"{le['start_shift_mean_mm']:+.3f} [{le['start_shift_mean_ci_mm'][0]:+.3f}, "
          f"{le['start_shift_mean_ci_mm'][1]:+.3f}] mm (per session {le['start_shift_mean_mm_by_session']}); "
          f"correlation {le['corr_label_error_start_shift']:+.2f}")
    print(f"  the label noise repeatability alone explains ≈ run spread {spread:.3f} mm / "
          f"{result['stroke_per_power_mm_per_w']:.2f} mm/W (stroke over power range) = {result['label_noise_w']:.4f} W")
    for key, d in result["paired_vs_ensemble_w"].items():
        print(f"  {key} − ensemble: {d['value']:+.4f} [{d['ci'][0]:+.4f}, {d['ci'][1]:+.4f}] W")
    print(f"saved {save(f'power_gap_{args.material}', result)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
