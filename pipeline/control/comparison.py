"""The comparison the evaluate stage runs: targets, every controller on every target, the oracle floor, the
statistics and the gate's verdict.

Everything a target needs travels in one picklable :class:`TargetJob`, so targets run in parallel processes;
:func:`evaluate_target` is the whole per-target experiment, :func:`score` turns the per-target results into the
evaluation's metrics.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from pipeline.bench import bench_for
from pipeline.config import BASELINES, BenchSection, EvaluateSection, TrackSection
from pipeline.control.evaluation import (
    CameraErrorModel,
    Target,
    aggregate,
    child_seed,
    oracle_power,
    per_run_steps,
    precondition,
    run_power,
    trajectory_metrics,
)
from pipeline.control.statistics import (
    GateSettings,
    best_fraction,
    gate_failures,
    paired_difference_ci,
    ratio_ci,
    rms,
    score_ci,
    target_error,
    win_fraction,
)
from pipeline.control.virtual_rig import VirtualRig
from pipeline.runner import Bundle, EnsemblePower, Resistance, Setpoint, make_plan

DEPLOYABLE = ("ensemble", *BASELINES)
ALL = (*DEPLOYABLE, "oracle")


def measured_moves(val_context: pd.DataFrame, accepts: Callable[[float], bool]) -> pd.DataFrame:
    """The held-out moves whose recorded start and fitted target both lie where ``accepts`` (the runner's envelope
    check) holds. The others' target lies past every displacement measured in training, beyond the margin: an
    asymptote extrapolated past the highest window's end, or fitted below rest. It is no position anyone saw, and
    the runner refuses it for every deployable controller alike (never for the oracle, which would flatter or
    penalize the floor ratio by a target no controller plays)."""
    inside = [accepts(float(di)) and accepts(float(df)) for di, df in zip(val_context.di_mm, val_context.df_mm)]
    return val_context[np.asarray(inside, dtype=bool)] if len(val_context) else val_context


def offgrid_inside(targets: list[Target], accepts: Callable[[float], bool]) -> list[Target]:
    """``targets`` without the off-grid ones whose target displacement ``accepts`` refuses: the static curve that
    places them averages fitted asymptotes per level, so it can put one past every displacement measured, which
    :func:`measured_moves` keeps out of the held-out moves (filtered after the draw, so the draws are unchanged)."""
    return [t for t in targets if t.kind != "off-grid" or accepts(t.df_mm)]


def make_targets(cfg: EvaluateSection, seed: int, val_context: pd.DataFrame, levels: np.ndarray,
                 static_curve: tuple[np.ndarray, np.ndarray], dwells: list[float]) -> list[Target]:
    """One draw of targets: held-out validation moves (their recorded start state, target and duration; pass them
    through :func:`measured_moves` first) plus off-grid moves between the trained power levels (state and target
    from midpoints, the target displacement the static curve gives there; pass the draw through
    :func:`offgrid_inside`)."""
    rng = np.random.default_rng(seed)
    n_val = min(cfg.validation_targets, len(val_context))
    pick = val_context.iloc[np.sort(rng.choice(len(val_context), n_val, replace=False))] if n_val else val_context[:0]
    targets = [Target(f"s{seed}:val:{row.sample_id}", "validation", seed, float(row.p_before_w), float(row.p_from_w),
                      float(row.df_mm), float(row.duration_s)) for row in pick.itertuples()]
    mids = (levels[:-1] + levels[1:]) / 2
    p_curve, d_curve = static_curve
    for k in range(cfg.offgrid_targets if len(mids) >= 3 else 0):
        p_before, p_from, p_to = rng.choice(mids, 3, replace=False)
        targets.append(Target(f"s{seed}:offgrid:{k}", "off-grid", seed, float(p_before), float(p_from),
                              float(np.interp(p_to, p_curve, d_curve)), float(rng.choice(dwells))))
    return targets


@dataclass
class TargetJob:
    """Everything one target's experiment needs (picklable, for a worker process)."""

    index: int
    target: Target
    bench: BenchSection
    specimen: int  # which muscle of the batch is run
    start_dose_j: float  # how much it has been used (its age) when the runs start
    bundle: Bundle
    controllers: dict[str, Any]  # name → power model (the ensemble's is built from the bundle)
    cfg: EvaluateSection
    tracker: TrackSection
    error_model: CameraErrorModel
    power_range_w: tuple[float, float]
    camera_check: bool = False
    seed: int = 0
    curve: dict[str, Any] = field(default_factory=dict)  # the learning curve's ensembles to run too, by name


