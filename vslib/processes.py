"""Process pools for the studies that run several simulations side by side.

`worker_pool` is a `concurrent.futures.ProcessPoolExecutor` with the ``spawn`` start
method (a fresh interpreter per worker: safe from a Jupyter kernel's threads) whose workers
exit when the process that made the pool is gone. Without that, a kernel killed in the
middle of notebook 06 or 05 (``vslib notebooks`` stopped by a signal) left its workers
computing their current study to its end, as orphans.

`default_processes` is how many workers a study starts when its caller does not say:
``VSLIB_PROCESSES`` if set and not empty, else the cores this process may use.
``vslib notebooks -j N`` sets it to the cores over ``N`` in its kernels (`vslib.runner`),
so that notebooks run side by side do not also start a pool each on the same cores.
`run_side_by_side` runs independent calls in such a pool; one process means no pool: the
calls run in the caller's process.
"""

from __future__ import annotations

import multiprocessing
import operator
import os
import threading
from concurrent.futures import ProcessPoolExecutor
from multiprocessing.connection import wait

from vslib.errors import ConfigError

__all__ = [
    "PROCESSES_VARIABLE",
    "available_cores",
    "default_processes",
    "resolve_processes",
    "run_side_by_side",
    "worker_pool",
]

#: Environment variable: the number of worker processes of a study whose caller gives none.
PROCESSES_VARIABLE = "VSLIB_PROCESSES"


def available_cores():
    """The cores this process may run on (its CPU affinity where the system has one; a
    container's CPU quota is not read: set ``VSLIB_PROCESSES`` there).

    >>> available_cores() >= 1
    True
    """
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # no affinity on this system (macOS, Windows)
        return os.cpu_count() or 1


def default_processes(environ=None):
    """Worker processes of a study whose caller gives none: ``VSLIB_PROCESSES`` if it is
    set and not empty, else `available_cores`.

    Parameters
    ----------
    environ : mapping, optional
        Where to read ``VSLIB_PROCESSES``; default this process's environment (the
        notebook runner checks the one its kernels will get).

    Raises
    ------
    ConfigError
        If ``VSLIB_PROCESSES`` is set to anything but a positive integer.

    >>> default_processes({"VSLIB_PROCESSES": " 3 "})
    3
    """
    environ = os.environ if environ is None else environ
    text = environ.get(PROCESSES_VARIABLE, "").strip()
    if not text:
        return available_cores()
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise ConfigError(
            f"{PROCESSES_VARIABLE}: must be a positive integer (at least 1), got {text!r}"
        )
    return value


def resolve_processes(processes, key="processes"):
    """``processes`` as a count of worker processes: None gives `default_processes`.

    Parameters
    ----------
    processes : int or None
        An integer of at least 1 (numpy integers too; not a bool), or None.
    key : str
        The name the error gives the value (``"workers"`` for the sweeps).

    Returns
    -------
    int

    Raises
    ------
    ConfigError
        Naming ``key``, for anything but None or an integer of at least 1, or naming
        ``VSLIB_PROCESSES`` for a bad value there.

    >>> resolve_processes(3)
    3
    """
    if processes is None:
        return default_processes()
    try:
        value = None if isinstance(processes, bool) else operator.index(processes)
    except TypeError:
        value = None
    if value is None or value < 1:
        raise ConfigError(f"{key}: must be a positive integer (at least 1), got {processes!r}")
    return value


def _exit_with_parent():
    """Worker initializer: a daemon thread that ends the worker as soon as its parent (the
    process that made the pool) is gone: it waits on the parent's sentinel, which
    `multiprocessing` gives every child it starts."""
    parent = multiprocessing.parent_process()
    if parent is None:  # not started by multiprocessing: nothing to watch
        return

    def watch():
        wait([parent.sentinel])
        os._exit(1)  # at once, without clean-up: the results have nobody to go to

    threading.Thread(target=watch, name="vslib-parent-watch", daemon=True).start()


def worker_pool(max_workers):
    """A ``spawn`` process pool whose workers exit with the process that made it.

    Parameters
    ----------
    max_workers : int
        Worker processes (a fresh interpreter each). As with any ``spawn`` pool, a script
        calls this under ``if __name__ == "__main__":`` (the workers import the script's
        main module); a notebook needs nothing.

    Returns
    -------
    concurrent.futures.ProcessPoolExecutor
        Its workers wait on their parent's sentinel in a daemon thread and exit once the
        parent is gone (a thread needs the GIL to act, so a worker inside a long call
        that holds it exits when the call returns).
    """
    return ProcessPoolExecutor(
        max_workers=max_workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_exit_with_parent,
    )


def run_side_by_side(calls, processes=None):
    """Run independent ``calls``, ``processes`` at a time, each in a worker of `worker_pool`.

    Parameters
    ----------
    calls : iterable of (function, dict)
        ``function(**kwargs)`` each; ``function`` a module-level function (sent to the
        worker by name) whose arguments and result pickle.
    processes : int, optional
        `resolve_processes` (None: `default_processes`). With 1, or a single call, the
        calls run one after the other in this process and no pool is made. As with any
        ``spawn`` pool, a script calls this under ``if __name__ == "__main__":`` (the
        workers import the script's main module); a notebook needs nothing.

    Returns
    -------
    list
        The results, in the order of ``calls``.

    Raises
    ------
    ConfigError
        For a bad ``processes`` (or ``VSLIB_PROCESSES``).

    >>> run_side_by_side([(pow, {"base": 2, "exp": 5}), (round, {"number": 2.5})], 1)
    [32, 2]
    """
    calls = list(calls)
    processes = resolve_processes(processes)
    if processes == 1 or len(calls) <= 1:
        return [function(**kwargs) for function, kwargs in calls]
    with worker_pool(min(processes, len(calls))) as pool:
        futures = [pool.submit(function, **kwargs) for function, kwargs in calls]
        return [future.result() for future in futures]
