"""Tests of vslib.baselines: the five controllers built from one configuration, the
measures of a run, the grids of data/baselines.yaml and the studies (short runs)."""

import math

import numpy as np
import pytest
import yaml

import vslib.baselines as vb
import vslib.processes
from vslib.control import (
    CalibratedController,
    ClassicalIBVSController,
    FrozenEstimateController,
    PointController,
)
from vslib.errors import ConfigError
from vslib.experiments import build_system
from vslib.identification import generic_regressor, identifiable_error_along
from vslib.simulate import simulate

A = "data/experiments/one_point.yaml"
LINE = "data/experiments/line.yaml"


@pytest.fixture(scope="module")
def grid():
    return vb.load_baselines("data/baselines.yaml")


@pytest.fixture(scope="module")
def small(grid):
    """The grid file with 10 held-out poses (the studies' tests need no more)."""
    return grid.model_copy(update={"held_out_poses": 10})


def test_grid_file_has_the_issue_grids(grid):
    exponents = grid.gamma_sweep.exponents
    assert len(exponents) >= 10 and min(exponents) == -3 and max(exponents) == 6
    assert min(grid.roa.rotation_deg) == 0 and max(grid.roa.rotation_deg) == 180
    assert set(grid.policies) == {"time", "motion"}
    assert len(grid.p3p.points) == 3 and grid.experiment_path("A").exists()


@pytest.mark.parametrize(
    ("change", "key"),
    [
        ({"ibvs": {"lambda": -1.0}}, "ibvs.lambda"),
        ({"ibvs": {"lambda": 1.0, "bogus": 1}}, "ibvs.bogus"),
        ({"roa": {"controllers": ["nobody"]}}, "roa.controllers"),
        ({"gamma_sweep": {"exponents": [0, 1], "duration": 1.0}}, "gamma_sweep.exponents"),
        ({"ibvs": {"lambda": 1.0, "depth": "future"}}, "ibvs.depth"),
        ({"p3p": {"controller": "oracle"}}, "p3p.controller"),
        ({"p3p": {"experiment": "Z"}}, "p3p.experiment"),
        ({"roa": {"mode": "hybrid"}}, "roa.mode"),
    ],
)
def test_bad_grid_file_names_the_key(tmp_path, change, key):
    with open("data/baselines.yaml", encoding="utf-8") as stream:
        raw = yaml.safe_load(stream)
    for section, values in change.items():
        raw[section] = {**raw[section], **values} if section != "ibvs" else values
    path = tmp_path / "baselines.yaml"
    path.write_text(yaml.safe_dump(raw))
    with pytest.raises(ConfigError, match=rf"baselines.yaml: {key}"):
        vb.load_baselines(path)


def test_build_baseline_gives_each_controller_the_same_plant(grid):
    adaptive = build_system(A)
    kinds = {
        "adaptive": PointController,
        "frozen": FrozenEstimateController,
        "calibrated": CalibratedController,
        "ibvs_true": ClassicalIBVSController,
        "ibvs_wrong": ClassicalIBVSController,
    }
    for name, kind in kinds.items():
        system = vb.build_baseline(A, name, ibvs=grid.ibvs)
        assert type(system.controller) is kind
        assert np.array_equal(system.q0, adaptive.q0) and np.array_equal(system.yd, adaptive.yd)
        assert np.array_equal(system.theta, adaptive.theta)
        truth = name in ("calibrated", "ibvs_true")
        expected = adaptive.theta if truth else adaptive.theta_hat0
        assert np.array_equal(system.theta_hat0, expected)
    wrong = vb.build_baseline(A, "ibvs_wrong", ibvs=grid.ibvs).controller
    K_hat, _, x_hat = vb.camera_estimate(A)
    assert np.array_equal(wrong.K_hat, K_hat) and np.array_equal(wrong.x_hat, x_hat)
    scaled = vb.build_baseline(A, "ibvs_true", ibvs=grid.ibvs, gain_scale=1e-3).controller
    assert np.allclose(scaled.Kv, 1e-3 * adaptive.controller.K1)
    swept = vb.build_baseline(A, "adaptive", Gamma=0.01).controller
    assert np.allclose(swept.law.Gamma, 0.01 * np.eye(38))


