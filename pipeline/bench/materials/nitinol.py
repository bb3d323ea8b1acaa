"""A Flexinol-type nickel–titanium (shape-memory alloy) wire under a constant load: parameter records and step laws.

Martensite fraction ξ follows the Liang–Rogers cosine kinetics (:mod:`pipeline.bench.sma`): transformation
temperatures that rise linearly with stress (Clausius–Clapeyron, coefficients C_A and C_M in MPa/K), the heating
(M→A) and cooling (A→M) branches separated by the thermal hysteresis (~20 K), and minor loops by rescaling each
branch through the point where the temperature reversed (so ξ is continuous and a partial reversal inside the
hysteresis gap does not move the wire). Strain is ε_L(σ)·(1 − ξ) of contraction, the recoverable strain growing
with stress. The thin wire heats and cools fast (time constant ρ·c·d/4h ≈ 1.5 s for 150 µm in still air);
resistance differs between martensite and austenite.

The transformation and strain defaults were fitted to the measured Flexinol cycles in
``data/reference/flexinol-isobaric`` by ``python -m pipeline.bench.calibrate_nitinol`` (see that module; the test
suite checks the fit against the data).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from pipeline.bench import sma
from pipeline.bench.compiled import MaterialKernel
from pipeline.bench.load import LoadParams
from pipeline.bench.params import documented, param
from pipeline.bench.sma import Transformation, TransformationParams
from pipeline.bench.thermal import AgeingParams, ThermalParams, VariabilityParams

_D = 150e-6  # wire diameter (m) and length (m), for the derived thermal values below
_L = 0.1

THERMAL, _THERMAL_SOURCES = documented(
    ThermalParams, "thermal",
    mass_kg=(6450.0 * math.pi * (_D / 2) ** 2 * _L, "100 mm of 150 µm wire at 6450 kg/m³"),
    specific_heat_j_per_kg_k=(322.0, "NiTi 0.077 cal/(g·K) (Dynalloy)"),
    area_m2=(math.pi * _D * _L, "π·150 µm·100 mm wire surface"),
    h_base_w_per_m2_k=(12.0, "assumption: conduction to the crimps"),
    h_natural_w_per_m2_k=(40.0, "natural convection of a 150 µm cylinder at ΔT ≈ 50 K (Churchill–Chu gives 40–60); "
                                "sets the ≈1.5 s cooling time constant"),
    h_exponent=(0.25, "laminar natural convection, h ∝ ΔT^0.25"),
    h_reference_dt_k=(50.0, "temperature rise at which h_natural applies"),
    emissivity=(0.3, "oxidized NiTi 0.2–0.4 (assumption)"),
    ambient_c=(22.0, "laboratory room temperature (assumption)"),
    damage_c=(180.0, "Flexinol loses its memory when overheated well above Af (Dynalloy)"),
    core_fraction=(0.0, "one node: a 150 µm wire heats in its bulk and its Biot number hd/4k ≈ 1e-4 leaves no "
                        "radial gradient"),
    core_conductance_w_per_k=(0.0, "unused with one node"),
    core_heating=(1.0, "the current flows through the whole wire"),
)
VARIABILITY, _VARIABILITY_SOURCES = documented(
    VariabilityParams, "variability",
    ambient_drift_k=(1.0, "std of the room temperature: ±1–2 K over an hour (HVAC cycling, sun, people)"),
    ambient_drift_time_s=(2400.0, "correlation time of the room temperature (tens of minutes)"),
    gain_jitter=(0.006, "std of the slow drift of the recoverable strain"),
    convection_jitter=(0.04, "std of the slow drift of convection (a thin wire is sensitive to the room's flow)"),
    jitter_time_s=(300.0, "correlation time of the strain and convection drifts"),
    air_current_jitter=(0.08, "std of convection noise from air currents (±8 % of h on a 150 µm wire)"),
    air_current_time_s=(3.0, "correlation time of air currents: a few seconds"),
)
AGEING, _AGEING_SOURCES = documented(
    AgeingParams, "ageing",
    stroke_loss=(0.03, "functional fatigue: Flexinol's recoverable strain settles a few % lower over its first "
                       "cycles (Dynalloy: train before use)"),
    zero_creep=(0.001, "accumulated plastic strain under 100 MPa, ~0.1 % early in life (assumption)"),
    dose_scale_j=(1500.0, "assumption: settles after ~1.5 kJ (a few hundred full cycles of ~3 J); the default "
                          "recording (≈0.45 kJ) ages the wire by about a quarter of that"),
)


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


@dataclass
class WireState:
    """What a nitinol wire remembers between steps: temperature, martensite fraction and its branch, drifts."""

    temperature_c: float
    transformation: Transformation
    drift: tuple[float, ...] | None = None
    core_c: float | None = None
    dose_j: float = 0.0

    def copy(self) -> WireState:
        return WireState(self.temperature_c, self.transformation.copy(), self.drift, self.core_c, self.dose_j)


class WireDynamics:
    """The wire's step laws with the constants of one simulation precomputed."""

    def __init__(self, actuator: NitinolActuator) -> None:
        stress, self.el = actuator.wire.stress_mpa, actuator.electrical
        self.temps = sma.transformation_temperatures(actuator.transformation, stress)
        self.eps_l = sma.recoverable_strain(actuator.transformation, stress)
        self.r_geom = actuator.wire.length_mm * 1e-3 / (np.pi * (actuator.wire.diameter_um * 0.5e-6) ** 2) * 1e-8
        self.rho_m, self.rho_a = self.el.resistivity_martensite_uohm_cm, self.el.resistivity_austenite_uohm_cm
        self.alpha, self.reference_c = self.el.alpha_per_k, self.el.reference_c  # looked up once: used every step

    def start(self, s: WireState, gain: float) -> float:
        return gain * self.eps_l * (1.0 - s.transformation.xi)

    def resistance(self, s: WireState, temperature_c: float, strain: float) -> float:
        rho = self.rho_a + s.transformation.xi * (self.rho_m - self.rho_a)
        return float(self.r_geom * rho * (1.0 + self.alpha * (temperature_c - self.reference_c))
                     * (1.0 - strain) ** 2)

    def step(self, s: WireState, temperature_c: float, previous_c: float, gain: float) -> float:
        s.transformation.update(temperature_c, previous_c, self.temps)
        return gain * self.eps_l * (1.0 - s.transformation.xi)  # contraction from the cold, fully martensite length

    def compiled(self, s: WireState) -> MaterialKernel:
        """These laws as the compiled loop's kernel (:mod:`pipeline.bench.compiled`), with ``s`` packed."""
        x = s.transformation
        # the square's exponent a constant of the run: a literal 2.0 would be compiled to x·x, not CPython's pow
        constants = np.array([*self.temps, self.eps_l, self.r_geom, self.rho_m, self.rho_a, self.alpha,
                              self.reference_c, 2.0], dtype=float)
        packed = np.array([x.xi, 1.0 if x.heating else 0.0, x.t_reversal_c, x.xi_reversal], dtype=float)

        def unpack(m: np.ndarray) -> None:
            x.xi, x.heating, x.t_reversal_c, x.xi_reversal = float(m[0]), bool(m[1] > 0), float(m[2]), float(m[3])

        return MaterialKernel(_step_kernel, _resistance_kernel, packed, constants, unpack)


