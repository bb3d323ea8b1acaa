"""Sequences, the runner's real use: programs of consecutive setpoints, planned by the runner's own planner and
run five times from the same start on the bench, for every deployable controller.

A program mixes directions, small and large moves and holds of different lengths, inside the training envelope.
Each run starts from rest, is held at the lowest trained power for ``precondition_s``, and then follows the
plan's powers on the virtual rig (the runner's executor on its sim driver, :mod:`pipeline.control.virtual_rig`;
a refused move holds the previous power: the runner would not have sent it). The planned trajectory is each
move's τ-model trajectory over its whole hold, and each move starts where the previous one's ends
(:meth:`pipeline.runner.Step.planned_mm`, continuous: a constant power's exponential does not jump to its target
when the trajectory's span ends). The final errors are still against the targets. The runs go move by move, as
the runner executes: a controller that takes the resistance is asked again before each move of each run with
that run's own reading then (:func:`pipeline.control.evaluation.asked_again`) and the powers that run has applied.
"""

from __future__ import annotations

from dataclasses import astuple, dataclass, replace
from typing import Any

import numpy as np

from pipeline.control.evaluation import CameraErrorModel, asked_again, child_seed, measured_still, oracle_power
from pipeline.control.statistics import rms
from pipeline.control.virtual_rig import VirtualRig, holds
from pipeline.runner import Bundle, Resistance, Setpoint, Step, make_plan
from pipeline.runner.drivers import SimSnapshot
from pipeline.runner.execution import Hold

Trace = tuple[np.ndarray, np.ndarray]  # one move of one run: times on the program's clock, displacement (mm)


@dataclass(frozen=True)
class Program:
    name: str
    start_power_w: float
    setpoints: tuple[Setpoint, ...]


def make_programs(envelope: dict, count: int, length: int, seed: int, start_power_w: float) -> list[Program]:
    """``count`` programs of ``length`` setpoints inside the envelope: alternating small (10–25 % of the stroke)
    and large (40–80 %) moves, mostly alternating directions with some repeats, holds from the shortest trained
    move to 1.5× the longest."""
    lo, hi = envelope["displacement_mm"]
    span = hi - lo
    low, high = lo + 0.05 * span, hi - 0.05 * span
    dwell_lo, dwell_hi = envelope["duration_s"]
    holds = np.array([dwell_lo, 0.5 * (dwell_lo + dwell_hi), dwell_hi, 1.5 * dwell_hi])
    rng = np.random.default_rng(seed)
    programs = []
    for p in range(count):
        current, direction, points = low, 1.0, []
        for k in range(length):
            size = rng.uniform(0.10, 0.25) if k % 2 else rng.uniform(0.40, 0.80)
            if rng.random() < 0.75:
                direction = -direction
            target = current + direction * size * span
            if not low <= target <= high:  # bounce off the envelope's edges
                direction, target = -direction, current - direction * size * span
            target = float(np.clip(target, low, high))
            points.append(Setpoint(round(target, 4), float(rng.choice(holds))))
            current = target
        programs.append(Program(f"program-{p}", start_power_w, tuple(points)))
    return programs


def planned_trajectory(steps: list[Step], dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Times (from the first command) and the planned displacement along the whole program."""
    t_all, d_all, t0 = [], [], 0.0
    for s in steps:
        t = np.arange(0.0, s.hold_s, dt)
        t_all.append(t + t0)
        d_all.append(s.planned_mm(t))
        t0 += s.hold_s
    return np.concatenate(t_all), np.concatenate(d_all)


@dataclass
class ProgramRun:
    """One controller on one program: the plan, the five measured runs on the planned clock, their metrics."""

    controller: str
    steps: list[Step]
    times_s: np.ndarray
    planned_mm: np.ndarray
    runs_mm: np.ndarray  # (runs, len(times))
    final_errors_mm: np.ndarray  # (moves,) mean of the runs at the end of each hold, minus its target
    refused: int
    fallback: int = 0  # moves any run handed to the controller's fallback

    @property
    def rmse_mm(self) -> float:
        return float(rms(self.runs_mm.mean(axis=0) - self.planned_mm))

    def move_errors(self) -> tuple[np.ndarray, np.ndarray]:
        """Each move's RMS error along its hold (the runs' mean against the plan) and its samples: the units a
        paired comparison of two controllers' programs resamples (every controller's plan has the same moves)."""
        ends = np.cumsum([s.hold_s for s in self.steps])[:-1]
        move = np.searchsorted(ends, self.times_s, side="right")  # the move each sample belongs to
        squared = np.square(self.runs_mm.mean(axis=0) - self.planned_mm)
        samples = np.bincount(move, minlength=len(self.steps))
        return np.sqrt(np.bincount(move, squared, minlength=len(self.steps)) / np.maximum(samples, 1)), samples

    @property
    def final_error_rms_mm(self) -> float:
        return float(rms(self.final_errors_mm))


@dataclass
class ProgramStart:
    """The runs' common start: each run's virtual rig after preconditioning; the measured start."""

    states: list[SimSnapshot]
    start_mm: float
    readings: list[Resistance]  # each run's supply readings: now, before the start power, at rest

    @property
    def resistance(self) -> Resistance:
        """The runs' mean readings: what the plan (made once, before any run) assumes."""
        return Resistance(*np.mean([astuple(r) for r in self.readings], axis=0).tolist())


