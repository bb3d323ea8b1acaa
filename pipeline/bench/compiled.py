"""The bench's time loop compiled with numba: the steps of :func:`pipeline.bench.simulate.simulate`'s Python loop,
in the same order with the same IEEE operations, so the two give the same runs bit for bit (tested for every
material and source), at ~0.2 µs a step instead of ~6 µs (a run's fixed cost, its drifts' draws and the state's
packing, comes on top: an 80 s run costs ~0.6 µs a step, ``benchmarks/simulate.py``).

Why a compiled twin rather than only the Python loop: the evaluation replays the bench thousands of times per target
(every controller, the oracle's search, five states each), and those replays were two thirds of ``make run``'s
evaluation time. The Python loop stays the readable reference, and it runs whatever has no kernel here: a plug-in
material without ``compiled()``, a source of another type, or a machine without numba (the deployed runner's bundle
needs numpy only). The per-step laws of each material are written twice, as methods of its ``Dynamics`` and as a
numba-compatible kernel in its own module, held equal by ``tests/test_bench_compiled.py``.

numba is optional (:mod:`pipeline.jit`). A material's ``Dynamics`` may offer ``compiled(state) -> MaterialKernel``:
two plain functions that numba can compile, ``step(m, c, core_c, previous_c, gain) -> strain`` and
``resistance(m, c, surface_c, strain) -> ohm``, over its state ``m`` (a float array it packs from and unpacks into
its state object) and constants ``c``.

Writing a kernel: CPython computes ``x ** 2`` with the C library's ``pow``, while numba expands a power with a
literal exponent into products, which may differ in the last bit; pass such exponents in the constants (the
radiation's 4 is ``heat[12]``). Sum in the Python loop's order, one term after another, as Python 3.11's ``sum``
does (the project pins 3.11; 3.12's ``sum`` of floats compensates its rounding).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.bench.thermal import KELVIN, STEFAN_BOLTZMANN, AgeingParams, TwoNode
from pipeline.jit import AutoSwitch, jit

#: how each source type drives the element, by its kernel code (see ``_drive``)
CONSTANT_POWER, CONSTANT_VOLTAGE, CONSTANT_CURRENT = 0, 1, 2


@dataclass
class MaterialKernel:
    """A material's step laws as numba-compatible functions, its packed state and constants, and how to write the
    state back (``unpack(m)`` after the loop)."""

    step: Callable[..., float]
    resistance: Callable[..., float]
    state: np.ndarray
    constants: np.ndarray
    unpack: Callable[[np.ndarray], None]


#: steps a process runs in the Python loop before it compiles: compiling costs ≈2 s (numba's import, then each
#: material's loop), the Python loop ≈6 µs a step, so a process that simulates little (a recording session, a unit
#: test) never pays for it, and one that replays the bench for an evaluation compiles within its first seconds
COMPILE_AFTER_STEPS = 300_000
SWITCH = AutoSwitch("simulation", COMPILE_AFTER_STEPS)


def engaged() -> bool:
    """Whether this process has switched to the compiled loop (after ``COMPILE_AFTER_STEPS``)."""
    return SWITCH.engaged()


def choose(engine: str, steps: int) -> bool:
    """Whether a run of ``steps`` takes the compiled loop: ``engine`` "python" never, "compiled" wherever numba is
    installed, "auto" once the process has run ``COMPILE_AFTER_STEPS`` in Python (the runs are the same either way,
    bit for bit: only the time differs)."""
    return SWITCH.choose(engine, steps)


def source_kernel(source: Any) -> tuple[int, np.ndarray] | None:
    """The kernel code and constants of one of the bench's own sources, or None for any other type."""
    from pipeline.bench.sources import ConstantCurrentSource, ConstantPowerSource, ConstantVoltageSource

    if type(source) is ConstantPowerSource:
        return CONSTANT_POWER, np.array([source.ripple, source.v_max, source.i_max, source.sense_current_a])
    if type(source) is ConstantVoltageSource:
        return CONSTANT_VOLTAGE, np.array([source.ripple, source.v_max, source.i_max, 0.0])
    if type(source) is ConstantCurrentSource:
        return CONSTANT_CURRENT, np.array([source.ripple, source.v_max, source.i_max, 0.0])
    return None


def _drive(kind: int, s: np.ndarray, setpoint: float, r: float, noise: float) -> tuple[float, float]:
    """:meth:`Source.drive` of the three sources (``pipeline.bench.sources``), comparisons written as their
    ``min``/``max`` evaluate (the first of equal values)."""
    ripple, v_max, i_max = s[0], s[1], s[2]
    level = setpoint if setpoint > 0.0 else 0.0
    if kind == CONSTANT_POWER:
        voltage = math.sqrt(level * (1.0 + ripple * noise) * r)
        if voltage > v_max:
            voltage = v_max
        limit = i_max * r
        if voltage > limit:
            voltage = limit
        floor = s[3] * r
        if voltage < floor:
            voltage = floor
        return voltage, voltage / r
    if kind == CONSTANT_VOLTAGE:
        voltage = level * (1.0 + ripple * noise)
        if v_max < voltage:
            voltage = v_max
        if i_max * r < voltage:
            voltage = i_max * r
        return voltage, voltage / r
    current = level * (1.0 + ripple * noise)
    if i_max < current:
        current = i_max
    if v_max / r < current:
        current = v_max / r
    return current * r, current


