"""A Flexinol-type nickel–titanium (shape-memory alloy) wire under a constant load, as documented parameter records.

Martensite fraction ξ follows the Liang–Rogers cosine kinetics: transformation temperatures that rise linearly
with stress (Clausius–Clapeyron, coefficients C_A and C_M in MPa/K), the heating (M→A) and cooling (A→M) branches
separated by the thermal hysteresis (~20 K), and minor loops by rescaling each branch through the point where the
temperature reversed (so ξ is continuous and a partial reversal inside the hysteresis gap does not move the wire).
Strain is ε_L(σ)·ξ, the recoverable strain growing with stress. The thin wire heats and cools fast (time constant
ρ·c·d/4h ≈ 1.5 s for 150 µm in still air); resistance differs between martensite and austenite.

The transformation and strain defaults were fitted to the measured Flexinol cycles in
``data/reference/flexinol-isobaric`` by ``python -m pipeline.bench.calibrate_nitinol`` (see that module; the test
suite checks the fit against the data).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pipeline.bench.params import param

_D = 150e-6  # wire diameter (m) and length (m), for the derived thermal values below
_L = 0.1


@dataclass(frozen=True)
class WireThermalParams:
    """The lumped heat balance of the nylon bench (same fields, same physics module) for a thin wire."""

    mass_kg: float = param(6450.0 * math.pi * (_D / 2) ** 2 * _L, "kg", "100 mm of 150 µm wire at 6450 kg/m³")
    specific_heat_j_per_kg_k: float = param(322.0, "J/(kg·K)", "NiTi 0.077 cal/(g·K) (Dynalloy)")
    area_m2: float = param(math.pi * _D * _L, "m²", "π·150 µm·100 mm wire surface")
    h_base_w_per_m2_k: float = param(12.0, "W/(m²·K)", "assumption: conduction to the crimps")
    h_natural_w_per_m2_k: float = param(40.0, "W/(m²·K)", "natural convection of a 150 µm cylinder at ΔT ≈ 50 K "
                                        "(Churchill–Chu gives 40–60); sets the ≈1.5 s cooling time constant")
    h_exponent: float = param(0.25, "1", "laminar natural convection, h ∝ ΔT^0.25")
    h_reference_dt_k: float = param(50.0, "K", "temperature rise at which h_natural applies")
    emissivity: float = param(0.3, "1", "oxidized NiTi 0.2–0.4 (assumption)")
    ambient_c: float = param(22.0, "°C", "laboratory room temperature (assumption)")
    damage_c: float = param(180.0, "°C", "Flexinol loses its memory when overheated well above Af (Dynalloy)")


@dataclass(frozen=True)
class WireVariabilityParams:
    """Seeded randomness, as on the nylon bench: ambient drift and slow changes of stroke and convection."""

    ambient_drift_k: float = param(0.3, "K", "std of the slow ambient temperature drift (lab HVAC)")
    ambient_drift_time_s: float = param(900.0, "s", "correlation time of the ambient drift")
    gain_jitter: float = param(0.003, "1", "std of the slow drift of the recoverable strain")
    convection_jitter: float = param(0.02, "1", "std of the drift of convection (air currents matter on a thin wire)")
    jitter_time_s: float = param(300.0, "s", "correlation time of the strain and convection drifts")


_FIT = "fitted to data/reference/flexinol-isobaric (calibrate_nitinol; RMS 0.20–0.21 % strain per load)"


@dataclass(frozen=True)
class TransformationParams:
    """Liang–Rogers transformation temperatures at zero stress, their stress coefficients, recoverable strain."""

    martensite_finish_c: float = param(40.73, "°C", f"Mf at 0 MPa, {_FIT}")
    martensite_start_c: float = param(73.05, "°C", f"Ms at 0 MPa, {_FIT}")
    austenite_start_c: float = param(61.03, "°C", f"As at 0 MPa, {_FIT}")
    austenite_finish_c: float = param(95.45, "°C", f"Af at 0 MPa, {_FIT}")
    c_martensite_mpa_per_k: float = param(7.655, "MPa/K", f"C_M, stress rate of Mf and Ms, {_FIT}")
    c_austenite_mpa_per_k: float = param(8.524, "MPa/K", f"C_A, stress rate of As and Af, {_FIT}")
    strain_ref: float = param(0.04163, "1", f"recoverable strain ε_L at the reference stress, {_FIT}")
    strain_log_slope: float = param(0.002646, "1", f"dε_L/d ln σ (more stress detwins more), {_FIT}")
    reference_stress_mpa: float = param(100.0, "MPa", "stress at which strain_ref applies")


@dataclass(frozen=True)
class WireParams:
    """Geometry and load: a 150 µm Flexinol wire, 100 mm long, holding a dead weight."""

    length_mm: float = param(100.0, "mm", "assumption: a bench-top actuator length")
    diameter_um: float = param(150.0, "µm", "Flexinol 0.006\" wire (Dynalloy), the issue's 150 µm")
    stress_mpa: float = param(100.0, "MPa", "Dynalloy's recommended continuous stress for long life (~180 g)")


@dataclass(frozen=True)
class NitinolElectricalParams:
    """R = ρ(ξ)·L/A·(1 + α(T − T_ref)), with the wire's length following its strain (constant volume)."""

    resistivity_martensite_uohm_cm: float = param(97.0, "µΩ·cm", "Dynalloy: 150 µm wire ≈ 55 Ω/m at room temp")
    resistivity_austenite_uohm_cm: float = param(85.0, "µΩ·cm",
                                                  "assumption: ~12 % lower, so R falls as the wire contracts")
    alpha_per_k: float = param(5.0e-4, "1/K", "small positive temperature coefficient of each phase (assumption)")
    reference_c: float = param(22.0, "°C", "temperature of the resistivities above")


@dataclass(frozen=True)
class NitinolActuator:
    """All parameters of the simulated nitinol wire actuator."""

    thermal: WireThermalParams = field(default_factory=WireThermalParams)
    transformation: TransformationParams = field(default_factory=TransformationParams)
    wire: WireParams = field(default_factory=WireParams)
    electrical: NitinolElectricalParams = field(default_factory=NitinolElectricalParams)
    variability: WireVariabilityParams = field(default_factory=WireVariabilityParams)

    @property
    def load_g(self) -> float:
        """The dead weight that holds the wire at its stress."""
        area_m2 = math.pi * (self.wire.diameter_um * 0.5e-6) ** 2
        return self.wire.stress_mpa * 1e6 * area_m2 / 9.80665 * 1000.0
