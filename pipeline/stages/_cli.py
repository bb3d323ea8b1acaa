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
              argv: list[str] | None = None, progress: bool = False) -> int:
    """Parse the stage's arguments, load ``params.yaml`` and run ``body``; expected errors exit with status 2.

    ``progress``: the stage shows a progress bar, and gets a ``--quiet`` flag to hide it.
    """
    parser = argparse.ArgumentParser(prog=f"python -m pipeline.stages.{name}", description=description)
    parser.add_argument("--params", default=str(PARAMS_FILE), help="parameters file (default: params.yaml)")
    parser.add_argument("--material", default=None,
                        help="run for this material (its materials.<name> section applies; default bench.material)")
    if progress:
        parser.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    try:
        body(load_params(args.params, args.material), args)
    except (ConfigError, ContractError, StageError, ValueError) as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        print(f"{name}: nothing was written; previous outputs are intact", file=sys.stderr)
        return 2
    return 0
