"""The compiled bench loop (pipeline/bench/compiled.py) against the Python loop it twins: the same runs, bit for bit,
for every built-in material, source and bench profile, from rest and from a continued state; the Python loop where
there is no kernel or no numba."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.signal import lfilter

from pipeline import jit
from pipeline.bench import build_bench, compiled
from pipeline.bench.protocols import Schedule
from pipeline.bench.simulate import BenchRun, simulate
from pipeline.bench.sources import ConstantCurrentSource, ConstantPowerSource, ConstantVoltageSource

DT = 1 / 30
FIELDS = ("voltage_v", "current_a", "resistance_ohm", "temperature_c", "core_c", "strain", "displacement_mm",
          "ambient_c")
# setpoints per material and source unit: up to the wire's and the coil's heating ranges, with rests between
LEVELS = {("nylon", "W"): [2.0, 3.5, 0.5, 4.5, 0.0], ("nylon", "V"): [9.0, 14.0, 3.0, 0.0, 12.0],
          ("nylon", "A"): [0.3, 0.45, 0.1, 0.0, 0.35], ("nitinol", "W"): [0.12, 0.3, 0.05, 0.35, 0.0],
          ("nitinol", "V"): [3.0, 5.0, 1.0, 0.0, 4.5], ("nitinol", "A"): [0.2, 0.35, 0.05, 0.0, 0.3]}


@pytest.fixture
def compiled_runs(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Counts the runs that took the compiled loop: a comparison must compare it, not Python with Python."""
    assert jit.available(), "numba is a dependency: the compiled loop must be testable here"
    calls = [0]
    run = compiled.run

    def counted(*args, **kwargs):  # type: ignore[no-untyped-def]
        calls[0] += 1
        return run(*args, **kwargs)

    monkeypatch.setattr(compiled, "run", counted)
    return calls


def assert_same(a: BenchRun, b: BenchRun) -> None:
    for name in FIELDS:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.overheated == b.overheated
    assert repr(vars(a.final_state)) == repr(vars(b.final_state))  # every float of the state, to the last bit


@pytest.mark.parametrize("material", ["nylon", "nitinol"])
@pytest.mark.parametrize("profile", ["realistic", "ideal"])
@pytest.mark.parametrize("source", [ConstantPowerSource(), ConstantVoltageSource(), ConstantCurrentSource()],
                         ids=["power", "voltage", "current"])
def test_the_compiled_loop_gives_the_python_loops_runs_bit_for_bit(material: str, profile: str, source,
                                                                   compiled_runs: list[int]) -> None:
    actuator, _ = build_bench(material, profile=profile, specimen=3)
    schedule = Schedule(np.array(LEVELS[material, source.unit]), np.full(5, 24.0))
    runs = {engine: simulate(actuator, schedule, DT, np.random.default_rng(5), source=source, start_dose_j=400.0,
                             engine=engine) for engine in ("compiled", "python")}
    assert np.ptp(runs["python"].strain) > 0.002  # the run moves the actuator: a real comparison
    assert_same(runs["compiled"], runs["python"])
    # a run continued from each engine's final state: the packed state was written back whole
    again = {engine: simulate(actuator, schedule, DT, np.random.default_rng(6), source=source,
                              state=runs[engine].final_state, engine=engine) for engine in ("compiled", "python")}
    assert_same(again["compiled"], again["python"])
    assert compiled_runs[0] == 2


def test_a_coil_without_plays_or_creep_untrained_and_unaged_is_the_same_too(compiled_runs: list[int]) -> None:
    actuator, _ = build_bench("nylon", overrides={"strain.play_operators": 0, "strain.creep_fast_fraction": 0.0,
                                                  "strain.creep_fraction": 0.0, "strain.creep_slow_fraction": 0.0,
                                                  "ageing.dose_scale_j": 0.0, "trained": False})
    schedule = Schedule(np.array([3.0, 0.0]), np.array([20.0, 10.0]))
    runs = [simulate(actuator, schedule, DT, np.random.default_rng(8), start_dose_j=5.0, engine=engine)
            for engine in ("compiled", "python")]
    assert_same(*runs)
    assert compiled_runs[0] == 1


def test_a_state_of_another_coils_shape_runs_in_python(compiled_runs: list[int]) -> None:
    actuator, _ = build_bench("nylon")
    other, _ = build_bench("nylon", overrides={"strain.play_operators": 6})
    state = other.rest_state()
    schedule = Schedule(np.array([2.0]), np.array([5.0]))
    runs = [simulate(actuator, schedule, DT, np.random.default_rng(9), state=state, engine=engine)
            for engine in ("compiled", "python")]
    assert_same(*runs)
    assert compiled_runs[0] == 0  # the kernel declined it: the laws of the Python loop apply, as they always did


