"""Sweeps (vslib.sweeps, ``vslib sweep``): the spec, the draws, the perturbed systems, the
batched reprojection errors, and the Dask engine on an embedded LocalCluster and on a
scheduler process started here on the loopback address.

The sweeps are tiny (0.3 s simulated, a dozen runs): the engine's agreement with the
single-run simulator is tests/test_batched.py's; here what matters is that the same runs
give the same table whatever the chunks and the workers.
"""

import json
import math
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from vslib import cli, sweeps
from vslib.checks import (
    final_window_max,
    held_out_poses,
    reprojection_errors,
    reprojection_errors_batch,
    time_below,
)
from vslib.config import load_config
from vslib.errors import ConfigError
from vslib.experiments import build_system
from vslib.imagelines import image_line_segment
from vslib.outputs import check_output_folder
from vslib.simulate import simulate
from vslib.systems import LineServoSystem

REPO_ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS = REPO_ROOT / "data" / "experiments"
SWEEPS = REPO_ROOT / "data" / "sweeps"
CONTRACT_KEYS = (
    "n_runs",
    "success_rate",
    "time_to_1px_s_median",
    "time_to_1px_s_p90",
    "status_counts",
    "wall_time_s",
    "runs_per_s",
)

#: A tiny sweep of experiment A: every quantity perturbed at once, every controller.
TINY = {
    "sweep": "tiny",
    "experiment": str(EXPERIMENTS / "one_point.yaml"),
    "runs": 12,
    "seed": 3,
    "design": "joint",
    "controllers": ["adaptive", "frozen", "calibrated"],
    "Gamma_variants": {"small": 50.0},
    "duration": 0.3,
    "chunk_size": 5,
    "success": {"tolerance_px": 150.0},
    "reprojection": {"poses": 8},
    "uncertainty": {
        "intrinsics_pct": {"low": 0.0, "high": 20.0},
        "T_hat_rotation_deg": {"low": 0.0, "high": 10.0, "axis": "optical"},
        "x_hat_offset_m": {"low": 0.0, "high": 0.2},
        "mount_rotation_deg": {"high": 2.0},
        "mount_translation_m": {"high": 0.01},
        "feature_offset_m": {"high": 0.01},
        "joint_offset_rad": {"high": 0.03},
    },
}


def write_spec(folder, name="tiny.yaml", **changes):
    path = Path(folder) / name
    path.write_text(yaml.safe_dump({**TINY, **changes}), encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def tiny_spec(tmp_path_factory):
    return write_spec(tmp_path_factory.mktemp("spec"))


@pytest.fixture(scope="module")
def synchronous(tiny_spec):
    """The tiny sweep, one chunk after the other in this process (one worker)."""
    return sweeps.run_sweep(tiny_spec, scheduler="synchronous", chunk_size=5, progress=False)


def assert_same_tables(first, second):
    """Identical tables: the same runs, draws, statuses, messages and flags, and the same
    numbers to the last bit (a run's numbers do not depend on the batch it is in:
    `vslib.batched.MIN_BATCH`)."""
    assert list(first) == list(second) == list(sweeps.COLUMNS)
    for name in sweeps.COLUMNS:
        a, b = np.asarray(first[name]), np.asarray(second[name])
        if a.dtype == object or b.dtype == object or a.dtype.kind in "biu":
            assert a.tolist() == b.tolist(), name
        else:
            assert np.array_equal(a, b, equal_nan=True), name


# -- the spec ---------------------------------------------------------------------------
@pytest.mark.parametrize("path", sorted(SWEEPS.glob("*.yaml")), ids=lambda p: p.stem)
def test_shipped_specs_load(path):
    spec = sweeps.load_sweep(path)
    assert spec.experiment_path.is_file()
    assert set(spec.controllers) == set(sweeps.CONTROLLERS)
    assert spec.uncertainty.active


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"runz": 3}, "tiny.yaml: runz: unknown key 'runz'"),
        ({"runs": 0}, "tiny.yaml: runs: must be >= 1, got 0"),
        ({"runs": 2.5}, "tiny.yaml: runs: must be an integer"),
        ({"controllers": ["adaptive", "greedy"]}, "tiny.yaml: controllers[1]: must be one of"),
        ({"controllers": ["frozen", "frozen"]}, "controllers: frozen given more than once"),
        ({"controllers": []}, "tiny.yaml: controllers:"),
        ({"Gamma_variants": {"small": -1.0}}, "tiny.yaml: Gamma_variants.small: must be positive"),
        ({"Gamma_variants": {"a b": 1.0}}, "Gamma_variants.a b: 'a b' is not a plain name"),
        ({"uncertainty": {}}, "tiny.yaml: perturbs nothing"),
        (
            {"uncertainty": {"intrinsics_pct": {"low": 5.0, "high": 1.0}}},
            "tiny.yaml: uncertainty.intrinsics_pct.low: must be at most high = 1",
        ),
        (
            {"uncertainty": {"intrinsics_pct": {"high": 150.0}}},
            "tiny.yaml: uncertainty.intrinsics_pct.high: must be at most 99, got 150",
        ),
        (
            {"uncertainty": {"T_hat_rotation_deg": {"high": 5.0, "axis": "z"}}},
            "uncertainty.T_hat_rotation_deg.axis: must be one of",
        ),
        ({"uncertainty": {"mount_shift": {"high": 1.0}}}, "uncertainty.mount_shift: unknown key"),
        ({"success": {"tolerance_px": 0.0}}, "tiny.yaml: success.tolerance_px: must be positive"),
        ({"duration": "1e-1"}, "tiny.yaml: duration: must be a number"),
    ],
)
def test_bad_specs_are_named(tmp_path, changes, message):
    path = write_spec(tmp_path, **changes)
    with pytest.raises(ConfigError) as error:
        sweeps.load_sweep(path)
    assert message in str(error.value)


