"""The twisted-coiled, silver-coated nylon 6,6 actuator of the paper, as documented parameter records.

Geometry follows the paper's Methods: 1 m of Shieldex 235/34 silver-coated nylon 6,6 yarn (PN 260151023534),
twisted under a 100 g load until fully coiled, then trained by constant-power cycling. Values that the paper
does not state are literature values or stated assumptions, each named in its ``source``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pipeline.bench.params import param


@dataclass(frozen=True)
class ThermalParams:
    """Lumped heat balance m·cp·dT/dt = Q − h(T)·A·(T−T∞) − εσA(T⁴−T∞⁴) (paper eq. 2)."""

    mass_kg: float = param(2.2e-4, "kg", "1 m of 0.45 mm nylon 6,6 at 1140 kg/m³ (0.18 g) plus ~20 % silver coating")
    specific_heat_j_per_kg_k: float = param(1500.0, "J/(kg·K)", "nylon 6,6 literature range 1310–1670 J/(kg·K)")
    area_m2: float = param(1.0e-3, "m²", "π·0.45 mm·1 m fibre surface (1.4e-3 m²), ~70 % exposed in the coil")
    h_base_w_per_m2_k: float = param(8.0, "W/(m²·K)", "assumption: conduction to clamps and room air movement")
    h_natural_w_per_m2_k: float = param(28.0, "W/(m²·K)", "natural convection of a mm-scale cylinder at ΔT = 50 K")
    h_exponent: float = param(0.25, "1", "laminar natural convection, h ∝ ΔT^0.25 (0 makes h constant)")
    h_reference_dt_k: float = param(50.0, "K", "temperature rise at which h_natural applies")
    emissivity: float = param(0.1, "1", "silver coating 0.02–0.1, partly exposed nylon; upper end taken")
    ambient_c: float = param(22.0, "°C", "laboratory room temperature (assumption)")
    damage_c: float = param(200.0, "°C", "coiled nylon 6,6 loses its training above ~180–200 °C (melts at 260 °C)")


@dataclass(frozen=True)
class StrainParams:
    """Contraction vs temperature: glassy slope plus a rubbery slope switched on smoothly above Tg."""

    coil_length_mm: float = param(100.0, "mm", "assumption: coiled length of 1 m of precursor under 100 g")
    reference_c: float = param(20.0, "°C", "temperature of zero contraction")
    glass_transition_c: float = param(42.0, "°C", "nylon 6,6 Tg ~40–45 °C (issue brief, literature)")
    transition_width_k: float = param(8.0, "K", "softness of the glass transition (assumption)")
    glassy_slope_per_k: float = param(2.0e-4, "1/K", "≈2 % contraction below Tg + 60 K in coil data")
    rubbery_slope_per_k: float = param(7.5e-4, "1/K", "≈10 % contraction between 100 and 160 °C in coil data")
    hysteresis_width_k: float = param(12.0, "K", "gap between heating and cooling branches of the play model; 0 disables")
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


@dataclass(frozen=True)
class VariabilityParams:
    """Seeded randomness: ambient drift and small cycle-to-cycle changes, so repeated runs differ a little."""

    ambient_drift_k: float = param(0.3, "K", "std of the slow ambient temperature drift (lab HVAC)")
    ambient_drift_time_s: float = param(900.0, "s", "correlation time of the ambient drift")
    gain_jitter: float = param(0.005, "1", "std of the slow drift of stroke gain (intrinsic nylon changes)")
    convection_jitter: float = param(0.01, "1", "std of the slow drift of convection (air currents)")
    jitter_time_s: float = param(300.0, "s", "correlation time of the intrinsic and convection drifts")


@dataclass(frozen=True)
class NylonActuator:
    """All parameters of the simulated twisted-coiled nylon actuator."""

    thermal: ThermalParams = field(default_factory=ThermalParams)
    strain: StrainParams = field(default_factory=StrainParams)
    electrical: ElectricalParams = field(default_factory=ElectricalParams)
    variability: VariabilityParams = field(default_factory=VariabilityParams)
    trained: bool = param(True, "bool", "paper: samples are trained by power cycling before tests")
    training_temperature_c: float = param(175.0, "°C", "hottest state reached while training (assumption)")

    @property
    def load_g(self) -> float:
        return self.strain.load_g
