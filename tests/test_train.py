"""The train stage: model folder, metrics, MLflow runs and registry; bad input and interruption."""

from __future__ import annotations

import json
from pathlib import Path

import mlflow
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from conftest import cli, ws

from pipeline.config import parse_params
from pipeline.dataset import read_dataset
from pipeline.model.numpy_ensemble import NumpyEnsemble, StackWeight, branch_power
from pipeline.stages.train import main as train_main

DATASET = Path("data/processed/nylon/dataset")


def test_model_folder_metrics_and_plots(tiny_trained: Path) -> None:
    folder = tiny_trained / "models/nylon"
    assert sorted(p.name for p in folder.iterdir()) == ["ensemble.keras", "ensemble.npz", "envelope.json",
                                                        "metadata.json", "tau_model.joblib", "tau_model.json"]
    ensemble = NumpyEnsemble.load(folder / "ensemble.npz")
    assert ensemble.members == 20 and ensemble.features == 200
    meta = json.loads((folder / "metadata.json").read_text())
    assert len(meta["l2"]) == 20 and min(meta["l2"]) >= 0 and meta["registered_version"] == "1"
    env = json.loads((folder / "envelope.json").read_text())
    assert env["power_w"] == [0.0, 4.0] and env["displacement_mm"][1] > 3
    metrics = json.loads((tiny_trained / "metrics/nylon/train.json").read_text())
    for key in ("val_rmse_w", "val_mae_w", "mean_ensemble_std_w", "val_within_2sigma", "member_val_rmse_std_w",
                "tau_model_tau_mae_s"):
        assert np.isfinite(metrics[key])
    val = read_dataset(tiny_trained / DATASET / "val.parquet")
    mean, _ = ensemble.predict(val.inputs, val.context)
    assert metrics["val_rmse_w"] == pytest.approx(float(np.sqrt(np.mean((mean - val.targets) ** 2))), abs=1e-6)
    assert metrics["val_rmse_w"] < 0.8  # 300 epochs on 28 samples already learn most of the 0–4 W map
    curves = pd.read_csv(tiny_trained / "plots/nylon/train/loss.csv")
    assert curves.epoch.tolist() == [50, 100, 150, 200, 250, 300]
    assert curves.train_mse_w2.iloc[-1] < curves.train_mse_w2.iloc[0]
    for png in ("loss.png", "pred_vs_true.png"):
        assert (tiny_trained / "plots/nylon/train" / png).stat().st_size > 10_000


def test_mlflow_parent_with_twenty_children_and_registered_candidate(tiny_trained: Path) -> None:
    client = mlflow.MlflowClient()
    experiment = client.get_experiment_by_name("nylon")
    runs = client.search_runs([experiment.experiment_id])
    parents = [r for r in runs if r.data.tags.get("role") == "ensemble"
               and r.data.params.get("registered_model") == "controller-{material}"]
    assert len(parents) >= 1
    parent = next(r for r in parents if r.data.tags.get("registered_version") == "1")
    children = [r for r in runs if r.data.tags.get("mlflow.parentRunId") == parent.info.run_id]
    assert len(children) == 20
    assert {"l2", "bootstrap_seed", "member"} <= set(children[0].data.params)
    history = client.get_metric_history(children[0].info.run_id, "val_rmse_w")
    assert [m.step for m in history] == [50, 100, 150, 200, 250, 300]
    assert parent.data.tags["git_commit"] and "dvc_data_hash" in parent.data.tags
    assert {"epochs", "members", "l2_mean", "data_hash"} <= set(parent.data.params)
    assert "val_rmse_w" in parent.data.metrics

    version = client.get_model_version_by_alias("controller-nylon", "candidate")
    assert str(version.version) == "1" and version.run_id == parent.info.run_id
    model = mlflow.pyfunc.load_model("models:/controller-nylon@candidate")
    val = read_dataset(tiny_trained / DATASET / "val.parquet")
    served = model.predict(pd.read_parquet(tiny_trained / DATASET / "val.parquet"))  # its rows, as they are
    mean, std = NumpyEnsemble.load(tiny_trained / "models/nylon/ensemble.npz").predict(val.inputs, val.context)
    np.testing.assert_allclose(served.power_w_mean, mean, atol=1e-9)
    np.testing.assert_allclose(served.power_w_std, std, atol=1e-9)
    assert model.metadata.get_input_schema() is not None


def test_training_is_deterministic_for_a_seed(tiny_trained: Path, tiny_params_dict: dict, workspace: Path) -> None:
    """The default steps are XLA-compiled (no op determinism to lean on): trained again, every weight is the same."""
    import shutil

    from pipeline.model.training import xla_steps

    assert xla_steps(parse_params(tiny_params_dict).train)  # what the pipeline runs on a CPU
    shutil.copytree(tiny_trained, workspace, dirs_exist_ok=True)
    from pipeline.stages.train import train

    train(parse_params(tiny_params_dict), ws(workspace), show_progress=False)
    with np.load(tiny_trained / "models/nylon/ensemble.npz") as a, \
            np.load(workspace / "models/nylon/ensemble.npz") as b:
        for key in a.files:
            np.testing.assert_array_equal(a[key], b[key])


