"""Tests of vslib.points: the linear parameterization (Eqs. (7)-(9)), the
depth-independent interaction matrix (10)-(12), Prop. 1 (13), Property 3 and the
regressor identities (40) and (43), for one point and for three points (Eq. (61)).

Each identity is checked on the geometry of experiment A and on a random camera mount,
so that it is not tied to one configuration.
"""

from dataclasses import dataclass

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vslib.camera import Camera
from vslib.checks import numerical_rank, random_frames
from vslib.errors import GainError, ShapeError, SingularEstimateError
from vslib.experiments import build_point_system
from vslib.linalg import skew
from vslib.points import PointFeature
from vslib.robots import PaperArm

#: The 6 parameters ``Omega_i3 x_3`` and ``Omega_i3`` that never enter the projection
#: for the 3-DOF arm (``R_33 = xi_3 = 0`` for every ``q``).
ZERO_COLUMNS = [8, 17, 26, 29, 32, 35]
#: Time step (s) of the central differences along ``qd``.
FD_STEP = 1e-6


@dataclass
class Geometry:
    """One camera, arm and set of points, with the feature and its true parameters."""

    arm: object
    camera: object
    points: np.ndarray
    feature: object
    theta: np.ndarray
    q0: np.ndarray

    def true_image(self, q):
        return np.array([self.camera.project(self.arm.fkine(q), x)[0] for x in self.points])

    def true_depth(self, q):
        return np.array([self.camera.project(self.arm.fkine(q), x)[1] for x in self.points])


@pytest.fixture(scope="module")
def system():
    return build_point_system("data/experiments/one_point.yaml")


