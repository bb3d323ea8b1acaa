"""The vectorized ensemble: equivalent to members trained alone, no leaks, exact numpy twin; the τ-model."""

from __future__ import annotations

import keras
import numpy as np
import pandas as pd
import pytest
import tensorflow as tf

from pipeline.model.ensemble import (
    bootstrap_counts,
    bootstrap_mse,
    build_ensemble,
    draw_l2,
    export_arrays,
    train_ensemble,
)
from pipeline.model.numpy_ensemble import NumpyEnsemble, plan, tau_predict
from pipeline.model.tau_model import TauModel

WIDTHS = (16, 8, 8)


def toy_data(n: int = 40, features: int = 12, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, features))
    y = np.tanh(x[:, 0]) + 0.5 * x[:, 1] ** 2 + 0.05 * rng.normal(size=n)
    return x, y


def build(members: int, x: np.ndarray, y: np.ndarray, l2: np.ndarray, seed: int = 3):
    keras.utils.set_random_seed(seed)
    return build_ensemble(members, x.shape[1], WIDTHS, l2, x.mean(0), x.var(0), float(y.mean()), float(y.std()), seed)


def test_one_member_trained_alone_matches_its_slice_of_the_stack() -> None:
    """Member k of a 4-member stack against a plain Keras Dense network with k's initial weights, its bootstrap
    counts as sample weights, its L2 weight, and the same Adam schedule, trained separately with model.fit.

    The stack measures the squared error in units of its output scale (the targets' std), so the plain network's
    sample weights carry the same 1/std² for the same objective."""
    x, y = toy_data()
    members, k, epochs = 4, 2, 60
    l2 = np.array([1e-4, 3e-4, 2e-3, 5e-5])
    counts = bootstrap_counts(len(x), members, [11, 12, 13, 14])
    stack = build(members, x, y, l2)
    initial = [w.numpy().copy() for w in stack.weights]

    alone = keras.Sequential([keras.Input((x.shape[1],)),
                              keras.layers.Normalization(mean=x.mean(0), variance=x.var(0))]
                             + [keras.layers.Dense(w, activation="relu",
                                                   kernel_regularizer=keras.regularizers.L2(l2[k]))
                                for w in WIDTHS]
                             + [keras.layers.Dense(1, kernel_regularizer=keras.regularizers.L2(l2[k])),
                                keras.layers.Rescaling(scale=float(y.std()), offset=float(y.mean()))])
    dense_stack = [lay for lay in stack.layers if lay.__class__.__name__ == "EnsembleDense"]
    dense_alone = [lay for lay in alone.layers if isinstance(lay, keras.layers.Dense)]
    for s, a in zip(dense_stack, dense_alone):
        a.kernel.assign(s.kernel.numpy()[k])
        a.bias.assign(s.bias.numpy()[k, 0])

    train_ensemble(stack, x, y, counts, x, y, epochs, None, 0.01, 0.5, 20, log_every=epochs, seed=0,
                   jit_compile=False)
    schedule = keras.optimizers.schedules.ExponentialDecay(0.01, 20, 0.5)
    alone.compile(optimizer=keras.optimizers.Adam(schedule), loss="mse")
    alone.fit(x.astype("float32"), y.astype("float32"), sample_weight=(counts[:, k] / y.std() ** 2).astype("float32"),
              batch_size=len(x), epochs=epochs, shuffle=False, verbose=0)

    moved = max(np.abs(s.kernel.numpy()[k] - initial[i]).max()
                for i, s in zip(range(0, 2 * len(dense_stack), 2), dense_stack))
    assert moved > 1e-2  # training really changed the weights
    for s, a in zip(dense_stack, dense_alone):
        np.testing.assert_allclose(s.kernel.numpy()[k], a.kernel.numpy(), atol=2e-5, rtol=1e-4)
        np.testing.assert_allclose(s.bias.numpy()[k, 0], a.bias.numpy(), atol=2e-5, rtol=1e-4)
    np.testing.assert_allclose(np.asarray(stack(x))[:, k], np.asarray(alone(x))[:, 0], atol=1e-4)


