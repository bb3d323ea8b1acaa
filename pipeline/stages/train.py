"""train: the 20-member ensemble neural controller, trained at once, tracked and registered in MLflow.

Reads ``data/processed/<material>/dataset/{train,val}.parquet``; writes ``models/<material>/`` (``ensemble.npz``,
``ensemble.keras``, ``tau_model.json`` + ``.joblib``, ``envelope.json``, ``metadata.json``), ``metrics/train.json``
and ``plots/train/``. In MLflow: experiment ``<material>``, a parent run with the parameters, git commit, DVC hash
of the data and the ensemble's metrics, one child run per member with its loss curves, and the ensemble as a
pyfunc model registered as ``controller-<material>`` with the alias ``candidate``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import joblib
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from tqdm import tqdm  # noqa: E402

from pipeline.config import Params, TrainSection  # noqa: E402
from pipeline.dataset import Dataset, DatasetError, read_dataset  # noqa: E402
from pipeline.experiment import configure_mlflow, dvc_output_hash, get_or_create_experiment, git_commit  # noqa: E402
from pipeline.io import atomic_dir, write_json  # noqa: E402
from pipeline.paths import METRICS_DIR, PLOTS_DIR, PROCESSED_DIR  # noqa: E402
from pipeline.stages._cli import StageError, run_stage  # noqa: E402

MODELS_DIR = Path("models")


def check_datasets(train: Dataset, val: Dataset, members: int) -> None:
    """Refuse, before any training, data the ensemble cannot be trained or judged on."""
    if len(val) == 0:
        raise StageError("the validation set is empty: nothing to judge the ensemble on")
    if len(train) < members:
        raise StageError(f"{len(train)} training samples for {members} members: fewer samples than members "
                         f"(lower train.members or record more transitions)")
    for name, data in (("training", train), ("validation", val)):
        if data.inputs.shape[1:] != train.inputs.shape[1:]:
            raise StageError(f"the {name} trajectories have {data.inputs.shape[1]} points, training has "
                             f"{train.inputs.shape[1]}")
        bad = ~np.isfinite(data.inputs).all(axis=(1, 2)) | ~np.isfinite(data.targets)
        if bad.any():
            ids = data.context.sample_id[bad].head(5).tolist()
            raise StageError(f"the {name} set holds NaN or infinite values in {int(bad.sum())} samples, e.g. {ids}")


def envelope(train: Dataset) -> dict:
    """What the ensemble has seen: a target outside it is an extrapolation."""
    ctx = train.context
    disp = np.concatenate([ctx.di_mm, ctx.df_mm])
    return {"displacement_mm": [float(disp.min()), float(disp.max())],
            "power_w": [float(train.targets.min()), float(train.targets.max())],
            "duration_s": [float(ctx.duration_s.min()), float(ctx.duration_s.max())],
            "dwells_s": sorted(float(d) for d in ctx.dwell_s.unique()), "points": int(train.inputs.shape[1])}


def ensemble_metrics(members: np.ndarray, targets: np.ndarray) -> dict:
    mean, std = members.mean(axis=1), members.std(axis=1)
    member_rmse = np.sqrt(((members - targets[:, None]) ** 2).mean(axis=0))
    return {"val_rmse_w": float(np.sqrt(np.mean((mean - targets) ** 2))),
            "val_mae_w": float(np.mean(np.abs(mean - targets))),
            "mean_ensemble_std_w": float(std.mean()),
            "val_within_2sigma": float(np.mean(np.abs(mean - targets) <= 2 * std)),
            "member_val_rmse_min_w": float(member_rmse.min()), "member_val_rmse_median_w": float(np.median(member_rmse)),
            "member_val_rmse_max_w": float(member_rmse.max()), "member_val_rmse_std_w": float(member_rmse.std())}


def draw_plots(history, members_val: np.ndarray, val: Dataset, out: Path) -> pd.DataFrame:
    rows = [{"epoch": e, "member": m, "train_mse_w2": float(tr[m]), "val_rmse_w": float(va[m])}
            for e, tr, va in zip(history.epochs, history.train_mse, history.val_rmse) for m in range(len(tr))]
    curves = pd.DataFrame(rows)
    mean_curve = curves.groupby("epoch")[["train_mse_w2", "val_rmse_w"]].mean().reset_index()
    mean_curve.to_csv(out / "loss.csv", index=False, float_format="%.6g")
    fig, (ax_t, ax_v) = plt.subplots(1, 2, figsize=(10, 3.6))
    for m, grp in curves.groupby("member"):
        ax_t.plot(grp.epoch, grp.train_mse_w2, lw=0.5, alpha=0.6)
        ax_v.plot(grp.epoch, grp.val_rmse_w, lw=0.5, alpha=0.6)
    ax_t.plot(mean_curve.epoch, mean_curve.train_mse_w2, color="k", lw=1.5, label="mean")
    ax_v.plot(mean_curve.epoch, mean_curve.val_rmse_w, color="k", lw=1.5, label="mean")
    ax_t.set(yscale="log", xlabel="epoch", ylabel="bootstrap-weighted MSE (W²)", title="training loss per member")
    ax_v.set(yscale="log", xlabel="epoch", ylabel="RMSE (W)", title="validation error per member")
    ax_t.legend()
    fig.tight_layout()
    fig.savefig(out / "loss.png", dpi=110)
    plt.close(fig)

    mean, std = members_val.mean(axis=1), members_val.std(axis=1)
    pd.DataFrame({"target_power_w": val.targets, "predicted_power_w": mean, "std_w": std,
                  "direction": val.context.direction}).to_csv(out / "pred_vs_true.csv", index=False,
                                                              float_format="%.6g")
    fig, ax = plt.subplots(figsize=(4.8, 4.4))
    for direction, marker in (("heating", "o"), ("cooling", "s")):
        sel = (val.context.direction == direction).to_numpy()
        ax.errorbar(val.targets[sel], mean[sel], yerr=2 * std[sel], fmt=marker, ms=3, lw=0.6, label=direction)
    lim = [min(val.targets.min(), mean.min()) - 0.2, max(val.targets.max(), mean.max()) + 0.2]
    ax.plot(lim, lim, "k--", lw=0.8)
    ax.set(xlabel="true power (W)", ylabel="ensemble mean ± 2σ (W)", title="validation: predicted vs true")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "pred_vs_true.png", dpi=110)
    plt.close(fig)
    return curves


def train(params: Params, show_progress: bool = True) -> dict:
    material, cfg = params.bench.material, params.train
    data_dir = PROCESSED_DIR / material / "dataset"
    try:
        train_set, val_set = read_dataset(data_dir / "train.parquet"), read_dataset(data_dir / "val.parquet")
    except DatasetError as exc:
        raise StageError(str(exc)) from None
    check_datasets(train_set, val_set, cfg.members)

    # Imported here: loading TensorFlow takes seconds, and the checks above should answer at once.
    from pipeline.model.ensemble import (bootstrap_counts, build_ensemble, draw_l2, export_arrays,  # first: quiets TF
                                         train_ensemble)

    import keras
    import tensorflow as tf
    from pipeline.model.numpy_ensemble import NumpyEnsemble
    from pipeline.model.tau_model import TauModel

    keras.utils.set_random_seed(cfg.seed)
    if cfg.deterministic:  # TensorFlow then refuses XLA, which is ~10 % faster on this model but not bit-exact
        tf.config.experimental.enable_op_determinism()
    x = train_set.inputs.reshape(len(train_set), -1)
    x_val = val_set.inputs.reshape(len(val_set), -1)
    seeds = np.random.SeedSequence(cfg.seed)
    bootstrap_seeds = [int(s.generate_state(1)[0]) for s in seeds.spawn(cfg.members)]
    l2 = draw_l2(cfg.members, cfg.l2_mean, cfg.l2_std, int(seeds.generate_state(2)[1]))
    counts = bootstrap_counts(len(x), cfg.members, bootstrap_seeds)
    x_var = x.var(axis=0)
    x_var[x_var < 1e-12] = 1.0  # constant features (t = 0) pass through unscaled
    model = build_ensemble(cfg.members, x.shape[1], cfg.widths, l2, x.mean(axis=0), x_var,
                           float(train_set.targets.mean()), float(train_set.targets.std()) or 1.0, cfg.seed)

    configure_mlflow()
    import mlflow
    from mlflow.models import infer_signature

    from pipeline.model.pyfunc import EnsembleController, summary_frame, to_frame

    experiment_id = get_or_create_experiment(material)
    registered = cfg.registered_model.format(material=material)
    data_hash = dvc_output_hash(str(data_dir))
    with mlflow.start_run(experiment_id=experiment_id, run_name=f"ensemble-{material}") as parent:
        mlflow.set_tags({"material": material, "stage": "train", "git_commit": git_commit() or "unknown",
                         "dvc_data_hash": data_hash or "unrecorded", "role": "ensemble"})
        mlflow.log_params({**{k: v for k, v in cfg.model_dump().items() if k != "widths"},
                           "widths": ",".join(map(str, cfg.widths)), "train_samples": len(train_set),
                           "val_samples": len(val_set), "points": train_set.inputs.shape[1],
                           "data_hash": data_hash or "unrecorded"})
        bar = tqdm(total=cfg.epochs, unit="epoch", desc=f"train {cfg.members} members", disable=not show_progress,
                   mininterval=1.0)
        last = [0]

        def on_log(epoch: int, train_mse: np.ndarray, val_rmse: np.ndarray) -> None:
            bar.update(epoch - last[0])
            last[0] = epoch
            bar.set_postfix(val_rmse_w=f"{np.median(val_rmse):.3f}")

        start = time.perf_counter()
        history = train_ensemble(model, x, train_set.targets, counts, x_val, val_set.targets, cfg.epochs,
                                 cfg.batch_size or None, cfg.learning_rate, cfg.lr_decay_rate, cfg.lr_decay_epochs,
                                 cfg.log_every, cfg.seed, jit_compile=not cfg.deterministic, on_log=on_log)
        train_seconds = time.perf_counter() - start
        bar.close()

        arrays = export_arrays(model)
        ensemble = NumpyEnsemble(arrays)
        members_val = ensemble.predict_members(val_set.inputs)
        metrics = ensemble_metrics(members_val, val_set.targets)
        tau_model = TauModel().fit(train_set.context, params.denoise.max_delay_s)
        tau_metrics = tau_model.evaluate(val_set.context)
        metrics.update({f"tau_model_{k}": v for k, v in tau_metrics.items()})
        metrics["train_seconds"] = train_seconds

        with atomic_dir(MODELS_DIR / material) as folder, atomic_dir(PLOTS_DIR / "train") as plots:
            np.savez(folder / "ensemble.npz", **arrays)
            model.save(folder / "ensemble.keras")
            (folder / "tau_model.json").write_text(json.dumps(tau_model.to_dict(), indent=2) + "\n")
            joblib.dump(tau_model, folder / "tau_model.joblib")
            env = envelope(train_set)
            (folder / "envelope.json").write_text(json.dumps(env, indent=2) + "\n")
            metadata = {"material": material, "members": cfg.members, "widths": cfg.widths,
                        "features": int(x.shape[1]), "l2": l2.tolist(), "bootstrap_seeds": bootstrap_seeds,
                        "epochs": cfg.epochs, "seed": cfg.seed, "data_hash": data_hash,
                        "train_samples": len(train_set), "val_samples": len(val_set),
                        "metrics": {k: round(v, 6) for k, v in metrics.items() if k != "train_seconds"},
                        "mlflow_run_id": parent.info.run_id, "registered_model": registered}
            (folder / "metadata.json").write_text(json.dumps(metadata, indent=2) + "\n")
            curves = draw_plots(history, members_val, val_set, plots)

            member_rmse = np.sqrt(((members_val - val_set.targets[:, None]) ** 2).mean(axis=0))
            log_members(experiment_id, parent.info.run_id, curves, l2, bootstrap_seeds, member_rmse)
            mlflow.log_metrics({k: v for k, v in metrics.items()})
            mlflow.log_artifacts(str(plots), artifact_path="plots")
            mlflow.log_dict(env, "envelope.json")
            example = to_frame(val_set.inputs[:2])
            info = mlflow.pyfunc.log_model(
                name="controller", python_model=EnsembleController(), artifacts={"model_dir": str(folder)},
                signature=infer_signature(example, summary_frame(ensemble.predict_members(val_set.inputs[:2]))),
                input_example=example, code_paths=[str(Path(__file__).resolve().parents[1])],
                pip_requirements=["mlflow", "numpy", "pandas"], registered_model_name=registered)
            version = str(info.registered_model_version)
            client = mlflow.MlflowClient()
            client.set_registered_model_alias(registered, cfg.alias, version)
            mlflow.set_tag("registered_version", version)
            metadata["registered_version"] = version
            (folder / "metadata.json").write_text(json.dumps(metadata, indent=2) + "\n")

    out = {"material": material, **{k: round(v, 6) for k, v in metrics.items()}, "members": cfg.members,
           "epochs": cfg.epochs, "train_samples": len(train_set), "val_samples": len(val_set),
           "registered_model": registered, "registered_version": version, "alias": cfg.alias}
    write_json(METRICS_DIR / "train.json", out)
    return out


def log_members(experiment_id: str, parent_id: str, curves: pd.DataFrame, l2: np.ndarray, seeds: list[int],
                member_rmse: np.ndarray) -> None:
    """One child run per member, with its L2 weight, bootstrap seed and loss curves (batched writes)."""
    from mlflow import MlflowClient
    from mlflow.entities import Metric, Param, RunTag
    from mlflow.utils.mlflow_tags import MLFLOW_PARENT_RUN_ID, MLFLOW_RUN_NAME

    client = MlflowClient()
    now = int(time.time() * 1000)
    for m, grp in curves.groupby("member"):
        run = client.create_run(experiment_id, tags={MLFLOW_PARENT_RUN_ID: parent_id, MLFLOW_RUN_NAME: f"member-{m:02d}"})
        metrics = [Metric("train_mse_w2", float(v), now, int(e)) for e, v in zip(grp.epoch, grp.train_mse_w2)]
        metrics += [Metric("val_rmse_w", float(v), now, int(e)) for e, v in zip(grp.epoch, grp.val_rmse_w)]
        metrics.append(Metric("final_val_rmse_w", float(member_rmse[m]), now, 0))
        params = [Param("member", str(m)), Param("l2", repr(float(l2[m]))), Param("bootstrap_seed", str(seeds[m]))]
        for i in range(0, len(metrics), 900):  # the store accepts at most 1000 entries per batch
            client.log_batch(run.info.run_id, metrics=metrics[i: i + 900], params=params if i == 0 else [],
                             tags=[RunTag("role", "member")] if i == 0 else [])
        client.set_terminated(run.info.run_id)


def main(argv: list[str] | None = None) -> int:
    def body(params: Params, args: argparse.Namespace) -> None:
        m = train(params, show_progress=not args.quiet)
        print(f"train: {m['members']} members × {m['epochs']} epochs in {m['train_seconds']:.0f} s; validation "
              f"RMSE {m['val_rmse_w']:.3f} W, MAE {m['val_mae_w']:.3f} W, mean std {m['mean_ensemble_std_w']:.3f} W, "
              f"{m['val_within_2sigma']:.0%} within 2σ; registered {m['registered_model']} v{m['registered_version']} "
              f"@{m['alias']}")

    return run_stage("train", __doc__.split("\n")[0], body, argv, progress=True)


if __name__ == "__main__":
    raise SystemExit(main())
