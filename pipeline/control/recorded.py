"""The evaluation on recorded runs (``evaluate.source: recorded``): the plan the bench evaluation hands to the rig,
and the scoring of the sessions the rig recorded from it, with the bench evaluation's statistics and gate.

The plan (:func:`evaluation_plan`) is every target's documented start state, desired trajectory and the power each
deployable controller planned; ``runner.py record --protocol evaluation`` drives its runs (see
:mod:`pipeline.runner.evaluation_plan`) and the session's ``protocol`` says where every scored move lies on the log's
clock. :func:`window_runs` reads each move off the session's resampled displacement, relative to the rest reached
just before that run; :func:`score_recorded` turns them into the metrics and the gate.

What a rig cannot give: the oracle (the best constant power is searched on the same states, which only a simulator
can replay). Its place in the gate is taken by the runs' own repeatability, the standard error of the mean run, the
part of a target's error that no constant power removes. It is lower than the bench's oracle floor (which also holds
what a constant power cannot shape), so the same ``max_floor_ratio`` is stricter on recorded runs.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.config import EvaluateSection, Params
from pipeline.control.statistics import (
    GateSettings,
    Interval,
    gate_failures,
    paired_difference_ci,
    rms,
    score_ci,
    target_error,
)
from pipeline.runner.evaluation_plan import PLAN_VERSION

REST_WINDOW_S = 1.0  # the rest reference: the mean displacement over this long before the run's first command


def evaluation_plan(results: list[dict], controllers: tuple[str, ...], cfg: EvaluateSection, meta: dict) -> dict:
    """The bench evaluation's targets as a plan for the rig: start state, desired trajectory, planned powers."""
    targets = [{"name": r["target"], "kind": r["kind"], "seed": int(r["seed"]), "p_before_w": float(r["p_before_w"]),
                "p_from_w": float(r["p_from_w"]), "df_mm": float(r["df_mm"]), "duration_s": float(r["duration_s"]),
                "times_s": np.round(np.asarray(r["times_s"], float), 6).tolist(),
                "desired_mm": np.round(np.asarray(r["desired_mm"], float), 6).tolist(),
                "powers_w": {c: round(float(r[f"{c}_power_w"]), 6) for c in controllers}} for r in results]
    return {"plan_version": PLAN_VERSION, "registered_model": meta.get("registered_model"),
            "registered_version": meta.get("registered_version"), "controllers": list(controllers),
            "runs": cfg.runs, "precondition_s": cfg.precondition_s, "targets": targets}


def plan_from_protocol(protocol: dict) -> dict:
    """The plan a recorded evaluation session was driven from (its targets and the powers it applied): what the
    stage writes back as ``evaluation_plan.json``, so the next recording repeats it."""
    controllers = list(dict.fromkeys(w["controller"] for w in protocol["windows"]))
    powers: dict[str, dict[str, float]] = {}
    for w in protocol["windows"]:
        powers.setdefault(w["target"], {})[w["controller"]] = w["power_w"]
    return {"plan_version": PLAN_VERSION, "registered_model": protocol.get("registered_model"),
            "registered_version": protocol.get("registered_version"), "controllers": controllers,
            "runs": protocol.get("runs"), "precondition_s": protocol.get("precondition_s"),
            "targets": [{"name": name, **t, "powers_w": powers.get(name, {})} for name, t in
                        protocol["targets"].items()]}


def window_runs(series: pd.DataFrame, protocol: dict, protocol_start_s: float = 0.0) -> list[dict]:
    """Every scored move of one session: the displacement at the desired times after the move's command, relative
    to the rest before its run (valid samples only; a move the camera lost is reported with NaN). The windows' times
    are the protocol's; it started at ``protocol_start_s`` on the log's clock."""
    t = series.t_s.to_numpy() - protocol_start_s
    d = np.where(series.valid.to_numpy(), series.displacement_mm.to_numpy(), np.nan)
    ok = np.isfinite(d)
    out = []
    for w in protocol["windows"]:
        target = protocol["targets"][w["target"]]
        times = np.asarray(target["times_s"], float)
        before = ok & (t >= w["rest_end_s"] - REST_WINDOW_S) & (t <= w["rest_end_s"])
        at = w["move_start_s"] + times
        covered = ok.any() and t[ok][0] <= at[0] and t[ok][-1] >= at[-1] and before.any()
        if covered:
            run = np.interp(at, t[ok], d[ok]) - float(np.mean(d[before]))
        else:
            run = np.full(len(times), np.nan)
        out.append({**w, "run_mm": run})
    return out


