"""The ensemble stacked with a baseline (stack: gp, the gp baseline's Gaussian process; stack: branch, the branch
baseline's curves): the bundle's numpy GP is the baseline's, every member is shrunk toward the target, the selection
moves are new to the models that judge them, and the weight is the one they score best."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from pipeline.dataset import Dataset, pair_key
from pipeline.model import stack
from pipeline.model.numpy_ensemble import (
    NumpyEnsemble,
    StackedCurves,
    StackedGP,
    StackWeight,
    branch_curves,
    branch_power,
    move_state,
    stack_kind,
)


def _moves(n: int = 40, seed: int = 0) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    p_from, p_to = rng.choice(np.arange(0, 4.4, 0.4), n), rng.choice(np.arange(0, 4.4, 0.4), n)
    di, df = 1.8 * p_from + rng.normal(0, 0.1, n), 1.8 * p_to
    return pd.DataFrame({"di_mm": di, "df_mm": df, "duration_s": rng.choice([20.0, 30.0, 40.0], n),
                         "tau_s": rng.uniform(8, 14, n), "delay_s": rng.uniform(0.5, 2.5, n),
                         "prev_direction": rng.choice(["heating", "cooling", "rest"], n),
                         "p_from_w": p_from, "target_power_w": p_to + 0.05 * (df - di),
                         "direction": np.where(df > di, "heating", "cooling")})


def test_the_bundles_gp_is_the_gp_baseline() -> None:
    from pipeline.control.baselines import GPInverse
    from pipeline.runner import MoveRequest

    fit, new = _moves(40, 0), _moves(15, 1)
    gp = stack.fit_gp(fit, restarts=0)
    numpy_gp = StackedGP(stack.export(gp, 0.5))
    np.testing.assert_allclose(numpy_gp.mean(move_state(new, len(new))), gp.predict(move_state(new, len(new))),
                               atol=1e-9)
    baseline = GPInverse(restarts=0).fit(fit)
    row = new.iloc[3]
    request = MoveRequest(1, float(row.di_mm), float(row.df_mm), float(row.duration_s), float(row.duration_s),
                          str(row.prev_direction), np.zeros((0, 2)), (), float(row.tau_s), float(row.delay_s))
    assert baseline.power(request)[0] == pytest.approx(float(numpy_gp.mean(move_state(new.iloc[[3]], 1))[0]),
                                                       abs=1e-9)


def _linear_arrays(features: int, members: int = 3) -> dict[str, np.ndarray]:
    """Members that output a·Σx with a different slope each: a known spread."""
    return {"x_mean": np.zeros(features), "x_std": np.ones(features),
            "kernel_0": np.stack([np.full((features, 1), 0.1 * (m + 1)) for m in range(members)]),
            "bias_0": np.zeros((members, 1)), "y_scale": np.array(1.0), "y_offset": np.array(0.0),
            "std_scale": np.array(2.0)}


def test_a_stacked_ensemble_shrinks_every_member_toward_the_gp() -> None:
    fit, new = _moves(30, 2), _moves(6, 3)
    x = np.random.default_rng(4).normal(size=(len(new), 5))
    plain = NumpyEnsemble(_linear_arrays(5))
    gp_w = StackedGP(stack.export(stack.fit_gp(fit, restarts=0), 0.25)).mean(move_state(new, len(new)))
    stacked = NumpyEnsemble({**_linear_arrays(5), **stack.export(stack.fit_gp(fit, restarts=0), 0.25)})
    np.testing.assert_allclose(stacked.predict_members(x, new), 0.25 * plain.predict_members(x) + 0.75 * gp_w[:, None])
    mean, std = stacked.predict(x, new)
    np.testing.assert_allclose(std, 0.25 * plain.predict(x)[1])  # a shared term: the spread shrinks by w
    np.testing.assert_allclose(mean, 0.25 * plain.predict(x)[0] + 0.75 * gp_w)
    whole = NumpyEnsemble({**_linear_arrays(5), **stack.export(stack.fit_gp(fit, restarts=0), 1.0)})
    np.testing.assert_allclose(whole.predict_members(x, new), plain.predict_members(x))
    with pytest.raises(ValueError, match="stacked with a Gaussian process"):
        stacked.predict(x)


def test_the_weight_is_the_one_the_selection_moves_score_best() -> None:
    rng = np.random.default_rng(5)
    y, e = rng.normal(size=200), rng.normal(size=200)

    def rmse(p: np.ndarray, t: np.ndarray, heating: np.ndarray | None = None) -> float:
        return float(np.sqrt(np.mean((p - t) ** 2)))

    # errors of equal size and opposite sign: the even blend is exact
    weight, table = stack.choose_weight(y + e, y - e, y, [0.25, 0.5, 0.75, 1.0], rmse)
    assert weight == 0.5 and table["0.5"] == pytest.approx(0.0, abs=1e-12)
    # a GP no better than noise around the networks' own perfect answer: the networks alone
    weight, table = stack.choose_weight(y, y + 3 * e, y, [0.25, 0.5, 0.75, 1.0], rmse)
    assert weight == 1.0 and table["1"] == 0.0
    assert stack.choose_weight(y[:0], y[:0], y[:0], [0.5], rmse) == (1.0, {})


def test_the_weight_is_judged_on_the_clamped_power_the_runner_sends() -> None:
    """Moves at the supply's top level: networks that overshoot it are exact once clamped, so the clamped score
    (the training loss's metric with the runner's bounds) keeps them (w = 1), where the unclamped one would pull them
    halfway to a GP that undershoots as much."""
    from pipeline.config import TrainSection
    from pipeline.model.training import Sensitivity, loss_metric

    y, networks, gp = np.full(10, 4.0), np.full(10, 4.4), np.full(10, 3.6)
    cfg, flat = TrainSection().model_copy(update={"loss": "power"}), Sensitivity(np.array([0.0, 4.0]), np.ones(2))
    weights = [0.25, 0.5, 0.75, 1.0]
    weight, table = stack.choose_weight(networks, gp, y, weights, loss_metric(cfg, flat))
    assert weight == 0.5 and table["0.5"] == pytest.approx(0.0, abs=1e-12) and table["1"] == pytest.approx(0.4)
    weight, table = stack.choose_weight(networks, gp, y, weights, loss_metric(cfg, flat, (0.0, 4.0)))
    assert weight == 1.0 and table["1"] == 0.0 and table["0.25"] == pytest.approx(0.2)


def test_a_per_branch_sensitivity_prices_the_weight_on_each_moves_own_branch() -> None:
    """Networks exact on heating moves and 0.4 W off on cooling ones, the GP the other way round. Priced alike (one
    slope) the even blend is best; with heating moves worth 10 mm/W and cooling ones 1 mm/W (``train.sensitivity:
    branch``) the networks' own answer (w = 1) is, since the score reads each move's direction."""
    from pipeline.config import TrainSection
    from pipeline.model.training import Sensitivity, loss_metric

    heating = np.array([True] * 5 + [False] * 5)
    y = np.full(10, 2.0)
    networks, gp = np.where(heating, 2.0, 2.4), np.where(heating, 2.4, 2.0)
    weights = [0.25, 0.5, 0.75, 1.0]
    cfg = TrainSection()  # the displacement loss
    one = Sensitivity(np.array([0.0, 4.0]), np.ones(2))
    assert stack.choose_weight(networks, gp, y, weights, loss_metric(cfg, one), heating)[0] == 0.5
    branch = Sensitivity(one.power_w, one.slope_mm_per_w, heating=Sensitivity(one.power_w, np.full(2, 10.0)),
                         cooling=one)
    weight, table = stack.choose_weight(networks, gp, y, weights, loss_metric(cfg, branch), heating)
    assert weight == 1.0 and table["1"] == pytest.approx(np.sqrt(0.4 ** 2 / 2), abs=1e-6)
    # without the directions the same metric falls back to the pooled slope
    assert stack.choose_weight(networks, gp, y, weights, loss_metric(cfg, branch))[0] == 0.5

def test_cross_fitting_never_predicts_a_pair_from_itself() -> None:
    """A row's cross-fitted power does not move when its own pair's labels do: no GP that predicts it saw them."""
    from pipeline.dataset import pair_key

    moves = _moves(60, 6)
    moves["target_power_w"] = (moves.df_mm / 1.8).round(1)  # the pair's power, as a recording labels its rows
    groups = pair_key(moves).to_numpy()
    assert len(np.unique(groups)) < len(moves)  # pairs of several rows, as the bootstrap resamples them
    crossed = stack.cross_fitted(moves, groups, restarts=0, folds=5)
    assert np.isfinite(crossed).all()
    pair = groups == pd.Series(groups).value_counts().index[0]  # the pair with most rows
    shifted = moves.assign(target_power_w=moves.target_power_w + np.where(pair, 3.0, 0.0))
    again = stack.cross_fitted(shifted, groups, restarts=0, folds=5)
    np.testing.assert_allclose(again[pair], crossed[pair], atol=1e-9)  # its own labels never reached it …
    assert np.abs(again[~pair] - crossed[~pair]).max() > 1e-3  # … while the other rows' GPs learned them
    assert np.isnan(stack.cross_fitted(moves, np.zeros(len(moves)), restarts=0)).all()  # one group: nothing to cross


def test_a_gp_target_is_fitted_once_for_the_same_moves_and_anew_for_others(monkeypatch: pytest.MonkeyPatch) -> None:
    """The finetune stage stacks every candidate with a GP on the same fit rows: the second ask reuses the first fit
    (the same numbers a new fit makes), and a change in any row's power, the groups or the seed fits again."""
    moves = _moves(30, 8)
    groups = pair_key(moves).to_numpy()
    fits: list[int] = []
    real_fit = stack.fit_gp
    monkeypatch.setattr(stack, "fit_gp", lambda ctx, *a, **k: fits.append(len(ctx)) or real_fit(ctx, *a, **k))
    monkeypatch.setattr(stack, "_GP_TARGETS", {})
    first = stack.gp_target(moves, groups, 0, 3)
    made = len(fits)
    assert made == 1 + min(10, len(np.unique(groups)))  # the GP and its cross-fits
    again = stack.gp_target(moves.copy(), groups.copy(), 0, 3)
    assert len(fits) == made  # reused
    np.testing.assert_array_equal(again.cross_fitted, first.cross_fitted)
    for key, value in first.export(0.5).items():
        np.testing.assert_array_equal(again.export(0.5)[key], value)
    again.cross_fitted[:] = 0.0  # a caller's edit stays its own
    assert np.isfinite(stack.gp_target(moves, groups, 0, 3).cross_fitted).all()
    stack._GP_TARGETS.clear()
    fresh = stack.gp_target(moves, groups, 0, 3)  # the reused target is what a new fit makes, bit for bit
    np.testing.assert_array_equal(fresh.cross_fitted, first.cross_fitted)
    np.testing.assert_array_equal(fresh.on(moves), first.on(moves))
    fits.clear()
    stack.gp_target(moves.assign(target_power_w=moves.target_power_w + np.eye(len(moves))[0] * 0.1), groups, 0, 3)
    stack.gp_target(moves, groups, 0, 4)
    stack.gp_target(moves, None, 0, 3)
    assert fits.count(len(moves)) == 3  # each of them a new GP on every row


