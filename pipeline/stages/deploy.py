"""deploy: the registered controller → a self-contained runner bundle.

Resolves ``models:/controller-<material>@champion`` (name and alias from ``params.yaml``) in the MLflow registry,
downloads exactly the registered version's artifacts (not the working copy in ``models/<material>/``), and writes
``deploy.target`` (default ``models/deployed/<material>/``, which may be a mounted device path) atomically:

- ``ensemble.npz`` (weights and input/output scaling), ``tau_model.json``, ``envelope.json``: the model;
- ``runner.py`` and ``numpy_ensemble.py``: the runner, numpy only (PyVISA for hardware);
- ``profiles/``: SCPI profiles for the ``visa`` driver;
- ``bundle.json``: registry name, version, alias and run id, material, power limit, std threshold and every
  file's SHA-256 (the runner checks them when it loads the bundle).

A version without the alias is refused unless ``deploy.force`` is set; the bundle then records that it was forced
and which gate conditions had failed.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
from pathlib import Path

import yaml

from pipeline.config import Params
from pipeline.io import atomic_dir
from pipeline.paths import PROCESSED_DIR
from pipeline.stages._cli import StageError, run_stage

DEPLOY_DIR = Path(__file__).resolve().parents[1] / "deploy"
NUMPY_MODEL = Path(__file__).resolve().parents[1] / "model" / "numpy_ensemble.py"
MODEL_FILES = {"ensemble": "ensemble.npz", "tau_model": "tau_model.json", "envelope": "envelope.json"}


def resolve_version(client, name: str, alias: str, force: bool, fallback: str,  # type: ignore[no-untyped-def]
                    material: str, force_key: str = "deploy.force"):
    """The model version carrying ``alias``; with ``force`` (the ``force_key`` parameter), the ``fallback``
    alias's when none does. Refusals quote why ``material``'s last evaluation did not promote."""
    from mlflow.exceptions import MlflowException

    try:
        return client.get_model_version_by_alias(name, alias), False
    except MlflowException:
        pass
    reason = gate_report(material)
    if not force:
        raise StageError(f"no version of '{name}' carries the alias '{alias}'{reason}. Using an unpromoted model "
                         f"is refused; set {force_key}: true to use the '{fallback}' version anyway")
    try:
        return client.get_model_version_by_alias(name, fallback), True
    except MlflowException:
        raise StageError(f"'{name}' has neither '{alias}' nor '{fallback}' (run the train stage)") from None


def gate_failures(material: str) -> list[str]:
    """Why the last evaluation did not promote, from its ``verdict.json`` (empty when unknown)."""
    try:
        return list(json.loads((PROCESSED_DIR / material / "evaluate" / "verdict.json").read_text())
                    .get("gate_failures") or [])
    except (OSError, ValueError):
        return []


def gate_report(material: str) -> str:
    failures = gate_failures(material)
    return f" (the evaluation gate failed: {'; '.join(failures)})" if failures else ""


def registered_files(model_uri: str, scratch: Path, wanted: dict[str, str] = MODEL_FILES) -> dict[str, Path]:
    """Download a registered pyfunc model; its named artifacts (from ``MLmodel``) as local paths by file name."""
    import mlflow

    local = Path(mlflow.artifacts.download_artifacts(artifact_uri=model_uri, dst_path=str(scratch)))
    mlmodel = yaml.safe_load((local / "MLmodel").read_text())
    artifacts = mlmodel.get("flavors", {}).get("python_function", {}).get("artifacts", {})
    found = {}
    for key, filename in wanted.items():
        entry = artifacts.get(key)
        path = local / entry["path"] if entry else None
        if path is None or not path.is_file():
            raise StageError(f"{model_uri} carries no '{key}' artifact ({filename}); it was registered by an older "
                             "train stage: retrain")
        found[filename] = path
    return found


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def deploy(params: Params) -> dict:
    from pipeline.experiment import configure_mlflow

    configure_mlflow()
    import mlflow

    cfg, material = params.deploy, params.bench.material
    name = cfg.registered_model.format(material=material)
    client = mlflow.MlflowClient()
    version, forced = resolve_version(client, name, cfg.alias, cfg.force, cfg.fallback_alias, material)
    target = Path(cfg.target.format(material=material))
    with atomic_dir(target) as out:
        scratch = out / ".download"
        scratch.mkdir()
        files = registered_files(f"models:/{name}/{version.version}", scratch)
        for filename, path in files.items():
            shutil.copy2(path, out / filename)
        shutil.rmtree(scratch)
        shutil.copy2(DEPLOY_DIR / "runner.py", out / "runner.py")
        shutil.copy2(NUMPY_MODEL, out / "numpy_ensemble.py")
        shutil.copytree(DEPLOY_DIR / "profiles", out / "profiles")
        envelope = json.loads((out / "envelope.json").read_text())
        max_power = cfg.max_power_w if cfg.max_power_w is not None else float(envelope["power_w"][1])
        manifest = {
            "material": material, "registered_model": name, "registered_version": str(version.version),
            "alias": cfg.fallback_alias if forced else cfg.alias, "forced": forced,
            "gate": ("failed: " + "; ".join(gate_failures(material))) if forced else "passed",
            "run_id": version.run_id,
            "max_power_w": max_power, "max_std_w": cfg.max_std_w,
            "envelope_margin": params.evaluate.envelope_margin,
            "sha256": {f: sha256(out / f) for f in ("ensemble.npz", "tau_model.json", "envelope.json",
                                                    "runner.py", "numpy_ensemble.py")},
        }
        (out / "bundle.json").write_text(json.dumps(manifest, indent=2) + "\n")
    lo, hi = envelope["displacement_mm"]
    hold = envelope["duration_s"][1]
    example = f"{lo + 0.6 * (hi - lo):.2f}:{hold:g},{lo + 0.2 * (hi - lo):.2f}:{hold:g}"  # two moves it was trained for
    return {"target": str(target), "example": example,
            **{k: manifest[k] for k in ("registered_model", "registered_version", "alias", "forced", "max_power_w")}}


def main(argv: list[str] | None = None) -> int:
    def body(params: Params, args: argparse.Namespace) -> None:
        out = deploy(params)
        note = " (FORCED: not promoted by the evaluation gate)" if out["forced"] else ""
        print(f"deploy: {out['registered_model']} v{out['registered_version']} @{out['alias']}{note} → "
              f"{out['target']}/ (P_max {out['max_power_w']:g} W)")
        print(f"deploy: try it: python {out['target']}/runner.py --driver dry-run --targets {out['example']}")

    return run_stage("deploy", "Write the registered controller and the runner into a bundle folder.", body, argv)


if __name__ == "__main__":
    raise SystemExit(main())
