"""Where video frame 0 lies on the power log's clock, estimated from the motion (``video_start_in_log_s: "auto"``).

A camera does not report its start on the power platform's clock, and no extra hardware (an LED, a clap) is
assumed. What the two records share is the muscle's response to the power steps: the log says when each step
happened, the video shows the motion it causes. The offset is the shift that aligns them best.

Method, a matched filter:

- the video's signal is the displacement *rate* (a Gaussian derivative of the track, σ = ``smooth_s``): it is large
  just after a step and near zero during a hold, so it localizes the steps, where the displacement itself is
  dominated by the slowly creeping level. Lost frames weigh nothing; gaps shorter than σ are bridged;
- the log's reference (``reference``) is either
  ``power``: the signed power increments ΔP_i through the rate response of a delayed first-order muscle,
  κ(t) = e^(−(t−δ)/τ)/τ for t ≥ δ (a step gives d = G·ΔP·(1 − e^(−(t−δ)/τ)), whose rate is G·ΔP·κ): the
  matched filter for that response. A nylon coil and a nitinol wire both contract on heating and the track is
  contraction positive, so only a positive correlation is a candidate (a negative one is the step train
  anti-aligned: up-steps on down-moves);
  or ``resistance``: the rate of the logged resistance, for materials whose resistance follows their strain (a
  shape-memory wire's resistivity follows its phase fraction): the log then carries the response itself, with no
  thermal lag between it and the motion. Its sign is the material's (nitinol's falls as it contracts), taken from
  the data;
- the masked normalized cross-correlation (Pearson over each lag's own overlap, so that lost frames and video
  outside the log weigh nothing and scores at different lags compare) is computed for every frame lag by FFT,
  within ±``search_s`` of the log's clock origin;
- the best lag is refined below a frame by the parabola through it and its neighbours (the power template is
  exact on the grid for any step times, so the vertex is the only approximation: a local maximization of the exact
  correlation between lags moved the estimates by under 0.04 frames on the bench, and is not done).

Why ``delay_s``: from power and motion alone, the clock offset and the muscle's own lag behind a step (heat must
reach the core, a reversal must cross the hysteresis, the glass transition changes the speed) are the same shift,
and the lag varies with the state and the specimen. It is a material constant (``params.yaml``), measured on
sessions whose offset is known: on the realistic nylon bench it is 1.6–2.6 s, so the ``power`` estimate is good to
about ±0.5 s there, not to a frame. The ``resistance`` reference has no such lag: on the nitinol bench it is within
half a frame (``benchmarks/sync.py``).

Refusals (:class:`SyncError`, the offset must then be set by hand): fewer than ``min_steps`` power steps in the
video, no offset in the window where the log covers ``min_overlap`` of the video, the best match on the window's
edge, no positive correlation, or a competing peak (farther than ``exclusion_s``) within ``min_confidence`` of the
best (a periodic step train of identical steps matches at every period).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import ndimage, signal

from pipeline.config import SyncSection
from pipeline.contract import METADATA_FILE, ContractError, Session

CONFIDENCE_CAP = 100.0  # the confidence reported when no competing peak scores above zero
SYNC_SUFFIX = ".sync.json"  # the track stage's per-session record, next to the track table


class SyncError(ContractError):
    """The video's start on the log clock cannot be estimated reliably: set ``video_start_in_log_s`` by hand."""


