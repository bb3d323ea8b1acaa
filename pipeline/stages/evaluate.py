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
import json
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from pipeline.bench import build_bench  # noqa: E402
from pipeline.config import EvaluateSection, Params  # noqa: E402
from pipeline.control.baselines import BranchInverse, StaticInverse  # noqa: E402
from pipeline.control.evaluation import (Target, aggregate, child_seed, precondition, run_power,  # noqa: E402
                                         trajectory_metrics)
from pipeline.dataset import DatasetError, read_dataset  # noqa: E402
from pipeline.io import atomic_dir, write_json  # noqa: E402
from pipeline.model.numpy_ensemble import NumpyEnsemble, plan, tau_predict  # noqa: E402
from pipeline.parallel import Progress, run_parallel  # noqa: E402
from pipeline.paths import PROCESSED_DIR, metrics_file, plots_dir  # noqa: E402
from pipeline.stages._cli import StageError, run_stage  # noqa: E402
from pipeline.vision.tracking import TrackerSettings  # noqa: E402

CONTROLLERS = ("ensemble", "static", "branch")


def load_model(material: str) -> tuple[Path, NumpyEnsemble, dict, dict, dict]:
    folder = Path("models") / material
    needed = ["ensemble.npz", "tau_model.json", "envelope.json", "metadata.json"]
    missing = [n for n in needed if not (folder / n).is_file()]
    if missing:
        raise StageError(f"{folder}: missing {missing} (run the train stage first)")
    read = lambda n: json.loads((folder / n).read_text())  # noqa: E731
    return folder, NumpyEnsemble.load(folder / "ensemble.npz"), read("tau_model.json"), read("envelope.json"), \
        read("metadata.json")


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
    actuator, camera = build_bench(job["material"], job["overrides"], job["camera"])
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
    tracker = TrackerSettings(**job["tracker"])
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


def evaluate(params: Params, show_progress: bool = True) -> dict:
    material, cfg = params.bench.material, params.evaluate
    folder, ensemble, tau_spec, env, meta = load_model(material)
    data_dir = PROCESSED_DIR / material / "dataset"
    try:
        train, val = read_dataset(data_dir / "train.parquet"), read_dataset(data_dir / "val.parquet")
    except DatasetError as exc:
        raise StageError(str(exc)) from None
    static = StaticInverse().fit(train.context)
    branch = BranchInverse().fit(train.context)
    targets = make_targets(cfg, val.context, static, env["dwells_s"], tuple(env["power_w"]))
    if not targets:
        raise StageError("no targets to evaluate (evaluate.validation_targets and offgrid_targets are both 0)")
    stroke = env["displacement_mm"][1] - env["displacement_mm"][0]
    tracker = {"search_px": params.track.search_px, "min_score": params.track.min_score,
               "subpixel": params.track.subpixel, "template_inset_px": params.track.template_inset_px}
    common = {"material": material, "overrides": params.bench.overrides, "camera": params.bench.camera,
              "arrays": {k: v for k, v in np.load(folder / "ensemble.npz").items()}, "tau": tau_spec,
              "points": env["points"], "runs": cfg.runs, "precondition_s": cfg.precondition_s, "seed": cfg.seed,
              "static": static, "branch": branch, "measure": cfg.measure, "tracker": tracker,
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
                                                     [r[f"{c}_runs_mm"] for r in ok if r["kind"] == kind])["rmse_mm"], 5)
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
    with atomic_dir(PROCESSED_DIR / material / "evaluate") as out, atomic_dir(plots_dir(material, "evaluate")) as plots:
        table.to_parquet(out / "targets.parquet", index=False)
        pd.DataFrame(run_rows).to_parquet(out / "runs.parquet", index=False)
        draw_figures(ok, table, plots)
        promote(meta, metrics, failed, cfg, plots)
        # the verdict alone, without timings: what the stages downstream of the registry (finetune, deploy)
        # depend on, so that a re-evaluation with the same verdict does not re-run them
        write_json(out / "verdict.json", {"registered_model": meta.get("registered_model"),
                                          "evaluated_version": meta.get("registered_version"),
                                          "gate_passed": not failed, "gate_failures": failed,
                                          "promote_alias": cfg.promote_alias})
    write_json(metrics_file(material, "evaluate"), metrics)
    return metrics


