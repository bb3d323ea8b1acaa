"""Speed of the bench's time step (``pipeline.bench.simulate``), most of the evaluation's cost (a recording's is its
video: ``benchmarks/render.py``).

The baseline is the whole ``pipeline`` package at ``--baseline`` (default ``77a74a0``: the step before its laws
were precomputed per run, its drifts filtered with ``lfilter`` and its clamps written as comparisons), unpacked
from git. The step's code spans several modules (the loop, the heat balance, each material's laws, the play
operator, the source), so the two versions cannot share one interpreter; they run in child processes instead,
alternately, ``--rounds`` times each, on the same runs, and each keeps its best time (the host's speed drifts over
minutes; alternating gives both the same spells), and the median of the rounds' back-to-back ratios is reported
beside the ratio of the bests. Every output of the current code is compared with the baseline's for bit-identity.

The current code runs twice in its child: its Python loop (``engine="python"``, the row's ``us_per_frame``), then
the numba-compiled loop (``engine="compiled"``, :mod:`pipeline.bench.compiled`, after one untimed run that compiles
it, whose time is reported as ``compile_s``): ``compiled_speedup`` is their ratio in the same process, and the
compiled runs are compared with the baseline's bit for bit too.

Run: ``.venv/bin/python benchmarks/simulate.py [--baseline 77a74a0] [--rounds 3] [--repeats 3]``.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

import numpy as np
from _common import machine, save

REPO = Path(__file__).resolve().parents[1]
LEVELS = {"nylon": [1.0, 3.0, 0.0, 2.0], "nitinol": [0.1, 0.25, 0.06, 0.2]}

#: what a child process runs: ten 80 s runs per material from an aged specimen, the best of ``repeats`` per-frame
#: times (µs), and every output saved for the comparison
CHILD = """
import json, sys, time
import numpy as np
from pipeline.bench import build_bench
from pipeline.bench.protocols import Schedule
from pipeline.bench.simulate import simulate

levels, repeats, out, engines = json.loads(sys.argv[1]), int(sys.argv[2]), sys.argv[3], json.loads(sys.argv[4])
times, arrays = {}, {}
for engine in engines:  # "default": the baseline's simulate, which has no engine argument
    options = {} if engine == "default" else {"engine": engine}
    for material, powers in levels.items():
        actuator, _ = build_bench(material)
        schedule = Schedule(np.array(powers), np.full(len(powers), 20.0))
        started = time.perf_counter()
        simulate(actuator, schedule, 1 / 30, np.random.default_rng(99), start_dose_j=1000.0, **options)
        times[f"{engine}/{material}/first_s"] = time.perf_counter() - started  # the compiled loop compiles here
        best = float("inf")
        for _ in range(repeats):
            started, frames = time.perf_counter(), 0
            for seed in range(10):
                run = simulate(actuator, schedule, 1 / 30, np.random.default_rng(seed), start_dose_j=1000.0,
                               **options)
                frames += len(run.t_s)
                for name in ("displacement_mm", "voltage_v", "current_a", "resistance_ohm", "temperature_c"):
                    arrays[f"{engine}/{material}/{seed}/{name}"] = getattr(run, name)
            best = min(best, (time.perf_counter() - started) / frames * 1e6)
        times[f"{engine}/{material}"] = best
np.savez(out, **arrays)
print(json.dumps(times))
"""


def unpack(commit: str) -> Path:
    """The ``pipeline`` package as it was at ``commit``, in a new temporary folder (returned: its parent)."""
    archive = subprocess.run(["git", "-C", str(REPO), "archive", commit, "pipeline"], check=True,
                             capture_output=True).stdout
    folder = Path(tempfile.mkdtemp(prefix="simulate-baseline-"))
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        tar.extractall(folder, filter="data")
    return folder


def child(package_root: Path, repeats: int, out: Path, engines: list[str]) -> dict[str, float]:
    """One child process's best per-frame times per engine and material, importing ``pipeline`` from
    ``package_root``."""
    env = {**os.environ, "PYTHONPATH": str(package_root), "OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, "-c", CHILD, json.dumps(LEVELS), str(repeats), str(out),
                           json.dumps(engines)], check=True, capture_output=True, text=True, env=env,
                          cwd=package_root)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--baseline", default="77a74a0", help="the commit whose pipeline package is the baseline")
    ap.add_argument("--rounds", type=int, default=3, help="alternations of baseline and current child processes")
    ap.add_argument("--repeats", type=int, default=3, help="timed repeats inside each child")
    args = ap.parse_args()
    baseline_root, scratch = unpack(args.baseline), Path(tempfile.mkdtemp(prefix="simulate-out-"))
    arms = {"baseline": ("default", baseline_root), "current": ("python", REPO), "compiled": ("compiled", REPO)}
    best = {arm: dict.fromkeys(LEVELS, float("inf")) for arm in arms}
    compile_s: dict[str, float] = {}
    ratios: dict[str, list[float]] = {m: [] for m in LEVELS}  # each round's baseline / current, measured back to back
    for round_ in range(args.rounds):
        measured: dict[str, dict[str, float]] = {}
        times = child(baseline_root, args.repeats, scratch / "baseline.npz", ["default"])
        times |= child(REPO, args.repeats, scratch / "current.npz", ["python", "compiled"])
        for arm, (engine, _) in arms.items():
            measured[arm] = {m: times[f"{engine}/{m}"] for m in LEVELS}
            best[arm] = {m: min(best[arm][m], measured[arm][m]) for m in LEVELS}
            print(f"round {round_ + 1} {arm}: " + ", ".join(f"{m} {t:.2f} µs" for m, t in measured[arm].items()),
                  flush=True)
        compile_s = {m: times[f"compiled/{m}/first_s"] for m in LEVELS}
        for m in LEVELS:
            ratios[m].append(measured["baseline"][m] / measured["current"][m])
    now, then = np.load(scratch / "current.npz"), np.load(scratch / "baseline.npz")
    rows = {}
    for material in LEVELS:
        keys = [k for k in then.files if k.startswith(f"default/{material}/")]
        identical = all(set(keys) == {k.replace(engine, "default", 1) for k in now.files
                                      if k.startswith(f"{engine}/{material}/")}
                        and all(np.array_equal(now[k.replace("default", engine, 1)], then[k]) for k in keys)
                        for engine in ("python", "compiled"))
        rows[material] = {"us_per_frame": round(best["current"][material], 2),
                          "baseline_us_per_frame": round(best["baseline"][material], 2),
                          "speedup": round(best["baseline"][material] / best["current"][material], 2),
                          # robust to the host's drift within a round: the median of the back-to-back ratios
                          "median_round_speedup": round(float(np.median(ratios[material])), 2),
                          "round_speedups": [round(r, 2) for r in ratios[material]],
                          "compiled_us_per_frame": round(best["compiled"][material], 3),
                          "compiled_speedup": round(best["current"][material] / best["compiled"][material], 1),
                          "compile_s": round(compile_s[material], 2),
                          "bit_identical": identical}
        print(material, rows[material], flush=True)
    result = {"benchmark": "simulate", "command": f"python benchmarks/simulate.py --baseline {args.baseline} "
              f"--rounds {args.rounds} --repeats {args.repeats}", "machine": machine(), "rows": rows}
    print(f"saved {save('simulate', result)}")
    return 0 if all(r["bit_identical"] for r in rows.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
