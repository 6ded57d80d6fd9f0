"""Run the notebooks of a checkout through papermill: behind ``vslib notebooks``.

Notebooks are found in a folder given by the caller (``notebooks/`` of the current
directory for the command line), never from paths computed from this file, so the runner
works from any checkout whether or not vslib is installed in editable mode.

Outputs are atomic per notebook. A notebook runs with ``output_dir`` set to a fresh
temporary folder inside its target folder (``.partial-<stem>-<pid>-*``, same file
system); only when it finished are its files moved into place:

* its figures, arrays and other files into the target folder;
* its ``summary.json`` to ``<target>/summaries/<stem>.json``, moved last, after the old
  summary was removed first: a summary therefore never stands beside a mix of old and
  new files, and a run that was killed or failed leaves the previous files untouched;
* the list of what it wrote to ``<target>/.manifests/<stem>.txt``, so that files an
  earlier version of the notebook wrote and this one no longer writes are removed.

A failed notebook leaves its target untouched. The executed copy is written once, when
the run ends (papermill's ``request_save_on_cell_execute=False``), not before and after
every cell: a notebook that failed in a cell has its copy, with the traceback, in
``<executed dir>/failed/<name>``; one whose kernel died, timed out, did not start or was
interrupted has none (its record's ``error`` names the cause), and an older copy there is
removed.

Each record has the notebook's wall time and the CPU time of its kernel and of the worker
processes the kernel waited for (`process_cpu_seconds`, read at shutdown): with ``-j 2``
the wall times grow with the sharing of the cores and the CPU times do not.

The notebooks that start worker processes (05, 06, 07) start, by default,
``VSLIB_PROCESSES`` of them (`vslib.processes.default_processes`). The runner sets it in
the kernels to their share of the cores, the cores over the notebooks run at once
(`kernel_processes`), unless the caller set it: with ``-j 2`` on two cores, 06 runs its
studies one after the other in its kernel, 05 its sensing variants and 07 its sweeps'
chunks (a Dask cluster of one worker would only add its start-up), instead of two
notebooks starting two workers each on the same two cores. The results do not depend on
the number of processes.

The kernels use the inline matplotlib backend, whatever ``MPLBACKEND`` the caller has
(``Agg`` in CI), so the executed copies show every figure. They run with CurveZMQ
transport encryption (the kernelspec of ipykernel supports it), which also keeps
ipykernel's "Kernel is running over TCP without encryption" warning away, and are shut
down without the interrupt that jupyter_client sends first (`kernel_manager_class`).

papermill, nbclient, ipykernel and nbformat come with the ``notebooks`` extra
(``pip install -e '.[notebooks]'``) and are imported only when a notebook runs.
"""

from __future__ import annotations

import asyncio
import functools
import hashlib
import os
import re
import shutil
import sys
import tempfile
import threading
import time
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from vslib.config import read_yaml
from vslib.errors import VslibError
from vslib.outputs import file_in_the_way
from vslib.processes import PROCESSES_VARIABLE, available_cores, default_processes

__all__ = [
    "INLINE_BACKEND",
    "NotebookRun",
    "RunnerError",
    "find_notebooks",
    "inspect_parameters",
    "install_outputs",
    "kernel_environment",
    "kernel_manager_class",
    "kernel_processes",
    "load_ci_parameters",
    "parameter_slug",
    "parse_parameter",
    "plan_outputs",
    "process_cpu_seconds",
    "run_notebook",
    "run_notebooks",
]

#: matplotlib backend of the kernels: figures are shown inline in the executed copies.
INLINE_BACKEND = "module://matplotlib_inline.backend_inline"
#: Kernel the notebooks run on (ipykernel's native kernel: this interpreter).
KERNEL_NAME = "python3"
#: Keys of a ``data/ci.yaml`` entry that are for the tests, not notebook parameters.
CI_ONLY_KEYS = ("expected_status",)
PARTIAL_PREFIX = ".partial-"
MANIFEST_DIR = ".manifests"
SUMMARY_NAME = "summary.json"
DEFAULT_OUTPUT_DIR = "figures"
DEFAULT_EXECUTED_DIR = "build/notebooks"


