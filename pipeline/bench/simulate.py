"""Time-stepping an actuator on a source: the bench's ground truth, one loop for every material.

The heat balance is integrated with forward Euler at the camera's frame interval (1/30 s), two orders of
magnitude below the thermal time constants (~1.5 s for the nitinol wire, ~8 s for the nylon coil), so the step
error is far below the model's own uncertainty. The material supplies its rest state and its strain and resistance
laws (:mod:`pipeline.bench.material`); the loop owns the heat balance, the source, the slow drifts and the
bookkeeping. The loop is written in plain Python over floats (a step costs ~6 µs for the nylon coil, ~4 µs for the
wire: ``benchmarks/simulate.py``), and the same loop compiled with numba (:mod:`pipeline.bench.compiled`, bit for bit
the same runs, ~0.2 µs a step) runs it wherever the material offers a kernel and the source is one of the bench's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.signal import lfilter

from pipeline.bench import compiled as compiled_loop
from pipeline.bench import thermal
from pipeline.bench.material import Material
from pipeline.bench.protocols import Schedule
from pipeline.bench.sources import ConstantPowerSource, Source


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
    final_state: Any
    overheated: bool
    core_c: np.ndarray | None = None  # the core node's temperature (the surface's is temperature_c)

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
    x = rng.standard_normal() * sigma  # drawn either way: a seed gives the same shocks with or without ``start``
    if start is not None:
        x = start
    # x_k = a·x_{k−1} + shock_k as a first-order filter whose state starts at a·x (lfilter's y = shock + a·y_prev is
    # the same IEEE arithmetic as the loop it replaced: the paths are bit-identical, tested)
    compiled = compiled_loop.ou_path(shocks, a, a * x)
    if compiled is not None:
        return compiled
    path, _ = lfilter([1.0], [1.0, -a], shocks, zi=[a * x])
    return np.asarray(path, dtype=float)


@dataclass
class _Drives:
    """The per-step inputs every material shares: setpoints, the room's drifts, source ripple."""

    t: np.ndarray
    setpoint: np.ndarray
    ambient_dev: np.ndarray
    gain_dev: np.ndarray
    conv_dev: np.ndarray  # slow convection changes
    air_dev: np.ndarray  # air currents: convection noise of a few seconds
    ripple: np.ndarray
    drift0: tuple[float | None, ...]

    def initial_gain(self) -> float:
        """The stroke gain in force before the first step: the continued drift's, else the path's first value."""
        if self.drift0[1] is not None:
            return 1.0 + self.drift0[1]
        return 1.0 + float(self.gain_dev[0]) if len(self.t) else 1.0

    def final_drift(self, fallback: tuple[float, ...] | None) -> tuple[float, ...] | None:
        if not len(self.t):
            return fallback
        return (float(self.ambient_dev[-1]), float(self.gain_dev[-1]), float(self.conv_dev[-1]),
                float(self.air_dev[-1]))


def _drives(var: thermal.VariabilityParams, schedule: Schedule, dt_s: float, rng: np.random.Generator,
            drift: tuple[float, ...] | None) -> _Drives:
    n = int(round(schedule.total_s / dt_s))
    t = np.arange(n) * dt_s
    drift0: tuple[float | None, ...] = tuple(drift) + (None,) * (4 - len(drift)) if drift is not None else (None,) * 4
    ambient = ou_process(rng, n, dt_s, var.ambient_drift_k, var.ambient_drift_time_s, drift0[0])
    gain = ou_process(rng, n, dt_s, var.gain_jitter, var.jitter_time_s, drift0[1])
    conv = ou_process(rng, n, dt_s, var.convection_jitter, var.jitter_time_s, drift0[2])
    ripple = rng.standard_normal(n)  # the source's
    # drawn last, so that without air currents (nothing drawn) a seed gives the quiet bench's exact paths
    air = ou_process(rng, n, dt_s, var.air_current_jitter, var.air_current_time_s, drift0[3])
    return _Drives(t, schedule.at(t), ambient, gain, conv, air, ripple, drift0)


