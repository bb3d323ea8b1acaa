"""The controller's inputs (#15): what the dataset records, how each kind is built, that the runner supplies the
same values the training saw, the resistance the runner reads, and the sensitivity-weighted loss."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
from conftest import ws

from pipeline.dataset import read_dataset
from pipeline.model.numpy_ensemble import INPUT_KINDS, NumpyEnsemble, input_names, move_inputs, recent_holds
from pipeline.model.sensitivity import Sensitivity
from pipeline.runner import (
    Bundle,
    EnsemblePower,
    MoveRequest,
    Resistance,
    RunLog,
    Setpoint,
    VisaDriver,
    execute,
    make_plan,
)


def _request_from_row(row: pd.Series, trajectory: np.ndarray) -> MoveRequest:
    """What the runner knows before the command the row recorded: the holds before it (oldest first, as the
    runner keeps them), the planned shape and the resistance readings."""
    history = tuple((float(p), float(s)) for p, s in zip(row.history_w[::-1], row.history_s[::-1]))
    return MoveRequest(1, float(row.di_mm), float(row.df_mm), float(row.duration_s), float(row.duration_s),
                       str(row.prev_direction), trajectory, history, float(row.tau_s), float(row.delay_s),
                       Resistance(float(row.r_start_ohm), float(row.r_prev_start_ohm), float(row.r_rest_ohm)))


@pytest.mark.parametrize("inputs", [["paper"], ["compact"], ["compact", "history"], ["paper", "resistance"],
                                    list(INPUT_KINDS)])
def test_the_runner_builds_the_inputs_the_training_saw(tiny_pipeline: Path, inputs: list[str]) -> None:
    data = read_dataset(ws(tiny_pipeline).dataset / "train.parquet")
    depth = data.history_moves
    assert depth == 3 and np.isfinite(data.matrix(list(INPUT_KINDS))).all()
    x = data.matrix(inputs)
    assert x.shape == (len(data), len(input_names(inputs, data.inputs.shape[1], depth)))
    envelope = {"inputs": inputs, "history_moves": depth if "history" in inputs else 0}
    arrays = {"x_mean": np.zeros(x.shape[1]), "x_std": np.ones(x.shape[1]),
              "kernel_0": np.ones((2, x.shape[1], 1)), "bias_0": np.zeros((2, 1)), "y_scale": np.array(1.0),
              "y_offset": np.array(0.0)}
    power = EnsemblePower(NumpyEnsemble(arrays), envelope)
    for k in range(0, len(data), max(1, len(data) // 7)):
        row = data.context.iloc[k]
        np.testing.assert_allclose(power.features(_request_from_row(row, data.inputs[k])), x[k:k + 1], rtol=1e-12)


def test_the_runner_gives_a_stacked_ensembles_gp_the_state_the_training_saw(tiny_pipeline: Path) -> None:
    from pipeline.model.numpy_ensemble import move_state

    data = read_dataset(ws(tiny_pipeline).dataset / "train.parquet")
    for k in range(0, len(data), max(1, len(data) // 7)):
        row = data.context.iloc[k]
        asked = EnsemblePower.move(_request_from_row(row, data.inputs[k]))
        np.testing.assert_allclose(move_state(asked, 1), move_state(data.context.iloc[[k]], 1), rtol=1e-12)
        # the planned end is the dataset's last trajectory point
        assert move_state(asked, 1)[0, 2] == pytest.approx(float(data.inputs[k, -1, 1]), abs=1e-9)


def test_each_kind_of_input_is_what_it_says() -> None:
    t = np.linspace(0, 20, 5)
    moves = {"di_mm": [1.0], "df_mm": [3.0], "tau_s": [4.0], "delay_s": [0.5], "duration_s": [20.0],
             "history_w": [[2.0, 0.5, 0.0]], "history_s": [[30.0, 60.0, 0.0]],
             "r_start_ohm": [10.5], "r_prev_start_ohm": [10.2], "r_rest_ohm": [10.0]}
    trajectory = np.stack([t, 3.0 - 2.0 * np.exp(-t / 4.0)], -1)[None]
    np.testing.assert_allclose(move_inputs(["paper"], moves, trajectory), trajectory.reshape(1, -1))
    np.testing.assert_allclose(move_inputs(["compact"], moves), [[1.0, 3.0, 4.0, 0.5, 20.0]])
    np.testing.assert_allclose(move_inputs(["history"], moves), [[2.0, 0.5, 0.0, 30.0, 60.0, 0.0]])
    np.testing.assert_allclose(move_inputs(["resistance"], moves), [[0.05, 0.03]])  # R/R_rest − 1, ΔR/R_rest
    both = move_inputs(["resistance", "compact"], moves)  # always in INPUT_KINDS order, whatever the list's
    np.testing.assert_allclose(both, [[1.0, 3.0, 4.0, 0.5, 20.0, 0.05, 0.03]])
    assert input_names(["compact", "resistance"], 5, 0)[-2:] == ["r_rise", "r_change"]
    with pytest.raises(ValueError, match="expected some of"):
        move_inputs(["trajectory"], moves, trajectory)
    with pytest.raises(ValueError, match="lacks 'r_rest_ohm'"):
        move_inputs(["resistance"], {k: v for k, v in moves.items() if k != "r_rest_ohm"})
    # the runner's history (oldest first) as the dataset records it: most recent first, padded like a session start
    assert recent_holds(((0.5, 60.0), (2.0, 30.0)), 3) == ([2.0, 0.5, 0.5], [30.0, 60.0, 0.0])
    assert recent_holds((), 2) == ([0.0, 0.0], [0.0, 0.0])


def test_denoise_records_the_resistance_and_holds_before_each_command() -> None:
    """A known series: R steps with the power; the readings are the medians of the second before each command."""
    from pipeline.fit import Segment
    from pipeline.stages.denoise import move_state

    t = np.arange(0.0, 90.0, 0.1)
    power = np.where(t < 30, 0.0, np.where(t < 60, 2.0, 1.0))
    resistance = 10.0 + 0.25 * power
    series = pd.DataFrame({"t_s": t, "resistance_ohm": resistance})
    segs = [Segment("s", 0, 30.0, t[:300], np.zeros(300), 0.0, 2.0), Segment("s", 1, 60.0, t[:300], np.zeros(300),
                                                                                2.0, 1.0)]
    state = move_state(series, segs, np.array([30.0, 30.0]), depth=3)
    first, second = state[("s", 0)], state[("s", 1)]
    assert first["r_start_ohm"] == pytest.approx(10.0) and first["r_rest_ohm"] == pytest.approx(10.0)
    assert second["r_start_ohm"] == pytest.approx(10.5) and second["r_prev_start_ohm"] == pytest.approx(10.0)
    assert first["history_w"] == [0.0, 0.0, 0.0] and first["history_s"] == [30.0, 0.0, 0.0]
    assert second["history_w"] == [2.0, 0.0, 0.0] and second["history_s"] == [30.0, 30.0, 0.0]


def test_the_virtual_rig_reads_the_resistance_as_the_supply_does() -> None:
    """The sim driver's read-back carries the recorder's supply spec (0.05 % on V and on I), a fresh draw per
    reading, so R read at rest scatters by about √2·0.05 % around the element's own."""
    from pipeline.bench.recorder import Instrument
    from pipeline.runner.drivers import READ_BACK_NOISE, SimDriver

    assert Instrument(10.0).relative_noise == READ_BACK_NOISE
    driver = SimDriver("nylon", overrides={"variability.ambient_drift_k": 0.0}, seed=3)
    driver.open(RunLog(None, driver.now))
    driver.output(True)
    readings = []
    for _ in range(400):
        readings.append(driver.read_resistance())
        driver.set_power(0.0)  # a new setting: the next reading is a new one
    r = np.array(readings)
    assert np.std(r) / np.mean(r) == pytest.approx(np.sqrt(2) * READ_BACK_NOISE, rel=0.15)


