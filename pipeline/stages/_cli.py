"""What every stage's command line shares: ``--help``, ``--params``, ``--material``, and clean one-line errors.

Only the project's expected errors (:class:`pipeline.errors.PipelineError`) become a one-line message and exit
status 2; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

from pipeline.config import Params, load_params
from pipeline.errors import PipelineError
from pipeline.paths import PARAMS_FILE, MaterialPaths

Body = Callable[[Params, MaterialPaths, argparse.Namespace], None]


def run_stage(name: str, description: str, body: Body, argv: list[str] | None = None, progress: bool = False) -> int:
    """Parse the stage's arguments, load ``params.yaml`` and run ``body``; expected errors exit with status 2.

    The workspace (where every input and output lives, :class:`pipeline.paths.MaterialPaths`) is the folder of the
    parameters file. ``progress``: the stage shows a progress bar, and gets a ``--quiet`` flag to hide it.
    """
    parser = argparse.ArgumentParser(prog=f"python -m pipeline.stages.{name}", description=description)
    parser.add_argument("--params", default=str(PARAMS_FILE),
                        help="parameters file; its folder is the workspace (default: params.yaml)")
    parser.add_argument("--material", default=None,
                        help="run for this material (its materials.<name> section applies; default bench.material)")
    if progress:
        parser.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    try:
        params = load_params(args.params, args.material)
        body(params, MaterialPaths(params.bench.material, Path(args.params).parent), args)
    except PipelineError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        print(f"{name}: nothing was written; previous outputs are intact", file=sys.stderr)
        return 2
    return 0
