"""Run outputs that never look finished when they are not: one experiment run, from a
configuration file to a folder of ``summary.json``, ``arrays.npz`` and its figures.

`atomic_directory` writes into a temporary folder beside the target and moves it into
place only when everything was written; a run that fails or is killed leaves the
previous folder (or none) as it was, never a truncated figure or a summary beside a mix
of old and new files. `run_experiment` is what ``vslib run`` does.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import matplotlib
import numpy as np

from .checks import summarize
from .config import check_run_length, load_config
from .errors import ConfigError, SimulationInputError, VslibError
from .experiments import build_system
from .figures import (
    LINE_EQUATIONS,
    POINT_EQUATIONS,
    plot_image_error,
    plot_lyapunov_terms,
    plot_normal_error,
    save_figure,
)
from .imagelines import line_errors
from .lyapunov import lyapunov_terms
from .plant_pybullet import SensingOptions, simulate_pybullet
from .simulate import (
    MODES,
    STOP_STATUSES,
    check_seed,
    resolve_duration,
    simulate,
    strict_json,
)
from .systems import LineServoSystem

__all__ = [
    "RUN_FILES",
    "RUN_MODES",
    "SUMMARY_FILE",
    "OUTPUT_KINDS",
    "SWEEP_FILES",
    "RunOutcome",
    "RunStoppedError",
    "SummaryError",
    "atomic_directory",
    "check_notebook_parameters",
    "check_output_folder",
    "describe_run",
    "file_in_the_way",
    "require_completed",
    "run_experiment",
    "seconds",
    "write_summary",
]

#: Modes of ``vslib run``: the exact plant, continuous or sampled, and the pybullet plant.
RUN_MODES = (*MODES, "pybullet")
#: The file name of a notebook's one summary inside its ``output_dir``. The notebook
#: runner (`vslib.runner`, its ``SUMMARY_NAME``) moves this file to
#: ``<target>/summaries/<notebook>.json``; ``make figures`` keeps it as
#: ``figures/summaries/<notebook>.json``. It is also the summary of a ``vslib run`` or
#: ``vslib sweep`` folder.
SUMMARY_FILE = "summary.json"
#: The figures of a ``vslib run`` folder (`run_experiment`), each as PDF and PNG.
RUN_FIGURES = ("image_error", "lyapunov")
#: Every file a ``vslib run`` folder can hold: what `check_output_folder` lets an output
#: replace.
RUN_FILES = (
    SUMMARY_FILE,
    "arrays.npz",
    *(f"{name}.{suffix}" for name in RUN_FIGURES for suffix in ("pdf", "png")),
)


#: The table, the spec as run and the experiment file of a ``vslib sweep`` folder
#: (`vslib.sweeps`).
SWEEP_TABLE_FILE, SWEEP_SPEC_FILE, SWEEP_EXPERIMENT_FILE = (
    "results.parquet",
    "sweep.yaml",
    "experiment.yaml",
)
#: Every file a ``vslib sweep`` folder holds.
SWEEP_FILES = (SWEEP_TABLE_FILE, SWEEP_SPEC_FILE, SWEEP_EXPERIMENT_FILE, SUMMARY_FILE)
#: The files of each kind of output folder, by the command that writes it
#: (`check_output_folder`).
OUTPUT_KINDS = {"vslib run": RUN_FILES, "vslib sweep": SWEEP_FILES}


def file_in_the_way(path):
    """The first of ``path`` and its parents that exists and is not a folder (a file
    where a folder would have to be made), or None.

    >>> file_in_the_way(Path(__file__) / "sub") == Path(__file__)
    True
    """
    path = Path(path)
    return next((p for p in (path, *path.parents) if p.exists() and not p.is_dir()), None)


def check_output_folder(target, key="out", names=RUN_FILES, keep=(), kind=None):
    """Refuse an output folder whose replacement would lose what vslib did not write.

    An output folder is replaced whole (`atomic_directory`), so ``target`` must be new,
    an empty folder, or an earlier output of the same kind: a folder whose every entry is
    a file of ``names`` (default `RUN_FILES`, a ``vslib run`` folder). It must not be or
    hold the working directory, nor any of the paths ``keep`` (the configuration being
    run), and it must be possible to make: no file may stand where a folder of its path
    would go.

    Parameters
    ----------
    target : str or Path
    key : str
        The name the error gives the value (``"--out"`` for the command line).
    names : iterable of str
        The file names of this kind of output (`vslib.sweeps.SWEEP_FILES` for a sweep).
    keep : iterable of str or Path
        Paths that the replacement must not remove.
    kind : str, optional
        What this output is called in an error (default: the entry of `OUTPUT_KINDS`
        with ``names``, else "this output").

    Returns
    -------
    Path
        ``target``, resolved.

    Raises
    ------
    ConfigError
        Naming ``key``: for a file, or a file where a folder of the path would go; a
        folder with other entries (named; an output of another kind is called so); a
        folder that is or holds the working directory or a path of ``keep``.

    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as folder:
    ...     _ = (Path(folder) / "thesis.tex").write_text("mine")
    ...     check_output_folder(folder)  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    vslib.errors.ConfigError: out: ... holds what vslib did not write (thesis.tex): ...
    """
    names = tuple(names)
    if kind is None:
        kind = next((k for k, v in OUTPUT_KINDS.items() if set(v) == set(names)), None)
    target = Path(target).resolve()
    blocked = file_in_the_way(target)
    if blocked == target:
        raise ConfigError(f"{key}: {target} is a file, not a folder")
    if blocked is not None:
        raise ConfigError(f"{key}: {blocked} is a file, so no folder can be made under it")
    for path, what in [(Path.cwd(), "the working directory"), *((p, None) for p in keep)]:
        path = Path(path).resolve()
        if path == target or target in path.parents:
            raise ConfigError(
                f"{key}: {target} holds {what or path}, which replacing the folder would"
                " remove; give another folder"
            )
    if target.is_dir():
        entries = list(target.iterdir())

        def outside(allowed):
            """The entries that are not a plain file named in ``allowed``."""
            return [
                entry.name
                for entry in entries
                if entry.name not in allowed or not entry.is_file() or entry.is_symlink()
            ]

        def listed(names_):
            names_ = sorted(names_)
            return ", ".join(names_[:3]) + (", ..." if len(names_) > 3 else "")

        others = outside(names)
        if others:
            foreign = outside({name for files in OUTPUT_KINDS.values() for name in files})
            earlier = f"a folder that {kind} wrote" if kind else "an earlier output"
            if foreign:
                raise ConfigError(
                    f"{key}: {target} holds what vslib did not write ({listed(foreign)}): the"
                    f" output replaces its folder whole; give a new or an empty folder, or"
                    f" {earlier}"
                )
            other = next(
                (k for k, files in OUTPUT_KINDS.items() if k != kind and set(others) <= set(files)),
                "another vslib command",
            )
            raise ConfigError(
                f"{key}: {target} is what {other} wrote ({listed(others)}), not an output of"
                f" {kind or 'this kind'}: the output replaces its folder whole; give a new or"
                f" an empty folder, or {earlier}"
            )
    return target


@contextlib.contextmanager
def atomic_directory(target, key="out", names=RUN_FILES, keep=()):
    """A temporary folder beside ``target`` that replaces ``target`` on a clean exit.

    On an exception the temporary folder is removed and ``target`` is left as it was.
    The swap is two renames on one file system; the old folder is removed last. The
    target is checked first (`check_output_folder` with ``key``, ``names`` and ``keep``):
    a file, or a folder with what vslib did not write, is refused.
    """
    target = check_output_folder(target, key, names, keep)
    target.parent.mkdir(parents=True, exist_ok=True)
    partial = Path(tempfile.mkdtemp(prefix=f".{target.name}.partial-", dir=target.parent))
    try:
        yield partial
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(partial, 0o777 & ~umask)  # mkdtemp makes it private; the output is not
    old = None
    if target.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-", dir=target.parent))
        os.replace(target, old / target.name)
    os.replace(partial, target)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


@dataclass
class RunOutcome:
    """What `run_experiment` did: the summary, the output folder (resolved; None when
    nothing was written), whether the run stopped before its duration (a status of
    `vslib.simulate.STOP_STATUSES`), the duration asked (s: given, or the configuration's
    for the mode) and the sampling period of the sampled and pybullet plants (None for a
    continuous run). Those plants step whole periods: a run that completed ends at the
    last one within the duration asked (``summary["duration_s"]``)."""

    summary: dict
    out_dir: Path | None
    stopped: bool
    requested_s: float | None = None
    period_s: float | None = None


def _figures(system, result, directory):
    """The run's figures: the image error (the line's offset and angle) and the terms of
    the Lyapunov function with its rate, (48)/(52)/(54) for points, (68)/(72)/(73) for a line."""
    if result.t.size < 2:
        return []
    if isinstance(system, LineServoSystem):
        errors = line_errors(result.y, result.yd, system.camera.width, system.camera.height)
        error_fig = plot_normal_error(
            result.t, result.y, result.yd, errors["angle_deg"], errors["offset_px"]
        )
        equations = LINE_EQUATIONS
    else:
        error_fig = plot_image_error(result.t, result.y, result.yd)
        equations = POINT_EQUATIONS
    terms = lyapunov_terms(system, result)
    lyapunov_fig = plot_lyapunov_terms(
        result.t,
        terms["kinetic"],
        terms["image"],
        terms["parameter"],
        result.Vdot,
        result.Vdot_predicted,
        equations,
    )
    written = []
    for name, fig in zip(RUN_FIGURES, (error_fig, lyapunov_fig), strict=True):
        written.extend(save_figure(fig, name, directory))
        matplotlib.pyplot.close(fig)
    return written


def describe_run(config, system):
    """Lines that say what a configuration would run (``vslib check``)."""
    feature = system.feature
    kind = "line" if isinstance(system, LineServoSystem) else f"{feature.n_points} point(s)"
    sampled = config.sampled
    return [
        f"experiment {config.experiment}: {kind} on {config.robot} ({system.arm.n} joints)",
        f"{feature.n_params} estimated parameters, frames: k = {system.policy.k}, "
        f"policy {system.policy.name}",
        f"continuous: {config.duration:g} s with the file's gains",
        f"sampled and pybullet: {sampled.duration:g} s, gains x {sampled.gain_scale:g}, "
        f"period {config.sampling_period:g} s, {sampled.substeps} RK4 substeps",
    ]


def run_experiment(
    config, mode="continuous", duration=None, out_dir=None, seed=None, *, out_key="out_dir"
):
    """Load, build, simulate and summarize one experiment; write its outputs atomically.

    Parameters
    ----------
    config : str or Path or ExperimentConfig
        An experiment file of ``data/experiments`` (or a loaded configuration).
    mode : {"continuous", "sampled", "pybullet"}
        The plant. Sampled and pybullet runs use the gains times ``sampled.gain_scale``
        and ``sampled.duration`` (the literal gains are unstable under the hold, see
        `vslib.checks.damping_loop_poles`); pybullet uses the ``sensing`` section.
    duration : float, optional
        Simulated time (s); default the configuration's for the mode.
    out_dir : str or Path, optional
        Where ``summary.json``, ``arrays.npz`` and the figures go, replacing the folder
        (new, empty, or an earlier output: `check_output_folder`); nothing is written
        when None.
    seed : int, optional
        Seed of the pybullet plant's pixel noise (default 0); refused for the other
        plants, which draw none.
    out_key : str
        The name an error about ``out_dir`` gives it (``vslib run``: ``"--out"``).

    Returns
    -------
    RunOutcome
        Its ``summary`` is `vslib.checks.summarize`'s record (every key explained there)
        with ``config``, the file, and ``seed``, that of the pybullet plant's pixel noise
        (None for the other plants); ``summary.json`` adds the simulator's ``info``, and
        ``arrays.npz`` holds the arrays of `vslib.simulate.SimulationResult`.

    Raises
    ------
    VslibError
        For bad input (the configuration, the mode, the duration, the output folder),
        before anything runs.
    """
    if mode not in RUN_MODES:
        raise SimulationInputError(f"mode: must be one of {', '.join(RUN_MODES)}; got {mode!r}")
    if seed is not None and mode != "pybullet":
        raise SimulationInputError(
            f"seed: only the pybullet plant draws pixel noise; a {mode} run is deterministic"
        )
    if seed is not None:
        check_seed(seed)
    if mode == "pybullet" and seed is None:
        seed = 0
    if not hasattr(config, "gains"):
        config = load_config(config)
    system = build_system(config)
    if mode != "continuous":
        system = system.with_gains(config.sampled.gain_scale)
    if duration is not None:
        check_run_length(duration, config.sampling_period, key="duration")
    requested = resolve_duration(system, mode, duration)
    source = getattr(config, "source", None)
    keep = () if source is None else (source,)
    if out_dir is not None:
        check_output_folder(out_dir, out_key, keep=keep)
    if mode == "pybullet":
        result = simulate_pybullet(
            system,
            duration,
            sensing=SensingOptions.from_config(config.sensing),
            seed=int(seed),
        )
    else:
        result = simulate(system, mode=mode, duration=duration)
    summary = summarize(system, result)
    summary["config"] = str(getattr(config, "source", "")) or None
    summary["seed"] = None if seed is None else int(seed)
    if out_dir is not None:
        with atomic_directory(out_dir, out_key, keep=keep) as partial:
            result.save(partial, summary=summary)
            _figures(system, result, partial)
    return RunOutcome(
        summary,
        Path(out_dir).resolve() if out_dir is not None else None,
        result.status in STOP_STATUSES,
        requested_s=requested,
        period_s=None if mode == "continuous" else config.sampling_period,
    )


class RunStoppedError(VslibError, RuntimeError):
    """A run stopped before its duration where a notebook (or a caller) expected it to
    complete; the message carries the status and the simulator's message."""


