"""A controller that takes the measured resistance is asked again before every run's move with that run's own
reading, as the runner asks before every move: on the evaluation's targets and along its sequences. Any other
controller's one plan serves every run, so its runs are the paired runs they always were."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from pipeline.bench import build_bench
from pipeline.config import TrackSection
from pipeline.control.evaluation import (
    CameraErrorModel,
    Target,
    child_seed,
    per_run_steps,
    precondition,
    run_power,
)
from pipeline.control.sequences import Program, run_program, start_program
from pipeline.control.virtual_rig import VirtualRig
from pipeline.runner import Bundle, MoveRequest, Resistance, Setpoint, make_plan

# a τ-model that plans every move with τ = 8 s after a 1 s dead time (one constant feature)
TAU = {"powers": [[0, 0, 0, 0, 0]], "mean": [0.0], "scale": [1.0], "coef_log_tau": [0.0],
       "intercept_log_tau": math.log(8.0), "coef_delay": [0.0], "intercept_delay": 1.0, "tau_range_s": [0.1, 200.0],
       "max_delay_s": 5.0}
BUNDLE = Bundle(Path("."), {"max_std_w": 0.3, "max_power_w": 6.0}, None, TAU,
                {"displacement_mm": [-1.0, 9.0], "duration_s": [20.0, 40.0], "points": 100})


class ReadsResistance:
    """A controller that takes the resistance: its power follows the reading's rise over rest, and it is unsure
    (std above the bundle's limit) of a reading at or above ``unsure_above_ohm``."""

    name = "reads-r"
    needs_resistance = True

    def __init__(self, unsure_above_ohm: float = math.inf) -> None:
        self.unsure_above_ohm = unsure_above_ohm
        self.asked: list[MoveRequest] = []

    def power(self, request: MoveRequest) -> tuple[float, float]:
        self.asked.append(request)
        r = request.resistance
        if r is None:
            return 1.5, 0.01
        return 1.5 + 20.0 * (r.start_ohm / r.rest_ohm - 1.0), 0.5 if r.start_ohm >= self.unsure_above_ohm else 0.01


class Blind(ReadsResistance):
    needs_resistance = False


@pytest.fixture(scope="module")
def rig() -> VirtualRig:
    actuator, camera = build_bench("nylon")  # the realistic bench: each run's state and reading differ
    return VirtualRig(actuator, camera, 6.0)


@pytest.fixture(scope="module")
def target_runs(rig: VirtualRig):
    target = Target("t", "validation", 0, 1.0, 2.5, 5.0, 20.0)
    seeds = [child_seed(np.random.SeedSequence(7), r) for r in range(3)]
    return target, precondition(rig, target, 3, 30.0, seeds), [child_seed(np.random.SeedSequence(8), r)
                                                               for r in range(3)]


def _plan(target: Target, pre, model) -> object:
    mean = Resistance(*np.mean(pre.resistance_ohm, axis=0).tolist())
    return make_plan(BUNDLE, [Setpoint(target.df_mm, target.duration_s)], float(np.mean(pre.start_mm)),
                     power_model=model, history=target.history(30.0), previous=target.previous_move, strict=False,
                     resistance=mean)[0]


def test_each_run_is_asked_with_its_own_reading(target_runs) -> None:
    target, pre, _ = target_runs
    assert len({r[0] for r in pre.resistance_ohm}) == 3  # the runs' states differ, and so do their readings
    model = ReadsResistance()
    step = _plan(target, pre, model)
    planned = (step.power_w, step.request.resistance)
    sent = per_run_steps(step, model, pre, BUNDLE)
    for s, reading in zip(sent, pre.resistance_ohm):
        assert s.request.resistance == Resistance(*reading)
        assert s.request.history == step.request.history  # the powers the runner applied before the move
        assert s.power_w == pytest.approx(1.5 + 20.0 * (reading[0] / reading[2] - 1.0))
        assert not s.refusals
    assert len({s.power_w for s in sent}) == 3
    assert (step.power_w, step.request.resistance) == planned  # the plan itself is kept


def test_a_controller_blind_to_resistance_sends_its_one_plan_to_every_run(target_runs) -> None:
    target, pre, _ = target_runs
    model = Blind()
    step = _plan(target, pre, model)
    assert per_run_steps(step, model, pre, BUNDLE) == [step] * 3
    assert len(model.asked) == 1


def test_only_the_run_whose_reading_makes_the_controller_unsure_is_refused(target_runs) -> None:
    target, pre, _ = target_runs
    highest = max(r[0] for r in pre.resistance_ohm)
    model = ReadsResistance(unsure_above_ohm=highest)
    sent = per_run_steps(_plan(target, pre, model), model, pre, BUNDLE)
    assert [bool(s.refusals) for s in sent] == [r[0] == highest for r in pre.resistance_ohm]
    assert "members disagree" in next(s for s in sent if s.refusals).refusals[0]


def test_the_run_whose_reading_makes_the_controller_unsure_is_played_by_its_fallback(target_runs) -> None:
    target, pre, _ = target_runs
    highest = max(r[0] for r in pre.resistance_ohm)
    model = ReadsResistance(unsure_above_ohm=highest)
    model.fallback_power = lambda request: 0.7  # type: ignore[attr-defined]
    bundle = Bundle(BUNDLE.folder, {**BUNDLE.manifest, "on_uncertain": "fallback"}, None, TAU, BUNDLE.envelope)
    sent = per_run_steps(_plan(target, pre, model), model, pre, bundle)
    assert not any(s.refusals for s in sent)
    assert [s.fallback for s in sent] == [r[0] == highest for r in pre.resistance_ohm]
    assert all(s.power_w == 0.7 for s in sent if s.fallback) and all(s.power_w != 0.7 for s in sent if not s.fallback)


def test_per_run_powers_keep_the_pairing_of_the_runs_that_share_a_power(rig: VirtualRig, target_runs) -> None:
    target, pre, seeds = target_runs
    times = np.linspace(0.0, target.duration_s, 50)
    one = run_power(rig, pre, 2.0, target.duration_s, times, seeds, "direct", TrackSection())
    mixed = run_power(rig, pre, [2.0, 2.0, 3.0], target.duration_s, times, seeds, "direct", TrackSection())
    np.testing.assert_array_equal(mixed[:2], one[:2])
    assert np.abs(mixed[2] - one[2]).max() > 0.1  # more power, more contraction
    with pytest.raises(ValueError, match="2 powers for 3 runs"):
        run_power(rig, pre, [2.0, 3.0], target.duration_s, times, seeds, "direct", TrackSection())


def test_a_sequence_asks_each_run_before_each_move_with_that_runs_readings(rig: VirtualRig) -> None:
    program = Program("p", 0.5, (Setpoint(5.0, 20.0), Setpoint(2.0, 30.0)))
    seeds = [child_seed(np.random.SeedSequence(3), r) for r in range(2)]
    camera = CameraErrorModel(0.0, 0.0, 0.0)
    start = start_program(rig, program, 2, 30.0, seeds, camera)
    assert start.readings[0] != start.readings[1]
    model = ReadsResistance()
    run = run_program(rig, BUNDLE, program, start, model, 30.0, seeds, camera)
    asked = model.asked[2:]  # after the plan's two moves: per move, each run
    assert len(asked) == 4 and run.refused == 0
    first, second = asked[:2], asked[2:]
    for r in range(2):
        assert first[r].resistance == start.readings[r]
        assert first[r].history == ((0.5, 30.0),)
        # before the second move: that run's reading now, its reading before the first move, its own first power
        assert second[r].resistance.previous_ohm == start.readings[r].start_ohm
        assert second[r].resistance.rest_ohm == start.readings[r].rest_ohm
        assert second[r].history[-1] == (pytest.approx(model.power(first[r])[0]), 20.0)
    assert second[0].resistance.start_ohm != second[1].resistance.start_ohm


class Constant:
    """A controller that sends one power to every move."""

    name = "constant"
    needs_resistance = False

    def __init__(self, power_w: float) -> None:
        self.power_w = power_w

    def power(self, request: MoveRequest) -> tuple[float, float]:
        return self.power_w, 0.0


def test_the_sequence_oracle_replays_a_controllers_runs_when_its_only_choice_is_that_power(rig: VirtualRig) -> None:
    from pipeline.control.sequences import run_program_oracle

    program = Program("p", 0.5, (Setpoint(5.0, 20.0), Setpoint(2.0, 30.0)))
    seeds = [child_seed(np.random.SeedSequence(3), r) for r in range(2)]
    camera = CameraErrorModel(0.0, 0.0, 0.0)
    start = start_program(rig, program, 2, 30.0, seeds, camera)
    run = run_program(rig, BUNDLE, program, start, Constant(2.5), 30.0, seeds, camera)
    # a range of one power: the oracle's holds are the controller's, run for run (the same noise streams)
    same = run_program_oracle(rig, start, run, [[2.5], [2.5]], seeds, camera, (2.5, 2.5), 0.01)
    assert same.controller == "oracle"
    assert [s.power_w for s in same.steps] == [2.5, 2.5]
    np.testing.assert_allclose(same.runs_mm, run.runs_mm, atol=1e-12)
    # over the whole range, each move's best power: the first move (from the same states) is no worse than the
    # controller's, and the program's planned trajectory is the controller's plan
    best = run_program_oracle(rig, start, run, [[2.5], [2.5]], seeds, camera, (0.0, 6.0), 0.01)
    assert best.controller == "oracle" and np.array_equal(best.planned_mm, run.planned_mm)
    first = best.times_s < program.setpoints[0].hold_s
    error = lambda r: float(np.sqrt(np.mean((r.runs_mm.mean(axis=0)[first] - r.planned_mm[first]) ** 2)))  # noqa: E731
    assert error(best) <= error(run) + 1e-9
    assert best.steps[0].power_w != 2.5 and all(0.0 <= s.power_w <= 6.0 for s in best.steps)
    # the paired comparison's units: each move's RMS along its hold and its samples, pooled back to the program's
    errors, samples = run.move_errors()
    assert samples.tolist() == [200, 300] and samples.sum() == len(run.times_s)
    assert np.sqrt(np.sum(samples * errors**2) / samples.sum()) == pytest.approx(run.rmse_mm, rel=1e-12)
    assert errors[0] == pytest.approx(error(run), rel=1e-12)


def test_a_programs_planned_trajectory_is_continuous_and_follows_each_moves_exponential() -> None:
    from pipeline.control.sequences import planned_trajectory

    setpoints = [Setpoint(5.0, 20.0), Setpoint(4.0, 45.0), Setpoint(1.0, 30.0)]
    steps = make_plan(BUNDLE, setpoints, 0.5, power_model=Constant(2.5), strict=False)
    times, planned = planned_trajectory(steps, 0.1)
    starts = np.cumsum([0.0] + [s.hold_s for s in steps[:-1]])
    for s, t0 in zip(steps, starts):
        inside = (times >= t0 - 1e-9) & (times < t0 + s.hold_s - 1e-9)
        np.testing.assert_allclose(planned[inside], s.planned_mm(times[inside] - t0), rtol=0, atol=1e-12)
    # no jump at a move's end or at a trajectory's span: one sample's step at most (the fastest slope × 0.1 s)
    slope = max(abs(s.df_mm - s.di_mm) / s.tau_s for s in steps)
    assert np.max(np.abs(np.diff(planned))) <= slope * 0.1 + 1e-9
    assert steps[1].di_mm == pytest.approx(steps[0].end_mm) and steps[1].di_mm != 5.0
