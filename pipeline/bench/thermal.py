"""What every material on the bench shares: the lumped heat balance (paper eq. 2) and the seeded slow drifts.

The records name their fields and units once; each material module documents its own values and their sources
(:func:`pipeline.bench.params.documented`). The functions are pure, so tests can check each law on its own
(steady state, energy balance) and the simulator (:mod:`pipeline.bench.simulate`) chains them.
"""

from __future__ import annotations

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


@dataclass(frozen=True)
class VariabilityParams:
    """Seeded randomness: ambient drift and slow changes of stroke gain and convection, so repeated runs differ."""

    ambient_drift_k: float = quantity("K")
    ambient_drift_time_s: float = quantity("s")
    gain_jitter: float = quantity("1")
    convection_jitter: float = quantity("1")
    jitter_time_s: float = quantity("s")


def convection_coefficient(p: ThermalParams, delta_t_k: float) -> float:
    """h(ΔT) = h_base + h_natural·(|ΔT|/ΔT_ref)^n in W/(m²·K)."""
    ratio = abs(delta_t_k) / p.h_reference_dt_k
    return p.h_base_w_per_m2_k + p.h_natural_w_per_m2_k * ratio ** p.h_exponent


def heat_loss_w(p: ThermalParams, temperature_c: float, ambient_c: float, convection_scale: float = 1.0) -> float:
    """Convective plus radiative loss to the surroundings in W."""
    dt = temperature_c - ambient_c
    convective = convection_scale * convection_coefficient(p, dt) * p.area_m2 * dt
    radiative = p.emissivity * STEFAN_BOLTZMANN * p.area_m2 * (
        (temperature_c + KELVIN) ** 4 - (ambient_c + KELVIN) ** 4)
    return convective + radiative


def heat_capacity_j_per_k(p: ThermalParams) -> float:
    return p.mass_kg * p.specific_heat_j_per_kg_k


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