def test_bad_experiment_and_duration_are_named(tmp_path):
    spec = sweeps.load_sweep(write_spec(tmp_path, experiment="missing.yaml"))
    with pytest.raises(ConfigError, match="missing.yaml: cannot read the file"):
        sweeps.make_job(spec)
    spec = sweeps.load_sweep(write_spec(tmp_path, duration=1.0e6))
    with pytest.raises(ConfigError, match="tiny.yaml: duration: .* at most 100,000"):
        sweeps.make_job(spec)
    with pytest.raises(ConfigError, match="runs: must be an integer in 1..1000000, got 0"):
        sweeps.run_sweep(spec, runs=0, scheduler="synchronous")
    # shorter than one sampling period: the rows said "completed" after no step
    with pytest.raises(ConfigError, match=r"tiny.yaml: duration: 0.001 s is shorter than one"):
        sweeps.run_sweep(spec, runs=1, scheduler="synchronous", overrides={"duration": 0.001})


def test_a_changed_spec_is_validated_again(tiny_spec):
    """``model_copy(update={"seed": -1})`` was not validated (numpy raised at the first
    draw), and SweepSpec had no replace; overrides took top-level keys only."""
    spec = sweeps.load_sweep(tiny_spec)
    with pytest.raises(ConfigError, match=r"tiny.yaml: seed: must be >= 0, got -1"):
        spec.model_copy(update={"seed": -1})
    with pytest.raises(ConfigError, match=r"tiny.yaml: success.tolerance_px: must be positive"):
        spec.replace(**{"success.tolerance_px": 0.0})
    changed = spec.replace(runs=3, success={"tolerance_px": 2.5})
    assert (changed.runs, changed.success.tolerance_px) == (3, 2.5)
    assert changed.success.by_time_s == spec.success.by_time_s  # merged, not replaced
    assert changed.experiment_path == spec.experiment_path and changed.source == spec.source
    result = sweeps.run_sweep(
        spec,
        runs=2,
        scheduler="synchronous",
        progress=False,
        overrides={"success.tolerance_px": 2.5},
    )
    assert result.spec.success.tolerance_px == 2.5


def test_a_misspelled_label_or_quantity_and_a_string_of_controllers_are_named(
    tiny_spec, synchronous
):
    """They gave empty results, a bare KeyError, or the labels f, r, o, z, e, n."""
    table = synchronous.table
    with pytest.raises(ConfigError, match=r"'adaptiv': not a variant of this table .*adaptive"):
        sweeps.times_to_tolerance(table, ["adaptiv"])
    with pytest.raises(ConfigError, match="'adaptiv': not a variant"):
        sweeps.reprojection_pairs(table, ["adaptiv"])
    with pytest.raises(ConfigError, match=r"quantity: 'nope' is not one of intrinsics_pct"):
        sweeps.success_by_size(table, "nope", "adaptive")
    with pytest.raises(
        ConfigError, match=r"controllers: .* got the string 'frozen' \(give \['frozen'\]\)"
    ):
        sweeps.run_sweep(tiny_spec, runs=1, scheduler="synchronous", controllers="frozen")
    assert sweeps.times_to_tolerance(table, ["adaptive"])["adaptive"][1] > 0


# -- the draws and the perturbed systems ------------------------------------------------
def test_a_draw_depends_on_seed_and_index_only(tiny_spec):
    spec = sweeps.load_sweep(tiny_spec)
    first, again = sweeps.draw_run(spec, 7), sweeps.draw_run(spec, 7)
    assert first.sizes == again.sizes
    assert np.array_equal(first.mount_axis, again.mount_axis)
    assert first.sizes != sweeps.draw_run(spec, 8).sizes
    other_seed = sweeps.validate_sweep({**TINY, "seed": 4})
    assert first.sizes != sweeps.draw_run(other_seed, 7).sizes
    assert np.array_equal(first.T_hat_axis, [0.0, 0.0, 1.0])  # about the optical axis
    assert all(0.0 < first.sizes[name] for name in sweeps.UNCERTAINTIES)


def test_the_axes_design_perturbs_one_quantity_per_run():
    spec = sweeps.validate_sweep({**TINY, "design": "axes"})
    axes = set()
    for index in range(40):
        draw = sweeps.draw_run(spec, index)
        nonzero = [name for name, size in draw.sizes.items() if size != 0.0]
        assert nonzero == [draw.axis]
        axes.add(draw.axis)
    assert axes == set(sweeps.UNCERTAINTIES)


