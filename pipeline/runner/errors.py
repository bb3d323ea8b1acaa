"""The runner's exceptions: what it refuses (nothing sent), what stops a run (output switched off)."""

from __future__ import annotations


class RunnerError(Exception):
    """An input or a plan the runner refuses; nothing has been sent to the instrument."""


class WatchdogTripped(RuntimeError):
    """The instrument stopped answering; the run was stopped and the output switched off."""


class Terminated(BaseException):
    """SIGTERM: unwinds like Ctrl-C, through every ``finally``."""
