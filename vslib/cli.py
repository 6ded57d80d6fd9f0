"""The ``vslib`` command (also ``python -m vslib``).

Each subcommand is one ``add_<name>(subparsers)`` function that declares its arguments
and sets ``func``, the function that runs it and returns the exit code:

* ``vslib check CONFIG...``: validate experiment files and print what each would run;
* ``vslib run CONFIG [--mode continuous|sampled|pybullet] [--duration S] [--out DIR]
  [--seed N]``: run one experiment and write ``summary.json``, ``arrays.npz`` and its
  figures into ``DIR`` (atomically: `vslib.outputs.atomic_directory`);
* ``vslib sweep SPEC [--runs N] [--scheduler ADDRESS] [--out DIR] [--workers N]
  [--chunk-size N] [--controllers A,B] [--no-progress]``: a Monte-Carlo sweep
  (`vslib.sweeps`) on Dask, its table written as Parquet with ``summary.json`` into
  ``DIR`` (atomically);
* ``vslib notebooks [NAMES...] [--ci] [-p KEY=VALUE ...] [--output-dir DIR] [-j N]
  [--notebook-dir DIR] [--executed-dir DIR] [--progress | --no-progress]``: run the
  notebooks of a checkout through papermill (``make figures``).

Exit codes: 0 success (``run``: the run completed, converged or not); 1 a notebook
failed; 2 bad input (a `VslibError` raised before anything ran: a bad file, key, mode,
duration or output folder, or a missing extra, `MissingExtraError`); 3 ``run``: the run
stopped before its duration with a status of `vslib.simulate.STOP_STATUSES` (left the
image, non-finite state, ...). ``sweep``: 0 when every task finished (whatever the runs'
statuses: see the table), 2 for a bad spec, experiment, count, output folder or scheduler
address. Any command, once it has started (after the imports): 130 when interrupted
(Ctrl-C; an output folder is left as it was), 141 when the reader of its output closed
the pipe (``| head``), without a traceback (`entry_point`). ``--out`` must be a new or
empty folder, or an earlier output of the same kind (only files that that command writes
there), and must not hold the working directory or the file being run: the output
replaces it whole (`vslib.outputs.check_output_folder`).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.metadata
import json
import math
import os
import select
import sys
import threading
import time

from . import runner, sweeps
from .config import load_config
from .errors import VslibError
from .experiments import build_system
from .outputs import RUN_MODES, describe_run, run_experiment

__all__ = ["main", "entry_point", "build_parser"]

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_STOPPED = 3
#: Ctrl-C (128 + SIGINT, as a shell reports it).
EXIT_INTERRUPTED = 130
#: The output's reader closed the pipe (128 + SIGPIPE).
EXIT_BROKEN_PIPE = 141
#: The help of ``--out`` (``run`` and ``sweep``).
OUT_HELP = (
    "output folder, replaced whole when the run finished: a new or empty folder, or one "
    "that vslib wrote (default: print only)"
)
#: A run longer than this (wall seconds) prints that it is still running.
PROGRESS_AFTER_S = 3.0


def add_check(subparsers) -> None:
    """``vslib check``: validate experiment files."""
    parser = subparsers.add_parser(
        "check",
        help="validate experiment files and print what they would run",
        description="Validate each file and print the experiment it would run, or its "
        "first problem, naming the file and the key; exit 2 if any file has one.",
    )
    parser.add_argument("configs", nargs="+", metavar="CONFIG", help="experiment YAML files")
    parser.set_defaults(func=check)


def check(args) -> int:
    """Run ``vslib check``; see `add_check`."""
    failed = 0
    for path in args.configs:
        try:
            config = load_config(path)
            system = build_system(config)
        except VslibError as error:
            message = str(error)  # most name the file first: say it once
            message = message.removeprefix(f"{path}: ")
            print(f"{path}: error: {message}", file=sys.stderr)
            failed += 1
            continue
        print(f"{path}: ok")
        for line in describe_run(config, system):
            print(f"  {line}")
    return EXIT_BAD_INPUT if failed else EXIT_OK


def add_run(subparsers) -> None:
    """``vslib run``: one experiment, its summary, arrays and figures."""
    parser = subparsers.add_parser(
        "run",
        help="run one experiment and write its summary, arrays and figures",
        description="Run one experiment. Exit 0 when the run completed (converged or "
        "not: see summary.json's status), 2 for bad input, 3 when the run stopped early.",
    )
    parser.add_argument("config", metavar="CONFIG", help="an experiment YAML file")
    parser.add_argument(
        "--mode", choices=RUN_MODES, default="continuous", help="the plant (default continuous)"
    )
    parser.add_argument(
        "--duration",
        type=float,
        metavar="S",
        help="simulated seconds (default the file's for the mode); the sampled and pybullet "
        "plants stop at the last whole sampling period within it",
    )
    parser.add_argument("--out", metavar="DIR", help=OUT_HELP)
    parser.add_argument(
        "--seed",
        type=_seed,
        help="seed of the pixel noise of the pybullet plant (default 0; the other plants "
        "draw nothing)",
    )
    parser.set_defaults(func=run)


def _seed(text):
    """``--seed``: a non-negative integer (numpy's generators take no other)."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be a non-negative integer, got {text!r}")
    return value


def _still_running(label):
    """Print the elapsed time to stderr every few seconds while a run goes on."""
    start = time.monotonic()
    done = threading.Event()

    def beat():
        while not done.wait(PROGRESS_AFTER_S):
            print(f"{label}: running, {time.monotonic() - start:.0f} s", file=sys.stderr)

    thread = threading.Thread(target=beat, daemon=True)
    thread.start()
    return done


def _value_text(value) -> str:
    """A summary value as ``summary.json`` writes it (``null``, ``true``), floats to six
    digits."""
    if isinstance(value, float) and math.isfinite(value):
        return f"{value:.6g}"
    return value if isinstance(value, str) else json.dumps(value)


#: The flags of each command by the argument of the function it calls that they set: an
#: error about the argument names the flag (`_named_as_flags`).
RUN_FLAGS = {"seed": "--seed", "duration": "--duration"}
SWEEP_FLAGS = {
    "runs": "--runs",
    "chunk_size": "--chunk-size",
    "workers": "--workers",
    "scheduler": "--scheduler",
    "controllers": "--controllers",
}


@contextlib.contextmanager
def _named_as_flags(flags):
    """Re-raise an error whose message starts with an argument of ``flags`` (``"seed:
    ..."``) as the same error naming the command's flag (``"--seed: ..."``)."""
    try:
        yield
    except VslibError as error:
        text = str(error)
        key = text.split(":", 1)[0]
        if key not in flags:
            raise
        raise type(error)(flags[key] + text[len(key) :]) from None


def run(args) -> int:
    """Run ``vslib run``; see `add_run`."""
    config = load_config(args.config)
    done = _still_running(f"vslib run {args.config} ({args.mode})")
    try:
        with _named_as_flags(RUN_FLAGS):
            outcome = run_experiment(
                config, args.mode, args.duration, args.out, args.seed, out_key="--out"
            )
    finally:
        done.set()
    summary = outcome.summary
    keys = ("experiment", "mode", "status", "final_error_px", "time_to_1px_s", "duration_s")
    for key in keys:
        print(f"{key}: {_value_text(summary.get(key))}")
    print(f"message: {summary['message']}")
    short = _whole_periods_note(outcome, given=args.duration is not None)
    if short:
        print(short)
    if args.seed is not None and config.sensing.pixel_noise_std == 0:
        print("note: --seed changes nothing here: the file's sensing.pixel_noise_std is 0")
    if outcome.out_dir is not None:
        print(f"written: {outcome.out_dir}")
    return EXIT_STOPPED if outcome.stopped else EXIT_OK


def _whole_periods_note(outcome, given) -> str | None:
    """Why a completed sampled run ends before its duration (``given``: whether it came
    from ``--duration``, else from the file's ``sampled.duration``), or None."""
    period, asked = outcome.period_s, outcome.requested_s
    ran = outcome.summary.get("duration_s")
    if outcome.stopped or None in (period, asked, ran) or ran >= asked - 1e-9 * period:
        return None
    source = "--duration" if given else "the file's sampled.duration"
    return (
        f"note: the {outcome.summary['mode']} plant steps whole sampling periods:"
        f" {round(ran / period)} of {period:g} s, the last within the {asked:.12g} s"
        f" of {source}"
    )


def add_sweep(subparsers) -> None:
    """``vslib sweep``: a Monte-Carlo sweep on Dask."""
    parser = subparsers.add_parser(
        "sweep",
        help="run a Monte-Carlo sweep (data/sweeps/*.yaml) on Dask",
        description="Run a sweep: chunks of runs handed to the batched engine on an "
        "embedded Dask LocalCluster (default; with one worker, in this process) or on an "
        "existing cluster (--scheduler). "
        "Writes results.parquet, the spec and summary.json into DIR (atomically) and prints "
        "the summary's main numbers. Exit 0 when the sweep finished, 2 for bad input.",
    )
    parser.add_argument("spec", metavar="SPEC", help="a sweep YAML file")
    parser.add_argument("--runs", type=int, metavar="N", help="number of runs (default the spec's)")
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="address of an existing Dask scheduler (tcp://host:port); 'synchronous' runs "
        "the chunks in this process; default an embedded LocalCluster (--workers)",
    )
    parser.add_argument("--out", metavar="DIR", help=OUT_HELP)
    parser.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="worker processes of the embedded LocalCluster (default: VSLIB_PROCESSES, else "
        "the number of cores; 1 runs the chunks in this process, as --scheduler synchronous; "
        "not with --scheduler)",
    )
    parser.add_argument(
        "--chunk-size", type=int, metavar="N", help="runs per task (default the spec's)"
    )
    parser.add_argument(
        "--controllers",
        metavar="A,B",
        help="only these of the spec's controllers and Gamma variants (e.g. adaptive)",
    )
    parser.add_argument(
        "--no-progress", action="store_false", dest="progress", help="no progress bar"
    )
    parser.set_defaults(func=sweep)


