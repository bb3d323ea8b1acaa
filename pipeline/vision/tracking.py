"""Marker tracking by normalized cross-correlation with sub-pixel peak refinement.

A fixed template, cut from the first frame, is matched (``cv2.matchTemplate``, ``TM_CCOEFF_NORMED``) inside a
search window around the position predicted from the last two frames; the correlation peak is refined to
sub-pixel precision by a parabolic or Gaussian fit through its neighbours in x and in y. The template is never
updated: an evolving template (Tracker's default) accumulates the sub-pixel error of every update and drifts,
while the load is a rigid body that only translates, so the first frame's appearance stays valid.

When the score in the window drops below the threshold the marker is searched for over the whole frame
(re-acquisition); a frame in which even that fails is flagged ``lost`` with no position, never invented.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

from pipeline.config import TrackSection

OK, REACQUIRED, LOST = "ok", "reacquired", "lost"


def refine_peak(left: float, centre: float, right: float, method: Literal["parabolic", "gaussian"]) -> float:
    """Sub-pixel offset (−0.5…0.5) of a peak from three samples around it."""
    if method == "gaussian" and min(left, centre, right) > 0:
        left, centre, right = math.log(left), math.log(centre), math.log(right)
    denom = left - 2.0 * centre + right
    if denom >= 0:  # not a maximum (flat or saturated): stay on the integer peak
        return 0.0
    return max(-0.5, min(0.5, 0.5 * (left - right) / denom))


@dataclass(frozen=True)
class Match:
    x: float  # template origin (top-left) in px, sub-pixel
    y: float
    score: float
    flag: str


class MarkerTracker:
    """Tracks one template through a sequence of grayscale frames."""

    def __init__(self, first_frame: np.ndarray, roi: tuple[int, int, int, int], settings: TrackSection) -> None:
        x, y, w, h = roi
        inset = settings.template_inset_px
        x, y, w, h = x + inset, y + inset, w - 2 * inset, h - 2 * inset
        fh, fw = first_frame.shape[:2]
        if w < 4 or h < 4 or x < 0 or y < 0 or x + w > fw or y + h > fh:
            raise ValueError(f"marker region {roi} (inset {inset} px) does not lie inside the {fw}×{fh} px frame")
        self.template = np.ascontiguousarray(first_frame[y:y + h, x:x + w])
        if float(self.template.std()) < 1.0:
            raise ValueError(f"marker region {roi} is featureless (no contrast to track)")
        self.settings = settings
        self.inset = inset
        self.shape = (fh, fw)
        self._last: tuple[float, float] | None = (float(x), float(y))
        self._previous: tuple[float, float] | None = None

    @property
    def template_size(self) -> tuple[int, int]:
        h, w = self.template.shape[:2]
        return w, h

    def _best(self, region: np.ndarray, ox: int, oy: int) -> tuple[float, float, float]:
        result = cv2.matchTemplate(region, self.template, cv2.TM_CCOEFF_NORMED)
        _, score, _, (px, py) = cv2.minMaxLoc(result)
        dx = refine_peak(result[py, px - 1], score, result[py, px + 1], self.settings.subpixel) \
            if 0 < px < result.shape[1] - 1 else 0.0
        dy = refine_peak(result[py - 1, px], score, result[py + 1, px], self.settings.subpixel) \
            if 0 < py < result.shape[0] - 1 else 0.0
        return ox + px + dx, oy + py + dy, float(score)

    def locate(self, frame: np.ndarray) -> Match:
        """Find the template in ``frame`` (grayscale uint8)."""
        fh, fw = self.shape
        tw, th = self.template_size
        if self._last is not None:
            lx, ly = self._last
            px, py = (2 * lx - self._previous[0], 2 * ly - self._previous[1]) if self._previous else (lx, ly)
            r = self.settings.search_px
            x0 = int(max(0, min(fw - tw, round(px) - r)))
            y0 = int(max(0, min(fh - th, round(py) - r)))
            x1, y1 = min(fw, x0 + tw + 2 * r), min(fh, y0 + th + 2 * r)
            x, y, score = self._best(frame[y0:y1, x0:x1], x0, y0)
            if score >= self.settings.min_score:
                return self._accept(x, y, score, OK)
        x, y, score = self._best(frame, 0, 0)  # re-acquire over the whole frame
        if score >= self.settings.min_score:
            return self._accept(x, y, score, REACQUIRED)
        self._last, self._previous = None, None  # no prediction while lost: search the whole frame next time
        return Match(math.nan, math.nan, score, LOST)

    def _accept(self, x: float, y: float, score: float, flag: str) -> Match:
        self._previous, self._last = self._last if flag == OK else None, (x, y)
        return Match(x, y, score, flag)


def whole_frame_locate(frame: np.ndarray, template: np.ndarray,
                       subpixel: Literal["parabolic", "gaussian"]) -> tuple[float, float]:
    """The baseline: match over the whole frame, no search window (for the benchmark's comparison)."""
    result = cv2.matchTemplate(frame, template, cv2.TM_CCOEFF_NORMED)
    _, score, _, (px, py) = cv2.minMaxLoc(result)
    dx = refine_peak(result[py, px - 1], score, result[py, px + 1], subpixel) if 0 < px < result.shape[1] - 1 else 0
    dy = refine_peak(result[py - 1, px], score, result[py + 1, px], subpixel) if 0 < py < result.shape[0] - 1 else 0
    return px + dx, py + dy
