"""The trained ensemble and τ-model evaluated with numpy alone.

This module imports nothing but numpy, so the deployment stage can copy it beside the hardware runner and the
MLflow pyfunc wrapper can serve predictions without TensorFlow. Its arithmetic is the Keras model's: input
standardization, per-member affine layers with ReLU, the output rescaled to watts.

Bundle arrays (``ensemble.npz``): ``x_mean``, ``x_std`` (features = the flattened (time, displacement) pairs),
``kernel_<l>`` (members, in, out), ``bias_<l>`` (members, out), ``y_scale``, ``y_offset`` (one value, or one per
member in a stack of ensembles that learn different quantities: :func:`join_members`) and, optionally,
``std_scale`` (the members' spread times it is the calibrated standard deviation; 1 when absent) and the branch
prior's curves ``prior_<heating|cooling>_<p|d>`` (the network then predicts the correction to the branch-aware
baseline's power: residual learning, :func:`branch_curves`) and, optionally, what the members are shrunk toward,
``stack_*`` (``train.stack``, ``finetune.stack``: each member's power becomes w·member + (1 − w)·target, the target a
Gaussian process, :class:`StackedGP`, or the branch-aware curves, :class:`StackedCurves`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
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


#: the arrays that hold one entry per member along their first axis (the output scaling may, too: :func:`join_members`)
MEMBER_ARRAYS = ("kernel_", "bias_")
OUTPUT_SCALING = ("y_scale", "y_offset")


def join_members(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Several ensembles' arrays as one ensemble of all their members, in order: the weights side by side, the
    output scaling one value per member where the parts' differ (ensembles that learn different quantities, e.g. the
    power and its correction to a prior, trained together in one vectorized model). The input standardization must
    be the same in every part; what else the parts carry (a prior, a stack, a calibration) is not joined."""
    if not parts:
        raise ValueError("no ensembles to join")
    first = parts[0]
    for part in parts[1:]:
        for key in ("x_mean", "x_std"):
            if not np.array_equal(np.asarray(part[key]), np.asarray(first[key])):
                raise ValueError(f"ensembles standardized differently ({key}) cannot be trained as one")
        if [k.shape[1:] for k in kernels(part)] != [k.shape[1:] for k in kernels(first)]:
            raise ValueError("ensembles of different layer widths cannot be trained as one")
    out: dict[str, np.ndarray] = {"x_mean": np.asarray(first["x_mean"]), "x_std": np.asarray(first["x_std"])}
    for key in first:
        if key.startswith(MEMBER_ARRAYS):
            out[key] = np.concatenate([np.asarray(part[key]) for part in parts], axis=0)
    sizes = [kernels(part)[0].shape[0] for part in parts]
    for key in OUTPUT_SCALING:
        values = [np.broadcast_to(np.asarray(part[key], float), (n,)) for part, n in zip(parts, sizes)]
        joined = np.concatenate(values)
        out[key] = np.asarray(joined[0]) if np.all(joined == joined[0]) else joined
    return out


def take_members(arrays: dict[str, np.ndarray], columns: slice) -> dict[str, np.ndarray]:
    """The ensemble of ``columns``'s members out of ``arrays`` (the inverse of :func:`join_members`): their weights,
    their output scaling (one value when theirs is one), and the shared arrays as they are."""
    out = {key: np.asarray(value)[columns] if key.startswith(MEMBER_ARRAYS) else np.asarray(value)
           for key, value in arrays.items()}
    for key in OUTPUT_SCALING:
        if key in out and out[key].ndim:
            mine = out[key][columns]
            out[key] = np.asarray(mine[0]) if np.all(mine == mine[0]) else mine
    return out


# ----------------------------------------------------------------------------------------------------- prior

#: what a residual ensemble adds its members' output to (``train.prior``): ``none`` (the network predicts the power
#: itself, the paper's way) or ``branch`` (the branch-aware baseline's power: the network predicts its correction)
PRIORS = ("none", "branch")
DIRECTIONS = ("heating", "cooling")


