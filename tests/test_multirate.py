"""The multi-rate loop (`vslib.multirate`): joint loop at the servo rate, the visual term
and the adaptive law held at the camera period; its linearized stability chart; the
timing and noise/latency studies. Short runs only."""

import math
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest

from vslib import figures, multirate
from vslib.checks import hold_stability
from vslib.errors import ConfigError, SimulationInputError
from vslib.experiments import build_point_system
from vslib.simulate import STATUSES, STOP_STATUSES, SimulationResult, simulate

ONE_POINT = Path(__file__).resolve().parents[1] / "data" / "experiments" / "one_point.yaml"
SCALE = 5e-4  # sampled.gain_scale of one_point.yaml


@pytest.fixture(scope="module")
def system():
    return build_point_system(ONE_POINT)


@pytest.fixture(scope="module")
def rescaled(system):
    return system.with_gains(SCALE)


def _finite(result):
    return all(
        np.all(np.isfinite(getattr(result, name)))
        for name in "t q qd theta_hat y tau depth depth_hat V Vdot Vdot_predicted".split()
    )


# -- the loop ----------------------------------------------------------------------------
def test_joint_period_equal_to_camera_period_is_the_full_hold(rescaled):
    full = simulate(rescaled, mode="sampled", duration=0.6)
    hybrid = multirate.simulate_hybrid(rescaled, 0.6, joint_period=rescaled.sampling_period)
    assert hybrid.mode == "hybrid" and hybrid.status == full.status == "completed"
    for name in SimulationResult.ARRAYS:
        assert np.array_equal(getattr(hybrid, name), getattr(full, name), equal_nan=True), name


def test_a_fast_camera_approaches_the_continuous_run(rescaled):
    duration = 0.45
    continuous = simulate(rescaled, mode="continuous", duration=duration, log_dt=1e-3)

    def gap(camera_period):
        run = multirate.simulate_hybrid(rescaled, duration, 1e-3, camera_period=camera_period)
        assert run.status == "completed"
        q = np.column_stack([np.interp(run.t, continuous.t, continuous.q[:, j]) for j in range(3)])
        return float(np.abs(run.q - q).max())

    travel = float(np.abs(continuous.q[-1] - continuous.q[0]).max())
    fast, slow = gap(1e-3), gap(0.015)
    assert fast < 0.02 * travel
    assert fast < 0.25 * slow


def test_the_servo_ticks_change_the_run(rescaled):
    """A 1 kHz joint loop under the same 15 ms camera is not the full hold."""
    full = simulate(rescaled, mode="sampled", duration=0.3)
    hybrid = multirate.simulate_hybrid(rescaled, 0.3, joint_period=1e-3)
    assert hybrid.t.shape == full.t.shape
    assert not np.allclose(hybrid.q, full.q, rtol=0.0, atol=1e-9)


def test_split_sums_to_the_torque(system):
    ctrl = system.controller
    rng = np.random.default_rng(3)
    q = system.q0 + 0.01 * rng.standard_normal(3)
    qd = rng.standard_normal(3)
    y, _ = system.measure(q)
    joint, visual = ctrl.torque_split(q, qd, y, system.theta_hat0)
    np.testing.assert_array_equal(joint + visual, ctrl.torque(q, qd, y, system.theta_hat0))
    np.testing.assert_allclose(joint, system.arm.gravity(q) - ctrl.K1 @ qd, rtol=1e-14)
    np.testing.assert_array_equal(multirate.joint_loop_torque(ctrl, q, qd), joint)
    # the visual part does not depend on qd, the joint part is all of the damping
    _, visual_at_rest = ctrl.torque_split(q, np.zeros(3), y, system.theta_hat0)
    np.testing.assert_allclose(visual, visual_at_rest, rtol=1e-12)
    assert np.linalg.norm(visual) > 0


def test_literal_full_hold_stops_with_finite_arrays(system):
    result = simulate(system, mode="sampled", duration=0.5)
    assert result.status in STOP_STATUSES and _finite(result)