def _plan(job: TargetJob, di: float, model: Any, resistance: Resistance) -> Any:
    steps = make_plan(job.bundle, [Setpoint(job.target.df_mm, job.target.duration_s)], di, power_model=model,
                      history=job.target.history(job.cfg.precondition_s), previous=job.target.previous_move,
                      strict=False, resistance=resistance)
    return steps[0]


def mean_power(powers: list[float]) -> float:
    """The power a controller sent over the runs: the one power itself where every run sent it (exactly, not a mean
    off by its rounding), else the mean."""
    return float(powers[0]) if len(set(powers)) == 1 else float(np.mean(powers))


def target_rig(job: TargetJob) -> VirtualRig:
    """The specimen on the virtual rig; its executor clamps at the bundle's limit, or higher where the oracle's
    search range reaches beyond it (the floor is the bench's, not a command the runner would refuse)."""
    actuator, camera = bench_for(job.bench, job.specimen)
    return VirtualRig(actuator, camera, max(job.bundle.max_power_w, job.power_range_w[1]))


def evaluate_target(job: TargetJob) -> dict:
    """Precondition five states, plan the move for every controller, apply each power to the same states with the
    same noise, find the oracle; every error and power comes back."""
    import cv2

    cv2.setNumThreads(1)  # one process per core already: OpenCV's own threads would only contend
    rig = target_rig(job)
    cfg, target = job.cfg, job.target
    root = np.random.SeedSequence([job.seed, job.index])
    pre_seeds = [child_seed(root, r) for r in range(cfg.runs)]
    run_seeds = [child_seed(root, 1000 + r) for r in range(cfg.runs)]  # shared by every controller: paired runs
    measured = None if cfg.measure == "direct" else job.error_model
    pre = precondition(rig, target, cfg.runs, cfg.precondition_s, pre_seeds, measured, job.start_dose_j)
    di = float(np.mean(pre.measured_start_mm))
    resistance = Resistance(*np.mean(pre.resistance_ohm, axis=0).tolist())  # one plan for the five runs, as for Di
    ensemble = EnsemblePower(job.bundle.ensemble, job.bundle.envelope)
    models = {"ensemble": ensemble, **job.controllers}
    out: dict[str, Any] = {"target": target.name, "kind": target.kind, "seed": target.seed,
                           "p_before_w": target.p_before_w, "p_from_w": target.p_from_w,
                           "previous_move": target.previous_move, "di_mm": di,
                           "true_di_mm": float(np.mean(pre.start_mm)), "df_mm": target.df_mm,
                           "duration_s": target.duration_s, "r_start_ohm": resistance.start_ohm,
                           "r_rest_ohm": resistance.rest_ohm,
                           "direction": "heating" if target.df_mm > di else "cooling",
                           "move_mm": abs(target.df_mm - di),
                           "outside_envelope": not (job.bundle.within_envelope(di)
                                                    and job.bundle.within_envelope(target.df_mm))}
    started = time.perf_counter()
    desired = None
    # the bench's true runs from these states, per (per-run powers, duration)
    truths: dict[tuple[tuple[float, ...], float], list[np.ndarray]] = {}

    def controlled(model: Any) -> tuple[Any, list[Any], list[float], bool, np.ndarray, np.ndarray]:
        """The runner's plan of the move for ``model``, the move as each run sends it (:func:`per_run_steps`), the
        power each run sends, whether any run refused, the measured runs and the desired trajectory (the first
        plan's: every controller is scored against the same one)."""
        step = _plan(job, di, model, resistance)
        wanted = step.trajectory if desired is None else desired
        sent = per_run_steps(step, model, pre, job.bundle)
        # a refused run: the runner sends nothing, the power stays
        powers = [target.p_from_w if s.refusals else s.power_w for s in sent]
        runs = run_power(rig, pre, powers, target.duration_s, wanted[:, 0], run_seeds, cfg.measure,
                         job.tracker, job.error_model, truths)
        return step, sent, powers, any(s.refusals for s in sent), runs, wanted

    for name, model in models.items():
        step, sent, powers, refused, runs, desired = controlled(model)
        out.setdefault("tau_s", step.tau_s)  # the desired trajectory's shape (the first plan's), for the rig's plan
        out.setdefault("delay_s", step.delay_s)
        out.update({f"{name}_power_w": mean_power(powers), f"{name}_run_powers_w": np.array(powers),
                    f"{name}_requested_w": float(np.mean([s.power_mean_w for s in sent])),
                    f"{name}_refused": refused, f"{name}_refused_runs": sum(bool(s.refusals) for s in sent),
                    f"{name}_fallback": any(s.fallback for s in sent),
                    f"{name}_clamped": any(s.clamped for s in sent),
                    f"{name}_refusal": "; ".join(dict.fromkeys(r for s in sent for r in s.refusals)),
                    f"{name}_runs_mm": runs, f"{name}_error_mm": target_error(desired[:, 1], runs)})
        out.update({f"{name}_{k}": v for k, v in trajectory_metrics(desired[:, 1], runs).items()})
        if name == "ensemble":
            asked = list({id(s): s for s in sent}.values())  # one plan, or one per run
            # a list, so that targets.parquet keeps what the members asked (a stacked ensemble's depend on the move)
            out["member_powers_w"] = np.mean([job.bundle.ensemble.predict_members(
                ensemble.features(s.request), ensemble.move(s.request))[0] for s in asked], axis=0).tolist()
            out["ensemble_std_w"] = float(np.mean([s.power_std_w for s in sent]))
    assert desired is not None
    out["times_s"], out["desired_mm"] = desired[:, 0], desired[:, 1]
    out["controllers_s"] = time.perf_counter() - started

    started = time.perf_counter()
    lo, hi = job.power_range_w

    def direct_error(power: float) -> float:
        return target_error(desired[:, 1], run_power(rig, pre, power, target.duration_s, desired[:, 0],
                                                     run_seeds, "direct", job.tracker, truths=truths))

    tried = [out[f"{name}_power_w"] for name in models]
    p_oracle, _ = oracle_power(direct_error, (lo, hi), cfg.oracle_tolerance * (hi - lo), candidates=tried)
    runs = run_power(rig, pre, p_oracle, target.duration_s, desired[:, 0], run_seeds, cfg.measure,
                     job.tracker, job.error_model, truths)
    out.update({"oracle_power_w": p_oracle, "oracle_refused": False, "oracle_clamped": False, "oracle_runs_mm": runs,
                "oracle_error_mm": target_error(desired[:, 1], runs)})
    out.update({f"oracle_{k}": v for k, v in trajectory_metrics(desired[:, 1], runs).items()})
    out["oracle_s"] = time.perf_counter() - started

    if job.camera_check and cfg.measure != "camera":
        started = time.perf_counter()
        for name in ALL:
            sent = out.get(f"{name}_run_powers_w", out[f"{name}_power_w"])  # the oracle's is one power
            runs = run_power(rig, pre, sent, target.duration_s, desired[:, 0], run_seeds, "camera", job.tracker,
                             truths=truths)
            out[f"{name}_camera_error_mm"] = target_error(desired[:, 1], runs)
        out["camera_check_s"] = time.perf_counter() - started
    if job.curve:
        # after the oracle, which they must not move: the curve's points are measured, not candidates of the floor
        started = time.perf_counter()
        out["curve"] = {}
        # the curve's ensembles are scored on their own: no point borrows the deployed model's fallback curves
        alone = {k: v for k, v in job.bundle.envelope.items() if k != "fallback"}
        for name, ensemble in job.curve.items():
            _, _, powers, refused, runs, _ = controlled(EnsemblePower(ensemble, alone))
            out["curve"][name] = {"power_w": mean_power(powers), "refused": refused,
                                  "error_mm": target_error(desired[:, 1], runs)}
        out["curve_s"] = time.perf_counter() - started
    return out


