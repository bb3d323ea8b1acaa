"""The nitinol bench (calibrated on measured Flexinol cycles), per-material pipeline outputs, and fine-tuning from
the nylon controller."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import SHARED, cli, ws

from pipeline.bench import build_bench, sma
from pipeline.bench.calibrate_nitinol import REFERENCE_DIR, calibrate, load_cycles, rms_by_load
from pipeline.bench.materials.nitinol import NitinolActuator, TransformationParams
from pipeline.bench.protocols import Schedule
from pipeline.bench.simulate import simulate
from pipeline.config import parse_params
from pipeline.model.numpy_ensemble import prior_of, stack_kind

SHARED_FLEXINOL = SHARED / "reference-data" / "flexinol-isobaric"
DT = 1 / 30
# the tests of the fine-tuned workspace share one xdist worker, so its session fixture (a tiny fine-tuning, ≈40 s)
# is built once rather than once per worker
ON_ONE_WORKER = pytest.mark.xdist_group("nitinol_trained")


def quiet() -> NitinolActuator:
    act, _ = build_bench("nitinol", profile="ideal")
    assert isinstance(act, NitinolActuator)
    var = dataclasses.replace(act.variability, ambient_drift_k=0.0, gain_jitter=0.0, convection_jitter=0.0,
                              air_current_jitter=0.0)
    return dataclasses.replace(act, variability=var)


# ------------------------------------------------------------------------------------------------ calibration

def test_bench_defaults_fit_the_measured_flexinol_cycles_within_0_3_percent_strain() -> None:
    """The repository's copy of the measured cycles (byte-identical to ../shared's, checked below)."""
    cycles = load_cycles(REFERENCE_DIR)
    assert [round(c.stress_mpa) for c in cycles] == [50, 100, 172, 200]
    rms = rms_by_load(TransformationParams(), cycles)
    for stress, error in rms.items():
        print(f"RMS strain error at {stress:.0f} MPa: {error * 100:.3f} % strain")
        assert error <= 0.003, stress


@pytest.mark.skipif(not SHARED_FLEXINOL.is_dir(), reason="../shared/reference-data/flexinol-isobaric is not here")
def test_the_repository_holds_the_shared_measured_data() -> None:
    files = sorted(SHARED_FLEXINOL.glob("*.txt"))
    assert len(files) == 4
    for f in files:
        assert (REFERENCE_DIR / f.name).read_bytes() == f.read_bytes()


def test_the_defaults_are_what_the_calibration_fits() -> None:
    refit = calibrate(load_cycles(REFERENCE_DIR), start=dataclasses.replace(
        TransformationParams(), martensite_finish_c=45.0, austenite_finish_c=90.0, c_austenite_mpa_per_k=6.0))
    default = TransformationParams()
    for name in ("martensite_finish_c", "martensite_start_c", "austenite_start_c", "austenite_finish_c"):
        assert getattr(refit, name) == pytest.approx(getattr(default, name), abs=0.3), name
    for name in ("c_martensite_mpa_per_k", "c_austenite_mpa_per_k"):
        assert getattr(refit, name) == pytest.approx(getattr(default, name), rel=0.03), name
    assert refit.strain_ref == pytest.approx(default.strain_ref, rel=0.01)


def test_transformation_temperatures_rise_with_stress_and_heating_lags_cooling() -> None:
    p = TransformationParams()
    low, high = sma.transformation_temperatures(p, 50.0), sma.transformation_temperatures(p, 200.0)
    assert all(h > lo for h, lo in zip(high, low))
    m_f, m_s, a_s, a_f = sma.transformation_temperatures(p, 100.0)
    mid_heating = a_s + 0.5 * (a_f - a_s)
    mid_cooling = m_f + 0.5 * (m_s - m_f)
    assert 15.0 <= mid_heating - mid_cooling <= 25.0  # Flexinol's ≈20 K thermal hysteresis
    assert sma.recoverable_strain(p, 200.0) > sma.recoverable_strain(p, 50.0) > 0.035


def test_minor_loop_inside_the_hysteresis_gap_does_not_move_the_wire() -> None:
    temps = sma.transformation_temperatures(TransformationParams(), 100.0)
    _m_f, m_s, a_s, a_f = temps
    state = sma.Transformation(1.0, False, 20.0, 1.0)
    path = np.linspace(20.0, a_s + 0.5 * (a_f - a_s), 200)  # heat half way through M→A
    for prev, t in zip(path[:-1], path[1:]):
        state.update(t, prev, temps)
    half = state.xi
    assert 0.3 < half < 0.7
    back = np.linspace(path[-1], m_s + 1.0, 100)  # cool, but stay above Ms: no A→M yet
    for prev, t in zip(back[:-1], back[1:]):
        state.update(t, prev, temps)
    assert state.xi == pytest.approx(half, abs=1e-9)
    down = np.linspace(back[-1], 20.0, 300)  # cool to the room: back to full martensite
    for prev, t in zip(down[:-1], down[1:]):
        state.update(t, prev, temps)
    assert state.xi == pytest.approx(1.0, abs=1e-9)


def test_thin_wire_cools_in_one_to_two_seconds_with_four_percent_stroke() -> None:
    act = quiet()
    run = simulate(act, Schedule(np.array([0.3, 0.0]), np.array([15.0, 15.0])), DT, np.random.default_rng(0))
    k = int(15.0 / DT)
    hot, amb = run.temperature_c[k], act.thermal.ambient_c
    cooling = run.temperature_c[k:]
    t63 = (np.argmax(cooling <= amb + (hot - amb) / np.e)) * DT
    assert 1.0 <= t63 <= 2.0
    stroke = run.displacement_mm.max() / act.wire.length_mm
    assert 0.035 <= stroke <= 0.05
    assert run.displacement_mm[-1] == pytest.approx(0.0, abs=0.02)  # cooled back to martensite, full length
    r_cold, r_hot = run.resistance_ohm[0], run.resistance_ohm[k]
    assert abs(r_hot - r_cold) / r_cold > 0.05  # austenite's resistance differs from martensite's


def test_every_source_drives_the_wire() -> None:
    from pipeline.bench.sources import ConstantCurrentSource, ConstantVoltageSource

    act, _ = build_bench("nitinol")
    for source, setpoint in ((ConstantVoltageSource(), 1.2), (ConstantCurrentSource(), 0.2)):
        run = simulate(act, Schedule(np.array([setpoint]), np.array([10.0])), DT, np.random.default_rng(1),
                       source=source)
        assert run.displacement_mm[-1] > 1.0


# ------------------------------------------------------------------------------------------------ per material

@pytest.fixture(scope="session")
def nitinol_trained(tmp_path_factory: pytest.TempPathFactory, tiny_trained: Path, tiny_params_dict: dict) -> Path:
    """The tiny trained nylon workspace plus nitinol's data stages, then the fine-tuning (nylon promoted first)."""
    import mlflow

    from pipeline.stages.acquire import acquire
    from pipeline.stages.denoise import denoise
    from pipeline.stages.finetune import finetune
    from pipeline.stages.resample import resample_all
    from pipeline.stages.split import split
    from pipeline.stages.track import track

    root = tmp_path_factory.mktemp("nitinol")
    shutil.copytree(tiny_trained, root, dirs_exist_ok=True)
    nylon_before = {p.name: p.read_bytes() for p in (root / "models" / "nylon").iterdir()}
    meta = json.loads((root / "models" / "nylon" / "metadata.json").read_text())
    client = mlflow.MlflowClient()
    client.set_registered_model_alias(meta["registered_model"], "champion", meta["registered_version"])
    nylon_versions = sorted(str(v.version) for v in client.search_model_versions("name='controller-nylon'"))
    params = parse_params(tiny_params_dict, material="nitinol")
    paths = ws(root, "nitinol")
    acquire(params, paths, show_progress=False)
    track(params, paths, show_progress=False)
    resample_all(params, paths)
    denoise(params, paths)
    split(params, paths)
    finetune(params, paths, show_progress=False)
    assert {p.name: p.read_bytes() for p in (root / "models" / "nylon").iterdir()} == nylon_before
    assert sorted(str(v.version) for v in client.search_model_versions("name='controller-nylon'")) == nylon_versions
    assert str(client.get_model_version_by_alias("controller-nylon", "champion").version) == meta["registered_version"]
    return root