def sweep(args) -> int:
    """Run ``vslib sweep``; see `add_sweep`."""
    with _named_as_flags(SWEEP_FLAGS):
        result = sweeps.run_sweep(
            args.spec,
            runs=args.runs,
            scheduler=args.scheduler,
            workers=args.workers,
            chunk_size=args.chunk_size,
            out=args.out,
            progress=args.progress,
            controllers=None if args.controllers is None else _names(args.controllers),
            out_key="--out",
        )
    summary = result.summary
    print(
        f"sweep: {summary['sweep']}, {summary['n_runs']} runs x {len(summary['variants'])}"
        f" controllers on {summary['workers']} worker(s) ({summary['scheduler']})"
    )
    for label in summary["variants"]:
        rate = summary["success_rate"][label]
        median = summary["time_to_1px_s_median"][label]
        rate_text = "n/a" if rate is None else f"{rate:.3f}"
        median_text = "n/a" if median is None else f"{median:.3g} s"
        print(
            f"  {label}: success rate {rate_text}, median time to"
            f" {summary['tolerance_px']:g} px {median_text},"
            f" statuses {_counts_text(summary['status_counts'][label])}"
        )
    print(
        f"wall time {summary['wall_time_s']:.2f} s, {summary['runs_per_s']:.1f} runs/s"
        f" (start-up {summary['startup_s']:.2f} s)"
    )
    if result.out_dir is not None:
        print(f"written: {result.out_dir}")
    return EXIT_OK


