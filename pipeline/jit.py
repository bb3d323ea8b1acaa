"""numba, optional: numeric loops compiled where it is installed, run as plain Python where it is not.

The loops compiled here are written so that numba's machine code performs the Python code's IEEE operations in
the same order, so both give the same numbers bit for bit (each user's tests hold it); compiling changes only the
time. numba is imported on first use (≈0.4 s), so a process that compiles nothing never pays for it.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any


@functools.cache
def numba_module() -> Any:
    """numba, or None where it is not installed."""
    try:
        import numba
    except ImportError:
        return None
    return numba


def available() -> bool:
    """Whether loops can be compiled here."""
    return numba_module() is not None


@functools.cache
def jit(function: Callable[..., Any]) -> Any:
    """``function`` compiled in nopython mode, once per process. Not cached on disk: the bench's loop closes over
    its material's kernels, which numba's cache cannot key on, and a stale cache of a kernel that another module
    inlined would outlive an edit of that module."""
    numba = numba_module()
    assert numba is not None, "pipeline.jit.jit needs numba (check available() first)"
    return numba.njit(function, cache=False)


ENGINES = ("auto", "compiled", "python")


class AutoSwitch:
    """When a process's ``engine="auto"`` loop goes from Python to compiled: once ``after`` units of work (the
    bench's steps, the camera's frames) have run in Python here, since compiling costs seconds a process and a
    process that does little (a unit test, a short recording) should never pay it. "compiled" compiles wherever numba
    is installed, "python" never; an unknown engine is refused by name (``what`` names the loop in the message). The
    numbers are the same either way: only the time differs."""

    def __init__(self, what: str, after: int) -> None:
        self.what, self.after, self.done = what, after, 0

    def check(self, engine: str) -> None:
        """Refuse an unknown engine before any work."""
        if engine not in ENGINES:
            raise ValueError(f"unknown {self.what} engine '{engine}' (auto, compiled or python)")

    def engaged(self) -> bool:
        """Whether this process has run enough in Python to have switched."""
        return self.done >= self.after and available()

    def choose(self, engine: str, units: int = 1) -> bool:
        """Whether ``units`` of work with ``engine`` take the compiled loop (counting them when they do not)."""
        self.check(engine)
        if engine == "python" or not available():
            return False
        if engine == "compiled" or self.engaged():
            return True
        self.done += units
        return False
