"""Stacking the network ensemble with the ``gp`` baseline's Gaussian process (``train.stack: gp``).

On nylon the twenty networks and a GP on the seven numbers of a move (:func:`gp_state`) are level on the bench, and
their power errors correlate only ~0.6, so their average is better than either: the textbook case for stacking.
Each member's power becomes w·member + (1 − w)·GP, w chosen on moves no model was fitted on: the inner validation
moves (the GP fitted on the fit rows) and, with ``train.bootstrap: pair``, every fit move from the members that left
its pair out and a GP cross-fitted by pair (so no selection move is predicted by a model that saw it). The GP is
the baseline's method (:func:`fit_gp`) on the fit rows; the evaluation's ``gp`` row is the same method on the fit and
inner rows (every baseline gets the model's data), so it has a quarter more data than the GP in the stack.
The weights never reach 0: the controller stays an ensemble of networks (w = 0 would have no spread).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import pandas as pd
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import StandardScaler

from pipeline.model.numpy_ensemble import move_state


def fit_gp(context: pd.DataFrame, restarts: int = 2, seed: int = 0) -> Pipeline:
    """The ``gp`` baseline's regression of the applied power on :func:`move_state` of ``context``'s moves:
    standardized inputs, a constant times an anisotropic RBF plus white noise, hyperparameters by marginal
    likelihood on these rows alone."""
    x = move_state(context, len(context))
    kernel = ConstantKernel(1.0, (1e-3, 1e3)) * RBF(np.ones(x.shape[1]), (1e-2, 1e3)) + WhiteKernel(1e-2, (1e-6, 1.0))
    model = Pipeline([("scale", StandardScaler()), ("gp", GaussianProcessRegressor(
        kernel, normalize_y=True, n_restarts_optimizer=restarts, random_state=seed))])
    return model.fit(x, context.target_power_w.to_numpy(float))


def export(model: Pipeline, weight: float) -> dict[str, np.ndarray]:
    """The fitted GP's posterior mean as the ``stack_*`` arrays :class:`~pipeline.model.numpy_ensemble.StackedGP`
    evaluates with numpy alone (the white-noise term enters only the training covariance, not a prediction's)."""
    scaler, gp = model.named_steps["scale"], model.named_steps["gp"]
    signal = gp.kernel_.k1  # ConstantKernel × RBF (+ WhiteKernel as k2)
    return {"stack_x": np.asarray(gp.X_train_, float), "stack_x_mean": np.asarray(scaler.mean_, float),
            "stack_x_scale": np.asarray(scaler.scale_, float),
            "stack_length": np.broadcast_to(np.asarray(signal.k2.length_scale, float), (gp.X_train_.shape[1],)).copy(),
            "stack_amplitude": np.asarray(float(signal.k1.constant_value)),
            "stack_alpha": np.asarray(gp.alpha_, float).ravel(),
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


def choose_weight(networks: np.ndarray, gp: np.ndarray, targets: np.ndarray, weights: Sequence[float],
                  score: Callable[[np.ndarray, np.ndarray], float]) -> tuple[float, dict[str, float]]:
    """The weight w on the networks (of ``weights``) whose blend w·networks + (1 − w)·gp scores lowest on the
    selection moves (``score(predicted, targets)``, the training loss's metric), and every weight's score. Ties go
    to the larger w (fewer changes to the networks' own answer)."""
    if not len(targets):
        return 1.0, {}
    scores = {float(w): float(score(w * networks + (1.0 - w) * gp, targets)) for w in weights}
    best = min(scores, key=lambda w: (round(scores[w], 12), -w))
    return best, {f"{w:g}": round(s, 6) for w, s in scores.items()}


def members_shrunk(members: np.ndarray, gp: np.ndarray, weight: float) -> np.ndarray:
    """(rows, members) powers shrunk toward (rows,) GP powers: what :class:`StackedGP` does in the bundle."""
    return weight * members + (1.0 - weight) * np.asarray(gp, float)[:, None]
