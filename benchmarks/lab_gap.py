"""Diagnosis, not speed: why recorded runs on the virtual rig score worse than the bench evaluation of the same
targets. The same plan is recorded on the virtual rig (``runner.py record --protocol evaluation --driver sim
--virtual-camera``) in variants that remove one suspect at a time, and each is scored as ``evaluate.source:
recorded`` scores it (tracked, synchronized, resampled, windowed, complete repeats only):

- ``rest 30 s, auto sync``: the lab-loop test's settings;
- ``rest 30 s, true offset``: the camera's offset on the log's clock set to the virtual rig's true one (no sync
  error: nylon's auto sync is good to ±0.5 s only);
- ``default rest, true offset``: the runner's default rest (five times the longest move) before every run.

Each row also gives the RMS over targets of where the mean run starts against where the desired trajectory starts
(the bench's measured start), on the rig and on the bench: a run that begins elsewhere carries that offset along
the move. And the same scoring of the virtual rig's *true* displacement (what its simulation did, before the camera,
the tracking and the synchronization; kept by wrapping the virtual camera in this process, which the pipeline never
reads): where the truth agrees with the bench and the recording does not, the gap is in the measurement.

Per variant and controller: the RMSE over targets of the per-target error (mm), beside the bench evaluation's on the
same targets (``data/processed/<m>/evaluate/targets.parquet``), and their ratio.

Needs an evaluated workspace with a bundle holding ``evaluation_plan.json`` (``models/deployed/<m>``; for a material
whose gate failed and was not deployed, ``--bundle`` a forced one).
Run: ``.venv/bin/python benchmarks/lab_gap.py --root /tmp/pipe20 --material nitinol [--targets 4] [--repeats 2]
[--sim-override KEY=VALUE] [--keep DIR] [--tag NAME]``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd
from _common import machine, save

from pipeline.bench.protocols import recording_dose_j
from pipeline.config import load_params
from pipeline.control.recorded import recorded_results, session_runs, window_runs
from pipeline.control.statistics import paired_difference_ci, rms
from pipeline.runner.cli import main as runner_main
from pipeline.runner.drivers import VirtualCamera

TRUTH = "truth.npz"
_film = VirtualCamera.finish


def _film_keeping_truth(self: VirtualCamera, folder: Path) -> dict:
    """The virtual camera's footage, and beside it the simulation's true displacement on the log's clock."""
    fields = _film(self, folder)
    t = np.concatenate([h[0] for h in self.driver.history])
    d = np.concatenate([h[1] for h in self.driver.history])
    np.savez(folder / TRUTH, t_s=t, displacement_mm=d)
    return fields


def true_moves(folder: Path, protocol: dict) -> list[dict]:
    """The session's scored moves (:func:`window_runs`) on the simulation's true displacement."""
    with np.load(folder / TRUTH) as truth:
        series = pd.DataFrame({"t_s": truth["t_s"], "displacement_mm": truth["displacement_mm"], "valid": True})
    recording = json.loads((folder / "session.json").read_text()).get("recording") or {}
    return window_runs(series, protocol, float(recording.get("protocol_start_in_log_s", 0.0)),
                       recording.get("hold_starts_in_log_s"))


def start_offset(results: list[dict], controller: str) -> float:
    """RMS over targets of where the mean run starts against the desired trajectory's start."""
    return float(rms(np.array([r[f"{controller}_runs_mm"].mean(axis=0)[0] - r["desired_mm"][0] for r in results])))