def test_a_stacked_gp_refuses_a_move_it_cannot_place() -> None:
    """A NaN in the state would pass every comparison downstream; the GP says which field is missing instead."""
    fit = _moves(30, 7)
    model = StackedGP(stack.export(stack.fit_gp(fit, restarts=0), 0.5))
    row = fit.iloc[[0]].assign(delay_s=np.nan)
    np.testing.assert_allclose(model.mean(move_state(row, 1)),  # no dead time reads as none, as the baseline's
                               model.mean(move_state(row.assign(delay_s=0.0), 1)))
    assert move_state(row.assign(prev_direction=pd.array([pd.NA], dtype="string")), 1)[0, 4:6].tolist() == [0, 0]
    with pytest.raises(ValueError, match="planned end"):
        move_state(row.assign(tau_s=np.nan), 1)
    with pytest.raises(ValueError, match="duration_s"):
        move_state(fit.iloc[[0]].assign(duration_s=np.inf), 1)


def test_the_weights_keep_the_networks_in_the_controller() -> None:
    from pipeline.config import ConfigError, parse_params, profile

    with pytest.raises(ConfigError, match="stack_weights"):
        parse_params({**profile("tiny"), "train": {**profile("tiny")["train"], "stack_weights": [0.0, 0.5]}})
    for section in ("train", "finetune"):  # a kind that does not exist is named, not read as none
        with pytest.raises(ConfigError, match="stack"):
            parse_params({**profile("tiny"), section: {**profile("tiny")[section], "stack": "ridge"}})


