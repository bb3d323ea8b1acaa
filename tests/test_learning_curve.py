"""The learning curve's stacked ensembles: each curve point trained inside one vectorized model equals the same
point trained alone; its members see only their subset."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from pipeline.dataset import Dataset
from pipeline.model.learning_curve import (
    CurvePoint,
    choose_by_fraction,
    compose,
    paired_by_fraction,
    selection_scores,
    stack,
    subset_mask,
    tile_members,
)


def _dataset(n: int = 30, points: int = 6, seed: int = 0) -> Dataset:
    rng = np.random.default_rng(seed)
    t = np.tile(np.linspace(0, 10, points), (n, 1))
    p = rng.uniform(0, 4, n)
    d = (1 - np.exp(-t / 3.0)) * p[:, None] + 0.05 * rng.normal(size=(n, points))
    context = pd.DataFrame({"sample_id": [f"s{i}" for i in range(n)],
                            "direction": np.where(np.arange(n) % 2, "heating", "cooling"),
                            "fold": np.where(np.arange(n) % 5 == 0, "inner", "fit"), "df_mm": d[:, -1]})
    return Dataset(np.stack([t, d], -1), p, context)


def test_each_point_sees_only_its_subset() -> None:
    data = _dataset()
    points = [CurvePoint(0.3, 1), CurvePoint(1.0, 2)]
    st = stack(data, points, 3, seed=0)
    is_fit = (data.context.fold == "fit").to_numpy()
    for k, point in enumerate(points):
        mask = subset_mask(data, point.fraction, point.seed)
        counts, inner = st.counts[:, st.columns(k)], st.inner_weights[:, st.columns(k)]
        assert (counts[~mask[is_fit]] == 0).all() and (inner[~mask[~is_fit]] == 0).all()
        assert (counts.sum(axis=0) == mask[is_fit].sum()).all()  # a bootstrap resample of the subset's fit rows
        assert (inner[mask[~is_fit]] == 1).all()
    assert subset_mask(data, 1.0, 5).all()


def test_a_points_members_resample_whole_pairs_when_told() -> None:
    data = _dataset()
    units = np.array([f"pair{i // 3}" for i in range(len(data))])
    points = [CurvePoint(0.6, 1), CurvePoint(1.0, 2)]
    st = stack(data, points, 4, seed=0, units=units)
    is_fit = (data.context.fold == "fit").to_numpy()
    fit_units = units[is_fit]
    for k, point in enumerate(points):
        mask = subset_mask(data, point.fraction, point.seed)[is_fit]
        counts = st.counts[:, st.columns(k)]
        assert (counts[~mask] == 0).all()
        np.testing.assert_allclose(counts.sum(axis=0), mask.sum())
        for u in np.unique(fit_units[mask]):
            rows = counts[mask & (fit_units == u)]
            assert (rows == rows[0]).all()  # the subset's rows of a pair are drawn together
    np.testing.assert_array_equal(stack(data, points, 4, seed=0).counts, stack(data, points, 4, seed=0).counts)


def test_the_stacked_curve_matches_separately_trained_ensembles() -> None:
    from pipeline.model.ensemble import build_ensemble, ensemble_from_arrays, export_arrays, train_ensemble

    data = _dataset()
    fit, inner = data.fold("fit"), data.fold("inner")
    x, xi = fit.inputs.reshape(len(fit), -1), inner.inputs.reshape(len(inner), -1)
    source = export_arrays(build_ensemble(2, x.shape[1], (8, 4), np.full(2, 1e-3), x.mean(0), x.var(0) + 1e-9,
                                          float(fit.targets.mean()), float(fit.targets.std()), 3))
    points = [CurvePoint(0.4, 1), CurvePoint(1.0, 2)]
    st = stack(data, points, 2, seed=0)
    l2 = np.array([1e-3, 2e-3])

    def trained(arrays: dict, counts: np.ndarray, weights: np.ndarray, members_l2: np.ndarray) -> np.ndarray:
        model = ensemble_from_arrays(arrays, members_l2, seed=0)
        train_ensemble(model, x, fit.targets, counts, x, fit.targets, 40, None, 0.01, 0.5, 1000, 10, 0,
                       jit_compile=False, inner=(xi, inner.targets, weights))
        return np.asarray(model(x.astype("float32"), training=False))

    together = trained(tile_members(source, 2, 2), st.counts, st.inner_weights, np.tile(l2, 2))
    for k in range(2):
        alone = trained(source, st.counts[:, st.columns(k)], st.inner_weights[:, st.columns(k)], l2)
        np.testing.assert_allclose(together[:, st.columns(k)], alone, atol=2e-5)


def test_options_that_learn_different_quantities_train_as_one_model_as_each_would_alone() -> None:
    """Two options on one stack, one learning the power and one its correction to a prior (each its own output
    scaling and targets), joined into one model: each option's members match the option trained alone, and taking
    them back out gives its arrays, its one output scaling included."""
    from pipeline.model.ensemble import build_ensemble, ensemble_from_arrays, export_arrays, train_ensemble
    from pipeline.model.numpy_ensemble import NumpyEnsemble, join_members, take_members

    data = _dataset()
    fit, inner = data.fold("fit"), data.fold("inner")
    x, xi = fit.inputs.reshape(len(fit), -1), inner.inputs.reshape(len(inner), -1)
    st = stack(data, [CurvePoint(0.5, 1), CurvePoint(1.0, 2)], 2, seed=0)
    prior_fit, prior_inner = 0.8 * fit.targets + 0.3, 0.8 * inner.targets + 0.3  # a prior close to the power
    targets = {"power": (fit.targets, inner.targets), "correction": (fit.targets - prior_fit,
                                                                     inner.targets - prior_inner)}
    l2 = np.full(4, 1e-3)
    starts = {}
    for seed, (name, (y, _)) in enumerate(targets.items()):
        starts[name] = export_arrays(build_ensemble(4, x.shape[1], (8, 4), l2, x.mean(0), x.var(0) + 1e-9,
                                                    float(y.mean()), float(y.std()), seed))
    assert float(starts["power"]["y_scale"]) > 3 * float(starts["correction"]["y_scale"])

    def trained(arrays: dict, y: np.ndarray, y_inner: np.ndarray, counts: np.ndarray, weights: np.ndarray,
                members_l2: np.ndarray) -> dict:
        model = ensemble_from_arrays(arrays, members_l2, seed=0)
        train_ensemble(model, x, y, counts, x, y, 40, None, 0.01, 0.5, 1000, 10, 0, jit_compile=False,
                       inner=(xi, y_inner, weights))
        return export_arrays(model)

    joined = join_members(list(starts.values()))
    assert joined["y_scale"].shape == (8,)
    together = trained(joined, np.column_stack([np.repeat(y[:, None], 4, axis=1) for y, _ in targets.values()]),
                       np.column_stack([np.repeat(yi[:, None], 4, axis=1) for _, yi in targets.values()]),
                       np.tile(st.counts, (1, 2)), np.tile(st.inner_weights, (1, 2)), np.tile(l2, 2))
    for j, (name, (y, y_inner)) in enumerate(targets.items()):
        part = take_members(together, slice(4 * j, 4 * (j + 1)))
        assert part["y_scale"].ndim == 0 and float(part["y_scale"]) == pytest.approx(float(y.std()), rel=1e-6)
        alone = trained(starts[name], y, y_inner, st.counts, st.inner_weights, l2)
        np.testing.assert_allclose(NumpyEnsemble(part).predict_members(x), NumpyEnsemble(alone).predict_members(x),
                                   atol=2e-5 * float(y.std()) + 1e-6)


def _transitions(n: int, fold: np.ndarray | str, seed: int) -> Dataset:
    """Transitions between power levels with what the stage reads of them: the direction, the start and the end
    (for the branch prior), the pair (for the pair bootstrap) and the fold."""
    rng = np.random.default_rng(seed)
    p_from, p_to = rng.choice([0.0, 1.0, 2.0, 3.0], n), rng.choice([0.5, 1.5, 2.5, 3.5], n)
    di, df = 1.8 * p_from, 1.8 * p_to + 0.05 * rng.normal(size=n)
    t = np.tile(np.linspace(0, 10, 6), (n, 1))
    d = df[:, None] + (di - df)[:, None] * np.exp(-t / 3.0)
    context = pd.DataFrame({"sample_id": [f"s{seed}-{i}" for i in range(n)],
                            "direction": np.where(df > di, "heating", "cooling"), "fold": fold, "di_mm": di,
                            "df_mm": df, "p_from_w": p_from, "target_power_w": p_to})
    return Dataset(np.stack([t, d], -1), p_to, context)


def test_a_strategys_priors_trained_together_match_each_trained_alone() -> None:
    """The stage's own path (finetune.train_together): both priors of a strategy in one model, each member with its
    own L2, the branch prior's members learning the correction on their point's own curves, for L2-SP and for a
    frozen body, XLA-compiled as the stage runs; every option's members, inner and judged fit-row powers and arrays
    are those it gets trained alone."""
    from pipeline.config import TrainSection
    from pipeline.dataset import pair_key
    from pipeline.model import training
    from pipeline.model.ensemble import build_ensemble, export_arrays
    from pipeline.stages.finetune import point_curves, point_offsets, rescaled, train_together

    train_set = _transitions(48, np.where(np.arange(48) % 4 == 0, "inner", "fit"), 0)
    val_set = _transitions(12, "val", 1)
    points, m = [CurvePoint(0.5, 1), CurvePoint(1.0, 2)], 2
    st = stack(train_set, points, m, seed=0, units=pair_key(train_set.context).to_numpy())
    fit = train_set.fold("fit")
    cfg = TrainSection(members=len(points) * m, epochs=40, log_every=10, widths=[8, 4], loss="power",
                       sensitivity="pooled", calibration_coverage=0.0, learning_rate=0.01)
    x = fit.matrix(cfg.inputs)
    source = export_arrays(build_ensemble(len(points) * m, x.shape[1], (8, 4), np.full(4, 1e-3), x.mean(0),
                                          x.var(0) + 1e-9, float(fit.targets.mean()), float(fit.targets.std()), 3))
    offsets = {p: point_offsets(p, train_set, val_set, point_curves(p, train_set, points), m)
               for p in ("none", "branch")}
    branch = offsets["branch"]
    assert branch is not None
    starts = {"none": ("none", source),
              "branch": ("branch", rescaled(source, training.network_targets(fit, branch[0])))}
    assert float(starts["branch"][1]["y_scale"]) != pytest.approx(float(source["y_scale"]), rel=0.05)
    l2 = np.array([1e-3, 3e-3, 2e-4, 1e-2])
    for kind in ("l2sp", "frozen"):
        together = train_together(train_set, val_set, st, kind, starts, offsets, l2, cfg, 40, 0.01, 1, kind)
        for key, start in starts.items():
            alone = train_together(train_set, val_set, st, kind, {key: start}, offsets, l2, cfg, 40, 0.01, 1, key)[key]
            joint = together[key]
            for got, want in ((joint.members_val, alone.members_val), (joint.members_inner, alone.members_inner),
                              (joint.judged_fit, alone.judged_fit)):
                np.testing.assert_allclose(got, want, atol=2e-5)
            for name in ("y_scale", "y_offset", "kernel_0", "bias_2"):
                np.testing.assert_allclose(joint.arrays[name], alone.arrays[name], atol=2e-5)
            assert joint.arrays["y_scale"].ndim == 0


def test_only_ensembles_of_one_standardization_and_shape_are_joined() -> None:
    from pipeline.model.ensemble import build_ensemble, export_arrays
    from pipeline.model.numpy_ensemble import join_members, take_members

    x = np.random.default_rng(0).normal(size=(10, 3))
    one = export_arrays(build_ensemble(2, 3, (4,), np.full(2, 1e-3), x.mean(0), x.var(0), 1.0, 2.0, 0))
    same_scale = join_members([one, one])
    assert same_scale["y_scale"].ndim == 0 and same_scale["kernel_0"].shape == (4, 3, 4)
    np.testing.assert_array_equal(take_members(same_scale, slice(2, 4))["kernel_1"], one["kernel_1"])
    other = export_arrays(build_ensemble(2, 3, (4,), np.full(2, 1e-3), x.mean(0) + 1.0, x.var(0), 1.0, 2.0, 0))
    with pytest.raises(ValueError, match="standardized differently"):
        join_members([one, other])
    wider = export_arrays(build_ensemble(2, 3, (5,), np.full(2, 1e-3), x.mean(0), x.var(0), 1.0, 2.0, 0))
    with pytest.raises(ValueError, match="layer widths"):
        join_members([one, wider])


def test_each_fraction_keeps_the_strategy_its_own_inner_moves_score_best() -> None:
    """Two strategies trained on the same stack: 'frozen' exact at the small fraction, 'l2sp' at the full one. Each
    fraction is scored on its points' own inner moves alone, chooses its winner, and the composed arm takes every
    point's members (validation powers and weights) from its fraction's winner."""
    data = _dataset(40)
    points = [CurvePoint(0.3, 1), CurvePoint(0.3, 2), CurvePoint(1.0, 1)]
    st = stack(data, points, 2, seed=0)
    inner_targets = data.fold("inner").targets
    small = np.zeros(st.counts.shape[1], bool)
    small[:4] = True  # the 0.3 points' members
    frozen = np.where(small, 0.0, 0.5)[None, :] + inner_targets[:, None]  # exact where small, 0.5 W off elsewhere
    l2sp = np.where(small, 0.2, 0.0)[None, :] + inner_targets[:, None]
    # a row outside a point's subset carries no weight there: a wild value on it must not count
    outside = st.inner_weights == 0
    frozen[outside], l2sp[outside] = 99.0, 99.0

    def rmse(p: np.ndarray, t: np.ndarray, heating: np.ndarray | None = None) -> float:
        return float(np.sqrt(np.mean((p - t) ** 2)))

    scores, moves = selection_scores(st, {"l2sp": l2sp, "frozen": frozen}, inner_targets, rmse)
    assert moves == {0.3: int((st.inner_weights[:, 0] > 0).sum() + (st.inner_weights[:, 2] > 0).sum()),
                     1.0: len(inner_targets)}
    assert scores[0.3] == {"l2sp": pytest.approx(0.2), "frozen": pytest.approx(0.0)}
    assert scores[1.0] == {"l2sp": pytest.approx(0.0), "frozen": pytest.approx(0.5)}
    chosen = choose_by_fraction(scores, "l2sp")
    assert chosen == {0.3: "frozen", 1.0: "l2sp"}
    assert choose_by_fraction({0.3: {"l2sp": float("nan"), "frozen": float("nan")}}, "frozen") == {0.3: "frozen"}

    val = {"l2sp": np.full((5, 6), 1.0), "frozen": np.full((5, 6), 2.0)}
    arrays = {k: {"kernel_0": np.full((6, 3, 2), v), "x_mean": np.zeros(3)}
              for k, v in (("l2sp", 1.0), ("frozen", 2.0))}
    composed_val, composed = compose(st, chosen, val, arrays)
    np.testing.assert_array_equal(composed_val[0], [2, 2, 2, 2, 1, 1])
    np.testing.assert_array_equal(composed["kernel_0"][:, 0, 0], [2, 2, 2, 2, 1, 1])
    np.testing.assert_array_equal(arrays["l2sp"]["kernel_0"], 1.0)  # the inputs are left as they were


def test_a_fraction_is_also_scored_on_the_fit_moves_its_members_left_out() -> None:
    """With the fit rows' powers, a fraction's score pools its points' inner moves with every fit row of a point's
    subset that one of its members left out, that row predicted by the mean of those members only: a member that
    trained on the row, or a row outside the point's subset, must not count (both get a wild value here)."""
    data = _dataset(60)
    points = [CurvePoint(0.5, 1), CurvePoint(0.5, 2), CurvePoint(1.0, 1)]
    st = stack(data, points, 2, seed=3)
    inner_targets, fit_targets = data.fold("inner").targets, data.fold("fit").targets
    inner = {"a": np.repeat(inner_targets[:, None], 6, axis=1) + 0.1}  # 0.1 W off on every inner move
    judging = (st.counts == 0) & np.repeat(st.fit_subsets, 2, axis=1)  # (fit rows, members): left out, in subset
    fit = {"a": np.where(judging, fit_targets[:, None] + 0.3, 99.0)}  # 0.3 W off where a member judges the row
    def rms(p: np.ndarray, t: np.ndarray, heating: np.ndarray | None = None) -> float:
        return float(np.sqrt(np.mean((p - t) ** 2)))

    scores, moves = selection_scores(st, inner, inner_targets, rms, fit, fit_targets)
    for fraction, ks in ((0.5, [0, 1]), (1.0, [2])):
        n_inner = sum(int((st.inner_weights[:, 2 * k] > 0).sum()) for k in ks)
        n_out = sum(int(judging[:, 2 * k:2 * k + 2].any(axis=1).sum()) for k in ks)
        assert n_out > 0 and moves[fraction] == n_inner + n_out
        expected = np.sqrt((n_inner * 0.1 ** 2 + n_out * 0.3 ** 2) / (n_inner + n_out))
        assert scores[fraction]["a"] == pytest.approx(expected)
    # without the fit rows' powers the score is the inner moves' alone, as before
    alone, _ = selection_scores(st, inner, inner_targets, rms)
    assert alone[1.0]["a"] == pytest.approx(0.1)
    # with every row's direction the score gets the scored moves' own, in their order (a per-branch dD/dP): here
    # heating moves, every inner one, count double
    def doubled(p: np.ndarray, t: np.ndarray, heating: np.ndarray | None = None) -> float:
        assert heating is not None
        return float(np.sqrt(np.mean((np.where(heating, 2.0, 1.0) * (p - t)) ** 2)))

    priced, _ = selection_scores(st, inner, inner_targets, doubled, fit, fit_targets,
                                 np.ones(len(inner_targets), bool), np.zeros(len(fit_targets), bool))
    for fraction, ks in ((0.5, [0, 1]), (1.0, [2])):
        n_inner = sum(int((st.inner_weights[:, 2 * k] > 0).sum()) for k in ks)
        n_out = moves[fraction] - n_inner
        expected = np.sqrt((n_inner * 0.2 ** 2 + n_out * 0.3 ** 2) / (n_inner + n_out))
        assert priced[fraction]["a"] == pytest.approx(expected)


