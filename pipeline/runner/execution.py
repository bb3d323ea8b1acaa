"""Execution: apply each step's constant power for its hold, measure every period; the output ends off, always."""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from .drivers import Driver
from .errors import RunnerError
from .instruments import attempt_all
from .planning import EnsemblePower, MoveRequest, Resistance, Step, asked_again, fall_back
from .runlog import RunLog


@dataclass
class Hold:
    """One constant-power hold of a protocol (no controller asked: ``runner.py record``)."""

    index: int
    power_w: float
    hold_s: float

    @property
    def label(self) -> str:
        return f"hold {self.index}: {self.power_w:.4f} W for {self.hold_s:g} s"


def execute(steps: Sequence[Step | Hold], driver: Driver, log: RunLog, max_power_w: float, period_s: float = 0.1,
            controller: EnsemblePower | None = None, max_std_w: float = math.inf,
            probe_first: bool = False, on_step: Callable[[int], None] | None = None,
            on_uncertain: str = "refuse") -> None:
    """Apply every step's power for its hold time, measuring every ``period_s``; the output ends off, always.

    A ``controller`` that takes the resistance is asked again just before each move, with the resistance the driver
    reads then and the powers actually applied; a move it is then unsure of (std above ``max_std_w``) is sent its
    fallback's power or its blend with the ensemble's (``on_uncertain``, :func:`.planning.fall_back`) or stops the
    run (:class:`RunnerError`, output off). ``probe_first`` reads the resistance once before the first power (the
    rest value a recording's power log carries while the output is at 0 W). ``on_step`` is called with each step's
    index just before its command (a recording stops its camera there).
    """
    try:
        driver.open(log)
        driver.set_power(0.0)
        driver.output(True)
        if probe_first:
            r = driver.read_resistance()
            log("resistance", "rest" if r is not None else "rest: not measured",
                resistance_ohm=r if r is not None else "")
        readings: list[float] = []
        first: MoveRequest | None = getattr(steps[0], "request", None) if steps else None
        applied = list(first.history) if first is not None else []
        end = driver.now()
        for step in steps:
            if on_step is not None:
                on_step(step.index)
            if controller is not None and controller.needs_resistance and isinstance(step, Step) \
                    and step.request is not None:
                reask(step, driver, controller, readings, tuple(applied), log, max_power_w, max_std_w, on_uncertain)
            if not math.isfinite(step.power_w):
                raise RunnerError(f"{step.label}: power {step.power_w!r} is not a number; stopped, output off")
            power = min(max(step.power_w, 0.0), max_power_w)  # the last line of defence, whatever the plan says
            log("step", step.label, step=step.index, power_set_w=power)
            driver.set_power(power)
            values = driver.measure()  # the reading right after the command: the log's step starts here
            if values:
                log("measure", step=step.index, power_set_w=power, **values)
            applied.append((power, step.hold_s))
            # each hold ends on the schedule's own clock (the sum of the holds so far): the time a supply takes to
            # answer shortens the hold it falls in, and never accumulates along a long protocol
            end += step.hold_s
            while (left := end - driver.now()) > 1e-9:
                driver.wait(min(period_s, left))
                values = driver.measure()
                if values:
                    log("measure", step=step.index, power_set_w=power, **values)
                driver.regulate()
    finally:
        switch_off(driver, log)


def reask(step: Step, driver: Driver, controller: EnsemblePower, readings: list[float],
          applied: tuple[tuple[float, float], ...], log: RunLog, max_power_w: float, max_std_w: float,
          on_uncertain: str = "refuse") -> None:
    """Update ``step``'s power from the resistance read now (the first reading of the session is the rest one)."""
    assert step.request is not None
    r = driver.read_resistance()
    if r is None or not math.isfinite(r) or r <= 0:
        log("resistance", f"move {step.index}: not measured; the planned {step.power_w:.4f} W stands", step=step.index)
        return
    readings.append(r)
    rest, previous = readings[0], readings[-2] if len(readings) > 1 else r
    asked = asked_again(step, controller, Resistance(r, previous, rest), applied, max_power_w)
    mean, std = asked.power_mean_w, asked.power_std_w
    log("resistance", f"move {step.index}: R {r:.5g} Ω (rest {rest:.5g} Ω): {mean:.4f} ± {std:.4f} W "
        f"(planned {step.power_w:.4f} W)", step=step.index, resistance_ohm=r)
    if std > max_std_w:
        why = f"move {step.index}: with the measured resistance the ensemble std is {std:.3f} W, above --max-std-w " \
              f"{max_std_w:.3f} W (members disagree)"
        if not fall_back(asked, controller, max_power_w, on_uncertain, why):
            raise RunnerError(f"{why}; stopped, output off")
        log("fallback", asked.notes[-1], step=step.index, power_set_w=asked.power_w)
    step.request, step.power_mean_w, step.power_std_w, step.power_w = asked.request, mean, std, asked.power_w
    step.fallback = asked.fallback


def switch_off(driver: Driver, log: RunLog) -> None:
    """Power to zero and output off, each attempted even if the other fails (the driver's ``shutdown``); then close
    the instrument. Nothing raised here may mask why the run stopped: errors are logged."""
    def each() -> None:  # a driver written without ``shutdown`` still gets both steps
        attempt_all(lambda: driver.set_power(0.0), lambda: driver.output(False))

    try:
        getattr(driver, "shutdown", each)()
    except BaseException as exc:
        with contextlib.suppress(Exception):
            log("error", f"while switching off: {type(exc).__name__}: {exc}")
    log("off", "output off")
    driver.close()