def _random_geometry(seed, n_points=1):
    """A random camera mount on the paper's arm and points 0.3-0.6 m in front of it."""
    rng = np.random.default_rng(seed)
    arm = PaperArm()
    T_ec = np.eye(4)
    T_ec[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    T_ec[:3, 3] = rng.normal(scale=0.05, size=3)
    camera = Camera(1900.0, 2100.0, 310.0, 230.0, T_ec, skew=2.0)
    q0 = rng.uniform(-1.0, 1.0, size=3)
    in_camera = np.column_stack(
        [
            rng.uniform(-0.03, 0.03, size=n_points),
            rng.uniform(-0.03, 0.03, size=n_points),
            rng.uniform(0.3, 0.6, size=n_points),
            np.ones(n_points),
        ]
    )
    points = (in_camera @ (arm.fkine(q0) @ T_ec).T)[:, :3]
    feature = PointFeature(arm, n_points=n_points, fixed_sign=np.sign(camera.pz))
    theta = feature.true_parameters(camera.M, points)
    return Geometry(arm, camera, points, feature, theta, q0)


def _experiment_geometry(system, n_points=1):
    points = system.points
    if n_points > 1:
        offsets = np.array([[0.0, 0.0, 0.0], [0.0, 0.03, 0.02], [0.0, -0.02, -0.03]])
        points = system.points[0] + offsets[:n_points]
    feature = PointFeature(system.arm, n_points=n_points, fixed_sign=np.sign(system.camera.pz))
    theta = feature.true_parameters(system.camera.M, points)
    return Geometry(system.arm, system.camera, points, feature, theta, system.q0)


@pytest.fixture(scope="module", params=["experiment_a", "random_mount"])
def geometry(request, system):
    if request.param == "experiment_a":
        return _experiment_geometry(system)
    return _random_geometry(7)


@pytest.fixture(scope="module", params=["experiment_a", "random_mount"])
def geometry3(request, system):
    if request.param == "experiment_a":
        return _experiment_geometry(system, n_points=3)
    return _random_geometry(11, n_points=3)


def nearby_joints(geometry, rng, count=5, spread=0.05):
    """Joint angles near ``q0`` where every point is in front of the camera."""
    joints = []
    while len(joints) < count:
        q = geometry.q0 + rng.uniform(-spread, spread, size=3)
        if np.all(geometry.true_depth(q) > 0.05):
            joints.append(q)
    return joints


def random_spd(rng, size, scale=1.0):
    factor = rng.normal(size=(size, size))
    return scale * (factor @ factor.T + size * np.eye(size))


# --- parameters ---------------------------------------------------------------------


def test_experiment_objects(system):
    assert system.feature.n_params == 38
    assert system.theta.shape == (38,)
    assert len(system.feature.parameter_names()) == 38
    assert system.feature.parameter_names()[8] == "Omega13*x3"
    assert system.feature.parameter_names()[29] == "Omega13"


def test_true_parameters_are_products_over_abs_pz(geometry):
    feature, camera, points = geometry.feature, geometry.camera, geometry.points
    phi = feature.products(camera.M, points)
    assert phi[-1] == camera.pz
    np.testing.assert_allclose(geometry.theta, phi[:-1] / abs(camera.pz), rtol=1e-15)
    assert feature.fixed_sign == np.sign(camera.pz)
    M = camera.M
    np.testing.assert_allclose(
        geometry.theta[:27],
        np.einsum("ij,k->ijk", M[:, :3], points[0]).ravel() / abs(camera.pz),
        rtol=1e-14,
    )
    np.testing.assert_allclose(
        feature.projection_matrix(geometry.theta), M / abs(camera.pz), rtol=1e-14
    )


def test_depth_and_projection_match_camera(geometry, rng):
    feature, theta = geometry.feature, geometry.theta
    for q in nearby_joints(geometry, rng):
        np.testing.assert_allclose(
            feature.depth(q, theta) * abs(geometry.camera.pz), geometry.true_depth(q)[0], rtol=1e-12
        )
        np.testing.assert_allclose(feature.project(q, theta), geometry.true_image(q)[0], rtol=1e-12)


# --- Eqs. (10)-(12) -------------------------------------------------------------------


def test_image_velocity_matches_finite_differences(geometry, rng):
    feature, theta, arm = geometry.feature, geometry.theta, geometry.arm
    for q in nearby_joints(geometry, rng):
        qd = rng.normal(size=3)
        image = geometry.true_image(q)[0]
        interaction = feature.interaction_matrix(q, image, theta)
        predicted = interaction @ qd / feature.depth(q, theta)
        numeric = (
            geometry.camera.project(arm.fkine(q + FD_STEP * qd), geometry.points[0])[0]
            - geometry.camera.project(arm.fkine(q - FD_STEP * qd), geometry.points[0])[0]
        ) / (2 * FD_STEP)
        np.testing.assert_allclose(predicted, numeric, rtol=0, atol=1e-6 * np.linalg.norm(numeric))


def test_depth_rate_matches_finite_differences(geometry, rng):
    feature, theta = geometry.feature, geometry.theta
    scale = abs(geometry.camera.pz)
    for q in nearby_joints(geometry, rng):
        qd = rng.normal(size=3)
        numeric = (geometry.true_depth(q + FD_STEP * qd) - geometry.true_depth(q - FD_STEP * qd))[
            0
        ] / (2 * FD_STEP * scale)
        predicted = feature.depth_rate(q, theta) @ qd
        np.testing.assert_allclose(predicted, numeric, rtol=1e-6)


# --- regressor identities (40) and (43) ------------------------------------------------


def _control_identity_rhs(feature, q, image, dy, theta, theta_hat, B):
    """``-sum_s ((A_hat_s - A_s)^T + (a_hat_s - a_s) dy_s^T / 2) B dy_s`` (Eqs. (40), (61))."""
    n_points = feature.n_points
    interaction = feature.interaction_matrix(q, image, theta).reshape(n_points, 2, -1)
    interaction_hat = feature.interaction_matrix(q, image, theta_hat).reshape(n_points, 2, -1)
    rate = np.reshape(feature.depth_rate(q, theta), (n_points, -1))
    rate_hat = np.reshape(feature.depth_rate(q, theta_hat), (n_points, -1))
    errors = np.reshape(dy, (n_points, 2))
    total = np.zeros(feature.n)
    for s in range(n_points):
        total -= (
            (
                (interaction_hat[s] - interaction[s]).T
                + 0.5 * np.outer(rate_hat[s] - rate[s], errors[s])
            )
            @ B
            @ errors[s]
        )
    return total


@pytest.mark.parametrize("gain_kind", ["scalar", "matrix"])
def test_control_regressor_identity_40(geometry, rng, gain_kind):
    feature, theta = geometry.feature, geometry.theta
    for q in nearby_joints(geometry, rng, count=4):
        image = geometry.true_image(q)[0]
        dy = rng.normal(scale=50.0, size=2)
        theta_hat = theta * (1.0 + 0.3 * rng.normal(size=theta.size))
        B = 1e-5 if gain_kind == "scalar" else random_spd(rng, 2, 1e-5)
        B_matrix = B * np.eye(2) if gain_kind == "scalar" else B
        lhs = feature.control_regressor(q, image, dy, B) @ (theta_hat - theta)
        rhs = _control_identity_rhs(feature, q, image, dy, theta, theta_hat, B_matrix)
        np.testing.assert_allclose(lhs, rhs, rtol=0, atol=1e-10 * np.abs(rhs).max())


def test_estimation_regressor_identity_43(geometry, rng):
    feature, theta = geometry.feature, geometry.theta
    for q in nearby_joints(geometry, rng, count=4):
        image = geometry.true_image(q)[0]
        theta_hat = theta * (1.0 + 0.3 * rng.normal(size=theta.size))
        error = feature.projection_error(q, image, theta_hat)
        lhs = feature.estimation_regressor(q, image) @ (theta_hat - theta)
        np.testing.assert_allclose(lhs, error, rtol=0, atol=1e-10 * np.abs(error).max())
        # Eq. (42): zero at the truth, relative to the size of its two terms cz*y and P h
        at_truth = feature.projection_error(q, image, theta)
        scale = feature.depth(q, theta) * np.linalg.norm(image)
        assert np.abs(at_truth).max() <= 1e-12 * scale


# --- ranks, Prop. 1 and its printed form ----------------------------------------------------


def _inverse_pose(arm, q):
    te = arm.fkine(q)
    rotation = te[:3, :3].T
    return rotation, -rotation @ te[:3, 3]


def test_rank_of_interaction_and_point_jacobian(geometry, rng):
    feature, theta = geometry.feature, geometry.theta
    for q in nearby_joints(geometry, rng):
        image = geometry.true_image(q)[0]
        assert np.linalg.matrix_rank(feature.interaction_matrix(q, image, theta)) == 2
        assert np.linalg.matrix_rank(feature.point_jacobian(q, geometry.points[0])) == 3


def test_point_jacobian_matches_finite_differences(geometry, rng):
    arm, point = geometry.arm, geometry.points[0]

    def in_end_effector(q):
        rotation, xi = _inverse_pose(arm, q)
        return rotation @ point + xi

    for q in nearby_joints(geometry, rng):
        qd = rng.normal(size=3)
        numeric = (in_end_effector(q + FD_STEP * qd) - in_end_effector(q - FD_STEP * qd)) / (
            2 * FD_STEP
        )
        predicted = geometry.feature.point_jacobian(q, point) @ qd
        np.testing.assert_allclose(predicted, numeric, rtol=0, atol=1e-7 * np.linalg.norm(numeric))


def test_proposition_1_printed_form_is_a_typo(geometry, rng):
    """Paper's (13) ``(sk(Rx+xi), I3) diag(R,R) J`` is wrong; ``(-I3, sk(Rx+xi))`` is right."""
    arm, point = geometry.arm, geometry.points[0]
    for q in nearby_joints(geometry, rng, count=3):
        rotation, xi = _inverse_pose(arm, q)
        in_ee = rotation @ point + xi
        block = np.kron(np.eye(2), rotation) @ arm.jacobian(q)
        printed = np.hstack([skew(in_ee), np.eye(3)]) @ block
        corrected = np.hstack([-np.eye(3), skew(in_ee)]) @ block
        numeric = np.column_stack(
            [
                (
                    (rotation_q := _inverse_pose(arm, q + FD_STEP * e))[0] @ point
                    + rotation_q[1]
                    - (back := _inverse_pose(arm, q - FD_STEP * e))[0] @ point
                    - back[1]
                )
                / (2 * FD_STEP)
                for e in np.eye(3)
            ]
        )
        scale = np.abs(numeric).max()
        np.testing.assert_allclose(corrected, numeric, rtol=0, atol=1e-7 * scale)
        assert np.abs(printed - numeric).max() > 0.1 * scale


# --- what the paper overcounts (Prop. 3) ---------------------------------------------------


def test_regressor_columns_vanish_for_three_dof_arm(geometry, rng):
    feature = geometry.feature
    others = np.setdiff1d(np.arange(feature.n_params), ZERO_COLUMNS)
    for q in nearby_joints(geometry, rng, count=4):
        image = geometry.true_image(q)[0]
        estimation = feature.estimation_regressor(q, image)
        control = feature.control_regressor(q, image, rng.normal(size=2), 1e-5)
        # zero up to round-off: xi_3 = -(Re^T pe)_3 cancels to ~1e-17 m, not exactly 0
        for regressor in (estimation, control):
            scale = np.abs(regressor[:, others]).max()
            assert scale > 0
            assert np.abs(regressor[:, ZERO_COLUMNS]).max() <= 1e-12 * scale


def test_identifiability_rank_is_32_not_38(system, rng):
    frame_q, frame_y = random_frames(system, 60, rng, spread=0.5)
    stacked = np.vstack(
        [system.feature.estimation_regressor(q, y) for q, y in zip(frame_q, frame_y, strict=True)]
    )
    assert stacked.shape == (120, 38)
    assert numerical_rank(stacked) == 32
    assert numerical_rank(np.delete(stacked, ZERO_COLUMNS, axis=1)) == 32


# --- errors --------------------------------------------------------------------------


@pytest.mark.parametrize("pz", [0.0, 1e-15, -1e-15])
def test_zero_pz_raises(system, pz):
    """pz = 0 and pz at round-off of the other products (theta would be ~1e18) alike."""
    M = system.camera.M.copy()
    M[2, 3] = pz
    with pytest.raises(SingularEstimateError, match="M34"):
        system.feature.true_parameters(M, system.points)


def test_wrong_sign_of_pz_raises(system):
    with pytest.raises(SingularEstimateError, match="sign"):
        system.feature.true_parameters(-system.camera.M, system.points)


def test_wrong_shapes_raise(system):
    feature, q = system.feature, system.q0
    image = system.measure(q)[0]
    with pytest.raises(ShapeError, match="theta"):
        feature.depth(q, system.theta[:37])
    with pytest.raises(ShapeError, match="y"):
        feature.projection_error(q, np.append(image, 1.0), system.theta)
    with pytest.raises(ShapeError, match="x"):
        feature.true_parameters(system.camera.M, np.zeros((2, 3)))
    with pytest.raises(ShapeError, match="M"):
        feature.true_parameters(system.camera.M[:2], system.points)
    with pytest.raises(ShapeError, match="q"):
        feature.interaction_matrix(q[:2], image, system.theta)


# --- several points (Sec. III.E) --------------------------------------------------------


def test_three_points_shapes(geometry3):
    feature = geometry3.feature
    assert feature.n_params == 92
    q = geometry3.q0
    image = geometry3.true_image(q)
    assert feature.interaction_matrix(q, image, geometry3.theta).shape == (6, 3)
    assert feature.estimation_regressor(q, image).shape == (6, 92)
    assert feature.control_regressor(q, image, np.zeros((3, 2)), 1e-5).shape == (3, 92)
    np.testing.assert_allclose(
        feature.depth(q, geometry3.theta) * abs(geometry3.camera.pz),
        geometry3.true_depth(q),
        rtol=1e-12,
    )


def test_three_points_identities(geometry3, rng):
    feature, theta = geometry3.feature, geometry3.theta
    for q in nearby_joints(geometry3, rng, count=3, spread=0.02):
        image = geometry3.true_image(q)
        dy = rng.normal(scale=50.0, size=(3, 2))
        theta_hat = theta * (1.0 + 0.3 * rng.normal(size=theta.size))
        B = random_spd(rng, 2, 1e-5)
        lhs = feature.control_regressor(q, image, dy, B) @ (theta_hat - theta)
        rhs = _control_identity_rhs(feature, q, image, dy, theta, theta_hat, B)
        np.testing.assert_allclose(lhs, rhs, rtol=0, atol=1e-10 * np.abs(rhs).max())
        error = feature.projection_error(q, image, theta_hat)
        assert error.shape == (6,)
        np.testing.assert_allclose(
            feature.estimation_regressor(q, image) @ (theta_hat - theta),
            error,
            rtol=0,
            atol=1e-10 * np.abs(error).max(),
        )


def test_three_points_image_velocity(geometry3, rng):
    feature, theta = geometry3.feature, geometry3.theta
    for q in nearby_joints(geometry3, rng, count=3, spread=0.02):
        qd = rng.normal(size=3)
        image = geometry3.true_image(q)
        interaction = feature.interaction_matrix(q, image, theta).reshape(3, 2, 3)
        predicted = interaction @ qd / feature.depth(q, theta)[:, None]
        numeric = (
            geometry3.true_image(q + FD_STEP * qd) - geometry3.true_image(q - FD_STEP * qd)
        ) / (2 * FD_STEP)
        for s in range(3):
            np.testing.assert_allclose(
                predicted[s], numeric[s], rtol=0, atol=1e-6 * np.linalg.norm(numeric[s])
            )


def test_regressor_refuses_bad_gain_and_non_finite_theta(system):
    feature, q = system.feature, system.q0
    image, _ = system.measure(q)
    with pytest.raises(GainError, match="B: must be positive"):
        feature.control_regressor(q, image, np.ones(2), -1.0)
    theta = system.theta.copy()
    theta[3] = np.nan
    with pytest.raises(ShapeError, match="non-finite"):
        feature.interaction_matrix(q, image, theta)
