"""The controllers a practitioner would use instead of the ensemble, fitted on the same training transitions.

- :class:`StaticInverse`: the steady-state displacement-vs-power curve (each transition's fitted Df against the
  power that produced it, averaged per power level), inverted by interpolation.
- :class:`BranchInverse`: separate heating and cooling curves, chosen by the direction of the requested move;
  this captures hysteresis that a single curve averages away.
"""

from __future__ import annotations

import numpy as np
import pandas as pd


def _curve(powers: np.ndarray, displacements: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean displacement per power level, made non-decreasing (contraction grows with power)."""
    frame = pd.DataFrame({"p": np.round(powers, 6), "d": displacements}).groupby("p").d.mean()
    p, d = frame.index.to_numpy(dtype=float), frame.to_numpy(dtype=float)
    return p, np.maximum.accumulate(d)


def _invert(p: np.ndarray, d: np.ndarray, target: float) -> float:
    """The power whose steady displacement is ``target`` (clamped to the curve's range)."""
    # a flat stretch has no unique inverse: interpolate on strictly increasing knots
    keep = np.concatenate([[True], np.diff(d) > 1e-9])
    return float(np.interp(target, d[keep], p[keep]))


class StaticInverse:
    """One steady-state curve for both directions."""

    name = "static"

    def fit(self, context: pd.DataFrame) -> StaticInverse:
        self.p_, self.d_ = _curve(context.target_power_w.to_numpy(), context.df_mm.to_numpy())
        return self

    def power(self, di: float, df: float) -> float:
        return _invert(self.p_, self.d_, df)


class BranchInverse:
    """A heating curve and a cooling curve; the move's direction picks one."""

    name = "branch"

    def fit(self, context: pd.DataFrame) -> BranchInverse:
        self.curves_ = {}
        for direction, group in context.groupby("direction"):
            self.curves_[direction] = _curve(group.target_power_w.to_numpy(), group.df_mm.to_numpy())
        if set(self.curves_) != {"heating", "cooling"}:
            raise ValueError("the branch-aware baseline needs heating and cooling transitions")
        return self

    def power(self, di: float, df: float) -> float:
        p, d = self.curves_["heating" if df > di else "cooling"]
        return _invert(p, d, df)
