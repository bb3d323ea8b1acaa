"""Characterizing the actuator on the bench: resistance during sample training (paper Fig. 1A), the strain vs
power loop and its hysteresis width (Fig. 1B), and the constant power / voltage / current comparison."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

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
    calm = quiet(actuator)
    cases: dict[str, tuple[Source, float]] = {
             "constant power": (ConstantPowerSource(), power_w),
             "constant voltage": (ConstantVoltageSource(), float(np.sqrt(power_w * r_cold))),
             "constant current": (ConstantCurrentSource(), float(np.sqrt(power_w / r_cold)))}
    rows = []
    for label, (source, setpoint) in cases.items():
        sched = Schedule(np.array([setpoint]), np.array([duration_s]))
        run = simulate(calm, sched, dt_s, np.random.default_rng(seed), source=source)
        rows.append(pd.DataFrame({"source": label, "t_s": run.t_s, "temperature_c": run.temperature_c,
                                  "power_w": run.power_w, "resistance_ohm": run.resistance_ohm}))
    return pd.concat(rows, ignore_index=True)


def source_runaway(actuator: NylonActuator, power_w: float, duration_s: float, dt_s: float,
                   seed: int) -> dict[str, Any]:
    """Constant P, V and I set to deliver ``power_w`` at ambient: each source's hottest temperature, and whether
    constant voltage ran away past the material's damage temperature where constant power held below it (the
    paper's reason for driving at constant power)."""
    table = compare_sources(actuator, power_w, duration_s, dt_s, seed)
    hottest = {str(k): float(v) for k, v in table.groupby("source", sort=False).temperature_c.max().items()}
    limit = actuator.thermal.damage_c
    return {"power_w": power_w, "hottest_c": {k: round(v, 2) for k, v in hottest.items()}, "damage_c": limit,
            "cv_runaway": bool(hottest["constant voltage"] > limit >= hottest["constant power"])}


def rise_then_fall(run: BenchRun, schedule: Schedule) -> dict[str, Any]:
    """Fig. 1A's signature in the highest step of the sample training: the resistance first rises (Joule heating
    of the silver) and then falls (the coils touch and short the path)."""
    k = int(np.argmax(schedule.levels))
    start, end = schedule.starts_s[k], schedule.starts_s[k] + schedule.durations_s[k]
    sel = (run.t_s >= start) & (run.t_s < end)
    r = run.resistance_ohm[sel]
    peak = int(np.argmax(r))
    rise, fall = float(r[peak] - r[0]), float(r[peak] - r[-1])
    return {"step_w": float(schedule.levels[k]), "rise_ohm": round(rise, 3), "fall_ohm": round(fall, 3),
            "rise_then_fall": bool(rise > 0.2 and fall > 0.2 and 0 < peak < len(r) - 1)}


def quiet(actuator: Any) -> Any:
    """The actuator without its random drifts (for a clean reference curve)."""
    return dataclasses.replace(actuator, variability=dataclasses.replace(
        actuator.variability, ambient_drift_k=0.0, gain_jitter=0.0, convection_jitter=0.0, air_current_jitter=0.0))


def settled_displacement(actuator: Any, power_w: float, hold_s: float, dt_s: float, before_w: float | None = None,
                         before_s: float = 0.0) -> float:
    """The noiseless displacement (mm, from rest) after holding ``power_w`` for ``hold_s`` (optionally after
    ``before_w`` for ``before_s``)."""
    levels = [power_w] if before_w is None else [before_w, power_w]
    durations = [hold_s] if before_w is None else [before_s, hold_s]
    run = simulate(quiet(actuator), Schedule(np.array(levels), np.array(durations)), dt_s, np.random.default_rng(0))
    return float(run.displacement_mm[-1] - run.displacement_mm[0])


