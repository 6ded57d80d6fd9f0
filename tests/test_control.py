"""Tests of vslib.control: the controller (38)/(61) and the adaptive law (46), rebuilt
from the feature's public methods."""

import numpy as np
import pytest

from vslib.checks import random_frames
from vslib.control import PointController
from vslib.errors import GainError, ShapeError
from vslib.estimation import FrameSet
from vslib.experiments import build_point_system
from vslib.points import PointFeature

K1_MATRIX = np.array([[40.0, 2.0, 0.0], [2.0, 30.0, 1.0], [0.0, 1.0, 20.0]])
B_MATRIX = np.array([[1e-5, 2e-6], [2e-6, 2e-5]])
K3_MATRIX = np.array([[1e-3, 1e-4], [1e-4, 2e-3]])


@pytest.fixture(scope="module")
def system():
    return build_point_system("data/experiments/one_point.yaml")


def _setup(system, rng, n_points):
    """A controller with matrix gains, a frame set, a state and an estimate."""
    arm = system.arm
    offsets = np.array([[0.0, 0.0, 0.0], [0.0, 0.03, 0.02], [0.0, -0.02, -0.03]])[:n_points]
    points = system.points[0] + offsets
    feature = PointFeature(arm, n_points=n_points, fixed_sign=np.sign(system.camera.pz))
    theta = feature.true_parameters(system.camera.M, points)

    def image_at(q):
        te = arm.fkine(q)
        return np.array([system.camera.project(te, x)[0] for x in points])

    yd = image_at(system.q0 + np.array([0.02, -0.03, 0.02]))
    Gamma = rng.uniform(1000.0, 9000.0, size=feature.n_params)
    controller = PointController(feature, yd, K1_MATRIX, B_MATRIX, K3_MATRIX, Gamma)
    frames = FrameSet(feature, controller.K3, capacity=5)
    for j, q in enumerate(random_frames(system, 4, rng, spread=0.05)[0]):
        frames.add(0.05 * j, q, image_at(q))
    q = system.q0 + rng.uniform(-0.02, 0.02, size=3)
    qd = rng.normal(scale=0.2, size=3)
    theta_hat = theta * (1.0 + 0.2 * rng.normal(size=theta.size))
    return controller, frames, feature, q, qd, image_at(q), theta_hat


@pytest.mark.parametrize("n_points", [1, 3])
def test_step_equals_equations_38_and_46(system, rng, n_points):
    controller, frames, feature, q, qd, image, theta_hat = _setup(system, rng, n_points)
    tau, theta_hat_dot, depth_hat = controller.step(q, qd, image, theta_hat, frames)

    errors = image - controller.yd
    interaction_hat = feature.interaction_matrix(q, image, theta_hat).reshape(n_points, 2, 3)
    rate_hat = np.reshape(feature.depth_rate(q, theta_hat), (n_points, 3))
    visual = sum(
        (interaction_hat[s].T + 0.5 * np.outer(rate_hat[s], errors[s])) @ B_MATRIX @ errors[s]
        for s in range(n_points)
    )
    expected_tau = system.arm.gravity(q) - K1_MATRIX @ qd - visual
    scale = np.abs(K1_MATRIX @ qd).max() + np.abs(visual).max()
    np.testing.assert_allclose(tau, expected_tau, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(
        controller.torque(q, qd, image, theta_hat), expected_tau, rtol=0, atol=1e-12 * scale
    )

    regressor = feature.control_regressor(q, image, errors, B_MATRIX)
    history = np.zeros(feature.n_params)
    for record in frames._records:
        frame_q, frame_y = record["q"], record["y"]
        history += (
            feature.estimation_regressor(frame_q, frame_y).T
            @ controller.K3
            @ feature.projection_error(frame_q, frame_y, theta_hat)
        )
    forcing = regressor.T @ qd + history
    expected_rate = -np.linalg.solve(controller.law.Gamma, forcing)
    np.testing.assert_allclose(
        theta_hat_dot,
        expected_rate,
        rtol=0,
        atol=1e-10 * np.abs(expected_rate).max(),
    )
    np.testing.assert_allclose(depth_hat, np.atleast_1d(feature.depth(q, theta_hat)), rtol=1e-12)


def test_controller_at_goal_at_rest_is_gravity_compensation(system):
    controller = system.controller
    q = system.q0
    image = system.measure(q)[0]
    at_goal = PointController(system.feature, image, 40, 1e-5, 1e-3, 5000)
    frames = FrameSet(system.feature, controller.K3, capacity=1)
    tau, rate, _ = at_goal.step(q, np.zeros(3), image, system.theta_hat0, frames)
    np.testing.assert_allclose(tau, system.arm.gravity(q), rtol=1e-14)
    assert np.all(rate == 0.0)


@pytest.mark.parametrize(
    ("gains", "name"),
    [
        ({"K1": 0.0}, "K1"),
        ({"K1": np.diag([1.0, 1.0, -1.0])}, "K1"),
        ({"B": -1e-5}, "B"),
        ({"K3": np.array([[1.0, 2.0], [2.0, 1.0]])}, "K3"),
        ({"K3": np.array([[1.0, 0.5], [0.0, 1.0]])}, "K3"),
        ({"Gamma": np.ones(37)}, "Gamma"),
        ({"Gamma": np.eye(3)}, "Gamma"),
    ],
)
def test_bad_gains_raise_gain_error_naming_the_gain(system, gains, name):
    arguments = {"K1": 40.0, "B": 1e-5, "K3": 1e-3, "Gamma": 5000.0, **gains}
    with pytest.raises(GainError, match=rf"^{name}:"):
        PointController(system.feature, system.yd, **arguments)


def test_wrong_state_shapes_raise_shape_error(system):
    controller = system.controller
    frames = FrameSet(system.feature, controller.K3, capacity=1)
    q, image, theta_hat = system.q0, system.measure(system.q0)[0], system.theta_hat0
    with pytest.raises(ShapeError, match="^q:"):
        controller.step(q[:2], np.zeros(3), image, theta_hat, frames)
    with pytest.raises(ShapeError, match="^qd:"):
        controller.step(q, np.zeros(4), image, theta_hat, frames)
    with pytest.raises(ShapeError, match="^theta_hat:"):
        controller.step(q, np.zeros(3), image, theta_hat[:-1], frames)
    with pytest.raises(ShapeError, match="^theta_hat:"):
        controller.torque(q, np.zeros(3), image, np.full(38, np.nan))
    with pytest.raises(ShapeError, match="^y:"):
        controller.torque(q, np.zeros(3), np.zeros(3), theta_hat)


def test_with_visual_gains_scales_b_k3_gamma_and_keeps_k1(system):
    controller = system.controller
    scaled = controller.with_visual_gains(30.0)
    np.testing.assert_array_equal(scaled.K1, controller.K1)
    np.testing.assert_allclose(scaled.B, 30.0 * controller.B)
    np.testing.assert_allclose(scaled.K3, 30.0 * controller.K3)
    np.testing.assert_allclose(scaled.law.Gamma, 30.0 * controller.law.Gamma)
    with pytest.raises(GainError, match="positive"):
        controller.with_visual_gains(0.0)
