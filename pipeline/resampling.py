"""Joining a session's track and its power log onto one uniform clock.

The clock is the power log's: video time ``t`` is at ``t + video_start_in_log_s`` on it. Displacement is
interpolated linearly between tracked frames, but never across a run of lost frames longer than ``max_gap_s``
(those samples stay NaN with ``valid = False``). The power log's columns are held (zero-order hold): between
two log samples the platform applied the earlier setting, and interpolating would invent intermediate power.

Time series schema: ``t_s`` (log clock), ``set_power_w``, ``measured_power_w`` (V·I), ``voltage_v``,
``current_a``, ``resistance_ohm``, ``displacement_mm``, ``valid`` (bool).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from pipeline.errors import PipelineError

TIMESERIES_COLUMNS = ("t_s", "set_power_w", "measured_power_w", "voltage_v", "current_a", "resistance_ohm",
                      "displacement_mm", "valid")


class CoverageError(PipelineError):
    """The power log and the video do not overlap as required."""


def hold(t_log: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Zero-order hold: the value of the last log sample at or before each time."""
    idx = np.searchsorted(t_log, t, side="right") - 1
    return values[np.clip(idx, 0, len(values) - 1)]


def gap_mask(t_good: np.ndarray, t: np.ndarray, max_gap_s: float) -> np.ndarray:
    """True where ``t`` lies between two good samples at most ``max_gap_s`` apart (or on one)."""
    right = np.searchsorted(t_good, t, side="left")
    left = np.clip(right - 1, 0, len(t_good) - 1)
    right = np.clip(right, 0, len(t_good) - 1)
    on_sample = np.isclose(t_good[right], t) | np.isclose(t_good[left], t)
    return on_sample | ((t_good[right] - t_good[left]) <= max_gap_s + 1e-9) & (t_good[left] <= t) & (t <= t_good[right])


def resample(track: pd.DataFrame, log: pd.DataFrame, video_start_in_log_s: float, rate_hz: float,
             max_gap_s: float, log_name: str = "power log") -> pd.DataFrame:
    """The session's uniform time series (see the module docstring for the schema)."""
    good = track["flag"].to_numpy() != "lost"
    t_track = track["t_s"].to_numpy() + video_start_in_log_s
    if good.sum() < 2:
        raise CoverageError("fewer than two tracked frames: nothing to resample")
    t_log = log["t_s"].to_numpy()
    video_lo, video_hi = t_track[0], t_track[-1]
    step = 1.0 / rate_hz
    tolerance = max(float(np.median(np.diff(t_log))), step)
    if t_log[0] > video_lo + tolerance or t_log[-1] < video_hi - tolerance:
        raise CoverageError(f"{log_name} covers {t_log[0]:.2f}–{t_log[-1]:.2f} s but the video spans "
                            f"{video_lo:.2f}–{video_hi:.2f} s on the log clock; the log must cover the video")
    start = math.ceil(max(video_lo, t_log[0]) / step - 1e-9) * step
    t = np.arange(start, min(video_hi, t_log[-1]) + 1e-9, step)
    t = np.round(t, 9)
    tg, dg = t_track[good], track["displacement_mm"].to_numpy()[good]
    valid = gap_mask(tg, t, max_gap_s)
    displacement = np.where(valid, np.interp(t, tg, dg), np.nan)
    volts = hold(t_log, log["voltage_v"].to_numpy(), t)
    amps = hold(t_log, log["current_a"].to_numpy(), t)
    return pd.DataFrame({
        "t_s": t, "set_power_w": hold(t_log, log["set_power_w"].to_numpy(), t),
        "measured_power_w": volts * amps, "voltage_v": volts, "current_a": amps,
        "resistance_ohm": hold(t_log, log["resistance_ohm"].to_numpy(), t),
        "displacement_mm": displacement, "valid": valid,
    })