def test_build_baseline_refuses_ibvs_for_a_line_and_unknown_names(grid):
    assert vb.controller_names(build_system(LINE)) == ["adaptive", "frozen", "calibrated"]
    with pytest.raises(ValueError, match="points only"):
        vb.build_baseline(LINE, "ibvs_true", ibvs=grid.ibvs)
    with pytest.raises(ValueError, match="must be one of"):
        vb.build_baseline(A, "oracle")
    with pytest.raises(ValueError, match="needs the ibvs settings"):
        vb.build_baseline(A, "ibvs_true")


def test_frozen_and_calibrated_runs_keep_their_estimate(grid):
    evaluator = vb.Evaluator(A, n_poses=20)
    for name in ("frozen", "calibrated"):
        system = vb.build_baseline(A, name, ibvs=grid.ibvs)
        record, result = evaluator.run(system, "continuous", 0.2)
        assert np.array_equal(result.theta_hat[-1], system.theta_hat0)
        assert record["estimate_change"] == 0.0
        assert record["reprojection_error_px_start"] == record["reprojection_error_px_end"]
    # the calibrated model reprojects exactly and has no parameter error
    assert record["reprojection_error_px_end"] < 1e-6 and record["parameter_error_end"] < 1e-12
    assert record["identifiable_error_start"] == record["identifiable_error_end"] < 1e-12
    system = vb.build_baseline(A, "adaptive")
    adaptive, result = evaluator.run(system, "continuous", 0.2)
    assert adaptive["estimate_change"] > 0
    # the weighted error is notebook 08's, with its generic frames (seed + 2)
    generic = generic_regressor(system, seed=2)
    ends = identifiable_error_along(system, [system.theta_hat0, result.theta_hat[-1]], generic)
    record_ends = [adaptive["identifiable_error_start"], adaptive["identifiable_error_end"]]
    assert record_ends == pytest.approx(list(ends), rel=1e-12)
    assert adaptive["identifiable_error_end"] != adaptive["identifiable_error_start"]
    assert adaptive["reprojection_error_px_start"] > 100  # the paper's estimate is far off


def test_run_controllers_returns_a_record_per_controller_and_mode(small):
    records, curves = vb.run_controllers(
        A, small, modes=("continuous", "sampled"), durations={"continuous": 0.1, "sampled": 0.1}
    )
    assert list(records) == ["continuous", "sampled"]
    for mode in records:
        assert list(records[mode]) == list(vb.CONTROLLERS)
        for name, record in records[mode].items():
            assert record["status"] == "not_converged", (mode, name)
            assert math.isfinite(record["final_error_px"])
            t, error, status = curves[mode][name]
            assert status == record["status"] and error.shape == t.shape
            assert error[-1] == pytest.approx(record["final_error_px"])


def test_rotation_about_the_optical_axis_keeps_the_depth_row():
    _, T_hat, _ = vb.camera_estimate(A)
    turned = vb.rotate_about_optical_axis(T_hat, 90.0)
    np.testing.assert_allclose(turned[2], T_hat[2])
    np.testing.assert_allclose(turned[0], -T_hat[1], atol=1e-15)
    np.testing.assert_allclose(vb.rotate_about_optical_axis(T_hat, 360.0), T_hat, atol=1e-12)


def test_roa_estimates_are_slices_through_the_paper_estimate(grid):
    estimates = vb.roa_estimates(A, grid.roa)
    roa = grid.roa
    assert len(estimates) == sum(
        map(len, (roa.rotation_deg, roa.intrinsics_error_scale, roa.x_hat_error_scale))
    )
    K_hat, T_hat, x_hat = vb.camera_estimate(A)
    truth = build_system(A)
    for slice_name, value, (K, T, x) in estimates:
        if slice_name == "rotation":
            assert np.array_equal(K, K_hat) and np.array_equal(x, x_hat)
        elif slice_name == "intrinsics":
            np.testing.assert_allclose(K, truth.camera.K + value * (K_hat - truth.camera.K))
            assert np.array_equal(T, T_hat)
        else:
            np.testing.assert_allclose(x, truth.points + value * (x_hat - truth.points))


