"""Training an ensemble: the datasets it learns from, a fresh or warm-started model, and the fit with a progress bar.

What the train and finetune stages share, below MLflow and plotting (:mod:`pipeline.experiment`,
:mod:`pipeline.plots.training`). TensorFlow is imported inside the functions: loading it takes seconds, and a
stage's input checks should answer at once.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from tqdm import tqdm

from pipeline.config import TrainSection
from pipeline.dataset import Dataset, DatasetError, pair_key, read_dataset
from pipeline.model import artifact
from pipeline.model.sensitivity import Sensitivity, heating_moves

# train.stack_by_direction: a direction with fewer selection moves than this keeps the weight every move chose (a
# handful of moves cannot tell the grid's weights apart: nitinol's 25 % fraction has 41 selection moves in all)
MIN_DIRECTION_MOVES = 20


def load_datasets(folder: Path) -> tuple[Dataset, Dataset]:
    """``train.parquet`` and ``val.parquet`` of a dataset folder (the split stage's output)."""
    return read_dataset(folder / "train.parquet"), read_dataset(folder / "val.parquet")


def check_datasets(train: Dataset, val: Dataset, members: int, inputs: Sequence[str] = ("paper",)) -> None:
    """Refuse, before any training, data the ensemble cannot be trained or judged on."""
    if len(val) == 0:
        raise DatasetError("the validation set is empty: nothing to judge the ensemble on")
    if len(train) < members:
        raise DatasetError(f"{len(train)} training samples for {members} members: fewer samples than members "
                           f"(lower train.members or record more transitions)")
    for name, data in (("training", train), ("validation", val)):
        if data.inputs.shape[1:] != train.inputs.shape[1:]:
            raise DatasetError(f"the {name} trajectories have {data.inputs.shape[1]} points, training has "
                               f"{train.inputs.shape[1]}")
        bad = ~np.isfinite(data.matrix(inputs)).all(axis=1) | ~np.isfinite(data.targets)
        if bad.any():
            ids = data.context.sample_id[bad].head(5).tolist()
            raise DatasetError(f"the {name} set holds NaN or infinite values in {int(bad.sum())} samples, e.g. {ids}")


def training_envelope(train: Dataset, inputs: Sequence[str] = ("paper",)) -> dict:
    """The envelope (:func:`pipeline.model.artifact.envelope`) of a training set, with the inputs the controller
    takes: their kinds, the feature names and the history depth (what a runner must supply), and for the resistance
    input the training data's typical values (what a dry run, which measures nothing, plans with)."""
    from pipeline.model.numpy_ensemble import input_names

    env = artifact.envelope(train.context, train.inputs[..., 1], train.targets)
    depth = train.history_moves if "history" in inputs else 0
    env.update({"inputs": list(inputs), "history_moves": depth,
                "features": input_names(list(inputs), train.inputs.shape[1], depth)})
    if "resistance" in inputs:
        m = train.matrix(["resistance"])
        env["resistance"] = {"rise_median": float(np.median(m[:, 0])), "change_median": float(np.median(m[:, 1]))}
    fallback = fallback_curves(train)
    if fallback is not None:
        env["fallback"] = fallback
    return env


def fallback_curves(train: Dataset) -> dict | None:
    """What the runner plays where the ensemble is unsure (``deploy.on_uncertain``): the branch-aware baseline's
    heating and cooling curves of these transitions (:func:`pipeline.model.numpy_ensemble.branch_curves`, the
    evaluation's ``branch`` controller fitted on the same rows), as JSON lists, and their error on moves new to them
    (``error_w``, :func:`fallback_error_w`: what ``blend`` weighs them by). None when the transitions lack a
    direction (no fallback: such a move is refused)."""
    from pipeline.model.numpy_ensemble import branch_curves

    ctx = train.context
    try:
        curves = branch_curves(ctx.direction, ctx.target_power_w, ctx.df_mm)
    except ValueError:
        return None
    return {"kind": "branch", **{k: [float(v) for v in a] for k, a in curves.items()},
            "error_w": fallback_error_w(ctx)}


def fallback_error_w(context: pd.DataFrame) -> float | None:
    """The branch-aware curves' RMS power error (W) on pairs they never saw: each (P_from, P_to) pair's moves
    inverted on the curves of every other pair (leave one pair out, as a member's bootstrap leaves pairs out and
    the rig's moves are new). None when no pair can be left out (a direction would be left without moves)."""
    from pipeline.model.numpy_ensemble import branch_curves, branch_power

    pairs = pair_key(context).to_numpy()
    direction, power = context.direction.to_numpy(), context.target_power_w.to_numpy(float)
    di, df = context.di_mm.to_numpy(float), context.df_mm.to_numpy(float)
    errors = []
    for pair in np.unique(pairs):
        own = pairs == pair
        try:
            curves = branch_curves(direction[~own], power[~own], df[~own])
        except ValueError:  # this pair holds every move of one direction
            continue
        errors.append(branch_power(curves, di[own], df[own]) - power[own])
    return float(np.sqrt(np.mean(np.concatenate(errors) ** 2))) if errors else None


# a score of (predicted, target) powers of moves, and which of them are heating moves (None: unknown)
Metric = Callable[[np.ndarray, np.ndarray, "np.ndarray | None"], float]


def sensitivity(cfg: TrainSection, train: Dataset) -> Sensitivity:
    """The loss's dD/dP, from ``train``'s moves as ``train.sensitivity`` reads it (pooled, per branch, per branch
    along the planned trajectory, or that and scores through its plant: :mod:`pipeline.model.sensitivity`)."""
    return Sensitivity.from_dataset(train, cfg.sensitivity)


def calibration_rows(coverage: float) -> int:
    """The fewest inner moves that can calibrate ``coverage``: n with ⌈(n + 1)·coverage⌉ ≤ n, 19 for 95 % (with
    fewer, even the largest inner error is not a ``coverage`` point for a new move)."""
    return math.ceil(round(coverage / (1.0 - coverage), 9))


def z_scores(members: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """|ensemble mean − target| in units of the members' spread, per row of ``members`` (rows, members)."""
    return np.abs(members.mean(axis=1) - targets) / np.maximum(members.std(axis=1), 1e-12)


def out_of_bag_z_scores(members: np.ndarray, targets: np.ndarray, counts: np.ndarray,
                        min_members: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """The z-score of every training row from the members that never saw it (``counts`` 0: out of bag), and how
    many members that is; rows left out by fewer than ``min_members`` are skipped. Returns (z-scores, members).

    After jackknife+-after-bootstrap (Kim, Xu & Barber 2020), whose guarantee covers its own intervals, not these: a
    row's out-of-bag members predict it as the whole ensemble predicts a new move, so with a bootstrap over whole
    pairs every fit row becomes a calibration row at no training cost. They are fewer than the ensemble's members,
    so their scores have a heavier tail than a new move's: :func:`member_count_ratio` says by how much, and
    :func:`conformal_scale` takes it out. A spread needs two members: ``min_members`` is at least 2."""
    if min_members < 2:
        raise ValueError(f"min_members = {min_members}: a spread needs two members")
    out = counts == 0
    k = out.sum(axis=1)
    rows = np.flatnonzero(k >= min_members)
    scores = [abs(members[r, out[r]].mean() - targets[r]) / max(members[r, out[r]].std(), 1e-12) for r in rows]
    return np.asarray(scores, dtype=float), k[rows].astype(int)


def member_count_ratio(k: np.ndarray, members: int, coverage: float, excess: float = math.inf) -> np.ndarray:
    """How much wider the ``coverage`` point of a z-score from k members is than the same point from ``members``.

    A z-score divides the mean's error by the members' spread, itself an estimate from k draws: if the members
    scatter normally by σ about their mean and the mean misses the target by e ~ N(0, σ²(c² + 1/k)), independent of
    the scatter (c² the ``excess`` variance the spread cannot see, in units of σ²: bias and noise), then
    |e|/spread = √((c² + 1/k)·k/(k − 1))·|t(k − 1)|, with numpy's spread (ddof 0). Seven members' spread is so noisy
    that its 95 % point is ~23 % beyond twenty's, three members' 2.4 times. Dividing each score by this ratio puts the
    ``coverage`` points of all member counts where the full ensemble's is, so a mix of them calibrates it exactly
    under that model (at that one level, which is all :func:`conformal_scale` reads). Checked on the trained nylon
    ensemble by drawing k of its 20 members (``benchmarks/calibration.py``, session 30): on its 86 validation moves
    the 95 % points are 2.54 / 1.80 / 1.24× twenty's at k = 3 / 4 / 7, against this model's 2.48 / 1.73 / 1.24; on
    its 43 inner moves 2.86 / 2.01 / 1.46 (there the correction errs wide). At the 90 % level it runs ~10 % low."""
    from scipy.stats import t

    k = np.asarray(k, dtype=float)
    point = lambda dof: t.ppf(0.5 + coverage / 2, dof)  # noqa: E731 (two-sided point of |t|)
    tail = point(k - 1) / point(members - 1) * np.sqrt(k / (k - 1) * (members - 1) / members)
    return with_mean_noise(tail, k, members, excess)


def with_mean_noise(tail: np.ndarray, k: np.ndarray, members: int, excess: float) -> np.ndarray:
    """:func:`member_count_ratio` from its spread part ``tail`` (the ratio at c² = ∞): times the mean's own noise,
    √((c² + 1/k)/(c² + 1/M)). Apart so that :func:`conformal_scale`'s fixed point computes the t points once."""
    if math.isinf(excess):
        return tail
    return tail * np.sqrt((excess + 1 / k) / (excess + 1 / members))


def conformal_scale(z: np.ndarray, coverage: float, spread_members: np.ndarray | None = None,
                    members: int | None = None) -> float:
    """The factor on the members' spread that makes mean ± 2·factor·σ cover ``coverage`` of new moves, from the
    z-scores of calibration moves (:func:`z_scores`, :func:`out_of_bag_z_scores`): a bootstrap ensemble's spread
    measures the model's variance but not its bias, so it is too narrow.

    The split-conformal quantile (Vovk et al.; Lei et al. 2018): the ⌈(n + 1)·coverage⌉-th smallest of the n
    z-scores, which covers a new move exchangeable with the calibration moves with probability ≥ ``coverage``; the
    plain ``coverage`` quantile of n points covers less (about n/(n + 1) of it). With fewer than
    :func:`calibration_rows` scores nothing can be calibrated: 1 (the raw spread).

    ``spread_members`` gives each score's member count when some come from fewer than the ensemble's ``members``
    (out of bag): each is divided by :func:`member_count_ratio`, whose excess variance c² follows from the scale
    itself (2·factor is √((c² + 1/M)·M/(M − 1)) times |t(M − 1)|'s point). Starting from c² = ∞ the ratio only grows
    and the factor only shrinks, so the iteration settles at the widest consistent factor (5 steps on nylon's scores;
    if it has not settled after 1000, the last factor, wider than the limit, is kept). Those scores are independent
    but not exchangeable with a new move's, so the rank gives about ``coverage`` under that model, not the
    split-conformal "at least"; with a spread of one member (``members`` < 2) they are taken as they are."""
    n = len(z)
    if n < calibration_rows(coverage):
        return 1.0
    rank = math.ceil(round((n + 1) * coverage, 9))
    if spread_members is None or members is None or members < 2:
        return float(np.sort(z)[rank - 1] / 2.0)
    if np.min(spread_members) < 2:
        raise ValueError("a z-score needs the spread of at least two members")
    k = np.asarray(spread_members, dtype=float)
    tail = member_count_ratio(k, members, coverage)
    excess, factor = math.inf, math.inf
    for _ in range(1000):
        new = float(np.sort(z / with_mean_noise(tail, k, members, excess))[rank - 1] / 2.0)
        if abs(new - factor) <= 1e-9 * new:
            break
        factor = new
        excess = excess_variance(factor, members, coverage)
    return new


def excess_variance(factor: float, members: int, coverage: float) -> float:
    """The error variance the members' spread cannot see, c² in units of their scatter's, that a calibration
    ``factor`` implies under :func:`member_count_ratio`'s model: 2·factor = √((c² + 1/M)·M/(M − 1))·|t(M − 1)|'s
    ``coverage`` point (0 when the factor is within what the scatter alone explains)."""
    from scipy.stats import t

    full = t.ppf(0.5 + coverage / 2, members - 1) * math.sqrt(members / (members - 1))
    return max((2.0 * factor / full) ** 2 - 1.0 / members, 0.0)


def calibrate_std(members: np.ndarray, targets: np.ndarray, coverage: float) -> float:
    """:func:`conformal_scale` from held-out moves the members predict, e.g. the inner set's (a little optimistic:
    it also chose each member's epoch)."""
    return conformal_scale(z_scores(members, targets), coverage)


def ensemble_metrics(members: np.ndarray, targets: np.ndarray, std_scale: float = 1.0) -> dict:
    mean, raw = members.mean(axis=1), members.std(axis=1)
    std = raw * std_scale
    member_rmse = np.sqrt(((members - targets[:, None]) ** 2).mean(axis=0))
    return {"val_rmse_w": float(np.sqrt(np.mean((mean - targets) ** 2))),
            "val_mae_w": float(np.mean(np.abs(mean - targets))),
            "mean_ensemble_std_w": float(std.mean()),
            "val_within_2sigma": float(np.mean(np.abs(mean - targets) <= 2 * std)),
            "val_within_2sigma_uncalibrated": float(np.mean(np.abs(mean - targets) <= 2 * raw)),
            "std_scale": float(std_scale),
            "member_val_rmse_min_w": float(member_rmse.min()),
            "member_val_rmse_median_w": float(np.median(member_rmse)),
            "member_val_rmse_max_w": float(member_rmse.max()), "member_val_rmse_std_w": float(member_rmse.std())}


def xla_steps(cfg: TrainSection) -> bool:
    """Whether the training steps are XLA-compiled: ``train.xla``, except for a deterministic run on a GPU.

    On the CPU, XLA's compiled steps are bit-identical run to run for a seed (its compilation is deterministic and its
    CPU kernels have no atomics; ``tests/test_train.py`` trains twice, in one process and in two, and compares every
    weight), and faster than TensorFlow's op-by-op graph with op determinism: train's networks 1.47× on the 2-core
    machine (``benchmarks/train.py``), fine-tuning's small fits more (the members' small matrices leave each op's
    dispatch a large share of the step). XLA's GPU kernels are not run-to-run deterministic, so there
    ``train.deterministic`` takes TensorFlow's op determinism, which rules XLA out."""
    if not cfg.xla:
        return False
    if not cfg.deterministic:
        return True
    import tensorflow as tf

    return not tf.config.list_physical_devices("GPU")


def setup_tensorflow(cfg: TrainSection) -> None:
    """Seed every generator (Python, numpy, TensorFlow) with ``train.seed``; for a deterministic run that is not
    XLA-compiled (:func:`xla_steps`), switch on TensorFlow's op determinism (process-wide, and it rules XLA out)."""
    import keras
    import tensorflow as tf

    from pipeline.model import ensemble  # noqa: F401  (imported first: it quiets TensorFlow's start-up logging)

    keras.utils.set_random_seed(cfg.seed)
    if cfg.deterministic and not xla_steps(cfg):
        tf.config.experimental.enable_op_determinism()


@dataclass
class Members:
    """The per-member draws of one ensemble: L2 weights and bootstrap resamples."""

    l2: np.ndarray
    bootstrap_seeds: list[int]
    counts: np.ndarray


def bootstrap_units(data: Dataset, bootstrap: str) -> np.ndarray | None:
    """What a member's bootstrap resamples in ``data``: each row's (P_from, P_to) pair for ``pair`` (so a member
    that leaves a move out has seen none of its pair, at any dwell: its out-of-bag moves are new pairs to it, as the
    validation's and the rig's are), or None for single rows."""
    from pipeline.dataset import pair_key

    return pair_key(data.context).to_numpy() if bootstrap == "pair" else None


def draw_members(cfg: TrainSection, fit_rows: Dataset, seed: int) -> Members:
    """The members' L2 weights and their bootstrap counts over ``fit_rows`` (by ``train.bootstrap``)."""
    from pipeline.model.ensemble import bootstrap_counts, draw_l2

    seeds = np.random.SeedSequence(seed)
    bootstrap_seeds = [int(s.generate_state(1)[0]) for s in seeds.spawn(cfg.members)]
    l2 = draw_l2(cfg.members, cfg.l2_mean, cfg.l2_std, int(seeds.generate_state(2)[1]))
    return Members(l2, bootstrap_seeds, bootstrap_counts(len(fit_rows), cfg.members, bootstrap_seeds,
                                                          bootstrap_units(fit_rows, cfg.bootstrap)))


def prior_curves(prior: str, data: Dataset) -> dict[str, np.ndarray]:
    """The arrays of the prior ``train.prior`` names, fitted on ``data`` (the rows the network learns from): the
    branch-aware baseline's curves, or nothing for ``none``. Residual learning: the network then predicts the
    correction to the prior's power, and the bundle carries the prior (numpy alone evaluates it). A small subset
    whose fit rows hold moves of one direction only (a learning-curve point, a fine-tuning fraction) gets that
    direction's curve for both: a prior the network corrects, not a reason to stop."""
    from pipeline.model.numpy_ensemble import DIRECTIONS, branch_curves

    if prior == "none":
        return {}
    direction = data.context.direction.to_numpy(dtype=object)
    power, df = data.targets, data.context.df_mm.to_numpy(float)
    present = [d for d in DIRECTIONS if (direction == d).any()]
    if len(present) == 1:  # the same rows make both curves
        other = next(d for d in DIRECTIONS if d != present[0])
        direction = np.concatenate([direction, np.full(len(direction), other, dtype=object)])
        power, df = np.tile(power, 2), np.tile(df, 2)
    return branch_curves(direction, power, df)


def prior_offsets(curves: dict[str, np.ndarray], data: Dataset) -> np.ndarray:
    """(rows,) the prior's power for every row of ``data`` (zeros without a prior)."""
    from pipeline.model.numpy_ensemble import branch_power

    if not curves or not len(data):
        return np.zeros(len(data))
    return branch_power(curves, data.context.di_mm.to_numpy(float), data.context.df_mm.to_numpy(float))


def output_scaling(targets: np.ndarray) -> tuple[float, float]:
    """(offset, scale) of a network's output layer for what it learns: the targets' mean and std (1 if constant)."""
    return float(targets.mean()), float(targets.std()) or 1.0


def network_targets(data: Dataset, offsets: np.ndarray) -> np.ndarray:
    """What the network learns for ``data``: the power less the prior's (offsets (rows,) or (rows, members))."""
    return data.targets - offsets if offsets.ndim == 1 else data.targets[:, None] - offsets


def fresh_model(cfg: TrainSection, train: Dataset, l2: np.ndarray, seed: int,
                offsets: np.ndarray | None = None) -> Any:
    """A new ensemble whose input standardization and output scaling come from ``train`` (the output's from what
    the network learns: the power, or its correction to the prior, ``offsets`` when given per member)."""
    from pipeline.model.ensemble import build_ensemble

    x = train.matrix(cfg.inputs)
    x_var = x.var(axis=0)
    x_var[x_var < 1e-12] = 1.0  # constant features (t = 0) pass through unscaled
    if offsets is None:
        offsets = prior_offsets(prior_curves(cfg.prior, train), train)
    return build_ensemble(cfg.members, x.shape[1], cfg.widths, l2, x.mean(axis=0), x_var,
                          *output_scaling(network_targets(train, offsets)), seed)


def calibration_scores(cfg: TrainSection, inner_set: Dataset, members_inner: np.ndarray | None, train: Dataset,
                       members_fit: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The z-scores σ is calibrated on and how many members each comes from (for :func:`conformal_scale`): the
    inner set's, and with ``train.bootstrap: pair`` every fit row's from its out-of-bag members (``members_fit``:
    every member's power for every fit row; a member that left a move out has seen none of its pair). A row
    bootstrap leaves a move's pair in the bag at another dwell, so its out-of-bag rows are not new moves: the inner
    set alone is used."""
    if cfg.calibration_coverage <= 0:
        return np.zeros(0), np.zeros(0, dtype=int)
    scores, spread_members = [np.zeros(0)], [np.zeros(0, dtype=int)]
    if members_inner is not None:
        scores.append(z_scores(members_inner, inner_set.targets))
        spread_members.append(np.full(len(inner_set), members_inner.shape[1]))
    if cfg.bootstrap == "pair" and len(train):
        oob, k = out_of_bag_z_scores(members_fit, train.targets, counts)
        scores.append(oob)
        spread_members.append(k)
    return np.concatenate(scores), np.concatenate(spread_members)


def out_of_bag_means(members: np.ndarray, counts: np.ndarray, min_members: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """The rows left out by at least ``min_members`` members, and each one's mean power over those members: what
    the ensemble predicts for a move it never saw (with a pair bootstrap)."""
    out = counts == 0
    rows = np.flatnonzero(out.sum(axis=1) >= min_members)
    return rows, np.array([members[r, out[r]].mean() for r in rows])


@dataclass
class Stacked:
    """What a stacked ensemble is shrunk toward (a GP or the branch-aware curves), its powers on the rows the fit
    sees, and the choice of w."""

    arrays: dict[str, np.ndarray]
    fit_w: np.ndarray  # every fit row's target power, cross-fitted by pair (for its out-of-bag members)
    inner_w: np.ndarray  # the inner rows', from the target fitted on every fit row
    val_w: np.ndarray
    weight: float  # w on the networks, chosen on every selection move
    metrics: dict[str, float]

    def on(self, context: pd.DataFrame) -> np.ndarray:
        """(rows,) the weight of each of ``context``'s moves, read from the arrays as the bundle reads them
        (:class:`~pipeline.model.numpy_ensemble.StackWeight`)."""
        from pipeline.model.numpy_ensemble import StackWeight

        return StackWeight(self.arrays).on(context.di_mm.to_numpy(float), context.df_mm.to_numpy(float))


def selection_moves(cfg: TrainSection, members_inner: np.ndarray | None, inner_set: Dataset, members_fit: np.ndarray,
                    train: Dataset, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The moves no member judged on them saw, every choice after training is made on: the inner moves (the
    ensemble's mean) and, with ``train.bootstrap: pair``, the fit moves left out by at least three members (their
    mean: a member that left a move out saw none of its pair). Returns (rows of ``train`` used, or −1 for an inner
    row; the ensemble's power; the target power)."""
    index, means, targets = [], [], []
    if members_inner is not None and len(inner_set):
        index.append(np.full(len(inner_set), -1))
        means.append(members_inner.mean(axis=1))
        targets.append(inner_set.targets)
    if cfg.bootstrap == "pair" and len(train):
        rows, oob = out_of_bag_means(members_fit, counts)
        index.append(rows)
        means.append(oob)
        targets.append(train.targets[rows])
    if not index:
        return np.zeros(0, dtype=int), np.zeros(0), np.zeros(0)
    return np.concatenate(index), np.concatenate(means), np.concatenate(targets)


def selection_heating(rows: np.ndarray, inner_set: Dataset, train: Dataset) -> np.ndarray:
    """(selection moves,) whether each of :func:`selection_moves`' moves (``rows``: −1 for the inner rows, first and
    in order, else a row of ``train``) is a heating move (:func:`heating_moves`)."""
    inner = rows < 0
    heating = np.empty(len(rows), dtype=bool)
    heating[inner] = heating_moves(inner_set.context)[: int(inner.sum())]
    heating[~inner] = heating_moves(train.context)[rows[~inner]]
    return heating


def judged_offsets(cfg: TrainSection, train: Dataset, offsets: np.ndarray) -> np.ndarray:
    """The prior's power for the fit rows as the members that left a row's pair out should see it: from the curves
    fitted without that pair (:func:`pipeline.model.stack.branch_target`), since every fit row is judged by those
    members (the calibration, a stack's weight, the selection score); the curves of every fit row, ``offsets``, saw
    the row's label. Unchanged without a prior or a pair bootstrap, and where no such curves exist."""
    if cfg.prior == "none" or cfg.bootstrap != "pair" or not len(train):
        return offsets
    from pipeline.model.stack import branch_left_out

    crossed = branch_left_out(train, pair_key(train.context).to_numpy())
    return np.where(np.isfinite(crossed), crossed, offsets)


def loss_metric(cfg: TrainSection, sens: Sensitivity,
                bounds_w: tuple[float, float] | None = None) -> Metric:
    """The training loss's metric on (predicted, target) powers of moves (and whether each is a heating move, for a
    per-branch sensitivity): mm priced by ``train.sensitivity`` for ``loss: displacement`` (first order, or through
    each branch's plant for ``forward``: :meth:`Sensitivity.errors_mm`), W for ``power``. With ``bounds_w``
    (:func:`sent_bounds`) the predicted power is clamped to them first, as the runner clamps what it sends: a choice
    is judged on the power the actuator would get."""
    def score(predicted: np.ndarray, target: np.ndarray, heating: np.ndarray | None = None) -> float:
        if bounds_w is not None:
            predicted = np.clip(predicted, *bounds_w)
        return sens.rmse_mm(predicted, target, heating) if cfg.loss == "displacement" else \
            float(np.sqrt(np.mean((predicted - target) ** 2)))

    return score


def sent_bounds(train: Dataset, inner_set: Dataset) -> tuple[float, float]:
    """[0, P_max]: what the runner clamps a move's power to by default (``deploy.max_power_w: null`` is the highest
    trained power, of the fit and inner rows together), so that choices are scored on the power the actuator gets."""
    top = [float(np.max(d.targets)) for d in (train, inner_set) if len(d)]
    return 0.0, max(top) if top else float("inf")


def stack_members(cfg: TrainSection, train: Dataset, inner_set: Dataset, val: Dataset, members_fit: np.ndarray,
                  members_inner: np.ndarray | None, counts: np.ndarray, sens: Sensitivity) -> Stacked:
    """``stack: gp`` or ``branch``: fit the target (the gp baseline's GP, or the branch-aware curves) on the fit rows
    and choose the networks' weight w on the :func:`selection_moves`, each against a target that never saw its pair,
    by the training loss's metric. With ``train.stack_refit`` the target the bundle carries (and the validation is
    shrunk toward) is then fitted again on the fit and inner rows together."""
    from pipeline.dataset import pair_key
    from pipeline.model import stack

    # the fit rows' cross-fitted target pairs with their out-of-bag members, which only a pair bootstrap has
    groups = pair_key(train.context).to_numpy() if cfg.bootstrap == "pair" else None

    def fitted_target(rows: Dataset, by: np.ndarray | None) -> stack.Target:
        return stack.gp_target(rows.context, by, cfg.stack_restarts, cfg.seed) if cfg.stack == "gp" else \
            stack.branch_target(rows, by)

    target = fitted_target(train, groups)
    inner_w, val_w = target.on(inner_set.context), target.on(val.context)
    rows, net, y = selection_moves(cfg, members_inner, inner_set, members_fit, train, counts)
    inner = rows < 0  # every inner row, first and in order
    other = np.empty(len(rows))
    other[inner] = inner_w
    other[~inner] = target.cross_fitted[rows[~inner]]
    keep = np.isfinite(other)  # a fit move no target fitted without its pair could place does not choose
    metric = loss_metric(cfg, sens, sent_bounds(train, inner_set))
    heating = selection_heating(rows, inner_set, train)
    weight, table = stack.choose_weight(net[keep], other[keep], y[keep], cfg.stack_weights, metric, heating[keep])
    metrics = {"stack_weight": weight, "stack_selection_moves": float(keep.sum()),
               **{f"stack_selection_w{w}": v for w, v in table.items()}}
    deployed = target
    if cfg.stack_refit and len(inner_set):
        # w chosen, the target is fitted again on all of the model's data, as the gp baseline is: the networks keep
        # the inner rows for their early stopping, a GP (or the curves) has nothing to keep them for. The choice and
        # the calibration stay on the fit rows' target: their moves must be new to what they are judged against
        deployed = fitted_target(train.plus(inner_set), None)
        val_w = deployed.on(val.context)
    arrays = deployed.export(weight)
    if cfg.stack_by_direction:
        for direction, chosen in (("heating", keep & heating), ("cooling", keep & ~heating)):
            # a direction with too few selection moves to choose on keeps the weight all of them chose
            w, table = stack.choose_weight(net[chosen], other[chosen], y[chosen], cfg.stack_weights, metric,
                                           heating[chosen]) \
                if chosen.sum() >= MIN_DIRECTION_MOVES else (weight, {})
            arrays[f"stack_weight_{direction}"] = np.asarray(float(w))
            metrics.update({f"stack_weight_{direction}": w, f"stack_selection_moves_{direction}": float(chosen.sum()),
                            **{f"stack_selection_{direction}_w{k}": v for k, v in table.items()}})
    crossed = np.isfinite(target.cross_fitted)
    fit_w = target.cross_fitted if crossed.all() else np.where(crossed, target.cross_fitted, target.on(train.context))
    return Stacked(arrays, fit_w, inner_w, val_w, weight, metrics)


@dataclass
class Trained:
    """What training leaves before stacking and calibration (:func:`assess`): the trained model and the rows,
    counts and prior offsets it was trained with, so one training can be assessed with several stacks."""

    model: Any
    history: Any
    seconds: float
    train: Dataset
    val: Dataset
    inner_set: Dataset
    counts: np.ndarray  # as trained: a displacement loss's weights already in them
    offsets: tuple[np.ndarray, np.ndarray, np.ndarray]  # the prior's power on the train, val and inner rows
    given_offsets: bool  # a stack of ensembles on different subsets brought its own (per-member) offsets
    curves: dict[str, np.ndarray]  # the prior's arrays fitted on ``train`` (empty without a prior or given offsets)


@dataclass
class Fitted:
    model: Any
    arrays: dict[str, np.ndarray]
    history: Any
    seconds: float
    members_val: np.ndarray
    members_inner: np.ndarray | None  # (inner rows, members) powers, as members_val; None without an inner set
    metrics: dict
    inputs: list[str]
    # the selection moves' errors (mm, priced by train.sensitivity; the inner moves, then the out-of-bag ones, as
    # :func:`selection_moves` orders them), what the stack's weight and fine-tuning's candidate are chosen on
    selection_errors_mm: np.ndarray = field(default_factory=lambda: np.empty(0))
    # … and the (stacked) ensemble's power and the target power there, in the same order (W; unclamped: the errors
    # are of the power clamped to :func:`sent_bounds`)
    selection_power_w: np.ndarray = field(default_factory=lambda: np.empty(0))
    selection_target_w: np.ndarray = field(default_factory=lambda: np.empty(0))
    selection_heating: np.ndarray = field(default_factory=lambda: np.empty(0, dtype=bool))  # … heating moves there
    # (fit rows, members) powers as the members that left a row's pair out judge it (the prior from curves without
    # the pair, where the fit brought none of its own offsets; stacked like members_val)
    members_fit: np.ndarray = field(default_factory=lambda: np.empty((0, 0)))
    trained: Trained | None = None  # what :func:`assess` made this from (assess it again with another stack)


def fit(model: Any, train: Dataset, val: Dataset, counts: np.ndarray, cfg: TrainSection, epochs: int,
        learning_rate: float, desc: str, show_progress: bool, inner: Dataset | None = None,
        inner_weights: np.ndarray | None = None,
        offsets: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> Fitted:
    """Train every member at once for ``epochs`` (Adam, the train section's schedule), with a progress bar, then
    :func:`assess` the ensemble (stack, calibration, metrics) with ``cfg``.

    With a non-empty ``inner`` set (and ``train.early_stopping``) each member keeps its weights from the logged epoch
    with the lowest error on it; ``inner_weights`` (inner rows, members) replaces the loss's own weighting there (a
    stack of ensembles on different subsets: each member sees its own inner rows). ``val`` is only reported on.

    With ``train.prior`` the network learns the correction to the prior fitted on ``train`` (whose arrays then
    travel with the exported ones); ``offsets`` (train, val, inner rows × members) gives every member its own prior
    power instead (a stack of residual ensembles on different subsets: their exported arrays carry none).
    """
    from pipeline.model.ensemble import train_ensemble

    bar = tqdm(total=epochs, unit="epoch", desc=desc, disable=not show_progress, mininterval=1.0)
    last = [0]

    def on_log(epoch: int, train_mse: np.ndarray, val_rmse: np.ndarray) -> None:
        bar.update(epoch - last[0])
        last[0] = epoch
        bar.set_postfix(val_rmse_w=f"{np.median(val_rmse):.3f}")

    start = time.perf_counter()
    sens = sensitivity(cfg, train)
    inner_set = inner if inner is not None else train.rows(np.zeros(len(train), dtype=bool))
    curves: dict[str, np.ndarray] = {}
    given_offsets = offsets is not None
    if offsets is None:
        curves = prior_curves(cfg.prior, train)
        offsets = (prior_offsets(curves, train), prior_offsets(curves, val), prior_offsets(curves, inner_set))
    off_train, off_val, off_inner = offsets
    inner_data = None
    if len(inner_set) and cfg.early_stopping:
        weights = inner_weights if inner_weights is not None else \
            sens.weights_of(inner_set, train) if cfg.loss == "displacement" else None
        inner_data = (inner_set.matrix(cfg.inputs), network_targets(inner_set, off_inner), weights)
    if cfg.loss == "displacement":  # each member's epoch is then also chosen on the inner displacement error
        counts = counts * sens.weights_of(train, train)[:, None]
    history = train_ensemble(model, train.matrix(cfg.inputs), network_targets(train, off_train), counts,
                             val.matrix(cfg.inputs), network_targets(val, off_val), epochs, cfg.batch_size or None,
                             learning_rate, cfg.lr_decay_rate, cfg.lr_decay_epochs, min(cfg.log_every, epochs),
                             cfg.seed, jit_compile=xla_steps(cfg), on_log=on_log,
                             inner=inner_data)
    seconds = time.perf_counter() - start
    bar.close()
    return assess(Trained(model, history, seconds, train, val, inner_set, counts, offsets, given_offsets, curves),
                  cfg)


def assess(trained: Trained, cfg: TrainSection) -> Fitted:
    """A trained ensemble as ``cfg`` makes it a controller: its members' powers on every set, shrunk toward
    ``cfg.stack``'s target (w chosen on the selection moves), σ calibrated, the metrics and the selection moves'
    errors. Deterministic given ``trained``: assessing it with another ``stack`` compares stacks on one training."""
    from pipeline.model.ensemble import export_arrays
    from pipeline.model.numpy_ensemble import NumpyEnsemble, per_member
    from pipeline.model.stack import members_shrunk as shrink

    t = trained
    model, history, seconds, train, val, inner_set, counts = (t.model, t.history, t.seconds, t.train, t.val,
                                                               t.inner_set, t.counts)
    off_train, off_val, off_inner = t.offsets
    sens = sensitivity(cfg, train)
    arrays = export_arrays(model)
    network = NumpyEnsemble(arrays)  # the network's own output: the power, or its correction to the prior
    members_val = network.predict_members(val.matrix(cfg.inputs)) + per_member(off_val)
    members_inner = network.predict_members(inner_set.matrix(cfg.inputs)) + per_member(off_inner) \
        if len(inner_set) else None
    # the fit rows are judged by the members that left their pair out: a prior that never saw the pair (a stack of
    # ensembles on different subsets brings its own offsets)
    off_judged = off_train if t.given_offsets else judged_offsets(cfg, train, off_train)
    members_fit = network.predict_members(train.matrix(cfg.inputs)) + per_member(off_judged)
    arrays.update(t.curves)
    stacked = None
    if cfg.stack != "none":
        if t.given_offsets:
            raise ValueError(f"stack: {cfg.stack} stacks one ensemble with one target; a stack of ensembles "
                             "(per-member offsets) takes stack: none")
        stacked = stack_members(cfg, train, inner_set, val, members_fit, members_inner, counts, sens)
        arrays.update(stacked.arrays)
        members_val = shrink(members_val, stacked.val_w, stacked.on(val.context))
        members_fit = shrink(members_fit, stacked.fit_w, stacked.on(train.context))
        if members_inner is not None:
            members_inner = shrink(members_inner, stacked.inner_w, stacked.on(inner_set.context))
    z, spread_members = calibration_scores(cfg, inner_set, members_inner, train, members_fit, counts)
    if cfg.calibration_coverage > 0:
        arrays["std_scale"] = np.asarray(conformal_scale(z, cfg.calibration_coverage, spread_members,
                                                         members_fit.shape[1]))
    metrics = ensemble_metrics(members_val, val.targets, float(arrays.get("std_scale", 1.0)))
    metrics["std_calibrated"] = float(cfg.calibration_coverage > 0
                                      and len(z) >= calibration_rows(cfg.calibration_coverage))
    metrics["calibration_moves"] = float(len(z))
    metrics["val_rmse_mm_priced"] = sens.rmse_mm(members_val.mean(axis=1), val.targets, heating_moves(val.context))
    if members_inner is not None:
        metrics["inner_rmse_w"] = float(np.sqrt(np.mean((members_inner.mean(axis=1) - inner_set.targets) ** 2)))
    if history.best_epoch is not None:
        metrics["best_epoch_median"] = float(np.median(history.best_epoch))
    if stacked is not None:
        metrics.update(stacked.metrics)
    rows, chosen, truth = selection_moves(cfg, members_inner, inner_set, members_fit, train, counts)
    # the (stacked) members' priced error there, the fit rows shrunk toward the cross-fitted target, on the
    # power the runner would send (clamped): what fine-tuning chooses its candidate on
    heating = selection_heating(rows, inner_set, train)
    selection_errors = sens.errors_mm(np.clip(chosen, *sent_bounds(train, inner_set)), truth, heating)
    metrics["selection_rmse_mm_priced"] = float(np.sqrt(np.mean(selection_errors**2))) if len(truth) else \
        float("nan")
    metrics["selection_moves"] = float(len(truth))
    return Fitted(model, arrays, history, seconds, members_val, members_inner, metrics, list(cfg.inputs),
                  selection_errors, chosen, truth, heating, members_fit, trained)
