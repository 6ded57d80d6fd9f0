"""Tests of vslib.control: the controller (38)/(61) and the adaptive law (46), rebuilt
from the feature's public methods."""

import os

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


# -- baselines: frozen, calibrated and classical IBVS controllers (notebook 06) ---------
from vslib.control import (  # noqa: E402
    CalibratedController,
    ClassicalIBVSController,
    FrozenEstimateController,
    FrozenLaw,
    nearest_rotation,
    point_interaction_matrix,
)
from vslib.simulate import simulate  # noqa: E402


def _ibvs(system, **options):
    """Classical IBVS with the true camera model of ``system``."""
    ctrl = system.controller
    camera = system.camera
    return ClassicalIBVSController(
        ctrl.feature,
        ctrl.yd,
        camera.K,
        camera.T_ce,
        system.points,
        2.0,
        ctrl.K1,
        ctrl.B,
        ctrl.K3,
        ctrl.law.Gamma,
        **options,
    )


def test_frozen_law_has_exactly_zero_inverse():
    law = FrozenLaw(5000.0, 4)
    assert np.array_equal(law.Gamma_inv, np.zeros((4, 4)))
    assert np.array_equal(law.apply_inverse(np.array([1e300, 1.0, -2.0, 3.0])), np.zeros(4))
    assert np.array_equal(law.apply_inverse_batch(np.ones((3, 4))), np.zeros((3, 4)))
    assert np.array_equal(law.Gamma, 5000.0 * np.eye(4))  # kept for V (48) only


