"""Shared pytest fixtures for vslib."""

import os
from pathlib import Path

import numpy as np
import pytest

# Before anything imports matplotlib: tests and CI have no display. Papermill kernels
# inherit this environment too.
os.environ.setdefault("MPLBACKEND", "Agg")

REPO_ROOT = Path(__file__).resolve().parents[1]

# `make test` installs the pybullet extra and sets this: then a missing extra fails the
# run instead of silently skipping the pybullet and vision tests (their importorskip).
if os.environ.get("VSLIB_REQUIRE_EXTRAS") == "1":
    import pybullet  # noqa: F401
    import skimage  # noqa: F401


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """Path of the repository checkout."""
    return REPO_ROOT


@pytest.fixture
def rng() -> np.random.Generator:
    """A fresh, seeded generator per test, so tests do not depend on their order."""
    return np.random.default_rng(12345)