def test_a_branch_stack_shrinks_toward_the_curves_and_scales_a_residuals_correction() -> None:
    fit, new = _moves(30, 8), _moves(6, 9)
    curves = branch_curves(fit.direction, fit.target_power_w, fit.df_mm)
    x = np.random.default_rng(10).normal(size=(len(new), 5))
    plain = NumpyEnsemble(_linear_arrays(5)).predict_members(x)
    target = branch_power(curves, new.di_mm, new.df_mm)
    arrays = {**_linear_arrays(5), **stack.export_curves(curves, 0.25)}
    stacked = NumpyEnsemble(arrays)
    assert stack_kind(arrays) == "branch" and isinstance(stacked.stack, StackedCurves)
    np.testing.assert_allclose(stacked.predict_members(x, new), 0.25 * plain + 0.75 * target[:, None])
    # a residual on the same curves: prior + w·correction, the correction (the networks' output) scaled down
    residual = NumpyEnsemble({**_linear_arrays(5), **curves, **stack.export_curves(curves, 0.5)})
    np.testing.assert_allclose(residual.predict_members(x, new), target[:, None] + 0.5 * plain)
    with pytest.raises(ValueError, match="stacked with the branch-aware curves"):
        stacked.predict(x)


def _dataset(moves: pd.DataFrame) -> Dataset:
    return Dataset(np.zeros((len(moves), 2, 2)), moves.target_power_w.to_numpy(float), moves.reset_index(drop=True))