_XLA_FIT = """
import sys
import numpy as np
from pipeline.config import TrainSection
from pipeline.model import training
from pipeline.model.ensemble import bootstrap_counts, build_ensemble, draw_l2, train_ensemble

cfg = TrainSection(seed=3, members=4, widths=[16, 8])
training.setup_tensorflow(cfg)
rng = np.random.default_rng(0)
x, y = rng.normal(size=(40, 12)), rng.normal(size=40)
model = build_ensemble(4, 12, cfg.widths, draw_l2(4, 1e-3, 1e-3, 0), x.mean(0), x.var(0), 0.0, 1.0, cfg.seed)
train_ensemble(model, x, y, bootstrap_counts(40, 4, range(4)), x, y, 300, None, 1e-2, 0.5, 100, 100, cfg.seed,
               jit_compile=training.xla_steps(cfg))
np.savez(sys.argv[1], *[np.asarray(w) for w in model.weights])
"""


def test_xla_training_is_bit_identical_across_processes(tmp_path: Path) -> None:
    """Two fresh interpreters, as two ``dvc repro`` runs are, compile and train the same model to the same bits."""
    import subprocess
    import sys

    outs = [tmp_path / f"run{i}.npz" for i in range(2)]
    procs = [subprocess.Popen([sys.executable, "-c", _XLA_FIT, str(out)], stderr=subprocess.PIPE) for out in outs]
    for proc in procs:
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err.decode()[-2000:]
    with np.load(outs[0]) as a, np.load(outs[1]) as b:
        assert len(a.files) == 2 * 3  # a kernel and a bias per dense layer (two hidden, one output)
        for key in a.files:
            np.testing.assert_array_equal(a[key], b[key])


def _versions() -> list[str]:
    return sorted(str(v.version) for v in mlflow.MlflowClient().search_model_versions("name='controller-nylon'"))


def _drop_column(path: Path) -> None:
    table = pq.read_table(path)
    pq.write_table(table.drop(["target_power_w"]), path)


def _nan_target(path: Path) -> None:
    table = pq.read_table(path).to_pandas()
    table.loc[0, "target_power_w"] = np.nan
    from pipeline.dataset import write_dataset

    write_dataset(path, table, 100)


def _few(path: Path) -> None:
    from pipeline.dataset import write_dataset

    write_dataset(path, pq.read_table(path).to_pandas().head(5), 100)


def _empty(path: Path) -> None:
    from pipeline.dataset import write_dataset

    write_dataset(path, pq.read_table(path).to_pandas().head(0), 100)


