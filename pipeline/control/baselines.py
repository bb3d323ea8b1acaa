"""The controllers a practitioner would use instead of the ensemble, fitted on exactly the data the evaluated
ensemble had (its ``data_ids``), each answering the runner's move request (:class:`MoveRequest`) with a power.

- :class:`StaticInverse`: the steady-state displacement-vs-power curve (each transition's fitted Df against the
  power that produced it, averaged per power level), inverted by interpolation. What a beginner would use.
- :class:`BranchInverse`: separate heating and cooling curves, chosen by the direction of the requested move;
  this captures hysteresis that a single curve averages away.
- :class:`GPInverse`: a Gaussian-process regression from the scalar state a user knows (start, target, the planned
  trajectory's end, direction, previous move, duration) to the power (scikit-learn's ``GaussianProcessRegressor``,
  anisotropic RBF plus noise, hyperparameters by marginal likelihood on the training data alone).
- :class:`ModelInverse`: the identified heat balance + Prandtl–Ishlinskii model (:mod:`pipeline.control.identified`),
  inverted for each move by replaying the power history the runner knows.

Every class follows scikit-learn's shape (``fit`` returns ``self``, fitted attributes end in ``_``) and has
``power(request) -> (power W, spread W)``, the interface of the runner's planner (spread 0 where a controller has
none).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from pipeline.control.identified import HeatHysteresisModel, SessionSeries
from pipeline.fit import exponential
from pipeline.model.numpy_ensemble import (
    branch_curves,
    branch_power,
    invert_curve,
    move_state,
    request_move,
    steady_curve,
)
from pipeline.model.stack import fit_gp
from pipeline.runner import MoveRequest


class StaticInverse:
    """One steady-state curve for both directions."""

    name = "static"

    def fit(self, context: pd.DataFrame) -> StaticInverse:
        self.p_, self.d_ = steady_curve(context.target_power_w.to_numpy(), context.df_mm.to_numpy())
        return self

    def power(self, request: MoveRequest) -> tuple[float, float]:
        return float(invert_curve(self.p_, self.d_, request.df_mm)), 0.0


class BranchInverse:
    """A heating curve and a cooling curve; the move's direction picks one."""

    name = "branch"

    def fit(self, context: pd.DataFrame) -> BranchInverse:
        # the same curves a residual ensemble corrects (train.prior: branch), defined once
        self.curves_ = branch_curves(context.direction, context.target_power_w, context.df_mm)
        return self

    def power(self, request: MoveRequest) -> tuple[float, float]:
        return float(branch_power(self.curves_, request.di_mm, request.df_mm)[0]), 0.0


def planned_end_mm(context: pd.DataFrame) -> np.ndarray:
    """The trajectory's displacement at the end of each move of ``context`` (its fitted exponential at the move's
    duration: the dataset's last trajectory point)."""
    return exponential(context.duration_s.to_numpy(float), context.di_mm.to_numpy(float),
                       context.df_mm.to_numpy(float), context.tau_s.to_numpy(float), context.delay_s.to_numpy(float))


class GPInverse:
    """Gaussian-process regression of the power on the scalar state a user knows."""

    name = "gp"

    def __init__(self, restarts: int = 2, seed: int = 0) -> None:
        self.restarts = restarts
        self.seed = seed

    def fit(self, context: pd.DataFrame) -> GPInverse:
        self.model_: Any = fit_gp(context, self.restarts, self.seed)  # the same GP a stacked ensemble carries
        return self

    def predict(self, request: MoveRequest) -> tuple[float, float]:
        """The posterior mean power and its standard deviation."""
        try:  # the state a stacked ensemble's GP reads of the same request (one rule)
            x = move_state(request_move(request), 1)
        except ValueError as e:
            raise ValueError(f"move {request.index}: the gp baseline needs the planned trajectory's shape (tau_s, "
                             f"delay_s) or a trajectory that spans the move's {request.move_s:g} s ({e})") from None
        mean, std = self.model_.predict(x, return_std=True)
        return float(mean[0]), float(std[0])

    def power(self, request: MoveRequest) -> tuple[float, float]:
        # the runner's std refusal is the ensemble's: a GP's posterior std is not on the same footing, so it is
        # reported (predict) but not handed to the planner
        return self.predict(request)[0], 0.0


class ModelInverse:
    """The identified heat balance + hysteresis model, inverted along the runner's power history."""

    name = "model"

    def __init__(self, radii: int = 5, knots: int = 8) -> None:
        self.radii, self.knots = radii, knots

    def fit(self, sessions: list[SessionSeries], power_range_w: tuple[float, float], tau0_s: float) -> ModelInverse:
        self.model_ = HeatHysteresisModel(self.radii, self.knots).fit(sessions, power_range_w, tau0_s)
        return self

    def power(self, request: MoveRequest) -> tuple[float, float]:
        power, _ = self.model_.power(request.history, request.df_mm - request.di_mm, request.move_s)
        return power, 0.0
