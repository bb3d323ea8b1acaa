"""resample: each session's track and power log joined onto one uniform clock (``resample.rate_hz``).

Reads ``data/raw/<material>/`` and ``data/interim/<material>/track/``; writes
``data/interim/<material>/timeseries/<session>.parquet`` (schema in :mod:`pipeline.resampling`) and
``metrics/<material>/resample.json``.
"""

from __future__ import annotations

import argparse

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from pipeline.config import Params
from pipeline.contract import ContractError, find_sessions, load_session
from pipeline.io import atomic_dir, read_checked_parquet, write_json
from pipeline.paths import INTERIM_DIR, RAW_DIR, metrics_file, plots_dir
from pipeline.resampling import CoverageError, resample
from pipeline.stages._cli import StageError, run_stage
from pipeline.vision.measure import TRACK_COLUMNS


def plot_session(series: pd.DataFrame, name: str, path) -> None:
    """Paper Fig. 2A/2B for one session: the power array applied, and the displacement it produced."""
    fig, (ax_p, ax_d) = plt.subplots(2, 1, figsize=(10, 4.8), sharex=True)
    minutes = series.t_s / 60
    ax_p.step(minutes, series.set_power_w, where="post", lw=0.7, color="tab:red")
    ax_p.set(ylabel="set power (W)", title=f"{name}: input power array (Fig. 2A) and response (Fig. 2B)")
    ax_d.plot(minutes, series.displacement_mm, lw=0.5, color="tab:blue")
    ax_d.set(xlabel="time (min)", ylabel="displacement (mm)")
    fig.tight_layout()
    fig.savefig(path, dpi=110, format="png")
    plt.close(fig)


def resample_all(params: Params) -> dict:
    material, cfg = params.bench.material, params.resample
    folders = [f for f in find_sessions(RAW_DIR) if f.parent.name == material]
    if not folders:
        raise ContractError(f"{RAW_DIR / material}: no sessions (run the acquire stage first)")
    track_dir = INTERIM_DIR / material / "track"
    summary = {}
    with atomic_dir(INTERIM_DIR / material / "timeseries") as tmp, atomic_dir(plots_dir(material, "resample")) as plots:
        for folder in folders:
            session = load_session(folder, check_media=False)
            track_path = track_dir / f"{session.meta.session}.parquet"
            track = read_checked_parquet(track_path, TRACK_COLUMNS, "run the track stage first", StageError).to_pandas()
            try:
                series = resample(track, session.power_log, session.meta.video_start_in_log_s, cfg.rate_hz,
                                  cfg.max_gap_s, str(folder / session.meta.power_log))
            except CoverageError as exc:
                raise StageError(f"{folder}: {exc}") from None
            series.to_parquet(tmp / f"{session.meta.session}.parquet", engine="pyarrow", index=False)
            plot_session(series, session.meta.session, plots / f"{session.meta.session}.png")
            summary[session.meta.session] = {"samples": len(series), "invalid": int((~series.valid).sum()),
                                             "duration_s": round(float(series.t_s.iloc[-1] - series.t_s.iloc[0]), 3)}
    metrics = {"material": material, "rate_hz": cfg.rate_hz, "sessions": summary}
    write_json(metrics_file(material, "resample"), metrics)
    return metrics


def main(argv: list[str] | None = None) -> int:
    def body(params: Params, args: argparse.Namespace) -> None:
        m = resample_all(params)
        total = sum(s["samples"] for s in m["sessions"].values())
        print(f"resample: {len(m['sessions'])} sessions, {total} samples at {m['rate_hz']} Hz")

    return run_stage("resample", __doc__.split("\n")[0], body, argv)


if __name__ == "__main__":
    raise SystemExit(main())
