"""What one stacked model of 2·k members costs against two of k, trained on the same rows in the same process: the
learning curve's options (each prior, and fine-tuned each strategy) are ``fractions × seeds × members`` members
each (24 by default); the finetune stage trains every strategy's priors as one model, and the from-scratch priors as
one (:func:`pipeline.model.numpy_ensemble.join_members`: each prior's members keep their own output scaling).

A model's cost is not proportional to its members: part of it is fixed (its compilation, a step's dispatch), so
training the options together saves that part. Session 38 on the 2-core machine: 1.25× at 1000 epochs, 1.06× at the
stage's 3000 (the fixed part is mostly the compilation; a step's cost grows with the members almost in proportion).
This measures it as the stage does it: the ``none`` and ``branch`` priors' fresh ensembles, each learning its own
quantity (the power, its correction to the branch curves), trained one after the other, then joined into one model
and trained once.

The rows are a workspace's fit rows (``--data``, nitinol's: the learning curve's), the network the train section's
shape from a fresh draw (the weights do not change the time), full batch, the train section's schedule for
``--epochs``, by default fine-tuning's (the ratio depends on them: every model's compilation is a fixed cost).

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
    ap.add_argument("--epochs", type=int, default=None, help="default: finetune.epochs (the curve's fine-tuning)")
    args = ap.parse_args()
    from pipeline.config import load_params
    from pipeline.model import training
    from pipeline.model.ensemble import draw_l2, ensemble_from_arrays, export_arrays, train_ensemble
    from pipeline.model.numpy_ensemble import join_members, kernels

    params = load_params(args.params, material=args.material)
    tcfg, spec = params.train, params.finetune.learning_curve
    k = args.members or len(spec.fractions) * len(spec.seeds) * spec.members
    args.epochs = args.epochs or params.finetune.epochs
    train, _ = workspace_datasets(args)
    fit, inner = train.fold("fit"), train.fold("inner")
    training.setup_tensorflow(tcfg)
    x, y = fit.matrix(tcfg.inputs), fit.targets

    priors = ("none", "branch")
    offsets = {prior: training.prior_offsets(training.prior_curves(prior, fit), fit) for prior in priors}

    def start(prior: str, members: int) -> dict[str, np.ndarray]:
        """A fresh ensemble of ``prior`` (its output scaled to what it learns), as arrays."""
        cfg = tcfg.model_copy(update={"members": members, "prior": prior})
        return export_arrays(training.fresh_model(cfg, fit, draw_l2(members, tcfg.l2_mean, tcfg.l2_std, 0),
                                                  tcfg.seed))

    def seconds(arrays: dict[str, np.ndarray], targets: np.ndarray) -> float:
        members = kernels(arrays)[0].shape[0]
        model = ensemble_from_arrays(arrays, draw_l2(members, tcfg.l2_mean, tcfg.l2_std, 0), tcfg.seed)
        started = time.perf_counter()
        train_ensemble(model, x, targets, np.ones((len(x), members)), inner.matrix(tcfg.inputs),
                       np.repeat(inner.targets[:, None], members, axis=1), args.epochs, None, tcfg.learning_rate,
                       tcfg.lr_decay_rate, tcfg.lr_decay_epochs, min(tcfg.log_every, args.epochs), tcfg.seed)
        return time.perf_counter() - started

    starts = {prior: start(prior, k) for prior in priors}
    learns = {prior: np.repeat((y - offsets[prior])[:, None], k, axis=1) for prior in priors}
    joined, joined_targets = join_members(list(starts.values())), np.hstack(list(learns.values()))
    seconds(starts["none"], learns["none"])  # the process's first training warms TensorFlow up: not timed
    rounds = []
    for r in range(args.repeats):
        two = sum(seconds(starts[prior], learns[prior]) for prior in priors)
        one = seconds(joined, joined_targets)
        rounds.append({"two_stacks_s": round(two, 2), "one_stack_s": round(one, 2), "ratio": round(two / one, 3)})
        print(f"round {r + 1}: the priors' two stacks of {k} {two:.1f} s, joined as one of {2 * k} {one:.1f} s, "
              f"{two / one:.2f}×", flush=True)
    median = statistics.median(r["ratio"] for r in rounds)
    result = {"machine": machine(), "material": args.material, "fit_rows": len(x), "members_per_stack": k,
              "epochs": args.epochs, "rounds": rounds, "median_ratio": median,
              "command": " ".join(["benchmarks/stack_members.py", *sys.argv[1:]])}
    print(f"median: the priors' two stacks of {k} take {median:.2f}× the two joined as one of {2 * k} "
          f"({len(x)} fit rows, {args.epochs} epochs); written to {save(f'stack_members_{args.material}', result)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
