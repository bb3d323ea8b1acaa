"""Paper Fig. 5 on the bench: per-member powers (5B), desired vs five repeated runs (5C), error per target."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from pipeline.plots import new_figure


def fig5b_members(results: list[dict]) -> Figure:
    """Each shown target's member powers (dots) and their mean (bar)."""
    fig = new_figure(7, 3.6)
    ax = fig.subplots()
    for i, r in enumerate(results):
        m = r["member_powers_w"]
        ax.scatter(np.full(len(m), i) + np.random.default_rng(i).uniform(-0.15, 0.15, len(m)), m, s=10, alpha=0.6)
        ax.hlines(m.mean(), i - 0.3, i + 0.3, color="k", lw=2)
    ax.set_xticks(range(len(results)), [r["target"].split(":")[-1][-14:] for r in results], rotation=20, fontsize=7)
    ax.set(ylabel="predicted power (W)", title="Fig. 5B: members' powers (dots) and their mean (bar)")
    fig.tight_layout()
    return fig


def fig5c_runs(results: list[dict]) -> Figure:
    cols = min(3, len(results))
    rows = int(np.ceil(len(results) / cols))
    fig = new_figure(4 * cols, 3 * rows)
    axes = fig.subplots(rows, cols, squeeze=False)
    for ax, r in zip(axes.flat, results):
        for run in r["ensemble_runs_mm"]:
            ax.plot(r["times_s"], run, "--", lw=0.8, color="tab:blue", alpha=0.7)
        ax.plot(r["times_s"], r["ensemble_runs_mm"].mean(axis=0), color="tab:blue", lw=1.2, label="mean of runs")
        ax.plot(r["times_s"], r["desired_mm"], color="k", lw=1.5, label="desired")
        ax.set_title(f"{r['target'][-18:]} @ {r['ensemble_power_w']:.2f} W", fontsize=8)
        ax.set(xlabel="time (s)", ylabel="displacement (mm)")
    for ax in list(axes.flat)[len(results):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    fig.suptitle("Fig. 5C: desired trajectory and five repeated runs at the ensemble's power")
    fig.tight_layout()
    return fig


def error_per_target(done: pd.DataFrame, controllers: Sequence[str]) -> Figure:
    fig = new_figure(9, 3.4)
    ax = fig.subplots()
    for c, marker in zip(controllers, ("o", "s", "^", "v", "D", "x")):
        ax.plot(done.index, done[f"{c}_rmse_mm"], marker, ms=4, label=c)
    ax.set(xlabel="target", ylabel="RMSE vs desired (mm)", yscale="log", title="error per target")
    ax.legend()
    fig.tight_layout()
    return fig