def test_the_branch_targets_cross_fitting_leaves_each_pair_out() -> None:
    moves = _moves(60, 11)
    moves["target_power_w"] = (moves.df_mm / 1.8).round(1)
    groups = pair_key(moves).to_numpy()
    target = stack.branch_target(_dataset(moves), groups)
    assert np.isfinite(target.cross_fitted).all()
    np.testing.assert_allclose(target.on(moves), branch_power(branch_curves(moves.direction, moves.target_power_w,
                                                                            moves.df_mm), moves.di_mm, moves.df_mm))
    pair = groups == pd.Series(groups).value_counts().index[0]
    shifted = moves.assign(target_power_w=moves.target_power_w - np.where(pair, 0.3, 0.0))
    again = stack.branch_target(_dataset(shifted), groups).cross_fitted
    np.testing.assert_allclose(again[pair], target.cross_fitted[pair])  # its own labels never reached it …
    assert np.abs(again[~pair] - target.cross_fitted[~pair]).max() > 1e-3  # … the other rows' curves hold them
    assert np.isnan(stack.branch_target(_dataset(moves), None).cross_fitted).all()  # no groups: nothing crossed


def test_the_selection_moves_are_the_inner_ones_and_those_three_members_left_out() -> None:
    from pipeline.config import TrainSection
    from pipeline.model.training import selection_moves

    fit, inner = _dataset(_moves(5, 12)), _dataset(_moves(2, 13))
    members_fit = np.arange(20.0).reshape(5, 4)
    counts = np.array([[0, 0, 0, 1], [1, 1, 1, 1], [0, 0, 0, 0], [0, 0, 1, 2], [0, 1, 0, 0]])
    members_inner = np.array([[1.0, 3.0, 1.0, 3.0], [0.0, 0.0, 0.0, 4.0]])
    rows, mean, truth = selection_moves(TrainSection(bootstrap="pair"), members_inner, inner, members_fit, fit, counts)
    assert rows.tolist() == [-1, -1, 0, 2, 4]
    np.testing.assert_allclose(mean, [2.0, 1.0, 1.0, 9.5, (16 + 18 + 19) / 3])  # row 3: only two left it out
    np.testing.assert_allclose(truth, np.concatenate([inner.targets, fit.targets[[0, 2, 4]]]))
    rows, _, _ = selection_moves(TrainSection(bootstrap="row"), members_inner, inner, members_fit, fit, counts)
    assert rows.tolist() == [-1, -1]  # a row bootstrap's out-of-bag moves share pairs with the bag: not new