@dataclass(frozen=True)
class SyncEstimate:
    """The estimated ``video_start_in_log_s`` and how sure it is.

    ``confidence`` is ``score`` over ``runner_up_score`` (the best local maximum farther than ``exclusion_s``,
    :data:`CONFIDENCE_CAP` when none scores above zero); scores are correlation coefficients times ``polarity``.
    """

    offset_s: float
    confidence: float
    score: float
    runner_up_offset_s: float | None
    runner_up_score: float
    polarity: int
    steps: int  # power steps inside the video at the estimate
    overlap: float  # share of the video's measured frames the log covers at the estimate
    reference: str
    method: str

    def record(self) -> dict:
        """The sync record and the track metrics' ``sync`` entry: JSON-ready, the offset under its contract name,
        rounded to what the numbers mean (µs; 4 digits of a correlation)."""
        out = asdict(self)
        out["video_start_in_log_s"] = round(out.pop("offset_s"), 6)
        if out["runner_up_offset_s"] is not None:
            out["runner_up_offset_s"] = round(out["runner_up_offset_s"], 6)
        for key in ("confidence", "score", "runner_up_score", "overlap"):
            out[key] = round(out[key], 4)
        return {"video_start_in_log_s": out.pop("video_start_in_log_s"), **out}


@dataclass(frozen=True)
class _Grid:
    """The video on a uniform frame grid: ``u0 + k·dt`` (video clock), its rate and the rate's weight (0 or 1)."""

    u0: float
    dt: float
    rate: np.ndarray
    weight: np.ndarray

    @property
    def duration_s(self) -> float:
        return (len(self.rate) - 1) * self.dt


def _rate(x: np.ndarray, dt: float, smooth_s: float) -> np.ndarray:
    """The Gaussian-derivative rate (per second): zero-phase, so it moves no feature in time."""
    return np.asarray(ndimage.gaussian_filter1d(x, smooth_s / dt, order=1, mode="nearest")) / dt


def _window(dt: float, smooth_s: float) -> int:
    """The Gaussian derivative's support in samples (±3σ): a rate is trusted where all of it is measured."""
    return 2 * math.ceil(3.0 * smooth_s / dt) + 1


def video_rate(t_s: np.ndarray, displacement_mm: np.ndarray, valid: np.ndarray, smooth_s: float,
               where: str) -> _Grid:
    """The track's displacement rate on its frame grid; lost frames and gaps longer than ``smooth_s`` weigh 0."""
    good = np.asarray(valid, bool) & np.isfinite(displacement_mm) & np.isfinite(t_s)
    tg, dg = np.asarray(t_s, float)[good], np.asarray(displacement_mm, float)[good]
    if len(tg) < 3 or tg[-1] <= tg[0]:
        raise SyncError(f"{where}: fewer than three tracked frames: nothing to synchronize")
    dt = float(np.median(np.diff(np.unique(tg))))  # the frame interval (a Tracker import's times may jitter)
    u = tg[0] + np.arange(int(round((tg[-1] - tg[0]) / dt)) + 1) * dt
    right = np.clip(np.searchsorted(tg, u), 1, len(tg) - 1)
    bridged = (tg[right] - tg[right - 1]) <= smooth_s + 0.5 * dt  # the gap around each grid time is short
    rate = _rate(np.interp(u, tg, dg), dt, smooth_s)
    weight = ndimage.minimum_filter1d(bridged.astype(float), _window(dt, smooth_s), mode="nearest")
    return _Grid(float(u[0]), dt, rate, weight)


