#!/usr/bin/env python3
"""Drive a thermal artificial muscle open-loop, without a position sensor, from its deployed ensemble controller.

Give it target displacements with hold times; it plans every transition with the τ-model (the feasible
exponential trajectory from where the actuator is to where it should go), asks the 20-member ensemble for the
constant power that produces it (mean and spread), prints the plan, and executes it on a driver:

    python runner.py --targets 3.0:30,1.2:40 --driver dry-run
    python runner.py --csv moves.csv --driver sim                       # the project's simulated bench
    python runner.py --csv moves.csv --driver visa --resource ASRL/dev/ttyUSB0::INSTR --profile profiles/generic-cv.yaml

Safety, on every path: powers are clamped to [0, P_max]; targets outside the training envelope are refused
(``--allow-extrapolation`` overrides); plans where the members disagree by more than ``--max-std-w`` are refused
(``--force`` overrides); the output is switched off on normal exit, on any exception, on Ctrl-C and on SIGTERM;
a watchdog stops the run and switches off when the instrument stops answering. Setpoints are validated before
anything is sent. Every command and measurement goes to a timestamped CSV log.

Depends on numpy only; the ``visa`` driver also needs PyVISA (and PyYAML for ``.yaml`` profiles; ``.json``
profiles need nothing), and the ``sim`` driver needs the project installed. This file is copied verbatim into
every deployed bundle, beside ``numpy_ensemble.py``, ``ensemble.npz``, ``tau_model.json`` and ``bundle.json``.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import datetime as _dt
import hashlib
import importlib.util
import json
import math
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
MANIFEST = "bundle.json"  # names the bundle's model files (``files``) and their SHA-256


def _load_numpy_ensemble() -> Any:
    """The bundle's own copy of the numpy model code; inside the repository, the package's."""
    local = HERE / "numpy_ensemble.py"
    if local.is_file():
        spec = importlib.util.spec_from_file_location("bundle_numpy_ensemble", local)
        if spec is None or spec.loader is None:
            raise ImportError(f"{local}: not a loadable Python module")
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module
        spec.loader.exec_module(module)
        return module
    from pipeline.model import numpy_ensemble

    return numpy_ensemble


_ne = _load_numpy_ensemble()


class RunnerError(Exception):
    """An input or a plan the runner refuses; nothing has been sent to the instrument."""


class WatchdogTripped(RuntimeError):
    """The instrument stopped answering; the run was stopped and the output switched off."""


class Terminated(BaseException):
    """SIGTERM: unwinds like Ctrl-C, through every ``finally``."""


# ----------------------------------------------------------------------------------------------- bundle

@dataclass
class Bundle:
    folder: Path
    manifest: dict
    ensemble: Any
    tau: dict
    envelope: dict

    @classmethod
    def load(cls, folder: str | Path = HERE, verify: bool = True) -> Bundle:
        """Load a deployed bundle; with ``verify``, every file's SHA-256 must match the manifest."""
        folder = Path(folder)
        if not (folder / MANIFEST).is_file():
            raise RunnerError(f"{folder} is not a deployed bundle: missing {MANIFEST}")
        manifest = json.loads((folder / MANIFEST).read_text())
        if manifest.get("deployable") is False:
            raise RunnerError(f"{folder} holds no controller: deploy refused it ({manifest.get('refused')})")
        files = manifest.get("files") or {}
        if not {"ensemble", "tau_model", "envelope"} <= set(files):
            raise RunnerError(f"{folder / MANIFEST} names no model files (a bundle from an older deploy stage: "
                              "deploy again)")
        missing = [n for n in files.values() if not (folder / n).is_file()]
        if missing:
            raise RunnerError(f"{folder} is not a deployed bundle: missing {missing}")
        if verify:
            for name, digest in manifest.get("sha256", {}).items():
                if not (folder / name).is_file() or _sha256(folder / name) != digest:
                    raise RunnerError(f"{folder / name} does not match {MANIFEST} (modified, missing or corrupt)")
        return cls(folder, manifest, _ne.NumpyEnsemble.load(folder / files["ensemble"]),
                   json.loads((folder / files["tau_model"]).read_text()),
                   json.loads((folder / files["envelope"]).read_text()))

    @property
    def max_power_w(self) -> float:
        return float(self.manifest["max_power_w"])

    @property
    def points(self) -> int:
        return int(self.envelope["points"])

    def within_envelope(self, displacement_mm: float) -> bool:
        """Whether a displacement lies in the trained range, widened by the manifest's ``envelope_margin`` (a share
        of the stroke): what the planner accepts as a start or a target."""
        lo, hi = self.envelope["displacement_mm"]
        margin = self.manifest.get("envelope_margin", 0.02) * (hi - lo)
        return lo - margin <= displacement_mm <= hi + margin


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# ----------------------------------------------------------------------------------------------- setpoints