def test_a_pair_that_holds_a_directions_every_move_is_not_judged_by_the_other_directions_curve() -> None:
    moves = _moves(40, 14)
    moves["target_power_w"] = (moves.df_mm / 1.8).round(1)
    cooling = np.flatnonzero(moves.direction == "cooling")
    moves.loc[cooling, ["p_from_w", "target_power_w"]] = [4.0, 0.4]  # one cooling pair holds every cooling move
    moves.loc[cooling, "df_mm"] = 0.72
    groups = pair_key(moves).to_numpy()
    crossed = stack.branch_target(_dataset(moves), groups).cross_fitted
    assert np.isnan(crossed[cooling]).all() and np.isfinite(np.delete(crossed, cooling)).all()


def test_a_residuals_fit_rows_are_judged_with_a_prior_that_never_saw_their_pair() -> None:
    from pipeline.config import TrainSection
    from pipeline.model.training import judged_offsets, prior_curves, prior_offsets

    moves = _moves(60, 15)
    moves["target_power_w"] = (moves.df_mm / 1.8).round(1)
    data = _dataset(moves)
    own = prior_offsets(prior_curves("branch", data), data)
    judged = judged_offsets(TrainSection(prior="branch", bootstrap="pair"), data, own)
    np.testing.assert_allclose(judged, stack.branch_target(data, pair_key(moves).to_numpy()).cross_fitted)
    assert np.abs(judged - own).max() > 1e-3  # the in-sample curves, which saw each row's label, differ
    for cfg in (TrainSection(prior="none"), TrainSection(prior="branch", bootstrap="row")):
        np.testing.assert_array_equal(judged_offsets(cfg, data, own), own)


def test_a_weight_per_direction_shrinks_heating_and_cooling_moves_apart() -> None:
    """train.stack_by_direction's bundle: heating moves (target above start) take stack_weight_heating, cooling moves
    stack_weight_cooling, for the GP and the curves alike; without them every move takes stack_weight."""
    from pipeline.model.numpy_ensemble import request_move
    from pipeline.runner import MoveRequest

    fit, new = _moves(30, 20), _moves(8, 21)
    heating = (new.df_mm > new.di_mm).to_numpy()
    assert heating.any() and (~heating).any()
    x = np.random.default_rng(22).normal(size=(len(new), 5))
    plain = NumpyEnsemble(_linear_arrays(5)).predict_members(x)
    per_direction = {"stack_weight_heating": np.array(1.0), "stack_weight_cooling": np.array(0.25)}
    gp_arrays = stack.export(stack.fit_gp(fit, restarts=0), 0.5)
    curves = branch_curves(fit.direction, fit.target_power_w, fit.df_mm)
    for target_arrays, target in ((gp_arrays, StackedGP(gp_arrays).mean(move_state(new, len(new)))),
                                  (stack.export_curves(curves, 0.5), branch_power(curves, new.di_mm, new.df_mm))):
        stacked = NumpyEnsemble({**_linear_arrays(5), **target_arrays, **per_direction}).predict_members(x, new)
        np.testing.assert_allclose(stacked[heating], plain[heating])
        np.testing.assert_allclose(stacked[~heating], 0.25 * plain[~heating] + 0.75 * target[~heating, None])
        pooled = NumpyEnsemble({**_linear_arrays(5), **target_arrays}).predict_members(x, new)
        np.testing.assert_allclose(pooled, 0.5 * plain + 0.5 * target[:, None])
        # the runner's move request reads the same weight as the dataset's row (heating and cooling alike)
        ensemble = NumpyEnsemble({**_linear_arrays(5), **target_arrays, **per_direction})
        for i in (int(np.argmax(heating)), int(np.argmax(~heating))):
            row = new.iloc[i]
            request = MoveRequest(1, float(row.di_mm), float(row.df_mm), float(row.duration_s), float(row.duration_s),
                                  str(row.prev_direction), np.zeros((0, 2)), (), float(row.tau_s), float(row.delay_s))
            np.testing.assert_allclose(ensemble.predict_members(x[[i]], request_move(request)), stacked[[i]])


