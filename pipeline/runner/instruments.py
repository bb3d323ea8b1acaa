"""Power supplies as instrument classes, PyMeasure-style: each class owns its SCPI and knows how to switch off.

- :class:`ScpiInstrument` sends only the commands its class names in ``COMMANDS`` (a profile may override any of
  them for a supply with another dialect), each logged and guarded by a watchdog: a failed call is retried until
  the instrument has been silent for ``watchdog_s``, then :class:`WatchdogTripped` is raised.
- :class:`ConstantPowerSupply` has a native constant-power mode: the power is sent as it is.
- :class:`VoltageSupply` is a constant-voltage supply (the common bench supply). It cannot hold power alone:
- :class:`SoftwareConstantPower` wraps any :class:`VoltageSupply` and holds constant power in software.

Every :class:`Supply` has ``shutdown()``: power to zero and output off, each attempted even if the other fails.
Numpy-free: this module travels in every deployed bundle, and the drivers are tested without a trained model.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any, ClassVar, Protocol

from .errors import RunnerError, WatchdogTripped

Log = Callable[..., None]


def _no_log(event: str, detail: str = "", /, **values: Any) -> None:
    """The default log: nothing kept (a caller that wants the exchange passes a :class:`~.runlog.RunLog`)."""


class Adapter(Protocol):
    """What an instrument talks through: a PyVISA resource, or a scripted stand-in in tests."""

    def write(self, command: str) -> Any: ...

    def query(self, command: str) -> str: ...


class ScpiInstrument:
    """An instrument that owns its SCPI: ``COMMANDS`` maps an action to its command template."""

    COMMANDS: ClassVar[dict[str, str | None]] = {}
    REQUIRED: ClassVar[tuple[str, ...]] = ()

    def __init__(self, adapter: Adapter, name: str = "instrument", commands: dict[str, str | None] | None = None,
                 log: Log = _no_log, watchdog_s: float = 2.0, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.adapter, self.name, self.log = adapter, name, log
        self.commands = {**self.COMMANDS, **(commands or {})}
        missing = [c for c in self.REQUIRED if not self.commands.get(c)]
        if missing:
            raise RunnerError(f"{type(self).__name__}: commands {missing} missing")
        self.watchdog_s, self.clock, self.sleep = watchdog_s, clock, sleep
        self.last_ok = clock()

    def has(self, action: str) -> bool:
        return bool(self.commands.get(action))

    def command(self, action: str, **values: float) -> str:
        template = self.commands.get(action)
        if not template:
            raise RunnerError(f"{type(self).__name__} {self.name}: no command for {action!r}")
        return template.format(**values)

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
                    raise WatchdogTripped(f"instrument {self.name} has not answered for {silent:.1f} s "
                                          f"(last: {what})") from exc
                self.sleep(min(0.05, self.watchdog_s / 10))  # a dead link can fail instantly: do not spin

    def write(self, action: str, **values: float) -> None:
        command = self.command(action, **values)
        self.log("write", command)
        self._guard(lambda: self.adapter.write(command), command)

    def ask(self, action: str) -> str:
        command = self.command(action)
        answer = str(self._guard(lambda: self.adapter.query(command), command)).strip()
        self.log("query", f"{command} -> {answer}")
        return answer

    def ask_float(self, action: str) -> float:
        text = self.ask(action)
        try:
            return float(text)
        except ValueError:
            raise WatchdogTripped(f"instrument {self.name} answered {self.command(action)!r} with {text!r}, "
                                  "not a number") from None

    def identify(self) -> str | None:
        """``*IDN?`` (or the profile's ``identify``), logged; None where the instrument has no such command."""
        if not self.has("identify"):
            return None
        answer = self.ask("identify")
        self.log("identify", answer)
        return answer


class Supply:
    """A power stage the runner can hold at a constant electrical power."""

    resistance_ohm: float | None = None  # the last V/I with enough current to tell
    min_current: float = 0.005  # below this current, R = V/I is read-back noise
    probe_s: float = 0.05  # how long the resistance probe is held before it is read
    log: Log = staticmethod(_no_log)
    sleep: Callable[[float], None] = staticmethod(time.sleep)

    def identify(self) -> str | None:
        """The instrument's identification, logged (None where it has none)."""
        return None

    def set_power(self, watts: float) -> None:
        raise NotImplementedError

    def output(self, on: bool) -> None:
        raise NotImplementedError

    def read_vi(self) -> tuple[float, float]:
        """The voltage (V) and current (A) read back now."""
        raise NotImplementedError

    def probe(self, on: bool) -> None:
        """Apply (``on``) the milliwatt setting the resistance probe reads at, or restore the setting before it."""
        raise NotImplementedError

    def measure(self) -> dict[str, float]:
        """``voltage_v``, ``current_a`` and ``power_w`` now (and the resistance, when the current tells it)."""
        v, i = self.read_vi()
        if i > self.min_current:
            self.resistance_ohm = v / i
        return {"voltage_v": v, "current_a": i, "power_w": v * i}

    def read_resistance(self) -> float | None:
        """The element's resistance now (Ω); when the output carries too little current to tell, a probe: the
        milliwatt setting for ``probe_s``, one reading, the previous setting back. The probe does not move the
        muscle."""
        values = self.measure()
        if values["current_a"] > self.min_current:
            return values["voltage_v"] / values["current_a"]
        self.probe(True)
        self.sleep(self.probe_s)
        values = self.measure()
        self.probe(False)
        if values["current_a"] <= self.min_current:
            self.log("error", f"resistance probe: {values['current_a']:.4g} A is below min_current_a")
            return None
        return values["voltage_v"] / values["current_a"]

    def regulate(self) -> None:
        """Called after every measurement: a software loop re-aims here."""

    def shutdown(self) -> None:
        """Power to zero, then output off: each is attempted even if the other fails, the first error re-raised."""
        attempt_all(lambda: self.set_power(0.0), lambda: self.output(False))


def attempt_all(*actions: Callable[[], Any]) -> None:
    """Run every action even when one fails (a Ctrl-C mid-shutdown must not skip the output-off); re-raise the
    first failure afterwards."""
    errors: list[BaseException] = []
    for action in actions:
        try:
            action()
        except BaseException as exc:
            errors.append(exc)
    if errors:
        raise errors[0]


class ConstantPowerSupply(ScpiInstrument, Supply):
    """A source with a native constant-power setting (SCPI ``SOUR:POW``)."""

    COMMANDS: ClassVar[dict[str, str | None]] = {
        "identify": "*IDN?", "output_on": "OUTP ON", "output_off": "OUTP OFF", "set_power": "SOUR:POW {watts:.4f}",
        "measure_voltage": "MEAS:VOLT?", "measure_current": "MEAS:CURR?"}
    REQUIRED = ("output_on", "output_off", "set_power", "measure_voltage", "measure_current")

    def __init__(self, adapter: Adapter, probe_power_w: float = 0.005, probe_s: float = 0.05,
                 min_current_a: float = 0.005, **kwargs: Any) -> None:
        super().__init__(adapter, **kwargs)
        self.probe_w, self.probe_s, self.min_current = probe_power_w, probe_s, min_current_a
        self.target_w = 0.0

    def set_power(self, watts: float) -> None:
        self.target_w = watts
        self.write("set_power", watts=watts)

    def output(self, on: bool) -> None:
        self.write("output_on" if on else "output_off")

    def read_vi(self) -> tuple[float, float]:
        return self.ask_float("measure_voltage"), self.ask_float("measure_current")

    def probe(self, on: bool) -> None:
        self.write("set_power", watts=self.probe_w if on else self.target_w)


class VoltageSupply(ScpiInstrument):
    """A constant-voltage supply: voltage setpoint, current limit, output, V and I read-back (SCPI-99)."""

    COMMANDS: ClassVar[dict[str, str | None]] = {
        "identify": "*IDN?", "output_on": "OUTP ON", "output_off": "OUTP OFF", "set_voltage": "VOLT {volts:.4f}",
        "set_current": "CURR {amps:.4f}", "measure_voltage": "MEAS:VOLT?", "measure_current": "MEAS:CURR?"}
    REQUIRED = ("output_on", "output_off", "set_voltage", "measure_voltage", "measure_current")

    def __init__(self, adapter: Adapter, max_voltage_v: float = 30.0, max_current_a: float = 3.0,
                 **kwargs: Any) -> None:
        super().__init__(adapter, **kwargs)
        self.max_v, self.max_i = float(max_voltage_v), float(max_current_a)

    def set_voltage(self, volts: float) -> None:
        self.write("set_voltage", volts=min(max(volts, 0.0), self.max_v))

    def set_current_limit(self, amps: float) -> None:
        if self.has("set_current"):
            self.write("set_current", amps=min(max(amps, 0.0), self.max_i))

    def output(self, on: bool) -> None:
        self.write("output_on" if on else "output_off")

    def measure(self) -> tuple[float, float]:
        return self.ask_float("measure_voltage"), self.ask_float("measure_current")


class SoftwareConstantPower(Supply):
    """Constant power around any constant-voltage supply: every period, V = sqrt(P·R) with R = V/I measured.

    Its limits: power settles within one period after a change in resistance (the muscle's thermal time constant is
    ~10 s, so a 0.1 s period tracks it to well under 1 %); at very low power the current read-back resolution limits
    how well R is known, so below ``min_current_a`` the last good R is kept; the very first R comes from a small probe
    voltage. V never exceeds the supply's limit nor I_max·R.
    """

    def __init__(self, supply: VoltageSupply, probe_voltage_v: float = 0.2, probe_s: float = 0.05,
                 min_current_a: float = 0.005) -> None:
        self.supply = supply
        self.log, self.sleep = supply.log, supply.sleep  # the wrapped instrument's log and clock
        self.probe_v, self.probe_s, self.min_current = probe_voltage_v, probe_s, min_current_a
        self.target_w = 0.0
        self.current_limit_sent = False

    @property
    def name(self) -> str:
        return self.supply.name

    def identify(self) -> str | None:
        return self.supply.identify()

    def _limit_current(self) -> None:
        if not self.current_limit_sent:  # once, before the first voltage: the supply's own guard
            self.supply.set_current_limit(self.supply.max_i)
            self.current_limit_sent = True

    def set_power(self, watts: float) -> None:
        self.target_w = watts
        self._limit_current()
        if self.resistance_ohm is None and watts > 0:
            self.supply.set_voltage(self.probe_v)
            self.measure()
        self.regulate()

    def regulate(self) -> None:
        """Re-aim the voltage at the last measured resistance."""
        if self.target_w <= 0 or not self.resistance_ohm:
            volts = 0.0
        else:
            volts = min(math.sqrt(self.target_w * self.resistance_ohm), self.supply.max_v,
                        self.supply.max_i * self.resistance_ohm)
        self.supply.set_voltage(volts)

    def output(self, on: bool) -> None:
        self.supply.output(on)

    def read_vi(self) -> tuple[float, float]:
        return self.supply.measure()

    def probe(self, on: bool) -> None:
        if on:
            self._limit_current()
            self.supply.set_voltage(self.probe_v)
        else:
            self.regulate()


PROFILE_COMMANDS = ("identify", "output_on", "output_off", "set_power", "set_voltage", "set_current",
                    "measure_voltage", "measure_current")


def supply_from_profile(adapter: Adapter, profile: dict, **kwargs: Any) -> Supply:
    """The supply class a profile describes: a native constant-power source when it names ``set_power``, otherwise a
    :class:`VoltageSupply` inside the software constant-power loop. The profile's commands replace the class's."""
    given = profile.get("commands") or {}
    commands = {k: given.get(k) for k in PROFILE_COMMANDS}  # a profile is the supply's whole dialect: what it leaves
    #   out (no *IDN?, no current limit) is not sent, rather than a class default the supply may not know
    cp = profile.get("software_cp") or {}
    probe = {"probe_s": float(cp.get("probe_s", 0.05)), "min_current_a": float(cp.get("min_current_a", 0.005))}
    name = kwargs.pop("name", profile.get("name", "supply"))
    if commands.get("set_power"):
        return ConstantPowerSupply(adapter, probe_power_w=float(cp.get("probe_power_w", 0.005)), name=name,
                                   commands=commands, **probe, **kwargs)
    limits = profile.get("limits") or {}
    supply = VoltageSupply(adapter, max_voltage_v=float(limits.get("voltage_v", 30.0)),
                           max_current_a=float(limits.get("current_a", 3.0)), name=name, commands=commands, **kwargs)
    return SoftwareConstantPower(supply, probe_voltage_v=float(cp.get("probe_voltage_v", 0.2)), **probe)
