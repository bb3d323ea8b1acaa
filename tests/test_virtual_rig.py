"""The virtual rig: the runner's executor on its sim driver is the bench (same physics as a direct simulation),
whatever period the runner measures at, and a snapshot replays a run exactly (paired runs)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.bench import build_bench
from pipeline.bench.protocols import Schedule
from pipeline.bench.simulate import simulate
from pipeline.control.virtual_rig import VirtualRig, holds
from pipeline.runner.execution import Hold

QUIET = {"variability.ambient_drift_k": 0.0, "variability.gain_jitter": 0.0, "variability.convection_jitter": 0.0,
         "variability.air_current_jitter": 0.0}


def _quiet(material: str = "nylon") -> VirtualRig:
    actuator, camera = build_bench(material, QUIET)
    return VirtualRig(actuator, camera, 6.0)


@pytest.mark.parametrize("material", ["nylon", "nitinol"])
def test_the_runner_on_the_sim_driver_is_the_bench(material: str) -> None:
    """On a bench without noise, the executor's holds give the direct simulation's trajectory (the same frames)."""
    rig = _quiet(material)
    powers = [1.0, 3.0, 2.0] if material == "nylon" else [0.1, 0.3, 0.15]
    run = rig.run(rig.at_rest(), holds(powers, [20.0, 10.0, 7.5]), physics=np.random.SeedSequence(1))
    direct = simulate(rig.driver.actuator, Schedule(np.array(powers), np.array([20.0, 10.0, 7.5])), rig.dt,
                      np.random.default_rng(1))
    n = len(direct.t_s)
    np.testing.assert_allclose(run.t_s[:n], direct.t_s, atol=1e-9)
    np.testing.assert_allclose(run.displacement_mm[:n], direct.displacement_mm - direct.displacement_mm[0],
                               atol=1e-9)
    assert run.t_s[-1] == pytest.approx(37.5) and len(run.t_s) == n + 1  # and the instant the last hold ends
    assert run.end.power == 0.0 and run.end.on is False  # the executor switched it off


def test_how_the_runner_cuts_its_waits_does_not_change_the_physics() -> None:
    actuator, camera = build_bench("nylon", QUIET)
    coarse, fine = VirtualRig(actuator, camera, 6.0), VirtualRig(actuator, camera, 6.0, period_s=0.1)
    steps = holds([2.0, 0.5], [15.0, 9.0])
    a = coarse.run(coarse.at_rest(), steps, physics=np.random.SeedSequence(0))
    b = fine.run(fine.at_rest(), steps, physics=np.random.SeedSequence(0))
    np.testing.assert_allclose(b.displacement_mm, a.displacement_mm, atol=1e-9)


def test_a_snapshot_replays_the_same_run_and_another_seed_another_one() -> None:
    actuator, camera = build_bench("nylon")  # the realistic bench, noise and drifts included
    rig = VirtualRig(actuator, camera, 6.0)
    pre = rig.run(rig.at_rest(), holds([1.0, 2.0], [60.0, 20.0]), physics=np.random.SeedSequence(3))
    move = [Hold(0, 3.0, 12.0)]
    first = rig.run(pre.end, move, physics=np.random.SeedSequence(4))
    rig.run(pre.end, [Hold(0, 0.5, 30.0)], physics=np.random.SeedSequence(9))  # another controller in between
    again = rig.run(pre.end, move, physics=np.random.SeedSequence(4))
    np.testing.assert_array_equal(again.displacement_mm, first.displacement_mm)
    other = rig.run(pre.end, move, physics=np.random.SeedSequence(5))
    assert not np.allclose(other.displacement_mm, first.displacement_mm)
    # the move starts where preconditioning left the specimen, relative to the same rest frame
    assert first.displacement_mm[0] == pytest.approx(pre.displacement_mm[-1], abs=1e-9)
    assert first.rest_mm == pre.rest_mm and first.displacement_mm[-1] > first.displacement_mm[0] + 0.5
    assert math.isnan(pre.resistance_end_ohm) and not pre.resistance_before_ohm  # not asked for
    read = rig.run(rig.at_rest(), holds([1.0, 2.0], [60.0, 20.0]), physics=np.random.SeedSequence(3), resistance=True)
    assert math.isfinite(read.resistance_end_ohm) and len(read.resistance_before_ohm) == 2
    np.testing.assert_array_equal(read.displacement_mm, pre.displacement_mm)  # reading R moves nothing


def test_the_executor_clamps_a_command_above_the_rig_limit() -> None:
    rig = _quiet()
    capped = rig.run(rig.at_rest(), holds([9.0], [10.0]), physics=np.random.SeedSequence(0))
    at_limit = rig.run(rig.at_rest(), holds([6.0], [10.0]), physics=np.random.SeedSequence(0))
    np.testing.assert_allclose(capped.displacement_mm, at_limit.displacement_mm, atol=1e-12)


def test_a_snapshot_without_its_rest_reading_is_refused_clearly() -> None:
    """A restored state with no rest frame has nothing to measure against: a clear error, not a silent 0 mm."""
    from dataclasses import replace

    from pipeline.runner.errors import RunnerError

    rig = _quiet()
    pre = rig.run(rig.at_rest(), holds([1.0], [5.0]), physics=np.random.SeedSequence(0))
    rig.driver.restore(replace(pre.end, rest_mm=None))
    with pytest.raises(RunnerError, match="rest reading is missing"):
        rig.driver.measure()
    assert rig.run(pre.end, holds([1.0], [1.0])).displacement_mm.size > 1  # the good snapshot is untouched