def test_literal_hybrid_at_1khz_stops_with_finite_arrays(system):
    """K1 = 40 on this light arm needs a servo period below 2 / lambda_max(H^-1 K1)."""
    result = multirate.simulate_hybrid(system, 0.5, joint_period=1e-3)
    assert result.status in STOP_STATUSES and _finite(result) and result.t.size >= 1


def test_analog_joint_loop_with_a_held_visual_term_is_stable(system):
    result = multirate.simulate_hybrid(system, 0.3, joint_period=0.0)
    assert result.status == "completed" and _finite(result)
    error = result.image_error[:, 0]
    assert error[-1] < 0.8 * error[0]


def test_bad_periods_are_refused(system):
    with pytest.raises(SimulationInputError, match="joint_period"):
        multirate.simulate_hybrid(system, 0.1, joint_period=0.004)
    with pytest.raises(SimulationInputError, match="joint_period"):
        multirate.simulate_hybrid(system, 0.1, joint_period=-1e-3)
    with pytest.raises(SimulationInputError, match="plant"):
        multirate.simulate_hybrid(system, 0.1, plant="robot")


# -- pybullet -----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def sensing():
    pytest.importorskip("pybullet")
    from vslib.config import load_config
    from vslib.plant_pybullet import SensingOptions

    return SensingOptions.from_config(load_config(ONE_POINT).sensing, features="model")


def test_pybullet_hybrid_returns_a_status(system, sensing):
    result = multirate.simulate_hybrid(system, 0.3, 1e-3, plant="pybullet", sensing=sensing)
    assert result.status in STATUSES and _finite(result)
    assert result.info["loop"] == "hybrid" and result.info["joint_period_s"] == 1e-3


def test_pybullet_joint_period_equal_to_camera_period_is_the_sampled_loop(rescaled, sensing):
    from vslib.plant_pybullet import simulate_pybullet

    full = simulate_pybullet(rescaled, duration=0.3, sensing=sensing)
    hybrid = multirate.simulate_hybrid(
        rescaled, 0.3, rescaled.sampling_period, plant="pybullet", sensing=sensing
    )
    for name in full.ARRAYS:
        assert np.array_equal(getattr(hybrid, name), getattr(full, name), equal_nan=True), name


# -- figures ------------------------------------------------------------------------------
def _record(t, error, status, time_to_1px):
    return {
        "t": np.asarray(t),
        "image_error": np.asarray(error),
        "status": status,
        "simulator_status": "completed" if status in ("converged", "not_converged") else status,
        "time_to_1px_s": time_to_1px,
        "final_error_px": float(np.asarray(error)[-1]),
    }


def test_plot_timing_readings_draws_every_reading():
    t = np.linspace(0.0, 4.0, 41)
    study = {
        "continuous": _record(t, 100 * np.exp(-2 * t), "converged", 2.3),
        "full_hold_literal": _record(t[:2], [100.0, 1e3], "left_image", None),
        "hybrid_15ms": _record(t[:1], [100.0], "non_finite", None),
        "pybullet_rescaled": None,
    }
    fig = figures.plot_timing_readings(study)
    (ax,) = fig.axes  # only literal gains (no gain_scale): one panel, its legend below
    assert ax.get_yscale() == "log"
    (legend,) = fig.legends
    labels = [text.get_text() for text in legend.get_texts()]
    assert len([label for label in labels if "< 1 px from 2.3 s" in label]) == 1
    assert len([label for label in labels if "never below 1 px" in label]) == 2
    assert any("left the image" in label for label in labels)
    assert "last sample of a run that stopped" in labels
    plt.close(fig)


