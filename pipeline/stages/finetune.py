"""finetune: adapt the source material's promoted controller (nylon ``@champion``) to this material (nitinol).

The source ensemble's registered weights are re-expressed in this material's units by per-material normalization
(:mod:`pipeline.model.transfer`: every input feature by its unit, and the power range) and trained further on
``finetune.data_fraction`` of this material's training transitions, once per ``finetune.strategies`` (L2-SP toward the
source's weights, a frozen body with a refitted head) and ``finetune.priors``; each training is shrunk toward every one
of ``finetune.stack``'s targets in turn, and the (strategy, prior, stack) with the lowest displacement error on the
inner and out-of-bag moves is kept. The learning curve (``finetune.learning_curve``) then trains fine-tuned against
from-scratch ensembles at every fraction and seed, vectorized (one model per strategy, its priors side by side), each
fraction's strategy chosen on its points' inner and out-of-bag moves; its points at the data fraction and at 100 % are
the from-scratch comparisons (a fraction the curve lacks gets a full ensemble from scratch). Every candidate is a parent
run in this material's MLflow experiment; the kept one is written to ``models/<material>/`` and registered as
``controller-<material>@candidate``, so the evaluate and deploy stages take it from there. The source model and its
registry versions are only read.

Writes ``metrics/<material>/finetune.json`` (validation errors of the strategies, the comparisons and the curve),
``plots/<material>/finetune/`` and ``plots/<material>/learning_curve/``.
"""

from __future__ import annotations

import argparse
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline import experiment
from pipeline.config import Params, TrainSection
from pipeline.dataset import Dataset
from pipeline.errors import StageError
from pipeline.io import atomic_dir, write_json
from pipeline.model import artifact, training
from pipeline.model.artifact import ControllerArtifact
from pipeline.model.numpy_ensemble import feature_units, input_names, kernels, prior_of
from pipeline.model.tau_model import TauModel
from pipeline.paths import MaterialPaths
from pipeline.stages._cli import run_stage


def subset(data: Dataset, fraction: float, seed: int) -> Dataset:
    """A seeded share of the transitions, in the same heating/cooling proportions as the whole set (the learning
    curve's own draw, :func:`pipeline.model.learning_curve.subset_mask`)."""
    from pipeline.model.learning_curve import subset_mask

    return data.rows(subset_mask(data, fraction, seed))


def candidate_key(strategy: str, prior: str) -> str:
    """A fine-tuned candidate's name: its strategy, and ``+<prior>`` where it learns a prior's correction."""
    return strategy if prior == "none" else f"{strategy}+{prior}"


def resolved_priors(priors: Sequence[str], source_prior: str) -> list[str]:
    """``finetune.priors`` with ``source`` read as the source's own prior, each once, in order."""
    return list(dict.fromkeys(source_prior if p == "source" else p for p in priors))


def prepare_transfer(model: Any, strategy: str, head_layers: int) -> None:
    """``l2sp``: every layer trains, its L2 penalty pulling toward the source's weights; ``frozen``: the body is
    kept and only the last ``head_layers`` dense layers are refitted (with the usual L2); ``l2``: every layer trains
    with L2 toward zero (the earlier behaviour: the prior can be erased)."""
    from pipeline.model.ensemble import anchor_to_current, freeze_body

    if strategy == "l2sp":
        anchor_to_current(model)
    elif strategy == "frozen":
        freeze_body(model, head_layers)


def warm_for_prior(warm: dict[str, np.ndarray], source_prior: str, prior: str, data: Dataset) -> dict[str, np.ndarray]:
    """The transferred source arrays as the start of a network predicting for ``prior``: unchanged when the source
    predicts the same kind of quantity; otherwise its output is re-normalized to what it will learn on ``data``
    (the mean and std of the power, or of its correction to the prior), as a fresh model's would be, and the head
    learns the new quantity (with a frozen body: the source's features, a new read-out)."""
    if prior == source_prior:
        return warm
    return rescaled(warm, training.network_targets(data, training.prior_offsets(training.prior_curves(prior, data),
                                                                                   data)))


def rescaled(arrays: dict[str, np.ndarray], targets: np.ndarray) -> dict[str, np.ndarray]:
    """``arrays`` with the output layer scaled to ``targets`` (:func:`pipeline.model.training.output_scaling`)."""
    offset, scale = training.output_scaling(targets)
    return {**arrays, "y_offset": np.asarray(offset), "y_scale": np.asarray(scale)}


