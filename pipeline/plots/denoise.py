"""Paper Fig. 3A–D: the τ-fit of one heating and one cooling transition, fitted τ, power in the dataset, and
every denoised trajectory."""

from __future__ import annotations

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from pipeline.fit import exponential
from pipeline.plots import new_figure


def _bin_width(top_w: float) -> float:
    """A round bin width giving ~20 bins up to ``top_w`` (0.2 W for 4 W)."""
    raw = max(top_w, 1e-6) / 20
    exponent = 10 ** np.floor(np.log10(raw))
    return float(min((m * exponent for m in (1, 2, 5, 10) if m * exponent >= raw), default=raw))


def fig3a_fit(segments: pd.DataFrame, trajectories: pd.DataFrame) -> Figure:
    """The largest heating and cooling moves: measured samples and the fit (``trajectories.parquet``'s table)."""
    ok = segments[segments.status == "ok"]
    fig = new_figure(9, 3.4)
    axes = fig.subplots(1, 2)
    for ax, direction in zip(axes, ("heating", "cooling")):
        group = ok[ok.direction == direction]
        if group.empty:
            continue
        pick = group.loc[(group.df_mm - group.di_mm).abs().idxmax()]
        t = trajectories[(trajectories.session == pick.session) & (trajectories["index"] == pick["index"])]
        ax.plot(t.t_s, t.measured_mm, ".", ms=2, color="0.5", label="measured")
        ax.plot(t.t_s, t.fitted_mm, color="tab:red", label=f"fit, τ = {pick.tau_s:.1f} s, delay {pick.delay_s:.1f} s")
        ax.set(xlabel="time from the step (s)", ylabel="displacement (mm)",
               title=f"{direction}: {pick.p_from_w:g} → {pick.p_to_w:g} W")
        ax.legend(fontsize=8)
    fig.suptitle("Fig. 3A: denoising by the exponential fit")
    fig.tight_layout()
    return fig


def fig3b_tau(ok: pd.DataFrame) -> Figure:
    fig = new_figure(5, 3.4)
    ax = fig.subplots()
    bins = np.linspace(0, max(1.0, float(ok.tau_s.max())), 30).tolist()
    for direction, group in ok.groupby("direction"):
        ax.hist(group.tau_s, bins=bins, alpha=0.6, label=direction)
    ax.set(xlabel="τ (s)", ylabel="transitions", title="Fig. 3B: fitted τ")
    ax.legend()
    fig.tight_layout()
    return fig


def fig3c_power(ok: pd.DataFrame) -> Figure:
    fig = new_figure(5, 3.4)
    ax = fig.subplots()
    top = float(ok.p_to_w.max()) if len(ok) else 1.0
    width = _bin_width(top)  # the paper's 0.2 W for nylon's 0–4 W; scaled for other materials
    ax.hist(ok.p_to_w, bins=np.arange(0, top + 2 * width, width).tolist(), color="tab:green", edgecolor="white")
    ax.set(xlabel="target power (W)", ylabel="transitions", title=f"Fig. 3C: power in the dataset ({width:g} W bins)")
    fig.tight_layout()
    return fig


def fig3d_trajectories(ok: pd.DataFrame) -> Figure:
    fig = new_figure(6, 3.8)
    ax = fig.subplots()
    for seg in ok.itertuples():
        t = np.linspace(0, seg.duration_s, 100)
        ax.plot(t, exponential(t, seg.di_mm, seg.df_mm, seg.tau_s, seg.delay_s), lw=0.5,
                color="tab:red" if seg.direction == "heating" else "tab:blue", alpha=0.6)
    ax.set(xlabel="time from the step (s)", ylabel="displacement (mm)",
           title="Fig. 3D: denoised trajectories (red heating, blue cooling)")
    fig.tight_layout()
    return fig
