"""Where the floor ratio comes from: the evaluation's targets split by whether the supply's cap binds.

The floor ratio (the ensemble's RMSE over the oracle's) pools every target. Some targets ask for more than the highest
trained power delivers in their duration: the oracle's best constant power is at (or next to) that cap, so even the
floor misses them, and a controller that saturates there matches it. On the others the floor is low and the ratio
shows what the controller itself leaves. This diagnosis reads an evaluated workspace's per-target table
(``data/processed/<material>/evaluate/targets.parquet``, nothing is rerun) and reports, per regime ("cap": the
oracle's power ≥ ``--cap-fraction`` × the highest trained power; "interior": the rest) and per direction:

- the RMSE of the ensemble, every baseline and the oracle over the regime's targets (mm);
- the regime's share of the ensemble's squared error;
- the floor ratio with its paired BCa 95 % interval (:func:`pipeline.control.statistics.ratio_ci`);
- every baseline − ensemble paired difference with its BCa 95 % interval (positive: the ensemble is better);
- the mean power the ensemble sent below the oracle's (W).

The regimes are drawn with the oracle's power, which no controller knows beforehand: this says where the error is,
it chooses nothing and changes no verdict (the gate keeps the pooled ratio).

Run: ``.venv/bin/python benchmarks/floor_regimes.py [--root .] [--material nylon] [--cap-fraction 0.975]``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd
from _common import machine, save

from pipeline.config import load_params
from pipeline.control.comparison import DEPLOYABLE
from pipeline.control.statistics import paired_difference_ci, ratio_ci, rms
from pipeline.paths import MaterialPaths

REPO = Path(__file__).resolve().parents[1]
BASELINES = [name for name in DEPLOYABLE if name != "ensemble"]


def regime_summary(targets: pd.DataFrame, total_sq_mm2: float) -> dict:
    """The RMSEs, share of the ensemble's squared error, floor ratio and paired differences over ``targets``."""
    ens = targets["ensemble_error_mm"].to_numpy()
    out: dict = {"targets": len(targets)}
    if len(targets) < 3:  # too few targets to resample
        return out
    out["rmse_mm"] = {name: round(rms(targets[f"{name}_error_mm"].to_numpy()), 4)
                      for name in ("ensemble", *BASELINES, "oracle")}
    out["share_of_ensemble_sq_error"] = round(float(np.sum(ens ** 2) / total_sq_mm2), 3)
    floor = ratio_ci(ens, targets["oracle_error_mm"].to_numpy())
    out["floor_ratio"], out["floor_ratio_ci"] = round(floor.value, 3), [round(floor.low, 3), round(floor.high, 3)]
    out["paired_diff_mm"] = {}
    for name in BASELINES:
        diff = paired_difference_ci(targets[f"{name}_error_mm"].to_numpy(), ens)
        out["paired_diff_mm"][name] = [round(diff.value, 4), round(diff.low, 4), round(diff.high, 4)]
    out["oracle_minus_ensemble_power_w"] = round(float((targets.oracle_power_w - targets.ensemble_power_w).mean()), 4)
    out["fallback_targets"] = int(targets["ensemble_fallback"].sum())
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--root", type=Path, default=REPO, help="an evaluated workspace")
    ap.add_argument("--material", default="nylon")
    ap.add_argument("--cap-fraction", type=float, default=0.975,
                    help="a target is in the cap regime when the oracle's power is at least this share of the "
                         "highest trained power")
    args = ap.parse_args()
    params = load_params(args.root / "params.yaml", material=args.material)
    table = MaterialPaths(args.material, args.root).evaluate / "targets.parquet"
    if not table.exists():
        raise SystemExit(f"{table}: no evaluation here (dvc repro evaluate@{args.material} first)")
    targets = pd.read_parquet(table)
    cap_w = float(params.acquire.levels_w.max)
    at_cap = targets.oracle_power_w >= args.cap_fraction * cap_w
    total = float(np.sum(targets["ensemble_error_mm"].to_numpy() ** 2))
    result: dict = {"benchmark": "floor_regimes", "machine": machine(), "root": str(args.root),
                    "material": args.material, "cap_w": cap_w, "cap_fraction": args.cap_fraction,
                    "command": f".venv/bin/python benchmarks/floor_regimes.py --material {args.material} "
                               f"--cap-fraction {args.cap_fraction}",
                    "all": regime_summary(targets, total), "regimes": {}}
    for regime, mask in (("cap", at_cap), ("interior", ~at_cap)):
        result["regimes"][regime] = {"all": regime_summary(targets[mask], total)}
        for direction, part in targets[mask].groupby("direction"):
            result["regimes"][regime][str(direction)] = regime_summary(part, total)
    for regime, parts in result["regimes"].items():
        for name, s in parts.items():
            if "rmse_mm" not in s:
                print(f"{args.material} {regime:8s} {name:8s} {s['targets']:3d} targets")
                continue
            rmse = ", ".join(f"{k} {v:.3f}" for k, v in s["rmse_mm"].items())
            diffs = ", ".join(f"{k} {v[0]:+.3f} [{v[1]:+.3f}, {v[2]:+.3f}]" for k, v in s["paired_diff_mm"].items())
            print(f"{args.material} {regime:8s} {name:8s} {s['targets']:3d} targets, "
                  f"{s['share_of_ensemble_sq_error']:.0%} of the ensemble's squared error; RMSE (mm) {rmse}; "
                  f"floor ratio {s['floor_ratio']:.2f} {s['floor_ratio_ci']}; baseline − ensemble {diffs}; "
                  f"oracle − ensemble power {s['oracle_minus_ensemble_power_w']:+.3f} W")
    print(f"saved {save(f'floor_regimes_{args.material}', result)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
