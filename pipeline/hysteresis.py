"""The play (backlash) operator, the building block of Prandtl–Ishlinskii hysteresis: shared by the bench's nylon
coil and the evaluation's identified model, which are otherwise independent (the model must not know the bench's
laws, but the elementary operator is the textbook one)."""

from __future__ import annotations

from collections.abc import Sequence


def play_step(states: list[float], radii: Sequence[float], value: float) -> None:
    """Advance play operators of ``radii`` in place to the input ``value``: each output stays put until the input
    is more than its radius away, then follows it at that distance."""
    # the bench calls this every time step: an output is written only when it moves, and the upper bound is formed
    # only when the lower one does not bind (the same values as clamping to [value − r, value + r])
    for j, (z, r) in enumerate(zip(states, radii)):
        lower = value - r
        if z < lower:
            states[j] = lower
        else:
            upper = value + r
            if z > upper:
                states[j] = upper
