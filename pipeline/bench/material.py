"""The material protocol: what the bench's one simulation loop needs from an actuator material.

A material is a frozen parameter record with the shared ``thermal`` and ``variability`` records
(:mod:`pipeline.bench.thermal`), its displacement scale and its load, and two behaviours: the state it rests in,
and the dynamics of one time step (strain and resistance from the temperature). The heat balance, the source, the
slow drifts and the bookkeeping are the loop's (:func:`pipeline.bench.simulate.simulate`), the same for every
material. A new material is one module in ``pipeline/bench/materials/`` (or any importable module named by
``bench.plugin``) that sets ``MATERIAL`` to its record class, plus its ``params.yaml: materials`` section.
"""

from __future__ import annotations

from typing import Any, ClassVar, Protocol

from pipeline.bench.load import LoadParams
from pipeline.bench.thermal import AgeingParams, ThermalParams, VariabilityParams


class MaterialState(Protocol):
    """What an actuator remembers between steps; the loop reads and writes the temperatures (surface and core:
    ``core_c`` None means the surface's), the energy dissipated so far (its age), and the drifts."""

    temperature_c: float
    core_c: float | None
    dose_j: float
    # the random processes' current values (ambient offset K, stroke-gain offset, convection offset, air currents): a
    # run that continues from this state continues them too, instead of jumping to a fresh draw at the boundary
    drift: tuple[float, ...] | None

    def copy(self) -> Any: ...


class Dynamics(Protocol):
    """One material's step laws for one simulation, with its constants precomputed."""

    def start(self, state: Any, gain: float) -> float:
        """The strain (contraction, positive = shorter) in force before the first step."""
        ...

    def resistance(self, state: Any, temperature_c: float, strain: float) -> float:
        """The element's electrical resistance (Ω) now."""
        ...

    def step(self, state: Any, temperature_c: float, previous_c: float, gain: float) -> float:
        """Advance the material's memory to the new (core) temperature; returns the new strain."""
        ...


class Material(Protocol):
    """An actuator material's parameters and behaviour (see the module docstring)."""

    SOURCES: ClassVar[dict[str, str]]

    @property
    def thermal(self) -> ThermalParams: ...

    @property
    def variability(self) -> VariabilityParams: ...

    @property
    def ageing(self) -> AgeingParams: ...

    @property
    def load(self) -> LoadParams:
        """How the hanging load swings and bounces (:mod:`pipeline.bench.load`)."""
        ...

    @property
    def load_g(self) -> float: ...

    @property
    def length_mm(self) -> float:
        """Displacement per unit strain: the actuator's active length."""
        ...

    def rest_state(self, ambient_c: float | None = None, dose_j: float = 0.0) -> Any:
        """The state at room temperature, unpowered, after ``dose_j`` of use (what a run starts from by default)."""
        ...

    def dynamics(self, dt_s: float) -> Dynamics: ...
