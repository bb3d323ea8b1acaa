"""denoise: every transition of every session τ-fitted (paper Fig. 3), one row per transition.

Reads ``data/interim/<material>/timeseries/``; writes ``data/processed/<material>/segments.parquet`` (schema in
``docs/data-contract.md``), ``trajectories.parquet`` (measured and fitted samples of every transition),
``metrics/<material>/denoise.json`` and ``plots/<material>/denoise/``. Fails when more than ``denoise.max_rejected_fraction`` of the
transitions are rejected, listing them.
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from pipeline.config import DenoiseSection, Params  # noqa: E402
from pipeline.contract import find_sessions, load_session  # noqa: E402
from pipeline.fit import FitSettings, exponential, fit_segments, split_transitions  # noqa: E402
from pipeline.io import atomic_dir, read_checked_parquet, write_json  # noqa: E402
from pipeline.paths import INTERIM_DIR, PROCESSED_DIR, RAW_DIR, metrics_file, plots_dir  # noqa: E402
from pipeline.resampling import TIMESERIES_COLUMNS  # noqa: E402
from pipeline.stages._cli import StageError, run_stage  # noqa: E402

SEGMENT_COLUMNS = ("session", "dwell_s", "index", "t0_s", "duration_s", "p_before_w", "p_from_w", "p_to_w", "direction",
                   "prev_direction", "di_mm",
                   "df_mm", "tau_s", "tau_se_s", "delay_s", "rmse_mm", "r2", "n_points", "monotonicity", "status", "reason")


def fit_settings(cfg: DenoiseSection) -> FitSettings:
    return FitSettings(min_points=cfg.min_points, min_valid_fraction=cfg.min_valid_fraction, flat_mm=cfg.flat_mm,
                       min_monotonicity=cfg.min_monotonicity, min_r2=cfg.min_r2, tau_min_s=cfg.tau_bounds_s[0],
                       tau_max_s=cfg.tau_bounds_s[1], max_delay_s=cfg.max_delay_s)


def load_series(material: str) -> dict[str, tuple[pd.DataFrame, float | None]]:
    """Each session's time series with its nominal dwell (from the session's protocol, when it states one)."""
    folder = INTERIM_DIR / material / "timeseries"
    files = sorted(folder.glob("*.parquet"))
    if not files:
        raise StageError(f"{folder}: no time series (run the resample stage first)")
    dwells = {f.name: load_session(f, check_media=False).meta.protocol.get("dwell_s")
              for f in find_sessions(RAW_DIR) if f.parent.name == material}
    out = {}
    for path in files:
        series = read_checked_parquet(path, TIMESERIES_COLUMNS, "run the resample stage first", StageError).to_pandas()
        if series.empty:
            raise StageError(f"{path}: the session's time series is empty (no samples to fit)")
        out[path.stem] = (series, dwells.get(path.stem))
    return out


def denoise(params: Params) -> dict:
    material, cfg = params.bench.material, params.denoise
    settings = fit_settings(cfg)
    rows, traj, warnings = [], [], []
    all_segments, all_dwells = [], []
    for name, (series, dwell) in load_series(material).items():
        displacement = series.displacement_mm.where(series.valid).to_numpy()
        segments = split_transitions(series.t_s.to_numpy(), series.set_power_w.to_numpy(), displacement, name)
        if not segments:
            warnings.append(f"{name}: the set power never changes, so the session has no transitions")
            continue
        durations = np.array([s.t[-1] + (s.t[1] - s.t[0] if len(s.t) > 1 else 0.0) for s in segments])
        nominal = float(dwell) if dwell else float(np.median(durations))
        all_segments += segments
        all_dwells += [nominal] * len(segments)
    if not all_segments:
        raise StageError("no transitions in any session: " + "; ".join(warnings))
    results = fit_segments(all_segments, settings)
    previous: dict[str, object] = {}
    for seg, res, dwell in zip(all_segments, results, all_dwells):
        step = float(seg.t[1] - seg.t[0]) if len(seg.t) > 1 else 0.0
        before = previous.get(seg.session)  # the transition before this one: which branch the actuator is on
        previous[seg.session] = seg
        rows.append({"session": seg.session, "dwell_s": dwell, "index": seg.index, "t0_s": seg.t0_s,
                     "duration_s": float(seg.t[-1] + step), "p_before_w": before.p_from if before else seg.p_from,
                     "p_from_w": seg.p_from, "p_to_w": seg.p_to, "direction": seg.direction,
                     "prev_direction": before.direction if before else "rest", "di_mm": res.di, "df_mm": res.df, "tau_s": res.tau,
                     "tau_se_s": res.tau_se, "delay_s": res.delay, "rmse_mm": res.rmse, "r2": res.r2, "n_points": res.n_points,
                     "monotonicity": res.monotonicity, "status": res.status, "reason": res.reason})
        fitted = exponential(seg.t, res.di, res.df, res.tau, res.delay) if res.status == "ok" else np.full(len(seg.t), np.nan)
        traj.append(pd.DataFrame({"session": seg.session, "index": seg.index, "t_s": seg.t, "measured_mm": seg.y,
                                  "fitted_mm": fitted}))
    segments = pd.DataFrame(rows, columns=list(SEGMENT_COLUMNS))
    rejected = segments[segments.status != "ok"]
    share = len(rejected) / len(segments)
    if share > cfg.max_rejected_fraction:
        listing = "; ".join(f"{r.session}/{r.index} ({r.p_from_w:g}→{r.p_to_w:g} W): {r.reason}"
                            for r in rejected.head(10).itertuples())
        raise StageError(f"{len(rejected)} of {len(segments)} transitions rejected ({share:.1%} > "
                         f"denoise.max_rejected_fraction = {cfg.max_rejected_fraction:.1%}): {listing}"
                         + (" …" if len(rejected) > 10 else ""))

    ok = segments[segments.status == "ok"]
    with atomic_dir(PROCESSED_DIR / material / "denoise") as out, atomic_dir(plots_dir(material, "denoise")) as plots:
        segments.to_parquet(out / "segments.parquet", engine="pyarrow", index=False)
        pd.concat(traj, ignore_index=True).to_parquet(out / "trajectories.parquet", engine="pyarrow", index=False)
        draw_figures(segments, traj, plots)
    tau_stats = {d: {"count": int(len(g)), "min_s": round(float(g.tau_s.min()), 3),
                     "median_s": round(float(g.tau_s.median()), 3), "max_s": round(float(g.tau_s.max()), 3),
                     "median_delay_s": round(float(g.delay_s.median()), 3)}
                 for d, g in ok.groupby("direction")}
    metrics = {"material": material, "transitions": len(segments), "accepted": len(ok), "rejected": len(rejected),
               "rejected_fraction": round(share, 4),
               "rejected_by_reason": dict(Counter(r.split(" (")[0] for r in rejected.reason)),
               "tau_by_direction": tau_stats, "median_r2": round(float(ok.r2.median()), 5),
               "median_rmse_mm": round(float(ok.rmse_mm.median()), 5), "warnings": warnings}
    write_json(metrics_file(material, "denoise"), metrics)
    return metrics


def _bin_width(top_w: float) -> float:
    """A round bin width giving ~20 bins up to ``top_w`` (0.2 W for 4 W)."""
    raw = max(top_w, 1e-6) / 20
    exponent = 10 ** np.floor(np.log10(raw))
    return float(min((m * exponent for m in (1, 2, 5, 10) if m * exponent >= raw), default=raw))


def draw_figures(segments: pd.DataFrame, traj: list[pd.DataFrame], plots: Path) -> None:
    """Paper Fig. 3A–D, plus DVC plot data."""
    ok = segments[segments.status == "ok"]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    for ax, direction in zip(axes, ("heating", "cooling")):
        group = ok[ok.direction == direction]
        if group.empty:
            continue
        pick = group.loc[(group.df_mm - group.di_mm).abs().idxmax()]
        t = next(t for t in traj if t.session.iloc[0] == pick.session and t["index"].iloc[0] == pick["index"])
        ax.plot(t.t_s, t.measured_mm, ".", ms=2, color="0.5", label="measured")
        ax.plot(t.t_s, t.fitted_mm, color="tab:red", label=f"fit, τ = {pick.tau_s:.1f} s, delay {pick.delay_s:.1f} s")
        ax.set(xlabel="time from the step (s)", ylabel="displacement (mm)",
               title=f"{direction}: {pick.p_from_w:g} → {pick.p_to_w:g} W")
        ax.legend(fontsize=8)
    fig.suptitle("Fig. 3A: denoising by the exponential fit")
    fig.tight_layout()
    fig.savefig(plots / "fig3a_fit.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(5, 3.4))
    bins = np.linspace(0, max(1.0, float(ok.tau_s.max())), 30)
    for direction, group in ok.groupby("direction"):
        ax.hist(group.tau_s, bins=bins, alpha=0.6, label=direction)
    ax.set(xlabel="τ (s)", ylabel="transitions", title="Fig. 3B: fitted τ")
    ax.legend()
    fig.tight_layout()
    fig.savefig(plots / "fig3b_tau.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(5, 3.4))
    top = float(ok.p_to_w.max()) if len(ok) else 1.0
    width = _bin_width(top)  # the paper's 0.2 W for nylon's 0–4 W; scaled for other materials
    ax.hist(ok.p_to_w, bins=np.arange(0, top + 2 * width, width), color="tab:green", edgecolor="white")
    ax.set(xlabel="target power (W)", ylabel="transitions", title=f"Fig. 3C: power in the dataset ({width:g} W bins)")
    fig.tight_layout()
    fig.savefig(plots / "fig3c_power.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 3.8))
    for seg in ok.itertuples():
        t = np.linspace(0, seg.duration_s, 100)
        ax.plot(t, exponential(t, seg.di_mm, seg.df_mm, seg.tau_s, seg.delay_s), lw=0.5,
                color="tab:red" if seg.direction == "heating" else "tab:blue", alpha=0.6)
    ax.set(xlabel="time from the step (s)", ylabel="displacement (mm)",
           title="Fig. 3D: denoised trajectories (red heating, blue cooling)")
    fig.tight_layout()
    fig.savefig(plots / "fig3d_trajectories.png", dpi=110)
    plt.close(fig)
    segments[["session", "index", "direction", "p_from_w", "p_to_w", "di_mm", "df_mm", "tau_s", "delay_s", "r2",
              "status"]] \
        .to_csv(plots / "segments.csv", index=False, float_format="%.6g")


def main(argv: list[str] | None = None) -> int:
    def body(params: Params, args: argparse.Namespace) -> None:
        m = denoise(params)
        print(f"denoise: {m['accepted']} of {m['transitions']} transitions accepted "
              f"({m['rejected_fraction']:.1%} rejected: {m['rejected_by_reason']})")
        for warning in m["warnings"]:
            print(f"denoise: warning: {warning}")

    return run_stage("denoise", __doc__.split("\n")[0], body, argv)


if __name__ == "__main__":
    raise SystemExit(main())
