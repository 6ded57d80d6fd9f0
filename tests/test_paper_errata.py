"""Numerical evidence for the paper's errors listed in docs/equations.md ("Where the paper
is wrong") that no other test shows: each test computes both the printed and the
corrected form (or the library's reading) and asserts that only the latter holds.

The equation numbers are those of Wang, Liu, Zhou, IEEE T-RO 24(4), 2008. Other entries of
that list are shown by tests elsewhere (test_points.py, test_lines.py, test_config.py,
test_checks.py, test_lyapunov.py); docs/equations.md names them.
"""

from pathlib import Path

import numpy as np
import pytest

from vslib.camera import Camera, invert_transform
from vslib.checks import random_frames
from vslib.config import load_config
from vslib.control import LineController
from vslib.errors import SingularEstimateError
from vslib.estimation import FrameSet
from vslib.experiments import build_line_system, build_point_system
from vslib.linalg import skew
from vslib.lines import LineFeature
from vslib.lyapunov import lyapunov_function
from vslib.points import PointFeature

DATA = Path(__file__).resolve().parents[1] / "data" / "experiments"
#: Camera axes in end-effector coordinates, as in one_point.yaml: the optical axis is EE x.
LOOK_ALONG_LINK_3 = np.array([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]])


@pytest.fixture(scope="module")
def point_system():
    return build_point_system(DATA / "one_point.yaml")


@pytest.fixture(scope="module")
def line_system():
    return build_line_system(load_config(DATA / "line.yaml"))


def _camera(camera, translation):
    """``camera``'s intrinsics, looking along link 3, mounted at ``translation`` (EE frame)."""
    T_ec = np.eye(4)
    T_ec[:3, :3] = LOOK_ALONG_LINK_3
    T_ec[:3, 3] = translation
    return Camera(camera.au, camera.av, camera.u0, camera.v0, T_ec, camera.width, camera.height)


def _line_in_end_effector(system, q):
    """``(M Te^-1 [xP; 1], M Te^-1 [u; 0])`` with the true camera and the unit direction."""
    inverse = invert_transform(system.arm.fkine(q))
    u = system.line_direction / np.linalg.norm(system.line_direction)
    M = system.camera.M
    return M @ inverse @ np.append(system.line_point, 1.0), M @ inverse @ np.append(u, 0.0)


def _vector_field(system, frames, z):
    """``(qd, qdd, dtheta_hat/dt)`` of the closed loop: controller, adaptive law, plant."""
    n = system.arm.n
    q, qd, theta_hat = z[:n], z[n : 2 * n], z[2 * n :]
    measurement, _ = system.measure(q)
    tau, theta_hat_dot, _ = system.controller.step(q, qd, measurement, theta_hat, frames)
    return np.concatenate([qd, system.arm.forward_dynamics(q, qd, tau), theta_hat_dot])


def _state_with_frames(system, rng, n_frames, relative_error, speed):
    """Stored frames at random configurations near ``q0`` and a state ``(q, qd, theta_hat)``
    near ``q0`` with the feature in view and ``theta_hat`` a little off the truth."""
    frames = FrameSet(system.feature, system.controller.K3, capacity=n_frames)
    frame_q, frame_y = random_frames(system, n_frames, rng, spread=0.1)
    for j, (q, y) in enumerate(zip(frame_q, frame_y, strict=True)):
        frames.add(0.01 * j, q, y)
    while True:
        q = system.q0 + rng.uniform(-0.02, 0.02, size=system.arm.n)
        measurement, depth = system.measure(q)
        if np.all(depth > 0) and system.image_clearance(measurement) > 0:
            break
    qd = rng.normal(scale=speed, size=system.arm.n)
    theta_hat = system.theta + relative_error * np.abs(system.theta).max() * rng.normal(
        size=system.theta.size
    )
    return frames, np.concatenate([q, qd, theta_hat])


def _rate_along(function, z, field, step):
    """d/dt of ``function`` along ``field`` by central differences, Richardson-extrapolated
    over ``step`` and ``2 step``."""

    def central(h):
        return (function(z + h * field) - function(z - h * field)) / (2.0 * h)

    return (4.0 * central(step) - central(2.0 * step)) / 3.0


# --- points -----------------------------------------------------------------------------


