"""The practitioner's model-based controller: an identified heat balance with Prandtl–Ishlinskii hysteresis,
inverted per move.

Model (generic: nothing in it knows the bench's own laws). In units of the training power range P_r:

- heat balance, first order with losses that grow faster than linearly with temperature:
  ``τ·dθ/dt = P/P_r − θ − β·θ²`` (θ is a temperature in units of the power that holds it at steady state when
  β = 0);
- rate-independent hysteresis on θ, a generalized Prandtl–Ishlinskii model: play operators of radii r_j (r_0 = 0:
  no hysteresis) on θ, each followed by a piecewise-linear map (hinge functions at knots over θ's range):
  ``d = c_session + Σ_j Σ_k w_jk·max(0, play_rj(θ) − c_k)``. The play operators give the loops; the hinges give the
  material's nonlinear major curve (nylon's acceleration above its glass transition, nitinol's sigmoid).

Identification, by least squares on the training time series: for fixed (τ, β) the model is linear in (w, c), solved
by ridge-regularized least squares (one offset per session, since each session's displacement has its own zero);
(τ, β) are found by Nelder–Mead on that profile. Only samples inside the training transitions enter the loss; the
whole power log of a session is replayed to reach them (the power history is what the runner knows; the responses
of held-out moves are never used).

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
from scipy.optimize import brentq, minimize

from pipeline.hysteresis import play_step
from pipeline.jit import available as jit_available
from pipeline.jit import jit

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


#: series at least this long are stepped by the compiled loops (:mod:`pipeline.jit`: the same arithmetic, bit for
#: bit); the identification replays whole sessions ~80 times, while a move's plan replays a few hundred samples,
#: for which compiling (≈0.5 s a process) would cost more than it saves
COMPILE_FROM = 5000


def _theta_steps(power_norm: np.ndarray, dts: np.ndarray, theta0: float, tau: float, beta: float,
                 out: np.ndarray) -> None:
    th = theta0
    for k in range(power_norm.shape[0]):
        p = power_norm[k]
        h = dts[k] / (2.0 * tau)
        th += h * (p - th - beta * th * th)
        th += h * (p - th - beta * th * th)
        out[k] = th


def _play_steps(theta: np.ndarray, radii: np.ndarray, states: np.ndarray, out: np.ndarray) -> None:
    for k in range(theta.shape[0]):  # pipeline.hysteresis.play_step, written out for numba
        value = theta[k]
        for j in range(radii.shape[0]):
            lower = value - radii[j]
            if states[j] < lower:
                states[j] = lower
            else:
                upper = value + radii[j]
                if states[j] > upper:
                    states[j] = upper
            out[k, j] = states[j]


def _theta(power_norm: np.ndarray, dt: np.ndarray | float, theta0: float, tau: float, beta: float) -> np.ndarray:
    """θ after each sample's power was applied for its interval (two Euler sub-steps per interval)."""
    out = np.empty(len(power_norm))
    if len(power_norm) >= COMPILE_FROM and jit_available():
        dts = np.ascontiguousarray(np.broadcast_to(np.asarray(dt, float), power_norm.shape))
        jit(_theta_steps)(np.ascontiguousarray(power_norm, dtype=float), dts, float(theta0), float(tau),
                          float(beta), out)
        return out
    th = theta0
    dts = np.broadcast_to(np.asarray(dt, float), power_norm.shape).tolist()
    for k, p in enumerate(power_norm.tolist()):
        h = dts[k] / (2.0 * tau)
        th += h * (p - th - beta * th * th)
        th += h * (p - th - beta * th * th)
        out[k] = th
    return out


def _plays(theta: np.ndarray, radii: Sequence[float], start: Sequence[float]) -> tuple[np.ndarray, list[float]]:
    """(T, J) play-operator outputs along ``theta`` from the ``start`` states; and the final states."""
    out = np.empty((len(theta), len(radii)))
    if len(theta) >= COMPILE_FROM and len(start) == len(radii) and jit_available():
        final = np.array(start, dtype=float)
        jit(_play_steps)(np.ascontiguousarray(theta, dtype=float), np.array(radii, dtype=float), final, out)
        return out, final.tolist()
    states = list(start)
    for k, value in enumerate(theta.tolist()):
        play_step(states, radii, value)
        out[k] = states
    return out, states