def test_no_gradient_leaks_between_members() -> None:
    x, y = toy_data()
    stack = build(3, x, y, np.zeros(3))
    kernels = [lay.kernel for lay in stack.layers if lay.__class__.__name__ == "EnsembleDense"]
    with tf.GradientTape() as tape:
        out = stack(x.astype("float32"))[:, 1]  # member 1 alone
        loss = tf.reduce_sum(out**2)
    for grad in tape.gradient(loss, kernels):
        g = grad.numpy()
        assert np.abs(g[1]).sum() > 0
        assert np.all(g[0] == 0) and np.all(g[2] == 0)
    # and the loss is a plain sum of per-member losses
    counts = bootstrap_counts(len(x), 3, [1, 2, 3])
    packed = np.column_stack([y, counts]).astype("float32")
    pred = np.asarray(stack(x.astype("float32")))
    total = float(np.mean(bootstrap_mse(packed, pred)))
    per_member = [np.mean(counts[:, m] * (pred[:, m] - y) ** 2) for m in range(3)]
    assert total == pytest.approx(sum(per_member), rel=1e-5)


def test_numpy_forward_pass_equals_the_keras_model() -> None:
    x, y = toy_data()
    stack = build(5, x, y, np.full(5, 1e-4))
    train_ensemble(stack, x, y, bootstrap_counts(len(x), 5, range(5)), x, y, 20, None, 0.01, 0.5, 10, 10, 0,
                   jit_compile=False)
    numpy_twin = NumpyEnsemble(export_arrays(stack))
    np.testing.assert_allclose(numpy_twin.predict_members(x), np.asarray(stack(x.astype("float32"))), atol=1e-5)
    with pytest.raises(ValueError, match="takes 12 features per move, got 20"):
        numpy_twin.predict_members(np.zeros((2, 20)))


def test_l2_weights_are_non_negative_and_bootstrap_counts_resample() -> None:
    l2 = draw_l2(2000, 1e-4, 1e-4, seed=1)
    assert (l2 >= 0).all() and 1.2e-4 < l2.mean() < 1.5e-4  # the normal conditioned on ≥ 0 has mean ≈ 1.29e-4
    counts = bootstrap_counts(50, 20, range(20))
    assert (counts.sum(axis=0) == 50).all()
    assert 0.25 < (counts == 0).mean() < 0.47  # ≈ 1/e of the samples are left out of each resample
    assert not np.array_equal(counts[:, 0], counts[:, 1])


def test_a_pair_bootstrap_resamples_whole_pairs() -> None:
    """Every row of a pair carries its pair's count (a member that leaves a move out saw none of its pair), each
    member's counts sum to the rows' number, about 1/e of the pairs are left out, and rows without groups are
    drawn exactly as before (the row bootstrap's counts are unchanged)."""
    groups = np.repeat([f"p{i}" for i in range(40)], [3, 1, 2, 3] * 10)
    counts = bootstrap_counts(len(groups), 30, range(30), groups)
    for g in np.unique(groups):
        rows = counts[groups == g]
        assert (rows == rows[0]).all()
    np.testing.assert_allclose(counts.sum(axis=0), len(groups))
    left_out = np.array([[(counts[groups == g, m] == 0).all() for g in np.unique(groups)] for m in range(30)])
    assert 0.28 < left_out.mean() < 0.46
    rows = bootstrap_counts(50, 3, [4, 5, 6])
    for m, seed in enumerate([4, 5, 6]):
        np.testing.assert_array_equal(rows[:, m], np.bincount(np.random.default_rng(seed).integers(0, 50, 50),
                                                              minlength=50))


def test_tau_model_learns_a_known_relation_and_exports_exactly() -> None:
    rng = np.random.default_rng(0)
    di, df = rng.uniform(0, 8, 300), rng.uniform(0, 8, 300)
    heating = df > di
    tau = np.exp(2.0 + 0.05 * df + 0.1 * heating)
    delay = 1.0 + 0.1 * np.abs(df - di)
    previous = rng.choice(["heating", "cooling", "rest"], 300)
    delay = delay + 0.8 * (heating != (previous == "heating"))  # a reversal lags longer
    frame = pd.DataFrame({"di_mm": di, "df_mm": df, "prev_direction": previous,
                          "tau_s": tau * np.exp(rng.normal(0, 0.02, 300)), "delay_s": delay + rng.normal(0, 0.02, 300)})
    model = TauModel().fit(frame, max_delay_s=5.0)
    scores = model.evaluate(frame)
    assert scores["tau_median_relative_error"] < 0.05 and scores["delay_mae_s"] < 0.1
    spec = model.to_dict()
    pred_tau, pred_delay = tau_predict(spec, di, df, previous)
    np.testing.assert_allclose(pred_tau, model.predict(di, df, previous)[0])
    np.testing.assert_allclose(pred_delay, model.predict(di, df, previous)[1])
    with pytest.raises(ValueError, match="previous move must be one of"):
        tau_predict(spec, 1.0, 2.0, "sideways")
    trajectory = plan(1.0, 5.0, 30.0, 100, 8.0, 1.5)
    assert trajectory.shape == (100, 2) and trajectory[0, 1] == 1.0 and trajectory[-1, 1] == pytest.approx(
        5.0 - 4.0 * np.exp(-28.5 / 8.0))
    with pytest.raises(ValueError, match="at least 6"):
        TauModel().fit(frame.head(3), 5.0)


