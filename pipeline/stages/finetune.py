"""finetune: adapt the source material's promoted controller (nylon ``@champion``) to this material (nitinol).

The source ensemble's registered weights are re-expressed in this material's units by per-material normalization
(:mod:`pipeline.model.transfer`: displacement range, longest move and power range mapped to [0, 1]) and trained
further on ``finetune.data_fraction`` of this material's training transitions. For comparison, the same stage
trains two ensembles from scratch with the train section's full schedule: on the same fraction, and on all the
training data. All three are parent runs (with their member runs) in this material's MLflow experiment; the
fine-tuned one is written to ``models/<material>/`` and registered as ``controller-<material>@candidate``, so the
evaluate and deploy stages take it from there. The source model and its registry versions are only read.

Writes ``metrics/<material>/finetune.json`` (validation RMSE of the three) and ``plots/<material>/finetune/``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from pipeline.config import Params
from pipeline.dataset import Dataset
from pipeline.experiment import configure_mlflow, dvc_output_hash, get_or_create_experiment, provenance_tags
from pipeline.io import write_json
from pipeline.model.numpy_ensemble import kernels
from pipeline.paths import PROCESSED_DIR, metrics_file, plots_dir
from pipeline.stages import _ensemble as ens
from pipeline.stages._cli import StageError, run_stage

MIN_SAMPLES = 4


def subset(data: Dataset, fraction: float, seed: int) -> Dataset:
    """A seeded share of the transitions, in the same heating/cooling proportions as the whole set."""
    rng = np.random.default_rng(seed)
    keep = []
    for _, idx in data.context.groupby("direction").indices.items():
        n = max(1, int(round(fraction * len(idx))))
        keep.extend(rng.choice(idx, n, replace=False).tolist())
    keep = np.sort(np.asarray(keep))
    return Dataset(data.inputs[keep], data.targets[keep], data.context.iloc[keep].reset_index(drop=True))


def source_arrays(name: str, material: str, alias: str, fallback: str, force: bool,
                  scratch: Path) -> tuple[dict, dict, object]:
    """The source controller's registered weights, envelope and member L2 weights, by alias (no champion: refuse
    unless forced, as the deploy stage does)."""
    import mlflow

    from pipeline.stages.deploy import MODEL_FILES, registered_files, resolve_version

    version, _ = resolve_version(mlflow.MlflowClient(), name, alias, force, fallback, material, "finetune.force")
    files = registered_files(f"models:/{name}/{version.version}", scratch, {**MODEL_FILES, "metadata": "metadata.json"})
    with np.load(files["ensemble.npz"]) as data:
        arrays = {k: data[k] for k in data.files}
    meta = json.loads(files["metadata.json"].read_text())
    return arrays, {"envelope": json.loads(files["envelope.json"].read_text()), "l2": meta.get("l2")}, version


def finetune(params: Params, show_progress: bool = True) -> dict:
    import tempfile

    material, cfg, tcfg = params.bench.material, params.finetune, params.train
    if cfg.source_material == material:
        raise StageError(f"finetune.source_material is {material} itself: fine-tuning needs another material")
    train_set, val_set = ens.load_datasets(material)
    ens.check_datasets(train_set, val_set, 1)
    few = subset(train_set, cfg.data_fraction, cfg.seed)
    if len(few) < MIN_SAMPLES:
        raise StageError(f"finetune.data_fraction {cfg.data_fraction} leaves {len(few)} transitions (fewer than "
                         f"{MIN_SAMPLES}); raise it or record more")
    ens.setup_tensorflow(tcfg.seed, tcfg.deterministic)
    from pipeline.model.ensemble import ensemble_from_arrays
    from pipeline.model.tau_model import TauModel
    from pipeline.model.transfer import MaterialScale, transfer_scaling

    configure_mlflow()
    import mlflow

    source_name = tcfg.registered_model.format(material=cfg.source_material)
    with tempfile.TemporaryDirectory() as tmp:
        src_arrays, src_info, src_version = source_arrays(source_name, cfg.source_material, cfg.source_alias,
                                                         cfg.fallback_alias, cfg.force, Path(tmp))
    points = train_set.inputs.shape[1]
    if src_arrays["x_mean"].size != 2 * points:
        raise StageError(f"{source_name} takes {src_arrays['x_mean'].size // 2} points, {material}'s dataset has "
                         f"{points}")
    # the normalization constants: the ranges of the material's protocol (its power levels, dwells and the stroke
    # they produce), which the whole training set spans; the fine-tuning itself sees only the fraction
    target_env = ens.envelope(train_set)
    warm = transfer_scaling(src_arrays, MaterialScale.from_envelope(src_info["envelope"]),
                            MaterialScale.from_envelope(target_env), points)
    src_members = src_arrays["kernel_0"].shape[0]
    experiment_id = get_or_create_experiment(material)
    data_hash = dvc_output_hash(str(PROCESSED_DIR / material / "dataset"))
    common_tags = {**provenance_tags("finetune", material), "dvc_data_hash": data_hash or "unrecorded"}
    results: dict[str, dict] = {}

    # 1. fine-tune the source's weights on the fraction
    members = ens.draw_members(tcfg.model_copy(update={"members": src_members}), len(few), cfg.seed)
    if src_info["l2"] is not None and len(src_info["l2"]) == src_members:
        members.l2 = np.asarray(src_info["l2"], dtype=float)  # every member keeps its own regularization
    model = ensemble_from_arrays(warm, members.l2, tcfg.seed)
    start_kernels = [np.asarray(w) for w in model.get_layer("hidden_0").get_weights()]
    registered = cfg.registered_model.format(material=material)
    with mlflow.start_run(experiment_id=experiment_id, run_name=f"finetune-from-{cfg.source_material}") as run:
        mlflow.set_tags({**common_tags, "role": "ensemble", "variant": "finetune",
                         "source_model": f"{source_name}/{src_version.version}"})
        mlflow.log_params({"data_fraction": cfg.data_fraction, "epochs": cfg.epochs, "learning_rate": cfg.learning_rate,
                           "train_samples": len(few), "val_samples": len(val_set), "seed": cfg.seed,
                           "source_model": source_name, "source_version": src_version.version})
        fitted = ens.fit(model, few, val_set, members.counts, tcfg, cfg.epochs, cfg.learning_rate,
                         f"finetune {material} from {cfg.source_material}", show_progress)
        tau_model = TauModel().fit(few.context, params.denoise.max_delay_s)
        fitted.metrics.update({f"tau_model_{k}": v for k, v in tau_model.evaluate(val_set.context).items()})
        version, _ = ens.publish(fitted, members, few, val_set, tau_model, material, registered, cfg.alias,
                                 experiment_id, run.info.run_id, plots_dir(material, "finetune"),
                                 {"widths": [int(k.shape[2]) for k in kernels(warm)[:-1]],
                                  "features": 2 * points, "epochs": cfg.epochs, "seed": cfg.seed,
                                  "data_hash": data_hash, "data_fraction": cfg.data_fraction,
                                  "origin": f"fine-tuned from {source_name} v{src_version.version}"})
        results["finetune"] = {**fitted.metrics, "seconds": fitted.seconds, "samples": len(few)}
    moved = float(np.abs(np.asarray(fitted.model.get_layer("hidden_0").get_weights()[0]) - start_kernels[0]).max())

    # 2. and 3. from scratch, the train section's full schedule: on the same fraction, on all the data
    for variant, data in (("scratch_same_data", few), ("scratch_all_data", train_set)):
        draws = ens.draw_members(tcfg, len(data), tcfg.seed)
        scratch_model = ens.fresh_model(tcfg, data, draws.l2, tcfg.seed)
        with mlflow.start_run(experiment_id=experiment_id, run_name=f"{variant.replace('_', '-')}-{material}") as run:
            mlflow.set_tags({**common_tags, "role": "comparison", "variant": variant})
            mlflow.log_params({"epochs": tcfg.epochs, "learning_rate": tcfg.learning_rate, "train_samples": len(data),
                               "val_samples": len(val_set), "members": tcfg.members})
            scratch = ens.fit(scratch_model, data, val_set, draws.counts, tcfg, tcfg.epochs, tcfg.learning_rate,
                              f"{variant.replace('_', ' ')}", show_progress)
            mlflow.log_metrics({**scratch.metrics, "train_seconds": scratch.seconds})
        results[variant] = {**scratch.metrics, "seconds": scratch.seconds, "samples": len(data)}

    out = {"material": material, "source_model": source_name, "source_version": str(src_version.version),
           "data_fraction": cfg.data_fraction,
           "finetune_val_rmse_w": round(results["finetune"]["val_rmse_w"], 6),
           "scratch_same_data_val_rmse_w": round(results["scratch_same_data"]["val_rmse_w"], 6),
           "scratch_all_data_val_rmse_w": round(results["scratch_all_data"]["val_rmse_w"], 6),
           "weights_moved_from_source": round(moved, 6),
           "variants": {k: {m: round(float(v), 6) for m, v in r.items()} for k, r in results.items()},
           "registered_model": registered, "registered_version": version, "alias": cfg.alias}
    write_json(metrics_file(material, "finetune"), out)
    return out


def main(argv: list[str] | None = None) -> int:
    def body(params: Params, args: argparse.Namespace) -> None:
        m = finetune(params, show_progress=not args.quiet)
        print(f"finetune: {m['material']} from {m['source_model']} v{m['source_version']} on "
              f"{m['data_fraction']:.0%} of the data: validation RMSE {m['finetune_val_rmse_w']:.4f} W; from scratch "
              f"on the same data {m['scratch_same_data_val_rmse_w']:.4f} W, on all the data "
              f"{m['scratch_all_data_val_rmse_w']:.4f} W; registered {m['registered_model']} "
              f"v{m['registered_version']} @{m['alias']}")

    return run_stage("finetune", __doc__.split("\n")[0], body, argv, progress=True)


if __name__ == "__main__":
    raise SystemExit(main())
