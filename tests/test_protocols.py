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
