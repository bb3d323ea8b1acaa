"""What the train and finetune stages share: the datasets, a fresh or warm-started ensemble, fitting it with a
progress bar, its metrics and plots, and publishing it (model folder, MLflow member runs, registry).

TensorFlow is imported inside the functions: loading it takes seconds, and a stage's input checks should answer
at once.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import joblib
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from tqdm import tqdm  # noqa: E402

from pipeline.config import TrainSection  # noqa: E402
from pipeline.dataset import Dataset, DatasetError, read_dataset  # noqa: E402
from pipeline.io import atomic_dir  # noqa: E402
from pipeline.paths import PROCESSED_DIR  # noqa: E402
from pipeline.stages._cli import StageError  # noqa: E402

MODELS_DIR = Path("models")


def load_datasets(material: str) -> tuple[Dataset, Dataset]:
    data_dir = PROCESSED_DIR / material / "dataset"
    try:
        return read_dataset(data_dir / "train.parquet"), read_dataset(data_dir / "val.parquet")
    except DatasetError as exc:
        raise StageError(str(exc)) from None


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


def setup_tensorflow(seed: int, deterministic: bool) -> None:
    from pipeline.model import ensemble  # noqa: F401  (first: quiets TensorFlow's start-up logging)

    import keras
    import tensorflow as tf

    keras.utils.set_random_seed(seed)
    if deterministic:  # TensorFlow then refuses XLA, which is ~10 % faster on this model but not bit-exact
        tf.config.experimental.enable_op_determinism()


@dataclass
class Members:
    """The per-member draws of one ensemble: L2 weights and bootstrap resamples."""

    l2: np.ndarray
    bootstrap_seeds: list[int]
    counts: np.ndarray


def draw_members(cfg: TrainSection, n_samples: int, seed: int) -> Members:
    from pipeline.model.ensemble import bootstrap_counts, draw_l2

    seeds = np.random.SeedSequence(seed)
    bootstrap_seeds = [int(s.generate_state(1)[0]) for s in seeds.spawn(cfg.members)]
    l2 = draw_l2(cfg.members, cfg.l2_mean, cfg.l2_std, int(seeds.generate_state(2)[1]))
    return Members(l2, bootstrap_seeds, bootstrap_counts(n_samples, cfg.members, bootstrap_seeds))


def fresh_model(cfg: TrainSection, train: Dataset, l2: np.ndarray, seed: int):  # type: ignore[no-untyped-def]
    """A new ensemble whose input standardization and output scaling come from ``train``."""
    from pipeline.model.ensemble import build_ensemble

    x = train.inputs.reshape(len(train), -1)
    x_var = x.var(axis=0)
    x_var[x_var < 1e-12] = 1.0  # constant features (t = 0) pass through unscaled
    return build_ensemble(cfg.members, x.shape[1], cfg.widths, l2, x.mean(axis=0), x_var,
                          float(train.targets.mean()), float(train.targets.std()) or 1.0, seed)


@dataclass
class Fitted:
    model: Any
    arrays: dict[str, np.ndarray]
    history: Any
    seconds: float
    members_val: np.ndarray
    metrics: dict


def fit(model: Any, train: Dataset, val: Dataset, counts: np.ndarray, cfg: TrainSection, epochs: int,
        learning_rate: float, desc: str, show_progress: bool) -> Fitted:
    """Train every member at once for ``epochs`` (Adam, the stage's schedule), with a progress bar."""
    from pipeline.model.ensemble import export_arrays, train_ensemble
    from pipeline.model.numpy_ensemble import NumpyEnsemble

    bar = tqdm(total=epochs, unit="epoch", desc=desc, disable=not show_progress, mininterval=1.0)
    last = [0]

    def on_log(epoch: int, train_mse: np.ndarray, val_rmse: np.ndarray) -> None:
        bar.update(epoch - last[0])
        last[0] = epoch
        bar.set_postfix(val_rmse_w=f"{np.median(val_rmse):.3f}")

    start = time.perf_counter()
    history = train_ensemble(model, train.inputs.reshape(len(train), -1), train.targets, counts,
                             val.inputs.reshape(len(val), -1), val.targets, epochs, cfg.batch_size or None,
                             learning_rate, cfg.lr_decay_rate, cfg.lr_decay_epochs, min(cfg.log_every, epochs),
                             cfg.seed, jit_compile=not cfg.deterministic, on_log=on_log)
    seconds = time.perf_counter() - start
    bar.close()
    arrays = export_arrays(model)
    members_val = NumpyEnsemble(arrays).predict_members(val.inputs)
    return Fitted(model, arrays, history, seconds, members_val, ensemble_metrics(members_val, val.targets))


def draw_plots(history, members_val: np.ndarray, val: Dataset, out: Path) -> pd.DataFrame:  # type: ignore[no-untyped-def]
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
    span = float(val.targets.max() - val.targets.min()) or 1.0
    lim = [min(val.targets.min(), mean.min()) - 0.05 * span, max(val.targets.max(), mean.max()) + 0.05 * span]
    ax.plot(lim, lim, "k--", lw=0.8)
    ax.set(xlabel="true power (W)", ylabel="ensemble mean ± 2σ (W)", title="validation: predicted vs true")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "pred_vs_true.png", dpi=110)
    plt.close(fig)
    return curves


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


