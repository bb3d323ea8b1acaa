"""MLflow in one place: the tracking store, experiments and provenance, a controller's runs and its registration,
and an evaluation's verdict in the registry.

The tracking URI is ``MLFLOW_TRACKING_URI`` when set (a team's shared server), else a SQLite store at the
repository root, ``sqlite:///<repo root>/mlflow.db``. The root is ``DVC_ROOT`` when DVC sets it, so that
queued experiments (which run in a temporary copy) log into the real repository's store.
"""

from __future__ import annotations

import os
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.config import RegistrySection
from pipeline.dataset import Dataset
from pipeline.errors import StageError
from pipeline.io import atomic_dir
from pipeline.model.artifact import ControllerArtifact
from pipeline.model.training import Fitted, Members, training_envelope
from pipeline.paths import MaterialPaths, repo_root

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


def dvc_output_hash(paths: MaterialPaths, output: Path) -> str | None:
    """The hash DVC recorded in the workspace's ``dvc.lock`` for ``output`` (None when it has not recorded it)."""
    import yaml

    path = paths.relative(output)
    lock = paths.root / "dvc.lock"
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


def log_members(experiment_id: str, parent_id: str, curves: Any, l2: np.ndarray, seeds: list[int],
                member_rmse: np.ndarray) -> None:
    """One child run per member, with its L2 weight, bootstrap seed and loss curves (batched writes)."""
    from mlflow import MlflowClient
    from mlflow.entities import Metric, Param, RunTag
    from mlflow.utils.mlflow_tags import MLFLOW_PARENT_RUN_ID, MLFLOW_RUN_NAME

    client = MlflowClient()
    now = int(time.time() * 1000)
    for m, grp in curves.groupby("member"):
        tags = {MLFLOW_PARENT_RUN_ID: parent_id, MLFLOW_RUN_NAME: f"member-{m:02d}"}
        run = client.create_run(experiment_id, tags=tags)
        metrics = [Metric("train_mse_w2", float(v), now, int(e)) for e, v in zip(grp.epoch, grp.train_mse_w2)]
        metrics += [Metric("val_rmse_w", float(v), now, int(e)) for e, v in zip(grp.epoch, grp.val_rmse_w)]
        metrics.append(Metric("final_val_rmse_w", float(member_rmse[m]), now, 0))
        params = [Param("member", str(m)), Param("l2", repr(float(l2[m]))), Param("bootstrap_seed", str(seeds[m]))]
        for i in range(0, len(metrics), 900):  # the store accepts at most 1000 entries per batch
            client.log_batch(run.info.run_id, metrics=metrics[i: i + 900], params=params if i == 0 else [],
                             tags=[RunTag("role", "member")] if i == 0 else [])
        client.set_terminated(run.info.run_id)


def log_datasets(train: Dataset, val: Dataset, paths: MaterialPaths, label: str) -> None:
    """The training and validation rows as MLflow datasets of the active run (the UI's Dataset column), with the
    hash DVC recorded for the dataset folder as their digest, so a run names exactly the data it saw."""
    import mlflow
    from mlflow.data.pandas_dataset import from_pandas

    digest = dvc_output_hash(paths, paths.dataset)
    source = str(paths.relative(paths.dataset))
    for name, data, context in (("train", train, "training"), ("val", val, "validation")):
        frame = data.context.drop(columns=["history_w", "history_s"], errors="ignore")
        with warnings.catch_warnings():  # MLflow's hints about path sources and integer columns: noise here
            warnings.simplefilter("ignore", UserWarning)
            dataset = from_pandas(frame, source=source, targets="target_power_w",
                                              name=f"{paths.material}-{label}-{name}", digest=digest)
        mlflow.log_input(dataset, context=context, tags={"rows": str(len(data)),
                                                         "dvc_hash": digest or "unrecorded"})