@ON_ONE_WORKER
def test_each_material_gets_its_own_outputs(nitinol_trained: Path) -> None:
    for material in ("nylon", "nitinol"):
        assert (nitinol_trained / "data" / "raw" / material).is_dir()
        assert (nitinol_trained / "data" / "processed" / material / "dataset" / "train.parquet").is_file()
        assert (nitinol_trained / "metrics" / material / "denoise.json").is_file()
        assert json.loads((nitinol_trained / "metrics" / material / "acquire.json").read_text())["material"] == material
        assert (nitinol_trained / "models" / material / "ensemble.npz").is_file()
    session = json.loads(next((nitinol_trained / "data/raw/nitinol").glob("*/session.json")).read_text())
    assert session["material"] == "nitinol" and 150 < session["load_g"] < 200


@ON_ONE_WORKER
def test_finetuning_starts_from_the_nylon_weights(nitinol_trained: Path) -> None:
    metrics = json.loads((nitinol_trained / "metrics/nitinol/finetune.json").read_text())
    assert metrics["source_model"] == "controller-nylon"
    meta = json.loads((nitinol_trained / "models/nitinol/metadata.json").read_text())
    chosen, key = metrics["strategy"], metrics["candidate"]
    assert meta["origin"].startswith(f"fine-tuned ({key}) from controller-nylon") and meta["strategy"] == chosen
    # every strategy with every prior (the source's, nylon's power, and the branch correction fitted on nitinol),
    # each trained once and stacked with every finetune.stack kind
    assert metrics["source_prior"] == "none"
    stacks = metrics["stacks"]
    assert len(stacks) >= 1 and metrics["stack"] in stacks

    def name(candidate: str, kind: str) -> str:
        return candidate if len(stacks) == 1 else f"{candidate}, stack {kind}"

    assert set(metrics["strategies"]) == {name(c, k) for c in ("l2sp", "frozen", "l2sp+branch", "frozen+branch")
                                          for k in stacks}
    # the one kept has the lowest error on the inner and out-of-bag moves of the candidates (the first listed when
    # there are none)
    scores = {k: v["selection_rmse_mm_priced"] for k, v in metrics["strategies"].items()}
    if None in scores.values():
        assert key == "l2sp" and metrics["strategy_chosen_by"].startswith("first listed")
    else:
        assert scores[key] == min(scores.values())
        assert metrics["strategy_chosen_by"] == "lowest displacement error on the inner and out-of-bag moves"
        assert all(v["selection_moves"] > 0 for v in metrics["strategies"].values())
    assert key == name(chosen if metrics["prior"] == "none" else f"{chosen}+{metrics['prior']}", metrics["stack"])
    for kind in stacks:
        for frozen in ("frozen", "frozen+branch"):  # its body is the source's, whatever the head learns
            assert metrics["strategies"][name(frozen, kind)]["weights_moved_from_source"] == 0.0
        assert metrics["strategies"][name("l2sp", kind)]["weights_moved_from_source"] > 0
    if len(stacks) > 1:  # one training per (strategy, prior): the stacks share its members, hence its time
        assert len({metrics["strategies"][name("l2sp", k)]["seconds"] for k in stacks}) == 1
    with np.load(nitinol_trained / "models/nitinol/ensemble.npz") as kept:
        arrays = {k: kept[k] for k in kept.files}
    assert prior_of(arrays) == metrics["prior"]
    # the chosen finetune.stack kind, fitted on nitinol's own rows with the chosen weight; never the nylon source's
    assert stack_kind(arrays) == metrics["stack"] and metrics["stack"] in ("branch", "gp")
    assert float(arrays["stack_weight"]) == metrics["stack_weight"]
    if metrics["stack"] == "branch":
        assert arrays["stack_heating_p"].max() <= 0.3 and "stack_alpha" not in arrays
    else:  # a GP on nitinol's moves: its training powers are nitinol's watts
        assert meta["stack"] == "gp" and np.abs(arrays["stack_y_mean"]).max() <= 0.3
    if metrics["prior"] == "branch":  # nitinol's own curves, fitted on its fraction: its powers, not nylon's watts
        assert arrays["prior_heating_p"].max() <= 0.3
    with np.load(nitinol_trained / "models/nylon/ensemble.npz") as nylon, \
            np.load(nitinol_trained / "models/nitinol/ensemble.npz") as nitinol:
        # the head moved by fine-tuning, but still close to the nylon weights (a fresh init would be unrelated)
        last = max(int(k.split("_")[1]) for k in nylon.files if k.startswith("kernel_"))
        change = np.linalg.norm(nitinol[f"kernel_{last}"] - nylon[f"kernel_{last}"]) / np.linalg.norm(
            nylon[f"kernel_{last}"])
        assert 0 < change < 0.5
    for variant in ("finetune", "scratch_same_data", "scratch_all_data"):
        assert np.isfinite(metrics["variants"][variant]["val_rmse_w"])
    # the tiny curve holds 50 % (the data fraction) and 100 %: the comparisons are its points, not extra ensembles
    assert metrics["variants"]["scratch_all_data"]["from"] == "learning curve: mean of 2 seeds × 2 members"
    curve = metrics["learning_curve"]  # the tiny profile's 2 fractions × 2 seeds, each arm one stacked model
    for arm in ("finetune", "scratch"):
        assert [(p["fraction"], p["seed"]) for p in curve["points"][arm]] == [(0.5, 7), (0.5, 8), (1.0, 7), (1.0, 8)]
        for p in curve["points"][arm]:
            assert p["val_rmse_w_ci"][0] <= p["val_rmse_w"] <= p["val_rmse_w_ci"][1]
    assert [r["fraction"] for r in curve["paired"]] == [0.5, 1.0]

    def chosen_per_fraction(prefix: str, chosen_key: str, options: set[str]) -> None:
        """Each fraction kept the option of lowest score on its points' inner and out-of-bag moves, and says so."""
        scores = curve[f"{prefix}selection_rmse_mm_by_fraction"]
        assert all(n > 0 for n in curve[f"{prefix}selection_moves_by_fraction"].values())
        assert set(curve[chosen_key]) == set(scores) == {"0.5", "1"}
        for fraction, chosen in curve[chosen_key].items():
            finite = {k: v for k, v in scores[fraction].items() if v is not None}
            assert set(scores[fraction]) == options and chosen == min(finite, key=finite.__getitem__)

    # the fine-tuned points: every strategy of finetune.strategies with every prior of finetune.priors (the
    # source's, the power, and the branch correction), named as the deployed candidates are
    chosen_per_fraction("", "strategy_by_fraction", {"l2sp", "frozen", "l2sp+branch", "frozen+branch"})
    for p in curve["points"]["finetune"]:
        chosen = curve["strategy_by_fraction"][f"{p['fraction']:g}"]
        assert p["strategy"] in ("l2sp", "frozen") and chosen.split("+")[0] == p["strategy"]
        assert p["prior"] == ("branch" if chosen.endswith("+branch") else "none")
    # the from-scratch arm, the baseline, gets the same choice of prior
    chosen_per_fraction("scratch_", "scratch_prior_by_fraction", {"none", "branch"})
    index = json.loads((nitinol_trained / "models/nitinol/curve/index.json").read_text())
    for entry in index:  # each point's saved ensemble carries its prior's curves exactly when it has that prior
        with np.load(nitinol_trained / "models/nitinol/curve" / entry["file"]) as point:
            kind = prior_of({k: point[k] for k in point.files})
        (row,) = [p for p in curve["points"][entry["arm"]] if (p["fraction"], p["seed"]) ==
                  (entry["fraction"], entry["seed"])]
        assert kind == row["prior"], entry
    assert [p["prior"] for p in curve["points"]["scratch"]] == \
        [curve["scratch_prior_by_fraction"][f"{p['fraction']:g}"] for p in curve["points"]["scratch"]]
    assert (nitinol_trained / "plots/nitinol/learning_curve/learning_curve.png").is_file()