def test_the_paired_gap_is_positive_when_fine_tuning_is_better() -> None:
    rng = np.random.default_rng(1)
    targets = rng.normal(size=200)
    data = _dataset()
    points = [CurvePoint(0.5, 1), CurvePoint(0.5, 2)]
    st = stack(data, points, 2, seed=0)
    fine = targets[:, None] + 0.1 * rng.normal(size=(200, 4))
    scratch = targets[:, None] + 0.3 * rng.normal(size=(200, 4))
    (row,) = paired_by_fraction(fine, scratch, targets, st, st, 0.95, 999, seed=0)
    assert row["fraction"] == 0.5 and row["seeds"] == 2
    assert 0 < row["ci_w"][0] < row["scratch_minus_finetune_w"] < row["ci_w"][1]


def test_a_saved_point_predicts_what_its_members_predicted_in_the_stack(tmp_path) -> None:
    """A curve point's ensemble, cut out of the stack with its own subset's prior, gives the stack's columns for it
    plus that prior: what the evaluate stage runs on the bench is what the curve trained."""
    from pipeline.model.ensemble import build_ensemble, export_arrays
    from pipeline.model.learning_curve import load_points, point_arrays, save_points
    from pipeline.model.numpy_ensemble import NumpyEnsemble, branch_curves, branch_power

    data = _dataset()
    data.context["di_mm"] = 0.0
    x = data.inputs.reshape(len(data), -1)
    points = [CurvePoint(0.5, 1), CurvePoint(1.0, 2)]
    st = stack(data, points, 2, seed=0)
    stacked = export_arrays(build_ensemble(4, x.shape[1], (8, 4), np.full(4, 1e-3), x.mean(0), x.var(0) + 1e-9,
                                           0.0, 1.0, 3))
    curves = [branch_curves(["heating", "cooling"] * 2, [1.0, 1.0, 3.0, 3.0], [0.5 + k, 0.4 + k, 2.0 + k, 1.8 + k])
              for k in range(2)]
    (tmp_path / "curve").mkdir()
    index = save_points(tmp_path / "curve", {"finetune": (st, [point_arrays(stacked, k, 2, curves[k])
                                                               for k in range(2)])})
    loaded = load_points(tmp_path)
    assert [e["name"] for e in loaded] == [e["name"] for e in index] == ["finetune:0.5:1", "finetune:1:2"]
    raw = NumpyEnsemble(stacked).predict_members(x)
    for k, entry in enumerate(loaded):
        alone = NumpyEnsemble(entry["arrays"]).predict_members(x, {"di_mm": data.context.di_mm.to_numpy(),
                                                                   "df_mm": data.context.df_mm.to_numpy()})
        prior = branch_power(curves[k], data.context.di_mm.to_numpy(), data.context.df_mm.to_numpy())
        np.testing.assert_allclose(alone, raw[:, st.columns(k)] + prior[:, None], atol=1e-5)