def check_notebook_parameters(*, mode, duration, modes, **durations):
    """Validate a notebook's papermill parameters with the configuration's errors.

    Parameters
    ----------
    mode : str
        Must be one of ``modes``.
    duration : float or None
        None: the configuration's; else a positive, finite number of seconds (0 and
        negative durations are refused: 0 is not "unset").
    modes : sequence of str
        The modes this notebook runs.
    **durations
        Other duration parameters of the notebook (``line_duration=...``), checked the same.

    Raises
    ------
    ConfigError
        Naming the parameter: ``notebook parameter mode: must be one of ...``.

    Examples
    --------
    >>> check_notebook_parameters(mode="sampled", duration=None, modes=("continuous", "sampled"))
    >>> check_notebook_parameters(mode="bogus", duration=None, modes=("continuous",))
    Traceback (most recent call last):
    ...
    vslib.errors.ConfigError: notebook parameter mode: must be one of continuous; got 'bogus'
    """
    if mode not in modes:
        raise ConfigError(
            f"notebook parameter mode: must be one of {', '.join(modes)}; got {mode!r}"
        )
    for name, value in {"duration": duration, **durations}.items():
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(
                f"notebook parameter {name}: expected seconds (a number) or None, "
                f"got {type(value).__name__}"
            )
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(
                f"notebook parameter {name}: must be positive (None means the "
                f"configuration's duration), got {value}"
            )


