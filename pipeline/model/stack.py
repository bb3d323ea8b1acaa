"""Stacking the network ensemble with a baseline: the ``gp`` baseline's Gaussian process (``stack: gp``) or the
``branch`` baseline's curves (``stack: branch``).

On nylon the twenty networks and a GP on the seven numbers of a move (:func:`gp_state`) are level on the bench, and
their power errors correlate only ~0.6, so their average is better than either: the textbook case for stacking.
Each member's power becomes w·member + (1 − w)·GP, w chosen on moves no model was fitted on: the inner validation
moves (the GP fitted on the fit rows) and, with ``train.bootstrap: pair``, every fit move from the members that left
its pair out and a GP cross-fitted by pair (so no selection move is predicted by a model that saw it). The GP is
the baseline's method (:func:`fit_gp`) on the fit rows; the evaluation's ``gp`` row is the same method on the fit and
inner rows (every baseline gets the model's data), a quarter more data. With ``train.stack_refit`` the GP the bundle
carries is fitted again on the fit and inner rows once w is chosen (the choice stays on the fit rows' GP), so the
stack and the baseline have the same data.
The weights never reach 0: the controller stays an ensemble of networks (w = 0 would have no spread).

The branch-aware curves (``stack: branch``) are the same construction with the ``branch`` baseline in the GP's place:
the curves of the fit rows in the bundle, and for the selection each fit move's power from the curves of every other
pair (leave one pair out: cheap, as the curves are averages). Fine-tuning on a quarter of nitinol's moves leaves a
handful of inner moves, so a residual ensemble's correction to the curves (``prior: branch``) can hurt where it cannot
be checked; with the curves as the target, w scales that correction down on the evidence of the out-of-bag moves.
"""

from __future__ import annotations

import hashlib
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import StandardScaler

from pipeline.model.numpy_ensemble import branch_power, move_state

if TYPE_CHECKING:
    from pipeline.dataset import Dataset
    from pipeline.model.training import Metric


def fit_gp(context: pd.DataFrame, restarts: int = 2, seed: int = 0) -> Pipeline:
    """The ``gp`` baseline's regression of the applied power on :func:`move_state` of ``context``'s moves:
    standardized inputs, a constant times an anisotropic RBF plus white noise, hyperparameters by marginal
    likelihood on these rows alone."""
    x = move_state(context, len(context))
    kernel = ConstantKernel(1.0, (1e-3, 1e3)) * RBF(np.ones(x.shape[1]), (1e-2, 1e3)) + WhiteKernel(1e-2, (1e-6, 1.0))
    model = Pipeline([("scale", StandardScaler()), ("gp", GaussianProcessRegressor(
        kernel, normalize_y=True, n_restarts_optimizer=restarts, random_state=seed))])
    with warnings.catch_warnings():
        # an input's length scale at its upper bound (1000 standard deviations) is the anisotropic kernel saying
        # that this input does not matter: the intended answer, not a failed fit, and a stage fits dozens of these
        # GPs (the learning curve's, the cross-fits). At the lower bound (a GP chasing noise) the warning still shows.
        warnings.filterwarnings("ignore", message=r".*length_scale is close to the specified upper bound",
                                category=ConvergenceWarning)
        return model.fit(x, context.target_power_w.to_numpy(float))


def export(model: Pipeline, weight: float) -> dict[str, np.ndarray]:
    """The fitted GP's posterior mean as the ``stack_*`` arrays :class:`~pipeline.model.numpy_ensemble.StackedGP`
    evaluates with numpy alone (the white-noise term enters only the training covariance, not a prediction's)."""
    scaler, gp = model.named_steps["scale"], model.named_steps["gp"]
    signal = gp.kernel_.k1  # ConstantKernel × RBF (+ WhiteKernel as k2)
    # copies: the fitted GP may serve several exports (gp_target keeps it), and a bundle's arrays are its own
    return {"stack_x": np.array(gp.X_train_, float), "stack_x_mean": np.array(scaler.mean_, float),
            "stack_x_scale": np.array(scaler.scale_, float),
            "stack_length": np.broadcast_to(np.asarray(signal.k2.length_scale, float), (gp.X_train_.shape[1],)).copy(),
            "stack_amplitude": np.asarray(float(signal.k1.constant_value)),
            "stack_alpha": np.array(gp.alpha_, float).ravel(),
            "stack_y_mean": np.asarray(float(np.ravel(gp._y_train_mean)[0])),
            "stack_y_std": np.asarray(float(np.ravel(gp._y_train_std)[0])), "stack_weight": np.asarray(float(weight))}


