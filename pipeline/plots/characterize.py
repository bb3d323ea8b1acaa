"""Paper Fig. 1 on the bench: resistance during sample training (1A), the strain vs power loop (1B), sources."""

from __future__ import annotations

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from numpy.typing import ArrayLike

from pipeline.bench.characterization import Loop
from pipeline.bench.protocols import Schedule
from pipeline.plots import new_figure


def fig1a_resistance(t_s: ArrayLike, resistance_ohm: ArrayLike, power_w: ArrayLike) -> Figure:
    """Resistance of a fresh sample during training, with the power applied (a run, or the stage's plot data)."""
    fig = new_figure(8, 3.6)
    ax = fig.subplots()
    ax.plot(t_s, resistance_ohm, color="tab:red", lw=1)
    ax.set(xlabel="time (s)", ylabel="resistance (Ω)", title="Fig. 1A: fresh sample trained with constant power")
    ax2 = ax.twinx()
    ax2.plot(t_s, power_w, color="0.5", lw=0.8, ls="--")
    ax2.set_ylabel("set power (W)")
    fig.tight_layout()
    return fig


def fig1b_loop(loop: Loop, width_w: float, cycle: Schedule | None = None) -> Figure:
    """The settled strain vs power loop (``Loop.from_frame`` rebuilds it from the stage's plot data)."""
    fig = new_figure(5.5, 4.2)
    ax = fig.subplots()
    for branch, marker in (("heating", "o-"), ("cooling", "s--")):
        sel = loop.branch == branch
        ax.plot(loop.power_w[sel], loop.displacement_mm[sel], marker, ms=3, label=branch)
    ax.set(xlabel="power (W)", ylabel="displacement (mm)",
           title=f"Fig. 1B: strain vs power, hysteresis {width_w:.2f} W")
    ax.legend(loc="upper left")
    if cycle is None:
        fig.tight_layout()
        return fig
    inset = ax.inset_axes((0.62, 0.1, 0.35, 0.3))
    inset.step(np.concatenate([[0], np.cumsum(cycle.durations_s)]), np.concatenate([cycle.levels[:1], cycle.levels]),
               color="0.3", lw=0.8)
    inset.set_xticks([])
    inset.set_title("power cycle", fontsize=7)
    inset.tick_params(labelsize=6)
    fig.tight_layout()
    return fig


def sources(table: pd.DataFrame) -> Figure:
    """Temperature and delivered power under constant P, V and I (``compare_sources``'s table)."""
    fig = new_figure(9, 3.4)
    ax_t, ax_p = fig.subplots(1, 2)
    for label, grp in table.groupby("source", sort=False):
        ax_t.plot(grp.t_s, grp.temperature_c, label=label)
        ax_p.plot(grp.t_s, grp.power_w, label=label)
    ax_t.set(xlabel="time (s)", ylabel="temperature (°C)", title="same power at ambient")
    ax_p.set(xlabel="time (s)", ylabel="delivered power (W)")
    ax_t.legend(fontsize=8)
    fig.tight_layout()
    return fig
