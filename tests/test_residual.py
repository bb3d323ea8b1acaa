"""Residual learning (#15.3, ``train.prior: branch``): the network predicts the correction to the branch-aware
baseline's power. The prior is the baseline itself (one definition), a residual ensemble adds its correction to it
wherever it is evaluated (training, the registered model, the runner), transfer scales the correction and fits the
prior anew, and a stack of residual curve points trains each point as if alone."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import ws

from pipeline.control.baselines import BranchInverse
from pipeline.dataset import read_dataset
from pipeline.model.numpy_ensemble import NumpyEnsemble, branch_curves, branch_power, prior_of
from pipeline.runner import Bundle, EnsemblePower, MoveRequest, Setpoint, format_plan, make_plan


def _context() -> pd.DataFrame:
    """Heating moves end at 0/1/3 mm for 0/1/2 W, cooling ones at 0.5/2/3.5 mm (two rows at 1 W average)."""
    return pd.DataFrame({"direction": ["heating"] * 3 + ["cooling"] * 4,
                         "target_power_w": [0.0, 1.0, 2.0, 0.0, 1.0, 1.0, 2.0],
                         "df_mm": [0.0, 1.0, 3.0, 0.5, 1.5, 2.5, 3.5]})


def _request(di: float, df: float) -> MoveRequest:
    return MoveRequest(1, di, df, 10.0, 10.0, "rest", np.zeros((2, 2)))


def test_the_prior_is_the_branch_baseline_with_a_known_answer() -> None:
    ctx = _context()
    curves = branch_curves(ctx.direction, ctx.target_power_w, ctx.df_mm)
    np.testing.assert_array_equal(curves["prior_cooling_d"], [0.5, 2.0, 3.5])  # the two 1 W rows averaged
    # heating to 2 mm: halfway between 1 mm (1 W) and 3 mm (2 W); cooling to 2 mm: exactly the 1 W level
    np.testing.assert_allclose(branch_power(curves, [0.0, 3.0], [2.0, 2.0]), [1.5, 1.0])
    baseline = BranchInverse().fit(ctx)
    for di, df in ((0.0, 2.0), (3.0, 2.0), (0.0, 9.0), (3.2, -1.0)):
        assert baseline.power(_request(di, df))[0] == pytest.approx(float(branch_power(curves, di, df)[0]))
    with pytest.raises(ValueError, match="no cooling"):
        branch_curves(["heating"], [1.0], [1.0])


def _arrays(features: int = 4, offset: float = 0.1) -> dict[str, np.ndarray]:
    """A two-member ensemble whose network outputs ``offset`` and 3·``offset`` whatever the input."""
    return {"x_mean": np.zeros(features), "x_std": np.ones(features), "kernel_0": np.zeros((2, features, 1)),
            "bias_0": np.array([[1.0], [3.0]]), "y_scale": np.array(offset), "y_offset": np.array(0.0)}


def test_a_residual_ensemble_adds_its_correction_to_the_prior() -> None:
    ctx = _context()
    arrays = _arrays() | branch_curves(ctx.direction, ctx.target_power_w, ctx.df_mm)
    ensemble = NumpyEnsemble(arrays, dtype=np.float64)
    assert ensemble.prior == prior_of(arrays) == "branch"
    moves = {"di_mm": [0.0, 3.0], "df_mm": [2.0, 2.0]}
    np.testing.assert_allclose(ensemble.predict_members(np.zeros((2, 4)), moves), [[1.6, 1.8], [1.1, 1.3]])
    mean, _ = ensemble.predict(np.zeros((2, 4)), moves)
    np.testing.assert_allclose(mean, [1.7, 1.2])
    with pytest.raises(ValueError, match="di_mm and df_mm"):
        ensemble.predict_members(np.zeros((2, 4)))
    plain = NumpyEnsemble(_arrays(), dtype=np.float64)  # no prior: the moves are not needed, nor read
    np.testing.assert_allclose(plain.predict_members(np.zeros((1, 4))), [[0.1, 0.3]])


def test_transfer_scales_the_correction_and_drops_the_source_prior() -> None:
    from pipeline.model.transfer import MaterialScale, transfer_scaling

    ctx = _context()
    arrays = _arrays(2) | {"y_offset": np.array(0.05)} | branch_curves(ctx.direction, ctx.target_power_w, ctx.df_mm)
    source, target = MaterialScale((0.0, 8.0), 40.0, (0.0, 4.0)), MaterialScale((0.0, 4.0), 10.0, (0.06, 0.26))
    warm = transfer_scaling(arrays, source, target, ["s", "mm"])
    assert prior_of(warm) == "none"  # the target's own prior is fitted on its data when the model trains
    ratio = 0.2 / 4.0
    network = NumpyEnsemble(warm, dtype=np.float64).predict_members(np.zeros((1, 2)))
    np.testing.assert_allclose(network, [[ratio * 0.15, ratio * 0.35]])  # a difference of powers: no offset added


def test_a_stack_of_residual_points_trains_each_as_if_alone() -> None:
    """Per-member targets (each curve point corrects its own prior) give every member what it gets alone."""
    from pipeline.model.ensemble import build_ensemble, ensemble_from_arrays, export_arrays, train_ensemble

    rng = np.random.default_rng(0)
    x = rng.normal(size=(24, 3))
    y = x @ np.array([0.5, -0.2, 0.1]) + 1.0
    offsets = np.stack([0.3 * x[:, 0], np.full(24, 0.5)], axis=1)  # two points' priors, one member each
    source = export_arrays(build_ensemble(1, 3, (6,), np.full(1, 1e-3), x.mean(0), x.var(0), 0.0, 1.0, 3))
    counts = rng.integers(0, 3, size=(24, 2)).astype(float)

    def trained(arrays: dict, targets: np.ndarray, member_counts: np.ndarray, l2: np.ndarray) -> np.ndarray:
        model = ensemble_from_arrays(arrays, l2, seed=0)
        train_ensemble(model, x, targets, member_counts, x, targets, 30, None, 0.01, 0.5, 1000, 10, 0,
                       jit_compile=False)
        return np.asarray(model(x.astype("float32"), training=False))

    from pipeline.model.learning_curve import tile_members

    together = trained(tile_members(source, 1, 2), y[:, None] - offsets, counts, np.full(2, 1e-3))
    for k in range(2):
        alone = trained(source, y - offsets[:, k], counts[:, k:k + 1], np.full(1, 1e-3))
        np.testing.assert_allclose(together[:, k:k + 1], alone, atol=2e-5)


@pytest.fixture(scope="module")
def residual(tmp_path_factory: pytest.TempPathFactory, tiny_pipeline: Path, tiny_params_dict: dict) -> Path:
    """The tiny pipeline trained as a residual ensemble on the branch prior."""
    import shutil

    from pipeline.config import deep_merge, parse_params
    from pipeline.stages.train import train

    root = tmp_path_factory.mktemp("residual")
    shutil.copytree(tiny_pipeline, root, dirs_exist_ok=True)
    params = parse_params(deep_merge(tiny_params_dict, {"train": {"prior": "branch", "epochs": 100, "members": 4,
                                                                  "registry": {"name": "residual-{material}"}}}))
    train(params, ws(root), show_progress=False)
    return root


def test_a_residual_model_is_served_as_it_was_trained(residual: Path) -> None:
    import json

    import mlflow

    from pipeline.model import training
    from pipeline.model.artifact import ControllerArtifact

    controller = ControllerArtifact.load(ws(residual).model)
    assert controller.ensemble.prior == "branch"
    train_set = read_dataset(ws(residual).dataset / "train.parquet")
    val = read_dataset(ws(residual).dataset / "val.parquet")
    # the prior is fitted on the rows the network learned from, the fit fold, not on the inner set that judges it
    expected = training.prior_curves("branch", train_set.fold("fit"))
    for key, value in expected.items():
        np.testing.assert_allclose(controller.arrays[key], value)
    mean, std = controller.ensemble.predict(val.matrix(["paper"]), val.context)
    metrics = json.loads((residual / "metrics/nylon/train.json").read_text())
    # σ is calibrated on the inner moves and the fit moves' out-of-bag scores, where they hold a 95 % point
    moves = metrics["calibration_moves"]
    assert moves > len(train_set.fold("inner"))  # the pair bootstrap's out-of-bag rows join the inner set's
    assert metrics["std_calibrated"] == float(moves >= training.calibration_rows(0.95))
    assert (metrics["std_scale"] == 1.0) == (moves < training.calibration_rows(0.95))
    assert metrics["val_rmse_w"] == pytest.approx(float(np.sqrt(np.mean((mean - val.targets) ** 2))), rel=1e-5)
    # the registered model serves the dataset's rows as they are, and the runner plans the same powers
    model = mlflow.pyfunc.load_model(f"models:/residual-nylon/{controller.metadata['registered_version']}")
    served = model.predict(pd.read_parquet(ws(residual).dataset / "val.parquet"))
    np.testing.assert_allclose(served.power_w_mean, mean, atol=1e-9)
    np.testing.assert_allclose(served.power_w_std, std, atol=1e-9)
    manifest = {"max_power_w": 9.0, "max_std_w": 9.0, "registered_model": "residual-nylon",
                "registered_version": controller.metadata["registered_version"], "material": "nylon"}
    bundle = Bundle(ws(residual).model, manifest, controller.ensemble,
                    controller.tau, controller.envelope)
    row = val.context.iloc[0]
    step = make_plan(bundle, [Setpoint(float(row.df_mm), float(row.duration_s))], float(row.di_mm),
                     previous=str(row.prev_direction), strict=False)[0]
    prior = float(branch_power(controller.arrays, row.di_mm, row.df_mm)[0])
    assert step.request is not None
    network = controller.ensemble.predict_members(step.request.trajectory.reshape(1, -1),
                                                  EnsemblePower.move(step.request))
    assert step.power_mean_w == pytest.approx(float(network.mean()), abs=1e-9)
    assert step.power_mean_w != pytest.approx(prior, abs=1e-6)  # the correction is not nothing
    assert "branch-aware baseline's" in format_plan(bundle, [step])  # the dry run says what the power is



def test_every_curve_point_corrects_the_prior_of_its_own_subset() -> None:
    from pipeline.dataset import Dataset
    from pipeline.model import training
    from pipeline.model.learning_curve import CurvePoint, subset_mask
    from pipeline.stages.finetune import point_curves, point_offsets

    rng = np.random.default_rng(2)
    n = 40
    p = rng.choice([0.0, 1.0, 2.0, 3.0], n)
    di = rng.uniform(0, 3, n)
    df = p * 1.5 + rng.normal(0, 0.1, n)
    context = pd.DataFrame({"sample_id": [f"s{i}" for i in range(n)], "di_mm": di, "df_mm": df,
                            "direction": np.where(df > di, "heating", "cooling"), "target_power_w": p,
                            "fold": np.where(np.arange(n) % 4 == 0, "inner", "fit")})
    data = Dataset(np.zeros((n, 2, 2)), p, context)
    val = data.rows(np.arange(n) < 10)
    points = [CurvePoint(0.5, 1), CurvePoint(1.0, 2)]
    assert point_offsets("none", data, val, point_curves("none", data, points), 3) is None
    offsets = point_offsets("branch", data, val, point_curves("branch", data, points), 3)
    assert offsets is not None
    fit_off, val_off, inner_off = offsets
    assert fit_off.shape == (int((context.fold == "fit").sum()), 6) and val_off.shape == (10, 6)
    for k, point in enumerate(points):
        own = training.prior_curves("branch", data.rows(subset_mask(data, point.fraction, point.seed)).fold("fit"))
        for m in range(3):  # every member of the point: its subset's prior, on every row
            np.testing.assert_array_equal(val_off[:, 3 * k + m], training.prior_offsets(own, val))
            np.testing.assert_array_equal(inner_off[:, 3 * k + m], training.prior_offsets(own, data.fold("inner")))
    assert not np.array_equal(val_off[:, 0], val_off[:, 3])  # half the data draws other curves than all of it


def test_a_power_network_warm_start_is_renormalized_to_learn_the_correction() -> None:
    from pipeline.dataset import Dataset
    from pipeline.model import training
    from pipeline.stages.finetune import warm_for_prior

    ctx = _context().assign(di_mm=[0.0, 0.0, 0.0, 4.0, 4.0, 4.0, 4.0], sample_id=[f"s{i}" for i in range(7)])
    data = Dataset(np.zeros((7, 2, 2)), ctx.target_power_w.to_numpy(float), ctx)
    warm = _arrays() | {"y_offset": np.array(1.0), "y_scale": np.array(2.0)}
    assert warm_for_prior(warm, "none", "none", data) is warm  # the same quantity: the transferred scaling stands
    residual = warm_for_prior(warm, "none", "branch", data)
    y = training.network_targets(data, training.prior_offsets(training.prior_curves("branch", data), data))
    assert float(residual["y_offset"]) == pytest.approx(float(y.mean()))
    assert float(residual["y_scale"]) == pytest.approx(float(y.std()))
    np.testing.assert_array_equal(residual["kernel_0"], warm["kernel_0"])  # the weights are the source's


def test_a_subset_of_one_direction_gets_that_curve_for_both() -> None:
    from pipeline.dataset import Dataset
    from pipeline.model import training

    ctx = _context().iloc[:3].reset_index(drop=True)  # heating moves only
    data = Dataset(np.zeros((3, 2, 2)), ctx.target_power_w.to_numpy(float), ctx)
    curves = training.prior_curves("branch", data)
    np.testing.assert_array_equal(curves["prior_cooling_d"], curves["prior_heating_d"])
    np.testing.assert_array_equal(curves["prior_heating_d"], [0.0, 1.0, 3.0])
