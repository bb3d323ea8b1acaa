"""Excitation protocols of the paper as piecewise-constant setpoint schedules, shared by the bench and the rig.

(a) sample training (Fig. 1A), (b) characterization staircase (Fig. 1B), (c) the training-data protocol
(Fig. 2A): 11 levels from 0 to 4 W and every ordered pair of levels visited exactly once.

The simulated bench (``pipeline.bench``) runs these schedules through its physics; ``runner.py record`` runs the
same ones on a real supply. Numpy only: this module travels in every deployed bundle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Schedule:
    """Setpoint ``levels[i]`` held for ``durations_s[i]``, one after another, starting at t = 0."""

    levels: np.ndarray
    durations_s: np.ndarray

    def __post_init__(self) -> None:
        if len(self.levels) != len(self.durations_s) or len(self.levels) == 0:
            raise ValueError("a schedule needs as many durations as levels, at least one")
        if np.any(np.asarray(self.durations_s) <= 0):
            raise ValueError("every step of a schedule must last longer than 0 s")

    @property
    def starts_s(self) -> np.ndarray:
        return np.concatenate([[0.0], np.cumsum(self.durations_s)[:-1]])

    @property
    def total_s(self) -> float:
        return float(np.sum(self.durations_s))

    def at(self, t_s: np.ndarray) -> np.ndarray:
        """Setpoint at each time (the last level holds past the end)."""
        idx = np.searchsorted(np.cumsum(self.durations_s), np.asarray(t_s), side="right")
        return np.asarray(self.levels, dtype=float)[np.clip(idx, 0, len(self.levels) - 1)]


def power_levels(min_w: float, max_w: float, step_w: float) -> np.ndarray:
    """Evenly spaced power levels including both ends (0–4 W in 0.4 W steps gives the paper's 11)."""
    count = int(round((max_w - min_w) / step_w)) + 1
    return np.round(np.linspace(min_w, max_w, count), 10)


def sample_training(base_w: float = 0.1, amplitudes_w: tuple[float, ...] = (1, 2, 3, 4, 5, 6),
                    step_s: float = 30.0) -> Schedule:
    """Protocol (a): 30 s steps from a 0.1 W base up to each amplitude and back (paper Fig. 1A)."""
    levels = [base_w]
    for amp in amplitudes_w:
        levels += [amp, base_w]
    return Schedule(np.asarray(levels, float), np.full(len(levels), float(step_s)))


def characterization(max_w: float = 6.0, step_w: float = 0.5, dwell_s: float = 30.0) -> Schedule:
    """Protocol (b): 0 → max → 0 W staircase in ``step_w`` increments (paper Fig. 1B)."""
    up = power_levels(0.0, max_w, step_w)
    levels = np.concatenate([up, up[-2::-1]])
    return Schedule(levels, np.full(len(levels), float(dwell_s)))


def transition_pairs(levels: np.ndarray, seed: int) -> np.ndarray:
    """A sequence of levels that takes every ordered pair (a→b, a≠b) exactly once.

    The complete directed graph on the levels has in-degree = out-degree everywhere, so an Eulerian circuit
    exists (Hierholzer's algorithm); a seeded shuffle of each node's successors varies the order. The circuit
    starts and ends at the lowest level. For 11 levels it has C(11,2)·2 = 110 transitions.
    """
    n = len(levels)
    rng = np.random.default_rng(seed)
    successors = {i: [j for j in rng.permutation(n).tolist() if j != i] for i in range(n)}
    stack, circuit = [0], []
    while stack:
        node = stack[-1]
        if successors[node]:
            stack.append(successors[node].pop())
        else:
            circuit.append(stack.pop())
    return np.asarray(levels)[circuit[::-1]]


def preconditioned(sequence: np.ndarray, dwell_s: float, precondition_s: float) -> Schedule:
    """``sequence``'s levels each held ``dwell_s``, the first ``precondition_s`` (``dwell_s`` when that is 0)."""
    durations = np.full(len(sequence), float(dwell_s))
    durations[0] = float(precondition_s) if precondition_s > 0 else float(dwell_s)
    return Schedule(np.asarray(sequence, float), durations)


def transitions(levels: np.ndarray, dwell_s: float, seed: int, precondition_s: float) -> Schedule:
    """Protocol (c): a preconditioning hold at the lowest level, then every ordered pair, each held ``dwell_s``."""
    return preconditioned(transition_pairs(levels, seed), dwell_s, precondition_s)


@dataclass(frozen=True)
class RecordingSession:
    """One session of the training-data recording: its name, noise seed and schedule (protocol (c) at one dwell)."""

    name: str
    seed: int
    schedule: Schedule
    dwell_s: float


def recording(levels: np.ndarray, dwells_s: list[float], seed: int, precondition_s: float,
              session_transitions: int = 0) -> list[RecordingSession]:
    """The training-data recording: one session per dwell, in the order a rig records them.

    ``session_transitions`` > 0 cuts each dwell's circuit into consecutive sessions of at most that many of its
    transitions, each with its own noise seed and each started as the paper's sessions are: from rest, preconditioned
    at the lowest level (``precondition_s``), then one dwell's move to where its part of the circuit begins (unless
    that is the lowest level), then that part. Every transition of the circuit is recorded once, plus at most one
    move from the lowest level per session, from a specimen whose creep and hysteresis memory hold only its own
    session's moves, as every move the runner makes after a start from rest does. (A session has to start at the
    lowest level: the camera's first frame is the rest every displacement is measured from.) On a rig each session
    starts from an element rested long enough to forget the last one (the nylon coil's slowest creep is ~900 s: an
    hour), so the recording takes that much longer. 0: the paper's one session per dwell.
    """
    sessions = []
    for i, dwell in enumerate(dwells_s):
        session_seed = int(np.random.SeedSequence([seed, i]).generate_state(1)[0])
        circuit = transitions(levels, dwell, session_seed, precondition_s)
        parts = cut_circuit(circuit.levels, session_transitions)
        if len(parts) == 1:
            sessions.append(RecordingSession(f"dwell{dwell:g}s", session_seed, circuit, float(dwell)))
            continue
        for j, part in enumerate(parts):
            part_seed = int(np.random.SeedSequence([seed, i, j]).generate_state(1)[0])
            sessions.append(RecordingSession(f"dwell{dwell:g}s-{j + 1:02d}", part_seed,
                                             preconditioned(part, dwell, precondition_s), float(dwell)))
    return sessions


def cut_circuit(circuit: np.ndarray, per_session: int) -> list[np.ndarray]:
    """``circuit``'s levels (it starts at the lowest) in consecutive parts of at most ``per_session`` transitions,
    each led in from the lowest level where it begins elsewhere; the whole circuit where ``per_session`` is 0 or at
    least its length."""
    n = len(circuit) - 1
    if per_session <= 0 or per_session >= n:
        return [circuit]
    lowest = circuit[0]
    parts = [circuit[first:first + per_session + 1] for first in range(0, n, per_session)]
    return [part if part[0] == lowest else np.concatenate([[lowest], part]) for part in parts]


def energy_j(schedule: Schedule) -> float:
    """The electrical energy a constant-power schedule dissipates (its setpoints are watts)."""
    return float(np.sum(np.asarray(schedule.levels, float) * np.asarray(schedule.durations_s, float)))