def test_l2sp_pulls_toward_the_source_weights_and_a_frozen_body_stays() -> None:
    """The same data and weights: with L2 toward zero the kernels shrink, with L2-SP they stay near where they
    started; a frozen body is bit-identical after training while its head moves."""
    from pipeline.model.ensemble import MemberL2SP, anchor_to_current, ensemble_from_arrays, export_arrays, freeze_body

    rng = np.random.default_rng(3)
    x, y = rng.normal(size=(40, 6)), rng.normal(size=40)
    center = rng.normal(size=(2, 6, 4))
    kernel = center + 0.5
    penalty = MemberL2SP([0.1, 0.3], center)(kernel.astype("float32"))
    assert float(penalty) == pytest.approx((0.1 + 0.3) * 24 * 0.25, rel=1e-5)
    assert float(MemberL2SP([0.1, 0.3], center)(center.astype("float32"))) == 0.0

    source = export_arrays(build(2, x, y, np.full(2, 0.0)))
    moved = {}
    for name in ("l2", "l2sp", "frozen"):
        model = ensemble_from_arrays(source, np.full(2, 0.5), seed=0)
        if name == "l2sp":
            anchor_to_current(model)
        if name == "frozen":
            freeze_body(model, 1)
        counts = np.ones((len(x), 2))
        train_ensemble(model, x, y, counts, x, y, 200, None, 0.01, 0.5, 1000, 100, 0, jit_compile=False)
        after = export_arrays(model)
        last = len(WIDTHS)  # the output layer's kernel
        moved[name] = [float(np.linalg.norm(after[f"kernel_{i}"] - source[f"kernel_{i}"])) for i in (0, last)]
        if name == "l2":
            assert np.linalg.norm(after["kernel_0"]) < np.linalg.norm(source["kernel_0"])  # shrunk toward zero
    assert moved["l2sp"][0] < 0.5 * moved["l2"][0]
    assert moved["frozen"][0] == 0.0 and moved["frozen"][1] > 0


def test_a_frozen_body_trains_its_head_alone_as_the_whole_model_would() -> None:
    """The head trained on the body's features computed once (the default) is the head the whole model trains step
    by step, up to the last float bit of the features; the body is untouched in both."""
    from pipeline.model.ensemble import ensemble_from_arrays, export_arrays, freeze_body, frozen_split

    rng = np.random.default_rng(5)
    x, y = rng.normal(size=(40, 6)), rng.normal(size=40)
    source = export_arrays(build(3, x, y, np.full(3, 1e-3)))
    after = {}
    for split in (False, True):
        model = ensemble_from_arrays(source, np.full(3, 1e-3), seed=0)
        freeze_body(model, 2)
        body, head = frozen_split(model)
        assert [layer.name for layer in head] == [f"hidden_{len(WIDTHS) - 1}", "output"]
        assert len(body) == len(WIDTHS) - 1
        history = train_ensemble(model, x, y, bootstrap_counts(len(x), 3, range(3)), x, y, 20, None, 0.01, 0.5, 1000,
                                 10, 0, jit_compile=False, inner=(x[:10], y[:10], None), split_frozen=split)
        assert history.epochs == [10, 20] and history.best_epoch is not None
        after[split] = export_arrays(model)
    for key, value in after[True].items():
        if key.startswith(("kernel_", "bias_")) and int(key.split("_")[1]) < len(WIDTHS) - 1:
            assert np.array_equal(value, source[key]) and np.array_equal(after[False][key], source[key])
        else:
            np.testing.assert_allclose(value, after[False][key], rtol=1e-4, atol=1e-5)
    assert not np.allclose(after[True][f"kernel_{len(WIDTHS)}"], source[f"kernel_{len(WIDTHS)}"])  # the head moved
