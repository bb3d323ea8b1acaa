"""Benchmark: the train section's networks (its members, epochs and schedule) on the default dataset's fit rows.

Times, in this process: the vectorized ensemble with XLA-compiled steps (as the pipeline trains it on a CPU,
``train.xla``); the same model op by op in TensorFlow's graph with its op determinism (the pipeline's way before
session 23; it runs second, because op determinism cannot be switched off again); and a naive loop of 20 separate
``model.fit`` calls (timed for a few hundred epochs and extrapolated linearly, which favours it: it ignores nothing
but its constant start-up). Goals: issue 5's ≤ 150 s and ≥ 30× the naive loop; the XLA steps must be bit-identical
for a seed (trained twice here and compared). Uses ``data/processed/<material>/dataset`` (``dvc repro split`` makes
it; this script runs that when it is missing). Run: ``.venv/bin/python benchmarks/train.py [--naive-epochs N]``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
import keras
import numpy as np
import tensorflow as tf
from _common import machine, save

from pipeline.config import load_params
from pipeline.dataset import read_dataset
from pipeline.model.ensemble import bootstrap_counts, build_ensemble, draw_l2, train_ensemble

REPO = Path(__file__).resolve().parents[1]
GOAL_S, GOAL_RATIO = 150.0, 30.0


def naive_loop(x, y, counts, l2, widths, epochs: int, lr: float, decay: float, decay_epochs: int) -> float:
    """What one would write first: a Sequential model per member, fitted one after another."""
    start = time.perf_counter()
    for m in range(counts.shape[1]):
        model = keras.Sequential([keras.Input((x.shape[1],)), keras.layers.Normalization(mean=x.mean(0),
                                                                                       variance=x.var(0) + 1e-12)]
                                 + [keras.layers.Dense(w, "relu", kernel_regularizer=keras.regularizers.L2(l2[m]))
                                    for w in widths] + [keras.layers.Dense(1)])
        model.compile(optimizer=keras.optimizers.Adam(keras.optimizers.schedules.ExponentialDecay(
            lr, decay_epochs, decay)), loss="mse")
        model.fit(x, y, sample_weight=counts[:, m], batch_size=len(x), epochs=epochs, verbose=0)
    return time.perf_counter() - start


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--naive-epochs", type=int, default=300)
    args = parser.parse_args()
    params = load_params(REPO / "params.yaml")
    cfg = params.train
    folder = REPO / "data/processed" / params.bench.material / "dataset"
    if not (folder / "train.parquet").is_file():
        subprocess.run([sys.executable, "-m", "dvc", "repro", "split"], cwd=REPO, check=True)
    train, val = read_dataset(folder / "train.parquet"), read_dataset(folder / "val.parquet")
    train = train.fold("fit")
    x, xv = train.matrix(cfg.inputs), val.matrix(cfg.inputs)
    l2 = draw_l2(cfg.members, cfg.l2_mean, cfg.l2_std, cfg.seed)
    counts = bootstrap_counts(len(x), cfg.members, range(cfg.members))
    var = x.var(0)
    var[var < 1e-12] = 1.0

    def timed(jit_compile: bool) -> tuple[float, Any, list[np.ndarray]]:
        keras.utils.set_random_seed(cfg.seed)
        model = build_ensemble(cfg.members, x.shape[1], cfg.widths, l2, x.mean(0), var,
                               float(train.targets.mean()), float(train.targets.std()), cfg.seed)
        start = time.perf_counter()
        history = train_ensemble(model, x, train.targets, counts, xv, val.targets, cfg.epochs,
                                 cfg.batch_size or None, cfg.learning_rate, cfg.lr_decay_rate, cfg.lr_decay_epochs,
                                 cfg.log_every, cfg.seed, jit_compile=jit_compile)
        return time.perf_counter() - start, history, [np.asarray(w) for w in model.weights]

    ours, history, weights = timed(jit_compile=True)
    again, _, weights_again = timed(jit_compile=True)
    identical = all(np.array_equal(a, b) for a, b in zip(weights, weights_again))
    tf.config.experimental.enable_op_determinism()
    graph, graph_history, _ = timed(jit_compile=False)
    naive = naive_loop(x.astype("float32"), train.targets.astype("float32"), counts.astype("float32"), l2,
                       cfg.widths, args.naive_epochs, cfg.learning_rate, cfg.lr_decay_rate, cfg.lr_decay_epochs)
    naive_full = naive * cfg.epochs / args.naive_epochs
    result = {"benchmark": "train", "command": f"python benchmarks/train.py --naive-epochs {args.naive_epochs}",
              "machine": machine(), "members": cfg.members, "epochs": cfg.epochs, "train_samples": len(train),
              "xla_s": round(ours, 2), "xla_again_s": round(again, 2), "xla_bit_identical": identical,
              "graph_op_determinism_s": round(graph, 2), "xla_speedup": round(graph / min(ours, again), 2),
              "final_member_val_rmse_median_w": {"xla": round(float(np.median(history.val_rmse[-1])), 4),
                                                 "graph": round(float(np.median(graph_history.val_rmse[-1])), 4)},
              "naive_epochs": args.naive_epochs, "naive_s": round(naive, 2),
              "naive_extrapolated_s": round(naive_full, 1), "ratio": round(naive_full / ours, 1),
              "goal_s": GOAL_S, "goal_ratio": GOAL_RATIO,
              "meets_goal": bool(ours <= GOAL_S and naive_full / ours >= GOAL_RATIO and identical)}
    save("train", result)
    print(f"train: {cfg.members} members × {cfg.epochs} epochs on {len(train)} samples in {ours:.1f} s with XLA "
          f"(again {again:.1f} s, bit-identical: {identical}; goal ≤ {GOAL_S:.0f} s); op by op with op determinism "
          f"{graph:.1f} s: XLA {result['xla_speedup']}× faster")
    print(f"naive: 20 × model.fit for {args.naive_epochs} epochs took {naive:.1f} s → {naive_full:.0f} s for "
          f"{cfg.epochs} epochs; ratio {result['ratio']}× (goal ≥ {GOAL_RATIO:.0f}×)")
    print("goal:", "met" if result["meets_goal"] else "MISSED")
    return 0 if result["meets_goal"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
