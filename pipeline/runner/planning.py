"""Planning: setpoints in, one constant-power step per move out, with the reasons a move is refused.

Every transition is planned with the bundle's τ-model (the feasible delayed exponential from where the actuator is
to where it should go), and the controller is asked for the constant power that produces it (mean and spread).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from .bundle import Bundle
from .bundle import numpy_ensemble as _ne
from .errors import RunnerError

DEFAULT_MAX_HOLD_S = 3600.0  # a plan whose total (or any one hold) is longer is refused unless raised explicitly
PLAN_SHORTFALL_NOTE = 0.02  # a move whose planned end is this far (× the trained range) from its target gets a note


@dataclass(frozen=True)
class Setpoint:
    displacement_mm: float
    hold_s: float


def _setpoint(displacement: str, hold: str, where: str) -> Setpoint:
    values = []
    for name, text in (("displacement", displacement), ("hold time", hold)):
        try:
            value = float(text)
        except (TypeError, ValueError):
            raise RunnerError(f"{where}: {name} {text!r} is not a number") from None
        if not math.isfinite(value):
            raise RunnerError(f"{where}: {name} {text!r} is not finite")
        values.append(value)
    if values[1] <= 0:
        raise RunnerError(f"{where}: hold time must be positive, got {values[1]:g} s")
    return Setpoint(values[0], values[1])


def parse_targets(text: str) -> list[Setpoint]:
    """``"3.0:30,1.2:40"`` → setpoints (displacement mm : hold s)."""
    items = [item.strip() for item in text.split(",") if item.strip()]
    if not items:
        raise RunnerError("--targets is empty (expected e.g. 3.0:30,1.2:40)")
    out = []
    for k, item in enumerate(items, 1):
        parts = item.split(":")
        if len(parts) != 2:
            raise RunnerError(f"target {k}: {item!r} is not displacement_mm:hold_s")
        out.append(_setpoint(parts[0], parts[1], f"target {k}"))
    return out


def read_targets_csv(path: str | Path) -> list[Setpoint]:
    """A CSV with the columns ``displacement_mm`` and ``hold_s`` (one row per move)."""
    path = Path(path)
    if not path.is_file():
        raise RunnerError(f"{path}: no such file")
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        columns = [c.strip() for c in reader.fieldnames or []]
        if not {"displacement_mm", "hold_s"} <= set(columns):
            raise RunnerError(f"{path}: needs the columns displacement_mm and hold_s, found {columns}")
        rows = [{k.strip(): v for k, v in row.items() if k} for row in reader]
    if not rows:
        raise RunnerError(f"{path}: no setpoints")
    return [_setpoint(r["displacement_mm"], r["hold_s"], f"{path} line {i}") for i, r in enumerate(rows, 2)]


@dataclass(frozen=True)
class Resistance:
    """The element's resistance as the supply read it: just before this command, before the previous one, and at
    rest (the session's first reading), in Ω."""

    start_ohm: float
    previous_ohm: float
    rest_ohm: float


@dataclass(frozen=True)
class MoveRequest:
    """What a controller is asked for one move: where the actuator is (as measured or planned), where it should go,
    over which trajectory, the power history the runner has applied before it (oldest first, from rest) and, when it
    has been measured, the element's resistance just before the command."""

    index: int
    di_mm: float
    df_mm: float
    move_s: float  # the trajectory's span: the hold, at most the longest trained move
    hold_s: float
    previous: str  # the previous move's direction: heating, cooling or rest
    trajectory: np.ndarray = field(repr=False)  # (points, 2) time, displacement
    history: tuple[tuple[float, float], ...] = ()  # (power W, seconds)
    tau_s: float = math.nan  # the planned trajectory's shape (the τ-model's)
    delay_s: float = math.nan
    resistance: Resistance | None = None

    @property
    def direction(self) -> str:
        return "heating" if self.df_mm > self.di_mm else "cooling"


class EnsemblePower:
    """The deployed ensemble as a power model: the members' mean power for the planned move, and their std.

    It builds exactly the inputs the controller was trained on (the envelope's ``inputs``) with the function the
    dataset uses (``move_inputs``). Where the resistance has not been measured (planning ahead, a dry run) it plans
    with the training data's typical one; the executor asks again with the measured value before each move.
    """

    name = "ensemble"

    def __init__(self, ensemble: Any, envelope: dict | None = None) -> None:
        env = envelope or {}
        self.ensemble = ensemble
        self.inputs = list(env.get("inputs", ["paper"]))
        self.depth = int(env.get("history_moves", 0))
        typical = env.get("resistance", {})
        rise, change = float(typical.get("rise_median", 0.0)), float(typical.get("change_median", 0.0))
        self.typical = Resistance(1.0 + rise, 1.0 + rise - change, 1.0)
        fallback = env.get("fallback") or {}
        self.fallback = {k: np.asarray(v, float) for k, v in fallback.items() if k.startswith("prior_")} or None
        error = fallback.get("error_w")  # the fallback's error on new moves, what ``blend`` weighs it by
        self.fallback_error_w = float(error) if error is not None else None

    @property
    def needs_resistance(self) -> bool:
        return "resistance" in self.inputs

    @staticmethod
    def move(request: MoveRequest) -> dict:
        """What a residual ensemble's prior and a stacked one's target read of the move
        (:func:`numpy_ensemble.request_move`)."""
        return _ne.request_move(request)

    def features(self, request: MoveRequest) -> np.ndarray:
        powers, seconds = _ne.recent_holds(request.history, self.depth)
        r = request.resistance or self.typical
        move = {**self.move(request), "history_w": [powers], "history_s": [seconds],
                "r_start_ohm": r.start_ohm, "r_prev_start_ohm": r.previous_ohm, "r_rest_ohm": r.rest_ohm}
        return _ne.move_inputs(self.inputs, move, request.trajectory[None])

    def power(self, request: MoveRequest) -> tuple[float, float]:
        mean, std = self.ensemble.predict(self.features(request), self.move(request))
        return float(mean[0]), float(std[0])

    def fallback_power(self, request: MoveRequest) -> float | None:
        """The branch-aware fallback's power for the move (the envelope's heating or cooling curve of the training
        moves, inverted at the target), or None for a bundle without one."""
        if self.fallback is None:
            return None
        return float(_ne.branch_power(self.fallback, request.di_mm, request.df_mm)[0])


@dataclass
class Step:
    index: int
    di_mm: float
    df_mm: float
    hold_s: float
    move_s: float
    previous: str
    tau_s: float
    delay_s: float
    power_mean_w: float
    power_std_w: float
    power_w: float  # what is sent: the mean, clamped to [0, P_max]
    trajectory: np.ndarray = field(repr=False)
    notes: list[str] = field(default_factory=list)
    refusals: list[str] = field(default_factory=list)  # why this move would not be run (strict plans raise)
    request: MoveRequest | None = field(default=None, repr=False)  # what the controller was asked (re-asked with
    #   the measured resistance just before the move, when the controller takes it)
    fallback: bool = False  # the controller was unsure: power_w is its fallback's or the blend (deploy.on_uncertain)

    @property
    def direction(self) -> str:
        return "heating" if self.df_mm > self.di_mm else "cooling"

    @property
    def clamped(self) -> bool:
        return not self.fallback and self.power_w != self.power_mean_w

    def planned_mm(self, t: np.ndarray) -> np.ndarray:
        """The planned displacement ``t`` seconds after the command, over the whole hold: the τ-model's trajectory,
        continued past its span (``move_s``) by the same exponential, since the same constant power stays on."""
        return _ne.planned_at(t, self.di_mm, self.df_mm, self.tau_s, self.delay_s)

    @property
    def end_mm(self) -> float:
        """Where the plan has the actuator when the hold ends (where the next move starts from)."""
        return float(self.planned_mm(np.array(self.hold_s)))

    @property
    def label(self) -> str:
        return f"move {self.index}: {self.di_mm:.3f} → {self.df_mm:.3f} mm"


def asked_again(step: Step, controller: Any, resistance: Resistance, applied: tuple[tuple[float, float], ...],
                max_power_w: float) -> Step:
    """``step`` as ``controller`` plans it when asked again just before the move, with the resistance read then and
    the powers applied so far, the power clamped to [0, ``max_power_w``] (a copy; ``step`` is kept). What the runner
    sends (:func:`.execution.reask`) and what the evaluation's bench runs send."""
    assert step.request is not None
    request = replace(step.request, resistance=resistance, history=applied)
    mean, std = controller.power(request)
    return replace(step, request=request, power_mean_w=mean, power_std_w=std, power_w=min(max(mean, 0.0), max_power_w),
                   fallback=False, notes=list(step.notes), refusals=list(step.refusals))


UNCERTAIN_POLICIES = ("blend", "fallback", "refuse")  # deploy.on_uncertain, --on-uncertain


def fall_back(step: Step, controller: Any, max_power_w: float, on_uncertain: str, why: str) -> bool:
    """Hand a move the controller is unsure of (``why``: its std against the threshold) to the controller's
    fallback, as ``on_uncertain`` says: ``fallback`` sends the fallback's power; ``blend`` sends the ensemble's mean
    and the fallback's power weighed by their precisions (:func:`.numpy_ensemble.precision_blend`: the move's
    calibrated σ against the fallback's own error on new moves, ``fallback_error_w``; a bundle without that error
    sends the fallback's power); ``refuse`` hands nothing over. The power is clamped to [0, ``max_power_w``] and a
    note says what was sent. Returns whether the move was handed over (if not, the caller refuses it).

    Chosen on nylon's inner set (the moves every model choice is made on; benchmarks/refusal.py, first-order mm):
    its 6 flagged moves cost 1.56 mm held, 0.66 mm with the fallback, 0.38 mm blended; over all 41 inner moves
    fallback − blend +0.083 [+0.030, +0.191] mm."""
    fallback = getattr(controller, "fallback_power", None)
    if on_uncertain not in ("blend", "fallback") or fallback is None or step.request is None:
        return False
    power = fallback(step.request)
    if power is None or not math.isfinite(power):
        return False
    error = getattr(controller, "fallback_error_w", None)
    if on_uncertain == "blend" and error is not None and math.isfinite(step.power_mean_w):
        blended, weight = _ne.precision_blend(step.power_mean_w, step.power_std_w, power, error)
        step.power_w, step.fallback = min(max(blended, 0.0), max_power_w), True
        step.notes.append(f"{why}: the ensemble's {step.power_mean_w:.3f} W blended with the branch-aware fallback's "
                          f"{power:.3f} W by their precisions (the fallback's error {error:.3f} W; weight "
                          f"{weight:.2f} on the ensemble): {step.power_w:.3f} W is sent")
        return True
    step.power_w, step.fallback = min(max(power, 0.0), max_power_w), True
    unblended = " (the bundle carries no fallback error to blend with)" if on_uncertain == "blend" else ""
    step.notes.append(f"{why}: the branch-aware fallback's {step.power_w:.3f} W is sent instead{unblended}")
    return True


def make_plan(bundle: Bundle, setpoints: list[Setpoint], start_mm: float | None = None,
              max_std_w: float | None = None, allow_extrapolation: bool = False, force: bool = False,
              power_model: Any = None, history: tuple[tuple[float, float], ...] = (),
              previous: str = "rest", strict: bool = True, resistance: Resistance | None = None,
              max_hold_s: float = DEFAULT_MAX_HOLD_S, on_uncertain: str | None = None) -> list[Step]:
    """Plan every transition with the τ-model and ask ``power_model`` (default: the bundle's ensemble) for each
    move's constant power; refuse (with every reason at once) what the controller was not trained for.

    ``history`` is the power applied before the first move (oldest first, from rest), extended by every planned move,
    for controllers that replay it; ``resistance`` is what the supply read before the first move (later moves are
    planned with the controller's typical value, and re-asked at execution). A plan whose total or any one hold
    exceeds ``max_hold_s`` is refused (``--max-hold-s``: a typo such as ``3.0:1e12`` must not power a muscle for
    ever). A move whose std exceeds ``max_std_w`` goes to the controller's fallback (blended or alone) or is refused, as
    ``on_uncertain`` (default: the bundle's) says (:func:`fall_back`); ``force`` plays the ensemble's own power.
    With ``strict=False`` nothing is raised: each step lists its ``refusals``.
    """
    env = bundle.envelope
    model = power_model if power_model is not None else EnsemblePower(bundle.ensemble, env)
    lo, hi = env["displacement_mm"]
    dwell_lo, dwell_hi = env["duration_s"]
    max_std = bundle.manifest["max_std_w"] if max_std_w is None else max_std_w
    policy = bundle.on_uncertain if on_uncertain is None else on_uncertain
    current = float(lo if start_mm is None else start_mm)
    applied = list(history)
    problems: list[str] = []
    steps: list[Step] = []
    total_s = sum(sp.hold_s for sp in setpoints)
    if total_s > max_hold_s:
        problems.append(f"the plan holds power for {total_s:g} s in all, more than --max-hold-s {max_hold_s:g} s")
    for k, sp in enumerate(setpoints, 1):
        notes: list[str] = []
        refusals: list[str] = []
        if sp.hold_s > max_hold_s:
            refusals.append(f"move {k}: hold {sp.hold_s:g} s exceeds --max-hold-s {max_hold_s:g} s")
        for label, value in (("start", current), ("target", sp.displacement_mm)):
            if not bundle.within_envelope(value):
                msg = f"move {k}: {label} {value:.3f} mm is outside the trained range {lo:.2f}–{hi:.2f} mm"
                (notes if allow_extrapolation else refusals).append(msg)
        if sp.hold_s < dwell_lo - 1e-6:
            msg = f"move {k}: hold {sp.hold_s:g} s is shorter than the shortest trained move ({dwell_lo:g} s)"
            (notes if allow_extrapolation else refusals).append(msg)
        # the trajectory spans at most the longest trained move; a longer hold keeps the same (steady) power
        move_s = float(min(sp.hold_s, dwell_hi))
        tau, delay = (float(v[0]) for v in _ne.tau_predict(bundle.tau, current, sp.displacement_mm, previous))
        trajectory = _ne.plan(current, sp.displacement_mm, move_s, bundle.points, tau, delay)
        request = MoveRequest(k, current, sp.displacement_mm, move_s, sp.hold_s, previous, trajectory, tuple(applied),
                              tau, delay, resistance if k == 1 else None)
        mean, std = model.power(request)
        # a NaN passes every comparison as False: clamping and the std bound would let it through, so refuse it
        finite = math.isfinite(mean) and math.isfinite(std)
        power = min(max(mean, 0.0), bundle.max_power_w) if finite else 0.0
        if not finite:
            refusals.append(f"move {k}: {getattr(model, 'name', 'the controller')} returned a non-finite power "
                            f"({mean} W ± {std} W)")
        elif power != mean:
            notes.append(f"move {k}: {getattr(model, 'name', 'the controller')} asks {mean:.3f} W, clamped to "
                         f"{power:.3f} W")
        step = Step(k, current, sp.displacement_mm, sp.hold_s, move_s, previous, tau, delay, mean, std, power,
                    trajectory, notes, refusals, request)
        if finite and std > max_std:
            msg = f"move {k}: ensemble std {std:.3f} W exceeds --max-std-w {max_std:.3f} W (members disagree)"
            if force:
                notes.append(msg)
            elif not fall_back(step, model, bundle.max_power_w, policy, msg):
                refusals.append(msg)
        problems += refusals
        steps.append(step)
        power = step.power_w
        # a refused move sends nothing: the power before it stays on (what a non-strict caller runs)
        held = applied[-1][0] if applied else 0.0
        applied.append((held if refusals else power, sp.hold_s))
        previous = "heating" if sp.displacement_mm > current else "cooling"
        # the next move starts where this one's trajectory ends, not at its target: a constant power approaches its
        # steady state exponentially, and a hold of a few τ ends short of it (planning from the target asked the
        # controller for a move from where the actuator was not, and the plan jumped at every move's end)
        current = step.end_mm
        if abs(current - sp.displacement_mm) > PLAN_SHORTFALL_NOTE * (hi - lo):
            notes.append(f"move {k}: the plan reaches {current:.3f} mm by the end of the {sp.hold_s:g} s hold (τ "
                         f"{tau:.1f} s, target {sp.displacement_mm:.3f} mm)"
                         + ("; the next move starts from there" if k < len(setpoints) else ""))
    if problems and strict:
        raise RunnerError("plan refused, nothing was sent:\n  " + "\n  ".join(problems))
    return steps


def format_plan(bundle: Bundle, steps: list[Step]) -> str:
    m = bundle.manifest
    lines = [f"controller {m['registered_model']} v{m['registered_version']} ({m['material']}), "
             f"P_max {bundle.max_power_w:g} W"]
    if m.get("forced"):
        lines.append(f"WARNING: deployed without passing its evaluation gate ({m.get('gate') or 'reason unknown'})")
    lines.append(f"{'move':>4} {'from mm':>8} {'to mm':>8} {'hold s':>7} {'τ s':>6} {'delay s':>7} {'power W':>8} "
                 f"{'± std W':>8}")
    for s in steps:
        lines.append(f"{s.index:>4} {s.di_mm:>8.3f} {s.df_mm:>8.3f} {s.hold_s:>7.1f} {s.tau_s:>6.2f} "
                     f"{s.delay_s:>7.2f} {s.power_w:>8.3f} {s.power_std_w:>8.3f}"
                     + ("  fallback" if s.fallback else ""))
        lines.extend(f"     note: {n}" for n in s.notes)
    lines.append(f"total {sum(s.hold_s for s in steps):.1f} s")
    inputs = bundle.envelope.get("inputs", ["paper"])
    lines.append(f"inputs: {', '.join(inputs)}")
    if getattr(bundle.ensemble, "prior", "none") == "branch":
        lines.append("power: the branch-aware baseline's (the heating or cooling steady-state curve of the training "
                     "moves, inverted at the target) plus the ensemble's correction")
    if "resistance" in inputs:
        lines.append("before every move the runner reads the element's resistance (V/I; a low-power probe when the "
                     "output carries too little current) and asks the ensemble again; the powers above assume the "
                     "training data's typical resistance")
    return "\n".join(lines)