def require_completed(result, expect_stop=False, what="the run"):
    """Raise `RunStoppedError` when ``result`` stopped before its duration, unless
    ``expect_stop`` (a notebook parameter) says that a stop is expected.

    Returns the result's status (``"completed"`` or the stop status).
    """
    if result.status in STOP_STATUSES and not expect_stop:
        raise RunStoppedError(
            f"{what} stopped with status {result.status!r}: {result.message} "
            "(set the notebook parameter expect_stop=True if that is what you want to see)"
        )
    return result.status


# -- the one summary of a notebook ----------------------------------------------------
#: Names a run folder may not take: the summary, the runner's own folders.
_RESERVED_RUN_NAMES = {SUMMARY_FILE, "summaries", ".manifests"}
_JSON_TYPES = (str, int, float, bool, type(None))


class SummaryError(VslibError, ValueError):
    """A summary that cannot be written as asked: a key given twice, a value JSON cannot
    hold (the message names its key), a run folder name that is not a plain name."""


def _first_unserializable(value, path):
    """The dotted key and type of the first value of ``value`` that `strict_json` cannot
    write (it converts numpy values, tuples and paths), or None."""
    if isinstance(value, dict):
        for key, item in value.items():
            found = _first_unserializable(item, f"{path}.{key}" if path else str(key))
            if found is not None:
                return found
        return None
    if isinstance(value, np.ndarray) and value.dtype.kind in "biuf":
        return None
    if isinstance(value, (list, tuple, np.ndarray)):
        for index, item in enumerate(value):
            found = _first_unserializable(item, f"{path}[{index}]")
            if found is not None:
                return found
        return None
    if isinstance(value, (*_JSON_TYPES, Path)) or (
        isinstance(value, np.generic) and value.dtype.kind in "biufU"
    ):
        return None
    return path, type(value).__name__