def test_plot_timing_readings_puts_the_rescaled_gains_in_their_own_panel():
    t = np.linspace(0.0, 4.0, 41)
    study = {
        "continuous": _record(t, 100 * np.exp(-2 * t), "converged", 2.3),
        "full_hold_literal": _record(t[:2], [100.0, 1e3], "left_image", None),
        "full_hold_rescaled": {
            **_record(t, 100 * np.exp(-t), "converged", 4.0),
            "gain_scale": 0.0005,
            "label": "gains x 0.0005, whole law held 15 ms",
        },
    }
    fig = figures.plot_timing_readings(study)
    top, bottom = fig.axes
    assert top.get_shared_y_axes().joined(top, bottom)  # the same error range
    assert top.get_title(loc="left").startswith("(a) the paper's gains")
    assert bottom.get_title(loc="left").startswith("(b) every gain rescaled")
    above = [text.get_text() for text in top.get_legend().get_texts()]
    (legend,) = fig.legends  # the bottom panel's, below the figure
    below = [text.get_text() for text in legend.get_texts()]
    assert len([label for label in above if "(" in label]) == 2  # the two literal readings
    assert any(label.startswith("gains x 0.0005") for label in below)
    assert not any(label.startswith("gains x") for label in above)
    # a cross only where a run stopped: none below
    assert "last sample of a run that stopped" in above and not any("stopped" in x for x in below)
    plt.close(fig)


# -- the linearized loop -------------------------------------------------------------------
@pytest.fixture(scope="module")
def goal():
    from vslib.config import load_config

    return np.array(load_config(ONE_POINT).joints.desired)


def test_visual_stiffness_is_the_gauss_newton_product(system, goal):
    H, P = multirate.linearized_loop(system, goal)
    image, _ = system.measure(goal)
    A, depth, _ = system.feature.closed_loop_terms(goal, image, system.theta)
    A_hat, _, _ = system.feature.closed_loop_terms(goal, image, system.theta_hat0)
    B = system.controller.B
    expected = sum(a_hat.T @ B @ a / z for a_hat, a, z in zip(A_hat, A, depth, strict=True))
    np.testing.assert_allclose(P, expected, rtol=1e-6, atol=1e-6 * np.abs(expected).max())
    np.testing.assert_allclose(H, system.arm.inertia(goal))


def test_full_hold_poles_contain_the_damping_loop_poles(system):
    """With no visual term the lifted full hold is the damping loop of hold_stability."""
    from vslib.checks import damping_loop_poles

    H = system.arm.inertia(system.q0)
    K1 = 0.01 * system.controller.K1
    T = system.sampling_period
    poles = multirate.multirate_poles(H, K1, np.zeros((3, 3)), T, T, scale=0.0)
    damping = np.sort_complex(damping_loop_poles(system.arm, system.q0, K1, T))
    moving = np.sort_complex(poles[np.abs(poles - 1.0) > 1e-9])
    np.testing.assert_allclose(moving, damping, rtol=1e-9, atol=1e-12)


def test_chart_full_hold_marks_literal_unstable_and_rescaled_stable(system, rescaled, goal):
    hold = hold_stability(system, SCALE)
    T = system.sampling_period
    literal = multirate.stability_chart(system, [40.0], [T], joint_period=None, q=goal)
    scaled = multirate.stability_chart(rescaled, [40.0 * SCALE], [T], joint_period=None, q=goal)
    assert bool(literal["stable"][0, 0]) is hold.stable is False
    assert bool(scaled["stable"][0, 0]) is hold.scaled_stable is True
    assert literal["marks"][0]["stable"] is False and scaled["marks"][0]["stable"] is True
    assert literal["max_visual_scale"][0, 0] == 0.0 and not literal["joint_loop_stable"][0, 0]
    assert "K1 = 40" in literal["marks"][0]["label"]


def test_chart_hybrid_and_analog_readings_of_the_paper_point(system, goal):
    """The joint loop at 1 kHz cannot carry K1 = 40 (2 / lambda_max(H^-1 K1) is about
    9 us); closed in continuous time it can, with the visual term held 15 ms."""
    T = system.sampling_period
    servo = multirate.stability_chart(system, [40.0, 0.05], [T], joint_period=1e-3, q=goal)
    analog = multirate.stability_chart(system, [40.0], [T], joint_period=0.0, q=goal)
    assert not servo["stable"][0, 0] and servo["max_visual_scale"][0, 0] == 0.0
    assert servo["joint_loop_stable"][1, 0] and servo["max_visual_scale"][1, 0] > 0
    assert analog["stable"][0, 0] and analog["max_visual_scale"][0, 0] > 1.0


