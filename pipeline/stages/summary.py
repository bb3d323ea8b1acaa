"""summary: a material's headline numbers, the one file per material that DVC declares as metrics.

``dvc metrics show`` and ``dvc exp show`` print every metrics file as a row and every key as a column, so they read
as a results table only when a few scalars with the same names stand for each material: how much was recorded and
kept, how well the controller validates, how it does on the bench, whether the gate passed, and what it costs. The
stages' own reports (``metrics/<material>/<stage>.json``) keep every detail; this stage only reads them.

Reads ``metrics/<material>/``; writes ``metrics/<material>.json``.
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from pipeline.config import Params
from pipeline.errors import StageError
from pipeline.io import write_json
from pipeline.paths import MaterialPaths
from pipeline.stages._cli import run_stage

#: headline name → (stage report, key in it), in the order they are shown; the first report that has the key wins
HEADLINES: dict[str, tuple[tuple[str, str], ...]] = {
    "val_rmse_w": (("train", "val_rmse_w"), ("finetune", "finetune_val_rmse_w")),
    "rmse_mm": (("evaluate", "rmse_mm"),),
    "floor_ratio": (("evaluate", "floor_ratio"),),
    "ratio": (("evaluate", "ratio"),),
    "gate": (("evaluate", "gate_passed"),),
    "stroke_mm": (("evaluate", "stroke_mm"),),
    "train_s": (("train", "train_seconds"), ("finetune", "variants.finetune.seconds")),
    "infer_ms": (("evaluate", "inference_ms"),),
}


def _lookup(report: dict, dotted: str) -> Any:
    value: Any = report
    for part in dotted.split("."):
        if not isinstance(value, dict) or part not in value:
            return None
        value = value[part]
    return value


def summarize(paths: MaterialPaths) -> dict:
    reports: dict[str, dict] = {}
    for stage in {stage for sources in HEADLINES.values() for stage, _ in sources}:
        path = paths.metrics(stage)
        if path.is_file():
            try:
                reports[stage] = json.loads(path.read_text())
            except ValueError as exc:
                raise StageError(f"{path}: not valid JSON ({exc})") from None
    if not reports:
        raise StageError(f"{paths.metrics('acquire').parent}: no stage reports (run the pipeline first)")
    out: dict[str, Any] = {}
    for name, sources in HEADLINES.items():
        for stage, key in sources:
            value = _lookup(reports.get(stage, {}), key)
            if value is not None:
                out[name] = round(value, 4) if isinstance(value, float) else value
                break
    return out


def summary(params: Params, paths: MaterialPaths) -> dict:
    out = summarize(paths)
    write_json(paths.summary, out)
    return out


def main(argv: list[str] | None = None) -> int:
    def body(params: Params, paths: MaterialPaths, args: argparse.Namespace) -> None:
        out = summary(params, paths)
        print(f"summary: {paths.relative(paths.summary)}: " + ", ".join(f"{k} {v}" for k, v in out.items()))

    return run_stage("summary", __doc__.split("\n")[0], body, argv)


if __name__ == "__main__":
    raise SystemExit(main())
