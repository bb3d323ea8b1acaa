"""Sequences, the runner's real use: programs of consecutive setpoints, planned by the runner's own planner and
run five times from the same start on the bench, for every deployable controller.

A program mixes directions, small and large moves and holds of different lengths, inside the training envelope.
Each run starts from rest, is held at the lowest trained power for ``precondition_s``, and then follows the
plan's powers (a refused move holds the previous power: the runner would not have sent it). The planned
trajectory is each move's τ-model trajectory over its span, then the target for the rest of its hold. The runs go
move by move, as the runner executes: a controller that takes the resistance is asked again before each move with
the supply's reading then (the mean over the five runs, as for the start), and the powers applied so far.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from pipeline.bench.camera import CameraParams
from pipeline.bench.material import Material
from pipeline.bench.protocols import Schedule
from pipeline.bench.simulate import simulate
from pipeline.control.evaluation import CameraErrorModel, child_seed, read_resistance
from pipeline.control.statistics import rms
from pipeline.runner import Bundle, Resistance, Setpoint, Step, make_plan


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
        d = np.where(t <= s.move_s, np.interp(t, s.trajectory[:, 0], s.trajectory[:, 1]), s.df_mm)
        t_all.append(t + t0)
        d_all.append(d)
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

    @property
    def rmse_mm(self) -> float:
        return float(rms(self.runs_mm.mean(axis=0) - self.planned_mm))

    @property
    def final_error_rms_mm(self) -> float:
        return float(rms(self.final_errors_mm))


@dataclass
class ProgramStart:
    """The runs' common start: each run's state after preconditioning and its rest reading; the measured start."""

    states: list[Any]
    rest_mm: list[float]
    start_mm: float
    resistance: Resistance  # the supply's readings (mean over the runs): now, before the start power, at rest


def start_program(actuator: Material, program: Program, runs: int, hold_s: float, dt: float,
                  seeds: list[np.random.SeedSequence], error_model: CameraErrorModel,
                  start_dose_j: float = 0.0) -> ProgramStart:
    states, rest, measured, readings = [], [], [], []
    for seed in seeds[:runs]:
        run = simulate(actuator, Schedule(np.array([program.start_power_w]), np.array([hold_s])), dt,
                       np.random.default_rng(child_seed(seed, 0)), start_dose_j=start_dose_j)
        reads = np.random.default_rng(child_seed(seed, 4))
        now, at_rest = read_resistance(run, float(run.t_s[-1]), reads), read_resistance(run, float(run.t_s[0]), reads)
        readings.append((now, at_rest, at_rest))
        states.append(run.final_state)
        rest.append(float(run.displacement_mm[0]))
        true = float(run.displacement_mm[-1] - run.displacement_mm[0])
        reading = error_model.measure(np.full(15, true), np.random.default_rng(child_seed(seed, 1)))
        measured.append(float(reading.mean()))
    return ProgramStart(states, rest, float(np.mean(measured)), Resistance(*np.mean(readings, axis=0).tolist()))


def run_program(actuator: Material, camera: CameraParams, bundle: Bundle, program: Program, start: ProgramStart,
                power_model: Any, hold_s: float, seeds: list[np.random.SeedSequence],
                error_model: CameraErrorModel, sample_s: float = 0.1) -> ProgramRun:
    """Plan ``program`` with the runner's planner for ``power_model`` and run it from every start state, move by
    move (see the module docstring)."""
    steps = make_plan(bundle, list(program.setpoints), start.start_mm, power_model=power_model,
                      history=((program.start_power_w, hold_s),), strict=False, previous="rest",
                      resistance=start.resistance)
    reask = bool(getattr(power_model, "needs_resistance", False))
    dt = 1.0 / camera.fps
    states = list(start.states)
    physics = [np.random.default_rng(child_seed(seed, 2)) for seed in seeds]
    reads = [np.random.default_rng(child_seed(seed, 5)) for seed in seeds]
    traces: list[list[tuple[np.ndarray, np.ndarray]]] = [[] for _ in states]
    applied, held = [(program.start_power_w, hold_s)], program.start_power_w
    r_prev, r_now, t0 = start.resistance.previous_ohm, start.resistance.start_ohm, 0.0
    for k, step in enumerate(steps):
        if reask and k > 0 and not step.refusals and step.request is not None:
            ask_again(step, power_model, Resistance(r_now, r_prev, start.resistance.rest_ohm), tuple(applied), bundle)
        if not step.refusals:
            held = step.power_w
        applied.append((held, step.hold_s))
        ends = []
        for r in range(len(states)):
            run = simulate(actuator, Schedule(np.array([held]), np.array([step.hold_s])), dt, physics[r],
                           state=states[r])
            states[r] = run.final_state
            first = 1 if k else 0  # each move's first sample is the previous one's last
            traces[r].append((run.t_s[first:] + t0, run.displacement_mm[first:]))
            ends.append(read_resistance(run, float(run.t_s[-1]), reads[r]))
        r_prev, r_now, t0 = r_now, float(np.mean(ends)), t0 + step.hold_s
    times, planned = planned_trajectory(steps, sample_s)
    runs = np.empty((len(states), len(times)))
    for r, seed in enumerate(seeds[:len(states)]):
        t_run = np.concatenate([t for t, _ in traces[r]])
        d_run = np.concatenate([d for _, d in traces[r]])
        truth = np.interp(times, t_run, d_run) - start.rest_mm[r]
        runs[r] = error_model.measure(truth, np.random.default_rng(child_seed(seed, 3)))
    ends_s = np.cumsum([s.hold_s for s in steps])
    end_idx = np.clip(np.searchsorted(times, ends_s - sample_s / 2) - 1, 0, len(times) - 1)
    finals = runs.mean(axis=0)[end_idx] - np.array([s.df_mm for s in steps])
    return ProgramRun(getattr(power_model, "name", "controller"), steps, times, planned, runs, finals,
                      sum(bool(s.refusals) for s in steps))


def ask_again(step: Step, power_model: Any, resistance: Resistance, applied: tuple[tuple[float, float], ...],
              bundle: Bundle) -> None:
    """What the runner does before a move (:func:`pipeline.runner.execution.reask`): the controller asked with the
    resistance read now and the powers applied; a move it is then unsure of is refused (the runner would stop: here
    the power before it stays, and the refusal counts against the controller)."""
    assert step.request is not None
    request = replace(step.request, resistance=resistance, history=applied)
    mean, std = power_model.power(request)
    step.request, step.power_mean_w, step.power_std_w = request, mean, std
    step.power_w = min(max(mean, 0.0), bundle.max_power_w)
    if std > bundle.manifest["max_std_w"]:
        step.refusals.append(f"move {step.index}: with the measured resistance the ensemble std is {std:.3f} W "
                             f"(members disagree)")
