"""Recording a session on the simulated bench: the same files a real rig writes (see :mod:`pipeline.contract`).

The physics runs on the log clock; the camera starts a little after the power log (as a person pressing
record does) and its frames sample the load's position at their own times. Ground truth goes to a separate
folder that only tests and benchmarks read.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.bench.camera import CameraParams, write_video
from pipeline.bench.load import load_motion
from pipeline.bench.material import Material
from pipeline.bench.params import param
from pipeline.bench.protocols import Schedule
from pipeline.bench.simulate import simulate
from pipeline.contract import METADATA_FILE, SCHEMA_VERSION
from pipeline.io import atomic_dir, write_parquet

VIDEO_FILE = "video.mp4"
POWER_LOG_FILE = "power_log.csv"
TRUTH_FILE = "truth.parquet"


@dataclass(frozen=True)
class Instrument:
    """The power platform's log: its rate (``acquire.log_rate_hz``) and the read-back accuracy of V and I."""

    log_rate_hz: float
    relative_noise: float = param(5e-4, "1", "relative std of the V and I read-back (0.05 %, a bench supply's spec)")


@dataclass(frozen=True)
class SessionResult:
    name: str
    folder: Path
    frames: int
    video_bytes: int
    duration_s: float


@dataclass(frozen=True)
class Footage:
    """What the camera recorded: its ``session.json`` fields, and the ground truth of every frame."""

    fields: dict
    truth: pd.DataFrame
    frames: int
    video_bytes: int


def film(folder: Path, camera: CameraParams, actuator: Material, t_s: np.ndarray, displacement_mm: np.ndarray,
         video_start_s: float, end_s: float, cam_rng: np.random.Generator, load_rng: np.random.Generator,
         progress: Callable[[int], None] | None = None, truth_series: dict[str, np.ndarray] | None = None,
         dt_s: float | None = None) -> Footage:
    """Render the camera's video of a simulated displacement into ``folder``: frames at ``video_start_s + k/fps`` on
    the log clock up to ``end_s``, the hanging load's own motion added (:func:`load_motion`, on the ``t_s`` grid)."""
    dt = float(np.median(np.diff(t_s))) if dt_s is None else dt_s
    motion = load_motion(displacement_mm, dt, actuator.load, load_rng)
    n_frames = int(np.floor((end_s - video_start_s) * camera.fps))
    if n_frames < 2:
        raise ValueError(f"the camera ran {end_s - video_start_s:.2f} s: too short for a video")
    t_frames = video_start_s + np.arange(n_frames) / camera.fps
    displacement = np.interp(t_frames, t_s, displacement_mm)
    load_y = displacement + np.interp(t_frames, t_s, motion.y_mm)
    load_x = np.interp(t_frames, t_s, motion.x_mm)
    marker_y = camera.marker_y_px(load_y)
    apparent_x, apparent_y = camera.apparent_marker_px(load_x, load_y)
    info = write_video(folder / VIDEO_FILE, camera, marker_y, cam_rng, progress, marker_dx_px=load_x * camera.px_per_mm)
    (p1, p2) = camera.reference_points_px
    fields = {"fps": camera.fps, "frame_count": n_frames, "resolution_px": [camera.width_px, camera.height_px],
              "video": VIDEO_FILE,
              "calibration": {"p1_px": list(p1), "p2_px": list(p2), "length_mm": camera.reference_length_mm},
              "marker_roi_px": list(camera.marker_roi_px(float(apparent_y[0]), float(apparent_x[0])))}
    truth = pd.DataFrame({
        "frame": np.arange(n_frames), "t_video_s": t_frames - video_start_s, "t_log_s": t_frames,
        "displacement_mm": displacement, "load_y_mm": load_y, "load_x_mm": load_x,
        "marker_x_px": apparent_x, "marker_y_px": apparent_y,
        **{name: np.interp(t_frames, t_s, series) for name, series in (truth_series or {}).items()}})
    return Footage(fields, truth, info.frame_count, info.bytes)


def session_streams(seed: int) -> tuple[np.random.Generator, ...]:
    """A session's independent random streams from its seed: physics, camera, instrument, clock, load (in that
    order; a diagnosis that replays a session's physics draws the same first stream)."""
    return tuple(np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(5))


def record_session(name: str, material: str, actuator: Material, camera: CameraParams,
                   schedule: Schedule, protocol: dict, seed: int, raw_folder: Path, truth_folder: Path,
                   instrument: Instrument, progress: Callable[[int], None] | None = None,
                   start_dose_j: float = 0.0) -> SessionResult:
    """Simulate ``schedule`` and write one session folder (atomically) plus its ground truth.

    ``start_dose_j`` is the energy the specimen has dissipated before this session (its age).
    """
    phys_rng, cam_rng, inst_rng, clock_rng, load_rng = session_streams(seed)
    dt = 1.0 / camera.fps
    run = simulate(actuator, schedule, dt, phys_rng, start_dose_j=start_dose_j)
    video_start = float(np.round(clock_rng.uniform(0.5, 2.0), 4))

    t_log = np.arange(0.0, schedule.total_s, 1.0 / instrument.log_rate_hz)
    idx = np.clip(np.searchsorted(run.t_s, t_log), 0, len(run.t_s) - 1)

    def noisy(x: np.ndarray) -> np.ndarray:
        return x[idx] * (1.0 + instrument.relative_noise * inst_rng.standard_normal(len(idx)))

    volts, amps = noisy(run.voltage_v), noisy(run.current_a)
    log = pd.DataFrame({"t_s": t_log, "set_power_w": schedule.at(t_log), "voltage_v": volts,
                        "current_a": amps, "resistance_ohm": volts / amps})
    with atomic_dir(raw_folder) as tmp:
        log.to_csv(tmp / POWER_LOG_FILE, index=False, float_format="%.6g")
        footage = film(tmp, camera, actuator, run.t_s, run.displacement_mm, video_start, schedule.total_s - 0.5,
                       cam_rng, load_rng, progress, {"temperature_c": run.temperature_c, "power_w": run.power_w,
                                                     "resistance_ohm": run.resistance_ohm}, dt)
        cam = footage.fields
        meta = {
            "schema_version": SCHEMA_VERSION, "session": name, "material": material,
            "load_g": actuator.load_g, "source": "bench", "fps": cam["fps"], "frame_count": cam["frame_count"],
            "resolution_px": cam["resolution_px"], "video": cam["video"], "power_log": POWER_LOG_FILE,
            "video_start_in_log_s": video_start, "calibration": cam["calibration"],
            "marker_roi_px": cam["marker_roi_px"], "contraction": "up", "protocol": protocol, "seed": seed,
            "bench": {"camera": asdict(camera), "log_rate_hz": instrument.log_rate_hz},
        }
        (tmp / METADATA_FILE).write_text(json.dumps(meta, indent=2) + "\n")
    write_parquet(truth_folder / TRUTH_FILE, footage.truth)
    return SessionResult(name, raw_folder, footage.frames, footage.video_bytes, schedule.total_s)
