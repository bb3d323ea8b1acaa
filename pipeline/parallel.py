"""Running one job per session in parallel processes, with one progress bar over all of them."""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any, TypeVar

from tqdm import tqdm

R = TypeVar("R")
Progress = Callable[[int], None]


def _call(fn: Callable[[Any, Progress | None], R], job: Any, queue: Any) -> R:
    return fn(job, queue.put if queue is not None else None)


def run_parallel(fn: Callable[[Any, Progress | None], R], jobs: Sequence[Any], total: int, desc: str,
                 unit: str, workers: int = 0, show_progress: bool = True) -> list[R]:
    """``[fn(job, progress) for job in jobs]`` in up to ``workers`` processes (0: one per core).

    ``fn`` must be importable (a module-level function); it reports work done by calling ``progress(n)``.
    Results come back in the order of ``jobs``; the first exception raised by a job is re-raised here.
    A single job, or a single worker, runs in this process (no start-up cost, easier debugging).
    """
    workers = min(len(jobs), workers or os.cpu_count() or 1)
    with tqdm(total=total, unit=unit, desc=desc, disable=not show_progress, mininterval=1.0) as bar:
        if workers <= 1:
            results = [fn(job, bar.update) for job in jobs]
        else:
            # spawn, for the queue's manager too: a forked child of a process that has loaded TensorFlow (as the
            # test suite's workers have) can abort when it collects TensorFlow's objects
            spawn = mp.get_context("spawn")
            with spawn.Manager() as manager, ProcessPoolExecutor(workers, mp_context=spawn) as pool:
                queue = manager.Queue()
                futures = [pool.submit(_call, fn, job, queue) for job in jobs]
                while not all(f.done() for f in futures):
                    while not queue.empty():
                        bar.update(queue.get())
                    time.sleep(0.2)
                while not queue.empty():
                    bar.update(queue.get())
                results = [f.result() for f in futures]
        bar.total = bar.n  # totals are estimates (a camera's start offset, frames that fail to decode)
        bar.refresh()
    return results