def test_frozen_controller_is_the_adaptive_torque_without_update(system, rng):
    controller, frames, feature, q, qd, y, theta_hat = _setup(system, rng, 3)
    frozen = FrozenEstimateController(
        feature, controller.yd, controller.K1, controller.B, controller.K3, 7.0
    )
    tau, rate, depth = frozen.step(q, qd, y, theta_hat, frames)
    tau_ref, rate_ref, depth_ref = controller.step(q, qd, y, theta_hat, frames)
    np.testing.assert_allclose(tau, tau_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(depth, depth_ref, rtol=1e-12)
    assert np.any(rate_ref != 0) and np.array_equal(rate, np.zeros(feature.n_params))
    scaled = frozen.with_gains(0.5)
    assert isinstance(scaled.law, FrozenLaw) and np.allclose(scaled.K1, 0.5 * frozen.K1)


def test_calibrated_controller_uses_the_truth_whatever_the_estimate(system, rng):
    controller, frames, feature, q, qd, y, theta_hat = _setup(system, rng, 1)
    theta = feature.true_parameters(system.camera.M, system.points)
    calibrated = CalibratedController(
        feature, controller.yd, controller.K1, controller.B, controller.K3, 1.0, theta
    )
    tau, rate, _ = calibrated.step(q, qd, y, theta_hat, frames)
    np.testing.assert_allclose(tau, controller.torque(q, qd, y, theta), rtol=1e-12)
    assert not np.allclose(tau, controller.torque(q, qd, y, theta_hat))
    assert np.array_equal(rate, np.zeros(feature.n_params))
    assert np.array_equal(calibrated.with_visual_gains(3.0).theta, theta)
    with pytest.raises(ShapeError, match="theta"):
        CalibratedController(feature, controller.yd, 1.0, 1.0, 1.0, 1.0, theta[:-1])


def test_point_interaction_matrix_predicts_the_image_velocity(rng):
    """ydot = L v_c for a static point seen by a camera moving with twist v_c: the
    finite difference of the pinhole projection, for a camera with skew."""
    K = np.array([[2100.0, 3.0, 330.0], [0.0, 2050.0, 210.0], [0.0, 0.0, 1.0]])
    point = np.array([0.05, -0.03, 0.8])  # camera frame
    twist = rng.normal(size=6) * [0.1, 0.1, 0.1, 0.3, 0.3, 0.3]
    step = 1e-7

    def image(p):
        h = K @ p
        return h[:2] / h[2]

    # the point in the moved camera frame: p' = p - dt (v + omega x p)
    moved = point - step * (twist[:3] + np.cross(twist[3:], point))
    ydot = (image(moved) - image(point)) / step
    L = point_interaction_matrix(image(point)[None, :], [point[2]], K)
    np.testing.assert_allclose(L @ twist, ydot, rtol=1e-5, atol=1e-4)


def test_point_interaction_matrix_matches_machinevision_toolbox():
    """The peer: Corke's machinevision-toolbox, CentralCamera.visjac_p (pixels)."""
    if os.environ.get("VSLIB_REQUIRE_PEERS") == "1":  # CI: the `peers` extra is installed
        import machinevisiontoolbox as mvtb
    else:
        mvtb = pytest.importorskip("machinevisiontoolbox")
    camera = mvtb.CentralCamera(f=0.008, rho=(4e-6, 4.2e-6), pp=(340.0, 199.0))
    uv = np.array([[300.0, 200.0], [420.0, 120.0], [10.0, 470.0]])
    depth = np.array([0.7, 1.3, 0.45])
    ours = point_interaction_matrix(uv, depth, camera.K)
    np.testing.assert_allclose(ours, camera.visjac_p(uv.T, depth), rtol=1e-12, atol=1e-9)


def test_ibvs_image_velocity_from_the_joints(system, rng):
    """With the true model, L J_c qd is the image velocity of the arm's motion (the
    finite difference of system.measure): checks L, J_c and the current depth."""
    ibvs = _ibvs(system)
    q = system.q0 + rng.uniform(-0.02, 0.02, size=3)
    qd = rng.normal(size=3)
    image, depth = system.measure(q)
    np.testing.assert_allclose(ibvs.estimated_depths(q), depth, rtol=1e-12)
    L = point_interaction_matrix(image, depth, system.camera.K)
    step = 1e-7
    ydot = (system.measure(q + step * qd)[0] - image).ravel() / step
    np.testing.assert_allclose(L @ ibvs.camera_jacobian(q) @ qd, ydot, rtol=1e-5, atol=1e-3)


def test_ibvs_law_and_its_gains(system):
    ibvs = _ibvs(system)
    q = system.q0
    image, _ = system.measure(q)
    reference, _ = ibvs.joint_velocity_reference(q, image)
    qd = np.array([0.1, -0.2, 0.05])
    tau, rate, depth = ibvs.step(q, qd, image, system.theta_hat0, None)
    np.testing.assert_allclose(tau, system.arm.gravity(q) + ibvs.Kv @ (reference - qd))
    assert np.array_equal(rate, np.zeros(system.feature.n_params)) and np.all(depth > 0)
    # the joint-space law decreases the error at the rate lambda: L J qd_ref = -lambda e
    L = point_interaction_matrix(image, ibvs.estimated_depths(q), system.camera.K)
    np.testing.assert_allclose(
        L @ ibvs.camera_jacobian(q) @ reference, -2.0 * (image - ibvs.yd).ravel(), rtol=1e-9
    )
    # at the goal and at rest: gravity compensation only
    goal = system.arm.gravity(q)
    np.testing.assert_allclose(ibvs.torque(q, np.zeros(3), ibvs.yd), goal, atol=1e-12)
    scaled = ibvs.with_gains(1e-3)
    assert np.allclose(scaled.Kv, 1e-3 * ibvs.Kv) and scaled.lambda_gain == ibvs.lambda_gain
    visual = ibvs.with_visual_gains(2.0)
    assert np.allclose(visual.Kv, ibvs.Kv) and visual.lambda_gain == 4.0
    with pytest.raises(GainError, match="lambda_gain"):
        ClassicalIBVSController(
            ibvs.feature, ibvs.yd, ibvs.K_hat, np.eye(4), system.points, 0.0, 1.0, 1.0, 1.0, 1.0
        )
    with pytest.raises(ValueError, match="desired_depth"):
        _ibvs(system, depth="desired")
    desired = _ibvs(system, depth="desired", desired_depth=[0.5])
    assert np.array_equal(desired.estimated_depths(q), [0.5])


def test_ibvs_joint_and_camera_mappings_agree_on_six_joints():
    """With 6 joints and 4 points (L J_c of full column rank), (L J)^+ = J^-1 L^+."""
    system = build_point_system("data/experiments/six_dof.yaml")
    joint, camera = _ibvs(system), _ibvs(system, mapping="camera")
    image, _ = system.measure(system.q0)
    first, _ = joint.joint_velocity_reference(system.q0, image)
    second, _ = camera.joint_velocity_reference(system.q0, image)
    np.testing.assert_allclose(first, second, rtol=1e-8, atol=1e-12)


def test_nearest_rotation_is_a_proper_rotation():
    paper = np.array([[-0.3, 0.0, 0.95], [0.0, -1.0, 0.0], [0.95, 0.0, 0.3]])
    rotation = nearest_rotation(paper)
    np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(rotation), 1.0) and np.abs(rotation - paper).max() < 0.01


def test_ibvs_runs_in_both_simulators_and_logs_its_own_torque(system):
    """The sampled loop applies the IBVS torque; the logged tau (recomputed by the
    post-processing through visual_terms_batch) is that torque at the logged states."""
    from dataclasses import replace

    ibvs = _ibvs(system).with_gains(5e-4)
    sys_ibvs = replace(system, controller=ibvs, theta_hat0=system.theta.copy())
    result = simulate(sys_ibvs, mode="sampled", duration=0.3)
    assert result.status == "completed"
    for k in (0, 5, len(result.t) - 1):
        expected = ibvs.torque(result.q[k], result.qd[k], result.y[k].reshape(-1, 2))
        np.testing.assert_allclose(result.tau[k], expected, rtol=1e-10, atol=1e-14)
    assert np.array_equal(result.theta_hat[-1], sys_ibvs.theta_hat0)
    continuous = simulate(replace(sys_ibvs, controller=_ibvs(system)), duration=0.3)
    assert continuous.status == "completed"
    assert continuous.image_error[-1].max() < 0.7 * continuous.image_error[0].max()
