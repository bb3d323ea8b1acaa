"""Real servers for the integration tests: a private PostgreSQL cluster and an MLflow tracking server, on loopback.

Both are started from the machine's own binaries (Debian's ``postgresql``; the project's ``mlflow``), each in a
temporary folder, and stopped when the ``with`` block ends.
"""

from __future__ import annotations

import contextlib
import glob
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def postgres_bin() -> Path | None:
    """The folder holding ``initdb`` and ``postgres`` (Debian keeps them outside PATH)."""
    found = shutil.which("initdb")
    if found:
        return Path(found).resolve().parent
    candidates = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"))
    return Path(candidates[-1]).parent if candidates else None


def _as_postgres_user() -> list[str]:
    """PostgreSQL refuses to run as root: as root, run it as the ``postgres`` system user."""
    if os.geteuid() != 0:
        return []
    return ["runuser", "-u", "postgres", "--"]


def wait_for(check, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            if check():
                return
        except Exception:
            pass
        time.sleep(0.3)
    raise TimeoutError(f"{what} did not come up within {timeout_s:.0f} s")


@contextlib.contextmanager
def postgres_cluster() -> Iterator[str]:
    """A fresh cluster in its own temporary folder; yields a SQLAlchemy URI of an empty ``mlflow`` database."""
    bin_dir = postgres_bin()
    if bin_dir is None:
        raise FileNotFoundError("PostgreSQL is not installed (Debian: apt-get install postgresql)")
    with tempfile.TemporaryDirectory(prefix="pg-") as root:  # not under pytest's 0700 tree: postgres must enter it
        yield from _cluster(bin_dir, Path(root))


def _cluster(bin_dir: Path, root: Path) -> Iterator[str]:
    data = root / "pgdata"
    data.mkdir()
    prefix = _as_postgres_user()
    if prefix:
        shutil.chown(root, "postgres")
        shutil.chown(data, "postgres")
    subprocess.run([*prefix, str(bin_dir / "initdb"), "-D", str(data), "-U", "mlflow", "--auth=trust", "-E", "UTF8"],
                   check=True, capture_output=True, text=True)
    port = free_port()
    server = subprocess.Popen([*prefix, str(bin_dir / "postgres"), "-D", str(data), "-p", str(port), "-k", str(data),
                               "-c", "listen_addresses=127.0.0.1"], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    try:
        def ready() -> bool:
            with socket.create_connection(("127.0.0.1", port), timeout=1):
                return True

        wait_for(ready, 60, "PostgreSQL")
        psql = shutil.which("psql") or str(bin_dir / "psql")
        wait_for(lambda: subprocess.run([psql, "-h", "127.0.0.1", "-p", str(port), "-U", "mlflow", "-d", "postgres",
                                         "-c", "CREATE DATABASE mlflow"], capture_output=True).returncode == 0,
                 30, "CREATE DATABASE")
        yield f"postgresql+psycopg2://mlflow@127.0.0.1:{port}/mlflow"
    finally:
        server.terminate()
        server.wait(timeout=30)


@contextlib.contextmanager
def mlflow_server(backend_uri: str, artifacts: Path, ui_only: bool = False) -> Iterator[str]:
    """``mlflow server`` (``mlflow ui`` with ``ui_only``) on loopback; yields its URL."""
    port = free_port()
    mlflow_cli = [sys.executable, "-m", "mlflow"]
    command = [*mlflow_cli, "ui" if ui_only else "server", "--backend-store-uri", backend_uri, "--host", "127.0.0.1",
               "--port", str(port)]
    if not ui_only:
        command += ["--artifacts-destination", str(artifacts), "--workers", "1"]
    env = dict(os.environ, MLFLOW_DISABLE_TELEMETRY="true", DO_NOT_TRACK="true")
    env.pop("MLFLOW_TRACKING_URI", None)
    log = (artifacts.parent / f"mlflow-server-{port}.log").open("w")
    server = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)
    url = f"http://127.0.0.1:{port}"
    try:
        wait_for(lambda: urllib.request.urlopen(f"{url}/health", timeout=2).status == 200, 120, "the MLflow server")
        yield url
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(server.pid, 15)
        try:
            server.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(server.pid, 9)
        log.close()
