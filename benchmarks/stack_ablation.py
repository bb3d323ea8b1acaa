"""What a stacked ensemble's stack does on the bench: the material's model evaluated as trained, and again with its
stack's weight set to 1 (the same networks alone, ``stack_*`` otherwise kept), on the same targets, states and noise
(paired), optionally on other target draws than the pipeline's (``--seeds``: draws never used to choose anything).

Neither run chooses anything; the second one's σ is the stacked model's calibration applied to the networks' own
spread, so only its RMSE is compared (no target reaches the refusal threshold on nitinol either way). Runs in a
scratch workspace (``--root``, a copy of an evaluated workspace): it overwrites that workspace's evaluation
outputs and metrics for the material and restores its ``ensemble.npz`` afterwards. Writes
``benchmarks/results/stack_ablation-<material>.json``.

Run: PYTHONPATH=/tmp/ws .venv/bin/python benchmarks/stack_ablation.py --root /tmp/ws --material nitinol --seeds 14 15 16
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
from _common import machine, save
from model_bench import headline

from pipeline.config import load_params
from pipeline.control.statistics import paired_difference_ci
from pipeline.model.numpy_ensemble import stack_kind
from pipeline.paths import MaterialPaths


def main() -> int:
    import json

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--root", type=Path, required=True, help="a scratch copy of an evaluated workspace")
    ap.add_argument("--material", default="nitinol")
    ap.add_argument("--seeds", type=int, nargs="*", help="evaluate.seeds for both runs (default: the workspace's)")
    args = ap.parse_args()
    from pipeline.stages.evaluate import evaluate

    base = load_params(args.root / "params.yaml", material=args.material)
    evaluation = base.evaluate.model_copy(update={"learning_curve_seeds": [],  # the curve is not what is compared
                                                  **({"seeds": args.seeds} if args.seeds else {})})
    params = base.model_copy(update={"evaluate": evaluation})
    paths = MaterialPaths(args.material, args.root)
    bundle = paths.model / "ensemble.npz"
    with np.load(bundle) as saved:
        arrays = {k: saved[k] for k in saved.files}
    kind = stack_kind(arrays)
    if kind == "none":
        raise SystemExit(f"{args.material}'s ensemble is not stacked: nothing to take away")
    rows, errors = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        original = Path(tmp) / "ensemble.npz"
        shutil.copy2(bundle, original)
        try:
            weight_keys = [k for k in arrays if k.startswith("stack_weight")]  # pooled, and per direction if any
            for variant, alone in (("stacked", False), ("networks_alone", True)):
                np.savez(bundle, **{**arrays, **({k: np.asarray(1.0) for k in weight_keys} if alone else {})})
                weight = 1.0 if alone else float(arrays["stack_weight"])
                started = time.perf_counter()
                ev = evaluate(params, paths, show_progress=False)
                table = pd.read_parquet(paths.evaluate / "targets.parquet").set_index("target")
                errors[variant] = table.ensemble_error_mm
                bench = {k: v for k, v in headline(ev, {"val_rmse_w": None, "val_within_2sigma": None}).items()
                         if not k.startswith("val_")}  # the validation numbers are training's, of the stacked model
                rows[variant] = {"stack_weight": weight, **bench, "seconds": round(time.perf_counter() - started, 1)}
                print(variant, json.dumps(rows[variant]), flush=True)
        finally:
            shutil.copy2(original, bundle)
    alone, stacked = errors["networks_alone"], errors["stacked"]
    diff = paired_difference_ci(alone.loc[stacked.index].to_numpy(), stacked.to_numpy())
    result = {"benchmark": "stack_ablation", "machine": machine(), "material": args.material, "stack": kind,
              "seeds": params.evaluate.seeds, "targets": len(stacked),
              "command": f"benchmarks/stack_ablation.py --root {args.root} --material {args.material}"
                         + (f" --seeds {' '.join(map(str, args.seeds))}" if args.seeds else ""),
              "rows": rows,
              "alone_minus_stacked_mm": [round(diff.value, 5), [round(diff.low, 5), round(diff.high, 5)]]}
    print(f"networks alone − stacked: {diff.value:+.4f} mm [{diff.low:+.4f}, {diff.high:+.4f}] (paired, "
          f"{len(stacked)} targets, seeds {params.evaluate.seeds})")
    print(f"saved {save(f'stack_ablation-{args.material}', result)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
