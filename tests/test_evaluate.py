"""Evaluation: metrics with known answers, the gate, baselines, the envelope, and the stage on the tiny model."""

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
from pipeline.config import TrackSection, parse_params
from pipeline.control.baselines import BranchInverse, StaticInverse
from pipeline.control.evaluation import Target, aggregate, precondition, run_power, trajectory_metrics
from pipeline.model.artifact import ControllerArtifact


def test_metrics_on_synthetic_runs_with_known_offset_and_spread() -> None:
    points = 100
    desired = [np.linspace(0, 5, points), np.linspace(3, 1, points)]
    pattern = np.array([-2.0, -1.0, 0.0, 1.0, 2.0])[:, None] * np.ones(points)  # sample std = sqrt(2.5)
    offset, scale = 0.2, 0.05
    runs = [d + offset + scale * pattern for d in desired]
    got = aggregate(desired, runs)
    assert got["rmse_mm"] == pytest.approx(offset)
    assert got["spread_mm"] == pytest.approx(scale * np.sqrt(2.5))
    assert got["ratio"] == pytest.approx(offset / (scale * np.sqrt(2.5)))
    assert got["final_error_mm"] == pytest.approx(offset)
    one = trajectory_metrics(desired[0], runs[0])
    assert one == pytest.approx({"rmse_mm": offset, "spread_mm": scale * np.sqrt(2.5), "final_error_mm": offset})


def test_gate_checks_each_condition(tiny_params) -> None:
    from pipeline.stages.evaluate import gate

    good = {"ratio": 1.2, "rmse_mm": 0.1, "stroke_mm": 7.0, "baseline_static_rmse_mm": 0.3,
            "baseline_branch_rmse_mm": 0.2}
    cfg = tiny_params.evaluate
    assert gate(good, cfg) == []
    assert gate({**good, "ratio": 1.6}, cfg) == ["ratio 1.60 > gate.max_ratio 1.5"]
    assert gate({**good, "rmse_mm": 0.25}, cfg)[0].startswith("rmse 0.250 mm > 0.03 × stroke = 0.210 mm")
    failures = gate({**good, "baseline_branch_rmse_mm": 0.05}, cfg)
    assert failures == ["does not beat the branch baseline (0.100 ≥ 0.050 mm)"]


def test_baselines_invert_their_curves() -> None:
    ctx = pd.DataFrame({"target_power_w": [0, 1, 2, 0, 1, 2], "df_mm": [0, 2, 4, 0.5, 3, 4],
                        "direction": ["heating"] * 3 + ["cooling"] * 3})
    static = StaticInverse().fit(ctx)
    assert static.power(0.0, 2.5) == pytest.approx(1.0)  # mean curve 0.25, 2.5, 4
    branch = BranchInverse().fit(ctx)
    assert branch.power(0.0, 3.0) == pytest.approx(1.5)  # heating curve
    assert branch.power(4.0, 3.0) == pytest.approx(1.0)  # cooling curve


def test_camera_measurement_agrees_with_the_bench(tiny_params) -> None:
    actuator, camera = build_bench("nylon")
    target = Target("t", "validation", 0.0, 1.0, 4.0, 10.0)
    seeds = np.random.SeedSequence(5).spawn(3)
    pre = precondition(actuator, target, 3, 20.0, 1 / 30, seeds)
    times = np.linspace(0, 10, 100)
    settings = TrackSection(subpixel="gaussian")
    run_seeds = np.random.SeedSequence(6).spawn(3)
    direct = run_power(actuator, camera, pre, 3.0, 10.0, times, run_seeds, "direct", settings)
    camera_runs = run_power(actuator, camera, pre, 3.0, 10.0, times, run_seeds, "camera", settings)
    assert np.abs(camera_runs - direct).max() < 0.02  # mm: the tracking path's error
    assert direct[:, -1].mean() > direct[:, 0].mean() + 1.0  # 1 → 3 W contracts the actuator


@pytest.fixture
def evaluated_copy(tiny_trained: Path, workspace: Path) -> Path:
    shutil.copytree(tiny_trained, workspace, dirs_exist_ok=True)
    return workspace


def _params(base: dict, **evaluate) -> object:
    return parse_params(dict(base, evaluate=dict(base["evaluate"], measure="direct", **evaluate)))


