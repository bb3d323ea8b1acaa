"""Evaluation: the statistics with known answers, each gate condition on its own, the oracle floor, refusals counted
against their controller alone, the baselines, the camera path against its error model, and the stage."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import mlflow
import numpy as np
import pandas as pd
import pytest
from conftest import ws

from pipeline.bench import build_bench
from pipeline.config import EvaluateSection, TrackSection, parse_params
from pipeline.control.baselines import BranchInverse, GPInverse, StaticInverse, planned_end_mm
from pipeline.control.comparison import score
from pipeline.control.evaluation import (
    CameraErrorModel,
    Target,
    aggregate,
    identify_camera_error,
    oracle_power,
    precondition,
    run_power,
    trajectory_metrics,
)
from pipeline.control.statistics import (
    GateSettings,
    Interval,
    gate_failures,
    paired_difference_ci,
    ratio_ci,
    score_ci,
)
from pipeline.control.virtual_rig import VirtualRig
from pipeline.fit import exponential
from pipeline.runner import MoveRequest


def _request(di: float, df: float, previous: str = "rest", move_s: float = 20.0,
             trajectory: np.ndarray | None = None) -> MoveRequest:
    return MoveRequest(1, di, df, move_s, move_s, previous, np.zeros((100, 2)) if trajectory is None else trajectory)


def test_paper_metrics_on_synthetic_runs_with_known_offset_and_spread() -> None:
    points = 100
    desired = [np.linspace(0, 5, points), np.linspace(3, 1, points)]
    pattern = np.array([-2.0, -1.0, 0.0, 1.0, 2.0])[:, None] * np.ones(points)  # sample std = sqrt(2.5)
    offset, scale = 0.2, 0.05
    runs = [d + offset + scale * pattern for d in desired]
    got = aggregate(desired, runs)
    assert got["rmse_mm"] == pytest.approx(offset)
    assert got["spread_mm"] == pytest.approx(scale * np.sqrt(2.5))
    assert got["ratio"] == pytest.approx(offset / (scale * np.sqrt(2.5)))
    one = trajectory_metrics(desired[0], runs[0])
    assert one == pytest.approx({"rmse_mm": offset, "spread_mm": scale * np.sqrt(2.5), "final_error_mm": offset})


def test_bootstrap_ci_covers_a_known_paired_difference_and_excludes_zero_under_a_bias() -> None:
    rng = np.random.default_rng(3)
    covered = 0
    for trial in range(40):  # 95 % intervals: nearly all of 40 draws cover the true difference
        base = rng.gamma(4.0, 0.02, 60)  # per-target errors of the reference (mm)
        other = base * 1.0 + rng.normal(0, 0.01, 60).clip(-base + 1e-4)  # the same on average: true difference ≈ 0
        ci = paired_difference_ci(other, base, resamples=999, seed=trial)
        true = float(np.sqrt(np.mean(other**2)) - np.sqrt(np.mean(base**2)))
        covered += ci.low <= true <= ci.high
        assert ci.low <= ci.value <= ci.high
    assert covered >= 36
    base = rng.gamma(4.0, 0.02, 60)
    biased = base + 0.03  # a controller 30 µm worse on every target
    ci = paired_difference_ci(biased, base, resamples=999)
    assert ci.above_zero and ci.low > 0.01
    worse = paired_difference_ci(base, biased, resamples=999)
    assert worse.below_zero
    score = score_ci(base, resamples=999)
    assert score.low < score.value < score.high


def test_a_weighted_paired_difference_is_the_difference_of_the_pooled_rms() -> None:
    rng = np.random.default_rng(5)
    samples = rng.integers(100, 400, 30)  # moves of different lengths: each error is the RMS over its samples
    base = rng.gamma(4.0, 0.05, 30)
    other = base + rng.normal(0.02, 0.01, 30)
    ci = paired_difference_ci(other, base, resamples=999, weights=samples)
    pooled = lambda e: np.sqrt(np.sum(samples * e**2) / samples.sum())  # noqa: E731  (RMS over every sample)
    assert ci.value == pytest.approx(pooled(other) - pooled(base), rel=1e-12)
    assert ci.low <= ci.value <= ci.high and ci.above_zero
    # equal weights are the unweighted difference, interval included (the same resampled indices)
    same, plain = paired_difference_ci(other, base, resamples=999, weights=np.full(30, 7.0)), \
        paired_difference_ci(other, base, resamples=999)
    assert (same.value, same.low, same.high) == pytest.approx((plain.value, plain.low, plain.high), rel=1e-9)
    with pytest.raises(ValueError, match="weights"):
        paired_difference_ci(other, base, weights=samples[:-1])


def test_the_floor_ratio_interval_is_paired_and_covers_a_known_ratio() -> None:
    rng = np.random.default_rng(7)
    floor = rng.gamma(4.0, 0.02, 80)  # the floor's per-target errors (mm)
    exact = ratio_ci(1.4 * floor, floor, resamples=999)  # the same ratio on every target: every resample's
    assert (exact.value, exact.low, exact.high) == pytest.approx((1.4, 1.4, 1.4), rel=1e-12)
    covered = 0
    for trial in range(40):
        ensemble = floor * rng.normal(1.4, 0.15, 80)  # 1.4× the floor on average, target by target
        ci = ratio_ci(ensemble, floor, resamples=999, seed=trial)
        assert ci.value == pytest.approx(np.sqrt(np.mean(ensemble**2)) / np.sqrt(np.mean(floor**2)), rel=1e-12)
        assert ci.low <= ci.value <= ci.high and ci.low > 1.0
        covered += ci.low <= np.hypot(1.4, 0.15) <= ci.high  # the population's: sqrt(E[f²m²] / E[f²]) = sqrt(E m²)
    assert covered >= 34
    # pairing: a per-target difficulty both share cancels; resampled apart, the interval would be far wider
    hard = floor * rng.lognormal(0, 1.0, 80)
    paired = ratio_ci(1.3 * hard * rng.normal(1, 0.05, 80), hard, resamples=999)
    assert paired.high - paired.low < 0.1
    assert ratio_ci(floor, np.zeros(80)).value == np.inf
    with pytest.raises(ValueError, match="same targets"):
        ratio_ci(floor, floor[:-1])


def _gate(paired: dict[str, Interval], floor: float) -> list[str]:
    settings = GateSettings(1.5, ("static", "branch", "model"), ("gp",))
    return gate_failures(paired, floor, settings, 0.95)


def test_each_gate_condition_fails_on_its_own() -> None:
    good = {"static": Interval(0.1, 0.05, 0.15), "branch": Interval(0.05, 0.01, 0.09),
            "model": Interval(0.02, 0.005, 0.04), "gp": Interval(-0.01, -0.03, 0.01)}
    assert _gate(good, 1.2) == []
    for name in ("static", "branch", "model"):
        failed = _gate({**good, name: Interval(0.01, -0.01, 0.03)}, 1.2)
        assert len(failed) == 1 and failed[0].startswith(f"not significantly better than {name}")
    failed = _gate({**good, "gp": Interval(-0.05, -0.08, -0.02)}, 1.2)
    assert len(failed) == 1 and failed[0].startswith("significantly worse than gp")
    failed = _gate(good, 1.7)
    assert failed == ["floor_ratio 1.700 > gate.max_floor_ratio 1.5"]


def test_the_oracle_is_never_beaten_by_more_than_the_noise() -> None:
    """Five noisy runs of a known response; the oracle's power is within the noise of the best any power does."""
    rng = np.random.default_rng(0)
    desired = np.full(50, 3.0)
    noise = rng.normal(0, 0.02, (5, 50))  # the same five realisations for every power: paired

    def error(power: float) -> float:
        runs = 1.6 * power + 0.1 * power**2 + noise  # contraction grows with power, a little faster than linearly
        return float(np.sqrt(np.mean((runs.mean(axis=0) - desired) ** 2)))

    _, best = oracle_power(error, (0.0, 4.0), 0.002 * 4.0)
    grid = np.linspace(0.0, 4.0, 4001)
    assert best <= min(error(p) for p in grid) + 0.02 / np.sqrt(5)
    floor, _ = oracle_power(lambda p: abs(p - 0.0) + 0.5, (0.0, 4.0), 0.001)  # the floor at an end is found too
    assert floor == 0.0


