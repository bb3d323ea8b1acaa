"""The evaluation on recorded runs (``evaluate.source: recorded``): the plan the bench evaluation hands to the rig,
and the scoring of the sessions the rig recorded from it, with the bench evaluation's statistics and gate.

The plan (:func:`evaluation_plan`) is every target's documented start state, desired trajectory and the power each
controller planned, the oracle's included; ``runner.py record --protocol evaluation`` drives its runs (see
:mod:`pipeline.runner.evaluation_plan`) and the session says where every hold began on the log's clock.
:func:`window_runs` reads each move off the session's resampled displacement, relative to the rest reached just
before that run; :func:`score_recorded` turns them into the metrics and the gate.

The desired move. The plan's trajectory starts where the bench's runs started (the mean measured start of its five
states); a rig's runs are other draws of the documented start state, and their mean lies about the per-run spread ×
√(1/repeats + 1/5) from the bench's (nylon: 0.17 mm per run, so 0.11–0.14 mm). Each controller is scored, as the
bench scores it, against the move from where its runs started (:func:`anchored_desired`): the same delayed
exponential to the target, from the runs' mean start reading. The error against the plan's own trajectory is kept
beside it.

The floor. On the bench the oracle is the best constant power, searched on the same states, which only a simulator
can replay; the bench oracle's power run on a rig is not the rig's best (on the virtual rig, whose specimen is not the
evaluation's, it scored 5× the bench oracle's error), so it is reported but not gated on. The rig's floor is its
repeatability: the standard error of a ``evaluate.runs``-run mean (the per-run spread across repeats / √runs), what
averaging that many runs cannot remove. An oracle's error also holds what no constant power can shape, so this floor
is at or below the bench's kind, and the same ``max_floor_ratio`` is stricter on recorded runs; it is normalized to
``evaluate.runs``, not to the repeats recorded, so recording more repeats does not make the gate harder to pass.
Fewer than :data:`MIN_TARGETS` scored targets fail the gate: a bootstrap interval over so few says nothing.
"""

from __future__ import annotations

import math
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
    win_fraction,
)
from pipeline.model.numpy_ensemble import plan
from pipeline.runner.evaluation_plan import PLAN_VERSION

REST_WINDOW_S = 1.0  # the rest reference: the mean displacement over this long before the run's first command
START_WINDOW_S = 0.5  # a run's measured start: the mean over this long before the move's command (as the bench reads
#   a still load: half a second of frames)
MIN_TARGETS = 10  # fewer scored targets fail the gate


