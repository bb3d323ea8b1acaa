"""Does the calibrated σ of a trained ensemble cover what it promises, and does the model behind its out-of-bag
correction hold on this ensemble's own members?

Two checks on a workspace whose train (or finetune) stage has run, reporting only (nothing here is chosen):

1. **Coverage**: the share of the validation and the inner moves inside mean ± 2σ (σ the calibrated std), with
   the exact binomial 95 % interval (``scipy.stats.binomtest``): one move of 67 is 1.5 points, so a coverage
   is read with its interval.
2. **The few-member tail** (``training.member_count_ratio``): the training stage puts out-of-bag z-scores, from the
   k members that left a move out, on the full ensemble's scale by dividing them by the ratio of the two
   distributions' coverage points under a Gaussian scatter of the members. Here k of the M members are drawn at
   random (``--draws`` subsets per move) on moves all members are new to, and the empirical ratio of the
   z-scores' coverage point from k members to that from all M is set beside the model's.

Run: ``.venv/bin/python benchmarks/calibration.py [--root WORKSPACE] [--material nylon] [--coverage 0.95]``.
Writes ``benchmarks/results/calibration-<material>.json``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from _common import machine, save
from scipy.stats import binomtest

from pipeline.dataset import read_dataset
from pipeline.model.artifact import ControllerArtifact
from pipeline.model.training import excess_variance, member_count_ratio, z_scores
from pipeline.stages.evaluate import model_data

REPO = Path(__file__).resolve().parents[1]


def coverage(members: np.ndarray, targets: np.ndarray, std_scale: float) -> dict:
    """The share of the moves inside mean ± 2σ (σ the members' spread × ``std_scale``), with its exact binomial
    95 % interval."""
    inside = int(np.sum(np.abs(members.mean(axis=1) - targets) <= 2 * std_scale * members.std(axis=1)))
    ci = binomtest(inside, len(targets)).proportion_ci(0.95)
    return {"moves": len(targets), "inside_2sigma": inside, "share": round(inside / len(targets), 4),
            "ci": [round(ci.low, 4), round(ci.high, 4)]}


def subsample_ratios(members: np.ndarray, targets: np.ndarray, ks: list[int], level: float, draws: int,
                     seed: int) -> dict[int, float]:
    """The ``level`` point of the z-scores from k randomly drawn members (``draws`` subsets per move), over that of
    all the members' z-scores, per k."""
    rng = np.random.default_rng(seed)
    full = np.quantile(z_scores(members, targets), level)
    out = {}
    for k in ks:
        picks = np.argsort(rng.random((draws, len(targets), members.shape[1])), axis=2)[..., :k]
        sub = np.take_along_axis(np.broadcast_to(members, (draws, *members.shape)), picks, axis=2)
        z = z_scores(sub.reshape(-1, k), np.tile(targets, draws))
        out[k] = float(np.quantile(z, level) / full)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", type=Path, default=REPO, help="a workspace whose train or finetune stage has run")
    ap.add_argument("--material", default="nylon")
    ap.add_argument("--coverage", type=float, default=0.95, help="the calibration level (train.calibration_coverage)")
    ap.add_argument("--ks", type=int, nargs="+", default=[3, 4, 5, 7, 10])
    ap.add_argument("--draws", type=int, default=200, help="random member subsets per move")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    folder = args.root / "data/processed" / args.material / "dataset"
    train, val = read_dataset(folder / "train.parquet"), read_dataset(folder / "val.parquet")
    model = ControllerArtifact.load(args.root / "models" / args.material)
    train = model_data(train, model.metadata)  # a fine-tuned model's inner moves are its fraction's
    inner = train.rows(train.context.fold.to_numpy() == "inner")
    inputs = model.envelope.get("inputs", ["paper"])
    m, scale = model.ensemble.members, model.ensemble.std_scale
    excess = excess_variance(scale, m, args.coverage)  # where the training stage's fixed point settled
    sets = {name: (model.ensemble.predict_members(data.matrix(inputs), data.context), data.targets)
            for name, data in (("validation", val), ("inner", inner)) if len(data)}
    result: dict = {"material": args.material, "members": m, "std_scale": scale,
                    "excess_variance_c2": round(excess, 3), "coverage_level": args.coverage,
                    **{name: coverage(members, targets, scale) for name, (members, targets) in sets.items()},
                    "tail": {}}
    model_ratio = member_count_ratio(np.array(args.ks), m, args.coverage, excess)
    for name, (members, targets) in sets.items():
        if len(targets) < 10:
            continue
        ratios = subsample_ratios(members, targets, args.ks, args.coverage, args.draws, args.seed)
        result["tail"][name] = {str(k): {"empirical": round(v, 3), "model": round(float(r), 3)}
                                for (k, v), r in zip(ratios.items(), model_ratio, strict=True)}
    result["machine"] = machine()
    path = save(f"calibration-{args.material}", result)
    v = result["validation"]
    print(f"{args.material}: ±2σ (×{result['std_scale']:.2f}) covers {v['inside_2sigma']} of {v['moves']} validation "
          f"moves, {v['share']:.1%} [{v['ci'][0]:.1%}, {v['ci'][1]:.1%}]"
          + (f"; inner {result['inner']['share']:.1%} of {result['inner']['moves']}" if "inner" in result else ""))
    for name, rows in result["tail"].items():
        print(f"  {name}: k-member / {m}-member {args.coverage:.0%} point, empirical (model): "
              + ", ".join(f"k={k} {r['empirical']:.2f} ({r['model']:.2f})" for k, r in rows.items()))
    print(f"saved {path}")


if __name__ == "__main__":
    main()
