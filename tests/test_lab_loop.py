"""The lab's whole loop on the virtual rig (the runner's sim driver, whose camera films the bench), tiny profile:
``record`` → ``acquire`` (recorded) → track (``"auto"`` sync) → resample → denoise, and a bench-evaluated, deployed
controller → ``evaluate-plan`` → ``record --protocol evaluation`` → ``evaluate`` (recorded), whose numbers agree with
the bench evaluation of the same targets."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import ws

from pipeline.config import deep_merge, parse_params
from pipeline.runner.cli import main as runner_main

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("lab_loop")]


@pytest.fixture(scope="module")
def evaluated_and_deployed(tmp_path_factory: pytest.TempPathFactory, tiny_trained: Path,
                           tiny_params_dict: dict) -> Path:
    """The tiny trained model evaluated on the bench and deployed (forced, as the tiny profile says). Without the
    evaluation's sequences and camera check, which the evaluation plan does not carry (tests/test_evaluate.py
    covers them)."""
    from pipeline.stages.deploy import deploy
    from pipeline.stages.evaluate import evaluate

    root = tmp_path_factory.mktemp("lab_loop")
    shutil.copytree(tiny_trained, root, dirs_exist_ok=True)
    params = parse_params(deep_merge(tiny_params_dict, {"evaluate": {"camera_check_targets": 0,
                                                                      "sequences": {"programs": 0}}}))
    evaluate(params, ws(root), show_progress=False)
    assert deploy(params, ws(root))["deployed"]
    return root


def test_record_acquire_and_sync_on_the_virtual_rig(tmp_path: Path, tiny_params_dict: dict) -> None:
    """Nitinol: its logged resistance follows its phase, so "auto" sync is good to a frame (nylon's lag behind a power
    step is its own and varies, which bounds its sync to about ±0.5 s: tests/test_sync.py)."""
    from pipeline.stages.acquire import acquire
    from pipeline.stages.denoise import denoise
    from pipeline.stages.resample import resample_all
    from pipeline.stages.track import track

    out = tmp_path / "data" / "recordings"
    assert runner_main(["record", "--protocol", "fig2a", "--levels-w", "0.06:0.26:0.1", "--dwells-s", "10",
                        "--precondition-s", "10", "--material", "nitinol", "--load-g", "50", "--max-power-w", "0.3",
                        "--driver", "sim", "--virtual-camera", "--out", str(out), "--seed", "3"]) == 0
    folder = out / "nitinol" / "dwell10s"
    recorded = json.loads((folder / "session.json").read_text())
    assert recorded["video_start_in_log_s"] == "auto" and "fill_in" not in recorded
    params = parse_params(deep_merge(tiny_params_dict, {"acquire": {"source": "recorded"}}), material="nitinol")
    paths = ws(tmp_path, "nitinol")
    acquire(params, paths, show_progress=False)
    track(params, paths, show_progress=False)
    resample_all(params, paths)
    metrics = denoise(params, paths)
    true_offset = recorded["virtual_rig"]["true_video_start_in_log_s"]
    estimated = json.loads((tmp_path / "metrics/nitinol/track.json").read_text())["sessions"]["dwell10s"]["sync"]
    assert abs(estimated["video_start_in_log_s"] - true_offset) <= 1 / recorded["fps"]  # within one frame
    # the 6 pairs of 3 levels, and the camera's lead-in from 0 W and tail back to it: denoised like the bench's
    assert metrics["transitions"] == 8 and metrics["accepted"] >= 3


def test_the_evaluation_plan_runs_on_the_virtual_rig_and_agrees_with_the_bench(evaluated_and_deployed: Path,
                                                                             tiny_params_dict: dict, capsys) -> None:
    from pipeline.stages.evaluate import evaluate

    root = evaluated_and_deployed
    bundle = root / "models" / "deployed" / "nylon"
    plan = json.loads((bundle / "evaluation_plan.json").read_text())
    assert set(plan["controllers"]) == {"ensemble", "static", "branch", "gp", "model", "oracle"}
    assert plan["runs"] == 5
    bench = pd.read_parquet(root / "data/processed/nylon/evaluate/targets.parquet").set_index("target")
    # the runner's default rest before every run (five times the longest move): with 30 s, a target preconditioned
    # at 4 W started 0.26 mm RMS from its plan on the rig, still cooling from the run before, and no longer agreed
    common = ["--bundle", str(bundle), "--targets", "3", "--controllers", "ensemble,static,oracle",
              "--repeats", "2"]
    assert runner_main(["evaluate-plan", *common]) == 0
    assert "3 targets, runs per controller" in capsys.readouterr().out
    out = root / "data" / "evaluations"
    from pipeline.bench.protocols import recording_dose_j

    dose = recording_dose_j(parse_params(tiny_params_dict).acquire)  # the bench evaluation's specimen, as aged
    assert runner_main(["record", "--protocol", "evaluation", *common, "--load-g", "50", "--driver", "sim",
                        "--virtual-camera", "--out", str(out), "--seed", "4", "--sim-dose-j", str(dose)]) == 0
    params = parse_params(deep_merge(tiny_params_dict, {"evaluate": {"source": "recorded"}}))
    metrics = evaluate(params, ws(root), show_progress=False)
    assert metrics["source"] == "recorded" and metrics["targets"] == 3 and metrics["runs"] == 2
    assert set(metrics["baselines"]) == {"static", "oracle"} and metrics["dropped_targets"] == []
    assert any("gp: not recorded" in f for f in metrics["gate_failures"])  # the gate compares with every one
    assert "3 targets scored" in metrics["gate_failures"][0]  # and a short evaluation cannot pass it
    first = list(json.loads((root / "data/processed/nylon/evaluate/evaluation_plan.json").read_text())["targets"])
    first = [t["name"] for t in first]
    # the same targets on the bench: each target's recorded error agrees with the bench's within the two runs' own
    # noise (an n-run mean moves by about its runs' spread / √n, an upper bound for the error of a biased one; 3σ of
    # the difference, six comparisons). It replaced an overlap of two bootstrap intervals of three targets each,
    # which is no test of agreement: session 34's host drew three bench errors of static within 0.02 mm of each
    # other, [0.617, 0.631] mm, which the rig's 2-run [0.518, 0.614] missed by 3 µm. There the largest gap was
    # 0.88σ (static, 0.112 mm), the ensemble's 0.39σ
    mine = bench.loc[first]
    recorded = pd.read_parquet(root / "data/processed/nylon/evaluate/targets.parquet").set_index("target").loc[first]
    for c in ("ensemble", "static"):  # (the bench oracle's power is the bench specimen's best, not the rig's)
        noise = np.sqrt(recorded[f"{c}_spread_mm"] ** 2 / metrics["runs"] + mine[f"{c}_spread_mm"] ** 2 / plan["runs"])
        gap = (recorded[f"{c}_error_mm"] - mine[f"{c}_error_mm"]).abs()
        assert (gap <= 3 * noise).all(), (c, gap.round(4).tolist(), noise.round(4).tolist())
    assert metrics["repeatability_floor_mm"] > 0 and metrics["floor_ratio"] > 0
    # scored from where the rig's runs started; the error against the plan's own trajectory is reported beside it
    assert set(metrics["against_plan"]) == {"ensemble", "static", "oracle"}
    assert all(v["start_offset_rms_mm"] > 0 and v["plan_rmse_mm"] > 0 for v in metrics["against_plan"].values())
    verdict = json.loads((root / "data/processed/nylon/evaluate/verdict.json").read_text())
    assert verdict["source"] == "recorded" and verdict["gate_passed"] == metrics["gate_passed"]