def test_latency_lowers_the_largest_stable_scale(system, goal):
    H, P = multirate.linearized_loop(system, goal)
    K1 = 40.0 * np.eye(3)
    on_time = multirate.max_stable_visual_scale(H, K1, P, 0.015, 0.0)
    late = multirate.max_stable_visual_scale(H, K1, P, 0.015, 0.0, latency_frames=1)
    assert 0.2 * on_time < late < on_time  # one frame late halves it here, not more


def test_plot_stability_chart(system, goal):
    chart = multirate.stability_chart(
        system, [0.05, 0.5, 40.0], [0.005, 0.015], joint_period=1e-3, q=goal
    )
    fig = figures.plot_stability_chart(chart)
    labels = [text.get_text() for legend in fig.legends for text in legend.get_texts()]
    assert any("K1 = 40" in label and "unstable" in label for label in labels)
    assert any("joint loop unstable" in label for label in labels)
    assert fig.axes[0].get_xscale() == "log"
    plt.close(fig)


# -- the studies ----------------------------------------------------------------------------
def test_timing_study_keys_and_records(sensing):
    import json

    from vslib.simulate import strict_json

    study = multirate.timing_study(ONE_POINT, duration=0.3, extra_readings=("hybrid_15ms_scaled",))
    assert tuple(study) == (*multirate.READINGS, "hybrid_15ms_scaled")
    for name, record in study.items():
        numbers = {key: record[key] for key in ("status", "time_to_1px_s", "final_error_px")}
        json.loads(strict_json(numbers))
        assert record["t"].shape == record["image_error"].shape, name
        assert np.all(np.isfinite(record["image_error"])), name
    assert study["full_hold_literal"]["status"] in STOP_STATUSES
    assert study["hybrid_15ms"]["status"] in STOP_STATUSES
    assert study["continuous"]["status"] in ("converged", "not_converged")
    without = multirate.timing_study(ONE_POINT, duration=0.06, pybullet=False)
    assert without["pybullet_rescaled"] is None and tuple(without) == multirate.READINGS


def test_noise_latency_study_grid(sensing):
    calls = []

    def counted(system):
        calls.append(system.controller.K1[0, 0])
        return system

    study = multirate.noise_latency_study(
        ONE_POINT, [0.0, 2.0], [0, 1, 3], controllers={"adaptive": "adaptive", "again": counted},
        duration=0.3,
    )  # fmt: skip
    assert study["final_error_px"].shape == study["time_to_1px_s"].shape == (2, 2, 3)
    assert len(study["records"]) == 12 and calls == [pytest.approx(40 * SCALE)]
    assert all(record["status"] is not None for record in study["records"])
    # the same controller, the same seed: the same numbers
    np.testing.assert_array_equal(study["final_error_px"][0], study["final_error_px"][1])
    # noise and latency change the run
    assert len({float(v) for v in study["final_error_px"][0].ravel()}) > 1
    late = study["late_median_error_px"]
    assert late.shape == (2, 2, 3) and np.all(np.isfinite(late))
    assert study["late_window_s"] == multirate.LATE_WINDOW_S
    assert [record["late_median_error_px"] for record in study["records"]] == list(late.ravel())
    # a 0.3 s run: both windows (2 s, 0.5 s) cover all of it, so the median is at most the max
    for record in study["records"]:
        assert record["late_median_error_px"] <= record["final_window_max_px"]
    fig = figures.plot_noise_latency(study)
    # one column per controller: final error above, the error held at the end below
    assert len(fig.axes) == 4 and all(ax.get_yscale() == "log" for ax in fig.axes)
    assert [ax.get_title() for ax in fig.axes[:2]] == ["adaptive, (38) + (46)", "again"]
    bottom = fig.axes[2]  # row-major: the adaptive controller's lower axes
    drawn = [line.get_ydata() for line in bottom.lines if line.get_marker() == "o"]
    np.testing.assert_allclose(np.array(drawn).T, late[0])
    assert "last 0.3 s" in bottom.get_ylabel()  # the whole 0.3 s run, shorter than 2 s
    plt.close(fig)