def test_rotation_about_is_a_rotation_by_the_angle():
    axis = np.array([1.0, 2.0, 2.0]) / 3.0
    R = sweeps.rotation_about(axis, 30.0)
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-15)
    assert np.allclose(R @ axis, axis)
    assert np.isclose(np.degrees(np.arccos((np.trace(R) - 1.0) / 2.0)), 30.0)


def only(spec, **sizes):
    """A draw of run 0 with the given sizes and every other size 0."""
    draw = sweeps.draw_run(spec, 0)
    return type(draw)(**{**draw.__dict__, "sizes": {n: sizes.get(n, 0.0) for n in draw.sizes}})


@pytest.mark.parametrize("name", ["one_point", "three_points", "line"])
def test_perturbed_systems_equal_the_builders_on_changed_configs(name):
    """A perturbation applied to the base system gives what the builder gives for the
    configuration changed the same way (truth, estimate, goal, start)."""
    config = load_config(EXPERIMENTS / f"{name}.yaml")
    scale = config.sampled.gain_scale
    base = build_system(config, gain_scale=scale)
    spec = sweeps.validate_sweep(TINY)
    draw = only(spec, intrinsics_pct=10.0, T_hat_rotation_deg=3.0, x_hat_offset_m=0.05,
                mount_rotation_deg=0.2, mount_translation_m=0.002, feature_offset_m=0.002,
                joint_offset_rad=0.005)  # fmt: skip
    system, problem = sweeps.perturbed_system(config, base, draw)
    assert problem is None
    estimate = config.camera.initial_estimate
    factors = 1.0 + draw.intrinsics_signs * 0.10
    T_hat = np.array(estimate.T_ce)
    T_hat[:3] = sweeps.rotation_about(draw.T_hat_axis, 3.0) @ T_hat[:3]
    T_ec = config.camera.true.T_ec
    rotation = T_ec.rotation @ sweeps.rotation_about(draw.mount_axis, 0.2)
    # a rotation read back from a file is checked to 1e-6: round-off passes
    changes = {
        "camera.initial_estimate.intrinsics": {
            key: getattr(estimate.intrinsics, key) * factor
            for key, factor in zip(("au", "av", "u0", "v0"), factors, strict=True)
        },
        "camera.initial_estimate.T_ce": T_hat,
        "camera.true.T_ec": {
            "rotation": rotation,
            "translation": T_ec.translation + 0.002 * draw.mount_direction,
        },
        "joints.initial": config.joints.initial + 0.005 * draw.joint_direction,
    }
    if config.kind == "points":
        points = config.features.points
        changes["features.points.true"] = points.true + 0.002 * draw.feature_directions
        changes["features.points.initial_estimate"] = (
            points.initial_estimate + 0.05 * draw.x_hat_directions
        )
    else:
        lines = config.features.lines
        changes["features.lines.true.point"] = lines.true.point + 0.002 * draw.feature_directions[0]
        changes["features.lines.initial_estimate.point"] = (
            lines.initial_estimate.point + 0.05 * draw.x_hat_directions[0]
        )
    expected = build_system(config.replace(changes), gain_scale=scale)
    for field in ("theta", "theta_hat0", "q0", "yd"):
        assert np.allclose(getattr(system, field), getattr(expected, field), rtol=1e-12, atol=1e-12)
    assert np.allclose(system.camera.M, expected.camera.M, rtol=1e-12)


def test_a_draw_out_of_view_is_not_started():
    config = load_config(EXPERIMENTS / "one_point.yaml")
    base = build_system(config, gain_scale=config.sampled.gain_scale)
    draw = only(sweeps.validate_sweep(TINY), feature_offset_m=0.5)
    system, problem = sweeps.perturbed_system(config, base, draw)
    assert problem is not None and "image" in problem  # it leaves the image at the start


def per_pose_reprojection_errors(system, theta_hat, poses):
    """A reference for `reprojection_errors_batch`, pose by pose, against the images the
    true camera gives (`system.measure`, the pinhole projection) instead of the truth's
    parameters."""
    feature = system.feature
    lines = isinstance(system, LineServoSystem)
    errors = np.full(len(poses), np.inf)
    for i, q in enumerate(poses):
        truth, _ = system.measure(q)
        if lines:
            normal = feature.b(q, theta_hat)
            segment = image_line_segment(truth[0], system.camera.width, system.camera.height)
            size = np.hypot(normal[0], normal[1])
            if segment is not None and size > 0:
                ends = np.column_stack([segment, np.ones(2)])
                errors[i] = np.max(np.abs(ends @ normal)) / size
        else:
            homogeneous = feature.homogeneous(q, theta_hat)
            if np.all(homogeneous[:, 2] > 0):
                predicted = homogeneous[:, :2] / homogeneous[:, 2:]
                errors[i] = np.max(np.linalg.norm(predicted - truth, axis=1))
    return errors