class RunnerError(VslibError, ValueError):
    """Bad input to the notebook runner: a missing folder, an unknown notebook or
    parameter, a missing extra."""


@dataclass
class NotebookRun:
    """What happened to one notebook."""

    name: str
    seconds: float = 0.0
    #: CPU seconds of the notebook's kernel and of the worker processes it waited for
    #: (read when the kernel is shut down; None where they cannot be read). Unlike
    #: ``seconds``, it does not grow when notebooks share the cores (``-j 2``).
    cpu_seconds: float | None = None
    error: str | None = None
    target: Path | None = None
    executed: Path | None = None
    files: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.error is None


def _require_extra():
    """Import papermill, or say which extra brings it."""
    try:
        import nbformat  # noqa: F401
        import papermill
    except ImportError as error:
        raise RunnerError(
            f"running notebooks needs the 'notebooks' extra ({error.name} is missing): "
            "pip install -e '.[notebooks]'"
        ) from error
    return papermill


def _check_folder(key, folder):
    """Refuse, before any kernel starts, a folder that cannot be made: a file, or a
    path under a file."""
    if folder is None:
        return
    path = Path(folder).resolve()
    blocked = file_in_the_way(path)
    if blocked is not None:
        where = "" if blocked == path else f", so {path} cannot be made"
        raise RunnerError(f"{key}: {blocked} is a file, not a folder{where}")


def find_notebooks(notebook_dir, names=None) -> list[Path]:
    """The notebooks ``notebook_dir/*.ipynb``, sorted, or those named by ``names``.

    A name is a stem (``01_one_point``), a file name (``01_one_point.ipynb``) or a
    unique prefix (``01``).
    """
    directory = Path(notebook_dir)
    if not directory.is_dir():
        problem = "is a file, not a folder" if directory.exists() else "does not exist"
        raise RunnerError(
            f"notebook folder {str(directory)!r} {problem}: run from the root of a "
            "checkout, or give --notebook-dir the folder of the notebooks"
        )
    paths = sorted(directory.glob("*.ipynb"))
    if not paths:
        raise RunnerError(f"no notebooks (*.ipynb) in {str(directory)!r}")
    if not names:
        return paths
    known = {path.stem: path for path in paths}
    chosen = []
    for name in names:
        stem = name[: -len(".ipynb")] if name.endswith(".ipynb") else name
        stem = Path(stem).name
        matches = (
            [known[stem]] if stem in known else [p for s, p in known.items() if s.startswith(stem)]
        )
        if len(matches) != 1:
            what = "is ambiguous" if matches else "is not a notebook"
            raise RunnerError(f"{name!r} {what} in {str(directory)!r} (known: {', '.join(known)})")
        if matches[0] not in chosen:
            chosen.append(matches[0])
    return chosen


def load_ci_parameters(path) -> dict[str, dict]:
    """The small parameters of ``data/ci.yaml``: ``{stem: {name: value}}``, without the
    keys that are for the tests (``expected_status``)."""
    path = Path(path)
    if not path.is_file():
        raise RunnerError(f"--ci needs {str(path)!r}, which does not exist")
    entries = read_yaml(path, what="the CI parameters")[0] or {}  # the bounded reader
    if not isinstance(entries, dict) or not all(
        isinstance(value or {}, dict) for value in entries.values()
    ):
        raise RunnerError(f"{str(path)!r} must map notebook stems to parameter mappings")
    return {
        stem: {k: v for k, v in (value or {}).items() if k not in CI_ONLY_KEYS}
        for stem, value in entries.items()
    }


