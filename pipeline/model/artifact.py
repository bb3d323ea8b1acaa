"""The controller artifact: one definition of what a trained controller is made of, where, and how it travels.

A controller is its weights (``ensemble.npz``, read by numpy alone), the τ-model that plans feasible
trajectories (``tau_model.json``), the training envelope (``envelope.json``: what it has seen, so that anything
else is refused as an extrapolation) and its metadata (``metadata.json``: members, L2 weights, provenance, registry
version). Training also keeps two conveniences that never leave the model folder: the Keras model
(``ensemble.keras``) and the fitted scikit-learn τ-model (``tau_model.joblib``).

This module owns that file list (:data:`FILES`), saving and loading a model folder, resolving a registered version
by alias, and downloading exactly that version's artifacts. The train and finetune stages write it, the evaluate
stage and the MLflow pyfunc model read it, the deploy stage copies its :data:`DEPLOYED` part into the runner
bundle (whose manifest names the files, so the runner needs no list of its own).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from pipeline.errors import PipelineError
from pipeline.model.numpy_ensemble import NumpyEnsemble


class ArtifactError(PipelineError):
    """A model folder or registered model lacks a file, or the registry has no version to use."""


class NotPromoted(ArtifactError):
    """No version carries the alias asked for, and a fallback was not allowed (``force`` is false)."""


@dataclass(frozen=True)
class ArtifactFile:
    """One file of the artifact: its MLflow artifact name, its file name, and where it goes beyond the folder."""

    key: str
    filename: str
    registered: bool  # logged with the registered MLflow model
    deployed: bool  # copied into the runner bundle


#: The controller's files, once.
FILES = (
    ArtifactFile("ensemble", "ensemble.npz", registered=True, deployed=True),
    ArtifactFile("tau_model", "tau_model.json", registered=True, deployed=True),
    ArtifactFile("envelope", "envelope.json", registered=True, deployed=True),
    ArtifactFile("metadata", "metadata.json", registered=True, deployed=False),
    ArtifactFile("keras", "ensemble.keras", registered=False, deployed=False),
    ArtifactFile("tau_model_sklearn", "tau_model.joblib", registered=False, deployed=False),
)
BY_KEY = {f.key: f for f in FILES}
REGISTERED = tuple(f for f in FILES if f.registered)
DEPLOYED = tuple(f for f in FILES if f.deployed)


def filename(key: str) -> str:
    """The file name of artifact ``key`` (e.g. ``"ensemble"`` → ``ensemble.npz``)."""
    return BY_KEY[key].filename


#: ``envelope.json: displacement_from`` of an envelope spanning the measured trajectories (an envelope without the key
#: spans the fitted starts and asymptotes, as before session 29)
MEASURED = "training trajectories"


def envelope(context: Any, trajectories_mm: np.ndarray, targets: np.ndarray) -> dict:
    """What a controller trained on these transitions has seen: a target outside it is an extrapolation.

    ``context`` holds the dataset's ``duration_s`` and ``dwell_s`` columns; ``trajectories_mm`` (n, points) the
    denoised displacements inside each move's window. The displacement range is where the camera saw the actuator,
    not the fitted asymptotes ``df_mm``: a move whose τ is several times its window has an asymptote extrapolated
    far past anything measured (16.5 mm on a 7 mm nylon stroke; 1.5 mm below rest on nitinol), and an envelope
    that held it let the runner accept, and the sequences draw, positions no recording ever reached.
    """
    disp = np.asarray(trajectories_mm, dtype=float)
    return {"displacement_mm": [float(disp.min()), float(disp.max())], "displacement_from": MEASURED,
            "power_w": [float(np.min(targets)), float(np.max(targets))],
            "duration_s": [float(context.duration_s.min()), float(context.duration_s.max())],
            "dwells_s": sorted(float(d) for d in context.dwell_s.unique()), "points": int(disp.shape[1])}


@dataclass
class ControllerArtifact:
    """A controller's portable part: weights, τ-model spec, envelope and metadata (what numpy inference needs)."""

    arrays: dict[str, np.ndarray]
    tau: dict
    envelope: dict
    metadata: dict = field(default_factory=dict)

    @property
    def ensemble(self) -> NumpyEnsemble:
        return NumpyEnsemble(self.arrays)

    @classmethod
    def load(cls, folder: str | Path, hint: str = "run the train stage first",
             keys: tuple[str, ...] = tuple(f.key for f in REGISTERED)) -> ControllerArtifact:
        """Read a model folder; a missing file is an :class:`ArtifactError` naming it and ``hint``."""
        folder = Path(folder)
        missing = [filename(k) for k in keys if not (folder / filename(k)).is_file()]
        if missing:
            raise ArtifactError(f"{folder}: missing {missing} ({hint})")
        return cls.from_files({filename(k): folder / filename(k) for k in keys})

    @classmethod
    def from_files(cls, files: dict[str, Path]) -> ControllerArtifact:
        """From a mapping of file name → path (a model folder, a download, a bundle)."""
        with np.load(files[filename("ensemble")]) as data:
            arrays = {k: data[k] for k in data.files}

        def read(key: str) -> dict:
            path = files.get(filename(key))
            return json.loads(path.read_text()) if path is not None else {}

        return cls(arrays, read("tau_model"), read("envelope"), read("metadata"))

    def save(self, folder: Path, keras_model: Any = None, tau_model: Any = None) -> None:
        """Write every file into ``folder`` (an atomic temporary folder: see :func:`pipeline.io.atomic_dir`).

        ``keras_model`` and ``tau_model`` (the fitted scikit-learn object) are the training-side conveniences.
        """
        np.savez(folder / filename("ensemble"), allow_pickle=False, **self.arrays)
        if keras_model is not None:
            keras_model.save(folder / filename("keras"))
        (folder / filename("tau_model")).write_text(json.dumps(self.tau, indent=2) + "\n")
        if tau_model is not None:
            import joblib

            joblib.dump(tau_model, folder / filename("tau_model_sklearn"))
        (folder / filename("envelope")).write_text(json.dumps(self.envelope, indent=2) + "\n")
        self.write_metadata(folder)

    def write_metadata(self, folder: Path) -> None:
        (folder / filename("metadata")).write_text(json.dumps(self.metadata, indent=2) + "\n")

    @staticmethod
    def registered_paths(folder: Path) -> dict[str, str]:
        """The files logged with the registered MLflow model, by artifact key."""
        return {f.key: str(folder / f.filename) for f in REGISTERED}


