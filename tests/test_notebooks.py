"""Notebooks: committed copies are clean, and each runs end to end on CI parameters.

The parameters for the smoke runs live in ``data/ci.yaml``: a mapping from notebook
stem (``01_one_point``) to the papermill parameters that shrink its full-size defaults.
An entry may carry ``expected_status`` (a string or a list) for a notebook whose
``summary.json`` legitimately reports a status other than ``"converged"``.

The runs go through the runner of ``vslib notebooks`` (tests/notebook_runs.py: once per
session, shared with the book's browser test), so they also check what the runner
promises: the summary moved to ``summaries/<stem>.json``, every figure inline.
"""

import json
from pathlib import Path

import nbformat
import pytest
import yaml
from notebook_runs import ci_runs, output_base, wanted_stems

REPO_ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK_DIR = REPO_ROOT / "notebooks"
CI_PARAMS_PATH = REPO_ROOT / "data" / "ci.yaml"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
NOTEBOOK_IDS = [path.stem for path in NOTEBOOKS]

by_notebook = pytest.mark.parametrize("notebook_path", NOTEBOOKS, ids=NOTEBOOK_IDS)


def load_ci_params() -> dict:
    """Read ``data/ci.yaml``; an empty file counts as no entries."""
    with CI_PARAMS_PATH.open(encoding="utf-8") as stream:
        entries = yaml.safe_load(stream) or {}
    assert isinstance(entries, dict), f"{CI_PARAMS_PATH} must map notebook stems to parameters"
    return entries


@pytest.fixture(scope="module")
def runs(request, tmp_path_factory):
    """The CI-size runs of the selected notebooks (two at a time), made once."""
    base = output_base(tmp_path_factory)
    return base, ci_runs(base, wanted_stems(request.session))


@by_notebook
def test_committed_notebook_is_clean(notebook_path: Path) -> None:
    notebook = nbformat.read(notebook_path, as_version=4)
    nbformat.validate(notebook)

    for index, cell in enumerate(notebook.cells):
        if cell.cell_type != "code":
            continue
        assert not cell.get("outputs"), f"cell {index} has outputs: strip them before commit"
        assert cell.get("execution_count") is None, f"cell {index} has an execution count"

    tagged = [cell for cell in notebook.cells if "parameters" in cell.metadata.get("tags", [])]
    assert len(tagged) == 1, f"expected one cell tagged 'parameters', found {len(tagged)}"
    assert tagged[0].cell_type == "code", "the 'parameters' cell must be a code cell"

    kernelspec = notebook.metadata.get("kernelspec")
    assert kernelspec and kernelspec.get("name"), "notebook metadata needs a kernelspec"


@by_notebook
def test_notebook_has_ci_entry(notebook_path: Path) -> None:
    assert CI_PARAMS_PATH.exists(), f"{CI_PARAMS_PATH.relative_to(REPO_ROOT)} is missing"
    entries = load_ci_params()
    assert notebook_path.stem in entries, f"no entry for {notebook_path.stem} in data/ci.yaml"
    assert isinstance(entries[notebook_path.stem] or {}, dict)


def _parameter_names(path: Path) -> list[str]:
    """The names the ``parameters`` cell of the notebook at ``path`` assigns, in order."""
    import ast

    notebook = nbformat.read(path, as_version=4)
    cells = [c for c in notebook.cells if "parameters" in c.metadata.get("tags", [])]
    assert len(cells) == 1, f"{path.name}: {len(cells)} cells tagged parameters"
    tree = ast.parse(cells[0].source)
    return [node.targets[0].id for node in tree.body if isinstance(node, ast.Assign)]


def test_the_readme_lists_each_notebooks_parameters() -> None:
    """The README's table of parameters is the notebooks' (it had gone stale for 05-08)."""
    readme = (REPO_ROOT / "README.md").read_text(encoding="utf-8")
    listed = {}
    for line in readme.splitlines():
        parts = [part.strip() for part in line.strip().strip("|").split("|")]
        if len(parts) == 2 and parts[0].strip("`") in NOTEBOOK_IDS:
            listed[parts[0].strip("`")] = [name.strip(" `") for name in parts[1].split(",")]
    assert set(listed) == set(NOTEBOOK_IDS), "the README's parameter table misses notebooks"
    for path in NOTEBOOKS:
        assert listed[path.stem] == _parameter_names(path), path.stem
    stops = [path.stem for path in NOTEBOOKS if "expect_stop" in _parameter_names(path)]
    assert "In notebooks 01-05 a run that stops early" in readme
    assert stops == NOTEBOOK_IDS[:5]


def test_ci_entries_name_existing_notebooks() -> None:
    if not CI_PARAMS_PATH.exists():
        pytest.skip("data/ci.yaml does not exist yet")
    stale = sorted(set(load_ci_params()) - set(NOTEBOOK_IDS))
    assert not stale, f"data/ci.yaml has entries for missing notebooks: {stale}"