def _result(errors: dict[str, float], refused: str | None = None) -> dict:
    row: dict = {"seed": 11}
    for c in ("ensemble", "static", "branch", "gp", "model", "oracle"):
        row[f"{c}_error_mm"] = errors.get(c, 0.1)
        row[f"{c}_refused"] = c == refused
        row[f"{c}_clamped"] = False
    return row


def test_a_refused_request_counts_against_its_controller_alone() -> None:
    cfg = EvaluateSection(gate={"resamples": 199})
    rng = np.random.default_rng(1)
    results = [_result({c: float(rng.uniform(0.05, 0.1)) for c in ("ensemble", "static", "branch", "gp", "model")}
                       | {"oracle": 0.04}) for _ in range(12)]
    before = score(results, cfg)
    # the static baseline's request on one target is refused: it holds its start, far from the target
    results[3] = {**results[3], "static_error_mm": 2.5, "static_refused": True}
    after = score(results, cfg)
    assert after["targets"] == before["targets"] == 12  # nothing is dropped
    assert after["baselines"]["static"]["refused"] == 1 and after["refused"] == 0
    assert after["baselines"]["static"]["rmse_mm"] > before["baselines"]["static"]["rmse_mm"] + 0.5
    for other in ("branch", "gp", "model", "oracle"):
        assert after["baselines"][other]["rmse_mm"] == before["baselines"][other]["rmse_mm"]
    assert after["rmse_mm"] == before["rmse_mm"]