def test_region_of_attraction_marks_success_and_refusals(grid):
    roa = grid.roa.model_copy(
        update={
            "rotation_deg": [0.0],
            "intrinsics_error_scale": [0.0],
            "x_hat_error_scale": [-8.0],  # puts the estimated point behind the camera
            "controllers": ["frozen"],
        }
    )
    rows = vb.region_of_attraction(A, grid.model_copy(update={"roa": roa}), duration=0.2)
    assert [row["slice"] for row in rows] == ["rotation", "intrinsics", "x_hat"]
    assert rows[2]["status"] == vb.REFUSED and rows[2]["success"] is False
    assert all(row["status"] == "not_converged" for row in rows[:2])  # 0.2 s is too short
    assert vb.roa_success_rates(rows) == {"frozen": 0.0}
    rates = vb.roa_success_rates(
        [{"controller": "a", "success": True}, {"controller": "a", "success": False}]
    )
    assert rates == {"a": 0.5}


def test_p3p_config_keeps_three_points_and_pose_errors(grid):
    config = vb.p3p_config(grid.experiment_path("six_dof"), [0, 1, 2])
    system = build_system(config)
    assert system.points.shape == (3, 3) and system.feature.n_params == 27 * 3 + 11
    q = np.array(config.joints.desired)
    assert vb.camera_pose_error(system, q, q) == pytest.approx((0.0, 0.0), abs=1e-6)
    turned = q.copy()
    turned[5] += math.radians(10.0)  # the last joint turns the camera about the flange axis
    position, rotation = vb.camera_pose_error(system, turned, q)
    assert rotation == pytest.approx(10.0, abs=1e-6) and position > 0


def test_p3p_study_counts_its_starts(grid):
    study = vb.p3p_study(grid, seed=1, starts=2, duration=0.1)
    assert study["starts"] == 2 and len(study["rows"]) == 2
    assert study["converged"] == 0 and study["wrong_pose_rate"] == 0.0  # 0.1 s: no run converges
    case = study["case"]
    assert case["image_error"].shape == (case["t"].size, 3)
    assert case["position_error_m"].shape == case["t"].shape


def test_gamma_sweep_and_policies(small):
    rows = vb.gamma_sweep(A, small, duration=0.1, stride=5)
    assert [row["Gamma"] for row in rows] == [1e-3, 1e2]
    assert rows[0]["estimate_change"] > rows[1]["estimate_change"]  # a small Gamma learns
    policies = vb.policy_runs(A, small, Gammas=[5000.0], duration=0.1)
    assert [row["policy"] for row in policies] == ["time", "motion"]


def test_in_workers_gives_the_same_results_as_one_process():
    calls = {
        name: (vb.camera_estimate, {"config": path})
        for name, path in (("A", A), ("B", "data/experiments/three_points.yaml"))
    }
    serial = vb.in_workers(calls, processes=1)
    parallel = vb.in_workers(calls, processes=2)
    for name in calls:
        for first, second in zip(serial[name], parallel[name], strict=True):
            assert np.array_equal(first, second)
    with pytest.raises(ValueError, match="at least 1"):
        vb.in_workers(calls, processes=0)


def test_in_workers_follows_vslib_processes_by_default(monkeypatch):
    """No count: ``VSLIB_PROCESSES`` (1 here: this process, no pool), else the cores."""

    def no_pool(count):
        raise AssertionError(f"a pool of {count} was started")

    monkeypatch.setattr(vslib.processes, "worker_pool", no_pool)
    monkeypatch.setenv("VSLIB_PROCESSES", "1")
    calls = {name: (vb.camera_estimate, {"config": A}) for name in ("first", "second")}
    assert list(vb.in_workers(calls)) == ["first", "second"]
    monkeypatch.setenv("VSLIB_PROCESSES", "2")
    with pytest.raises(AssertionError, match="a pool of 2"):
        vb.in_workers(calls)


def test_ibvs_converges_on_experiment_a(grid):
    """The classical baseline works on the paper's arm: the true calibration reaches
    1 px (in about 2.6 s at lambda = 2 1/s) in continuous time."""
    system = vb.build_baseline(A, "ibvs_true", ibvs=grid.ibvs)
    result = simulate(system, duration=3.0)
    assert result.status == "completed" and result.image_error[-1].max() < 1.0


