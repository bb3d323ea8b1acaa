"""track: the load's displacement in every session, by OpenCV template tracking (or Tracker import).

Reads ``data/raw/<material>/<session>/``; writes ``data/interim/<material>/track/<session>.parquet`` (schema in
:mod:`pipeline.vision.measure`) and ``metrics/<material>/track.json`` (per session; a Tracker import also counts its
``tracker_duplicate_frames``, rows sharing a frame index). Sessions run in parallel, one per core. A session
with more lost frames than ``track.max_lost_fraction`` fails the stage (which then writes nothing).

A session whose ``video_start_in_log_s`` is ``"auto"`` also gets that offset estimated from its track and power log
(:mod:`pipeline.vision.sync`, ``track.sync``): written to ``<session>.sync.json`` beside its table (what the resample
stage reads) and to its metrics (``sync``). An ambiguous estimate fails the stage.
"""

from __future__ import annotations

import argparse
from dataclasses import asdict
from pathlib import Path

from pipeline.config import Params
from pipeline.contract import ContractError, load_session, session_folders
from pipeline.errors import StageError
from pipeline.io import atomic_dir, write_json
from pipeline.parallel import Progress, run_parallel
from pipeline.paths import MaterialPaths
from pipeline.stages._cli import run_stage
from pipeline.vision.measure import TrackSummary, measure_session
from pipeline.vision.sync import track_sync
from pipeline.vision.tracker_import import duplicate_frames


def _track_job(job: dict, progress: Progress | None) -> tuple[TrackSummary, dict[str, int]]:
    """Track one session, write its table; its summary and the metrics only a Tracker import has."""
    session = load_session(job["folder"])
    cfg = job["settings"]
    table, summary = measure_session(session, cfg, cfg.prefer, progress)
    if summary.lost_fraction > cfg.max_lost_fraction:
        lost = table.frame[table.flag == "lost"]
        raise StageError(f"{job['folder']}: the marker was lost in {summary.lost} of {summary.frames} frames "
                         f"({summary.lost_fraction:.1%}, limit track.max_lost_fraction = "
                         f"{cfg.max_lost_fraction:.1%}); first lost frames {lost.head(5).tolist()}")
    table.to_parquet(Path(job["out"]), engine="pyarrow", index=False)
    extra = track_sync(session, table, cfg.sync, Path(job["out"]).parent)  # "auto" sessions: the estimated offset
    if summary.method != "tracker":
        return summary, extra
    shared = duplicate_frames(table)
    if shared:
        summary.warnings.append(f"{shared} Tracker rows round to the same frame as the row before (jittered "
                                "times); all are kept, each with its own t_s")
    return summary, {**extra, "tracker_duplicate_frames": shared}


def track(params: Params, paths: MaterialPaths, show_progress: bool = True) -> dict:
    material, cfg = params.bench.material, params.track
    folders = session_folders(paths.raw)
    if not folders:
        raise ContractError(f"{paths.raw}: no sessions to track (run the acquire stage first)")
    sessions = [load_session(f) for f in folders]  # validate everything before any work
    total = sum(s.meta.frame_count or 0 for s in sessions)
    with atomic_dir(paths.track) as tmp:
        jobs = [{"folder": str(s.folder), "settings": cfg, "out": str(tmp / f"{s.meta.session}.parquet")}
                for s in sorted(sessions, key=lambda s: -(s.meta.frame_count or 0))]
        results = run_parallel(_track_job, jobs, total, "track", "frame", cfg.workers, show_progress)
    summaries = [summary for summary, _ in results]
    metrics = {"material": material, "frames": sum(s.frames for s in summaries),
               "lost": sum(s.lost for s in summaries), "reacquired": sum(s.reacquired for s in summaries),
               "sessions": {s.session: {**{k: v for k, v in asdict(s).items() if k != "session"}, **extra}
                            for s, extra in sorted(results, key=lambda r: r[0].session)}}
    write_json(paths.metrics("track"), metrics)
    return metrics


def main(argv: list[str] | None = None) -> int:
    def body(params: Params, paths: MaterialPaths, args: argparse.Namespace) -> None:
        m = track(params, paths, show_progress=not args.quiet)
        print(f"track: {m['frames']} frames in {len(m['sessions'])} sessions, {m['lost']} lost, "
              f"{m['reacquired']} re-acquired")
        for name, s in m["sessions"].items():
            for warning in s["warnings"]:
                print(f"track: warning: {name}: {warning}")
            if "sync" in s:
                print(f"track: {name}: video starts at {s['sync']['video_start_in_log_s']:+.3f} s on the log clock "
                      f"(estimated, confidence {s['sync']['confidence']:.1f})")

    return run_stage("track", __doc__.split("\n")[0], body, argv, progress=True)


if __name__ == "__main__":
    raise SystemExit(main())