@dataclass(frozen=True)
class Setpoint:
    displacement_mm: float
    hold_s: float


def _setpoint(displacement: str, hold: str, where: str) -> Setpoint:
    values = []
    for name, text in (("displacement", displacement), ("hold time", hold)):
        try:
            value = float(text)
        except (TypeError, ValueError):
            raise RunnerError(f"{where}: {name} {text!r} is not a number") from None
        if not math.isfinite(value):
            raise RunnerError(f"{where}: {name} {text!r} is not finite")
        values.append(value)
    if values[1] <= 0:
        raise RunnerError(f"{where}: hold time must be positive, got {values[1]:g} s")
    return Setpoint(values[0], values[1])


def parse_targets(text: str) -> list[Setpoint]:
    """``"3.0:30,1.2:40"`` → setpoints (displacement mm : hold s)."""
    items = [item.strip() for item in text.split(",") if item.strip()]
    if not items:
        raise RunnerError("--targets is empty (expected e.g. 3.0:30,1.2:40)")
    out = []
    for k, item in enumerate(items, 1):
        parts = item.split(":")
        if len(parts) != 2:
            raise RunnerError(f"target {k}: {item!r} is not displacement_mm:hold_s")
        out.append(_setpoint(parts[0], parts[1], f"target {k}"))
    return out


def read_targets_csv(path: str | Path) -> list[Setpoint]:
    """A CSV with the columns ``displacement_mm`` and ``hold_s`` (one row per move)."""
    path = Path(path)
    if not path.is_file():
        raise RunnerError(f"{path}: no such file")
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        columns = [c.strip() for c in reader.fieldnames or []]
        if not {"displacement_mm", "hold_s"} <= set(columns):
            raise RunnerError(f"{path}: needs the columns displacement_mm and hold_s, found {columns}")
        rows = [{k.strip(): v for k, v in row.items() if k} for row in reader]
    if not rows:
        raise RunnerError(f"{path}: no setpoints")
    return [_setpoint(r["displacement_mm"], r["hold_s"], f"{path} line {i}") for i, r in enumerate(rows, 2)]


# ----------------------------------------------------------------------------------------------- planning

@dataclass(frozen=True)
class Resistance:
    """The element's resistance as the supply read it: just before this command, before the previous one, and at
    rest (the session's first reading), in Ω."""

    start_ohm: float
    previous_ohm: float
    rest_ohm: float


@dataclass(frozen=True)
class MoveRequest:
    """What a controller is asked for one move: where the actuator is (as measured or planned), where it should go,
    over which trajectory, the power history the runner has applied before it (oldest first, from rest) and, when it
    has been measured, the element's resistance just before the command."""

    index: int
    di_mm: float
    df_mm: float
    move_s: float  # the trajectory's span: the hold, at most the longest trained move
    hold_s: float
    previous: str  # the previous move's direction: heating, cooling or rest
    trajectory: np.ndarray = field(repr=False)  # (points, 2) time, displacement
    history: tuple[tuple[float, float], ...] = ()  # (power W, seconds)
    tau_s: float = math.nan  # the planned trajectory's shape (the τ-model's)
    delay_s: float = math.nan
    resistance: Resistance | None = None

    @property
    def direction(self) -> str:
        return "heating" if self.df_mm > self.di_mm else "cooling"


class EnsemblePower:
    """The deployed ensemble as a power model: the members' mean power for the planned move, and their std.

    It builds exactly the inputs the controller was trained on (the envelope's ``inputs``) with the function the
    dataset uses (``move_inputs``). Where the resistance has not been measured (planning ahead, a dry run) it plans
    with the training data's typical one; the executor asks again with the measured value before each move.
    """

    name = "ensemble"

    def __init__(self, ensemble: Any, envelope: dict | None = None) -> None:
        env = envelope or {}
        self.ensemble = ensemble
        self.inputs = list(env.get("inputs", ["paper"]))
        self.depth = int(env.get("history_moves", 0))
        typical = env.get("resistance", {})
        rise, change = float(typical.get("rise_median", 0.0)), float(typical.get("change_median", 0.0))
        self.typical = Resistance(1.0 + rise, 1.0 + rise - change, 1.0)

    @property
    def needs_resistance(self) -> bool:
        return "resistance" in self.inputs

    def features(self, request: MoveRequest) -> np.ndarray:
        powers, seconds = _ne.recent_holds(request.history, self.depth)
        r = request.resistance or self.typical
        move = {"di_mm": request.di_mm, "df_mm": request.df_mm, "tau_s": request.tau_s, "delay_s": request.delay_s,
                "duration_s": request.move_s, "history_w": [powers], "history_s": [seconds],
                "r_start_ohm": r.start_ohm, "r_prev_start_ohm": r.previous_ohm, "r_rest_ohm": r.rest_ohm}
        return _ne.move_inputs(self.inputs, move, request.trajectory[None])

    def power(self, request: MoveRequest) -> tuple[float, float]:
        mean, std = self.ensemble.predict(self.features(request))
        return float(mean[0]), float(std[0])


