"""Where things live. Stage outputs are relative to the working directory DVC runs the stage in."""

from __future__ import annotations

import os
from pathlib import Path

#: The repository this package was imported from (the DVC workspace for ``dvc repro``).
PACKAGE_ROOT = Path(__file__).resolve().parents[1]


def repo_root() -> Path:
    """The real repository root.

    DVC exports ``DVC_ROOT`` to every stage; ``dvc exp run --queue`` runs stages in a temporary copy of the
    repository and points ``DVC_ROOT`` at the real one, so anything that must outlive that copy (the MLflow
    store) is placed there. Run by hand, a stage uses the nearest folder above the working directory that holds
    a ``dvc.yaml``, else this package's repository.
    """
    dvc_root = os.environ.get("DVC_ROOT")
    if dvc_root:
        return Path(dvc_root).resolve()
    here = Path.cwd().resolve()
    for folder in (here, *here.parents):
        if (folder / "dvc.yaml").is_file():
            return folder
    return PACKAGE_ROOT


PARAMS_FILE = Path("params.yaml")
RAW_DIR = Path("data/raw")
TRUTH_DIR = Path("data/bench_truth")
INTERIM_DIR = Path("data/interim")
PROCESSED_DIR = Path("data/processed")
METRICS_DIR = Path("metrics")
PLOTS_DIR = Path("plots")


def metrics_file(material: str, stage: str) -> Path:
    """``metrics/<material>/<stage>.json``: one metrics file per stage and material."""
    return METRICS_DIR / material / f"{stage}.json"


def plots_dir(material: str, stage: str) -> Path:
    """``plots/<material>/<stage>/``."""
    return PLOTS_DIR / material / stage