#: summary.json keys that the issues name: a contract with checks outside the project.
POINT_KEYS = (
    "experiment mode duration_s final_error_px time_to_1px_s V_initial V_final "
    "V_max_rise_rel vdot_identity_max_rel_error min_rank_A min_rank_dXdq "
    "identifiability_rank n_params n_frames wall_time_s status"
).split()
REQUIRED_KEYS = {
    "01_one_point": POINT_KEYS,
    "02_three_points": [*POINT_KEYS, "max_final_error_px", "final_joint_error"],
    "03_line": [
        *(k for k in POINT_KEYS if k not in ("min_rank_A", "min_rank_dXdq")),
        "final_normal_error",
        "final_offset_error_px",
        "final_angle_error_deg",
        "n_params_paper",
        "rank_paper",
        "n_params_minimal",
        "rank_minimal",
    ],
    "04_six_dof": POINT_KEYS,
    "08_identifiability": [
        "status",
        "rank_stored",
        "rank_generic",
        "time_to_reprojection_1px_s",
        "reprojection_error_px_end",
        "time_to_1px_s",
        "V_max_rise_rel",
    ],
    "05_pybullet": [
        *POINT_KEYS,
        "render_ms_median",
        "realtime_factor",
        "centroid_error_px",
        "line_normal_error",
    ],
    "06_baselines": [
        "status",
        "controllers",
        "gamma_sweep",
        "timing",
        "roa_success_rate",
        "p3p_wrong_pose_rate",
        "p3p_starts",
    ],
    "07_robustness": [
        "n_runs",
        "success_rate",
        "time_to_1px_s_median",
        "time_to_1px_s_p90",
        "status_counts",
        "wall_time_s",
        "runs_per_s",
    ],
}


def _has(record, keys, where):
    missing = [key for key in keys if key not in record]
    assert not missing, f"{where} lacks the keys {missing}"


def _contract_06(summary):
    run_keys = ["time_to_1px_s", "final_error_px", "status"]
    for name in ("adaptive", "frozen", "calibrated", "ibvs_true", "ibvs_wrong"):
        _has(summary["controllers"], [name], "controllers")
        keys = [*run_keys, "reprojection_error_px_start", "reprojection_error_px_end"]
        _has(summary["controllers"][name], keys, f"controllers.{name}")
    assert summary["gamma_sweep"], "gamma_sweep is empty"
    for entry in summary["gamma_sweep"]:
        _has(entry, ["Gamma", "time_to_1px_s", "reprojection_error_px_end"], "gamma_sweep")
    readings = (
        "continuous full_hold_literal hybrid_15ms hybrid_10ms full_hold_rescaled "
        "pybullet_hybrid_15ms pybullet_rescaled"
    ).split()
    for name in readings:
        _has(summary["timing"], [name], "timing")
        _has(summary["timing"][name], run_keys, f"timing.{name}")
    _has(summary["roa_success_rate"], ["adaptive", "frozen"], "roa_success_rate")
    assert summary["p3p_starts"] >= 1


def _contract_07(summary):
    for key in ("success_rate", "time_to_1px_s_median", "time_to_1px_s_p90", "status_counts"):
        _has(summary[key], ["adaptive", "frozen", "calibrated"], key)


def _contract_08(summary):
    for policy in ("time", "motion", "information"):
        _has(summary["rank_stored"], [policy], "rank_stored")
        _has(summary["rank_stored"][policy], list(summary["rank_generic"]), f"rank_stored.{policy}")
    variants = summary["reprojection_error_px_end"]
    assert variants, "no estimator variant"
    for key in ("time_to_reprojection_1px_s", "time_to_1px_s", "V_max_rise_rel"):
        _has(summary[key], list(variants), key)


#: The nested keys that the issues name (a contract with checks outside the project).
NESTED_CONTRACTS = {
    "06_baselines": _contract_06,
    "07_robustness": _contract_07,
    "08_identifiability": _contract_08,
}


def executed_outputs(path: Path) -> list[dict]:
    notebook = nbformat.read(path, as_version=4)
    return [output for cell in notebook.cells for output in cell.get("outputs", [])]


@pytest.mark.notebook
@by_notebook
def test_notebook_runs(notebook_path: Path, runs) -> None:
    base, records = runs
    record = records[notebook_path.stem]
    assert record.ok, f"{notebook_path.name} failed: {record.error} (see {record.executed})"
    parameters = dict(load_ci_params()[notebook_path.stem] or {})
    expected = parameters.pop("expected_status", [])
    allowed = {"converged", *([expected] if isinstance(expected, str) else expected)}

    summary_path = base / "figures" / "summaries" / f"{notebook_path.stem}.json"
    assert summary_path.exists(), "the notebook did not write summary.json into output_dir"
    summary = json.loads(summary_path.read_text(encoding="utf-8"))
    assert summary.get("status") in allowed, (
        f"status {summary.get('status')!r} not in {sorted(allowed)}"
    )
    missing = [key for key in REQUIRED_KEYS.get(notebook_path.stem, ()) if key not in summary]
    assert not missing, f"summary.json lacks the keys {missing}"
    if notebook_path.stem in NESTED_CONTRACTS:
        NESTED_CONTRACTS[notebook_path.stem](summary)


@pytest.mark.notebook
@by_notebook
def test_executed_notebook_shows_its_figures(notebook_path: Path, runs) -> None:
    """Each saved figure is also shown inline (MPLBACKEND=Agg must not reach the kernel)."""
    base, records = runs
    record = records[notebook_path.stem]
    if not record.ok:
        pytest.skip(f"{notebook_path.name} failed (test_notebook_runs says why)")
    saved = [name for name in record.files if name.endswith(".png")]
    outputs = executed_outputs(record.executed)
    inline = [output for output in outputs if "image/png" in output.get("data", {})]
    assert inline, "no figure is shown inline in the executed notebook"
    assert len(inline) >= len(saved), f"{len(saved)} figures saved but {len(inline)} shown inline"
    text = json.dumps(outputs)
    for noise in ("without encryption", "pybullet build time", ".partial-"):
        assert noise not in text, f"{noise!r} reaches the reader in the executed notebook"
