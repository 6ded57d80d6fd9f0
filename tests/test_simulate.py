"""Tests of vslib.simulate: short closed-loop runs of experiment A in both modes, the
implicit solver's Jacobian, the hold integrator, result I/O and the start checks."""

import dataclasses

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from vslib.checks import lyapunov_checks, random_frames
from vslib.errors import FeatureOutOfViewError, SimulationInputError, SingularEstimateError
from vslib.estimation import FrameSet
from vslib.experiments import build_point_system
from vslib.simulate import STOP_STATUSES, SimulationResult, _rhs_factory, rk4_hold, simulate


@pytest.fixture(scope="module")
def system():
    return build_point_system("data/experiments/one_point.yaml")


@pytest.fixture(scope="module")
def continuous_run(system):
    return simulate(system, mode="continuous", duration=0.3)


def _assert_consistent(result, n_params=38):
    count = result.t.size
    assert count >= 2
    shapes = {
        "q": (count, 3),
        "qd": (count, 3),
        "theta_hat": (count, n_params),
        "y": (count, 2),
        "tau": (count, 3),
        "depth": (count, 1),
        "depth_hat": (count, 1),
        "V": (count,),
        "Vdot": (count,),
        "Vdot_predicted": (count,),
    }
    for name, shape in shapes.items():
        array = getattr(result, name)
        assert array.shape == shape, name
        assert np.all(np.isfinite(array)), name
    assert np.all(np.diff(result.t) > 0)
    assert result.frame_q.shape == (result.frame_t.size, 3)


# --- continuous mode ---------------------------------------------------------------


def test_continuous_run_decreases_error_and_v(system, continuous_run):
    result = continuous_run
    assert result.status == "completed"
    assert result.mode == "continuous"
    np.testing.assert_allclose(result.t[-1], 0.3, atol=1e-12)
    _assert_consistent(result)
    error = result.image_error[:, 0]
    assert error[-1] < error[0]
    assert np.max(np.diff(result.V)) <= 1e-9 * result.V[0]
    scale = np.max(np.abs(result.Vdot_predicted))
    np.testing.assert_allclose(result.Vdot, result.Vdot_predicted, rtol=0, atol=1e-8 * scale)
    rise, identity_error = lyapunov_checks(result)
    assert rise <= 1e-9 and identity_error <= 1e-8


