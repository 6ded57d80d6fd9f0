"""Process pools for the studies that run several simulations side by side.

`worker_pool` is a `concurrent.futures.ProcessPoolExecutor` with the ``spawn`` start
method (a fresh interpreter per worker: safe from a Jupyter kernel's threads) whose workers
exit when the process that made the pool is gone. Without that, a kernel killed in the
middle of notebook 06 or 05 (``vslib notebooks`` stopped by a signal) left its workers
computing their current study, up to about 15 CPU-seconds each, as orphans.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading
import time
from concurrent.futures import ProcessPoolExecutor

__all__ = ["PARENT_CHECK_INTERVAL_S", "worker_pool"]

#: How often a worker checks that its parent is alive (s).
PARENT_CHECK_INTERVAL_S = 0.5


def _exit_with_parent(parent, interval):
    """Worker initializer: a daemon thread that ends the worker once its parent (the
    process ``parent``) is gone, i.e. once the worker has been re-parented."""

    def watch():
        while os.getppid() == parent:
            time.sleep(interval)
        # at once, without clean-up: the results have nobody to go to
        os.kill(os.getpid(), signal.SIGKILL)

    threading.Thread(target=watch, name="vslib-parent-watch", daemon=True).start()


def worker_pool(max_workers):
    """A ``spawn`` process pool of ``max_workers`` whose workers exit with their parent.

    As with any ``spawn`` pool, a script calls it under ``if __name__ == "__main__":`` (the
    workers import the script's main module); a notebook needs nothing.
    """
    return ProcessPoolExecutor(
        max_workers=max_workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_exit_with_parent,
        initargs=(os.getpid(), PARENT_CHECK_INTERVAL_S),
    )