def cross_fitted(context: pd.DataFrame, groups: np.ndarray, restarts: int = 2, folds: int = 10) -> np.ndarray:
    """(rows,) every row's GP power from a GP fitted without its group (its power pair); NaN where there are fewer
    than two groups."""
    from sklearn.model_selection import GroupKFold

    out = np.full(len(context), np.nan)
    k = min(folds, len(np.unique(groups)))
    if k < 2:
        return out
    for fit_idx, test_idx in GroupKFold(k).split(context, groups=groups):
        gp = fit_gp(context.iloc[fit_idx], restarts)
        out[test_idx] = gp.predict(move_state(context.iloc[test_idx], len(test_idx)))
    return out


def export_curves(curves: dict[str, np.ndarray], weight: float) -> dict[str, np.ndarray]:
    """Branch-aware curves (``prior_<direction>_<p|d>``, :func:`~pipeline.model.numpy_ensemble.branch_curves`) as the
    ``stack_*`` arrays :class:`~pipeline.model.numpy_ensemble.StackedCurves` reads."""
    return {**{k.replace("prior_", "stack_", 1): np.asarray(v, float) for k, v in curves.items()},
            "stack_weight": np.asarray(float(weight))}


@dataclass
class Target:
    """What the members are shrunk toward, fitted on the fit rows (with ``train.stack_refit`` the bundle's is then
    fitted on the fit and inner rows): its ``stack_*`` arrays for a weight w
    (``export(w)``), its power on any rows, and every fit row's power from a fit without that row's pair (NaN where
    none could be made: a row bootstrap, one pair, a pair that holds every move of a direction the fit rows have)."""

    export: Callable[[float], dict[str, np.ndarray]]
    power: Callable[[pd.DataFrame], np.ndarray]
    cross_fitted: np.ndarray

    def on(self, context: pd.DataFrame) -> np.ndarray:
        """(rows,) the target's power for ``context``'s moves (empty for no rows)."""
        return self.power(context) if len(context) else np.zeros(0)


# the GP targets this process fitted, newest last: the finetune stage stacks every candidate (strategy × prior)
# with a GP on the same fit rows, 1 + 10 cross-fitted GP fits each (5.1 s a candidate on nitinol's 138 fit rows, the
# 2-core machine: benchmarks/stack.py)
_GP_TARGETS: dict[str, Target] = {}
_GP_TARGETS_KEPT = 4


def _gp_key(context: pd.DataFrame, groups: np.ndarray | None, restarts: int, seed: int) -> str:
    """What a GP target depends on: its inputs, the powers it regresses, the groups it is cross-fitted by, and the
    optimizer's restarts and seed."""
    digest = hashlib.sha256()
    digest.update(np.ascontiguousarray(move_state(context, len(context)), dtype=float).tobytes())
    digest.update(np.ascontiguousarray(context.target_power_w.to_numpy(float)).tobytes())
    digest.update(b"none" if groups is None else pd.util.hash_array(np.asarray(groups, dtype=object)).tobytes())
    digest.update(f"{restarts}/{seed}".encode())
    return digest.hexdigest()


