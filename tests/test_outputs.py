"""Tests of `vslib.outputs.write_summary`: a notebook's one summary, strict JSON at full
precision in ``output_dir/summary.json``, the runs' arrays beside it without a second copy
of the summary, and the runner moving the file to ``summaries/<notebook>.json``."""

import json
import math
import os
import stat

import numpy as np
import pytest

from vslib.config import load_config
from vslib.experiments import build_point_system
from vslib.outputs import SUMMARY_FILE, SummaryError, write_summary
from vslib.runner import SUMMARY_NAME, install_outputs
from vslib.simulate import SimulationResult, simulate


def strict_load(path):
    """Parse ``path`` refusing NaN and Infinity (what json.load would silently accept)."""

    def refuse(constant):
        raise AssertionError(f"{path} is not strict JSON: it contains {constant}")

    return json.loads(path.read_text(encoding="utf-8"), parse_constant=refuse)


@pytest.fixture(scope="module")
def short_run(repo_root):
    config = load_config(repo_root / "data" / "experiments" / "one_point.yaml")
    system = build_point_system(config).with_gains(config.sampled.gain_scale)
    return simulate(system, mode="sampled", duration=0.06)


def test_summary_is_strict_json_at_full_precision(tmp_path):
    summary = {
        "time_to_1px_s": 3.7979999999999996,
        "final_error_px": np.float64(0.123456789012345678),
        "rank": np.int64(32),
        "converged": np.bool_(True),
        "V_max_rise_rel_decrease": float("nan"),
        "largest": float("inf"),
        "per_point": np.array([1.5, np.nan]),
        "nested": {"ranks": (1, 2), "path": tmp_path},
    }
    written = write_summary(tmp_path / "out", summary)
    on_disk = strict_load(tmp_path / "out" / SUMMARY_FILE)
    assert on_disk == written
    assert on_disk["time_to_1px_s"] == 3.7979999999999996  # not rounded
    assert on_disk["final_error_px"] == 0.123456789012345678
    assert on_disk["rank"] == 32 and on_disk["converged"] is True
    assert on_disk["V_max_rise_rel_decrease"] is None and on_disk["largest"] is None
    assert on_disk["per_point"] == [1.5, None]
    assert on_disk["nested"] == {"ranks": [1, 2], "path": str(tmp_path)}
    assert math.isnan(summary["V_max_rise_rel_decrease"])  # the caller's dict is untouched


def test_extra_keys_are_added_and_never_overwrite(tmp_path):
    written = write_summary(tmp_path, {"status": "converged"}, max_stable_gain_scale=6e-4)
    assert written == {"status": "converged", "max_stable_gain_scale": 6e-4}
    (tmp_path / SUMMARY_FILE).unlink()
    with pytest.raises(SummaryError, match="status: given in the summary and as an extra"):
        write_summary(tmp_path, {"status": "converged"}, status="completed")
    assert not (tmp_path / SUMMARY_FILE).exists()


def test_a_value_json_cannot_hold_is_named_by_its_key(tmp_path):
    with pytest.raises(SummaryError, match=r"runs\.line\[1\]: a object is not a JSON value"):
        write_summary(tmp_path, {"runs": {"line": [1.0, object()]}})
    with pytest.raises(SummaryError, match="policy: a set"):
        write_summary(tmp_path, {"status": "converged"}, policy={"time"})
    assert list(tmp_path.iterdir()) == []


def test_rewriting_replaces_the_file_with_usual_permissions(tmp_path):
    write_summary(tmp_path, {"final_error_px": 2.0})
    write_summary(tmp_path, {"final_error_px": 1.0})
    assert strict_load(tmp_path / SUMMARY_FILE) == {"final_error_px": 1.0}
    assert sorted(p.name for p in tmp_path.iterdir()) == [SUMMARY_FILE]  # no partial file
    umask = os.umask(0)
    os.umask(umask)
    # a file made by open() would have these; mkstemp's private 0o600 is not kept
    assert stat.S_IMODE((tmp_path / SUMMARY_FILE).stat().st_mode) == 0o666 & ~umask


def test_runs_keep_their_arrays_and_their_own_record_only(tmp_path, short_run):
    summary = {"status": "converged", "final_error_px": 0.5, "max_stable_gain_scale": 6e-4}
    write_summary(tmp_path, summary, runs={"one_point_run": short_run})
    folder = tmp_path / "one_point_run"
    assert sorted(p.name for p in folder.iterdir()) == ["arrays.npz", "summary.json"]
    record = strict_load(folder / "summary.json")
    # the run's record, not a second copy of the notebook's summary (whose "status" of
    # "converged" used to overwrite the simulator's "completed")
    assert set(record) == {"status", "message", "mode", "wall_time_s", "info"}
    assert record["status"] == short_run.status
    loaded = SimulationResult.load(folder)
    assert loaded.status == short_run.status
    for name in SimulationResult.ARRAYS:
        np.testing.assert_array_equal(getattr(loaded, name), getattr(short_run, name))
    assert strict_load(tmp_path / SUMMARY_FILE) == summary


@pytest.mark.parametrize("name", ["a/b", "..", "", ".hidden", SUMMARY_FILE, "summaries"])
def test_run_names_must_be_plain_folder_names(tmp_path, short_run, name):
    with pytest.raises(SummaryError, match="not a plain folder name"):
        write_summary(tmp_path / "out", {"status": "converged"}, runs={name: short_run})
    assert not (tmp_path / "out").exists()


def test_the_runner_moves_the_summary_to_summaries(tmp_path, short_run):
    assert SUMMARY_FILE == SUMMARY_NAME
    staging, target = tmp_path / "staging", tmp_path / "figures"
    target.mkdir()
    written = write_summary(staging, {"status": "converged"}, runs={"one_point_run": short_run})
    moved = install_outputs(staging, target, "01_one_point")
    assert moved == ["one_point_run"]
    assert strict_load(target / "summaries" / "01_one_point.json") == written
    assert not (target / SUMMARY_FILE).exists()
    assert (target / "one_point_run" / "arrays.npz").exists()
