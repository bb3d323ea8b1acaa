"""How many millimetres a watt is worth: the sensitivity that prices a power error as the displacement error the user
sees, for the displacement loss (its weights) and for every score a choice after training is made on.

``train.sensitivity`` picks how it is read: one steady-state curve of all moves (``pooled``), each move's own
hysteresis branch's curve (``branch``), the branch's planned trajectory (``trajectory``: the RMS of ∂d/∂P along the
level's typical move), or that trajectory's plant itself (``forward``: a score's error is the displacement the
wrong power makes along the planned move, not its tangent times the power error; the loss keeps the tangent).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from pipeline.dataset import Dataset

KINDS = ("pooled", "branch", "trajectory", "forward")


def heating_moves(context: pd.DataFrame) -> np.ndarray:
    """(rows,) whether each move's target lies above its start: the direction a stack's weight and the GP's state
    read (the runner knows a move's start and target, not which branch the recording labelled it with)."""
    return context.df_mm.to_numpy(float) > context.di_mm.to_numpy(float)


@dataclass(frozen=True)
class LevelPlant:
    """One branch's τ-fit plant per power level, d(t) = D(P) + (Di − D(P))·exp(−(t − δ)/τ(P)) after the dead time δ:
    D the level's mean end point made non-decreasing, τ its median fitted τ (its scatter is heavy-tailed: nylon's
    1.6 W heating moves, 29.6 ± 29.8 s), and its typical move (Di − D, duration, δ: their means). Between levels every
    quantity is linear in the power; beyond the trained levels it holds the end level's (the material saturates)."""

    power_w: np.ndarray
    end_mm: np.ndarray
    tau_s: np.ndarray
    move_mm: np.ndarray
    duration_s: np.ndarray
    delay_s: np.ndarray

    @classmethod
    def of_moves(cls, power_w: np.ndarray, moves: pd.DataFrame) -> LevelPlant:
        """The plant of one branch's moves: their target powers and contexts (di_mm, df_mm, tau_s, duration_s,
        delay_s)."""
        frame = moves.assign(p=np.round(np.asarray(power_w, float), 6), move=moves.di_mm - moves.df_mm).groupby("p")
        mean_end = frame.df_mm.mean()
        return cls(mean_end.index.to_numpy(float), np.maximum.accumulate(mean_end.to_numpy(float)),
                   np.maximum(frame.tau_s.median().to_numpy(float), 1e-6), frame.move.mean().to_numpy(float),
                   frame.duration_s.mean().to_numpy(float), frame.delay_s.mean().to_numpy(float))

    def _at(self, values: np.ndarray, power_w: np.ndarray) -> np.ndarray:
        return np.interp(np.asarray(power_w, float), self.power_w, values)

    def tangent_rms(self, points: int = 100) -> np.ndarray:
        """Per level, the RMS of ∂d/∂P over its typical move's ``points`` planned samples:

            ∂d/∂P = D′(P)·(1 − e) + (Di − D(P))·e·(t − δ)/τ²·τ′(P),  e = exp(−(t − δ)/τ),

        D′ and τ′ by finite differences over the levels."""
        d_end, d_tau = np.gradient(self.end_mm, self.power_w), np.gradient(self.tau_s, self.power_w)
        t = np.array([np.linspace(0.0, d, points) for d in self.duration_s])
        since = np.maximum(t - self.delay_s[:, None], 0.0)
        decay = np.exp(-since / self.tau_s[:, None])
        slope = d_end[:, None] * (1.0 - decay) \
            + self.move_mm[:, None] * decay * since / self.tau_s[:, None] ** 2 * d_tau[:, None]
        return np.sqrt(np.mean(slope ** 2, axis=1))

    def trajectories(self, power_w: np.ndarray, planned_w: np.ndarray, points: int = 100) -> np.ndarray:
        """(moves, points): the displacement along each move planned for ``planned_w`` (its start, duration and dead
        time: the typical move at that power) when ``power_w`` is held instead."""
        planned = np.asarray(planned_w, float)
        start = self._at(self.end_mm, planned) + self._at(self.move_mm, planned)
        t = np.linspace(0.0, 1.0, points)[None, :] * self._at(self.duration_s, planned)[:, None]
        since = np.maximum(t - self._at(self.delay_s, planned)[:, None], 0.0)
        end = self._at(self.end_mm, power_w)[:, None]
        return end + (start[:, None] - end) * np.exp(-since / self._at(self.tau_s, power_w)[:, None])

    def errors_mm(self, predicted_w: np.ndarray, target_w: np.ndarray, points: int = 100) -> np.ndarray:
        """Each move's displacement error through the plant: the RMS over its planned move of d(t; predicted) −
        d(t; target). Not the tangent times the power error: where the branch bends (nitinol's martensite finish,
        its austenite finish) a large power error costs what the curve between the two powers says."""
        target = np.asarray(target_w, float)
        gap = self.trajectories(predicted_w, target, points) - self.trajectories(target, target, points)
        return np.sqrt(np.mean(gap ** 2, axis=1))


@dataclass(frozen=True)
class Sensitivity:
    """How many millimetres a watt is worth at each power: |dD/dP| of the training data's steady-state curve (the
    end point Df against the power that produced it, averaged per level, made monotone).

    A watt moves nitinol ~25 mm on its steep transformation and nylon ~2 mm, so a squared power error weighted by
    (dD/dP)² is, to first order, the squared displacement error the user sees. A move travels one hysteresis branch,
    so with ``heating`` and ``cooling`` (``train.sensitivity: branch``) a move's slope is its own branch's curve's,
    read by the runner's rule (:func:`heating_moves`: the target above the start). One curve of both branches
    averages two end points per level that can lie millimetres apart (nitinol's hysteresis): its slope then goes
    flat between them (1.9 mm/W at nitinol's 0.16 W, where either branch rises 31–33 mm/W).

    The user feels the whole trajectory, not only its end: ``trajectory`` prices a move along it
    (:meth:`of_trajectories`). Where the end point saturates (nitinol's austenite finish, 3.1–3.6 mm/W) the power
    still sets how fast the move gets there (the fit moves' τ falls from 0.99 to 0.53 s between 0.22 and 0.26 W).

    A tangent is right for a small power error only. ``forward`` keeps the trajectory's tangent for the loss's
    weights and scores a move's error through its branch's plant (:meth:`LevelPlant.errors_mm`): a prior that inverts
    a flat stretch of nitinol's cooling curve to 0.06 W for a 0.12 W move misses by 3.5 mm to first order, by what
    the curve between them says through the plant.
    """

    power_w: np.ndarray
    slope_mm_per_w: np.ndarray
    heating: Sensitivity | None = None
    cooling: Sensitivity | None = None
    plant: LevelPlant | None = None  # a branch's plant (of_trajectories), for ``forward`` errors
    forward: bool = False  # errors_mm through each branch's plant
    floor_mm_per_w: float = 0.0  # the least a watt costs (a flat stretch of the curve still costs something)

    @classmethod
    def from_dataset(cls, train: Dataset, kind: str = "pooled") -> Sensitivity:
        """The curve of ``train``'s moves and, for ``kind`` ``branch``, ``trajectory`` or ``forward``, one per
        direction (a direction with fewer than two power levels gets the pooled curve)."""
        pooled = cls.of_curve(train.targets, train.context.df_mm.to_numpy(float))
        if kind == "pooled":
            return pooled
        if kind not in KINDS:
            raise ValueError(f"sensitivity {kind!r}: the kinds are {', '.join(KINDS)}")
        heating = heating_moves(train.context)
        curves = {name: (cls.of_curve(train.targets[rows], train.context.df_mm.to_numpy(float)[rows])
                         if kind == "branch" else cls.of_trajectories(train.targets[rows], train.context[rows]))
                  if len(np.unique(np.round(train.targets[rows], 6))) >= 2 else pooled
                  for name, rows in (("heating", heating), ("cooling", ~heating))}
        return cls(pooled.power_w, pooled.slope_mm_per_w, curves["heating"], curves["cooling"],
                   forward=kind == "forward", floor_mm_per_w=pooled.floor_mm_per_w)

    @classmethod
    def of_trajectories(cls, power_w: np.ndarray, moves: pd.DataFrame, points: int = 100) -> Sensitivity:
        """|∂d/∂P| along each level's typical planned move, for the moves of one branch (their target powers and
        contexts, ≥ 2 levels): :meth:`LevelPlant.tangent_rms` of the branch's plant, which travels with it."""
        plant = LevelPlant.of_moves(power_w, moves)
        rms = plant.tangent_rms(points)
        floor = 0.1 * float(np.mean(rms))  # as of_curve: a flat stretch still costs
        return cls(plant.power_w, np.maximum(rms, floor), plant=plant, floor_mm_per_w=floor)

    @classmethod
    def of_curve(cls, power_w: np.ndarray, df_mm: np.ndarray) -> Sensitivity:
        """|dD/dP| of the steady-state curve of (power, Df) pairs: Df averaged per level, made non-decreasing."""
        frame = pd.Series(np.asarray(df_mm, float)).groupby(np.round(np.asarray(power_w, float), 6)).mean()
        p, d = frame.index.to_numpy(float), np.maximum.accumulate(frame.to_numpy(float))
        if len(p) < 2:
            return cls(np.array([0.0, 1.0]), np.ones(2))
        slope = np.abs(np.gradient(d, p))
        floor = 0.1 * float(np.mean(slope))  # a flat stretch of the curve still costs something
        return cls(p, np.maximum(slope, floor), floor_mm_per_w=floor)

    def at(self, power_w: np.ndarray, heating: np.ndarray | None = None) -> np.ndarray:
        """|dD/dP| (mm/W) at each power (held constant beyond the trained levels), on each move's branch where
        ``heating`` (rows,) says which and the curves are per branch."""
        power = np.asarray(power_w, float)
        if heating is None or self.heating is None or self.cooling is None:
            return np.interp(power, self.power_w, self.slope_mm_per_w)
        return np.where(np.asarray(heating, bool), self.heating.at(power), self.cooling.at(power))

    def weights(self, power_w: np.ndarray, reference_w: np.ndarray, heating: np.ndarray | None = None,
                reference_heating: np.ndarray | None = None) -> np.ndarray:
        """(dD/dP)² at ``power_w``, in units of its mean over ``reference_w`` (the training targets): the loss keeps
        its scale, so the L2 weights mean what they meant for the power loss."""
        return self.at(power_w, heating) ** 2 / float(np.mean(self.at(reference_w, reference_heating) ** 2))

    def weights_of(self, data: Dataset, reference: Dataset) -> np.ndarray:
        """:meth:`weights` of ``data``'s moves against ``reference``'s (the training rows), each on its branch."""
        return self.weights(data.targets, reference.targets, heating_moves(data.context),
                            heating_moves(reference.context))

    def errors_mm(self, predicted_w: np.ndarray, target_w: np.ndarray,
                  heating: np.ndarray | None = None) -> np.ndarray:
        """Each move's displacement error (mm): to first order, |dD/dP at the target| × |power error|; with
        ``forward`` and the moves' directions, through its branch's plant (at least the branch's floor per watt)."""
        target, predicted = np.asarray(target_w, float), np.asarray(predicted_w, float)
        errors = np.abs(self.at(target, heating) * (predicted - target))
        if not self.forward or heating is None or self.heating is None or self.cooling is None:
            return errors
        rows_heating = np.asarray(heating, bool)
        for rows, branch in ((rows_heating, self.heating), (~rows_heating, self.cooling)):
            if branch.plant is not None and rows.any():
                errors[rows] = np.maximum(branch.plant.errors_mm(predicted[rows], target[rows]),
                                          branch.floor_mm_per_w * np.abs(predicted[rows] - target[rows]))
        return errors

    def rmse_mm(self, predicted_w: np.ndarray, target_w: np.ndarray, heating: np.ndarray | None = None) -> float:
        """The RMS of :meth:`errors_mm` (mm)."""
        return float(np.sqrt(np.mean(self.errors_mm(predicted_w, target_w, heating) ** 2)))
