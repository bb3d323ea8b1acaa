"""The raw data contract: what one recording session folder holds, for the simulated bench and a real rig alike.

    data/raw/<material>/<session>/
        session.json      metadata (schema: :class:`SessionMeta`)
        power_log.csv     the power platform's log: t_s, set_power_w, voltage_v, current_a, resistance_ohm
        video.mp4         the camera's recording (or a Tracker export named in session.json)

``load_session`` validates a folder and raises :class:`ContractError` naming the file and what is wrong.
Documented for users in ``docs/data-contract.md``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import pandas as pd
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from pipeline.errors import PipelineError

SCHEMA_VERSION: Literal[1] = 1
METADATA_FILE = "session.json"
POWER_LOG_COLUMNS = ("t_s", "set_power_w", "voltage_v", "current_a", "resistance_ohm")


class ContractError(PipelineError):
    """A session folder does not follow the raw data contract."""


class Calibration(BaseModel):
    """Two image points (x, y in px) a known length apart, in the plane of the marker."""

    model_config = ConfigDict(extra="forbid")
    p1_px: tuple[float, float]
    p2_px: tuple[float, float]
    length_mm: float = Field(gt=0)

    @model_validator(mode="after")
    def _distinct(self) -> Calibration:
        if self.distance_px < 1.0:
            raise ValueError("calibration points p1_px and p2_px must be at least 1 px apart")
        return self

    @property
    def distance_px(self) -> float:
        return float(np.hypot(self.p2_px[0] - self.p1_px[0], self.p2_px[1] - self.p1_px[1]))

    @property
    def mm_per_px(self) -> float:
        return self.length_mm / self.distance_px


class SessionMeta(BaseModel):
    """``session.json``: everything a measurement stage needs to know about a recording."""

    model_config = ConfigDict(extra="allow")
    schema_version: Literal[1] = SCHEMA_VERSION
    session: str = Field(min_length=1, pattern=r"^[A-Za-z0-9_.-]+$")
    material: str = Field(min_length=1, pattern=r"^[A-Za-z0-9_-]+$")
    load_g: float = Field(gt=0)
    source: Literal["bench", "rig"]
    fps: float = Field(gt=0, le=10000)
    frame_count: int | None = Field(default=None, ge=1)
    resolution_px: tuple[int, int] | None = None
    video: str | None = None
    tracker_export: str | None = None
    power_log: str = "power_log.csv"
    video_start_in_log_s: float | Literal["auto"] = 0.0  # "auto": estimated from the motion (track stage)
    calibration: Calibration | None = None
    marker_roi_px: tuple[int, int, int, int] | None = None
    contraction: Literal["up", "down"] = "up"
    protocol: dict = Field(default_factory=dict)
    seed: int | None = None

    @field_validator("video_start_in_log_s", mode="before")
    @classmethod
    def _seconds_or_auto(cls, value: object) -> object:
        if isinstance(value, str) and value != "auto":
            try:
                float(value)  # a number written as a string is read as before
            except ValueError:
                raise ValueError("must be the time of video frame 0 on the power log's clock in seconds, or "
                                 "\"auto\" to estimate it from the motion") from None
        return value

    @model_validator(mode="after")
    def _has_measurement(self) -> SessionMeta:
        if not self.video and not self.tracker_export:
            raise ValueError("needs 'video' or 'tracker_export' (the file holding the displacement measurement)")
        if self.video and (self.calibration is None or self.marker_roi_px is None):
            raise ValueError("a 'video' session needs 'calibration' and 'marker_roi_px' to be tracked")
        return self


@dataclass(frozen=True)
class Session:
    """A validated session folder."""

    folder: Path
    meta: SessionMeta
    power_log: pd.DataFrame

    @property
    def video_path(self) -> Path | None:
        return self.folder / self.meta.video if self.meta.video else None

    @property
    def tracker_path(self) -> Path | None:
        return self.folder / self.meta.tracker_export if self.meta.tracker_export else None


def read_metadata(folder: Path) -> SessionMeta:
    """Parse and validate ``session.json``."""
    path = folder / METADATA_FILE
    if not path.is_file():
        raise ContractError(f"{path}: missing; every session folder needs its metadata file")
    try:
        raw = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ContractError(f"{path}: not valid JSON ({exc})") from exc
    try:
        return SessionMeta.model_validate(raw)
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in e['loc']) or '(top level)'} = {e.get('input')!r}: {e['msg']}"
            for e in exc.errors())
        raise ContractError(f"{path}: {problems}") from exc


def read_power_log(path: Path) -> pd.DataFrame:
    """Read and validate a power log (CSV with the columns of ``POWER_LOG_COLUMNS``)."""
    if not path.is_file():
        raise ContractError(f"{path}: missing power log")
    try:
        # read as text so that a word in a number field is reported as written, not as NaN
        log = pd.read_csv(path, dtype=str, keep_default_na=False)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise ContractError(f"{path}: not a readable CSV table ({exc})") from exc
    missing = [c for c in POWER_LOG_COLUMNS if c not in log.columns]
    if missing:
        raise ContractError(f"{path}: missing columns {missing}; expected {list(POWER_LOG_COLUMNS)}, "
                            f"found {list(log.columns)}")
    for col in POWER_LOG_COLUMNS:
        values = pd.to_numeric(log[col].str.strip(), errors="coerce")
        bad = values.isna() | ~np.isfinite(values.to_numpy(dtype=float, na_value=np.nan))
        if bad.any():
            row = int(np.flatnonzero(bad.to_numpy())[0])
            raise ContractError(f"{path}: column '{col}' holds a non-numeric or non-finite value "
                                f"{log[col].iloc[row]!r} at data row {row + 1}")
        log[col] = values.astype(float)
    if len(log) < 2:
        raise ContractError(f"{path}: needs at least 2 rows, has {len(log)}")
    steps = np.diff(log["t_s"].to_numpy())
    if np.any(steps <= 0):
        row = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise ContractError(f"{path}: t_s must increase strictly; row {row + 1} has t_s = "
                            f"{log['t_s'].iloc[row]} after {log['t_s'].iloc[row - 1]}")
    if (log["set_power_w"] < 0).any():
        raise ContractError(f"{path}: set_power_w must not be negative")
    return log


def check_video(path: Path, meta: SessionMeta) -> int:
    """Check that the video opens and has frames; returns the container's frame count."""
    import cv2  # the contract can be read without OpenCV for Tracker-only sessions

    if not path.is_file():
        raise ContractError(f"{path}: missing video named in {METADATA_FILE}")
    if path.stat().st_size == 0:
        raise ContractError(f"{path}: the video file is empty")
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise ContractError(f"{path}: OpenCV cannot open this video (unknown or corrupt container)")
        ok, frame = cap.read()
        if not ok or frame is None:
            raise ContractError(f"{path}: the video has no decodable frame")
        if meta.resolution_px and tuple(meta.resolution_px) != (frame.shape[1], frame.shape[0]):
            raise ContractError(f"{path}: frames are {frame.shape[1]}×{frame.shape[0]} px but "
                                f"{METADATA_FILE} says {meta.resolution_px[0]}×{meta.resolution_px[1]}")
        return int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        cap.release()


def load_session(folder: str | Path, check_media: bool = True) -> Session:
    """Validate a session folder against the contract and return it (the folder is only read)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ContractError(f"{folder}: not a session folder")
    meta = read_metadata(folder)
    if meta.session != folder.name:
        raise ContractError(f"{folder / METADATA_FILE}: session = {meta.session!r} but the folder is "
                            f"named {folder.name!r}")
    log = read_power_log(folder / meta.power_log)
    session = Session(folder, meta, log)
    if check_media:
        if session.video_path is not None:
            check_video(session.video_path, meta)
        if session.tracker_path is not None and not session.tracker_path.is_file():
            raise ContractError(f"{session.tracker_path}: missing Tracker export named in {METADATA_FILE}")
    return session


def find_sessions(root: str | Path) -> list[Path]:
    """Session folders below ``root`` (``<material>/<session>/session.json``), sorted."""
    root = Path(root)
    return sorted(p.parent for p in root.glob(f"*/*/{METADATA_FILE}"))


def session_folders(material_folder: str | Path) -> list[Path]:
    """The session folders of one material (``<material_folder>/<session>/session.json``), sorted."""
    return sorted(p.parent for p in Path(material_folder).glob(f"*/{METADATA_FILE}"))
