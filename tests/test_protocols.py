"""The paper's excitation protocols."""

from __future__ import annotations

from itertools import permutations

import numpy as np
import pytest

from pipeline.bench import protocols


def test_paper_levels_are_eleven_from_zero_to_four_watts() -> None:
    levels = protocols.power_levels(0.0, 4.0, 0.4)
    assert len(levels) == 11
    assert levels[0] == 0.0 and levels[-1] == pytest.approx(4.0)


@pytest.mark.parametrize("seed", [0, 1, 2024])
def test_transition_sequence_takes_every_ordered_pair_exactly_once(seed: int) -> None:
    levels = protocols.power_levels(0.0, 4.0, 0.4)
    seq = protocols.transition_pairs(levels, seed)
    pairs = list(zip(seq[:-1], seq[1:]))
    assert len(pairs) == 110  # C(11, 2) pairs, each up and down
    assert sorted(pairs) == sorted(permutations(levels.tolist(), 2))
    assert seq[0] == seq[-1] == 0.0


def test_transition_schedule_lasts_dwell_per_transition_after_preconditioning() -> None:
    levels = protocols.power_levels(0.0, 4.0, 0.4)
    sched = protocols.transitions(levels, 30.0, seed=5, precondition_s=60.0)
    assert sched.total_s == pytest.approx(60.0 + 110 * 30.0)
    assert sched.at(np.array([0.0, 59.9]))[0] == 0.0


def test_sample_training_and_characterization_shapes() -> None:
    train = protocols.sample_training(0.1, (1, 2, 3, 4, 5, 6), 30.0)
    assert train.levels.tolist() == [0.1, 1, 0.1, 2, 0.1, 3, 0.1, 4, 0.1, 5, 0.1, 6, 0.1]
    stairs = protocols.characterization(6.0, 0.5, 30.0)
    assert stairs.levels.max() == 6.0 and len(stairs.levels) == 25
    assert np.all(np.diff(stairs.levels[:13]) == 0.5) and np.all(np.diff(stairs.levels[12:]) == -0.5)


def test_schedule_rejects_non_positive_durations() -> None:
    with pytest.raises(ValueError, match="longer than 0 s"):
        protocols.Schedule(np.array([1.0]), np.array([0.0]))


@pytest.mark.parametrize("per_session", [1, 11, 37, 109])
def test_recording_in_shorter_sessions_keeps_every_pair_once_each_from_rest(per_session: int) -> None:
    levels = protocols.power_levels(0.0, 4.0, 0.4)
    whole = protocols.recording(levels, [20.0, 30.0], seed=7, precondition_s=60.0)
    parts = protocols.recording(levels, [20.0, 30.0], seed=7, precondition_s=60.0, session_transitions=per_session)
    for dwell, circuit in zip((20.0, 30.0), whole):
        mine = [s for s in parts if s.dwell_s == dwell]
        assert len(mine) == -(-110 // per_session)
        pairs, previous_end = [], None
        for s in mine:
            seq = s.schedule.levels
            # every session starts as the paper's: at rest at the lowest level, preconditioned, then dwells
            assert seq[0] == 0.0 and s.schedule.durations_s[0] == 60.0 and np.all(s.schedule.durations_s[1:] == dwell)
            lead_in = previous_end is not None and previous_end != 0.0  # one move to where its part begins
            if lead_in:
                assert seq[1] == previous_end
                seq = seq[1:]
            assert 1 <= len(seq) - 1 <= per_session
            pairs += list(zip(seq[:-1], seq[1:]))
            previous_end = s.schedule.levels[-1]
        # the circuit, cut: each of its transitions is recorded once
        assert pairs == list(zip(circuit.schedule.levels[:-1], circuit.schedule.levels[1:]))
    assert len({s.name for s in parts}) == len(parts) and len({s.seed for s in parts}) == len(parts)
    assert parts[0].name == "dwell20s-01"


def test_recording_in_one_session_per_dwell_is_the_papers_protocol() -> None:
    levels = protocols.power_levels(0.0, 4.0, 0.4)
    paper = protocols.recording(levels, [20.0, 30.0, 40.0], seed=7, precondition_s=60.0)
    assert [s.name for s in paper] == ["dwell20s", "dwell30s", "dwell40s"]
    for n in (0, 110, 500):  # 0, or sessions at least as long as the circuit: nothing is cut
        same = protocols.recording(levels, [20.0, 30.0, 40.0], seed=7, precondition_s=60.0, session_transitions=n)
        assert [(s.name, s.seed) for s in same] == [(s.name, s.seed) for s in paper]
        assert all(np.array_equal(a.schedule.levels, b.schedule.levels) for a, b in zip(same, paper))
