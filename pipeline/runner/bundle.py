"""A deployed bundle: the controller's files, checked against the manifest's SHA-256 before anything is planned."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import RunnerError

# a bundle carries its own copy of the numpy model code beside this package's files (import it directly, so that a
# missing numpy is named in the error, not hidden behind a fallback); inside the repository, the package's
if (Path(__file__).parent / "numpy_ensemble.py").is_file():
    from . import numpy_ensemble as _ne  # type: ignore[attr-defined]
else:
    from pipeline.model import numpy_ensemble as _ne

MANIFEST = "bundle.json"  # names the bundle's model files (``files``) and their SHA-256
numpy_ensemble: Any = _ne



@dataclass
class Bundle:
    folder: Path
    manifest: dict
    ensemble: Any
    tau: dict
    envelope: dict

    @classmethod
    def load(cls, folder: str | Path, verify: bool = True) -> Bundle:
        """Load a deployed bundle; with ``verify``, every file's SHA-256 must match the manifest."""
        folder = Path(folder)
        if not (folder / MANIFEST).is_file():
            raise RunnerError(f"{folder} is not a deployed bundle: missing {MANIFEST}")
        manifest = json.loads((folder / MANIFEST).read_text())
        if manifest.get("deployable") is False:
            raise RunnerError(f"{folder} holds no controller: deploy refused it ({manifest.get('refused')})")
        files = manifest.get("files") or {}
        if not {"ensemble", "tau_model", "envelope"} <= set(files):
            raise RunnerError(f"{folder / MANIFEST} names no model files (a bundle from an older deploy stage: "
                              "deploy again)")
        missing = [n for n in files.values() if not (folder / n).is_file()]
        if missing:
            raise RunnerError(f"{folder} is not a deployed bundle: missing {missing}")
        if verify:
            for name, digest in manifest.get("sha256", {}).items():
                if not (folder / name).is_file() or _sha256(folder / name) != digest:
                    raise RunnerError(f"{folder / name} does not match {MANIFEST} (modified, missing or corrupt)")
        return cls(folder, manifest, _ne.NumpyEnsemble.load(folder / files["ensemble"]),
                   json.loads((folder / files["tau_model"]).read_text()),
                   json.loads((folder / files["envelope"]).read_text()))

    @property
    def max_power_w(self) -> float:
        return float(self.manifest["max_power_w"])

    @property
    def on_uncertain(self) -> str:
        """What a move the ensemble is unsure of becomes: ``blend`` (the ensemble's power and the envelope's
        branch-aware fallback's, weighed by their precisions), ``fallback`` (the fallback alone) or ``refuse`` (a
        bundle deployed before fallbacks existed refuses, as it did)."""
        return str(self.manifest.get("on_uncertain", "refuse"))

    @property
    def points(self) -> int:
        return int(self.envelope["points"])

    def within_envelope(self, displacement_mm: float) -> bool:
        """Whether a displacement lies in the trained range, widened by the manifest's ``envelope_margin`` (a share
        of the stroke): what the planner accepts as a start or a target."""
        lo, hi = self.envelope["displacement_mm"]
        margin = self.manifest.get("envelope_margin", 0.02) * (hi - lo)
        return lo - margin <= displacement_mm <= hi + margin


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()
