"""The practitioner's model-based controller: an identified heat balance with Preisach hysteresis, inverted per move.

Model (generic: nothing in it knows the bench's own laws). In units of the training power range P_r:

- heat balance, first order with losses that grow faster than linearly with temperature:
  ``τ·dθ/dt = P/P_r − θ − β·θ²`` (θ is a temperature in units of the power that holds it, so θ = P/P_r at steady
  state when β = 0);
- rate-independent hysteresis on θ, a discrete Preisach model: relays with switching thresholds β_j < α_i on a
  grid over θ's range (up when θ ≥ α_i, down when θ ≤ β_j), plus a reversible term in θ:
  ``d = c_session + w·θ + Σ μ_ij·r_ij(θ history)`` with w, μ ≥ 0 (more heat never lengthens the actuator).

Identification, by least squares on the training time series: for fixed (τ, β) the model is linear in (w, μ, c), so
those come from non-negative least squares (``scipy.optimize.nnls``, one offset per session since each session's
displacement has its own zero); (τ, β) are found by Nelder–Mead on that profile. Only samples inside the training
transitions enter the loss; the whole power log of a session is replayed to reach them (the power history is what
the runner knows; the responses of held-out moves are never used).

Inversion, for a move: the model replays the power history the runner knows up to the command (from rest), then the
constant power whose predicted change over the move's duration equals the desired change is found by a
one-dimensional root find (``scipy.optimize.brentq``) within the trained power range; where no power in the range
reaches it, the nearest end of the range is the answer.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.optimize import brentq, minimize, nnls

#: (power W, duration s): a piecewise-constant power history, oldest first
History = Sequence[tuple[float, float]]


@dataclass(frozen=True)
class SessionSeries:
    """One session on one clock: commanded power, displacement, validity, and which samples may enter the loss."""

    name: str
    t_s: np.ndarray
    power_w: np.ndarray
    displacement_mm: np.ndarray
    use: np.ndarray  # bool: inside a training transition and measured


def session_series(name: str, series: pd.DataFrame, windows: Sequence[tuple[float, float]]) -> SessionSeries:
    """A resampled time series (``data/interim/<m>/timeseries``) with the training transitions' windows marked."""
    t = series.t_s.to_numpy(float)
    use = np.zeros(len(t), dtype=bool)
    for start, duration in windows:
        use |= (t >= start) & (t < start + duration)
    use &= series.valid.to_numpy(bool) & np.isfinite(series.displacement_mm.to_numpy(float))
    return SessionSeries(name, t, series.set_power_w.to_numpy(float), series.displacement_mm.to_numpy(float), use)


def _last_event(events: np.ndarray) -> np.ndarray:
    """For (T, R) booleans, the index of the latest True at or before each row (−1 before the first)."""
    idx = np.where(events, np.arange(len(events))[:, None], -1)
    return np.maximum.accumulate(idx, axis=0)