def _loop_of(step: Any, resistance: Any, drive: Any) -> Callable[..., np.ndarray]:
    """The loop over one material's kernels and the sources' (compiled functions: numba binds a closure's functions
    at compile time, so calls into the loop dispatch on arrays and floats alone)."""

    def loop(m: np.ndarray, c: np.ndarray, source_kind: int, source: np.ndarray, heat: np.ndarray,
             ageing: np.ndarray, setpoint: np.ndarray, ripple: np.ndarray, ambient: np.ndarray, conv: np.ndarray,
             gain: np.ndarray, start: np.ndarray, out: np.ndarray) -> np.ndarray:
        """The Python loop of ``simulate``, step for step. ``heat``: surface capacity, core capacity, G, core
        heating, h_base, h_natural, ΔT_ref, exponent, area, radiation (εσA), damage, dt, 4. ``ageing``: whether it
        ages, dose scale, stroke loss, zero creep. ``start``: surface, core, dose, strain, age gain, age offset.
        ``out`` (6, n) receives V, I, R, surface, core, strain; returns (surface, core, dose, overheated)."""
        surface_capacity, core_capacity, conductance, core_heating = heat[0], heat[1], heat[2], heat[3]
        h_base, h_natural, reference_dt, exponent = heat[4], heat[5], heat[6], heat[7]
        area, radiation = heat[8], heat[9]
        damage, dt, four = heat[10], heat[11], heat[12]
        ages, scale, stroke_loss, zero_creep = ageing[0] > 0.0, ageing[1], ageing[2], ageing[3]
        surface, core, dose, strain = start[0], start[1], start[2], start[3]
        age_gain, age_offset = start[4], start[5]
        overheated = 0.0
        for k in range(setpoint.shape[0]):
            r = resistance(m, c, surface, strain)
            v, i = drive(source_kind, source, setpoint[k], r, ripple[k])
            out[0, k] = v
            out[1, k] = i
            out[2, k] = r
            out[3, k] = surface
            out[4, k] = core
            out[5, k] = strain
            prev = core
            power = v * i
            amb = ambient[k]
            dtk = surface - amb  # thermal.heat_loss_law
            loss = (conv[k] * (h_base + h_natural * (abs(dtk) / reference_dt) ** exponent) * area * dtk
                    + radiation * ((surface + KELVIN) ** four - (amb + KELVIN) ** four))
            if not core_capacity > 0:  # thermal.TwoNode.step
                surface += dt * (power - loss) / surface_capacity
                core = surface
            else:
                flow = conductance * (surface - core)
                into_core = core_heating * power
                surface += dt * (power - into_core - flow - loss) / surface_capacity
                core += dt * (into_core + flow) / core_capacity
            if surface > damage or core > damage:
                overheated = 1.0
            if ages:  # thermal.ageing_law (its scale > 0 here)
                dose += power * dt
                used = 1.0 - math.exp(-(0.0 if dose < 0.0 else dose) / scale)
                age_gain, age_offset = 1.0 - stroke_loss * used, -zero_creep * used
            strain = step(m, c, core, prev, gain[k] * age_gain) + age_offset
        return np.array([surface, core, dose, overheated])

    return loop


def _ou_recursion(shocks: np.ndarray, a: float, z: float) -> np.ndarray:
    path = np.empty(shocks.shape[0])
    for k in range(shocks.shape[0]):
        y = shocks[k] + z  # lfilter([1], [1, -a]): y_k = shock_k + z, z = a·y_k (0·x − (−a)·y_k, exactly a·y_k)
        path[k] = y
        z = a * y
    return path


def ou_path(shocks: np.ndarray, a: float, z: float) -> np.ndarray | None:
    """x_k = shock_k + a·x_{k−1} from the filter state ``z`` = a·x_{−1}: ``scipy.signal.lfilter``'s arithmetic
    (bit for bit, tested) without its per-call overhead, which the bench's short runs pay four times each; None until
    the process has :func:`engaged` the compiled loop."""
    if not engaged():
        return None
    return _compiled_ou()(np.asarray(shocks, dtype=float), float(a), float(z))


@functools.cache
def _compiled_ou() -> Any:
    return jit(_ou_recursion)


@functools.cache
def _compiled_loop(step: Callable[..., float], resistance: Callable[..., float]) -> Any:
    return jit(_loop_of(jit(step), jit(resistance), jit(_drive)))


def run(kernel: MaterialKernel, source: tuple[int, np.ndarray], heat: TwoNode, age: AgeingParams, dt_s: float,
        drives: tuple[np.ndarray, ...], start: tuple[float, ...]) -> tuple[np.ndarray, float, float, float, bool]:
    """The compiled loop over ``drives`` (setpoint, ripple, ambient, convection, gain) from ``start`` (surface, core,
    dose, strain, age gain, age offset); returns the (6, n) columns V, I, R, surface, core, strain and the final
    surface, core and dose and whether it overheated. ``kernel.unpack`` writes the material's state back."""
    th = heat.p
    heat_constants = np.array([heat.surface_capacity, heat.core_capacity, th.core_conductance_w_per_k,
                               th.core_heating, th.h_base_w_per_m2_k, th.h_natural_w_per_m2_k, th.h_reference_dt_k,
                               th.h_exponent, th.area_m2, th.emissivity * STEFAN_BOLTZMANN * th.area_m2, th.damage_c,
                               dt_s, 4.0], dtype=float)
    ageing_constants = np.array([1.0 if age.dose_scale_j > 0 else 0.0, age.dose_scale_j, age.stroke_loss,
                                 age.zero_creep], dtype=float)
    out = np.empty((6, len(drives[0])))
    m = kernel.state.copy()
    final = _compiled_loop(kernel.step, kernel.resistance)(m, kernel.constants, source[0], source[1], heat_constants,
                                                         ageing_constants, *drives, np.array(start, dtype=float), out)
    kernel.unpack(m)
    return out, float(final[0]), float(final[1]), float(final[2]), bool(final[3] > 0)