@dataclass
class Step:
    index: int
    di_mm: float
    df_mm: float
    hold_s: float
    move_s: float
    previous: str
    tau_s: float
    delay_s: float
    power_mean_w: float
    power_std_w: float
    power_w: float  # what is sent: the mean, clamped to [0, P_max]
    trajectory: np.ndarray = field(repr=False)
    notes: list[str] = field(default_factory=list)
    refusals: list[str] = field(default_factory=list)  # why this move would not be run (strict plans raise)
    request: MoveRequest | None = field(default=None, repr=False)  # what the controller was asked (re-asked with
    #   the measured resistance just before the move, when the controller takes it)

    @property
    def direction(self) -> str:
        return "heating" if self.df_mm > self.di_mm else "cooling"

    @property
    def clamped(self) -> bool:
        return self.power_w != self.power_mean_w


def make_plan(bundle: Bundle, setpoints: list[Setpoint], start_mm: float | None = None,
              max_std_w: float | None = None, allow_extrapolation: bool = False, force: bool = False,
              power_model: Any = None, history: tuple[tuple[float, float], ...] = (),
              previous: str = "rest", strict: bool = True, resistance: Resistance | None = None) -> list[Step]:
    """Plan every transition with the τ-model and ask ``power_model`` (default: the bundle's ensemble) for each
    move's constant power; refuse (with every reason at once) what the controller was not trained for.

    ``history`` is the power applied before the first move (oldest first, from rest), extended by every planned move,
    for controllers that replay it; ``resistance`` is what the supply read before the first move (later moves are
    planned with the controller's typical value, and re-asked at execution). With ``strict=False`` nothing is
    raised: each step lists its ``refusals``.
    """
    env = bundle.envelope
    model = power_model if power_model is not None else EnsemblePower(bundle.ensemble, env)
    lo, hi = env["displacement_mm"]
    dwell_lo, dwell_hi = env["duration_s"]
    max_std = bundle.manifest["max_std_w"] if max_std_w is None else max_std_w
    current = float(lo if start_mm is None else start_mm)
    applied = list(history)
    problems: list[str] = []
    steps: list[Step] = []
    for k, sp in enumerate(setpoints, 1):
        notes: list[str] = []
        refusals: list[str] = []
        for label, value in (("start", current), ("target", sp.displacement_mm)):
            if not bundle.within_envelope(value):
                msg = f"move {k}: {label} {value:.3f} mm is outside the trained range {lo:.2f}–{hi:.2f} mm"
                (notes if allow_extrapolation else refusals).append(msg)
        if sp.hold_s < dwell_lo - 1e-6:
            msg = f"move {k}: hold {sp.hold_s:g} s is shorter than the shortest trained move ({dwell_lo:g} s)"
            (notes if allow_extrapolation else refusals).append(msg)
        # the trajectory spans at most the longest trained move; a longer hold keeps the same (steady) power
        move_s = float(min(sp.hold_s, dwell_hi))
        tau, delay = (float(v[0]) for v in _ne.tau_predict(bundle.tau, current, sp.displacement_mm, previous))
        trajectory = _ne.plan(current, sp.displacement_mm, move_s, bundle.points, tau, delay)
        request = MoveRequest(k, current, sp.displacement_mm, move_s, sp.hold_s, previous, trajectory, tuple(applied),
                              tau, delay, resistance if k == 1 else None)
        mean, std = model.power(request)
        power = min(max(mean, 0.0), bundle.max_power_w)
        if power != mean:
            notes.append(f"move {k}: {getattr(model, 'name', 'the controller')} asks {mean:.3f} W, clamped to "
                         f"{power:.3f} W")
        if std > max_std:
            msg = f"move {k}: ensemble std {std:.3f} W exceeds --max-std-w {max_std:.3f} W (members disagree)"
            (notes if force else refusals).append(msg)
        problems += refusals
        steps.append(Step(k, current, sp.displacement_mm, sp.hold_s, move_s, previous, tau, delay, mean, std, power,
                          trajectory, notes, refusals, request))
        # a refused move sends nothing: the power before it stays on (what a non-strict caller runs)
        held = applied[-1][0] if applied else 0.0
        applied.append((held if refusals else power, sp.hold_s))
        previous = "heating" if sp.displacement_mm > current else "cooling"
        current = sp.displacement_mm
    if problems and strict:
        raise RunnerError("plan refused, nothing was sent:\n  " + "\n  ".join(problems))
    return steps


