"""Time-stepping the actuator on a source: the bench's ground truth.

The heat balance is integrated with forward Euler at the camera's frame interval (1/30 s), three orders of
magnitude below the thermal time constant (~8 s), so the step error is far below the model's own
uncertainty. The loop is plain Python over floats: one session of ~130k steps takes about a second, and
sessions run in parallel processes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from pipeline.bench import physics, sma
from pipeline.bench.nitinol import NitinolActuator
from pipeline.bench.nylon import NylonActuator
from pipeline.bench.sma import Transformation
from pipeline.bench.protocols import Schedule
from pipeline.bench.sources import ConstantPowerSource, Source


Actuator = NylonActuator | NitinolActuator


@dataclass
class BenchState:
    """Everything the actuator remembers between steps (so a run can continue from a preconditioned state)."""

    temperature_c: float
    play: list[float]
    creep_strain: float
    set_strain: float
    hottest_c: float
    # the slow random processes' current values (ambient offset K, stroke-gain offset, convection offset): a run
    # that continues from this state continues them too, instead of jumping to a fresh draw at the boundary
    drift: tuple[float, float, float] | None = None

    def copy(self) -> BenchState:
        return replace(self, play=list(self.play))

    @classmethod
    def at_rest(cls, actuator: NylonActuator, ambient_c: float | None = None) -> BenchState:
        ambient = actuator.thermal.ambient_c if ambient_c is None else ambient_c
        radii = physics.play_radii(actuator.strain)
        eq = physics.equilibrium_strain(actuator.strain, ambient)
        hottest = actuator.training_temperature_c if actuator.trained else ambient
        return cls(ambient, [ambient] * len(radii), eq, 0.0, hottest)


@dataclass
class BenchRun:
    """Samples on the simulation grid; ``displacement_mm`` is contraction (the load moving up) in mm."""

    t_s: np.ndarray
    setpoint: np.ndarray
    voltage_v: np.ndarray
    current_a: np.ndarray
    resistance_ohm: np.ndarray
    temperature_c: np.ndarray
    ambient_c: np.ndarray
    strain: np.ndarray
    displacement_mm: np.ndarray
    final_state: BenchState
    overheated: bool

    @property
    def power_w(self) -> np.ndarray:
        return self.voltage_v * self.current_a


def ou_process(rng: np.random.Generator, n: int, dt: float, sigma: float, tau: float,
               start: float | None = None) -> np.ndarray:
    """An Ornstein–Uhlenbeck path with std ``sigma`` and correlation time ``tau`` (zero if sigma=0).

    It continues from ``start`` (the previous path's last value) when given, else from a stationary draw.
    """
    if sigma <= 0 or n == 0:
        return np.zeros(n)
    a = math.exp(-dt / tau)
    shocks = rng.standard_normal(n) * sigma * math.sqrt(1.0 - a * a)
    out = np.empty(n)
    x = rng.standard_normal() * sigma  # drawn either way: a seed gives the same shocks with or without ``start``
    if start is not None:
        x = start
    for k in range(n):  # scipy.signal.lfilter would do, but this keeps the stationary start explicit
        x = a * x + shocks[k]
        out[k] = x
    return out


@dataclass
class WireState:
    """What a nitinol wire remembers between steps: temperature, martensite fraction and its branch, drifts."""

    temperature_c: float
    transformation: Transformation
    drift: tuple[float, float, float] | None = None

    def copy(self) -> WireState:
        return WireState(self.temperature_c, self.transformation.copy(), self.drift)

    @classmethod
    def at_rest(cls, actuator: NitinolActuator, ambient_c: float | None = None) -> WireState:
        """Cold and fully martensite, as after cooling to the room."""
        ambient = actuator.thermal.ambient_c if ambient_c is None else ambient_c
        return cls(ambient, Transformation(1.0, False, ambient, 1.0))


@dataclass
class _Drives:
    """The per-step inputs every material shares: setpoints, slow drifts, source ripple."""

    t: np.ndarray
    setpoint: np.ndarray
    ambient_dev: np.ndarray
    gain_dev: np.ndarray
    conv_dev: np.ndarray
    ripple: np.ndarray
    drift0: tuple[float | None, float | None, float | None]

    def initial_gain(self) -> float:
        """The stroke gain in force before the first step: the continued drift's, else the path's first value."""
        if self.drift0[1] is not None:
            return 1.0 + self.drift0[1]
        return 1.0 + float(self.gain_dev[0]) if len(self.t) else 1.0

    def final_drift(self, fallback: tuple[float, float, float] | None) -> tuple[float, float, float] | None:
        if not len(self.t):
            return fallback
        return float(self.ambient_dev[-1]), float(self.gain_dev[-1]), float(self.conv_dev[-1])


def _drives(var, schedule: Schedule, dt_s: float, rng: np.random.Generator,  # type: ignore[no-untyped-def]
            drift: tuple[float, float, float] | None) -> _Drives:
    n = int(round(schedule.total_s / dt_s))
    t = np.arange(n) * dt_s
    drift0 = drift if drift is not None else (None, None, None)
    return _Drives(t, schedule.at(t),
                   ou_process(rng, n, dt_s, var.ambient_drift_k, var.ambient_drift_time_s, drift0[0]),
                   ou_process(rng, n, dt_s, var.gain_jitter, var.jitter_time_s, drift0[1]),
                   ou_process(rng, n, dt_s, var.convection_jitter, var.jitter_time_s, drift0[2]),
                   rng.standard_normal(n), drift0)


def simulate(actuator: Actuator, schedule: Schedule, dt_s: float, rng: np.random.Generator,
             source: Source | None = None, state: BenchState | WireState | None = None) -> BenchRun:
    """Run ``schedule`` (setpoints in the source's unit) on the actuator from ``state`` (default: at rest)."""
    source = source or ConstantPowerSource()
    if isinstance(actuator, NitinolActuator):
        return _simulate_wire(actuator, schedule, dt_s, rng, source, state)  # type: ignore[arg-type]
    th, st, el, var = actuator.thermal, actuator.strain, actuator.electrical, actuator.variability
    d = _drives(var, schedule, dt_s, rng, state.drift if state is not None else None)
    n, t, setpoint, ripple = len(d.t), d.t, d.setpoint, d.ripple
    ambient, gain, conv = th.ambient_c + d.ambient_dev, 1.0 + d.gain_dev, 1.0 + d.conv_dev

    s = state or BenchState.at_rest(actuator, float(ambient[0]) if n else None)
    temp, creep, set_strain, hottest = s.temperature_c, s.creep_strain, s.set_strain, s.hottest_c
    play, radii = list(s.play), physics.play_radii(st).tolist()
    mcp = physics.heat_capacity_j_per_k(th)
    creep_c, creep_rate = st.creep_fraction, dt_s / st.creep_time_s
    out = {k: np.empty(n) for k in ("v", "i", "r", "temp", "strain")}
    eq0 = physics.equilibrium_strain(st, physics.play_update(play, radii, temp))
    strain = (1 - creep_c) * d.initial_gain() * eq0 \
        + creep_c * creep + set_strain
    overheated = False
    for k in range(n):
        r = physics.resistance_ohm(el, temp, strain)
        v, i = source.drive(setpoint[k], r, ripple[k])
        out["v"][k], out["i"][k], out["r"][k], out["temp"][k], out["strain"][k] = v, i, r, temp, strain
        temp += dt_s * (v * i - physics.heat_loss_w(th, temp, ambient[k], conv[k])) / mcp
        if temp > th.damage_c:
            overheated = True
        if temp > hottest:  # a fresh sample contracts for good the first time it gets this hot
            set_strain += st.training_set_per_k * (temp - hottest)
            hottest = temp
        eq = gain[k] * physics.equilibrium_strain(st, physics.play_update(play, radii, temp))
        creep += creep_rate * (eq - creep)
        strain = (1 - creep_c) * eq + creep_c * creep + set_strain
    final = BenchState(temp, play, creep, set_strain, hottest, d.final_drift(s.drift))
    return BenchRun(t, setpoint, out["v"], out["i"], out["r"], out["temp"], ambient, out["strain"],
                    out["strain"] * st.coil_length_mm, final, overheated)


def _simulate_wire(actuator: NitinolActuator, schedule: Schedule, dt_s: float, rng: np.random.Generator,
                   source: Source, state: WireState | None) -> BenchRun:
    """The nitinol wire: the same heat balance and sources; strain from the martensite fraction (Liang–Rogers)."""
    th, tp, el, var = actuator.thermal, actuator.transformation, actuator.electrical, actuator.variability
    d = _drives(var, schedule, dt_s, rng, state.drift if state is not None else None)
    n = len(d.t)
    ambient, gain, conv = th.ambient_c + d.ambient_dev, 1.0 + d.gain_dev, 1.0 + d.conv_dev
    s = state.copy() if state is not None else WireState.at_rest(actuator, float(ambient[0]) if n else None)
    stress = actuator.wire.stress_mpa
    temps = sma.transformation_temperatures(tp, stress)
    eps_l = sma.recoverable_strain(tp, stress)
    r_geom = actuator.wire.length_mm * 1e-3 / (np.pi * (actuator.wire.diameter_um * 0.5e-6) ** 2) * 1e-8
    rho_m, rho_a = el.resistivity_martensite_uohm_cm, el.resistivity_austenite_uohm_cm
    mcp = physics.heat_capacity_j_per_k(th)
    temp, trans = s.temperature_c, s.transformation
    strain = d.initial_gain() * eps_l * (1.0 - trans.xi)
    out = {k: np.empty(n) for k in ("v", "i", "r", "temp", "strain")}
    overheated = False
    for k in range(n):
        rho = rho_a + trans.xi * (rho_m - rho_a)
        r = r_geom * rho * (1.0 + el.alpha_per_k * (temp - el.reference_c)) * (1.0 - strain) ** 2
        v, i = source.drive(d.setpoint[k], r, d.ripple[k])
        out["v"][k], out["i"][k], out["r"][k], out["temp"][k], out["strain"][k] = v, i, r, temp, strain
        prev = temp
        temp += dt_s * (v * i - physics.heat_loss_w(th, temp, ambient[k], conv[k])) / mcp
        overheated |= temp > th.damage_c
        trans.update(temp, prev, temps)
        strain = gain[k] * eps_l * (1.0 - trans.xi)  # contraction from the cold, fully martensite length
    final = WireState(temp, trans, d.final_drift(s.drift))
    return BenchRun(d.t, d.setpoint, out["v"], out["i"], out["r"], out["temp"], ambient, out["strain"],
                    out["strain"] * actuator.wire.length_mm, final, overheated)