def curve_mean(curve: dict, arm: str, fraction: float) -> dict | None:
    """An arm's validation errors at ``fraction``, averaged over the curve's seeds (None when it has no such
    point)."""
    points = [p for p in curve["points"][arm] if abs(p["fraction"] - fraction) < 1e-9]
    if not points:
        return None
    return {"val_rmse_w": float(np.mean([p["val_rmse_w"] for p in points])),
            "val_rmse_mm_first_order": float(np.mean([p["val_rmse_mm_first_order"] for p in points])),
            "from": f"learning curve: mean of {len(points)} seeds × {curve['members_per_point']} members"}


def point_curves(prior: str, train_set: Dataset, points: list[Any]) -> list[dict[str, np.ndarray]]:
    """Every curve point's prior, fitted on its own subset's fit rows, as its ensemble trained alone would fit it
    (empty arrays without a prior)."""
    from pipeline.model.learning_curve import subset_mask

    return [training.prior_curves(prior, train_set.rows(subset_mask(train_set, point.fraction, point.seed))
                                  .fold("fit")) for point in points]


def point_offsets(prior: str, train_set: Dataset, val_set: Dataset, curves_per_point: list[dict[str, np.ndarray]],
                  members: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Every stacked member's prior power on the fit, validation and inner rows, (rows, points × members), from
    each point's :func:`point_curves` (None without a prior)."""
    if prior == "none":
        return None
    fit_all, inner_all = train_set.fold("fit"), train_set.fold("inner")
    columns: list[list[np.ndarray]] = [[], [], []]
    for curves in curves_per_point:
        for out, rows in zip(columns, (fit_all, val_set, inner_all)):
            out.append(np.repeat(training.prior_offsets(curves, rows)[:, None], members, axis=1))
    fit_off, val_off, inner_off = (np.hstack(c) for c in columns)
    return fit_off, val_off, inner_off


def point_judged_offsets(prior: str, train_set: Dataset, st: Any,
                         fit_offsets: np.ndarray | None) -> np.ndarray | None:
    """Every stacked member's prior power on the fit rows as the members that left a row out judge it: from its
    point's curves with the row's power pair left out (:func:`pipeline.model.stack.branch_left_out` on the point's
    own subset), where those exist, else the point's own; the point's curves saw the row's label, so they would
    flatter its out-of-bag score (as :func:`pipeline.model.training.judged_offsets` keeps from the deployed
    candidate's). None without a prior."""
    if prior == "none" or fit_offsets is None:
        return fit_offsets
    from pipeline.dataset import pair_key
    from pipeline.model.stack import branch_left_out

    fit_all = train_set.fold("fit")
    judged = np.array(fit_offsets, dtype=float, copy=True)
    for k in range(len(st.points)):
        rows = np.flatnonzero(st.fit_subsets[:, k])
        if not len(rows):
            continue
        sub = fit_all.rows(st.fit_subsets[:, k])
        crossed = branch_left_out(sub, pair_key(sub.context).to_numpy())
        cols = st.columns(k)
        judged[rows, cols] = np.where(np.isfinite(crossed)[:, None], crossed[:, None], judged[rows, cols])
    return judged


@dataclass
class CurveChoice:
    """One arm of the learning curve after each fraction chose among its options: the option per fraction, the
    scores and moves it was chosen on, every point's validation powers and every point's ensemble as it runs alone."""

    by_fraction: dict[float, str]
    scores: dict[float, dict[str, float]]
    moves: dict[float, int]
    val: np.ndarray
    points: list[dict[str, np.ndarray]]

    def report(self, unit: str, prefix: str) -> dict:
        """The scores and moves, as ``finetune.json: learning_curve`` keeps them."""
        return {f"{prefix}selection_rmse_{unit}_by_fraction": {
                    f"{f:g}": {k: round(v, 6) if np.isfinite(v) else None for k, v in by.items()}
                    for f, by in self.scores.items()},
                f"{prefix}selection_moves_by_fraction": {f"{f:g}": n for f, n in self.moves.items()}}


@dataclass
class CurveOption:
    """One option's members (a strategy with a prior) out of the model :func:`learning_curve` trained it in with the
    others of its strategy: their arrays, their validation and inner powers, and their fit-row powers as the members
    that left a row out judge it."""

    arrays: dict[str, np.ndarray]
    members_val: np.ndarray
    members_inner: np.ndarray | None
    judged_fit: np.ndarray


@dataclass
class CurveArm:
    """The options one arm of the learning curve trained (a strategy with a prior), all on the same
    :class:`~pipeline.model.learning_curve.Stack`."""

    options: dict[str, CurveOption] = field(default_factory=dict)
    kind: dict[str, str] = field(default_factory=dict)
    prior: dict[str, str] = field(default_factory=dict)

    def add(self, key: str, kind: str, prior: str, option: CurveOption) -> None:
        self.options[key], self.kind[key], self.prior[key] = option, kind, prior

    def choose(self, st: Any, metric: Any, inner: Dataset, fit: Dataset, default: str,
               curves: dict[str, list[dict[str, np.ndarray]]]) -> CurveChoice:
        """Each fraction's option of lowest ``metric`` on its points' inner and out-of-bag moves (``default`` where
        none can be scored), and every point's ensemble from its fraction's option, with that prior's ``curves``."""
        from pipeline.model import learning_curve as lc

        scores, moves = lc.selection_scores(st, {k: o.members_inner for k, o in self.options.items()}, inner.targets,
                                            metric, {k: o.judged_fit for k, o in self.options.items()}, fit.targets,
                                            training.heating_moves(inner.context), training.heating_moves(fit.context))
        by_fraction = lc.choose_by_fraction(scores, default)
        val = lc.compose_val(st, by_fraction, {k: o.members_val for k, o in self.options.items()})
        points = [lc.point_arrays(self.options[by_fraction[p.fraction]].arrays, k, st.members,
                                  curves[self.prior[by_fraction[p.fraction]]][k]) for k, p in enumerate(st.points)]
        return CurveChoice(by_fraction, scores, moves, val, points)


def train_together(train_set: Dataset, val_set: Dataset, st: Any, kind: str,
                   starts: dict[str, tuple[str, dict[str, np.ndarray]]],
                   offsets: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray] | None], l2: np.ndarray,
                   schedule: TrainSection, epochs: int, learning_rate: float, head_layers: int, label: str,
                   show_progress: bool = False) -> dict[str, CurveOption]:
    """Every option of ``starts`` (key → its prior and its starting arrays, one :class:`~pipeline.model.
    learning_curve.Stack`'s members each) trained side by side in one vectorized model on ``train_set``'s fit rows
    (``kind``: the transfer strategy, :func:`prepare_transfer`, or ``scratch``): on the same stack ``st``, each with
    its prior's ``offsets`` (:func:`point_offsets`, None without a prior) and its own output scaling, every member with
    its ``l2`` (one per member of a stack). The members never interact, so each option trains as it would alone (a
    test trains two together and alone), and one model of twice the members costs a little less than two (each
    model's compilation and step overhead: 1.06× at 3000 epochs, benchmarks/stack_members.py)."""
    from pipeline.model.ensemble import ensemble_from_arrays
    from pipeline.model.numpy_ensemble import join_members, take_members

    fit_all, inner_all = train_set.fold("fit"), train_set.fold("inner")
    n, k = st.counts.shape[1], len(starts)
    model = ensemble_from_arrays(join_members([start for _, start in starts.values()]), np.tile(l2, k),
                                 schedule.seed)
    prepare_transfer(model, kind, head_layers)
    zeros = tuple(np.zeros((len(rows), n)) for rows in (fit_all, val_set, inner_all))
    offs = {key: offsets[prior] or zeros for key, (prior, _) in starts.items()}
    joined = tuple(np.hstack([off[i] for off in offs.values()]) for i in range(3))
    # the priors travel as the offsets: the schedule's own prior is not fitted again
    fitted = training.fit(model, fit_all, val_set, np.tile(st.counts, (1, k)),
                          schedule.model_copy(update={"prior": "none"}), epochs, learning_rate, label, show_progress,
                          inner=inner_all, inner_weights=np.tile(st.inner_weights, (1, k)),
                          offsets=(joined[0], joined[1], joined[2]))
    out = {}
    for j, (key, (prior, _)) in enumerate(starts.items()):
        cols = slice(j * n, (j + 1) * n)
        fit_powers = fitted.members_fit[:, cols]
        own = offsets[prior]
        judged = point_judged_offsets(prior, train_set, st, None if own is None else own[0])
        out[key] = CurveOption(take_members(fitted.arrays, cols), fitted.members_val[:, cols],
                               None if fitted.members_inner is None else fitted.members_inner[:, cols],
                               fit_powers if judged is None else fit_powers - offs[key][0] + judged)
    return out


