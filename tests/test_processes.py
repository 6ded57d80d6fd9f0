"""`vslib.processes`: workers that exit when the process that made the pool is killed
(they used to run their current study to its end, as orphans), and the default number of
workers (``VSLIB_PROCESSES``, else the cores). That the pools compute is tested where they
are used (`in_workers`, `run_sensing_variants`)."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from vslib.errors import ConfigError
from vslib.processes import available_cores, default_processes, resolve_processes

REPO_ROOT = Path(__file__).resolve().parents[1]

PARENT = textwrap.dedent(
    """
    import os, sys, time
    from vslib.processes import worker_pool

    def work(path):
        with open(path, "w") as file:
            file.write(str(os.getpid()))
        time.sleep(60)  # a long study

    if __name__ == "__main__":
        with worker_pool(1) as pool:
            pool.submit(work, sys.argv[1])
            time.sleep(60)
    """
)


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie (exited, not yet reaped by init) counts as gone
    status = Path(f"/proc/{pid}/stat")
    return not (status.exists() and status.read_text().split(")")[-1].split()[0] == "Z")


def _wait(condition, timeout):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(0.05)
    return condition()


@pytest.mark.skipif(sys.platform != "linux", reason="reads /proc")
def test_a_worker_exits_when_its_parent_is_killed(tmp_path):
    script, marker = tmp_path / "parent.py", tmp_path / "worker.pid"
    script.write_text(PARENT)
    parent = subprocess.Popen([sys.executable, str(script), str(marker)], cwd=REPO_ROOT)
    try:
        assert _wait(lambda: marker.exists() and marker.read_text(), 60), "no worker started"
        worker = int(marker.read_text())
        assert _alive(worker)
        parent.send_signal(signal.SIGKILL)  # no clean-up of its own: only the watch can act
        parent.wait(10)
        assert _wait(lambda: not _alive(worker), 10), "the worker outlived its parent"
    finally:
        parent.kill()
        parent.wait(10)
        if marker.exists() and marker.read_text() and _alive(int(marker.read_text())):
            os.kill(int(marker.read_text()), signal.SIGKILL)  # the test failed: clean up


def test_the_default_is_the_environments_else_the_cores(monkeypatch):
    monkeypatch.delenv("VSLIB_PROCESSES", raising=False)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    assert default_processes() == available_cores() == cores
    monkeypatch.setenv("VSLIB_PROCESSES", "")
    assert default_processes() == available_cores()
    monkeypatch.setenv("VSLIB_PROCESSES", " 3 ")
    assert default_processes() == 3
    assert resolve_processes(None) == 3
    assert resolve_processes(2) == 2 and resolve_processes(np.int64(4)) == 4


@pytest.mark.parametrize("text", ["0", "-1", "two", "1.5"])
def test_a_bad_environment_value_is_named(monkeypatch, text):
    monkeypatch.setenv("VSLIB_PROCESSES", text)
    with pytest.raises(ConfigError, match=r"VSLIB_PROCESSES: must be a positive integer.*"):
        default_processes()


@pytest.mark.parametrize("value", [0, -2, True, 1.5, "2"])
def test_a_bad_count_names_its_key(value):
    with pytest.raises(ConfigError, match=r"workers: must be a positive integer \(at least 1\)"):
        resolve_processes(value, "workers")
