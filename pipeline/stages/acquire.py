"""acquire: record the training-data protocol (paper Fig. 2A) into ``data/raw/<material>/<session>/``.

``source: bench`` runs protocol (c) on the simulated bench, one session per dwell time, sessions in parallel
processes; ``source: recorded`` validates real sessions under ``recorded_dir`` against the raw data contract
and copies them in (the originals are never modified). Either way the output is replaced only when
complete.
"""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path
from typing import Any

from tqdm import tqdm

from pipeline.bench import bench_for, protocols
from pipeline.bench.recorder import Instrument, SessionResult, record_session
from pipeline.config import AcquireSection, BenchSection, Params
from pipeline.contract import ContractError, load_session
from pipeline.errors import StageError
from pipeline.io import atomic_dir, write_json
from pipeline.parallel import Progress, run_parallel
from pipeline.paths import MaterialPaths
from pipeline.stages._cli import run_stage


def _record_one(job: dict, progress: Progress | None) -> SessionResult:
    actuator, camera = bench_for(job["bench"])
    return record_session(job["name"], job["bench"].material, actuator, camera, job["schedule"], job["protocol"],
                          job["seed"], Path(job["raw"]), Path(job["truth"]),
                          Instrument(log_rate_hz=job["log_rate_hz"]), progress, job["start_dose_j"])


def recording_sessions(acq: AcquireSection) -> list[protocols.RecordingSession]:
    """The default protocol's sessions (one per dwell), in recording order."""
    sessions = protocols.recording_plan(acq)
    if len({s.name for s in sessions}) != len(sessions):
        raise StageError(f"acquire.dwells_s has repeated values {acq.dwells_s}; each dwell is one session")
    return sessions


def simulate_sessions(bench: BenchSection, acq: AcquireSection, raw_root: Path, truth_root: Path,
                      show_progress: bool = True) -> list[SessionResult]:
    """Record one bench session per dwell into ``raw_root`` / ``truth_root`` (both already empty).

    The sessions are one specimen recorded one after another: each starts as old as the ones before made it.
    """
    _, camera = bench_for(bench)  # validate before forking
    jobs: list[dict[str, Any]] = []
    dose = 0.0
    for session in recording_sessions(acq):
        schedule = session.schedule
        protocol = {"name": "transitions", "levels_w": sorted(set(schedule.levels.tolist())),
                    "dwell_s": session.dwell_s, "precondition_s": acq.precondition_s,
                    "sequence_w": schedule.levels.tolist(), "start_dose_j": round(dose, 3),
                    "specimen": bench.specimen, "bench_profile": bench.profile}
        jobs.append({"name": session.name, "bench": bench, "schedule": schedule, "protocol": protocol,
                     "seed": session.seed, "log_rate_hz": acq.log_rate_hz, "start_dose_j": dose,
                     "raw": str(raw_root / session.name), "truth": str(truth_root / session.name)})
        dose += protocols.energy_j(schedule)
    jobs.sort(key=lambda j: -j["schedule"].total_s)  # longest first balances the workers
    total_frames = int(sum(j["schedule"].total_s for j in jobs) * camera.fps)
    return run_parallel(_record_one, jobs, total_frames, "acquire", "frame", acq.workers, show_progress)


def copy_recorded(source: Path, raw_root: Path, show_progress: bool = True) -> list[SessionResult]:
    """Validate every session of ``source`` (``recorded_dir/<material>/``) and copy it into ``raw_root``."""
    # every sub-folder is a session: one without its metadata is reported, not skipped
    folders = sorted(f for f in source.iterdir() if f.is_dir() and not f.name.startswith(".")) \
        if source.is_dir() else []
    if not folders:
        raise ContractError(f"{source}: no session folders (expected {source}/<session>/session.json)")
    results = []
    for folder in tqdm(folders, desc="validate", unit="session", disable=not show_progress):
        session = load_session(folder)
        shutil.copytree(folder, raw_root / folder.name)
        video_bytes = session.video_path.stat().st_size if session.video_path else 0
        duration = float(session.power_log["t_s"].iloc[-1] - session.power_log["t_s"].iloc[0])
        results.append(SessionResult(folder.name, raw_root / folder.name, session.meta.frame_count or 0,
                                     video_bytes, duration))
    return results


def acquire(params: Params, paths: MaterialPaths, show_progress: bool = True) -> dict:
    """Run the stage; returns the metrics it writes to ``metrics/<material>/acquire.json``."""
    acq, material = params.acquire, params.bench.material
    start = time.perf_counter()
    with atomic_dir(paths.raw) as raw_tmp, atomic_dir(paths.truth) as truth_tmp:
        if acq.source == "bench":
            results = simulate_sessions(params.bench, acq, raw_tmp, truth_tmp, show_progress)
        else:
            results = copy_recorded(paths.recorded(acq.recorded_dir), raw_tmp, show_progress)
            (truth_tmp / "NO_GROUND_TRUTH.txt").write_text("recorded sessions carry no ground truth\n")
        for r in results:  # the contract holds for what we wrote, too
            load_session(raw_tmp / r.name, check_media=False)
    elapsed = time.perf_counter() - start
    metrics = {
        "source": acq.source, "material": material, "sessions": len(results),
        "frames": int(sum(r.frames for r in results)),
        "video_mb": round(sum(r.video_bytes for r in results) / 1e6, 3),
        "recorded_hours": round(sum(r.duration_s for r in results) / 3600, 4),
        "elapsed_s": round(elapsed, 2),
    }
    write_json(paths.metrics("acquire"), metrics)
    return metrics


def main(argv: list[str] | None = None) -> int:
    def body(params: Params, paths: MaterialPaths, args: argparse.Namespace) -> None:
        m = acquire(params, paths, show_progress=not args.quiet)
        print(f"acquire: {m['sessions']} sessions, {m['frames']} frames, {m['video_mb']} MB video, "
              f"{m['elapsed_s']} s")

    return run_stage("acquire", __doc__.split("\n")[0], body, argv, progress=True)


if __name__ == "__main__":
    raise SystemExit(main())
