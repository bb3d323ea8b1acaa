"""Moving a trained ensemble to another material: per-material normalization of inputs and outputs.

A material is described by its training envelope: the displacement range, the longest move and the power range.
Mapping each into [0, 1] makes trajectories and powers dimensionless, so the shape the network learned on nylon
("a fast, large heating move needs much more power than a slow, small one") applies to nitinol. The mapping is
affine, so it folds exactly into the ensemble's own input standardization and output rescaling: the hidden layers
are copied unchanged and the result is an ordinary ensemble (same ``ensemble.npz`` format, same runner).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.model.numpy_ensemble import prior_of


@dataclass(frozen=True)
class MaterialScale:
    """The affine ranges that make one material's trajectories and powers dimensionless."""

    displacement_mm: tuple[float, float]
    duration_s: float
    power_w: tuple[float, float]

    @classmethod
    def from_envelope(cls, envelope: dict) -> MaterialScale:
        lo, hi = envelope["displacement_mm"]
        p_lo, p_hi = envelope["power_w"]
        if hi <= lo or p_hi <= p_lo or envelope["duration_s"][1] <= 0:
            raise ValueError(f"a degenerate training envelope cannot be normalized: {envelope}")
        return cls((float(lo), float(hi)), float(envelope["duration_s"][1]), (float(p_lo), float(p_hi)))


def input_map(source: MaterialScale, target: MaterialScale, units: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """(a, b) with x_source = a·x_target + b for every feature, by its unit
    (:func:`pipeline.model.numpy_ensemble.feature_units`): times scale with the longest move, displacements and
    powers map range onto range, dimensionless features (the resistance's relative rise) pass unchanged."""
    s_lo, s_hi = source.displacement_mm
    t_lo, t_hi = target.displacement_mm
    d_gain = (s_hi - s_lo) / (t_hi - t_lo)
    p_gain = (source.power_w[1] - source.power_w[0]) / (target.power_w[1] - target.power_w[0])
    maps = {"s": (source.duration_s / target.duration_s, 0.0), "mm": (d_gain, s_lo - t_lo * d_gain),
            "W": (p_gain, source.power_w[0] - target.power_w[0] * p_gain), "1": (1.0, 0.0)}
    a = np.array([maps[u][0] for u in units], dtype=float)
    b = np.array([maps[u][1] for u in units], dtype=float)
    return a, b


def transfer_scaling(arrays: dict[str, np.ndarray], source: MaterialScale, target: MaterialScale,
                     units: list[str]) -> dict[str, np.ndarray]:
    """A source-material ensemble's arrays re-expressed for the target material (hidden weights unchanged);
    ``units`` names each input feature's unit (:func:`input_map`).

    Input: (x_src − μ)/σ with x_src = a·x + b  →  (x − (μ − b)/a) / (σ/a).
    Output: P_tgt = p_lo' + (P_src − p_lo)·r with r the ratio of power ranges. A residual ensemble's output is a
    correction to its prior's power, a difference of powers: it scales by r alone, and the source's prior (its own
    material's curves) is dropped, since the fine-tuned ensemble corrects a prior fitted on the target's data. So is
    a stacked source's GP (``stack_*``: a regression on the source's own moves, applied after the networks).
    """
    if len(units) != np.asarray(arrays["x_mean"]).size:
        raise ValueError(f"{len(units)} feature units for an ensemble of {np.asarray(arrays['x_mean']).size} inputs")
    a, b = input_map(source, target, units)
    ratio = (target.power_w[1] - target.power_w[0]) / (source.power_w[1] - source.power_w[0])
    out: dict[str, np.ndarray] = {k: v for k, v in arrays.items() if not k.startswith("stack_")}
    out["x_mean"] = (np.asarray(arrays["x_mean"]) - b) / a
    out["x_std"] = np.asarray(arrays["x_std"]) / a
    out["y_scale"] = np.asarray(float(arrays["y_scale"]) * ratio)
    if prior_of(arrays) == "none":
        out["y_offset"] = np.asarray(target.power_w[0] + (float(arrays["y_offset"]) - source.power_w[0]) * ratio)
    else:
        out["y_offset"] = np.asarray(float(arrays["y_offset"]) * ratio)
        out = {k: v for k, v in out.items() if not k.startswith("prior_")}
    return out