def repeat_spread(actuator: Any, move_mm: float, p_from_w: float, p_max_w: float, precondition_s: float,
                  dwell_s: float, runs: int, dt_s: float, seed: int) -> dict[str, float]:
    """Five repeats of a ``move_mm`` heating move, each from rest through the same preconditioning with its own
    noise: the run-to-run spread (RMS over the move of the std across runs, the evaluation's ``spread``) over the
    move's size. The move's target power is found on the noiseless bench (bisection)."""
    start = settled_displacement(actuator, p_from_w, dwell_s, dt_s, p_from_w, precondition_s)
    lo, hi = p_from_w, p_max_w
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        gained = settled_displacement(actuator, mid, dwell_s, dt_s, p_from_w, precondition_s + dwell_s) - start
        lo, hi = (mid, hi) if gained < move_mm else (lo, mid)
    p_to = 0.5 * (lo + hi)
    schedule = Schedule(np.array([p_from_w, p_from_w, p_to]), np.array([precondition_s, dwell_s, dwell_s]))
    tail = []
    for r in range(runs):
        run = simulate(actuator, schedule, dt_s, np.random.default_rng([seed, r]))
        sel = run.t_s >= precondition_s + dwell_s
        tail.append(run.displacement_mm[sel] - run.displacement_mm[0])
    n = min(len(t) for t in tail)
    stack = np.array([t[:n] for t in tail])
    spread = float(np.sqrt(np.mean(stack.std(axis=0, ddof=1) ** 2)))
    moved = float(np.mean(stack[:, -1] - stack[:, 0]))
    return {"move_mm": round(moved, 4), "p_from_w": p_from_w, "p_to_w": round(p_to, 4), "spread_mm": round(spread, 5),
            "repeat_spread_fraction": round(spread / abs(moved), 5)}


def hold_jitter(actuator: Any, measure: Callable[[float, np.ndarray, int], np.ndarray], power_w: float,
                settle_s: float, hold_s: float, dt_s: float, seed: int) -> dict[str, float]:
    """The camera-measured jitter of a held position: settle at ``power_w``, measure ``hold_s`` of it with
    ``measure(rest_mm, displacement_mm, seed)`` (the rendered-and-tracked camera path, with the load's own motion),
    and take the RMS about a linear trend (slow drift is not jitter), in µm."""
    schedule = Schedule(np.array([power_w, power_w]), np.array([settle_s, hold_s]))
    run = simulate(actuator, schedule, dt_s, np.random.default_rng(seed))
    sel = run.t_s >= settle_s
    rest = float(run.displacement_mm[0])
    measured = measure(rest, run.displacement_mm[sel], seed + 1)
    truth = run.displacement_mm[sel] - rest
    t = np.arange(len(measured)) * dt_s
    good = np.isfinite(measured)

    def detrended_rms(x: np.ndarray) -> float:
        fit = np.polyval(np.polyfit(t[good], x[good], 1), t[good])
        return float(np.sqrt(np.mean((x[good] - fit) ** 2)))

    return {"power_w": power_w, "hold_s": hold_s, "hold_jitter_um": round(1000 * detrended_rms(measured), 2),
            "actuator_jitter_um": round(1000 * detrended_rms(truth), 2)}


def specimen_stroke_cv(material: str, build: Any, count: int, power_w: float, hold_s: float,
                       dt_s: float) -> dict[str, Any]:
    """The stroke (noiseless settled displacement at ``power_w``) of ``count`` specimens of the batch:
    ``build(specimen)`` gives each one's actuator. Their coefficient of variation, and the strokes."""
    strokes = [settled_displacement(build(k), power_w, hold_s, dt_s) for k in range(count)]
    return {"power_w": power_w, "strokes_mm": [round(s, 4) for s in strokes],
            "specimen_stroke_cv": round(float(np.std(strokes, ddof=1) / np.mean(strokes)), 5)}


def response_tau(actuator: Any, settings: Any, dt_s: float, levels_w: tuple[float, ...] = (0.0, 2.0, 1.0, 3.0, 0.5),
                 dwell_s: float = 40.0) -> dict[str, float]:
    """τ of the paper's exponential fitted (:mod:`pipeline.fit`, ``settings``: the denoise section) to the noiseless
    responses of a few steps: how fast the actuator moves."""
    from pipeline.fit import fit_segments, split_transitions

    schedule = Schedule(np.asarray(levels_w, float), np.full(len(levels_w), dwell_s))
    run = simulate(quiet(actuator), schedule, dt_s, np.random.default_rng(0))
    every = max(1, int(round(0.1 / dt_s)))  # the pipeline's 10 Hz clock
    segments = split_transitions(run.t_s[::every], run.setpoint[::every], run.displacement_mm[::every], "steps")
    taus = [r.tau for r in fit_segments(segments, settings) if r.status == "ok"]
    return {"median_s": round(float(np.median(taus)), 3), "min_s": round(float(np.min(taus)), 3),
            "max_s": round(float(np.max(taus)), 3), "fitted": len(taus)} if taus else {"median_s": float("nan")}
