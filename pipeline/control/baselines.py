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
from pipeline.model.numpy_ensemble import branch_curves, branch_power, gp_state, invert_curve, steady_curve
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


def state_features(di: np.ndarray, df: np.ndarray, end: np.ndarray, previous: np.ndarray,
                   duration: np.ndarray) -> np.ndarray:
    """(start, target, the trajectory's end, heating, previous heating, previous cooling, duration): the state a user
    knows (:func:`pipeline.model.numpy_ensemble.gp_state`, which a stacked ensemble's GP reads too).

    The end (the planned displacement when the move's time is up) is there because the target ``df`` is the fitted
    exponential's asymptote: for a recorded move whose dwell is short against its τ that is an extrapolation, and
    its error is the largest part of a label's (nylon's recorded labels around a GP on the other four numbers, cross-
    validated by power pair: 0.40 / 0.26 / 0.13 W on the 20 / 30 / 40 s sessions; with the end, 0.11 W overall, each
    row's end from its own fitted τ, so optimistic against a plan's τ-model). The end is what was observed; the
    ensemble sees it in its trajectory input, and the baseline should too."""
    return gp_state(di, df, end, previous, duration)


def planned_end_mm(context: pd.DataFrame) -> np.ndarray:
    """The trajectory's displacement at the end of each move of ``context`` (its fitted exponential at the move's
    duration: the dataset's last trajectory point)."""
    return exponential(context.duration_s.to_numpy(float), context.di_mm.to_numpy(float),
                       context.df_mm.to_numpy(float), context.tau_s.to_numpy(float), context.delay_s.to_numpy(float))


def planned_end_of(request: MoveRequest) -> float:
    """The request's planned displacement at ``move_s``: from the plan's shape (``tau_s``, ``delay_s``) when it has
    one, else the last point of a trajectory that spans ``move_s``; anything else is refused rather than guessed."""
    if np.isfinite(request.tau_s):
        delay = request.delay_s if np.isfinite(request.delay_s) else 0.0
        return float(exponential(np.array([request.move_s]), request.di_mm, request.df_mm, request.tau_s, delay)[0])
    trajectory = np.asarray(request.trajectory, float)
    if len(trajectory) and abs(trajectory[-1, 0] - request.move_s) < 1e-6:
        return float(trajectory[-1, 1])
    raise ValueError(f"move {request.index}: the gp baseline needs the planned trajectory's shape (tau_s, delay_s) "
                     f"or a trajectory that spans the move's {request.move_s:g} s")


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
        x = state_features(np.array([request.di_mm]), np.array([request.df_mm]), np.array([planned_end_of(request)]),
                           np.array([request.previous]), np.array([request.move_s]))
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