def test_error_curve_of_a_line_is_the_summary_error(grid):
    from vslib.checks import summarize

    system = vb.build_baseline(LINE, "frozen")
    result = simulate(system, duration=0.1)
    t, error = vb.error_curve(system, result)
    assert error.shape == t.shape
    assert error[-1] == pytest.approx(summarize(system, result)["final_error_px"])


def test_baseline_factory_keeps_the_gains_of_the_system_it_gets(grid):
    factory = vb.baseline_factory(A, "ibvs_wrong", grid.ibvs)
    scaled = build_system(A).with_gains(1e-3)
    system = factory(scaled)
    assert isinstance(system.controller, ClassicalIBVSController)
    assert np.allclose(system.controller.Kv, scaled.controller.K1)
    assert np.array_equal(system.theta_hat0, scaled.theta_hat0)
    assert vb.baseline_factory(A, "adaptive")(scaled) is scaled
    with pytest.raises(ValueError, match="needs the camera model"):
        vb.with_controller(scaled, "ibvs_wrong", grid.ibvs)


def test_study_calls_and_format_table(grid):
    calls = vb.study_calls(grid, ("continuous",), ["A"], duration=0.1, timing=False)
    assert set(calls) == {
        "roa_rotation",
        "roa_intrinsics",
        "roa_x_hat",
        "p3p",
        "A",
        "sweep",
        "policies",
    }
    assert all(callable(function) for function, _ in calls.values())
    # handed out costliest first, every study ranked
    every = vb.study_calls(grid)
    assert list(every) == list(vb.STUDY_ORDER)
    assert list(calls) == [name for name in vb.STUDY_ORDER if name in calls]
    text = vb.format_table(
        {"adaptive": {"status": "converged", "time_to_1px_s": None, "final_error_px": 0.0625}},
        {"status": "status", "time_to_1px_s": "t", "final_error_px": "px"},
    )
    lines = text.splitlines()
    assert lines[0].split() == ["controller", "status", "t", "px"]
    assert lines[2].split() == ["adaptive", "converged", "never", "0.0625"]


# -- the figures of notebook 06 ----------------------------------------------------------
def _finite_lines(fig):
    import matplotlib.pyplot as plt

    for ax in fig.axes:
        for line in ax.get_lines():
            assert np.all(np.isfinite(np.asarray(line.get_xydata(), dtype=float))), ax.get_title()
    plt.close(fig)


def test_plot_controller_comparison_marks_a_stopped_run():
    from vslib import figures

    t = np.linspace(0.0, 1.0, 11)
    panels = {
        "continuous mode": {
            "adaptive": (t, 100 * np.exp(-3 * t), "converged"),
            "ibvs_wrong": (t[:4], np.array([100.0, 150.0, 200.0, np.nan]), "left_image"),
        },
        "sampled mode": {"frozen": (t, np.vstack([50 * np.exp(-t), 40 * np.exp(-t)]).T)},
    }
    fig = figures.plot_controller_comparison(panels, title="test")
    left, right = fig.axes[:2]
    assert left.get_yscale() == "log" and left.get_title() == "continuous mode"
    labels = [text.get_text() for text in left.get_legend().get_texts()]
    assert figures.CONTROLLER_LABELS["adaptive"] in labels
    assert any("the feature left the image" in label for label in labels)
    crosses = [line for line in left.get_lines() if line.get_marker() == "x"]
    assert len(crosses) == 1 and crosses[0].get_xdata()[0] == t[2]  # last finite sample
    assert right.get_lines()[0].get_ydata()[0] == 50.0  # the worst of two points
    # the frozen estimate is dashed (it lies on the adaptive run at the paper's Gamma)
    assert right.get_lines()[0].get_linestyle() == "--"
    assert left.get_lines()[0].get_linestyle() == "-"
    _finite_lines(fig)