def test_eq9_eq45_normalization_by_abs_pz(point_system):
    """(9) is garbled and (45) prints phi_l: theta_p = phi_p / |pz| (38 of the 39 products of
    (7)), and dividing by |pz| keeps the scaled depth positive when pz < 0, where the
    paper's literal "cz / pz" would make the depth weight of V (48) negative."""
    system = point_system
    camera = _camera(system.camera, [0.03, 0.0, 0.02])  # 3 cm ahead of the tip
    assert camera.pz == pytest.approx(-0.03)
    feature = PointFeature(system.arm)
    phi = feature.products(camera.M, system.points)
    assert phi.shape == (39,) and phi[-1] == camera.pz
    theta = feature.true_parameters(camera.M, system.points)
    assert theta.shape == (38,) and feature.fixed_sign == -1.0
    np.testing.assert_allclose(theta, phi[:-1] / abs(camera.pz), rtol=1e-15)
    lines = LineFeature(system.arm, "paper", check_fixed=False)
    assert lines.products(camera.M, [0.0, 0.4, 0.1], [0.6, 0.6, 0.0]).size == 108
    _, cz = camera.project(system.arm.fkine(system.q0), system.points[0])
    assert cz > 0
    assert feature.depth(system.q0, theta) == pytest.approx(cz / abs(camera.pz), rel=1e-12)
    assert cz / camera.pz < 0


def test_pz_zero_is_a_physical_mount_and_is_refused(point_system):
    """pz = M34 is the depth of the end-effector origin in the camera frame: 0 for a camera
    beside the tip whose optical centre is level with the EE origin along the optical
    axis. It sees the point, but Eq. (9) cannot normalize: the library refuses it."""
    system = point_system
    camera = _camera(system.camera, [0.0, 0.0, 0.02])
    assert camera.pz == 0.0
    y, cz = camera.project(system.arm.fkine(system.q0), system.points[0])
    assert cz > 0 and camera.in_image(y)
    with pytest.raises(SingularEstimateError, match="M34"):
        PointFeature(system.arm).true_parameters(camera.M, system.points)


def test_property4_sigma_p_is_zero_property6_sigma_l_is_not_constant(point_system, line_system):
    """(14): A rho = Q theta_p + sigma_p with sigma_p = 0 (the fixed chi_3 multiplies the
    constant 1 of [x; 1], whose derivative vanishes), so A and a are linear in theta_p.
    (35): for lines the fixed parameter does enter L: sigma_l = L(theta_l = 0) rho, which
    changes with q (it is not the constant the paper calls it)."""
    feature, q = point_system.feature, point_system.q0
    y, _ = point_system.measure(q)
    zero = np.zeros(feature.n_params)
    assert np.all(feature.interaction_matrix(q, y, zero) == 0.0)
    assert np.all(feature.depth_rate(q, zero) == 0.0)
    rng = np.random.default_rng(3)
    first, second = rng.normal(size=(2, feature.n_params))
    np.testing.assert_allclose(
        feature.interaction_matrix(q, y, first + second),
        feature.interaction_matrix(q, y, first) + feature.interaction_matrix(q, y, second),
        rtol=1e-12,
        atol=1e-12 * np.abs(feature.interaction_matrix(q, y, first)).max(),
    )
    lines, theta = line_system.feature, line_system.theta
    zero_l = np.zeros(lines.n_params)
    rho = np.array([1.0, -0.5, 0.3])
    sigma = []
    for q_line in (line_system.q0, line_system.q0 + 0.1):
        n = lines.normal(q_line, theta)
        sigma.append(lines.interaction_matrix(q_line, n, zero_l) @ rho)
    assert np.linalg.norm(sigma[0]) > 0
    assert np.linalg.norm(sigma[0] - sigma[1]) > 0.1 * np.linalg.norm(sigma[0])


def test_eq55_lacks_the_factor_2_of_eq74(point_system):
    """d/dt of Vdot (54) = -qd' K1 qd - sum ep' K3 ep along the closed loop is
    -2 qdd' K1 qd - 2 sum dep' K3 ep, as (74) prints for lines; (55) drops the first 2."""
    system = point_system.with_gains(5e-4)  # the loop of the literal gains on a slower scale
    K1 = system.controller.K1
    rng = np.random.default_rng(5)
    for _ in range(3):
        frames, z = _state_with_frames(system, rng, 5, relative_error=1e-6, speed=0.2)
        field = _vector_field(system, frames, z)
        qd, qdd, theta_hat_dot = field[:3], field[3:6], field[6:]

        def vdot_54(state, frames=frames):
            return -state[3:6] @ K1 @ state[3:6] - frames.error_energy(state[6:])

        numeric = _rate_along(vdot_54, z, field, 1e-3)
        errors = frames.errors(z[6:]).ravel()
        K3 = np.kron(np.eye(len(frames)), frames.K3)
        frame_term = 2.0 * (frames.stacked_regressor() @ theta_hat_dot) @ K3 @ errors
        as_74 = -2.0 * qdd @ K1 @ qd - frame_term
        as_55 = -qdd @ K1 @ qd - frame_term
        np.testing.assert_allclose(numeric, as_74, rtol=1e-8)
        assert abs(numeric - as_55) > 0.1 * abs(numeric)


