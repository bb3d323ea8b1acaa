"""Repeated runs on the bench: a desired trajectory, a commanded power, five runs, measured as the rig would.

Each run starts from the same documented initial state: from rest (ambient, unpowered) the actuator is held at
the target's ``p_before_w`` for ``precondition_s`` (several thermal time constants: settled), then at its
``p_from_w`` for one dwell, so that it arrives at the start on the same branch of its hysteresis as the recorded
transition did (for a validation target these are the two levels the recording applied before it). The desired
trajectory starts at the displacement that state reaches (the mean of the five runs' bench state, what a user
of the rig knows after calibration) and follows the τ-model's feasible trajectory to the target.
Every controller's power is then applied to the same five preconditioned states, each continuation with its own
noise and ambient drift, and the displacement is measured through the camera: a real video file rendered by the
bench (a rest frame, then the command window) and tracked by the pipeline's tracker, exactly as recordings are.
"""

from __future__ import annotations

import functools
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from pipeline.bench.camera import CameraParams, noise_bank, write_video
from pipeline.bench.material import Material
from pipeline.bench.protocols import Schedule
from pipeline.bench.simulate import simulate
from pipeline.config import TrackSection
from pipeline.vision.tracking import LOST, MarkerTracker


@dataclass(frozen=True)
class Target:
    """A desired move: from the state ``p_before_w`` then ``p_from_w`` leave, to ``df_mm``, over ``duration_s``.

    A validation target carries its recorded (denoised) shape, ``tau_s`` and ``delay_s``; a new target has none,
    and its shape comes from the τ-model.
    """

    name: str
    kind: str  # "validation" or "off-grid"
    p_before_w: float
    p_from_w: float
    df_mm: float
    duration_s: float
    tau_s: float | None = None
    delay_s: float | None = None

    @property
    def previous_move(self) -> str:
        if abs(self.p_from_w - self.p_before_w) < 1e-9:
            return "rest"
        return "heating" if self.p_from_w > self.p_before_w else "cooling"


@dataclass
class Preconditioned:
    states: list[Any]
    rest_mm: list[float]
    start_mm: list[float]  # displacement relative to rest at the end of preconditioning, per run


def precondition(actuator: Material, target: Target, runs: int, hold_s: float, dt: float,
                 seeds: list[np.random.SeedSequence]) -> Preconditioned:
    states, rest, start = [], [], []
    for seed in seeds[:runs]:
        schedule = Schedule(np.array([target.p_before_w, target.p_from_w]), np.array([hold_s, target.duration_s]))
        run = simulate(actuator, schedule, dt, np.random.default_rng(seed))
        states.append(run.final_state)
        rest.append(float(run.displacement_mm[0]))
        start.append(float(run.displacement_mm[-1] - run.displacement_mm[0]))
    return Preconditioned(states, rest, start)


def measure_camera(camera: CameraParams, rest_mm: float, displacement_mm: np.ndarray, seed: int,
                   tracker: TrackSection) -> np.ndarray:
    """Render a rest frame and the command window to a video file, track it; displacement relative to rest (mm).

    Frames where the marker is lost come back as NaN.
    """
    absolute = np.concatenate([[rest_mm], displacement_mm])
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "run.mp4"
        write_video(path, camera, camera.marker_y_px(absolute), np.random.default_rng(seed), bank=_bank(camera))
        cap = cv2.VideoCapture(str(path))
        ys = []
        ok, frame = cap.read()
        gray = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        trk = MarkerTracker(gray, camera.marker_roi_px(float(camera.marker_y_px(rest_mm))), tracker)
        while ok:
            m = trk.locate(gray)
            ys.append(np.nan if m.flag == LOST else m.y)
            ok, frame = cap.read()
            if ok:
                gray = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        cap.release()
    y = np.asarray(ys)
    return (y[0] - y[1:]) * mm_per_px(camera)  # contraction moves the load up: y decreases


@functools.lru_cache(maxsize=2)
def _bank(camera: CameraParams) -> tuple[np.ndarray, np.ndarray]:
    """One noise bank per camera and process: every run's video draws its own frames from it."""
    return noise_bank(camera, np.random.default_rng(0x5EED))


def mm_per_px(camera: CameraParams) -> float:
    """The calibration the tracking path uses: the reference's known length over its pixel distance."""
    (x1, y1), (x2, y2) = camera.reference_points_px
    return camera.reference_length_mm / float(np.hypot(x2 - x1, y2 - y1))


def child_seed(seed: np.random.SeedSequence, key: int) -> np.random.SeedSequence:
    """A child of ``seed`` that depends only on ``key``, unlike ``spawn`` (which counts earlier calls)."""
    return np.random.SeedSequence(seed.entropy, spawn_key=(*seed.spawn_key, key))


def run_power(actuator: Material, camera: CameraParams, pre: Preconditioned, power_w: float,
              duration_s: float, times: np.ndarray, seeds: list[np.random.SeedSequence], measure: str,
              tracker: TrackSection) -> np.ndarray:
    """(runs, len(times)) displacement after applying ``power_w`` to every preconditioned state.

    Run ``r`` draws its noise from ``seeds[r]`` alone, so every controller meets the same five realisations.
    """
    dt = 1.0 / camera.fps
    out = np.empty((len(pre.states), len(times)))
    for r, (state, seed) in enumerate(zip(pre.states, seeds)):
        phys, cam = child_seed(seed, 0), child_seed(seed, 1)
        run = simulate(actuator, Schedule(np.array([power_w]), np.array([duration_s + dt])), dt,
                       np.random.default_rng(phys), state=state.copy())
        frame_t = np.arange(int(duration_s * camera.fps) + 1) / camera.fps
        truth = np.interp(frame_t, run.t_s, run.displacement_mm)
        if measure == "camera":
            measured = measure_camera(camera, pre.rest_mm[r], truth, int(cam.generate_state(1)[0]), tracker)
        else:
            measured = truth - pre.rest_mm[r]
        good = np.isfinite(measured)
        out[r] = np.interp(times, frame_t[good], measured[good]) if good.sum() >= 2 else np.nan
    return out



def trajectory_metrics(desired: np.ndarray, runs: np.ndarray) -> dict[str, float]:
    """Errors of one controller on one target: desired (points,) vs runs (runs, points)."""
    mean = runs.mean(axis=0)
    return {"rmse_mm": float(np.sqrt(np.mean((mean - desired) ** 2))),
            "spread_mm": float(np.sqrt(np.mean(runs.std(axis=0, ddof=1) ** 2))),
            "final_error_mm": float(abs(mean[-1] - desired[-1]))}


def aggregate(desired: list[np.ndarray], runs: list[np.ndarray]) -> dict[str, float]:
    """RMS over all targets and points: rmse (desired vs mean of runs), spread (std across runs), their ratio."""
    err = np.concatenate([(r.mean(axis=0) - d) for d, r in zip(desired, runs)])
    spread = np.concatenate([r.std(axis=0, ddof=1) for r in runs])
    finals = [abs(r.mean(axis=0)[-1] - d[-1]) for d, r in zip(desired, runs)]
    rmse, spr = float(np.sqrt(np.mean(err**2))), float(np.sqrt(np.mean(spread**2)))
    return {"rmse_mm": rmse, "spread_mm": spr, "ratio": rmse / spr if spr > 0 else float("inf"),
            "final_error_mm": float(np.mean(finals))}
