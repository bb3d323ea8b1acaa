"""Known answers and invariants of the bench physics."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.bench import build_bench
from pipeline.bench import thermal as heat
from pipeline.bench.characterization import compare_sources, hysteresis_width_w, staircase_loop
from pipeline.bench.materials import nylon
from pipeline.bench.materials.nylon import NylonActuator
from pipeline.bench.protocols import Schedule, characterization
from pipeline.bench.simulate import simulate

DT = 1 / 30


def ideal() -> NylonActuator:
    """The quiet bench (``bench.profile: ideal``): one thermal node, one creep time, nominal parameters."""
    actuator, _ = build_bench("nylon", profile="ideal")
    assert isinstance(actuator, NylonActuator)
    return actuator


def quiet(actuator: NylonActuator, **strain: float) -> NylonActuator:
    """The actuator without random drifts (and with strain overrides), for known-answer tests."""
    var = dataclasses.replace(actuator.variability, ambient_drift_k=0.0, gain_jitter=0.0, convection_jitter=0.0,
                              air_current_jitter=0.0)
    return dataclasses.replace(actuator, variability=var, strain=dataclasses.replace(actuator.strain, **strain))


def test_steady_state_matches_analytic_value_without_radiation() -> None:
    base = quiet(ideal())
    thermal = dataclasses.replace(base.thermal, emissivity=0.0, h_exponent=0.0)
    act = dataclasses.replace(base, thermal=thermal)
    power = 2.0
    h_total = thermal.h_base_w_per_m2_k + thermal.h_natural_w_per_m2_k
    analytic = thermal.ambient_c + power / (h_total * thermal.area_m2)
    run = simulate(act, Schedule(np.array([power]), np.array([150.0])), DT, np.random.default_rng(0))
    assert run.temperature_c[-1] == pytest.approx(analytic, abs=0.05)
    assert heat.steady_temperature_c(thermal, power) == pytest.approx(analytic, abs=1e-6)
    # and the time constant is m·cp/(hA): after one time constant, 1 − 1/e of the rise
    tau = heat.heat_capacity_j_per_k(thermal) / (h_total * thermal.area_m2)
    k = int(round(tau / DT))
    rise = (run.temperature_c[k] - thermal.ambient_c) / (analytic - thermal.ambient_c)
    assert rise == pytest.approx(1 - np.exp(-1), abs=0.01)
    assert 5.0 <= tau <= 12.0  # the literature's still-air thermal time constant


def test_energy_balance_closes() -> None:
    act = quiet(ideal())
    sched = Schedule(np.array([3.0, 0.5, 4.0]), np.array([40.0, 30.0, 30.0]))
    run = simulate(act, sched, DT, np.random.default_rng(1))
    th = act.thermal
    losses = np.array([heat.heat_loss_w(th, t, a) for t, a in zip(run.temperature_c, run.ambient_c)])
    supplied = np.sum(run.power_w) * DT
    stored = heat.heat_capacity_j_per_k(th) * (run.final_state.temperature_c - run.temperature_c[0])
    lost = np.sum(losses) * DT
    assert supplied == pytest.approx(stored + lost, rel=1e-9)


def test_equilibrium_strain_is_monotone_and_accelerates_above_tg() -> None:
    p = ideal().strain
    temps = np.linspace(0, 200, 2001)
    strain = np.array([nylon.equilibrium_strain(p, t) for t in temps])
    assert np.all(np.diff(strain) > 0)
    slope = np.gradient(strain, temps)
    assert slope[temps > 100].mean() > 3 * slope[temps < 30].mean()
    assert nylon.equilibrium_strain(p, p.reference_c) == pytest.approx(0.0, abs=1e-12)
    assert 0.06 <= nylon.equilibrium_strain(p, 160.0) - nylon.equilibrium_strain(p, 100.0) + 0.04 <= 0.14


def _loop_width(act: NylonActuator, dwell_s: float = 30.0) -> float:
    one = characterization(6.0, 0.5, dwell_s)
    stairs = Schedule(np.tile(one.levels, 2), np.tile(one.durations_s, 2))
    run = simulate(act, stairs, DT, np.random.default_rng(2))
    return hysteresis_width_w(staircase_loop(run, stairs, 2))


def test_hysteresis_width_positive_when_enabled_and_vanishes_when_disabled() -> None:
    enabled = _loop_width(quiet(ideal()))
    # long dwells remove the thermal lag, so what remains is the material's own hysteresis
    disabled = _loop_width(quiet(ideal(), hysteresis_width_k=0.0, creep_fraction=0.0), dwell_s=90.0)
    assert 0.5 <= enabled <= 1.5  # the paper saw ≈1 W
    assert disabled < 0.01


def test_play_operators_give_the_configured_branch_gap() -> None:
    p = dataclasses.replace(ideal().strain, hysteresis_width_k=10.0)
    radii = nylon.play_radii(p).tolist()
    states = [0.0] * len(radii)
    nylon.play_update(states, radii, 100.0)
    up = nylon.play_update(states, radii, 50.0)  # coming down from 100 to 50
    states = [0.0] * len(radii)
    down = nylon.play_update(states, radii, 50.0)  # going up from 0 to 50
    assert up - down == pytest.approx(10.0)


def test_constant_current_feeds_back_while_constant_power_holds_temperature() -> None:
    act = ideal()
    runs = compare_sources(act, 2.0, 120.0, DT, seed=3)
    final = runs.groupby("source").last()
    cp_analytic = heat.steady_temperature_c(act.thermal, 2.0)
    assert final.loc["constant power", "temperature_c"] == pytest.approx(cp_analytic, abs=0.5)
    cp_power = runs[runs.source == "constant power"].power_w
    assert cp_power.std() < 0.01 * 2.0  # holds its power through the resistance change
    cc = runs[runs.source == "constant current"]
    assert cc.power_w.iloc[-1] > 1.08 * cc.power_w.iloc[0]  # I²R rises with R
    assert final.loc["constant current", "temperature_c"] > cp_analytic + 4.0


def test_constant_current_runs_away_past_the_critical_current() -> None:
    """With loop gain I²·R0·α above the loss slope, constant current has no stable state below damage."""
    base = quiet(ideal())
    act = dataclasses.replace(base, electrical=dataclasses.replace(base.electrical, contact_drop=0.0))
    from pipeline.bench.sources import ConstantCurrentSource

    loss_slope = heat.heat_loss_w(act.thermal, act.thermal.damage_c, act.thermal.ambient_c) / (
        act.thermal.damage_c - act.thermal.ambient_c)
    critical = np.sqrt(loss_slope / (act.electrical.r0_ohm * act.electrical.alpha_per_k))
    run = simulate(act, Schedule(np.array([1.3 * critical]), np.array([120.0])), DT, np.random.default_rng(4),
                   source=ConstantCurrentSource())
    assert run.overheated
    before = run.temperature_c[run.temperature_c <= act.thermal.damage_c]
    assert np.all(np.diff(before) > 0)  # still climbing when it crosses the damage temperature


def test_resistance_rises_then_falls_in_a_high_power_step() -> None:
    act = quiet(ideal())
    run = simulate(act, Schedule(np.array([0.1, 6.0]), np.array([30.0, 30.0])), DT, np.random.default_rng(5))
    step = run.resistance_ohm[run.t_s >= 30.0]
    peak = int(np.argmax(step))
    assert step[peak] > step[0] + 1.0  # Joule heating raises R first
    assert step[-1] < step[peak] - 2.0  # then coil contact shortens the path


def test_identical_seeds_give_identical_runs_and_different_seeds_differ() -> None:
    act = ideal()
    sched = Schedule(np.array([0.0, 2.0, 1.0]), np.array([10.0, 20.0, 20.0]))
    a = simulate(act, sched, DT, np.random.default_rng(42))
    b = simulate(act, sched, DT, np.random.default_rng(42))
    c = simulate(act, sched, DT, np.random.default_rng(43))
    np.testing.assert_array_equal(a.displacement_mm, b.displacement_mm)
    assert np.abs(a.displacement_mm - c.displacement_mm).max() > 1e-4


def test_a_run_continued_from_a_state_carries_on_without_a_jump() -> None:
    """Continuing from a state continues its temperature, hysteresis, creep and slow drifts (repeat runs rely on it)."""
    act = ideal()
    var = dataclasses.replace(act.variability, gain_jitter=0.05)  # exaggerated, so a fresh draw would show
    act = dataclasses.replace(act, variability=var)
    first = simulate(act, Schedule(np.array([2.5]), np.array([60.0])), DT, np.random.default_rng(1))
    assert first.final_state.drift is not None
    steps = np.abs(np.diff(first.displacement_mm[-300:]))
    for seed in range(5):
        rest = simulate(act, Schedule(np.array([2.5]), np.array([5.0])), DT, np.random.default_rng(100 + seed),
                        state=first.final_state.copy())
        jump = abs(rest.displacement_mm[0] - first.displacement_mm[-1])
        assert jump <= 3 * steps.max() + 1e-9
    # the state itself is not changed by a run that continues from a copy of it
    play_before = list(first.final_state.play)
    simulate(act, Schedule(np.array([0.0]), np.array([5.0])), DT, np.random.default_rng(7),
             state=first.final_state.copy())
    assert first.final_state.play == play_before


@pytest.mark.parametrize("levels_w", [(0.4, 0.8), (3.6, 2.0), (0.0, 1.2)])
def test_a_trained_coil_at_rest_is_where_any_use_and_a_rest_leave_it(levels_w: tuple[float, float]) -> None:
    """A trained coil was last cooled from its training temperature: its plays sit on the descending branch, the
    state a rest after any use returns them to, so a run from rest starts where a rig's run after a rest starts (the
    creep aside, which a short rest does not settle)."""
    actuator = quiet(ideal())
    rest = actuator.rest_state(22.0)
    assert rest.play == pytest.approx([22.0 + r for r in nylon.play_radii(actuator.strain)])
    used = simulate(actuator, Schedule(np.array([*levels_w, 0.0]), np.array([60.0, 30.0, 400.0])), DT,
                    np.random.default_rng(0), state=rest).final_state
    radii = nylon.play_radii(actuator.strain)
    assert used.core_c is not None and used.core_c - 22.0 < 0.1  # cooled nearly to ambient …
    assert used.play == pytest.approx([used.core_c + r for r in radii])  # … on the descending branch, as at rest
    fresh = dataclasses.replace(actuator, trained=False).rest_state(22.0)
    assert fresh.play == pytest.approx([22.0] * len(rest.play))  # never heated: the middle of its loops


def test_the_drifts_are_the_ornstein_uhlenbeck_recurrence() -> None:
    """ou_process (a first-order filter) is x_k = a·x_{k−1} + shock_k from the stationary or the given start, bit
    for bit: the loop it replaced, written out here."""
    import math

    from pipeline.bench.simulate import ou_process

    dt, sigma, tau = DT, 0.3, 4.0
    for start in (None, 0.7):
        a = math.exp(-dt / tau)
        rng = np.random.default_rng(5)
        shocks = rng.standard_normal(500) * sigma * math.sqrt(1.0 - a * a)
        drawn = rng.standard_normal() * sigma  # drawn with or without a start
        x = drawn if start is None else start
        expected = []
        for shock in shocks.tolist():
            x = a * x + shock
            expected.append(x)
        path = ou_process(np.random.default_rng(5), 500, dt, sigma, tau, start)
        assert np.array_equal(path, np.array(expected))
    assert not ou_process(np.random.default_rng(5), 10, dt, 0.0, tau).any()
    assert len(ou_process(np.random.default_rng(5), 0, dt, sigma, tau)) == 0
