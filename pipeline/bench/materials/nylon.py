"""The twisted-coiled, silver-coated nylon 6,6 actuator of the paper: parameter records and step laws.

Geometry follows the paper's Methods: 1 m of Shieldex 235/34 silver-coated nylon 6,6 yarn (PN 260151023534),
twisted under a 100 g load until fully coiled, then trained by constant-power cycling. Values that the paper
does not state are literature values or stated assumptions, each named in its ``source``.

Heat: the silver coating carries the current, so the Joule heat is generated at the surface and reaches the nylon
core by conduction (the two-node balance of :mod:`pipeline.bench.thermal`); the core's temperature moves the coil,
the coating's sets the resistance. Strain: contraction vs temperature is a glassy slope plus a rubbery slope
switched on smoothly above Tg, of a hysteretic temperature from Prandtl–Ishlinskii play operators; part of it follows
through a spectrum of creep (three relaxation times, seconds to a quarter of an hour); a fresh (untrained) sample
contracts for good the first time it reaches a new hottest temperature; use shrinks the stroke and creeps the zero
(ageing). Resistance: R0(1+αΔT) (paper eq. 3) times the drop when adjacent coils touch at high contraction, which is
what runs a constant-voltage drive away (the paper's reason for constant power).

``BATCH`` lists how a specimen of one production batch differs from the nominal values (relative or absolute
standard deviations); ``IDEAL`` is the quiet bench of earlier versions (one thermal node, one creep time, no air
currents, no ageing) that unit tests use for known answers.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

import numpy as np

from pipeline.bench.compiled import MaterialKernel
from pipeline.bench.load import LoadParams
from pipeline.bench.params import documented, param
from pipeline.bench.thermal import AgeingParams, ThermalParams, VariabilityParams
from pipeline.hysteresis import play_step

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
    core_fraction=(0.8, "the nylon core holds ~80 % of the heat capacity, the silver coating and surface the rest"),
    core_conductance_w_per_k=(0.18, "surface → core exchange time C_core/G ≈ 1.5 s: conduction across the 34-filament "
                                    "yarn (one 30 µm filament: r²/α ≈ 2 ms; the twisted bundle with air gaps "
                                    "~1–2 s, assumption)"),
    core_heating=(0.0, "the current flows in the silver coating: all Joule heat is generated at the surface"),
)
VARIABILITY, _VARIABILITY_SOURCES = documented(
    VariabilityParams, "variability",
    ambient_drift_k=(1.0, "std of the room temperature: ±1–2 K over an hour (HVAC cycling, sun, people)"),
    ambient_drift_time_s=(2400.0, "correlation time of the room temperature (tens of minutes)"),
    gain_jitter=(0.012, "std of the slow drift of stroke gain (intrinsic nylon changes, humidity uptake)"),
    convection_jitter=(0.03, "std of the slow drift of convection (doors, HVAC flow)"),
    jitter_time_s=(300.0, "correlation time of the intrinsic and convection drifts"),
    air_current_jitter=(0.04, "std of convection noise from room air currents (±4 % of h)"),
    air_current_time_s=(3.0, "correlation time of air currents: a few seconds"),
)
AGEING, _AGEING_SOURCES = documented(
    AgeingParams, "ageing",
    stroke_loss=(0.06, "assumption: a few % of stroke lost early in a TCP's life (literature reports stable strokes "
                       "after the first thousands of cycles)"),
    zero_creep=(0.004, "assumption: 0.4 % lengthening under the 100 g load, i.e. ~0.4 mm over the coil's first hours"),
    dose_scale_j=(60000.0, "assumption: the stroke settles after ~60 kJ (8 h at 2 W); the default recording "
                           "(≈20 kJ) ages the coil by about a quarter of that"),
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
    hysteresis_width_k: float = param(20.0, "K", "gap between heating and cooling branches of the play model, set so "
                                      "that the 0–6–0 W loop is ≈1 W wide (paper Fig. 1B); 0 disables")
    play_operators: int = param(8, "1", "Prandtl–Ishlinskii play operators, radii uniform up to the width")
    creep_fast_fraction: float = param(0.02, "1", "share of contraction that follows temperature with the fast creep")
    creep_fast_time_s: float = param(5.0, "s", "fast viscoelastic relaxation of the coil (assumption)")
    creep_fraction: float = param(0.04, "1", "share of contraction that follows temperature with the middle creep")
    creep_time_s: float = param(60.0, "s", "viscoelastic relaxation time of nylon coils (assumption)")
    creep_slow_fraction: float = param(0.03, "1", "share of contraction that follows temperature with the slow creep")
    creep_slow_time_s: float = param(900.0, "s", "slow relaxation of the polymer network (assumption)")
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
    contact_strain: float = param(0.07, "1", "contraction at which coils touch (assumption: above the 0–4 W "
                                  "training range's middle, reached towards the paper's 6 W)")
    contact_width: float = param(0.01, "1", "spread of the contact onset (assumption)")
    contact_drop: float = param(0.6, "1", "fraction of the path shorted when coils are fully in contact: enough "
                                "that constant voltage runs away at 6 W (the paper's observation)")


def softplus(x: float) -> float:
    return x + math.log1p(math.exp(-x)) if x > 0 else math.log1p(math.exp(x))


def load_factor(p: StrainParams) -> float:
    return float((p.load_g / p.reference_load_g) ** p.load_exponent)


def equilibrium_strain(p: StrainParams, temperature_c: float) -> float:
    """Contraction (fraction, positive = shorter) at equilibrium for an effective temperature.

    Glassy slope everywhere plus a rubbery slope that switches on smoothly (softplus) above Tg, scaled by
    the load factor (load/reference)^exponent: nonlinear, accelerating above Tg, strictly increasing in T.
    """
    return equilibrium_law(p)(temperature_c)


def equilibrium_law(p: StrainParams) -> Callable[[float], float]:
    """:func:`equilibrium_strain` of one parameter record as a function of temperature, with the parts that do not
    depend on it (the rubbery term's value at the reference, the load factor) computed once: the bench evaluates it
    at every time step."""
    w, tg, reference = p.transition_width_k, p.glass_transition_c, p.reference_c
    glassy, rubbery_slope = p.glassy_slope_per_k, p.rubbery_slope_per_k
    at_reference = w * softplus((reference - tg) / w)
    load = load_factor(p)

    def law(temperature_c: float) -> float:
        rubbery = w * softplus((temperature_c - tg) / w) - at_reference
        return (glassy * (temperature_c - reference) + rubbery_slope * rubbery) * load

    return law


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
    play_step(states, radii, value)
    return sum(states) / len(radii)


def resistance_ohm(p: ElectricalParams, temperature_c: float, contraction: float) -> float:
    """R0(1+αΔT) times (1 − drop·logistic) for coil contact at high contraction (rise, then fall)."""
    return resistance_law(p)(temperature_c, contraction)


def resistance_law(p: ElectricalParams) -> Callable[[float, float], float]:
    """:func:`resistance_ohm` of one parameter record, its constants looked up once (evaluated every time step)."""
    r0, alpha, reference = p.r0_ohm, p.alpha_per_k, p.reference_c
    contact_strain, contact_width, drop = p.contact_strain, p.contact_width, p.contact_drop
    exp = math.exp

    def law(temperature_c: float, contraction: float) -> float:
        contact = 1.0 / (1.0 + exp(-(contraction - contact_strain) / contact_width))
        return r0 * (1.0 + alpha * (temperature_c - reference)) * (1.0 - drop * contact)

    return law


def creep_spectrum(p: StrainParams) -> list[tuple[float, float]]:
    """The (share, relaxation time) of every creep component with a share above zero."""
    parts = [(p.creep_fast_fraction, p.creep_fast_time_s), (p.creep_fraction, p.creep_time_s),
             (p.creep_slow_fraction, p.creep_slow_time_s)]
    return [(f, t) for f, t in parts if f > 0]


@dataclass
class BenchState:
    """Everything the nylon coil remembers between steps (so a run can continue from a preconditioned state).

    ``creep_strain`` holds one creep component's state per entry of :func:`creep_spectrum`.
    """

    temperature_c: float
    play: list[float]
    creep_strain: list[float]
    set_strain: float
    hottest_c: float
    drift: tuple[float, ...] | None = None
    core_c: float | None = None
    dose_j: float = 0.0

    def copy(self) -> BenchState:
        return replace(self, play=list(self.play), creep_strain=list(self.creep_strain))


class NylonDynamics:
    """The coil's step laws with the constants of one simulation precomputed (the bench's loop calls ``step`` and
    ``resistance`` every time step: what does not change along a run is looked up once here)."""

    def __init__(self, actuator: NylonActuator, dt_s: float) -> None:
        self.st, self.el = actuator.strain, actuator.electrical
        self.radii = play_radii(self.st).tolist()
        spectrum = creep_spectrum(self.st)
        self.creep_shares = [f for f, _ in spectrum]
        self.creep_rates = [dt_s / t for _, t in spectrum]
        self.creep_total = sum(self.creep_shares)
        self.creep_laws = list(zip(self.creep_rates, self.creep_shares))
        self.instant_share = 1 - self.creep_total  # the share of the strain that follows the temperature at once
        self.equilibrium = equilibrium_law(self.st)
        self.resistance_of = resistance_law(self.el)
        self.training_set_per_k = self.st.training_set_per_k

    def _strain(self, s: BenchState, eq: float) -> float:
        creep = 0.0
        for share, c in zip(self.creep_shares, s.creep_strain):
            creep += share * c
        return self.instant_share * eq + creep + s.set_strain

    def start(self, s: BenchState, gain: float) -> float:
        eq0 = self.equilibrium(play_update(s.play, self.radii, s.core_c if s.core_c is not None
                                           else s.temperature_c))
        return self._strain(s, gain * eq0)

    def resistance(self, s: BenchState, temperature_c: float, strain: float) -> float:
        return self.resistance_of(temperature_c, strain)

    def step(self, s: BenchState, temperature_c: float, previous_c: float, gain: float) -> float:
        if temperature_c > s.hottest_c:  # a fresh sample contracts for good the first time it gets this hot
            s.set_strain += self.training_set_per_k * (temperature_c - s.hottest_c)
            s.hottest_c = temperature_c
        radii = self.radii
        if radii:  # play_update, written out: the hysteretic temperature is the plays' mean
            play = s.play
            play_step(play, radii, temperature_c)
            temperature_c = sum(play) / len(radii)
        eq = gain * self.equilibrium(temperature_c)
        # each creep component relaxes toward the equilibrium; the strain is their weighted sum (``_strain``, the
        # same sum in the same order, folded into this one loop)
        creep = s.creep_strain
        crept = 0.0
        for j, (rate, share) in enumerate(self.creep_laws):
            c = creep[j]
            c += rate * (eq - c)
            creep[j] = c
            crept += share * c
        return self.instant_share * eq + crept + s.set_strain

    def compiled(self, s: BenchState) -> MaterialKernel | None:
        """These laws as the compiled loop's kernel (:mod:`pipeline.bench.compiled`), with ``s`` packed; None for a
        state of another coil's shape (its plays or creep components), which only the Python loop's laws read."""
        if len(s.play) != len(self.radii) or len(s.creep_strain) != len(self.creep_rates):
            return None
        w, tg = self.st.transition_width_k, self.st.glass_transition_c
        el = self.el
        header = [self.training_set_per_k, len(self.radii), len(self.creep_rates), w, tg,
                  w * softplus((self.st.reference_c - tg) / w), self.st.glassy_slope_per_k,
                  self.st.rubbery_slope_per_k, load_factor(self.st), self.st.reference_c, self.instant_share,
                  el.r0_ohm, el.alpha_per_k, el.reference_c, el.contact_strain, el.contact_width, el.contact_drop]
        assert len(header) == _HEADER
        constants = np.array([*header, *self.radii, *self.creep_rates, *self.creep_shares], dtype=float)
        packed = np.array([s.set_strain, s.hottest_c, *s.play, *s.creep_strain], dtype=float)
        plays = len(s.play)

        def unpack(m: np.ndarray) -> None:
            values = m.tolist()
            s.set_strain, s.hottest_c = values[0], values[1]
            s.play[:] = values[2:2 + plays]
            s.creep_strain[:] = values[2 + plays:]

        return MaterialKernel(_step_kernel, _resistance_kernel, packed, constants, unpack)


_HEADER = 17  # the constants before the radii, creep rates and shares (NylonDynamics.compiled)


def _step_kernel(m: np.ndarray, c: np.ndarray, temperature_c: float, previous_c: float, gain: float) -> float:
    """:meth:`NylonDynamics.step` over the packed state ``m`` (set strain, hottest, plays, creeps) and constants
    ``c``, for numba (the same operations in the same order)."""
    if temperature_c > m[1]:
        m[0] += c[0] * (temperature_c - m[1])
        m[1] = temperature_c
    plays, creeps = int(c[1]), int(c[2])
    if plays:
        total = 0.0
        for j in range(plays):
            z, r = m[2 + j], c[_HEADER + j]
            lower = temperature_c - r
            if z < lower:
                m[2 + j] = lower
            else:
                upper = temperature_c + r
                if z > upper:
                    m[2 + j] = upper
            total += m[2 + j]
        temperature_c = total / plays
    w, tg, at_reference = c[3], c[4], c[5]
    x = (temperature_c - tg) / w
    rubbery = w * (x + math.log1p(math.exp(-x)) if x > 0 else math.log1p(math.exp(x))) - at_reference
    eq = gain * ((c[6] * (temperature_c - c[9]) + c[7] * rubbery) * c[8])
    crept = 0.0
    for j in range(creeps):
        k = 2 + plays + j
        creep = m[k]
        creep += c[_HEADER + plays + j] * (eq - creep)
        m[k] = creep
        crept += c[_HEADER + plays + creeps + j] * creep
    return c[10] * eq + crept + m[0]


def _resistance_kernel(m: np.ndarray, c: np.ndarray, temperature_c: float, contraction: float) -> float:
    """:func:`resistance_law` over the constants ``c`` of :meth:`NylonDynamics.compiled`, for numba."""
    contact = 1.0 / (1.0 + math.exp(-(contraction - c[14]) / c[15]))
    return c[11] * (1.0 + c[12] * (temperature_c - c[13])) * (1.0 - c[16] * contact)


#: a specimen's parameters within its production batch: dotted name → (relative or absolute, std, source)
_BATCH_SOURCE = "assumption: batch-to-batch variation of commercial coated yarn and hand-coiled muscles"
BATCH: dict[str, tuple[str, float, str]] = {
    "thermal.mass_kg": ("relative", 0.03, "yarn linear density ±3 % (Shieldex tolerance)"),
    "thermal.area_m2": ("relative", 0.04, "coil pitch and exposed surface"),
    "thermal.h_natural_w_per_m2_k": ("relative", 0.04, "coil geometry changes the boundary layer"),
    "electrical.r0_ohm": ("relative", 0.06, "silver coating thickness"),
    "electrical.alpha_per_k": ("relative", 0.03, "coating purity"),
    "electrical.contact_strain": ("relative", 0.05, "coil pitch"),
    "strain.coil_length_mm": ("relative", 0.02, "coiling under load"),
    "strain.glass_transition_c": ("absolute", 1.5, "moisture content and crystallinity"),
    "strain.glassy_slope_per_k": ("relative", 0.05, _BATCH_SOURCE),
    "strain.rubbery_slope_per_k": ("relative", 0.05, "twist density: the stroke gain"),
    "strain.hysteresis_width_k": ("relative", 0.08, _BATCH_SOURCE),
    "strain.creep_fraction": ("relative", 0.10, _BATCH_SOURCE),
    "strain.creep_slow_fraction": ("relative", 0.10, _BATCH_SOURCE),
}

#: the quiet bench of earlier versions: for known-answer tests (``bench.profile: ideal``)
IDEAL: dict[str, Any] = {
    "thermal.core_fraction": 0.0,
    "variability.ambient_drift_k": 0.3, "variability.ambient_drift_time_s": 900.0,
    "variability.gain_jitter": 0.005, "variability.convection_jitter": 0.01, "variability.jitter_time_s": 300.0,
    "variability.air_current_jitter": 0.0,
    "ageing.dose_scale_j": 0.0,
    "strain.hysteresis_width_k": 12.0, "strain.creep_fast_fraction": 0.0, "strain.creep_fraction": 0.05,
    "strain.creep_time_s": 30.0, "strain.creep_slow_fraction": 0.0,
    "electrical.contact_strain": 0.05, "electrical.contact_drop": 0.35,
    "load.sway": False,
}


@dataclass(frozen=True)
class NylonActuator:
    """All parameters of the simulated twisted-coiled nylon actuator."""

    SOURCES: ClassVar[dict[str, str]] = {**_THERMAL_SOURCES, **_VARIABILITY_SOURCES, **_AGEING_SOURCES}
    BATCH: ClassVar[dict[str, tuple[str, float, str]]] = BATCH
    IDEAL: ClassVar[dict[str, Any]] = IDEAL
    thermal: ThermalParams = THERMAL
    strain: StrainParams = field(default_factory=StrainParams)
    electrical: ElectricalParams = field(default_factory=ElectricalParams)
    variability: VariabilityParams = VARIABILITY
    ageing: AgeingParams = AGEING
    load: LoadParams = field(default_factory=LoadParams)
    trained: bool = param(True, "bool", "paper: samples are trained by power cycling before tests")
    training_temperature_c: float = param(175.0, "°C", "hottest state reached while training (assumption)")

    @property
    def load_g(self) -> float:
        return self.strain.load_g

    @property
    def length_mm(self) -> float:
        return self.strain.coil_length_mm

    def rest_state(self, ambient_c: float | None = None, dose_j: float = 0.0) -> BenchState:
        """Long at rest at ``ambient_c``. A trained coil was last cooled from its training temperature, so its play
        operators sit on the descending branch (each ``radius`` above ambient): the state every use followed by a rest
        returns to, whatever the use was (a cooling to ambient leaves each play at ambient + its radius), so the
        bench's runs from rest start where a rig's runs after a rest start. A fresh sample, never heated, sits in the
        middle of its loops (the plays at ambient). The creep has settled at the state's equilibrium."""
        ambient = self.thermal.ambient_c if ambient_c is None else ambient_c
        radii = play_radii(self.strain)
        play = [ambient + float(r) for r in radii] if self.trained else [ambient] * len(radii)
        eq = equilibrium_strain(self.strain, sum(play) / len(play) if play else ambient)
        hottest = self.training_temperature_c if self.trained else ambient
        return BenchState(ambient, play, [eq] * len(creep_spectrum(self.strain)), 0.0, hottest,
                          core_c=ambient, dose_j=dose_j)

    def dynamics(self, dt_s: float) -> NylonDynamics:
        return NylonDynamics(self, dt_s)


MATERIAL = NylonActuator
