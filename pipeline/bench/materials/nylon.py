"""The twisted-coiled, silver-coated nylon 6,6 actuator of the paper: parameter records and step laws.

Geometry follows the paper's Methods: 1 m of Shieldex 235/34 silver-coated nylon 6,6 yarn (PN 260151023534),
twisted under a 100 g load until fully coiled, then trained by constant-power cycling. Values that the paper
does not state are literature values or stated assumptions, each named in its ``source``.

Strain: contraction vs temperature is a glassy slope plus a rubbery slope switched on smoothly above Tg, of a
hysteretic temperature from Prandtl–Ishlinskii play operators; a share of it follows through first-order creep;
a fresh (untrained) sample contracts for good the first time it reaches a new hottest temperature. Resistance:
R0(1+αΔT) (paper eq. 3) times the drop when adjacent coils touch at high contraction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import ClassVar

import numpy as np

from pipeline.bench.params import documented, param
from pipeline.bench.thermal import ThermalParams, VariabilityParams

THERMAL, _THERMAL_SOURCES = documented(
    ThermalParams, "thermal",
    mass_kg=(2.2e-4, "1 m of 0.45 mm nylon 6,6 at 1140 kg/m³ (0.18 g) plus ~20 % silver coating"),
    specific_heat_j_per_kg_k=(1500.0, "nylon 6,6 literature range 1310–1670 J/(kg·K)"),
    area_m2=(1.0e-3, "π·0.45 mm·1 m fibre surface (1.4e-3 m²), ~70 % exposed in the coil"),
    h_base_w_per_m2_k=(8.0, "assumption: conduction to clamps and room air movement"),
    h_natural_w_per_m2_k=(28.0, "natural convection of a mm-scale cylinder at ΔT = 50 K"),
    h_exponent=(0.25, "laminar natural convection, h ∝ ΔT^0.25 (0 makes h constant)"),
    h_reference_dt_k=(50.0, "temperature rise at which h_natural applies"),
    emissivity=(0.1, "silver coating 0.02–0.1, partly exposed nylon; upper end taken"),
    ambient_c=(22.0, "laboratory room temperature (assumption)"),
    damage_c=(200.0, "coiled nylon 6,6 loses its training above ~180–200 °C (melts at 260 °C)"),
)
VARIABILITY, _VARIABILITY_SOURCES = documented(
    VariabilityParams, "variability",
    ambient_drift_k=(0.3, "std of the slow ambient temperature drift (lab HVAC)"),
    ambient_drift_time_s=(900.0, "correlation time of the ambient drift"),
    gain_jitter=(0.005, "std of the slow drift of stroke gain (intrinsic nylon changes)"),
    convection_jitter=(0.01, "std of the slow drift of convection (air currents)"),
    jitter_time_s=(300.0, "correlation time of the intrinsic and convection drifts"),
)


@dataclass(frozen=True)
class StrainParams:
    """Contraction vs temperature: glassy slope plus a rubbery slope switched on smoothly above Tg."""

    coil_length_mm: float = param(100.0, "mm", "assumption: coiled length of 1 m of precursor under 100 g")
    reference_c: float = param(20.0, "°C", "temperature of zero contraction")
    glass_transition_c: float = param(42.0, "°C", "nylon 6,6 Tg ~40–45 °C (issue brief, literature)")
    transition_width_k: float = param(8.0, "K", "softness of the glass transition (assumption)")
    glassy_slope_per_k: float = param(2.0e-4, "1/K", "≈2 % contraction below Tg + 60 K in coil data")
    rubbery_slope_per_k: float = param(7.5e-4, "1/K", "≈10 % contraction between 100 and 160 °C in coil data")
    hysteresis_width_k: float = param(12.0, "K",
                                      "gap between heating and cooling branches of the play model; 0 disables")
    play_operators: int = param(8, "1", "Prandtl–Ishlinskii play operators, radii uniform up to the width")
    creep_fraction: float = param(0.05, "1", "share of contraction that follows temperature through slow creep")
    creep_time_s: float = param(30.0, "s", "viscoelastic relaxation time of nylon coils (assumption)")
    load_g: float = param(100.0, "g", "paper: 100 g load")
    reference_load_g: float = param(100.0, "g", "load at which the slopes above apply")
    load_exponent: float = param(0.3, "1", "stroke grows sub-linearly with load (assumption)")
    training_set_per_k: float = param(4.0e-5, "1/K", "irreversible contraction per K above the hottest state seen")


@dataclass(frozen=True)
class ElectricalParams:
    """R = R0(1+αΔT) (paper eq. 3) times the drop when adjacent coils touch at high contraction."""

    r0_ohm: float = param(28.0, "Ω", "Shieldex 235/34 silver-coated yarn, tens of Ω per metre (assumption)")
    alpha_per_k: float = param(3.8e-3, "1/K", "temperature coefficient of silver")
    reference_c: float = param(20.0, "°C", "temperature at which R = R0")
    contact_strain: float = param(0.05, "1", "contraction at which coils touch (assumption)")
    contact_width: float = param(0.01, "1", "spread of the contact onset (assumption)")
    contact_drop: float = param(0.35, "1", "fraction of the path shorted when coils are fully in contact")


def softplus(x: float) -> float:
    return x + math.log1p(math.exp(-x)) if x > 0 else math.log1p(math.exp(x))


def load_factor(p: StrainParams) -> float:
    return float((p.load_g / p.reference_load_g) ** p.load_exponent)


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


@dataclass
class BenchState:
    """Everything the nylon coil remembers between steps (so a run can continue from a preconditioned state)."""

    temperature_c: float
    play: list[float]
    creep_strain: float
    set_strain: float
    hottest_c: float
    drift: tuple[float, float, float] | None = None

    def copy(self) -> BenchState:
        return replace(self, play=list(self.play))


class NylonDynamics:
    """The coil's step laws with the constants of one simulation precomputed."""

    def __init__(self, actuator: NylonActuator, dt_s: float) -> None:
        self.st, self.el = actuator.strain, actuator.electrical
        self.radii = play_radii(self.st).tolist()
        self.creep_c, self.creep_rate = self.st.creep_fraction, dt_s / self.st.creep_time_s

    def start(self, s: BenchState, gain: float) -> float:
        eq0 = equilibrium_strain(self.st, play_update(s.play, self.radii, s.temperature_c))
        return (1 - self.creep_c) * gain * eq0 + self.creep_c * s.creep_strain + s.set_strain

    def resistance(self, s: BenchState, temperature_c: float, strain: float) -> float:
        return resistance_ohm(self.el, temperature_c, strain)

    def step(self, s: BenchState, temperature_c: float, previous_c: float, gain: float) -> float:
        if temperature_c > s.hottest_c:  # a fresh sample contracts for good the first time it gets this hot
            s.set_strain += self.st.training_set_per_k * (temperature_c - s.hottest_c)
            s.hottest_c = temperature_c
        eq = gain * equilibrium_strain(self.st, play_update(s.play, self.radii, temperature_c))
        s.creep_strain += self.creep_rate * (eq - s.creep_strain)
        return (1 - self.creep_c) * eq + self.creep_c * s.creep_strain + s.set_strain


