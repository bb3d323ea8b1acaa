"""The rig's camera: renders the hanging load into a real video file through OpenCV.

The scene is what a 30 fps camera beside the actuator sees: a textured backdrop with a ruler whose two
fiducials are a calibration reference of known length, the actuator's thread, and the 100 g load carrying a
bullseye marker that moves up as the actuator contracts (and sideways as it swings). Each frame composites the
moving parts with exact area coverage at sub-pixel positions (edges as linear ramps, softened by optical and motion
blur over the exposure), bends it through the lens's radial distortion, then applies illumination flicker (mains
light aliased by the frame rate), sensor noise and the codec's compression. The ruler stands a few millimetres in
front of the marker's plane, as a ruler held beside a hanging weight does: it images slightly larger, so a
calibration from it carries a small scale error.

``CAMERA_IDEAL`` is the camera of earlier versions (no distortion, the ruler in the marker's plane, a short
exposure, little noise): for known-answer tests.

The video is written with ``cv2.VideoWriter`` (MPEG-4 Part 2, ``mp4v``: the encoder every OpenCV wheel
ships); OpenCV exposes no bitrate control for it, and the static scene compresses to ~0.3 kB per frame.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import ArrayLike

from pipeline.bench.params import param
from pipeline.jit import AutoSwitch, jit


@dataclass(frozen=True)
class CameraParams:
    """Camera, optics and scene layout (pixels are image coordinates, y down)."""

    fps: float = param(30.0, "1/s", "paper: video at 30 frames per second")
    width_px: int = param(240, "px", "portrait crop of the rig: the load moves vertically")
    height_px: int = param(320, "px", "portrait crop of the rig")
    px_per_mm: float = param(8.0, "px/mm", "40 mm field of view over 320 px (assumption)")
    marker_x_px: float = param(140.0, "px", "horizontal position of the load")
    rest_y_px: float = param(236.0, "px", "marker centre at zero contraction")
    marker_radius_px: float = param(12.0, "px", "bullseye sticker radius (3 mm)")
    dot_radius_px: float = param(4.0, "px", "bullseye centre dot radius")
    load_half_width_px: float = param(22.0, "px", "half width of the 100 g brass weight")
    load_half_height_px: float = param(26.0, "px", "half height of the weight")
    reference_length_mm: float = param(25.0, "mm", "distance between the ruler's two fiducials")
    reference_x_px: float = param(36.0, "px", "column of the ruler fiducials")
    reference_top_y_px: float = param(40.0, "px", "row of the upper fiducial")
    optical_blur_px: float = param(1.3, "px", "edge ramp width from defocus and lens blur")
    exposure_s: float = param(1 / 60, "s", "exposure time: a 30 fps camera indoors exposes 1/60 s (motion blur)")
    read_noise_dn: float = param(1.7, "DN", "read plus shot noise std of a well-lit 8-bit industrial sensor "
                                 "(~45 e⁻/DN at mid-grey: √(128·45)/45 ≈ 1.7 DN)")
    flicker: float = param(0.02, "1", "amplitude of mains light flicker left after a 1/60 s exposure (LED drivers "
                           "2–5 % at 120 Hz)")
    flicker_hz: float = param(0.7, "Hz", "120 Hz (60 Hz mains) light sampled at 30 fps: the camera's clock against the "
                              "mains' leaves a slow beat")
    flicker_jitter: float = param(0.002, "1", "frame-to-frame illumination noise")
    focal_px: float = param(800.0, "px", "focal length in pixels of the cropped view (a 16 mm lens at ~300 mm)")
    distortion_k1: float = param(-0.08, "1", "radial distortion k1 (barrel): 0.3 % at the edge of the crop, a "
                                 "machine-vision lens's datasheet range")
    ruler_offset_mm: float = param(3.0, "mm", "the ruler stands this far in front of the marker's plane (a ruler "
                                   "held beside a 44 mm-wide weight, assumption)")
    working_distance_mm: float = param(300.0, "mm", "camera to the marker's plane")
    codec: str = param("mp4v", "fourcc", "MPEG-4 Part 2, available in every OpenCV build")

    @property
    def ruler_magnification(self) -> float:
        """How much larger the ruler images than the marker's plane (it is closer to the camera)."""
        return self.working_distance_mm / (self.working_distance_mm - self.ruler_offset_mm)

    def distort(self, x_px: ArrayLike, y_px: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Where the lens images an ideal (pinhole) pixel position: radial distortion about the image centre."""
        cx, cy = self.width_px / 2, self.height_px / 2
        xn, yn = (np.asarray(x_px, float) - cx) / self.focal_px, (np.asarray(y_px, float) - cy) / self.focal_px
        k = 1.0 + self.distortion_k1 * (xn * xn + yn * yn)
        return cx + self.focal_px * xn * k, cy + self.focal_px * yn * k

    def undistort(self, x_px: ArrayLike, y_px: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """The inverse of :meth:`distort` (fixed-point iteration; k1 is small)."""
        cx, cy = self.width_px / 2, self.height_px / 2
        xd, yd = (np.asarray(x_px, float) - cx) / self.focal_px, (np.asarray(y_px, float) - cy) / self.focal_px
        xn, yn = xd, yd
        for _ in range(8):
            k = 1.0 + self.distortion_k1 * (xn * xn + yn * yn)
            xn, yn = xd / k, yd / k
        return cx + self.focal_px * xn, cy + self.focal_px * yn

    @property
    def ideal_reference_points_px(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """The fiducials in the pinhole image: about the image centre, magnified by the ruler's nearer plane."""
        cy, m = self.height_px / 2, self.ruler_magnification
        y1 = cy + (self.reference_top_y_px - cy) * m
        y2 = y1 + self.reference_length_mm * self.px_per_mm * m
        return (self.reference_x_px, y1), (self.reference_x_px, y2)

    @property
    def reference_points_px(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """The two fiducials (x, y) as they appear in the video (what a user clicks to calibrate)."""
        (x1, y1), (x2, y2) = self.ideal_reference_points_px
        xs, ys = self.distort([x1, x2], [y1, y2])
        return (float(xs[0]), float(ys[0])), (float(xs[1]), float(ys[1]))

    def marker_y_px(self, displacement_mm: ArrayLike) -> np.ndarray:
        """Marker centre row in the pinhole image for a contraction (positive displacement moves the load up)."""
        return self.rest_y_px - np.asarray(displacement_mm) * self.px_per_mm

    def apparent_marker_px(self, x_offset_mm: ArrayLike, displacement_mm: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Where the marker's centre appears in the video (through the lens)."""
        x = self.marker_x_px + np.asarray(x_offset_mm, float) * self.px_per_mm
        return self.distort(x, self.marker_y_px(displacement_mm))

    def marker_roi_px(self, y_px: float, x_px: float | None = None) -> tuple[int, int, int, int]:
        """Region (x, y, w, h) that holds the load and marker with its centre at (``x_px``, ``y_px``)."""
        hw, hh = self.load_half_width_px + 4, self.load_half_height_px + 4
        x = self.marker_x_px if x_px is None else x_px
        return (int(round(x - hw)), int(round(y_px - hh)), int(round(2 * hw)), int(round(2 * hh)))


def _span(lo: float, hi: float, n: int) -> slice:
    """The indices 0..n-1 that cover [lo, hi] with a pixel to spare on each side."""
    start = min(n, max(0, math.floor(lo) - 1))
    return slice(start, max(start, min(n, math.ceil(hi) + 2)))


def _ramp(signed_inside: np.ndarray, blur: float) -> np.ndarray:
    """Area coverage of an edge: 1 inside, 0 outside, a linear ramp ``blur`` px wide across it."""
    return np.clip(signed_inside / blur + 0.5, 0.0, 1.0)


def _blend_kernel(win: np.ndarray, ys: np.ndarray, xs: np.ndarray, blur: float, half_h: float, half_w: float,
                  radii: np.ndarray, shades: np.ndarray) -> None:
    """:meth:`SceneRenderer.pinhole`'s four layers (thread, load, marker, dot) blended into ``win`` (float32, rows
    ``ys`` and columns ``xs`` relative to the marker's centre) pixel by pixel, compiled by :mod:`pipeline.jit`.

    Each operation is numpy's on the whole arrays, in the same order and precision (the shade minus the pixel in
    float32, the coverage and the sum in float64, rounded back to float32), so the frame is the same bit for bit
    (tested); written out because numpy's ~50 calls on a small window cost more in overhead than in arithmetic. A
    layer is skipped where its coverage is 0 for certain (a blur's width beyond its edge): blending 0 leaves the
    pixel as it was."""
    far = max(radii[0], radii[1]) + blur
    for i in range(win.shape[0]):
        y = ys[i]
        thread_y = min(max((-y - half_h) / blur + 0.5, 0.0), 1.0)
        load_y = min(max((half_h - abs(y)) / blur + 0.5, 0.0), 1.0)
        near = abs(y) < far
        for j in range(win.shape[1]):
            x = xs[j]
            ax = abs(x)
            w = win[i, j]
            if thread_y > 0.0 and ax < 1.0 + blur:
                cover = min(max((1.0 - ax) / blur + 0.5, 0.0), 1.0) * thread_y
                w = np.float32(np.float64(w) + np.float64(shades[0] - w) * cover)
            if load_y > 0.0 and ax < half_w + blur:
                cover = min(max((half_w - ax) / blur + 0.5, 0.0), 1.0) * load_y
                w = np.float32(np.float64(w) + np.float64(shades[1] - w) * cover)
            if near and ax < far:
                radius = np.sqrt(x * x + y * y)
                cover = min(max((radii[0] - radius) / blur + 0.5, 0.0), 1.0)
                w = np.float32(np.float64(w) + np.float64(shades[2] - w) * cover)
                cover = min(max((radii[1] - radius) / blur + 0.5, 0.0), 1.0)
                w = np.float32(np.float64(w) + np.float64(shades[3] - w) * cover)
            win[i, j] = w


#: frames a process blends with numpy before it compiles the blend: compiling costs ≈1.2 s and saves ≈0.15–0.3 ms
#: a frame, so a unit test's few clips never pay for it and a recording session compiles within its first seconds
COMPILE_AFTER_FRAMES = 3000
SWITCH = AutoSwitch("render", COMPILE_AFTER_FRAMES)


#: the camera of earlier versions: for known-answer tests (``bench.profile: ideal``)
CAMERA_IDEAL = {"exposure_s": 1 / 120, "read_noise_dn": 1.5, "flicker": 0.01, "flicker_hz": 0.7,
                "flicker_jitter": 0.003, "distortion_k1": 0.0, "ruler_offset_mm": 0.0}


class SceneRenderer:
    """Pre-renders the static backdrop once and composites the moving load per frame."""

    BACKDROP, THREAD, LOAD, MARKER, DOT = 128.0, 55.0, 196.0, 28.0, 235.0

    def __init__(self, cam: CameraParams, rng: np.random.Generator, top_y_px: float, sway_px: float = 0.0,
                 engine: str = "auto") -> None:
        SWITCH.check(engine)  # an unknown engine is refused here, not at the first frame
        self.cam = cam
        self.engine = engine
        self._shades = np.array([self.THREAD, self.LOAD, self.MARKER, self.DOT], dtype=np.float32)
        self._radii = np.array([cam.marker_radius_px, cam.dot_radius_px])
        h, w = cam.height_px, cam.width_px
        texture = cv2.GaussianBlur(rng.normal(0, 6, (h, w)).astype(np.float32), (0, 0), 3.0)
        rows = np.linspace(-8, 8, h, dtype=np.float32)[:, None]
        bg = self.BACKDROP + texture + rows
        self._draw_ruler(bg)
        # The thread is drawn into the backdrop down to the highest row the load's window ever reaches;
        # below that it is composited with the load so that it always ends at the weight.
        self.thread_end = max(0, int(math.floor(top_y_px - cam.load_half_height_px - 3)))
        x0 = cam.marker_x_px
        cols = np.arange(w) - x0
        thread = _ramp(1.0 - np.abs(cols), cam.optical_blur_px)
        bg[: self.thread_end] = bg[: self.thread_end] * (1 - thread) + self.THREAD * thread
        self.background = bg
        reach = cam.load_half_width_px + 4 + sway_px
        self.x_lo = max(0, int(math.floor(x0 - reach)))
        self.x_hi = min(w, int(math.ceil(x0 + reach)) + 1)
        self.columns = np.arange(self.x_lo, self.x_hi)[None, :]
        self.xs = (self.columns - x0).astype(float)
        self.maps = self._distortion_maps() if cam.distortion_k1 != 0 else None
        self.lens_box: tuple[slice, slice] | None = None
        if self.maps is not None:
            # only the load's window changes from frame to frame: the lens's image of the backdrop is taken once,
            # and each frame remaps only the output pixels that sample the window (cv2.remap is per pixel, so those
            # pixels come out as a whole-frame remap gives them: tested)
            self.lens_background = self._lens(bg, self.maps)
            self.lens_box = self._box_sampling(self.thread_end, h, self.x_lo, self.x_hi)
            box_rows, box_cols = self.lens_box
            self._lens_box_maps = (np.ascontiguousarray(self.maps[0][box_rows, box_cols]),
                                   np.ascontiguousarray(self.maps[1][box_rows, box_cols]))

    def _distortion_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """For every pixel of the distorted image, where to sample the pinhole image (cv2.remap's maps)."""
        cam = self.cam
        yy, xx = np.mgrid[0: cam.height_px, 0: cam.width_px].astype(np.float64)
        ux, uy = cam.undistort(xx, yy)
        return ux.astype(np.float32), uy.astype(np.float32)

    @staticmethod
    def _lens(frame: np.ndarray, maps: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
        return np.asarray(cv2.remap(frame, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE))

    def _box_sampling(self, y_lo: int, y_hi: int, x_lo: int, x_hi: int) -> tuple[slice, slice]:
        """The bounding box of the output pixels whose bilinear samples (with a pixel's margin for the maps' fixed
        point rounding) fall in the pinhole rows [y_lo, y_hi) and columns [x_lo, x_hi)."""
        assert self.maps is not None
        map_x, map_y = self.maps
        hit = (map_x >= x_lo - 2) & (map_x <= x_hi + 1) & (map_y >= y_lo - 2) & (map_y <= y_hi + 1)
        rows, cols = np.flatnonzero(hit.any(axis=1)), np.flatnonzero(hit.any(axis=0))
        if not len(rows):
            return slice(0, 0), slice(0, 0)
        return slice(int(rows[0]), int(rows[-1]) + 1), slice(int(cols[0]), int(cols[-1]) + 1)

    def _draw_ruler(self, bg: np.ndarray) -> None:
        cam = self.cam
        x = int(cam.reference_x_px)
        bg[:, x - 10: x + 10] = 215.0  # a white ruler strip
        step = cam.px_per_mm * cam.ruler_magnification
        top = cam.ideal_reference_points_px[0][1]
        for mm in range(0, int(cam.height_px / step) + 1):  # millimetre ticks
            y = int(round(mm * step + (top % step)))
            if 0 <= y < cam.height_px:
                bg[y, x + 4: x + 10] = 90.0 if mm % 5 else 60.0
        (fx1, fy1), (fx2, fy2) = cam.ideal_reference_points_px
        yy, xx = np.mgrid[0: cam.height_px, x - 10: x + 10]
        for fx, fy in ((fx1, fy1), (fx2, fy2)):  # two dark fiducial dots on the ruler
            dot = _ramp(3.0 - np.hypot(xx - fx, yy - fy), cam.optical_blur_px)
            bg[:, x - 10: x + 10] = bg[:, x - 10: x + 10] * (1 - dot) + 20.0 * dot

    def render(self, y_px: float, speed_px_s: float, dx_px: float = 0.0) -> np.ndarray:
        """One noiseless float frame with the marker centre at (marker_x_px + ``dx_px``, ``y_px``) in the pinhole
        image, seen through the lens."""
        frame = self.pinhole(y_px, speed_px_s, dx_px)
        if self.maps is None or self.lens_box is None:
            return frame
        rows, cols = self.lens_box
        out = self.lens_background.copy()
        if rows.stop > rows.start and cols.stop > cols.start:  # the window is seen at all
            out[rows, cols] = self._lens(frame, self._lens_box_maps)
        return out

    def pinhole(self, y_px: float, speed_px_s: float, dx_px: float = 0.0) -> np.ndarray:
        """The frame of :meth:`render` before the lens: the pinhole image."""
        cam = self.cam
        blur = math.hypot(cam.optical_blur_px, speed_px_s * cam.exposure_s)
        frame = self.background.copy()
        y_lo = self.thread_end
        y_hi = min(cam.height_px, int(math.ceil(y_px + cam.load_half_height_px + 3)))
        win = frame[y_lo:y_hi, self.x_lo:self.x_hi]
        ys = (np.arange(y_lo, y_hi) - y_px)[:, None]
        xs = self.xs - dx_px
        if SWITCH.choose(self.engine):
            jit(_blend_kernel)(win, ys[:, 0], xs[0], blur, cam.load_half_height_px, cam.load_half_width_px,
                               self._radii, self._shades)
            return frame
        # Each layer is blended only over its own bounding box (its edge plus half a ramp and a pixel's margin):
        # outside it the coverage is exactly 0 and the blend leaves the pixel as it was (win + 0.0), so the frame is
        # bit for bit the whole window's (tested) at a quarter of the window's arithmetic (the load's box is ~56 of
        # up to ~270 rows)
        reach = blur / 2 + 1.0
        x_c, y_c = cam.marker_x_px + dx_px - self.x_lo, y_px - y_lo
        n_rows, n_cols = win.shape
        hh, hw = cam.load_half_height_px, cam.load_half_width_px
        layers = (  # (shade, rows, columns, coverage over the box's ys and xs)
            (self.THREAD, _span(0.0, y_c - hh + reach, n_rows), _span(x_c - 1 - reach, x_c + 1 + reach, n_cols),
             lambda sy, sx: _ramp(1.0 - np.abs(sx), blur) * _ramp(-sy - hh, blur)),
            (self.LOAD, _span(y_c - hh - reach, y_c + hh + reach, n_rows),
             _span(x_c - hw - reach, x_c + hw + reach, n_cols),
             lambda sy, sx: _ramp(hw - np.abs(sx), blur) * _ramp(hh - np.abs(sy), blur)),
            *((shade, _span(y_c - r - reach, y_c + r + reach, n_rows), _span(x_c - r - reach, x_c + r + reach, n_cols),
               lambda sy, sx, r=r: _ramp(r - np.sqrt(sx * sx + sy * sy), blur))
              for shade, r in ((self.MARKER, cam.marker_radius_px), (self.DOT, cam.dot_radius_px))),
        )
        for shade, rows, cols, coverage in layers:
            sub = win[rows, cols]  # a view: blended in place
            sub += (shade - sub) * coverage(ys[rows], xs[:, cols])
        return frame


@dataclass
class VideoInfo:
    path: Path
    frame_count: int
    bytes: int


def noise_bank(cam: CameraParams, rng: np.random.Generator, size: int = 61) -> tuple[np.ndarray, np.ndarray]:
    """Independent read-noise fields as (positive, negative) uint8 parts, for saturating add and subtract."""
    noise = rng.normal(0.0, cam.read_noise_dn, (size, cam.height_px, cam.width_px))
    return np.clip(np.rint(noise), 0, 255).astype(np.uint8), np.clip(np.rint(-noise), 0, 255).astype(np.uint8)


def marker_speed(marker_y_px: np.ndarray, marker_dx_px: np.ndarray, fps: float) -> np.ndarray:
    """The marker's speed (px/s) at every frame of one continuous take, for the motion blur of its exposure."""
    if len(marker_y_px) < 2:
        return np.zeros(len(marker_y_px))
    return np.hypot(np.gradient(marker_y_px), np.gradient(marker_dx_px)) * fps


def write_video(path: Path, cam: CameraParams, marker_y_px: np.ndarray, rng: np.random.Generator,
                progress: Callable[[int], None] | None = None,
                bank: tuple[np.ndarray, np.ndarray] | None = None, marker_dx_px: np.ndarray | None = None,
                speed_px_s: np.ndarray | None = None) -> VideoInfo:
    """Render and encode one frame per entry of ``marker_y_px`` (pinhole rows; ``marker_dx_px`` the load's
    sideways offsets); ``progress(n)`` is told every 1000 frames.

    ``bank`` reuses noise fields from :func:`noise_bank` across many short videos (drawing them costs more than
    rendering a short clip); by default each video draws its own. ``speed_px_s`` (the marker's speed per frame,
    for the motion blur) defaults to :func:`marker_speed` of the positions; pass it when the frames are not one
    continuous take (a still taken long before, then a run).
    """
    n = len(marker_y_px)
    dx = np.zeros(n) if marker_dx_px is None else np.asarray(marker_dx_px, float)
    sway = float(np.max(np.abs(dx))) if n else 0.0
    renderer = SceneRenderer(cam, rng, float(np.min(marker_y_px)) if n else cam.rest_y_px, sway)
    speed = marker_speed(np.asarray(marker_y_px, float), dx, cam.fps) if speed_px_s is None \
        else np.asarray(speed_px_s, float)
    t = np.arange(n) / cam.fps
    gain = 1.0 + cam.flicker * np.sin(2 * np.pi * cam.flicker_hz * t + rng.uniform(0, 2 * np.pi)) \
        + cam.flicker_jitter * rng.standard_normal(n)
    # Sensor noise: a bank of independent noise fields, one drawn at random per frame. Drawing 77k normals
    # per frame would dominate the render; the bank keeps the noise white in space and unpredictable in time.
    noise_pos, noise_neg = bank if bank is not None else noise_bank(cam, rng)
    pick = rng.integers(0, len(noise_pos), n)

    path.parent.mkdir(parents=True, exist_ok=True)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*cam.codec), cam.fps,
                             (cam.width_px, cam.height_px), isColor=False)
    if not writer.isOpened():
        raise RuntimeError(f"OpenCV cannot open a '{cam.codec}' video writer for {path}")
    try:
        for k in range(n):
            frame = renderer.render(float(marker_y_px[k]), float(speed[k]), float(dx[k]))
            img = cv2.convertScaleAbs(frame, alpha=float(gain[k]))
            cv2.add(img, noise_pos[pick[k]], dst=img)
            cv2.subtract(img, noise_neg[pick[k]], dst=img)
            writer.write(img)
            if progress is not None and (k + 1) % 1000 == 0:
                progress(1000)
    finally:
        writer.release()
    if progress is not None and n % 1000:
        progress(n % 1000)
    return VideoInfo(path, n, path.stat().st_size)
