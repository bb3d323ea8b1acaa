"""The evaluation on a rig: the bench evaluation's targets, with every controller's planned power, turned into one
protocol of repeated runs that ``runner.py record`` drives while the camera films (``evaluate.source: recorded``
then scores the session as the bench evaluation scores its runs).

The evaluate stage writes ``evaluation_plan.json`` (each target's start state, desired trajectory, and the power
every deployable controller planned for it); deploy ships it in the bundle. One *run* of a target with a controller
is, on the supply:

    rest_s at 0 W (the muscle cools to rest: the run's displacement reference)
    → p_before for precondition_s → p_from for the target's duration (its documented start state)
    → the controller's power for the target's duration (the move that is scored)

Runs are interleaved: every repeat visits every target, and each target's controllers come in a shuffled order (a
seeded one), so that slow drift on the rig (ageing, the room's temperature) falls on every controller alike and the
comparison stays paired by target and repeat.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import RunnerError
from .protocols import Schedule

PLAN_FILE = "evaluation_plan.json"
PLAN_VERSION = 1


@dataclass(frozen=True)
class EvaluationProtocol:
    """The schedule to drive and, for every scored move, where it lies on the session's clock."""

    schedule: Schedule
    windows: list[dict]  # target, controller, repeat, rest_end_s, move_start_s, duration_s, power_w
    targets: dict[str, dict]  # name → desired trajectory (times_s, desired_mm) and the target's description
    registered_model: str | None = None
    registered_version: str | None = None
    precondition_s: float = 0.0
    runs: int = 0

    def describe(self) -> dict:
        """What ``session.json: protocol`` records, so the session is scored from itself alone (and against the
        version it was planned for)."""
        return {"name": "evaluation", "plan_version": PLAN_VERSION, "registered_model": self.registered_model,
                "registered_version": self.registered_version, "precondition_s": self.precondition_s,
                "runs": self.runs, "windows": self.windows, "targets": self.targets}


def load_plan(path: str | Path) -> dict:
    """Read an ``evaluation_plan.json`` and check it holds targets with every controller's power."""
    path = Path(path)
    if not path.is_file():
        raise RunnerError(f"{path}: no evaluation plan (the evaluate stage writes it; deploy puts it in the bundle)")
    plan = json.loads(path.read_text())
    if plan.get("plan_version") != PLAN_VERSION or not plan.get("targets"):
        raise RunnerError(f"{path}: not an evaluation plan of version {PLAN_VERSION} with targets")
    return plan


def build_protocol(plan: dict, targets: int | None = None, controllers: list[str] | None = None,
                   repeats: int | None = None, rest_s: float = 60.0, seed: int = 0,
                   max_power_w: float | None = None) -> EvaluationProtocol:
    """The runs of the first ``targets`` targets × ``controllers`` × ``repeats``, interleaved (see the module)."""
    available = list(plan["controllers"])
    chosen = available if not controllers else list(controllers)
    unknown = sorted(set(chosen) - set(available))
    if unknown:
        raise RunnerError(f"controllers {unknown} are not in the plan (it has {', '.join(available)})")
    repeats = int(plan["runs"] if repeats is None else repeats)
    picked = plan["targets"][: targets or None]
    if repeats < 1 or not picked or rest_s < 0:
        raise RunnerError("an evaluation needs at least one target, one repeat, and rest_s ≥ 0")
    rng = np.random.default_rng(seed)
    levels: list[float] = []
    holds: list[float] = []
    windows: list[dict] = []
    clock = 0.0

    def hold(power: float, seconds: float) -> None:
        nonlocal clock
        if seconds > 0:
            levels.append(float(power))
            holds.append(float(seconds))
            clock += float(seconds)

    for repeat in range(repeats):
        for target in picked:
            for controller in rng.permutation(chosen).tolist():
                power = float(target["powers_w"][controller])
                if max_power_w is not None:
                    power = min(max(power, 0.0), max_power_w)
                hold(0.0, rest_s)
                rest_end = clock
                hold(target["p_before_w"], plan["precondition_s"])
                hold(target["p_from_w"], target["duration_s"])
                windows.append({"target": target["name"], "controller": controller, "repeat": repeat,
                                "rest_end_s": round(rest_end, 6), "move_start_s": round(clock, 6),
                                "duration_s": float(target["duration_s"]), "power_w": power})
                hold(power, target["duration_s"])
    hold(0.0, rest_s)  # the last move's relaxation is filmed too
    described = {t["name"]: {k: t[k] for k in ("kind", "seed", "p_before_w", "p_from_w", "df_mm", "duration_s",
                                                "times_s", "desired_mm")} for t in picked}
    return EvaluationProtocol(Schedule(np.asarray(levels), np.asarray(holds)), windows, described,
                              plan.get("registered_model"), plan.get("registered_version"),
                              float(plan["precondition_s"]), int(plan["runs"]))


def write_protocol_csv(protocol: EvaluationProtocol, path: str | Path) -> None:
    """The schedule as ``power_w,hold_s`` rows (what ``record --protocol csv`` reads), for a look or another tool."""
    rows = "\n".join(f"{p:.6g},{d:.6g}" for p, d in zip(protocol.schedule.levels, protocol.schedule.durations_s))
    Path(path).write_text("power_w,hold_s\n" + rows + "\n")
