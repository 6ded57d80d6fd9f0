"""The ``vslib`` command (also ``python -m vslib``).

Each subcommand is one ``add_<name>(subparsers)`` function that declares its arguments
and sets ``func``, the function that runs it and returns the exit code:

* ``vslib notebooks [NAMES...] [--ci] [-p KEY=VALUE ...] [--output-dir DIR]``: run the
  notebooks of a checkout through papermill (``make figures``).

Exit codes: 0 success, 1 a notebook failed, 2 bad input (a `VslibError` raised before
anything ran).
"""

from __future__ import annotations

import argparse
import sys

from vslib import runner
from vslib.errors import VslibError

__all__ = ["main", "build_parser"]

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2


def add_notebooks(subparsers) -> None:
    """``vslib notebooks``: run notebooks with papermill, outputs moved in atomically."""
    parser = subparsers.add_parser(
        "notebooks",
        help="run the notebooks of a checkout through papermill",
        description=(
            "Run the notebooks through papermill, one after the other: each is named as it "
            "starts, a failing one does not stop the others, and every failure is named at "
            "the end (exit 1). Figures go to figures/ (summaries to figures/summaries/), "
            "executed copies to build/notebooks/; with --ci or -p and no --output-dir, "
            "everything of a run goes to build/runs/<name>-<parameters>/ instead, so the "
            "default figures stay as they are. A notebook's files are moved into place "
            "only when it finished."
        ),
    )
    parser.add_argument(
        "names",
        nargs="*",
        metavar="NAME",
        help="notebooks to run (stem or prefix: 01_one_point, 01); default all",
    )
    parser.add_argument("--ci", action="store_true", help="the small parameters of data/ci.yaml")
    parser.add_argument(
        "-p",
        "--parameter",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        dest="parameters",
        help="a notebook parameter, VALUE read as a YAML scalar (e.g. -p mode=sampled); repeatable",
    )
    parser.add_argument("--output-dir", metavar="DIR", help="where figures and summaries go")
    parser.add_argument(
        "--notebook-dir",
        metavar="DIR",
        default="notebooks",
        help="folder of the notebooks (default: ./notebooks)",
    )
    parser.add_argument(
        "--executed-dir",
        metavar="DIR",
        help="where executed copies go (default: build/notebooks/, or the run's folder)",
    )
    progress = parser.add_mutually_exclusive_group()
    progress.add_argument(
        "--progress", action="store_true", default=None, help="show papermill's progress bar"
    )
    progress.add_argument(
        "--no-progress", action="store_false", dest="progress", help="no progress bar"
    )
    parser.set_defaults(func=notebooks)


def notebooks(args) -> int:
    """Run ``vslib notebooks``; see `add_notebooks`."""
    parameters = dict(runner.parse_parameter(text) for text in args.parameters)
    records = runner.run_notebooks(
        args.notebook_dir,
        args.names,
        ci=args.ci,
        parameters=parameters,
        output_dir=args.output_dir,
        executed_dir=args.executed_dir,
        progress=args.progress,
    )
    return EXIT_OK if all(record.ok for record in records) else EXIT_FAILED


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="vslib", description=__doc__.splitlines()[0])
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    add_notebooks(subparsers)
    return parser


def main(argv=None) -> int:
    """Entry point of ``vslib`` and ``python -m vslib``; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except VslibError as error:
        print(f"vslib {args.command}: error: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
