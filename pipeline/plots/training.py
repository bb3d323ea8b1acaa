"""An ensemble's training: loss curves per member and their mean, and predicted vs true power on validation."""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from pipeline.dataset import Dataset
from pipeline.plots import new_figure


def curves_frame(history: Any) -> pd.DataFrame:
    """One row per (logged epoch, member): bootstrap-weighted training MSE and validation RMSE."""
    rows = [{"epoch": e, "member": m, "train_mse_w2": float(tr[m]), "val_rmse_w": float(va[m])}
            for e, tr, va in zip(history.epochs, history.train_mse, history.val_rmse)
            for m in range(len(tr))]
    return pd.DataFrame(rows)


def mean_curve(curves: pd.DataFrame) -> pd.DataFrame:
    return curves.groupby("epoch")[["train_mse_w2", "val_rmse_w"]].mean().reset_index()


def loss(curves: pd.DataFrame) -> Figure:
    mean = mean_curve(curves)
    fig = new_figure(10, 3.6)
    ax_t, ax_v = fig.subplots(1, 2)
    for _, grp in curves.groupby("member"):
        ax_t.plot(grp.epoch, grp.train_mse_w2, lw=0.5, alpha=0.6)
        ax_v.plot(grp.epoch, grp.val_rmse_w, lw=0.5, alpha=0.6)
    ax_t.plot(mean.epoch, mean.train_mse_w2, color="k", lw=1.5, label="mean")
    ax_v.plot(mean.epoch, mean.val_rmse_w, color="k", lw=1.5, label="mean")
    ax_t.set(yscale="log", xlabel="epoch", ylabel="bootstrap-weighted MSE (W²)", title="training loss per member")
    ax_v.set(yscale="log", xlabel="epoch", ylabel="RMSE (W)", title="validation error per member")
    ax_t.legend()
    fig.tight_layout()
    return fig


def predictions_frame(members_val: np.ndarray, val: Dataset) -> pd.DataFrame:
    mean, std = members_val.mean(axis=1), members_val.std(axis=1)
    return pd.DataFrame({"target_power_w": val.targets, "predicted_power_w": mean, "std_w": std,
                         "direction": val.context.direction})


def pred_vs_true(members_val: np.ndarray, val: Dataset) -> Figure:
    mean, std = members_val.mean(axis=1), members_val.std(axis=1)
    fig = new_figure(4.8, 4.4)
    ax = fig.subplots()
    for direction, marker in (("heating", "o"), ("cooling", "s")):
        sel = (val.context.direction == direction).to_numpy()
        ax.errorbar(val.targets[sel], mean[sel], yerr=2 * std[sel], fmt=marker, ms=3, lw=0.6, label=direction)
    span = float(val.targets.max() - val.targets.min()) or 1.0
    lim = [min(val.targets.min(), mean.min()) - 0.05 * span, max(val.targets.max(), mean.max()) + 0.05 * span]
    ax.plot(lim, lim, "k--", lw=0.8)
    ax.set(xlabel="true power (W)", ylabel="ensemble mean ± 2σ (W)", title="validation: predicted vs true")
    ax.legend()
    fig.tight_layout()
    return fig
