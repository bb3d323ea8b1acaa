"""What every stage's command line shares: ``--help``, ``--params``, and clean one-line errors."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

from pipeline.config import ConfigError, Params, load_params
from pipeline.contract import ContractError
from pipeline.paths import PARAMS_FILE


class StageError(RuntimeError):
    """A stage refuses its input; the message says why and what was left untouched."""


def run_stage(name: str, description: str, body: Callable[[Params, argparse.Namespace], None],
              argv: list[str] | None = None,
              add_arguments: Callable[[argparse.ArgumentParser], None] | None = None) -> int:
    """Parse the stage's arguments, load ``params.yaml`` and run ``body``; expected errors exit with status 2."""
    parser = argparse.ArgumentParser(prog=f"python -m pipeline.stages.{name}", description=description)
    parser.add_argument("--params", default=str(PARAMS_FILE), help="parameters file (default: params.yaml)")
    if add_arguments:
        add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        body(load_params(args.params), args)
    except (ConfigError, ContractError, StageError, ValueError) as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        print(f"{name}: nothing was written; previous outputs are intact", file=sys.stderr)
        return 2
    return 0