def test_the_warm_start_is_the_nylon_ensemble_in_nitinol_units(tiny_trained: Path) -> None:
    """Before any training, the transferred ensemble maps a nitinol trajectory exactly as nylon's maps the same
    trajectory in nylon units, with the power rescaled."""
    from pipeline.model.numpy_ensemble import NumpyEnsemble, feature_units
    from pipeline.model.transfer import MaterialScale, input_map, transfer_scaling

    with np.load(tiny_trained / "models/nylon/ensemble.npz") as data:
        arrays = {k: data[k] for k in data.files}
    nylon_env = json.loads((tiny_trained / "models/nylon/envelope.json").read_text())
    src = MaterialScale.from_envelope(nylon_env)
    dst = MaterialScale((0.0, 4.0), 10.0, (0.06, 0.26))
    units = feature_units(nylon_env["features"])
    assert units[:4] == ["s", "mm", "s", "mm"]
    scaled = transfer_scaling(arrays, src, dst, units)
    assert any(k.startswith("stack_") for k in arrays)  # the tiny profile stacks nylon's networks with a GP …
    assert not any(k.startswith("stack_") for k in scaled)  # … which lives in nylon's units: the networks transfer
    arrays = {k: v for k, v in arrays.items() if not k.startswith("stack_")}
    warm = NumpyEnsemble(scaled, dtype=np.float64)  # the algebra, to 1e-10
    rng = np.random.default_rng(0)
    x_nit = np.stack([np.tile(np.linspace(0, 8, 100), (5, 1)), rng.uniform(0, 4, (5, 100))], -1).reshape(5, -1)
    a, b = input_map(src, dst, units)
    p_nyl = NumpyEnsemble(arrays, dtype=np.float64).predict_members(x_nit * a + b)
    expected = dst.power_w[0] + (p_nyl - src.power_w[0]) * (dst.power_w[1] - dst.power_w[0]) / (
        src.power_w[1] - src.power_w[0])
    np.testing.assert_allclose(warm.predict_members(x_nit), expected, rtol=1e-10, atol=1e-12)


