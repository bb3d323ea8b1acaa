"""The τ-fit: known answers on synthetic exponentials with bench-like noise, and every rejection reason."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import curve_fit

from pipeline.config import DenoiseSection
from pipeline.fit import (
    REJECT_FEW_POINTS,
    REJECT_FLAT,
    REJECT_MISSING,
    REJECT_NOT_MONOTONE,
    REJECT_REVERSED,
    REJECT_TAU_BOUND,
    REJECT_UNIDENTIFIED,
    Segment,
    exponential,
    fit_segments,
    split_transitions,
)

RATE = 10.0
NOISE_MM = 0.004  # the tracking noise measured on the bench videos (0.03 px at 0.125 mm/px, plus compression)


def synthetic(di: float, df: float, tau: float, duration: float, rng: np.random.Generator, noise: float = NOISE_MM,
              p_from: float = 1.0, p_to: float | None = None) -> Segment:
    t = np.arange(0, duration, 1 / RATE)
    y = exponential(t, di, df, tau) + rng.normal(0, noise, len(t))
    p_to = p_to if p_to is not None else (p_from + 1.0 if df > di else p_from - 0.5)
    return Segment("synthetic", 0, 0.0, t, y, p_from, p_to)


def test_tau_and_df_are_recovered_within_the_promised_accuracy() -> None:
    rng = np.random.default_rng(0)
    cases = [(0.3, 7.0, 9.0, 40.0), (7.0, 0.5, 8.0, 40.0), (2.0, 2.6, 5.0, 20.0), (5.0, 4.2, 12.0, 30.0),
             (0.0, 3.0, 15.0, 40.0), (6.0, 5.5, 3.0, 20.0)]
    segments = [synthetic(*c, rng) for c in cases for _ in range(20)]
    results = fit_segments(segments, DenoiseSection())
    for (di, df, tau, _), chunk in zip(cases, np.array_split(np.array(results, dtype=object), len(cases))):
        stroke = abs(df - di)
        for res in chunk:
            assert res.status == "ok", res.reason
            assert abs(res.tau - tau) / tau < 0.02
            assert abs(res.df - df) < 0.005 * stroke
            assert res.tau_se > 0 and res.r2 > 0.99
        # the reported standard error is honest: it matches the scatter of τ over noise realisations
        scatter = np.std([r.tau for r in chunk])
        assert 0.4 < np.mean([r.tau_se for r in chunk]) / scatter < 2.5


def test_matches_an_independent_curve_fit() -> None:
    rng = np.random.default_rng(1)
    seg = synthetic(1.0, 4.0, 7.0, 30.0, rng, noise=0.02)
    res = fit_segments([seg], DenoiseSection(max_delay_s=0.0))[0]  # the paper's model
    ref, _ = curve_fit(lambda t, a, b, c: exponential(t, a, b, c), seg.t, seg.y, p0=[1, 4, 7])
    np.testing.assert_allclose([res.di, res.df, res.tau], ref, rtol=1e-6, atol=1e-8)


def test_start_time_is_the_power_step_not_the_first_sample() -> None:
    rng = np.random.default_rng(2)
    seg = synthetic(0.0, 5.0, 6.0, 30.0, rng)
    # drop the first 2 s of samples (e.g. missing frames): t still counts from the step, so τ is unchanged
    seg.y[:20] = np.nan
    res = fit_segments([seg], DenoiseSection(min_valid_fraction=0.5, max_delay_s=0.0))[0]
    assert res.status == "ok" and res.tau == pytest.approx(6.0, rel=0.02) and res.di == pytest.approx(0.0, abs=0.02)


def test_dead_time_is_recovered_and_keeps_di_at_the_real_start() -> None:
    rng = np.random.default_rng(4)
    t = np.arange(0, 30, 1 / RATE)
    segments = []
    for _ in range(10):
        y = exponential(t, 0.5, 6.0, 8.0, delay=1.5) + rng.normal(0, NOISE_MM, len(t))
        segments.append(Segment("s", 0, 0.0, t, y, 0.0, 4.0))
    for res in fit_segments(segments, DenoiseSection()):
        assert res.delay == pytest.approx(1.5, abs=0.05) and res.tau == pytest.approx(8.0, rel=0.02)
        assert res.di == pytest.approx(0.5, abs=0.01)
    paper = fit_segments(segments[:1], DenoiseSection(max_delay_s=0.0))[0]
    assert paper.di < 0.5 - 0.3  # without a dead time the fitted start overshoots the real one


def test_rejections_name_their_reason() -> None:
    rng = np.random.default_rng(3)
    flat = synthetic(3.0, 3.005, 5.0, 20.0, rng)
    reversed_ = synthetic(3.0, 5.0, 5.0, 20.0, rng, p_from=2.0, p_to=1.0)  # cooling but contracts
    few = synthetic(1.0, 2.0, 1.0, 1.0, rng)
    gaps = synthetic(1.0, 3.0, 5.0, 20.0, rng)
    gaps.y[::2] = np.nan
    wobbly = synthetic(1.0, 1.4, 5.0, 30.0, rng)
    wobbly.y = wobbly.y + 0.5 * np.sin(np.arange(len(wobbly.y)) / 8)
    slow = synthetic(1.0, 3.0, 400.0, 20.0, rng, noise=0.0005)
    results = fit_segments([flat, reversed_, few, gaps, wobbly, slow], DenoiseSection())
    reasons = [r.reason.split(" (")[0] for r in results]
    assert reasons == [REJECT_FLAT, REJECT_REVERSED, REJECT_FEW_POINTS, REJECT_MISSING, REJECT_NOT_MONOTONE,
                       REJECT_TAU_BOUND]
    assert all(r.status == "rejected" for r in results)


def test_split_transitions_cuts_at_power_changes() -> None:
    t = np.arange(0, 30, 0.1)
    power = np.where(t < 10, 0.0, np.where(t < 20, 2.0, 1.0))
    segments = split_transitions(t, power, np.zeros_like(t), "s")
    assert [(s.p_from, s.p_to) for s in segments] == [(0.0, 2.0), (2.0, 1.0)]
    assert segments[0].t0_s == pytest.approx(10.0) and segments[0].t[0] == 0.0 and len(segments[0].t) == 100
    assert split_transitions(t, np.ones_like(t), np.zeros_like(t), "s") == []


def test_a_segment_that_sees_little_of_its_exponential_is_not_identified() -> None:
    """τ = 120 s seen for 20 s is a near-straight line: its asymptote is an extrapolation, not a measurement."""
    rng = np.random.default_rng(5)
    short = synthetic(1.2, -3.0, 120.0, 20.0, rng, noise=0.03, p_from=1.2, p_to=0.0)
    long = synthetic(1.2, 0.2, 12.0, 40.0, rng, noise=0.03, p_from=1.2, p_to=0.0)
    bad, good = fit_segments([short, long], DenoiseSection())
    assert bad.status == "rejected" and bad.reason.startswith(REJECT_UNIDENTIFIED)
    assert bad.tau_se > 0.3 * bad.tau
    assert good.status == "ok" and good.tau_se < 0.1 * good.tau
