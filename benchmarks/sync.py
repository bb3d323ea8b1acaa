"""Benchmark: the camera–log synchronization (``video_start_in_log_s: "auto"``) against the bench's true offsets.

For each material, the recording protocol of ``params.yaml`` and of the tiny profile, on several specimens of the
material's batch (each with its own protocol seed): the bench's signals as the recorder makes them (the load's
motion as the camera sees it plus 0.1 px of tracking noise, the power log with its read-back noise, a camera start
drawn as the recorder draws it), without rendering the video. Each session is estimated with both references
(``power`` with the material's ``params.yaml`` constants and with no delay, which measures the muscle's lag, and
``resistance``). The tracked-video path is checked by ``tests/test_sync.py``.
Run: ``.venv/bin/python benchmarks/sync.py [--specimens 4]`` (from the repository root).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy as np
from _common import machine, save

from pipeline.bench import build_bench, protocols
from pipeline.bench.load import load_motion
from pipeline.bench.recorder import Instrument
from pipeline.bench.simulate import simulate
from pipeline.config import SyncSection, load_params, parse_params, profile
from pipeline.vision.sync import SyncError, estimate_video_offset

REPO = Path(__file__).resolve().parents[1]
TRACKING_NOISE_PX = 0.1  # the tracker's error against the bench's truth (tests/test_track.py: < 0.1 px RMS)


def bench_signals(material: str, specimen: int, session: protocols.RecordingSession, dose_j: float,
                  log_rate_hz: float) -> dict:
    """One session's track (video clock) and power log, as :func:`pipeline.bench.recorder.record_session` makes
    them, and its true ``video_start_in_log_s``."""
    actuator, camera = build_bench(material, specimen=specimen)
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(session.seed).spawn(5)]
    dt = 1.0 / camera.fps
    run = simulate(actuator, session.schedule, dt, rngs[0], start_dose_j=dose_j)
    motion = load_motion(run.displacement_mm, dt, actuator.load, rngs[4])
    start = float(np.round(rngs[3].uniform(0.5, 2.0), 4))
    n = int(np.floor((session.schedule.total_s - start - 0.5) * camera.fps))
    t_frames = start + np.arange(n) / camera.fps
    seen = np.interp(t_frames, run.t_s, run.displacement_mm + motion.y_mm) / camera.ruler_magnification
    seen += TRACKING_NOISE_PX / camera.px_per_mm * rngs[1].standard_normal(n)
    t_log = np.arange(0.0, session.schedule.total_s, 1.0 / log_rate_hz)
    idx = np.clip(np.searchsorted(run.t_s, t_log), 0, len(run.t_s) - 1)
    noise = Instrument(log_rate_hz).relative_noise
    volts = run.voltage_v[idx] * (1 + noise * rngs[2].standard_normal(len(idx)))
    amps = run.current_a[idx] * (1 + noise * rngs[2].standard_normal(len(idx)))
    return {"t_s": np.arange(n) / camera.fps, "displacement_mm": seen - seen[0], "log_t_s": t_log,
            "power_w": session.schedule.at(t_log), "resistance_ohm": volts / amps, "truth_s": start,
            "fps": camera.fps}


def estimate(signals: dict, settings: SyncSection) -> dict:
    try:
        e = estimate_video_offset(signals["t_s"], signals["displacement_mm"], np.ones(len(signals["t_s"]), bool),
                                  signals["log_t_s"], signals["power_w"], settings, signals["resistance_ohm"])
    except SyncError as exc:
        return {"refused": str(exc)}
    error = e.offset_s - signals["truth_s"]
    return {"error_s": round(error, 5), "error_frames": round(error * signals["fps"], 3),
            "confidence": round(e.confidence, 3)}


def summarize(rows: list[dict]) -> dict:
    ok = [r for r in rows if "error_s" in r]
    if not ok:
        return {"sessions": len(rows), "refused": len(rows)}
    err = np.array([r["error_s"] for r in ok])
    frames = np.array([r["error_frames"] for r in ok])
    return {"sessions": len(rows), "refused": len(rows) - len(ok), "error_s_mean": round(float(err.mean()), 4),
            "error_s_range": [round(float(err.min()), 4), round(float(err.max()), 4)],
            "error_frames_range": [round(float(frames.min()), 3), round(float(frames.max()), 3)],
            "within_one_frame": int(np.sum(np.abs(frames) <= 1.0)),
            "confidence_min": round(min(r["confidence"] for r in ok), 3)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--specimens", type=int, default=4)
    args = parser.parse_args()
    start = time.perf_counter()
    result: dict = {"benchmark": "sync", "command": "python benchmarks/sync.py", "machine": machine(),
                    "tracking_noise_px": TRACKING_NOISE_PX, "materials": {}}
    for material in ("nylon", "nitinol"):
        configured = load_params(REPO / "params.yaml", material).track.sync
        variants = {"configured": configured,
                    "power": configured.model_copy(update={"reference": "power"}),
                    "power_no_delay": configured.model_copy(update={"reference": "power", "delay_s": 0.0,
                                                                    "min_confidence": 1.0}),
                    "resistance": configured.model_copy(update={"reference": "resistance"})}
        rows: dict[str, list[dict]] = {name: [] for name in variants}
        for name, data in (("default", None), ("tiny", profile("tiny"))):
            for specimen in range(args.specimens):
                acq = (load_params(REPO / "params.yaml", material) if data is None
                       else parse_params(data, material=material)).acquire
                acq = acq.model_copy(update={"seed": acq.seed + specimen})
                dose = 0.0
                for session in protocols.recording_plan(acq):
                    signals = bench_signals(material, specimen, session, dose, acq.log_rate_hz)
                    dose += protocols.energy_j(session.schedule)
                    for variant, settings in variants.items():
                        row = {"profile": name, "specimen": specimen, "session": session.name, **estimate(signals,
                                                                                                     settings)}
                        rows[variant].append(row)
                    print(material, name, specimen, session.name,
                          {v: rows[v][-1].get("error_frames", "refused") for v in variants}, flush=True)
        result["materials"][material] = {
            "configured": configured.model_dump(),
            "summary": {v: summarize(r) for v, r in rows.items()},
            "lag_s": summarize(rows["power_no_delay"]).get("error_s_range"), "sessions": rows}
    result["seconds"] = round(time.perf_counter() - start, 1)
    path = save("sync", result)
    for material, m in result["materials"].items():
        for variant, s in m["summary"].items():
            print(f"{material:8s} {variant:15s} {s}")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
