#!/usr/bin/env python3
"""Drive a thermal artificial muscle open-loop, without a position sensor, from its deployed ensemble controller.

Give it target displacements with hold times; it plans every transition with the τ-model (the feasible
exponential trajectory from where the actuator is to where it should go), asks the 20-member ensemble for the
constant power that produces it (mean and spread), prints the plan, and executes it on a driver:

    python runner.py --targets 3.0:30,1.2:40 --driver dry-run
    python runner.py --csv moves.csv --driver sim                       # the project's simulated bench
    python runner.py --csv moves.csv --driver visa --resource ASRL/dev/ttyUSB0::INSTR --profile profiles/generic-cv.yaml
    python runner.py record --protocol fig2a --material nylon --load-g 50 --max-power-w 4 --driver visa ...

``record`` drives the paper's calibration protocols on a supply and writes each session as the data contract wants
it (no model needed). Safety, on every path: powers are bounded; targets outside the training envelope and plans
holding power longer than ``--max-hold-s`` are refused, and a move the ensemble's members disagree on gets the
ensemble's power blended with the bundle's branch-aware fallback by their precisions (``--on-uncertain fallback``:
the fallback alone; ``refuse``: refused); the output is
switched off on normal exit, on any exception, on Ctrl-C and on SIGTERM; a watchdog stops the run when the instrument
stops answering. Every command and measurement goes to a timestamped CSV log. ``--help`` on each command says more.

Depends on numpy only; the ``visa`` driver also needs PyVISA (and PyYAML for ``.yaml`` profiles; ``.json``
profiles need nothing), and the ``sim`` driver needs the project installed. This file is the entry point of every
deployed bundle: the runner itself is the ``muscle_runner/`` package beside it (``pipeline.runner`` in the
repository), whose public names this module also exposes.
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path
from types import ModuleType

HERE = Path(__file__).resolve().parent
PACKAGE = "muscle_runner"  # the package's name inside a bundle


def _package() -> ModuleType:
    if (HERE / PACKAGE / "__init__.py").is_file():  # a deployed bundle: its own copy, beside this file
        if str(HERE) not in sys.path:
            sys.path.insert(0, str(HERE))
        return importlib.import_module(PACKAGE)
    return importlib.import_module("pipeline.runner")


_runner = _package()
globals().update({name: getattr(_runner, name) for name in _runner.__all__})
_cli = importlib.import_module(f"{_runner.__name__}.cli")


def main(argv: list[str] | None = None) -> int:
    return int(_cli.main(argv, HERE))


if __name__ == "__main__":
    sys.exit(main())