def _step_kernel(m: np.ndarray, c: np.ndarray, temperature_c: float, previous_c: float, gain: float) -> float:
    """:meth:`WireDynamics.step` (:meth:`pipeline.bench.sma.Transformation.update`) over the packed state ``m`` (ξ,
    heating, reversal temperature, ξ at the reversal) and constants ``c`` (Mf, Ms, As, Af, ε_L, ...), for numba."""
    def half_cosine(x: float) -> float:  # sma._half_cosine (an inner function: numba compiles it inline)
        x = 0.0 if x < 0.0 else 1.0 if x > 1.0 else x
        return 0.5 * (math.cos(math.pi * x) + 1.0)

    m_f, m_s, a_s, a_f = c[0], c[1], c[2], c[3]
    if temperature_c != previous_c:
        heating = 1.0 if temperature_c > previous_c else 0.0
        if heating != m[1]:  # reversal: the new branch starts here
            m[1], m[2], m[3] = heating, previous_c, m[0]
        if heating > 0:
            ref = half_cosine((m[2] - a_s) / (a_f - a_s))
            new = m[3] * half_cosine((temperature_c - a_s) / (a_f - a_s)) / ref if ref > 1e-12 else 0.0
            if new < 0.0:
                new = 0.0
            if new < m[0]:
                m[0] = new
        else:
            ref = 1.0 - half_cosine((m[2] - m_f) / (m_s - m_f))
            rest = (1.0 - m[3]) * (1.0 - half_cosine((temperature_c - m_f) / (m_s - m_f))) / ref \
                if ref > 1e-12 else 0.0
            new = 1.0 - rest
            if new > 1.0:
                new = 1.0
            if new > m[0]:
                m[0] = new
    return gain * c[4] * (1.0 - m[0])