def start_program(rig: VirtualRig, program: Program, runs: int, hold_s: float, seeds: list[np.random.SeedSequence],
                  error_model: CameraErrorModel, start_dose_j: float = 0.0) -> ProgramStart:
    states, measured, readings = [], [], []
    at_rest = rig.at_rest(start_dose_j)
    for seed in seeds[:runs]:
        run = rig.run(at_rest, holds([program.start_power_w], [hold_s]), physics=child_seed(seed, 0),
                      reads=child_seed(seed, 4), resistance=True)
        readings.append(Resistance(run.resistance_end_ohm, run.resistance_before_ohm[0], run.resistance_before_ohm[0]))
        states.append(run.end)
        measured.append(measured_still(error_model, float(run.displacement_mm[-1]), child_seed(seed, 1)))
    return ProgramStart(states, float(np.mean(measured)), readings)


def run_program(rig: VirtualRig, bundle: Bundle, program: Program, start: ProgramStart, power_model: Any,
                hold_s: float, seeds: list[np.random.SeedSequence], error_model: CameraErrorModel,
                sample_s: float = 0.1) -> ProgramRun:
    """Plan ``program`` with the runner's planner for ``power_model`` and run it on the virtual rig from every start
    state, move by move (see the module docstring)."""
    steps = make_plan(bundle, list(program.setpoints), start.start_mm, power_model=power_model,
                      history=((program.start_power_w, hold_s),), strict=False, previous="rest",
                      resistance=start.resistance)
    reask = bool(getattr(power_model, "needs_resistance", False))
    states = list(start.states)
    traces: list[list[tuple[np.ndarray, np.ndarray]]] = [[] for _ in states]
    applied = [[(program.start_power_w, hold_s)] for _ in states]  # each run's powers so far
    held = [program.start_power_w] * len(states)
    readings = [(r.start_ohm, r.previous_ohm) for r in start.readings]  # each run's: now, before the previous
    refused, fallback, t0 = 0, 0, 0.0
    for k, step in enumerate(steps):
        any_refused, any_fallback = bool(step.refusals), step.fallback
        for r in range(len(states)):
            sent = step
            if reask and not step.refusals and step.request is not None:
                now, previous = readings[r]
                sent = asked_again(step, power_model, Resistance(now, previous, start.readings[r].rest_ohm),
                                   tuple(applied[r]), bundle)
                any_refused = any_refused or bool(sent.refusals)
                any_fallback = any_fallback or sent.fallback
            if not sent.refusals:
                held[r] = sent.power_w
            applied[r].append((held[r], step.hold_s))
            move: Step | Hold = sent if not sent.refusals else Hold(step.index, held[r], step.hold_s)
            # the first move seeds the run's noise, the later ones continue its streams; R is read only for a
            # controller that is asked again with it (a reading draws on the read-back stream alone)
            run = rig.run(states[r], [move], physics=child_seed(seeds[r], 2) if k == 0 else None,
                          reads=child_seed(seeds[r], 5) if k == 0 else None, resistance=reask)
            states[r] = run.end
            first = 1 if k else 0  # each move's first sample is the previous one's last
            traces[r].append((run.t_s[first:] + t0, run.displacement_mm[first:]))
            readings[r] = (run.resistance_end_ohm, readings[r][0])
        refused += any_refused
        fallback += any_fallback
        t0 += step.hold_s
    times, planned = planned_trajectory(steps, sample_s)
    runs, finals = _measured(traces, steps, times, seeds, error_model, sample_s)
    return ProgramRun(getattr(power_model, "name", "controller"), steps, times, planned, runs, finals, refused,
                      fallback)


