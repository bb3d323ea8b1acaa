"""Atomic outputs: a failed stage leaves the previous good output intact.

Every file is written to a temporary sibling and moved into place with ``os.replace``; a folder is
built beside its target and swapped in only when complete. Temporary siblings carry the writer's process id
(``.<name>.<pid>.<random>.tmp``): a writer killed with ``kill -9`` cannot remove its own, so the next writer of the
same target removes those whose process is gone.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.errors import PipelineError


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def clear_stale_temporaries(target: Path) -> list[Path]:
    """Remove the temporary siblings of ``target`` left by writers that no longer run; returns what was removed.

    Matches only this module's own names for ``target`` (``.<name>.<pid>.<random>.tmp``, ``.<name>.old.<pid>``,
    and the pid-less ``.<name>.<random>.tmp`` of earlier versions), so nothing else in the folder is touched.
    """
    if not target.parent.is_dir():
        return []
    name = re.escape(target.name)
    with_pid = re.compile(rf"^\.{name}\.(?:old\.)?(\d+)(?:\.[^.]+\.tmp)?$")
    legacy = re.compile(rf"^\.{name}\.[^.]+\.tmp$")
    removed = []
    for entry in target.parent.iterdir():
        match = with_pid.match(entry.name)
        if match:
            if _alive(int(match.group(1))):
                continue
        elif not legacy.match(entry.name):
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry, ignore_errors=True)
        else:
            entry.unlink(missing_ok=True)
        removed.append(entry)
    return removed


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``target``; on success it replaces ``target``, on error it is removed."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    clear_stale_temporaries(target)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.{os.getpid()}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.replace(tmp_path, target)
    finally:
        tmp_path.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_dir(target: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield an empty temporary folder beside ``target``; on success it replaces ``target`` whole."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    clear_stale_temporaries(target)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.{os.getpid()}.", suffix=".tmp", dir=target.parent))
    try:
        yield tmp
        old = None
        if target.exists():
            old = target.with_name(f".{target.name}.old.{os.getpid()}")
            os.replace(target, old)
        os.replace(tmp, target)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def read_checked_parquet(path: str | os.PathLike[str], columns: tuple[str, ...] | list[str], missing_hint: str,
                         error: type[Exception] = PipelineError) -> pa.Table:
    """A Parquet table that must exist and hold ``columns``; otherwise ``error`` names the file and what is wrong.

    ``missing_hint`` says how to make a missing file, e.g. "run the denoise stage first".
    """
    path = Path(path)
    if not path.is_file():
        raise error(f"{path}: missing ({missing_hint})")
    table = pq.read_table(path)
    absent = [c for c in columns if c not in table.column_names]
    if absent:
        raise error(f"{path}: missing columns {absent}; expected {list(columns)}")
    return table


def write_json(path: str | os.PathLike[str], data: Any) -> None:
    """Write ``data`` as indented JSON, atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2, sort_keys=False) + "\n")


def write_parquet(path: str | os.PathLike[str], frame: pd.DataFrame) -> None:
    """Write a DataFrame as Parquet (pyarrow), atomically."""
    with atomic_path(path) as tmp:
        frame.to_parquet(tmp, engine="pyarrow", index=False)
