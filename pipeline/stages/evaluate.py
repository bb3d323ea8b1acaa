"""evaluate: the ensemble against baselines on five repeated bench runs per desired trajectory (paper Fig. 5),
and the promotion gate.

Reads ``models/<material>/`` and the dataset; writes ``metrics/<material>/evaluate.json``, the per-target table
``data/processed/<material>/evaluate/targets.parquet`` (every run's trajectory in ``runs.parquet``, the gate's
verdict in ``verdict.json``), and
``plots/<material>/evaluate/``. Metrics and plots go to the model's MLflow run; when the gate passes, the evaluated
registry version gets the alias ``champion``, otherwise the stage says which condition failed and leaves the
alias where it was.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import pandas as pd

from pipeline import experiment
from pipeline.bench import build_bench
from pipeline.config import EvaluateSection, Params
from pipeline.control.baselines import BranchInverse, StaticInverse
from pipeline.control.evaluation import Target, aggregate, child_seed, precondition, run_power, trajectory_metrics
from pipeline.dataset import read_dataset
from pipeline.errors import StageError
from pipeline.io import atomic_dir, write_json
from pipeline.model.artifact import ControllerArtifact
from pipeline.model.numpy_ensemble import NumpyEnsemble, plan, tau_predict
from pipeline.parallel import Progress, run_parallel
from pipeline.paths import MaterialPaths
from pipeline.plots import evaluate as figures
from pipeline.plots import save
from pipeline.stages._cli import run_stage

CONTROLLERS = ("ensemble", "static", "branch")


def make_targets(cfg: EvaluateSection, val_context: pd.DataFrame, static: StaticInverse,
                 dwells: list[float], power_range: tuple[float, float]) -> list[Target]:
    """The validation trajectories (a seeded subset) plus new targets between the trained power levels."""
    rng = np.random.default_rng(cfg.seed)
    pick = val_context if not cfg.validation_targets or cfg.validation_targets >= len(val_context) \
        else val_context.iloc[np.sort(rng.choice(len(val_context), cfg.validation_targets, replace=False))]
    targets = [Target(f"val:{row.sample_id}", "validation", float(row.p_before_w), float(row.p_from_w),
                      float(row.df_mm), float(row.duration_s), float(row.tau_s), float(row.delay_s))
               for row in pick.itertuples()]
    levels = np.unique(np.round(static.p_, 6))
    mids = (levels[:-1] + levels[1:]) / 2  # off the training grid
    mids = mids[(mids > power_range[0]) & (mids < power_range[1])]
    for k in range(cfg.offgrid_targets if len(mids) >= 3 else 0):
        p_before, p_from, p_to = rng.choice(mids, 3, replace=False)
        targets.append(Target(f"offgrid:{k}", "off-grid", float(p_before), float(p_from),
                              float(np.interp(p_to, static.p_, static.d_)), float(rng.choice(dwells))))
    return targets


def _evaluate_target(job: dict, progress: Progress | None) -> dict:
    import cv2

    cv2.setNumThreads(1)  # one process per core already: OpenCV's own threads would only contend
    actuator, camera = build_bench(job["material"], job["overrides"], job["camera"], job["plugin"])
    target: Target = job["target"]
    ensemble = NumpyEnsemble(job["arrays"])
    root = np.random.SeedSequence([job["seed"], job["index"]])
    pre_seeds = [child_seed(root, r) for r in range(job["runs"])]
    run_seeds = [child_seed(root, 1000 + r) for r in range(job["runs"])]  # shared by the controllers: paired runs
    pre = precondition(actuator, target, job["runs"], job["precondition_s"], 1.0 / camera.fps, pre_seeds)
    di = float(np.mean(pre.start_mm))
    if target.tau_s is not None:  # a validation trajectory: its own recorded shape, from the state reached
        tau, delay = target.tau_s, float(target.delay_s or 0.0)
    else:  # a new target: the τ-model's feasible shape
        tau, delay = (float(v[0]) for v in tau_predict(job["tau"], di, target.df_mm, target.previous_move))
    desired = plan(di, target.df_mm, target.duration_s, job["points"], tau, delay)
    members = ensemble.predict_members(desired[None])[0]
    out = {"target": target.name, "kind": target.kind, "p_before_w": target.p_before_w,
           "p_from_w": target.p_from_w, "previous_move": target.previous_move, "di_mm": di,
           "df_mm": target.df_mm, "duration_s": target.duration_s, "tau_s": tau, "delay_s": delay,
           "direction": "heating" if target.df_mm > di else "cooling", "member_powers_w": members,
           "desired_mm": desired[:, 1], "times_s": desired[:, 0], "status": "ok"}
    lo, hi = job["displacement_range"]
    margin = job["margin_mm"]
    power_lo, power_hi = job["power_range"]
    if not (lo - margin <= di <= hi + margin and lo - margin <= target.df_mm <= hi + margin):
        out["status"] = f"outside the training envelope (displacement {lo:.2f}–{hi:.2f} mm)"
    elif not power_lo - job["margin_w"] <= members.mean() <= power_hi + job["margin_w"]:
        out["status"] = f"ensemble asks {members.mean():.2f} W, outside the trained {power_lo:g}–{power_hi:g} W"
    if out["status"] != "ok":  # reported, never extrapolated
        if progress:
            progress(1)
        return out
    powers = {"ensemble": float(members.mean()), "static": job["static"].power(di, target.df_mm),
              "branch": job["branch"].power(di, target.df_mm)}
    tracker = job["tracker"]
    for c in CONTROLLERS:
        power = float(np.clip(powers[c], 0.0, power_hi))
        runs = run_power(actuator, camera, pre, power, target.duration_s, desired[:, 0], run_seeds,
                         job["measure"], tracker)
        out[f"{c}_power_w"] = power
        out[f"{c}_runs_mm"] = runs
        out.update({f"{c}_{k}": v for k, v in trajectory_metrics(desired[:, 1], runs).items()})
    if progress:
        progress(1)
    return out


def inference_ms(ensemble: NumpyEnsemble, trajectory: np.ndarray, repeats: int = 300) -> float:
    """Median wall time of one ensemble inference for one trajectory."""
    times = []
    x = trajectory[None]
    for _ in range(repeats):
        start = time.perf_counter()
        ensemble.predict(x)
        times.append(time.perf_counter() - start)
    return float(np.median(times) * 1000)


def gate(metrics: dict, cfg: EvaluateSection) -> list[str]:
    """The conditions that fail (empty: promote)."""
    failed = []
    if not metrics["ratio"] <= cfg.gate.max_ratio:
        failed.append(f"ratio {metrics['ratio']:.2f} > gate.max_ratio {cfg.gate.max_ratio}")
    limit = cfg.gate.max_rmse_fraction * metrics["stroke_mm"]
    if not metrics["rmse_mm"] <= limit:
        failed.append(f"rmse {metrics['rmse_mm']:.3f} mm > {cfg.gate.max_rmse_fraction} × stroke = {limit:.3f} mm")
    for name in ("static", "branch"):
        if not metrics["rmse_mm"] < metrics[f"baseline_{name}_rmse_mm"]:
            failed.append(f"does not beat the {name} baseline ({metrics['rmse_mm']:.3f} ≥ "
                          f"{metrics[f'baseline_{name}_rmse_mm']:.3f} mm)")
    return failed


def evaluate(params: Params, paths: MaterialPaths, show_progress: bool = True) -> dict:
    material, cfg = params.bench.material, params.evaluate
    controller = ControllerArtifact.load(paths.model)
    ensemble, tau_spec, env, meta = controller.ensemble, controller.tau, controller.envelope, controller.metadata
    train, val = read_dataset(paths.dataset / "train.parquet"), read_dataset(paths.dataset / "val.parquet")
    static = StaticInverse().fit(train.context)
    branch = BranchInverse().fit(train.context)
    targets = make_targets(cfg, val.context, static, env["dwells_s"], tuple(env["power_w"]))
    if not targets:
        raise StageError("no targets to evaluate (evaluate.validation_targets and offgrid_targets are both 0)")
    stroke = env["displacement_mm"][1] - env["displacement_mm"][0]
    common = {"material": material, "plugin": params.bench.plugin, "overrides": params.bench.overrides,
              "camera": params.bench.camera, "arrays": controller.arrays, "tau": tau_spec,
              "points": env["points"], "runs": cfg.runs, "precondition_s": cfg.precondition_s, "seed": cfg.seed,
              "static": static, "branch": branch, "measure": cfg.measure, "tracker": params.track,
              "displacement_range": env["displacement_mm"], "margin_mm": cfg.envelope_margin * stroke,
              "margin_w": cfg.envelope_margin * (env["power_w"][1] - env["power_w"][0]), "power_range": env["power_w"]}
    jobs = [{**common, "target": t, "index": i} for i, t in enumerate(targets)]
    results = run_parallel(_evaluate_target, jobs, len(jobs), "evaluate", "target", cfg.workers, show_progress)

    ok = [r for r in results if r["status"] == "ok"]
    if not ok:
        raise StageError("every target lies outside the training envelope: " + "; ".join(
            f"{r['target']}: {r['status']}" for r in results[:5]))
    scores = {c: aggregate([r["desired_mm"] for r in ok], [r[f"{c}_runs_mm"] for r in ok]) for c in CONTROLLERS}
    metrics = {**{k: round(v, 5) for k, v in scores["ensemble"].items()}, "stroke_mm": round(stroke, 4),
               "baseline_static_rmse_mm": round(scores["static"]["rmse_mm"], 5),
               "baseline_branch_rmse_mm": round(scores["branch"]["rmse_mm"], 5),
               "baseline_static_ratio": round(scores["static"]["ratio"], 4),
               "baseline_branch_ratio": round(scores["branch"]["ratio"], 4),
               "inference_ms": round(inference_ms(ensemble, np.stack([ok[0]["times_s"], ok[0]["desired_mm"]], -1)), 4),
               "targets": len(results), "evaluated_targets": len(ok),
               "outside_envelope_targets": len(results) - len(ok), "runs": cfg.runs, "measure": cfg.measure,
               "by_kind": {kind: {c: round(aggregate([r["desired_mm"] for r in ok if r["kind"] == kind],
                                                     [r[f"{c}_runs_mm"] for r in ok if r["kind"] == kind]
                                                     )["rmse_mm"], 5)
                                  for c in CONTROLLERS}
                           for kind in sorted({r["kind"] for r in ok})}}
    failed = gate(metrics, cfg)
    metrics["gate_passed"] = not failed
    metrics["gate_failures"] = failed
    metrics["evaluated_version"] = meta.get("registered_version")

    table = pd.DataFrame([{k: v for k, v in r.items() if not isinstance(v, np.ndarray)} for r in results])
    run_rows = [{"target": r["target"], "controller": c, "run": i, "t_s": t, "displacement_mm": d,
                 "desired_mm": want}
                for r in ok for c in CONTROLLERS for i, run in enumerate(r[f"{c}_runs_mm"])
                for t, d, want in zip(r["times_s"], run, r["desired_mm"])]
    with atomic_dir(paths.evaluate) as out, atomic_dir(paths.plots("evaluate")) as plots:
        table.to_parquet(out / "targets.parquet", index=False)
        pd.DataFrame(run_rows).to_parquet(out / "runs.parquet", index=False)
        shown = ok[: min(6, len(ok))]
        save(figures.fig5b_members(shown), plots / "fig5b_members.png")
        save(figures.fig5c_runs(shown), plots / "fig5c_runs.png")
        done = table[table.status == "ok"].reset_index(drop=True)
        save(figures.error_per_target(done, CONTROLLERS), plots / "error_per_target.png")
        done[["target", "kind"] + [f"{c}_rmse_mm" for c in CONTROLLERS]].to_csv(
            plots / "error_per_target.csv", index=True, index_label="i", float_format="%.6g")
        experiment.log_evaluation(meta, metrics, failed, cfg.promote_alias, plots)
        # the verdict alone, without timings: what the stages downstream of the registry (finetune, deploy)
        # depend on, so that a re-evaluation with the same verdict does not re-run them
        write_json(out / "verdict.json", {"registered_model": meta.get("registered_model"),
                                          "evaluated_version": meta.get("registered_version"),
                                          "gate_passed": not failed, "gate_failures": failed,
                                          "promote_alias": cfg.promote_alias})
    write_json(paths.metrics("evaluate"), metrics)
    return metrics


def main(argv: list[str] | None = None) -> int:
    def body(params: Params, paths: MaterialPaths, args: argparse.Namespace) -> None:
        m = evaluate(params, paths, show_progress=not args.quiet)
        print(f"evaluate: {m['evaluated_targets']} targets × {m['runs']} runs ({m['measure']}): rmse "
              f"{m['rmse_mm']:.3f} mm, spread {m['spread_mm']:.3f} mm, ratio {m['ratio']:.2f}; baselines static "
              f"{m['baseline_static_rmse_mm']:.3f} mm, branch {m['baseline_branch_rmse_mm']:.3f} mm; inference "
              f"{m['inference_ms']:.3f} ms")
        if m["gate_passed"]:
            print(f"evaluate: gate passed: version {m['evaluated_version']} is @{params.evaluate.promote_alias}")
        else:
            print("evaluate: gate failed, alias unchanged: " + "; ".join(m["gate_failures"]))

    return run_stage("evaluate", __doc__.split("\n")[0], body, argv, progress=True)


if __name__ == "__main__":
    raise SystemExit(main())
