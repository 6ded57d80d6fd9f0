"""CI-size runs of the notebooks, made once per test session and shared.

tests/test_notebooks.py checks each run (its summary, its inline figures) and
tests/test_book.py renders the executed copies into the book. The runs use the small
parameters of ``data/ci.yaml`` and go through the runner of ``vslib notebooks``, two
notebooks at a time (the machine has two cores and the notebooks wait on their kernels).

Outputs go to a pytest temporary folder, or to ``$VSLIB_CI_OUTPUT`` when it is set (CI
sets ``build/ci`` and keeps the executed notebooks, figures and screenshots as artifacts).
"""

from __future__ import annotations

import os
from pathlib import Path

from vslib import runner

REPO_ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK_DIR = REPO_ROOT / "notebooks"
CI_PARAMS_PATH = REPO_ROOT / "data" / "ci.yaml"
NOTEBOOK_STEMS = [path.stem for path in sorted(NOTEBOOK_DIR.glob("*.ipynb"))]
JOBS = 2

_RUNS: dict[tuple[Path, str], runner.NotebookRun] = {}


def output_base(tmp_path_factory) -> Path:
    """Folder of this session's CI runs: ``figures/``, ``notebooks/``, ``site/``."""
    configured = os.environ.get("VSLIB_CI_OUTPUT")
    if configured:
        base = Path(configured)
        if not base.is_absolute():
            base = REPO_ROOT / base
        base.mkdir(parents=True, exist_ok=True)
        return base
    return tmp_path_factory.getbasetemp() / "ci-runs"


def wanted_stems(session) -> list[str]:
    """Notebooks the selected tests need: every one for the book, else those named."""
    wanted = set()
    for item in session.items:
        if item.get_closest_marker("browser") is not None:
            return list(NOTEBOOK_STEMS)
        params = getattr(getattr(item, "callspec", None), "params", {})
        if item.get_closest_marker("notebook") is not None and "notebook_path" in params:
            wanted.add(Path(params["notebook_path"]).stem)
    return [stem for stem in NOTEBOOK_STEMS if stem in wanted]


def ci_runs(base: Path, stems) -> dict[str, runner.NotebookRun]:
    """Run (once per session) the notebooks ``stems`` with their CI parameters."""
    base = Path(base)
    missing = [stem for stem in stems if (base, stem) not in _RUNS]
    if missing:
        records = runner.run_notebooks(
            NOTEBOOK_DIR,
            missing,
            ci=True,
            ci_file=CI_PARAMS_PATH,
            output_dir=base / "figures",
            executed_dir=base / "notebooks",
            progress=False,
            jobs=JOBS,
        )
        for stem, record in zip(missing, records, strict=True):
            _RUNS[(base, stem)] = record
    return {stem: _RUNS[(base, stem)] for stem in stems}
