"""The ensemble of the paper's encoder-style networks, all members in one vectorized Keras model.

Each member is 200 inputs → Dense 100 → 50 → 50 → 20 → 20 → 20 (ReLU) → 1 linear output. Member weights are
stacked along a leading axis (kernels ``(members, in, out)``, biases ``(members, 1, out)`` as weights of their
own, so the model converts to LiteRT) and applied with batched matrix products, so one optimizer step trains all
20 members on one set of tensors. The members never interact: the loss is a sum of per-member losses, Adam's
update is elementwise, and each member's L2 term touches only its own kernels; a test proves one member trained
alone matches its slice of the stack.

Bootstrap resampling is expressed as per-member sample weights (how many times each training sample was
drawn): the packed target ``y_true`` holds the power and then one weight column per member.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
os.environ.setdefault("KERAS_BACKEND", "tensorflow")

import keras
from keras import ops

from pipeline.model.numpy_ensemble import per_member

PAPER_WIDTHS = (100, 50, 50, 20, 20, 20)


@keras.saving.register_keras_serializable("thermal_muscle")
class MemberL2(keras.regularizers.Regularizer):
    """L2 penalty with one weight per member: Σ_m λ_m·Σ W_m² over a (members, in, out) kernel."""

    def __init__(self, l2: Sequence[float]) -> None:
        self.l2 = [float(v) for v in l2]

    def __call__(self, kernel: Any) -> Any:
        weights = ops.convert_to_tensor(self.l2, dtype=kernel.dtype)
        return ops.sum(weights * ops.sum(ops.square(kernel), axis=(1, 2)))

    def get_config(self) -> dict:
        return {"l2": self.l2}


@keras.saving.register_keras_serializable("thermal_muscle")
class MemberL2SP(MemberL2):
    """L2-SP (Li, Grandvalet & Davoine 2018, "Explicit inductive bias for transfer learning"): Σ_m λ_m·Σ (W_m − W⁰_m)²,
    toward the starting (source) weights W⁰ instead of zero, so fine-tuning keeps what the source taught where the
    new data says nothing.

    The anchor is not part of the saved configuration (it is as large as the kernel): a reloaded model, which is
    for inference, regularizes toward zero.
    """

    def __init__(self, l2: Sequence[float], center: np.ndarray | None = None) -> None:
        super().__init__(l2)
        self.center = None if center is None else np.asarray(center, dtype="float32")

    def __call__(self, kernel: Any) -> Any:
        if self.center is None:
            return super().__call__(kernel)
        weights = ops.convert_to_tensor(self.l2, dtype=kernel.dtype)
        center = ops.convert_to_tensor(self.center, dtype=kernel.dtype)
        return ops.sum(weights * ops.sum(ops.square(kernel - center), axis=(1, 2)))


def anchor_to_current(model: keras.Model) -> None:
    """Every kernel's L2 penalty pulls toward its present value (L2-SP), with each member's own weight."""
    for layer in dense_layers(model):
        if layer.l2 is not None:
            layer.kernel.regularizer = MemberL2SP(layer.l2, np.asarray(layer.kernel))


def freeze_body(model: keras.Model, head_layers: int) -> None:
    """Only the last ``head_layers`` dense layers stay trainable: the body's features are kept, the head refitted."""
    layers = dense_layers(model)
    for layer in layers[: max(len(layers) - head_layers, 0)]:
        layer.trainable = False


def frozen_split(model: keras.Model) -> tuple[list[EnsembleDense], list[EnsembleDense]]:
    """The leading dense layers that do not train (a :func:`freeze_body` body) and the rest, the head."""
    layers = dense_layers(model)
    body = 0
    while body < len(layers) and not layers[body].trainable:
        body += 1
    return layers[:body], layers[body:]


def head_model(model: keras.Model, head: list[EnsembleDense]) -> keras.Model:
    """A model of ``model``'s own ``head`` layers (shared, so training it trains them) and its output scaling, from
    the frozen body's per-member features ``(batch, members, width)`` to every member's power (W)."""
    members, width = head[0].kernel.shape[0], head[0].kernel.shape[1]
    inputs = keras.Input(shape=(members, width), name="body_features")
    h = MembersFirst(name="members_first")(inputs)
    for layer in head:
        h = layer(h)
    h = model.get_layer("members_last")(h)
    return keras.Model(inputs, model.get_layer("to_watts")(h), name="ensemble_head")