def test_the_sensitivity_weighted_loss_counts_millimetres() -> None:
    """Levels 0, 1, 2 W ending at 0, 2, 10 mm: |dD/dP| = 2, 5, 8 mm/W (central differences), so a 0.1 W error at
    2 W is 0.8 mm and at 0 W 0.2 mm."""
    context = pd.DataFrame({"df_mm": [0.0, 2.0, 10.0, 10.0]})
    data = SimpleNamespace(context=context, targets=np.array([0.0, 1.0, 2.0, 2.0]))
    sens = Sensitivity.from_dataset(data)  # type: ignore[arg-type]
    np.testing.assert_allclose(sens.at(np.array([0.0, 1.0, 2.0, 0.5])), [2.0, 5.0, 8.0, 3.5])
    targets = np.array([0.0, 2.0])
    assert sens.rmse_mm(targets + 0.1, targets) == pytest.approx(math.sqrt((0.2**2 + 0.8**2) / 2))
    weights = sens.weights(targets, data.targets)
    assert weights[1] / weights[0] == pytest.approx(16.0)  # (8/2)²
    assert np.mean(sens.weights(data.targets, data.targets)) == pytest.approx(1.0)  # the loss keeps its scale


def test_the_sensitivity_reads_each_move_on_its_own_branch() -> None:
    """Heating moves at 1, 2, 3 W ending at 1, 3, 9 mm (|dD/dP| 2, 4, 6 mm/W), cooling moves at 0, 1, 2 W ending at
    0, 0.5, 1 mm (0.5 mm/W): per branch a 0.1 W error at 2 W costs 0.4 mm heating and 0.05 mm cooling. The pooled
    curve averages both branches' end points per level (0, 0.75, 2, 9 mm) and prices both alike (4.125 mm/W at
    2 W)."""
    from pipeline.config import TrainSection
    from pipeline.model.training import sensitivity

    heat_p, heat_d = [1.0, 2.0, 3.0], [1.0, 3.0, 9.0]
    cool_p, cool_d = [0.0, 1.0, 2.0], [0.0, 0.5, 1.0]
    context = pd.DataFrame({"di_mm": [0.0] * 3 + [10.0] * 3, "df_mm": heat_d + cool_d})
    data = SimpleNamespace(context=context, targets=np.array(heat_p + cool_p))
    sens = Sensitivity.from_dataset(data, "branch")  # type: ignore[arg-type]
    power, heating = np.array([1.0, 2.0, 3.0, 0.0, 2.0]), np.array([True, True, True, False, False])
    np.testing.assert_allclose(sens.at(power, heating), [2.0, 4.0, 6.0, 0.5, 0.5])
    targets, rising = np.array([2.0, 2.0]), np.array([True, False])
    np.testing.assert_allclose(sens.errors_mm(targets + 0.1, targets, rising), [0.4, 0.05])
    weights = sens.weights(targets, data.targets, rising, np.array([True] * 3 + [False] * 3))
    assert weights[0] / weights[1] == pytest.approx(64.0)  # (4 / 0.5)²
    # without directions, and as train.sensitivity: pooled builds it, the one curve of both branches
    pooled = Sensitivity.from_dataset(data)  # type: ignore[arg-type]
    np.testing.assert_allclose(sens.at(power), pooled.at(power))
    np.testing.assert_allclose(pooled.at(np.array([0.0, 1.0, 2.0, 3.0])), [0.75, 1.0, 4.125, 7.0])
    cfg = TrainSection()
    assert sensitivity(cfg.model_copy(update={"sensitivity": "pooled"}), data).heating is None  # type: ignore[arg-type]
    branch = sensitivity(cfg.model_copy(update={"sensitivity": "branch"}), data)  # type: ignore[arg-type]
    np.testing.assert_allclose(branch.at(power, heating), sens.at(power, heating))
    # a direction with a single level has no slope of its own: it reads the pooled curve
    one = SimpleNamespace(context=context.iloc[:4], targets=np.array(heat_p + [0.0]))
    lone = Sensitivity.from_dataset(one, "branch")  # type: ignore[arg-type]
    assert lone.cooling is not None
    np.testing.assert_allclose(lone.cooling.at(power), Sensitivity.from_dataset(one).at(power))  # type: ignore[arg-type]