def _resistance_kernel(m: np.ndarray, c: np.ndarray, temperature_c: float, strain: float) -> float:
    """:meth:`WireDynamics.resistance` over the packed state and constants, for numba."""
    rho = c[7] + m[0] * (c[6] - c[7])
    return c[5] * rho * (1.0 + c[8] * (temperature_c - c[9])) * (1.0 - strain) ** c[10]


_LOT = "Dynalloy Flexinol lot-to-lot variation (assumption within the datasheet's tolerances)"
#: a specimen's parameters within its production lot: dotted name → (relative or absolute, std, source)
BATCH: dict[str, tuple[str, float, str]] = {
    "thermal.mass_kg": ("relative", 0.02, "wire diameter ±1 % (mass ∝ d²)"),
    "thermal.area_m2": ("relative", 0.01, "wire diameter ±1 %"),
    "thermal.h_natural_w_per_m2_k": ("relative", 0.04, "mounting and orientation"),
    "transformation.austenite_start_c": ("absolute", 1.5, _LOT),
    "transformation.austenite_finish_c": ("absolute", 1.5, _LOT),
    "transformation.martensite_start_c": ("absolute", 1.5, _LOT),
    "transformation.martensite_finish_c": ("absolute", 1.5, _LOT),
    "transformation.strain_ref": ("relative", 0.03, _LOT),
    "electrical.resistivity_martensite_uohm_cm": ("relative", 0.02, _LOT),
    "electrical.resistivity_austenite_uohm_cm": ("relative", 0.02, _LOT),
    "wire.length_mm": ("relative", 0.01, "cut and crimped by hand"),
}

#: the quiet bench of earlier versions: for known-answer tests (``bench.profile: ideal``)
IDEAL: dict[str, Any] = {
    "variability.ambient_drift_k": 0.3, "variability.ambient_drift_time_s": 900.0,
    "variability.gain_jitter": 0.003, "variability.convection_jitter": 0.02, "variability.jitter_time_s": 300.0,
    "variability.air_current_jitter": 0.0,
    "ageing.dose_scale_j": 0.0,
    "load.sway": False,
}


@dataclass(frozen=True)
class NitinolActuator:
    """All parameters of the simulated nitinol wire actuator."""

    SOURCES: ClassVar[dict[str, str]] = {
        **_THERMAL_SOURCES, **_VARIABILITY_SOURCES, **_AGEING_SOURCES,
        "load.bounce_hz": "the 180 g weight on the wire's spring: EA/L ≈ 5 kN/m gives √(k/m)/2π ≈ 27 Hz",
        "load.bounce_damping": "a metal wire rings longer than a polymer coil (assumption)",
        "load.untwist_gain": "a straight wire does not untwist as it contracts"}
    BATCH: ClassVar[dict[str, tuple[str, float, str]]] = BATCH
    IDEAL: ClassVar[dict[str, Any]] = IDEAL
    thermal: ThermalParams = THERMAL
    transformation: TransformationParams = field(default_factory=TransformationParams)
    wire: WireParams = field(default_factory=WireParams)
    electrical: NitinolElectricalParams = field(default_factory=NitinolElectricalParams)
    variability: VariabilityParams = VARIABILITY
    ageing: AgeingParams = AGEING
    load: LoadParams = field(default_factory=lambda: LoadParams(
        bounce_hz=27.0, bounce_damping=0.02, untwist_gain=0.0))

    @property
    def load_g(self) -> float:
        """The dead weight that holds the wire at its stress."""
        area_m2 = math.pi * (self.wire.diameter_um * 0.5e-6) ** 2
        return self.wire.stress_mpa * 1e6 * area_m2 / 9.80665 * 1000.0

    @property
    def length_mm(self) -> float:
        return self.wire.length_mm

    def rest_state(self, ambient_c: float | None = None, dose_j: float = 0.0) -> WireState:
        """Cold and fully martensite, as after cooling to the room."""
        ambient = self.thermal.ambient_c if ambient_c is None else ambient_c
        return WireState(ambient, Transformation(1.0, False, ambient, 1.0), core_c=ambient, dose_j=dose_j)

    def dynamics(self, dt_s: float) -> WireDynamics:
        return WireDynamics(self)


MATERIAL = NitinolActuator
