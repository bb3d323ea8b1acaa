"""A toy third material, added the way a new material is added: this one module plus a ``params.yaml`` section.

A thermal bimorph strip: it bends (the load rises) in proportion to its temperature rise, with no hysteresis and
a constant resistance. It exists to prove that the bench, the recorder and the data stages need nothing else.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

from pipeline.bench.load import LoadParams
from pipeline.bench.params import documented, param
from pipeline.bench.thermal import AgeingParams, ThermalParams, VariabilityParams

THERMAL, _THERMAL = documented(
    ThermalParams, "thermal",
    mass_kg=(1.0e-4, "toy"), specific_heat_j_per_kg_k=(900.0, "toy"), area_m2=(5.0e-4, "toy"),
    h_base_w_per_m2_k=(10.0, "toy"), h_natural_w_per_m2_k=(20.0, "toy"), h_exponent=(0.25, "toy"),
    h_reference_dt_k=(50.0, "toy"), emissivity=(0.2, "toy"), ambient_c=(22.0, "toy"), damage_c=(300.0, "toy"),
    core_fraction=(0.0, "toy"), core_conductance_w_per_k=(0.0, "toy"), core_heating=(1.0, "toy"))
VARIABILITY, _VARIABILITY = documented(
    VariabilityParams, "variability",
    ambient_drift_k=(0.1, "toy"), ambient_drift_time_s=(900.0, "toy"), gain_jitter=(0.002, "toy"),
    convection_jitter=(0.005, "toy"), jitter_time_s=(300.0, "toy"), air_current_jitter=(0.0, "toy"),
    air_current_time_s=(3.0, "toy"))
AGEING, _AGEING = documented(AgeingParams, "ageing", stroke_loss=(0.0, "toy"), zero_creep=(0.0, "toy"),
                             dose_scale_j=(0.0, "toy: no ageing"))


@dataclass
class ToyState:
    temperature_c: float
    drift: tuple[float, ...] | None = None
    core_c: float | None = None
    dose_j: float = 0.0

    def copy(self) -> ToyState:
        return ToyState(self.temperature_c, self.drift, self.core_c, self.dose_j)


class ToyDynamics:
    def __init__(self, toy: ToyActuator) -> None:
        self.toy = toy

    def _strain(self, temperature_c: float, gain: float) -> float:
        return gain * self.toy.strain_per_k * (temperature_c - self.toy.thermal.ambient_c)

    def start(self, state: ToyState, gain: float) -> float:
        return self._strain(state.temperature_c, gain)

    def resistance(self, state: ToyState, temperature_c: float, strain: float) -> float:
        return self.toy.resistance_ohm

    def step(self, state: ToyState, temperature_c: float, previous_c: float, gain: float) -> float:
        return self._strain(temperature_c, gain)


@dataclass(frozen=True)
class ToyActuator:
    """A toy thermal bimorph strip"""

    SOURCES: ClassVar[dict[str, str]] = {**_THERMAL, **_VARIABILITY, **_AGEING}
    thermal: ThermalParams = THERMAL
    variability: VariabilityParams = VARIABILITY
    ageing: AgeingParams = AGEING
    load: LoadParams = field(default_factory=lambda: LoadParams(sway=False))
    strain_per_k: float = param(3.0e-4, "1/K", "toy")
    length_mm: float = param(50.0, "mm", "toy")
    resistance_ohm: float = param(10.0, "Ω", "toy")
    load_g: float = param(20.0, "g", "toy")

    def rest_state(self, ambient_c: float | None = None, dose_j: float = 0.0) -> ToyState:
        return ToyState(self.thermal.ambient_c if ambient_c is None else ambient_c, dose_j=dose_j)

    def dynamics(self, dt_s: float) -> ToyDynamics:
        return ToyDynamics(self)


MATERIAL = ToyActuator