def test_the_envelope_spans_the_measured_displacements_and_moves_outside_it_are_not_drawn() -> None:
    """A τ several times the window extrapolates its asymptote past anything the camera saw: the envelope keeps to
    the trajectories, and a held-out move whose fitted target lies outside it never becomes a target."""
    from pipeline.control.comparison import make_targets, measured_moves, offgrid_inside
    from pipeline.dataset import trajectory
    from pipeline.model.artifact import envelope

    # (di, df, tau): two moves seen to their end, one whose 20 s window shows a fifth of a τ = 100 s exponential
    moves = [(0.0, 4.0, 3.0), (4.0, 1.0, 4.0), (1.0, 16.0, 100.0)]
    trajectories = np.array([trajectory(di, df, tau, 20.0, 50)[1] for di, df, tau in moves])
    context = pd.DataFrame({"sample_id": ["a/0", "a/1", "a/2"], "di_mm": [m[0] for m in moves],
                            "df_mm": [m[1] for m in moves], "duration_s": 20.0, "dwell_s": 20.0,
                            "p_before_w": 0.5, "p_from_w": [0.5, 2.0, 1.0], "target_power_w": [2.0, 1.0, 3.0]})
    env = envelope(context, trajectories, context.target_power_w.to_numpy())
    lo, hi = env["displacement_mm"]
    reached = 16.0 - 15.0 * np.exp(-20.0 / 100.0)  # where the slow move's window ends: 3.72 mm
    assert trajectories[2].max() == pytest.approx(reached)
    assert (lo, hi) == (0.0, 4.0)  # the first move's start, the second's: not the 16 mm asymptote
    assert env["points"] == 50 and env["power_w"] == [1.0, 3.0] and env["duration_s"] == [20.0, 20.0]

    def accepts(d: float) -> bool:  # the runner's check, with its 2 % margin
        return lo - 0.02 * (hi - lo) <= d <= hi + 0.02 * (hi - lo)

    kept = measured_moves(context, accepts)
    assert kept.sample_id.tolist() == ["a/0", "a/1"]  # only the extrapolated 16 mm target is left out
    assert measured_moves(context, lambda d: True).sample_id.tolist() == ["a/0", "a/1", "a/2"]
    cfg = EvaluateSection(validation_targets=5, offgrid_targets=0)
    targets = make_targets(cfg, 11, kept, np.array([0.5, 1.0, 2.0, 3.0]), (np.array([0.0, 3.0]),
                                                                          np.array([0.0, 4.0])), [20.0])
    assert sorted(t.df_mm for t in targets) == [1.0, 4.0]
    assert env["displacement_from"] == "training trajectories"
    # off-grid targets come from the static curve, which averages asymptotes: one it puts past the envelope is left
    # out as well, and what is kept is what the unfiltered draw holds
    cfg = EvaluateSection(validation_targets=2, offgrid_targets=4)
    levels, steep = np.array([0.5, 1.0, 2.0, 3.0]), (np.array([0.0, 3.0]), np.array([0.0, 6.0]))
    every = make_targets(cfg, 11, kept, levels, steep, [20.0])
    inside = offgrid_inside(every, accepts)
    assert len([t for t in every if t.kind == "off-grid"]) == 4
    assert inside == [t for t in every if t.kind == "validation" or accepts(t.df_mm)]
    assert 0 < len([t for t in inside if t.kind == "off-grid"]) < 4  # 1.5 → 3 mm kept, 2.5 → 5 mm left out