def _moves(p: list[float], df: list[float], tau: list[float], di: float, duration: float = 10.0,
           delay: float = 0.0) -> SimpleNamespace:
    n = len(p)
    context = pd.DataFrame({"di_mm": [di] * n, "df_mm": df, "tau_s": tau, "delay_s": [delay] * n,
                            "duration_s": [duration] * n})
    return SimpleNamespace(context=context, targets=np.array(p))


def test_the_trajectory_sensitivity_is_the_rms_of_the_planned_moves_derivative() -> None:
    """Heating moves from 0 mm to 1 W → 2 mm and 2 W → 4 mm (D′ = 2 mm/W). With τ the same at both levels the
    trajectory's derivative is D′·(1 − exp(−t/τ)), whose RMS over the planned samples is below D′ (the move has not
    got there yet early on) and tends to it as the move outlasts τ; a dead time lowers it further. When more power
    also makes the move faster (τ falling with P, as a heating wire's does), the earlier samples rise with it: the
    sensitivity grows, though the end point's slope is the same."""
    t = np.linspace(0.0, 10.0, 100)
    steady = _moves([1.0, 2.0], [2.0, 4.0], [2.0, 2.0], di=0.0)
    sens = Sensitivity.from_dataset(steady, "trajectory")  # type: ignore[arg-type]
    assert sens.heating is not None
    expected = 2.0 * np.sqrt(np.mean((1.0 - np.exp(-t / 2.0)) ** 2))
    np.testing.assert_allclose(sens.heating.slope_mm_per_w, [expected, expected])
    long = Sensitivity.of_trajectories(steady.targets, steady.context.assign(duration_s=2000.0))
    np.testing.assert_allclose(long.slope_mm_per_w, 2.0, rtol=0.01)
    late = Sensitivity.of_trajectories(steady.targets, steady.context.assign(delay_s=3.0))
    assert (late.slope_mm_per_w < sens.heating.slope_mm_per_w).all()
    # τ 3 s at 1 W, 1 s at 2 W: τ′ = −2 s/W; (Di − D)·τ′ > 0, so faster adds to the rise
    power = np.array([1.0, 2.0])
    faster = Sensitivity.of_trajectories(power, _moves([1.0, 2.0], [2.0, 4.0], [3.0, 1.0], di=0.0).context)
    move, tau = np.array([-2.0, -4.0]), np.array([3.0, 1.0])
    decay = np.exp(-t[None, :] / tau[:, None])
    derivative = 2.0 * (1.0 - decay) + (move * -2.0 / tau ** 2)[:, None] * decay * t[None, :]
    np.testing.assert_allclose(faster.slope_mm_per_w, np.sqrt(np.mean(derivative ** 2, axis=1)))
    slow = Sensitivity.of_trajectories(power, _moves([1.0, 2.0], [2.0, 4.0], [3.0, 3.0], di=0.0).context)
    assert faster.slope_mm_per_w[0] > slow.slope_mm_per_w[0]
    with pytest.raises(ValueError, match="the kinds are"):
        Sensitivity.from_dataset(steady, "end")  # type: ignore[arg-type]