# --- lines ------------------------------------------------------------------------------


def test_eq20_drops_the_length_pp1(line_system):
    """(17) defines b = czP czP1 (Og p x Og p1) from two points P, P1 of the line; the last
    line of (20), (M Te^-1 [xP; 1]) x (M Te^-1 [u; 0]) with the unit u, is that b divided by
    |PP1|. The normal n is the same either way."""
    system = line_system
    te = system.arm.fkine(system.q0)
    u = system.line_direction / np.linalg.norm(system.line_direction)
    for length in (0.05, 0.2):
        other = system.line_point + length * u
        y_p, z_p = system.camera.project(te, system.line_point)
        y_p1, z_p1 = system.camera.project(te, other)
        b_17 = z_p * z_p1 * np.cross(np.append(y_p, 1.0), np.append(y_p1, 1.0))
        b_20 = np.cross(*_line_in_end_effector(system, system.q0))
        np.testing.assert_allclose(b_17, length * b_20, rtol=1e-9)
        assert np.linalg.norm(b_17 - b_20) > 0.5 * np.linalg.norm(b_17)
        n = system.camera.project_line(te, system.line_point, u)
        np.testing.assert_allclose(b_17 / np.linalg.norm(b_17), n, rtol=1e-9)


def test_eq22_terms_are_eqs_23_to_25_with_u(line_system):
    """(22) prints its middle term as "Omega xi x Omega R U": with u, the paper's 108
    products split into the three terms (23) Omega R xP x Omega R u (54 products),
    (24) Omega xi x Omega R u (27) and (25) chi x Omega R u (27), and they add up to b (20)."""
    system = line_system
    feature = LineFeature(system.arm, "paper", check_fixed=False)
    M = system.camera.M
    omega, chi = M[:, :3], M[:, 3]
    u = system.line_direction / np.linalg.norm(system.line_direction)
    phi = feature.products(M, system.line_point, u)
    rng = np.random.default_rng(7)
    for q in system.q0 + rng.uniform(-0.3, 0.3, size=(3, 3)):
        inverse = invert_transform(system.arm.fkine(q))
        R, xi = inverse[:3, :3], inverse[:3, 3]
        along = omega @ R @ u
        terms = [
            np.cross(omega @ R @ system.line_point, along),
            np.cross(omega @ xi, along),
            np.cross(chi, along),
        ]
        regressor = feature.product_regressor(q)
        for columns, term in zip((slice(0, 54), slice(54, 81), slice(81, 108)), terms, strict=True):
            np.testing.assert_allclose(
                regressor[:, columns] @ phi[columns],
                term,
                rtol=1e-9,
                atol=1e-12 * np.abs(M).max() ** 2,
            )
        np.testing.assert_allclose(
            sum(terms), np.cross(*_line_in_end_effector(system, q)), rtol=1e-9
        )


