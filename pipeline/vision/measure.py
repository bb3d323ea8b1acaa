"""Turning one session's recording into a track table: video tracking or Tracker import, same schema.

Track table (one row per frame): ``frame`` (int), ``t_s`` (video clock, ``frame / fps``), ``x_px``/``y_px``
(template origin, sub-pixel; NaN when lost or imported), ``displacement_mm`` (contraction positive, relative to
frame 0), ``score`` (NCC peak), ``flag`` (``ok``, ``reacquired``, ``lost``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np
import pandas as pd

from pipeline.config import TrackSection
from pipeline.contract import ContractError, Session
from pipeline.vision.tracker_import import tracker_to_track
from pipeline.vision.tracking import LOST, REACQUIRED, MarkerTracker

TRACK_COLUMNS = ("frame", "t_s", "x_px", "y_px", "displacement_mm", "score", "flag")


@dataclass
class TrackSummary:
    session: str
    method: str
    frames: int
    lost: int
    reacquired: int
    mm_per_px: float | None
    container_frames: int | None = None
    warnings: list[str] = field(default_factory=list)

    @property
    def lost_fraction(self) -> float:
        return self.lost / self.frames if self.frames else 1.0


def _gray(frame: np.ndarray) -> np.ndarray:
    return frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)


def track_video(session: Session, settings: TrackSection,
                progress: Callable[[int], None] | None = None) -> tuple[pd.DataFrame, TrackSummary]:
    """Track the marker through every decodable frame of the session's video."""
    meta, path = session.meta, session.video_path
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise ContractError(f"{path}: OpenCV cannot open this video")
    container = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    xs: list[float] = []
    ys: list[float] = []
    scores: list[float] = []
    flags: list[str] = []
    try:
        ok, frame = cap.read()
        if not ok:
            raise ContractError(f"{path}: the video has no decodable frame")
        if meta.marker_roi_px is None or meta.calibration is None:  # the contract requires both for a video
            raise ContractError(f"{session.folder / 'session.json'}: a video session needs marker_roi_px and "
                                "calibration")
        mm_per_px = meta.calibration.mm_per_px
        try:
            tracker = MarkerTracker(_gray(frame), meta.marker_roi_px, settings)
        except ValueError as exc:
            raise ContractError(f"{session.folder / 'session.json'}: {exc}") from None
        while ok:
            m = tracker.locate(_gray(frame))
            xs.append(m.x)
            ys.append(m.y)
            scores.append(m.score)
            flags.append(m.flag)
            if progress is not None and len(xs) % 2000 == 0:
                progress(2000)
            ok, frame = cap.read()
    finally:
        cap.release()
    n = len(xs)
    if progress is not None:
        progress(n % 2000)
    x, y, score, flag = np.asarray(xs), np.asarray(ys), np.asarray(scores), np.asarray(flags, dtype=str)
    sign = 1.0 if meta.contraction == "up" else -1.0  # image y grows downwards
    ref_y = y[0] if np.isfinite(y[0]) else np.nan
    table = pd.DataFrame({"frame": np.arange(n, dtype=np.int64), "t_s": np.arange(n) / meta.fps,
                          "x_px": x, "y_px": y, "displacement_mm": sign * (ref_y - y) * mm_per_px,
                          "score": score, "flag": flag})
    summary = TrackSummary(meta.session, "video", n, int((flag == LOST).sum()), int((flag == REACQUIRED).sum()),
                           mm_per_px, container)
    if container and container != n:
        summary.warnings.append(f"container reports {container} frames but {n} decoded")
    if meta.frame_count and meta.frame_count != n:
        summary.warnings.append(f"session.json announces {meta.frame_count} frames but {n} decoded")
    return table, summary


def measure_session(session: Session, settings: TrackSection, prefer: Literal["video", "tracker"] = "video",
                    progress: Callable[[int], None] | None = None) -> tuple[pd.DataFrame, TrackSummary]:
    """The session's track table, from its video or its Tracker export (``prefer`` decides when it has both)."""
    export = session.tracker_path
    if export is None or (prefer == "video" and session.video_path is not None):
        return track_video(session, settings, progress)
    extra = session.meta.model_extra or {}
    table = tracker_to_track(export, session.meta.fps, extra.get("tracker_units", "mm"),
                             extra.get("tracker_axis", "y"), float(extra.get("tracker_sign", 1.0)),
                             extra.get("tracker_columns"))
    if progress is not None:
        progress(len(table))
    lost = int((table.flag == LOST).sum())
    return table, TrackSummary(session.meta.session, "tracker", len(table), lost, 0, None)
