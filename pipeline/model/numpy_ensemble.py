"""The trained ensemble and τ-model evaluated with numpy alone.

This module imports nothing but numpy, so the deployment stage can copy it beside the hardware runner and the
MLflow pyfunc wrapper can serve predictions without TensorFlow. Its arithmetic is the Keras model's: input
standardization, per-member affine layers with ReLU, the output rescaled to watts.

Bundle arrays (``ensemble.npz``): ``x_mean``, ``x_std`` (features = the flattened (time, displacement) pairs),
``kernel_<l>`` (members, in, out), ``bias_<l>`` (members, out), ``y_scale``, ``y_offset``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike


def kernels(arrays: dict[str, np.ndarray]) -> list[np.ndarray]:
    """The ``kernel_<l>`` arrays in layer order (input layer first)."""
    layers = sorted(int(k.split("_")[1]) for k in arrays if k.startswith("kernel_"))
    return [arrays[f"kernel_{i}"] for i in layers]


def biases(arrays: dict[str, np.ndarray]) -> list[np.ndarray]:
    """The ``bias_<l>`` arrays in the same order as :func:`kernels`."""
    layers = sorted(int(k.split("_")[1]) for k in arrays if k.startswith("kernel_"))
    return [arrays[f"bias_{i}"] for i in layers]


class NumpyEnsemble:
    """Every member's power for a batch of trajectories, in W."""

    def __init__(self, arrays: dict[str, np.ndarray]) -> None:
        if not kernels(arrays):
            raise ValueError("ensemble arrays hold no kernel_<l> weights")
        self.kernels = [np.ascontiguousarray(k, dtype=np.float64) for k in kernels(arrays)]
        self.biases = [np.asarray(b, dtype=np.float64)[:, None, :] for b in biases(arrays)]
        self.x_mean = np.asarray(arrays["x_mean"], dtype=np.float64)
        self.x_std = np.asarray(arrays["x_std"], dtype=np.float64)
        self.y_scale = float(arrays["y_scale"])
        self.y_offset = float(arrays["y_offset"])

    @classmethod
    def load(cls, path: str | Path) -> NumpyEnsemble:
        with np.load(path) as data:
            return cls({k: data[k] for k in data.files})

    @property
    def members(self) -> int:
        return self.kernels[0].shape[0]

    @property
    def features(self) -> int:
        return self.kernels[0].shape[1]

    def predict_members(self, trajectories: np.ndarray) -> np.ndarray:
        """(n, points, 2) or (n, 2·points) trajectories → (n, members) powers in W."""
        x = np.asarray(trajectories, dtype=np.float64).reshape(len(trajectories), -1)
        if x.shape[1] != self.features:
            raise ValueError(f"expected {self.features // 2} (time, displacement) points per trajectory, "
                             f"got {x.shape[1] // 2}")
        h = (x - self.x_mean) / self.x_std
        h = np.einsum("bi,mio->mbo", h, self.kernels[0]) + self.biases[0]
        for kernel, bias in zip(self.kernels[1:], self.biases[1:]):
            h = np.maximum(h, 0.0)
            h = np.matmul(h, kernel) + bias
        return h[..., 0].T * self.y_scale + self.y_offset

    def predict(self, trajectories: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ensemble mean and standard deviation of the power, in W."""
        members = self.predict_members(trajectories)
        return members.mean(axis=1), members.std(axis=1)


PREVIOUS_MOVES = ("heating", "cooling", "rest")


def tau_features(di: ArrayLike, df: ArrayLike, previous: ArrayLike, spec: dict) -> np.ndarray:
    """The τ-model's polynomial features of (Di, Df, heating, previous move) as the exported spec describes them.

    ``previous`` is the direction of the move before this one (``heating``, ``cooling`` or ``rest``): it tells
    which branch of the hysteresis the actuator sits on, and so how long the response lags.
    """
    di, df = np.atleast_1d(np.asarray(di, float)), np.atleast_1d(np.asarray(df, float))
    prev = np.broadcast_to(np.asarray(previous, dtype=object), di.shape)
    bad = set(prev.tolist()) - set(PREVIOUS_MOVES)
    if bad:
        raise ValueError(f"previous move must be one of {PREVIOUS_MOVES}, got {sorted(map(str, bad))}")
    base = np.column_stack([di, df, (df > di).astype(float), (prev == "heating").astype(float),
                            (prev == "cooling").astype(float)])
    powers = np.asarray(spec["powers"], dtype=float)
    return np.prod(base[:, None, :] ** powers[None, :, :], axis=2)


def tau_predict(spec: dict, di: ArrayLike, df: ArrayLike,
                previous: ArrayLike = "heating") -> tuple[np.ndarray, np.ndarray]:
    """τ (s) and dead time (s) of a feasible trajectory from Di to Df after a ``previous`` move."""
    z = (tau_features(di, df, previous, spec) - np.asarray(spec["mean"])) / np.asarray(spec["scale"])
    log_tau = z @ np.asarray(spec["coef_log_tau"]) + spec["intercept_log_tau"]
    delay = z @ np.asarray(spec["coef_delay"]) + spec["intercept_delay"]
    lo, hi = spec["tau_range_s"]
    return np.clip(np.exp(log_tau), lo, hi), np.clip(delay, 0.0, spec["max_delay_s"])


def plan(di: float, df: float, duration_s: float, points: int, tau: float, delay: float) -> np.ndarray:
    """The (points, 2) trajectory the network takes: uniform times and the delayed exponential at them."""
    t = np.linspace(0.0, duration_s, points)
    d = df + (di - df) * np.exp(-np.maximum(t - delay, 0.0) / tau)
    return np.stack([t, d], axis=-1)


def is_finite_number(value: Any) -> bool:
    try:
        return math.isfinite(float(value))
    except (TypeError, ValueError):
        return False