def steady_curve(power_w: ArrayLike, df_mm: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """The steady-state curve of transitions: their end points Df averaged per power level, made non-decreasing
    (contraction grows with power)."""
    levels, index = np.unique(np.round(np.asarray(power_w, float), 6), return_inverse=True)
    d = np.bincount(index, weights=np.asarray(df_mm, float)) / np.bincount(index)
    return levels, np.maximum.accumulate(d)


def invert_curve(power_w: np.ndarray, df_mm: np.ndarray, target_mm: ArrayLike) -> np.ndarray:
    """The power whose steady displacement is ``target_mm`` on a curve (clamped to the curve's ends)."""
    keep = np.concatenate([[True], np.diff(df_mm) > 1e-9])  # a flat stretch has no unique inverse
    return np.interp(np.asarray(target_mm, float), df_mm[keep], power_w[keep])


def branch_curves(direction: ArrayLike, power_w: ArrayLike, df_mm: ArrayLike,
                  curve: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]] = steady_curve,
                  ) -> dict[str, np.ndarray]:
    """The branch-aware baseline's curves as bundle arrays: a heating and a cooling steady-state curve of the
    training transitions (``prior_heating_p``, ``prior_heating_d``, ``prior_cooling_p``, ``prior_cooling_d``), each
    made by ``curve`` (power levels, Df) from its branch's (power, Df) pairs."""
    direction = np.asarray(direction, dtype=object)
    power, df = np.asarray(power_w, float), np.asarray(df_mm, float)
    out: dict[str, np.ndarray] = {}
    for name in DIRECTIONS:
        sel = direction == name
        if not sel.any():
            raise ValueError(f"the branch curves need {' and '.join(DIRECTIONS)} transitions; there is no {name} one")
        out[f"prior_{name}_p"], out[f"prior_{name}_d"] = curve(power[sel], df[sel])
    return out


def branch_power(curves: dict[str, np.ndarray], di_mm: ArrayLike, df_mm: ArrayLike) -> np.ndarray:
    """The branch-aware baseline's power for each move: the move's direction picks the curve, inverted at the
    target."""
    di, df = np.atleast_1d(np.asarray(di_mm, float)), np.atleast_1d(np.asarray(df_mm, float))
    heating = invert_curve(curves["prior_heating_p"], curves["prior_heating_d"], df)
    cooling = invert_curve(curves["prior_cooling_p"], curves["prior_cooling_d"], df)
    return np.where(df > di, heating, cooling)


def precision_blend(mean_w: float, std_w: float, other_w: float, other_error_w: float) -> tuple[float, float]:
    """Two estimates of one move's power weighed by their precisions (inverse variances): the ensemble's mean, of
    calibrated std ``std_w``, and another controller's power, of RMS error ``other_error_w`` on new moves. Returns
    the blend and the ensemble's weight w = e² / (e² + σ²): the less sure the ensemble, the more the other counts."""
    total = other_error_w ** 2 + std_w ** 2
    weight = other_error_w ** 2 / total if total > 0 else 1.0
    return weight * mean_w + (1.0 - weight) * other_w, weight


def _scaling(value: ArrayLike) -> float | np.ndarray:
    """An output scaling as a float (one for every member) or a (members,) array."""
    array = np.asarray(value, dtype=np.float64)
    return float(array) if array.ndim == 0 else array.reshape(-1)


def per_member(values: np.ndarray) -> np.ndarray:
    """Per-row values as (rows, 1), shared by every member, or (rows, members) as given (each member its own)."""
    return values[:, None] if values.ndim == 1 else values


def prior_of(arrays: dict[str, np.ndarray]) -> str:
    """Which prior an ensemble's arrays carry (``none`` for an ensemble that predicts the power itself)."""
    return "branch" if "prior_heating_p" in arrays else "none"