@pytest.mark.parametrize(("breaker", "which", "message"), [
    (_drop_column, "train", "missing columns ['target_power_w']"),
    (_nan_target, "train", "NaN or infinite values in 1 samples"),
    (_few, "train", "training samples for 20 members: fewer samples than members"),
    (_empty, "val", "the validation set is empty"),
])
def test_bad_datasets_stop_before_training(tiny_trained: Path, workspace: Path, breaker, which: str, message: str,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    import shutil

    shutil.copytree(tiny_trained, workspace, dirs_exist_ok=True)
    before_versions = _versions()
    before = (workspace / "models/nylon/ensemble.npz").read_bytes()
    breaker(workspace / DATASET / f"{which}.parquet")
    assert train_main(cli(workspace, "--quiet")) == 2
    assert message in capsys.readouterr().err
    assert (workspace / "models/nylon/ensemble.npz").read_bytes() == before
    assert _versions() == before_versions


def test_interrupted_training_leaves_model_and_registry_untouched(tiny_trained: Path, tiny_params_dict: dict,
                                                                 workspace: Path,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    import shutil

    import pipeline.model.ensemble as ensemble_module
    from pipeline.stages.train import train

    shutil.copytree(tiny_trained, workspace, dirs_exist_ok=True)
    before = {p.name: p.read_bytes() for p in (workspace / "models/nylon").iterdir()}
    versions = _versions()
    candidate = str(mlflow.MlflowClient().get_model_version_by_alias("controller-nylon", "candidate").version)

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(ensemble_module, "train_ensemble", interrupted)
    with pytest.raises(KeyboardInterrupt):
        train(parse_params(tiny_params_dict), ws(workspace), show_progress=False)
    assert {p.name: p.read_bytes() for p in (workspace / "models/nylon").iterdir()} == before
    assert _versions() == versions
    assert str(mlflow.MlflowClient().get_model_version_by_alias("controller-nylon", "candidate").version) == candidate
    assert not [p for p in (workspace / "models").iterdir() if p.name.startswith(".")]  # no half-written folder


def test_the_run_names_the_data_it_saw(tiny_trained: Path) -> None:
    """The parent run's inputs are the train and validation rows as MLflow datasets; the digest is DVC's hash when
    DVC recorded one (the fixture runs the stage outside DVC: 'unrecorded')."""
    client = mlflow.MlflowClient()
    version = client.get_model_version_by_alias("controller-nylon", "candidate")
    run = client.get_run(version.run_id)
    inputs = {d.dataset.name: d for d in run.inputs.dataset_inputs}
    assert {"nylon-train-train", "nylon-train-val"} <= set(inputs)
    train_input = inputs["nylon-train-train"]
    assert {t.key: t.value for t in train_input.tags}["mlflow.data.context"] == "training"
    assert json.loads(train_input.dataset.profile)["num_rows"] == len(
        read_dataset(tiny_trained / DATASET / "train.parquet"))


def _small_fit(tiny_pipeline: Path, tiny_params_dict: dict) -> tuple:
    """A 4-member, 30-epoch ensemble on the tiny profile's data, unstacked: (train section, fit, inner, val, Fitted)."""
    from pipeline.model import training

    cfg = parse_params(tiny_params_dict).train.model_copy(update={"members": 4, "widths": [8, 4], "stack": "none"})
    train_set, val_set = training.load_datasets(ws(tiny_pipeline).dataset)
    fit, inner = train_set.fold("fit"), train_set.fold("inner")
    training.setup_tensorflow(cfg)
    members = training.draw_members(cfg, fit, cfg.seed)
    fitted = training.fit(training.fresh_model(cfg, fit, members.l2, cfg.seed), fit, val_set, members.counts, cfg, 30,
                          0.01, "test", False, inner=inner)
    return cfg, fit, inner, val_set, fitted


def test_the_selection_moves_errors_are_the_score_they_add_up_to(tiny_pipeline: Path, tiny_params_dict: dict) -> None:
    """Each selection move's error (priced by train.sensitivity) travels with the fit, so that configurations are
    compared move by move (paired) on exactly what train chooses its stack weight on and finetune its candidate."""
    from pipeline.model import training

    cfg, fit, inner, _, fitted = _small_fit(tiny_pipeline, tiny_params_dict)
    errors = fitted.selection_errors_mm
    assert len(errors) == fitted.metrics["selection_moves"] >= len(inner) > 0 and (errors >= 0).all()
    np.testing.assert_allclose(np.sqrt(np.mean(errors**2)), fitted.metrics["selection_rmse_mm_priced"])
    # the powers they come from travel too (what benchmarks/bound_snap.py rescores), the inner moves first
    # … and which of them heat, so that each is priced on its own branch (its plant with train.sensitivity: forward)
    sens = training.sensitivity(cfg, fit)
    truth, heating = fitted.selection_target_w, fitted.selection_heating
    np.testing.assert_allclose(truth[:len(inner)], inner.targets)
    np.testing.assert_array_equal(heating[:len(inner)], training.heating_moves(inner.context))
    sent = np.clip(fitted.selection_power_w, 0.0, max(fit.targets.max(), inner.targets.max()))  # the runner's clamp
    assert sens.forward == (cfg.sensitivity == "forward")
    np.testing.assert_allclose(sens.errors_mm(sent, truth, heating), errors)


def test_one_training_assessed_with_another_stack_shrinks_the_same_members(tiny_pipeline: Path,
                                                                         tiny_params_dict: dict) -> None:
    """finetune stacks each training with every finetune.stack kind without training again: assessing the same
    trained members reproduces the fit exactly, and with a branch stack every member becomes w·member + (1 − w)·the
    curves' power, w one of the weights offered."""
    from pipeline.model import training

    cfg, _, _, val_set, fitted = _small_fit(tiny_pipeline, tiny_params_dict)
    assert fitted.trained is not None
    again = training.assess(fitted.trained, cfg)
    np.testing.assert_array_equal(again.members_val, fitted.members_val)
    np.testing.assert_array_equal(again.members_fit, fitted.members_fit)
    assert again.metrics == fitted.metrics
    stacked = training.assess(fitted.trained, cfg.model_copy(update={"stack": "branch"}))
    # the pooled weight, or one per direction (train.stack_by_direction), each of the weights offered
    w = StackWeight(stacked.arrays).on(val_set.context.di_mm, val_set.context.df_mm)[:, None]
    assert set(w.ravel()) <= set(cfg.stack_weights) and stacked.seconds == fitted.seconds
    curves = {k.replace("stack_", "prior_", 1): v for k, v in stacked.arrays.items()
              if k.startswith("stack_") and not k.startswith("stack_weight")}
    target = branch_power(curves, val_set.context.di_mm, val_set.context.df_mm)
    np.testing.assert_allclose(stacked.members_val, w * fitted.members_val + (1 - w) * target[:, None], atol=1e-12)