def _names(text):
    """``"adaptive, frozen,"`` as ``["adaptive", "frozen"]``: spaces and empty names
    dropped."""
    return [name.strip() for name in text.split(",") if name.strip()]


def _counts_text(counts) -> str:
    """``{"completed": 8, "left_image": 2}`` as ``completed 8, left_image 2``."""
    return ", ".join(f"{status} {count}" for status, count in counts.items())


def add_notebooks(subparsers) -> None:
    """``vslib notebooks``: run notebooks with papermill, outputs moved in atomically."""
    parser = subparsers.add_parser(
        "notebooks",
        help="run the notebooks of a checkout through papermill",
        description=(
            "Run the notebooks through papermill, one after the other (or -j N at once): "
            "each is named as it "
            "starts and as it ends (with its wall time and the CPU time of its kernel and "
            "the workers it started), a failing one does not stop the others, and every "
            "failure is named at the end (exit 1). Figures go to figures/ (summaries to "
            "figures/summaries/), executed copies to build/notebooks/; with --ci or -p and "
            "no --output-dir, everything of a run goes to build/runs/<name>-<parameters>/ "
            "instead, so the default figures stay as they are. A notebook's files are moved "
            "into place only when it finished."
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
        help="a notebook parameter, VALUE read as a YAML scalar (e.g. -p mode=sampled; "
        "None or null for None); repeatable",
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
    parser.add_argument(
        "-j",
        "--jobs",
        type=int,
        default=1,
        metavar="N",
        help="run N notebooks at once (each in its own kernel; no progress bars), each "
        "kernel's worker pools getting the cores over N (VSLIB_PROCESSES, unless set); "
        "default 1",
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
        jobs=args.jobs,
    )
    return EXIT_OK if all(record.ok for record in records) else EXIT_FAILED


#: The end of ``vslib --help``: examples and the exit codes.
EPILOG = """examples:
  vslib check data/experiments/*.yaml
  vslib run data/experiments/one_point.yaml --mode sampled --out build/runs/A
  vslib sweep data/sweeps/one_point.yaml --runs 200 --out build/sweeps/A
  vslib notebooks 01 --ci

exit codes: 0 done (run: completed, converged or not); 1 a notebook failed;
2 bad input (file, key, value, output folder) or a missing extra, named;
3 run: the run stopped early (left_image, non_finite, ...: see its status);
130 interrupted once started (Ctrl-C; the outputs are left as they were); 141 the
output's reader closed the pipe (| head)."""


def _version():
    try:
        return importlib.metadata.version("vslib")
    except importlib.metadata.PackageNotFoundError:  # imported from a checkout, not installed
        return "(not installed)"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vslib",
        description="Adaptive visual servoing with an uncalibrated eye-in-hand camera (Wang,"
        " Liu and Zhou, IEEE T-RO 2008): check and run its experiments, run Monte-Carlo"
        " sweeps and the notebooks.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"vslib {_version()}")
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    add_check(subparsers)
    add_run(subparsers)
    add_sweep(subparsers)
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
    except KeyboardInterrupt:  # Ctrl-C: the outputs are as they were (atomic_directory)
        print(f"vslib {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def _stdout_is_broken() -> bool:
    """True if this process's standard output is a pipe whose reader has left (``poll``
    reports an error on it; where there is no ``poll``, any broken pipe counts)."""
    if not hasattr(select, "poll"):
        return True
    try:
        poller = select.poll()
        poller.register(sys.stdout.fileno(), select.POLLOUT)
        return any(events & select.POLLERR for _, events in poller.poll(0))
    except (AttributeError, OSError, ValueError):  # no file behind sys.stdout
        return False


def entry_point() -> None:
    """The ``vslib`` command and ``python -m vslib``: `main`, then exit with its code.

    When the reader of the output leaves (``vslib check ... | head -1``) the command
    stops quietly with `EXIT_BROKEN_PIPE`, and its standard output is pointed at the null
    device so that nothing more is written at exit; a broken pipe elsewhere is an error.
    """
    try:
        code = main()
        sys.stdout.flush()
    except BrokenPipeError:
        if not _stdout_is_broken():
            raise
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        code = EXIT_BROKEN_PIPE
    sys.exit(code)


if __name__ == "__main__":
    entry_point()