class HeatPreisachModel:
    """Identified first-order heat balance + Preisach hysteresis (see the module docstring)."""

    name = "model"

    def __init__(self, levels: int = 12, dt_s: float = 0.1) -> None:
        self.levels = levels
        self.dt_s = dt_s

    # ------------------------------------------------------------------------------------------------ dynamics
    def _theta(self, power_norm: np.ndarray, dt: np.ndarray | float, theta0: float, tau: float,
               beta: float) -> np.ndarray:
        """θ after each sample's power was applied for its interval (two Euler sub-steps per interval)."""
        out = np.empty(len(power_norm))
        th = theta0
        dts = np.broadcast_to(np.asarray(dt, float), power_norm.shape)
        for k in range(len(power_norm)):
            h = dts[k] / (2.0 * tau)
            p = power_norm[k]
            th += h * (p - th - beta * th * th)
            th += h * (p - th - beta * th * th)
            out[k] = th
        return out

    def _relay_states(self, theta: np.ndarray, start: np.ndarray) -> np.ndarray:
        """(T, R) relay outputs along ``theta``, continuing from the ``start`` states (R,)."""
        up = theta[:, None] >= self.alpha_[None, :]
        down = theta[:, None] <= self.beta_thr_[None, :]
        last_up, last_down = _last_event(up), _last_event(down)
        return np.where(last_up > last_down, 1.0, np.where(last_down > last_up, 0.0, start[None, :]))

    def _features(self, theta: np.ndarray, start: np.ndarray) -> np.ndarray:
        return np.column_stack([theta, self._relay_states(theta, start)])

    # ------------------------------------------------------------------------------------------------ fitting
    def fit(self, sessions: Sequence[SessionSeries], power_range_w: tuple[float, float],
            tau0_s: float = 10.0) -> HeatPreisachModel:
        if not any(s.use.any() for s in sessions):
            raise ValueError("the model baseline has no training samples to fit")
        self.p_range_ = (float(power_range_w[0]), float(power_range_w[1]))
        self.p_scale_ = max(self.p_range_[1], 1e-9)
        prepared = []
        for s in sessions:
            dt = np.diff(s.t_s, prepend=s.t_s[0] - (s.t_s[1] - s.t_s[0]))
            prepared.append((s, s.power_w / self.p_scale_, dt))

        def solve(log_tau: float, log_beta: float) -> tuple[float, np.ndarray]:
            tau, beta = float(np.exp(log_tau)), float(np.exp(log_beta))
            self._grid(self._steady(self.p_range_[0] / self.p_scale_, beta), self._steady(1.0, beta))
            blocks, targets, offsets = [], [], []
            for i, (s, p, dt) in enumerate(prepared):
                theta = self._theta(p, dt, 0.0, tau, beta)
                feats = self._features(theta, np.zeros(len(self.alpha_)))[s.use]
                blocks.append(feats)
                targets.append(s.displacement_mm[s.use])
                offsets.append(np.full(len(feats), i))
            x = np.vstack(blocks)
            onehot = (np.concatenate(offsets)[:, None] == np.arange(len(prepared))[None, :]).astype(float)
            design = np.hstack([x, onehot, -onehot])  # free offsets as the difference of two non-negative ones
            coef, residual = nnls(design, np.concatenate(targets), maxiter=50 * design.shape[1])
            return float(residual), coef

        start = np.array([np.log(max(tau0_s, 0.05)), np.log(0.1)])
        best = minimize(lambda v: solve(float(v[0]), float(v[1]))[0], start, method="Nelder-Mead",
                        options={"xatol": 0.02, "fatol": 1e-6, "maxiter": 120})
        self.tau_s_, self.beta_ = float(np.exp(best.x[0])), float(np.exp(best.x[1]))
        residual, coef = solve(best.x[0], best.x[1])
        n_feat = 1 + len(self.alpha_)
        self.weights_ = coef[:n_feat]
        self.offsets_ = {s.name: float(coef[n_feat + i] - coef[n_feat + len(prepared) + i])
                         for i, (s, _, _) in enumerate(prepared)}
        samples = sum(int(s.use.sum()) for s, _, _ in prepared)
        self.rmse_mm_ = residual / np.sqrt(samples)
        return self

    @staticmethod
    def _steady(power_norm: float, beta: float) -> float:
        return power_norm if beta < 1e-12 else (-1.0 + np.sqrt(1.0 + 4.0 * beta * power_norm)) / (2.0 * beta)

    def _grid(self, theta_lo: float, theta_hi: float) -> None:
        """Relay thresholds on an even grid over the range the training powers hold θ in."""
        span = theta_hi - theta_lo
        grid = np.linspace(theta_lo - 0.02 * span, theta_hi + 0.02 * span, self.levels + 1)
        i, j = np.triu_indices(self.levels + 1, k=1)  # j < i: down threshold below the up threshold
        self.alpha_, self.beta_thr_ = grid[i], grid[j]

    # ------------------------------------------------------------------------------------------------ use
    def _replay(self, history: History) -> tuple[float, np.ndarray]:
        """θ and relay states at the end of ``history`` (from rest)."""
        theta, relays = 0.0, np.zeros(len(self.alpha_))
        for power, duration in history:
            n = max(1, int(round(duration / self.dt_s)))
            th = self._theta(np.full(n, power / self.p_scale_), duration / n, theta, self.tau_s_, self.beta_)
            relays = self._relay_states(th, relays)[-1]
            theta = float(th[-1])
        return theta, relays

    def _output(self, theta: np.ndarray, relays: np.ndarray) -> np.ndarray:
        return self.weights_[0] * theta + relays @ self.weights_[1:]

    def predict_change(self, history: History, power_w: float, duration_s: float) -> np.ndarray:
        """The model's displacement change (mm) after each ``dt_s`` of holding ``power_w`` for ``duration_s``."""
        theta0, relays0 = self._replay(history)
        n = max(1, int(round(duration_s / self.dt_s)))
        theta = self._theta(np.full(n, power_w / self.p_scale_), duration_s / n, theta0, self.tau_s_, self.beta_)
        start = self._output(np.array([theta0]), relays0[None, :])[0]
        return self._output(theta, self._relay_states(theta, relays0)) - start

    def power(self, history: History, change_mm: float, duration_s: float) -> tuple[float, bool]:
        """The constant power whose predicted change over ``duration_s`` is ``change_mm``; and whether it lies
        inside the trained range (False: the nearest end of the range, which cannot reach the change)."""
        lo, hi = self.p_range_
        theta0, relays0 = self._replay(history)
        n = max(1, int(round(duration_s / self.dt_s)))
        start = self._output(np.array([theta0]), relays0[None, :])[0]

        def miss(power: float) -> float:
            theta = self._theta(np.full(n, power / self.p_scale_), duration_s / n, theta0, self.tau_s_, self.beta_)
            end = self._output(theta[-1:], self._relay_states(theta, relays0)[-1:])[0]
            return float(end - start - change_mm)

        f_lo, f_hi = miss(lo), miss(hi)
        if f_lo >= 0:
            return lo, f_lo == 0
        if f_hi <= 0:
            return hi, f_hi == 0
        return float(brentq(miss, lo, hi, xtol=1e-4 * (hi - lo), maxiter=60)), True

    def summary(self) -> dict:
        return {"tau_s": round(self.tau_s_, 3), "beta": round(self.beta_, 4), "fit_rmse_mm": round(self.rmse_mm_, 4),
                "relays": len(self.alpha_), "power_range_w": list(self.p_range_)}
