"""Deployment and the hardware runner: the bundle, its parity with the registry, planning safety, the SCPI
exchange on simulated instruments (pyvisa-sim), and the output-off guarantee on every exit path."""

from __future__ import annotations

import csv
import importlib.util
import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import REPO, FakeClock, ws

pyvisa = pytest.importorskip("pyvisa")
SIM_LIBRARY = f"{REPO / 'tests' / 'instruments' / 'supplies.yaml'}@sim"
PROFILES = REPO / "pipeline" / "deploy" / "profiles"


def load_runner(bundle: Path):
    """Import a bundle's runner.py by path, as a user's script would run it."""
    spec = importlib.util.spec_from_file_location(f"runner_{abs(hash(bundle))}", bundle / "runner.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up while the file executes
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def deployed(tmp_path_factory: pytest.TempPathFactory, tiny_trained: Path, tiny_params_dict: dict) -> Path:
    """The tiny trained model promoted (standing in for a passed gate, tested in test_evaluate) and deployed;
    the bundle is then copied alone into an empty folder."""
    import mlflow

    from pipeline.config import parse_params
    from pipeline.stages.deploy import deploy

    root = tmp_path_factory.mktemp("deployed")
    shutil.copytree(tiny_trained, root, dirs_exist_ok=True)
    meta = json.loads((root / "models" / "nylon" / "metadata.json").read_text())
    mlflow.MlflowClient().set_registered_model_alias(meta["registered_model"], "champion", meta["registered_version"])
    out = deploy(parse_params(tiny_params_dict), ws(root))
    assert out["alias"] == "champion" and not out["forced"]
    alone = tmp_path_factory.mktemp("bundle_alone") / "nylon"
    shutil.copytree(root / "models" / "deployed" / "nylon", alone)
    return alone


@pytest.fixture(scope="session")
def runner(deployed: Path):
    return load_runner(deployed)


@pytest.fixture
def bundle(runner, deployed: Path):
    return runner.Bundle.load(deployed)


def sim_driver(runner, resource: str, profile: str, clock: FakeClock, wrap=None):
    rm = pyvisa.ResourceManager(SIM_LIBRARY)

    def opener(name: str):
        inst = rm.open_resource(name)
        return wrap(inst) if wrap else inst

    driver = runner.VisaDriver(resource, runner.load_profile(PROFILES / profile), watchdog_s=1.0, opener=opener,
                               clock=clock, sleep=clock.sleep)
    return driver, rm


def exchange(log) -> list[str]:
    return [r["detail"] for r in log.rows if r["event"] in ("write", "query")]


# ------------------------------------------------------------------------------------------------ the bundle

def test_bundle_holds_everything_and_says_where_it_came_from(deployed: Path) -> None:
    names = {p.name for p in deployed.iterdir()}
    assert {"ensemble.npz", "tau_model.json", "envelope.json", "bundle.json", "runner.py", "muscle_runner",
            "profiles"} <= names
    manifest = json.loads((deployed / "bundle.json").read_text())
    assert manifest["registered_model"] == "controller-nylon" and manifest["alias"] == "champion"
    assert manifest["material"] == "nylon" and manifest["run_id"]
    assert manifest["max_power_w"] == pytest.approx(json.loads((deployed / "envelope.json").read_text())["power_w"][1])


def test_runner_forward_pass_matches_the_registered_pyfunc_model(runner, bundle, tiny_trained: Path) -> None:
    import mlflow.pyfunc

    from pipeline.dataset import read_dataset

    val = read_dataset(tiny_trained / "data" / "processed" / "nylon" / "dataset" / "val.parquet")
    version = bundle.manifest["registered_version"]
    rows = pd.read_parquet(tiny_trained / "data" / "processed" / "nylon" / "dataset" / "val.parquet")
    registered = mlflow.pyfunc.load_model(f"models:/controller-nylon/{version}").predict(rows)
    mean, std = bundle.ensemble.predict(val.inputs, val.context)
    np.testing.assert_allclose(mean, registered["power_w_mean"], atol=1e-5)
    np.testing.assert_allclose(std, registered["power_w_std"], atol=1e-5)


def test_a_modified_bundle_file_is_refused(runner, deployed: Path, tmp_path: Path) -> None:
    copy = tmp_path / "b"
    shutil.copytree(deployed, copy)
    with open(copy / "tau_model.json", "a") as fh:
        fh.write(" ")
    with pytest.raises(runner.RunnerError, match="does not match bundle.json"):
        runner.Bundle.load(copy)


def test_dry_run_works_from_the_bundle_folder_alone(deployed: Path, tmp_path: Path) -> None:
    """``pipeline`` is made unimportable: the bundle must not need the repository."""
    code = ("import runpy, sys; sys.modules['pipeline'] = None; "
            "sys.argv = ['runner.py', '--targets', '3.0:30,1.0:40', '--force', '--log', "
            f"{str(tmp_path / 'log.csv')!r}]; "
            f"runpy.run_path({str(deployed / 'runner.py')!r}, run_name='__main__')")
    done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert "set power" in done.stdout and "output off" in done.stdout
    assert "controller-nylon" in done.stdout


def test_deploy_refuses_an_unpromoted_version_unless_forced(tiny_trained: Path, tiny_params_dict: dict,
                                                            tmp_path: Path) -> None:
    from pipeline.config import deep_merge, parse_params
    from pipeline.stages.deploy import deploy

    shutil.copytree(tiny_trained, tmp_path, dirs_exist_ok=True)
    strict = deep_merge(tiny_params_dict, {"deploy": {"registry": {"alias": "never-promoted", "force": False},
                                                      "target": "out/{material}"}})
    refused = deploy(parse_params(strict), ws(tmp_path))  # a result, not a crash: nothing deployable is written
    assert not refused["deployed"] and "no version of 'controller-nylon' carries the alias 'never-promoted'" in \
        refused["refused"]
    record = json.loads((tmp_path / "out" / "nylon" / "bundle.json").read_text())
    assert record["deployable"] is False and sorted(p.name for p in (tmp_path / "out" / "nylon").iterdir()) == \
        ["bundle.json"]
    blocked = load_runner(REPO / "pipeline" / "deploy")
    with pytest.raises(blocked.RunnerError, match="holds no controller: deploy refused it"):
        blocked.Bundle.load(tmp_path / "out" / "nylon")
    out = deploy(parse_params(deep_merge(strict, {"deploy": {"registry": {"force": True}}})), ws(tmp_path))
    assert out["forced"] and out["alias"] == "candidate"
    assert json.loads((tmp_path / "out" / "nylon" / "bundle.json").read_text())["forced"] is True
    forced = load_runner(tmp_path / "out" / "nylon")
    bundle = forced.Bundle.load(tmp_path / "out" / "nylon")
    plan = forced.make_plan(bundle, [forced.Setpoint(2.0, 30.0)], force=True)
    assert "WARNING: deployed without passing its evaluation gate" in forced.format_plan(bundle, plan)


# ------------------------------------------------------------------------------------------------ planning

def test_targets_outside_the_envelope_are_refused_unless_allowed(runner, bundle) -> None:
    hi = bundle.envelope["displacement_mm"][1]
    with pytest.raises(runner.RunnerError, match="outside the trained range"):
        runner.make_plan(bundle, [runner.Setpoint(hi + 5.0, 30.0)])
    steps = runner.make_plan(bundle, [runner.Setpoint(hi + 5.0, 30.0)], allow_extrapolation=True, force=True)
    assert any("outside the trained range" in n for n in steps[0].notes)
    # the planner's range is the trained one widened by the margin (a share of the stroke): known edges
    lo, hi = bundle.envelope["displacement_mm"]
    margin = bundle.manifest.get("envelope_margin", 0.02) * (hi - lo)
    assert bundle.within_envelope(hi + 0.99 * margin) and not bundle.within_envelope(hi + 1.01 * margin)
    assert bundle.within_envelope(lo - 0.99 * margin) and not bundle.within_envelope(lo - 1.01 * margin)
    edge = runner.make_plan(bundle, [runner.Setpoint(hi + 1.01 * margin, 30.0)], strict=False)[0]
    assert any("outside the trained range" in r for r in edge.refusals)


def test_a_refused_move_leaves_the_power_before_it_in_the_history_of_the_next(runner, bundle) -> None:
    class Recording:
        name = "recording"

        def __init__(self) -> None:
            self.histories: list[tuple] = []

        def power(self, request):  # each move asks 0.5 W more than the last
            self.histories.append(request.history)
            return 0.5 * request.index, 0.0

    lo, hi = bundle.envelope["displacement_mm"]
    short = bundle.envelope["duration_s"][0] / 2  # shorter than any trained move: refused
    model = Recording()
    steps = runner.make_plan(bundle, [runner.Setpoint(lo + 0.5 * (hi - lo), 30.0),
                                      runner.Setpoint(lo + 0.7 * (hi - lo), short),
                                      runner.Setpoint(lo + 0.3 * (hi - lo), 30.0)],
                             power_model=model, history=((0.0, 60.0),), strict=False)
    assert [bool(s.refusals) for s in steps] == [False, True, False]
    # move 2 was refused, so move 1's 0.5 W stayed on through its hold, not the 1.0 W it would have asked for
    assert model.histories[2] == ((0.0, 60.0), (0.5, 30.0), (0.5, short))


def test_each_move_is_planned_from_where_the_previous_trajectory_ends(runner, bundle) -> None:
    lo, hi = bundle.envelope["displacement_mm"]
    dwell_lo, dwell_hi = bundle.envelope["duration_s"]
    up = lo + 0.8 * (hi - lo)
    # the second move goes down from where the first ends (a slow τ may leave it well short of up), the third further
    reached = runner.make_plan(bundle, [runner.Setpoint(up, dwell_lo)], force=True, allow_extrapolation=True)[0].end_mm
    down, far = lo + 0.6 * (reached - lo), lo + 0.2 * (reached - lo)
    steps = runner.make_plan(bundle, [runner.Setpoint(up, dwell_lo), runner.Setpoint(down, 1.5 * dwell_hi),
                                      runner.Setpoint(far, 3000.0), runner.Setpoint(up, dwell_lo)],
                             force=True, allow_extrapolation=True)
    first, second, third, fourth = steps
    # a hold of a few τ ends short of the target, at the τ-model's exponential there: the next move starts from it
    expected = up + (lo - up) * np.exp(-max(dwell_lo - first.delay_s, 0.0) / first.tau_s)
    assert first.end_mm == pytest.approx(expected, rel=1e-12)
    assert second.di_mm == pytest.approx(first.end_mm, rel=1e-12) and second.di_mm != up
    assert second.request.di_mm == second.di_mm and second.trajectory[0, 1] == pytest.approx(second.di_mm)
    # past the trajectory's span the plan follows the same exponential (the same power stays on): no jump at move_s
    assert second.move_s == dwell_hi < second.hold_s
    assert second.planned_mm(np.array(second.move_s)) == pytest.approx(second.trajectory[-1, 1], rel=1e-9)
    later = second.planned_mm(np.linspace(second.move_s, second.hold_s, 50))
    assert np.all(np.diff(later) <= 0) and later[-1] > down  # still approaching a lower target, not there yet
    # a hold long enough to settle ends at its target, as planning from the target did
    assert third.end_mm == pytest.approx(far, abs=1e-9) and fourth.di_mm == pytest.approx(far, abs=1e-9)
    noted = any("the next move starts from there" in n for n in first.notes)
    assert noted == (abs(first.end_mm - up) > 0.02 * (hi - lo))
    assert not any("reaches" in n for n in third.notes)


def test_a_move_the_members_disagree_on_goes_to_the_fallback_or_is_refused_unless_forced(runner, bundle) -> None:
    sp = [runner.Setpoint(2.0, 30.0)]
    assert bundle.on_uncertain == "blend" and bundle.envelope["fallback"]["kind"] == "branch"
    error = bundle.envelope["fallback"]["error_w"]
    assert error is not None and error > 0  # the curves' leave-one-pair-out error, measured at training
    step = runner.make_plan(bundle, sp, max_std_w=1e-9)[0]  # the deployed bundle's own fallback, blended
    assert step.fallback and not step.refusals and 0.0 <= step.power_w <= bundle.max_power_w
    fallback = runner.EnsemblePower(bundle.ensemble, bundle.envelope).fallback_power(step.request)
    weight = error ** 2 / (error ** 2 + step.power_std_w ** 2)
    blended = weight * step.power_mean_w + (1 - weight) * fallback
    assert step.power_w == pytest.approx(min(max(blended, 0.0), bundle.max_power_w))
    alone = runner.make_plan(bundle, sp, max_std_w=1e-9, on_uncertain="fallback")[0]
    assert alone.fallback and alone.power_w == pytest.approx(min(max(fallback, 0.0), bundle.max_power_w))
    with pytest.raises(runner.RunnerError, match="exceeds --max-std-w"):
        runner.make_plan(bundle, sp, max_std_w=1e-9, on_uncertain="refuse")
    forced = runner.make_plan(bundle, sp, max_std_w=1e-9, force=True)[0]
    assert forced.power_std_w > 1e-9 and not forced.fallback


def test_power_is_clamped_to_the_limit_in_the_plan_and_at_execution(runner, bundle) -> None:
    bundle.manifest["max_power_w"] = 0.5
    steps = runner.make_plan(bundle, [runner.Setpoint(bundle.envelope["displacement_mm"][1] * 0.9, 30.0)],
                             force=True)
    assert steps[0].power_mean_w > 0.5 and steps[0].power_w == 0.5
    steps[0].power_w = 99.0  # a corrupted plan still cannot exceed the limit
    driver = runner.DryRunDriver(echo=lambda _: None)
    log = runner.RunLog(None, driver.now)
    runner.execute(steps, driver, log, max_power_w=0.5)
    assert max(r.get("power_set_w") or 0.0 for r in log.rows) == 0.5


@pytest.mark.parametrize("targets, message", [
    ("abc:30", "is not a number"), ("nan:30", "not finite"), ("3.0:-5", "hold time must be positive"),
    ("3.0", "is not displacement_mm:hold_s"), (" , ", "empty"), ("3.0:inf", "not finite")])
def test_malformed_setpoints_are_rejected_before_anything_is_sent(runner, deployed: Path, tmp_path: Path,
                                                                  capsys, targets: str, message: str) -> None:
    log = tmp_path / "log.csv"
    code = runner.main(["--targets", targets, "--bundle", str(deployed), "--driver", "visa", "--resource",
                        "ASRL1::INSTR", "--profile", str(PROFILES / "scpi-cp.yaml"), "--visa-library", SIM_LIBRARY,
                        "--yes", "--log", str(log)])
    assert code == 2 and message in capsys.readouterr().err
    assert not log.exists()


def test_plans_holding_power_too_long_are_refused_before_anything_is_sent(runner, deployed: Path, capsys) -> None:
    """``3.0:1e12`` once made even the dry run loop without end."""
    assert runner.main(["--targets", "3.0:1e12", "--force", "--log", "none"]) == 2
    err = capsys.readouterr().err
    assert "move 1: hold 1e+12 s exceeds --max-hold-s 3600 s" in err and "nothing was sent" in err
    assert runner.main(["--targets", "3.0:2000,1.0:2000", "--force", "--log", "none"]) == 2
    assert "holds power for 4000 s in all, more than --max-hold-s 3600 s" in capsys.readouterr().err
    assert runner.main(["--targets", "3.0:2000,1.0:2000", "--force", "--log", "none", "--max-hold-s", "5000"]) == 0


def test_malformed_csv_is_rejected(runner, tmp_path: Path) -> None:
    bad = tmp_path / "moves.csv"
    bad.write_text("displacement,hold\n3,30\n")
    with pytest.raises(runner.RunnerError, match="needs the columns displacement_mm and hold_s"):
        runner.read_targets_csv(bad)
    bad.write_text("displacement_mm,hold_s\n3,30\n2,ten\n")
    with pytest.raises(runner.RunnerError, match="line 3: hold time 'ten' is not a number"):
        runner.read_targets_csv(bad)
    good = tmp_path / "good.csv"
    good.write_text("displacement_mm,hold_s\n3,30\n1.5,40\n")
    assert runner.read_targets_csv(good) == [runner.Setpoint(3.0, 30.0), runner.Setpoint(1.5, 40.0)]


# ------------------------------------------------------------------------------------------------ instruments

def test_exact_scpi_exchange_of_a_short_plan_on_a_constant_power_supply(runner, bundle) -> None:
    steps = runner.make_plan(bundle, [runner.Setpoint(2.0, 0.25), runner.Setpoint(1.0, 0.25)],
                             allow_extrapolation=True, force=True)
    clock = FakeClock()
    driver, rm = sim_driver(runner, "ASRL1::INSTR", "scpi-cp.yaml", clock)
    log = runner.RunLog(None, clock)
    runner.execute(steps, driver, log, bundle.max_power_w, period_s=0.1)
    measure = ["MEAS:VOLT? -> 12.0000", "MEAS:CURR? -> 0.1500"] * 4  # right after the command, then every period
    p1, p2 = (f"SOUR:POW {s.power_w:.4f}" for s in steps)
    assert exchange(log) == ["*IDN? -> SIM,CP-SUPPLY,0,1.0", "SOUR:POW 0.0000", "OUTP ON", p1, *measure, p2,
                             *measure, "SOUR:POW 0.0000", "OUTP OFF"]
    measured = [r for r in log.rows if r["event"] == "measure"]
    assert len(measured) == 8 and measured[0]["power_w"] == pytest.approx(1.8)
    rm.close()


def test_software_constant_power_loop_sets_v_from_the_measured_resistance(runner) -> None:
    clock = FakeClock()
    driver, rm = sim_driver(runner, "ASRL2::INSTR", "generic-cv.yaml", clock)
    log = runner.RunLog(None, clock)
    driver.open(log)
    driver.set_power(1.25)  # the simulated supply reads 4 V / 0.2 A: R = 20 Ω, so V = sqrt(1.25·20) = 5 V
    driver.set_power(100.0)  # capped by the current limit: V ≤ 1 A · 20 Ω (and by 30 V)
    assert exchange(log) == ["*IDN? -> SIM,CV-SUPPLY,0,1.0", "CURR 1.0000", "VOLT 0.2000", "MEAS:VOLT? -> 4.0000",
                             "MEAS:CURR? -> 0.2000", "VOLT 5.0000", "VOLT 20.0000"]
    driver.close()
    rm.close()


class Failing:
    """A resource proxy that breaks after ``after`` queries: raising ``exc`` from every later query."""

    def __init__(self, inst, after: int, exc: Exception) -> None:
        self.inst, self.after, self.exc, self.queries = inst, after, exc, 0

    def query(self, command: str) -> str:
        self.queries += 1
        if self.queries > self.after:
            raise self.exc
        return self.inst.query(command)

    def __getattr__(self, name: str):
        return getattr(self.inst, name)

    def __setattr__(self, name: str, value) -> None:
        if name in ("inst", "after", "exc", "queries"):
            object.__setattr__(self, name, value)
        else:
            setattr(self.inst, name, value)


def test_output_is_switched_off_when_an_error_is_raised_mid_plan(runner, bundle) -> None:
    steps = runner.make_plan(bundle, [runner.Setpoint(2.0, 30.0)], force=True)
    clock = FakeClock()
    driver, rm = sim_driver(runner, "ASRL1::INSTR", "scpi-cp.yaml", clock)
    calls = []

    def broken_regulate() -> None:  # any bug in the loop, not an instrument failure
        calls.append(1)
        if len(calls) == 3:
            raise ZeroDivisionError("a bug mid-plan")

    driver.regulate = broken_regulate
    log = runner.RunLog(None, clock)
    with pytest.raises(ZeroDivisionError):
        runner.execute(steps, driver, log, bundle.max_power_w)
    assert "OUTP ON" in exchange(log) and exchange(log)[-2:] == ["SOUR:POW 0.0000", "OUTP OFF"]
    check = rm.open_resource("ASRL1::INSTR", read_termination="\n", write_termination="\n")
    assert check.query("OUTP?") == "OFF" and check.query("SOUR:POW?") == "0.0000"
    rm.close()


def test_watchdog_stops_and_switches_off_when_the_instrument_stops_answering(runner, bundle) -> None:
    from pyvisa import constants, errors

    steps = runner.make_plan(bundle, [runner.Setpoint(2.0, 30.0)], force=True)
    clock = FakeClock()
    proxies = []

    def wrap(inst):
        proxies.append(Failing(inst, after=9, exc=errors.VisaIOError(constants.StatusCode.error_timeout)))
        return proxies[-1]

    driver, rm = sim_driver(runner, "ASRL1::INSTR", "scpi-cp.yaml", clock, wrap)
    log = runner.RunLog(None, clock)
    with pytest.raises(runner.WatchdogTripped, match="has not answered for 1.0 s"):
        runner.execute(steps, driver, log, bundle.max_power_w)
    assert 1.0 <= clock.t < 30.0  # stopped by the watchdog, long before the plan's end
    assert "OUTP ON" in exchange(log) and exchange(log)[-2:] == ["SOUR:POW 0.0000", "OUTP OFF"]
    check = rm.open_resource("ASRL1::INSTR", read_termination="\n", write_termination="\n")
    assert check.query("OUTP?") == "OFF"  # the simulated supply's own state (it persists across sessions)
    rm.close()


@pytest.mark.parametrize("how", [signal.SIGTERM, signal.SIGINT])
def test_output_is_switched_off_on_sigterm_and_ctrl_c(deployed: Path, tmp_path: Path, how: int) -> None:
    log = tmp_path / "log.csv"
    proc = subprocess.Popen([sys.executable, str(deployed / "runner.py"), "--targets", "2.0:30", "--force",
                             "--driver", "visa", "--resource", "ASRL1::INSTR", "--profile",
                             str(PROFILES / "scpi-cp.yaml"), "--visa-library", SIM_LIBRARY, "--yes", "--log",
                             str(log)], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (log.exists() and "measure" in log.read_text()):
        time.sleep(0.1)
    proc.send_signal(how)
    _out, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    rows = list(csv.DictReader(log.open()))
    commands = [r["detail"] for r in rows if r["event"] in ("write", "query")]
    assert commands[-2:] == ["SOUR:POW 0.0000", "OUTP OFF"]
    assert "output switched off" in err


def test_sim_driver_moves_the_simulated_bench_and_ends_off(runner, bundle, capsys) -> None:
    lo, hi = bundle.envelope["displacement_mm"]
    target = lo + 0.6 * (hi - lo)
    steps = runner.make_plan(bundle, [runner.Setpoint(target, 30.0)], force=True)
    driver = runner.SimDriver("nylon", seed=3)
    log = runner.RunLog(None, driver.now)
    runner.execute(steps, driver, log, bundle.max_power_w, period_s=0.5)
    moved = [r["displacement_mm"] for r in log.rows if r["event"] == "measure"]
    assert moved[-1] > moved[0] + 0.3 * (target - lo)  # heated towards the target
    assert log.rows[-1]["event"] == "off" and driver.on is False and driver.power == 0.0