def test_an_arm_without_an_ensemble_for_every_point_is_refused_and_the_saved_curve_kept(tmp_path) -> None:
    """The stage writes the curve through an atomic folder: an arm whose ensembles do not match its points is a
    clear error, and the curve saved before stays whole."""
    from pipeline.io import atomic_dir
    from pipeline.model.learning_curve import load_points, save_points

    data = _dataset()
    st = stack(data, [CurvePoint(0.5, 1), CurvePoint(1.0, 2)], 2, seed=0)
    ensemble = {"kernel_0": np.ones((2, 3, 1)), "bias_0": np.zeros((2, 1, 1))}
    with atomic_dir(tmp_path / "curve") as folder:
        save_points(folder, {"finetune": (st, [ensemble, ensemble])})
    before = {p.name: p.read_bytes() for p in (tmp_path / "curve").iterdir()}
    with pytest.raises(ValueError, match="the scratch arm has 1 ensembles for 2 points"), \
            atomic_dir(tmp_path / "curve") as folder:
        save_points(folder, {"finetune": (st, [ensemble, ensemble]), "scratch": (st, [ensemble])})
    assert {p.name: p.read_bytes() for p in (tmp_path / "curve").iterdir()} == before
    assert [e["name"] for e in load_points(tmp_path)] == ["finetune:0.5:1", "finetune:1:2"]
    assert [p.name for p in tmp_path.iterdir()] == ["curve"]  # no half-written folder left beside it


