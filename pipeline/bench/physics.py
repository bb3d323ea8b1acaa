"""The nylon actuator's physics, one time step at a time.

Pure functions of the parameter records, so tests can check each law on its own (steady state, energy
balance, monotone strain, hysteresis) and the simulator (:mod:`pipeline.bench.simulate`) can chain them.
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.bench.nylon import ElectricalParams, StrainParams, ThermalParams

STEFAN_BOLTZMANN = 5.670374419e-8  # W/(m²·K⁴)
KELVIN = 273.15


def convection_coefficient(p: ThermalParams, delta_t_k: float) -> float:
    """h(ΔT) = h_base + h_natural·(|ΔT|/ΔT_ref)^n in W/(m²·K)."""
    ratio = abs(delta_t_k) / p.h_reference_dt_k
    return p.h_base_w_per_m2_k + p.h_natural_w_per_m2_k * ratio ** p.h_exponent


def heat_loss_w(p: ThermalParams, temperature_c: float, ambient_c: float, convection_scale: float = 1.0) -> float:
    """Convective plus radiative loss to the surroundings in W."""
    dt = temperature_c - ambient_c
    convective = convection_scale * convection_coefficient(p, dt) * p.area_m2 * dt
    radiative = p.emissivity * STEFAN_BOLTZMANN * p.area_m2 * ((temperature_c + KELVIN) ** 4 - (ambient_c + KELVIN) ** 4)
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


def softplus(x: float) -> float:
    return x + math.log1p(math.exp(-x)) if x > 0 else math.log1p(math.exp(x))


def equilibrium_strain(p: StrainParams, temperature_c: float) -> float:
    """Contraction (fraction, positive = shorter) at equilibrium for an effective temperature.

    Glassy slope everywhere plus a rubbery slope that switches on smoothly (softplus) above Tg, scaled by
    the load factor (load/reference)^exponent: nonlinear, accelerating above Tg, strictly increasing in T.
    """
    w = p.transition_width_k
    rubbery = w * softplus((temperature_c - p.glass_transition_c) / w) - w * softplus(
        (p.reference_c - p.glass_transition_c) / w)
    base = p.glassy_slope_per_k * (temperature_c - p.reference_c) + p.rubbery_slope_per_k * rubbery
    return base * load_factor(p)


def load_factor(p: StrainParams) -> float:
    return (p.load_g / p.reference_load_g) ** p.load_exponent


def play_radii(p: StrainParams) -> np.ndarray:
    """Radii of the Prandtl–Ishlinskii play operators; their mean is half the width, so the gap between
    saturated heating and cooling branches equals ``hysteresis_width_k``."""
    if p.hysteresis_width_k <= 0 or p.play_operators <= 0:
        return np.zeros(0)
    n = p.play_operators
    return p.hysteresis_width_k * np.arange(1, n + 1) / (n + 1)


def play_update(states: list[float], radii: list[float], value: float) -> float:
    """Advance play operators in place to ``value``; returns their mean (the hysteretic temperature)."""
    if not radii:
        return value
    total = 0.0
    for j, r in enumerate(radii):
        z = states[j]
        if z < value - r:
            z = value - r
        elif z > value + r:
            z = value + r
        states[j] = z
        total += z
    return total / len(radii)


def resistance_ohm(p: ElectricalParams, temperature_c: float, contraction: float) -> float:
    """R0(1+αΔT) times (1 − drop·logistic) for coil contact at high contraction (rise, then fall)."""
    contact = 1.0 / (1.0 + math.exp(-(contraction - p.contact_strain) / p.contact_width))
    return p.r0_ohm * (1.0 + p.alpha_per_k * (temperature_c - p.reference_c)) * (1.0 - p.contact_drop * contact)
