"""train: the 20-member ensemble neural controller, trained at once, tracked and registered in MLflow.

Reads ``data/processed/<material>/dataset/{train,val}.parquet``; writes the controller artifact ``models/<material>/``
(:mod:`pipeline.model.artifact`), ``metrics/<material>/train.json`` and ``plots/<material>/train/``. In MLflow:
experiment ``<material>``, a parent run with the parameters, git commit, DVC hash of the data and the ensemble's
metrics, one child run per member with its loss curves, and the ensemble as a pyfunc model registered as
``controller-<material>`` with the alias ``candidate`` (``train.registry``).
"""

from __future__ import annotations

import argparse

from pipeline import experiment
from pipeline.config import Params
from pipeline.io import write_json
from pipeline.model import training
from pipeline.model.tau_model import TauModel
from pipeline.paths import MaterialPaths
from pipeline.stages._cli import run_stage


def train(params: Params, paths: MaterialPaths, show_progress: bool = True) -> dict:
    material, cfg = params.bench.material, params.train
    train_set, val_set = training.load_datasets(paths.dataset)
    fit_set, inner_set = train_set.fold("fit"), train_set.fold("inner")
    training.check_datasets(fit_set, val_set, cfg.members, cfg.inputs)
    training.setup_tensorflow(cfg)
    members = training.draw_members(cfg, fit_set, cfg.seed)
    model = training.fresh_model(cfg, fit_set, members.l2, cfg.seed)

    experiment.configure_mlflow()
    import mlflow

    experiment_id = experiment.get_or_create_experiment(material)
    registered = cfg.registry.model_name(material)
    data_hash = experiment.dvc_output_hash(paths, paths.dataset)
    with mlflow.start_run(experiment_id=experiment_id, run_name=f"ensemble-{material}") as parent:
        mlflow.set_tags({**experiment.provenance_tags("train", material), "dvc_data_hash": data_hash or "unrecorded",
                         "role": "ensemble"})
        flat = cfg.model_dump(exclude={"widths", "registry", "inputs"})
        mlflow.log_params({**flat, "registered_model": cfg.registry.name, "alias": cfg.registry.alias,
                           "widths": ",".join(map(str, cfg.widths)), "inputs": ",".join(cfg.inputs),
                           "train_samples": len(fit_set),
                           "inner_samples": len(inner_set), "val_samples": len(val_set),
                           "points": train_set.inputs.shape[1],
                           "data_hash": data_hash or "unrecorded"})
        fitted = training.fit(model, fit_set, val_set, members.counts, cfg, cfg.epochs, cfg.learning_rate,
                              f"train {cfg.members} members", show_progress, inner=inner_set)
        tau_model = TauModel().fit(train_set.context, params.denoise.max_delay_s)
        fitted.metrics.update({f"tau_model_{k}": v for k, v in tau_model.evaluate(val_set.context).items()})
        version, _ = experiment.publish(fitted, members, train_set, val_set, tau_model, paths, "train", cfg.registry,
                                        experiment_id, parent.info.run_id,
                                        {"widths": cfg.widths, "features": int(fitted.arrays["x_mean"].size),
                                         "epochs": cfg.epochs, "seed": cfg.seed, "data_hash": data_hash,
                                         "prior": cfg.prior, "origin": "trained from scratch",
                                         "data_ids": train_set.sample_ids})
        mlflow.log_metric("train_seconds", fitted.seconds)

    out = {"material": material, **{k: round(v, 6) for k, v in fitted.metrics.items()},
           "train_seconds": round(fitted.seconds, 2), "members": cfg.members, "epochs": cfg.epochs,
           "train_samples": len(fit_set), "inner_samples": len(inner_set), "val_samples": len(val_set),
           "prior": cfg.prior, "registered_model": registered,
           "registered_version": version, "alias": cfg.registry.alias}
    write_json(paths.metrics("train"), out)
    return out


def main(argv: list[str] | None = None) -> int:
    def body(params: Params, paths: MaterialPaths, args: argparse.Namespace) -> None:
        m = train(params, paths, show_progress=not args.quiet)
        print(f"train: {m['members']} members × {m['epochs']} epochs in {m['train_seconds']:.0f} s; validation "
              f"RMSE {m['val_rmse_w']:.3f} W, MAE {m['val_mae_w']:.3f} W, mean std {m['mean_ensemble_std_w']:.3f} W, "
              f"{m['val_within_2sigma']:.0%} within 2σ; registered {m['registered_model']} v{m['registered_version']} "
              f"@{m['alias']}")

    return run_stage("train", __doc__.split("\n")[0], body, argv, progress=True)


if __name__ == "__main__":
    raise SystemExit(main())
