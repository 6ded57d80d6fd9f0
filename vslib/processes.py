"""Process pools for the studies that run several simulations side by side.

`worker_pool` is a `concurrent.futures.ProcessPoolExecutor` with the ``spawn`` start
method (a fresh interpreter per worker: safe from a Jupyter kernel's threads) whose workers
exit when the process that made the pool is gone. Without that, a kernel killed in the
middle of notebook 06 or 05 (``vslib notebooks`` stopped by a signal) left its workers
computing their current study to its end, as orphans.
"""

from __future__ import annotations

import multiprocessing
import os
import threading
from concurrent.futures import ProcessPoolExecutor
from multiprocessing.connection import wait

__all__ = ["worker_pool"]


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
