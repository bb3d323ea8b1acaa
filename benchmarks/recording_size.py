"""Does a larger training recording make a better controller? The reference recording against a larger one of the
same specimen (more dwells: ``acquire.dwells_s``), each model evaluated on the reference's targets, states and noise.

``benchmarks/recording_size.sh`` records the larger set in a copy of the reference workspace and calls this script
twice:

- ``roles``: gives the larger recording's dataset the reference's split, pair by pair (a (P_from, P_to) pair the
  reference holds out is held out, one of its inner pairs is an inner pair, every other pair is a fit pair). The
  split stage would draw its held-out pairs afresh over a different set of pairs (a pair whose moves were all
  rejected in one recording is absent from it), and a model trained on a reference validation pair would be judged
  on a move it learned. With the reference's roles every validation target stays in the comparison.
- ``report`` (after the larger workspace has trained and been evaluated with the reference's targets, τ-model,
  envelope and specimen age): on the validation targets both workspaces define alike and whose power pair neither
  model trained on (:func:`recording_protocol.common_targets`), the paired difference reference − larger of every
  controller's RMSE (positive: the larger recording is better), overall and by direction, each workspace's floor
  ratio and gp − ensemble, with BCa 95 % intervals (targets resampled together). The oracle is checked to agree, so
  the states and noise are the same.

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

from pipeline.control.statistics import paired_difference_ci, ratio_ci, rms


def pair_of(frame: pd.DataFrame) -> list[tuple[float, float]]:
    return list(zip(frame.p_from_w.round(3), frame.target_power_w.round(3)))


def assign_roles(reference: Path, larger: Path, material: str) -> dict:
    """Rewrite ``larger``'s train.parquet and val.parquet with the reference's role for each power pair."""
    ref, here = (root / f"data/processed/{material}/dataset" for root in (reference, larger))
    role: dict[tuple[float, float], str] = {}
    for name in ("train", "val"):
        frame = pd.read_parquet(ref / f"{name}.parquet", columns=["p_from_w", "target_power_w", "fold"])
        role.update(zip(pair_of(frame), ["val"] * len(frame) if name == "val" else frame.fold))
    schemas = {name: pq.read_schema(here / f"{name}.parquet") for name in ("train", "val")}
    val_fold = pq.read_table(here / "val.parquet").column("fold")[0].as_py()
    rows = pd.concat([pq.read_table(here / f"{name}.parquet").to_pandas() for name in ("train", "val")])
    roles = np.array([role.get(pair, "fit") for pair in pair_of(rows)])
    parts = {"train": rows[roles != "val"].assign(fold=roles[roles != "val"]),
             "val": rows[roles == "val"].assign(fold=val_fold)}
    counts = {}
    for name, frame in parts.items():
        frame = frame.sort_values(["session", "index"]).reset_index(drop=True)
        table = pa.Table.from_pandas(frame, schema=schemas[name], preserve_index=False)
        pq.write_table(table, here / f"{name}.parquet")
        counts[name] = {str(k): int(v) for k, v in frame.fold.value_counts().items()}
    return counts


def report(reference: Path, larger: Path, material: str) -> dict:
    loaded = {root: load(root, material) for root in (reference, larger)}
    val = pd.read_parquet(reference / f"data/processed/{material}/dataset/val.parquet").set_index("sample_id")
    names = common_targets(reference, val, loaded, [reference, larger])
    if len(names) < 10:
        raise SystemExit(f"only {len(names)} common held-out targets: too few to compare")
    ref, big = (loaded[root][0].loc[names] for root in (reference, larger))
    spread = float(np.max(np.abs(ref.oracle_error_mm.to_numpy() - big.oracle_error_mm.to_numpy())))
    out: dict = {"material": material, "targets": len(names), "oracle_max_difference_mm": round(spread, 6),
                 "training_rows": {}, "workspaces": {}, "reference_minus_larger_mm": {}}
    for tag, root, frame in (("reference", reference, ref), ("larger", larger, big)):
        train = pd.read_parquet(root / f"data/processed/{material}/dataset/train.parquet", columns=["dwell_s"])
        out["training_rows"][tag] = {"rows": len(train), "dwells_s": sorted(float(d) for d in train.dwell_s.unique())}
        ens = frame.ensemble_error_mm.to_numpy()
        out["workspaces"][tag] = {
            "path": str(root), **{f"{c}_rmse_mm": round(float(rms(frame[f"{c}_error_mm"].to_numpy())), 4)
                                  for c in (*CONTROLLERS, "oracle")},
            "floor_ratio": interval(ratio_ci(ens, frame.oracle_error_mm.to_numpy())),
            "gp_minus_ensemble_mm": interval(paired_difference_ci(frame.gp_error_mm.to_numpy(), ens))}
    for direction in ("all", "heating", "cooling"):
        keep = np.ones(len(names), bool) if direction == "all" else (ref.direction == direction).to_numpy()
        out["reference_minus_larger_mm"][direction] = {
            "targets": int(keep.sum()),
            **{c: interval(paired_difference_ci(ref[f"{c}_error_mm"].to_numpy()[keep],
                                                big[f"{c}_error_mm"].to_numpy()[keep])) for c in CONTROLLERS}}
    out["machine"] = machine()
    return out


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
    print(f"{out['material']}: {out['targets']} held-out validation targets, the oracle agreeing to "
          f"{out['oracle_max_difference_mm'] * 1000:.3f} µm; training rows {rows['reference']['rows']} "
          f"(dwells {rows['reference']['dwells_s']}) → {rows['larger']['rows']} ({rows['larger']['dwells_s']})")
    for tag, w in out["workspaces"].items():
        print(f"  {tag}: ensemble {w['ensemble_rmse_mm']:.4f} gp {w['gp_rmse_mm']:.4f} oracle {w['oracle_rmse_mm']:.4f}"
              f" mm, floor {w['floor_ratio']}, gp − ensemble {w['gp_minus_ensemble_mm']}")
    for direction, d in out["reference_minus_larger_mm"].items():
        print(f"  reference − larger, {direction} ({d['targets']} targets): "
              + ", ".join(f"{c} {d[c][0]:+.4f} [{d[c][1]:+.4f}, {d[c][2]:+.4f}]" for c in CONTROLLERS))
    print(f"saved {save(f'recording_size_{args.material}', out)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
