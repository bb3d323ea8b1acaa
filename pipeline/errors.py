"""The project's expected errors: one base class, so that anything else is a bug and keeps its traceback.

Every error a user can cause (a bad ``params.yaml``, a session folder that breaks the data contract, a stage run
before its inputs exist, a refused deployment) derives from :class:`PipelineError`; the stage command line
(:mod:`pipeline.stages._cli`) catches exactly this class, prints its one-line message and exits with status 2.
"""

from __future__ import annotations


class PipelineError(Exception):
    """A refusal the user can act on; the message names the file, key or value and what to do."""


class StageError(PipelineError):
    """A stage refuses its input; the message says why and what was left untouched."""