def test_the_accepted_view_compares_every_controller_on_the_targets_the_ensemble_ran() -> None:
    """Refused targets leave the accepted view (for every controller alike), never the headline or the gate."""
    cfg = EvaluateSection(gate={"resamples": 199})
    rng = np.random.default_rng(2)
    results = [_result({c: float(rng.uniform(0.05, 0.1)) for c in ("ensemble", "static", "branch", "gp", "model")}
                       | {"oracle": 0.04}) for _ in range(12)]
    for k in (2, 7):
        results[k] = {**results[k], "ensemble_error_mm": 3.0, "ensemble_refused": True, "branch_error_mm": 0.5}
    scored = score(results, cfg)
    kept = [r for i, r in enumerate(results) if i not in (2, 7)]
    view = scored["accepted"]
    assert view["targets"] == 10 and view["refused_targets"] == 2 and scored["refused"] == 2
    assert view["rmse_mm"] == pytest.approx(np.sqrt(np.mean([r["ensemble_error_mm"] ** 2 for r in kept])), abs=1e-5)
    branch = np.sqrt(np.mean([r["branch_error_mm"] ** 2 for r in kept]))
    assert view["baselines"]["branch"]["rmse_mm"] == pytest.approx(branch, abs=1e-5)  # its two hard targets left too
    assert view["baselines"]["branch"]["paired_diff_mm"] == pytest.approx(branch - view["rmse_mm"], abs=2e-5)
    assert scored["rmse_mm"] > 0.8 and view["floor_ratio"] == pytest.approx(view["rmse_mm"] / 0.04, rel=1e-3)
    low, high = scored["floor_ratio_ci"]  # the headline ratio with its paired interval (the floor's errors constant)
    assert scored["floor_ratio"] == pytest.approx(scored["rmse_mm"] / 0.04, rel=1e-3)
    assert low < scored["floor_ratio"] < high
    assert score(results[:1] + results[2:3] + results[7:8], cfg)["accepted"] == {"targets": 1, "refused_targets": 2,
                                                                               "fallback_targets": 0}


def test_the_selective_curve_scores_the_surest_targets_first() -> None:
    from pipeline.plots.evaluate import selective, selective_frame

    table = pd.DataFrame({"ensemble_std_w": [0.3, 0.1, 0.2, 0.5], "ensemble_refused": [False, False, False, True],
                          "ensemble_error_mm": [0.4, 0.1, 0.2, 3.0], "branch_error_mm": [0.2, 0.3, 0.3, 0.3]})
    frame = selective_frame(table, ["ensemble", "branch"], min_targets=1)
    assert frame.accepted.tolist() == [1, 2, 3] and frame.max_std_w.tolist() == [0.1, 0.2, 0.3]  # refused: left out
    np.testing.assert_allclose(frame.accepted_share, [0.25, 0.5, 0.75])
    np.testing.assert_allclose(frame.ensemble, [0.1, np.sqrt((0.01 + 0.04) / 2), np.sqrt((0.01 + 0.04 + 0.16) / 3)])
    np.testing.assert_allclose(frame.branch, [0.3, 0.3, np.sqrt((0.09 * 2 + 0.04) / 3)])
    assert len(selective(frame, ["ensemble", "branch"], 0.3).axes) == 1
    assert selective_frame(table.assign(ensemble_refused=True), ["ensemble"]).empty  # every target refused