def publish(fitted: Fitted, members: Members, train: Dataset, val: Dataset, tau_model: Any, paths: MaterialPaths,
            plots_stage: str, registry: RegistrySection, experiment_id: str, parent_id: str,
            metadata: dict) -> tuple[str, ControllerArtifact]:
    """Write the controller artifact (``models/<material>/``) and the training figures atomically, log the member
    runs and the pyfunc model to the active (parent) run, register it and set the registry section's alias.

    Returns the registered version and the artifact as written."""
    import mlflow

    from pipeline.model.pyfunc import EnsembleController, move_frame, signature
    from pipeline.plots import save
    from pipeline.plots import training as training_plots

    name = registry.model_name(paths.material)
    env = training_envelope(train, fitted.inputs)
    controller = ControllerArtifact(fitted.arrays, tau_model.to_dict(), env, {
        "material": paths.material, "members": len(members.l2), "l2": members.l2.tolist(),
        "bootstrap_seeds": members.bootstrap_seeds, "train_samples": int((train.context.fold == "fit").sum()),
        "inner_samples": int((train.context.fold == "inner").sum()), "val_samples": len(val), **metadata,
        "metrics": {k: round(v, 6) for k, v in fitted.metrics.items()}, "mlflow_run_id": parent_id,
        "registered_model": name})
    with atomic_dir(paths.model) as folder, atomic_dir(paths.plots(plots_stage)) as plots:
        controller.save(folder, keras_model=fitted.model, tau_model=tau_model)
        curves = training_plots.curves_frame(fitted.history)
        training_plots.mean_curve(curves).to_csv(plots / "loss.csv", index=False, float_format="%.6g")
        save(training_plots.loss(curves), plots / "loss.png")
        scale = float(fitted.arrays.get("std_scale", 1.0))
        training_plots.predictions_frame(fitted.members_val, val, scale).to_csv(plots / "pred_vs_true.csv",
                                                                               index=False, float_format="%.6g")
        save(training_plots.pred_vs_true(fitted.members_val, val, scale), plots / "pred_vs_true.png")
        reliability = training_plots.reliability_frame(fitted.members_val, val.targets, scale)
        reliability.to_csv(plots / "reliability.csv", index=False, float_format="%.6g")
        save(training_plots.reliability(reliability, scale), plots / "reliability.png")

        member_rmse = np.sqrt(((fitted.members_val - val.targets[:, None]) ** 2).mean(axis=0))
        log_members(experiment_id, parent_id, curves, members.l2, members.bootstrap_seeds, member_rmse)
        mlflow.log_metrics(fitted.metrics)
        log_datasets(train, val, paths, plots_stage)
        mlflow.log_artifacts(str(plots), artifact_path="plots")
        mlflow.log_dict(env, "envelope.json")
        example = move_frame(val.context[:2])
        info = mlflow.pyfunc.log_model(
            name="controller", python_model=EnsembleController(),
            artifacts=ControllerArtifact.registered_paths(folder),
            signature=signature(),
            input_example=example, code_paths=[str(Path(__file__).resolve().parent)],
            pip_requirements=["mlflow", "numpy", "pandas"], registered_model_name=name)
        version = str(info.registered_model_version)
        mlflow.MlflowClient().set_registered_model_alias(name, registry.alias, version)
        mlflow.set_tag("registered_version", version)
        controller.metadata["registered_version"] = version
        controller.write_metadata(folder)
    return version, controller


def log_evaluation(metadata: dict, metrics: dict, failed: list[str], promote_alias: str, figures: Path) -> None:
    """Log an evaluation to the evaluated model's MLflow run; move ``promote_alias`` to that registry version when
    the gate passed (``failed`` is empty), else leave it where it was."""
    configure_mlflow()
    import mlflow

    client = mlflow.MlflowClient()
    run_id, name = metadata.get("mlflow_run_id"), metadata.get("registered_model")
    version = metadata.get("registered_version")
    if not (run_id and name and version):
        raise StageError("models/<material>/metadata.json names no MLflow run or registry version (retrain)")
    numeric = {f"evaluate_{k}": float(v) for k, v in metrics.items() if isinstance(v, (int, float)) and
               not isinstance(v, bool)}
    for key, value in numeric.items():
        client.log_metric(run_id, key, value)
    client.set_tag(run_id, "evaluate_gate", "passed" if not failed else "failed: " + "; ".join(failed))
    for png in sorted(figures.glob("*.png")):
        client.log_artifact(run_id, str(png), artifact_path="evaluate")
    if not failed:
        client.set_registered_model_alias(name, promote_alias, str(version))


def gate_failures(verdict: Path) -> list[str]:
    """Why the last evaluation did not promote, from its ``verdict.json`` (empty when unknown)."""
    import json

    try:
        return list(json.loads(verdict.read_text()).get("gate_failures") or [])
    except (OSError, ValueError):
        return []


def gate_report(verdict: Path) -> str:
    """"the evaluation gate failed: …" from a ``verdict.json``, or "" when it names no failure."""
    failures = gate_failures(verdict)
    return f"the evaluation gate failed: {'; '.join(failures)}" if failures else ""
