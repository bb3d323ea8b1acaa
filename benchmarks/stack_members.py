"""What one stacked model of 2·k members costs against two of k, trained on the same rows in the same process: the
learning curve trains each prior's (and, fine-tuned, each strategy's) points as their own stack of
``fractions × seeds × members`` members (24 by default), two from-scratch stacks and four fine-tuned ones per run.

A step's cost is not proportional to the members: part of it is fixed (the step's dispatch, the optimizer's update,
the monitor's predictions), so merging stacks that train with the same schedule would save the difference. This
measures it, before anyone builds it (merging the from-scratch priors needs a per-member output scale: the power's and
the branch residual's differ).

The rows are a workspace's fit rows (``--data``, nitinol's: the learning curve's), the network the train section's
shape from a fresh draw (the weights do not change the time), full batch, the train section's schedule for
``--epochs`` (the ratio, not the stage's seconds, is the result: per-epoch cost does not change over a run).

Run: .venv/bin/python benchmarks/stack_members.py --data /path/to/workspace [--material nitinol] [--members 24]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from benchmarks._common import machine, save, workspace_arguments, workspace_datasets


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    workspace_arguments(ap)
    ap.add_argument("--members", type=int, default=None,
                    help="k, one stack's members (default: the learning curve's fractions × seeds × members)")
    ap.add_argument("--epochs", type=int, default=1000)
    args = ap.parse_args()
    from pipeline.config import load_params
    from pipeline.model import training
    from pipeline.model.ensemble import draw_l2, train_ensemble

    params = load_params(args.params, material=args.material)
    tcfg, spec = params.train, params.finetune.learning_curve
    k = args.members or len(spec.fractions) * len(spec.seeds) * spec.members
    train, _ = workspace_datasets(args)
    fit, inner = train.fold("fit"), train.fold("inner")
    training.setup_tensorflow(tcfg)
    x, y = fit.matrix(tcfg.inputs), fit.targets

    def seconds(members: int) -> float:
        cfg = tcfg.model_copy(update={"members": members, "prior": "none"})  # the network learns the power itself
        model = training.fresh_model(cfg, fit, draw_l2(members, tcfg.l2_mean, tcfg.l2_std, 0), tcfg.seed)
        started = time.perf_counter()
        train_ensemble(model, x, y, np.ones((len(x), members)), inner.matrix(tcfg.inputs), inner.targets,
                       args.epochs, None, tcfg.learning_rate, tcfg.lr_decay_rate, tcfg.lr_decay_epochs,
                       min(tcfg.log_every, args.epochs), tcfg.seed)
        return time.perf_counter() - started

    seconds(k)  # the first training compiles and warms the caches: not timed
    rounds = []
    for r in range(args.repeats):
        two = seconds(k) + seconds(k)
        one = seconds(2 * k)
        rounds.append({"two_stacks_s": round(two, 2), "one_stack_s": round(one, 2), "ratio": round(two / one, 3)})
        print(f"round {r + 1}: two stacks of {k} {two:.1f} s, one of {2 * k} {one:.1f} s, {two / one:.2f}×",
              flush=True)
    median = statistics.median(r["ratio"] for r in rounds)
    result = {"machine": machine(), "material": args.material, "fit_rows": len(x), "members_per_stack": k,
              "epochs": args.epochs, "rounds": rounds, "median_ratio": median,
              "command": " ".join(["benchmarks/stack_members.py", *sys.argv[1:]])}
    print(f"median: two stacks of {k} take {median:.2f}× one of {2 * k} ({len(x)} fit rows, {args.epochs} epochs); "
          f"written to {save(f'stack_members_{args.material}', result)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
