"""The stages' process pool: results in order, progress counted per call, a failing job re-raised, the pool kept."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from pipeline import parallel


def square(value: int, progress) -> int:
    if value < 0:
        raise ValueError(f"job {value} failed")
    if progress:
        progress(2)
    return value * value


def test_results_come_back_in_order_and_the_workers_are_kept_between_calls() -> None:
    first = parallel.run_parallel(square, list(range(6)), 12, "test", "job", 2, False)
    assert first == [v * v for v in range(6)]
    (pool, _), = parallel._POOLS.values()
    assert parallel.run_parallel(square, [7, 8], 4, "test", "job", 2, False) == [49, 64]
    assert [p for p, _ in parallel._POOLS.values()] == [pool]  # the same workers: no second start-up
    # a job that fails is re-raised here, and the pool still serves the next call
    with pytest.raises(ValueError, match="job -1 failed"):
        parallel.run_parallel(square, [1, -1, 2], 3, "test", "job", 2, False)
    assert parallel.run_parallel(square, [3, 4], 4, "test", "job", 2, False) == [9, 16]
    parallel.shutdown_pools()
    assert not parallel._POOLS
    assert parallel.run_parallel(square, [5, 6], 4, "test", "job", 2, False) == [25, 36]


def test_each_call_counts_its_own_progress(monkeypatch) -> None:
    counted: list[int] = []
    real = parallel.tqdm

    def recording(*args, **kwargs):
        bar = real(*args, **kwargs)
        update = bar.update
        bar.update = lambda n=1: (counted.append(n), update(n))[1]
        return bar

    monkeypatch.setattr(parallel, "tqdm", recording)
    parallel.run_parallel(square, list(range(5)), 10, "test", "job", 2, False)
    assert sum(counted) == 10  # 2 per job, from the workers' queue
    counted.clear()
    parallel.run_parallel(square, list(range(3)), 6, "test", "job", 2, False)
    assert sum(counted) == 6


def test_workers_see_the_import_path_and_environment_of_the_call(tmp_path: Path, monkeypatch) -> None:
    assert parallel.run_parallel(square, [1, 2], 2, "test", "job", 2, False) == [1, 4]
    # a module on a folder added after the pool started: the next call's workers import it (a new pool)
    (tmp_path / "late_plugin.py").write_text("def cube(value, progress):\n    return value ** 3\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    from late_plugin import cube

    assert parallel.run_parallel(cube, [2, 3], 2, "test", "job", 2, False) == [8, 27]
    monkeypatch.setenv("PARALLEL_TEST_VALUE", "7")
    assert parallel.run_parallel(environment, ["PARALLEL_TEST_VALUE"] * 2, 2, "test", "job", 2, False) == ["7", "7"]
    assert len(parallel._POOLS) == 1  # the earlier pools were stopped


def environment(name: str, progress) -> str | None:
    return os.environ.get(name)


def test_a_stages_default_worker_count_follows_the_environment(monkeypatch) -> None:
    from pipeline.errors import PipelineError

    monkeypatch.delenv(parallel.WORKERS_ENV, raising=False)
    assert parallel.default_workers() == (os.cpu_count() or 1)
    monkeypatch.setenv(parallel.WORKERS_ENV, "3")
    assert parallel.default_workers() == 3
    parallel.shutdown_pools()
    monkeypatch.setenv(parallel.WORKERS_ENV, "1")  # workers=0 then runs every job here: no pool is started
    assert parallel.run_parallel(environment, ["PIPELINE_WORKERS"] * 3, 3, "test", "job", 0, False) == ["1"] * 3
    assert not parallel._POOLS
    for bad in ("0", "two", "-1"):
        monkeypatch.setenv(parallel.WORKERS_ENV, bad)
        with pytest.raises(PipelineError, match=f"PIPELINE_WORKERS='{bad}': must be a whole number"):
            parallel.default_workers()
