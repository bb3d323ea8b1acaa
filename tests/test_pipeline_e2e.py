"""`dvc repro` end to end on the tiny profile, in a fresh copy of the repository."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from pipeline.config import profile

REPO = Path(__file__).resolve().parents[1]


def _project_files() -> list[str]:
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=REPO,
                         check=True, capture_output=True, text=True).stdout
    return [line for line in out.splitlines() if line and (REPO / line).is_file()]


@pytest.fixture(scope="module")
def clone(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("clone")
    for rel in _project_files():
        if rel == "dvc.lock":  # a fresh start: nothing has run yet
            continue
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / rel, root / rel)
    (root / "params.yaml").write_text(yaml.safe_dump(profile("tiny"), sort_keys=False))
    subprocess.run(["git", "init", "-q"], cwd=root, check=True)
    return root


def _dvc(root: Path, *args: str) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
               DVC_NO_ANALYTICS="1")
    env.pop("DVC_ROOT", None)
    env.pop("MLFLOW_TRACKING_URI", None)  # the default store: <clone>/mlflow.db
    return subprocess.run([sys.executable, "-m", "dvc", *args], cwd=root, env=env, capture_output=True, text=True,
                          timeout=900)


@pytest.mark.slow
def test_dvc_repro_runs_the_pipeline_and_then_is_a_no_op(clone: Path) -> None:
    first = _dvc(clone, "repro")
    assert first.returncode == 0, first.stdout + first.stderr
    assert sorted(p.name for p in (clone / "data/raw/nylon").iterdir()) == ["dwell15s", "dwell25s"]
    characterize = json.loads((clone / "metrics/characterize.json").read_text())
    assert characterize["hysteresis_w"] > 0 and characterize["stroke_mm"] > 0
    for png in ("fig1a_resistance.png", "fig1b_loop.png", "sources.png"):
        assert (clone / "plots/characterize" / png).stat().st_size > 10_000
    track = json.loads((clone / "metrics/track.json").read_text())
    assert track["lost"] == 0 and set(track["sessions"]) == {"dwell15s", "dwell25s"}
    for name in ("dwell15s", "dwell25s"):
        assert (clone / f"data/interim/nylon/track/{name}.parquet").is_file()
        assert (clone / f"data/interim/nylon/timeseries/{name}.parquet").is_file()
    denoise = json.loads((clone / "metrics/denoise.json").read_text())
    assert denoise["transitions"] == 40 and denoise["rejected_fraction"] <= 0.05
    split = json.loads((clone / "metrics/split.json").read_text())
    assert split["train"] + split["val"] == denoise["accepted"]
    assert (clone / "data/processed/nylon/dataset/train.parquet").is_file()
    train = json.loads((clone / "metrics/train.json").read_text())
    assert train["registered_version"] == "1" and (clone / "models/nylon/ensemble.npz").is_file()
    assert (clone / "mlflow.db").is_file()  # the default store sits in the repository
    evaluate = json.loads((clone / "metrics/evaluate.json").read_text())
    assert evaluate["measure"] == "camera" and evaluate["evaluated_targets"] >= 1
    assert {"rmse_mm", "spread_mm", "ratio", "baseline_static_rmse_mm", "inference_ms"} <= set(evaluate)

    again = _dvc(clone, "repro")
    assert again.returncode == 0, again.stderr
    assert "Data and pipelines are up to date" in again.stdout

    shown = _dvc(clone, "metrics", "show", "--json")
    import mlflow

    client = mlflow.MlflowClient(f"sqlite:///{clone / 'mlflow.db'}")
    assert str(client.get_model_version_by_alias("controller-nylon", "candidate").version) == "1"
    assert shown.returncode == 0 and "hysteresis_w" in shown.stdout
