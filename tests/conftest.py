"""Shared fixtures: the tiny profile, and one tiny bench recording made once per test session.

Stages take their workspace as a :class:`pipeline.paths.MaterialPaths`, so no test changes the working directory;
a stage's command line is pointed at a workspace with ``--params <workspace>/params.yaml``.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import yaml

from pipeline.config import Params, parse_params, profile
from pipeline.paths import MaterialPaths

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"

# Under xdist the suite already runs a test process per core, so a stage's pool in each would add only its start-up
# (each spawned worker imports the stage's modules): a stage whose `workers` is 0 shares the cores among the test
# processes instead (PIPELINE_WORKERS, inherited by the stages a test runs as commands). tests/test_parallel.py
# starts pools itself.
if os.environ.get("PYTEST_XDIST_WORKER_COUNT"):
    os.environ.setdefault("PIPELINE_WORKERS",
                          str(max(1, (os.cpu_count() or 1) // int(os.environ["PYTEST_XDIST_WORKER_COUNT"]))))


class FakeClock:
    """Virtual time for the VISA driver: sleeping advances it, so tests do not wait."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.t += max(seconds, 0.0)


def ws(root: Path, material: str = "nylon") -> MaterialPaths:
    """The workspace below ``root`` for ``material``."""
    return MaterialPaths(material, root)


def cli(root: Path, *args: str) -> list[str]:
    """A stage's command line for the workspace ``root``."""
    return ["--params", str(root / "params.yaml"), *args]


@pytest.fixture(scope="session", autouse=True)
def isolated_mlflow(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """Every test logs to a throw-away MLflow store, never to the repository's."""
    uri = f"sqlite:///{tmp_path_factory.mktemp('mlflow') / 'mlflow.db'}"
    old = os.environ.get("MLFLOW_TRACKING_URI")
    os.environ["MLFLOW_TRACKING_URI"] = uri
    os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
    os.environ.setdefault("DO_NOT_TRACK", "true")
    yield uri
    if old is None:
        os.environ.pop("MLFLOW_TRACKING_URI", None)
    else:
        os.environ["MLFLOW_TRACKING_URI"] = old


@pytest.fixture(scope="session")
def tiny_params_dict() -> dict:
    return profile("tiny")


@pytest.fixture(scope="session")
def tiny_params(tiny_params_dict: dict) -> Params:
    return parse_params(tiny_params_dict)


def _built_once(tmp_path_factory: pytest.TempPathFactory, name: str, build: Callable[[Path], None]) -> Path:
    """A read-only fixture folder built once per test run. Under xdist the first worker to ask builds it while the
    others wait on a file lock, and all of them read the same folder (pytest-xdist's recipe for session data)."""
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        root = tmp_path_factory.mktemp(name)
        build(root)
        return root
    from filelock import FileLock

    shared = tmp_path_factory.getbasetemp().parent  # this run's folder, above each worker's own
    root, done = shared / name, shared / f"{name}.done"
    with FileLock(shared / f"{name}.lock"):
        if not done.exists():  # a worker whose build failed left no marker: the next one builds afresh
            shutil.rmtree(root, ignore_errors=True)
            root.mkdir()
            build(root)
            done.touch()
    return root


@pytest.fixture(scope="session")
def tiny_workspace(tmp_path_factory: pytest.TempPathFactory, tiny_params_dict: dict) -> Path:
    """A folder holding a tiny profile ``params.yaml`` and the acquire stage's outputs for it (read-only use)."""
    from pipeline.stages.acquire import acquire

    def build(root: Path) -> None:
        (root / "params.yaml").write_text(yaml.safe_dump(tiny_params_dict, sort_keys=False))
        acquire(parse_params(tiny_params_dict), ws(root), show_progress=False)

    return _built_once(tmp_path_factory, "tiny", build)


@pytest.fixture
def workspace(tmp_path: Path) -> Path:
    """An empty workspace folder (the test's own ``tmp_path``)."""
    return tmp_path


@pytest.fixture(scope="session")
def tiny_pipeline(tmp_path_factory: pytest.TempPathFactory, tiny_workspace: Path, tiny_params_dict: dict) -> Path:
    """The tiny workspace carried through track, resample, denoise and split (read-only use)."""
    from pipeline.stages.denoise import denoise
    from pipeline.stages.resample import resample_all
    from pipeline.stages.split import split
    from pipeline.stages.track import track

    def build(root: Path) -> None:
        shutil.copytree(tiny_workspace, root, dirs_exist_ok=True)
        params = parse_params(tiny_params_dict)
        track(params, ws(root), show_progress=False)
        resample_all(params, ws(root))
        denoise(params, ws(root))
        split(params, ws(root))

    return _built_once(tmp_path_factory, "tiny_pipeline", build)


@pytest.fixture
def pipeline_copy(tiny_pipeline: Path, workspace: Path) -> Path:
    """A writable copy of :func:`tiny_pipeline`."""
    shutil.copytree(tiny_pipeline, workspace, dirs_exist_ok=True)
    return workspace


@pytest.fixture(scope="session")
def tiny_trained(tmp_path_factory: pytest.TempPathFactory, tiny_pipeline: Path, tiny_params_dict: dict) -> Path:
    """The tiny pipeline with a trained, registered ensemble (logged to the worker's own MLflow store, so built once
    per worker, not shared)."""
    from pipeline.stages.train import train

    root = tmp_path_factory.mktemp("tiny_trained")
    shutil.copytree(tiny_pipeline, root, dirs_exist_ok=True)
    train(parse_params(tiny_params_dict), ws(root), show_progress=False)
    return root
