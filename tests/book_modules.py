"""The book's scripts (``book/build.py``, ``book/check.py``) as modules for the tests.

They are scripts of the repository, not part of the `vslib` package, so they are loaded
from their files, once per session: ``from book_modules import build, check``.
"""

import importlib.util
import sys
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]


def load_book_module(name):
    """``book/<name>.py`` as the module ``book_<name>``."""
    if f"book_{name}" in sys.modules:
        return sys.modules[f"book_{name}"]
    spec = importlib.util.spec_from_file_location(f"book_{name}", REPO_ROOT / "book" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look themselves up there
    spec.loader.exec_module(module)
    return module


build = load_book_module("build")
check = load_book_module("check")