def parse_parameter(text: str) -> tuple[str, object]:
    """``"KEY=VALUE"`` -> ``(KEY, value)``, the value read as a YAML scalar; ``None``,
    as a notebook's parameters cell writes it, is YAML's ``null`` too.

    >>> parse_parameter("mode=sampled")
    ('mode', 'sampled')
    >>> parse_parameter("duration=2.5")
    ('duration', 2.5)
    >>> parse_parameter("duration=null"), parse_parameter("duration=None")
    (('duration', None), ('duration', None))
    """
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key.isidentifier():
        raise RunnerError(f"-p {text!r}: expected KEY=VALUE with KEY a Python name")
    if raw.strip() == "None":
        return key, None
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError as error:
        raise RunnerError(f"-p {key}: {raw!r} is not a YAML scalar ({error})") from None
    if isinstance(value, (dict, list)):
        raise RunnerError(f"-p {key}: {raw!r} is not a scalar (quote it to pass text)")
    return key, value


def parameter_slug(parameters: dict) -> str:
    """A folder-name fragment for a set of parameters: ``mode-sampled_seed-3``."""
    parts = []
    for key in sorted(parameters):
        value = parameters[key]
        value = Path(value).stem if isinstance(value, str) and "/" in value else value
        parts.append(f"{key}-{value}")
    slug = re.sub(r"[^A-Za-z0-9.+_-]+", "-", "_".join(parts)).strip("-.") or "default"
    if len(slug) > 60:
        digest = hashlib.sha1(slug.encode()).hexdigest()[:8]
        slug = f"{slug[:51]}-{digest}"
    return slug


def inspect_parameters(path) -> dict[str, object]:
    """The parameters that a notebook declares in its cell tagged ``parameters``."""
    papermill = _require_extra()
    try:
        return dict(papermill.inspect_notebook(str(path)))
    except Exception as error:  # unreadable JSON, no kernelspec, no language ...
        raise RunnerError(f"cannot read the parameters of {path}: {_describe(error)}") from error


#: What CI-size runs (``--ci``) put in the kernels' environment unless set: PNG figures only
#: (`vslib.figures.FIGURE_FORMATS_VARIABLE`).
CI_FIGURE_FORMATS = ("VSLIB_FIGURE_FORMATS", "png")
#: Thread counts of the numeric libraries, 1 in the kernels unless already set.
KERNEL_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def kernel_environment(defaults=None, environ=None) -> dict[str, str]:
    """The environment a notebook's kernel starts with: ``environ`` (default this
    process's) with the inline matplotlib backend, and defaults for what it leaves unset.

    ``MPLBACKEND`` is always `INLINE_BACKEND`: ``MPLBACKEND=Agg`` (CI, the tests) would
    otherwise reach the kernels, and the executed copies would show no figure. BLAS gets
    one thread per kernel (`KERNEL_THREAD_VARIABLES`): the notebooks' matrices are small,
    and with two kernels on two cores OpenBLAS's threads fight (a rank study of notebook
    04 took 10 s instead of 0.1 s). ``defaults`` adds variables of the runner's own
    (`CI_FIGURE_FORMATS`, the share of the cores in ``VSLIB_PROCESSES``). A variable that
    is unset, empty or blank gets its default (their readers take those as unset); a
    value the caller set stays. The kernel gets this mapping when it starts
    (`kernel_manager_class`): this process's environment is never changed, so notebooks
    run in threads at once do not see each other's.

    >>> env = kernel_environment({"VSLIB_PROCESSES": "1"}, environ={"OMP_NUM_THREADS": "4"})
    >>> env["OMP_NUM_THREADS"], env["OPENBLAS_NUM_THREADS"], env["VSLIB_PROCESSES"]
    ('4', '1', '1')
    >>> env["MPLBACKEND"] == INLINE_BACKEND
    True
    """
    environment = dict(os.environ if environ is None else environ)
    wanted = dict.fromkeys(KERNEL_THREAD_VARIABLES, "1")
    wanted.update(defaults or {})
    for name, value in wanted.items():
        if not environment.get(name, "").strip():
            environment[name] = value
    environment["MPLBACKEND"] = INLINE_BACKEND
    return environment


#: Serializes the moves into a target folder shared by notebooks that run in parallel.
_INSTALL_LOCK = threading.Lock()