REPO = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--root", type=Path, default=REPO)
    ap.add_argument("--material", default="nitinol")
    ap.add_argument("--bundle", type=Path, default=None)
    ap.add_argument("--targets", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--controllers", default="ensemble,static,branch")
    ap.add_argument("--sim-override", action="append", default=[], metavar="KEY=VALUE",
                    help="a bench parameter of the virtual rig (runner.py record --sim-override), repeatable")
    ap.add_argument("--keep", type=Path, default=None, help="keep the recorded sessions under this folder")
    ap.add_argument("--tag", default="", help="saved as lab_gap-<material>-<tag>.json (default: no tag)")
    ap.add_argument("--variants", type=int, nargs="+", default=None, help="which variants, by index (default all)")
    args = ap.parse_args()
    params = load_params(args.root / "params.yaml", material=args.material)
    bundle = args.bundle or args.root / "models" / "deployed" / args.material
    controllers = args.controllers.split(",")
    bench = pd.read_parquet(args.root / f"data/processed/{args.material}/evaluate/targets.parquet").set_index("target")
    bench_runs = pd.read_parquet(args.root / f"data/processed/{args.material}/evaluate/runs.parquet")
    dose = recording_dose_j(params.acquire)
    variants = [("rest 30 s, auto sync", 30.0, False), ("rest 30 s, true offset", 30.0, True),
                ("default rest, true offset", None, True)]
    rows = []
    for name, rest, true_offset in [v for i, v in enumerate(variants) if args.variants is None or i in args.variants]:
        with tempfile.TemporaryDirectory() as tmp:
            # --keep: the recorded sessions stay, one folder per variant, for a look at single runs afterwards
            out = args.keep / name.replace(" ", "_").replace(",", "") if args.keep else Path(tmp)
            if args.keep and out.exists():
                raise SystemExit(f"{out} exists: lab_gap never overwrites a kept session")
            argv = ["record", "--protocol", "evaluation", "--bundle", str(bundle), "--targets", str(args.targets),
                    "--controllers", args.controllers, "--repeats", str(args.repeats), "--load-g", "50",
                    "--driver", "sim", "--virtual-camera", "--out", str(out), "--seed", "4",
                    "--sim-dose-j", str(dose), "--max-hold-s", "1e6"]
            if rest is not None:
                argv += ["--rest-s", str(rest)]
            for item in args.sim_override:
                argv += ["--sim-override", item]
            VirtualCamera.finish = _film_keeping_truth  # type: ignore[method-assign]
            try:
                assert runner_main(argv) == 0
            finally:
                VirtualCamera.finish = _film  # type: ignore[method-assign]
            folder = next(p for p in (out / args.material).iterdir() if p.is_dir())
            meta = json.loads((folder / "session.json").read_text())
            truth = meta["virtual_rig"]["true_video_start_in_log_s"]
            if true_offset:
                meta["video_start_in_log_s"] = truth
                (folder / "session.json").write_text(json.dumps(meta, indent=2))
            moves, protocol = session_runs(folder, params)
            results = recorded_results(moves, protocol["targets"], controllers)
            truths = {r["target"]: r for r in recorded_results(true_moves(folder, protocol), protocol["targets"],
                                                               controllers)}
        names = [r["target"] for r in results]
        row = {"variant": name, "rest_s": protocol.get("rest_s"), "targets": len(results),
               "sync_error_s": round(float(protocol["offset_s"]) - float(truth), 4), "controllers": {}}
        for c in controllers:
            per_target = np.array([r[f"{c}_error_mm"] for r in results])
            recorded = float(rms(per_target))
            against_plan = float(rms(np.array([r[f"{c}_plan_error_mm"] for r in results])))
            bench_per_target = bench.loc[names, f"{c}_error_mm"].to_numpy()
            on_bench = float(rms(bench_per_target))
            # where the mean run starts against where the desired trajectory starts (the bench's measured start):
            # a run that begins elsewhere carries that offset along the whole move
            start = start_offset(results, c)
            true_results = [truths[n] for n in names if n in truths]
            true_per_target = np.array([r[f"{c}_error_mm"] for r in true_results])
            true_error = float(rms(true_per_target))
            # the rig's score minus the bench's on the same targets, targets resampled together (positive: the rig
            # is worse); with few targets the interval is wide, and that is the point of reporting it
            gap = paired_difference_ci(per_target, bench_per_target, resamples=9999, seed=3)
            true_gap = paired_difference_ci(true_per_target, bench.loc[[r["target"] for r in true_results],
                                                                       f"{c}_error_mm"].to_numpy(),
                                            resamples=9999, seed=4)
            true_plan = float(rms(np.array([r[f"{c}_plan_error_mm"] for r in true_results])))
            first = bench_runs[(bench_runs.controller == c) & bench_runs.target.isin(names)]
            first = first[first.t_s == first.groupby("target").t_s.transform("min")]
            bench_start = float(rms((first.groupby("target").displacement_mm.mean()
                                     - first.groupby("target").desired_mm.first()).to_numpy()))
            row["controllers"][c] = {"recorded_mm": round(recorded, 4), "bench_mm": round(on_bench, 4),
                                     "ratio": round(recorded / on_bench, 3),
                                     "recorded_against_plan_mm": round(against_plan, 4),
                                     "ratio_against_plan": round(against_plan / on_bench, 3),
                                     "start_offset_mm": round(start, 4),
                                     "bench_start_offset_mm": round(bench_start, 4),
                                     "truth_mm": round(true_error, 4), "truth_ratio": round(true_error / on_bench, 3),
                                     "truth_against_plan_ratio": round(true_plan / on_bench, 3),
                                     "rig_minus_bench_mm": round(gap.value, 5), "rig_minus_bench_ci_mm": gap.as_list(),
                                     "truth_minus_bench_mm": round(true_gap.value, 5),
                                     "truth_minus_bench_ci_mm": true_gap.as_list(),
                                     "per_target": {n: {"recorded_mm": round(float(e), 5),
                                                        "bench_mm": round(float(b), 5)}
                                                    for n, e, b in zip(names, per_target, bench_per_target)},
                                     "truth_start_offset_mm": round(start_offset(true_results, c), 4)}
        rows.append(row)
        print(row, flush=True)
    result = {"benchmark": "lab_gap", "command": f"python benchmarks/lab_gap.py --root {args.root} --material "
              f"{args.material} --targets {args.targets} --repeats {args.repeats} --controllers {args.controllers}"
              + "".join(f" --sim-override {o}" for o in args.sim_override),
              "machine": machine(), "material": args.material, "sim_overrides": args.sim_override, "rows": rows}
    tag = f"-{args.tag}" if args.tag else ""
    print(f"saved {save(f'lab_gap-{args.material}{tag}', result)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