def test_the_curve_on_the_bench_pairs_each_fraction_and_the_transfer_goal() -> None:
    from pipeline.model.learning_curve import bench_points

    rng = np.random.default_rng(2)
    base = rng.uniform(0.1, 0.3, 60)  # the targets' difficulty, shared: the comparison is paired
    index, errors = [], {}
    for arm, extra in (("finetune", 0.0), ("scratch", 0.05)):
        for fraction in (0.25, 1.0):
            for seed in (7, 8):
                name = f"{arm}:{fraction:g}:{seed}"
                index.append({"name": name, "arm": arm, "fraction": fraction, "seed": seed})
                errors[name] = base + extra * (1.5 - fraction) + 0.005 * rng.normal(size=60)
    out = bench_points(errors, index, 0.95, 999, fraction=0.25)
    for row in out["paired"]:  # from scratch is worse at both fractions, by 0.05 × (1.5 − fraction) mm
        assert row["seeds"] == 2 and row["targets"] == 60 and row["ci_mm"][0] > 0
    assert [r["fraction"] for r in out["paired"]] == [0.25, 1.0]
    versus = out["finetune_fraction_vs_scratch_all"]  # 25 % fine-tuned vs 100 % from scratch: scratch worse
    assert versus["fraction"] == 0.25 and versus["ci_mm"][0] > 0
    for point in out["points"]["scratch"]:
        assert point["bench_rmse_mm_ci"][0] <= point["bench_rmse_mm"] <= point["bench_rmse_mm_ci"][1]