def test_plot_gamma_sweep_and_region_of_attraction_skip_missing_values():
    from vslib import figures

    fig = figures.plot_gamma_sweep(
        [1e-3, 1.0, 1e3],
        [80.0, None, 230.0],
        [2.5, None, 3.2],
        reprojection_start=200.0,
        paper_Gamma=5000.0,
    )
    top, bottom = fig.axes[:2]
    assert top.get_xscale() == "log" and bottom.get_xlabel().startswith("estimator gain")
    assert list(top.get_lines()[0].get_ydata()) == [80.0, 230.0]
    opened = [line for line in bottom.get_lines() if line.get_markerfacecolor() == "none"]
    assert len(opened) == 1 and list(opened[0].get_xdata()) == [1.0]
    _finite_lines(fig)
    rows = [
        {
            "slice": "rotation",
            "value": 0.0,
            "controller": "adaptive",
            "success": True,
            "status": "converged",
            "final_error_px": 0.05,
        },
        {
            "slice": "rotation",
            "value": 90.0,
            "controller": "adaptive",
            "success": False,
            "status": "left_image",
            "final_error_px": 300.0,
        },
        {
            "slice": "x_hat",
            "value": -8.0,
            "controller": "frozen",
            "success": False,
            "status": vb.REFUSED,
            "final_error_px": None,
        },
    ]
    fig = figures.plot_region_of_attraction(rows)
    assert len(fig.axes) == 2
    assert fig.axes[0].get_title().endswith("50% of the runs succeed (all controllers)")
    markers = [line.get_marker() for line in fig.axes[1].get_lines()]
    assert "v" in markers  # the run that could not start
    _finite_lines(fig)


def test_plot_p3p_case_has_both_pose_errors():
    from vslib import figures

    t = np.linspace(0.0, 2.0, 21)
    fig = figures.plot_p3p_case(
        t, np.exp(-t)[:, None] * [100.0, 90.0, 80.0], 0.07 + 0 * t, 9.0 + 0 * t
    )
    top, bottom, twin = fig.axes[:3]
    assert top.get_yscale() == "log" and len(top.get_lines()) == 4  # 3 points + 1 px
    assert bottom.get_lines()[0].get_ydata()[0] == pytest.approx(7.0)  # cm
    assert twin.get_ylabel() == "camera rotation error (deg)"
    _finite_lines(fig)


def test_summary_record_has_the_contract_keys():
    """The keys of notebook 06's summary.json named by the issue, from study results."""
    record = {
        "time_to_1px_s": 3.2,
        "final_error_px": 0.06,
        "reprojection_error_px_start": 201.0,
        "reprojection_error_px_end": 230.0,
        "status": "converged",
        "estimate_change": 1e-4,
    }
    studies = {
        "A": ({"continuous": dict.fromkeys(vb.CONTROLLERS, record)}, {}),
        "sweep": [{"Gamma": 0.01, **record}],
        "timing": {"continuous": {**record, "t": np.zeros(2)}, "pybullet_rescaled": None},
        "roa_rotation": [{"controller": "adaptive", "success": True}],
        "roa_x_hat": [{"controller": "adaptive", "success": False}],
        "p3p": {"wrong_pose_rate": 0.5, "starts": 4},
        "B": ({"continuous": {"adaptive": {**record, "reprojection_error_px_end": 150.0}}}, {}),
    }
    summary = vb.summary_record(studies)
    # per experiment run, the adaptive model on held-out poses at the start and the end
    assert summary["adaptive_reprojection_px"] == {
        "A": {"start": 201.0, "end": 230.0},
        "B": {"start": 201.0, "end": 150.0},
    }
    assert set(summary) == {
        "adaptive_reprojection_px",
        "status",
        "controllers",
        "gamma_sweep",
        "timing",
        "roa_success_rate",
        "p3p_wrong_pose_rate",
        "p3p_starts",
    }
    assert list(summary["controllers"]) == list(vb.CONTROLLERS)
    assert set(summary["controllers"]["ibvs_wrong"]) == set(vb.SUMMARY_CONTROLLER_KEYS)
    assert summary["gamma_sweep"] == [
        {"Gamma": 0.01, "time_to_1px_s": 3.2, "reprojection_error_px_end": 230.0}
    ]
    assert summary["timing"]["continuous"] == {
        "status": "converged",
        "time_to_1px_s": 3.2,
        "final_error_px": 0.06,
    }
    assert summary["timing"]["pybullet_rescaled"] is None
    assert summary["roa_success_rate"] == {"adaptive": 0.5}
    assert (summary["p3p_wrong_pose_rate"], summary["p3p_starts"]) == (0.5, 4)


