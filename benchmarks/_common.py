"""Shared by the benchmark scripts: which machine measured, and where results go."""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from pipeline.dataset import Dataset

RESULTS = Path(__file__).resolve().parent / "results"
REPO = Path(__file__).resolve().parents[1]


def machine() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem_gib = None
    with contextlib.suppress(ValueError, OSError):
        mem_gib = round(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30, 1)
    return {"cpu": cpu, "cores": os.cpu_count(), "memory_gib": mem_gib, "python": sys.version.split()[0],
            "platform": platform.platform()}


def workspace_arguments(ap: argparse.ArgumentParser, material: str = "nitinol", repeats_help: str = "") -> None:
    """The options of a benchmark that trains on a workspace's dataset: --data (the workspace), --material,
    --params and --repeats (alternating runs: a shared host's speed drifts, so the median is reported)."""
    ap.add_argument("--data", type=Path, required=True, help="a workspace holding data/processed/<material>/dataset")
    ap.add_argument("--material", default=material)
    ap.add_argument("--params", type=Path, default=Path("params.yaml"))
    ap.add_argument("--repeats", type=int, default=3, help=repeats_help or "alternating rounds (a shared host's speed "
                                                                         "drifts: the median round is reported)")


def workspace_datasets(args: argparse.Namespace) -> tuple[Dataset, Dataset]:
    """(train, val) :class:`~pipeline.dataset.Dataset` of ``args.data``'s ``args.material``."""
    from pipeline.dataset import read_dataset

    folder = args.data / f"data/processed/{args.material}/dataset"
    return read_dataset(folder / "train.parquet"), read_dataset(folder / "val.parquet")


def save(name: str, result: dict) -> Path:
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    path.write_text(json.dumps(result, indent=2) + "\n")
    return path


def module_at(commit: str, path: str, name: str) -> ModuleType:
    """The module ``path`` as it was at ``commit``, imported under ``name`` (a baseline to time in this process; its
    own imports resolve to the current package)."""
    source = subprocess.run(["git", "-C", str(REPO), "show", f"{commit}:{path}"], check=True, capture_output=True,
                            text=True).stdout
    folder = Path(tempfile.mkdtemp())
    (folder / f"{name}.py").write_text(source)
    spec = importlib.util.spec_from_file_location(name, folder / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module