@functools.cache
def kernel_manager_class():
    """The kernel manager of the runner's kernels: jupyter_client's ``AsyncKernelManager``
    without the SIGINT it sends a kernel just before asking it to shut down.

    A notebook that finished leaves its kernel idle, but the signal can still land while
    the kernel handles its last message, and ipykernel then writes "KeyboardInterrupt
    caught in kernel" to the terminal (seen in ``make figures`` on a loaded machine). The
    shutdown request and jupyter_client's SIGTERM and SIGKILL after it are kept: a kernel
    still busy at shutdown (its notebook's run aborted) ignores the request and is
    terminated after half of ``shutdown_wait_time``, then killed, without its exit hooks.

    A kernel starts with the class's ``kernel_env`` as its environment, when set
    (`run_notebook` gives each run a subclass with `kernel_environment`'s mapping), unless
    its caller passed one.
    """
    from jupyter_client.manager import AsyncKernelManager

    class QuietShutdownKernelManager(AsyncKernelManager):
        #: A list, or None: where `shutdown_kernel` appends the kernel's CPU seconds
        #: (`process_cpu_seconds`); `run_notebook` gives each run a subclass with its own.
        cpu_sink = None
        #: A mapping, or None (this process's environment): the kernel's environment.
        kernel_env = None

        async def start_kernel(self, **kw):
            if self.kernel_env is not None:
                kw.setdefault("env", dict(self.kernel_env))
            await super().start_kernel(**kw)

        async def _async_interrupt_kernel(self):
            if self.shutting_down:
                return
            await super()._async_interrupt_kernel()

        async def shutdown_kernel(self, now=False, restart=False):
            if self.cpu_sink is not None and not restart:
                pid = getattr(self.provisioner, "pid", None)
                self.cpu_sink.append(None if pid is None else process_cpu_seconds(pid))
            await super().shutdown_kernel(now=now, restart=restart)

    return QuietShutdownKernelManager


def process_cpu_seconds(pid):
    """User and system CPU seconds of process ``pid`` and of the children it waited for
    (psutil's ``cpu_times``: a kernel's worker processes count once the kernel joined
    them), or None without psutil or when the process cannot be read.

    >>> seconds = process_cpu_seconds(os.getpid())
    >>> seconds is None or seconds > 0
    True
    """
    try:
        import psutil
    except ImportError:
        return None
    try:
        times = psutil.Process(pid).cpu_times()
    except psutil.Error:
        return None
    return times.user + times.system + times.children_user + times.children_system


def _kernel_config(cpu_sink=None, environment=None):
    """Kernel manager configuration: CurveZMQ encryption where the kernelspec offers it,
    and `kernel_manager_class` (a subclass that appends the kernel's CPU seconds to the
    list ``cpu_sink`` and starts the kernel with the environment ``environment``, each
    when given)."""
    from traitlets.config import Config

    config = Config()
    config.KernelManager.transport_encryption = "auto"
    manager = kernel_manager_class()
    attributes = {"cpu_sink": cpu_sink, "kernel_env": environment}
    attributes = {name: value for name, value in attributes.items() if value is not None}
    if attributes:
        manager = type(manager.__name__, (manager,), attributes)
    config.NotebookClient.kernel_manager_class = manager
    return config


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _remove_stale_partials(target: Path, stem: str) -> None:
    """Remove staging folders of ``stem`` left by runs that were killed."""
    for stale in target.glob(f"{PARTIAL_PREFIX}{stem}-*"):
        match = re.match(rf"{re.escape(PARTIAL_PREFIX + stem)}-(\d+)-", stale.name)
        if match and int(match.group(1)) != os.getpid() and not _pid_alive(int(match.group(1))):
            shutil.rmtree(stale, ignore_errors=True)


def _replace(source: Path, destination: Path) -> None:
    """Move ``source`` onto ``destination`` (a file or a folder), replacing it."""
    if destination.is_dir() and not destination.is_symlink():
        shutil.rmtree(destination)
    os.replace(source, destination)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink(missing_ok=True)


