"""deploy: the registered controller → a self-contained runner bundle.

Resolves ``models:/controller-<material>@champion`` (``deploy.registry``) in the MLflow registry, downloads exactly
the registered version's artifacts (not the working copy in ``models/<material>/``), and writes ``deploy.target``
(default ``models/deployed/<material>/``, which may be a mounted device path) atomically:

- the controller artifact's deployed files (:data:`pipeline.model.artifact.DEPLOYED`: weights and input/output
  scaling, τ-model, envelope);
- ``runner.py`` and ``muscle_runner/``: the runner's entry point and its package (:mod:`pipeline.runner`, with the
  model's ``numpy_ensemble.py``), numpy only (PyVISA for hardware);
- ``profiles/``: SCPI profiles for the ``visa`` driver;
- ``evaluation_plan.json``: the evaluation's targets with every controller's planned power (``runner.py
  evaluate-plan`` and ``record --protocol evaluation`` repeat them on the rig);
- ``bundle.json``: registry name, version, alias and run id, material, power limit, std threshold, the model files
  by artifact name and every file's SHA-256 (the runner checks them when it loads the bundle).

A version without the alias is not deployed unless ``deploy.registry.force`` is set (the bundle then records that it
was forced and which gate conditions had failed). A refusal is a result, not a crash: the target then holds only
``bundle.json`` with ``"deployable": false`` and the reasons (no weights, no runner), and the stage says so.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
from pathlib import Path

from pipeline import experiment
from pipeline.config import Params
from pipeline.io import atomic_dir
from pipeline.model import artifact
from pipeline.paths import MaterialPaths
from pipeline.runner.evaluation_plan import PLAN_FILE
from pipeline.stages._cli import run_stage

DEPLOY_DIR = Path(__file__).resolve().parents[1] / "deploy"
RUNNER_PACKAGE = Path(__file__).resolve().parents[1] / "runner"
NUMPY_MODEL = Path(__file__).resolve().parents[1] / "model" / "numpy_ensemble.py"
BUNDLE_PACKAGE = "muscle_runner"  # the runner package's name in a bundle (runner.py imports it by this name)


def copy_runner(out: Path) -> list[str]:
    """The runner into a bundle: its entry point, its package and the numpy model code; returns the files copied
    (relative to ``out``), for the manifest's checksums."""
    shutil.copy2(DEPLOY_DIR / "runner.py", out / "runner.py")
    package = out / BUNDLE_PACKAGE
    package.mkdir()
    for source in sorted(RUNNER_PACKAGE.glob("*.py")):
        shutil.copy2(source, package / source.name)
    shutil.copy2(NUMPY_MODEL, package / "numpy_ensemble.py")
    return ["runner.py"] + sorted(f"{BUNDLE_PACKAGE}/{p.name}" for p in package.glob("*.py"))


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def deploy(params: Params, paths: MaterialPaths) -> dict:
    experiment.configure_mlflow()
    import mlflow

    cfg, material = params.deploy, params.bench.material
    reg = cfg.registry
    target = paths.deployed(cfg.target)
    try:
        resolved = artifact.resolve(mlflow.MlflowClient(), reg.model_name(material), reg.alias, reg.force,
                                    reg.fallback_alias, "deploy.registry.force", experiment.gate_report(paths.verdict))
    except artifact.NotPromoted as refusal:
        with atomic_dir(target) as out:
            (out / "bundle.json").write_text(json.dumps({
                "material": material, "registered_model": reg.model_name(material), "deployable": False,
                "refused": str(refusal), "gate_failures": experiment.gate_failures(paths.verdict)}, indent=2) + "\n")
        return {"target": str(target), "deployed": False, "refused": str(refusal),
                "registered_model": reg.model_name(material)}
    with atomic_dir(target) as out:
        scratch = out / ".download"
        scratch.mkdir()
        files = artifact.download(resolved, scratch)
        for f in artifact.DEPLOYED:
            shutil.copy2(files[f.filename], out / f.filename)
        shutil.rmtree(scratch)
        runner_files = copy_runner(out)
        plan = paths.evaluate / PLAN_FILE  # the evaluation's runs, for the rig (runner.py evaluate-plan)
        if plan.is_file():
            shutil.copy2(plan, out / PLAN_FILE)
            runner_files.append(PLAN_FILE)
        shutil.copytree(DEPLOY_DIR / "profiles", out / "profiles")
        envelope = json.loads((out / artifact.filename("envelope")).read_text())
        max_power = cfg.max_power_w if cfg.max_power_w is not None else float(envelope["power_w"][1])
        manifest = {
            "material": material, "deployable": True, "registered_model": resolved.name,
            "registered_version": resolved.version,
            "alias": resolved.alias, "forced": resolved.forced,
            "gate": ("failed: " + "; ".join(experiment.gate_failures(paths.verdict))) if resolved.forced else "passed",
            "run_id": resolved.run_id,
            "max_power_w": max_power, "max_std_w": cfg.max_std_w, "on_uncertain": cfg.on_uncertain,
            "envelope_margin": params.evaluate.envelope_margin,
            "files": {f.key: f.filename for f in artifact.DEPLOYED},
            "sha256": {name: sha256(out / name)
                       for name in [f.filename for f in artifact.DEPLOYED] + runner_files},
        }
        (out / "bundle.json").write_text(json.dumps(manifest, indent=2) + "\n")
    lo, hi = envelope["displacement_mm"]
    hold = envelope["duration_s"][1]
    example = f"{lo + 0.6 * (hi - lo):.2f}:{hold:g},{lo + 0.2 * (hi - lo):.2f}:{hold:g}"  # two moves it was trained for
    return {"target": str(target), "example": example, "deployed": True,
            **{k: manifest[k] for k in ("registered_model", "registered_version", "alias", "forced", "max_power_w")}}


def main(argv: list[str] | None = None) -> int:
    def body(params: Params, paths: MaterialPaths, args: argparse.Namespace) -> None:
        out = deploy(params, paths)
        if not out["deployed"]:
            print(f"deploy: NOT DEPLOYED: {out['refused']}")
            print(f"deploy: {out['target']}/bundle.json records the refusal; the runner will not load it")
            return
        note = " (FORCED: not promoted by the evaluation gate)" if out["forced"] else ""
        print(f"deploy: {out['registered_model']} v{out['registered_version']} @{out['alias']}{note} → "
              f"{out['target']}/ (P_max {out['max_power_w']:g} W)")
        print(f"deploy: try it: python {out['target']}/runner.py --driver dry-run --targets {out['example']}")

    return run_stage("deploy", "Write the registered controller and the runner into a bundle folder.", body, argv)


if __name__ == "__main__":
    raise SystemExit(main())
