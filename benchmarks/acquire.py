"""Benchmark: the full default acquisition (protocol (c), 3 sessions, ≈2.75 h of recording, ≈300k frames).

Goal (issue 2): ≤ 180 s on a 2-core machine with ≤ 300 MB of raw video in total.
Run: ``.venv/bin/python benchmarks/acquire.py`` (from the repository root). Writes
``benchmarks/results/acquire.json`` and figures (a frame of each session, the recorded displacement).
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import cv2
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import pandas as pd
from _common import RESULTS, machine, save

from pipeline.config import load_params
from pipeline.contract import load_session, session_folders
from pipeline.paths import MaterialPaths
from pipeline.stages.acquire import acquire

REPO = Path(__file__).resolve().parents[1]
GOAL_S, GOAL_MB = 180.0, 300.0


def main() -> int:
    params = load_params(REPO / "params.yaml")
    with tempfile.TemporaryDirectory() as tmp:
        paths = MaterialPaths(params.bench.material, Path(tmp))
        start = time.perf_counter()
        metrics = acquire(params, paths, show_progress=True)
        wall = time.perf_counter() - start
        sessions = session_folders(paths.raw)
        RESULTS.mkdir(parents=True, exist_ok=True)
        fig, axes = plt.subplots(1, len(sessions), figsize=(3 * len(sessions), 4))
        for ax, folder in zip(list(getattr(axes, "flat", [axes])), sessions):
            cap = cv2.VideoCapture(str(load_session(folder).video_path))
            cap.set(cv2.CAP_PROP_POS_FRAMES, 3000)
            _ok, frame = cap.read()
            cap.release()
            ax.imshow(frame[..., ::-1])
            ax.set_title(folder.name, fontsize=9)
            ax.axis("off")
        fig.tight_layout()
        fig.savefig(RESULTS / "acquire_frames.png", dpi=100)
        fig, ax = plt.subplots(figsize=(10, 3.5))
        for folder in sessions:
            truth = pd.read_parquet(paths.truth / folder.name / "truth.parquet")
            ax.plot(truth.t_log_s[::30] / 60, truth.displacement_mm[::30], lw=0.6, label=folder.name)
        ax.set(xlabel="time (min)", ylabel="displacement (mm)", title="recorded sessions (bench ground truth)")
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(RESULTS / "acquire_displacement.png", dpi=100)
    result = {
        "benchmark": "acquire", "command": "python benchmarks/acquire.py", "machine": machine(),
        "sessions": metrics["sessions"], "frames": metrics["frames"], "recorded_hours": metrics["recorded_hours"],
        "wall_s": round(wall, 2), "frames_per_s": round(metrics["frames"] / wall, 1),
        "video_mb": metrics["video_mb"], "goal_wall_s": GOAL_S, "goal_video_mb": GOAL_MB,
        "meets_goal": bool(wall <= GOAL_S and metrics["video_mb"] <= GOAL_MB),
    }
    save("acquire", result)
    print(f"acquire: {result['frames']} frames in {result['wall_s']} s = {result['frames_per_s']} frames/s; "
          f"{result['video_mb']} MB video (goal ≤ {GOAL_S:.0f} s, ≤ {GOAL_MB:.0f} MB): "
          f"{'met' if result['meets_goal'] else 'MISSED'}")
    return 0 if result["meets_goal"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
