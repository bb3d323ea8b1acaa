"""The play (backlash) operator, the building block of Prandtl–Ishlinskii hysteresis: shared by the bench's nylon
coil and the evaluation's identified model, which are otherwise independent (the model must not know the bench's
laws, but the elementary operator is the textbook one)."""

from __future__ import annotations

from collections.abc import Sequence


def play_step(states: list[float], radii: Sequence[float], value: float) -> None:
    """Advance play operators of ``radii`` in place to the input ``value``: each output stays put until the input
    is more than its radius away, then follows it at that distance."""
    for j, r in enumerate(radii):
        z = states[j]
        if z < value - r:
            z = value - r
        elif z > value + r:
            z = value + r
        states[j] = z
