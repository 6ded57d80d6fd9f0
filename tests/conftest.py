"""Shared pytest fixtures for vslib."""

import os
from pathlib import Path

import numpy as np
import pytest
import threadpoolctl

# Before anything imports matplotlib: tests and CI have no display (the notebook runner
# gives its kernels the inline backend whatever this is).
os.environ.setdefault("MPLBACKEND", "Agg")

from vslib.urdf import import_pybullet  # noqa: E402 (after MPLBACKEND: vslib imports matplotlib)

REPO_ROOT = Path(__file__).resolve().parents[1]

# One BLAS thread in the test processes: their matrices are small, and with two pytest
# workers (make test: -n 2) and the notebooks' kernels on two cores, more threads fight.
threadpoolctl.threadpool_limits(limits=1)

# `make test` installs the pybullet extra and sets this: then a missing extra fails the
# run instead of silently skipping the pybullet and vision tests (their importorskip).
# pybullet is imported once here without its "pybullet build time" banner (on stderr), so
# that the tests' own `import pybullet` and importorskip find it quietly.
try:
    import_pybullet()
except ImportError:
    if os.environ.get("VSLIB_REQUIRE_EXTRAS") == "1":
        raise
if os.environ.get("VSLIB_REQUIRE_EXTRAS") == "1":
    import skimage  # noqa: F401


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """Path of the repository checkout."""
    return REPO_ROOT


@pytest.fixture
def rng() -> np.random.Generator:
    """A fresh, seeded generator per test, so tests do not depend on their order."""
    return np.random.default_rng(12345)


def pytest_collection_modifyitems(config, items):
    """With pytest-xdist (``make test`` runs ``-n 2 --dist loadgroup``), every test that
    needs the CI-size notebook runs goes to one worker, so the runs are made once
    (`tests/notebook_runs.py`) while the other worker takes the rest of the suite."""
    if not config.pluginmanager.hasplugin("xdist"):
        return
    for item in items:
        if item.get_closest_marker("notebook") is not None:
            item.add_marker(pytest.mark.xdist_group("notebooks"))


_SUMMARY_LINES = []


def pytest_runtest_logreport(report):
    """Collect the ``summary_line`` properties that tests record (the bad-input tally):
    reports carry them from pytest-xdist's workers to this process."""
    if report.when == "call":
        _SUMMARY_LINES.extend(v for k, v in report.user_properties if k == "summary_line")


def pytest_terminal_summary(terminalreporter):
    for line in _SUMMARY_LINES:
        terminalreporter.write_line(line)