def test_the_keras_warm_start_holds_the_same_arrays(tiny_trained: Path) -> None:
    from pipeline.model.ensemble import ensemble_from_arrays, export_arrays

    with np.load(tiny_trained / "models/nylon/ensemble.npz") as data:
        arrays = {k: data[k] for k in data.files}
    back = export_arrays(ensemble_from_arrays(arrays, [1e-4] * arrays["kernel_0"].shape[0], 0))
    assert "std_scale" in arrays and "std_scale" not in back  # the calibration is no Keras weight: recalibrated
    for key, value in arrays.items():
        if key != "std_scale" and not key.startswith("stack_"):  # nor is a stacked GP (not transferred either)
            np.testing.assert_allclose(back[key], value, rtol=1e-6, atol=1e-7, err_msg=key)


@ON_ONE_WORKER
def test_finetune_refuses_without_a_promoted_source(nitinol_trained: Path, tiny_params_dict: dict,
                                                    tmp_path: Path) -> None:
    from pipeline.config import deep_merge
    from pipeline.model.artifact import ArtifactError
    from pipeline.stages.finetune import finetune

    shutil.copytree(nitinol_trained, tmp_path, dirs_exist_ok=True)  # nitinol's dataset is there: only the source lacks
    strict = deep_merge(tiny_params_dict, {"finetune": {"source": {"alias": "never-promoted", "force": False}}})
    before = {str(p.relative_to(tmp_path)): p.stat().st_mtime_ns for p in tmp_path.rglob("*") if p.is_file()}
    with pytest.raises(ArtifactError, match="set finetune.source.force: true"):
        finetune(parse_params(strict, material="nitinol"), ws(tmp_path, "nitinol"), show_progress=False)
    after = {str(p.relative_to(tmp_path)): p.stat().st_mtime_ns for p in tmp_path.rglob("*") if p.is_file()}
    assert after == before  # nothing written, nothing touched