def test_eq30_F_uses_xP_not_x_b(line_system):
    """(29)-(30): db/dt = F diag(R, R) J qd with J = [v; omega] (base frame) and
    F = (sk(Omega R u) Omega, -sk(Omega R u) Omega sk(R xP + xi)
    + sk(Omega (R xP + xi) + chi) Omega sk(R u)): the printed signs hold, and the point is
    xP (printed "R x_b"); with another point, e.g. the base origin, F is wrong."""
    system = line_system
    arm, M = system.arm, system.camera.M
    omega, chi = M[:, :3], M[:, 3]
    u = system.line_direction / np.linalg.norm(system.line_direction)

    def F(q, point):
        inverse = invert_transform(arm.fkine(q))
        R, xi = inverse[:3, :3], inverse[:3, 3]
        in_ee, along = R @ point + xi, R @ u
        first = skew(omega @ along) @ omega
        second = -first @ skew(in_ee) + skew(omega @ in_ee + chi) @ omega @ skew(along)
        return np.hstack([first, second]) @ np.kron(np.eye(2), R) @ arm.jacobian(q)

    def b(q):
        return np.cross(*_line_in_end_effector(system, q))

    step = 1e-6
    feature = system.feature
    p_l = feature.products(M, system.line_point, system.line_direction)[
        feature.product_names().index(feature.fixed)
    ]
    for q in (system.q0, system.q0 + np.array([0.1, -0.05, 0.08])):
        numeric = np.column_stack(
            [(b(q + step * e) - b(q - step * e)) / (2 * step) for e in np.eye(arm.n)]
        )
        scale = np.abs(numeric).max()
        np.testing.assert_allclose(F(q, system.line_point), numeric, atol=1e-7 * scale)
        np.testing.assert_allclose(
            abs(p_l) * feature.b_jacobian(q, system.theta), numeric, atol=1e-7 * scale
        )
        assert np.abs(F(q, np.zeros(3)) - numeric).max() > 0.1 * scale


def test_eq62_gravity_term_is_the_G_of_eq36(line_system):
    """(62) prints g(q): it is the gravity G(q) of (36). At the goal (dn = 0) and at rest the
    line controller's torque is the arm's G(q), whatever the estimate, and it holds the arm."""
    system = line_system
    rng = np.random.default_rng(11)
    for q in system.q0 + rng.uniform(-0.1, 0.1, size=(3, 3)):
        n, _ = system.measure(q)
        ctrl = system.controller
        at_goal = LineController(system.feature, n, ctrl.K1, ctrl.B, ctrl.K3, ctrl.law.Gamma)
        theta_hat = system.theta_hat0 * (1.0 + 0.1 * rng.normal(size=system.theta.size))
        tau = at_goal.torque(q, np.zeros(3), n, theta_hat)
        np.testing.assert_allclose(tau, system.arm.gravity(q), rtol=1e-12)
        assert np.abs(tau).max() > 0
        np.testing.assert_allclose(system.arm.forward_dynamics(q, np.zeros(3), tau), 0.0, atol=1e-9)


@pytest.mark.parametrize("gain_scale", [1e-4, 1.0], ids=["sampled_scale", "literal_gains"])
def test_eq66_needs_the_transpose_of_Yl(line_system, gain_scale):
    """(66) prints "Yl qd": Yl of (64) is n x 107, so only Yl^T qd has the size of theta_l
    (and (71) itself uses Yl^T). The library's law, -Gamma^-1 (Yl^T qd + sum Wl^T K3 el),
    makes the rate of V (68) (read with qd^T H qd, not the printed qd^T H qd^T) equal (73),
    which needs the Slotine-Li term to cancel qd^T Yl dtheta of (69) exactly."""
    system = line_system.with_gains(gain_scale)
    ctrl, feature = system.controller, system.feature
    rng = np.random.default_rng(13)
    speed, step = (0.05, 1e-2) if gain_scale < 1 else (0.01, 1e-4)
    for _ in range(2):
        frames, z = _state_with_frames(system, rng, 10, relative_error=1e-5, speed=speed)
        q, qd, theta_hat = z[:3], z[3:6], z[6:]
        n, _ = system.measure(q)
        regressor = feature.control_regressor(q, n, n - ctrl.nd, ctrl.B)
        assert regressor.shape == (3, feature.n_params)
        with pytest.raises(ValueError):
            regressor @ qd  # the printed "Yl qd": (3, 107) times (3,)
        assert (regressor.T @ qd).shape == theta_hat.shape
        expected = -ctrl.law.apply_inverse(regressor.T @ qd + frames.history_term(theta_hat))
        field = _vector_field(system, frames, z)
        np.testing.assert_allclose(
            field[6:], expected, rtol=1e-10, atol=1e-14 * np.abs(expected).max()
        )
        numeric = _rate_along(
            lambda s: lyapunov_function(system, s[:3], s[3:6], s[6:]), z, field, step
        )
        predicted = -qd @ ctrl.K1 @ qd - frames.error_energy(theta_hat)
        rtol = 1e-7
        np.testing.assert_allclose(numeric, predicted, rtol=rtol)
        # the term the transposed law cancels is far above that tolerance: without it the
        # check would fail
        cross = qd @ regressor @ (theta_hat - system.theta)
        assert abs(cross) > 1e3 * rtol * abs(predicted)