def promote(meta: dict, metrics: dict, failed: list[str], cfg: EvaluateSection, plots: Path) -> None:
    """Log to the model's MLflow run; move the promotion alias to the evaluated version when the gate passes."""
    from pipeline.experiment import configure_mlflow

    configure_mlflow()
    import mlflow

    client = mlflow.MlflowClient()
    run_id, name, version = meta.get("mlflow_run_id"), meta.get("registered_model"), meta.get("registered_version")
    if not (run_id and name and version):
        raise StageError("models/<material>/metadata.json names no MLflow run or registry version (retrain)")
    numeric = {f"evaluate_{k}": float(v) for k, v in metrics.items() if isinstance(v, (int, float)) and
               not isinstance(v, bool)}
    for key, value in numeric.items():
        client.log_metric(run_id, key, value)
    client.set_tag(run_id, "evaluate_gate", "passed" if not failed else "failed: " + "; ".join(failed))
    for png in sorted(plots.glob("*.png")):
        client.log_artifact(run_id, str(png), artifact_path="evaluate")
    if not failed:
        client.set_registered_model_alias(name, cfg.promote_alias, str(version))


def draw_figures(ok: list[dict], table: pd.DataFrame, plots: Path) -> None:
    """Paper Fig. 5B (per-member powers and mean), Fig. 5C (desired vs five runs), error per target."""
    show = ok[: min(6, len(ok))]
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for i, r in enumerate(show):
        m = r["member_powers_w"]
        ax.scatter(np.full(len(m), i) + np.random.default_rng(i).uniform(-0.15, 0.15, len(m)), m, s=10, alpha=0.6)
        ax.hlines(m.mean(), i - 0.3, i + 0.3, color="k", lw=2)
    ax.set_xticks(range(len(show)), [r["target"].split(":")[-1][-14:] for r in show], rotation=20, fontsize=7)
    ax.set(ylabel="predicted power (W)", title="Fig. 5B: members' powers (dots) and their mean (bar)")
    fig.tight_layout()
    fig.savefig(plots / "fig5b_members.png", dpi=110)
    plt.close(fig)

    cols = min(3, len(show))
    rows = int(np.ceil(len(show) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 3 * rows), squeeze=False)
    for ax, r in zip(axes.flat, show):
        for run in r["ensemble_runs_mm"]:
            ax.plot(r["times_s"], run, "--", lw=0.8, color="tab:blue", alpha=0.7)
        ax.plot(r["times_s"], r["ensemble_runs_mm"].mean(axis=0), color="tab:blue", lw=1.2, label="mean of runs")
        ax.plot(r["times_s"], r["desired_mm"], color="k", lw=1.5, label="desired")
        ax.set_title(f"{r['target'][-18:]} @ {r['ensemble_power_w']:.2f} W", fontsize=8)
        ax.set(xlabel="time (s)", ylabel="displacement (mm)")
    for ax in list(axes.flat)[len(show):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    fig.suptitle("Fig. 5C: desired trajectory and five repeated runs at the ensemble's power")
    fig.tight_layout()
    fig.savefig(plots / "fig5c_runs.png", dpi=110)
    plt.close(fig)

    done = table[table.status == "ok"].reset_index(drop=True)
    fig, ax = plt.subplots(figsize=(9, 3.4))
    for c, marker in zip(CONTROLLERS, ("o", "s", "^")):
        ax.plot(done.index, done[f"{c}_rmse_mm"], marker, ms=4, label=c)
    ax.set(xlabel="target", ylabel="RMSE vs desired (mm)", yscale="log", title="error per target")
    ax.legend()
    fig.tight_layout()
    fig.savefig(plots / "error_per_target.png", dpi=110)
    plt.close(fig)
    done[["target", "kind"] + [f"{c}_rmse_mm" for c in CONTROLLERS]].to_csv(plots / "error_per_target.csv",
                                                                             index=True, index_label="i",
                                                                             float_format="%.6g")


def main(argv: list[str] | None = None) -> int:
    def body(params: Params, args: argparse.Namespace) -> None:
        m = evaluate(params, show_progress=not args.quiet)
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
