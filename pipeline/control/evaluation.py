"""Repeated runs on the bench: desired moves stated as a user states them, every controller's power applied to the
same preconditioned states with the same noise, measured as the rig would measure them.

A target is a move from a documented state: from rest (ambient, unpowered) the actuator is held at ``p_before_w``
for ``precondition_s`` (several thermal time constants: settled), then at ``p_from_w`` for the move's duration, so
it arrives at the start on a known branch of its hysteresis. The camera then measures where the load is (the mean
of the five repeats' readings: what a user who calibrated the rig knows), and the desired trajectory is the
τ-model's feasible one from there to the target, planned by the runner's own planner
(:func:`pipeline.runner.planning.make_plan`), which also asks each controller for its power, with the power history
the runner knows. Every controller's power is applied to the same five states with the same noise seeds (paired
runs). A request the runner refuses leaves the actuator at ``p_from_w`` and counts against that controller alone.

Every run, the preconditioning included, is executed by the runner's executor on its sim driver (the virtual rig,
:mod:`pipeline.control.virtual_rig`): the evaluation scores what the runner does, and never calls the simulator
itself. The replay from the same states is the one thing a real rig cannot do (a snapshot of the driver).

Measurement: ``camera`` renders every run to a video and tracks it, exactly as recordings are; ``model`` (the
default, for speed) takes the bench's output through the camera's *measured* error model (:class:`CameraErrorModel`,
identified from rendered and tracked calibration runs), and a subset of targets is measured both ways to check the
two agree. The oracle, the constant power that minimizes the error over the same five states, is found on the
bench's direct output: the floor no constant-power open-loop controller can beat.
"""

from __future__ import annotations

import functools
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from scipy.optimize import minimize_scalar

from pipeline.bench.camera import CameraParams, marker_speed, noise_bank, write_video
from pipeline.bench.load import LoadParams, load_motion
from pipeline.config import TrackSection
from pipeline.control.statistics import rms
from pipeline.control.virtual_rig import VirtualRig, holds
from pipeline.runner import Bundle, Resistance, Step
from pipeline.runner.drivers import SimSnapshot
from pipeline.runner.planning import asked_again as reasked
from pipeline.runner.planning import fall_back
from pipeline.vision.tracking import LOST, MarkerTracker


@dataclass(frozen=True)
class Target:
    """A desired move: from the state ``p_before_w`` then ``p_from_w`` leave, to ``df_mm``, over ``duration_s``."""

    name: str
    kind: str  # "validation" (a held-out move) or "off-grid" (between the trained power levels)
    seed: int  # the target draw it belongs to
    p_before_w: float
    p_from_w: float
    df_mm: float
    duration_s: float

    @property
    def previous_move(self) -> str:
        if abs(self.p_from_w - self.p_before_w) < 1e-9:
            return "rest"
        return "heating" if self.p_from_w > self.p_before_w else "cooling"

    def history(self, hold_s: float) -> tuple[tuple[float, float], ...]:
        """The power the runner applied before the command (from rest): what a model-based controller replays."""
        return ((self.p_before_w, hold_s), (self.p_from_w, self.duration_s))


def child_seed(seed: np.random.SeedSequence, key: int) -> np.random.SeedSequence:
    """A child of ``seed`` that depends only on ``key``, unlike ``spawn`` (which counts earlier calls)."""
    return np.random.SeedSequence(seed.entropy, spawn_key=(*seed.spawn_key, key))


def seed_int(seed: np.random.SeedSequence) -> int:
    return int(seed.generate_state(1)[0])


# ---------------------------------------------------------------------------------------------------- camera

