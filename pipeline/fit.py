"""The τ-fit: each transition denoised as d(t) = Df + (Di − Df)·exp(−t/τ) (the paper's model).

``t`` is measured from the power step (the first sample at the new setting), not from wherever a segment's
data happen to start, and the model may start late: with a dead time ``delay`` it holds Di until
``t = delay`` and relaxes after it, ``d(t) = Df + (Di − Df)·exp(−max(t − delay, 0)/τ)``. Thermal actuators
have such a lag (heat must flow before the material moves, and hysteresis holds the strain after a reversal);
without it the fitted Di overshoots the real start. ``max_delay_s = 0`` gives the paper's model exactly.

The fit is a bounded least-squares problem in (Di, Df, τ, delay). The model is linear in Di and Df for fixed
(τ, delay), so every segment is first solved exactly on a grid of log τ × delay (variable projection,
vectorized over all segments, so no initial guess can trap it in a local minimum), then polished with
``scipy.optimize.least_squares`` within the bounds. The standard error of τ comes from the Jacobian there.
Its settings are ``params.yaml: denoise`` (:class:`pipeline.config.DenoiseSection`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from pipeline.config import DenoiseSection

REJECT_FEW_POINTS = "too few points"
REJECT_MISSING = "too many missing samples"
REJECT_NO_CONVERGENCE = "fit did not converge"
REJECT_FLAT = "flat"
REJECT_REVERSED = "reversed"
REJECT_NOT_MONOTONE = "not monotone enough"
REJECT_TAU_BOUND = "tau at a bound"
REJECT_POOR_FIT = "poor fit"
REJECT_UNIDENTIFIED = "tau not identified"

#: The denoise stage's table (``segments.parquet``): one row per transition, its fit, status and rejection reason.
SEGMENT_COLUMNS = ("session", "dwell_s", "index", "t0_s", "duration_s", "p_before_w", "p_from_w", "p_to_w",
                   "direction", "prev_direction", "di_mm", "df_mm", "tau_s", "tau_se_s", "delay_s", "rmse_mm", "r2",
                   "n_points", "monotonicity", "status", "reason", "r_start_ohm", "r_prev_start_ohm", "r_rest_ohm",
                   "history_w", "history_s")


def exponential(t: np.ndarray, di: float, df: float, tau: float, delay: float = 0.0) -> np.ndarray:
    """The trajectory model: the paper's exponential, optionally after a dead time ``delay``."""
    return df + (di - df) * np.exp(-np.maximum(np.asarray(t, dtype=float) - delay, 0.0) / tau)


@dataclass
class Segment:
    """One transition: samples after a power step, ``t`` from the step, NaN where not measured."""

    session: str
    index: int
    t0_s: float
    t: np.ndarray
    y: np.ndarray
    p_from: float
    p_to: float

    @property
    def direction(self) -> str:
        return "heating" if self.p_to > self.p_from else "cooling"


@dataclass
class FitResult:
    di: float = math.nan
    df: float = math.nan
    tau: float = math.nan
    tau_se: float = math.nan
    delay: float = 0.0
    rmse: float = math.nan
    r2: float = math.nan
    n_points: int = 0
    monotonicity: float = math.nan
    status: str = "ok"
    reason: str = ""
    extra: dict = field(default_factory=dict)


