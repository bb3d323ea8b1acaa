"""Characterizing the actuator on the bench: resistance during sample training (paper Fig. 1A), the strain vs
power loop and its hysteresis width (Fig. 1B), and the constant power / voltage / current comparison."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import pandas as pd

from pipeline.bench.materials.nylon import NylonActuator, equilibrium_strain, resistance_ohm
from pipeline.bench.protocols import Schedule
from pipeline.bench.simulate import BenchRun, simulate
from pipeline.bench.sources import ConstantCurrentSource, ConstantPowerSource, ConstantVoltageSource, Source


def step_means(run: BenchRun, schedule: Schedule, values: np.ndarray, tail: float = 0.1) -> np.ndarray:
    """Mean of ``values`` over the last ``tail`` fraction of every step: the settled response to each level."""
    ends = np.cumsum(schedule.durations_s)
    out = np.empty(len(ends))
    for k, (start, end) in enumerate(zip(ends - schedule.durations_s, ends)):
        sel = (run.t_s >= end - tail * (end - start)) & (run.t_s < end)
        out[k] = values[sel].mean()
    return out


@dataclass(frozen=True)
class Loop:
    """Settled displacement at each level of a 0 → max → 0 staircase, split into its two branches."""

    power_w: np.ndarray
    displacement_mm: np.ndarray
    branch: np.ndarray  # "heating" or "cooling"

    def frame(self) -> pd.DataFrame:
        return pd.DataFrame({"power_w": self.power_w, "displacement_mm": self.displacement_mm, "branch": self.branch})

    @classmethod
    def from_frame(cls, frame: pd.DataFrame) -> Loop:
        """The inverse of :meth:`frame` (e.g. from ``plots/nylon/characterize/fig1b_loop.csv``)."""
        return cls(frame.power_w.to_numpy(float), frame.displacement_mm.to_numpy(float), frame.branch.to_numpy(str))


def staircase_loop(run: BenchRun, schedule: Schedule, cycles: int) -> Loop:
    """The last of ``cycles`` repeated staircases (earlier ones settle the actuator's history)."""
    per_cycle = len(schedule.levels) // cycles
    levels = schedule.levels[-per_cycle:]
    disp = step_means(run, schedule, run.displacement_mm)[-per_cycle:]
    top = int(np.argmax(levels))
    branch = np.array(["heating"] * (top + 1) + ["cooling"] * (per_cycle - top - 1))
    # the cooling branch ends where the next heating one starts: include the peak in both
    power = np.concatenate([levels[: top + 1], levels[top:]])
    displacement = np.concatenate([disp[: top + 1], disp[top:]])
    branch = np.concatenate([branch[: top + 1], ["cooling"] * (per_cycle - top)])
    return Loop(power, displacement, branch)


def hysteresis_width_w(loop: Loop, samples: int = 400) -> float:
    """The widest power gap between heating and cooling branches at equal displacement (W).

    Each branch is inverted (displacement → power) by linear interpolation over the displacement range both
    branches cover; a branch that is not monotone is made so by a running maximum first.
    """
    def inverse(branch: str) -> tuple[np.ndarray, np.ndarray]:
        sel = loop.branch == branch
        p, d = loop.power_w[sel], loop.displacement_mm[sel]
        order = np.argsort(p)
        p, d = p[order], np.maximum.accumulate(d[order])
        return d, p

    d_up, p_up = inverse("heating")
    d_dn, p_dn = inverse("cooling")
    lo, hi = max(d_up.min(), d_dn.min()), min(d_up.max(), d_dn.max())
    if hi <= lo:
        return 0.0
    grid = np.linspace(lo, hi, samples)
    return float(np.max(np.interp(grid, d_up, p_up) - np.interp(grid, d_dn, p_dn)))


def compare_sources(actuator: NylonActuator, power_w: float, duration_s: float, dt_s: float,
                    seed: int) -> pd.DataFrame:
    """Temperature and delivered power under constant P, V and I chosen to deliver ``power_w`` at ambient.

    The paper's argument, on the bench: constant power holds the temperature; constant current feeds back on
    the rising resistance; constant voltage overheats once the coils touch and the resistance drops.
    """
    r_cold = resistance_ohm(actuator.electrical, actuator.thermal.ambient_c,
                            equilibrium_strain(actuator.strain, actuator.thermal.ambient_c))
    quiet = dataclasses.replace(actuator, variability=dataclasses.replace(
        actuator.variability, ambient_drift_k=0.0, gain_jitter=0.0, convection_jitter=0.0))
    cases: dict[str, tuple[Source, float]] = {
             "constant power": (ConstantPowerSource(), power_w),
             "constant voltage": (ConstantVoltageSource(), float(np.sqrt(power_w * r_cold))),
             "constant current": (ConstantCurrentSource(), float(np.sqrt(power_w / r_cold)))}
    rows = []
    for label, (source, setpoint) in cases.items():
        sched = Schedule(np.array([setpoint]), np.array([duration_s]))
        run = simulate(quiet, sched, dt_s, np.random.default_rng(seed), source=source)
        rows.append(pd.DataFrame({"source": label, "t_s": run.t_s, "temperature_c": run.temperature_c,
                                  "power_w": run.power_w, "resistance_ohm": run.resistance_ohm}))
    return pd.concat(rows, ignore_index=True)