def test_grid_file_choices_are_the_libraries():
    import typing

    from vslib.control import IBVS_DEPTHS, IBVS_MAPPINGS

    fields = vb.IBVSSettings.model_fields
    assert typing.get_args(fields["depth"].annotation) == IBVS_DEPTHS
    assert typing.get_args(fields["mapping"].annotation) == IBVS_MAPPINGS
    controller = vb.P3PSettings.model_fields["controller"].annotation
    assert typing.get_args(controller) == vb.CONTROLLERS


def test_ibvs_error_rate_is_one_for_the_true_model_and_agrees_with_finite_differences(grid):
    """The rate of `ibvs_error_rate` against de/dt from central differences of the true
    image along the law's joint velocities."""
    path = grid.experiment_path("A")
    true = vb.build_baseline(path, "ibvs_true", ibvs=grid.ibvs)
    assert vb.ibvs_error_rate(true) == pytest.approx(1.0, abs=1e-9)
    wrong = vb.build_baseline(path, "ibvs_wrong", ibvs=grid.ibvs)
    q = wrong.q0 + np.array([0.02, -0.01, 0.03])
    image, _ = wrong.measure(q)
    reference, _ = wrong.controller.joint_velocity_reference(q, image)
    h = 1e-6
    ahead, behind = wrong.measure(q + h * reference)[0], wrong.measure(q - h * reference)[0]
    rate = ((ahead - behind) / (2 * h)).ravel()
    error = (image - wrong.controller.yd).ravel()
    expected = -(error @ rate) / (wrong.controller.lambda_gain * (error @ error))
    assert vb.ibvs_error_rate(wrong, q) == pytest.approx(expected, rel=1e-6)
    assert expected > 2.0  # the paper's wrong model makes the loop stiffer at the start
    with pytest.raises(TypeError, match="ClassicalIBVSController"):
        vb.ibvs_error_rate(vb.build_baseline(path, "adaptive"))


def test_the_studies_name_a_string_a_single_number_a_misspelled_slice_and_a_line(small):
    """A string was read as its letters ("got 's'"), a number as no list ("'float' object
    is not iterable"), a misspelled slice gave no rows, and a line raised from deep
    inside (NoneType has no initial_estimate)."""
    from vslib.errors import SimulationInputError

    cases = [
        (
            lambda: vb.run_controllers(A, small, modes="sampled"),
            r"modes: a list of names, got the string 'sampled'",
        ),
        (
            lambda: vb.run_controllers(A, small, modes=["bogus"]),
            r"modes: 'bogus': not one of continuous, sampled",
        ),
        (
            lambda: vb.run_controllers(A, small, durations=0.2),
            "durations: a mapping of mode to seconds",
        ),
        (lambda: vb.gamma_sweep(A, small, Gammas=1e3), r"Gammas: a list of numbers, got 1000.0"),
        (lambda: vb.run_controllers(A, small, durations={"sampeld": 2.0}), "durations: 'sampeld'"),
        (lambda: vb.gamma_sweep(A, small, Gammas=np.array(5.0)), r"Gammas: a list of numbers"),
        (
            lambda: vb.region_of_attraction(A, small, duration="0.5", slices=["rotation"]),
            "duration: expected a number",
        ),
        (lambda: vb.policy_runs(A, small, Gammas=5.0), r"Gammas: a list of numbers"),
        (
            lambda: vb.region_of_attraction(A, small, slices=("rot",)),
            r"slices: 'rot': not one of rotation",
        ),
        (lambda: vb.region_of_attraction(A, small, slices="rotation"), "slices: a list of names"),
        (
            lambda: vb.region_of_attraction(LINE, small),
            "region_of_attraction: .*line.yaml is a line",
        ),
    ]
    for call, message in cases:
        with pytest.raises(SimulationInputError, match=message):
            call()
