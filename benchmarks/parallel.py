"""The fixed cost of ``pipeline.parallel.run_parallel``, paid on every call of a stage that fans its work out.

A stage's spawned workers import the stage's main module before their first job (this script imports the evaluate
stage's, as ``python -m pipeline.stages.evaluate`` does), and the evaluation calls ``run_parallel`` three times per
specimen. The baseline is ``pipeline/parallel.py`` as it was at ``--baseline`` (default ``22b62d5``: a new pool and
a manager process for its progress queue on every call), read from git and run in this process on the same empty
jobs; the current one keeps its pool for the process's life. Reported: seconds per call, first call and later ones.

Run: ``.venv/bin/python benchmarks/parallel.py [--baseline 22b62d5] [--calls 4]``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import machine, save

import pipeline.stages.evaluate  # noqa: F401  (what a stage's workers import before their first job)
from pipeline import parallel as current

REPO = Path(__file__).resolve().parents[1]


def job(value: int, progress) -> int:
    if progress:
        progress(1)
    return value


def baseline_module(commit: str):
    """``pipeline/parallel.py`` at ``commit``, importable by the spawned workers too (its folder joins sys.path,
    which a spawned child inherits)."""
    source = subprocess.run(["git", "-C", str(REPO), "show", f"{commit}:pipeline/parallel.py"], check=True,
                            capture_output=True, text=True).stdout
    folder = Path(tempfile.mkdtemp())
    (folder / "parallel_baseline.py").write_text(source)
    sys.path.insert(0, str(folder))
    import parallel_baseline

    return parallel_baseline


def per_call(module, calls: int, jobs: int) -> list[float]:
    seconds = []
    for _ in range(calls):
        started = time.perf_counter()
        out = module.run_parallel(job, list(range(jobs)), jobs, "bench", "job", 0, False)
        seconds.append(time.perf_counter() - started)
        assert out == list(range(jobs))
    return seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--baseline", default="22b62d5")
    parser.add_argument("--calls", type=int, default=4)
    parser.add_argument("--jobs", type=int, default=8)
    args = parser.parse_args()
    old = per_call(baseline_module(args.baseline), args.calls, args.jobs)
    new = per_call(current, args.calls, args.jobs)
    command = " ".join(["benchmarks/parallel.py", *sys.argv[1:]])
    result = {"benchmark": "parallel", "machine": machine(), "command": command,
              "baseline": args.baseline, "calls": args.calls, "jobs_per_call": args.jobs,
              "baseline_s_per_call": [round(s, 2) for s in old], "current_s_per_call": [round(s, 2) for s in new],
              "baseline_total_s": round(sum(old), 2), "current_total_s": round(sum(new), 2),
              "ratio_total": round(sum(old) / sum(new), 2)}
    print(f"run_parallel, {args.calls} calls of {args.jobs} empty jobs: baseline {result['baseline_total_s']} s "
          f"({', '.join(f'{s:.2f}' for s in old)}), current {result['current_total_s']} s "
          f"({', '.join(f'{s:.2f}' for s in new)}): {result['ratio_total']}×")
    print(f"saved {save('parallel', result)}")


if __name__ == "__main__":
    main()
