"""MLflow tracking resolved in one place.

The tracking URI is ``MLFLOW_TRACKING_URI`` when set (a team's shared server), else a SQLite store at the
repository root, ``sqlite:///<repo root>/mlflow.db``. The root is ``DVC_ROOT`` when DVC sets it, so that
queued experiments (which run in a temporary copy) log into the real repository's store.
"""

from __future__ import annotations

import os

from pipeline.paths import repo_root

# MLflow and DVC must work offline and send nothing anywhere.
_TELEMETRY_OFF = {"MLFLOW_DISABLE_TELEMETRY": "true", "DO_NOT_TRACK": "true", "DVC_NO_ANALYTICS": "1"}


def disable_telemetry() -> None:
    """Switch off the usage telemetry of MLflow and DVC for this process and its children."""
    for key, value in _TELEMETRY_OFF.items():
        os.environ.setdefault(key, value)


def tracking_uri() -> str:
    """The MLflow tracking URI every stage uses."""
    uri = os.environ.get("MLFLOW_TRACKING_URI", "").strip()
    if uri:
        return uri
    return f"sqlite:///{repo_root() / 'mlflow.db'}"


def is_local_store(uri: str) -> bool:
    return uri.startswith("sqlite:") or uri.startswith("file:") or "://" not in uri


def get_or_create_experiment(name: str) -> str:
    """The experiment's id; a new one on a local store keeps its artifacts in ``<repo root>/mlruns``."""
    import mlflow

    existing = mlflow.get_experiment_by_name(name)
    if existing is not None:
        return existing.experiment_id
    location = (repo_root() / "mlruns" / name).as_uri() if is_local_store(tracking_uri()) else None
    return mlflow.create_experiment(name, artifact_location=location)


def git_commit() -> str | None:
    """The repository's HEAD commit (None outside git)."""
    import subprocess

    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo_root(), capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() or None


def provenance_tags(stage: str, material: str) -> dict[str, str]:
    """Tags every training run carries: what made it (stage, material, git commit) and, for ``dvc exp run``, the
    DVC experiment's name and baseline commit (DVC sets ``DVC_EXP_NAME`` and ``DVC_EXP_BASELINE_REV``), so a queued
    sweep's runs can be found in the MLflow UI by experiment name."""
    tags = {"material": material, "stage": stage, "git_commit": git_commit() or "unknown"}
    for env, tag in (("DVC_EXP_NAME", "dvc_experiment"), ("DVC_EXP_BASELINE_REV", "dvc_experiment_baseline")):
        if os.environ.get(env):
            tags[tag] = os.environ[env]
    return tags


def dvc_output_hash(path: str, lock_file: str = "dvc.lock") -> str | None:
    """The hash DVC recorded for an output ``path`` in ``dvc.lock`` (None when it has not recorded it)."""
    from pathlib import Path

    import yaml

    lock = Path(lock_file)
    if not lock.is_file():
        return None
    data = yaml.safe_load(lock.read_text()) or {}
    for stage in (data.get("stages") or {}).values():
        for out in stage.get("outs", []) or []:
            if out.get("path") == path:
                return out.get("md5") or out.get("hash")
    return None


def configure_mlflow() -> str:
    """Point MLflow at :func:`tracking_uri` (and its registry), telemetry off; returns the URI."""
    disable_telemetry()
    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")  # stages draw their own progress
    import mlflow  # imported lazily: stages that do not track should not pay for it

    uri = tracking_uri()
    mlflow.set_tracking_uri(uri)
    mlflow.set_registry_uri(uri)
    return uri