@pytest.mark.parametrize("name", ["one_point", "three_points", "line"])
def test_batched_reprojection_errors_equal_a_per_pose_reference(name):
    system = build_system(EXPERIMENTS / f"{name}.yaml")
    poses = held_out_poses(system, count=12, seed=1)
    rng = np.random.default_rng(0)
    scale = np.abs(system.theta_hat0) + 1e-3
    estimates = system.theta_hat0 + 0.3 * scale * rng.standard_normal((6, system.feature.n_params))
    estimates = np.vstack([estimates, system.theta_hat0, system.theta])
    with np.errstate(all="ignore"):
        loop = np.array([per_pose_reprojection_errors(system, e, poses) for e in estimates])
    batch = reprojection_errors_batch(system, estimates, poses)
    # one row of the batch is reprojection_errors
    assert np.array_equal(reprojection_errors(system, estimates[0], poses), batch[0])
    assert np.array_equal(np.isinf(loop), np.isinf(batch))
    finite = np.isfinite(loop)
    assert finite.mean() > 0.5
    assert np.allclose(batch[finite], loop[finite], rtol=1e-9, atol=1e-9)
    assert np.all(batch[-1] < 1e-9)  # the truth reprojects exactly


def test_a_bad_vslib_processes_only_matters_to_the_embedded_cluster(
    tiny_spec, synchronous, monkeypatch
):
    """The default worker count is read where a LocalCluster is made: a synchronous run
    does not read it; an explicit bad count is refused whatever the scheduler."""
    monkeypatch.setenv("VSLIB_PROCESSES", "many")
    again = sweeps.run_sweep(tiny_spec, scheduler="synchronous", chunk_size=5, progress=False)
    assert_same_tables(again.table, synchronous.table)
    with pytest.raises(ConfigError, match="VSLIB_PROCESSES: must be a positive integer"):
        sweeps.run_sweep(tiny_spec, progress=False)
    with pytest.raises(ConfigError, match="VSLIB_PROCESSES: must be a positive integer"):
        with sweeps.sweep_client():
            pass
    # not read for an existing cluster (an address) or a client given
    assert not sweeps._in_this_process("tcp://127.0.0.1:8786", None, None)
    assert not sweeps._in_this_process(None, object(), None)
    with pytest.raises(ConfigError, match="workers: must be a positive integer"):
        sweeps.run_sweep(tiny_spec, workers=0, progress=False)


@pytest.mark.parametrize("scheduler", ["synchronous", "tcp://127.0.0.1:1"])
def test_workers_beside_a_scheduler_are_refused(tiny_spec, scheduler, monkeypatch):
    """``workers`` sizes the embedded cluster only; beside a scheduler it was ignored."""
    monkeypatch.setattr(sweeps, "_open_client", lambda *a: pytest.fail("a client was opened"))
    reason = "in this process" if scheduler == "synchronous" else "own workers run the chunks"
    with pytest.raises(ConfigError, match="workers: only for the embedded cluster") as error:
        sweeps.run_sweep(tiny_spec, runs=2, scheduler=scheduler, workers=2, progress=False)
    assert reason in str(error.value)
    with pytest.raises(ConfigError, match=f"not with scheduler={scheduler!r}"):
        with sweeps.sweep_client(scheduler, 1):
            pass


@pytest.mark.parametrize(
    ("client", "scheduler", "workers", "message"),
    [
        ("synchronous", "tcp://127.0.0.1:1", None, "beside client='synchronous'"),
        ("synchronous", None, 2, "workers: 2 beside client='synchronous'"),
        (object(), "synchronous", None, "scheduler: 'synchronous' beside a Dask client"),
        ("local", None, None, "client: a Dask client or 'synchronous'"),
    ],
)
def test_a_client_against_its_scheduler_or_workers_is_refused(
    tiny_spec, monkeypatch, client, scheduler, workers, message
):
    """Before: the sweep ran on the client and the summary named the scheduler given."""
    monkeypatch.setattr(sweeps, "_run_synchronous", lambda *a: pytest.fail("the sweep ran"))
    with pytest.raises(ConfigError, match=re.escape(message)):
        sweeps.run_sweep(
            tiny_spec, scheduler=scheduler, workers=workers, client=client, progress=False
        )


def test_the_summary_names_an_embedded_cluster_local_however_it_was_opened():
    """A client of a cluster made here (run_sweep's own, or sweep_client's) is "local",
    not the throwaway address of its scheduler; an existing cluster keeps its address."""

    class Client:
        def __init__(self, cluster):
            self.cluster = cluster

    from distributed import LocalCluster

    local = LocalCluster.__new__(LocalCluster)  # the type is what counts: none is started
    info = {"address": "tcp://127.0.0.1:45919", "workers": {"a": {}, "b": {}}}
    assert sweeps._where(Client(local), None, info) == {"scheduler": "local", "workers": 2}
    given = sweeps._where(Client(None), "tcp://head:8786", info)
    assert given == {"scheduler": "tcp://head:8786", "workers": 2}
    assert sweeps._where(Client(None), None, info)["scheduler"] == "tcp://127.0.0.1:45919"
    # a client of a cluster on other machines (SLURM, Kubernetes, ...) is not "local"
    remote = sweeps._where(Client(object()), None, info)
    assert remote["scheduler"] == "tcp://127.0.0.1:45919"


def test_notebook_07s_pattern_with_one_worker_runs_here(tiny_spec, synchronous):
    """``sweep_client(None, 1)`` gives ``"synchronous"``, and `run_sweep` with the same
    ``scheduler`` and ``workers`` (as notebook 07 passes them) takes it: ``workers`` was
    the caller's, beside no scheduler."""
    with sweeps.sweep_client(None, 1) as client:
        assert client == sweeps.SYNCHRONOUS
        result = sweeps.run_sweep(
            tiny_spec, scheduler=None, workers=1, client=client, chunk_size=5, progress=False
        )
    assert result.summary["scheduler"] == "synchronous"
    assert_same_tables(result.table, synchronous.table)


