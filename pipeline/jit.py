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