def format_plan(bundle: Bundle, steps: list[Step]) -> str:
    m = bundle.manifest
    lines = [f"controller {m['registered_model']} v{m['registered_version']} ({m['material']}), "
             f"P_max {bundle.max_power_w:g} W"]
    if m.get("forced"):
        lines.append(f"WARNING: deployed without passing its evaluation gate ({m.get('gate') or 'reason unknown'})")
    lines.append(f"{'move':>4} {'from mm':>8} {'to mm':>8} {'hold s':>7} {'τ s':>6} {'delay s':>7} {'power W':>8} "
                 f"{'± std W':>8}")
    for s in steps:
        lines.append(f"{s.index:>4} {s.di_mm:>8.3f} {s.df_mm:>8.3f} {s.hold_s:>7.1f} {s.tau_s:>6.2f} "
                     f"{s.delay_s:>7.2f} {s.power_w:>8.3f} {s.power_std_w:>8.3f}")
        lines.extend(f"     note: {n}" for n in s.notes)
    lines.append(f"total {sum(s.hold_s for s in steps):.1f} s")
    inputs = bundle.envelope.get("inputs", ["paper"])
    lines.append(f"inputs: {', '.join(inputs)}")
    if "resistance" in inputs:
        lines.append("before every move the runner reads the element's resistance (V/I; a low-power probe when the "
                     "output carries too little current) and asks the ensemble again; the powers above assume the "
                     "training data's typical resistance")
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------- log

class RunLog:
    """Every command and measurement, one CSV row each, flushed as it happens (a crash keeps the record)."""

    COLUMNS = ("t_s", "utc", "event", "step", "detail", "power_set_w", "voltage_v", "current_a", "power_w",
               "displacement_mm")

    def __init__(self, path: str | Path | None, clock: Callable[[], float]) -> None:
        self.clock, self.t0 = clock, clock()
        self.rows: list[dict] = []
        self._fh = None
        if path is not None:
            self.path = Path(path)
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = self.path.open("w", newline="")
            self._writer = csv.DictWriter(self._fh, self.COLUMNS)
            self._writer.writeheader()

    def __call__(self, event: str, detail: str = "", /, **values: Any) -> None:
        row = {"t_s": round(self.clock() - self.t0, 4), "utc": _dt.datetime.now(_dt.UTC).isoformat(),
               "event": event, "detail": detail, **values}
        self.rows.append(row)
        if self._fh:
            self._writer.writerow(row)
            self._fh.flush()

    def close(self) -> None:
        if self._fh:
            self._fh.close()
            self._fh = None


# ----------------------------------------------------------------------------------------------- drivers

class Driver:
    """What the executor needs from a power stage. ``wait`` lets simulated drivers run in virtual time."""

    name = "driver"
    log: RunLog
    clock: Callable[[], float] = staticmethod(time.monotonic)
    sleep: Callable[[float], None] = staticmethod(time.sleep)

    def open(self, log: RunLog) -> None:
        self.log = log

    def set_power(self, watts: float) -> None:
        raise NotImplementedError

    def output(self, on: bool) -> None:
        raise NotImplementedError

    def measure(self) -> dict[str, float]:
        return {}

    def read_resistance(self) -> float | None:
        """The element's resistance now (Ω), probing at low power if the output carries too little current to
        tell; None where the driver cannot measure (a dry run)."""
        return None

    def regulate(self) -> None:
        """Called after every measurement (a software constant-power loop re-aims here)."""

    def wait(self, seconds: float) -> None:
        self.sleep(max(seconds, 0.0))

    def now(self) -> float:
        return self.clock()

    def close(self) -> None:
        pass


