"""Where things live: one typed object per material derives every path a stage reads or writes.

``MaterialPaths(material, root)`` is the only place that spells out the layout below; stages, notebooks, benchmarks
and tests ask it (``paths.dataset / "train.parquet"``) instead of joining folders by hand. ``root`` is the DVC
workspace (the working directory when DVC runs a stage), so tests point a workspace anywhere without ``chdir``.
``dvc.yaml`` names the same paths for DVC's graph; a test holds the two in step (:meth:`MaterialPaths.stage_io`).

::

    data/raw/<m>/<session>/          recordings (the raw data contract)      acquire
    data/bench_truth/<m>/            the bench's ground truth                 acquire
    data/interim/<m>/track/          one track table per session              track
    data/interim/<m>/timeseries/     track + power log on one clock           resample
    data/processed/<m>/denoise/      one row per transition                   denoise
    data/processed/<m>/dataset/      the network's train/val sets             split
    models/<m>/                      the controller artifact                  train / finetune
    data/processed/<m>/evaluate/     per-target table, runs, verdict          evaluate
    models/deployed/<m>/             the runner bundle                        deploy
    metrics/<m>/<stage>.json         each stage's report
    metrics/<m>.json                 the headline numbers (DVC's metrics)     summary
    plots/<m>/<stage>/               each stage's figures and DVC plot data
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

#: The repository this package was imported from (the DVC workspace for ``dvc repro``).
PACKAGE_ROOT = Path(__file__).resolve().parents[1]
PARAMS_FILE = Path("params.yaml")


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


@dataclass(frozen=True)
class MaterialPaths:
    """Every stage input and output of one material, below the workspace ``root``."""

    material: str
    root: Path = Path(".")

    def _at(self, *parts: str) -> Path:
        return self.root.joinpath(*parts)

    @property
    def params_file(self) -> Path:
        return self._at(str(PARAMS_FILE))

    @property
    def raw(self) -> Path:
        return self._at("data", "raw", self.material)

    @property
    def truth(self) -> Path:
        return self._at("data", "bench_truth", self.material)

    def recorded(self, recorded_dir: str) -> Path:
        """A user's real recordings of this material (``acquire.recorded_dir``, relative to the workspace)."""
        return self._at(recorded_dir, self.material)

    @property
    def track(self) -> Path:
        return self._at("data", "interim", self.material, "track")

    @property
    def timeseries(self) -> Path:
        return self._at("data", "interim", self.material, "timeseries")

    @property
    def denoise(self) -> Path:
        return self._at("data", "processed", self.material, "denoise")

    @property
    def dataset(self) -> Path:
        return self._at("data", "processed", self.material, "dataset")

    @property
    def evaluate(self) -> Path:
        return self._at("data", "processed", self.material, "evaluate")

    @property
    def verdict(self) -> Path:
        """The evaluation gate's verdict alone (what the registry's downstream stages depend on)."""
        return self.evaluate / "verdict.json"

    @property
    def model(self) -> Path:
        return self._at("models", self.material)

    def deployed(self, template: str = "models/deployed/{material}") -> Path:
        """The runner bundle (``deploy.target``, which may be an absolute device path)."""
        target = Path(template.format(material=self.material))
        return target if target.is_absolute() else self.root / target

    def metrics(self, stage: str) -> Path:
        """``metrics/<material>/<stage>.json``: one report per stage and material."""
        return self._at("metrics", self.material, f"{stage}.json")

    @property
    def summary(self) -> Path:
        """``metrics/<material>.json``: the few headline numbers DVC declares as metrics."""
        return self._at("metrics", f"{self.material}.json")

    def plots(self, stage: str) -> Path:
        """``plots/<material>/<stage>/``."""
        return self._at("plots", self.material, stage)

    @property
    def transfer_report(self) -> Path:
        """``metrics/finetune.json``: did fine-tuning to this material pay off."""
        return self._at("metrics", "finetune.json")

    def relative(self, path: Path) -> str:
        """``path`` as DVC names it in ``dvc.yaml`` and ``dvc.lock`` (relative to the workspace, POSIX)."""
        return Path(os.path.relpath(path, self.root)).as_posix()

    def stage_io(self, stage: str) -> dict[str, list[Path]]:
        """The data outputs (``outs``) of a per-material stage as ``dvc.yaml`` must declare them (tested)."""
        outs = {
            "acquire": [self.raw, self.truth, self.metrics("acquire")],
            "characterize": [self.plots("characterize"), self.metrics("characterize")],
            "track": [self.track, self.metrics("track")],
            "resample": [self.timeseries, self.plots("resample"), self.metrics("resample")],
            "denoise": [self.denoise, self.plots("denoise"), self.metrics("denoise")],
            "split": [self.dataset, self.metrics("split")],
            "train": [self.model, self.plots("train"), self.metrics("train")],
            "finetune": [self.model, self.plots("finetune"), self.plots("learning_curve"), self.metrics("finetune")],
            "evaluate": [self.evaluate, self.plots("evaluate"), self.metrics("evaluate")],
            "deploy": [self.deployed()],
            "summary": [self.summary],
        }
        return {"outs": outs[stage]}