def test_one_worker_runs_the_chunks_in_this_process(tiny_spec, synchronous, monkeypatch):
    """An embedded cluster of one worker would do this process's work after its start-up:
    ``workers=1`` (given, or the default through ``VSLIB_PROCESSES``) runs the chunks here,
    and `sweep_client` opens nothing for it."""

    def no_cluster(scheduler, workers):
        raise AssertionError("a cluster was started")

    monkeypatch.setattr(sweeps, "_open_client", no_cluster)
    one = sweeps.run_sweep(tiny_spec, workers=1, chunk_size=5, progress=False)
    assert one.summary["scheduler"] == "synchronous" and one.summary["workers"] == 1
    assert_same_tables(one.table, synchronous.table)
    with sweeps.sweep_client(workers=1) as client:
        assert client == "synchronous"
    monkeypatch.setenv("VSLIB_PROCESSES", "2")  # the client decides, not the default
    given = sweeps.run_sweep(tiny_spec, client=client, chunk_size=5, progress=False)
    assert given.summary["scheduler"] == "synchronous"
    with pytest.raises(AssertionError, match="a cluster was started"):
        sweeps.run_sweep(tiny_spec, chunk_size=5, progress=False)
    monkeypatch.setenv("VSLIB_PROCESSES", "1")
    with sweeps.sweep_client() as client:
        assert client == "synchronous"
    assert not sweeps._in_this_process("tcp://127.0.0.1:8786", None, 1)  # a cluster's
    with pytest.raises(ConfigError, match="client: a Dask client or 'synchronous'"):
        sweeps.run_sweep(tiny_spec, client="local", progress=False)


# -- the Dask engine --------------------------------------------------------------------
def test_local_cluster_gives_the_synchronous_table(tiny_spec, synchronous, tmp_path, monkeypatch):
    """The default engine (an embedded LocalCluster of ``VSLIB_PROCESSES`` = 2 worker
    processes, whatever the cores), other chunks. Its workers run without the memory trim
    of Dask's nanny (`MALLOC_TRIM_SETTING`)."""
    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_", raising=False)
    monkeypatch.setenv("VSLIB_PROCESSES", "2")
    environments = []
    open_client = sweeps._open_client

    def open_and_read_environment(scheduler, workers):
        client, closing = open_client(scheduler, workers)
        environments.append(client.run(os.environ.get, "MALLOC_TRIM_THRESHOLD_"))
        return client, closing

    monkeypatch.setattr(sweeps, "_open_client", open_and_read_environment)
    result = sweeps.run_sweep(tiny_spec, chunk_size=4, out=tmp_path / "out", progress=False)
    assert len(environments) == 1 and len(environments[0]) == 2
    assert set(environments[0].values()) == {None}
    assert result.summary["workers"] == 2 and result.summary["scheduler"] == "local"
    assert result.summary["n_chunks"] == 3 and synchronous.summary["n_chunks"] == 3
    assert_same_tables(result.table, synchronous.table)
    assert_same_tables(sweeps.read_table(tmp_path / "out"), synchronous.table)
    summary = json.loads((tmp_path / "out" / "summary.json").read_text(encoding="utf-8"))
    assert all(key in summary for key in CONTRACT_KEYS)
    assert summary["n_runs"] == 12
    variants = ["adaptive", "frozen", "calibrated", "adaptive_small"]
    assert summary["variants"] == variants
    for key in ("success_rate", "time_to_1px_s_median", "time_to_1px_s_p90", "status_counts"):
        assert list(summary[key]) == variants
    written = sweeps.load_sweep(tmp_path / "out" / sweeps.SPEC_FILE)
    assert written.experiment_path == tmp_path / "out" / sweeps.EXPERIMENT_FILE
    original = sweeps.load_sweep(tiny_spec)
    assert written.model_dump(exclude={"experiment"}) == original.model_dump(exclude={"experiment"})
    assert written.runs == 12
    assert sweeps.make_job(written).key  # the folder can be run again


def test_table_rows_and_columns(synchronous):
    table = synchronous.table
    assert len(table["run"]) == 12 * 4
    assert table["run"].tolist() == [i for i in range(12) for _ in range(4)]
    assert set(table["status"]) <= set(sweeps.SWEEP_STATUSES)
    calibrated = table["variant"] == "calibrated"
    frozen = table["variant"] == "frozen"
    started = table["status"] != sweeps.NOT_STARTED
    assert np.all(table["reprojection_error_px_end"][calibrated & started] < 1e-6)
    # a frozen estimate ends where it started
    assert np.allclose(
        table["reprojection_error_px_end"][frozen & started],
        table["reprojection_error_px_start"][frozen & started],
    )
    assert np.all(table["Gamma"][table["variant"] == "adaptive_small"] == 50.0)
    success = table["success"]
    assert np.all(table["status"][success] == "completed")
    assert np.all(table["final_error_px"][success] < 150.0)