class DryRunDriver(Driver):
    """Prints the schedule it would send; talks to nothing, waits for nothing."""

    name = "dry-run"

    def __init__(self, echo: Callable[[str], None] = print) -> None:
        self.echo, self.t = echo, 0.0

    def set_power(self, watts: float) -> None:
        self.log("command", f"set power {watts:.4f} W", power_set_w=watts)
        self.echo(f"t={self.t:8.1f} s  set power {watts:.3f} W")

    def output(self, on: bool) -> None:
        self.log("command", f"output {'on' if on else 'off'}")
        self.echo(f"t={self.t:8.1f} s  output {'on' if on else 'off'}")

    def wait(self, seconds: float) -> None:
        self.t += max(seconds, 0.0)

    def now(self) -> float:
        return self.t


class SimDriver(Driver):
    """The project's simulated bench behind the same calls, in virtual time; it also reports the true displacement
    (which a real rig does not have), so a user can see what the open-loop plan achieves."""

    name = "sim"

    def __init__(self, material: str, seed: int = 0, dt_s: float = 1 / 30) -> None:
        try:
            from pipeline.bench import build_bench
        except ImportError:
            raise RunnerError("the sim driver needs the project installed (pip install -e . in the repository)") \
                from None
        self.actuator, _ = build_bench(material, {}, {})
        self.state = None  # at rest; the bench knows each material's rest state
        self.rng, self.dt, self.t, self.power, self.on = np.random.default_rng(seed), dt_s, 0.0, 0.0, False
        self.rest_mm: float | None = None
        self.last: dict[str, float] = {"voltage_v": 0.0, "current_a": 0.0, "power_w": 0.0}

    def set_power(self, watts: float) -> None:
        self.power = watts
        self.log("command", f"set power {watts:.4f} W", power_set_w=watts)

    def output(self, on: bool) -> None:
        self.on = on
        self.log("command", f"output {'on' if on else 'off'}")

    def wait(self, seconds: float) -> None:
        from pipeline.bench.protocols import Schedule
        from pipeline.bench.simulate import simulate

        steps = int(round(seconds / self.dt))
        if steps <= 0:
            return
        run = simulate(self.actuator, Schedule(np.array([self.power if self.on else 0.0]),
                                               np.array([steps * self.dt])), self.dt, self.rng, state=self.state)
        self.state = run.final_state
        if self.rest_mm is None:
            self.rest_mm = float(run.displacement_mm[0])
        self.last = {"voltage_v": float(run.voltage_v[-1]), "current_a": float(run.current_a[-1]),
                     "power_w": float(run.power_w[-1]),
                     "displacement_mm": float(run.displacement_mm[-1] - self.rest_mm)}
        self.t += steps * self.dt

    def measure(self) -> dict[str, float]:
        return dict(self.last)

    def read_resistance(self) -> float | None:
        """V/I of the bench's supply (its sense current keeps it readable at 0 W); one frame is simulated first when
        nothing has run yet."""
        if not self.last.get("current_a"):
            self.wait(self.dt)
        v, i = self.last.get("voltage_v", 0.0), self.last.get("current_a", 0.0)
        return v / i if i > 0 else None

    def now(self) -> float:
        return self.t


