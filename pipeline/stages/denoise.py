"""denoise: every transition of every session τ-fitted (paper Fig. 3), one row per transition.

Reads ``data/interim/<material>/timeseries/``; writes ``data/processed/<material>/denoise/segments.parquet`` (schema
in ``docs/data-contract.md``) and ``trajectories.parquet`` (measured and fitted samples of every transition),
``metrics/<material>/denoise.json`` and ``plots/<material>/denoise/`` (paper Fig. 3A–D). Fails when more than
``denoise.max_rejected_fraction`` of the transitions are rejected, listing them.
"""

from __future__ import annotations

import argparse
from collections import Counter

import numpy as np
import pandas as pd

from pipeline.config import Params
from pipeline.contract import load_session, session_folders
from pipeline.errors import StageError
from pipeline.fit import SEGMENT_COLUMNS, Segment, exponential, fit_segments, split_transitions
from pipeline.io import atomic_dir, read_checked_parquet, write_json
from pipeline.paths import MaterialPaths
from pipeline.plots import denoise as figures
from pipeline.plots import save
from pipeline.resampling import TIMESERIES_COLUMNS
from pipeline.stages._cli import run_stage


def load_series(paths: MaterialPaths) -> dict[str, tuple[pd.DataFrame, float | None]]:
    """Each session's time series with its nominal dwell (from the session's protocol, when it states one)."""
    folder = paths.timeseries
    files = sorted(folder.glob("*.parquet"))
    if not files:
        raise StageError(f"{folder}: no time series (run the resample stage first)")
    dwells = {f.name: load_session(f, check_media=False).meta.protocol.get("dwell_s")
              for f in session_folders(paths.raw)}
    out = {}
    for path in files:
        series = read_checked_parquet(path, TIMESERIES_COLUMNS, "run the resample stage first", StageError).to_pandas()
        if series.empty:
            raise StageError(f"{path}: the session's time series is empty (no samples to fit)")
        out[path.stem] = (series, dwells.get(path.stem))
    return out


def move_state(series: pd.DataFrame, segments: list[Segment], durations: np.ndarray,
               depth: int) -> dict[tuple[str, int], dict]:
    """What the runner knows at each command: the resistance the supply read just before it (the median of V/I over
    the last second, also at rest through the sense current), at the previous command and at rest (the session's
    first second), and the ``depth`` holds before it (power, duration; most recent first; the first hold is the
    session's start)."""
    t, r = series.t_s.to_numpy(), series.resistance_ohm.to_numpy()

    def reading(t0: float) -> float:
        sel = (t >= t0 - 1.0) & (t < t0)
        return float(np.median(r[sel])) if sel.any() else float("nan")

    holds = [(segments[0].p_from, float(segments[0].t0_s))] + [(s.p_to, float(d)) for s, d in zip(segments, durations)]
    rest = float(np.median(r[t <= t[0] + 1.0]))  # the session's first second: the element at rest
    out, previous_r = {}, float("nan")
    for k, seg in enumerate(segments):
        now = reading(seg.t0_s)
        earlier = holds[: k + 1][::-1][:depth]
        earlier += [(earlier[-1][0] if earlier else seg.p_from, 0.0)] * (depth - len(earlier))  # pad: the same level
        out[(seg.session, seg.index)] = {"r_start_ohm": now, "r_prev_start_ohm": previous_r if k else now,
                                         "r_rest_ohm": rest,
                                         "history_w": [p for p, _ in earlier], "history_s": [d for _, d in earlier]}
        previous_r = now
    return out