def test_baselines_invert_their_curves_and_the_gp_learns_a_known_map() -> None:
    ctx = pd.DataFrame({"target_power_w": [0, 1, 2, 0, 1, 2], "df_mm": [0, 2, 4, 0.5, 3, 4],
                        "direction": ["heating"] * 3 + ["cooling"] * 3})
    static = StaticInverse().fit(ctx)
    assert static.power(_request(0.0, 2.5))[0] == pytest.approx(1.0)  # mean curve 0.25, 2.5, 4
    branch = BranchInverse().fit(ctx)
    assert branch.power(_request(0.0, 3.0))[0] == pytest.approx(1.5)  # heating curve
    assert branch.power(_request(4.0, 3.0))[0] == pytest.approx(1.0)  # cooling curve
    rng = np.random.default_rng(0)
    n = 80
    di, df = rng.uniform(0, 6, n), rng.uniform(0, 6, n)
    train = pd.DataFrame({"di_mm": di, "df_mm": df, "prev_direction": rng.choice(["heating", "cooling"], n),
                          "duration_s": rng.choice([20.0, 30.0], n), "tau_s": 10.0, "delay_s": 0.0,
                          "target_power_w": 0.5 * df + 0.1 * (df > di)})
    gp = GPInverse(restarts=0).fit(train)
    request = _request(1.0, 4.0, trajectory=np.column_stack([np.linspace(0, 20, 100),
                                                             exponential(np.linspace(0, 20, 100), 1.0, 4.0, 10.0)]))
    assert gp.power(request)[0] == pytest.approx(2.1, abs=0.05)
    _, std = gp.predict(request)
    assert std < 0.1 and gp.power(request)[1] == 0.0  # its std is reported, not handed to the planner


def test_planned_end_comes_from_the_plans_shape_and_a_request_without_one_is_refused() -> None:
    from pipeline.model.numpy_ensemble import move_state, request_move

    def planned_end_of(request: MoveRequest) -> float:  # the state's third number, as the GP and a stack read it
        return float(move_state(request_move(request), 1)[0, 2])

    shaped = MoveRequest(1, 1.0, 5.0, 20.0, 20.0, "rest", np.zeros((100, 2)), tau_s=8.0, delay_s=2.0)
    assert planned_end_of(shaped) == pytest.approx(5.0 - 4.0 * np.exp(-18.0 / 8.0))  # the shape wins over the points
    t = np.linspace(0, 20, 100)
    assert planned_end_of(_request(1.0, 5.0, trajectory=np.column_stack([t, t / 4]))) == pytest.approx(5.0)
    with pytest.raises(ValueError, match="planned end"):
        planned_end_of(_request(1.0, 5.0))  # zeros: a trajectory that does not span the move is not read as 0 mm
    gp = GPInverse(restarts=0).fit(pd.DataFrame({"di_mm": t[:20], "df_mm": t[:20] + 1, "tau_s": 8.0, "delay_s": 0.0,
                                                 "duration_s": 20.0, "target_power_w": t[:20] / 4}))
    with pytest.raises(ValueError, match="needs the planned trajectory's shape"):
        gp.predict(_request(1.0, 5.0))


def test_gp_baseline_reads_the_moves_end_where_the_labels_follow_it() -> None:
    """Labels that follow the displacement reached when the move's time is up (not the fitted asymptote, which a
    short move only extrapolates): the GP's planned-end feature recovers them, from the request's trajectory."""
    assert planned_end_mm(pd.DataFrame({"di_mm": [0.0], "df_mm": [4.0], "tau_s": [10.0], "delay_s": [2.0],
                                        "duration_s": [12.0]}))[0] == pytest.approx(4.0 * (1 - np.exp(-1.0)))
    rng = np.random.default_rng(1)
    n = 120
    di, df, tau = rng.uniform(0, 6, n), rng.uniform(0, 6, n), rng.uniform(5.0, 40.0, n)
    train = pd.DataFrame({"di_mm": di, "df_mm": df, "tau_s": tau, "delay_s": 0.0, "duration_s": 20.0,
                          "prev_direction": "rest"})
    train["target_power_w"] = 0.5 * planned_end_mm(train)
    gp = GPInverse(restarts=0).fit(train)
    t = np.linspace(0, 20, 100)
    for tau_s in (8.0, 30.0):  # one target, two shapes: the slower move ends short of it and needs less power
        request = _request(1.0, 5.0, trajectory=np.column_stack([t, exponential(t, 1.0, 5.0, tau_s)]))
        assert gp.power(request)[0] == pytest.approx(0.5 * exponential(np.array([20.0]), 1.0, 5.0, tau_s)[0],
                                                     abs=0.08)


