"""The ensemble stacked with the gp baseline's Gaussian process (train.stack: gp): the bundle's numpy GP is the
baseline's, every member is shrunk toward it, and the weight is the one the selection moves score best."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from pipeline.model import stack
from pipeline.model.numpy_ensemble import NumpyEnsemble, StackedGP, move_state


def _moves(n: int = 40, seed: int = 0) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    p_from, p_to = rng.choice(np.arange(0, 4.4, 0.4), n), rng.choice(np.arange(0, 4.4, 0.4), n)
    di, df = 1.8 * p_from + rng.normal(0, 0.1, n), 1.8 * p_to
    return pd.DataFrame({"di_mm": di, "df_mm": df, "duration_s": rng.choice([20.0, 30.0, 40.0], n),
                         "tau_s": rng.uniform(8, 14, n), "delay_s": rng.uniform(0.5, 2.5, n),
                         "prev_direction": rng.choice(["heating", "cooling", "rest"], n),
                         "p_from_w": p_from, "target_power_w": p_to + 0.05 * (df - di)})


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

    def rmse(p: np.ndarray, t: np.ndarray) -> float:
        return float(np.sqrt(np.mean((p - t) ** 2)))

    # errors of equal size and opposite sign: the even blend is exact
    weight, table = stack.choose_weight(y + e, y - e, y, [0.25, 0.5, 0.75, 1.0], rmse)
    assert weight == 0.5 and table["0.5"] == pytest.approx(0.0, abs=1e-12)
    # a GP no better than noise around the networks' own perfect answer: the networks alone
    weight, table = stack.choose_weight(y, y + 3 * e, y, [0.25, 0.5, 0.75, 1.0], rmse)
    assert weight == 1.0 and table["1"] == 0.0
    assert stack.choose_weight(y[:0], y[:0], y[:0], [0.5], rmse) == (1.0, {})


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
