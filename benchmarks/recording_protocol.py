"""Two recording protocols compared on the same targets: the paper's one session per dwell against shorter sessions
from rest (``acquire.session_transitions``), over several recordings of each.

``benchmarks/recording_protocol.sh`` records, trains and evaluates every workspace: each protocol at replicates
r = 0, 1, … (``acquire.seed + r``: another recording, the same circuit for both protocols), each model evaluated on
the *reference* workspace's targets, with the reference's τ-model planning the trajectories and its envelope bounding
them, on the reference's specimen at its age (the evaluation's states and noise are the same for every model). This
script reads those evaluations (``data/processed/nylon/evaluate/targets.parquet``) and reports, on the validation
targets that every workspace defines alike and whose power pair none of the models trained on (off-grid targets are
left out: their target displacement comes from each workspace's own static curve):

- per workspace: the ensemble's, the gp baseline's and the oracle's RMSE and the floor ratio with its BCa interval;
- per replicate, on the targets both of its models held out: the paired difference of each controller's RMSE,
  paper − cut (positive: the cut sessions are better), and both floor ratios;
- pooled over the replicates, on the targets every model held out: each target's mean squared error over a
  protocol's recordings, so the difference holds the recording-to-recording variation as well as the targets'.

It chooses nothing. Run: ``.venv/bin/python benchmarks/recording_protocol.py --reference /tmp/rp/paper_0
--paper /tmp/rp/paper_0 /tmp/rp/paper_1 … --cut /tmp/rp/cut_0 …`` (the shell driver runs it at the end).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd
from _common import machine, save

from pipeline.control.statistics import paired_difference_ci, ratio_ci, rms

CONTROLLERS = ("ensemble", "gp", "branch", "static", "model")
DEFINITION = ["p_before_w", "p_from_w", "df_mm", "duration_s"]


def load(root: Path, material: str = "nylon") -> tuple[pd.DataFrame, set[tuple[float, float]]]:
    """A workspace's evaluated targets and the power pairs its model trained on."""
    targets = pd.read_parquet(root / f"data/processed/{material}/evaluate/targets.parquet").set_index("target")
    train = pd.read_parquet(root / f"data/processed/{material}/dataset/train.parquet")
    return targets, set(zip(train.p_from_w.round(3), train.target_power_w.round(3)))


def common_targets(reference: Path, val: pd.DataFrame, loaded: dict[Path, tuple[pd.DataFrame, set]],
                   among: list[Path]) -> list[str]:
    """The reference's validation targets (``val``: its held-out moves by sample id) defined alike in every workspace
    of ``among``, their pair in none of those models' training sets."""
    ref = loaded[reference][0]
    trained = set().union(*(loaded[root][1] for root in among))
    keep = []
    for name in ref.index[ref.kind == "validation"]:
        row = val.loc[name.split(":val:")[1]]
        if (round(row.p_from_w, 3), round(row.target_power_w, 3)) in trained:
            continue
        if all(name in loaded[root][0].index and np.allclose(loaded[root][0].loc[name, DEFINITION].to_numpy(float),
                                                             ref.loc[name, DEFINITION].to_numpy(float))
               for root in among):
            keep.append(name)
    return keep


