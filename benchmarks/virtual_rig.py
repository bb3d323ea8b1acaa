"""Cost of running the evaluation through the virtual rig: one move from a preconditioned state, executed by the
runner's executor on its sim driver (restore a snapshot, the executor's commands and read-backs, the hold), against
the direct simulation the evaluation made before (one ``simulate`` call from the state), in the same process, on
one core, on the same states.

Run: ``.venv/bin/python benchmarks/virtual_rig.py [--runs 200]``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse
import time

import numpy as np
from _common import machine, save

from pipeline.bench import build_bench
from pipeline.bench.protocols import Schedule
from pipeline.bench.simulate import simulate
from pipeline.control.virtual_rig import VirtualRig, holds

MOVES = {"nylon": (1.0, 2.0, 3.0, 30.0), "nitinol": (0.06, 0.1, 0.25, 10.0)}  # before, from, move power, move s


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=200, help="moves timed per material and path")
    args = ap.parse_args()
    rows = []
    for material, (p_before, p_from, power, move_s) in MOVES.items():
        actuator, camera = build_bench(material)
        rig = VirtualRig(actuator, camera, 10.0)
        pre = rig.run(rig.at_rest(), holds([p_before, p_from], [200.0, 20.0]), physics=np.random.SeedSequence(0))
        seeds = np.random.SeedSequence(1).spawn(args.runs)
        dt = rig.dt
        direct = through = 0.0
        for seed in seeds:  # interleaved, so that a machine's changing speed meets both paths alike
            started = time.perf_counter()
            simulate(actuator, Schedule(np.array([power]), np.array([move_s + dt])), dt, np.random.default_rng(seed),
                     state=pre.end.state)
            middle = time.perf_counter()
            rig.run(pre.end, holds([power], [move_s]), physics=seed)
            direct, through = direct + middle - started, through + time.perf_counter() - middle
        direct, through = direct / args.runs, through / args.runs
        rows.append({"material": material, "move_s": move_s, "direct_ms": round(direct * 1e3, 3),
                     "virtual_rig_ms": round(through * 1e3, 3), "ratio": round(through / direct, 3)})
        print(rows[-1], flush=True)
    result = {"benchmark": "virtual_rig", "command": f"python benchmarks/virtual_rig.py --runs {args.runs}",
              "machine": machine(), "rows": rows}
    print(f"saved {save('virtual_rig', result)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
