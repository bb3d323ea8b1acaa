"""Fit the nitinol bench's transformation model to measured isobaric Flexinol cycles.

Each file holds one heat-then-cool cycle of strain vs temperature at a constant stress (``Temperature Strain
Stress``, one header line). All loads are fitted together by bounded least squares (``scipy.optimize.least_squares``):
the four zero-stress transformation temperatures, the two stress coefficients, and the recoverable strain's level
and slope in ln σ. The heating branch is every sample up to the hottest one, the cooling branch the rest.

    python -m pipeline.bench.calibrate_nitinol [data/reference/flexinol-isobaric]

prints the fitted values (the defaults of :class:`pipeline.bench.sma.TransformationParams`) and the RMS strain
error per load.
"""

from __future__ import annotations

import argparse
import dataclasses
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from pipeline.bench.sma import TransformationParams, major_loop_strain
from pipeline.paths import PACKAGE_ROOT

REFERENCE_DIR = PACKAGE_ROOT / "data" / "reference" / "flexinol-isobaric"
FITTED = ("martensite_finish_c", "martensite_start_c", "austenite_start_c", "austenite_finish_c",
          "c_martensite_mpa_per_k", "c_austenite_mpa_per_k", "strain_ref", "strain_log_slope")


@dataclass(frozen=True)
class Cycle:
    stress_mpa: float
    temperature_c: np.ndarray
    strain: np.ndarray
    heating: np.ndarray


def load_cycles(folder: str | Path = REFERENCE_DIR) -> list[Cycle]:
    """Every ``*MPa.txt`` cycle in ``folder``, in order of stress."""
    folder = Path(folder)
    files = sorted(folder.glob("*MPa.txt"), key=lambda f: float(re.findall(r"(\d+(?:\.\d+)?)MPa", f.name)[0]))
    if not files:
        raise FileNotFoundError(f"{folder}: no *MPa.txt isobaric cycles")
    cycles = []
    for f in files:
        data = np.loadtxt(f, skiprows=1)
        if data.ndim != 2 or data.shape[1] < 3:
            raise ValueError(f"{f}: expected the columns Temperature Strain Stress")
        t, e, s = data[:, 0], data[:, 1], data[:, 2]
        heating = np.arange(len(t)) <= int(np.argmax(t))
        cycles.append(Cycle(float(np.median(s)), t, e, heating))
    return cycles


def _with(values: np.ndarray, base: TransformationParams) -> TransformationParams:
    return dataclasses.replace(base, **dict(zip(FITTED, map(float, values))))


def rms_by_load(params: TransformationParams, cycles: list[Cycle]) -> dict[float, float]:
    """RMS strain error (fraction) of the model's major loop against each measured cycle."""
    return {c.stress_mpa: float(np.sqrt(np.mean((major_loop_strain(params, c.stress_mpa, c.temperature_c,
                                                                   c.heating) - c.strain) ** 2)))
            for c in cycles}


def calibrate(cycles: list[Cycle], start: TransformationParams | None = None) -> TransformationParams:
    """The transformation parameters that fit all cycles best (least squares on strain)."""
    base = start or TransformationParams()
    x0 = np.array([getattr(base, k) for k in FITTED])
    lower = np.array([0.0, 20.0, 20.0, 40.0, 2.0, 2.0, 0.01, -0.02])
    upper = np.array([80.0, 120.0, 120.0, 160.0, 30.0, 30.0, 0.10, 0.02])

    def residuals(x: np.ndarray) -> np.ndarray:
        p = _with(x, base)
        penalty = [max(0.0, p.martensite_finish_c + 1 - p.martensite_start_c),
                   max(0.0, p.austenite_start_c + 1 - p.austenite_finish_c)]
        return np.concatenate([major_loop_strain(p, c.stress_mpa, c.temperature_c, c.heating) - c.strain
                               for c in cycles] + [np.array(penalty)])

    fit = least_squares(residuals, np.clip(x0, lower, upper), bounds=(lower, upper), x_scale="jac")
    return _with(fit.x, base)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folder", nargs="?", default=str(REFERENCE_DIR))
    args = parser.parse_args(argv)
    cycles = load_cycles(args.folder)
    fitted = calibrate(cycles)
    for name in FITTED:
        print(f"{name:28s} {getattr(fitted, name):.5g}")
    for stress, rms in rms_by_load(fitted, cycles).items():
        print(f"RMS strain error at {stress:6.1f} MPa: {rms * 100:.3f} % strain")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
