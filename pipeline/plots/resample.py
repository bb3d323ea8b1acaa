"""Paper Fig. 2A/2B for one session: the power array applied, and the displacement it produced."""

from __future__ import annotations

import pandas as pd
from matplotlib.figure import Figure

from pipeline.plots import new_figure


def session(series: pd.DataFrame, name: str) -> Figure:
    fig = new_figure(10, 4.8)
    ax_p, ax_d = fig.subplots(2, 1, sharex=True)
    minutes = series.t_s / 60
    ax_p.step(minutes, series.set_power_w, where="post", lw=0.7, color="tab:red")
    ax_p.set(ylabel="set power (W)", title=f"{name}: input power array (Fig. 2A) and response (Fig. 2B)")
    ax_d.plot(minutes, series.displacement_mm, lw=0.5, color="tab:blue")
    ax_d.set(xlabel="time (min)", ylabel="displacement (mm)")
    fig.tight_layout()
    return fig