class VisaDriver(Driver):
    """A SCPI power supply through PyVISA; the commands come from a YAML/JSON profile.

    A supply with a constant-power mode gets ``set_power`` directly. Otherwise the driver holds constant power in
    software: it runs the supply in constant-voltage mode and, every ``--period-s``, sets V = sqrt(P·R) with R =
    V/I from the last measurement. Its limits: power settles within one period after a change in resistance (the
    muscle's thermal time constant is ~10 s, so a 0.1 s period tracks it to well under 1 %); at very low power the
    current read-back resolution limits how well R is known, so below ``min_current_a`` the last good R is kept;
    the very first R comes from a small probe voltage (``software_cp.probe_voltage_v``).
    """

    name = "visa"

    def __init__(self, resource: str, profile: dict, visa_library: str = "", watchdog_s: float = 2.0,
                 opener: Callable[..., Any] | None = None, clock: Callable[[], float] | None = None,
                 sleep: Callable[[float], None] | None = None) -> None:
        if clock is not None:
            self.clock = clock
        if sleep is not None:
            self.sleep = sleep
        self.resource_name, self.profile, self.visa_library = resource, profile, visa_library
        self.watchdog_s, self.opener = watchdog_s, opener
        self.commands = profile["commands"]
        self.software_cp = not self.commands.get("set_power")
        limits = profile.get("limits", {})
        self.max_v, self.max_i = float(limits.get("voltage_v", 30.0)), float(limits.get("current_a", 3.0))
        cp = profile.get("software_cp", {})
        self.probe_v = float(cp.get("probe_voltage_v", 0.2))
        self.probe_w = float(cp.get("probe_power_w", 0.005))
        self.probe_s = float(cp.get("probe_s", 0.05))
        self.min_current = float(cp.get("min_current_a", 0.005))
        self.resistance: float | None = None
        self.target_w = 0.0
        self.last_ok = self.clock()

    def open(self, log: RunLog) -> None:
        super().open(log)
        if self.opener is not None:
            self.inst = self.opener(self.resource_name)
        else:
            try:
                import pyvisa
            except ImportError:
                raise RunnerError("the visa driver needs PyVISA: pip install pyvisa (and pyvisa-py for a "
                                  "pure-Python backend)") from None
            self.rm = pyvisa.ResourceManager(self.visa_library)
            self.inst = self.rm.open_resource(self.resource_name)
        term = self.profile.get("termination", {})
        if "read" in term:
            self.inst.read_termination = term["read"]
        if "write" in term:
            self.inst.write_termination = term["write"]
        self.inst.timeout = int(self.profile.get("timeout_ms", 500))
        self.last_ok = self.clock()
        if self.commands.get("identify"):
            log("identify", self._query(self.commands["identify"]))
        if self.commands.get("set_current") and self.software_cp:
            self._write(self.commands["set_current"].format(amps=self.max_i))

    def _guard(self, fn: Callable[[], Any], what: str) -> Any:
        """One instrument call; failures are retried until the watchdog's time without an answer runs out."""
        while True:
            try:
                value = fn()
                self.last_ok = self.clock()
                return value
            except Exception as exc:
                silent = self.clock() - self.last_ok
                self.log("error", f"{what}: {type(exc).__name__}: {exc}")
                if silent >= self.watchdog_s:
                    raise WatchdogTripped(f"instrument {self.resource_name} has not answered for {silent:.1f} s "
                                          f"(last: {what})") from exc
                self.sleep(min(0.05, self.watchdog_s / 10))  # a dead link can fail instantly: do not spin

    def _write(self, command: str) -> None:
        self.log("write", command)
        self._guard(lambda: self.inst.write(command), command)

    def _query(self, command: str) -> str:
        answer = str(self._guard(lambda: self.inst.query(command), command)).strip()
        self.log("query", f"{command} -> {answer}")
        return answer

    def _read_float(self, command: str) -> float:
        text = self._query(command)
        try:
            return float(text)
        except ValueError:
            raise WatchdogTripped(f"instrument answered {command!r} with {text!r}, not a number") from None

    def set_power(self, watts: float) -> None:
        self.target_w = watts
        if not self.software_cp:
            self._write(self.commands["set_power"].format(watts=watts))
            return
        if self.resistance is None and watts > 0:
            self._write(self.commands["set_voltage"].format(volts=self.probe_v))
            self.measure()
        self._apply_software_cp()

    def _apply_software_cp(self) -> None:
        if self.target_w <= 0 or not self.resistance:
            volts = 0.0
        else:
            volts = min(math.sqrt(self.target_w * self.resistance), self.max_v, self.max_i * self.resistance)
        self._write(self.commands["set_voltage"].format(volts=volts))

    def output(self, on: bool) -> None:
        self._write(self.commands["output_on" if on else "output_off"])

    def measure(self) -> dict[str, float]:
        v = self._read_float(self.commands["measure_voltage"])
        i = self._read_float(self.commands["measure_current"])
        if i > self.min_current:
            self.resistance = v / i
        return {"voltage_v": v, "current_a": i, "power_w": v * i}

    def read_resistance(self) -> float | None:
        """V/I now; when the output carries less than ``min_current_a`` (off, or at 0 W), a probe: the probe voltage
        (or, on a constant-power supply, ``software_cp.probe_power_w``) for ``software_cp.probe_s``, read, and the
        previous setting restored. The probe dissipates milliwatts: it does not move the muscle."""
        values = self.measure()
        if values["current_a"] > self.min_current:
            return values["voltage_v"] / values["current_a"]
        if self.software_cp:
            self._write(self.commands["set_voltage"].format(volts=self.probe_v))
        else:
            self._write(self.commands["set_power"].format(watts=self.probe_w))
        self.sleep(self.probe_s)
        values = self.measure()
        if self.software_cp:
            self._apply_software_cp()
        else:
            self._write(self.commands["set_power"].format(watts=self.target_w))
        if values["current_a"] <= self.min_current:
            self.log("error", f"resistance probe: {values['current_a']:.4g} A is below min_current_a")
            return None
        return values["voltage_v"] / values["current_a"]

    def regulate(self) -> None:
        """Software constant power: re-aim the voltage at the last measured resistance."""
        if self.software_cp:
            self._apply_software_cp()

    def close(self) -> None:
        for closer in (getattr(self, "inst", None), getattr(self, "rm", None)):
            try:
                if closer is not None:
                    closer.close()
            except Exception:
                pass


