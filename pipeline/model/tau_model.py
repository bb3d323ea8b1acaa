"""The τ-model: a feasible trajectory's τ and dead time from its start and target displacements.

Estimator: ridge regression on degree-2 polynomial features of (Di, Df, heating, previous move), for log τ and
for the dead time. The previous move's direction matters: after a reversal the hysteresis holds the strain and
the response starts later than after a move in the same direction. Why: the relationship is smooth and
low-dimensional (a few hundred transitions), a quadratic surface per
branch captures it, ridge keeps it stable where data are sparse, and the fitted model is a dozen coefficients
that the hardware runner evaluates in numpy (:func:`pipeline.model.numpy_ensemble.tau_predict`) without
scikit-learn. log τ keeps τ positive and makes relative errors uniform.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from sklearn.linear_model import RidgeCV
from sklearn.preprocessing import PolynomialFeatures, StandardScaler

from pipeline.model.numpy_ensemble import tau_features, tau_predict


class TauModel:
    """``fit`` on transitions (columns di_mm, df_mm, prev_direction, tau_s, delay_s); ``predict`` τ and delay."""

    def __init__(self, degree: int = 2, alphas: tuple[float, ...] = (1e-3, 1e-2, 1e-1, 1.0, 10.0)) -> None:
        self.degree = degree
        self.alphas = alphas

    def fit(self, transitions: pd.DataFrame, max_delay_s: float) -> TauModel:
        if len(transitions) < 6:
            raise ValueError(f"the τ-model needs at least 6 transitions, got {len(transitions)}")
        identity = {"powers": np.eye(5, dtype=int).tolist()}  # the raw base features
        x = tau_features(transitions.di_mm.to_numpy(), transitions.df_mm.to_numpy(),
                         transitions.prev_direction.to_numpy(), identity)
        self.poly_ = PolynomialFeatures(self.degree, include_bias=False).fit(x)
        feats = self.poly_.transform(x)
        self.scaler_ = StandardScaler().fit(feats)
        z = self.scaler_.transform(feats)
        self.log_tau_ = RidgeCV(alphas=self.alphas).fit(z, np.log(transitions.tau_s.to_numpy()))
        self.delay_ = RidgeCV(alphas=self.alphas).fit(z, transitions.delay_s.to_numpy())
        self.tau_range_ = (float(transitions.tau_s.min()), float(transitions.tau_s.max()))
        self.max_delay_s_ = float(max_delay_s)
        return self

    def to_dict(self) -> dict:
        """The exported spec: everything :func:`tau_predict` needs, as plain JSON values."""
        return {"model": "ridge on polynomial features of (Di, Df, heating, previous heating, previous cooling)",
                "degree": self.degree,
                "powers": self.poly_.powers_.tolist(), "mean": self.scaler_.mean_.tolist(),
                "scale": self.scaler_.scale_.tolist(),
                "coef_log_tau": self.log_tau_.coef_.tolist(), "intercept_log_tau": float(self.log_tau_.intercept_),
                "coef_delay": self.delay_.coef_.tolist(), "intercept_delay": float(self.delay_.intercept_),
                "alpha_log_tau": float(self.log_tau_.alpha_), "alpha_delay": float(self.delay_.alpha_),
                "tau_range_s": list(self.tau_range_), "max_delay_s": self.max_delay_s_}

    def predict(self, di: np.ndarray, df: np.ndarray, previous: np.ndarray | str) -> tuple[np.ndarray, np.ndarray]:
        return tau_predict(self.to_dict(), di, df, previous)

    def evaluate(self, transitions: pd.DataFrame) -> dict:
        tau, delay = self.predict(transitions.di_mm.to_numpy(), transitions.df_mm.to_numpy(),
                                  transitions.prev_direction.to_numpy())
        true = transitions.tau_s.to_numpy()
        return {"tau_mae_s": float(np.mean(np.abs(tau - true))),
                "tau_median_relative_error": float(np.median(np.abs(tau - true) / true)),
                "delay_mae_s": float(np.mean(np.abs(delay - transitions.delay_s.to_numpy())))}
