"""Shared fixtures: the tiny profile, and one tiny bench recording made once per test session.

Stages take their workspace as a :class:`pipeline.paths.MaterialPaths`, so no test changes the working directory;
a stage's command line is pointed at a workspace with ``--params <workspace>/params.yaml``.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml

from pipeline.config import Params, parse_params, profile
from pipeline.paths import MaterialPaths

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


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


@pytest.fixture(scope="session")
def tiny_workspace(tmp_path_factory: pytest.TempPathFactory, tiny_params_dict: dict) -> Path:
    """A folder holding a tiny profile ``params.yaml`` and the acquire stage's outputs for it (read-only use)."""
    from pipeline.stages.acquire import acquire

    root = tmp_path_factory.mktemp("tiny")
    (root / "params.yaml").write_text(yaml.safe_dump(tiny_params_dict, sort_keys=False))
    acquire(parse_params(tiny_params_dict), ws(root), show_progress=False)
    return root


@pytest.fixture
def workspace(tmp_path: Path) -> Path:
    """An empty workspace folder (the test's own ``tmp_path``)."""
    return tmp_path


@pytest.fixture(scope="session")
def tiny_pipeline(tmp_path_factory: pytest.TempPathFactory, tiny_workspace: Path, tiny_params_dict: dict) -> Path:
    """The tiny workspace carried through track, resample, denoise and split (read-only use)."""
    import shutil

    from pipeline.stages.denoise import denoise
    from pipeline.stages.resample import resample_all
    from pipeline.stages.split import split
    from pipeline.stages.track import track

    root = tmp_path_factory.mktemp("tiny_pipeline")
    shutil.copytree(tiny_workspace, root, dirs_exist_ok=True)
    params = parse_params(tiny_params_dict)
    track(params, ws(root), show_progress=False)
    resample_all(params, ws(root))
    denoise(params, ws(root))
    split(params, ws(root))
    return root


@pytest.fixture
def pipeline_copy(tiny_pipeline: Path, workspace: Path) -> Path:
    """A writable copy of :func:`tiny_pipeline`."""
    import shutil

    shutil.copytree(tiny_pipeline, workspace, dirs_exist_ok=True)
    return workspace


@pytest.fixture(scope="session")
def tiny_trained(tmp_path_factory: pytest.TempPathFactory, tiny_pipeline: Path, tiny_params_dict: dict) -> Path:
    """The tiny pipeline with a trained, registered ensemble (logged to the session's MLflow store)."""
    import shutil

    from pipeline.stages.train import train

    root = tmp_path_factory.mktemp("tiny_trained")
    shutil.copytree(tiny_pipeline, root, dirs_exist_ok=True)
    train(parse_params(tiny_params_dict), ws(root), show_progress=False)
    return root