def gp_target(context: pd.DataFrame, groups: np.ndarray | None, restarts: int, seed: int) -> Target:
    """``stack: gp``: the gp baseline's GP on ``context`` (the fit rows; with ``train.stack_refit`` also the fit and
    inner rows, for the bundle), cross-fitted by ``groups`` when given.

    Fitted once per process for the same moves, groups, restarts and seed (:func:`_gp_key`), and reused: the fits are
    deterministic given them, so a reused target is the one a new fit would make, bit for bit."""
    key = _gp_key(context, groups, restarts, seed)
    if key not in _GP_TARGETS:
        gp = fit_gp(context, restarts, seed)
        cross = cross_fitted(context, groups, restarts) if groups is not None else np.full(len(context), np.nan)
        while len(_GP_TARGETS) >= _GP_TARGETS_KEPT:
            _GP_TARGETS.pop(next(iter(_GP_TARGETS)))
        _GP_TARGETS[key] = Target(lambda w: export(gp, w), lambda ctx: gp.predict(move_state(ctx, len(ctx))), cross)
    kept = _GP_TARGETS[key]
    return Target(kept.export, kept.power, kept.cross_fitted.copy())  # a caller's edit never reaches the next one


def branch_left_out(fit: Dataset, groups: np.ndarray) -> np.ndarray:
    """(rows,) every row's branch-aware power from the curves of the other groups (its power pair left out; a subset
    with one direction gets its curve for both, as a residual prior does). A pair whose leaving out would take a
    direction's last move gets NaN, not the other direction's curve in its place: the curves fitted on every row have
    that direction, so the stand-in would misjudge them. NaN everywhere with fewer than two groups."""
    from pipeline.model.training import prior_curves

    cross = np.full(len(fit), np.nan)
    direction = fit.context.direction.to_numpy(dtype=object)
    present = set(direction)
    if len(np.unique(groups)) < 2:
        return cross
    for group in np.unique(groups):
        own = groups == group
        if set(direction[~own]) != present:
            continue
        rows = fit.context[own]
        cross[own] = branch_power(prior_curves("branch", fit.rows(~own)), rows.di_mm.to_numpy(float),
                                  rows.df_mm.to_numpy(float))
    return cross


def branch_target(fit: Dataset, groups: np.ndarray | None) -> Target:
    """``stack: branch``: the branch-aware curves of ``fit`` (a subset with one direction gets its curve for both,
    as a residual prior does), cross-fitted by leaving each of ``groups`` out when given (:func:`branch_left_out`;
    its NaN rows are left out of the selection)."""
    from pipeline.model.training import prior_curves

    curves = prior_curves("branch", fit)
    cross = branch_left_out(fit, groups) if groups is not None else np.full(len(fit), np.nan)

    def power(ctx: pd.DataFrame) -> np.ndarray:
        return branch_power(curves, ctx.di_mm.to_numpy(float), ctx.df_mm.to_numpy(float))

    return Target(lambda w: export_curves(curves, w), power, cross)


def choose_weight(networks: np.ndarray, gp: np.ndarray, targets: np.ndarray, weights: Sequence[float],
                  score: Metric, heating: np.ndarray | None = None) -> tuple[float, dict[str, float]]:
    """The weight w on the networks (of ``weights``) whose blend w·networks + (1 − w)·gp scores lowest on the
    selection moves (``score(predicted, targets, heating)``, the training loss's metric, which clamps the blend as the
    runner would: :func:`pipeline.model.training.loss_metric`; ``heating``: which moves heat), and every weight's
    score. Ties go to the larger w (fewer changes to the networks' own answer)."""
    if not len(targets):
        return 1.0, {}
    scores = {float(w): float(score(w * networks + (1.0 - w) * gp, targets, heating)) for w in weights}
    best = min(scores, key=lambda w: (round(scores[w], 12), -w))
    return best, {f"{w:g}": round(s, 6) for w, s in scores.items()}


def members_shrunk(members: np.ndarray, gp: np.ndarray, weight: float | np.ndarray) -> np.ndarray:
    """(rows, members) powers shrunk toward (rows,) GP powers by a weight, or one per row: what :class:`StackedGP`
    does in the bundle."""
    w = np.broadcast_to(np.asarray(weight, float), (len(members),))[:, None]
    return w * members + (1.0 - w) * np.asarray(gp, float)[:, None]
