"""The virtual rig: the bench behind the runner's own doors, for the evaluation.

Every run the evaluation scores is executed by the runner's executor (:func:`pipeline.runner.execution.execute`:
its power clamp, its holds on the schedule's clock, its switch-off on every exit) on the runner's sim driver
(:class:`pipeline.runner.drivers.SimDriver`), the driver a virtual session records through: what is evaluated is
what the runner does. The evaluation never calls the simulator itself.

What a real rig cannot do, and a simulator can, is go back: the driver is snapshotted after preconditioning (the
bench's state, the clocks and the random streams) and restored for every controller, so every controller meets
the same states with the same noise (paired runs), and the oracle's constant power can be searched on them.

The executor measures once per hold here (``period_s``): how the runner cuts its waits changes only its log, not
the physics (tested: a 0.1 s period gives the same true trajectory on a quiet bench).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pipeline.bench.camera import CameraParams
from pipeline.bench.material import Material
from pipeline.runner.drivers import SimDriver, SimSnapshot
from pipeline.runner.execution import Hold, execute
from pipeline.runner.planning import Step
from pipeline.runner.runlog import RunLog


@dataclass
class RigRun:
    """One execution: the true displacement (relative to the rest frame) on the run's own clock (0 at its first
    command), the resistance read before each step's command and at the end, and the driver's state at the end."""

    t_s: np.ndarray
    displacement_mm: np.ndarray
    resistance_before_ohm: list[float]
    resistance_end_ohm: float
    end: SimSnapshot
    rest_mm: float  # the rest frame's absolute displacement (what a camera's rest still shows)

    def at(self, times_s: np.ndarray) -> np.ndarray:
        """The true displacement at ``times_s`` (interpolated between frames)."""
        return np.interp(times_s, self.t_s, self.displacement_mm)


class VirtualRig:
    """A bench specimen driven by the runner's executor, with snapshots to replay from.

    ``max_power_w`` is the executor's last line of defence (the bundle's limit for controllers; the evaluation
    passes at least its oracle's search range, so the floor is never clamped by the rig).
    """

    def __init__(self, actuator: Material, camera: CameraParams, max_power_w: float,
                 period_s: float = math.inf) -> None:
        self.driver = SimDriver.on_bench(actuator, camera)
        self.max_power_w, self.period_s = float(max_power_w), period_s
        self.dt = 1.0 / camera.fps

    def at_rest(self, start_dose_j: float = 0.0) -> SimSnapshot:
        """The specimen at rest, unpowered, after ``start_dose_j`` of use (its age)."""
        driver = self.driver
        driver.state, driver.rest_mm, driver.start_dose_j = None, None, start_dose_j
        driver.t = driver.sim_t = driver.power = 0.0
        driver.on = False
        return driver.snapshot()

    def run(self, start: SimSnapshot, steps: Sequence[Step | Hold], physics: np.random.SeedSequence | None = None,
            reads: np.random.SeedSequence | None = None, resistance: bool = False) -> RigRun:
        """Execute ``steps`` from ``start`` with the runner's executor; ``physics``/``reads`` seed the run's noise
        (None: the snapshot's streams continue, as along a sequence). ``resistance``: read R before every command
        and at the end (each reading costs a simulated frame; NaN when not read)."""
        driver = self.driver
        driver.restore(start)
        if physics is not None:
            driver.reseed(physics, reads)
        t0 = driver.sim_t
        before: list[float] = []

        def read(_: int) -> None:
            r = driver.read_resistance()
            before.append(float(r) if r is not None else math.nan)

        execute(list(steps), driver, RunLog(None, driver.now), self.max_power_w, self.period_s,
                on_step=read if resistance else None)
        # switched off, no time passed since: the element as the last hold left it
        end_r = driver.read_resistance() if resistance else None
        t, d = driver.trace()
        rest = driver.rest_mm if driver.rest_mm is not None else float(d[0])
        return RigRun(t - t0, d - rest, before, float(end_r) if end_r is not None else math.nan, driver.snapshot(),
                      rest)


def holds(powers_w: Sequence[float], holds_s: Sequence[float]) -> list[Hold]:
    """Constant-power holds, in order (a protocol with no controller asked)."""
    return [Hold(i, float(p), float(s)) for i, (p, s) in enumerate(zip(powers_w, holds_s))]
