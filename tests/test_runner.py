"""The runner's instruments, drivers and ``record`` command, without a trained model: command/reply pairs (as
PyMeasure's ``expected_protocol`` tests them), pyvisa-sim supplies, and sessions written in the data contract's form."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, FakeClock

from pipeline.contract import read_power_log
from pipeline.runner import (
    ConstantPowerSupply,
    DryRunDriver,
    Hold,
    RunLog,
    RunnerError,
    SimDriver,
    SoftwareConstantPower,
    VisaDriver,
    VoltageSupply,
    WatchdogTripped,
    execute,
    load_profile,
)
from pipeline.runner.cli import main
from pipeline.runner.protocols import characterization, sample_training
from pipeline.runner.record import PowerLog, ProtocolSession, protocol_sessions, read_schedule_csv, record_session

PROFILES = REPO / "pipeline" / "deploy" / "profiles"


class Scripted:
    """An adapter that expects exactly ``pairs`` of (command, reply), in order: a reply of None is a write."""

    def __init__(self, pairs: list[tuple[str, str | None]]) -> None:
        self.pairs = list(pairs)

    def _next(self, command: str, query: bool) -> str | None:
        assert self.pairs, f"unexpected {command!r}: the script is finished"
        expected, reply = self.pairs.pop(0)
        assert command == expected, f"sent {command!r}, expected {expected!r}"
        assert (reply is not None) == query, f"{command!r}: {'query' if query else 'write'} out of script"
        return reply

    def write(self, command: str) -> None:
        self._next(command, query=False)

    def query(self, command: str) -> str:
        return str(self._next(command, query=True))

    def done(self) -> None:
        assert not self.pairs, f"not sent: {self.pairs}"


# ------------------------------------------------------------------------------------------------ instruments

def test_a_constant_power_supply_sends_its_own_scpi_and_shuts_down() -> None:
    adapter = Scripted([("*IDN?", "ACME,CP,1"), ("SOUR:POW 1.5000", None), ("MEAS:VOLT?", "6.0"),
                        ("MEAS:CURR?", "0.25"), ("SOUR:POW 0.0000", None), ("OUTP OFF", None)])
    supply = ConstantPowerSupply(adapter)
    assert supply.identify() == "ACME,CP,1"
    supply.set_power(1.5)
    assert supply.measure() == {"voltage_v": 6.0, "current_a": 0.25, "power_w": 1.5}
    assert supply.resistance_ohm == pytest.approx(24.0)
    supply.shutdown()
    adapter.done()


def test_the_software_loop_sets_v_from_the_resistance_within_both_limits() -> None:
    adapter = Scripted([("CURR 1.0000", None), ("VOLT 0.2000", None), ("MEAS:VOLT?", "0.2"), ("MEAS:CURR?", "0.01"),
                        ("VOLT 5.0000", None),    # 1.25 W at R = 20 Ω: sqrt(25) V
                        ("VOLT 20.0000", None),   # 100 W is capped by I_max·R = 1 A · 20 Ω
                        ("MEAS:VOLT?", "5.0"), ("MEAS:CURR?", "0.2"),
                        ("VOLT 25.0000", None),   # re-aimed at the new R = 25 Ω (still capped by I_max·R)
                        ("VOLT 0.0000", None), ("OUTP OFF", None)])
    cp = SoftwareConstantPower(VoltageSupply(adapter, max_voltage_v=30.0, max_current_a=1.0), probe_voltage_v=0.2)
    cp.set_power(1.25)
    cp.set_power(100.0)
    cp.measure()
    cp.regulate()
    cp.shutdown()
    adapter.done()


def test_a_voltage_above_the_supply_limit_is_never_sent() -> None:
    adapter = Scripted([("VOLT 12.0000", None)])
    VoltageSupply(adapter, max_voltage_v=12.0).set_voltage(40.0)
    adapter.done()


def test_shutdown_switches_the_output_off_even_when_zeroing_the_power_fails() -> None:
    class Broken(Scripted):
        def write(self, command: str) -> None:
            if command.startswith("SOUR:POW"):
                raise OSError("link glitch")
            super().write(command)

    adapter = Broken([("OUTP OFF", None)])
    supply = ConstantPowerSupply(adapter, watchdog_s=0.0)
    with pytest.raises(WatchdogTripped):
        supply.shutdown()
    adapter.done()  # the output-off was sent after the failed power-off


def test_the_watchdog_trips_after_its_time_without_an_answer() -> None:
    class Silent:
        def write(self, command: str) -> None:
            raise TimeoutError("no answer")

        def query(self, command: str) -> str:
            raise TimeoutError("no answer")

    clock = FakeClock()
    supply = ConstantPowerSupply(Silent(), watchdog_s=1.5, clock=clock, sleep=clock.sleep)
    with pytest.raises(WatchdogTripped, match="has not answered for 1.5 s"):
        supply.measure()
    assert 1.5 <= clock.t < 1.7


def test_a_profile_builds_the_class_it_describes_and_is_the_whole_dialect() -> None:
    from pipeline.runner import supply_from_profile

    cp = supply_from_profile(Scripted([]), load_profile(PROFILES / "scpi-cp.yaml"))
    cv = supply_from_profile(Scripted([]), load_profile(PROFILES / "generic-cv.yaml"))
    assert isinstance(cp, ConstantPowerSupply) and isinstance(cv, SoftwareConstantPower)
    assert cv.supply.max_i == 1.0 and cv.supply.commands["set_current"] == "CURR {amps:.4f}"
    commands = {"output_on": "O1", "output_off": "O0", "set_power": "P {watts}", "measure_voltage": "V?",
                "measure_current": "I?"}
    bare = supply_from_profile(Scripted([]), {"commands": commands})
    assert bare.identify() is None  # the profile names no *IDN?: nothing is sent


def test_a_supply_missing_a_command_it_needs_is_refused() -> None:
    with pytest.raises(RunnerError, match=r"commands \['set_voltage'\] missing"):
        VoltageSupply(Scripted([]), commands={"set_voltage": None})


# ------------------------------------------------------------------------------------------------ pyvisa-sim

pyvisa = pytest.importorskip("pyvisa")
SIM_LIBRARY = f"{REPO / 'tests' / 'instruments' / 'supplies.yaml'}@sim"


@pytest.mark.parametrize("resource,profile", [("ASRL1::INSTR", "scpi-cp.yaml"), ("ASRL2::INSTR", "generic-cv.yaml")])
def test_a_schedule_runs_on_simulated_supplies_and_ends_off(resource: str, profile: str) -> None:
    rm = pyvisa.ResourceManager(SIM_LIBRARY)
    clock = FakeClock()
    driver = VisaDriver(resource, load_profile(PROFILES / profile), watchdog_s=1.0, opener=rm.open_resource,
                        clock=clock, sleep=clock.sleep)
    log = RunLog(None, clock)
    execute([Hold(1, 0.8, 0.3), Hold(2, 0.2, 0.2)], driver, log, max_power_w=1.0, period_s=0.1)
    # one reading right after each command, then one per period: 1 + 3 and 1 + 2
    assert sum(r["event"] == "measure" for r in log.rows) == 7 and log.rows[-1]["event"] == "off"
    check = rm.open_resource(resource, read_termination="\n", write_termination="\n")
    assert check.query("OUTP?") == "OFF"
    rm.close()


# ------------------------------------------------------------------------------------------------ record

def test_the_protocols_are_the_benchs_own() -> None:
    from pipeline.bench import protocols as bench

    assert bench.sample_training is sample_training and bench.characterization is characterization
    sessions = protocol_sessions("fig2a", dwells_s=(20, 40))
    assert [s.name for s in sessions] == ["dwell20s", "dwell40s"]
    assert len(sessions[0].schedule.levels) == 111 and sessions[0].schedule.durations_s[0] == 60.0
    cut = protocol_sessions("fig2a", dwells_s=(20,), session_transitions=50)
    assert [s.name for s in cut] == ["dwell20s-01", "dwell20s-02", "dwell20s-03"]
    assert all(s.schedule.levels[0] == 0.0 and s.schedule.durations_s[0] == 60.0 for s in cut)  # each from rest
    whole = sessions[0].schedule.levels
    # the circuit passes 0.4 W where it is cut: the later sessions each move there from rest first
    assert whole[50] == whole[100] == 0.4 and [len(s.schedule.levels) - 1 for s in cut] == [50, 51, 11]
    assert cut[1].schedule.levels[1:].tolist() == whole[50:101].tolist()


def test_record_refuses_a_negative_session_length(tmp_path: Path, capsys) -> None:
    assert main(["record", "--protocol", "fig2a", "--session-transitions", "-1", "--material", "nylon",
                        "--load-g", "100", "--driver", "dry-run", "--out", str(tmp_path)]) != 0
    assert "--session-transitions -1: expected 0" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # nothing recorded


def test_a_protocol_csv_is_read_and_its_errors_named(tmp_path: Path) -> None:
    good = tmp_path / "p.csv"
    good.write_text("power_w,hold_s\r\n0.5,10\r\n1.0,5\r\n")
    schedule = read_schedule_csv(good)
    assert schedule.levels.tolist() == [0.5, 1.0] and schedule.total_s == 15.0
    for text, match in (("watts,s\n1,2\n", "needs the columns power_w and hold_s"),
                        ("power_w,hold_s\n1,-2\n", "line 2: needs power_w ≥ 0 and hold_s > 0"),
                        ("power_w,hold_s\nhot,2\n", "must be numbers"), ("power_w,hold_s\n", "no holds")):
        bad = tmp_path / "bad.csv"
        bad.write_text(text)
        with pytest.raises(RunnerError, match=match):
            read_schedule_csv(bad)


def _session(levels: list[float], holds: list[float]) -> ProtocolSession:
    from pipeline.runner.protocols import Schedule

    return ProtocolSession("steps", Schedule(np.asarray(levels), np.asarray(holds)), {"name": "csv"})


META = {"material": "nylon", "load_g": 50.0, "driver": "sim", "period_s": 0.1, "max_power_w": 3.0}


def test_record_writes_a_power_log_the_contract_accepts(tmp_path: Path) -> None:
    folder = record_session(_session([0.0, 2.0, 0.5], [1.0, 2.0, 1.0]), SimDriver("nylon", seed=1), tmp_path, META,
                            3.0, period_s=0.1, echo=lambda s: None)
    log = read_power_log(folder / "power_log.csv")
    assert len(log) == 41 and np.allclose(np.diff(log.t_s), 0.1, atol=1e-6)  # 0.0, 0.1, …, 4.0 s
    steps = log.set_power_w.to_numpy()
    assert steps[10] == 2.0 and steps[9] == 0.0  # the step applies from the row at its command (t = 1 s)
    assert sorted(set(log.set_power_w.round(6))) == [0.0, 0.5, 2.0]
    heated = log[log.set_power_w == 2.0]
    assert np.allclose(heated.voltage_v * heated.current_a, 2.0, rtol=0.05)  # the bench's supply holds 2 W
    readable = log.current_a > 0.005  # min_current_a: below it R is the last reading that could tell (the rest one)
    assert np.allclose(log.resistance_ohm[readable], (log.voltage_v / log.current_a)[readable], rtol=1e-4)
    assert np.isfinite(log.resistance_ohm).all()
    meta = json.loads((folder / "session.json").read_text())
    assert meta["source"] == "rig" and meta["video_start_in_log_s"] == "auto" and meta["recording"]["complete"]
    assert meta["fill_in"] == ["video", "fps", "calibration", "marker_roi_px"] and "fps" not in meta
    with pytest.raises(RunnerError, match="never overwritten"):
        record_session(_session([1.0], [1.0]), SimDriver("nylon"), tmp_path, META, 3.0, echo=lambda s: None)


def test_a_recording_that_fails_keeps_what_it_measured_and_ends_off(tmp_path: Path) -> None:
    driver = SimDriver("nylon", seed=2)
    original, calls = driver.measure, []

    def failing() -> dict:
        calls.append(1)
        if len(calls) == 15:
            raise OSError("camera cable pulled")
        return original()

    driver.measure = failing  # type: ignore[method-assign]
    with pytest.raises(OSError):
        record_session(_session([1.0], [3.0]), driver, tmp_path, META, 3.0, period_s=0.1, echo=lambda s: None)
    partial = tmp_path / ".steps.partial"
    assert not (tmp_path / "steps").exists() and partial.is_dir()
    assert json.loads((partial / "session.json").read_text())["recording"]["complete"] is False
    assert len(read_power_log(partial / "power_log.csv")) == 14
    assert driver.on is False and driver.power == 0.0


@pytest.mark.parametrize("runner_ignores_sigint", [False, True])  # True: started in the background (nohup … &)
def test_the_camera_hook_brackets_the_recording(tmp_path: Path, runner_ignores_sigint: bool) -> None:
    import signal

    from pipeline.runner.record import CameraHook

    marker = tmp_path / "camera.txt"
    script = f"import pathlib, time; pathlib.Path({str(marker)!r}).write_text('on'); time.sleep(60)"
    start = f'{sys.executable} -c "{script}"'
    camera = CameraHook(start, None, grace_s=5.0)
    before = signal.signal(signal.SIGINT, signal.SIG_IGN if runner_ignores_sigint else signal.getsignal(signal.SIGINT))
    try:  # a camera inherits what its parent ignores; the hook gives it SIGINT back, so it still finishes its file
        folder = record_session(_session([1.0], [1.0]), SimDriver("nylon"), tmp_path, META, 3.0, camera=camera,
                                lead_s=0.5, echo=lambda s: None)
    finally:
        signal.signal(signal.SIGINT, before)
    meta = json.loads((folder / "session.json").read_text())["recording"]
    assert meta["camera"] == "sent SIGINT" and meta["camera_started_at_log_s"] == 0.0
    assert meta["camera_stopped_at_log_s"] >= 1.5 and camera.process is not None and camera.process.poll() is not None


def test_the_record_command_refuses_unbounded_or_too_strong_protocols(tmp_path: Path, capsys) -> None:
    base = ["record", "--protocol", "fig1b", "--material", "nylon", "--load-g", "50", "--out", str(tmp_path)]
    assert main(base) == 2 and "needs a power bound" in capsys.readouterr().err
    assert main(base + ["--max-power-w", "4"]) == 2
    assert "fig1b_cycle: reaches 6 W, above the power bound 4 W" in capsys.readouterr().err
    assert main(base + ["--max-power-w", "6", "--max-hold-s", "600"]) == 2
    assert "more than --max-hold-s 600 s" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # nothing was written


def test_the_record_command_writes_every_session_from_the_bundle_script(tmp_path: Path) -> None:
    protocol = tmp_path / "short.csv"
    protocol.write_text("power_w,hold_s\n0.0,1\n1.5,2\n")
    done = subprocess.run([sys.executable, str(REPO / "pipeline" / "deploy" / "runner.py"), "record", "--protocol",
                           "csv", "--protocol-csv", str(protocol), "--material", "nylon", "--load-g", "50",
                           "--max-power-w", "2", "--driver", "sim", "--out", str(tmp_path / "rec")],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "fill in" in done.stdout and "video, fps, calibration, marker_roi_px" in done.stdout
    assert len(read_power_log(tmp_path / "rec" / "nylon" / "short" / "power_log.csv")) == 31


def test_a_dry_run_recording_says_it_measured_nothing(tmp_path: Path) -> None:
    log = PowerLog(tmp_path / "r.csv", tmp_path / "p.csv", DryRunDriver(echo=lambda s: None).now)
    log("measure", power_set_w=1.0)  # a driver with no read-back: no row
    log.close()
    assert log.samples == 0 and (tmp_path / "p.csv").read_text().startswith("t_s,set_power_w")


# ------------------------------------------------------------------------------------------------ evaluation plan

def _plan() -> dict:
    targets = [{"name": f"t{k}", "kind": "validation", "seed": 11, "p_before_w": 0.5 * k, "p_from_w": 1.0,
                "df_mm": 2.0, "duration_s": 20.0 + 5 * k, "times_s": [0.0, 10.0, 20.0], "desired_mm": [1.0, 1.5, 2.0],
                "powers_w": {"ensemble": 2.0 + k, "static": 2.5 + k, "branch": 9.0}} for k in range(2)]
    return {"plan_version": 1, "registered_model": "controller-nylon", "registered_version": "3",
            "controllers": ["ensemble", "static", "branch"], "runs": 5, "precondition_s": 10.0, "targets": targets}


def test_an_evaluation_plan_becomes_interleaved_paired_runs() -> None:
    from pipeline.runner.evaluation_plan import build_protocol

    protocol = build_protocol(_plan(), controllers=["ensemble", "static"], repeats=2, rest_s=5.0, seed=1,
                              max_power_w=4.0)
    windows = protocol.windows
    assert len(windows) == 2 * 2 * 2  # repeats × targets × controllers
    for repeat in range(2):  # every repeat visits every target with every controller
        mine = [(w["target"], w["controller"]) for w in windows if w["repeat"] == repeat]
        assert sorted(mine) == [("t0", "ensemble"), ("t0", "static"), ("t1", "ensemble"), ("t1", "static")]
    sched = protocol.schedule
    for w in windows:
        target = protocol.targets[w["target"]]
        assert w["move_start_s"] - w["rest_end_s"] == pytest.approx(10.0 + target["duration_s"])
        assert sched.at(np.array([w["rest_end_s"] - 0.1]))[0] == 0.0  # the rest before the run
        assert sched.at(np.array([w["move_start_s"] - 0.1]))[0] == target["p_from_w"]
        assert sched.at(np.array([w["move_start_s"] + 0.1]))[0] == w["power_w"] == min(
            _plan()["targets"][int(w["target"][1])]["powers_w"][w["controller"]], 4.0)  # bounded
    assert sched.total_s == pytest.approx(8 * 5.0 + 4 * (10 + 20) + 4 * (10 + 25) + 4 * 20 + 4 * 25 + 5.0)
    for w in windows:  # every window names its holds, so the scoring reads where the commands really went out
        assert sched.starts_s[w["move_hold"]] == pytest.approx(w["move_start_s"])
        assert sched.starts_s[w["start_hold"]] == pytest.approx(w["rest_end_s"])
        assert sched.levels[w["rest_hold"]] == 0.0
    described = protocol.describe()
    assert described["registered_version"] == "3" and described["name"] == "evaluation" and described["runs"] == 2
    assert build_protocol(_plan()).rest_s == 5 * 25.0  # by default five of the longest moves
    with pytest.raises(RunnerError, match="a rest of at least 5 s"):
        build_protocol(_plan(), rest_s=0.5)
    with pytest.raises(RunnerError, match=r"controllers \['oracle'\] are not in the plan"):
        build_protocol(_plan(), controllers=["ensemble", "oracle"])


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 6])
def test_a_williams_design_balances_which_controller_follows_which(n: int) -> None:
    from collections import Counter

    from pipeline.runner.evaluation_plan import williams_orders

    rows = williams_orders(n)
    assert len(rows) == (2 * n if n % 2 else n) and all(sorted(r) == list(range(n)) for r in rows)
    follows = Counter((r[i], r[i + 1]) for r in rows for i in range(n - 1))
    assert len(follows) == n * (n - 1) and len(set(follows.values())) <= 1  # every ordered pair, equally often


def test_the_runs_take_the_williams_orders_in_turn() -> None:
    from collections import Counter

    from pipeline.runner.evaluation_plan import build_protocol

    plan = _plan()
    plan["targets"] = [dict(plan["targets"][0], name=f"t{k}") for k in range(3)]
    protocol = build_protocol(plan, repeats=2, rest_s=5.0, seed=3)  # 3 controllers: 6 orders, 3 targets × 2 repeats
    blocks = [[w["controller"] for w in protocol.windows[k:k + 3]] for k in range(0, len(protocol.windows), 3)]
    assert len({tuple(b) for b in blocks}) == 6  # every order of the design once
    follows = Counter((b[i], b[i + 1]) for b in blocks for i in range(2))
    assert set(follows.values()) == {2} and len(follows) == 6


def test_a_short_evaluation_draws_its_targets_from_every_kind_and_refuses_nan_powers(tmp_path: Path) -> None:
    from pipeline.runner.evaluation_plan import load_plan, pick_targets

    plan = _plan()
    plan["targets"] += [{**plan["targets"][0], "name": f"off{k}", "kind": "off-grid"} for k in range(3)]
    picked = pick_targets(plan, 2, seed=0)
    assert sorted(t["kind"] for t in picked) == ["off-grid", "validation"]
    plan["targets"][0]["powers_w"]["static"] = float("nan")
    path = tmp_path / "plan.json"
    path.write_text(json.dumps(plan))
    with pytest.raises(RunnerError, match="not a finite, non-negative number"):
        load_plan(path)
    with pytest.raises(RunnerError, match="power nan is not a number"):
        execute([Hold(1, float("nan"), 1.0)], DryRunDriver(echo=lambda s: None), RunLog(None, lambda: 0.0), 4.0)


def test_the_sim_driver_plays_a_bench_with_overrides_and_refuses_unknown_ones(tmp_path: Path, capsys) -> None:
    from pipeline.runner.cli import parse_overrides

    assert parse_overrides(["variability.ambient_drift_k=0", " strain.load_g = 50"]) == {
        "variability.ambient_drift_k": 0.0, "strain.load_g": 50.0}
    for bad in ("variability.ambient_drift_k", "=1", "strain.load_g=heavy"):
        with pytest.raises(RunnerError, match="expected KEY=NUMBER"):
            parse_overrides([bad])
    quiet = SimDriver("nylon", overrides={"variability.ambient_drift_k": 0.0, "strain.load_g": 50.0})
    assert quiet.actuator.variability.ambient_drift_k == 0.0 and quiet.actuator.strain.load_g == 50.0
    assert SimDriver("nylon").actuator.variability.ambient_drift_k > 0  # the default specimen is untouched
    with pytest.raises(RunnerError, match="sim driver:.*no_such"):
        SimDriver("nylon", overrides={"strain.no_such": 1.0})
    assert main(["record", "--protocol", "fig1b", "--material", "nylon", "--load-g", "50", "--driver", "sim",
                 "--max-power-w", "6", "--sim-override", "strain.no_such=1", "--out", str(tmp_path)]) == 2
    assert "sim driver:" in capsys.readouterr().err and not any(tmp_path.iterdir())
