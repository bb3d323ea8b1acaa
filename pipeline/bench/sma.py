"""Shape-memory-alloy kinetics: the Liang–Rogers cosine model with stress-shifted transformation temperatures.

Pure functions of temperature and stress, vectorized, used by the nitinol bench (one step at a time) and by its
calibration (whole measured cycles at once).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from pipeline.bench.params import param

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


def transformation_temperatures(p: TransformationParams, stress_mpa: float) -> tuple[float, float, float, float]:
    """(Mf, Ms, As, Af) at ``stress_mpa``: each rises by σ/C (Clausius–Clapeyron)."""
    dm, da = stress_mpa / p.c_martensite_mpa_per_k, stress_mpa / p.c_austenite_mpa_per_k
    return (p.martensite_finish_c + dm, p.martensite_start_c + dm, p.austenite_start_c + da,
            p.austenite_finish_c + da)


def recoverable_strain(p: TransformationParams, stress_mpa: float) -> float:
    """ε_L(σ) = ε_ref + k·ln(σ/σ_ref): more stress detwins more martensite."""
    return p.strain_ref + p.strain_log_slope * float(np.log(max(stress_mpa, 1e-3) / p.reference_stress_mpa))


def heating_fraction(temperature_c: ArrayLike, a_s: float, a_f: float) -> np.ndarray:
    """Martensite fraction on the major heating branch: 1 below As, 0 above Af, a half cosine between."""
    x = np.clip((np.asarray(temperature_c, float) - a_s) / (a_f - a_s), 0.0, 1.0)
    return 0.5 * (np.cos(np.pi * x) + 1.0)


def cooling_fraction(temperature_c: ArrayLike, m_f: float, m_s: float) -> np.ndarray:
    """Martensite fraction on the major cooling branch: 0 above Ms, 1 below Mf, a half cosine between."""
    x = np.clip((np.asarray(temperature_c, float) - m_f) / (m_s - m_f), 0.0, 1.0)
    return 0.5 * (np.cos(np.pi * x) + 1.0)


def _half_cosine(x: float) -> float:
    """The branches' shape at one temperature, with ``math`` (a step's scalar: numpy's per-call overhead is most
    of the wire's step time; the same values as the array functions above)."""
    x = 0.0 if x < 0.0 else 1.0 if x > 1.0 else x
    return 0.5 * (math.cos(math.pi * x) + 1.0)


@dataclass
class Transformation:
    """ξ with memory: which branch it is on and where that branch started (for minor loops).

    On heating ξ = ξ_r·ξ_h(T)/ξ_h(T_r); on cooling 1 − ξ = (1 − ξ_r)·(1 − ξ_c(T))/(1 − ξ_c(T_r)), where (T_r, ξ_r)
    is where the temperature last reversed: each branch is the major one rescaled through the reversal point, so ξ
    is continuous, stays in [0, 1], and moves only while the temperature moves the way of the branch.
    """

    xi: float
    heating: bool
    t_reversal_c: float
    xi_reversal: float

    def copy(self) -> Transformation:
        return Transformation(self.xi, self.heating, self.t_reversal_c, self.xi_reversal)

    def update(self, temperature_c: float, prev_c: float, temps: tuple[float, float, float, float]) -> float:
        m_f, m_s, a_s, a_f = temps
        if temperature_c == prev_c:
            return self.xi
        heating = temperature_c > prev_c
        if heating != self.heating:  # reversal: the new branch starts here
            self.heating, self.t_reversal_c, self.xi_reversal = heating, prev_c, self.xi
        if heating:
            ref = _half_cosine((self.t_reversal_c - a_s) / (a_f - a_s))
            new = self.xi_reversal * _half_cosine((temperature_c - a_s) / (a_f - a_s)) / ref if ref > 1e-12 else 0.0
            if new < 0.0:  # min(ξ, max(new, 0)) as comparisons (a step's cost): ξ only falls on heating
                new = 0.0
            if new < self.xi:
                self.xi = new
        else:
            ref = 1.0 - _half_cosine((self.t_reversal_c - m_f) / (m_s - m_f))
            rest = (1.0 - self.xi_reversal) * (1.0 - _half_cosine((temperature_c - m_f) / (m_s - m_f))) / ref \
                if ref > 1e-12 else 0.0
            new = 1.0 - rest
            if new > 1.0:  # max(ξ, min(1 − rest, 1)) as comparisons: ξ only rises on cooling
                new = 1.0
            if new > self.xi:
                self.xi = new
        return self.xi


def major_loop_strain(p: TransformationParams, stress_mpa: float, temperature_c: np.ndarray,
                      heating: np.ndarray) -> np.ndarray:
    """Strain on the major loop (fully martensite → heat → fully austenite → cool), per sample."""
    m_f, m_s, a_s, a_f = transformation_temperatures(p, stress_mpa)
    xi = np.where(heating, heating_fraction(temperature_c, a_s, a_f), cooling_fraction(temperature_c, m_f, m_s))
    return recoverable_strain(p, stress_mpa) * xi
