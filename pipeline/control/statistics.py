"""The comparison's statistics: per-target errors, bootstrap confidence intervals, paired differences, wins.

A controller's score is the RMS over targets of each target's error (the RMS over the trajectory of the five-run
mean against the desired trajectory). Every controller meets the same targets, preconditioned states and noise
seeds, so two controllers are compared by the *paired* difference of their scores, resampling targets together
(``scipy.stats.bootstrap(..., paired=True)``); the interval is the bias-corrected and accelerated (BCa) bootstrap
over targets.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.stats import bootstrap


def rms(values: np.ndarray, axis: int = -1) -> np.ndarray:
    """Root mean square along ``axis``."""
    return np.sqrt(np.mean(np.square(values), axis=axis))


def target_error(desired: np.ndarray, runs: np.ndarray) -> float:
    """One target's error: the RMS over the trajectory of the mean of the runs against the desired trajectory."""
    return float(rms(np.mean(runs, axis=0) - desired))


@dataclass(frozen=True)
class Interval:
    """A point estimate with its confidence interval."""

    value: float
    low: float
    high: float

    def as_list(self, digits: int = 5) -> list[float]:
        return [round(self.low, digits), round(self.high, digits)]

    @property
    def above_zero(self) -> bool:
        return self.low > 0

    @property
    def below_zero(self) -> bool:
        return self.high < 0


def _resample_kwargs(resamples: int, seed: int) -> dict:
    return {"n_resamples": resamples, "method": "BCa", "random_state": np.random.default_rng(seed), "vectorized": True}


def _degenerate(value: float) -> Interval:
    return Interval(value, value, value)


def score_ci(errors: np.ndarray, confidence: float = 0.95, resamples: int = 9999, seed: int = 0) -> Interval:
    """The controller's score, sqrt(mean(error²)) over targets, with a bootstrap interval over targets."""
    errors = np.asarray(errors, dtype=float)
    value = float(rms(errors))
    if len(errors) < 3 or np.ptp(errors) == 0:
        return _degenerate(value)

    def statistic(e: np.ndarray, axis: int = -1) -> np.ndarray:
        return rms(e, axis=axis)

    res = bootstrap((errors,), statistic, confidence_level=confidence, **_resample_kwargs(resamples, seed))
    return Interval(value, float(res.confidence_interval.low), float(res.confidence_interval.high))


def paired_difference_ci(errors: np.ndarray, reference: np.ndarray, confidence: float = 0.95,
                         resamples: int = 9999, seed: int = 0, weights: np.ndarray | None = None) -> Interval:
    """score(errors) − score(reference) over the same targets, targets resampled together (paired).

    Positive: the reference (the ensemble) is better. ``weights``: each target's share of the score, e.g. a move's
    samples when each error is the RMS over that move and the score is the RMS over every sample, sqrt(Σ w·e² / Σ w)
    (resampled with its target).
    """
    errors, reference = np.asarray(errors, dtype=float), np.asarray(reference, dtype=float)
    w = np.ones_like(errors) if weights is None else np.asarray(weights, dtype=float)
    if errors.shape != reference.shape or w.shape != errors.shape:
        raise ValueError("paired errors (and their weights) must be of the same targets")

    def statistic(e: np.ndarray, r: np.ndarray, w: np.ndarray, axis: int = -1) -> np.ndarray:
        total = np.sum(w, axis=axis)
        return (np.sqrt(np.sum(w * np.square(e), axis=axis) / total)
                - np.sqrt(np.sum(w * np.square(r), axis=axis) / total))

    value = float(statistic(errors, reference, w))
    if len(errors) < 3 or np.ptp(errors - reference) == 0:
        return _degenerate(value)
    res = bootstrap((errors, reference, w), statistic, paired=True, confidence_level=confidence,
                    **_resample_kwargs(resamples, seed))
    return Interval(value, float(res.confidence_interval.low), float(res.confidence_interval.high))


def ratio_ci(errors: np.ndarray, reference: np.ndarray, confidence: float = 0.95, resamples: int = 9999,
             seed: int = 0) -> Interval:
    """score(errors) / score(reference) over the same targets, targets resampled together (paired): the floor
    ratio (the ensemble's RMSE over the floor's) is a ratio of two scores of the same targets, as uncertain as
    either, so it is reported with its BCa interval, not as a point alone."""
    errors, reference = np.asarray(errors, dtype=float), np.asarray(reference, dtype=float)
    if errors.shape != reference.shape:
        raise ValueError("a paired ratio needs the errors of the same targets")

    def statistic(e: np.ndarray, r: np.ndarray, axis: int = -1) -> np.ndarray:
        return rms(e, axis=axis) / rms(r, axis=axis)

    scale = float(rms(reference)) if len(reference) else 0.0
    if scale == 0:
        return _degenerate(float("inf"))
    value = float(statistic(errors, reference))
    # a constant ratio on every target is the ratio of every resample (the bootstrap would have no spread to use)
    if len(errors) < 3 or np.allclose(errors, value * reference, rtol=1e-12, atol=0):
        return _degenerate(value)
    res = bootstrap((errors, reference), statistic, paired=True, confidence_level=confidence,
                    **_resample_kwargs(resamples, seed))
    return Interval(value, float(res.confidence_interval.low), float(res.confidence_interval.high))


def win_fraction(errors: np.ndarray, reference: np.ndarray) -> float:
    """The share of targets on which ``errors`` is strictly lower than ``reference`` (ties count half)."""
    errors, reference = np.asarray(errors, dtype=float), np.asarray(reference, dtype=float)
    return float(np.mean((errors < reference) + 0.5 * (errors == reference))) if len(errors) else float("nan")


def best_fraction(errors: dict[str, np.ndarray], names: Sequence[str]) -> dict[str, float]:
    """For each of ``names``, the share of targets on which it has the lowest error among ``names``."""
    table = np.stack([np.asarray(errors[n], dtype=float) for n in names])
    best = np.argmin(table, axis=0)
    return {n: float(np.mean(best == i)) for i, n in enumerate(names)}


@dataclass(frozen=True)
class GateSettings:
    """The promotion rule's thresholds (``params.yaml: evaluate.gate``)."""

    max_floor_ratio: float
    must_beat: tuple[str, ...]  # significantly better than each of these
    not_worse_than: tuple[str, ...]  # not significantly worse than each of these


def gate_failures(paired: dict[str, Interval], floor_ratio: float, settings: GateSettings,
                  confidence: float) -> list[str]:
    """The conditions that fail, each with its numbers (empty: promote).

    ``paired[name]`` is the interval of score(name) − score(ensemble).
    """
    failures = []
    level = f"{confidence:.0%}"
    for name in settings.must_beat:
        ci = paired[name]
        if not ci.above_zero:
            failures.append(f"not significantly better than {name}: {name} − ensemble = {ci.value:+.4f} mm, "
                            f"{level} CI [{ci.low:+.4f}, {ci.high:+.4f}] does not lie above 0")
    for name in settings.not_worse_than:
        ci = paired[name]
        if ci.below_zero:
            failures.append(f"significantly worse than {name}: {name} − ensemble = {ci.value:+.4f} mm, "
                            f"{level} CI [{ci.low:+.4f}, {ci.high:+.4f}] lies below 0")
    if not floor_ratio <= settings.max_floor_ratio:
        failures.append(f"floor_ratio {floor_ratio:.3f} > gate.max_floor_ratio {settings.max_floor_ratio}")
    return failures