def simulate(actuator: Material, schedule: Schedule, dt_s: float, rng: np.random.Generator,
             source: Source | None = None, state: Any = None, start_dose_j: float = 0.0,
             engine: str = "auto") -> BenchRun:
    """Run ``schedule`` (setpoints in the source's unit) on the actuator from ``state`` (default: at rest, after
    ``start_dose_j`` of use).

    ``state`` is not modified; the run's ``final_state`` is a new one that a later run can continue from.
    ``engine``: "auto" (the Python loop until the process has simulated enough to make compiling worthwhile, then the
    compiled loop), "compiled" or "python" (the reference); every engine gives the same run, bit for bit.
    """
    supply: Source = source or ConstantPowerSource()
    th = actuator.thermal
    d = _drives(actuator.variability, schedule, dt_s, rng, state.drift if state is not None else None)
    n, setpoint, ripple = len(d.t), d.setpoint, d.ripple
    ambient, gain = th.ambient_c + d.ambient_dev, 1.0 + d.gain_dev
    conv = 1.0 + d.conv_dev + d.air_dev
    s = state.copy() if state is not None else actuator.rest_state(float(ambient[0]) if n else None, start_dose_j)
    dynamics = actuator.dynamics(dt_s)
    heat = thermal.TwoNode.of(th)
    surface = s.temperature_c
    core = s.core_c if s.core_c is not None else surface
    dose = s.dose_j
    age = actuator.ageing
    aged = thermal.ageing_law(age)
    age_gain, age_offset = aged(dose)
    strain = dynamics.start(s, d.initial_gain() * age_gain) + age_offset
    kernel = _kernel(dynamics, supply, s) if compiled_loop.choose(engine, n) else None
    if kernel is not None:
        columns, surface, core, dose, overheated = compiled_loop.run(
            kernel[0], kernel[1], heat, age, dt_s, (setpoint, ripple, ambient, conv, gain),
            (surface, core, dose, strain, age_gain, age_offset))
    else:
        columns, surface, core, dose, overheated = _python_loop(dynamics, supply, heat, aged, age.dose_scale_j > 0,
                                                                 s, dt_s, (setpoint, ripple, ambient, conv, gain),
                                                                 (surface, core, dose, strain, age_gain, age_offset))
    s.temperature_c, s.core_c, s.dose_j = surface, core, dose
    s.drift = d.final_drift(state.drift if state is not None else None)
    vs, currents, rs, temps, cores, strains = columns
    return BenchRun(d.t, setpoint, vs, currents, rs, temps, ambient, strains, strains * actuator.length_mm, s,
                    overheated, cores)


def _python_loop(dynamics: Any, supply: Source, heat: thermal.TwoNode, aged: Any, ageing: bool, s: Any,
                 dt_s: float, drives: tuple[np.ndarray, ...], start: tuple[float, ...]
                 ) -> tuple[np.ndarray, float, float, float, bool]:
    """The bench's loop (the reference the compiled one twins): the columns V, I, R, surface, core, strain, and the
    final surface, core and dose, and whether it overheated."""
    setpoint, ripple, ambient, conv, gain = drives
    surface, core, dose, strain, age_gain, age_offset = start
    # the loop runs over Python floats and appends to lists: the same IEEE arithmetic as numpy's scalars, without
    # their per-element overhead (the bench's runs are most of the evaluation's and the recording's time)
    vs: list[float] = []
    currents: list[float] = []
    rs: list[float] = []
    temps: list[float] = []
    cores: list[float] = []
    strains: list[float] = []
    overheated = False
    damage = heat.p.damage_c
    # the step's calls looked up once (attribute lookups are a measurable share of a ~5 µs step)
    resistance, drive, heat_step, strain_step = dynamics.resistance, supply.drive, heat.step, dynamics.step
    keep_v, keep_i, keep_r, keep_t, keep_core, keep_strain = (vs.append, currents.append, rs.append, temps.append,
                                                              cores.append, strains.append)
    for sp, rp, amb, cv, g in zip(setpoint.tolist(), ripple.tolist(), ambient.tolist(), conv.tolist(),
                                  gain.tolist()):
        r = resistance(s, surface, strain)
        v, i = drive(sp, r, rp)
        keep_v(v)
        keep_i(i)
        keep_r(r)
        keep_t(surface)
        keep_core(core)
        keep_strain(strain)
        prev = core
        power = v * i
        surface, core = heat_step(surface, core, power, amb, cv, dt_s)
        if surface > damage or core > damage:
            overheated = True
        if ageing:
            dose += power * dt_s
            age_gain, age_offset = aged(dose)
        strain = strain_step(s, core, prev, g * age_gain) + age_offset
    return np.array([vs, currents, rs, temps, cores, strains], dtype=float), surface, core, dose, overheated


def _kernel(dynamics: Any, supply: Source, state: Any) -> tuple[compiled_loop.MaterialKernel,
                                                                tuple[int, np.ndarray]] | None:
    """The material's and the source's kernels for the compiled loop, or None where the Python loop must run."""
    offer = getattr(dynamics, "compiled", None)
    if offer is None:
        return None
    source = compiled_loop.source_kernel(supply)
    kernel = offer(state) if source is not None else None
    return (kernel, source) if kernel is not None and source is not None else None