def load_profile(path: str | Path) -> dict:
    """A VISA profile: ``.json``, or ``.yaml``/``.yml`` (needs PyYAML)."""
    path = Path(path)
    if not path.is_file():
        raise RunnerError(f"VISA profile {path}: no such file")
    if path.suffix in (".yaml", ".yml"):
        try:
            import yaml
        except ImportError:
            raise RunnerError("YAML profiles need PyYAML (pip install pyyaml), or give a .json profile") from None
        profile = yaml.safe_load(path.read_text())
    else:
        profile = json.loads(path.read_text())
    commands = (profile or {}).get("commands", {})
    needed = ["output_on", "output_off", "measure_voltage", "measure_current"]
    needed += [] if commands.get("set_power") else ["set_voltage"]
    missing = [c for c in needed if not commands.get(c)]
    if missing:
        raise RunnerError(f"VISA profile {path}: commands {missing} missing (set_power, or set_voltage for the "
                          "software constant-power loop)")
    return profile


# ----------------------------------------------------------------------------------------------- execution

def execute(steps: list[Step], driver: Driver, log: RunLog, max_power_w: float, period_s: float = 0.1,
            controller: EnsemblePower | None = None, max_std_w: float = math.inf) -> None:
    """Apply every step's power for its hold time, measuring every ``period_s``; the output ends off, always.

    A ``controller`` that takes the resistance is asked again just before each move, with the resistance the driver
    reads then and the powers actually applied; a move it is then unsure of (std above ``max_std_w``) stops the run
    (:class:`RunnerError`, output off).
    """
    try:
        driver.open(log)
        driver.set_power(0.0)
        driver.output(True)
        readings: list[float] = []
        applied = list(steps[0].request.history) if steps and steps[0].request is not None else []
        for step in steps:
            if controller is not None and controller.needs_resistance and step.request is not None:
                reask(step, driver, controller, readings, tuple(applied), log, max_power_w, max_std_w)
            power = min(max(step.power_w, 0.0), max_power_w)  # the last line of defence, whatever the plan says
            log("step", f"move {step.index}: {step.di_mm:.3f} → {step.df_mm:.3f} mm", step=step.index,
                power_set_w=power)
            driver.set_power(power)
            applied.append((power, step.hold_s))
            end = driver.now() + step.hold_s
            while (left := end - driver.now()) > 1e-9:
                driver.wait(min(period_s, left))
                values = driver.measure()
                if values:
                    log("measure", step=step.index, power_set_w=power, **values)
                driver.regulate()
    finally:
        switch_off(driver, log)


def reask(step: Step, driver: Driver, controller: EnsemblePower, readings: list[float],
          applied: tuple[tuple[float, float], ...], log: RunLog, max_power_w: float, max_std_w: float) -> None:
    """Update ``step``'s power from the resistance read now (the first reading of the session is the rest one)."""
    assert step.request is not None
    r = driver.read_resistance()
    if r is None or not math.isfinite(r) or r <= 0:
        log("resistance", f"move {step.index}: not measured; the planned {step.power_w:.4f} W stands", step=step.index)
        return
    readings.append(r)
    rest, previous = readings[0], readings[-2] if len(readings) > 1 else r
    request = replace(step.request, resistance=Resistance(r, previous, rest), history=applied)
    mean, std = controller.power(request)
    log("resistance", f"move {step.index}: R {r:.5g} Ω (rest {rest:.5g} Ω): {mean:.4f} ± {std:.4f} W "
        f"(planned {step.power_w:.4f} W)", step=step.index)
    if std > max_std_w:
        raise RunnerError(f"move {step.index}: with the measured resistance the ensemble std is {std:.3f} W, above "
                          f"--max-std-w {max_std_w:.3f} W (members disagree); stopped, output off")
    step.request, step.power_mean_w, step.power_std_w = request, mean, std
    step.power_w = min(max(mean, 0.0), max_power_w)


