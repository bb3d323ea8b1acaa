"""Paper Fig. 5 on the bench: per-member powers (5B), desired vs five repeated runs (5C), error per target."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from pipeline.plots import new_figure


def fig5b_members(names: Sequence[str], member_powers: Sequence[np.ndarray]) -> Figure:
    """Each shown target's member powers (dots) and their mean (bar)."""
    fig = new_figure(7, 3.6)
    ax = fig.subplots()
    for i, m in enumerate(member_powers):
        ax.scatter(np.full(len(m), i) + np.random.default_rng(i).uniform(-0.15, 0.15, len(m)), m, s=10, alpha=0.6)
        ax.hlines(np.mean(m), i - 0.3, i + 0.3, color="k", lw=2)
    ax.set_xticks(range(len(names)), [n.split(":")[-1][-14:] for n in names], rotation=20, fontsize=7)
    ax.set(ylabel="predicted power (W)", title="Fig. 5B: members' powers (dots) and their mean (bar)")
    fig.tight_layout()
    return fig


def fig5c_runs(runs: pd.DataFrame, names: Sequence[str], powers: dict[str, float],
               controller: str = "ensemble") -> Figure:
    """Desired trajectory and the five runs of ``controller`` for each named target (``runs.parquet``'s rows)."""
    cols = min(3, len(names))
    rows = int(np.ceil(len(names) / cols))
    fig = new_figure(4 * cols, 3 * rows)
    axes = fig.subplots(rows, cols, squeeze=False)
    for ax, name in zip(axes.flat, names):
        mine = runs[(runs.target == name) & (runs.controller == controller)]
        for _, one in mine.groupby("run"):
            ax.plot(one.t_s, one.displacement_mm, "--", lw=0.8, color="tab:blue", alpha=0.7)
        mean = mine.groupby("t_s").displacement_mm.mean()
        ax.plot(mean.index, mean.to_numpy(), color="tab:blue", lw=1.2, label="mean of runs")
        first = mine[mine.run == mine.run.min()]
        ax.plot(first.t_s, first.desired_mm, color="k", lw=1.5, label="desired")
        ax.set_title(f"{name[-18:]} @ {powers.get(name, float('nan')):.2f} W", fontsize=8)
        ax.set(xlabel="time (s)", ylabel="displacement (mm)")
    for ax in list(axes.flat)[len(names):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    fig.suptitle(f"Fig. 5C: desired trajectory and five repeated runs at the {controller}'s power")
    fig.tight_layout()
    return fig


def forest(metrics: dict) -> Figure:
    """Paired differences (controller − ensemble) with their confidence intervals: right of zero, the ensemble is
    better; the gate wants the must-beat baselines' intervals entirely right of zero."""
    names = list(metrics["baselines"])
    fig = new_figure(7, 0.55 * len(names) + 1.6)
    ax = fig.subplots()
    for i, name in enumerate(names):
        b = metrics["baselines"][name]
        lo, hi = b["paired_diff_ci_mm"]
        color = "tab:green" if lo > 0 else ("tab:red" if hi < 0 else "tab:gray")
        ax.plot([lo, hi], [i, i], color=color, lw=2.5)
        ax.plot(b["paired_diff_mm"], i, "o", color=color)
    ax.axvline(0, color="k", lw=0.8)
    ax.set_yticks(range(len(names)), names)
    ax.invert_yaxis()
    ax.set(xlabel="RMSE(controller) − RMSE(ensemble) (mm)",
           title=f"paired differences, {metrics.get('targets', '?')} targets, 95 % bootstrap CI")
    fig.tight_layout()
    return fig


def error_vs_move(table: pd.DataFrame, controllers: Sequence[str]) -> Figure:
    """Each target's error against the size of its move, per controller."""
    fig = new_figure(8, 4)
    ax = fig.subplots()
    for c, marker in zip(controllers, ("o", "s", "^", "v", "D", "x")):
        ax.plot(table.move_mm, table[f"{c}_error_mm"], marker, ms=3.5, alpha=0.7, label=c)
    ax.set(xlabel="move |Df − Di| (mm)", ylabel="RMSE of the five-run mean (mm)", yscale="log",
           title="error against move size")
    ax.legend(fontsize=8, ncol=3)
    fig.tight_layout()
    return fig


def selective_frame(table: pd.DataFrame, controllers: Sequence[str], min_targets: int = 10) -> pd.DataFrame:
    """Every controller's RMSE on the targets the ensemble is surest of, as its σ threshold rises through the
    accepted targets' σ (``targets.parquet``'s rows; targets it refused or handed to its fallback are left out): a σ
    that ranks the moves by difficulty makes the ensemble's curve rise with the share accepted."""
    played = ~table.ensemble_refused.astype(bool)
    if "ensemble_fallback" in table:
        played &= ~table.ensemble_fallback.astype(bool)
    kept = table[played].sort_values("ensemble_std_w")
    rows = []
    for k in range(max(1, min(min_targets, len(kept))), len(kept) + 1):  # none accepted: an empty frame
        part = kept.iloc[:k]
        rows.append({"max_std_w": float(part.ensemble_std_w.iloc[-1]), "accepted": k,
                     "accepted_share": k / len(table),
                     **{c: float(np.sqrt(np.mean(part[f"{c}_error_mm"] ** 2))) for c in controllers}})
    return pd.DataFrame(rows)


def selective(frame: pd.DataFrame, controllers: Sequence[str], max_std_w: float) -> Figure:
    """:func:`selective_frame` as curves: RMSE on the accepted targets against the share of all targets accepted."""
    fig = new_figure(6.4, 4.2)
    ax = fig.subplots()
    for c in controllers:
        ax.plot(frame.accepted_share, frame[c], lw=2.0 if c == "ensemble" else 1.0, label=c)
    ax.set(xlabel=f"share of targets accepted (ensemble σ ≤ a threshold; right end: deploy.max_std_w {max_std_w:g} W)",
           ylabel="RMSE on the accepted targets (mm)", xlim=(0, 1), title="on the targets the ensemble is surest of")
    ax.legend(fontsize=8, ncol=3)
    fig.tight_layout()
    return fig


def sequence(frame: pd.DataFrame, program: int, controllers: Sequence[str]) -> Figure:
    """One program (``sequences.parquet``'s rows): planned trajectory against the five runs, per controller."""
    fig = new_figure(11, 2.6 * len(controllers))
    axes = fig.subplots(len(controllers), 1, sharex=True, squeeze=False)[:, 0]
    for ax, name in zip(axes, controllers):
        mine = frame[(frame.program == program) & (frame.controller == name)]
        for _, one in mine.groupby("run"):
            ax.plot(one.t_s, one.displacement_mm, lw=0.6, alpha=0.6, color="tab:blue")
        mean = mine.groupby("t_s").displacement_mm.mean()
        planned = mine.groupby("t_s").planned_mm.first()
        error = float(np.sqrt(np.mean((mean.to_numpy() - planned.to_numpy()) ** 2)))
        ax.plot(planned.index, planned.to_numpy(), "k--", lw=1.0, label="planned")
        ax.set(ylabel="displacement (mm)", title=f"program {program}, {name}: {error:.3f} mm RMS along the program")
        ax.legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    return fig