def test_noise_latency_study_late_window(sensing):
    def study(**options):
        return multirate.noise_latency_study(ONE_POINT, [0.0], [0], duration=0.3, **options)

    whole, last = study(late_window_s=10.0), study(late_window_s=0.05)
    # the same run: the median of all of it against that of its last 0.05 s
    np.testing.assert_array_equal(whole["final_error_px"], last["final_error_px"])
    assert last["late_window_s"] == 0.05
    assert last["late_median_error_px"][0, 0, 0] < whole["late_median_error_px"][0, 0, 0]
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ConfigError, match="late_window_s"):
            study(late_window_s=bad)


def test_noise_latency_study_refuses_unknown_controllers():
    from vslib.errors import ConfigError

    with pytest.raises(ConfigError, match="controllers: 'frozen'"):
        multirate.noise_latency_study(ONE_POINT, [0.0], [0], controllers=("frozen",))
    with pytest.raises(ConfigError, match="reading"):
        multirate.noise_latency_study(ONE_POINT, [0.0], [0], reading="slow")


def test_timing_grids(tmp_path):
    from vslib.errors import ConfigError

    grids = multirate.load_timing_grids()
    assert grids.stability_chart.K1.size == grids.stability_chart.K1_count
    assert 0.015 in grids.stability_chart.periods.round(6)
    text = multirate.TIMING_GRIDS.read_text()
    bad = tmp_path / "timing.yaml"
    bad.write_text(text.replace("joint_period: 0.001", "joint_period: -1"))
    with pytest.raises(ConfigError, match="timing.yaml: joint_period"):
        multirate.load_timing_grids(bad)
    bad.write_text(text + "extra: 1\n")
    with pytest.raises(ConfigError, match="extra"):
        multirate.load_timing_grids(bad)


def test_the_chart_predicts_the_simulated_hybrid_loop(system, goal):
    """Near the goal, visual gains below the chart's largest stable scale settle and gains
    above it make the oscillation grow, in the nonlinear hybrid loop (1 kHz, 15 ms)."""
    import dataclasses

    K1 = 0.08
    chart = multirate.stability_chart(system, [K1], [0.015], joint_period=1e-3, q=goal)
    largest = chart["max_visual_scale"][0, 0]
    base = system.with_gains(K1 / 40.0)  # K1 = 0.08, the visual gains x K1 / 40
    envelopes = {}
    for factor in (0.7, 2.0):
        near = base.with_visual_gains(factor * largest / (K1 / 40.0))
        near = dataclasses.replace(near, q0=goal + np.array([0.0, 2e-3, -2e-3]))
        run = multirate.simulate_hybrid(near, 1.5, 1e-3)
        assert run.status == "completed"
        error = run.image_error[:, 0]
        middle = error.size // 2
        envelopes[factor] = error[-20:].max() / error[middle - 20 : middle].max()
    assert envelopes[0.7] < 1.0 < envelopes[2.0]


def test_pybullet_plant_differences_joints_at_its_joint_period(system, sensing):
    from vslib.plant_pybullet import PybulletPlant, Scene

    scene = Scene.for_system(system)
    try:
        plant = PybulletPlant(system, scene, sensing, joint_period=1e-3)
        assert plant.sensors.period == 1e-3 and plant.physics_steps == 15
        with pytest.raises(SimulationInputError, match="joint_period"):
            PybulletPlant(system, scene, sensing, joint_period=1.5e-3)
        q, qd = plant.state()
        plant.sense(0.0, q, qd)
        plant.actuate(system.arm.gravity(q) + 0.2, 1e-3)  # one physics step
        q1, qd1 = plant.state()
        assert not np.array_equal(q1, q)
        q_measured, _ = plant.sense_joints(1e-3, q1, qd1)
        assert np.all(np.abs(q_measured - q1) <= sensing.encoder_resolution)
    finally:
        scene.close()