def _measured(traces: list[list[Trace]], steps: list[Step], times: np.ndarray, seeds: list[np.random.SeedSequence],
              error_model: CameraErrorModel, sample_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Each run's moves on the planned clock, through the camera's error model, and the runs' mean at the end of
    each hold minus its target."""
    runs = np.empty((len(traces), len(times)))
    for r, seed in enumerate(seeds[:len(traces)]):
        t_run = np.concatenate([t for t, _ in traces[r]])
        d_run = np.concatenate([d for _, d in traces[r]])
        runs[r] = error_model.measure(np.interp(times, t_run, d_run), np.random.default_rng(child_seed(seed, 3)))
    ends_s = np.cumsum([s.hold_s for s in steps])
    end_idx = np.clip(np.searchsorted(times, ends_s - sample_s / 2) - 1, 0, len(times) - 1)
    return runs, runs.mean(axis=0)[end_idx] - np.array([s.df_mm for s in steps])


def run_program_oracle(rig: VirtualRig, start: ProgramStart, plan: ProgramRun, candidates: list[list[float]],
                       seeds: list[np.random.SeedSequence], error_model: CameraErrorModel,
                       power_range_w: tuple[float, float], tolerance_w: float, sample_s: float = 0.1) -> ProgramRun:
    """The sequences' floor, not deployable: move by move, the constant power that brings the five runs' mean
    closest (RMS over the move's hold) to ``plan``'s planned trajectory, found on the bench from each run's own
    state (:func:`pipeline.control.evaluation.oracle_power`, ``candidates[k]``: the controllers' powers for move k,
    so no move is worse than theirs from the same state). Greedy: each move's best, not the program's, so it
    bounds from above what any constant-power controller could reach along the program. The same noise streams as
    :func:`run_program`; the search reads the bench directly, the result goes through the camera as every run."""
    states = list(start.states)
    traces: list[list[Trace]] = [[] for _ in states]
    powers: list[float] = []
    t0 = 0.0
    for k, step in enumerate(plan.steps):
        t = np.arange(0.0, step.hold_s, sample_s)
        desired = step.planned_mm(t)
        hold = _holds_from(rig, states, step, seeds, first=k == 0)

        def error(power: float, hold: Any = hold, t: np.ndarray = t, desired: np.ndarray = desired) -> float:
            mean = np.mean([np.interp(t, run.t_s, run.displacement_mm) for run in hold(power)], axis=0)
            return float(rms(mean - desired))

        # a coarse grid: the controllers' powers, spread over the range, are candidates too, and Brent refines
        best, _ = oracle_power(error, power_range_w, tolerance_w, candidates=candidates[k], grid=5)
        powers.append(best)
        for r, run in enumerate(hold(best)):
            states[r] = run.end
            first = 1 if k else 0
            traces[r].append((run.t_s[first:] + t0, run.displacement_mm[first:]))
        t0 += step.hold_s
    runs, finals = _measured(traces, plan.steps, plan.times_s, seeds, error_model, sample_s)
    steps = [replace(s, power_w=p, power_mean_w=p, power_std_w=0.0, fallback=False, refusals=[], notes=[])
             for s, p in zip(plan.steps, powers)]
    return ProgramRun("oracle", steps, plan.times_s, plan.planned_mm, runs, finals, 0)


def _holds_from(rig: VirtualRig, states: list[SimSnapshot], step: Step, seeds: list[np.random.SeedSequence],
                first: bool) -> Any:
    """A function of the power: every run's constant-power hold of ``step`` from its state (the first move seeds
    the runs' noise as :func:`run_program` does; later ones continue the snapshots' streams)."""
    frozen = list(states)

    def hold(power: float) -> list:
        return [rig.run(state, [Hold(step.index, power, step.hold_s)],
                        physics=child_seed(seeds[r], 2) if first else None,
                        reads=child_seed(seeds[r], 5) if first else None) for r, state in enumerate(frozen)]
    return hold