def install_outputs(staging, target, stem: str) -> list[str]:
    """Move what a finished notebook wrote into ``staging`` into ``target``.

    The old summary goes first and the new one comes last, so a summary only ever stands
    beside the files of its own run; entries of the previous manifest that this run did
    not write again are removed. Returns the names moved (the summary excluded).
    """
    staging, target = Path(staging), Path(target)
    summaries = target / "summaries"
    manifests = target / MANIFEST_DIR
    summary_source = staging / SUMMARY_NAME
    summary_target = summaries / f"{stem}.json"
    manifest = manifests / f"{stem}.txt"
    names = sorted(p.name for p in staging.iterdir() if p.name != SUMMARY_NAME)
    reserved = {"summaries", MANIFEST_DIR}
    clashing = [name for name in names if name in reserved or name.startswith(PARTIAL_PREFIX)]
    if clashing:
        raise RunnerError(f"{stem} wrote {clashing}, names the runner keeps for itself")
    previous = manifest.read_text(encoding="utf-8").split() if manifest.exists() else []
    others = set()
    for other in manifests.glob("*.txt") if manifests.is_dir() else ():
        if other != manifest:
            others.update(other.read_text(encoding="utf-8").split())

    summary_target.unlink(missing_ok=True)
    for name in names:
        _replace(staging / name, target / name)
    for name in set(previous) - set(names) - others - reserved:
        if "/" not in name and name not in ("", ".", ".."):
            _remove(target / name)
    manifests.mkdir(exist_ok=True)
    partial = manifest.with_suffix(".txt.partial")
    partial.write_text("".join(f"{name}\n" for name in names), encoding="utf-8")
    os.replace(partial, manifest)
    if summary_source.exists():
        summaries.mkdir(exist_ok=True)
        os.replace(summary_source, summary_target)
    return names


def _name_final_paths(notebook_path: Path, staging: Path, target: Path, executed: Path) -> None:
    """In an executed copy, name the folder its files were moved to, not the staging one
    (papermill's injected parameters cell and its metadata)."""
    import nbformat

    notebook = nbformat.read(notebook_path, as_version=4)
    old, new = str(staging.resolve()), str(target.resolve())
    for cell in notebook.cells:
        if "injected-parameters" in cell.metadata.get("tags", []):
            cell.source = cell.source.replace(old, new)
    papermill_metadata = notebook.metadata.get("papermill", {})
    parameters = papermill_metadata.get("parameters", {})
    if parameters.get("output_dir") == old:
        parameters["output_dir"] = new
    if "output_path" in papermill_metadata:
        papermill_metadata["output_path"] = str(executed)
    nbformat.write(notebook, notebook_path)


def _describe(error: BaseException) -> str:
    """One line for a notebook failure (papermill's error names the cell)."""
    ename = getattr(error, "ename", None)
    if ename is not None:
        evalue = str(getattr(error, "evalue", "")).strip().splitlines()
        cell = getattr(error, "exec_count", None)
        where = f" in cell [{cell}]" if cell is not None else ""
        return f"{ename}{where}: {evalue[0] if evalue else ''}".rstrip(": ")
    text = str(error).strip().splitlines()
    return f"{type(error).__name__}: {text[0] if text else ''}".rstrip(": ")