def test_continuous_run_logs_the_true_measurements(system, continuous_run):
    result = continuous_run
    for i in (0, result.t.size // 2, result.t.size - 1):
        image, depth = system.measure(result.q[i])
        np.testing.assert_allclose(result.y[i], image.ravel(), rtol=1e-12)
        np.testing.assert_allclose(result.depth[i] * abs(system.camera.pz), depth, rtol=1e-12)
    np.testing.assert_allclose(result.q[0], system.q0, atol=0)
    np.testing.assert_allclose(result.theta_hat[0], system.theta_hat0, atol=0)


def test_time_policy_frames_are_spaced(system, continuous_run):
    spacing = system.policy.spacing
    expected = spacing * np.arange(continuous_run.frame_t.size)
    np.testing.assert_allclose(continuous_run.frame_t, expected, atol=1e-9)
    assert continuous_run.frame_t.size == min(system.policy.k, int(0.3 / spacing + 1e-9) + 1)


def test_continuous_jacobian_matches_finite_differences(system, rng):
    frames = FrameSet(system.feature, system.controller.K3, capacity=5)
    frame_q, frame_y = random_frames(system, 5, rng, spread=0.1)
    for j, (q, y) in enumerate(zip(frame_q, frame_y, strict=True)):
        frames.add(0.05 * j, q, y)
    rhs, jac = _rhs_factory(system, frames)
    z = np.concatenate([system.q0, rng.normal(scale=0.2, size=3), system.theta_hat0])
    analytic = jac(0.0, z)
    numeric = np.empty_like(analytic)
    for k in range(z.size):
        step = 1e-6 * max(1.0, abs(z[k]))
        offset = np.zeros_like(z)
        offset[k] = step
        numeric[:, k] = (rhs(0.0, z + offset) - rhs(0.0, z - offset)) / (2 * step)
    blocks = [slice(0, 3), slice(3, 6), slice(6, None)]
    for rows in blocks:
        for cols in blocks:
            reference = np.linalg.norm(numeric[rows, cols])
            floor = 1e-12 * np.linalg.norm(numeric[rows])
            difference = np.linalg.norm(analytic[rows, cols] - numeric[rows, cols])
            assert difference <= 1e-4 * max(reference, floor), (rows, cols)


# --- sampled mode ------------------------------------------------------------------


def test_sampled_run_with_scaled_gains(system):
    result = simulate(system.with_gains(5e-4), mode="sampled", duration=1.0)
    assert result.status == "completed"
    _assert_consistent(result)
    np.testing.assert_allclose(np.diff(result.t), system.sampling_period, rtol=1e-9)
    error = result.image_error[:, 0]
    assert error[-1] < error[0]


def test_sampled_run_with_literal_gains_stops_cleanly(system):
    result = simulate(system, mode="sampled", duration=0.5)
    assert result.status in ("left_image", "non_finite")
    assert result.status in STOP_STATUSES
    assert result.t[-1] <= 0.1
    _assert_consistent(result)


def test_with_gains_scales_all_four_gains(system):
    scaled = system.with_gains(5e-4)
    ctrl, base = scaled.controller, system.controller
    np.testing.assert_allclose(ctrl.K1, 5e-4 * base.K1, rtol=1e-15)
    np.testing.assert_allclose(ctrl.B, 5e-4 * base.B, rtol=1e-15)
    np.testing.assert_allclose(ctrl.K3, 5e-4 * base.K3, rtol=1e-15)
    np.testing.assert_allclose(ctrl.law.Gamma, 5e-4 * base.law.Gamma, rtol=1e-15)
    np.testing.assert_array_equal(ctrl.yd, base.yd)


# --- hold integrator ---------------------------------------------------------------


def test_rk4_hold_matches_dop853(system, rng):
    arm = system.arm
    q, qd = system.q0, rng.normal(scale=0.3, size=3)
    tau = arm.gravity(q) + np.array([2e-3, -1e-2, 5e-3])
    period = 0.015

    def plant(_t, state):
        return np.concatenate([state[3:], arm.forward_dynamics(state[:3], state[3:], tau)])

    reference = solve_ivp(
        plant, (0.0, period), np.concatenate([q, qd]), method="DOP853", rtol=1e-11, atol=1e-13
    ).y[:, -1]
    q_end, qd_end = rk4_hold(arm, q, qd, tau, period, system.substeps)
    np.testing.assert_allclose(np.concatenate([q_end, qd_end]), reference, rtol=0, atol=1e-7)
    assert np.abs(qd_end - qd).max() > 1e-3  # the test is not trivially at rest


# --- I/O and start checks ----------------------------------------------------------


def test_save_load_round_trip(continuous_run, tmp_path):
    directory = continuous_run.save(tmp_path / "run", summary={"note": "test"})
    loaded = SimulationResult.load(directory)
    for name in SimulationResult.ARRAYS:
        np.testing.assert_array_equal(getattr(loaded, name), getattr(continuous_run, name))
    assert loaded.status == continuous_run.status
    assert loaded.mode == continuous_run.mode
    assert loaded.message == continuous_run.message
    assert loaded.info == continuous_run.info


def test_a_summary_json_cannot_hold_writes_nothing(continuous_run, tmp_path):
    """It wrote arrays.npz, then raised from the JSON encoder: a half-written folder."""
    with pytest.raises(TypeError, match="summary: cannot be written as JSON"):
        continuous_run.save(tmp_path / "run", summary={"x": object()})
    assert not (tmp_path / "run").exists()
    with pytest.raises(FileNotFoundError, match="no summary.json or arrays.npz"):
        SimulationResult.load(tmp_path / "run")


def test_start_outside_image_raises(system):
    q0 = system.q0.copy()
    q0[0] += 1.0
    moved = dataclasses.replace(system, q0=q0)
    with pytest.raises(FeatureOutOfViewError):
        simulate(moved, duration=0.1)


def test_initial_estimate_with_nonpositive_depth_raises(system):
    flipped = dataclasses.replace(system, theta_hat0=-system.theta)
    assert system.feature.depth(system.q0, -system.theta) <= 0
    with pytest.raises(SingularEstimateError):
        simulate(flipped, duration=0.1)


@pytest.mark.parametrize(("mode", "duration"), [("bogus", 0.1), ("continuous", 0.0)])
def test_bad_arguments_raise(system, mode, duration):
    with pytest.raises(ValueError):
        simulate(system, mode=mode, duration=duration)


def test_a_duration_that_is_no_number_or_no_step_is_refused(system):
    """A string or a bool is no duration (float() took "0.1"), and a sampled run shorter
    than one period took no step and reported "completed" at t = 0."""
    for value in ("0.1", True):
        with pytest.raises(SimulationInputError, match="duration: expected a number of seconds"):
            simulate(system, duration=value)
    with pytest.raises(SimulationInputError, match=r"duration: 0.01 s is shorter than one"):
        simulate(system, mode="sampled", duration=0.01)
    assert simulate(system, mode="continuous", duration=0.01).t[-1] == pytest.approx(0.01)
    assert simulate(system, mode="sampled", duration=0.015).t.size == 2  # one whole step
    # a default that comes from the system is named as the system's, not as the argument
    short = dataclasses.replace(system, sampled_duration=0.01)
    with pytest.raises(SimulationInputError, match=r"system.sampled_duration: 0.01 s is shorter"):
        simulate(short, mode="sampled")


def test_non_finite_initial_state_is_refused(system):
    from dataclasses import replace

    from vslib.errors import ShapeError

    theta_hat0 = system.theta_hat0.copy()
    theta_hat0[0] = np.nan
    with pytest.raises(ShapeError, match="theta_hat0"):
        simulate(replace(system, theta_hat0=theta_hat0), duration=0.1)