def test_noise_latency_study_hybrid_reading(sensing):
    study = multirate.noise_latency_study(
        ONE_POINT, [0.5], [1], duration=0.2, reading="hybrid", gain_scale=2e-3
    )
    assert study["gain_scale"] == 2e-3 and study["reading"] == "hybrid"
    assert study["status"][0][0][0] in ("converged", "not_converged", *STOP_STATUSES)


def test_config_chart_marks_the_paper_and_the_rescaled_points():
    grids = multirate.load_timing_grids()
    chart = multirate.config_chart(ONE_POINT, joint_period=None)
    assert chart["max_visual_scale"].shape == (
        grids.stability_chart.K1_count,
        len(grids.stability_chart.camera_periods_ms),
    )
    paper, rescaled = chart["marks"]
    assert paper["K1"] == 40.0 and paper["stable"] is False
    assert rescaled["K1"] == pytest.approx(40.0 * SCALE) and rescaled["stable"] is True
    assert rescaled["visual_scale"] == SCALE


def test_timing_summary_is_strict_json():
    import json

    from vslib.simulate import strict_json

    t = np.linspace(0.0, 1.0, 5)
    study = {"continuous": _record(t, np.exp(-t), "converged", 0.0), "pybullet_rescaled": None}
    summary = multirate.timing_summary(study)
    assert json.loads(strict_json(summary)) == {
        "continuous": {"status": "converged", "time_to_1px_s": 0.0, "final_error_px": np.exp(-1.0)},
        "pybullet_rescaled": None,
    }


def test_the_chart_with_latency_predicts_the_pybullet_loop(system, goal):
    """One camera frame of latency in pybullet (ideal sensing otherwise), near the goal:
    below the chart's largest stable scale with that latency the loop settles, above it
    the error grows (or the point leaves the image)."""
    import dataclasses

    pytest.importorskip("pybullet")
    from vslib.plant_pybullet import SensingOptions

    K1 = 0.08
    chart = multirate.stability_chart(
        system, [K1], [0.015], joint_period=1e-3, q=goal, latency_frames=1
    )
    largest = chart["max_visual_scale"][0, 0]
    sensing = SensingOptions.ideal().replace(camera_latency_frames=1)
    base = system.with_gains(K1 / 40.0)
    growth = {}
    for factor in (0.7, 1.5):
        near = base.with_visual_gains(factor * largest / (K1 / 40.0))
        near = dataclasses.replace(near, q0=goal + np.array([0.0, 2e-3, -2e-3]))
        run = multirate.simulate_hybrid(near, 1.5, 1e-3, plant="pybullet", sensing=sensing)
        error = run.image_error[:, 0]
        middle = error.size // 2
        ratio = error[-20:].max() / error[middle - 20 : middle].max()
        growth[factor] = math.inf if run.status in STOP_STATUSES else ratio
    assert growth[0.7] < 1.0 < growth[1.5]
    on_time = multirate.stability_chart(system, [K1], [0.015], joint_period=1e-3, q=goal)
    assert largest < 0.5 * on_time["max_visual_scale"][0, 0]


def test_a_string_or_a_configuration_where_a_list_or_a_system_is_meant_is_named(rescaled):
    """controllers="adaptive" and extra_readings="hybrid_15ms_analog" were read as their
    letters; simulate_hybrid(config) raised from dataclasses.replace."""
    from vslib.config import load_config

    with pytest.raises(ConfigError, match=r"controllers: .*got the string 'adaptive'"):
        multirate.noise_latency_study(ONE_POINT, [0.0], [0], controllers="adaptive")
    with pytest.raises(ConfigError, match=r"extra_readings: a list of names, got the string"):
        multirate.timing_study(ONE_POINT, duration=0.03, extra_readings="hybrid_15ms_analog")
    with pytest.raises(SimulationInputError, match="system: expected a servo system"):
        multirate.simulate_hybrid(load_config(ONE_POINT), duration=0.03, camera_period=0.015)
