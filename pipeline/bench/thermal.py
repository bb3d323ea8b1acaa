"""What every material on the bench shares: the heat balance (paper eq. 2), the seeded drifts of the room, and
ageing.

The heat balance has two nodes: a *surface* that exchanges heat with the room (convection and radiation, the
paper's eq. 2) and a *core* coupled to it by a conductance G. Joule heat enters either (``core_heating``: the share
generated in the core; a silver coating heats the nylon from outside, a wire heats in its bulk). The core is what
moves the material, so a fast heating step reaches the strain later than the surface's temperature says: a
rate-dependent lag that no rate-independent hysteresis operator captures. At steady state the surface temperature is
the one-node model's (the losses balance the power), and ``core_fraction = 0`` is the one-node model itself.

The records name their fields and units once; each material module documents its own values and their sources
(:func:`pipeline.bench.params.documented`). The functions are pure, so tests can check each law on its own
(steady state, energy balance) and the simulator (:mod:`pipeline.bench.simulate`) chains them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from pipeline.bench.params import quantity

STEFAN_BOLTZMANN = 5.670374419e-8  # W/(m²·K⁴)
KELVIN = 273.15


@dataclass(frozen=True)
class ThermalParams:
    """Lumped heat balance m·cp·dT/dt = Q − h(T)·A·(T−T∞) − εσA(T⁴−T∞⁴) (paper eq. 2)."""

    mass_kg: float = quantity("kg")
    specific_heat_j_per_kg_k: float = quantity("J/(kg·K)")
    area_m2: float = quantity("m²")
    h_base_w_per_m2_k: float = quantity("W/(m²·K)")
    h_natural_w_per_m2_k: float = quantity("W/(m²·K)")
    h_exponent: float = quantity("1")
    h_reference_dt_k: float = quantity("K")
    emissivity: float = quantity("1")
    ambient_c: float = quantity("°C")
    damage_c: float = quantity("°C")
    core_fraction: float = quantity("1")  # share of the heat capacity in the core node (0: one node)
    core_conductance_w_per_k: float = quantity("W/K")  # surface ↔ core
    core_heating: float = quantity("1")  # share of the Joule heat generated in the core


@dataclass(frozen=True)
class VariabilityParams:
    """Seeded randomness, each an Ornstein–Uhlenbeck process (std, correlation time): the room's temperature, slow
    changes of the stroke gain and of convection, and air currents (convection noise of a few seconds)."""

    ambient_drift_k: float = quantity("K")
    ambient_drift_time_s: float = quantity("s")
    gain_jitter: float = quantity("1")
    convection_jitter: float = quantity("1")
    jitter_time_s: float = quantity("s")
    air_current_jitter: float = quantity("1")
    air_current_time_s: float = quantity("s")


@dataclass(frozen=True)
class AgeingParams:
    """Ageing with use: the stroke shrinks and the zero point creeps with the electrical energy the element has
    dissipated (at constant power, a measure of its cycles and hot time), saturating over ``dose_scale_j``."""

    stroke_loss: float = quantity("1")  # asymptotic relative loss of stroke gain
    zero_creep: float = quantity("1")  # asymptotic strain of lengthening under the load (reduces contraction)
    dose_scale_j: float = quantity("J")


def ageing(p: AgeingParams, dose_j: float) -> tuple[float, float]:
    """(stroke gain factor, strain offset) after ``dose_j`` of dissipated energy."""
    return ageing_law(p)(dose_j)


def ageing_law(p: AgeingParams) -> Callable[[float], tuple[float, float]]:
    """:func:`ageing` of one parameter record as a function of the dose (the bench evaluates it every time step)."""
    scale, stroke_loss, zero_creep = p.dose_scale_j, p.stroke_loss, p.zero_creep
    exp = math.exp

    def law(dose_j: float) -> tuple[float, float]:
        if scale <= 0:
            return 1.0, 0.0
        used = 1.0 - exp(-max(dose_j, 0.0) / scale)
        return 1.0 - stroke_loss * used, -zero_creep * used

    return law


def convection_coefficient(p: ThermalParams, delta_t_k: float) -> float:
    """h(ΔT) = h_base + h_natural·(|ΔT|/ΔT_ref)^n in W/(m²·K)."""
    ratio = abs(delta_t_k) / p.h_reference_dt_k
    return p.h_base_w_per_m2_k + p.h_natural_w_per_m2_k * ratio ** p.h_exponent


def heat_loss_w(p: ThermalParams, temperature_c: float, ambient_c: float, convection_scale: float = 1.0) -> float:
    """Convective plus radiative loss to the surroundings in W."""
    return heat_loss_law(p)(temperature_c, ambient_c, convection_scale)


def heat_loss_law(p: ThermalParams) -> Callable[[float, float, float], float]:
    """:func:`heat_loss_w` of one parameter record, its constants looked up once: the bench evaluates it at every
    time step. ``convection_coefficient``'s h(ΔT) is written out in it, the same expression, to save a call."""
    h_base, h_natural, reference_dt, exponent = (p.h_base_w_per_m2_k, p.h_natural_w_per_m2_k, p.h_reference_dt_k,
                                                 p.h_exponent)
    area = p.area_m2
    radiation = p.emissivity * STEFAN_BOLTZMANN * p.area_m2

    def loss(temperature_c: float, ambient_c: float, convection_scale: float = 1.0) -> float:
        dt = temperature_c - ambient_c
        convective = convection_scale * (h_base + h_natural * (abs(dt) / reference_dt) ** exponent) * area * dt
        return convective + radiation * ((temperature_c + KELVIN) ** 4 - (ambient_c + KELVIN) ** 4)

    return loss


def heat_capacity_j_per_k(p: ThermalParams) -> float:
    return p.mass_kg * p.specific_heat_j_per_kg_k


@dataclass(frozen=True)
class TwoNode:
    """The two-node heat balance of one element, its constants precomputed; ``step`` advances (surface, core)."""

    p: ThermalParams
    surface_capacity: float
    core_capacity: float
    loss: Callable[[float, float, float], float]

    @classmethod
    def of(cls, p: ThermalParams) -> TwoNode:
        mcp = heat_capacity_j_per_k(p)
        return cls(p, mcp * (1.0 - p.core_fraction), mcp * p.core_fraction, heat_loss_law(p))

    def step(self, surface_c: float, core_c: float, power_w: float, ambient_c: float, convection: float,
             dt_s: float) -> tuple[float, float]:
        """Forward Euler over ``dt_s`` (the core's exchange time C_s/G is several steps: stable)."""
        loss = self.loss(surface_c, ambient_c, convection)
        core_capacity = self.core_capacity
        if not core_capacity > 0:
            surface_c += dt_s * (power_w - loss) / self.surface_capacity
            return surface_c, surface_c
        p = self.p
        flow = p.core_conductance_w_per_k * (surface_c - core_c)
        into_core = p.core_heating * power_w
        surface_c += dt_s * (power_w - into_core - flow - loss) / self.surface_capacity
        core_c += dt_s * (into_core + flow) / core_capacity
        return surface_c, core_c


def steady_temperature_c(p: ThermalParams, power_w: float, ambient_c: float | None = None) -> float:
    """Temperature at which the losses balance ``power_w`` (bisection: losses are monotone in T)."""
    ambient = p.ambient_c if ambient_c is None else ambient_c
    lo, hi = ambient, ambient + 2000.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if heat_loss_w(p, mid, ambient) < power_w:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)