def publish(fitted: Fitted, members: Members, train: Dataset, val: Dataset, tau_model: Any, material: str,
            registered: str, alias: str, experiment_id: str, parent_id: str, plots_dir: Path,
            metadata: dict) -> tuple[str, dict]:
    """Write ``models/<material>/`` and ``plots_dir`` atomically, log the member runs and the pyfunc model to the
    active (parent) run, register it and set ``alias``. Returns the registered version and the metadata."""
    import mlflow
    from mlflow.models import infer_signature

    from pipeline.model.pyfunc import MODEL_ARTIFACTS, EnsembleController, summary_frame, to_frame

    with atomic_dir(MODELS_DIR / material) as folder, atomic_dir(plots_dir) as plots:
        np.savez(folder / "ensemble.npz", **fitted.arrays)
        fitted.model.save(folder / "ensemble.keras")
        (folder / "tau_model.json").write_text(json.dumps(tau_model.to_dict(), indent=2) + "\n")
        joblib.dump(tau_model, folder / "tau_model.joblib")
        env = envelope(train)
        (folder / "envelope.json").write_text(json.dumps(env, indent=2) + "\n")
        metadata = {"material": material, "members": len(members.l2), "l2": members.l2.tolist(),
                    "bootstrap_seeds": members.bootstrap_seeds, "train_samples": len(train),
                    "val_samples": len(val), **metadata,
                    "metrics": {k: round(v, 6) for k, v in fitted.metrics.items()},
                    "mlflow_run_id": parent_id, "registered_model": registered}
        (folder / "metadata.json").write_text(json.dumps(metadata, indent=2) + "\n")
        curves = draw_plots(fitted.history, fitted.members_val, val, plots)

        member_rmse = np.sqrt(((fitted.members_val - val.targets[:, None]) ** 2).mean(axis=0))
        log_members(experiment_id, parent_id, curves, members.l2, members.bootstrap_seeds, member_rmse)
        mlflow.log_metrics(fitted.metrics)
        mlflow.log_artifacts(str(plots), artifact_path="plots")
        mlflow.log_dict(env, "envelope.json")
        example = to_frame(val.inputs[:2])
        info = mlflow.pyfunc.log_model(
            name="controller", python_model=EnsembleController(),
            artifacts={k: str(folder / f) for k, f in MODEL_ARTIFACTS.items()},
            signature=infer_signature(example, summary_frame(fitted.members_val[:2])),
            input_example=example, code_paths=[str(Path(__file__).resolve().parents[1])],
            pip_requirements=["mlflow", "numpy", "pandas"], registered_model_name=registered)
        version = str(info.registered_model_version)
        mlflow.MlflowClient().set_registered_model_alias(registered, alias, version)
        mlflow.set_tag("registered_version", version)
        metadata["registered_version"] = version
        (folder / "metadata.json").write_text(json.dumps(metadata, indent=2) + "\n")
    return version, metadata