def recorded_results(runs: list[dict], targets: dict[str, dict], controllers: list[str]) -> list[dict]:
    """Per target, every controller's runs and error (targets whose runs are all present for every controller)."""
    results = []
    for name, target in targets.items():
        mine = [r for r in runs if r["target"] == name]
        row: dict = {"target": name, "kind": target["kind"], "seed": target["seed"],
                     "p_before_w": target["p_before_w"], "p_from_w": target["p_from_w"], "df_mm": target["df_mm"],
                     "duration_s": target["duration_s"], "times_s": np.asarray(target["times_s"], float),
                     "desired_mm": np.asarray(target["desired_mm"], float)}
        complete = True
        for c in controllers:
            stack = [r["run_mm"] for r in mine if r["controller"] == c and np.all(np.isfinite(r["run_mm"]))]
            if not stack:
                complete = False
                break
            runs_mm = np.vstack(stack)
            row[f"{c}_runs_mm"] = runs_mm
            row[f"{c}_error_mm"] = target_error(row["desired_mm"], runs_mm)
            row[f"{c}_power_w"] = float(next(r["power_w"] for r in mine if r["controller"] == c))
            # the standard error of the mean run: what repeating cannot average away with this many runs
            row[f"{c}_repeatability_mm"] = float(rms(np.std(runs_mm, axis=0, ddof=1) / np.sqrt(len(runs_mm)))) \
                if len(runs_mm) > 1 else float("nan")
        if complete:
            results.append(row)
    return results


def score_recorded(results: list[dict], controllers: list[str], cfg: EvaluateSection) -> dict:
    """The bench evaluation's statistics on recorded runs: RMSE with CIs, paired differences against the ensemble,
    and the gate (its floor the ensemble's repeatability; a ``must_beat`` controller not recorded fails it)."""
    conf, res = cfg.gate.confidence, cfg.gate.resamples
    if "ensemble" not in controllers:
        raise ValueError("a recorded evaluation needs the ensemble's runs")
    errors = {c: np.array([r[f"{c}_error_mm"] for r in results]) for c in controllers}
    scores = {c: score_ci(errors[c], conf, res, seed=i) for i, c in enumerate(controllers)}
    paired: dict[str, Interval] = {c: paired_difference_ci(errors[c], errors["ensemble"], conf, res, seed=10 + i)
                                   for i, c in enumerate(controllers) if c != "ensemble"}
    floor = float(rms(np.array([r["ensemble_repeatability_mm"] for r in results])))
    floor_ratio = scores["ensemble"].value / floor if floor > 0 else float("inf")
    missing = [c for c in (*cfg.gate.must_beat, *cfg.gate.not_worse_than) if c not in paired]
    gate = GateSettings(cfg.gate.max_floor_ratio, tuple(c for c in cfg.gate.must_beat if c in paired),
                        tuple(c for c in cfg.gate.not_worse_than if c in paired))
    failures = [f"{c}: not recorded (the gate compares with it: record it with --controllers)" for c in missing]
    failures += gate_failures(paired, floor_ratio, gate, conf)
    baselines = {c: {"rmse_mm": round(scores[c].value, 5), "rmse_ci_mm": scores[c].as_list(),
                     "paired_diff_mm": round(paired[c].value, 5), "paired_diff_ci_mm": paired[c].as_list(),
                     "win_fraction": round(float(np.mean(errors[c] > errors["ensemble"])), 4)}
                 for c in controllers if c != "ensemble"}
    return {"rmse_mm": round(scores["ensemble"].value, 5), "rmse_ci_mm": scores["ensemble"].as_list(),
            "repeatability_floor_mm": round(floor, 5), "floor_ratio": round(floor_ratio, 4),
            "floor": "repeatability (the standard error of the mean run; no oracle on recorded runs)",
            "baselines": baselines, "gate_passed": not failures, "gate_failures": failures, "targets": len(results),
            "runs": int(min(len(r["ensemble_runs_mm"]) for r in results)) if results else 0}


def session_runs(folder: Path, params: Params, progress: Callable[[int], None] | None = None) -> tuple[list[dict],
                                                                                                        dict]:
    """One recorded evaluation session: its scored moves (:func:`window_runs`) and its protocol.

    The video (or Tracker export) is tracked with ``params.track``, synchronized (``video_start_in_log_s``, or
    ``"auto"``) and resampled onto the log's clock exactly as the training sessions are.
    """
    from pipeline.contract import ContractError, load_session
    from pipeline.resampling import resample
    from pipeline.vision.measure import measure_session
    from pipeline.vision.sync import sync_session

    session = load_session(folder)
    protocol = session.meta.protocol
    if protocol.get("name") != "evaluation" or not protocol.get("windows"):
        raise ContractError(f"{folder / 'session.json'}: not an evaluation session (its protocol names no windows: "
                            "record it with runner.py record --protocol evaluation)")
    track, _summary = measure_session(session, params.track, params.track.prefer, progress)
    offset = session.meta.video_start_in_log_s
    if offset == "auto":
        offset = sync_session(session, track, params.track.sync).offset_s
    series = resample(track, session.power_log, float(offset), params.resample.rate_hz, params.resample.max_gap_s,
                      str(folder / session.meta.power_log))
    start = float(((session.meta.model_extra or {}).get("recording") or {}).get("protocol_start_in_log_s", 0.0))
    return window_runs(series, protocol, start), {**protocol, "session": session.meta.session,
                                                  "offset_s": float(offset)}