def run_notebook(
    path,
    target,
    executed,
    parameters=None,
    *,
    progress=False,
    kernel_name=KERNEL_NAME,
    environment=None,
) -> NotebookRun:
    """Execute one notebook into ``target`` atomically; never raises for a failed notebook.

    Parameters
    ----------
    path : Path
        The notebook.
    target : Path
        Folder its ``output_dir`` files are moved into when it finished.
    executed : Path
        Path of the executed copy (moved into place when it finished). A notebook that
        failed in a cell keeps its copy, with the traceback, in ``executed.parent /
        "failed"``; one whose kernel died, timed out or did not start has no copy (the
        copy is written once, at the end: an older one there is removed) and its record's
        ``error`` names the cause (``DeadKernelError: ...``).
    parameters : dict, optional
        Papermill parameters, ``output_dir`` excluded (the runner sets it).
    progress : bool
        Show papermill's progress bar.
    kernel_name : str
        The kernelspec.
    environment : mapping, optional
        The kernel's whole environment, used as it is (make it with `kernel_environment`
        to keep the inline backend and the thread counts); default `kernel_environment`
        of this process's.
    """
    papermill = _require_extra()
    environment = kernel_environment() if environment is None else dict(environment)
    # Absolute paths: nothing below depends on the working directory, which stays as it is
    # (the kernel gets its own, the notebook's folder, so notebooks can run in threads).
    path, target, executed = (
        Path(path).absolute(),
        Path(target).absolute(),
        Path(executed).absolute(),
    )
    record = NotebookRun(name=path.name, target=target)
    target.mkdir(parents=True, exist_ok=True)
    executed.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale_partials(target, path.stem)
    staging = Path(
        tempfile.mkdtemp(prefix=f"{PARTIAL_PREFIX}{path.stem}-{os.getpid()}-", dir=target)
    )
    executed_partial = executed.with_name(f"{PARTIAL_PREFIX}{os.getpid()}-{executed.name}")
    params = dict(parameters or {})
    params["output_dir"] = str(staging.resolve())
    cpu_sink = []
    start = time.perf_counter()
    try:
        try:
            papermill.execute_notebook(
                str(path),
                str(executed_partial),
                parameters=params,
                kernel_name=kernel_name,
                progress_bar=progress,
                # one write of the executed copy when the run ends (and papermill's write
                # of a failed run, with its traceback), instead of a write of the whole
                # notebook, figures included, before and after every cell
                request_save_on_cell_execute=False,
                config=_kernel_config(cpu_sink, environment),
                # the kernel's working directory, without papermill's cwd=, which changes
                # the whole process's (a race between parallel notebooks)
                resources={"metadata": {"path": str(path.parent)}},
            )
        except Exception as error:  # a failing notebook must not stop the others
            record.error = _describe(error)
            failed = executed.parent / "failed" / executed.name
            if executed_partial.exists():
                failed.parent.mkdir(exist_ok=True)
                os.replace(executed_partial, failed)
                record.executed = failed
            else:  # no copy of this run: an older run's traceback must not stand for it
                failed.unlink(missing_ok=True)
            return record
        _name_final_paths(executed_partial, staging, target, executed)
        with _INSTALL_LOCK:
            record.files = install_outputs(staging, target, path.stem)
        os.replace(executed_partial, executed)
        (executed.parent / "failed" / executed.name).unlink(missing_ok=True)
        record.executed = executed
        return record
    finally:
        record.seconds = time.perf_counter() - start
        record.cpu_seconds = cpu_sink[-1] if cpu_sink else None
        shutil.rmtree(staging, ignore_errors=True)
        executed_partial.unlink(missing_ok=True)


def _in_worker_thread(function, *args):
    """Run ``function`` in a pool thread, then close the event loop that jupyter_core
    opened for that thread (else it leaks its sockets: a ResourceWarning at exit)."""
    try:
        return function(*args)
    finally:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            try:
                loop = asyncio.get_event_loop()
            except RuntimeError:
                loop = None
        if loop is not None and not loop.is_running() and not loop.is_closed():
            loop.close()
        asyncio.set_event_loop(None)


def _print(*args, stream=None):
    print(*args, file=stream or sys.stdout, flush=True)


def plan_outputs(
    path, *, ci=False, parameters=None, output_dir=None, executed_dir=None, runs_dir="build/runs"
) -> tuple[Path, Path]:
    """Where one notebook's files and executed copy go: ``(target folder, executed path)``.

    >>> plan_outputs(Path("notebooks/01_one_point.ipynb"))
    (PosixPath('figures'), PosixPath('build/notebooks/01_one_point.ipynb'))
    >>> plan_outputs(Path("01_one_point.ipynb"), parameters={"mode": "sampled"})[0]
    PosixPath('build/runs/01_one_point-mode-sampled')
    >>> plan_outputs(Path("01_one_point.ipynb"), ci=True, output_dir="out")
    (PosixPath('out'), PosixPath('out/01_one_point.ipynb'))
    """
    path = Path(path)
    varied = ci or bool(parameters)
    if output_dir is not None:
        target = Path(output_dir)
    elif varied:
        parts = ["ci" if ci else "", parameter_slug(parameters) if parameters else ""]
        target = Path(runs_dir) / f"{path.stem}-{'_'.join(filter(None, parts))}"
    else:
        target = Path(DEFAULT_OUTPUT_DIR)
    if executed_dir is not None:
        executed = Path(executed_dir) / path.name
    elif varied:
        executed = target / path.name
    else:
        executed = Path(DEFAULT_EXECUTED_DIR) / path.name
    return target, executed