def test_auto_switches_to_the_compiled_loop_within_a_process(monkeypatch: pytest.MonkeyPatch,
                                                             compiled_runs: list[int]) -> None:
    monkeypatch.setattr(compiled.SWITCH, "done", compiled.COMPILE_AFTER_STEPS - 100)
    actuator, _ = build_bench("nitinol")
    schedule = Schedule(np.array([0.2, 0.0]), np.array([4.0, 4.0]))
    first, second = (simulate(actuator, schedule, DT, np.random.default_rng(10)) for _ in range(2))
    assert compiled_runs[0] == 1  # the first run crossed the threshold in Python, the second was compiled
    assert_same(first, second)


def test_an_overheating_run_is_flagged_by_both_loops(compiled_runs: list[int]) -> None:
    actuator, _ = build_bench("nylon", specimen=0)
    schedule = Schedule(np.array([9.0]), np.array([120.0]))
    hot = {engine: simulate(actuator, schedule, DT, np.random.default_rng(1), engine=engine)
           for engine in ("compiled", "python")}
    assert hot["python"].overheated
    assert_same(hot["compiled"], hot["python"])
    assert compiled_runs[0] == 1


def test_the_compiled_filter_is_lfilters_arithmetic(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(compiled.SWITCH, "done", compiled.COMPILE_AFTER_STEPS)  # engaged
    rng = np.random.default_rng(2)
    for n in (1, 2, 31, 20_000):
        shocks, a = rng.standard_normal(n) * 0.01, float(np.exp(-DT / 300.0))
        expected, _ = lfilter([1.0], [1.0, -a], shocks, zi=[a * 0.37])
        assert np.array_equal(compiled.ou_path(shocks, a, a * 0.37), expected)


def test_auto_compiles_only_after_enough_python_steps(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(compiled.SWITCH, "done", 0)
    assert not compiled.choose("auto", 1000)
    assert compiled.SWITCH.done == 1000
    monkeypatch.setattr(compiled.SWITCH, "done", compiled.COMPILE_AFTER_STEPS)
    assert compiled.engaged() and compiled.choose("auto", 10)
    assert not compiled.choose("python", 10)
    with pytest.raises(ValueError, match="unknown simulation engine 'fast'"):
        compiled.choose("fast", 10)


def test_without_numba_every_engine_runs_the_python_loop(monkeypatch: pytest.MonkeyPatch) -> None:
    actuator, _ = build_bench("nitinol")
    schedule = Schedule(np.array([0.25, 0.0]), np.array([10.0, 10.0]))
    reference = simulate(actuator, schedule, DT, np.random.default_rng(4), engine="python")
    monkeypatch.setattr(jit, "available", lambda: False)
    assert not jit.available() and not compiled.choose("compiled", 10)
    assert_same(simulate(actuator, schedule, DT, np.random.default_rng(4), engine="compiled"), reference)


def test_a_material_without_a_kernel_and_a_source_of_its_own_run_in_python() -> None:
    sys.path.insert(0, str(Path(__file__).parent / "plugins"))
    try:
        toy, _ = build_bench("toy", plugin="toy_material")
    finally:
        sys.path.remove(str(Path(__file__).parent / "plugins"))
    assert not hasattr(toy.dynamics(DT), "compiled")
    run = simulate(toy, Schedule(np.array([1.0]), np.array([5.0])), DT, np.random.default_rng(0), engine="compiled")
    assert np.ptp(run.temperature_c) > 0

    @dataclasses.dataclass(frozen=True)
    class Doubled(ConstantPowerSource):
        """A source of another type: the compiled loop knows only the bench's three."""

    actuator, _ = build_bench("nylon")
    assert compiled.source_kernel(Doubled()) is None
    schedule = Schedule(np.array([2.0]), np.array([5.0]))
    assert_same(simulate(actuator, schedule, DT, np.random.default_rng(0), source=Doubled(), engine="compiled"),
                simulate(actuator, schedule, DT, np.random.default_rng(0), engine="python"))


def test_the_identified_models_compiled_loops_are_its_python_loops(monkeypatch: pytest.MonkeyPatch) -> None:
    from pipeline.control import identified

    assert identified.jit_available()
    rng = np.random.default_rng(3)
    power = np.repeat(rng.uniform(0.0, 1.0, 60), 200)  # 12,000 samples of steps: long enough to compile
    dt = np.full(len(power), 0.1)
    radii, start = [0.0, 0.05, 0.1, 0.2], [0.0, 0.01, -0.02, 0.03]
    theta = identified._theta(power, dt, 0.0, 8.0, 0.3)
    plays, final = identified._plays(theta, radii, start)
    monkeypatch.setattr(identified, "COMPILE_FROM", 10**9)  # the Python loops
    assert np.array_equal(identified._theta(power, dt, 0.0, 8.0, 0.3), theta)
    python_plays, python_final = identified._plays(theta, radii, start)
    assert np.array_equal(python_plays, plays) and python_final == final
    assert np.ptp(plays[:, -1]) > 0.1  # the operators moved