def denoise(params: Params, paths: MaterialPaths) -> dict:
    material, cfg = params.bench.material, params.denoise
    rows: list[dict] = []
    traj: list[pd.DataFrame] = []
    warnings: list[str] = []
    all_segments: list[Segment] = []
    all_dwells: list[float] = []
    state: dict[tuple[str, int], dict] = {}
    for name, (series, dwell) in load_series(paths).items():
        displacement = series.displacement_mm.where(series.valid).to_numpy()
        found = split_transitions(series.t_s.to_numpy(), series.set_power_w.to_numpy(), displacement, name)
        if not found:
            warnings.append(f"{name}: the set power never changes, so the session has no transitions")
            continue
        durations = np.array([s.t[-1] + (s.t[1] - s.t[0] if len(s.t) > 1 else 0.0) for s in found])
        nominal = float(dwell) if dwell else float(np.median(durations))
        all_segments += found
        all_dwells += [nominal] * len(found)
        state.update(move_state(series, found, durations, cfg.history_moves))
    if not all_segments:
        raise StageError("no transitions in any session: " + "; ".join(warnings))
    results = fit_segments(all_segments, cfg)
    previous: dict[str, Segment] = {}
    for seg, res, dwell in zip(all_segments, results, all_dwells):
        step = float(seg.t[1] - seg.t[0]) if len(seg.t) > 1 else 0.0
        before = previous.get(seg.session)  # the transition before this one: which branch the actuator is on
        previous[seg.session] = seg
        rows.append({"session": seg.session, "dwell_s": dwell, "index": seg.index, "t0_s": seg.t0_s,
                     "duration_s": float(seg.t[-1] + step), "p_before_w": before.p_from if before else seg.p_from,
                     "p_from_w": seg.p_from, "p_to_w": seg.p_to, "direction": seg.direction,
                     "prev_direction": before.direction if before else "rest", "di_mm": res.di, "df_mm": res.df,
                     "tau_s": res.tau, "tau_se_s": res.tau_se, "delay_s": res.delay, "rmse_mm": res.rmse,
                     "r2": res.r2, "n_points": res.n_points,
                     "monotonicity": res.monotonicity, "status": res.status, "reason": res.reason,
                     **state[(seg.session, seg.index)]})
        fitted = exponential(seg.t, res.di, res.df, res.tau, res.delay) if res.status == "ok" \
            else np.full(len(seg.t), np.nan)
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
    with atomic_dir(paths.denoise) as out, atomic_dir(paths.plots("denoise")) as plots:
        segments.to_parquet(out / "segments.parquet", engine="pyarrow", index=False)
        trajectories = pd.concat(traj, ignore_index=True)
        trajectories.to_parquet(out / "trajectories.parquet", engine="pyarrow", index=False)
        save(figures.fig3a_fit(segments, trajectories), plots / "fig3a_fit.png")
        save(figures.fig3b_tau(ok), plots / "fig3b_tau.png")
        save(figures.fig3c_power(ok), plots / "fig3c_power.png")
        save(figures.fig3d_trajectories(ok), plots / "fig3d_trajectories.png")
        segments[["session", "index", "direction", "p_from_w", "p_to_w", "di_mm", "df_mm", "tau_s", "delay_s", "r2",
                  "status"]].to_csv(plots / "segments.csv", index=False, float_format="%.6g")
    tau_stats = {d: {"count": len(g), "min_s": round(float(g.tau_s.min()), 3),
                     "median_s": round(float(g.tau_s.median()), 3), "max_s": round(float(g.tau_s.max()), 3),
                     "median_delay_s": round(float(g.delay_s.median()), 3)}
                 for d, g in ok.groupby("direction")}
    metrics = {"material": material, "transitions": len(segments), "accepted": len(ok), "rejected": len(rejected),
               "rejected_fraction": round(share, 4),
               "rejected_by_reason": dict(Counter(r.split(" (")[0] for r in rejected.reason)),
               "tau_by_direction": tau_stats, "median_r2": round(float(ok.r2.median()), 5),
               "median_rmse_mm": round(float(ok.rmse_mm.median()), 5), "warnings": warnings}
    write_json(paths.metrics("denoise"), metrics)
    return metrics


def main(argv: list[str] | None = None) -> int:
    def body(params: Params, paths: MaterialPaths, args: argparse.Namespace) -> None:
        m = denoise(params, paths)
        print(f"denoise: {m['accepted']} of {m['transitions']} transitions accepted "
              f"({m['rejected_fraction']:.1%} rejected: {m['rejected_by_reason']})")
        for warning in m["warnings"]:
            print(f"denoise: warning: {warning}")

    return run_stage("denoise", __doc__.split("\n")[0], body, argv)


if __name__ == "__main__":
    raise SystemExit(main())
