"""The user's tour, end to end on the tiny profile in a fresh copy of the repository: `dvc repro` for both
materials, the notebooks on its outputs, a DVC remote round trip and a queued sweep. One `dvc repro` serves them all
(one xdist group). The MLflow UI in a real browser is tests/test_mlflow_ui.py: on the train stage's own run, beside
this group rather than after it (the repro is the suite's longest chain)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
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
    # the stages write their bytecode into the clone's code folders, as on a user's machine (this one sets
    # PYTHONDONTWRITEBYTECODE): the second `dvc repro` below must still be a no-op (.dvcignore)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    env.pop("MLFLOW_TRACKING_URI", None)  # the default store: <clone>/mlflow.db
    return subprocess.run([sys.executable, "-m", "dvc", *args], cwd=root, env=env, capture_output=True, text=True,
                          timeout=900)


pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("e2e")]


def _git(root: Path, *args: str) -> str:
    return subprocess.run(["git", *args], cwd=root, check=True, capture_output=True, text=True).stdout


@pytest.fixture(scope="module")
def reproduced(clone: Path) -> Path:
    """The clone after one `dvc repro`, committed (as a user would before sharing or sweeping)."""
    first = _dvc(clone, "repro")
    assert first.returncode == 0, first.stdout[-5000:] + first.stderr[-5000:]
    _git(clone, "add", "-A")
    _git(clone, "-c", "user.email=test@localhost", "-c", "user.name=test", "commit", "-qm", "tiny pipeline")
    return clone


def test_dvc_repro_runs_the_pipeline_and_then_is_a_no_op(reproduced: Path) -> None:
    clone = reproduced
    assert sorted(p.name for p in (clone / "data/raw/nylon").iterdir()) == ["dwell15s", "dwell25s"]
    characterize = json.loads((clone / "metrics/nylon/characterize.json").read_text())
    assert characterize["hysteresis_w"] > 0 and characterize["stroke_mm"] > 0
    for png in ("fig1a_resistance.png", "fig1b_loop.png", "sources.png"):
        assert (clone / "plots/nylon/characterize" / png).stat().st_size > 10_000
    track = json.loads((clone / "metrics/nylon/track.json").read_text())
    assert track["lost"] == 0 and set(track["sessions"]) == {"dwell15s", "dwell25s"}
    for name in ("dwell15s", "dwell25s"):
        assert (clone / f"data/interim/nylon/track/{name}.parquet").is_file()
        assert (clone / f"data/interim/nylon/timeseries/{name}.parquet").is_file()
    denoise = json.loads((clone / "metrics/nylon/denoise.json").read_text())
    # measured 4 of 40: two small reversals not monotone, two 15 s dwells whose τ is not identified
    assert denoise["transitions"] == 40 and denoise["rejected_fraction"] <= 0.1
    split = json.loads((clone / "metrics/nylon/split.json").read_text())
    assert split["train"] + split["val"] == denoise["accepted"]
    assert (clone / "data/processed/nylon/dataset/train.parquet").is_file()
    train = json.loads((clone / "metrics/nylon/train.json").read_text())
    assert train["registered_version"] == "1" and (clone / "models/nylon/ensemble.npz").is_file()
    assert (clone / "mlflow.db").is_file()  # the default store sits in the repository
    evaluate = json.loads((clone / "metrics/nylon/evaluate.json").read_text())
    assert evaluate["measure"] == "model" and evaluate["evaluated_targets"] >= 1
    # the camera's error model is checked against rendered, tracked runs on a few targets: they must agree
    check = evaluate["camera_check"]
    assert check["targets"] >= 1 and check["mean_abs_diff_mm"] < 0.05
    assert {"rmse_mm", "spread_mm", "ratio", "baseline_static_rmse_mm", "inference_ms"} <= set(evaluate)

    # nitinol: its own data stages, fine-tuned from nylon, evaluated, deployed
    assert sorted(p.name for p in (clone / "data/raw/nitinol").iterdir()) == ["dwell10s", "dwell6s"]
    finetune = json.loads((clone / "metrics/nitinol/finetune.json").read_text())
    assert finetune["source_model"] == "controller-nylon" and finetune["candidate"] in finetune["strategies"]
    # the first layer's largest change: L2-SP moves it, the frozen body keeps it (its head is refitted)
    moved = finetune["weights_moved_from_source"]
    assert moved > 0 if finetune["strategy"] == "l2sp" else moved == 0.0
    # every L2-SP candidate (with each prior and finetune.stack kind: "l2sp", "l2sp+branch, stack gp", …) moved it
    l2sp = [v for k, v in finetune["strategies"].items() if k.split(",")[0].split("+")[0] == "l2sp"]
    assert l2sp and all(v["weights_moved_from_source"] > 0 for v in l2sp)
    report = json.loads((clone / "metrics/finetune.json").read_text())
    assert {"finetune_val_rmse_w", "scratch_same_data_val_rmse_w", "scratch_all_data_val_rmse_w", "data_fraction",
            "nitinol_rmse_mm", "nitinol_baseline_static_rmse_mm"} <= set(report)
    # the learning curve on the bench: every point's ensemble run on the evaluation's targets, paired by fraction
    curve = json.loads((clone / "metrics/nitinol/evaluate.json").read_text())["learning_curve"]
    for arm in ("finetune", "scratch"):
        assert [(p["fraction"], p["seed"]) for p in curve["points"][arm]] == [(0.5, 7), (0.5, 8), (1.0, 7), (1.0, 8)]
        for p in curve["points"][arm]:
            assert p["bench_rmse_mm_ci"][0] <= p["bench_rmse_mm"] <= p["bench_rmse_mm_ci"][1]
    assert [r["fraction"] for r in curve["paired"]] == [0.5, 1.0] and curve["targets"] >= 1
    assert curve["finetune_fraction_vs_scratch_all"]["fraction"] == finetune["data_fraction"]
    assert "curve_bench_finetune_beats_scratch_at_every_fraction" in report["goals"]
    assert (clone / "plots/nitinol/evaluate/learning_curve_bench.png").is_file()
    for material in ("nylon", "nitinol"):
        bundle = json.loads((clone / f"models/deployed/{material}/bundle.json").read_text())
        assert bundle["material"] == material and bundle["registered_model"] == f"controller-{material}"

    assert list((clone / "pipeline/bench").glob("__pycache__/*.pyc"))  # the stages did write bytecode
    again = _dvc(clone, "repro")
    assert again.returncode == 0, again.stderr
    assert "Data and pipelines are up to date" in again.stdout

    shown = _dvc(clone, "metrics", "show", "--json")
    table = _dvc(clone, "metrics", "show")  # the headline numbers: one short row per material
    assert table.returncode == 0 and max(len(line) for line in table.stdout.splitlines()) <= 120, table.stdout
    assert {"metrics/nylon.json", "metrics/nitinol.json"} <= {line.split()[0] for line in table.stdout.splitlines()}
    import mlflow

    client = mlflow.MlflowClient(f"sqlite:///{clone / 'mlflow.db'}")
    assert str(client.get_model_version_by_alias("controller-nylon", "candidate").version) == "1"
    assert str(client.get_model_version_by_alias("controller-nitinol", "candidate").version) == "1"
    assert shown.returncode == 0 and "rmse_mm" in shown.stdout and "gate" in shown.stdout


@pytest.mark.parametrize("notebook", sorted(p.name for p in (REPO / "notebooks").glob("*.ipynb")))
def test_notebooks_run_on_the_pipeline_outputs(reproduced: Path, notebook: str) -> None:
    import nbformat
    from nbclient import NotebookClient

    book = nbformat.read(reproduced / "notebooks" / notebook, as_version=4)
    assert all(not c.get("outputs") for c in book.cells if c.cell_type == "code"), "outputs must be stripped in git"
    old = os.environ.get("PIPELINE_ROOT")
    os.environ["PIPELINE_ROOT"] = str(reproduced)  # the kernel inherits it
    try:
        NotebookClient(book, timeout=300, kernel_name="python3",
                       resources={"metadata": {"path": str(reproduced / "notebooks")}}).execute()
    finally:
        if old is None:
            os.environ.pop("PIPELINE_ROOT", None)
        else:
            os.environ["PIPELINE_ROOT"] = old
    images = [o for c in book.cells if c.cell_type == "code" for o in c.outputs if "image/png" in o.get("data", {})]
    assert images, f"{notebook} drew no figure"


def test_outputs_round_trip_through_a_dvc_remote(reproduced: Path, tmp_path: Path) -> None:
    remote = tmp_path / "remote"
    assert _dvc(reproduced, "remote", "add", "-d", "team", str(remote)).returncode == 0
    pushed = _dvc(reproduced, "push")
    assert pushed.returncode == 0, pushed.stderr
    _git(reproduced, "add", ".dvc/config")
    _git(reproduced, "-c", "user.email=test@localhost", "-c", "user.name=test", "commit", "-qm", "team remote")
    fresh = tmp_path / "fresh"
    _git(tmp_path, "clone", "-q", str(reproduced), str(fresh))
    pulled = _dvc(fresh, "pull")
    assert pulled.returncode == 0, pulled.stderr
    assert (fresh / "models/deployed/nylon/runner.py").is_file() and (fresh / "metrics/nylon/evaluate.json").is_file()
    status = _dvc(fresh, "status")
    assert status.returncode == 0 and "Data and pipelines are up to date" in status.stdout, status.stdout
    again = _dvc(fresh, "repro")
    assert again.returncode == 0 and "Data and pipelines are up to date" in again.stdout, again.stdout


def test_queued_sweep_logs_to_the_repository_store(reproduced: Path) -> None:
    import mlflow

    # the sweep's own stage (train): what it logs is the point, and everything downstream of train would take minutes
    queued = _dvc(reproduced, "exp", "run", "--queue", "-n", "l2-sweep", "-S", "train.l2_mean=0.0024", "train")
    assert queued.returncode == 0, queued.stderr
    started = _dvc(reproduced, "queue", "start")
    assert started.returncode == 0, started.stderr
    deadline = time.monotonic() + 600
    status = ""
    while time.monotonic() < deadline:
        status = _dvc(reproduced, "queue", "status").stdout
        if "Queued" not in status and "Running" not in status:
            break
        time.sleep(3)
    assert "Success" in status, status + _dvc(reproduced, "queue", "logs", "l2-sweep").stdout[-3000:]
    client = mlflow.MlflowClient(f"sqlite:///{reproduced / 'mlflow.db'}")  # the repository's store, not a copy's
    experiment = client.get_experiment_by_name("nylon")
    runs = client.search_runs([experiment.experiment_id], "tags.dvc_experiment = 'l2-sweep'")
    assert [r.data.tags["role"] for r in runs] == ["ensemble"]
    assert float(runs[0].data.params["l2_mean"]) == pytest.approx(0.0024)
    shown = _dvc(reproduced, "exp", "show", "--json")
    assert shown.returncode == 0 and "l2-sweep" in shown.stdout
    compared = _dvc(reproduced, "exp", "show", "--only-changed", "--md")
    assert compared.returncode == 0 and "l2-sweep" in compared.stdout and "train.l2_mean" in compared.stdout
