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
        row = {"target": f"t{k}", "desired_mm": desired}
        for c, b in bias.items():
            runs = desired + b * (1 + 0.2 * rng.standard_normal()) + 0.01 * rng.standard_normal((5, len(desired)))
            row.update({f"{c}_runs_mm": runs, f"{c}_error_mm": float(np.sqrt(np.mean((runs.mean(0) - desired) ** 2))),
                        f"{c}_repeatability_mm": float(np.sqrt(np.mean(runs.std(0, ddof=1) ** 2 / 5)))})
        out.append(row)
    return out


def test_recorded_scores_pair_controllers_and_gate_on_the_repeatability_floor() -> None:
    results = _results(np.random.default_rng(0), {"ensemble": 0.02, "static": 0.3, "branch": 0.25})
    cfg = EvaluateSection(gate={"must_beat": ["static", "branch"], "not_worse_than": [], "resamples": 999,
                                "max_floor_ratio": 1.5})
    m = score_recorded(results, ["ensemble", "static", "branch"], cfg)
    assert m["baselines"]["static"]["paired_diff_ci_mm"][0] > 0 and m["baselines"]["branch"]["win_fraction"] == 1.0
    floor = np.sqrt(np.mean([r["ensemble_repeatability_mm"] ** 2 for r in results]))
    assert m["repeatability_floor_mm"] == pytest.approx(floor, abs=1e-5)
    assert m["floor_ratio"] == pytest.approx(m["rmse_mm"] / floor, rel=1e-3) and m["floor_ratio"] > 1.5
    assert len(m["gate_failures"]) == 1 and m["gate_failures"][0].startswith("floor_ratio 4.5")
    # a controller the gate compares with but the rig did not record fails the gate, by name
    cfg = EvaluateSection(gate={"must_beat": ["static", "gp"], "not_worse_than": [], "resamples": 999,
                                "max_floor_ratio": 1e6})
    m = score_recorded(results, ["ensemble", "static", "branch"], cfg)
    assert m["gate_failures"] == ["gp: not recorded (the gate compares with it: record it with --controllers)"]


def test_only_targets_with_every_controllers_runs_are_scored_and_the_plan_comes_back() -> None:
    protocol = _protocol()
    protocol["windows"].append({**protocol["windows"][0], "controller": "static", "power_w": 2.5})
    runs = [{**w, "run_mm": np.array([0.0, 1.0, 2.0])} for w in protocol["windows"]]
    assert len(recorded_results(runs, protocol["targets"], ["ensemble", "static"])) == 1
    runs[1]["run_mm"] = np.full(3, np.nan)  # the camera lost static's run
    assert recorded_results(runs, protocol["targets"], ["ensemble", "static"]) == []
    plan = plan_from_protocol(protocol)
    assert plan["controllers"] == ["ensemble", "static"] and plan["targets"][0]["powers_w"] == {"ensemble": 2.0,
                                                                                                "static": 2.5}
    assert plan["registered_version"] == "2" and plan["precondition_s"] == 10.0