def power_steps(log_t_s: np.ndarray, power_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(times, signed increments) of the logged power's steps: a step applies from the first row holding it."""
    p = np.asarray(power_w, float)
    jumps = np.flatnonzero(np.abs(np.diff(p)) > 1e-9 * max(1.0, float(np.max(np.abs(p))))) + 1
    return np.asarray(log_t_s, float)[jumps], p[jumps] - p[jumps - 1]


def power_template(step_t: np.ndarray, step_dp: np.ndarray, start: float, dt: float, n: int, tau_s: float,
                   delay_s: float) -> np.ndarray:
    """Σ ΔP_i·κ(t − t_i) at t = start + k·dt, exact for any ``start`` (κ(t) = e^(−(t−δ)/τ)/τ for t ≥ δ).

    Each response enters at the first sample at or after its onset, with the value it has there; a first-order
    recursion (``lfilter``) carries it on.
    """
    pos = (step_t + delay_s - start) / dt
    first = np.maximum(np.ceil(pos - 1e-9), 0.0)
    keep = first < n
    impulses = np.zeros(n)
    np.add.at(impulses, first[keep].astype(int), step_dp[keep] * np.exp(-(first[keep] - pos[keep]) * dt / tau_s)
              / tau_s)
    return np.asarray(signal.lfilter([1.0], [1.0, -math.exp(-dt / tau_s)], impulses))


def reference_rate(log_t_s: np.ndarray, steps: tuple[np.ndarray, np.ndarray], resistance_ohm: np.ndarray | None,
                   settings: SyncSection, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(reference, weight) on the log clock at ``log_t_s[0] + k·dt``: the power template, or with
    ``resistance_ohm`` the resistance's rate (its weight 0 within the derivative's reach of the log's ends)."""
    n = int(math.floor((log_t_s[-1] - log_t_s[0]) / dt)) + 1
    if resistance_ohm is None:
        return power_template(*steps, float(log_t_s[0]), dt, n, settings.tau_s, settings.delay_s), np.ones(n)
    t = log_t_s[0] + np.arange(n) * dt
    margin = 3.0 * settings.smooth_s
    inside = (t >= log_t_s[0] + margin) & (t <= log_t_s[-1] - margin)
    return _rate(np.interp(t, log_t_s, resistance_ohm), dt, settings.smooth_s), inside.astype(float)


def masked_ncc(ref: np.ndarray, w_ref: np.ndarray, vid: np.ndarray, w_vid: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lags, overlap count, Pearson correlation) for every lag L: video sample k against reference sample k + L.

    Means and variances are each lag's own, over the samples both weights keep (FFT correlations of the weighted
    sums); a lag with no overlap or no variance is NaN.
    """
    def corr(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.asarray(signal.correlate(x, y, mode="full", method="fft"))

    a, b = w_vid * vid, w_ref * ref
    n = corr(w_ref, w_vid)
    sa, sb = corr(w_ref, a), corr(b, w_vid)
    saa, sbb, sab = corr(w_ref, a * vid), corr(b * ref, w_vid), corr(b, a)
    lags = signal.correlation_lags(len(ref), len(vid), mode="full")
    with np.errstate(divide="ignore", invalid="ignore"):
        cov = sab - sa * sb / n
        va, vb = saa - sa * sa / n, sbb - sb * sb / n
        ncc = cov / np.sqrt(va * vb)
    tiny_a, tiny_b = 1e-12 * max(float(np.max(saa)), 1e-300), 1e-12 * max(float(np.max(sbb)), 1e-300)
    ncc[(n < 0.5) | ~(va > tiny_a) | ~(vb > tiny_b)] = np.nan
    return lags, np.round(n), ncc


def _competitor(score: np.ndarray, offsets: np.ndarray, best: int, exclusion_s: float) -> int | None:
    """The best local maximum of ``score`` (NaN: not a candidate) farther than ``exclusion_s`` from ``best``, or None.

    The edge of the usable window counts when the score rises into it: the competing peak may lie beyond.
    """
    padded = np.concatenate([[-np.inf], np.where(np.isfinite(score), score, -np.inf), [-np.inf]])
    peaks = signal.find_peaks(padded)[0] - 1
    far = [int(i) for i in peaks if abs(offsets[i] - offsets[best]) > exclusion_s]
    return max(far, key=lambda i: score[i]) if far else None


def _by_hand() -> str:
    return f"set video_start_in_log_s (seconds) in the session's {METADATA_FILE} by hand"


@dataclass(frozen=True)
class _Scores:
    """The correlation over the candidate offsets (NaN where not a candidate) and the overlap at each."""

    offsets: np.ndarray
    score: np.ndarray
    overlap: np.ndarray
    polarity: int

    def vertex(self, best: int) -> float:
        """The parabola's vertex through the best lag and its neighbours: the offset below a frame."""
        y0, y1, y2 = self.score[best - 1: best + 2]
        curvature = y0 - 2 * y1 + y2
        step = self.offsets[best + 1] - self.offsets[best]
        return float(self.offsets[best] + (0.5 * (y0 - y2) / curvature * step if curvature < 0 else 0.0))


def _scores(video: _Grid, log_t: np.ndarray, steps: tuple[np.ndarray, np.ndarray], resistance: np.ndarray | None,
            s: SyncSection) -> _Scores:
    """The signed correlation at every frame lag that the window and the overlap allow."""
    ref, w_ref = reference_rate(log_t, steps, resistance, s, video.dt)
    lags, overlap, ncc = masked_ncc(ref, w_ref, video.rate, video.weight)
    offsets = log_t[0] + lags * video.dt - video.u0
    usable = (np.abs(offsets) <= s.search_s) & (overlap >= s.min_overlap * video.weight.sum()) & np.isfinite(ncc)
    polarity = 1
    if resistance is not None and usable.any():  # the material's sign: the strongest correlation of either sign
        polarity = int(np.sign(ncc[usable][np.argmax(np.abs(ncc[usable]))])) or 1
    return _Scores(offsets, np.where(usable, polarity * ncc, np.nan), overlap / max(video.weight.sum(), 1.0),
                   polarity)


def estimate_video_offset(track_t_s: np.ndarray, displacement_mm: np.ndarray, valid: np.ndarray,
                          log_t_s: np.ndarray, power_w: np.ndarray, settings: SyncSection,
                          resistance_ohm: np.ndarray | None = None, where: str = "the session") -> SyncEstimate:
    """The video's start on the log clock (``video_start_in_log_s``) from the track and the power log.

    ``track_t_s`` is the video clock (frame / fps), ``displacement_mm`` contraction positive, ``valid`` false for
    lost frames; ``power_w`` is the logged set power; ``resistance_ohm`` is needed for ``reference: resistance``.
    Every knob comes from ``settings`` (``params.yaml: track.sync``); ``where`` (the session folder) names the
    session in a :class:`SyncError`.
    """
    s = settings
    log_t = np.asarray(log_t_s, float)
    steps = power_steps(log_t, power_w)
    if len(steps[0]) < s.min_steps:
        raise SyncError(f"{where}: the power log holds {len(steps[0])} power step(s) and the motion can only be "
                        f"placed against steps (at least {s.min_steps}, track.sync.min_steps); {_by_hand()}")
    if s.reference == "resistance" and resistance_ohm is None:
        raise ValueError("reference 'resistance' needs the logged resistance")
    video = video_rate(np.asarray(track_t_s, float), np.asarray(displacement_mm, float), np.asarray(valid),
                       s.smooth_s, where)
    scores = _scores(video, log_t, steps, None if s.reference == "power" else np.asarray(resistance_ohm, float), s)
    score, offsets = scores.score, scores.offsets
    if not np.isfinite(score).any():
        raise SyncError(f"{where}: no offset within ±{s.search_s:g} s (track.sync.search_s) lets the log "
                        f"({log_t[0]:.2f}–{log_t[-1]:.2f} s) cover {s.min_overlap:.0%} of the video's "
                        f"{video.duration_s:.1f} s (track.sync.min_overlap); {_by_hand()}")
    best = int(np.nanargmax(score))
    if score[best] <= 0:
        raise SyncError(f"{where}: the motion does not follow the power steps at any offset within "
                        f"±{s.search_s:g} s (best correlation {score[best]:.3f}); {_by_hand()}")
    if not (0 < best < len(score) - 1 and np.isfinite(score[best - 1]) and np.isfinite(score[best + 1])):
        raise SyncError(f"{where}: the best match ({offsets[best]:+.3f} s) lies on the edge of the search window "
                        f"±{s.search_s:g} s or of the overlap the log allows; widen track.sync.search_s or "
                        f"{_by_hand()}")
    offset = scores.vertex(best)
    rival = _competitor(score, offsets, best, s.exclusion_s)
    rival_score = float(score[rival]) if rival is not None else 0.0
    confidence = min(score[best] / rival_score, CONFIDENCE_CAP) if rival_score > 0 else CONFIDENCE_CAP
    start, stop = offset + video.u0, offset + video.u0 + video.duration_s
    inside = int(np.sum((steps[0] >= start) & (steps[0] <= stop)))
    if inside < s.min_steps:
        raise SyncError(f"{where}: at the best offset ({offset:+.3f} s) only {inside} power step(s) fall inside the "
                        f"video (at least {s.min_steps}, track.sync.min_steps); {_by_hand()}")
    if confidence < s.min_confidence:
        raise SyncError(f"{where}: the video's start on the log clock is ambiguous: {offset:+.3f} s (score "
                        f"{score[best]:.3f}) and {offsets[rival]:+.3f} s (score {rival_score:.3f}) match almost "
                        f"equally (confidence {confidence:.2f} < track.sync.min_confidence {s.min_confidence:g}; "
                        f"identical, periodic power steps look alike at every period); {_by_hand()}")
    kernel = (f"the power steps through e^(-(t-{s.delay_s:g} s)/{s.tau_s:g} s)" if s.reference == "power"
              else "the logged resistance's rate")
    return SyncEstimate(
        offset_s=offset, confidence=float(confidence), score=float(score[best]),
        runner_up_offset_s=float(offsets[rival]) if rival is not None else None, runner_up_score=rival_score,
        polarity=scores.polarity, steps=inside, overlap=float(scores.overlap[best]), reference=s.reference,
        method=(f"displacement rate (Gaussian derivative, σ = {s.smooth_s:g} s) against {kernel}: masked "
                f"normalized cross-correlation over ±{s.search_s:g} s, parabolic sub-frame peak"))


def sync_session(session: Session, track: pd.DataFrame, settings: SyncSection) -> SyncEstimate:
    """:func:`estimate_video_offset` for one session's track table and power log."""
    log = session.power_log
    return estimate_video_offset(track["t_s"].to_numpy(), track["displacement_mm"].to_numpy(),
                                 track["flag"].to_numpy() != "lost", log["t_s"].to_numpy(),
                                 log["set_power_w"].to_numpy(), settings, log["resistance_ohm"].to_numpy(),
                                 str(session.folder))


def record_path(track_folder: Path, session: str) -> Path:
    """``<track folder>/<session>.sync.json``: the one record of an estimated offset (the resample stage's)."""
    return track_folder / f"{session}{SYNC_SUFFIX}"


def write_record(path: Path, estimate: SyncEstimate) -> None:
    path.write_text(json.dumps(estimate.record(), indent=2) + "\n")


def read_offset(path: Path) -> float:
    """The ``video_start_in_log_s`` a sync record holds."""
    if not path.is_file():
        raise ContractError(f"{path}: missing; the session's video_start_in_log_s is 'auto' and the track stage "
                            "estimates it (run the track stage first)")
    try:
        return float(json.loads(path.read_text())["video_start_in_log_s"])
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise ContractError(f"{path}: not a sync record ({exc}); run the track stage again") from exc


def track_sync(session: Session, track: pd.DataFrame, settings: SyncSection, track_folder: Path) -> dict:
    """The track stage's part: for an ``"auto"`` session, estimate the offset, write its record into the stage's
    output folder and return it for the metrics (``{"sync": …}``); ``{}`` for a session that states its offset."""
    if session.meta.video_start_in_log_s != "auto":
        return {}
    estimate = sync_session(session, track, settings)
    write_record(record_path(track_folder, session.meta.session), estimate)
    return {"sync": estimate.record()}


def video_offset(session: Session, track_folder: Path) -> tuple[float, str]:
    """(``video_start_in_log_s``, where it came from): ``session.json``'s number, or for ``"auto"`` the track
    stage's estimate (its record in ``track_folder``, the one place it is kept)."""
    value = session.meta.video_start_in_log_s
    if isinstance(value, str):
        return read_offset(record_path(track_folder, session.meta.session)), "estimated by the track stage"
    return float(value), METADATA_FILE