def body_features(model: keras.Model, body: list[EnsembleDense], x: np.ndarray) -> np.ndarray:
    """The frozen ``body``'s output for inputs ``x``, as :func:`head_model` takes it: (rows, members, width)."""
    h = model.get_layer("standardize")(x)
    for layer in body:
        h = layer(h)
    return np.ascontiguousarray(np.transpose(np.asarray(h), (1, 0, 2)))


def dense_layers(model: keras.Model) -> list[EnsembleDense]:
    return [layer for layer in model.layers if isinstance(layer, EnsembleDense)]


@keras.saving.register_keras_serializable("thermal_muscle")
class MemberHeNormal(keras.initializers.Initializer):
    """He-normal initialization computed per member (fan-in = the layer's input width, not members × width)."""

    def __init__(self, seed: int | None = None) -> None:
        self.seed = seed

    def __call__(self, shape: tuple[int, ...], dtype: Any = None) -> Any:
        std = float(np.sqrt(2.0 / shape[-2]))
        return keras.random.truncated_normal(shape, stddev=std / 0.87962566, dtype=dtype, seed=self.seed)

    def get_config(self) -> dict:
        return {"seed": self.seed}


@keras.saving.register_keras_serializable("thermal_muscle")
class EnsembleDense(keras.layers.Layer):
    """A dense layer for every member at once: (batch, in) or (members, batch, in) → (members, batch, units)."""

    def __init__(self, members: int, units: int, activation: str | None = None,
                 l2: Sequence[float] | np.ndarray | None = None,
                 seed: int | None = None, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.members, self.units = members, units
        self.activation = keras.activations.get(activation)
        self.l2 = list(l2) if l2 is not None else None
        self.seed = seed

    def build(self, input_shape: tuple[int | None, ...]) -> None:
        self.kernel = self.add_weight(name="kernel", shape=(self.members, input_shape[-1], self.units),
                                      initializer=MemberHeNormal(self.seed),
                                      regularizer=MemberL2(self.l2) if self.l2 is not None else None)
        self.bias = self.add_weight(name="bias", shape=(self.members, 1, self.units), initializer="zeros")

    def call(self, inputs: Any) -> Any:
        if len(inputs.shape) == 2:  # the shared input: every member sees the same batch
            h = ops.einsum("bi,mio->mbo", inputs, self.kernel)
        else:
            h = ops.matmul(inputs, self.kernel)
        return self.activation(h + self.bias)

    def get_config(self) -> dict:
        return {**super().get_config(), "members": self.members, "units": self.units,
                "activation": keras.activations.serialize(self.activation), "l2": self.l2, "seed": self.seed}


@keras.saving.register_keras_serializable("thermal_muscle")
class MembersLast(keras.layers.Layer):
    """(members, batch, 1) → (batch, members)."""

    def call(self, inputs: Any) -> Any:
        return ops.transpose(ops.squeeze(inputs, axis=-1))


class MembersFirst(keras.layers.Layer):
    """(batch, members, width) → (members, batch, width): per-member features batched along rows, as Keras batches."""

    def call(self, inputs: Any) -> Any:
        return ops.transpose(inputs, (1, 0, 2))


def build_ensemble(members: int, features: int, widths: Sequence[int], l2: Sequence[float] | np.ndarray,
                   x_mean: np.ndarray, x_var: np.ndarray, y_mean: float | np.ndarray, y_std: float | np.ndarray,
                   seed: int) -> keras.Model:
    """The stacked ensemble: raw flattened trajectories in, every member's power (W) out. The output scaling
    (``y_mean``, ``y_std``) is one value for every member, or one per member: ensembles that learn different
    quantities (the power, its correction to a prior) trained as one model."""
    if np.ndim(y_mean) or np.ndim(y_std):
        y_mean = np.broadcast_to(np.asarray(y_mean, "float32"), (members,)).copy()
        y_std = np.broadcast_to(np.asarray(y_std, "float32"), (members,)).copy()
    else:
        y_mean, y_std = float(y_mean), float(y_std)
    inputs = keras.Input(shape=(features,), name="trajectory")
    h = keras.layers.Normalization(mean=x_mean, variance=x_var, name="standardize")(inputs)
    for i, width in enumerate(widths):
        h = EnsembleDense(members, width, "relu", l2, seed=seed + i, name=f"hidden_{i}")(h)
    h = EnsembleDense(members, 1, None, l2, seed=seed + len(widths), name="output")(h)
    h = MembersLast(name="members_last")(h)
    outputs = keras.layers.Rescaling(scale=y_std, offset=y_mean, name="to_watts")(h)
    return keras.Model(inputs, outputs, name="ensemble")


@keras.saving.register_keras_serializable("thermal_muscle")
def bootstrap_mse(y_true: Any, y_pred: Any) -> Any:
    """Σ over members of the bootstrap-weighted squared error, per sample (Keras averages over the batch).

    ``y_true`` = [power, weight_member_0, …], or [target_member_0, …, weight_member_0, …] when every member has its
    own target (a stack of residual ensembles whose priors differ); with bootstrap counts summing to the
    training-set size, the batch mean equals the sum of every member's own weighted MSE, exactly as each would be
    trained alone with ``sample_weight`` set to its counts.
    """
    split = y_true.shape[-1] - y_pred.shape[-1]  # 1: one target for all members; members: one each
    target, weights = y_true[:, :split], y_true[:, split:]
    return ops.sum(weights * ops.square(y_pred - target), axis=-1)


def bootstrap_counts(n: int, members: int, seeds: Sequence[int | np.random.SeedSequence],
                     groups: np.ndarray | None = None) -> np.ndarray:
    """(n, members) counts: how often each sample is drawn in member m's bootstrap resample of size n.

    With ``groups`` (one label per sample) whole groups are resampled, as many draws as there are groups (the
    cluster bootstrap): every sample of a group carries its group's count, so a member that leaves a group out has
    seen none of it. The counts are then scaled to sum to n per member, so each member's loss keeps the scale (and
    its L2 weight the meaning) of a resample of n samples.
    """
    counts = np.zeros((n, members))
    if groups is None or n == 0:
        for m, seed in enumerate(seeds):
            counts[:, m] = np.bincount(np.random.default_rng(seed).integers(0, n, n), minlength=n)
        return counts
    labels, index = np.unique(np.asarray(groups), return_inverse=True)
    k = len(labels)
    for m, seed in enumerate(seeds):  # k draws pick at least one group: the sum is never 0
        per_group = np.bincount(np.random.default_rng(seed).integers(0, k, k), minlength=k)[index].astype(float)
        counts[:, m] = per_group * (n / per_group.sum())
    return counts


def draw_l2(members: int, mean: float, std: float, seed: int) -> np.ndarray:
    """One L2 weight per member from N(mean, std²), kept non-negative by redrawing negative values.

    Redrawing samples the normal conditioned on ≥ 0 (a truncated normal), instead of piling mass on 0 as
    clipping would: every member keeps some regularization.
    """
    rng = np.random.default_rng(seed)
    values = rng.normal(mean, std, members)
    while np.any(values < 0):
        bad = values < 0
        values[bad] = rng.normal(mean, std, int(bad.sum()))
    return values


@dataclass
class History:
    """Per-member losses every ``log_every`` epochs: ``train_mse`` (bootstrap-weighted, W²), ``val_rmse`` (W) on the
    set being reported, and ``inner_rmse`` (W) on the inner set that chooses each member's epoch; ``best_epoch`` is
    the epoch whose weights each member keeps (the last one without an inner set)."""

    epochs: list[int]
    train_mse: list[np.ndarray]
    val_rmse: list[np.ndarray]
    inner_rmse: list[np.ndarray] = field(default_factory=list)
    best_epoch: np.ndarray | None = None


class _Monitor(keras.callbacks.Callback):
    """Logs every member's losses and, with an inner set, keeps each member's weights from its best inner epoch."""

    def __init__(self, x: np.ndarray, y: np.ndarray, counts: np.ndarray, x_val: np.ndarray, y_val: np.ndarray,
                 log_every: int, on_log: Callable[[int, np.ndarray, np.ndarray], None] | None,
                 inner: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> None:
        super().__init__()
        self.x, self.y, self.counts, self.x_val, self.y_val = x, y, counts, x_val, y_val
        self.log_every, self.on_log, self.inner = log_every, on_log, inner
        self.history = History([], [], [])
        self.best: np.ndarray | None = None
        self.snapshot: list[tuple[np.ndarray, np.ndarray]] = []

    def _dense(self) -> list[EnsembleDense]:
        return dense_layers(self.model)

    def on_epoch_end(self, epoch: int, logs: dict | None = None) -> None:
        train = np.asarray(self.model(self.x, training=False))
        val = np.asarray(self.model(self.x_val, training=False))
        train_mse = (self.counts * (train - per_member(self.y)) ** 2).sum(axis=0) / self.counts.sum(axis=0)
        val_rmse = np.sqrt(((val - per_member(self.y_val)) ** 2).mean(axis=0))
        done = (epoch + 1) * self.log_every
        self.history.epochs.append(done)
        self.history.train_mse.append(train_mse)
        self.history.val_rmse.append(val_rmse)
        if self.inner is not None:
            inner = np.asarray(self.model(self.inner[0], training=False))
            weights = self.inner[2]
            total = weights.sum(axis=0) * np.ones(inner.shape[1])
            sse = (weights * (inner - per_member(self.inner[1])) ** 2).sum(axis=0)
            # no inner rows: a decreasing score, so the member keeps its last epoch
            inner_rmse = np.where(total > 0, np.sqrt(sse / np.where(total > 0, total, 1.0)), -float(epoch))
            self.history.inner_rmse.append(inner_rmse)
            self._keep_best(inner_rmse, done)
        if self.on_log:
            self.on_log(done, train_mse, val_rmse)

    def _keep_best(self, inner_rmse: np.ndarray, epoch: int) -> None:
        current = [(np.asarray(d.kernel), np.asarray(d.bias)) for d in self._dense()]
        if self.best is None:
            self.best = inner_rmse.copy()
            self.snapshot = [(k.copy(), b.copy()) for k, b in current]
            self.history.best_epoch = np.full(len(inner_rmse), epoch)
            return
        better = inner_rmse < self.best
        if better.any():
            self.best[better] = inner_rmse[better]
            assert self.history.best_epoch is not None
            self.history.best_epoch[better] = epoch
            for (k_snap, b_snap), (k, b) in zip(self.snapshot, current):
                k_snap[better], b_snap[better] = k[better], b[better]

    def restore_best(self) -> None:
        """Every member back to the weights of its best inner epoch."""
        for layer, (k, b) in zip(self._dense(), self.snapshot):
            layer.kernel.assign(k)
            layer.bias.assign(b)


def train_ensemble(model: keras.Model, x: np.ndarray, y: np.ndarray, counts: np.ndarray, x_val: np.ndarray,
                   y_val: np.ndarray, epochs: int, batch_size: int | None, learning_rate: float,
                   decay_rate: float, decay_epochs: int, log_every: int, seed: int, jit_compile: bool = True,
                   on_log: Callable[[int, np.ndarray, np.ndarray], None] | None = None,
                   inner: tuple[np.ndarray, np.ndarray, np.ndarray | None] | None = None,
                   split_frozen: bool = True, data_autotune: bool = False) -> History:
    """Adam with an exponential learning-rate schedule, through ``model.fit``, for ``epochs`` passes.

    Targets ``y`` (and the validation and inner ones) are (n,), or (n, members) when every member has its own.
    With ``inner`` (inputs, targets, weights or None: the inner validation set), every member keeps the weights of the
    logged epoch at which its (weighted) inner error was lowest (early stopping, chosen per member, on data it did
    not train on). The weights are per sample (n,) or per sample and member (n, members: a member that must not see
    an inner row gets 0 there); a member with no inner weight at all keeps its last epoch.

    The squared error is measured in the model's own output unit (its ``to_watts`` scale, the training targets'
    std; each member's own where the members learn different quantities), so an L2 weight means the same for
    nylon's 0–4 W as for nitinol's 0.06–0.26 W: in watts, the penalty would outweigh a small power range's errors by
    the square of the ratio.

    A model with a frozen body (:func:`freeze_body`) trains its head alone on the body's features, computed once
    (``split_frozen``; False runs the whole model every step, as a check that both train the same).

    ``data_autotune`` leaves tf.data's autotuned prefetching on (its default, slower here: kept for
    ``benchmarks/data_autotune.py``).
    """
    import tensorflow as tf

    body, head = frozen_split(model)
    if body and head and split_frozen:
        # a frozen body computes the same features at every step: computed once, so that only the head's layers run
        # (forward and backward) in the training loop. The same optimization (the body's L2 term is a constant; the
        # features differ from the whole model's in the last float bit), 2.8× faster on nitinol's 138 fit rows
        # (benchmarks/finetune_split.py: 32.7 → 11.8 s for 20 members × 3000 epochs)
        def features(rows: np.ndarray) -> np.ndarray:
            return body_features(model, body, rows.astype("float32"))

        inner_features = None if inner is None else (features(inner[0]), inner[1], inner[2])
        return train_ensemble(head_model(model, head), features(x), y, counts, features(x_val), y_val, epochs,
                              batch_size, learning_rate, decay_rate, decay_epochs, log_every, seed, jit_compile,
                              on_log, inner_features, data_autotune=data_autotune)
    n = len(x)
    batch = n if not batch_size or batch_size >= n else batch_size
    steps_per_epoch = int(np.ceil(n / batch))
    schedule = keras.optimizers.schedules.ExponentialDecay(learning_rate, decay_epochs * steps_per_epoch, decay_rate)
    model.compile(optimizer=keras.optimizers.Adam(schedule), loss=bootstrap_mse, jit_compile=jit_compile,
                  steps_per_execution=min(log_every * steps_per_epoch, 1000))
    scale = np.asarray(model.get_layer("to_watts").scale, float)  # one, or one per member
    packed = np.column_stack([per_member(y), counts / scale**2]).astype("float32")
    x32 = x.astype("float32")
    if batch == n:  # full batch: the same tensors every step
        data = tf.data.Dataset.from_tensors((x32, packed)).repeat()
    else:
        data = tf.data.Dataset.from_tensor_slices((x32, packed)).shuffle(n, seed=seed, reshuffle_each_iteration=True) \
            .batch(batch).repeat()
    if not data_autotune:
        # the loop reads a few hundred rows per step, so there is nothing to prefetch; tf.data's autotuning of its
        # prefetch buffers competes with the steps for the two cores and, in most trainings, keeps model.fit busy
        # 20-35 s after its last epoch (benchmarks/data_autotune.py). Off, the steps and their order are the same
        options = tf.data.Options()
        options.autotune.enabled = False
        data = data.with_options(options)
    inner32 = None
    if inner is not None and len(inner[1]):
        weights = np.ones(len(inner[1])) if inner[2] is None else np.asarray(inner[2], float)
        inner32 = (inner[0].astype("float32"), inner[1], weights.reshape(len(inner[1]), -1))
    monitor = _Monitor(x32, y, counts, x_val.astype("float32"), y_val, log_every, on_log, inner32)
    model.fit(data, epochs=max(1, epochs // log_every), steps_per_epoch=log_every * steps_per_epoch, verbose=0,
              shuffle=False, callbacks=[monitor])
    if inner32 is not None:
        monitor.restore_best()
    return monitor.history


def export_arrays(model: keras.Model) -> dict[str, np.ndarray]:
    """The weights as the numpy forward pass (:class:`NumpyEnsemble`) reads them."""
    norm = model.get_layer("standardize")
    rescale = model.get_layer("to_watts")
    arrays: dict[str, np.ndarray] = {
        "x_mean": np.asarray(norm.mean).reshape(-1).astype(np.float64),
        "x_std": np.maximum(np.sqrt(np.asarray(norm.variance).reshape(-1)), keras.backend.epsilon()).astype(np.float64),
        "y_scale": np.asarray(rescale.scale, dtype=np.float64),
        "y_offset": np.asarray(rescale.offset, dtype=np.float64),
    }
    for i, layer in enumerate(dense_layers(model)):
        arrays[f"kernel_{i}"] = np.asarray(layer.kernel).astype(np.float64)
        arrays[f"bias_{i}"] = np.asarray(layer.bias)[:, 0, :].astype(np.float64)
    return arrays


def ensemble_from_arrays(arrays: dict[str, np.ndarray], l2: Sequence[float] | np.ndarray, seed: int) -> keras.Model:
    """A trainable Keras ensemble holding exactly the given arrays (the inverse of :func:`export_arrays`).

    Used to fine-tune a registered model, whose weights travel as ``ensemble.npz``.
    """
    from pipeline.model.numpy_ensemble import biases, kernels

    weights = kernels(arrays)
    members, features = weights[0].shape[:2]
    widths = [k.shape[2] for k in weights[:-1]]
    x_std = np.asarray(arrays["x_std"], dtype=np.float64)
    model = build_ensemble(members, features, widths, l2, np.asarray(arrays["x_mean"]), x_std ** 2,
                           np.asarray(arrays["y_offset"]), np.asarray(arrays["y_scale"]), seed)
    for layer, kernel, bias in zip(dense_layers(model), weights, biases(arrays)):
        layer.kernel.assign(np.asarray(kernel, dtype="float32"))
        layer.bias.assign(np.asarray(bias, dtype="float32")[:, None, :])
    return model
