"""Benchmark: the deployed runner's speed on one core.

Goals (issue 7): the runner's ensemble inference for one trajectory (all 20 members) ≤ 1 ms median on one core,
and the runner's import + bundle load ≤ 1 s. The baseline, in the same process: the same ensemble through Keras
(``ensemble.keras``, ``model(x)``), what one would call without the numpy twin.

Needs a deployed bundle (``dvc repro deploy``; default ``models/deployed/nylon``).
Run: ``.venv/bin/python benchmarks/runner.py [--bundle DIR] [--repeats N]``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "TF_NUM_INTRAOP_THREADS",
             "TF_NUM_INTEROP_THREADS"):
    os.environ[_var] = "1"  # one core, before numpy or TensorFlow load their thread pools

import argparse
import dataclasses
import importlib.util
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy as np
from _common import machine, save

REPO = Path(__file__).resolve().parents[1]
GOAL_INFERENCE_MS, GOAL_LOAD_S = 1.0, 1.0
GOAL_MOVE_MS = 1.0  # issue 15: the runner's inference plus its resistance re-ask, per move
GOAL_INFERENCE_MS_16 = 0.2  # issue 16: one move's inference


def float64_forward(ensemble, x: np.ndarray, moves: dict) -> np.ndarray:
    """The same weights through the float64 forward pass the runner used before (one einsum per member stack): the
    same-process baseline of the float32 side-by-side first layer (with the residual prior, when it has one)."""
    h = (np.asarray(x, float).reshape(len(x), -1) - ensemble.x_mean) / ensemble.x_std
    h = np.einsum("bi,mio->mbo", h, ensemble.kernels[0]) + ensemble.biases[0]
    for kernel, bias in zip(ensemble.kernels[1:], ensemble.biases[1:]):
        h = np.matmul(np.maximum(h, 0.0), kernel) + bias
    members = h[..., 0].T * ensemble.y_scale + ensemble.y_offset + ensemble.prior_power(moves, len(x))[:, None]
    return members.mean(axis=1), members.std(axis=1)

LOAD_SNIPPET = """
import time, importlib.util, sys
start = time.perf_counter()
spec = importlib.util.spec_from_file_location("runner", {runner!r})
runner = importlib.util.module_from_spec(spec); sys.modules["runner"] = runner; spec.loader.exec_module(runner)
bundle = runner.Bundle.load({bundle!r})
print(time.perf_counter() - start)
"""


def median_ms(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1000


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--bundle", default=str(REPO / "models" / "deployed" / "nylon"))
    parser.add_argument("--repeats", type=int, default=2000)
    args = parser.parse_args()
    bundle_dir = Path(args.bundle)
    if not (bundle_dir / "runner.py").is_file():
        sys.exit(f"{bundle_dir}: no deployed bundle (run: dvc repro deploy)")
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

    # import + bundle load, each in a fresh interpreter (what a user waits for), and that interpreter's own start
    loads, starts = [], []
    for _ in range(7):
        t0 = time.perf_counter()
        out = subprocess.run([sys.executable, "-c", LOAD_SNIPPET.format(runner=str(bundle_dir / "runner.py"),
                                                                       bundle=str(bundle_dir))],
                             capture_output=True, text=True, check=True)
        starts.append(time.perf_counter() - t0)
        loads.append(float(out.stdout.strip().splitlines()[-1]))

    spec = importlib.util.spec_from_file_location("runner", bundle_dir / "runner.py")
    runner = importlib.util.module_from_spec(spec)
    sys.modules["runner"] = runner
    spec.loader.exec_module(runner)
    bundle = runner.Bundle.load(bundle_dir)
    lo, hi = bundle.envelope["displacement_mm"]
    steps = runner.make_plan(bundle, [runner.Setpoint(lo + 0.7 * (hi - lo), 30.0)], force=True)
    controller = runner.EnsemblePower(bundle.ensemble, bundle.envelope)
    x = controller.features(steps[0].request)  # the inputs the controller was trained on
    move = controller.move(steps[0].request)  # what a residual controller's prior reads
    numpy_ms = median_ms(lambda: bundle.ensemble.predict(x, move), args.repeats)
    float64_ms = median_ms(lambda: float64_forward(bundle.ensemble, x, move), args.repeats)
    parity_w = float(np.max(np.abs(float64_forward(bundle.ensemble, x, move)[0] - bundle.ensemble.predict(x, move)[0])))
    # what the executor adds before each move of a resistance-aware controller: the inputs and the inference again
    measured = runner.Resistance(10.3, 10.1, 10.0)
    request = dataclasses.replace(steps[0].request, resistance=measured)
    reask_ms = median_ms(lambda: controller.power(request), args.repeats)
    plan_ms = median_ms(lambda: runner.make_plan(bundle, [runner.Setpoint(lo + 0.7 * (hi - lo), 30.0)],
                                                 force=True), max(args.repeats // 4, 50))

    keras_ms = None
    # the same registered model through Keras, from the workspace that deployed the bundle (<root>/models/deployed/m)
    model_file = bundle_dir.resolve().parents[2] / "models" / bundle.manifest["material"] / "ensemble.keras"
    if model_file.is_file():
        import keras

        import pipeline.model.ensemble  # noqa: F401  (registers the custom layers)

        model = keras.saving.load_model(model_file, compile=False)
        flat = np.asarray(x, dtype="float32")
        got = np.asarray(model(flat, training=False))[0]
        prior = bundle.ensemble.prior_power(move, 1)[0]  # Keras holds the network; the prior travels beside it
        np.testing.assert_allclose(got + prior, bundle.ensemble.predict_members(x, move)[0], atol=1e-4)
        keras_ms = median_ms(lambda: model(flat, training=False), max(args.repeats // 4, 100))

    result = {
        "benchmark": "runner", "machine": machine(), "bundle": str(bundle_dir),
        "registered": f"{bundle.manifest['registered_model']} v{bundle.manifest['registered_version']}",
        "members": bundle.ensemble.members, "repeats": args.repeats, "one_core": True,
        "inputs": bundle.envelope.get("inputs", ["paper"]), "prior": bundle.ensemble.prior,
        "inference_ms_median": round(numpy_ms, 4), "float64_forward_ms_median": round(float64_ms, 4),
        "speedup_vs_float64": round(float64_ms / numpy_ms, 2), "float32_vs_float64_max_w": parity_w,
        "goal_inference_ms_issue16": GOAL_INFERENCE_MS_16, "plan_one_move_ms_median": round(plan_ms, 4),
        "reask_one_move_ms_median": round(reask_ms, 4), "goal_move_ms": GOAL_MOVE_MS,
        "keras_inference_ms_median": round(keras_ms, 4) if keras_ms else None,
        "speedup_vs_keras": round(keras_ms / numpy_ms, 1) if keras_ms else None,
        "import_and_load_s_median": round(statistics.median(loads), 4),
        "interpreter_start_import_load_s_median": round(statistics.median(starts), 4),
        "goal_inference_ms": GOAL_INFERENCE_MS, "goal_load_s": GOAL_LOAD_S,
        "meets_goals": numpy_ms <= min(GOAL_INFERENCE_MS, GOAL_INFERENCE_MS_16)
        and statistics.median(loads) <= GOAL_LOAD_S and plan_ms + reask_ms <= GOAL_MOVE_MS,
        "command": ".venv/bin/python benchmarks/runner.py",
    }
    print(f"inference (20 members, one trajectory, one core): {numpy_ms:.4f} ms median "
          f"(Keras in this process: {keras_ms if keras_ms is None else round(keras_ms, 3)} ms"
          f"{'' if not keras_ms else f', {keras_ms / numpy_ms:.0f}× slower'})")
    print(f"the float64 forward pass of the same weights (the runner's before): {float64_ms:.4f} ms "
          f"({float64_ms / numpy_ms:.2f}× the float32 pass; largest difference {parity_w:.2e} W)")
    print(f"plan one move (τ-model + trajectory + inputs + ensemble): {plan_ms:.4f} ms median; asking again with a "
          f"measured resistance: {reask_ms:.4f} ms (goal: both within {GOAL_MOVE_MS} ms per move)")
    print(f"import + bundle load: {statistics.median(loads):.3f} s median "
          f"(with interpreter start: {statistics.median(starts):.3f} s)")
    print(f"saved {save('runner', result)}")


if __name__ == "__main__":
    main()
