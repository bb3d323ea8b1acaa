"""Drivers: what the executor talks to. A dry run, the simulated bench, and a VISA supply built from its class.

A driver adds time to a supply (``wait``, ``now``: simulated drivers run in virtual time) and opening/closing the
link; the power stage itself is an instrument class (:mod:`.instruments`).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import RunnerError
from .instruments import Supply, attempt_all, supply_from_profile
from .runlog import RunLog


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

    def shutdown(self) -> None:
        """Power to zero and output off, each attempted even if the other fails."""
        attempt_all(lambda: self.set_power(0.0), lambda: self.output(False))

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


#: relative std of the sim driver's V and I read-backs: the bench recorder's supply spec
#: (:class:`pipeline.bench.recorder.Instrument`, 0.05 %), so the runner reads R as training data was logged
READ_BACK_NOISE = 5e-4


@dataclass(frozen=True)
class SimSnapshot:
    """Everything a :class:`SimDriver` is at one instant: the bench's state, the clocks, the setting and the random
    streams. Only a simulator can be put back: the evaluation replays every controller from one snapshot (paired
    runs, :mod:`pipeline.control.virtual_rig`)."""

    state: Any
    t: float
    sim_t: float
    power: float
    on: bool
    rest_mm: float | None
    start_dose_j: float
    rng: Mapping[str, Any]
    read_rng: Mapping[str, Any]


class SimDriver(Driver):
    """The project's simulated bench behind the same calls, in virtual time; it also reports the true displacement
    (which a real rig does not have), so a user can see what the open-loop plan achieves."""

    name = "sim"

    def __init__(self, material: str, seed: int = 0, dt_s: float = 1 / 30, start_dose_j: float = 0.0,
                 overrides: dict[str, float] | None = None) -> None:
        try:
            from pipeline.bench import BenchError, build_bench
        except ImportError:
            raise RunnerError("the sim driver needs the project installed (pip install -e . in the repository)") \
                from None
        try:  # the default specimen, with a pipeline's bench overrides where its rig is to be played
            actuator, camera = build_bench(material, overrides or {}, {})
        except BenchError as exc:
            raise RunnerError(f"sim driver: {exc}") from None
        self._setup(actuator, camera, material, seed, dt_s, start_dose_j)

    @classmethod
    def on_bench(cls, actuator: Any, camera: Any, seed: int = 0, start_dose_j: float = 0.0) -> SimDriver:
        """A driver of a bench already built (an evaluation's specimen, with its overrides), at the camera's frame
        interval."""
        driver = cls.__new__(cls)
        driver._setup(actuator, camera, getattr(actuator, "name", "bench"), seed, 1.0 / camera.fps, start_dose_j)
        return driver

    def _setup(self, actuator: Any, camera: Any, material: str, seed: int, dt_s: float, start_dose_j: float) -> None:
        self.actuator, self.camera = actuator, camera
        self.material, self.seed = material, seed
        self.start_dose_j = start_dose_j  # the specimen's age: the energy it has dissipated before (0: fresh)
        self.state = None  # at rest; the bench knows each material's rest state
        self.rng, self.dt, self.t, self.power, self.on = np.random.default_rng(seed), dt_s, 0.0, 0.0, False
        self.sim_t = 0.0  # the physics' own clock, in whole frames (within a frame of ``t``)
        self.rest_mm: float | None = None
        self.now_mm = float("nan")  # the true displacement (absolute) at the last read-back
        self.last: dict[str, float] = {"voltage_v": 0.0, "current_a": 0.0, "power_w": 0.0}
        self._stale = True  # the read-back is made when it is asked for, under the setting then
        self._now_valid = False  # ``now_mm`` is of the present state (a setting does not move it: no time passes)
        self.history: list[tuple[np.ndarray, np.ndarray]] = []  # (t, true displacement) of every simulated frame
        self._read_rng = np.random.default_rng([seed, 1])  # the read-backs' own draws: the physics' stay as they were

    def set_power(self, watts: float) -> None:
        self.power = watts
        self.log("command", f"set power {watts:.4f} W", power_set_w=watts)
        self._stale = True

    def output(self, on: bool) -> None:
        self.on = on
        self.log("command", f"output {'on' if on else 'off'}")
        self._stale = True

    def _read_now(self) -> None:
        """The supply's read-back at this instant, under the present setting: one frame simulated from the present
        state and not kept (a run's last sample is a frame old: readings would fall a frame late on the log).
        Made only when a reading is asked for: no time passes between commands, so a reading is the same whenever
        it is taken before the next wait."""
        from pipeline.bench.simulate import simulate

        from .protocols import Schedule

        now = simulate(self.actuator, Schedule(np.array([self.power if self.on else 0.0]), np.array([self.dt])),
                       self.dt, self._read_rng, state=self.state, start_dose_j=self.start_dose_j)
        self.now_mm = float(now.displacement_mm[0])
        if self.rest_mm is None and self.state is not None:
            raise RunnerError("sim driver: the rest reading is missing (restored from a snapshot without one)")
        # the supply reads V and I back to its spec (the bench recorder's), each reading its own draw
        v, i = (float(x) * (1.0 + READ_BACK_NOISE * n) for x, n in zip((now.voltage_v[0], now.current_a[0]),
                                                                          self._read_rng.standard_normal(2)))
        moved = self.now_mm - self.rest_mm if self.rest_mm is not None else 0.0  # at rest before any wait
        self.last = {"voltage_v": v, "current_a": i, "power_w": v * i, "displacement_mm": moved}
        self._stale, self._now_valid = False, True

    def wait(self, seconds: float) -> None:
        from pipeline.bench.simulate import simulate

        from .protocols import Schedule

        if seconds <= 0:
            return
        # the physics runs in whole frames; the clock advances by exactly what was asked (a sub-frame wait must
        # still pass, or a hold whose length is not a whole number of frames would never end) and the physics
        # catches up within a frame
        self.t += seconds
        steps = int(np.floor((self.t - self.sim_t) / self.dt + 1e-9))
        if steps <= 0:
            return
        run = simulate(self.actuator, Schedule(np.array([self.power if self.on else 0.0]),
                                               np.array([steps * self.dt])), self.dt, self.rng, state=self.state,
                       start_dose_j=self.start_dose_j)
        if self.rest_mm is None:  # the physics' own rest frame (a read-back at rest draws its own ambient)
            self.rest_mm = float(run.displacement_mm[0])
        self.state = run.final_state
        self.history.append((self.sim_t + run.t_s, run.displacement_mm))
        self.sim_t += steps * self.dt
        self._stale, self._now_valid = True, False

    def measure(self) -> dict[str, float]:
        if self._stale:
            self._read_now()
        return dict(self.last)

    def read_resistance(self) -> float | None:
        """V/I of the bench's supply (its sense current keeps it readable at 0 W)."""
        if self._stale:
            self._read_now()
        v, i = self.last.get("voltage_v", 0.0), self.last.get("current_a", 0.0)
        return v / i if i > 0 else None

    def now(self) -> float:
        return self.t

    # ------------------------------------------------------------------------------------- a simulator's extras

    def snapshot(self) -> SimSnapshot:
        """This instant, to :meth:`restore` (the history of frames is not part of it)."""
        return SimSnapshot(self.state.copy() if self.state is not None else None, self.t, self.sim_t, self.power,
                           self.on, self.rest_mm, self.start_dose_j, self.rng.bit_generator.state,
                           self._read_rng.bit_generator.state)

    def restore(self, snapshot: SimSnapshot) -> None:
        """Back to ``snapshot``, random streams included; the history of frames starts empty."""
        self.state = snapshot.state.copy() if snapshot.state is not None else None
        self.t, self.sim_t, self.power, self.on = snapshot.t, snapshot.sim_t, snapshot.power, snapshot.on
        self.rest_mm, self.start_dose_j = snapshot.rest_mm, snapshot.start_dose_j
        self.rng.bit_generator.state = snapshot.rng
        self._read_rng.bit_generator.state = snapshot.read_rng
        self.history, self._stale, self._now_valid = [], True, False

    def reseed(self, physics: Any, reads: Any = None) -> None:
        """New random streams for the physics (and the read-backs): what a run's noise seed decides."""
        self.rng = np.random.default_rng(physics)
        if reads is not None:
            self._read_rng = np.random.default_rng(reads)

    def trace(self) -> tuple[np.ndarray, np.ndarray]:
        """Every frame simulated since the start or the last :meth:`restore`, and the present instant: (t on the
        physics' clock, true displacement, absolute)."""
        if not self._now_valid:
            self._read_now()
        t = [h[0] for h in self.history] + [np.array([self.sim_t])]
        d = [h[1] for h in self.history] + [np.array([self.now_mm])]
        return np.concatenate(t), np.concatenate(d)


class VirtualCamera:
    """The virtual rig's camera: the bench's camera films what the :class:`SimDriver` simulated, from a start a
    little after it was asked to (a camera's start-up, unknown to the pipeline, which finds it by ``"auto"`` sync)
    until it is stopped, and writes the video and its ``session.json`` fields into the session folder."""

    active = True

    def __init__(self, driver: SimDriver, seed: int = 0, latency_s: tuple[float, float] = (0.2, 1.5)) -> None:
        self.driver = driver
        self.cam_rng, self.load_rng, clock_rng = (np.random.default_rng(s)
                                                  for s in np.random.SeedSequence([seed, 7]).spawn(3))
        self.latency_s = float(np.round(clock_rng.uniform(*latency_s), 4))
        self.start_s = self.stop_s = float("nan")

    def start(self) -> None:
        self.start_s = self.driver.now() + self.latency_s

    def stop(self) -> str:
        self.stop_s = self.driver.now()
        return f"virtual camera: filmed {self.stop_s - self.start_s:.1f} s"

    def finish(self, folder: Path) -> dict:
        """Render the video into ``folder``; the camera's session fields (and, labelled, the true offset)."""
        from pipeline.bench.recorder import film

        if not self.driver.history:
            raise RunnerError("the virtual camera has nothing to film: the sim driver has not run")
        t = np.concatenate([h[0] for h in self.driver.history])
        d = np.concatenate([h[1] for h in self.driver.history])
        footage = film(folder, self.driver.camera, self.driver.actuator, t, d, self.start_s, self.stop_s,
                       self.cam_rng, self.load_rng, dt_s=self.driver.dt)
        return {**footage.fields, "virtual_rig": {"true_video_start_in_log_s": self.start_s,
                                                  "note": "the bench's truth: the pipeline does not read it"}}


class VisaDriver(Driver):
    """A SCPI power supply through PyVISA: the link is opened here, the supply's class comes from the profile
    (:func:`~.instruments.supply_from_profile`: native constant power, or a constant-voltage supply inside the
    software constant-power loop)."""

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
        self.supply: Supply | None = None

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
        self.supply = supply_from_profile(self.inst, self.profile, name=self.resource_name, log=log,
                                          watchdog_s=self.watchdog_s, clock=self.clock, sleep=self.sleep)
        self.supply.identify()

    def _supply(self) -> Supply:
        if self.supply is None:
            raise RunnerError("the visa driver is not open")
        return self.supply

    def set_power(self, watts: float) -> None:
        self._supply().set_power(watts)

    def output(self, on: bool) -> None:
        self._supply().output(on)

    def measure(self) -> dict[str, float]:
        return self._supply().measure()

    def read_resistance(self) -> float | None:
        return self._supply().read_resistance()

    def regulate(self) -> None:
        self._supply().regulate()

    def shutdown(self) -> None:
        self._supply().shutdown()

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