def test_transfer_report_without_its_inputs_says_so_and_writes_nothing(tiny_params_dict: dict, workspace: Path,
                                                                       capsys: pytest.CaptureFixture[str]) -> None:
    import yaml

    from pipeline.stages.transfer_report import main

    (workspace / "params.yaml").write_text(yaml.safe_dump(tiny_params_dict))
    assert main(cli(workspace, "--material", "nitinol")) == 2
    err = capsys.readouterr().err
    assert "run the finetune and evaluate stages for nitinol first" in err and "nothing was written" in err
    assert not (workspace / "metrics").exists()


def test_material_sections_override_the_shared_ones(tiny_params_dict: dict) -> None:
    from pipeline.config import ConfigError

    nylon = parse_params(tiny_params_dict)
    nitinol = parse_params(tiny_params_dict, material="nitinol")
    assert nylon.bench.material == "nylon" and nitinol.bench.material == "nitinol"
    assert nitinol.acquire.levels_w.max == pytest.approx(0.26) and nylon.acquire.levels_w.max == pytest.approx(4.0)
    assert nitinol.resample == nylon.resample  # what a material does not override is shared
    assert nitinol.track.search_px == nylon.track.search_px and nitinol.track.sync.reference == "resistance"
    with pytest.raises(ConfigError, match="unknown material 'steel'"):
        parse_params(tiny_params_dict, material="steel")