def switch_off(driver: Driver, log: RunLog) -> None:
    """Power to zero and output off, each attempted even if the other fails; then close the instrument."""
    for action in (lambda: driver.set_power(0.0), lambda: driver.output(False)):
        try:
            action()
        except BaseException as exc:
            with contextlib.suppress(Exception):
                log("error", f"while switching off: {type(exc).__name__}: {exc}")
    log("off", "output off")
    driver.close()


def _on_sigterm(signum: int, frame: Any) -> None:
    raise Terminated()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--targets", help="displacement_mm:hold_s,… e.g. 3.0:30,1.2:40")
    what.add_argument("--csv", help="CSV with the columns displacement_mm,hold_s")
    p.add_argument("--driver", choices=("dry-run", "sim", "visa"), default="dry-run")
    p.add_argument("--bundle", default=str(HERE), help="deployed bundle folder (default: this script's folder)")
    p.add_argument("--start-mm", type=float, default=None,
                   help="where the actuator is now (default: the low end of the trained range, unpowered)")
    p.add_argument("--max-std-w", type=float, default=None, help="refuse moves whose ensemble std is larger")
    p.add_argument("--allow-extrapolation", action="store_true", help="plan moves outside the training envelope")
    p.add_argument("--force", action="store_true", help="run moves whose ensemble std exceeds the threshold")
    p.add_argument("--log", default=None, help="CSV log (default runner-log-<UTC time>.csv; 'none' disables)")
    p.add_argument("--period-s", type=float, default=0.1, help="measurement (and software CP loop) period")
    p.add_argument("--resource",
                   help="visa: resource string, e.g. TCPIP::192.168.1.5::INSTR or ASRL/dev/ttyUSB0::INSTR")
    p.add_argument("--profile", help="visa: SCPI profile (.yaml or .json), see profiles/")
    p.add_argument("--visa-library", default="", help="visa: PyVISA backend, e.g. @py (pyvisa-py) or @sim")
    p.add_argument("--watchdog-s", type=float, default=2.0, help="visa: stop after this long without an answer")
    p.add_argument("--seed", type=int, default=0, help="sim: noise seed")
    p.add_argument("--yes", action="store_true", help="visa: do not ask for confirmation before powering")
    return p


def make_driver(args: argparse.Namespace, bundle: Bundle) -> Driver:
    if args.driver == "dry-run":
        return DryRunDriver()
    if args.driver == "sim":
        return SimDriver(bundle.manifest["material"], seed=args.seed)
    if not args.resource or not args.profile:
        raise RunnerError("--driver visa needs --resource and --profile")
    return VisaDriver(args.resource, load_profile(args.profile), args.visa_library, args.watchdog_s)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.period_s <= 0 or args.watchdog_s <= 0:
            raise RunnerError("--period-s and --watchdog-s must be positive")
        setpoints = parse_targets(args.targets) if args.targets else read_targets_csv(args.csv)
        bundle = Bundle.load(args.bundle)
        steps = make_plan(bundle, setpoints, args.start_mm, args.max_std_w, args.allow_extrapolation, args.force)
        print(format_plan(bundle, steps))
        driver = make_driver(args, bundle)
    except RunnerError as exc:
        print(f"runner: {exc}", file=sys.stderr)
        return 2
    if args.driver == "visa" and not args.yes and input("power the actuator? [y/N] ").strip().lower() != "y":
        print("nothing was sent")
        return 1
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    log_path = None if (args.log or "").lower() == "none" else (args.log or f"runner-log-{stamp}.csv")
    log = RunLog(log_path, driver.now)
    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    # Ctrl-C must stop the run even when the shell started the runner with SIGINT ignored (a background job)
    previous_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        controller = EnsemblePower(bundle.ensemble, bundle.envelope)
        max_std = math.inf if args.force else (bundle.manifest["max_std_w"] if args.max_std_w is None
                                                else args.max_std_w)
        execute(steps, driver, log, bundle.max_power_w, args.period_s, controller, max_std)
        if isinstance(driver, SimDriver):
            print(f"sim: final displacement {driver.last.get('displacement_mm', float('nan')):.3f} mm "
                  f"(target {steps[-1].df_mm:.3f} mm)")
        return 0
    except WatchdogTripped as exc:
        print(f"runner: watchdog: {exc}; output switched off", file=sys.stderr)
        return 3
    except RunnerError as exc:
        print(f"runner: {exc}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, Terminated):
        print("runner: interrupted; output switched off", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)
        signal.signal(signal.SIGINT, previous_int)
        log.close()
        if log_path:
            print(f"log: {log_path}")


if __name__ == "__main__":
    sys.exit(main())
