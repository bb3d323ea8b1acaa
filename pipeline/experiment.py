"""MLflow tracking resolved in one place.

The tracking URI is ``MLFLOW_TRACKING_URI`` when set (a team's shared server), else a SQLite store at the
repository root, ``sqlite:///<repo root>/mlflow.db``. The root is ``DVC_ROOT`` when DVC sets it, so that
queued experiments (which run in a temporary copy) log into the real repository's store.
"""

from __future__ import annotations

import os

from pipeline.paths import repo_root

# MLflow and DVC must work offline and send nothing anywhere.
_TELEMETRY_OFF = {"MLFLOW_ENABLE_TELEMETRY": "false", "DO_NOT_TRACK": "1", "DVC_NO_ANALYTICS": "1"}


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


def configure_mlflow() -> str:
    """Point MLflow at :func:`tracking_uri` (and its registry), telemetry off; returns the URI."""
    disable_telemetry()
    import mlflow  # imported lazily: stages that do not track should not pay for it

    uri = tracking_uri()
    mlflow.set_tracking_uri(uri)
    mlflow.set_registry_uri(uri)
    return uri
