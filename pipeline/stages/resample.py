"""resample: each session's track and power log joined onto one uniform clock (``resample.rate_hz``).

Reads ``data/raw/<material>/`` and ``data/interim/<material>/track/``; writes
``data/interim/<material>/timeseries/<session>.parquet`` (schema in :mod:`pipeline.resampling`),
``plots/<material>/resample/`` (paper Fig. 2A/2B per session) and ``metrics/<material>/resample.json``. The video's
offset on the log clock is ``session.json``'s, or for ``"auto"`` the track stage's estimate
(``data/interim/<material>/track/<session>.sync.json``); the metrics record which, per session.
"""

from __future__ import annotations

import argparse

from pipeline.config import Params
from pipeline.contract import ContractError, load_session, session_folders
from pipeline.errors import StageError
from pipeline.io import atomic_dir, read_checked_parquet, write_json
from pipeline.paths import MaterialPaths
from pipeline.plots import resample as figures
from pipeline.plots import save
from pipeline.resampling import CoverageError, resample
from pipeline.stages._cli import run_stage
from pipeline.vision.measure import TRACK_COLUMNS
from pipeline.vision.sync import video_offset


def resample_all(params: Params, paths: MaterialPaths) -> dict:
    material, cfg = params.bench.material, params.resample
    folders = session_folders(paths.raw)
    if not folders:
        raise ContractError(f"{paths.raw}: no sessions (run the acquire stage first)")
    summary = {}
    with atomic_dir(paths.timeseries) as tmp, atomic_dir(paths.plots("resample")) as plots:
        for folder in folders:
            session = load_session(folder, check_media=False)
            track_path = paths.track / f"{session.meta.session}.parquet"
            track = read_checked_parquet(track_path, TRACK_COLUMNS, "run the track stage first", StageError).to_pandas()
            offset, offset_source = video_offset(session, paths.track)  # "auto": the track stage's estimate
            try:
                series = resample(track, session.power_log, offset, cfg.rate_hz, cfg.max_gap_s,
                                  str(folder / session.meta.power_log))
            except CoverageError as exc:
                raise StageError(f"{folder}: {exc}") from None
            series.to_parquet(tmp / f"{session.meta.session}.parquet", engine="pyarrow", index=False)
            save(figures.session(series, session.meta.session), plots / f"{session.meta.session}.png")
            summary[session.meta.session] = {"samples": len(series), "invalid": int((~series.valid).sum()),
                                             "duration_s": round(float(series.t_s.iloc[-1] - series.t_s.iloc[0]), 3),
                                             "video_start_in_log_s": round(offset, 6),
                                             "video_start_source": offset_source}
    metrics = {"material": material, "rate_hz": cfg.rate_hz, "sessions": summary}
    write_json(paths.metrics("resample"), metrics)
    return metrics


def main(argv: list[str] | None = None) -> int:
    def body(params: Params, paths: MaterialPaths, args: argparse.Namespace) -> None:
        m = resample_all(params, paths)
        total = sum(s["samples"] for s in m["sessions"].values())
        print(f"resample: {len(m['sessions'])} sessions, {total} samples at {m['rate_hz']} Hz")

    return run_stage("resample", __doc__.split("\n")[0], body, argv)


if __name__ == "__main__":
    raise SystemExit(main())