def test_a_chunk_is_the_same_alone(tiny_spec, synchronous):
    job = sweeps.make_job(sweeps.load_sweep(tiny_spec))
    part = sweeps.run_chunk(job, 7, 9)["columns"]
    rows = (synchronous.table["run"] >= 7) & (synchronous.table["run"] < 9)
    assert_same_tables(part, {name: values[rows] for name, values in synchronous.table.items()})


@pytest.fixture(scope="module")
def scheduler_address(tmp_path_factory):
    """A Dask scheduler and one worker, real processes on 127.0.0.1, started here."""
    folder = tmp_path_factory.mktemp("dask")
    scheduler_file = folder / "scheduler.json"
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO_ROOT), os.environ.get("PYTHONPATH")])),
    }
    dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    logs = [open(folder / name, "w") for name in ("scheduler.log", "worker.log")]  # noqa: SIM115
    processes = [
        subprocess.Popen(
            [
                *dask,
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--no-dashboard",
                "--scheduler-file",
                str(scheduler_file),
            ],
            env=env,
            stdout=logs[0],
            stderr=subprocess.STDOUT,
            cwd=folder,
        )  # fmt: skip
    ]
    try:
        deadline = time.monotonic() + 60.0
        while not scheduler_file.exists() or not scheduler_file.read_text().strip():
            assert processes[0].poll() is None, (folder / "scheduler.log").read_text()
            assert time.monotonic() < deadline, "the scheduler did not start in 60 s"
            time.sleep(0.05)
        address = json.loads(scheduler_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        processes.append(
            subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "distributed.cli.dask_worker",
                    address,
                    "--nthreads",
                    "1",
                    "--nworkers",
                    "1",
                    "--no-nanny",
                    "--no-dashboard",
                    "--host",
                    "127.0.0.1",
                ],
                env=env,
                stdout=logs[1],
                stderr=subprocess.STDOUT,
                cwd=folder,
            )  # fmt: skip
        )
        yield address
    finally:
        stop_processes(processes, scheduler_file)
        for log in logs:
            log.close()


def stop_processes(processes, scheduler_file):
    """Ask the scheduler to shut its cluster down, then end what is left, by pid."""
    from distributed import Client

    if len(processes) > 1:
        try:
            with Client(scheduler_file=str(scheduler_file), timeout="5s") as client:
                client.shutdown()
        except (OSError, TimeoutError):
            pass
    for process in processes:
        try:
            process.wait(timeout=5)
        except subprocess.TimeoutExpired:
            process.terminate()
            try:
                process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


def test_cli_against_a_scheduler_process(
    tiny_spec, synchronous, scheduler_address, tmp_path, capsys
):
    out = tmp_path / "cli"
    argv = ["sweep", str(tiny_spec), "--runs", "20", "--scheduler", scheduler_address]
    code = cli.main([*argv, "--out", str(out), "--chunk-size", "6", "--no-progress"])
    assert code == cli.EXIT_OK
    printed = capsys.readouterr().out
    assert f"written: {out.resolve()}" in printed
    assert sweeps.load_sweep(out / sweeps.SPEC_FILE).runs == 20
    table = sweeps.read_table(out / sweeps.TABLE_FILE)
    assert sorted(set(table["run"].tolist())) == list(range(20))
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["scheduler"] == scheduler_address and summary["n_runs"] == 20
    assert summary["workers"] == 1 and summary["n_chunks"] == 4
    assert all(key in summary for key in CONTRACT_KEYS)
    # the statuses as words, not a Python dict
    counts = summary["status_counts"]["adaptive"]
    assert counts and "{" not in printed
    assert f"statuses {', '.join(f'{k} {n}' for k, n in counts.items())}\n" in printed
    # the first 12 runs are the synchronous sweep's, whatever the runs around them
    first = table["run"] < 12
    assert_same_tables({name: values[first] for name, values in table.items()}, synchronous.table)


def test_cli_bad_input_exits_2(tmp_path, capsys):
    path = write_spec(tmp_path, controllers=["adaptive", "greedy"])
    assert cli.main(["sweep", str(path)]) == cli.EXIT_BAD_INPUT
    assert "tiny.yaml: controllers[1]: must be one of" in capsys.readouterr().err
    good = write_spec(tmp_path, name="good.yaml")
    argv = ["sweep", str(good), "--runs", "0", "--scheduler", "synchronous"]
    assert cli.main(argv) == cli.EXIT_BAD_INPUT
    assert "vslib sweep: error: --runs: must be an integer" in capsys.readouterr().err
    argv = ["sweep", str(good), "--runs", "2", "--chunk-size", "0", "--scheduler", "synchronous"]
    assert cli.main(argv) == cli.EXIT_BAD_INPUT  # the flag, not run_sweep's chunk_size
    assert "error: --chunk-size: must be an integer in 1.." in capsys.readouterr().err
    # a misspelled scheduler is no address (Dask's own ValueError, before: a traceback),
    # refused before the progress bar starts (it printed 0 % before the error)
    argv = ["sweep", str(good), "--runs", "2", "--scheduler", "synchronus"]
    assert cli.main(argv) == cli.EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "--scheduler: 'synchronus' is not an address" in err and "'synchronous'" in err
    assert "0/2" not in err and "%" not in err
    # --workers is for the embedded cluster only
    argv = ["sweep", str(good), "--runs", "2", "--scheduler", "synchronous", "--workers", "2"]
    assert cli.main(argv) == cli.EXIT_BAD_INPUT
    assert "--workers: only for the embedded cluster" in capsys.readouterr().err