class HeatHysteresisModel:
    """Identified first-order heat balance + generalized Prandtl–Ishlinskii hysteresis (see the module docstring)."""

    def __init__(self, radii: int = 5, knots: int = 8, ridge: float = 1e-6, dt_s: float = 0.1) -> None:
        self.n_radii, self.n_knots, self.ridge, self.dt_s = radii, knots, ridge, dt_s

    # ------------------------------------------------------------------------------------------------ structure
    def _layout(self, theta_lo: float, theta_hi: float) -> None:
        span = max(theta_hi - theta_lo, 1e-6)
        self.radii_ = [0.0] + [0.25 * span * (j + 1) / self.n_radii for j in range(self.n_radii)]
        self.knots_ = np.linspace(theta_lo - 0.25 * span, theta_hi, self.n_knots, endpoint=False)

    def _features(self, plays: np.ndarray) -> np.ndarray:
        """(T, J·K) hinge features of every play output."""
        return np.maximum(plays[:, :, None] - self.knots_[None, None, :], 0.0).reshape(len(plays), -1)

    @staticmethod
    def _steady(power_norm: float, beta: float) -> float:
        return power_norm if beta < 1e-12 else (-1.0 + np.sqrt(1.0 + 4.0 * beta * power_norm)) / (2.0 * beta)

    # ------------------------------------------------------------------------------------------------ fitting
    def fit(self, sessions: Sequence[SessionSeries], power_range_w: tuple[float, float],
            tau0_s: float = 10.0) -> HeatHysteresisModel:
        if not any(s.use.any() for s in sessions):
            raise ValueError("the model baseline has no training samples to fit")
        self.p_range_ = (float(power_range_w[0]), float(power_range_w[1]))
        self.p_scale_ = max(self.p_range_[1], 1e-9)
        prepared = []
        for s in sessions:
            dt = np.diff(s.t_s, prepend=s.t_s[0] - (s.t_s[1] - s.t_s[0]))
            prepared.append((s, s.power_w / self.p_scale_, dt))
        targets = np.concatenate([s.displacement_mm[s.use] for s, _, _ in prepared])
        onehot = np.concatenate([np.full(int(s.use.sum()), i) for i, (s, _, _) in enumerate(prepared)])
        onehot = (onehot[:, None] == np.arange(len(prepared))[None, :]).astype(float)

        def solve(log_tau: float, log_beta: float) -> tuple[float, np.ndarray]:
            tau, beta = float(np.exp(log_tau)), float(np.exp(log_beta))
            self._layout(self._steady(self.p_range_[0] / self.p_scale_, beta), self._steady(1.0, beta))
            blocks = []
            for s, p, dt in prepared:
                theta = _theta(p, dt, 0.0, tau, beta)
                plays, _ = _plays(theta, self.radii_, [0.0] * len(self.radii_))
                blocks.append(self._features(plays[s.use]))
            design = np.hstack([np.vstack(blocks), onehot])
            gram = design.T @ design
            gram[np.diag_indices(len(gram) - onehot.shape[1])] += self.ridge * len(design)  # not the offsets
            coef = np.linalg.solve(gram, design.T @ targets)
            residual = float(np.sqrt(np.mean((design @ coef - targets) ** 2)))
            return residual, coef

        start = np.array([np.log(max(tau0_s, 0.05)), np.log(0.1)])
        best = minimize(lambda v: solve(float(v[0]), float(v[1]))[0], start, method="Nelder-Mead",
                        options={"xatol": 0.02, "fatol": 1e-5, "maxiter": 80})
        self.tau_s_, self.beta_ = float(np.exp(best.x[0])), float(np.exp(best.x[1]))
        self.rmse_mm_, coef = solve(float(best.x[0]), float(best.x[1]))
        n_feat = len(self.radii_) * len(self.knots_)
        self.weights_ = coef[:n_feat]
        self.offsets_ = {s.name: float(coef[n_feat + i]) for i, (s, _, _) in enumerate(prepared)}
        return self

    # ------------------------------------------------------------------------------------------------ use
    def _replay(self, history: History) -> tuple[float, list[float]]:
        """θ and play states at the end of ``history`` (from rest)."""
        theta, states = 0.0, [0.0] * len(self.radii_)
        for power, duration in history:
            n = max(1, int(round(duration / self.dt_s)))
            th = _theta(np.full(n, power / self.p_scale_), duration / n, theta, self.tau_s_, self.beta_)
            _, states = _plays(th, self.radii_, states)
            theta = float(th[-1])
        return theta, states

    def _output(self, plays: np.ndarray) -> np.ndarray:
        return self._features(plays) @ self.weights_

    def _change(self, theta0: float, states: list[float], power_w: float, duration_s: float) -> np.ndarray:
        n = max(1, int(round(duration_s / self.dt_s)))
        theta = _theta(np.full(n, power_w / self.p_scale_), duration_s / n, theta0, self.tau_s_, self.beta_)
        plays, _ = _plays(theta, self.radii_, states)
        start = self._output(np.asarray(states, float)[None, :])[0]
        return self._output(plays) - start

    def predict_change(self, history: History, power_w: float, duration_s: float) -> np.ndarray:
        """The model's displacement change (mm) after each ``dt_s`` of holding ``power_w`` for ``duration_s``."""
        theta0, states = self._replay(history)
        return self._change(theta0, states, power_w, duration_s)

    def power(self, history: History, change_mm: float, duration_s: float) -> tuple[float, bool]:
        """The constant power whose predicted change over ``duration_s`` is ``change_mm``; and whether it lies
        inside the trained range (False: the nearest end of the range, which cannot reach the change)."""
        lo, hi = self.p_range_
        theta0, states = self._replay(history)

        def miss(power: float) -> float:
            return float(self._change(theta0, states, power, duration_s)[-1] - change_mm)

        f_lo, f_hi = miss(lo), miss(hi)
        if f_lo >= 0:
            return lo, f_lo == 0
        if f_hi <= 0:
            return hi, f_hi == 0
        return float(brentq(miss, lo, hi, xtol=1e-4 * (hi - lo), maxiter=60)), True

    def summary(self) -> dict:
        return {"tau_s": round(self.tau_s_, 3), "beta": round(self.beta_, 4), "fit_rmse_mm": round(self.rmse_mm_, 4),
                "play_radii": len(self.radii_), "knots": len(self.knots_), "power_range_w": list(self.p_range_)}
