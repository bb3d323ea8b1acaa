"""Benchmark: tracking the full default recording (≈300k frames, 3 sessions) against the bench's ground truth.

Goals (issue 3): RMS displacement error ≤ 0.1 px, and decode + track at ≥ 1,000 frames/s on a 2-core machine.
In the same run, whole-frame template matching (no search window) on the same frames of one session, for the
speed ratio. Uses ``data/raw`` and ``data/bench_truth`` when ``dvc repro`` made them, else records them first.
Run: ``.venv/bin/python benchmarks/track.py`` (from the repository root).
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import cv2
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from _common import RESULTS, machine, save

from pipeline.config import TrackSection, load_params
from pipeline.contract import load_session, session_folders
from pipeline.paths import MaterialPaths
from pipeline.stages.acquire import acquire
from pipeline.stages.track import track
from pipeline.vision.tracking import MarkerTracker, whole_frame_locate

REPO = Path(__file__).resolve().parents[1]
GOAL_RMS_PX, GOAL_FPS = 0.1, 1000.0
BASELINE_FRAMES = 6000


def rms_error_px(tracked_y: np.ndarray, truth_y: np.ndarray) -> float:
    err = tracked_y - truth_y
    err = err[np.isfinite(err)]
    return float(np.sqrt(np.mean((err - np.median(err)) ** 2)))


def baseline_comparison(folder: Path, settings: TrackSection, truth: pd.DataFrame) -> dict:
    """Windowed tracker vs whole-frame matching on the first BASELINE_FRAMES frames, one process each."""
    session = load_session(folder)
    meta = session.meta
    cap = cv2.VideoCapture(str(session.video_path))
    frames = []
    for _ in range(BASELINE_FRAMES):
        _ok, f = cap.read()
        frames.append(cv2.cvtColor(f, cv2.COLOR_BGR2GRAY))
    cap.release()
    x, y, w, h = meta.marker_roi_px
    template = frames[0][y:y + h, x:x + w]
    start = time.perf_counter()
    tracker = MarkerTracker(frames[0], tuple(meta.marker_roi_px), settings)
    windowed = np.array([tracker.locate(f).y for f in frames])
    t_windowed = time.perf_counter() - start
    start = time.perf_counter()
    whole = np.array([whole_frame_locate(f, template, settings.subpixel)[1] for f in frames])
    t_whole = time.perf_counter() - start
    ty = truth.marker_y_px.to_numpy()[:BASELINE_FRAMES]
    return {"frames": BASELINE_FRAMES, "session": folder.name,
            "windowed_match_fps": round(BASELINE_FRAMES / t_windowed, 1),
            "whole_frame_match_fps": round(BASELINE_FRAMES / t_whole, 1),
            "speed_ratio": round(t_whole / t_windowed, 2),
            "windowed_rms_px": round(rms_error_px(windowed, ty), 4),
            "whole_frame_rms_px": round(rms_error_px(whole, ty), 4)}


def main() -> int:
    params = load_params(REPO / "params.yaml")
    settings = params.track
    material = params.bench.material
    data_root = REPO
    tmp = None
    if not session_folders(MaterialPaths(material, REPO).raw):
        tmp = tempfile.TemporaryDirectory()
        data_root = Path(tmp.name)
        print("no data/raw here: recording the default protocol first")
        acquire(params, MaterialPaths(material, data_root))
    work = tempfile.TemporaryDirectory()
    paths = MaterialPaths(material, Path(work.name))
    paths.raw.parent.mkdir(parents=True)
    os.symlink(MaterialPaths(material, data_root).raw, paths.raw)

    start = time.perf_counter()
    metrics = track(params, paths, show_progress=True)
    wall = time.perf_counter() - start

    per_session, all_err_px = {}, []
    fig, axes = plt.subplots(len(metrics["sessions"]), 1, figsize=(10, 2.4 * len(metrics["sessions"])), squeeze=False)
    for ax, name in zip(axes[:, 0], sorted(metrics["sessions"])):
        table = pd.read_parquet(paths.track / f"{name}.parquet")
        truth = pd.read_parquet(data_root / "data/bench_truth" / params.bench.material / name / "truth.parquet")
        err = table.y_px.to_numpy() - truth.marker_y_px.to_numpy()
        err = err - np.nanmedian(err)
        all_err_px.append(err[np.isfinite(err)])
        rms = float(np.sqrt(np.nanmean(err**2)))
        mm_per_px = metrics["sessions"][name]["mm_per_px"]
        per_session[name] = {"frames": len(table), "rms_px": round(rms, 4), "rms_mm": round(rms * mm_per_px, 5),
                             "max_abs_px": round(float(np.nanmax(np.abs(err))), 4)}
        ax.plot(table.t_s[::10] / 60, err[::10], lw=0.3)
        ax.set(ylabel="error (px)", title=f"{name}: tracked − true marker row (RMS {rms:.3f} px)")
    axes[-1, 0].set_xlabel("time (min)")
    fig.tight_layout()
    RESULTS.mkdir(parents=True, exist_ok=True)
    fig.savefig(RESULTS / "track_error.png", dpi=100)
    errors = np.concatenate(all_err_px)
    rms_px = float(np.sqrt(np.mean(errors**2)))
    mm_per_px = next(iter(metrics["sessions"].values()))["mm_per_px"]
    first = sorted(metrics["sessions"])[0]
    truth_first = pd.read_parquet(data_root / "data/bench_truth" / params.bench.material / first / "truth.parquet")
    baseline = baseline_comparison(data_root / "data/raw" / params.bench.material / first, settings, truth_first)

    result = {"benchmark": "track", "command": "python benchmarks/track.py", "machine": machine(),
              "frames": metrics["frames"], "wall_s": round(wall, 2), "frames_per_s": round(metrics["frames"] / wall, 1),
              "rms_px": round(rms_px, 4), "rms_mm": round(rms_px * mm_per_px, 5), "lost": metrics["lost"],
              "sessions": per_session, "baseline_whole_frame": baseline,
              "goal_rms_px": GOAL_RMS_PX, "goal_frames_per_s": GOAL_FPS,
              "meets_goal": bool(rms_px <= GOAL_RMS_PX and metrics["frames"] / wall >= GOAL_FPS)}
    save("track", result)
    print(f"track: {result['frames']} frames in {result['wall_s']} s = {result['frames_per_s']} frames/s "
          f"(decode + track, {os.cpu_count()} cores); RMS error {result['rms_px']} px = {result['rms_mm']} mm")
    print(f"baseline on {baseline['frames']} frames of {baseline['session']}: windowed "
          f"{baseline['windowed_match_fps']} vs whole-frame {baseline['whole_frame_match_fps']} matches/s "
          f"(ratio {baseline['speed_ratio']}×; RMS {baseline['windowed_rms_px']} vs "
          f"{baseline['whole_frame_rms_px']} px)")
    print(f"goal: RMS ≤ {GOAL_RMS_PX} px and ≥ {GOAL_FPS:.0f} frames/s: {'met' if result['meets_goal'] else 'MISSED'}")
    work.cleanup()
    if tmp:
        tmp.cleanup()
    return 0 if result["meets_goal"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