@dataclass(frozen=True)
class Resolved:
    """A registry version chosen by alias: which one, and whether the fallback alias had to be used."""

    name: str
    version: str
    run_id: str | None
    alias: str
    forced: bool


def resolve(client: Any, name: str, alias: str, force: bool, fallback: str, force_key: str,
            why: str = "") -> Resolved:
    """The version of ``name`` carrying ``alias``; with ``force`` (the ``force_key`` parameter), the ``fallback``
    alias's when none does. A refusal quotes ``why`` (e.g. the evaluation gate's failures)."""
    from mlflow.exceptions import MlflowException

    try:
        found = client.get_model_version_by_alias(name, alias)
        return Resolved(name, str(found.version), found.run_id, alias, False)
    except MlflowException:
        pass
    reason = f" ({why})" if why else ""
    if not force:
        raise NotPromoted(f"no version of '{name}' carries the alias '{alias}'{reason}. Using an unpromoted model "
                          f"is refused; set {force_key}: true to use the '{fallback}' version anyway")
    try:
        found = client.get_model_version_by_alias(name, fallback)
    except MlflowException:
        raise ArtifactError(f"'{name}' has neither '{alias}' nor '{fallback}' (run the train stage)") from None
    return Resolved(name, str(found.version), found.run_id, fallback, True)


def download(resolved: Resolved, scratch: Path) -> dict[str, Path]:
    """Exactly the registered version's artifact files (never the working copy in ``models/``), by file name."""
    import mlflow

    uri = f"models:/{resolved.name}/{resolved.version}"
    local = Path(mlflow.artifacts.download_artifacts(artifact_uri=uri, dst_path=str(scratch)))
    mlmodel = yaml.safe_load((local / "MLmodel").read_text())
    artifacts = mlmodel.get("flavors", {}).get("python_function", {}).get("artifacts", {})
    found = {}
    for f in REGISTERED:
        entry = artifacts.get(f.key)
        path = local / entry["path"] if entry else None
        if path is None or not path.is_file():
            raise ArtifactError(f"{uri} carries no '{f.key}' artifact ({f.filename}); it was registered by an older "
                                "train stage: retrain")
        found[f.filename] = path
    return found
