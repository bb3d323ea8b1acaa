"""The hanging load's own motion: it swings as a pendulum and bounces on the actuator's spring.

What the camera sees is the load, not the actuator's rest length. Two lightly damped modes move it:

- the pendulum, at ω_p = √(g/L) for the thread length L, swinging sideways (x) and rising by L(1 − cos φ) at the
  ends of the swing; draughts push it (a random lateral force with a correlation time of a few seconds) and a fast
  contraction kicks it (the coil untwists as it contracts, and the weight turns and swings);
- the bounce, the weight on the actuator's spring at ω_b = √(k/m), along the actuator: when the rest length changes
  quickly the weight lags and rings, and vertical air currents keep it trembling.

Both are linear oscillators driven by piecewise-constant forcing, advanced exactly over each frame interval (a 2×2
matrix exponential, :func:`_propagator`), so the stiff bounce (tens of rad/s against a 33 ms step) stays stable and
accurate. The motion does not feed back into the actuator's heat balance or strain; it is computed after the
actuator's run and added to what the camera renders.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from pipeline.bench.params import param

G = 9.80665  # m/s²


@dataclass(frozen=True)
class LoadParams:
    """The weight's swing and bounce (set ``sway`` false, or the amplitudes to 0, for a still load)."""

    sway: bool = param(True, "bool", "the load hangs on a thread and swings (false: a rigidly guided load)")
    thread_length_mm: float = param(150.0, "mm", "assumption: crimp to weight centre on a bench-top rig; ω = √(g/L)")
    pendulum_damping: float = param(0.01, "1", "damping ratio of a weight swinging in air (lightly damped, Q ≈ 50)")
    draught_accel_mm_s2: float = param(6.0, "mm/s²", "lateral air-current forcing per unit mass (assumption: "
                                       "0.1 m/s draughts on a 2 cm² weight give ~1 mN, ~1 cm/s² on 100 g)")
    draught_time_s: float = param(3.0, "s", "correlation time of room air currents (a few seconds)")
    untwist_gain: float = param(0.015, "1", "lateral velocity kick per unit of contraction-speed change "
                                "(assumption: the coil's untwist turns the weight as it contracts)")
    bounce_hz: float = param(7.0, "Hz", "the weight on the coil's spring, √(k/m)/2π for k ≈ 200 N/m and 100 g")
    bounce_damping: float = param(0.05, "1", "damping ratio of the viscoelastic coil (assumption)")
    vertical_accel_mm_s2: float = param(8.0, "mm/s²", "vertical air-current forcing per unit mass (assumption: "
                                        "sets the held load's trembling, tens of µm at 30 fps)")


def _propagator(omega: float, zeta: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """For x'' + 2ζω x' + ω² x = u (u constant over dt): state [x, v] → A·state + B·u, exactly."""
    a = np.array([[0.0, 1.0], [-omega * omega, -2.0 * zeta * omega]])
    m = np.zeros((3, 3))
    m[:2, :2], m[1, 2] = a * dt, dt
    e = expm(m)
    return e[:2, :2], e[:2, 2]


def _ou(rng: np.random.Generator, n: int, dt: float, sigma: float, tau: float) -> np.ndarray:
    if sigma <= 0 or n == 0:
        return np.zeros(n)
    a = math.exp(-dt / tau)
    shocks = rng.standard_normal(n) * sigma * math.sqrt(1 - a * a)
    out = np.empty(n)
    x = rng.standard_normal() * sigma
    for k in range(n):
        x = a * x + shocks[k]
        out[k] = x
    return out


def _oscillate(a_mat: np.ndarray, b_vec: np.ndarray, forcing: np.ndarray, kicks: np.ndarray,
               state: tuple[float, float]) -> tuple[np.ndarray, tuple[float, float]]:
    x, v = state
    out = np.empty(len(forcing))
    a00, a01, a10, a11 = a_mat[0, 0], a_mat[0, 1], a_mat[1, 0], a_mat[1, 1]
    b0, b1 = b_vec
    for k in range(len(forcing)):
        v += kicks[k]
        x, v = a00 * x + a01 * v + b0 * forcing[k], a10 * x + a11 * v + b1 * forcing[k]
        out[k] = x
    return out, (x, v)


@dataclass(frozen=True)
class LoadMotion:
    """The load's offset from where the actuator's rest length puts it, per sample (mm; y is contraction-positive)."""

    x_mm: np.ndarray
    y_mm: np.ndarray


def load_motion(displacement_mm: np.ndarray, dt: float, p: LoadParams, rng: np.random.Generator) -> LoadMotion:
    """The swing and bounce of the load hanging from an actuator whose contraction follows ``displacement_mm``."""
    n = len(displacement_mm)
    if not p.sway or n == 0:
        return LoadMotion(np.zeros(n), np.zeros(n))
    length = p.thread_length_mm
    omega_p = math.sqrt(G * 1000.0 / length)
    speed = np.gradient(displacement_mm, dt) if n > 1 else np.zeros(n)
    kicks = p.untwist_gain * np.abs(np.diff(speed, prepend=speed[0]))  # a fast start or stop of the contraction
    kicks *= np.where(rng.random(n) < 0.5, -1.0, 1.0)  # which way the weight turns
    a_p, b_p = _propagator(omega_p, p.pendulum_damping, dt)
    lateral, _ = _oscillate(a_p, b_p, _ou(rng, n, dt, p.draught_accel_mm_s2, p.draught_time_s), kicks,
                            (0.0, rng.normal(0.0, 1.0)))
    phi = lateral / length
    rise = length * (1.0 - np.cos(phi))  # the weight rises at the ends of its swing
    omega_b = 2 * math.pi * p.bounce_hz
    a_b, b_b = _propagator(omega_b, p.bounce_damping, dt)
    # the bounce is the weight's lag behind the rest length: forced by the rest length's acceleration
    accel = np.gradient(speed, dt) if n > 2 else np.zeros(n)
    lag, _ = _oscillate(a_b, b_b, -accel + _ou(rng, n, dt, p.vertical_accel_mm_s2, 0.05), np.zeros(n), (0.0, 0.0))
    return LoadMotion(lateral, rise + lag)
