"""What a second process buys on this machine: throughput of two concurrent processes against one, for the two kinds
of work the pipeline spends its time on.

- ``python``: a scalar Python loop, as the simulated bench's step loop is (acquire, the evaluation's targets).
- ``ensemble``: the paper-scale ensemble's training step (20 members, the default widths, 202 rows, full batch),
  as train and finetune run it.

Each kind runs once alone, then twice at the same time (spawned processes, started together); the speedup is
2 × (time alone) / (time of the slower concurrent one): 2.0 when the machine has two cores' worth for that work,
1.0 when the two processes only share one. Session 20 (2-core AMD EPYC) trained fine-tuning's independent
candidates and the learning curve's two arms in worker processes: bit-identical results, but the stage took 253 s
against 237 s in one process, and the change was not kept. This script says why: python 1.91× and 2.22×, the
ensemble 1.10× and 1.33× (two runs; the host's speed varied 1.6× between them).

Run: ``.venv/bin/python benchmarks/cores.py [--epochs 600] [--loops 20000000]``.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import time

from _common import machine, save


def python_loop(n: int) -> float:
    start = time.perf_counter()
    total = 0
    for i in range(n):
        total += i * i
    return time.perf_counter() - start


def ensemble_steps(epochs: int) -> float:
    import numpy as np

    from pipeline.config import TrainSection
    from pipeline.model import training
    from pipeline.model.ensemble import bootstrap_counts, build_ensemble, draw_l2, train_ensemble

    cfg = TrainSection(seed=0)  # the pipeline's defaults: XLA-compiled steps
    training.setup_tensorflow(cfg)
    xla = training.xla_steps(cfg)
    rng = np.random.default_rng(0)
    rows, features, members = 202, 200, 20
    x, y = rng.normal(size=(rows, features)), rng.normal(size=rows)
    model = build_ensemble(members, features, [100, 50, 50, 20, 20, 20], draw_l2(members, 1.2e-3, 1.2e-3, 0),
                           x.mean(0), x.var(0), 0.0, 1.0, 0)
    counts = bootstrap_counts(rows, members, list(range(members)), None)
    args = (model, x, y, counts, x[:40], y[:40])
    train_ensemble(*args, 100, None, 2e-3, 0.5, 1200, 100, 0, jit_compile=xla)  # compiled before the clock
    start = time.perf_counter()
    train_ensemble(*args, epochs, None, 2e-3, 0.5, 1200, 100, 0, jit_compile=xla)
    return time.perf_counter() - start


def _run(kind: str, size: int, ready, results) -> None:  # in a spawned process
    ready.wait()
    results.put(python_loop(size) if kind == "python" else ensemble_steps(size))


def timed(kind: str, size: int, processes: int) -> list[float]:
    ctx = mp.get_context("spawn")
    ready, results = ctx.Event(), ctx.Queue()
    workers = [ctx.Process(target=_run, args=(kind, size, ready, results)) for _ in range(processes)]
    for w in workers:
        w.start()
    time.sleep(8.0 if kind == "ensemble" else 1.0)  # every process imported before the start (TensorFlow: seconds)
    ready.set()
    out = [results.get() for _ in workers]
    for w in workers:
        w.join()
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--epochs", type=int, default=600)
    ap.add_argument("--loops", type=int, default=20_000_000)
    args = ap.parse_args()
    rows = {}
    for kind, size in (("python", args.loops), ("ensemble", args.epochs)):
        alone = timed(kind, size, 1)[0]
        together = timed(kind, size, 2)
        rows[kind] = {"size": size, "alone_s": round(alone, 2), "together_s": [round(t, 2) for t in together],
                      "speedup": round(2 * alone / max(together), 2)}
        print(kind, rows[kind], flush=True)
    path = save("cores", {"benchmark": "cores", "machine": machine(), "command": "python benchmarks/cores.py "
                          f"--epochs {args.epochs} --loops {args.loops}", **rows})
    print(f"saved {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