def test_a_missing_pyarrow_is_named_before_the_sweep_runs(tiny_spec, tmp_path, monkeypatch):
    import importlib.util

    from vslib.errors import MissingExtraError

    find_spec = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util,
        "find_spec",
        lambda name, *a: None if name == "pyarrow" else find_spec(name, *a),
    )
    monkeypatch.setattr(sweeps, "_run_synchronous", lambda *a: pytest.fail("the sweep ran"))
    with pytest.raises(MissingExtraError, match="needs pyarrow: install the sweeps extra"):
        sweeps.run_sweep(tiny_spec, runs=2, scheduler="synchronous", out=tmp_path / "o")
    assert not (tmp_path / "o").exists()


def test_output_is_atomic(tiny_spec, tmp_path, monkeypatch):
    """A sweep that fails while writing leaves the previous output as it was."""
    out = tmp_path / "out"
    sweeps.run_sweep(tiny_spec, runs=3, scheduler="synchronous", out=out, progress=False)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    # what a sweep writes is an output the next may replace (and nothing else)
    assert set(before) == set(sweeps.SWEEP_FILES)
    assert check_output_folder(out, "out", sweeps.SWEEP_FILES) == out.resolve()
    # a run's output may not replace a sweep's, nor a sweep's a run's, and says why
    with pytest.raises(
        ConfigError,
        match=r"is what vslib sweep wrote \(experiment.yaml, results.parquet, sweep.yaml",
    ):
        check_output_folder(out, "out")
    run_folder = tmp_path / "run"
    run_folder.mkdir()
    (run_folder / "arrays.npz").write_bytes(b"")
    (run_folder / "summary.json").write_text("{}", encoding="utf-8")
    with pytest.raises(
        ConfigError, match=r"is what vslib run wrote \(arrays.npz\), not an output of vslib sweep"
    ):
        sweeps.run_sweep(tiny_spec, runs=2, scheduler="synchronous", out=run_folder)
    shutil.rmtree(run_folder)

    def broken(table, path):
        Path(path).write_bytes(b"PAR1 half a table")
        raise OSError("disk full")

    monkeypatch.setattr(sweeps, "write_table", broken)
    with pytest.raises(OSError, match="disk full"):
        sweeps.run_sweep(tiny_spec, runs=4, scheduler="synchronous", out=out, progress=False)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no partial folder left


def test_a_row_is_its_run_alone(tiny_spec, synchronous):
    """Run 5 of the sweep, rebuilt as a servo system and run by the single-run simulator,
    ends where its adaptive row says (the batch is made from arrays, not from systems)."""
    spec = sweeps.load_sweep(tiny_spec)
    config = load_config(spec.experiment_path)
    base = build_system(config, gain_scale=config.sampled.gain_scale)
    system, problem = sweeps.perturbed_system(config, base, sweeps.draw_run(spec, 5))
    assert problem is None
    result = simulate(system, mode="sampled", duration=spec.duration)
    error = np.linalg.norm(result.y[-1] - result.yd, axis=-1).max()
    row = (synchronous.table["run"] == 5) & (synchronous.table["variant"] == "adaptive")
    assert synchronous.table["status"][row][0] == result.status == "completed"
    assert np.isclose(synchronous.table["final_error_px"][row][0], error, rtol=1e-9)
    assert np.isclose(synchronous.table["stop_time_s"][row][0], result.t[-1])


@pytest.mark.parametrize("runs", [1, 7, 1000, 10_000, 12_345])
@pytest.mark.parametrize("workers", [1, 2, 3])
def test_automatic_chunks_keep_every_worker_busy(runs, workers):
    size = sweeps.auto_chunk_size(runs, workers, n_params=38)
    tasks = math.ceil(runs / size)
    assert size <= sweeps.AUTO_CHUNK
    assert tasks >= min(runs, workers)
    assert size * tasks >= runs > size * (tasks - 1)
    assert sweeps.auto_chunk_size(runs, workers, n_params=107) <= max(50, size)


@pytest.mark.parametrize(("duration", "period"), [(8.0, 0.015), (5.0, 0.027), (0.3, 0.015)])
def test_default_success_is_summarize_s_converged(duration, period):
    """settled_by: time_below <= it exactly when every sample of the last 0.5 s is below
    the tolerance (summarize's "converged"), on random error sequences of the grid."""
    rng = np.random.default_rng(3)
    t = np.arange(math.floor(duration / period + 1e-9) + 1) * period
    by = sweeps.settled_by(duration, period)
    agree = []
    for _ in range(400):
        error = rng.uniform(0.0, 1.0, t.size)
        cut = rng.integers(0, t.size)
        error[cut:] *= 0.5  # often below the tolerance (0.6) from a random sample on
        to_tol = time_below(t, error, 0.6)
        success = to_tol is not None and to_tol <= by + 1e-9
        agree.append(success == (final_window_max(t, error) < 0.6))
    assert all(agree)