def test_stage_writes_metrics_tables_plots_and_logs_to_the_model_run(evaluated_copy: Path,
                                                                     tiny_params_dict: dict) -> None:
    from pipeline.stages.evaluate import evaluate

    def champion() -> str | None:
        try:
            return str(mlflow.MlflowClient().get_model_version_by_alias("controller-nylon", "champion").version)
        except mlflow.exceptions.MlflowException:
            return None

    before = champion()  # other tests may have promoted a version in the shared store
    metrics = evaluate(_params(tiny_params_dict, gate={"max_ratio": 1.5, "max_rmse_fraction": 1e-6}),
                       ws(evaluated_copy), show_progress=False)
    for key in ("rmse_mm", "spread_mm", "ratio", "final_error_mm", "stroke_mm", "baseline_static_rmse_mm",
                "baseline_branch_rmse_mm", "inference_ms"):
        assert np.isfinite(metrics[key]), key
    assert metrics["evaluated_targets"] + metrics["outside_envelope_targets"] == 6
    assert metrics["inference_ms"] < 100
    assert not metrics["gate_passed"] and any("× stroke" in f for f in metrics["gate_failures"])
    assert json.loads((evaluated_copy / "metrics/nylon/evaluate.json").read_text())["rmse_mm"] == metrics["rmse_mm"]
    verdict = json.loads((evaluated_copy / "data/processed/nylon/evaluate/verdict.json").read_text())
    assert verdict["gate_passed"] is False and verdict["gate_failures"] == metrics["gate_failures"]
    table = pd.read_parquet(evaluated_copy / "data/processed/nylon/evaluate/targets.parquet")
    assert len(table) == 6 and {"ensemble_rmse_mm", "static_power_w", "branch_spread_mm"} <= set(table.columns)
    runs = pd.read_parquet(evaluated_copy / "data/processed/nylon/evaluate/runs.parquet")
    assert set(runs.controller) == {"ensemble", "static", "branch"} and set(runs.run) == set(range(5))
    for png in ("fig5b_members.png", "fig5c_runs.png", "error_per_target.png"):
        assert (evaluated_copy / "plots/nylon/evaluate" / png).stat().st_size > 10_000
    client = mlflow.MlflowClient()
    run_id = json.loads((evaluated_copy / "models/nylon/metadata.json").read_text())["mlflow_run_id"]
    run = client.get_run(run_id)
    assert run.data.metrics["evaluate_rmse_mm"] == pytest.approx(metrics["rmse_mm"])
    assert run.data.tags["evaluate_gate"].startswith("failed")
    assert champion() == before  # refused: the alias stays where it was


def test_gate_pass_promotes_the_evaluated_version(evaluated_copy: Path, tiny_params_dict: dict,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    import pipeline.stages.evaluate as stage

    client = mlflow.MlflowClient()
    try:
        before = str(client.get_model_version_by_alias("controller-nylon", "champion").version)
    except mlflow.exceptions.MlflowException:
        before = None
    monkeypatch.setattr(stage, "gate", lambda metrics, cfg: [])
    metrics = stage.evaluate(_params(tiny_params_dict), ws(evaluated_copy), show_progress=False)
    version = json.loads((evaluated_copy / "models/nylon/metadata.json").read_text())["registered_version"]
    assert metrics["gate_passed"] and metrics["evaluated_version"] == version
    champion = mlflow.MlflowClient().get_model_version_by_alias("controller-nylon", "champion")
    assert str(champion.version) == version
    if before is None:  # leave the store as found
        client.delete_registered_model_alias("controller-nylon", "champion")
    else:
        client.set_registered_model_alias("controller-nylon", "champion", before)


def test_a_target_outside_the_envelope_is_reported_not_extrapolated(evaluated_copy: Path,
                                                                    tiny_params_dict: dict) -> None:
    import pipeline.stages.evaluate as stage

    env = json.loads((evaluated_copy / "models/nylon/envelope.json").read_text())
    far = Target("far", "off-grid", 0.0, 0.0, env["displacement_mm"][1] + 3.0, 15.0)
    controller = ControllerArtifact.load(evaluated_copy / "models/nylon")
    job = {"material": "nylon", "plugin": None, "overrides": {}, "camera": {}, "arrays": controller.arrays,
           "tau": controller.tau, "points": env["points"], "runs": 2, "precondition_s": 10.0, "seed": 1,
           "static": None, "branch": None, "measure": "direct", "tracker": TrackSection(),
           "displacement_range": env["displacement_mm"],
           "margin_mm": 0.1, "power_range": env["power_w"], "target": far, "index": 0}
    result = stage._evaluate_target(job, None)
    assert result["status"].startswith("outside the training envelope")
    assert "ensemble_runs_mm" not in result  # nothing was applied to the actuator
