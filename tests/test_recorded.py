"""Scoring recorded evaluation runs (``evaluate.source: recorded``): moves read off a session's clock relative to the
rest before each run, the bench evaluation's statistics, and the gate with the repeatability floor."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from pipeline.config import EvaluateSection
from pipeline.control.recorded import plan_from_protocol, recorded_results, score_recorded, window_runs


def _protocol() -> dict:
    return {"name": "evaluation", "registered_version": "2", "runs": 5, "precondition_s": 10.0,
            "targets": {"t": {"kind": "validation", "seed": 11, "p_before_w": 0.0, "p_from_w": 1.0, "df_mm": 3.0,
                              "duration_s": 4.0, "times_s": [0.0, 2.0, 4.0], "desired_mm": [1.0, 2.0, 3.0]}},
            "windows": [{"target": "t", "controller": "ensemble", "repeat": 0, "rest_end_s": 10.0,
                         "move_start_s": 20.0, "duration_s": 4.0, "power_w": 2.0}]}


def test_a_move_is_read_at_the_desired_times_relative_to_the_rest_before_its_run() -> None:
    t = np.arange(0.0, 30.0, 0.1)
    d = 5.0 + 0.5 * np.clip(t - 20.0, 0.0, None)  # 5 mm at rest, then 0.5 mm/s from the move's command
    valid = np.ones(len(t), bool)
    valid[(t > 21.0) & (t < 21.5)] = False  # lost frames are not read
    d[~valid] = 99.0
    run = window_runs(pd.DataFrame({"t_s": t, "displacement_mm": d, "valid": valid}), _protocol())[0]
    np.testing.assert_allclose(run["run_mm"], [0.0, 1.0, 2.0], atol=1e-9)
    short = pd.DataFrame({"t_s": t[t < 22], "displacement_mm": d[t < 22], "valid": valid[t < 22]})
    assert np.isnan(window_runs(short, _protocol())[0]["run_mm"]).all()  # the video ended mid-move


def _results(rng: np.random.Generator, bias: dict[str, float], n: int = 12) -> list[dict]:
    desired = np.linspace(0.0, 2.0, 10)
    out = []
    for k in range(n):
        row = {"target": f"t{k}", "desired_mm": desired, "repeats": 5}
        for c, b in bias.items():
            runs = desired + b * (1 + 0.2 * rng.standard_normal()) + 0.01 * rng.standard_normal((5, len(desired)))
            row.update({f"{c}_runs_mm": runs, f"{c}_error_mm": float(np.sqrt(np.mean((runs.mean(0) - desired) ** 2))),
                        f"{c}_spread_mm": float(np.sqrt(np.mean(runs.std(0, ddof=1) ** 2)))})
        out.append(row)
    return out


def test_recorded_scores_pair_controllers_and_gate_on_the_rigs_repeatability() -> None:
    results = _results(np.random.default_rng(0), {"ensemble": 0.02, "static": 0.3, "branch": 0.25, "oracle": 0.01})
    cfg = EvaluateSection(gate={"must_beat": ["static", "branch"], "not_worse_than": [], "resamples": 999,
                                "max_floor_ratio": 1.5})
    m = score_recorded(results, ["ensemble", "static", "branch", "oracle"], cfg)
    assert m["baselines"]["static"]["paired_diff_ci_mm"][0] > 0
    assert m["baselines"]["branch"]["win_fraction"] == 0.0  # as on the bench: the share where the baseline wins
    floor = np.sqrt(np.mean([r["ensemble_spread_mm"] ** 2 for r in results])) / np.sqrt(5)  # a 5-run mean's SE
    assert m["repeatability_floor_mm"] == pytest.approx(floor, abs=1e-5)
    assert m["floor_ratio"] == pytest.approx(m["rmse_mm"] / floor, rel=1e-3) and m["floor_ratio"] > 1.5
    assert len(m["gate_failures"]) == 1 and m["gate_failures"][0].startswith("floor_ratio ")
    assert m["oracle_rmse_mm"] < m["rmse_mm"]  # the bench oracle's power is reported, not gated on
    # a controller the gate compares with but the rig did not record fails the gate, by name
    cfg = EvaluateSection(gate={"must_beat": ["static", "gp"], "not_worse_than": [], "resamples": 999,
                                "max_floor_ratio": 1e6})
    m = score_recorded(results, ["ensemble", "static", "branch"], cfg)
    assert m["gate_failures"] == ["gp: not recorded (the gate compares with it: record it with --controllers)"]
    # too few targets for an interval: the gate fails, whatever the point estimates say
    m = score_recorded(results[:3], ["ensemble", "static", "branch"], cfg)
    assert "3 targets scored: a gate needs at least 10" in m["gate_failures"][0]


def test_the_floor_does_not_shrink_with_more_repeats() -> None:
    """The gate's floor is a five-run mean's standard error whatever the repeats: recording more cannot fail it."""
    cfg = EvaluateSection(gate={"must_beat": [], "not_worse_than": [], "resamples": 999})
    ratios = []
    for repeats in (5, 20):
        rng = np.random.default_rng(1)
        desired = np.linspace(0.0, 2.0, 10)
        results = []
        for k in range(12):
            runs = desired + 0.05 + 0.05 * rng.standard_normal((repeats, len(desired)))
            results.append({"target": f"t{k}", "desired_mm": desired, "repeats": repeats, "ensemble_runs_mm": runs,
                            "ensemble_error_mm": float(np.sqrt(np.mean((runs.mean(0) - desired) ** 2))),
                            "ensemble_spread_mm": float(np.sqrt(np.mean(runs.std(0, ddof=1) ** 2)))})
        ratios.append(score_recorded(results, ["ensemble"], cfg)["floor_ratio"])
    assert ratios[1] <= ratios[0] * 1.1


def test_only_repeats_with_every_controllers_run_are_scored_and_the_plan_comes_back() -> None:
    protocol = _protocol()
    first = protocol["windows"][0]
    protocol["windows"] = [{**first, "repeat": r, "controller": c, "power_w": p}
                           for r in range(3) for c, p in (("ensemble", 2.0), ("static", 2.5))]
    runs = [{**w, "session": "s", "run_mm": np.array([0.0, 1.0, 2.0 + w["repeat"]])} for w in protocol["windows"]]
    assert recorded_results(runs, protocol["targets"], ["ensemble", "static"])[0]["repeats"] == 3
    runs[3]["run_mm"] = np.full(3, np.nan)  # the camera lost static's run of repeat 1
    kept = recorded_results(runs, protocol["targets"], ["ensemble", "static"])[0]
    assert kept["repeats"] == 2 and kept["ensemble_runs_mm"][:, 2].tolist() == [2.0, 4.0]  # repeat 1 left out
    for r in runs:
        r["run_mm"] = np.full(3, np.nan)
    assert recorded_results(runs, protocol["targets"], ["ensemble", "static"]) == []
    plan = plan_from_protocol(protocol)
    assert plan["controllers"] == ["ensemble", "static"] and plan["targets"][0]["powers_w"] == {"ensemble": 2.0,
                                                                                                "static": 2.5}
    assert plan["registered_version"] == "2" and plan["precondition_s"] == 10.0


def test_a_move_is_read_where_its_command_really_went_out() -> None:
    t = np.arange(0.0, 40.0, 0.1)
    d = 5.0 + 0.5 * np.clip(t - 23.0, 0.0, None)  # the command went out 3 s late (a slow supply)
    protocol = _protocol()
    protocol["windows"][0].update({"rest_hold": 0, "start_hold": 1, "move_hold": 3})
    series = pd.DataFrame({"t_s": t, "displacement_mm": d, "valid": np.ones(len(t), bool)})
    run = window_runs(series, protocol, hold_starts_s=[0.0, 11.0, 17.0, 23.0])[0]
    np.testing.assert_allclose(run["run_mm"], [0.0, 1.0, 2.0], atol=1e-9)


def test_a_recorded_evaluation_refuses_clearly_and_keeps_the_previous_verdict(tmp_path, tiny_trained,
                                                                             tiny_params_dict) -> None:
    """No sessions, or a session recorded with another model version: a clear error, the earlier verdict kept."""
    import json
    import shutil

    from conftest import ws

    from pipeline.config import deep_merge, parse_params
    from pipeline.errors import StageError
    from pipeline.stages.evaluate import evaluate

    shutil.copytree(tiny_trained / "models", tmp_path / "models")
    verdict = ws(tmp_path).evaluate / "verdict.json"
    verdict.parent.mkdir(parents=True)
    verdict.write_text('{"gate_passed": false}\n')
    params = parse_params(deep_merge(tiny_params_dict, {"evaluate": {"source": "recorded"}}))
    with pytest.raises(StageError, match="no recorded evaluation sessions .* runner.py record --protocol evaluation"):
        evaluate(params, ws(tmp_path), show_progress=False)
    session = tmp_path / "data" / "evaluations" / "nylon" / "evaluation"
    session.mkdir(parents=True)
    (session / "session.json").write_text(json.dumps({
        "schema_version": 1, "session": "evaluation", "material": "nylon", "load_g": 50, "source": "rig",
        "fps": 30, "tracker_export": "track.txt", "video_start_in_log_s": "auto",
        "protocol": {"name": "evaluation", "registered_model": "controller-nylon", "registered_version": "999"}}))
    with pytest.raises(StageError, match="recorded with controller-nylon v999, but .* record the plan of this version"):
        evaluate(params, ws(tmp_path), show_progress=False)
    assert verdict.read_text() == '{"gate_passed": false}\n'


def test_a_run_is_scored_against_the_move_from_where_it_started() -> None:
    """A rig's runs start elsewhere than the bench's (other draws of the start state): the move from their own
    measured start is what they are scored on; the plan's trajectory is kept beside it."""
    from pipeline.control.recorded import anchored_desired
    from pipeline.model.numpy_ensemble import plan

    times, tau, delay = np.linspace(0.0, 4.0, 9), 1.5, 0.5
    planned = plan(1.0, 3.0, 4.0, 9, tau, delay)
    target = {"kind": "validation", "seed": 11, "p_before_w": 0.0, "p_from_w": 1.0, "df_mm": 3.0, "duration_s": 4.0,
              "times_s": times.tolist(), "desired_mm": planned[:, 1].tolist(), "tau_s": tau, "delay_s": delay}
    np.testing.assert_allclose(anchored_desired(target, 1.3), plan(1.3, 3.0, 4.0, 9, tau, delay)[:, 1])
    shape_only = {k: v for k, v in target.items() if k not in ("tau_s", "delay_s")}  # a plan of an earlier version
    np.testing.assert_allclose(anchored_desired(shape_only, 1.3), plan(1.3, 3.0, 4.0, 9, tau, delay)[:, 1])
    # a session: rest at 5 mm, the start state 1.3 mm up (not the bench's 1.0), then the τ-model move from there
    t = np.arange(0.0, 30.0, 0.1)
    moving = plan(1.3, 3.0, 4.0, 41, tau, delay)
    d = np.where(t < 15.0, 5.0, 6.3)
    d = np.where(t >= 20.0, 5.0 + np.interp(t - 20.0, moving[:, 0], moving[:, 1]), d)
    protocol = {**_protocol(), "targets": {"t": target}}
    protocol["windows"] = [{**protocol["windows"][0], "repeat": r, "controller": c}
                           for r in range(2) for c in ("ensemble", "static")]
    moves = window_runs(pd.DataFrame({"t_s": t, "displacement_mm": d, "valid": np.ones(len(t), bool)}), protocol)
    assert moves[0]["start_mm"] == pytest.approx(1.3, abs=1e-9)
    row = recorded_results([{**m, "session": "s"} for m in moves], protocol["targets"], ["ensemble", "static"])[0]
    assert row["ensemble_start_mm"] == pytest.approx(1.3, abs=1e-9)
    assert row["ensemble_error_mm"] == pytest.approx(0.0, abs=1e-3)  # it made the move from where it was
    assert row["ensemble_plan_error_mm"] > 0.1  # against the trajectory from the bench's start it is 0.3 mm off at t=0