def test_a_curve_points_fit_rows_are_judged_with_its_curves_fitted_without_their_pair() -> None:
    """A residual curve point's prior saw every row of its subset; the out-of-bag judgement of a row takes the
    point's curves fitted on its subset with the row's pair left out, and leaves rows outside the subset alone."""
    from pipeline.dataset import pair_key
    from pipeline.model.stack import branch_left_out
    from pipeline.stages.finetune import point_judged_offsets

    data = _dataset(60, seed=4)
    data.context["di_mm"] = np.roll(data.context["df_mm"].to_numpy(), 1)
    data.context["p_from_w"] = np.roll(data.targets, 1).round(1)
    data.context["target_power_w"] = data.targets.round(1)
    points = [CurvePoint(0.5, 1), CurvePoint(1.0, 1)]
    st = stack(data, points, 2, seed=0)
    fit_all = data.fold("fit")
    own = np.random.default_rng(0).normal(size=st.counts.shape)  # stand-in for each point's in-sample offsets
    judged = point_judged_offsets("branch", data, st, own)
    assert judged is not None
    for k in range(len(points)):
        inside = st.fit_subsets[:, k]
        sub = fit_all.rows(inside)
        crossed = branch_left_out(sub, pair_key(sub.context).to_numpy())
        expected = np.where(np.isfinite(crossed)[:, None], crossed[:, None], own[inside][:, st.columns(k)])
        np.testing.assert_allclose(judged[inside][:, st.columns(k)], expected)
        np.testing.assert_array_equal(judged[~inside][:, st.columns(k)], own[~inside][:, st.columns(k)])
        assert np.isfinite(crossed).any()
    assert point_judged_offsets("none", data, st, None) is None