def _selection_case(n: int, monkeypatch: pytest.MonkeyPatch) -> tuple:
    """Out-of-bag networks exact on heating moves and 0.5 W off on cooling ones, a target the other way round."""
    moves = _moves(n, 23)
    moves["target_power_w"] = np.linspace(1.0, 3.0, n)
    heating = (moves.df_mm > moves.di_mm).to_numpy()
    y = moves.target_power_w.to_numpy()
    off = np.where(np.arange(n) % 2, 0.5, -0.5)
    networks, crossed = y + np.where(heating, 0.0, off), y + np.where(heating, off, 0.0)
    target = stack.Target(lambda w: {"stack_weight": np.asarray(w)}, lambda ctx: np.zeros(len(ctx)), crossed)
    monkeypatch.setattr(stack, "branch_target", lambda train, groups: target)
    members = 4
    return _dataset(moves), np.repeat(networks[:, None], members, axis=1), np.zeros((n, members)), heating


def test_each_direction_chooses_its_weight_on_its_own_selection_moves(monkeypatch: pytest.MonkeyPatch) -> None:
    from pipeline.config import TrainSection
    from pipeline.model.training import MIN_DIRECTION_MOVES, Sensitivity, stack_members

    train, members_fit, counts, heating = _selection_case(80, monkeypatch)
    assert min(heating.sum(), (~heating).sum()) >= MIN_DIRECTION_MOVES
    empty = train.rows(np.zeros(len(train), dtype=bool))
    flat = Sensitivity(np.array([0.0, 4.0]), np.ones(2))
    cfg = TrainSection(stack="branch", loss="power", bootstrap="pair")
    pooled = stack_members(cfg, train, empty, train, members_fit, None, counts, flat)
    assert StackWeight(pooled.arrays).by_direction is None and "stack_weight_heating" not in pooled.arrays
    np.testing.assert_allclose(pooled.on(train.context), pooled.weight)
    split = stack_members(cfg.model_copy(update={"stack_by_direction": True}), train, empty, train, members_fit, None,
                          counts, flat)
    # the networks where they are right, the target …
    assert StackWeight(split.arrays).by_direction == {"heating": 1.0, "cooling": 0.25}
    assert split.weight == pooled.weight  # … and the pooled choice still reported beside them
    assert float(split.arrays["stack_weight_heating"]) == 1.0 and float(split.arrays["stack_weight_cooling"]) == 0.25
    np.testing.assert_allclose(split.on(train.context), np.where(heating, 1.0, 0.25))
    assert split.metrics["stack_selection_moves_heating"] == heating.sum()