def learning_curve(params: Params, paths: MaterialPaths, train_set: Dataset, val_set: Dataset,
                   warm: dict[str, np.ndarray], source_l2: np.ndarray, strategy: str,
                   show_progress: bool, tcfg: TrainSection, source_prior: str = "none") -> dict | None:
    """Fine-tuned (``strategy``, from the transferred source ``warm``) against from-scratch at every fraction and
    seed of ``finetune.learning_curve``, vectorized (:mod:`pipeline.model.learning_curve`; a strategy's priors in one
    model); validation RMSE per point with CIs, the paired gap per fraction, and ``plots/<m>/learning_curve/``. ``tcfg``
    is the train section the curve trains with: the source's inputs and the chosen prior (``source_prior`` is the
    source's own: where they differ, the stack's output is re-normalized on the curve's fit rows, as the from-scratch
    arm's is). With ``strategy: per_fraction`` both arms are trained with every prior of ``finetune.priors`` (the
    fine-tuned one also with every strategy), and each fraction of each arm keeps the option its points' inner and
    out-of-bag moves score lowest: the from-scratch baseline gets the choice the transfer gets."""
    import time

    from pipeline.model import learning_curve as lc
    from pipeline.model.ensemble import export_arrays
    from pipeline.plots import save
    from pipeline.plots import training as training_plots

    cfg = params.finetune
    spec = cfg.learning_curve
    if not spec.fractions:
        return None
    points = [lc.CurvePoint(f, s) for f in spec.fractions for s in spec.seeds]
    size, m = len(points), spec.members

    def row_weights(sub: Dataset) -> np.ndarray:  # the displacement loss from the point's own data
        fit_rows = sub.fold("fit")
        if tcfg.loss != "displacement" or not len(fit_rows):
            return np.ones(len(sub))
        return training.sensitivity(tcfg, fit_rows).weights_of(sub, fit_rows)

    fit_all, inner_all = train_set.fold("fit"), train_set.fold("inner")
    # the loss weights are already in the counts: the stack trains on them as given
    stacked = tcfg.model_copy(update={"loss": "power", "members": size * m, "calibration_coverage": 0.0})
    started = time.perf_counter()
    units = training.bootstrap_units(train_set, tcfg.bootstrap)
    per_fraction = spec.strategy == "per_fraction"
    # every prior of finetune.priors in both arms (the chosen one first: the default where nothing can choose), each
    # point's prior fitted on its own subset; with strategy: candidate, the deployed candidate's alone
    priors = list(dict.fromkeys([tcfg.prior, *resolved_priors(cfg.priors, source_prior)])) if per_fraction \
        else [tcfg.prior]
    curves = {p: point_curves(p, train_set, points) for p in priors}
    offsets = {p: point_offsets(p, train_set, val_set, curves[p], m) for p in priors}
    sens = training.sensitivity(tcfg, fit_all)
    metric = training.loss_metric(tcfg, sens, training.sent_bounds(fit_all, inner_all))

    # fine-tuned: the strategy (and prior) that suits a fraction can depend on its size (a frozen body where data are
    # scarce, L2-SP where they are plenty), so each fraction chooses its own, as the deployed candidate is chosen.
    # Each strategy trains every prior in one model (the same layers train; the output scaling is each prior's own)
    fine_stack = lc.stack(train_set, points, m, cfg.seed, row_weights, units)
    fine_schedule = stacked.model_copy(update={"lr_decay_epochs": cfg.lr_decay_epochs})  # fine-tuning's own
    strategies = list(dict.fromkeys(cfg.strategies)) if per_fraction else [strategy]
    starts: dict[str, dict[str, np.ndarray]] = {}
    for prior in priors:
        start = lc.tile_members(warm, m, size)
        if prior != source_prior:  # the head learns another quantity: its scale from the rows the stack sees
            off = offsets[prior]
            start = rescaled(start, training.network_targets(fit_all, off[0] if off is not None
                                                             else np.zeros(len(fit_all))))
        starts[prior] = start
    trained: dict[str, CurveOption] = {}
    for kind in strategies:
        keys = {candidate_key(kind, prior): (prior, starts[prior]) for prior in priors}
        trained |= train_together(train_set, val_set, fine_stack, kind, keys, offsets, np.tile(source_l2[:m], size),
                                  fine_schedule, cfg.epochs, cfg.learning_rate, cfg.head_layers,
                                  f"learning curve: {size} fine-tuned ensembles ({', '.join(keys)})", show_progress)
    fine = CurveArm()
    for prior in priors:  # the options in their order of preference (a tie goes to the first)
        for kind in strategies:
            fine.add(candidate_key(kind, prior), kind, prior, trained[candidate_key(kind, prior)])
    # from scratch, the baseline the transfer is judged against, gets the same choice of prior: a network that learns
    # nitinol's power from scratch on a few moves is weak, one that learns the correction to the branch curves is not
    # (inner 0.353 against 0.141 mm, benchmarks/model_sweep.py). Every prior's members start as a fresh model of that
    # prior alone would (the same draws), and all train in one model
    scratch_stack = lc.stack(train_set, points, m, tcfg.seed, row_weights, units)
    draws = training.draw_members(stacked, fit_all, tcfg.seed)
    fresh = {}
    for prior in priors:
        own = offsets[prior]
        model = training.fresh_model(stacked.model_copy(update={"prior": prior}), fit_all, draws.l2, tcfg.seed,
                                     None if own is None else own[0])
        fresh[prior] = (prior, export_arrays(model))
    label = f"learning curve: {size} from-scratch ensembles" + (f" (priors {', '.join(priors)})" if len(priors) > 1
                                                                 else "")
    scratch = CurveArm()
    for prior, option in train_together(train_set, val_set, scratch_stack, "scratch", fresh, offsets, draws.l2, stacked,
                                        tcfg.epochs, tcfg.learning_rate, cfg.head_layers, label, show_progress).items():
        scratch.add(prior, "scratch", prior, option)
    # each fraction's choice is made on the moves its members never saw, inner and out-of-bag, as the deployed
    # candidate's is: a 2-member point has a handful of inner moves (3 at 10 % of nitinol) and dozens left out
    fine_choice = fine.choose(fine_stack, metric, inner_all, fit_all, candidate_key(strategy, tcfg.prior), curves)
    scratch_choice = scratch.choose(scratch_stack, metric, inner_all, fit_all, tcfg.prior, curves)
    by_fraction, prior_by_fraction = fine_choice.by_fraction, scratch_choice.by_fraction
    arms = {"finetune": (fine_stack, fine_choice.val), "scratch": (scratch_stack, scratch_choice.val)}
    seconds = time.perf_counter() - started
    slope = sens.at(val_set.targets, training.heating_moves(val_set.context))
    conf, resamples = params.evaluate.gate.confidence, min(params.evaluate.gate.resamples, 1999)
    rows = {arm: lc.point_metrics(val, val_set.targets, slope, st, conf, resamples, seed=i * 100)
            for i, (arm, (st, val)) in enumerate(arms.items())}
    for row in rows["finetune"]:
        key = by_fraction[row["fraction"]]
        row["strategy"], row["prior"] = fine.kind[key], fine.prior[key]
    for row in rows["scratch"]:
        row["prior"] = prior_by_fraction[row["fraction"]]
    paired = lc.paired_by_fraction(fine_choice.val, scratch_choice.val, val_set.targets, fine_stack, scratch_stack,
                                   conf, resamples, seed=7)
    with atomic_dir(paths.plots("learning_curve")) as folder:
        frame = training_plots.curve_frame(rows)
        frame.to_csv(folder / "learning_curve.csv", index=False, float_format="%.6g")
        save(training_plots.learning_curve(frame), folder / "learning_curve.png")
    # every point's ensemble beside the controller, so the evaluate stage runs the curve on the bench too
    with atomic_dir(paths.model / lc.CURVE_DIR) as folder:
        lc.save_points(folder, {"finetune": (fine_stack, fine_choice.points),
                                "scratch": (scratch_stack, scratch_choice.points)})
    unit = "mm" if tcfg.loss == "displacement" else "w"
    priced = f"mm, priced by train.sensitivity: {tcfg.sensitivity}" if unit == "mm" else "W"
    goal = spec.goal_fraction if spec.goal_fraction is not None else cfg.data_fraction
    return {"points": rows, "paired": paired, "members_per_point": m, "strategy": strategy, "prior": tcfg.prior,
            "goal_fraction": goal,
            # each fraction's fine-tuned candidate: its strategy, and "+branch" where it learns the branch correction
            "strategy_by_fraction": {f"{f:g}": s for f, s in by_fraction.items()},
            "strategy_chosen_by": f"lowest RMSE ({priced}) of the fraction's points on their inner and out-of-bag "
                                  "moves, pooled over its seeds" if len(fine.kind) > 1 else "the deployed candidate's",
            **fine_choice.report(unit, ""),
            "scratch_prior_by_fraction": {f"{f:g}": p for f, p in prior_by_fraction.items()},
            "scratch_prior_chosen_by": f"lowest RMSE ({priced}) of the fraction's from-scratch points on their "
                                       "inner and out-of-bag moves, pooled over its seeds"
                                       if len(priors) > 1 else "the fine-tuned arm's",
            **scratch_choice.report(unit, "scratch_"),
            "fine_tune_epochs": cfg.epochs, "scratch_epochs": tcfg.epochs, "seconds": round(seconds, 1),
            "bench": f"the evaluate stage runs every point on the bench: metrics/{paths.material}/evaluate.json: "
                     "learning_curve"}