class NumpyEnsemble:
    """Every member's power for a batch of trajectories, in W."""

    def __init__(self, arrays: dict[str, np.ndarray], dtype: type = np.float32) -> None:
        if not kernels(arrays):
            raise ValueError("ensemble arrays hold no kernel_<l> weights")
        self.kernels = [np.ascontiguousarray(k, dtype=np.float64) for k in kernels(arrays)]
        self.biases = [np.asarray(b, dtype=np.float64)[:, None, :] for b in biases(arrays)]
        # The forward pass runs on a ``dtype`` copy made here (the weights are read once, at construction). float32 by
        # default: Keras trained and evaluates them in float32 (float64 checks algebra to 1e-10). The first layer,
        # every member's (inputs × width) kernel side by side, is one matrix-vector product over half the bytes:
        # memory traffic, not arithmetic, bounds one move's inference (20 × 200 × 100 weights are 3.2 MB in float64).
        first = self.kernels[0]
        self.dtype = dtype
        side_by_side: np.ndarray = np.ascontiguousarray(np.transpose(first, (1, 0, 2)), dtype=dtype)  # in, members, out
        self._first: np.ndarray = side_by_side.reshape(first.shape[1], -1)
        self._first_bias: np.ndarray = self.biases[0][:, 0, :].reshape(-1).astype(dtype)
        self._rest: list[tuple[np.ndarray, np.ndarray]] = [(k.astype(dtype), b.astype(dtype))
                                                           for k, b in zip(self.kernels[1:], self.biases[1:])]
        self.x_mean = np.asarray(arrays["x_mean"], dtype=np.float64)
        self.x_std = np.asarray(arrays["x_std"], dtype=np.float64)
        # one output scaling for every member, or one per member (:func:`join_members`)
        self.y_scale = _scaling(arrays["y_scale"])
        self.y_offset = _scaling(arrays["y_offset"])
        # the members' spread times this is the calibrated standard deviation (chosen on the inner set in training)
        self.std_scale = float(arrays["std_scale"]) if "std_scale" in arrays else 1.0
        self.prior = prior_of(arrays)
        self.curves = {k: np.asarray(v, float) for k, v in arrays.items() if k.startswith("prior_")}
        self.stack = stack_of(arrays)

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

    def prior_power(self, moves: Any, n: int) -> np.ndarray:
        """(n,) the prior's power for each move (zeros without a prior); ``moves`` maps ``di_mm`` and ``df_mm`` to
        one value per move (a dataset's context, or what the runner knows)."""
        if self.prior == "none":
            return np.zeros(n)
        if moves is None:
            raise ValueError("this ensemble predicts a correction to the branch-aware baseline's power: it needs "
                             "each move's di_mm and df_mm")
        return np.broadcast_to(branch_power(self.curves, _column(moves, "di_mm", n), _column(moves, "df_mm", n)),
                               (n,))

    def predict_members(self, trajectories: np.ndarray, moves: Any = None) -> np.ndarray:
        """(n, features) inputs (:func:`move_inputs`; for the paper's input also (n, points, 2) trajectories) →
        (n, members) powers in W. An ensemble with a prior or a stack needs ``moves`` (:meth:`prior_power`,
        :meth:`StackedGP.shrink`, :meth:`StackedCurves.shrink`)."""
        x = np.asarray(trajectories, dtype=np.float64).reshape(len(trajectories), -1)
        if x.shape[1] != self.features:
            raise ValueError(f"the ensemble takes {self.features} features per move, got {x.shape[1]} (the paper's "
                             f"input is {self.features // 2} (time, displacement) points)")
        # standardized in float64 (a near-constant feature's tiny std must not meet float32 cancellation)
        h: np.ndarray = ((x - self.x_mean) / self.x_std).astype(self.dtype)
        h = h @ self._first + self._first_bias  # every member's first layer at once: (n, members × width)
        h = h.reshape(len(x), self.members, -1).transpose(1, 0, 2)  # (members, n, width)
        for kernel, bias in self._rest:
            np.maximum(h, 0.0, out=h)
            h = np.matmul(h, kernel)
            h += bias
        out = h[..., 0].T.astype(np.float64) * self.y_scale + self.y_offset
        if self.prior != "none":
            out += self.prior_power(moves, len(x))[:, None]
        if self.stack is not None:
            out = self.stack.shrink(out, moves)
        return out

    def predict(self, trajectories: np.ndarray, moves: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """Ensemble mean and calibrated standard deviation (the members' spread × ``std_scale``) of the power, in W."""
        members = self.predict_members(trajectories, moves)
        return members.mean(axis=1), members.std(axis=1) * self.std_scale


PREVIOUS_MOVES = ("heating", "cooling", "rest")


# ----------------------------------------------------------------------------------------------------- stack

def gp_state(di: ArrayLike, df: ArrayLike, end: ArrayLike, previous: ArrayLike, duration: ArrayLike) -> np.ndarray:
    """(n, 7): (start, target, the planned trajectory's end, heating, previous heating, previous cooling, duration),
    the scalar state a user knows, as the ``gp`` baseline and a stacked ensemble's GP read it (one definition).

    The end (the planned displacement when the move's time is up) is there because the target ``df`` is the fitted
    exponential's asymptote: for a recorded move whose dwell is short against its τ that is an extrapolation, and
    its error is the largest part of a label's (nylon's recorded labels around a GP on the other four numbers, cross-
    validated by power pair: 0.40 / 0.26 / 0.13 W on the 20 / 30 / 40 s sessions; with the end, 0.11 W overall, each
    row's end from its own fitted τ, so optimistic against a plan's τ-model). The end is what was observed; the
    ensemble sees it in its trajectory input, and the GP should too."""
    di, df = np.atleast_1d(np.asarray(di, float)), np.atleast_1d(np.asarray(df, float))
    prev = np.broadcast_to(np.asarray(previous, dtype=object), di.shape)
    return np.column_stack([di, df, np.broadcast_to(np.asarray(end, float), di.shape), (df > di).astype(float),
                            (prev == "heating").astype(float), (prev == "cooling").astype(float),
                            np.broadcast_to(np.asarray(duration, float), di.shape)])


def move_state(moves: Any, n: int) -> np.ndarray:
    """:func:`gp_state` of ``n`` move descriptions (a dataset's context, the pyfunc's fields or the runner's move):
    ``di_mm``, ``df_mm``, ``duration_s``, ``tau_s`` and ``delay_s`` (the planned end is the τ-model's exponential
    at the move's duration; or ``end_mm`` itself) and ``prev_direction`` (``rest`` where absent)."""
    if moves is None:
        raise ValueError("this ensemble is stacked with a Gaussian process: it needs each move's di_mm, df_mm, "
                         "duration_s, tau_s, delay_s and prev_direction")
    di, df, duration = (_column(moves, k, n) for k in ("di_mm", "df_mm", "duration_s"))
    try:
        end = _column(moves, "end_mm", n)
    except ValueError:  # a missing dead time is none, as the gp baseline reads it
        delay = np.nan_to_num(_column(moves, "delay_s", n), nan=0.0)
        end = planned_at(duration, di, df, _column(moves, "tau_s", n), delay)
    try:
        previous = np.asarray(moves["prev_direction"], dtype=object)
    except KeyError:
        previous = np.asarray("rest", dtype=object)
    previous = np.where(_missing(previous), "rest", previous)
    state = gp_state(di, df, end, previous, duration)
    if not np.isfinite(state).all():
        bad = sorted({name for name, ok in zip(("di_mm", "df_mm", "the planned end (tau_s or end_mm)", "", "", "",
                                                 "duration_s"), np.isfinite(state).all(axis=0)) if not ok})
        raise ValueError(f"the stacked GP needs finite move descriptions: {', '.join(bad)} not finite")
    return state


def request_move(request: Any) -> dict:
    """What a residual ensemble's prior (the start and target), a stack's target and :func:`move_state` (also the
    planned trajectory's shape, the duration and the previous move) read of a runner's move request (a
    ``MoveRequest``: ``di_mm``, ``df_mm``, ``tau_s``, ``delay_s``, ``move_s``, ``previous``, ``trajectory``), under
    the dataset's names. Without a plan shape (τ not finite) the end is the last point of a trajectory that spans the
    move; with neither, :func:`move_state` refuses the move rather than guess its end."""
    move = {"di_mm": request.di_mm, "df_mm": request.df_mm, "tau_s": request.tau_s, "delay_s": request.delay_s,
            "duration_s": request.move_s, "prev_direction": request.previous}
    trajectory = np.asarray(request.trajectory, float)
    if not math.isfinite(request.tau_s) and len(trajectory) and abs(trajectory[-1, 0] - request.move_s) < 1e-6:
        move["end_mm"] = float(trajectory[-1, 1])
    return move


def _missing(values: np.ndarray) -> np.ndarray:
    """Missing entries of an object array (None or NaN), without pandas."""
    flat = np.atleast_1d(values)
    return np.array([v is None or type(v).__name__ == "NAType" or (isinstance(v, float) and math.isnan(v))
                     for v in flat.ravel()], dtype=bool).reshape(np.shape(values))  # NAType: pandas' NA


class StackWeight:
    """The networks' share w of a stacked ensemble's power: ``stack_weight``, or with ``stack_weight_heating`` and
    ``stack_weight_cooling`` (``train.stack_by_direction``) one per direction of the move, heating where its target
    lies above its start (as :func:`gp_state` reads a move's direction)."""

    def __init__(self, arrays: dict[str, np.ndarray]) -> None:
        self.pooled = float(arrays["stack_weight"])
        self.by_direction = {d: float(arrays[f"stack_weight_{d}"]) for d in DIRECTIONS} \
            if all(f"stack_weight_{d}" in arrays for d in DIRECTIONS) else None

    def on(self, di: np.ndarray, df: np.ndarray) -> np.ndarray:
        """(n,) the weight for each move from ``di`` to ``df`` (mm)."""
        di, df = np.asarray(di, float), np.asarray(df, float)
        if self.by_direction is None:
            return np.full(di.shape, self.pooled)
        return np.where(df > di, self.by_direction["heating"], self.by_direction["cooling"])


class StackedGP:
    """A Gaussian process the members are shrunk toward (``train.stack: gp``): member_k ← w·member_k + (1 − w)·GP.

    The GP is the ``gp`` baseline's (scikit-learn's ``GaussianProcessRegressor``, a constant times an anisotropic
    RBF plus noise, on standardized :func:`gp_state`, ``normalize_y``), fitted on the rows the networks learned from
    and exported as arrays so that numpy alone evaluates its posterior mean: ``stack_x`` (the standardized training
    states), ``stack_x_mean``, ``stack_x_scale``, ``stack_length``, ``stack_amplitude``, ``stack_alpha`` (the
    normalized labels solved against the kernel matrix), ``stack_y_mean``, ``stack_y_std`` and ``stack_weight`` (w,
    chosen in training on the inner and out-of-bag moves; per direction: :class:`StackWeight`). A shared term moves
    every member alike: the spread shrinks by w, and the calibration (``std_scale``) is fitted on the stacked
    members."""

    def __init__(self, arrays: dict[str, np.ndarray]) -> None:
        self.x = np.asarray(arrays["stack_x"], float)
        self.x_mean = np.asarray(arrays["stack_x_mean"], float)
        self.x_scale = np.asarray(arrays["stack_x_scale"], float)
        self.length = np.asarray(arrays["stack_length"], float)
        self.amplitude = float(arrays["stack_amplitude"])
        self.alpha = np.asarray(arrays["stack_alpha"], float)
        self.y_mean, self.y_std = float(arrays["stack_y_mean"]), float(arrays["stack_y_std"])
        self.weights = StackWeight(arrays)

    def mean(self, state: np.ndarray) -> np.ndarray:
        """(n,) the GP's posterior mean power (W) at (n, 7) states."""
        z = (np.asarray(state, float) - self.x_mean) / self.x_scale
        d2 = (((z[:, None, :] - self.x[None, :, :]) / self.length) ** 2).sum(axis=2)
        return self.y_mean + self.y_std * (self.amplitude * np.exp(-0.5 * d2)) @ self.alpha

    def shrink(self, members: np.ndarray, moves: Any) -> np.ndarray:
        """(n, members) powers shrunk toward the GP's power for each move."""
        state = move_state(moves, len(members))
        w = self.weights.on(state[:, 0], state[:, 1])[:, None]
        return w * members + (1.0 - w) * self.mean(state)[:, None]


class StackedCurves:
    """The branch-aware curves the members are shrunk toward (``stack: branch``): member_k ← w·member_k + (1 − w)·the
    ``branch`` baseline's power (its heating and cooling steady-state curves of the rows the networks learned from,
    inverted at the move's target: :func:`branch_power`). Arrays ``stack_<heating|cooling>_<p|d>`` and
    ``stack_weight``. For a residual ensemble on the same curves (``prior: branch``) this scales the networks'
    correction by w: prior + w·correction."""

    def __init__(self, arrays: dict[str, np.ndarray]) -> None:
        self.curves = {f"prior_{d}_{c}": np.asarray(arrays[f"stack_{d}_{c}"], float) for d in DIRECTIONS
                       for c in ("p", "d")}
        self.weights = StackWeight(arrays)

    def shrink(self, members: np.ndarray, moves: Any) -> np.ndarray:
        """(n, members) powers shrunk toward the curves' power for each move (its start ``di_mm`` and target
        ``df_mm``)."""
        if moves is None:
            raise ValueError("this ensemble is stacked with the branch-aware curves: it needs each move's di_mm and "
                             "df_mm")
        n = len(members)
        di, df = _column(moves, "di_mm", n), _column(moves, "df_mm", n)
        w = self.weights.on(di, df)[:, None]
        return w * members + (1.0 - w) * branch_power(self.curves, di, df)[:, None]


def stack_kind(arrays: dict[str, np.ndarray]) -> str:
    """Which stack an ensemble's arrays carry (``none`` for the networks alone)."""
    return "gp" if "stack_alpha" in arrays else "branch" if "stack_heating_p" in arrays else "none"


def stack_of(arrays: dict[str, np.ndarray]) -> StackedGP | StackedCurves | None:
    """The stack an ensemble's arrays carry, ready to shrink its members (None without one)."""
    kind = stack_kind(arrays)
    return StackedGP(arrays) if kind == "gp" else StackedCurves(arrays) if kind == "branch" else None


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
    return np.stack([t, planned_at(t, di, df, tau, delay)], axis=-1)


def planned_at(t: ArrayLike, di: ArrayLike, df: ArrayLike, tau: ArrayLike, delay: ArrayLike) -> np.ndarray:
    """The τ-model's delayed exponential from ``di`` toward ``df`` at times ``t`` after the command: what a constant
    power does for as long as it is held (the same model as :func:`pipeline.fit.exponential`, which this deployed
    module cannot import). The arguments broadcast: one call plans many moves."""
    di, df, tau, delay = (np.asarray(v, dtype=float) for v in (di, df, tau, delay))
    return df + (di - df) * np.exp(-np.maximum(np.asarray(t, dtype=float) - delay, 0.0) / tau)


def is_finite_number(value: Any) -> bool:
    try:
        return math.isfinite(float(value))
    except (TypeError, ValueError):
        return False


# ----------------------------------------------------------------------------------------------------- inputs

#: the kinds of input a controller can take (``train.inputs``), in the order they are concatenated
INPUT_KINDS = ("paper", "compact", "history", "resistance")
#: what each kind reads from a move description (a dataset row, or what the runner knows before a command)
INPUT_FIELDS = {"paper": ("time_s", "displacement_mm"), "compact": ("di_mm", "df_mm", "tau_s", "delay_s", "duration_s"),
                "history": ("history_w", "history_s"), "resistance": ("r_start_ohm", "r_prev_start_ohm", "r_rest_ohm")}


def input_names(inputs: list[str] | tuple[str, ...], points: int, history_moves: int) -> list[str]:
    """The name of every feature, in order (what the bundle records and the transfer maps column by column)."""
    names: list[str] = []
    for kind in _kinds(inputs):
        if kind == "paper":
            names += [f"{c}_{i:03d}" for i in range(points) for c in ("t", "d")]
        elif kind == "compact":
            names += list(INPUT_FIELDS["compact"])
        elif kind == "history":
            names += [f"history_w_{k}" for k in range(history_moves)] + [f"history_s_{k}" for k in range(history_moves)]
        else:
            names += ["r_rise", "r_change"]
    return names


def feature_units(names: list[str]) -> list[str]:
    """Each feature's unit kind: ``s`` (a time), ``mm`` (a displacement), ``W`` (a power) or ``1`` (dimensionless),
    which says how a feature maps from one material to another."""
    def unit(name: str) -> str:
        if name.startswith(("t_", "history_s_")) or name in ("tau_s", "delay_s", "duration_s"):
            return "s"
        if name.startswith("d_") or name in ("di_mm", "df_mm"):
            return "mm"
        if name.startswith("history_w_"):
            return "W"
        return "1"

    return [unit(n) for n in names]


def _kinds(inputs: list[str] | tuple[str, ...]) -> list[str]:
    unknown = sorted(set(inputs) - set(INPUT_KINDS))
    if unknown or not inputs:
        raise ValueError(f"inputs {list(inputs)}: expected some of {list(INPUT_KINDS)}")
    return [k for k in INPUT_KINDS if k in inputs]


def _column(moves: Any, key: str, n: int) -> np.ndarray:
    try:
        value = moves[key]
    except KeyError:
        raise ValueError(f"the move description lacks {key!r}") from None
    return np.broadcast_to(np.asarray(value, dtype=float), (n,))


def _ragged(moves: Any, key: str, n: int) -> np.ndarray:
    """(n, k) from a column of equal-length lists (a dataset column) or an (n, k) array."""
    try:
        value = moves[key]
    except KeyError:
        raise ValueError(f"the move description lacks {key!r}") from None
    rows = [np.asarray(v, dtype=float).ravel() for v in (value.tolist() if hasattr(value, "tolist") else value)]
    if len({len(r) for r in rows}) > 1:
        raise ValueError(f"{key}: every move needs the same number of entries")
    return np.array(rows, dtype=float).reshape(n, -1)


def move_inputs(inputs: list[str] | tuple[str, ...], moves: Any, trajectories: np.ndarray | None = None) -> np.ndarray:
    """(n, features): the chosen kinds of input for ``n`` moves, the one definition training, the registered model
    and the runner share.

    ``moves`` maps field names (:data:`INPUT_FIELDS`, the dataset's own column names) to one value per move (a
    DataFrame, or a dict of arrays); ``trajectories`` is the (n, points, 2) desired trajectory (``paper``).

    - ``paper``: the 100 (time, displacement) points of the desired trajectory (the paper's input);
    - ``compact``: its five numbers, start Di, target Df, τ, dead time, duration;
    - ``history``: the powers (W) and durations (s) of the holds before the move, most recent first;
    - ``resistance``: the resistance just before the command relative to the element's resting one (R/R_rest − 1:
      temperature, coil contact, nitinol's phase; free of a specimen's own R0) and its change over the previous move
      (the same units).
    """
    kinds = _kinds(inputs)
    n = len(trajectories) if trajectories is not None else len(np.atleast_1d(np.asarray(moves["di_mm"])))
    parts = []
    for kind in kinds:
        if kind == "paper":
            if trajectories is None:
                raise ValueError("the paper input needs the desired trajectories")
            parts.append(np.asarray(trajectories, float).reshape(n, -1))
        elif kind == "compact":
            parts.append(np.column_stack([_column(moves, k, n) for k in INPUT_FIELDS["compact"]]))
        elif kind == "history":
            parts.append(np.hstack([_ragged(moves, "history_w", n), _ragged(moves, "history_s", n)]))
        else:
            start, prev, rest = (_column(moves, k, n) for k in INPUT_FIELDS["resistance"])
            parts.append(np.column_stack([start / rest - 1.0, (start - prev) / rest]))
    return np.hstack(parts)


def recent_holds(history: Any, depth: int) -> tuple[list[float], list[float]]:
    """The last ``depth`` holds of a power history (oldest first, (W, s) pairs), most recent first, padded with the
    earliest level held for 0 s: the way the dataset records a session's first moves (``history_w``,
    ``history_s``)."""
    recent = [(float(p), float(s)) for p, s in list(history)[::-1][:depth]]
    pad = recent[-1][0] if recent else 0.0
    recent += [(pad, 0.0)] * (depth - len(recent))
    return [p for p, _ in recent], [d for _, d in recent]