@dataclass(frozen=True)
class CameraErrorModel:
    """The tracked displacement's error against the truth: a scale error plus AR(1) noise.

    ``measured = (1 + scale)·true + n``, ``n_k = ρ·n_{k−1} + σ·sqrt(1 − ρ²)·ε_k`` per frame (a stationary process of
    std σ). Identified from rendered and tracked runs (:func:`identify_camera_error`).
    """

    scale: float
    sigma_mm: float
    rho: float

    def measure(self, true_mm: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        n = len(true_mm)
        shocks = rng.standard_normal(n) * self.sigma_mm * np.sqrt(max(1.0 - self.rho**2, 0.0))
        noise = np.empty(n)
        level = rng.standard_normal() * self.sigma_mm
        for k in range(n):
            level = self.rho * level + shocks[k]
            noise[k] = level
        return (1.0 + self.scale) * np.asarray(true_mm) + noise

    def summary(self) -> dict:
        return {"scale": round(self.scale, 6), "sigma_um": round(self.sigma_mm * 1000, 3), "rho": round(self.rho, 4)}


@functools.lru_cache(maxsize=2)
def _bank(camera: CameraParams) -> tuple[np.ndarray, np.ndarray]:
    """One noise bank per camera and process: every run's video draws its own frames from it."""
    return noise_bank(camera, np.random.default_rng(0x5EED))


def mm_per_px(camera: CameraParams) -> float:
    """The calibration the tracking path uses: the reference's known length over its pixel distance."""
    (x1, y1), (x2, y2) = camera.reference_points_px
    return camera.reference_length_mm / float(np.hypot(x2 - x1, y2 - y1))


def camera_track(camera: CameraParams, rest_mm: float, displacement_mm: np.ndarray, seed: int,
                 tracker: TrackSection, load: LoadParams | None = None) -> np.ndarray:
    """Render a rest frame and then ``displacement_mm`` (the actuator's, absolute, per frame) to a video file, with
    the hanging load's swing and bounce (``load``), and track it; the displacement relative to rest per frame (mm),
    NaN where the marker is lost."""
    rng = np.random.default_rng(seed)
    # the rest frame was taken long before (the load still); the run's frames carry the load's own motion
    motion = load_motion(np.asarray(displacement_mm, float), 1.0 / camera.fps, load, rng) if load is not None \
        else None
    y = np.concatenate([[rest_mm], displacement_mm + (motion.y_mm if motion is not None else 0.0)])
    dx = np.concatenate([[0.0], motion.x_mm]) * camera.px_per_mm if motion is not None else None
    x0, y0 = camera.apparent_marker_px(0.0, y[0])
    rows_px = camera.marker_y_px(y)
    # the rest still and the run are two takes: the jump between them is no motion and blurs neither
    sideways = dx if dx is not None else np.zeros(len(y))
    speed = np.concatenate([[0.0], marker_speed(rows_px[1:], sideways[1:], camera.fps)])
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "run.mp4"
        write_video(path, camera, rows_px, rng, bank=_bank(camera), marker_dx_px=dx, speed_px_s=speed)
        cap = cv2.VideoCapture(str(path))
        ys = []
        ok, frame = cap.read()
        gray = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        trk = MarkerTracker(gray, camera.marker_roi_px(float(y0), float(x0)), tracker)
        while ok:
            m = trk.locate(gray)
            ys.append(np.nan if m.flag == LOST else m.y)
            ok, frame = cap.read()
            if ok:
                gray = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        cap.release()
    rows = np.asarray(ys)
    return (rows[0] - rows[1:]) * mm_per_px(camera)  # contraction moves the load up: y decreases


def identify_camera_error(rig: VirtualRig, tracker: TrackSection, powers_w: Sequence[float], seed: int,
                          step_s: float = 15.0) -> CameraErrorModel:
    """Record a calibration run on the virtual rig (rest, then a staircase over ``powers_w``), render and track it
    with the load's own motion, compare with the actuator's truth, and fit the scale error (least squares of the
    error on the truth) and the residual's std and lag-1 autocorrelation: everything between the actuator and the
    number the camera reports."""
    actuator, camera = rig.driver.actuator, rig.driver.camera
    run = rig.run(rig.at_rest(), holds(powers_w, [step_s] * len(powers_w)), physics=np.random.SeedSequence(seed))
    true = run.displacement_mm
    measured = camera_track(camera, run.rest_mm, true + run.rest_mm, seed + 1, tracker, actuator.load)
    good = np.isfinite(measured)
    err, x = measured[good] - true[good], true[good]
    scale = float(x @ err / (x @ x)) if x @ x > 0 else 0.0
    resid = err - scale * x
    sigma = float(np.std(resid))
    rho = float(np.corrcoef(resid[:-1], resid[1:])[0, 1]) if sigma > 0 and len(resid) > 2 else 0.0
    return CameraErrorModel(scale, sigma, float(np.clip(rho, 0.0, 0.999)))


# ---------------------------------------------------------------------------------------------------- runs

@dataclass
class Preconditioned:
    states: list[SimSnapshot]  # the virtual rig at the end of each run's preconditioning
    rest_mm: list[float]
    start_mm: list[float]  # true displacement relative to rest at the end of preconditioning, per run
    measured_start_mm: list[float]  # what the camera reads there
    resistance_ohm: list[tuple[float, float, float]]  # what the supply reads per run: before the move, before the
    #   previous command, at rest (the runner's Resistance)


def measured_still(camera: CameraErrorModel | None, true_mm: float, seed: np.random.SeedSequence) -> float:
    """What a user reads for a still load at ``true_mm``: half a second of frames through the camera's error model,
    averaged (the truth without one)."""
    if camera is None:
        return true_mm
    return float(camera.measure(np.full(15, true_mm), np.random.default_rng(seed)).mean())


def precondition(rig: VirtualRig, target: Target, runs: int, hold_s: float, seeds: list[np.random.SeedSequence],
                 camera: CameraErrorModel | None = None, start_dose_j: float = 0.0) -> Preconditioned:
    """Bring the specimen ``runs`` times from rest (after ``start_dose_j`` of use: its age) to the target's
    documented start state on the virtual rig; ``camera`` (the error model) gives each run's measured start (else
    the true one)."""
    states, rest, start, measured, resistance = [], [], [], [], []
    rest_state = rig.at_rest(start_dose_j)
    for seed in seeds[:runs]:
        run = rig.run(rest_state, holds([target.p_before_w, target.p_from_w], [hold_s, target.duration_s]),
                      physics=child_seed(seed, 0), reads=child_seed(seed, 2), resistance=True)
        at_rest, before_previous = run.resistance_before_ohm
        resistance.append((run.resistance_end_ohm, before_previous, at_rest))
        states.append(run.end)
        rest.append(run.rest_mm)
        true = float(run.displacement_mm[-1])
        start.append(true)
        measured.append(measured_still(camera, true, child_seed(seed, 1)))
    return Preconditioned(states, rest, start, measured, resistance)


def asked_again(step: Step, power_model: Any, resistance: Resistance, applied: tuple[tuple[float, float], ...],
                bundle: Bundle) -> Step:
    """The runner's re-ask before a move (:func:`pipeline.runner.planning.asked_again`, a copy of ``step``), where a
    move the controller is then unsure of goes to its fallback (``on_uncertain``: blended or alone) or is refused: the
    runner would stop, so the power before it stays and the refusal counts against the controller."""
    asked = reasked(step, power_model, resistance, applied, bundle.max_power_w)
    if asked.power_std_w > bundle.manifest["max_std_w"]:
        why = f"move {step.index}: with the measured resistance the ensemble std is {asked.power_std_w:.3f} W " \
              "(members disagree)"
        if not fall_back(asked, power_model, bundle.max_power_w, bundle.on_uncertain, why):
            asked.refusals.append(why)
    return asked


def per_run_steps(step: Step, power_model: Any, pre: Preconditioned, bundle: Bundle) -> list[Step]:
    """The move as each run sends it. A controller that takes the measured resistance is asked again before every
    run with that run's own readings, as the runner asks before every move (planning once from the five runs' mean
    would hide the very state the input carries); any other controller's one plan serves all five runs."""
    if not getattr(power_model, "needs_resistance", False) or step.refusals or step.request is None:
        return [step] * len(pre.states)
    return [asked_again(step, power_model, Resistance(*reading), step.request.history, bundle)
            for reading in pre.resistance_ohm]


def true_runs(rig: VirtualRig, pre: Preconditioned, power_w: float | Sequence[float], duration_s: float,
              seeds: list[np.random.SeedSequence]) -> list[np.ndarray]:
    """The true displacement (relative to rest, per frame) of every run after the rig holds ``power_w`` (one power,
    or one per run) from the preconditioned states, run ``r`` with the physical noise of ``seeds[r]``."""
    frame_t = np.arange(int(duration_s / rig.dt + 1e-9) + 1) * rig.dt
    return [rig.run(state, holds([power], [duration_s]), physics=child_seed(seed, 0)).at(frame_t)
            for state, power, seed in zip(pre.states, run_powers(power_w, len(pre.states)), seeds)]


def run_powers(power_w: float | Sequence[float], runs: int) -> tuple[float, ...]:
    """One power per run: ``power_w`` itself, or the one power repeated."""
    if isinstance(power_w, (int, float, np.floating)):
        return (float(power_w),) * runs
    powers = tuple(float(p) for p in power_w)
    if len(powers) != runs:
        raise ValueError(f"{len(powers)} powers for {runs} runs")
    return powers


def run_power(rig: VirtualRig, pre: Preconditioned, power_w: float | Sequence[float], duration_s: float,
              times: np.ndarray, seeds: list[np.random.SeedSequence], measure: str, tracker: TrackSection,
              error_model: CameraErrorModel | None = None,
              truths: dict[tuple[tuple[float, ...], float], list[np.ndarray]] | None = None) -> np.ndarray:
    """(runs, len(times)) displacement (relative to rest) after the rig holds ``power_w`` (one power, or one per run)
    from every preconditioned state.

    ``measure``: ``direct`` (the bench's truth), ``model`` (the truth through ``error_model``) or ``camera``
    (rendered and tracked). Run ``r`` draws its noise from ``seeds[r]`` alone, so every controller meets the same
    realisations. ``truths`` ((per-run powers, duration) → :func:`true_runs`) keeps the runs of one ``pre`` and one set
    of ``seeds`` (one target's; never share it between targets): the oracle's search, the measured runs and the
    camera check apply the same powers to the same states with the same noise, and the bench's answer is the same
    each time, so it is run once.
    """
    if truths is None:
        truths = {}
    key = (run_powers(power_w, len(pre.states)), float(duration_s))
    if key not in truths:
        truths[key] = true_runs(rig, pre, key[0], duration_s, seeds)
    camera, load = rig.driver.camera, rig.driver.actuator.load
    out = np.empty((len(pre.states), len(times)))
    frame_t = np.arange(len(truths[key][0])) * rig.dt
    for r, (truth, seed) in enumerate(zip(truths[key], seeds)):
        cam = child_seed(seed, 1)
        if measure == "camera":
            measured = camera_track(camera, pre.rest_mm[r], truth + pre.rest_mm[r], seed_int(cam), tracker, load)
        elif measure == "model":
            assert error_model is not None
            measured = error_model.measure(truth, np.random.default_rng(cam))
        else:
            measured = truth
        good = np.isfinite(measured)
        out[r] = np.interp(times, frame_t[good], measured[good]) if good.sum() >= 2 else np.nan
    return out


def oracle_power(evaluate_error: Callable[[float], float], power_range_w: tuple[float, float],
                 tolerance_w: float, candidates: Sequence[float] = (), grid: int = 9) -> tuple[float, float]:
    """The constant power in the range minimizing ``evaluate_error``, and its error.

    A grid over the range (its ends included) and the ``candidates`` (the controllers' own powers, so the floor is
    never above what any of them reached) are evaluated; a bounded Brent search then refines within the grid cells
    around the best, since the error need not be unimodal over the whole range (a delayed response, a floor at an
    end of the range).
    """
    lo, hi = power_range_w
    points = sorted({*np.linspace(lo, hi, grid).tolist(), *(float(np.clip(c, lo, hi)) for c in candidates)})
    tried = [(evaluate_error(p), p) for p in points]
    error, power = min(tried)
    i = points.index(power)
    left, right = points[max(i - 1, 0)], points[min(i + 1, len(points) - 1)]
    if right - left > tolerance_w:
        found = minimize_scalar(evaluate_error, bounds=(left, right), method="bounded", options={"xatol": tolerance_w})
        if float(found.fun) < error:
            error, power = float(found.fun), float(found.x)
    return power, error


def trajectory_metrics(desired: np.ndarray, runs: np.ndarray) -> dict[str, float]:
    """Errors of one controller on one target: desired (points,) vs runs (runs, points)."""
    mean = runs.mean(axis=0)
    return {"rmse_mm": float(rms(mean - desired)),
            "spread_mm": float(np.sqrt(np.mean(runs.std(axis=0, ddof=1) ** 2))),
            "final_error_mm": float(abs(mean[-1] - desired[-1]))}


def aggregate(desired: list[np.ndarray], runs: list[np.ndarray]) -> dict[str, float]:
    """RMS over all targets and points: rmse (desired vs mean of runs), spread (std across runs), their ratio."""
    err = np.concatenate([(r.mean(axis=0) - d) for d, r in zip(desired, runs)])
    spread = np.concatenate([r.std(axis=0, ddof=1) for r in runs])
    finals = [abs(r.mean(axis=0)[-1] - d[-1]) for d, r in zip(desired, runs)]
    rmse, spr = float(rms(err)), float(rms(spread))
    return {"rmse_mm": rmse, "spread_mm": spr, "ratio": rmse / spr if spr > 0 else float("inf"),
            "final_error_mm": float(np.mean(finals))}