def finetune(params: Params, paths: MaterialPaths, show_progress: bool = True) -> dict:
    material, cfg, tcfg = params.bench.material, params.finetune, params.train
    if cfg.source_material == material:
        raise StageError(f"finetune.source_material is {material} itself: fine-tuning needs another material")
    train_set, val_set = training.load_datasets(paths.dataset)
    training.check_datasets(train_set, val_set, 1)
    few = subset(train_set, cfg.data_fraction, cfg.seed)
    if int((few.context.fold == "fit").sum()) < cfg.min_samples:
        raise StageError(f"finetune.data_fraction {cfg.data_fraction} leaves {len(few.fold('fit'))} transitions to "
                         f"train on (fewer than "
                         f"finetune.min_samples = {cfg.min_samples}); raise it or record more")
    training.setup_tensorflow(tcfg)
    from pipeline.model.ensemble import ensemble_from_arrays
    from pipeline.model.transfer import MaterialScale, transfer_scaling

    experiment.configure_mlflow()
    import mlflow

    source_name = cfg.source.model_name(cfg.source_material)
    source_paths = MaterialPaths(cfg.source_material, paths.root)
    src = artifact.resolve(mlflow.MlflowClient(), source_name, cfg.source.alias, cfg.source.force,
                           cfg.source.fallback_alias, "finetune.source.force",
                           experiment.gate_report(source_paths.verdict))
    with tempfile.TemporaryDirectory() as tmp:
        source = ControllerArtifact.from_files(artifact.download(src, Path(tmp)))
    # the source's own inputs (an older model without the record took the paper's): the target data must supply
    # exactly those features, in the same order
    source_inputs = list(source.envelope.get("inputs", ["paper"]))
    # … and its prior: a residual source is fine-tuned (and compared from scratch) as a residual model, whose prior
    # is fitted on this material's own rows
    # The source's stack (train.stack) is not carried over (transfer_scaling drops it: a GP on the source's moves);
    # every candidate gets finetune.stack's, fitted on this material's fraction
    tcfg = tcfg.model_copy(update={"inputs": source_inputs, "prior": prior_of(source.arrays),
                                   "stack": cfg.stack[0]})
    training.check_datasets(train_set, val_set, 1, source_inputs)
    features = source.envelope.get("features") or input_names(source_inputs, train_set.inputs.shape[1], 0)
    target_env = training.training_envelope(train_set, source_inputs)
    if target_env["features"] != features:
        raise StageError(f"{source_name} takes the inputs {source_inputs} as {len(features)} features; "
                         f"{material}'s dataset gives {len(target_env['features'])} (points or history depth differ)")
    # the normalization constants: the ranges of the material's protocol (its power levels, dwells and the stroke
    # they produce), which the whole training set spans; the fine-tuning itself sees only the fraction
    warm = transfer_scaling(source.arrays, MaterialScale.from_envelope(source.envelope),
                            MaterialScale.from_envelope(target_env), feature_units(features))
    src_members = source.arrays["kernel_0"].shape[0]
    src_l2 = source.metadata.get("l2")
    experiment_id = experiment.get_or_create_experiment(material)
    data_hash = experiment.dvc_output_hash(paths, paths.dataset)
    common_tags = {**experiment.provenance_tags("finetune", material), "dvc_data_hash": data_hash or "unrecorded"}
    results: dict[str, dict] = {}

    # 1. fine-tune the source's weights on the fraction, once per strategy; the inner set chooses which is kept
    few_fit, few_inner = few.fold("fit"), few.fold("inner")
    members = training.draw_members(tcfg.model_copy(update={"members": src_members}), few_fit, cfg.seed)
    if src_l2 is not None and len(src_l2) == src_members:
        members.l2 = np.asarray(src_l2, dtype=float)  # every member keeps its own regularization
    sens = training.sensitivity(tcfg, few_fit)
    source_prior = tcfg.prior
    priors = resolved_priors(cfg.priors, source_prior)
    candidates: dict[str, tuple[str, training.Fitted, float]] = {}
    kinds: dict[str, tuple[str, str, str]] = {}  # candidate → (strategy, prior, stack)
    stacks = list(dict.fromkeys(cfg.stack))
    for prior, strategy in ((p, s) for p in priors for s in cfg.strategies):
        key = candidate_key(strategy, prior)
        pcfg = tcfg.model_copy(update={"prior": prior, "lr_decay_epochs": cfg.lr_decay_epochs})
        model = ensemble_from_arrays(warm_for_prior(warm, source_prior, prior, few_fit), members.l2, tcfg.seed)
        prepare_transfer(model, strategy, cfg.head_layers)
        start_kernels = [np.asarray(w) for w in model.get_layer("hidden_0").get_weights()]
        with mlflow.start_run(experiment_id=experiment_id, run_name=f"finetune-{key.replace('+', '-')}-from-"
                                                                    f"{cfg.source_material}") as run:
            mlflow.set_tags({**common_tags, "role": "ensemble", "variant": "finetune", "strategy": strategy,
                             "prior": prior,
                             "source_model": f"{source_name}/{src.version}",
                             "source_alias": src.alias + (" (forced: not promoted)" if src.forced else "")})
            mlflow.log_params({"data_fraction": cfg.data_fraction, "epochs": cfg.epochs,
                               "learning_rate": cfg.learning_rate, "strategy": strategy, "prior": prior,
                               "head_layers": cfg.head_layers, "train_samples": len(few_fit),
                               "inner_samples": len(few_inner), "val_samples": len(val_set), "seed": cfg.seed,
                               "source_model": source_name, "source_version": src.version})
            first = training.fit(model, few_fit, val_set, members.counts, pcfg, cfg.epochs, cfg.learning_rate,
                                 f"finetune ({key}) {material} from {cfg.source_material}", show_progress,
                                 inner=few_inner)
            moved_w = float(np.abs(np.asarray(first.model.get_layer("hidden_0").get_weights()[0])
                                   - start_kernels[0]).max())
            # one training, every stack kind: the stack shrinks the trained members, it does not train them
            assert first.trained is not None
            for kind in stacks:
                fitted = first if kind == pcfg.stack else \
                    training.assess(first.trained, pcfg.model_copy(update={"stack": kind}))
                # the members as judged on the inner moves: shrunk toward the fit rows' target (with stack_refit the
                # bundle's was refitted on these very moves)
                inner = fitted.members_inner.mean(axis=1) if fitted.members_inner is not None and len(few_inner) \
                    else None
                fitted.metrics["inner_rmse_mm_priced"] = sens.rmse_mm(inner, few_inner.targets,
                                                                      training.heating_moves(few_inner.context)) \
                    if inner is not None else float("nan")
                fitted.metrics["weights_moved_from_source"] = moved_w
                # chosen on the inner and the out-of-bag moves (training.selection_moves): a fraction's inner set
                # is a handful of moves (3 of nitinol's 42 at 25 %), too few to tell the candidates apart
                score = fitted.metrics["selection_rmse_mm_priced"]
                name = key if len(stacks) == 1 else f"{key}, stack {kind}"
                mlflow.log_metrics(fitted.metrics if len(stacks) == 1 else
                                   {f"stack_{kind}/{m}": v for m, v in fitted.metrics.items()})
                kinds[name] = (strategy, prior, kind)
                candidates[name] = (run.info.run_id, fitted, score)
    scored = {k: v[2] for k, v in candidates.items() if np.isfinite(v[2])}
    # without inner or out-of-bag moves nothing can be chosen on: the first candidate listed is kept, and said so
    best = min(scored, key=scored.__getitem__) if scored else next(iter(candidates))
    chosen, chosen_prior, chosen_stack = kinds[best]
    # the curve and the from-scratch comparisons follow the chosen prior (the curve is never stacked)
    tcfg = tcfg.model_copy(update={"prior": chosen_prior, "stack": chosen_stack})
    chosen_by = "lowest displacement error on the inner and out-of-bag moves" if scored else \
        "first listed (the fraction has no inner or out-of-bag moves)"
    run_id, fitted, _ = candidates[best]
    with mlflow.start_run(run_id=run_id):
        mlflow.set_tag("chosen_on", "inner and out-of-bag moves")
        tau_model = TauModel().fit(few.context, params.denoise.max_delay_s)
        fitted.metrics.update({f"tau_model_{k}": v for k, v in tau_model.evaluate(val_set.context).items()})
        version, _ = experiment.publish(fitted, members, few, val_set, tau_model, paths, "finetune", cfg.registry,
                                        experiment_id, run_id,
                                        {"widths": [int(k.shape[2]) for k in kernels(warm)[:-1]],
                                         "features": len(features), "epochs": cfg.epochs, "seed": cfg.seed,
                                         "data_hash": data_hash, "data_fraction": cfg.data_fraction,
                                         "transfer_goal_fraction": cfg.learning_curve.goal_fraction
                                         if cfg.learning_curve.goal_fraction is not None else cfg.data_fraction,
                                         "strategy": chosen, "prior": chosen_prior, "stack": chosen_stack,
                                         "origin": f"fine-tuned ({best}) from {source_name} v{src.version} "
                                                   f"@{src.alias}" + (" (forced: not promoted)" if src.forced else ""),
                                         "data_ids": few.sample_ids})
    results["finetune"] = {**fitted.metrics, "seconds": fitted.seconds, "samples": len(few)}
    strategies = {k: {"selection_rmse_mm_priced": round(score, 6) if np.isfinite(score) else None,
                      **{m: round(float(f.metrics[m]), 6) for m in ("selection_moves", "inner_rmse_mm_priced",
                                                                    "inner_rmse_w", "val_rmse_w",
                                                                    "val_rmse_mm_priced", "stack_weight",
                                                                    "stack_weight_heating", "stack_weight_cooling",
                                                                    "weights_moved_from_source")
                         if m in f.metrics and np.isfinite(f.metrics[m])},
                      "seconds": round(f.seconds, 1)} for k, (_, f, score) in candidates.items()}
    moved = fitted.metrics["weights_moved_from_source"]

    # 2. the learning curve: every (fraction, seed) fine-tuned and from scratch, one model per strategy
    # its ensembles are not stacked: each point's members share one model with every other point's, and a stack
    # is fitted per ensemble
    curve = learning_curve(params, paths, train_set, val_set, warm, members.l2, chosen, show_progress,
                           tcfg.model_copy(update={"stack": "none"}), source_prior)

    # 3. from scratch, the train section's full schedule, on the same fraction and on all the data: the curve's
    # points there when it has them (the mean over its seeds), else one full ensemble each
    for variant, data, fraction in (("scratch_same_data", few, cfg.data_fraction), ("scratch_all_data", train_set,
                                                                                    1.0)):
        from_curve = curve_mean(curve, "scratch", fraction) if curve else None
        if from_curve is not None:
            results[variant] = {**from_curve, "samples": len(data)}
            continue
        data_fit, data_inner = data.fold("fit"), data.fold("inner")
        draws = training.draw_members(tcfg, data_fit, tcfg.seed)
        scratch_model = training.fresh_model(tcfg, data_fit, draws.l2, tcfg.seed)
        with mlflow.start_run(experiment_id=experiment_id, run_name=f"{variant.replace('_', '-')}-{material}"):
            mlflow.set_tags({**common_tags, "role": "comparison", "variant": variant})
            mlflow.log_params({"epochs": tcfg.epochs, "learning_rate": tcfg.learning_rate, "train_samples": len(data),
                               "val_samples": len(val_set), "members": tcfg.members})
            scratch = training.fit(scratch_model, data_fit, val_set, draws.counts, tcfg, tcfg.epochs,
                                   tcfg.learning_rate, f"{variant.replace('_', ' ')}", show_progress, inner=data_inner)
            mlflow.log_metrics({**scratch.metrics, "train_seconds": scratch.seconds})
            experiment.log_datasets(data, val_set, paths, variant.replace("_", "-"))
        results[variant] = {**scratch.metrics, "seconds": scratch.seconds, "samples": len(data)}
    if curve:
        same = curve_mean(curve, "finetune", cfg.data_fraction)
        if same is not None:
            results["curve_finetune_same_data"] = same

    out = {"material": material, "source_model": source_name, "source_version": src.version,
           "source_alias": src.alias, "source_forced": src.forced,
           "source_gate": experiment.gate_report(source_paths.verdict) or "passed",
           # an envelope from before session 29 spans the fitted asymptotes: the transfer then maps another range
           "source_envelope": source.envelope.get("displacement_from", "fitted starts and asymptotes"),
           "data_fraction": cfg.data_fraction,
           "finetune_val_rmse_w": round(results["finetune"]["val_rmse_w"], 6),
           "scratch_same_data_val_rmse_w": round(results["scratch_same_data"]["val_rmse_w"], 6),
           "scratch_all_data_val_rmse_w": round(results["scratch_all_data"]["val_rmse_w"], 6),
           "weights_moved_from_source": round(moved, 6), "candidate": best, "strategy": chosen,
           "prior": chosen_prior, "source_prior": source_prior, "stack": chosen_stack, "stacks": stacks,
           "stack_weight": fitted.metrics.get("stack_weight"), "strategy_chosen_by": chosen_by,
           "strategies": strategies,
           "variants": {k: {m: round(float(v), 6) if isinstance(v, (int, float)) else v for m, v in r.items()}
                        for k, r in results.items()},
           "learning_curve": curve,
           "registered_model": cfg.registry.model_name(material), "registered_version": version,
           "alias": cfg.registry.alias}
    write_json(paths.metrics("finetune"), out)
    return out


def main(argv: list[str] | None = None) -> int:
    def body(params: Params, paths: MaterialPaths, args: argparse.Namespace) -> None:
        m = finetune(params, paths, show_progress=not args.quiet)
        if m["source_forced"]:
            print(f"finetune: WARNING: the source {m['source_model']} is not promoted ({m['source_gate']}); "
                  f"fine-tuning its @{m['source_alias']} version")
        if m["source_envelope"] != artifact.MEASURED:
            print(f"finetune: WARNING: the source's envelope spans its {m['source_envelope']}, not the displacements "
                  "it measured: the transfer maps that range onto this material's (retrain the source to compare)")
        print(f"finetune: {m['material']} from {m['source_model']} v{m['source_version']} on "
              f"{m['data_fraction']:.0%} of the data: validation RMSE {m['finetune_val_rmse_w']:.4f} W; from scratch "
              f"on the same data {m['scratch_same_data_val_rmse_w']:.4f} W, on all the data "
              f"{m['scratch_all_data_val_rmse_w']:.4f} W; registered {m['registered_model']} "
              f"v{m['registered_version']} @{m['alias']}")

    return run_stage("finetune", __doc__.split("\n")[0], body, argv, progress=True)


if __name__ == "__main__":
    raise SystemExit(main())
