"""Does a larger training recording make a better controller? The reference recording against the same recording
extended by more dwells (``acquire.dwells_s``), each model evaluated on the reference's targets, states and noise.

A session's noise seed follows its dwell's place in ``acquire.dwells_s`` (:func:`pipeline.runner.protocols.recording`),
so the larger recording lists the reference's dwells first, in the reference's order: those sessions are then the
reference's own, move for move, and the larger recording is the reference plus its new dwells' sessions, recorded
after them (``roles`` checks it). Otherwise the comparison would also be one recording against another, whose spread
is as large as the effect measured.

``benchmarks/recording_size.sh`` records the larger set in a copy of the reference workspace and calls this script
twice:

- ``roles``: gives the larger recording's dataset the reference's split, pair by pair (a (P_from, P_to) pair the
  reference holds out is held out, one of its inner pairs is an inner pair, every other pair is a fit pair). The
  split stage would draw its held-out pairs afresh over a different set of pairs (a pair whose moves were all
  rejected in one recording is absent from it), and a model trained on a reference validation pair would be judged
  on a move it learned. With the reference's roles every validation target stays in the comparison.
- ``report`` (after the larger workspace has trained and been evaluated with the reference's targets, τ-model,
  envelope and specimen age): on the validation targets both workspaces define alike and whose power pair neither
  model trained on (:func:`recording_protocol.common_targets`), after checking that every one starts from the same
  state (its true start, resistance and planned trajectory), the paired difference reference − larger of every
  controller's RMSE (positive: the larger recording is better), overall and by direction, each workspace's floor
  ratio and gp − ensemble. Two BCa 95 % intervals: targets resampled together (the evaluation's own), and whole power
  pairs resampled (a held-out pair gives several targets, over the seeds and dwells, that are not independent).

It chooses nothing. Run: ``.venv/bin/python benchmarks/recording_size.py roles|report --reference REF --larger WS
--material nylon`` (the shell driver runs both).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
from _common import machine, save
from recording_protocol import CONTROLLERS, common_targets, interval, load

from pipeline.control.statistics import Interval, paired_difference_ci, ratio_ci, rms
from pipeline.dataset import pair_key

# what must be the same for two evaluations of a target to be paired: its move, start state and planned trajectory
SAME_TARGET = ["direction", "di_mm", "true_di_mm", "r_start_ohm", "df_mm", "tau_s", "delay_s", "duration_s"]


def assign_roles(reference: Path, larger: Path, material: str) -> dict:
    """Rewrite ``larger``'s train.parquet and val.parquet with the reference's role for each power pair."""
    ref, here = (root / f"data/processed/{material}/dataset" for root in (reference, larger))
    reference_rows = pd.concat([pd.read_parquet(ref / f"{name}.parquet") for name in ("train", "val")])
    reference_pairs = pair_key(reference_rows)
    role = dict(zip(reference_pairs, reference_rows.fold))
    if reference_rows.groupby(reference_pairs).fold.nunique().max() > 1:
        raise SystemExit("the reference's split is not by power pair (split.group: pair): its roles cannot be copied")
    schemas = {name: pq.read_schema(here / f"{name}.parquet") for name in ("train", "val")}
    rows = pd.concat([pq.read_table(here / f"{name}.parquet").to_pandas() for name in ("train", "val")])
    same_moves(reference_rows, rows)
    roles = pair_key(rows).map(role).fillna("fit").to_numpy()  # a pair the reference never recorded is a fit pair
    parts = {"train": rows[roles != "val"].assign(fold=roles[roles != "val"]),
             "val": rows[roles == "val"].assign(fold="val")}
    counts = {}
    for name, frame in parts.items():
        frame = frame.sort_values("sample_id").reset_index(drop=True)  # the split stage's order
        table = pa.Table.from_pandas(frame, schema=schemas[name], preserve_index=False)
        pq.write_table(table, here / f"{name}.parquet")
        counts[name] = {str(k): int(v) for k, v in frame.fold.value_counts().items()}
    return counts


def same_moves(reference_rows: pd.DataFrame, rows: pd.DataFrame) -> None:
    """Every move of the reference recording is in the larger one, the same (its first sessions; the τ-fits may differ
    in their last bits, the workers' order of float operations)."""
    keys = ["sample_id", "p_from_w", "target_power_w", "di_mm", "df_mm", "tau_s"]
    joined = reference_rows[keys].merge(rows[keys], on="sample_id", how="left", suffixes=("", "_larger"))
    differ = [k for k in keys[1:]
              if not np.allclose(joined[k].to_numpy(float), joined[f"{k}_larger"].to_numpy(float), rtol=0, atol=1e-9,
                                 equal_nan=True)]
    if differ:
        raise SystemExit(f"the larger recording does not contain the reference's moves ({', '.join(differ)} differ): "
                         "list the reference's dwells first, in its order, so that their sessions are the same")


def report(reference: Path, larger: Path, material: str) -> dict:
    loaded = {root: load(root, material) for root in (reference, larger)}
    val = pd.read_parquet(reference / f"data/processed/{material}/dataset/val.parquet").set_index("sample_id")
    names = common_targets(reference, val, loaded, [reference, larger])
    if len(names) < 10:
        raise SystemExit(f"only {len(names)} common held-out targets: too few to compare")
    ref, big = (loaded[root][0].loc[names] for root in (reference, larger))
    differ = [c for c in SAME_TARGET if not ref[c].equals(big[c])]
    if differ:
        raise SystemExit(f"the targets are not the same in both evaluations ({', '.join(differ)} differ): evaluate the "
                         "larger workspace with the reference's val.parquet, tau_model, envelope and params")
    pairs = pair_key(val.loc[[name.split(":val:")[1] for name in names]]).to_numpy()
    out: dict = {"material": material, "targets": len(names), "pairs": int(len(set(pairs))),
                 "training_rows": {}, "workspaces": {}, "reference_minus_larger_mm": {}}
    for tag, root, frame in (("reference", reference, ref), ("larger", larger, big)):
        train = pd.read_parquet(root / f"data/processed/{material}/dataset/train.parquet", columns=["dwell_s"])
        out["training_rows"][tag] = {"rows": len(train), "dwells_s": sorted(float(d) for d in train.dwell_s.unique())}
        ens = frame.ensemble_error_mm.to_numpy()
        out["workspaces"][tag] = {
            "path": str(root), **{f"{c}_rmse_mm": round(float(rms(frame[f"{c}_error_mm"].to_numpy())), 4)
                                  for c in (*CONTROLLERS, "oracle")},
            "floor_ratio": interval(ratio_ci(ens, frame.oracle_error_mm.to_numpy())),
            "gp_minus_ensemble_mm": interval(paired_difference_ci(frame.gp_error_mm.to_numpy(), ens)),
            "fallback_targets": int(frame.ensemble_fallback.sum())}
    for direction in ("all", "heating", "cooling"):
        keep = np.ones(len(names), bool) if direction == "all" else (ref.direction == direction).to_numpy()
        row: dict = {"targets": int(keep.sum()), "pairs": int(len(set(pairs[keep])))}
        for c in CONTROLLERS:
            a, b = ref[f"{c}_error_mm"].to_numpy()[keep], big[f"{c}_error_mm"].to_numpy()[keep]
            row[c] = interval(paired_difference_ci(a, b))
            row[f"{c}_by_pair"] = interval(by_pair(a, b, pairs[keep]))
        out["reference_minus_larger_mm"][direction] = row
    out["machine"] = machine()
    return out


def by_pair(errors: np.ndarray, reference: np.ndarray, pairs: np.ndarray) -> Interval:
    """rms(errors) − rms(reference) with whole power pairs resampled: each pair's targets pooled into one RMS, weighted
    by its number of targets, so the statistic is the same and only the resampling unit changes."""
    frame = pd.DataFrame({"pair": pairs, "a": np.square(errors), "b": np.square(reference)})
    grouped = frame.groupby("pair").agg(a=("a", "mean"), b=("b", "mean"), n=("a", "size"))
    return paired_difference_ci(np.sqrt(grouped.a.to_numpy()), np.sqrt(grouped.b.to_numpy()),
                                weights=grouped.n.to_numpy(float))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("command", choices=["roles", "report"])
    ap.add_argument("--reference", type=Path, required=True)
    ap.add_argument("--larger", type=Path, required=True)
    ap.add_argument("--material", default="nylon")
    args = ap.parse_args()
    if args.command == "roles":
        counts = assign_roles(args.reference, args.larger, args.material)
        print(f"{args.material}: the reference's roles by pair: {counts}")
        return 0
    out = report(args.reference, args.larger, args.material)
    rows = out["training_rows"]
    print(f"{out['material']}: {out['targets']} held-out validation targets ({out['pairs']} power pairs), the same "
          f"states in both; training rows {rows['reference']['rows']} "
          f"(dwells {rows['reference']['dwells_s']}) → {rows['larger']['rows']} ({rows['larger']['dwells_s']})")
    for tag, w in out["workspaces"].items():
        print(f"  {tag}: ensemble {w['ensemble_rmse_mm']:.4f} gp {w['gp_rmse_mm']:.4f} oracle {w['oracle_rmse_mm']:.4f}"
              f" mm, floor {w['floor_ratio']}, gp − ensemble {w['gp_minus_ensemble_mm']}, "
              f"{w['fallback_targets']} targets to the fallback")
    for direction, d in out["reference_minus_larger_mm"].items():
        print(f"  reference − larger, {direction} ({d['targets']} targets, {d['pairs']} pairs; by target / by pair): "
              + ", ".join(f"{c} {d[c][0]:+.4f} [{d[c][1]:+.4f}, {d[c][2]:+.4f}] / [{d[c + '_by_pair'][1]:+.4f}, "
                          f"{d[c + '_by_pair'][2]:+.4f}]" for c in CONTROLLERS))
    print(f"saved {save(f'recording_size_{args.material}', out)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