def test_camera_path_agrees_with_the_bench_and_its_error_model_is_small(tiny_params) -> None:
    rig = VirtualRig(*build_bench("nylon", profile="ideal"), 6.0)
    target = Target("t", "validation", 0, 0.0, 1.0, 4.0, 10.0)
    seeds = np.random.SeedSequence(5).spawn(3)
    pre = precondition(rig, target, 3, 20.0, seeds)
    times = np.linspace(0, 10, 100)
    settings = TrackSection(subpixel="gaussian")
    run_seeds = np.random.SeedSequence(6).spawn(3)
    direct = run_power(rig, pre, 3.0, 10.0, times, run_seeds, "direct", settings)
    camera_runs = run_power(rig, pre, 3.0, 10.0, times, run_seeds, "camera", settings)
    assert np.abs(camera_runs - direct).max() < 0.02  # mm: the tracking path's error
    # the bench's true runs kept per (per-run powers, duration): the same answers as simulating anew, and simulated
    # once; one power and that power given per run are the same runs
    truths: dict = {}
    for power in (3.0, [3.0, 3.0, 3.0]):
        np.testing.assert_array_equal(run_power(rig, pre, power, 10.0, times, run_seeds, "direct",
                                                settings, truths=truths), direct)
    assert list(truths) == [((3.0, 3.0, 3.0), 10.0)]
    shorter = run_power(rig, pre, 3.0, 5.0, times[:50], run_seeds, "direct", settings, truths=truths)
    assert len(truths) == 2 and shorter.shape == (3, 50)  # another duration is another simulation (its own noise)
    assert direct[:, -1].mean() > direct[:, 0].mean() + 1.0  # 1 → 3 W contracts the actuator
    model = identify_camera_error(rig, settings, [0.0, 3.0, 1.0], seed=2, step_s=5.0)
    assert abs(model.scale) < 0.003 and model.sigma_mm < 0.01
    real_rig = VirtualRig(*build_bench("nylon"), 6.0)  # the ruler's 1 % and the load's own motion, identified
    real_camera = real_rig.driver.camera
    real = identify_camera_error(real_rig, settings, [0.0, 4.0, 2.0, 0.0], seed=2)
    assert real.scale == pytest.approx(1 / real_camera.ruler_magnification - 1, abs=0.003)
    assert 0.002 < real.sigma_mm < 0.03
    # from a state far from rest (4 W held: ≈5 mm up), the rest still and the run are two takes: tracked throughout
    far = precondition(real_rig, Target("far", "validation", 0, 0.0, 4.0, 3.0, 10.0), 2, 20.0, seeds)
    far_direct = run_power(real_rig, far, 3.0, 10.0, times, run_seeds, "direct", settings)
    far_camera = run_power(real_rig, far, 3.0, 10.0, times, run_seeds, "camera", settings)
    assert far_direct[:, 0].min() > 3.0 and np.isfinite(far_camera).all()
    assert np.abs(far_camera - far_direct).max() < 0.15  # mm: the ruler's 1 %, the load's swing, the sensor noise
    noisy = CameraErrorModel(0.01, 0.005, 0.5).measure(np.linspace(0, 4, 20000), np.random.default_rng(0))
    resid = noisy - 1.01 * np.linspace(0, 4, 20000)
    assert np.std(resid) == pytest.approx(0.005, rel=0.05)
    assert np.corrcoef(resid[:-1], resid[1:])[0, 1] == pytest.approx(0.5, abs=0.03)


@pytest.fixture
def evaluated_copy(tiny_trained: Path, workspace: Path) -> Path:
    shutil.copytree(tiny_trained, workspace, dirs_exist_ok=True)
    return workspace


def _params(base: dict, **evaluate) -> object:
    return parse_params(dict(base, evaluate=dict(base["evaluate"], **evaluate)))