def test_the_forward_error_is_the_displacement_the_wrong_power_makes_along_the_planned_move() -> None:
    """``forward`` scores a move through its branch's plant. Known answers:
    - a straight branch, D = 2 mm/W·P with one τ: the plant is linear in the power, so its error is the tangent's
      for any power error, 2·|ΔP|·RMS(1 − e^{−t/τ});
    - a branch flat below 1 W (nitinol's martensite finish): a 1 W move sent 0.5 W misses by the floor alone (the
      end point is the same), where the tangent at 1 W prices the whole 0.5 W at the steep slope above it;
    - beyond the trained levels the plant holds the end level (saturation): 4 W for a 3 W move costs what 3 W does;
    - τ that falls with the power: the error grows with the speed-up even where the end point is the same;
    - the loss's weights are the trajectory's tangent either way."""
    t = np.linspace(0.0, 10.0, 100)
    rise = np.sqrt(np.mean((1.0 - np.exp(-t / 2.0)) ** 2))
    straight = _moves([1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [2.0, 2.0, 2.0], di=0.0)
    forward = Sensitivity.from_dataset(straight, "forward")  # type: ignore[arg-type]
    tangent = Sensitivity.from_dataset(straight, "trajectory")  # type: ignore[arg-type]
    heating = np.ones(3, bool)
    predicted, target = np.array([1.1, 2.9, 1.0]), np.array([1.0, 2.0, 3.0])
    np.testing.assert_allclose(forward.errors_mm(predicted, target, heating), 2.0 * np.abs(predicted - target) * rise)
    np.testing.assert_allclose(forward.errors_mm(predicted, target, heating),
                               tangent.errors_mm(predicted, target, heating))
    np.testing.assert_allclose(forward.weights(target, target, heating, heating),
                               tangent.weights(target, target, heating, heating))
    assert forward.heating is not None and forward.heating.plant is not None
    floor = forward.heating.floor_mm_per_w
    assert forward.errors_mm(np.array([4.0]), np.array([3.0]), np.ones(1, bool))[0] == pytest.approx(floor)
    # flat from 0.5 to 1 W, then 8 mm/W: the end point of 0.5 W is that of 1 W
    bend = _moves([0.5, 1.0, 1.5], [1.0, 1.0, 5.0], [2.0, 2.0, 2.0], di=0.0)
    fwd, tan = (Sensitivity.from_dataset(bend, kind) for kind in ("forward", "trajectory"))  # type: ignore[arg-type]
    one = np.ones(1, bool)
    missed = fwd.errors_mm(np.array([0.5]), np.array([1.0]), one)[0]
    assert fwd.heating is not None
    assert missed == pytest.approx(fwd.heating.floor_mm_per_w * 0.5)
    assert tan.errors_mm(np.array([0.5]), np.array([1.0]), one)[0] > 3.0 * missed
    # half way up the steep stretch the plant's error is the straight line's: 4 mm/W·0.25 W·RMS(1 − e)
    np.testing.assert_allclose(fwd.errors_mm(np.array([1.25]), np.array([1.0]), one), 8.0 * 0.25 * rise)
    # the same end points, τ 3 s at 1 W and 1 s at 2 W: sent 2 W instead of 1, the move gets there sooner
    faster = _moves([1.0, 2.0], [2.0, 2.0], [3.0, 1.0], di=0.0)
    gap = np.exp(-t / 3.0) - np.exp(-t)
    np.testing.assert_allclose(Sensitivity.from_dataset(faster, "forward").errors_mm(  # type: ignore[arg-type]
        np.array([2.0]), np.array([1.0]), one), 2.0 * np.sqrt(np.mean(gap ** 2)))
    # without the moves' directions a score is the pooled first-order one
    np.testing.assert_allclose(forward.errors_mm(predicted, target), tangent.errors_mm(predicted, target))


# ------------------------------------------------------------------------------------- the runner reads R

def _linear_bundle(tmp_path: Path, second_member_rise_w: float = 10.0) -> Bundle:
    """A one-layer 'ensemble' whose power is 1 W + 10 W per unit of resistance rise, on compact + resistance (its
    second member's slope can differ: then the members disagree as R rises)."""
    inputs = ["compact", "resistance"]
    n = len(input_names(inputs, 5, 0))
    kernel = np.zeros((2, n, 1))
    kernel[:, -2, 0] = 10.0, second_member_rise_w  # r_rise
    arrays = {"x_mean": np.zeros(n), "x_std": np.ones(n), "kernel_0": kernel, "bias_0": np.array([[1.0], [1.0]]),
              "y_scale": np.array(1.0), "y_offset": np.array(0.0)}
    tau = {"powers": [[0, 0, 0, 0, 0]], "mean": [0.0], "scale": [1.0], "coef_log_tau": [0.0],
           "intercept_log_tau": math.log(5.0), "coef_delay": [0.0], "intercept_delay": 0.0, "tau_range_s": [1, 50],
           "max_delay_s": 1.0}
    envelope = {"displacement_mm": [0.0, 5.0], "power_w": [0.0, 4.0], "duration_s": [10.0, 40.0], "points": 5,
                "inputs": inputs, "history_moves": 0, "resistance": {"rise_median": 0.02, "change_median": 0.0}}
    manifest = {"material": "nylon", "registered_model": "controller-nylon", "registered_version": "1",
                "max_power_w": 4.0, "max_std_w": 0.5}
    return Bundle(tmp_path, manifest, NumpyEnsemble(arrays), tau, envelope)


class _ReadingDriver:
    """A driver whose element reads ``readings`` in turn; it records what it was told."""

    name = "fake"

    def __init__(self, readings: list[float]) -> None:
        self.readings, self.powers, self.t = list(readings), [], 0.0

    def open(self, log):
        self.log = log

    def set_power(self, watts: float) -> None:
        self.powers.append(watts)

    def output(self, on: bool) -> None:
        pass

    def read_resistance(self) -> float:
        return self.readings.pop(0)

    def measure(self) -> dict:
        return {}

    def regulate(self) -> None:
        pass

    def wait(self, seconds: float) -> None:
        self.t += seconds

    def now(self) -> float:
        return self.t

    def close(self) -> None:
        pass


def test_the_runner_asks_again_with_the_resistance_it_reads_before_every_move(tmp_path: Path) -> None:
    bundle = _linear_bundle(tmp_path)
    steps = make_plan(bundle, [Setpoint(3.0, 20.0), Setpoint(1.0, 20.0)], 0.5)
    assert [s.power_w for s in steps] == pytest.approx([1.2, 1.2])  # planned with the typical 2 % rise
    driver = _ReadingDriver([10.0, 10.5])  # the first reading is the rest one: 0 %, then 5 %
    log = RunLog(None, driver.now)
    execute(steps, driver, log, bundle.max_power_w, 1.0, EnsemblePower(bundle.ensemble, bundle.envelope))
    assert driver.powers[1:3] == pytest.approx([1.0, 1.5])  # set_power(0) first; then 1 W + 10 × rise
    assert driver.powers[-1] == 0.0
    said = [r["detail"] for r in log.rows if r["event"] == "resistance"]
    assert len(said) == 2 and "R 10.5 Ω (rest 10 Ω)" in said[1]
    # a reading the ensemble is unsure of stops the run, output off
    unsure = _linear_bundle(tmp_path, second_member_rise_w=30.0)  # the members disagree once R rises
    steps = make_plan(unsure, [Setpoint(3.0, 20.0), Setpoint(1.0, 20.0)], 0.5, force=True)
    driver = _ReadingDriver([10.0, 12.0])  # move 2 at a 20 % rise: 3 W and 7 W
    from pipeline.runner import RunnerError

    with pytest.raises(RunnerError, match="std .* above --max-std-w"):
        execute(steps, driver, RunLog(None, driver.now), 4.0, 1.0, EnsemblePower(unsure.ensemble, unsure.envelope),
                0.5)
    assert driver.powers[-1] == 0.0


def test_a_reading_the_ensemble_is_unsure_of_hands_the_move_to_its_fallback(tmp_path: Path) -> None:
    unsure = _linear_bundle(tmp_path, second_member_rise_w=30.0)
    # the branch-aware fallback: both curves 0 → 4 W over 0 → 5 mm, so 1 mm asks 0.8 W
    unsure.envelope["fallback"] = {"kind": "branch", "prior_heating_p": [0.0, 4.0], "prior_heating_d": [0.0, 5.0],
                                   "prior_cooling_p": [0.0, 4.0], "prior_cooling_d": [0.0, 5.0]}
    steps = make_plan(unsure, [Setpoint(3.0, 20.0), Setpoint(1.0, 20.0)], 0.5)  # planned at the typical 2 % rise
    assert not any(s.fallback for s in steps)
    driver = _ReadingDriver([10.0, 12.0])  # move 2 at a 20 % rise: the members ask 3 W and 7 W
    log = RunLog(None, driver.now)
    execute(steps, driver, log, 4.0, 1.0, EnsemblePower(unsure.ensemble, unsure.envelope), 0.5,
            on_uncertain="fallback")
    assert driver.powers[1:3] == pytest.approx([1.0, 0.8]) and driver.powers[-1] == 0.0
    assert steps[1].fallback and steps[1].power_w == pytest.approx(0.8)
    said = [r["detail"] for r in log.rows if r["event"] == "fallback"]
    assert len(said) == 1 and "branch-aware fallback's 0.800 W is sent instead" in said[0]


def test_a_reading_the_ensemble_is_unsure_of_is_blended_with_the_fallback(tmp_path: Path) -> None:
    unsure = _linear_bundle(tmp_path, second_member_rise_w=30.0)
    unsure.envelope["fallback"] = {"kind": "branch", "prior_heating_p": [0.0, 4.0], "prior_heating_d": [0.0, 5.0],
                                   "prior_cooling_p": [0.0, 4.0], "prior_cooling_d": [0.0, 5.0], "error_w": 0.4}
    steps = make_plan(unsure, [Setpoint(3.0, 20.0), Setpoint(1.0, 20.0)], 0.5)
    driver = _ReadingDriver([10.0, 12.0])  # move 2 at a 20 % rise: the members ask 3 W and 7 W, the fallback 0.8 W
    log = RunLog(None, driver.now)
    execute(steps, driver, log, 4.0, 1.0, EnsemblePower(unsure.ensemble, unsure.envelope), 0.5, on_uncertain="blend")
    mean, std = steps[1].power_mean_w, steps[1].power_std_w
    assert mean == pytest.approx(5.0) and std > 0.5  # what the executor re-asked with the measured resistance
    weight = 0.16 / (0.16 + std ** 2)
    assert steps[1].fallback and steps[1].power_w == pytest.approx(weight * mean + (1 - weight) * 0.8)
    assert driver.powers[2] == pytest.approx(steps[1].power_w) and driver.powers[-1] == 0.0
    said = [r["detail"] for r in log.rows if r["event"] == "fallback"]
    assert len(said) == 1 and "blended with the branch-aware fallback's 0.800 W by their precisions" in said[0]


def test_the_dry_run_says_what_the_runner_will_measure(tmp_path: Path) -> None:
    from pipeline.runner import format_plan

    bundle = _linear_bundle(tmp_path)
    text = format_plan(bundle, make_plan(bundle, [Setpoint(3.0, 20.0)], 0.5))
    assert "inputs: compact, resistance" in text and "reads the element's resistance" in text


class _Supply:
    """An instrument that answers the software constant-power commands: a 10 Ω element."""

    def __init__(self) -> None:
        self.volts, self.sent = 0.0, []

    def write(self, command: str) -> None:
        self.sent.append(command)
        if command.startswith("VOLT "):
            self.volts = float(command.split()[1])

    def query(self, command: str) -> str:
        self.sent.append(command)
        return f"{self.volts:.6f}" if command == "MEAS:VOLT?" else f"{self.volts / 10.0:.6f}"

    def close(self) -> None:
        pass


def test_the_visa_driver_probes_the_resistance_when_no_current_flows() -> None:
    profile = {"commands": {"output_on": "OUTP ON", "output_off": "OUTP OFF", "set_voltage": "VOLT {volts:.4f}",
                            "measure_voltage": "MEAS:VOLT?", "measure_current": "MEAS:CURR?"},
               "software_cp": {"probe_voltage_v": 0.2, "probe_s": 0.0, "min_current_a": 0.005}}
    supply = _Supply()
    driver = VisaDriver("FAKE::INSTR", profile, opener=lambda name: supply, sleep=lambda s: None)
    driver.open(RunLog(None, driver.clock))
    assert driver.read_resistance() == pytest.approx(10.0)
    assert supply.sent[-6:] == ["MEAS:VOLT?", "MEAS:CURR?", "VOLT 0.2000", "MEAS:VOLT?", "MEAS:CURR?", "VOLT 0.0000"]
    assert supply.volts == 0.0  # the probe is undone: 0 W was asked


# ------------------------------------------------------------------------ a state-aware model end to end

@pytest.fixture(scope="module")
def state_aware(tmp_path_factory: pytest.TempPathFactory, tiny_pipeline: Path, tiny_params_dict: dict) -> Path:
    """The tiny pipeline trained on every kind of input, with the displacement loss."""
    import shutil

    from pipeline.config import deep_merge, parse_params
    from pipeline.stages.train import train

    root = tmp_path_factory.mktemp("state_aware")
    shutil.copytree(tiny_pipeline, root, dirs_exist_ok=True)
    # its own registry name: the session's other tests own controller-nylon's versions and aliases
    params = parse_params(deep_merge(tiny_params_dict, {"train": {"inputs": list(INPUT_KINDS), "loss": "displacement",
                                                                  "epochs": 100, "members": 4,
                                                                  "registry": {"name": "state-aware-{material}"}}}))
    train(params, ws(root), show_progress=False)
    return root


def test_a_state_aware_model_records_its_inputs_and_serves_both_forms(state_aware: Path) -> None:
    import json

    import mlflow

    from pipeline.model.artifact import ControllerArtifact
    from pipeline.model.pyfunc import move_frame

    controller = ControllerArtifact.load(ws(state_aware).model)
    env = controller.envelope
    assert env["inputs"] == list(INPUT_KINDS) and env["history_moves"] == 3
    assert len(env["features"]) == controller.ensemble.features == 200 + 5 + 6 + 2
    assert set(env["resistance"]) == {"rise_median", "change_median"}
    metrics = json.loads((state_aware / "metrics/nylon/train.json").read_text())
    assert metrics["val_rmse_mm_priced"] > 0
    rows = pd.read_parquet(ws(state_aware).dataset / "val.parquet")
    assert controller.metadata["registered_model"] == "state-aware-nylon"
    model = mlflow.pyfunc.load_model(f"models:/state-aware-nylon/{controller.metadata['registered_version']}")
    served = model.predict(rows)  # the dataset's rows as they are
    val = read_dataset(ws(state_aware).dataset / "val.parquet")
    mean, std = controller.ensemble.predict(val.matrix(env["inputs"]), val.context)
    np.testing.assert_allclose(served.power_w_mean, mean, atol=1e-9)
    np.testing.assert_allclose(served.power_w_std, std, atol=1e-9)
    # a plain move description: the model plans the trajectory as the runner's planner does
    plain = model.predict(move_frame(val.context))
    bundle = Bundle(ws(state_aware).model, {"max_power_w": 4.0, "max_std_w": 9.0}, controller.ensemble,
                    controller.tau, env)
    for k, row in val.context.iterrows():
        history = tuple((float(p), float(s)) for p, s in zip(row.history_w[::-1], row.history_s[::-1]))
        step = make_plan(bundle, [Setpoint(float(row.df_mm), float(row.duration_s))], float(row.di_mm),
                         history=history, previous=str(row.prev_direction), strict=False,
                         resistance=Resistance(float(row.r_start_ohm), float(row.r_prev_start_ohm),
                                               float(row.r_rest_ohm)))[0]
        # the float32 forward pass rounds a batch and a single row differently, at 1e-7 W
        assert plain.power_w_mean[k] == pytest.approx(step.power_mean_w, abs=1e-6)
    with pytest.raises(Exception, match="r_start_ohm"):
        model.predict(move_frame(val.context).drop(columns=["r_start_ohm", "r_prev_start_ohm", "r_rest_ohm"]))


def test_the_spread_is_calibrated_on_the_inner_set() -> None:
    from pipeline.model.training import calibrate_std, calibration_rows, ensemble_metrics

    rng = np.random.default_rng(0)
    targets = np.zeros(2000)
    errors = rng.normal(0, 3.0, 2000)  # the mean is off by N(0, 3²) while the members spread by 1: too narrow
    members = errors[:, None] + np.array([-1.0, 1.0])[None, :]  # std over two members = 1
    scale = calibrate_std(members, targets, 0.95)
    assert scale == pytest.approx(1.96 * 3.0 / 2, rel=0.05)  # the 95 % point of |N(0, 3²)| is 1.96·3 = 2·scale
    m = ensemble_metrics(members, targets, scale)
    assert m["val_within_2sigma"] == pytest.approx(0.95, abs=0.01) and m["val_within_2sigma_uncalibrated"] < 0.55
    arrays = {"x_mean": np.zeros(1), "x_std": np.ones(1), "kernel_0": np.ones((2, 1, 1)),
              "bias_0": np.array([[0.0], [2.0]]), "y_scale": np.array(1.0), "y_offset": np.array(0.0),
              "std_scale": np.array(2.5)}
    assert NumpyEnsemble(arrays).predict(np.zeros((1, 1)))[1][0] == pytest.approx(2.5)  # spread 1 × 2.5
    # fewer than 19 inner moves have no 95 % point for a new move: the spread stays raw
    assert calibration_rows(0.95) == 19 and calibration_rows(0.9) == 9
    assert calibrate_std(members[:18], targets[:18], 0.95) == 1.0 != calibrate_std(members[:19], targets[:19], 0.95)
    z = np.abs(errors[:19]) / 1.0
    assert calibrate_std(members[:19], targets[:19], 0.95) == pytest.approx(z.max() / 2)  # the 19th of 19


def test_the_calibrated_spread_covers_new_moves_as_promised_with_few_inner_moves() -> None:
    """Split conformal: with 19 or 30 inner moves, ±2σ covers a new move at least 95 % of the time (over many
    draws), where the plain 95 % quantile of the inner errors falls short."""
    from pipeline.model.training import calibrate_std

    rng = np.random.default_rng(1)
    spread = np.array([-1.0, 1.0])[None, :]
    for n in (19, 30):
        covered, plain = [], []
        for _ in range(4000):
            errors = rng.standard_t(4, n + 1) * 2.0  # heavy-tailed: nothing Gaussian is assumed
            scale = calibrate_std(errors[:n, None] + spread, np.zeros(n), 0.95)
            covered.append(abs(errors[n]) <= 2 * scale)
            plain.append(abs(errors[n]) <= np.quantile(np.abs(errors[:n]), 0.95))
        assert np.mean(covered) >= 0.945 and np.mean(plain) < np.mean(covered)


def test_the_tail_of_a_z_score_from_few_members_is_known() -> None:
    """Monte Carlo of the model member_count_ratio states: members scatter by 1 about their mean, which misses by
    N(0, c² + 1/k). The 95 % point of |error|/spread from k members, against twenty's, is the ratio it gives."""
    from pipeline.model.training import member_count_ratio

    rng = np.random.default_rng(2)

    def point(k: int, c2: float) -> float:
        spread = rng.normal(size=(400_000, k)).std(axis=1)
        return float(np.quantile(np.abs(rng.normal(size=400_000)) * np.sqrt(c2 + 1 / k) / spread, 0.95))

    for c2 in (16.0, 0.25):
        full = point(20, c2)
        for k in (3, 7):
            assert member_count_ratio(np.array([k]), 20, 0.95, c2)[0] == pytest.approx(point(k, c2) / full, rel=0.02)
    ratio = member_count_ratio(np.array([3, 7, 20]), 20, 0.95)
    assert ratio[2] == pytest.approx(1.0) and 1.0 < ratio[1] < ratio[0]
    assert member_count_ratio(np.array([7]), 20, 0.95, 0.0)[0] > ratio[1]  # the mean's own noise: 1/7 against 1/20


def test_out_of_bag_scores_come_from_the_members_that_never_saw_a_row() -> None:
    from pipeline.model.training import out_of_bag_z_scores

    members = np.array([[0.0, 2.0, 4.0, 100.0], [1.0, 1.0, 3.0, 5.0], [9.0, 9.0, 9.0, 9.0]])
    counts = np.array([[0, 0, 0, 2], [0, 1, 0, 0], [1, 1, 1, 0]])  # row 3: one member out of bag, skipped
    z, k = out_of_bag_z_scores(members, np.array([1.0, 0.0, 0.0]), counts)
    # row 1: members 0–2 (mean 2, spread √(8/3)), not the in-bag member's 100; row 2: members 0, 2, 3 (mean 3)
    np.testing.assert_allclose(z, [1 / np.sqrt(8 / 3), 3 / np.std([1.0, 3.0, 5.0])])
    np.testing.assert_array_equal(k, [3, 3])
    with pytest.raises(ValueError, match="two members"):
        out_of_bag_z_scores(members, np.zeros(3), counts, min_members=1)


def test_scores_from_a_single_member_are_refused_and_a_one_member_ensemble_is_taken_as_it_is() -> None:
    from pipeline.model.training import conformal_scale

    z = np.linspace(0.1, 4.0, 40)
    with pytest.raises(ValueError, match="at least two members"):
        conformal_scale(z, 0.95, np.r_[np.full(39, 7), 1], 20)
    assert conformal_scale(z, 0.95, np.full(40, 7), 1) == conformal_scale(z, 0.95) == pytest.approx(z[-2] / 2)
    assert conformal_scale(z, 0.95, np.full(40, 20), 20) == pytest.approx(z[-2] / 2)  # all from the ensemble
    assert conformal_scale(z, 0.95, np.full(40, 5), 20) < z[-2] / 2  # from five members: their tail taken out


def test_out_of_bag_calibration_covers_new_moves_as_promised() -> None:
    """A synthetic bagged ensemble whose members share a bias per move (what bootstrap spread cannot see): the
    out-of-bag scores of 120 training moves calibrate ±2σ to cover 95 % of new moves, and the same scores taken as
    if they came from all twenty members cover more (their few members' spread is noisier). With a bias three
    spreads wide the raw spread covers far less."""
    from pipeline.model.ensemble import bootstrap_counts
    from pipeline.model.training import conformal_scale, out_of_bag_z_scores

    rng = np.random.default_rng(3)
    for c, df in ((3.0, 5), (0.5, 0)):  # a heavy-tailed bias three spreads wide; a normal one half a spread
        covered, uncorrected, raw = [], [], []
        for _ in range(100):
            n, m = 120, 20
            counts = bootstrap_counts(n, m, rng.integers(0, 2**31, m))
            bias = (rng.standard_t(df, n + 200) if df else rng.normal(size=n + 200)) * c
            members = bias[:, None] + rng.normal(size=(n + 200, m))
            members[:n][counts > 0] *= 0.2  # a member is near the truth (0) on the rows it learned: not a new move
            z, k = out_of_bag_z_scores(members[:n], np.zeros(n), counts)
            new = members[n:]  # new moves: every member is out of bag
            error, spread = np.abs(new.mean(axis=1)), new.std(axis=1)
            covered.append(np.mean(error <= 2 * conformal_scale(z, 0.95, k, m) * spread))
            uncorrected.append(np.mean(error <= 2 * conformal_scale(z, 0.95) * spread))
            raw.append(np.mean(error <= 2 * spread))
        assert np.mean(covered) == pytest.approx(0.95, abs=0.01), (c, df)
        assert np.mean(uncorrected) > np.mean(covered) + 0.015
        assert np.mean(raw) < 0.6 or c < 1


def test_training_reports_coverage_and_a_reliability_diagram(tiny_trained: Path) -> None:
    import json

    metrics = json.loads((tiny_trained / "metrics/nylon/train.json").read_text())
    assert metrics["std_scale"] > 0 and 0 <= metrics["val_within_2sigma_uncalibrated"] <= 1
    table = pd.read_csv(tiny_trained / "plots/nylon/train/reliability.csv")
    assert list(table.columns) == ["nominal", "observed_raw", "observed_calibrated"]
    assert (np.diff(table.observed_calibrated) >= 0).all()  # wider intervals never cover less
    assert (tiny_trained / "plots/nylon/train/reliability.png").stat().st_size > 1000
