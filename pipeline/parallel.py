"""Running one job per session in parallel processes, with one progress bar over all of them."""

from __future__ import annotations

import atexit
import itertools
import multiprocessing as mp
import os
import queue as queue_module
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any, TypeVar

from tqdm import tqdm

from pipeline.errors import PipelineError

R = TypeVar("R")
Progress = Callable[[int], None]

# One pool per worker count for the life of the process. A spawned worker imports the stage's modules before its
# first job (2–3 s: scikit-learn, SciPy, pandas), and a stage calls run_parallel several times (the evaluation: its
# targets, programs and the twin's targets), so a pool per call cost ≈ 5.7 s each on the 2-core machine
# (benchmarks/parallel.py). The progress queue is handed to the workers when they start, not through a manager
# process (another spawned interpreter per call). A spawned worker keeps the import path, working directory and
# environment it started with, so a pool serves only calls made under the same ones (a test that adds a plugin's
# folder to sys.path gets workers that can import it, as a new pool per call gave).
_POOLS: dict[tuple, tuple[ProcessPoolExecutor, Any]] = {}
_CALLS = itertools.count()
_QUEUE: Any = None  # in a worker: the queue its jobs report progress to


def _set_queue(progress_queue: Any) -> None:
    global _QUEUE
    _QUEUE = progress_queue


def _call(fn: Callable[[Any, Progress | None], R], job: Any, call: int) -> R:
    progress_queue = _QUEUE
    if progress_queue is None:
        return fn(job, None)
    return fn(job, lambda n: progress_queue.put((call, n)))


def _pool(workers: int) -> tuple[ProcessPoolExecutor, Any]:
    key = (workers, tuple(sys.path), os.getcwd(), frozenset(os.environ.items()))  # what a spawned worker inherits
    if key not in _POOLS:
        shutdown_pools()  # workers started under another path, folder or environment
        # spawn, not fork: a forked child of a process that has loaded TensorFlow (as the test suite's workers have)
        # can abort when it collects TensorFlow's objects
        spawn = mp.get_context("spawn")
        progress_queue = spawn.Queue()
        pool = ProcessPoolExecutor(workers, mp_context=spawn, initializer=_set_queue, initargs=(progress_queue,))
        _POOLS[key] = (pool, progress_queue)
    return _POOLS[key]


def shutdown_pools() -> None:
    """Stop every pool's workers (at exit; also after a worker died, so that the next call starts afresh)."""
    while _POOLS:
        _, (pool, progress_queue) = _POOLS.popitem()
        pool.shutdown(wait=True, cancel_futures=True)
        progress_queue.close()


atexit.register(shutdown_pools)


WORKERS_ENV = "PIPELINE_WORKERS"


def default_workers() -> int:
    """The processes a stage uses when its ``workers`` knob is 0: ``$PIPELINE_WORKERS`` where set (a machine shared
    with other work, or a test suite that already runs one process per core, where a pool per test process would only
    add its start-up), else one per core."""
    value = os.environ.get(WORKERS_ENV, "").strip()
    if not value:
        return os.cpu_count() or 1
    if not value.isdigit() or int(value) < 1:
        raise PipelineError(f"{WORKERS_ENV}={value!r}: must be a whole number of processes, at least 1")
    return int(value)


def run_parallel(fn: Callable[[Any, Progress | None], R], jobs: Sequence[Any], total: int, desc: str,
                 unit: str, workers: int = 0, show_progress: bool = True) -> list[R]:
    """``[fn(job, progress) for job in jobs]`` in up to ``workers`` processes (0: :func:`default_workers`).

    ``fn`` must be importable (a module-level function); it reports work done by calling ``progress(n)``.
    Results come back in the order of ``jobs``; the first exception raised by a job is re-raised here.
    A single job, or a single worker, runs in this process (no start-up cost, easier debugging). The worker
    processes are kept for the next call (see ``_POOLS``).
    """
    workers = min(len(jobs), workers or default_workers())
    with tqdm(total=total, unit=unit, desc=desc, disable=not show_progress, mininterval=1.0) as bar:
        if workers <= 1:
            results = [fn(job, bar.update) for job in jobs]
        else:
            pool, progress_queue = _pool(workers)
            call = next(_CALLS)  # progress a late message of an earlier call carries is not this call's

            def drain() -> None:
                while True:
                    try:
                        tag, n = progress_queue.get_nowait()
                    except queue_module.Empty:
                        return
                    if tag == call:
                        bar.update(n)

            try:
                futures = [pool.submit(_call, fn, job, call) for job in jobs]
                while not all(f.done() for f in futures):
                    drain()
                    time.sleep(0.2)
                drain()
                results = [f.result() for f in futures]
            except BrokenProcessPool:
                shutdown_pools()
                raise
        bar.total = bar.n  # totals are estimates (a camera's start offset, frames that fail to decode)
        bar.refresh()
    return results