def _check_run_name(name):
    plain = isinstance(name, str) and Path(name).name == name and name not in ("", ".", "..")
    if not plain or name.startswith(".") or name in _RESERVED_RUN_NAMES:
        raise SummaryError(
            f"write_summary: runs: {name!r} is not a plain folder name for a run (no '/', not"
            f" hidden, none of {sorted(_RESERVED_RUN_NAMES)})"
        )


def seconds(value, digits=4):
    """``"3.245 s"`` for a time in seconds, ``"never"`` for None or NaN (a summary's
    ``time_to_1px_s`` of a run that never got there).

    >>> seconds(3.1950000000000003), seconds(None)
    ('3.195 s', 'never')
    """
    if value is None or not math.isfinite(value):
        return "never"
    return f"{value:.{digits}g} s"


def write_summary(output_dir, summary, *, runs=None, **extra):
    """Write a notebook's one summary, ``output_dir/summary.json``, as strict JSON.

    The rule: a notebook writes exactly one summary, with this function, as its last
    step; the notebook runner moves ``output_dir/summary.json`` to
    ``<target>/summaries/<notebook>.json`` (`SUMMARY_FILE`). Numbers keep their full
    precision (round in the prose, not in the file); a number that is not finite is
    written as ``null`` (`vslib.simulate.strict_json`). The file is replaced atomically.

    Parameters
    ----------
    output_dir : str or Path
        The notebook's ``output_dir`` parameter (created if missing).
    summary : mapping
        The record, e.g. from `vslib.checks.summarize` with the notebook's own keys.
        Not modified.
    runs : mapping of str to SimulationResult, optional
        Runs whose arrays to keep: each is saved into ``output_dir/<name>/`` by
        `SimulationResult.save` with its own record only (``arrays.npz`` and the
        status, message, mode, wall time and info that `SimulationResult.load` reads
        back), not a second copy of the summary.
    **extra
        Keys added to the summary (``max_stable_gain_scale=...``); a key that is already
        in ``summary`` is refused rather than overwritten.

    Returns
    -------
    dict
        The summary as written (read back: numpy values as numbers, non-finite as None).

    Raises
    ------
    SummaryError
        For a key in both ``summary`` and ``extra``, a value JSON cannot hold (naming its
        dotted key) or a run name that is not a plain folder name; nothing is written.

    Examples
    --------
    >>> import tempfile, numpy as np
    >>> with tempfile.TemporaryDirectory() as folder:
    ...     write_summary(folder, {"final_error_px": np.float64(0.25)}, rank=np.int64(32))
    {'final_error_px': 0.25, 'rank': 32}
    >>> write_summary(".", {"rank": 3}, rank=4)
    Traceback (most recent call last):
    ...
    vslib.outputs.SummaryError: write_summary: rank: given in the summary and as an extra key
    """
    clashing = sorted(set(map(str, summary)) & set(extra))
    if clashing:
        raise SummaryError(
            f"write_summary: {', '.join(clashing)}: given in the summary and as an extra key"
        )
    record = {**summary, **extra}
    runs = dict(runs or {})
    for name in runs:
        _check_run_name(name)
    found = _first_unserializable(record, "")
    if found is not None:
        raise SummaryError(
            f"write_summary: {found[0]}: a {found[1]} is not a JSON value (convert it to a"
            " number, a string, a list or a dict)"
        )
    text = strict_json(record)
    directory = Path(output_dir)
    directory.mkdir(parents=True, exist_ok=True)
    for name, result in runs.items():
        result.save(directory / name)
    target = directory / SUMMARY_FILE
    handle, partial = tempfile.mkstemp(prefix=f".{SUMMARY_FILE}.", dir=directory)
    try:
        with os.fdopen(handle, "w", encoding="utf-8") as stream:
            stream.write(text)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(partial, 0o666 & ~umask)  # mkstemp makes it private; the summary is not
        os.replace(partial, target)
    except BaseException:
        Path(partial).unlink(missing_ok=True)
        raise
    return json.loads(text)