def test_stage_writes_metrics_tables_plots_and_logs_to_the_model_run(evaluated_copy: Path,
                                                                     tiny_params_dict: dict) -> None:
    from pipeline.stages.evaluate import evaluate

    def champion() -> str | None:
        try:
            return str(mlflow.MlflowClient().get_model_version_by_alias("controller-nylon", "champion").version)
        except mlflow.exceptions.MlflowException:
            return None

    before = champion()  # other tests may have promoted a version in the shared store
    metrics = evaluate(_params(tiny_params_dict), ws(evaluated_copy), show_progress=False)
    for key in ("rmse_mm", "spread_mm", "ratio", "final_error_mm", "stroke_mm", "baseline_static_rmse_mm",
                "baseline_branch_rmse_mm", "inference_ms", "oracle_rmse_mm", "floor_ratio"):
        assert np.isfinite(metrics[key]), key
    assert metrics["targets"] == metrics["evaluated_targets"] == 6 and metrics["seeds"] == [11]
    assert metrics["split_group"] == "pair" and len(metrics["rmse_ci_mm"]) == 2
    assert metrics["floor_ratio_ci"][0] <= metrics["floor_ratio"] <= metrics["floor_ratio_ci"][1]
    assert set(metrics["baselines"]) == {"static", "branch", "gp", "model", "oracle"}
    for b in metrics["baselines"].values():
        assert {"rmse_mm", "rmse_ci_mm", "paired_diff_ci_mm", "win_fraction", "refused"} <= set(b)
    assert set(metrics["sequence"]) == {"ensemble", "static", "branch", "gp", "model", "oracle"}
    floor = metrics["sequence"]["oracle"]  # each move's best constant power, the candidates the controllers' own
    assert floor["rmse_mm"] > 0 and metrics["sequence"]["ensemble"]["floor_ratio"] == pytest.approx(
        metrics["sequence"]["ensemble"]["rmse_mm"] / floor["rmse_mm"], rel=1e-3)
    for name, s in metrics["sequence"].items():  # every other controller paired with the ensemble over the moves
        if name != "ensemble":
            low, high = s["paired_diff_ci_mm"]
            assert s["paired_diff_mm"] == pytest.approx(s["rmse_mm"] - metrics["sequence"]["ensemble"]["rmse_mm"],
                                                        abs=2e-5) and low <= s["paired_diff_mm"] <= high, name
    assert metrics["oracle_rmse_mm"] <= min(b["rmse_mm"] for b in metrics["baselines"].values()) + 0.05
    assert metrics["camera_check"]["targets"] == 1 and metrics["camera_check"]["mean_abs_diff_mm"] < 0.05
    assert metrics["inference_ms"] < 100
    # a 300-epoch ensemble is not meant to pass: the verdict names conditions with their numbers
    assert not metrics["gate_passed"] and metrics["gate_failures"] and metrics["verdict_by_seed"] == {"11": False}
    assert json.loads((evaluated_copy / "metrics/nylon/evaluate.json").read_text())["rmse_mm"] == metrics["rmse_mm"]
    verdict = json.loads((evaluated_copy / "data/processed/nylon/evaluate/verdict.json").read_text())
    assert verdict["gate_passed"] is False and verdict["gate_failures"] == metrics["gate_failures"]
    table = pd.read_parquet(evaluated_copy / "data/processed/nylon/evaluate/targets.parquet")
    assert len(table) == 6 and {"ensemble_error_mm", "oracle_power_w", "gp_refused", "move_mm"} <= set(table.columns)
    # a target outside the trained range is counted, and every deployable controller's plan refuses it
    assert metrics["outside_envelope_targets"] == int(table.outside_envelope.sum())
    outside = table[table.outside_envelope]
    assert all(outside[f"{c}_refused"].all() for c in ("ensemble", "static", "branch", "gp", "model"))
    runs = pd.read_parquet(evaluated_copy / "data/processed/nylon/evaluate/runs.parquet")
    assert set(runs.controller) == {"ensemble", "static", "branch", "gp", "model", "oracle"}
    assert set(runs.run) == set(range(5))
    assert set(pd.read_parquet(evaluated_copy / "data/processed/nylon/evaluate/sequences.parquet").controller) == \
        {"ensemble", "static", "branch", "gp", "model", "oracle"}  # the programs' floor is drawn from it too
    for png in ("fig5b_members.png", "fig5c_runs.png", "forest.png", "error_vs_move.png", "sequence.png"):
        assert (evaluated_copy / "plots/nylon/evaluate" / png).stat().st_size > 10_000
    client = mlflow.MlflowClient()
    run_id = json.loads((evaluated_copy / "models/nylon/metadata.json").read_text())["mlflow_run_id"]
    run = client.get_run(run_id)
    assert run.data.metrics["evaluate_rmse_mm"] == pytest.approx(metrics["rmse_mm"])
    assert run.data.tags["evaluate_gate"].startswith("failed")
    assert champion() == before  # refused: the alias stays where it was


