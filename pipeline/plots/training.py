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


def predictions_frame(members_val: np.ndarray, val: Dataset, std_scale: float = 1.0) -> pd.DataFrame:
    mean, std = members_val.mean(axis=1), members_val.std(axis=1) * std_scale
    return pd.DataFrame({"target_power_w": val.targets, "predicted_power_w": mean, "std_w": std,
                         "direction": val.context.direction})


def pred_vs_true(members_val: np.ndarray, val: Dataset, std_scale: float = 1.0) -> Figure:
    mean, std = members_val.mean(axis=1), members_val.std(axis=1) * std_scale
    fig = new_figure(4.8, 4.4)
    ax = fig.subplots()
    for direction, marker in (("heating", "o"), ("cooling", "s")):
        sel = (val.context.direction == direction).to_numpy()
        ax.errorbar(val.targets[sel], mean[sel], yerr=2 * std[sel], fmt=marker, ms=3, lw=0.6, label=direction)
    span = float(val.targets.max() - val.targets.min()) or 1.0
    lim = [min(val.targets.min(), mean.min()) - 0.05 * span, max(val.targets.max(), mean.max()) + 0.05 * span]
    ax.plot(lim, lim, "k--", lw=0.8)
    ax.set(xlabel="true power (W)", ylabel="ensemble mean ± 2σ (W, calibrated)", title="validation: predicted vs true")
    ax.legend()
    fig.tight_layout()
    return fig


#: the nominal coverages of the reliability diagram (central Gaussian intervals)
NOMINAL = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99])


def reliability_frame(members_val: np.ndarray, targets: np.ndarray, std_scale: float) -> pd.DataFrame:
    """Observed against nominal coverage of the central Gaussian intervals mean ± z·σ, for the members' raw spread
    and the calibrated one (× ``std_scale``): a calibrated ensemble lies on the diagonal."""
    from scipy.stats import norm

    mean, raw = members_val.mean(axis=1), members_val.std(axis=1)
    z = norm.ppf(0.5 + NOMINAL / 2)
    err = np.abs(mean - targets)[:, None]
    return pd.DataFrame({"nominal": NOMINAL,
                         "observed_raw": (err <= z * raw[:, None]).mean(axis=0),
                         "observed_calibrated": (err <= z * (std_scale * raw)[:, None]).mean(axis=0)})


def reliability(frame: pd.DataFrame, std_scale: float) -> Figure:
    fig = new_figure(4.6, 4.4)
    ax = fig.subplots()
    ax.plot([0, 1], [0, 1], "k--", lw=0.8, label="calibrated")
    ax.plot(frame.nominal, frame.observed_raw, "o-", ms=3, label="members' spread")
    ax.plot(frame.nominal, frame.observed_calibrated, "s-", ms=3,
            label=f"× {std_scale:.2f} (conformal: inner + out-of-bag)")
    ax.axvspan(0.90, 0.98, color="tab:green", alpha=0.1, lw=0)
    ax.set(xlabel="nominal coverage of mean ± zσ", ylabel="observed on validation", xlim=(0, 1), ylim=(0, 1),
           title="reliability of the ensemble's σ")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    return fig


def curve_frame(rows: dict[str, list[dict]], value: str = "val_rmse_w", unit: str = "w") -> pd.DataFrame:
    """One row per (arm, fraction, seed) of a learning curve's points, ``value``'s CI as ``ci_low_<unit>`` and
    ``ci_high_<unit>``."""
    return pd.DataFrame([{"arm": arm, **{k: v for k, v in r.items() if not k.endswith("_ci")},
                          f"ci_low_{unit}": r[f"{value}_ci"][0], f"ci_high_{unit}": r[f"{value}_ci"][1]}
                         for arm, points in rows.items() for r in points])


def learning_curve(frame: pd.DataFrame, value: str = "val_rmse_w", unit: str = "w",
                   ylabel: str = "validation RMSE (W)") -> Figure:
    """Every point of a learning curve with its CI (columns ``value``, ``ci_low_<unit>``, ``ci_high_<unit>``), and
    each arm's mean over the seeds."""
    fig = new_figure(5.4, 4.0)
    ax = fig.subplots()
    for arm, marker in (("finetune", "o"), ("scratch", "s")):
        part = frame[frame.arm == arm]
        mean = part.groupby("fraction")[value].mean()
        ax.plot(mean.index * 100, mean.to_numpy(), marker=marker, label=f"{arm} (mean of seeds)")
        ax.errorbar(part.fraction * 100, part[value],
                    yerr=[part[value] - part[f"ci_low_{unit}"], part[f"ci_high_{unit}"] - part[value]], fmt=marker,
                    ms=2, lw=0.5, alpha=0.4, color=ax.lines[-1].get_color())
    ax.set(xscale="log", xlabel="share of the training transitions (%)", ylabel=ylabel,
           title="learning curve: fine-tuned vs from scratch")
    ax.legend()
    fig.tight_layout()
    return fig
