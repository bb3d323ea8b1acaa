"""evaluate: the ensemble against the controllers a practitioner would use, on the bench, and the promotion gate.

Targets (``evaluate.seeds`` draws of held-out validation moves plus off-grid moves) are run five times from the same
preconditioned states, with the same noise seeds for every controller: the ensemble, the static and branch-aware
inverses, a Gaussian-process regression and an identified heat balance + generalized Prandtl–Ishlinskii model
(:mod:`pipeline.control.baselines`; all fitted on exactly the data the ensemble had), and the oracle, the best
constant power found on the bench (the floor). Sequences of setpoints are planned by the runner's own planner and
run five times per controller. Every run goes through the virtual rig, the runner's executor on its sim driver
(:mod:`pipeline.control.virtual_rig`): this stage never calls the simulator itself. Statistics: bootstrap 95 % CIs
over targets, paired differences against the ensemble, wins (:mod:`pipeline.control.statistics`). The gate promotes
the evaluated registry version to ``@champion`` only when the ensemble is significantly better than
``gate.must_beat``, not significantly worse than ``gate.not_worse_than`` and within ``gate.max_floor_ratio`` of the
oracle; otherwise it says which condition failed, with the numbers.

Reads ``models/<material>/``, the dataset, the time series and segments (for the model baseline); writes
``metrics/<material>/evaluate.json``, ``data/processed/<material>/evaluate/`` (``targets.parquet``, ``runs.parquet``,
``sequences.parquet``, ``verdict.json``, and ``evaluation_plan.json``: the targets with every controller's planned
power, which deploy ships to the rig) and ``plots/<material>/evaluate/``; logs to the model's MLflow run.

With ``evaluate.source: recorded`` the runs are not simulated: the sessions a rig recorded from the plan
(``runner.py record --protocol evaluation``, under ``evaluate.recorded_dir/<material>/``) are tracked, synchronized and
scored with the same statistics and gate (:mod:`pipeline.control.recorded`; the floor is then the runs'
repeatability, as no oracle can be searched on a rig).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from pipeline import experiment
from pipeline.bench import bench_for, protocols
from pipeline.config import Params
from pipeline.control.baselines import BranchInverse, GPInverse, ModelInverse, StaticInverse
from pipeline.control.comparison import (
    ALL,
    DEPLOYABLE,
    TargetJob,
    camera_agreement,
    evaluate_target,
    make_targets,
    measured_moves,
    offgrid_inside,
    paper_view,
    score,
)
from pipeline.control.evaluation import CameraErrorModel, aggregate, child_seed, identify_camera_error
from pipeline.control.identified import session_series
from pipeline.control.recorded import (
    evaluation_plan,
    plan_from_protocol,
    recorded_results,
    score_recorded,
    session_runs,
)
from pipeline.control.sequences import ProgramRun, make_programs, run_program, run_program_oracle, start_program
from pipeline.control.statistics import paired_difference_ci, rms
from pipeline.control.virtual_rig import VirtualRig
from pipeline.dataset import Dataset, read_dataset
from pipeline.errors import StageError
from pipeline.fit import SEGMENT_COLUMNS
from pipeline.io import atomic_dir, read_checked_parquet, write_json
from pipeline.model.artifact import ControllerArtifact
from pipeline.model.learning_curve import bench_points, load_points
from pipeline.model.numpy_ensemble import NumpyEnsemble
from pipeline.parallel import Progress, run_parallel
from pipeline.paths import MaterialPaths
from pipeline.plots import evaluate as figures
from pipeline.plots import save
from pipeline.plots import training as training_figures
from pipeline.resampling import TIMESERIES_COLUMNS
from pipeline.runner import Bundle, EnsemblePower, Setpoint, make_plan
from pipeline.runner.evaluation_plan import PLAN_FILE
from pipeline.stages._cli import run_stage


def model_data(train: Dataset, metadata: dict) -> Dataset:
    """The training rows the evaluated model had (its ``data_ids``; all of them for an older model)."""
    ids = metadata.get("data_ids")
    if not ids:
        return train
    keep = train.context.sample_id.isin(set(ids))
    if not keep.any():
        raise StageError("models/<material>/metadata.json: none of its data_ids is in the training set (retrain)")
    return train.rows(keep)


def fit_baselines(params: Params, paths: MaterialPaths, data: Dataset, power_range: tuple[float, float]) -> dict:
    """Every baseline fitted on ``data`` (the model baseline on those transitions' windows of the time series)."""
    cfg = params.evaluate
    ctx = data.context
    segments = read_checked_parquet(paths.denoise / "segments.parquet", SEGMENT_COLUMNS,
                                    "run the denoise stage first", StageError).to_pandas()
    segments["sample_id"] = segments.session + "/" + segments["index"].astype(str)
    chosen = segments[segments.sample_id.isin(set(ctx.sample_id))]
    sessions = []
    for name, group in chosen.groupby("session"):
        series = read_checked_parquet(paths.timeseries / f"{name}.parquet", TIMESERIES_COLUMNS,
                                      "run the resample stage first", StageError).to_pandas()
        sessions.append(session_series(name, series, list(zip(group.t0_s, group.duration_s))))
    return {"static": StaticInverse().fit(ctx), "branch": BranchInverse().fit(ctx),
            "gp": GPInverse(cfg.gp_restarts).fit(ctx),
            "model": ModelInverse(cfg.model_radii, cfg.model_knots).fit(sessions, power_range,
                                                                        float(ctx.tau_s.median()))}


def _target_job(job: TargetJob, progress: Progress | None) -> dict:
    result = evaluate_target(job)
    if progress:
        progress(1)
    return result


def _program_job(job: dict, progress: Progress | None) -> list[ProgramRun]:
    rig = VirtualRig(*bench_for(job["bench"], job["specimen"]), job["bundle"].max_power_w)
    cfg = job["cfg"]
    root = np.random.SeedSequence([cfg.sequences.seed, job["index"]])
    seeds = [child_seed(root, r) for r in range(cfg.runs)]
    start = start_program(rig, job["program"], cfg.runs, cfg.precondition_s, seeds, job["error_model"],
                          job["start_dose_j"])
    runs = [run_program(rig, job["bundle"], job["program"], start, model, cfg.precondition_s, seeds,
                        job["error_model"]) for model in job["controllers"]]
    if job["floor"]:  # the floor along the program: each move's best constant power from the runs' own states
        lo, hi = job["power_range"]
        candidates = [[run.steps[k].power_w for run in runs] for k in range(len(runs[0].steps))]
        runs.append(run_program_oracle(rig, start, runs[0], candidates, seeds, job["error_model"], (lo, hi),
                                       cfg.oracle_tolerance * (hi - lo)))
    if progress:
        progress(1)
    return runs


@dataclass
class Experiment:
    """Everything the targets and programs of one specimen share."""

    params: Params
    bundle: Bundle
    baselines: dict
    error_model: CameraErrorModel
    power_range: tuple[float, float]
    curve: list[dict] = field(default_factory=list)  # the learning curve's ensembles (name, arrays, …), if any


def run_specimen(exp: Experiment, specimen: int, dose_j: float, targets: list, programs: list, label: str,
                 camera_check: int, show_progress: bool, with_curve: bool = False,
                 sequence_floor: bool = False) -> tuple[list[dict], list[list[ProgramRun]], dict]:
    """Every target and program on one specimen of the batch, as old as ``dose_j`` made it (``with_curve``: the
    targets of ``evaluate.learning_curve_seeds`` run the learning curve's ensembles too; ``sequence_floor``: the
    programs' oracle runs after the controllers, :func:`pipeline.control.sequences.run_program_oracle`)."""
    cfg, timings = exp.params.evaluate, {}
    curve_seeds = set(cfg.learning_curve_seeds) if with_curve else set()
    curve = {e["name"]: NumpyEnsemble(e["arrays"]) for e in exp.curve} if curve_seeds else {}
    jobs = [TargetJob(i, t, exp.params.bench, specimen, dose_j, exp.bundle, exp.baselines, cfg, exp.params.track,
                      exp.error_model, exp.power_range, camera_check=i < camera_check, seed=t.seed + 1000 * specimen,
                      curve=curve if t.seed in curve_seeds else {})
            for i, t in enumerate(targets)]
    started = time.perf_counter()
    results = run_parallel(_target_job, jobs, len(jobs), label, "target", cfg.workers, show_progress)
    timings["targets_s"] = time.perf_counter() - started
    started = time.perf_counter()
    models = [EnsemblePower(exp.bundle.ensemble, exp.bundle.envelope)]
    models += [exp.baselines[c] for c in DEPLOYABLE if c != "ensemble"]
    program_jobs = [{"index": i, "program": p, "bench": exp.params.bench, "specimen": specimen, "start_dose_j": dose_j,
                     "cfg": cfg, "bundle": exp.bundle, "controllers": models, "error_model": exp.error_model,
                     "power_range": exp.power_range, "floor": sequence_floor}
                    for i, p in enumerate(programs)]
    sequences = run_parallel(_program_job, program_jobs, len(program_jobs), f"{label} sequences", "program",
                             cfg.workers, show_progress) if program_jobs else []
    timings["sequences_s"] = time.perf_counter() - started
    return results, sequences, timings


def inference_ms(bundle: Bundle, result: dict, repeats: int = 300) -> float:
    """Median wall time of what the runner computes for one move: the controller's inputs and the ensemble's
    inference (the move of ``result``, one evaluated target)."""
    step = make_plan(bundle, [Setpoint(result["df_mm"], result["duration_s"])], result["di_mm"], strict=False)[0]
    model, request, times = EnsemblePower(bundle.ensemble, bundle.envelope), step.request, []
    assert request is not None
    for _ in range(repeats):
        start = time.perf_counter()
        model.power(request)
        times.append(time.perf_counter() - start)
    return float(np.median(times) * 1000)


def runner_bundle(controller: ControllerArtifact, params: Params, paths: MaterialPaths) -> Bundle:
    """The runner's view of the controller, as ``deploy`` would write it: so the plan evaluated is the plan deployed."""
    env = controller.envelope
    max_power = params.deploy.max_power_w if params.deploy.max_power_w is not None else float(env["power_w"][1])
    manifest = {"material": params.bench.material, "registered_model": controller.metadata.get("registered_model"),
                "registered_version": controller.metadata.get("registered_version"), "max_power_w": max_power,
                "max_std_w": params.deploy.max_std_w, "on_uncertain": params.deploy.on_uncertain,
                "envelope_margin": params.evaluate.envelope_margin}
    return Bundle(paths.model, manifest, controller.ensemble, controller.tau, env)


@dataclass
class Setup:
    """What the bench evaluation runs: the experiment, its targets and programs, and where they came from."""

    exp: Experiment
    targets: list
    programs: list
    controller: ControllerArtifact
    timings: dict[str, float]
    unmeasured_moves: int = 0  # held-out moves left out of the draws: their target lies outside the envelope
    unmeasured_offgrid: int = 0  # off-grid draws left out: the static curve put their target outside it


def setup(params: Params, paths: MaterialPaths) -> Setup:
    """The evaluated controller as the runner sees it, the baselines fitted on its data, the camera's error model
    and the targets' draws (everything before the first run)."""
    cfg = params.evaluate
    timings: dict[str, float] = {}
    started = time.perf_counter()
    controller = ControllerArtifact.load(paths.model)
    env, meta = controller.envelope, controller.metadata
    train, val = read_dataset(paths.dataset / "train.parquet"), read_dataset(paths.dataset / "val.parquet")
    if len(val) == 0:
        raise StageError(f"{paths.dataset / 'val.parquet'}: no held-out moves to evaluate on")
    data = model_data(train, meta)
    power_range = (float(env["power_w"][0]), float(env["power_w"][1]))
    baselines = fit_baselines(params, paths, data, power_range)
    timings["fit_baselines_s"] = time.perf_counter() - started

    started = time.perf_counter()
    levels = np.unique(np.round(np.concatenate([data.context.p_from_w, data.context.target_power_w]), 6))
    error_model = identify_camera_error(VirtualRig(*bench_for(params.bench), float(levels[-1])), params.track,
                                        [levels[0], levels[-1], levels[len(levels) // 2], levels[0]], seed=cfg.seeds[0])
    timings["camera_model_s"] = time.perf_counter() - started

    exp = Experiment(params, runner_bundle(controller, params, paths), baselines, error_model, power_range,
                     load_points(paths.model) if cfg.learning_curve_seeds else [])
    static = baselines["static"]
    held_out = measured_moves(val.context, exp.bundle.within_envelope)
    if len(held_out) == 0:
        lo, hi = env["displacement_mm"]
        raise StageError(f"{paths.dataset / 'val.parquet'}: none of its {len(val)} held-out moves starts and ends "
                         f"inside the training envelope ({lo:.2f}–{hi:.2f} mm, models/{paths.material}/envelope.json): "
                         "no held-out target to evaluate on (are the dataset and the model from the same split?)")
    drawn = [t for seed in cfg.seeds for t in make_targets(cfg, seed, held_out, levels, (static.p_, static.d_),
                                                           env["dwells_s"])]
    targets = offgrid_inside(drawn, exp.bundle.within_envelope)
    programs = make_programs(env, cfg.sequences.programs, cfg.sequences.setpoints, cfg.sequences.seed, power_range[0])
    return Setup(exp, targets, programs, controller, timings, len(val) - len(held_out), len(drawn) - len(targets))


def evaluate(params: Params, paths: MaterialPaths, show_progress: bool = True) -> dict:
    cfg = params.evaluate
    if cfg.source == "recorded":
        return evaluate_recorded(params, paths)
    prepared = setup(params, paths)
    exp, targets, programs, controller = prepared.exp, prepared.targets, prepared.programs, prepared.controller
    env, meta, baselines, error_model = controller.envelope, controller.metadata, exp.baselines, exp.error_model
    timings = prepared.timings
    # the specimen the data came from, as old as the recording made it (a bench recording: the dose is known)
    dose = protocols.recording_dose_j(params.acquire) if params.acquire.source == "bench" else 0.0
    results, sequences, spent = run_specimen(exp, params.bench.specimen, dose, targets, programs, "evaluate",
                                             cfg.camera_check_targets, show_progress, with_curve=True,
                                             sequence_floor=True)
    timings.update(spent)
    transfer = None
    if cfg.transfer_specimen is not None and cfg.transfer_specimen != params.bench.specimen:
        # its twin from the same batch, fresh from training: one draw of targets, one program
        first = [t for t in targets if t.seed == cfg.seeds[0]]
        started = time.perf_counter()
        t_results, t_sequences, _ = run_specimen(exp, cfg.transfer_specimen, 0.0, first, programs[:1], "transfer", 0,
                                                 show_progress)
        transfer = _metrics(t_results, t_sequences, cfg, env, params, error_model, controller, baselines,
                            seeds=[cfg.seeds[0]])
        transfer["specimen"] = cfg.transfer_specimen
        timings["transfer_s"] = time.perf_counter() - started

    metrics = _metrics(results, sequences, cfg, env, params, error_model, controller, baselines)
    metrics["inference_ms"] = round(inference_ms(exp.bundle, results[0]), 4)
    metrics["specimen"], metrics["start_dose_j"] = params.bench.specimen, round(dose, 1)
    metrics["validation_moves_outside_envelope"] = prepared.unmeasured_moves
    metrics["offgrid_targets_outside_envelope"] = prepared.unmeasured_offgrid
    metrics["specimen_transfer"] = transfer
    metrics["timings_s"] = {k: round(v, 1) for k, v in timings.items()}
    metrics["evaluated_version"] = meta.get("registered_version")
    # the transfer goal's share (finetune.learning_curve.goal_fraction; the data fraction for an older model)
    curve = curve_on_bench(results, exp.curve, cfg, meta.get("transfer_goal_fraction", meta.get("data_fraction")))
    if curve is not None:
        metrics["learning_curve"] = curve
    _write(results, sequences, metrics, paths, meta, cfg, params.deploy.max_std_w)
    return metrics


def curve_on_bench(results: list[dict], index: list[dict], cfg: Any, fraction: float | None) -> dict | None:
    """The learning curve's points on the bench (:func:`pipeline.model.learning_curve.bench_points`) over the
    targets that ran them (None when none did)."""
    ran = [r for r in results if "curve" in r]
    if not ran or not index:
        return None
    errors = {e["name"]: np.array([r["curve"][e["name"]]["error_mm"] for r in ran]) for e in index}
    out = bench_points(errors, index, cfg.gate.confidence, cfg.gate.resamples, fraction)
    out.update({"targets": len(ran), "seeds": sorted({r["seed"] for r in ran}),
                "refused": {e["name"]: int(sum(r["curve"][e["name"]]["refused"] for r in ran)) for e in index},
                # every controller of the evaluation on the same targets, for scale
                "rmse_mm_same_targets": {c: round(float(rms(np.array([r[f"{c}_error_mm"] for r in ran]))), 5)
                                         for c in ALL}})
    return out


def sequence_errors(program_runs: list[ProgramRun]) -> dict:
    """One controller over the programs: RMS along the programs (over every sample of every program), and RMS of
    every move's final error."""
    errors, samples = _move_errors(program_runs)
    return {"rmse_mm": round(float(np.sqrt(np.sum(samples * errors ** 2) / np.sum(samples))), 5),
            "final_error_rms_mm": round(float(np.sqrt(np.mean(
                np.concatenate([p.final_errors_mm for p in program_runs]) ** 2))), 5)}


def _move_errors(program_runs: list[ProgramRun]) -> tuple[np.ndarray, np.ndarray]:
    """Every program's moves in turn: each one's RMS error along its hold, and its samples."""
    per = [p.move_errors() for p in program_runs]
    return np.concatenate([e for e, _ in per]), np.concatenate([n for _, n in per])


def sequence_paired(program_runs: list[ProgramRun], reference: list[ProgramRun], cfg: Any, seed: int) -> dict:
    """score(program_runs) − score(reference) along the programs, paired over their moves (the same plan's moves,
    start states and noise; each move weighted by its samples, so the value is the difference of ``rmse_mm``).

    Moves of one program are not independent (each starts from the state the previous one left), and three
    programs are too few to resample whole: the interval resamples moves, so it is narrower than one over
    programs would be."""
    errors, samples = _move_errors(program_runs)
    ref, ref_samples = _move_errors(reference)
    if not np.array_equal(samples, ref_samples):
        raise ValueError("sequence comparisons need the same programs' moves")
    diff = paired_difference_ci(errors, ref, cfg.gate.confidence, cfg.gate.resamples, seed=seed, weights=samples)
    return {"paired_diff_mm": round(diff.value, 5), "paired_diff_ci_mm": diff.as_list()}


def _metrics(results: list[dict], sequences: list[list[ProgramRun]], cfg: Any, env: dict, params: Params,
             error_model: CameraErrorModel, controller: ControllerArtifact, baselines: dict,
             seeds: list[int] | None = None) -> dict:
    seeds = list(cfg.seeds) if seeds is None else seeds
    scored = score(results, cfg)
    paper = paper_view(results)
    stroke = env["displacement_mm"][1] - env["displacement_mm"][0]
    by_seed = {}
    for seed in seeds:
        part = [r for r in results if r["seed"] == seed]
        s = score(part, cfg)
        by_seed[str(seed)] = {"targets": len(part), "rmse_mm": s["rmse_mm"], "rmse_ci_mm": s["rmse_ci_mm"],
                              "floor_ratio": s["floor_ratio"], "floor_ratio_ci": s["floor_ratio_ci"],
                              "gate_passed": s["gate_passed"],
                              "gate_failures": s["gate_failures"]}
    by_kind = {kind: {c: round(float(np.sqrt(np.mean([r[f"{c}_error_mm"] ** 2 for r in results
                                                      if r["kind"] == kind]))), 5) for c in ALL}
               for kind in sorted({r["kind"] for r in results})}
    seq: dict[str, dict] = {}
    for i, name in enumerate(DEPLOYABLE):
        program_runs = [runs[i] for runs in sequences]
        if program_runs:
            seq[name] = {**sequence_errors(program_runs), "refused": int(sum(p.refused for p in program_runs)),
                         "fallback": int(sum(p.fallback for p in program_runs))}
    floor = [runs[len(DEPLOYABLE)] for runs in sequences if len(runs) > len(DEPLOYABLE)]
    if floor and "ensemble" in seq:
        seq["oracle"] = sequence_errors(floor)
        if seq["oracle"]["rmse_mm"] > 0:
            seq["ensemble"]["floor_ratio"] = round(seq["ensemble"]["rmse_mm"] / seq["oracle"]["rmse_mm"], 4)
    if "ensemble" in seq:  # every other controller (and the floor) against the ensemble, paired over the moves
        ensemble_runs = [runs[0] for runs in sequences]
        for i, name in enumerate([*DEPLOYABLE[1:], "oracle"], 1):
            if name in seq:
                seq[name].update(sequence_paired([runs[i] for runs in sequences], ensemble_runs, cfg, 70 + i))
    metrics = {**{k: round(v, 5) for k, v in paper["ensemble"].items()}, "stroke_mm": round(stroke, 4),
               "baseline_static_rmse_mm": round(paper["static"]["rmse_mm"], 5),
               "baseline_branch_rmse_mm": round(paper["branch"]["rmse_mm"], 5),
               "baseline_static_ratio": round(paper["static"]["ratio"], 4),
               "baseline_branch_ratio": round(paper["branch"]["ratio"], 4),
               **scored, "evaluated_targets": len(results),
               "outside_envelope_targets": int(sum(r["outside_envelope"] for r in results)), "runs": cfg.runs,
               "measure": cfg.measure, "seeds": seeds, "split_group": params.split.group,
               "sequence": seq, "by_seed": by_seed, "by_kind": by_kind,
               "verdict_by_seed": {s: v["gate_passed"] for s, v in by_seed.items()},
               "camera_error_model": error_model.summary(), "camera_check": camera_agreement(results),
               "model_baseline": baselines["model"].model_.summary(),
               "data_samples": int(sum(1 for _ in controller.metadata.get("data_ids") or []))}
    return metrics


def _write(results: list[dict], sequences: list[list[ProgramRun]], metrics: dict, paths: MaterialPaths, meta: dict,
           cfg: Any, max_std_w: float) -> None:
    scalar = {k for k, v in results[0].items() if not isinstance(v, (np.ndarray, dict))}
    table = pd.DataFrame([{k: r[k] for k in scalar if k in r} for r in results])
    def sent(r: dict, c: str, i: int) -> float:  # the power run i sent (a controller that takes R: its own)
        return float(r[f"{c}_run_powers_w"][i]) if f"{c}_run_powers_w" in r else float(r[f"{c}_power_w"])

    run_rows = [{"target": r["target"], "controller": c, "run": i, "power_w": sent(r, c, i), "t_s": t,
                 "displacement_mm": d, "desired_mm": want}
                for r in results for c in ALL for i, run in enumerate(r[f"{c}_runs_mm"])
                for t, d, want in zip(r["times_s"], run, r["desired_mm"])]
    seq_rows = [{"program": k, "controller": p.controller, "run": i, "t_s": t, "displacement_mm": d, "planned_mm": want}
                for k, runs in enumerate(sequences) for p in runs for i, run in enumerate(p.runs_mm)
                for t, d, want in zip(p.times_s[::5], run[::5], p.planned_mm[::5])]
    with atomic_dir(paths.evaluate) as out, atomic_dir(paths.plots("evaluate")) as plots:
        runs, programs = pd.DataFrame(run_rows), pd.DataFrame(seq_rows)
        table.to_parquet(out / "targets.parquet", index=False)
        if "learning_curve" in metrics:  # every curve point's power and error on the targets that ran it
            pd.DataFrame([{"target": r["target"], "point": name, **point} for r in results
                          for name, point in r.get("curve", {}).items()]).to_parquet(out / "curve.parquet",
                                                                                      index=False)
            frame = training_figures.curve_frame(metrics["learning_curve"]["points"], "bench_rmse_mm", "mm")
            frame.to_csv(plots / "learning_curve_bench.csv", index=False, float_format="%.6g")
            save(training_figures.learning_curve(frame, "bench_rmse_mm", "mm", "bench RMSE (mm)"),
                 plots / "learning_curve_bench.png")
        runs.to_parquet(out / "runs.parquet", index=False)
        programs.to_parquet(out / "sequences.parquet", index=False)
        shown = results[: min(6, len(results))]
        names = [r["target"] for r in shown]
        save(figures.fig5b_members(names, [r["member_powers_w"] for r in shown]), plots / "fig5b_members.png")
        save(figures.fig5c_runs(runs, names, {r["target"]: r["ensemble_power_w"] for r in shown}),
             plots / "fig5c_runs.png")
        save(figures.forest(metrics), plots / "forest.png")
        save(figures.error_vs_move(table, ALL), plots / "error_vs_move.png")
        selective = figures.selective_frame(table, ALL)
        if len(selective):
            selective.to_csv(plots / "selective.csv", index=False, float_format="%.6g")
            save(figures.selective(selective, ALL, max_std_w), plots / "selective.png")
        if sequences:
            best = min((c for c in DEPLOYABLE if c != "ensemble"), key=lambda c: metrics["sequence"][c]["rmse_mm"])
            drawn = ["ensemble", best] + (["oracle"] if "oracle" in metrics["sequence"] else [])
            save(figures.sequence(programs, 0, drawn), plots / "sequence.png")
        table[["target", "kind"] + [f"{c}_error_mm" for c in ALL]].reset_index(names="i").to_csv(
            plots / "error_per_target.csv", index=False, float_format="%.6g")
        write_json(out / PLAN_FILE, evaluation_plan(results, ALL, cfg, meta))
        experiment.log_evaluation(meta, metrics, metrics["gate_failures"], cfg.promote_alias, plots)
        # the verdict alone, without timings: what the stages downstream of the registry (finetune, deploy)
        # depend on, so that a re-evaluation with the same verdict does not re-run them
        write_json(out / "verdict.json", {"registered_model": meta.get("registered_model"),
                                          "evaluated_version": meta.get("registered_version"),
                                          "gate_passed": metrics["gate_passed"],
                                          "gate_failures": metrics["gate_failures"],
                                          "promote_alias": cfg.promote_alias})
    write_json(paths.metrics("evaluate"), metrics)


def evaluate_recorded(params: Params, paths: MaterialPaths) -> dict:
    """Score the evaluation sessions a rig recorded from the plan (``evaluate.source: recorded``)."""
    from pipeline.contract import read_metadata, session_folders

    cfg = params.evaluate
    started = time.perf_counter()
    controller = ControllerArtifact.load(paths.model)
    meta, env = controller.metadata, controller.envelope
    root = paths.recorded(cfg.recorded_dir)
    folders = session_folders(root) if root.is_dir() else []
    if not folders:
        raise StageError(f"{root}: no recorded evaluation sessions (evaluate.source is 'recorded': record them with "
                         "runner.py record --protocol evaluation, see docs/rig.md)")
    runs, protocols = [], []
    for folder in folders:  # every session's version first: nothing is tracked for a session that would be refused
        planned = read_metadata(folder).protocol
        recorded = planned.get("registered_version")
        if str(recorded) != str(meta.get("registered_version")):
            raise StageError(f"{folder}: recorded with {planned.get('registered_model')} v{recorded}, but "
                             f"{paths.model} is v{meta.get('registered_version')}: the gate promotes the version that "
                             "ran, so record the plan of this version again")
    for folder in folders:
        moves, protocol = session_runs(folder, params)
        runs += moves
        protocols.append(protocol)
    targets = {name: t for p in protocols for name, t in p["targets"].items()}
    controllers = [c for c in ALL if any(r["controller"] == c for r in runs)]
    if "ensemble" not in controllers:
        raise StageError(f"{root}: no run of the ensemble was recorded (--controllers must include it)")
    results = recorded_results(runs, targets, controllers)
    if not results:
        raise StageError(f"{root}: no target has a complete run of every recorded controller (lost frames, or a "
                         "session cut short)")
    metrics = score_recorded(results, controllers, cfg)
    view = {c: aggregate([r[f"{c}_desired_mm"] for r in results], [r[f"{c}_runs_mm"] for r in results])
            for c in controllers}  # the paper's view (rmse, spread, ratio) of every recorded controller
    # each controller is scored from where its runs started (recorded_results); against the plan's own trajectory,
    # which starts where the bench's runs did, and how far apart the two starts are
    against_plan = {c: {"plan_rmse_mm": round(float(rms(np.array([r[f"{c}_plan_error_mm"] for r in results]))), 5),
                        "start_offset_rms_mm": round(float(rms(np.array([r[f"{c}_start_mm"] - r["desired_mm"][0]
                                                                          for r in results]))), 5)}
                    for c in controllers}
    paper = view["ensemble"]
    metrics = {**{k: round(v, 5) for k, v in paper.items()}, **metrics, "source": "recorded",
               "stroke_mm": round(env["displacement_mm"][1] - env["displacement_mm"][0], 4),
               "baseline_static_rmse_mm": round(view["static"]["rmse_mm"], 5) if "static" in view else None,
               "baseline_branch_rmse_mm": round(view["branch"]["rmse_mm"], 5) if "branch" in view else None,
               "controllers": controllers, "evaluated_targets": len(results), "against_plan": against_plan,
               "sessions": {p["session"]: {"video_start_in_log_s": round(p["offset_s"], 4),
                                           "runs": len(p["windows"])} for p in protocols},
               "incomplete_runs": int(sum(not np.all(np.isfinite(r["run_mm"])) for r in runs)),
               "planned_targets": len(targets),
               "dropped_targets": sorted(set(targets) - {r["target"] for r in results}),
               "evaluated_version": meta.get("registered_version"),
               "timings_s": {"score_s": round(time.perf_counter() - started, 1)}}
    scalar = [{k: v for k, v in r.items() if not isinstance(v, np.ndarray)} for r in results]
    run_rows = [{"target": r["target"], "controller": c, "run": i, "t_s": t, "displacement_mm": d, "desired_mm": want}
                for r in results for c in controllers for i, run in enumerate(r[f"{c}_runs_mm"])
                for t, d, want in zip(r["times_s"], run, r[f"{c}_desired_mm"])]
    with atomic_dir(paths.evaluate) as out, atomic_dir(paths.plots("evaluate")) as plots:
        pd.DataFrame(scalar).to_parquet(out / "targets.parquet", index=False)
        runs_table = pd.DataFrame(run_rows)
        runs_table.to_parquet(out / "runs.parquet", index=False)
        names = [r["target"] for r in results[: min(6, len(results))]]
        save(figures.fig5c_runs(runs_table, names, {r["target"]: r["ensemble_power_w"] for r in results}),
             plots / "fig5c_runs.png")
        if metrics["baselines"]:
            save(figures.forest(metrics), plots / "forest.png")
        write_json(out / PLAN_FILE, plan_from_protocol({**protocols[0], "targets": targets,
                                                        "windows": [w for p in protocols for w in p["windows"]]}))
        experiment.log_evaluation(meta, metrics, metrics["gate_failures"], cfg.promote_alias, plots)
        write_json(out / "verdict.json", {"registered_model": meta.get("registered_model"),
                                          "evaluated_version": meta.get("registered_version"),
                                          "gate_passed": metrics["gate_passed"],
                                          "gate_failures": metrics["gate_failures"],
                                          "promote_alias": cfg.promote_alias, "source": "recorded"})
    write_json(paths.metrics("evaluate"), metrics)
    return metrics


def main(argv: list[str] | None = None) -> int:
    def body(params: Params, paths: MaterialPaths, args: argparse.Namespace) -> None:
        m = evaluate(params, paths, show_progress=not args.quiet)
        if m.get("source") == "recorded":
            ratio = "not measured" if m["floor_ratio"] is None else f"{m['floor_ratio']:.2f}"
            print(f"evaluate: recorded runs ({len(m['sessions'])} sessions, {m['targets']} targets × {m['runs']} "
                  f"runs): ensemble {m['rmse_mm']:.3f} mm [{m['rmse_ci_mm'][0]:.3f}, {m['rmse_ci_mm'][1]:.3f}], "
                  f"floor ratio {ratio} (the bench oracle's power on the rig), repeatability "
                  f"{m['repeatability_mm']:.3f} mm; dropped targets {m['dropped_targets'] or 'none'}")
            away = m["against_plan"]["ensemble"]
            print(f"evaluate:   scored from where the runs started ({away['start_offset_rms_mm']:.3f} mm RMS from the "
                  f"plan's start); against the plan's own trajectory the ensemble scores {away['plan_rmse_mm']:.3f} mm")
            for name, b in m["baselines"].items():
                print(f"evaluate:   {name:7s} {b['rmse_mm']:.3f} mm; {name} − ensemble {b['paired_diff_mm']:+.3f} "
                      f"[{b['paired_diff_ci_mm'][0]:+.3f}, {b['paired_diff_ci_mm'][1]:+.3f}] mm")
            print("evaluate: gate " + ("passed" if m["gate_passed"] else "failed: " + "; ".join(m["gate_failures"])))
            return
        print(f"evaluate: {m['targets']} targets × {m['runs']} runs ({m['measure']}, seeds {m['seeds']}): ensemble "
              f"{m['rmse_mm']:.3f} mm [{m['rmse_ci_mm'][0]:.3f}, {m['rmse_ci_mm'][1]:.3f}], oracle "
              f"{m['oracle_rmse_mm']:.3f} mm, floor ratio {m['floor_ratio']:.2f} [{m['floor_ratio_ci'][0]:.2f}, "
              f"{m['floor_ratio_ci'][1]:.2f}], paper ratio {m['ratio']:.2f}")
        if m.get("validation_moves_outside_envelope") or m.get("offgrid_targets_outside_envelope"):
            print(f"evaluate:   {m['validation_moves_outside_envelope']} held-out moves and "
                  f"{m['offgrid_targets_outside_envelope']} off-grid draws not made targets: their target lies past "
                  "every displacement measured in training (an asymptote fitted beyond it), which the runner refuses")
        for name, b in m["baselines"].items():
            print(f"evaluate:   {name:7s} {b['rmse_mm']:.3f} mm [{b['rmse_ci_mm'][0]:.3f}, {b['rmse_ci_mm'][1]:.3f}]; "
                  f"{name} − ensemble {b['paired_diff_mm']:+.3f} [{b['paired_diff_ci_mm'][0]:+.3f}, "
                  f"{b['paired_diff_ci_mm'][1]:+.3f}] mm; wins {b['win_fraction']:.0%}")
        kept = m["accepted"]
        if (kept["refused_targets"] or kept["fallback_targets"]) and "rmse_mm" in kept:
            print(f"evaluate:   on the {kept['targets']} targets the ensemble plays itself ({kept['refused_targets']} "
                  f"refused, {kept['fallback_targets']} played by its fallback: calibrated std above "
                  f"deploy.max_std_w) it scores {kept['rmse_mm']:.3f} mm; "
                  + ", ".join(f"{k} − ensemble {b['paired_diff_mm']:+.3f} [{b['paired_diff_ci_mm'][0]:+.3f}, "
                              f"{b['paired_diff_ci_mm'][1]:+.3f}]" for k, b in kept["baselines"].items()))
        for name, s in m["sequence"].items():
            paired = (f"; {name} − ensemble {s['paired_diff_mm']:+.3f} [{s['paired_diff_ci_mm'][0]:+.3f}, "
                      f"{s['paired_diff_ci_mm'][1]:+.3f}] mm" if "paired_diff_mm" in s else "")
            print(f"evaluate:   sequence {name:7s} {s['rmse_mm']:.3f} mm along, {s['final_error_rms_mm']:.3f} mm final"
                  + paired + (" (each move's best constant power: the floor)" if name == "oracle" else ""))
        if m["specimen_transfer"]:
            t = m["specimen_transfer"]
            print(f"evaluate: specimen transfer (its twin, specimen {t['specimen']}): ensemble {t['rmse_mm']:.3f} mm "
                  f"[{t['rmse_ci_mm'][0]:.3f}, {t['rmse_ci_mm'][1]:.3f}], floor ratio {t['floor_ratio']:.2f}; "
                  + ", ".join(f"{k} {b['rmse_mm']:.3f}" for k, b in t["baselines"].items()))
        print(f"evaluate: verdict per seed {m['verdict_by_seed']}; time {m['timings_s']}")
        if m["gate_passed"]:
            print(f"evaluate: gate passed: version {m['evaluated_version']} is @{params.evaluate.promote_alias}")
        else:
            print("evaluate: gate failed, alias unchanged: " + "; ".join(m["gate_failures"]))

    return run_stage("evaluate", __doc__.split("\n")[0], body, argv, progress=True)


if __name__ == "__main__":
    raise SystemExit(main())