def evaluation_plan(results: list[dict], controllers: tuple[str, ...], cfg: EvaluateSection, meta: dict) -> dict:
    """The bench evaluation's targets as a plan for the rig: start state, desired trajectory, planned powers."""
    targets = [{"name": r["target"], "kind": r["kind"], "seed": int(r["seed"]), "p_before_w": float(r["p_before_w"]),
                "p_from_w": float(r["p_from_w"]), "df_mm": float(r["df_mm"]), "duration_s": float(r["duration_s"]),
                "times_s": np.round(np.asarray(r["times_s"], float), 6).tolist(),
                "desired_mm": np.round(np.asarray(r["desired_mm"], float), 6).tolist(),
                "tau_s": round(float(r["tau_s"]), 6), "delay_s": round(float(r["delay_s"]), 6),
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


def window_runs(series: pd.DataFrame, protocol: dict, protocol_start_s: float = 0.0,
                hold_starts_s: list[float] | None = None) -> list[dict]:
    """Every scored move of one session: the displacement at the desired times after the move's command, relative
    to the rest before its run (the last ``REST_WINDOW_S`` of the rest hold). The commands' times are the ones the
    session recorded (``hold_starts_s``: where each hold began on the log's clock); without them the protocol's
    nominal times from ``protocol_start_s``. A move with any invalid sample (lost frames, a gap) is NaN."""
    t = series.t_s.to_numpy()
    d = np.where(series.valid.to_numpy(), series.displacement_mm.to_numpy(), np.nan)
    out = []
    for w in protocol["windows"]:
        target = protocol["targets"][w["target"]]
        times = np.asarray(target["times_s"], float)
        if hold_starts_s and "move_hold" in w and w["move_hold"] < len(hold_starts_s):
            rest_start, rest_end = hold_starts_s[w["rest_hold"]], hold_starts_s[w["start_hold"]]
            move_start = hold_starts_s[w["move_hold"]]
        else:
            rest_end, move_start = protocol_start_s + w["rest_end_s"], protocol_start_s + w["move_start_s"]
            rest_start = rest_end - REST_WINDOW_S
        before = (t >= max(rest_end - REST_WINDOW_S, rest_start)) & (t <= rest_end)
        at = move_start + times
        inside = len(t) > 1 and t[0] <= at[0] and at[-1] <= t[-1]
        # interpolation on the series with its NaNs left in: a move across a gap comes out NaN, never bridged
        run = np.interp(at, t, d) if inside else np.full(len(times), np.nan)
        rest = d[before]
        reference = float(np.mean(rest)) if rest.size and np.all(np.isfinite(rest)) else np.nan
        still = d[(t >= move_start - START_WINDOW_S) & (t <= move_start)]
        start = float(np.mean(still)) - reference if still.size and np.all(np.isfinite(still)) else np.nan
        out.append({**w, "run_mm": run - reference, "start_mm": start, "move_start_in_log_s": float(move_start)})
    return out


def anchored_desired(target: dict, start_mm: float) -> np.ndarray:
    """The target's desired trajectory re-planned from ``start_mm``: the same delayed exponential to ``df_mm`` (the
    plan's τ and dead time; a plan without them, the shape of its own trajectory), from where the runs started.

    The plan's trajectory starts at the bench's measured start, the mean of *its* runs; a rig's runs are other draws
    of the start state (their mean lies about the per-run spread × √(1/repeats + 1/5) away, 0.1–0.14 mm on nylon),
    and a controller cannot be blamed for where the preconditioning left the load. The bench scores every run
    against the move from its own measured start; so does this.
    """
    times, desired = np.asarray(target["times_s"], float), np.asarray(target["desired_mm"], float)
    df = float(target["df_mm"])
    tau, delay = target.get("tau_s"), target.get("delay_s")
    if tau is not None and delay is not None and float(tau) > 0:
        # the planner's own trajectory (the plan's times are its uniform grid over the move)
        return plan(start_mm, df, float(times[-1]), len(times), float(tau), float(delay))[:, 1]
    shape = (desired - df) / (desired[0] - df) if abs(desired[0] - df) > 1e-9 else np.ones(len(times))
    return df + (start_mm - df) * shape


def recorded_results(runs: list[dict], targets: dict[str, dict], controllers: list[str]) -> list[dict]:
    """Per target, every controller's runs and error, over the repeats (session, repeat) in which *every*
    controller's run is complete: a controller that lost a run does not get a mean of fewer runs than the others.

    A controller's error is against the desired move from its runs' measured start (:func:`anchored_desired`; the
    mean over the repeats scored, as the bench plans from the mean of its five); the error against the plan's own
    trajectory is kept beside it (``<controller>_plan_error_mm``)."""
    results = []
    for name, target in targets.items():
        mine = [r for r in runs if r["target"] == name and r["controller"] in controllers]
        complete: dict[tuple, dict[str, dict]] = {}
        for r in mine:
            if np.all(np.isfinite(r["run_mm"])) and np.isfinite(r.get("start_mm", 0.0)):
                complete.setdefault((r.get("session"), r["repeat"]), {})[r["controller"]] = r
        repeats = [key for key, got in complete.items() if set(got) == set(controllers)]
        if not repeats:
            continue
        row: dict = {"target": name, "kind": target["kind"], "seed": target["seed"],
                     "p_before_w": target["p_before_w"], "p_from_w": target["p_from_w"], "df_mm": target["df_mm"],
                     "duration_s": target["duration_s"], "times_s": np.asarray(target["times_s"], float),
                     "desired_mm": np.asarray(target["desired_mm"], float), "repeats": len(repeats)}
        for c in controllers:
            runs_mm = np.vstack([complete[key][c]["run_mm"] for key in repeats])
            # a move without its start reading (windows of an earlier version) is scored from the plan's start
            starts = [float(complete[key][c].get("start_mm", row["desired_mm"][0])) for key in repeats]
            start = float(np.mean(starts))
            row[f"{c}_runs_mm"] = runs_mm
            row[f"{c}_start_mm"] = start
            row[f"{c}_desired_mm"] = anchored_desired(target, start)
            row[f"{c}_error_mm"] = target_error(row[f"{c}_desired_mm"], runs_mm)
            row[f"{c}_plan_error_mm"] = target_error(row["desired_mm"], runs_mm)
            row[f"{c}_power_w"] = float(complete[repeats[0]][c]["power_w"])
            # one run's spread about the mean run (RMS over the trajectory): the rig's repeatability
            row[f"{c}_spread_mm"] = float(rms(np.std(runs_mm, axis=0, ddof=1))) if len(runs_mm) > 1 else math.nan
        results.append(row)
    return results


def score_recorded(results: list[dict], controllers: list[str], cfg: EvaluateSection) -> dict:
    """The bench evaluation's statistics on recorded runs: RMSE with CIs, paired differences against the ensemble,
    and the gate (its floor the rig's repeatability, see the module; a controller the gate compares with but the rig
    did not record fails it, and so do fewer than :data:`MIN_TARGETS` targets)."""
    conf, res = cfg.gate.confidence, cfg.gate.resamples
    if "ensemble" not in controllers:
        raise ValueError("a recorded evaluation needs the ensemble's runs")
    errors = {c: np.array([r[f"{c}_error_mm"] for r in results]) for c in controllers}
    scores = {c: score_ci(errors[c], conf, res, seed=i) for i, c in enumerate(controllers)}
    paired: dict[str, Interval] = {c: paired_difference_ci(errors[c], errors["ensemble"], conf, res, seed=10 + i)
                                   for i, c in enumerate(controllers) if c != "ensemble"}
    runs = int(min(r["repeats"] for r in results)) if results else 0
    spread = [r["ensemble_spread_mm"] for r in results if np.isfinite(r["ensemble_spread_mm"])]
    floor = float(rms(np.asarray(spread)) / math.sqrt(cfg.runs)) if spread else math.nan
    failures = []
    if len(results) < MIN_TARGETS:
        failures.append(f"{len(results)} targets scored: a gate needs at least {MIN_TARGETS} (record more --targets)")
    if runs < 2 or not floor > 0:
        floor_ratio = math.nan
        failures.append("floor: the runs' repeatability needs at least 2 repeats of every target")
    else:
        floor_ratio = scores["ensemble"].value / floor
    missing = [c for c in (*cfg.gate.must_beat, *cfg.gate.not_worse_than) if c not in paired]
    failures += [f"{c}: not recorded (the gate compares with it: record it with --controllers)" for c in missing]
    gate = GateSettings(cfg.gate.max_floor_ratio if math.isfinite(floor_ratio) else math.inf,
                        tuple(c for c in cfg.gate.must_beat if c in paired),
                        tuple(c for c in cfg.gate.not_worse_than if c in paired))
    failures += gate_failures(paired, floor_ratio if math.isfinite(floor_ratio) else 0.0, gate, conf)
    baselines = {c: {"rmse_mm": round(scores[c].value, 5), "rmse_ci_mm": scores[c].as_list(),
                     "paired_diff_mm": round(paired[c].value, 5), "paired_diff_ci_mm": paired[c].as_list(),
                     "win_fraction": round(win_fraction(errors[c], errors["ensemble"]), 4)}
                 for c in controllers if c != "ensemble"}
    return {"rmse_mm": round(scores["ensemble"].value, 5), "rmse_ci_mm": scores["ensemble"].as_list(),
            "oracle_rmse_mm": round(scores["oracle"].value, 5) if "oracle" in scores else None,
            "repeatability_floor_mm": round(floor, 5) if math.isfinite(floor) else None,
            "floor_ratio": round(floor_ratio, 4) if math.isfinite(floor_ratio) else None,
            "floor": f"repeatability: the standard error of a {cfg.runs}-run mean on the rig (no oracle can be "
                     "searched on a rig's states; the bench oracle's power, when recorded, is reported as 'oracle')",
            "baselines": baselines, "gate_passed": not failures, "gate_failures": failures, "targets": len(results),
            "runs": runs}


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
    recording = (session.meta.model_extra or {}).get("recording") or {}
    moves = window_runs(series, protocol, float(recording.get("protocol_start_in_log_s", 0.0)),
                        recording.get("hold_starts_in_log_s"))
    for move in moves:
        move["session"] = session.meta.session
    return moves, {**protocol, "session": session.meta.session, "offset_s": float(offset)}
