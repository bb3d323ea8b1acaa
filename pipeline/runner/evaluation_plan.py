"""The evaluation on a rig: the bench evaluation's targets, with every controller's planned power, turned into one
protocol of repeated runs that ``runner.py record`` drives while the camera films (``evaluate.source: recorded``
then scores the session as the bench evaluation scores its runs).

The evaluate stage writes ``evaluation_plan.json`` (each target's start state, desired trajectory, and the power
every deployable controller planned for it); deploy ships it in the bundle. One *run* of a target with a controller
is, on the supply:

    rest_s at 0 W (the muscle cools to rest: the run's displacement reference)
    → p_before for precondition_s → p_from for the target's duration (its documented start state)
    → the controller's power for the target's duration (the move that is scored)

Runs are interleaved: every repeat visits every target, so that slow drift on the rig (ageing, the room's
temperature) falls on every controller alike, and each target's controllers come in the orders of a Williams design
(a Latin square in which every controller follows every other equally often; its rows taken in turn, target after
target and repeat after repeat, the controllers' labels assigned by a seeded draw), so that what one run leaves in
the muscle (the hysteresis and creep a rest does not quite erase) falls on every controller alike too. The
comparison is paired by target (each controller's mean run over the same repeats).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from itertools import zip_longest
from pathlib import Path

import numpy as np

from .errors import RunnerError
from .protocols import Schedule

PLAN_FILE = "evaluation_plan.json"
PLAN_VERSION = 1
MIN_REST_S = 5.0  # a run's displacement reference is the rest before it: at least this long (the default is longer)


@dataclass(frozen=True)
class EvaluationProtocol:
    """The schedule to drive and, for every scored move, where it lies on the session's clock."""

    schedule: Schedule
    windows: list[dict]  # target, controller, repeat, rest_end_s, move_start_s, duration_s, power_w
    targets: dict[str, dict]  # name → desired trajectory (times_s, desired_mm) and the target's description
    registered_model: str | None = None
    registered_version: str | None = None
    precondition_s: float = 0.0
    runs: int = 0  # the repeats recorded
    rest_s: float = 0.0

    def describe(self) -> dict:
        """What ``session.json: protocol`` records, so the session is scored from itself alone (and against the
        version it was planned for)."""
        return {"name": "evaluation", "plan_version": PLAN_VERSION, "registered_model": self.registered_model,
                "registered_version": self.registered_version, "precondition_s": self.precondition_s,
                "runs": self.runs, "rest_s": self.rest_s, "windows": self.windows, "targets": self.targets}


def load_plan(path: str | Path) -> dict:
    """Read an ``evaluation_plan.json`` and check it: targets, every controller's power finite and non-negative."""
    path = Path(path)
    if not path.is_file():
        raise RunnerError(f"{path}: no evaluation plan (the evaluate stage writes it; deploy puts it in the bundle)")
    plan = json.loads(path.read_text())
    if plan.get("plan_version") != PLAN_VERSION or not plan.get("targets"):
        raise RunnerError(f"{path}: not an evaluation plan of version {PLAN_VERSION} with targets")
    for t in plan["targets"]:
        values = [t["p_before_w"], t["p_from_w"], t["duration_s"], *t["powers_w"].values()]
        if not all(isinstance(v, (int, float)) and math.isfinite(v) and v >= 0 for v in values):
            raise RunnerError(f"{path}: target {t.get('name')!r} holds a power or duration that is not a finite, "
                              "non-negative number")
    return plan


