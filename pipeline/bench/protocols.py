"""The paper's excitation protocols, as the bench runs them from ``params.yaml``.

The schedules themselves live in :mod:`pipeline.runner.protocols` (numpy only, shipped in every deployed bundle), so
the bench and ``runner.py record`` drive exactly the same protocols; this module adds what reads the configuration.
"""

from __future__ import annotations

from pipeline.config import AcquireSection
from pipeline.runner.protocols import (
    RecordingSession,
    Schedule,
    characterization,
    energy_j,
    power_levels,
    recording,
    sample_training,
    transition_pairs,
    transitions,
)

__all__ = ["RecordingSession", "Schedule", "characterization", "energy_j", "power_levels", "recording",
           "recording_dose_j", "recording_plan", "sample_training", "transition_pairs", "transitions"]


def recording_plan(acq: AcquireSection) -> list[RecordingSession]:
    """``params.yaml: acquire``'s training-data recording, session by session."""
    levels = power_levels(acq.levels_w.min, acq.levels_w.max, acq.levels_w.step)
    return recording(levels, acq.dwells_s, acq.seed, acq.precondition_s, acq.session_transitions)


def recording_dose_j(acq: AcquireSection) -> float:
    """The energy the specimen dissipates over the whole recording (how much recording it ages it)."""
    return sum(energy_j(s.schedule) for s in recording_plan(acq))