@ON_ONE_WORKER
def test_the_stacked_nitinol_model_answers_alike_registered_and_in_the_runners_form(nitinol_trained: Path) -> None:
    """The fine-tuned model shrunk toward its branch curves: the registered MLflow model on the dataset's own rows and
    the runner's power model on a move it describes (start, target, the planned trajectory) give the same power."""
    import mlflow.pyfunc
    import pandas as pd

    from pipeline.dataset import read_dataset
    from pipeline.model.numpy_ensemble import NumpyEnsemble, StackedCurves
    from pipeline.runner import MoveRequest
    from pipeline.runner.planning import EnsemblePower

    meta = json.loads((nitinol_trained / "models/nitinol/metadata.json").read_text())
    folder = nitinol_trained / "data/processed/nitinol/dataset"
    rows, val = pd.read_parquet(folder / "val.parquet"), read_dataset(folder / "val.parquet")
    registered = mlflow.pyfunc.load_model(f"models:/controller-nitinol/{meta['registered_version']}").predict(rows)
    ensemble = NumpyEnsemble.load(nitinol_trained / "models/nitinol/ensemble.npz")
    assert isinstance(ensemble.stack, StackedCurves)
    mean, _ = ensemble.predict(val.matrix(["paper"]), val.context)
    np.testing.assert_allclose(registered["power_w_mean"], mean, atol=1e-6)
    envelope = json.loads((nitinol_trained / "models/nitinol/envelope.json").read_text())
    model = EnsemblePower(ensemble, envelope)
    for i in range(min(3, len(val))):
        row = val.context.iloc[i]
        request = MoveRequest(i, float(row.di_mm), float(row.df_mm), float(row.duration_s), float(row.duration_s),
                              str(row.prev_direction), val.inputs[i], tau_s=float(row.tau_s),
                              delay_s=float(row.delay_s))
        assert model.power(request)[0] == pytest.approx(float(registered["power_w_mean"][i]), abs=1e-6)
    arrays = dict(np.load(nitinol_trained / "models/nitinol/ensemble.npz"))
    unstacked = NumpyEnsemble({**arrays, **{k: np.asarray(1.0) for k in arrays if k.startswith("stack_weight")}})
    if ensemble.stack.weights.on(val.context.di_mm, val.context.df_mm).min() < 1:  # else the networks alone answer
        assert np.abs(unstacked.predict(val.matrix(["paper"]), val.context)[0] - mean).max() > 1e-6


def test_the_runner_sim_driver_drives_the_wire() -> None:
    from pipeline import runner

    driver = runner.SimDriver("nitinol", seed=1)
    driver.open(runner.RunLog(None, driver.now))
    driver.set_power(0.26)
    driver.output(True)
    driver.wait(10.0)
    hot = driver.measure()["displacement_mm"]
    driver.set_power(0.06)
    driver.wait(10.0)
    assert hot > 3.5 and driver.measure()["displacement_mm"] < 0.5 and driver.now() == pytest.approx(20.0)