def test_a_direction_with_too_few_selection_moves_keeps_the_pooled_weight(monkeypatch: pytest.MonkeyPatch) -> None:
    from pipeline.config import TrainSection
    from pipeline.model.training import MIN_DIRECTION_MOVES, Sensitivity, stack_members

    train, members_fit, counts, heating = _selection_case(24, monkeypatch)
    small = "heating" if heating.sum() < (~heating).sum() else "cooling"
    assert min(heating.sum(), (~heating).sum()) < MIN_DIRECTION_MOVES
    empty = train.rows(np.zeros(len(train), dtype=bool))
    cfg = TrainSection(stack="branch", loss="power", bootstrap="pair", stack_by_direction=True)
    split = stack_members(cfg, train, empty, train, members_fit, None, counts, Sensitivity(np.array([0.0, 4.0]),
                                                                                           np.ones(2)))
    by_direction = StackWeight(split.arrays).by_direction
    assert by_direction is not None and by_direction[small] == split.weight
    assert split.metrics[f"stack_selection_moves_{small}"] < MIN_DIRECTION_MOVES


def test_a_refitted_target_is_fitted_on_the_fit_and_inner_rows_after_the_same_choice() -> None:
    """stack_refit: the weight is chosen as without it (on targets that never saw the selection moves), then the
    bundle's GP and the validation's shrinkage are the GP of the fit and inner rows together, the gp baseline's data."""
    from pipeline.config import TrainSection
    from pipeline.model.training import Sensitivity, stack_members

    fit, inner, val = (_dataset(_moves(n, seed)) for n, seed in ((40, 0), (15, 1), (12, 2)))
    rng = np.random.default_rng(5)
    members_fit = fit.targets[:, None] + rng.normal(0, 0.3, (len(fit), 6))
    members_inner = inner.targets[:, None] + rng.normal(0, 0.3, (len(inner), 6))
    counts = np.where(rng.random((len(fit), 6)) < 0.4, 0.0, 1.0)
    flat = Sensitivity(np.array([0.0, 4.0]), np.ones(2))
    cfg = TrainSection(stack="gp", loss="power", bootstrap="pair", stack_restarts=0)
    kept, refitted = (stack_members(cfg.model_copy(update={"stack_refit": refit}), fit, inner, val, members_fit,
                                    members_inner, counts, flat) for refit in (False, True))
    assert refitted.weight == kept.weight and refitted.metrics == kept.metrics
    np.testing.assert_array_equal(refitted.inner_w, kept.inner_w)  # the selection's and calibration's targets …
    np.testing.assert_array_equal(refitted.fit_w, kept.fit_w)
    assert len(kept.arrays["stack_x"]) == len(fit) and len(refitted.arrays["stack_x"]) == len(fit) + len(inner)
    everything = stack.fit_gp(pd.concat([fit.context, inner.context], ignore_index=True), 0, cfg.seed)
    np.testing.assert_allclose(refitted.val_w, everything.predict(move_state(val.context, len(val))), atol=1e-9)
    np.testing.assert_allclose(StackedGP(refitted.arrays).mean(move_state(val.context, len(val))), refitted.val_w,
                               atol=1e-9)  # … and the bundle's GP is the one the validation was shrunk toward


def test_refitted_branch_curves_are_the_curves_of_the_fit_and_inner_rows() -> None:
    from pipeline.config import TrainSection
    from pipeline.model.training import Sensitivity, stack_members

    moves = _moves(60, 11)
    moves["target_power_w"] = (moves.df_mm / 1.8).round(1)
    fit, inner, val = _dataset(moves.iloc[:45]), _dataset(moves.iloc[45:]), _dataset(_moves(10, 3))
    members_fit = np.repeat(fit.targets[:, None], 4, axis=1) + 0.1
    members_inner = np.repeat(inner.targets[:, None], 4, axis=1) - 0.1
    cfg = TrainSection(stack="branch", loss="power", bootstrap="pair", stack_refit=True)
    refitted = stack_members(cfg, fit, inner, val, members_fit, members_inner, np.ones((45, 4)),
                             Sensitivity(np.array([0.0, 4.0]), np.ones(2)))
    both = pd.concat([fit.context, inner.context], ignore_index=True)
    curves = branch_curves(both.direction, both.target_power_w, both.df_mm)
    for key, value in curves.items():
        np.testing.assert_allclose(refitted.arrays[key.replace("prior_", "stack_", 1)], value)
    np.testing.assert_allclose(refitted.val_w, branch_power(curves, val.context.di_mm, val.context.df_mm))
