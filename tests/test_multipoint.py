"""Several points (Sec. III.E, Eq. (61)): the shared parameterization for S = 3, the
independent per-point variant (``shared=False``), on the paper's arm and on the PUMA 560,
and a short closed loop on each arm.
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vslib.camera import Camera
from vslib.checks import lyapunov_checks
from vslib.experiments import build_point_system
from vslib.points import PointFeature, n_point_parameters
from vslib.robots import PaperArm, Puma560
from vslib.simulate import simulate

#: Time step (s) of the central differences along ``qd``.
FD_STEP = 1e-6


@pytest.fixture(scope="module")
def puma():
    arm = Puma560()
    yield arm
    arm.close()


@pytest.fixture(scope="module", params=["paper_arm", "puma560"])
def arm(request, puma):
    return PaperArm() if request.param == "paper_arm" else puma


def geometry(arm, seed, n_points=3, shared=True):
    """A random camera mount and ``n_points`` points 0.3-0.6 m in front of it."""
    rng = np.random.default_rng(seed)
    T_ec = np.eye(4)
    T_ec[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    T_ec[:3, 3] = rng.normal(scale=0.05, size=3)
    camera = Camera(1900.0, 2100.0, 310.0, 230.0, T_ec, skew=2.0)
    q0 = rng.uniform(-1.0, 1.0, size=arm.n)
    local = np.column_stack(
        [
            rng.uniform(-0.05, 0.05, size=(n_points, 2)),
            rng.uniform(0.3, 0.6, size=n_points),
            np.ones(n_points),
        ]
    )
    points = (local @ (arm.fkine(q0) @ T_ec).T)[:, :3]
    feature = PointFeature(arm, n_points=n_points, fixed_sign=np.sign(camera.pz), shared=shared)
    theta = feature.true_parameters(camera.M, points)
    return camera, points, feature, theta, q0, rng


def true_image(arm, camera, points, q):
    return np.array([camera.project(arm.fkine(q), x)[0] for x in points])


@pytest.mark.parametrize("shared", [True, False])
def test_shapes_and_counts(arm, shared):
    camera, points, feature, theta, q0, _ = geometry(arm, 1, shared=shared)
    assert feature.n_params == (92 if shared else 114) == n_point_parameters(3, shared)
    assert theta.shape == (feature.n_params,)
    y = true_image(arm, camera, points, q0)
    assert feature.interaction_matrix(q0, y, theta).shape == (6, arm.n)
    assert feature.depth(q0, theta).shape == (3,)
    assert feature.depth_rate(q0, theta).shape == (3, arm.n)
    assert feature.control_regressor(q0, y, y - y[::-1], 1e-5).shape == (arm.n, feature.n_params)
    assert feature.estimation_regressor(q0, y).shape == (6, feature.n_params)
    names = feature.parameter_names()
    assert len(names) == len(set(names)) == feature.n_params


@pytest.mark.parametrize("shared", [True, False])
def test_projection_depth_and_finite_differences(arm, shared):
    camera, points, feature, theta, q0, rng = geometry(arm, 2, shared=shared)
    for q in q0 + rng.normal(scale=0.05, size=(3, arm.n)):
        qd = rng.normal(size=arm.n)
        y = true_image(arm, camera, points, q)
        assert np.allclose(feature.project(q, theta), y, atol=1e-9)
        depth = np.array([camera.project(arm.fkine(q), x)[1] for x in points])
        assert np.allclose(feature.depth(q, theta), depth / abs(camera.pz))
        # Eq. (11): ydot = A qd / depth, and Eq. (10): d depth/dt = a . qd
        plus, minus = q + FD_STEP * qd, q - FD_STEP * qd
        ydot = (true_image(arm, camera, points, plus) - true_image(arm, camera, points, minus)) / (
            2 * FD_STEP
        )
        interaction = feature.interaction_matrix(q, y, theta).reshape(3, 2, arm.n)
        predicted = (interaction @ qd) / feature.depth(q, theta)[:, None]
        assert np.allclose(predicted, ydot, rtol=1e-6, atol=1e-6 * np.abs(ydot).max())
        depth_dot = (feature.depth(plus, theta) - feature.depth(minus, theta)) / (2 * FD_STEP)
        assert np.allclose(feature.depth_rate(q, theta) @ qd, depth_dot, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("shared", [True, False])
def test_regressor_identities(arm, shared):
    """Eq. (40) summed over the points (61), and Eq. (43) with ``ep(theta) = 0`` (42)."""
    camera, points, feature, theta, q0, rng = geometry(arm, 3, shared=shared)
    theta_hat = theta * (1.0 + 0.1 * rng.normal(size=theta.size))
    B = np.array([[2e-5, 3e-6], [3e-6, 1e-5]])
    y = true_image(arm, camera, points, q0)
    dy = rng.normal(scale=30.0, size=(3, 2))
    A = feature.interaction_matrix(q0, y, theta).reshape(3, 2, arm.n)
    A_hat = feature.interaction_matrix(q0, y, theta_hat).reshape(3, 2, arm.n)
    a = feature.depth_rate(q0, theta)
    a_hat = feature.depth_rate(q0, theta_hat)
    expected = -sum(
        ((A_hat[s] - A[s]).T + np.outer(a_hat[s] - a[s], dy[s]) / 2) @ B @ dy[s] for s in range(3)
    )
    regressor = feature.control_regressor(q0, y, dy, B)
    assert np.allclose(regressor @ (theta_hat - theta), expected, rtol=1e-9, atol=1e-12)
    assert np.allclose(feature.projection_error(q0, y, theta), 0.0, atol=1e-8)
    W = feature.estimation_regressor(q0, y)
    assert np.allclose(
        W @ (theta_hat - theta), feature.projection_error(q0, y, theta_hat), rtol=1e-9, atol=1e-9
    )


def test_independent_agrees_with_shared_at_the_truth(arm):
    """With every copy of ``Omega, chi`` equal, the per-point model is the shared one."""
    camera, points, shared, theta, q0, _ = geometry(arm, 4)
    independent = PointFeature(arm, n_points=3, fixed_sign=shared.fixed_sign, shared=False)
    theta_i = independent.true_parameters(camera.M, points)
    y = true_image(arm, camera, points, q0)
    assert np.allclose(
        independent.interaction_matrix(q0, y, theta_i), shared.interaction_matrix(q0, y, theta)
    )
    assert np.allclose(independent.theta_matrices(theta_i), shared.theta_matrices(theta))
    M = independent.projection_matrix(theta_i)
    assert M.shape == (3, 3, 4) and np.allclose(M, shared.projection_matrix(theta))
    # S = 1 is the same class and the same layout either way
    single = PointFeature(arm, fixed_sign=shared.fixed_sign, shared=False)
    assert single.shared and single.n_params == 38


@pytest.mark.parametrize(
    ("config", "duration"),
    [("data/experiments/three_points.yaml", 0.3), ("data/experiments/six_dof.yaml", 0.1)],
)
def test_short_closed_loop(config, duration):
    system = build_point_system(config)
    result = simulate(system, mode="continuous", duration=duration)
    assert result.status == "completed"
    rise, vdot_error = lyapunov_checks(result)
    assert rise <= 1e-9
    assert vdot_error < 1e-6
    assert np.all(result.image_error[-1] < result.image_error[0])
    assert result.y.shape[1] == 2 * system.feature.n_points