def williams_orders(n: int) -> list[list[int]]:
    """The rows of a Williams design for ``n`` treatments: every row is an order of ``0 … n−1``, and over the rows
    every treatment immediately follows every other the same number of times (n rows for an even ``n``, 2n for an
    odd one: the square and its mirror), so first-order carry-over is balanced; exactly so over a session whose
    targets × repeats is a multiple of the rows' number, nearly so otherwise."""
    if n < 1:
        raise ValueError("a Williams design needs at least one treatment")
    first = [0]
    for k in range(1, n):  # 0, 1, n−1, 2, n−2, …
        first.append((k + 1) // 2 if k % 2 else n - k // 2)
    rows = [[(v + i) % n for v in first] for i in range(n)]
    return rows + [row[::-1] for row in rows] if n % 2 else rows


def pick_targets(plan: dict, count: int | None, seed: int) -> list[dict]:
    """``count`` of the plan's targets, a seeded draw taking the kinds in turn (validation, off-grid, …), so that a
    short rig session still sees every kind; all of them, in the plan's order, without a count."""
    targets = list(plan["targets"])
    if not count or count >= len(targets):
        return targets
    rng = np.random.default_rng(seed)
    by_kind = {kind: [targets[i] for i in rng.permutation([i for i, t in enumerate(targets) if t["kind"] == kind])]
               for kind in dict.fromkeys(t["kind"] for t in targets)}
    order = [t for group in zip_longest(*by_kind.values()) for t in group if t is not None]
    return order[:count]


def build_protocol(plan: dict, targets: int | None = None, controllers: list[str] | None = None,
                   repeats: int | None = None, rest_s: float | None = None, seed: int = 0,
                   max_power_w: float | None = None) -> EvaluationProtocol:
    """The runs of ``targets`` targets (:func:`pick_targets`) × ``controllers`` × ``repeats``, interleaved (see the
    module). ``rest_s`` defaults to five times the longest move, several of the muscle's cooling times. Every window
    names its holds (``rest_hold``, ``start_hold``, ``move_hold``: indices in the schedule), so that a session is
    scored at the times its holds really began."""
    available = list(plan["controllers"])
    chosen = available if not controllers else list(controllers)
    unknown = sorted(set(chosen) - set(available))
    if unknown:
        raise RunnerError(f"controllers {unknown} are not in the plan (it has {', '.join(available)})")
    repeats = int(plan["runs"] if repeats is None else repeats)
    picked = pick_targets(plan, targets, seed)
    longest = max(float(t["duration_s"]) for t in plan["targets"])
    rest_s = 5.0 * longest if rest_s is None else float(rest_s)
    if repeats < 1 or not picked:
        raise RunnerError("an evaluation needs at least one target and one repeat")
    if not rest_s >= MIN_REST_S:
        raise RunnerError(f"--rest-s {rest_s:g}: every run starts from a rest of at least {MIN_REST_S:g} s (its "
                          "displacement reference)")
    rng = np.random.default_rng(seed)
    labels = rng.permutation(chosen).tolist()  # which controller is treatment 0, 1, …: a seeded draw
    orders = williams_orders(len(labels))
    levels: list[float] = []
    holds: list[float] = []
    windows: list[dict] = []
    clock = 0.0

    def hold(power: float, seconds: float) -> int:
        """Append a hold; its index in the schedule."""
        nonlocal clock
        levels.append(float(power))
        holds.append(float(seconds))
        clock += float(seconds)
        return len(holds) - 1

    for repeat in range(repeats):
        for t, target in enumerate(picked):
            for controller in (labels[i] for i in orders[(repeat * len(picked) + t) % len(orders)]):
                power = float(target["powers_w"][controller])
                if max_power_w is not None:
                    power = min(max(power, 0.0), max_power_w)
                rest = hold(0.0, rest_s)
                rest_end = clock
                start = hold(target["p_before_w"], plan["precondition_s"])
                hold(target["p_from_w"], target["duration_s"])
                move_start = clock
                move = hold(power, target["duration_s"])
                windows.append({"target": target["name"], "controller": controller, "repeat": repeat,
                                "rest_end_s": round(rest_end, 6), "move_start_s": round(move_start, 6),
                                "rest_hold": rest, "start_hold": start, "move_hold": move,
                                "duration_s": float(target["duration_s"]), "power_w": power,
                                "clamped": power != float(target["powers_w"][controller])})
    hold(0.0, rest_s)  # the last move's relaxation is filmed too
    described = {t["name"]: {k: t[k] for k in ("kind", "seed", "p_before_w", "p_from_w", "df_mm", "duration_s",
                                                "times_s", "desired_mm", "tau_s", "delay_s") if k in t}
                 for t in picked}  # (a plan of an earlier version has no tau_s and delay_s: they are optional)
    return EvaluationProtocol(Schedule(np.asarray(levels), np.asarray(holds)), windows, described,
                              plan.get("registered_model"), plan.get("registered_version"),
                              float(plan["precondition_s"]), repeats, rest_s)


def write_protocol_csv(protocol: EvaluationProtocol, path: str | Path) -> None:
    """The schedule as ``power_w,hold_s`` rows (what ``record --protocol csv`` reads), for a look or another tool."""
    rows = "\n".join(f"{p:.6g},{d:.6g}" for p, d in zip(protocol.schedule.levels, protocol.schedule.durations_s))
    Path(path).write_text("power_w,hold_s\n" + rows + "\n")