def interval(ci) -> list[float]:
    return [round(ci.value, 4), round(ci.low, 4), round(ci.high, 4)]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reference", type=Path, required=True)
    ap.add_argument("--paper", type=Path, nargs="+", required=True, help="replicates 0, 1, … of the paper's protocol")
    ap.add_argument("--cut", type=Path, nargs="+", required=True, help="the same replicates, cut into sessions")
    ap.add_argument("--session-transitions", type=int, default=11, help="what the cut workspaces used (reported)")
    args = ap.parse_args()
    if len(args.paper) != len(args.cut):
        ap.error("--paper and --cut need the same replicates")
    loaded = {root: load(root) for root in {args.reference, *args.paper, *args.cut}}
    val = pd.read_parquet(args.reference / "data/processed/nylon/dataset/val.parquet").set_index("sample_id")
    names = common_targets(args.reference, val, loaded, [*args.paper, *args.cut])
    if len(names) < 10:
        raise SystemExit(f"only {len(names)} common held-out targets: too few to compare")
    oracle = {root: loaded[root][0].loc[names, "oracle_error_mm"].to_numpy() for root in loaded}
    spread = max(float(np.max(np.abs(o - oracle[args.reference]))) for o in oracle.values())
    out: dict = {"targets": len(names), "session_transitions": args.session_transitions,
                 "oracle_max_difference_mm": round(spread, 6), "workspaces": {}, "replicates": [], "pooled": {}}

    def errors(root: Path, name: str, subset: list[str] | None = None) -> np.ndarray:
        return loaded[root][0].loc[names if subset is None else subset, f"{name}_error_mm"].to_numpy()

    for root in [*args.paper, *args.cut]:
        ens = errors(root, "ensemble")
        out["workspaces"][str(root)] = {
            **{f"{c}_rmse_mm": round(float(rms(errors(root, c))), 4) for c in (*CONTROLLERS, "oracle")},
            "floor_ratio": interval(ratio_ci(ens, oracle[root])),
            "gp_minus_ensemble_mm": interval(paired_difference_ci(errors(root, "gp"), ens))}
    for paper, cut in zip(args.paper, args.cut):  # each replicate on the targets both of its models held out
        pairwise = common_targets(args.reference, val, loaded, [paper, cut])
        ens_paper, ens_cut = errors(paper, "ensemble", pairwise), errors(cut, "ensemble", pairwise)
        floor = loaded[paper][0].loc[pairwise, "oracle_error_mm"].to_numpy()
        out["replicates"].append({"targets": len(pairwise),
                                  **{c: interval(paired_difference_ci(errors(paper, c, pairwise),
                                                                      errors(cut, c, pairwise)))
                                     for c in CONTROLLERS},
                                  "ensemble_rmse_mm": [round(float(rms(ens_paper)), 4), round(float(rms(ens_cut)), 4)],
                                  "floor_ratio_paper": interval(ratio_ci(ens_paper, floor)),
                                  "floor_ratio_cut": interval(ratio_ci(ens_cut, floor))})
    for c in CONTROLLERS:
        # a target's error over a protocol's recordings: the root of its mean square (the score's own aggregate)
        pooled_paper = rms(np.stack([errors(p, c) for p in args.paper]), axis=0)
        pooled_cut = rms(np.stack([errors(p, c) for p in args.cut]), axis=0)
        out["pooled"][c] = {"paper_rmse_mm": round(float(rms(pooled_paper)), 4),
                            "cut_rmse_mm": round(float(rms(pooled_cut)), 4),
                            "paper_minus_cut_mm": interval(paired_difference_ci(pooled_paper, pooled_cut))}
    pooled_oracle = rms(np.stack([oracle[p] for p in args.paper]), axis=0)
    for tag, roots in (("paper", args.paper), ("cut", args.cut)):
        ens = rms(np.stack([errors(p, "ensemble") for p in roots]), axis=0)
        out["pooled"][f"floor_ratio_{tag}"] = interval(ratio_ci(ens, pooled_oracle))
    out["machine"] = machine()
    print(f"{len(names)} held-out validation targets common to every workspace; the oracle agrees to "
          f"{spread * 1000:.3f} µm")
    for root, w in out["workspaces"].items():
        print(f"  {root}: ensemble {w['ensemble_rmse_mm']:.4f} gp {w['gp_rmse_mm']:.4f} oracle "
              f"{w['oracle_rmse_mm']:.4f} mm, floor {w['floor_ratio'][0]:.3f} {w['floor_ratio'][1:]}, gp − ens "
              f"{w['gp_minus_ensemble_mm']}")
    for r, rep in enumerate(out["replicates"]):
        print(f"  replicate {r} ({rep['targets']} targets held out of both): ensemble {rep['ensemble_rmse_mm'][0]:.4f}"
              f" → {rep['ensemble_rmse_mm'][1]:.4f} mm, floor {rep['floor_ratio_paper']} → {rep['floor_ratio_cut']}; "
              "paper − cut: " + ", ".join(f"{c} {rep[c][0]:+.4f} [{rep[c][1]:+.4f}, {rep[c][2]:+.4f}]"
                                          for c in CONTROLLERS))
    print("  pooled, paper − cut: " + ", ".join(f"{c} {out['pooled'][c]['paper_rmse_mm']:.4f} → "
                                                f"{out['pooled'][c]['cut_rmse_mm']:.4f}: "
                                                f"{out['pooled'][c]['paper_minus_cut_mm']}" for c in CONTROLLERS))
    print(f"  pooled floor ratio: paper {out['pooled']['floor_ratio_paper']}, cut {out['pooled']['floor_ratio_cut']}")
    print(f"saved {save('recording_protocol', out)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