# ---------------------------------------------------------------------------------------------------- scoring

def score(results: list[dict], cfg: EvaluateSection) -> dict:
    """The evaluation's statistics over ``results`` (one dict per target): every controller's RMSE with its CI, the
    paired differences against the ensemble, wins, refusals, the floor ratio and the gate."""
    conf, res = cfg.gate.confidence, cfg.gate.resamples
    errors = {c: np.array([r[f"{c}_error_mm"] for r in results]) for c in ALL}
    scores = {c: score_ci(errors[c], conf, res, seed=i) for i, c in enumerate(ALL)}
    paired = {c: paired_difference_ci(errors[c], errors["ensemble"], conf, res, seed=10 + i)
              for i, c in enumerate(ALL) if c != "ensemble"}
    oracle = scores["oracle"].value
    floor = ratio_ci(errors["ensemble"], errors["oracle"], conf, res, seed=20)
    floor_ratio = floor.value
    gate = GateSettings(cfg.gate.max_floor_ratio, tuple(cfg.gate.must_beat), tuple(cfg.gate.not_worse_than))
    failures = gate_failures(paired, floor_ratio, gate, conf)
    best = best_fraction(errors, DEPLOYABLE)
    baselines = {c: {"rmse_mm": round(scores[c].value, 5), "rmse_ci_mm": scores[c].as_list(),
                     "paired_diff_mm": round(paired[c].value, 5), "paired_diff_ci_mm": paired[c].as_list(),
                     "win_fraction": round(win_fraction(errors[c], errors["ensemble"]), 4),
                     "best_fraction": round(best.get(c, float("nan")), 4) if c in best else None,
                     "refused": int(sum(r[f"{c}_refused"] for r in results)),
                     "clamped": int(sum(r[f"{c}_clamped"] for r in results))}
                 for c in ALL if c != "ensemble"}
    return {"rmse_mm": round(scores["ensemble"].value, 5), "rmse_ci_mm": scores["ensemble"].as_list(),
            "oracle_rmse_mm": round(oracle, 5), "floor_ratio": round(floor_ratio, 4),
            "floor_ratio_ci": floor.as_list(4),
            "win_fraction": round(best["ensemble"], 4),
            "refused": int(sum(r["ensemble_refused"] for r in results)),
            "fallback": int(sum(played_by_fallback(r) for r in results)),
            "clamped": int(sum(r["ensemble_clamped"] for r in results)),
            "baselines": baselines, "gate_passed": not failures, "gate_failures": failures, "targets": len(results),
            "accepted": accepted_view(results, cfg)}