def kernel_processes(jobs, cores=None):
    """The worker processes that each of ``jobs`` notebooks run at once may start.

    Notebook 06's studies, 07's sweep workers and 05's sensing variants start, by default,
    ``VSLIB_PROCESSES`` of them (`vslib.processes.default_processes`), which the runner
    sets in the kernels to this: with two notebooks at a time on two cores, a pool per
    notebook would only add processes to start and import, and to share the same cores.

    Parameters
    ----------
    jobs : int
        Notebooks run at once (at least 1).
    cores : int, optional
        Default `vslib.processes.available_cores`.

    Returns
    -------
    int
        ``cores // jobs``, at least 1.

    >>> kernel_processes(2, cores=2), kernel_processes(1, cores=2), kernel_processes(3, cores=8)
    (1, 2, 2)
    """
    cores = available_cores() if cores is None else int(cores)
    return max(1, cores // max(1, int(jobs)))


def run_notebooks(
    notebook_dir,
    names=None,
    *,
    ci=False,
    ci_file=None,
    parameters=None,
    output_dir=None,
    executed_dir=None,
    runs_dir="build/runs",
    progress=None,
    jobs=1,
    stream=None,
) -> list[NotebookRun]:
    """Run notebooks, ``jobs`` at a time (default one after the other); go on past
    failures; return one record each.

    Where outputs go:

    * default parameters: figures into ``output_dir`` (default ``figures/``), executed
      copies into ``executed_dir`` (default ``build/notebooks/``);
    * with ``ci`` or ``parameters`` and no ``output_dir``: everything of one notebook's
      run (figures, summary, executed copy) into ``<runs_dir>/<stem>-<slug>/``, so that
      a variation never overwrites the default figures.

    Parameters are checked against each notebook's ``parameters`` cell: a key that no
    selected notebook declares is an error; a notebook only receives the keys it declares.
    With ``jobs > 1`` that many notebooks run at once (each in its own kernel), without
    progress bars.

    The kernels' environment (`kernel_environment`), unless the caller set these: CI-size
    runs (``ci``) write PNG figures only (`CI_FIGURE_FORMATS`), and the kernels' worker
    pools get their share of the cores (``VSLIB_PROCESSES``: `kernel_processes` of the
    notebooks run at once). This process's environment is left as it is.
    """
    notebooks = find_notebooks(notebook_dir, names)
    parameters = dict(parameters or {})
    if "output_dir" in parameters:
        raise RunnerError("-p output_dir: use --output-dir")
    ci_parameters = {}
    if ci:
        ci_file = (
            Path(ci_file) if ci_file else Path(notebook_dir).resolve().parent / "data" / "ci.yaml"
        )
        ci_parameters = load_ci_parameters(ci_file)
    declared = {path: inspect_parameters(path) for path in notebooks}
    for path, known in declared.items():
        if "output_dir" not in known:
            raise RunnerError(f"{path.name} declares no 'output_dir' parameter")
        unknown = sorted(set(ci_parameters.get(path.stem, {})) - set(known))
        if unknown:
            raise RunnerError(
                f"{ci_file}: {path.stem} has no parameter {unknown} (known: {sorted(known)})"
            )
    for key in parameters:
        if not any(key in known for known in declared.values()):
            names_ = ", ".join(path.stem for path in notebooks)
            raise RunnerError(f"-p {key}: no parameter {key!r} in {names_}")
    if int(jobs) < 1:
        raise RunnerError(f"--jobs must be at least 1, not {jobs}")
    plans = {
        path: plan_outputs(
            path,
            ci=ci,
            parameters=parameters,
            output_dir=output_dir,
            executed_dir=executed_dir,
            runs_dir=runs_dir,
        )
        for path in notebooks
    }
    for path, (target, executed) in plans.items():  # the default folders too (figures/, ...)
        _check_folder("--output-dir" if output_dir else f"{path.stem}'s output folder", target)
        where = "--executed-dir" if executed_dir else f"{path.stem}'s executed copy"
        _check_folder(where, executed.parent)
    if progress is None:
        progress = sys.stderr.isatty() and jobs == 1
    progress = bool(progress) and jobs == 1
    # the kernels' share of the cores, over the notebooks that do run at once
    at_once = min(int(jobs), len(notebooks))
    defaults = {PROCESSES_VARIABLE: str(kernel_processes(at_once))}
    if ci:
        variable, value = CI_FIGURE_FORMATS
        defaults[variable] = value
    environment = kernel_environment(defaults)
    try:  # a bad value of the caller's fails here, not in the middle of a notebook
        processes = default_processes(environment)
    except VslibError as error:
        raise RunnerError(str(error)) from None

    def one(index, path):
        known = declared[path]
        params = dict(ci_parameters.get(path.stem, {}))
        params.update({k: v for k, v in parameters.items() if k in known})
        ignored = sorted(set(parameters) - set(known))
        target, executed = plans[path]
        shown = ", ".join(f"{k}={v!r}" for k, v in params.items()) or "defaults"
        _print(f"[{index}/{len(notebooks)}] {path.name} ({shown}) -> {target}/", stream=stream)
        if ignored:
            _print(f"    (it has no parameter {', '.join(ignored)})", stream=stream)
        record = run_notebook(
            path, target, executed, params, progress=progress, environment=environment
        )
        if record.ok:
            _print(
                f"    {path.name} done in {record.seconds:.1f} s{_cpu_words(record)}: "
                f"{len(record.files)} files; "
                f"executed copy {executed}",
                stream=stream,
            )
        else:
            _print(
                f"    {path.name} FAILED after {record.seconds:.1f} s: {record.error}",
                stream=stream,
            )
            if record.executed:
                _print(f"    executed copy with the traceback: {record.executed}", stream=stream)
        return record

    # The runner never changes the working directory (run_notebook gives each kernel its
    # own); restore it anyway, should a notebook engine change it.
    cwd = os.getcwd()
    started = time.perf_counter()
    if at_once > 1:
        _print(
            f"{at_once} notebooks at a time; the worker pools of each:"
            f" {PROCESSES_VARIABLE}={processes}",
            stream=stream,
        )
    try:
        if jobs == 1:
            records = [one(index, path) for index, path in enumerate(notebooks, 1)]
        else:
            with ThreadPoolExecutor(max_workers=int(jobs)) as pool:
                futures = [
                    pool.submit(_in_worker_thread, one, i, path)
                    for i, path in enumerate(notebooks, 1)
                ]
                try:
                    records = [future.result() for future in futures]
                except BaseException:  # Ctrl-C: no queued notebook starts after it
                    pool.shutdown(wait=False, cancel_futures=True)
                    raise
    finally:
        os.chdir(cwd)
    _print(_outcome_line(records, time.perf_counter() - started), stream=stream)
    for record in records:
        if not record.ok:
            _print(f"  {record.name}: {record.error}", stream=stream)
    return records


def _outcome_line(records, wall):
    """The last line of `run_notebooks`: how many ran or failed, in how many wall
    seconds, and the kernels' CPU seconds where they could be read."""
    count = len(records)
    failed = sum(not record.ok for record in records)
    if failed:
        return f"{failed} of {count} notebook{'s' * (count > 1)} failed ({wall:.1f} s):"
    cpu = [record.cpu_seconds for record in records]
    kernels = "the kernel" if count == 1 else "the kernels"
    cpu_words = f" ({sum(cpu):.1f} CPU-s in {kernels})" if None not in cpu else ""
    done = "the notebook ran" if count == 1 else f"all {count} notebooks ran"
    return f"{done} in {wall:.1f} s{cpu_words}"


def _cpu_words(record):
    return "" if record.cpu_seconds is None else f" ({record.cpu_seconds:.1f} CPU-s)"
