"""Speed of the bench camera's video (``pipeline.bench.camera.write_video``): rendering and encoding its frames, most of
the acquire stage's time.

The baseline is ``camera.py`` at ``--baseline`` (default ``8c0a41b``, before the lens remapped only the load's
window), imported from git into this process; the two write the same video alternately, ``--rounds`` times, and
each keeps its best time. The videos must be byte for byte the same (the tracking downstream sees the same pixels).
Also reported: the render alone per frame, baseline and current (each's best of ``--rounds``; every 7th frame
compared), and the encoder alone.

Run: ``.venv/bin/python benchmarks/render.py [--baseline 8c0a41b] [--frames 3000] [--rounds 3]``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from _common import machine, module_at, save

from pipeline.bench import build_bench
from pipeline.bench import camera as current


def marker_path(cam: current.CameraParams, frames: int) -> tuple[np.ndarray, np.ndarray]:
    """A load moving up and down by ~60 px and swaying a pixel: the rows and sideways offsets of every frame."""
    t = np.arange(frames) / cam.fps
    return cam.rest_y_px - 30.0 * (1.0 - np.cos(2 * np.pi * t / 40.0)), 0.8 * np.sin(2 * np.pi * t / 1.6)


def timed_video(module, cam, rows: np.ndarray, sway: np.ndarray, folder: Path) -> tuple[float, bytes]:
    """Seconds to write the video with ``module``'s ``write_video``, and the file's bytes."""
    path = folder / f"{module.__name__}.mp4"
    started = time.perf_counter()
    module.write_video(path, cam, rows, np.random.default_rng(7), marker_dx_px=sway)
    return time.perf_counter() - started, path.read_bytes()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--baseline", default="8c0a41b", help="the commit whose camera.py is the baseline")
    ap.add_argument("--frames", type=int, default=3000)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    cv2.setNumThreads(1)  # as in the acquire stage's worker processes
    old = module_at(args.baseline, "pipeline/bench/camera.py", "baseline_camera")
    _, cam = build_bench("nylon")
    rows, sway = marker_path(cam, args.frames)
    folder = Path(tempfile.mkdtemp(prefix="render-"))
    best = {"current": float("inf"), "baseline": float("inf")}
    videos: dict[str, bytes] = {}
    for round_ in range(args.rounds):
        for name, module in (("baseline", old), ("current", current)):
            seconds, videos[name] = timed_video(module, cam, rows, sway, folder)
            best[name] = min(best[name], seconds)
            print(f"round {round_ + 1} {name}: {seconds / args.frames * 1e3:.3f} ms per frame", flush=True)
    render_ms: dict[str, float] = {}
    renderers = {name: module.SceneRenderer(cam, np.random.default_rng(0), float(rows.min()), 1.0)
                 for name, module in (("baseline", old), ("current", current))}
    for _ in range(args.rounds):  # the render alone, each module's best
        for name, renderer in renderers.items():
            started = time.perf_counter()
            for y, dx in zip(rows.tolist(), sway.tolist()):
                frame = renderer.render(y, 10.0, dx)
            render_ms[name] = min(render_ms.get(name, float("inf")),
                                  (time.perf_counter() - started) / args.frames * 1e3)
    frames_identical = all(np.array_equal(renderers["baseline"].render(y, 10.0, dx),
                                          renderers["current"].render(y, 10.0, dx))
                           for y, dx in zip(rows.tolist()[::7], sway.tolist()[::7]))
    writer = cv2.VideoWriter(str(folder / "encode.mp4"), cv2.VideoWriter.fourcc(*cam.codec), cam.fps,
                             (cam.width_px, cam.height_px), isColor=False)
    pixels = cv2.convertScaleAbs(frame)
    started = time.perf_counter()
    for _ in range(args.frames):
        writer.write(pixels)
    writer.release()
    encode_ms = (time.perf_counter() - started) / args.frames * 1e3
    result = {"benchmark": "render", "command": f"python benchmarks/render.py --baseline {args.baseline} --frames "
              f"{args.frames} --rounds {args.rounds}", "machine": machine(),
              "ms_per_frame": round(best["current"] / args.frames * 1e3, 3),
              "baseline_ms_per_frame": round(best["baseline"] / args.frames * 1e3, 3),
              "speedup": round(best["baseline"] / best["current"], 2),
              "video_bytes_identical": videos["current"] == videos["baseline"],
              "render_only_ms_per_frame": round(render_ms["current"], 3),
              "baseline_render_only_ms_per_frame": round(render_ms["baseline"], 3),
              "rendered_frames_identical": frames_identical,
              "encode_only_ms_per_frame (one still frame: a lower bound)": round(encode_ms, 3)}
    for key, value in result.items():
        if key not in ("machine", "command", "benchmark"):
            print(f"{key}: {value}")
    print(f"saved {save('render', result)}")
    return 0 if result["video_bytes_identical"] and frames_identical else 1


if __name__ == "__main__":
    raise SystemExit(main())
