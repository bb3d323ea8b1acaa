"""Team setup: the pipeline logs to a shared MLflow server backed by PostgreSQL when MLFLOW_TRACKING_URI points at
it."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from servers import mlflow_server, postgres_bin, postgres_cluster

pytestmark = pytest.mark.skipif(postgres_bin() is None,
                                reason="PostgreSQL is not installed (Debian: apt-get install postgresql)")


def test_train_logs_and_registers_on_a_postgres_backed_server(tiny_pipeline: Path, tmp_path: Path) -> None:
    pytest.importorskip("psycopg2", reason="the team extra (psycopg2-binary) is not installed")
    import mlflow
    import mlflow.pyfunc

    from pipeline.dataset import read_dataset

    work = tmp_path / "work"
    shutil.copytree(tiny_pipeline, work)
    # what is tested is the logging and the registry on the server, not the ensemble: four members log as twenty do
    params = yaml.safe_load((work / "params.yaml").read_text())
    params["train"]["members"] = 4
    (work / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    with postgres_cluster() as db, mlflow_server(db, tmp_path / "artifacts") as url:
        env = dict(os.environ, MLFLOW_TRACKING_URI=url)
        done = subprocess.run([sys.executable, "-m", "pipeline.stages.train", "--quiet"], cwd=work, env=env,
                              capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr[-3000:]
        assert not (work / "mlflow.db").exists()  # nothing went to the local default store

        meta = json.loads((work / "models/nylon/metadata.json").read_text())
        client = mlflow.MlflowClient(tracking_uri=url, registry_uri=url)
        version = client.get_model_version_by_alias("controller-nylon", "candidate")
        assert version.run_id == meta["mlflow_run_id"] and str(version.version) == meta["registered_version"]
        children = client.search_runs([client.get_run(version.run_id).info.experiment_id],
                                      f"tags.mlflow.parentRunId = '{version.run_id}'", max_results=100)
        assert len(children) == 4  # one run per member
        old = mlflow.get_tracking_uri()
        mlflow.set_tracking_uri(url)
        mlflow.set_registry_uri(url)
        try:
            model = mlflow.pyfunc.load_model("models:/controller-nylon@candidate")  # artifacts via the server
        finally:
            mlflow.set_tracking_uri(old)
            mlflow.set_registry_uri(old)
        val = read_dataset(work / "data/processed/nylon/dataset/val.parquet")
        served = model.predict(pd.read_parquet(work / "data/processed/nylon/dataset/val.parquet"))
        from pipeline.model.numpy_ensemble import NumpyEnsemble

        mean, _ = NumpyEnsemble.load(work / "models/nylon/ensemble.npz").predict(val.inputs, val.context)
        np.testing.assert_allclose(served.power_w_mean, mean, atol=1e-9)
    assert any((tmp_path / "artifacts").rglob("ensemble.npz"))  # the server stored the artifacts itself
