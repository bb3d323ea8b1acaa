"""The hardware runner, as a small package that every deployed bundle carries (numpy only at its core).

- :mod:`.bundle`: loading a deployed bundle, its files checked against the manifest;
- :mod:`.planning`: setpoints, the τ-model's trajectories, the controller's power per move, the refusals;
- :mod:`.instruments`: supplies as classes that own their SCPI (native constant power, or a constant-voltage supply
  inside the software constant-power loop), each with ``shutdown()``;
- :mod:`.drivers`: what the executor talks to (dry run, the simulated bench, a VISA supply);
- :mod:`.execution`: the timed loop, re-asking the controller with the measured resistance; output off on every exit;
- :mod:`.protocols`: the paper's calibration protocols, shared with the simulated bench;
- :mod:`.record`: ``runner.py record``, a protocol on the supply written as the data contract's session;
- :mod:`.cli`: the command line (``run``, the default, and ``record``).

Inside a bundle the package is ``muscle_runner/`` beside ``runner.py``; in the repository it is ``pipeline.runner``.
"""

from .bundle import MANIFEST, Bundle
from .drivers import Driver, DryRunDriver, SimDriver, VirtualCamera, VisaDriver, load_profile
from .errors import RunnerError, Terminated, WatchdogTripped
from .execution import Hold, execute, reask, switch_off
from .instruments import ConstantPowerSupply, SoftwareConstantPower, Supply, VoltageSupply, supply_from_profile
from .planning import (
    DEFAULT_MAX_HOLD_S,
    EnsemblePower,
    MoveRequest,
    Resistance,
    Setpoint,
    Step,
    format_plan,
    make_plan,
    parse_targets,
    read_targets_csv,
)
from .runlog import RunLog

__all__ = ["DEFAULT_MAX_HOLD_S", "MANIFEST", "Bundle", "ConstantPowerSupply", "Driver", "DryRunDriver",
           "EnsemblePower", "Hold", "MoveRequest", "Resistance", "RunLog", "RunnerError", "Setpoint", "SimDriver",
           "SoftwareConstantPower", "Step", "Supply", "Terminated", "VirtualCamera", "VisaDriver", "VoltageSupply",
           "WatchdogTripped", "execute", "format_plan", "load_profile", "make_plan", "parse_targets",
           "read_targets_csv", "reask", "supply_from_profile", "switch_off"]