# -- two controllers on the same draws ------------------------------------------------
def test_paired_comparison_counts_the_disagreements_and_is_mcnemar_s_exact_test():
    """Against scipy's exact binomial test of the runs where only one succeeded; runs that
    did not start are left out."""
    import scipy.stats

    rng = np.random.default_rng(7)
    runs = 60
    first, second = rng.random(runs) < 0.8, rng.random(runs) < 0.5
    started = np.ones(runs, bool)
    started[[3, 17]] = False
    table = {
        "run": np.repeat(np.arange(runs), 2),
        "variant": np.tile(["frozen", "adaptive"], runs),
        "status": np.repeat(np.where(started, "completed", sweeps.NOT_STARTED), 2),
        "success": np.column_stack([first & started, second & started]).ravel(),
        "time_to_1px_s": np.column_stack(
            [np.where(first, 1.0, np.nan), np.where(second, 1.0 + rng.random(runs), np.nan)]
        ).ravel(),
    }
    result = sweeps.paired_comparison(table, "frozen", "adaptive")
    a, b = first[started], second[started]
    assert result["runs"] == runs - 2
    assert result["only_first"] == np.sum(a & ~b) and result["only_second"] == np.sum(b & ~a)
    assert result["both"] == np.sum(a & b) and result["neither"] == np.sum(~a & ~b)
    disagree = result["only_first"] + result["only_second"]
    low = min(result["only_first"], result["only_second"])
    reference = scipy.stats.binomtest(low, disagree, 0.5).pvalue
    assert result["p_value"] == pytest.approx(reference, rel=1e-12)
    assert result["p_value"] < 0.05  # 0.8 against 0.5 over 58 runs
    # the times of the draws both succeeded on: frozen 1 s, adaptive 1 s + U(0, 1)
    late = (table["time_to_1px_s"][1::2] - 1.0)[started & first & second]
    assert result["first_faster"] == np.sum(late > 0) and result["second_faster"] == 0
    spread = result["time_difference_s"]
    assert spread["median"] == pytest.approx(-np.median(late))
    assert spread["p05"] == pytest.approx(-np.quantile(late, 0.95))
    assert spread["p95"] == pytest.approx(-np.quantile(late, 0.05))
    same = sweeps.paired_comparison(table, "frozen", "frozen")
    assert same["only_first"] == same["only_second"] == 0 and same["p_value"] == 1.0
    assert same["first_faster"] == same["second_faster"] == 0
    assert same["time_difference_s"] == {"median": 0.0, "p05": 0.0, "p95": 0.0}
    table["success"][:] = False
    assert sweeps.paired_comparison(table, "frozen", "adaptive")["time_difference_s"] is None
    with pytest.raises(ValueError, match="calibrated"):
        sweeps.paired_comparison(table, "calibrated", "adaptive")
    twice = {key: np.concatenate([column, column[:2]]) for key, column in table.items()}
    with pytest.raises(ValueError, match=r"variant 'frozen': the runs \[0\] appear more"):
        sweeps.paired_comparison(twice, "frozen", "adaptive")


def test_summary_pairs_each_variant_with_the_adaptive_one(synchronous):
    paired = synchronous.summary["paired_with_adaptive"]
    assert list(paired) == ["frozen", "calibrated", "adaptive_small"]
    for label, record in paired.items():
        assert record == sweeps.paired_comparison(synchronous.table, label, "adaptive")
        assert (
            record["runs"]
            == record["both"] + record["neither"] + record["only_first"] + (record["only_second"])
        )


def test_the_workers_config_file_turns_the_trim_off_as_the_embedded_cluster_does(repo_root):
    """data/dask_workers.yaml, read through DASK_CONFIG by a fresh interpreter, gives the
    setting the embedded cluster uses (`MALLOC_TRIM_SETTING`: None)."""
    path = repo_root / "data" / "dask_workers.yaml"
    # the setting's name comes from here: the fresh interpreters import Dask only
    code = "import sys, dask, distributed; print(repr(dask.config.get(sys.argv[1], 'missing')))"
    command = [sys.executable, "-c", code, sweeps.MALLOC_TRIM_SETTING]
    done = subprocess.run(
        command,
        env={**os.environ, "DASK_CONFIG": str(path)},
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    assert done.stdout.strip() == "None"
    without = subprocess.run(
        command,
        env={k: v for k, v in os.environ.items() if k != "DASK_CONFIG"},
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    assert without.stdout.strip() == "65536"  # Dask's own default, which the file removes


def test_numpy_counts_and_spaced_controller_names_are_taken(tiny_spec, synchronous, capsys):
    """``runs=np.int64(3)`` (a count computed with numpy) is an integer; the command line
    drops the spaces and empty names of ``--controllers`` ("adaptive, frozen,")."""
    result = sweeps.run_sweep(
        tiny_spec,
        runs=np.int64(3),
        chunk_size=np.int64(5),
        scheduler="synchronous",
        progress=False,
    )
    assert result.summary["n_runs"] == 3 and result.summary["chunk_size"] == 5
    assert_same_tables(
        result.table, {k: v[synchronous.table["run"] < 3] for k, v in synchronous.table.items()}
    )
    argv = ["sweep", str(tiny_spec), "--runs", "2", "--scheduler", "synchronous"]
    assert cli.main([*argv, "--controllers", " adaptive, frozen,", "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "2 runs x 2 controllers" in printed and "calibrated" not in printed