def played_by_fallback(result: dict) -> bool:
    """Whether the ensemble handed any run of the target to its fallback (its calibrated σ above the threshold)."""
    return bool(result.get("ensemble_fallback", False))


def accepted_view(results: list[dict], cfg: EvaluateSection) -> dict:
    """The comparison on the targets the ensemble played itself (no run refused or handed to its fallback: its
    calibrated σ within ``deploy.max_std_w``), every controller on those same targets: what the ensemble achieves
    where it acts, and so what its σ is worth (selective prediction). A report beside the gate, which judges every
    target (a refused move holds the power before it, a fallback's move is the fallback's, and both count)."""
    kept = [r for r in results if not r["ensemble_refused"] and not played_by_fallback(r)]
    out: dict = {"targets": len(kept), "refused_targets": int(sum(bool(r["ensemble_refused"]) for r in results)),
                 "fallback_targets": int(sum(played_by_fallback(r) for r in results))}
    if len(kept) < 3:
        return out
    conf, res = cfg.gate.confidence, cfg.gate.resamples
    errors = {c: np.array([r[f"{c}_error_mm"] for r in kept]) for c in ALL}
    ensemble = score_ci(errors["ensemble"], conf, res, seed=40)
    oracle = float(rms(errors["oracle"]))
    out.update({"rmse_mm": round(ensemble.value, 5), "rmse_ci_mm": ensemble.as_list(),
                "oracle_rmse_mm": round(oracle, 5),
                "floor_ratio": round(ensemble.value / oracle, 4) if oracle > 0 else None, "baselines": {}})
    for i, c in enumerate(c for c in ALL if c != "ensemble"):
        diff = paired_difference_ci(errors[c], errors["ensemble"], conf, res, seed=50 + i)
        out["baselines"][c] = {"rmse_mm": round(float(rms(errors[c])), 5), "paired_diff_mm": round(diff.value, 5),
                               "paired_diff_ci_mm": diff.as_list()}
    return out


def camera_agreement(results: list[dict]) -> dict:
    """How the error model's per-target errors agree with the camera path's on the targets measured both ways."""
    checked = [r for r in results if "ensemble_camera_error_mm" in r]
    if not checked:
        return {"targets": 0}
    model = np.array([[r[f"{c}_error_mm"] for c in ALL] for r in checked])
    camera = np.array([[r[f"{c}_camera_error_mm"] for c in ALL] for r in checked])
    diff = np.abs(model - camera)
    return {"targets": len(checked), "runs": len(ALL) * len(checked),
            "mean_abs_diff_mm": round(float(diff.mean()), 5), "max_abs_diff_mm": round(float(diff.max()), 5),
            "rmse_model_mm": {c: round(float(rms(model[:, i])), 5) for i, c in enumerate(ALL)},
            "rmse_camera_mm": {c: round(float(rms(camera[:, i])), 5) for i, c in enumerate(ALL)},
            "correlation": round(float(np.corrcoef(model.ravel(), camera.ravel())[0, 1]), 4)
            if model.size > 2 and np.ptp(camera) > 0 else None}


def paper_view(results: list[dict]) -> dict:
    """Today's metrics, the paper's view: rmse, spread of the five runs and their ratio, per controller."""
    desired = [r["desired_mm"] for r in results]
    return {c: aggregate(desired, [r[f"{c}_runs_mm"] for r in results]) for c in ALL}