@dataclass(frozen=True)
class NylonActuator:
    """All parameters of the simulated twisted-coiled nylon actuator."""

    SOURCES: ClassVar[dict[str, str]] = {**_THERMAL_SOURCES, **_VARIABILITY_SOURCES}
    thermal: ThermalParams = THERMAL
    strain: StrainParams = field(default_factory=StrainParams)
    electrical: ElectricalParams = field(default_factory=ElectricalParams)
    variability: VariabilityParams = VARIABILITY
    trained: bool = param(True, "bool", "paper: samples are trained by power cycling before tests")
    training_temperature_c: float = param(175.0, "°C", "hottest state reached while training (assumption)")

    @property
    def load_g(self) -> float:
        return self.strain.load_g

    @property
    def length_mm(self) -> float:
        return self.strain.coil_length_mm

    def rest_state(self, ambient_c: float | None = None) -> BenchState:
        ambient = self.thermal.ambient_c if ambient_c is None else ambient_c
        radii = play_radii(self.strain)
        eq = equilibrium_strain(self.strain, ambient)
        hottest = self.training_temperature_c if self.trained else ambient
        return BenchState(ambient, [ambient] * len(radii), eq, 0.0, hottest)

    def dynamics(self, dt_s: float) -> NylonDynamics:
        return NylonDynamics(self, dt_s)


MATERIAL = NylonActuator
