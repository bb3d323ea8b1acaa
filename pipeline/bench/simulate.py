"""Time-stepping the actuator on a source: the bench's ground truth.

The heat balance is integrated with forward Euler at the camera's frame interval (1/30 s), three orders of
magnitude below the thermal time constant (~8 s), so the step error is far below the model's own
uncertainty. The loop is plain Python over floats: one session of ~130k steps takes about a second, and
sessions run in parallel processes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.bench import physics
from pipeline.bench.nylon import NylonActuator
from pipeline.bench.protocols import Schedule
from pipeline.bench.sources import ConstantPowerSource, Source


@dataclass
class BenchState:
    """Everything the actuator remembers between steps (so a run can continue from a preconditioned state)."""

    temperature_c: float
    play: list[float]
    creep_strain: float
    set_strain: float
    hottest_c: float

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


def ou_process(rng: np.random.Generator, n: int, dt: float, sigma: float, tau: float) -> np.ndarray:
    """A stationary Ornstein–Uhlenbeck path with std ``sigma`` and correlation time ``tau`` (zero if sigma=0)."""
    if sigma <= 0 or n == 0:
        return np.zeros(n)
    a = math.exp(-dt / tau)
    shocks = rng.standard_normal(n) * sigma * math.sqrt(1.0 - a * a)
    out = np.empty(n)
    x = rng.standard_normal() * sigma
    for k in range(n):  # scipy.signal.lfilter would do, but this keeps the stationary start explicit
        x = a * x + shocks[k]
        out[k] = x
    return out


def simulate(actuator: NylonActuator, schedule: Schedule, dt_s: float, rng: np.random.Generator,
             source: Source | None = None, state: BenchState | None = None) -> BenchRun:
    """Run ``schedule`` (setpoints in the source's unit) on the actuator from ``state`` (default: at rest)."""
    source = source or ConstantPowerSource()
    th, st, el, var = actuator.thermal, actuator.strain, actuator.electrical, actuator.variability
    n = int(round(schedule.total_s / dt_s))
    t = np.arange(n) * dt_s
    setpoint = schedule.at(t)
    ambient = th.ambient_c + ou_process(rng, n, dt_s, var.ambient_drift_k, var.ambient_drift_time_s)
    gain = 1.0 + ou_process(rng, n, dt_s, var.gain_jitter, var.jitter_time_s)
    conv = 1.0 + ou_process(rng, n, dt_s, var.convection_jitter, var.jitter_time_s)
    ripple = rng.standard_normal(n)

    s = state or BenchState.at_rest(actuator, float(ambient[0]) if n else None)
    temp, creep, set_strain, hottest = s.temperature_c, s.creep_strain, s.set_strain, s.hottest_c
    play, radii = list(s.play), physics.play_radii(st).tolist()
    mcp = physics.heat_capacity_j_per_k(th)
    creep_c, creep_rate = st.creep_fraction, dt_s / st.creep_time_s
    out = {k: np.empty(n) for k in ("v", "i", "r", "temp", "strain")}
    strain = (1 - creep_c) * physics.equilibrium_strain(st, physics.play_update(play, radii, temp)) \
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
    final = BenchState(temp, play, creep, set_strain, hottest)
    return BenchRun(t, setpoint, out["v"], out["i"], out["r"], out["temp"], ambient, out["strain"],
                    out["strain"] * st.coil_length_mm, final, overheated)
