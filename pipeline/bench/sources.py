"""Electrical excitation: constant power (the paper's analog power platform), constant voltage, constant current.

A source turns its setpoint and the load's present resistance into the voltage and current it drives,
within its compliance limits. The default limits are those of the SE Power Platform SE.12.36.08 the paper
used (36 V, 8 A).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol


class Source(Protocol):
    """What the bench needs from a supply."""

    @property
    def unit(self) -> str:
        """The unit of the setpoint: "W", "V" or "A"."""
        ...

    def drive(self, setpoint: float, resistance_ohm: float, noise: float) -> tuple[float, float]:
        """Voltage (V) and current (A) delivered into ``resistance_ohm``; ``noise`` is a standard normal draw."""
        ...


@dataclass(frozen=True)
class ConstantPowerSource:
    """True analog constant power: V and I servoed so that V·I equals the setpoint, with a small ripple.

    The analog servo settles in well under a millisecond, far below the bench's time step, so it is modelled
    as exact apart from ripple; at the compliance limits it degrades to constant voltage or current.
    """

    ripple: float = 0.002  # relative std of delivered power
    v_max: float = 36.0
    i_max: float = 8.0
    #: a small sense current keeps the resistance measurable at 0 W (it dissipates well under 1 mW)
    sense_current_a: float = 0.005
    unit: str = "W"

    def drive(self, setpoint: float, resistance_ohm: float, noise: float) -> tuple[float, float]:
        # min/max written as comparisons: the bench calls this every time step, and the builtins' calls are most of
        # its cost (the same values: the compliance limits bind in the same cases)
        power = (setpoint if setpoint > 0.0 else 0.0) * (1.0 + self.ripple * noise)
        voltage = math.sqrt(power * resistance_ohm)
        if voltage > self.v_max:
            voltage = self.v_max
        limit = self.i_max * resistance_ohm
        if voltage > limit:
            voltage = limit
        floor = self.sense_current_a * resistance_ohm
        if voltage < floor:
            voltage = floor
        return voltage, voltage / resistance_ohm


@dataclass(frozen=True)
class ConstantVoltageSource:
    """Constant voltage: the delivered power V²/R rises when the resistance drops (coil contact)."""

    ripple: float = 0.001
    v_max: float = 36.0
    i_max: float = 8.0
    unit: str = "V"

    def drive(self, setpoint: float, resistance_ohm: float, noise: float) -> tuple[float, float]:
        voltage = min(max(0.0, setpoint) * (1.0 + self.ripple * noise), self.v_max, self.i_max * resistance_ohm)
        return voltage, voltage / resistance_ohm


@dataclass(frozen=True)
class ConstantCurrentSource:
    """Constant current: the delivered power I²R rises with the resistance (positive thermal feedback)."""

    ripple: float = 0.001
    v_max: float = 36.0
    i_max: float = 8.0
    unit: str = "A"

    def drive(self, setpoint: float, resistance_ohm: float, noise: float) -> tuple[float, float]:
        current = min(max(0.0, setpoint) * (1.0 + self.ripple * noise), self.i_max, self.v_max / resistance_ohm)
        return current * resistance_ohm, current
