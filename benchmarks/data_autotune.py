"""Benchmark: the ensemble's training loop with tf.data's autotuned prefetching off (the pipeline's way since session
34) against on (tf.data's default, the pipeline's way before), alternating in this process.

The loop feeds the same few hundred rows every step (the full batch), so there is nothing to prefetch. With
autotuning on, the model.fit of most trainings on the 2-core machine stayed busy 20-35 s after its last logged epoch,
and the spread between trainings was up to 2×. Both settings run the same steps in the same order, so the weights
must come out bit for bit equal: checked here. Every training is timed in total and after its last logged epoch (the
stall). Uses ``data/processed/<material>/dataset`` of a workspace (``--root``; ``dvc repro split`` makes it) and the
train stage's own members and fresh model (:func:`pipeline.model.training.draw_members`, ``fresh_model``).

Run: ``.venv/bin/python benchmarks/data_autotune.py [--root WS] [--repeats 3] [--epochs N]``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy as np
from _common import REPO, machine, save

from pipeline.config import load_params
from pipeline.dataset import read_dataset
from pipeline.model import training
from pipeline.model.ensemble import train_ensemble


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--root", type=Path, default=REPO, help="a workspace whose split stage has run")
    parser.add_argument("--material", default="nylon")
    parser.add_argument("--repeats", type=int, default=3, help="trainings per setting, alternating")
    parser.add_argument("--epochs", type=int, default=None, help="instead of train.epochs")
    args = parser.parse_args()
    params = load_params(args.root / "params.yaml", material=args.material)
    cfg = params.train
    epochs = args.epochs or cfg.epochs
    folder = args.root / "data/processed" / args.material / "dataset"
    if not (folder / "train.parquet").is_file():
        parser.error(f"{folder} holds no train.parquet: run `dvc repro split@{args.material}` in {args.root}")
    data = read_dataset(folder / "train.parquet")
    fit, inner, val = data.fold("fit"), data.fold("inner"), read_dataset(folder / "val.parquet")
    x, xv, xi = fit.matrix(cfg.inputs), val.matrix(cfg.inputs), inner.matrix(cfg.inputs)
    members = training.draw_members(cfg, fit, cfg.seed)  # the train stage's members: L2 weights, pair bootstrap

    def trained(autotune: bool) -> tuple[float, float, list[np.ndarray]]:
        training.setup_tensorflow(cfg)
        model = training.fresh_model(cfg, fit, members.l2, cfg.seed)
        last = [0.0]
        start = time.perf_counter()
        train_ensemble(model, x, fit.targets, members.counts, xv, val.targets, epochs, cfg.batch_size or None,
                       cfg.learning_rate, cfg.lr_decay_rate, cfg.lr_decay_epochs, cfg.log_every, cfg.seed,
                       on_log=lambda *_: last.__setitem__(0, time.perf_counter()),
                       inner=(xi, inner.targets, None), data_autotune=autotune)
        end = time.perf_counter()
        return end - start, end - last[0], [np.asarray(w) for w in model.weights]

    runs: dict[str, list[tuple[float, float]]] = {"off": [], "on": []}
    weights: dict[str, list[np.ndarray]] = {}
    for i in range(args.repeats):
        for setting in ("off", "on") if i % 2 == 0 else ("on", "off"):  # alternate, so drift hits both alike
            total, after, w = trained(setting == "on")
            runs[setting].append((total, after))
            weights.setdefault(setting, w)
            print(f"autotune {setting:3s}: {total:6.1f} s, of which {after:5.1f} s after the last epoch", flush=True)
    identical = all(np.array_equal(a, b) for a, b in zip(weights["off"], weights["on"]))

    def summary(setting: str) -> dict:
        totals = [t for t, _ in runs[setting]]
        return {"seconds": [round(t, 2) for t in totals], "after_last_epoch_s": [round(a, 2) for _, a in runs[setting]],
                "mean_s": round(statistics.mean(totals), 2), "max_s": round(max(totals), 2)}

    off, on = summary("off"), summary("on")
    result = {"benchmark": "data_autotune", "material": args.material, "members": cfg.members, "epochs": epochs,
              "fit_rows": len(fit), "off": off, "on": on,
              "ratio_mean_on_over_off": round(on["mean_s"] / off["mean_s"], 2),
              "weights_bit_identical": identical, "machine": machine(),
              "command": f"python benchmarks/data_autotune.py --root {args.root} --material {args.material} "
                         f"--repeats {args.repeats} --epochs {epochs}"}
    print(f"saved {save(f'data_autotune-{args.material}', result)}: autotune off {off['mean_s']} s (max "
          f"{off['max_s']}), on {on['mean_s']} s (max {on['max_s']}), on/off {result['ratio_mean_on_over_off']}×; "
          f"weights bit-identical: {identical}")
    return 0 if identical else 1


if __name__ == "__main__":
    raise SystemExit(main())