def _padded(segments: list[Segment]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = max(len(s.t) for s in segments)
    t = np.zeros((len(segments), n))
    y = np.zeros((len(segments), n))
    w = np.zeros((len(segments), n))
    for i, s in enumerate(segments):
        ok = np.isfinite(s.y)
        t[i, : len(s.t)] = s.t
        y[i, : len(s.t)] = np.where(ok, s.y, 0.0)
        w[i, : len(s.t)] = ok
    return t, y, w


def _profile_sse(t: np.ndarray, y: np.ndarray, w: np.ndarray, tau: np.ndarray,
                 delay: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For candidate (τ, delay) pairs of shape (G,): SSE, Df and A = Di − Df of the exact linear fit, each (S, G)."""
    u = np.maximum(t[:, None, :] - delay[None, :, None], 0.0)
    e = np.exp(-u / tau[None, :, None]) * w[:, None, :]  # (S, G, N), zero where unmeasured
    n = w.sum(axis=1)[:, None]
    se, see = e.sum(axis=2), (e * e).sum(axis=2)
    sy, syy = (w * y).sum(axis=1)[:, None], (w * y * y).sum(axis=1)[:, None]
    sey = (e * y[:, None, :]).sum(axis=2)
    det = n * see - se * se
    det = np.where(np.abs(det) < 1e-12, np.nan, det)
    df = (see * sy - se * sey) / det
    a = (n * sey - se * sy) / det
    sse = syy - df * sy - a * sey
    return np.where(np.isfinite(sse), sse, np.inf), df, a


def _initial_fits(segments: list[Segment], settings: DenoiseSection, chunk: int = 16) -> np.ndarray:
    """(Di, Df, τ, delay) per segment at the best point of the (τ, delay) grid, vectorized over segments."""
    tau_lo, tau_hi = settings.tau_bounds_s
    taus = np.exp(np.linspace(math.log(tau_lo), math.log(tau_hi), settings.grid_size))
    delays = np.linspace(0.0, settings.max_delay_s, settings.delay_grid_size if settings.max_delay_s > 0 else 1)
    tau_grid, delay_grid = (g.ravel() for g in np.meshgrid(taus, delays))
    out = np.empty((len(segments), 4))
    for start in range(0, len(segments), chunk):
        part = segments[start: start + chunk]
        t, y, w = _padded(part)
        sse, df, amp = _profile_sse(t, y, w, tau_grid, delay_grid)
        best = np.argmin(sse, axis=1)
        rows = np.arange(len(part))
        out[start: start + len(part)] = np.column_stack(
            [df[rows, best] + amp[rows, best], df[rows, best], tau_grid[best], delay_grid[best]])
    return out


def monotonicity(y: np.ndarray, window: int = 10) -> float:
    """Net change over total variation of the moving-averaged samples (1 = perfectly monotone)."""
    y = y[np.isfinite(y)]
    if len(y) < window + 2:
        return 0.0
    smooth = np.convolve(y, np.ones(window) / window, mode="valid")
    total = np.abs(np.diff(smooth)).sum()
    return float(abs(smooth[-1] - smooth[0]) / total) if total > 0 else 0.0


def _polish(seg: Segment, start: np.ndarray, settings: DenoiseSection) -> tuple[np.ndarray, np.ndarray, bool]:
    """Bounded least squares from the grid's best point; returns (Di, Df, τ, delay), the Jacobian, success."""
    ok = np.isfinite(seg.y)
    t, y = seg.t[ok], seg.y[ok]
    free_delay = settings.max_delay_s > 0

    def unpack(p: np.ndarray) -> tuple[float, float, float, float]:
        return p[0], p[1], p[2], (p[3] if free_delay else 0.0)

    def residual(p: np.ndarray) -> np.ndarray:
        return exponential(t, *unpack(p)) - y

    def jacobian(p: np.ndarray) -> np.ndarray:
        di, df, tau, delay = unpack(p)
        u = np.maximum(t - delay, 0.0)
        e = np.exp(-u / tau)
        cols = [e, 1 - e, (di - df) * e * u / tau**2]
        if free_delay:
            cols.append((di - df) * e * (t > delay) / tau)
        return np.column_stack(cols)

    span = max(1.0, float(np.ptp(y)) * 10)
    lower = [y.min() - span, y.min() - span, settings.tau_bounds_s[0]] + ([0.0] if free_delay else [])
    upper = [y.max() + span, y.max() + span, settings.tau_bounds_s[1]] + ([settings.max_delay_s] if free_delay else [])
    x0 = start[: len(lower)]
    x0 = np.clip(x0, np.array(lower) + 1e-9, np.array(upper) - 1e-9)
    sol = least_squares(residual, x0, jac=jacobian, bounds=(lower, upper), method="trf", x_scale="jac")
    params = np.append(sol.x, 0.0) if not free_delay else sol.x
    return params, jacobian(sol.x), bool(sol.success and np.all(np.isfinite(sol.x)))


def fit_segments(segments: list[Segment], settings: DenoiseSection) -> list[FitResult]:
    """Fit every segment and decide whether it is accepted (``ok``) or ``rejected`` with a reason."""
    results = [FitResult() for _ in segments]
    fittable = []
    for seg, res in zip(segments, results):
        valid = np.isfinite(seg.y)
        res.n_points = int(valid.sum())
        if res.n_points < settings.min_points:
            res.status, res.reason = "rejected", f"{REJECT_FEW_POINTS} ({res.n_points} < {settings.min_points})"
        elif valid.mean() < settings.min_valid_fraction:
            res.status, res.reason = "rejected", f"{REJECT_MISSING} ({1 - valid.mean():.0%} missing)"
        else:
            fittable.append(seg)
    starts = _initial_fits(fittable, settings) if fittable else np.empty((0, 4))
    by_id = {id(s): x for s, x in zip(fittable, starts)}
    for seg, res in zip(segments, results):
        if id(seg) not in by_id:
            continue
        p, jac, converged = _polish(seg, by_id[id(seg)], settings)
        if not converged:
            res.status, res.reason = "rejected", REJECT_NO_CONVERGENCE
            continue
        res.di, res.df, res.tau, res.delay = (float(v) for v in p)
        ok = np.isfinite(seg.y)
        resid = exponential(seg.t[ok], *p) - seg.y[ok]
        dof = max(1, res.n_points - 3)
        sigma2 = float(resid @ resid) / dof
        try:
            res.tau_se = float(math.sqrt(max(0.0, np.linalg.inv(jac.T @ jac)[2, 2] * sigma2)))
        except np.linalg.LinAlgError:
            res.tau_se = math.inf
        res.rmse = float(np.sqrt(np.mean(resid**2)))
        var = float(np.var(seg.y[ok]))
        res.r2 = 1.0 - float(np.mean(resid**2)) / var if var > 0 else 0.0
        res.monotonicity = monotonicity(seg.y)
        expected = 1.0 if seg.direction == "heating" else -1.0
        stroke = res.df - res.di
        if abs(stroke) < settings.flat_mm:
            res.status = "rejected"
            res.reason = f"{REJECT_FLAT} (|Df − Di| = {abs(stroke):.3f} mm < {settings.flat_mm})"
        elif math.copysign(1.0, stroke) != expected:
            res.status, res.reason = "rejected", f"{REJECT_REVERSED} ({seg.direction} but moves the other way)"
        elif res.monotonicity < settings.min_monotonicity:
            res.status, res.reason = "rejected", f"{REJECT_NOT_MONOTONE} ({res.monotonicity:.2f})"
        elif res.tau <= settings.tau_bounds_s[0] * 1.01 or res.tau >= settings.tau_bounds_s[1] * 0.99:
            res.status, res.reason = "rejected", f"{REJECT_TAU_BOUND} (τ = {res.tau:.3g} s)"
        elif res.tau_se > settings.max_tau_rel_se * res.tau:
            # a segment that covers a small fraction of τ fits a near-straight line: its asymptote Df is an
            # extrapolation (measured: −4.1 mm for a move that ended at +0.2 mm) and would poison the envelope
            res.status = "rejected"
            res.reason = f"{REJECT_UNIDENTIFIED} (τ = {res.tau:.3g} ± {res.tau_se:.2g} s)"
        elif res.r2 < settings.min_r2:
            res.status, res.reason = "rejected", f"{REJECT_POOR_FIT} (R² = {res.r2:.3f} < {settings.min_r2})"
    return results


def split_transitions(t_s: np.ndarray, set_power_w: np.ndarray, displacement_mm: np.ndarray,
                      session: str) -> list[Segment]:
    """Cut a uniform time series into transitions at every change of the set power.

    The hold before the first change has no 'from' level and is not a transition; the last transition runs to
    the end of the series.
    """
    changes = np.flatnonzero(np.abs(np.diff(set_power_w)) > 1e-9) + 1
    bounds = np.append(changes, len(t_s))
    segments = []
    for k, (a, b) in enumerate(zip(bounds[:-1], bounds[1:])):
        segments.append(Segment(session, k, float(t_s[a]), t_s[a:b] - t_s[a], displacement_mm[a:b].astype(float),
                                float(set_power_w[a - 1]), float(set_power_w[a])))
    return segments