def test_gate_pass_promotes_the_evaluated_version(evaluated_copy: Path, tiny_params_dict: dict,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    import pipeline.control.comparison as comparison
    import pipeline.stages.evaluate as stage

    client = mlflow.MlflowClient()
    try:
        before = str(client.get_model_version_by_alias("controller-nylon", "champion").version)
    except mlflow.exceptions.MlflowException:
        before = None
    monkeypatch.setattr(comparison, "gate_failures", lambda *args: [])
    metrics = stage.evaluate(_params(tiny_params_dict, sequences={"programs": 0}, camera_check_targets=0),
                             ws(evaluated_copy), show_progress=False)
    version = json.loads((evaluated_copy / "models/nylon/metadata.json").read_text())["registered_version"]
    assert metrics["gate_passed"] and metrics["evaluated_version"] == version
    champion = mlflow.MlflowClient().get_model_version_by_alias("controller-nylon", "champion")
    assert str(champion.version) == version
    if before is None:  # leave the store as found
        client.delete_registered_model_alias("controller-nylon", "champion")
    else:
        client.set_registered_model_alias("controller-nylon", "champion", before)


def test_baselines_are_fitted_on_exactly_the_data_the_model_had(evaluated_copy: Path, tiny_params_dict: dict) -> None:
    from pipeline.dataset import read_dataset
    from pipeline.stages.evaluate import model_data

    train = read_dataset(evaluated_copy / "data/processed/nylon/dataset/train.parquet")
    meta = json.loads((evaluated_copy / "models/nylon/metadata.json").read_text())
    assert sorted(model_data(train, meta).sample_ids) == sorted(meta["data_ids"]) == sorted(train.sample_ids)
    quarter = {**meta, "data_ids": train.sample_ids[::4]}
    assert model_data(train, quarter).sample_ids == train.sample_ids[::4]


@pytest.mark.parametrize("damage, message", [
    ("segments", "segments.parquet: missing (run the denoise stage first)"),
    ("data_ids", "none of its data_ids is in the training set (retrain)"),
    ("envelope", "held-out moves starts and ends inside the training envelope"),
])
def test_bad_inputs_are_refused_clearly_and_the_previous_evaluation_is_kept(
        evaluated_copy: Path, tiny_params_dict: dict, capsys: pytest.CaptureFixture[str], damage: str,
        message: str) -> None:
    import yaml
    from conftest import cli

    from pipeline.stages.evaluate import main

    (evaluated_copy / "params.yaml").write_text(yaml.safe_dump(tiny_params_dict, sort_keys=False))
    previous = evaluated_copy / "metrics/nylon/evaluate.json"
    previous.parent.mkdir(parents=True, exist_ok=True)
    previous.write_text('{"rmse_mm": 0.123}\n')  # the last good evaluation
    if damage == "segments":
        (evaluated_copy / "data/processed/nylon/denoise/segments.parquet").unlink()
    elif damage == "envelope":  # every held-out target far past anything the model was trained on
        import pyarrow as pa
        import pyarrow.parquet as pq

        path = evaluated_copy / "data/processed/nylon/dataset/val.parquet"
        table = pq.read_table(path)
        far = pa.array((table["df_mm"].to_numpy() + 100.0).tolist())
        pq.write_table(table.set_column(table.schema.get_field_index("df_mm"), "df_mm", far), path)
    else:
        meta = evaluated_copy / "models/nylon/metadata.json"
        meta.write_text(json.dumps({**json.loads(meta.read_text()), "data_ids": ["nowhere/0"]}))
    assert main(cli(evaluated_copy)) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert previous.read_text() == '{"rmse_mm": 0.123}\n'
    assert not (evaluated_copy / "data/processed/nylon/evaluate").exists()
