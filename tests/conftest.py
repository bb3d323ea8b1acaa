"""Shared fixtures: the tiny profile, and one tiny bench recording made once per test session."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml

from pipeline.config import Params, parse_params, profile

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


@contextlib.contextmanager
def working_directory(path: Path) -> Iterator[Path]:
    old = Path.cwd()
    os.chdir(path)
    try:
        yield path
    finally:
        os.chdir(old)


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
    with working_directory(root):
        acquire(parse_params(tiny_params_dict), show_progress=False)
    return root


@pytest.fixture
def in_tmp(tmp_path: Path) -> Iterator[Path]:
    """Run the test inside an empty temporary working directory."""
    with working_directory(tmp_path):
        yield tmp_path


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
    with working_directory(root):
        track(params, show_progress=False)
        resample_all(params)
        denoise(params)
        split(params)
    return root


@pytest.fixture
def pipeline_copy(tiny_pipeline: Path, in_tmp: Path) -> Path:
    """A writable copy of :func:`tiny_pipeline`, as the working directory."""
    import shutil

    shutil.copytree(tiny_pipeline, in_tmp, dirs_exist_ok=True)
    return in_tmp


@pytest.fixture(scope="session")
def tiny_trained(tmp_path_factory: pytest.TempPathFactory, tiny_pipeline: Path, tiny_params_dict: dict) -> Path:
    """The tiny pipeline with a trained, registered ensemble (logged to the session's MLflow store)."""
    import shutil

    from pipeline.stages.train import train

    root = tmp_path_factory.mktemp("tiny_trained")
    shutil.copytree(tiny_pipeline, root, dirs_exist_ok=True)
    with working_directory(root):
        train(parse_params(tiny_params_dict), show_progress=False)
    return root
