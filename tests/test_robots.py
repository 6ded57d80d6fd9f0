"""Tests of vslib.robots: kinematics and the closed-form dynamics of the paper's arm.

Every closed-form quantity of `PaperArm` is checked against an independent route: the
generic DH code, finite differences, or the kinetic and potential energies of the two
rods discretized into point masses.
"""

import numpy as np
import pytest

from vslib.errors import ShapeError
from vslib.linalg import skew
from vslib.robots import DHArm, PaperArm, Puma560, christoffel_coriolis

#: Point masses per rod for the discretized energies (midpoint rule).
N_ROD_POINTS = 2000
#: Time step (s) of the central differences along a joint velocity.
FD_STEP = 1e-6


@pytest.fixture(scope="module")
def arm():
    return PaperArm()


@pytest.fixture(scope="module")
def generic(arm):
    return DHArm(arm.d, arm.a, arm.alpha)


def random_joints(rng, count=5):
    return rng.uniform(-np.pi, np.pi, size=(count, 3))


def vee(matrix):
    """Vector of the skew part of a 3 x 3 matrix: ``sk(w) -> w``."""
    skew_part = 0.5 * (matrix - matrix.T)
    return np.array([skew_part[2, 1], skew_part[0, 2], skew_part[1, 0]])


def rod_points(arm, q):
    """Base-frame positions ``(2, N, 3)`` of the point masses of links 2 and 3.

    Link ``i`` is a uniform rod along ``x`` of DH frame ``i`` from ``-a_i`` to 0; the
    point masses sit at the midpoints of ``N`` equal segments.
    """
    frames = DHArm(arm.d, arm.a, arm.alpha).fkine_all(q)
    points = []
    for link, length in zip((2, 3), arm.lengths, strict=True):
        offsets = -length + (np.arange(N_ROD_POINTS) + 0.5) * length / N_ROD_POINTS
        local = np.zeros((N_ROD_POINTS, 4))
        local[:, 0] = offsets
        local[:, 3] = 1.0
        points.append((local @ frames[link].T)[:, :3])
    return np.array(points)


def discretized_kinetic_energy(arm, q, qd):
    """``T`` from the rods' point masses (velocities by central differences) plus link 1."""
    velocities = (rod_points(arm, q + FD_STEP * qd) - rod_points(arm, q - FD_STEP * qd)) / (
        2.0 * FD_STEP
    )
    energy = 0.5 * arm.I1 * qd[0] ** 2
    for mass, velocity in zip(arm.masses, velocities, strict=True):
        energy += 0.5 * (mass / N_ROD_POINTS) * np.sum(velocity**2)
    return energy


def discretized_potential_energy(arm, q):
    """``U = sum m g z`` over the rods' point masses."""
    points = rod_points(arm, q)
    return sum(
        arm.g * (mass / N_ROD_POINTS) * np.sum(rod[:, 2])
        for mass, rod in zip(arm.masses, points, strict=True)
    )


def central_difference(function, x, step):
    """Central-difference Jacobian of ``function`` at ``x``: ``(..., len(x))``."""
    columns = []
    for k in range(x.size):
        offset = np.zeros_like(x)
        offset[k] = step
        columns.append(
            (np.asarray(function(x + offset)) - np.asarray(function(x - offset))) / (2 * step)
        )
    return np.stack(columns, axis=-1)


# --- kinematics -------------------------------------------------------------------


def test_closed_form_kinematics_equal_generic_dh(arm, generic, rng):
    for q in random_joints(rng):
        np.testing.assert_allclose(arm.fkine(q), generic.fkine(q), rtol=0, atol=1e-12)
        np.testing.assert_allclose(arm.jacobian(q), generic.jacobian(q), rtol=0, atol=1e-12)
        te, jac = arm.kinematics(q)
        np.testing.assert_allclose(te, generic.fkine(q), rtol=0, atol=1e-12)
        np.testing.assert_allclose(jac, generic.jacobian(q), rtol=0, atol=1e-12)


def test_end_effector_frame_is_last_dh_frame(generic, rng):
    q = random_joints(rng, 1)[0]
    np.testing.assert_allclose(generic.fkine(q), generic.fkine_all(q)[-1], atol=1e-15)


@pytest.mark.parametrize("use_generic", [False, True])
def test_geometric_jacobian_matches_finite_differences(arm, generic, rng, use_generic):
    model = generic if use_generic else arm
    for q in random_joints(rng):
        qd = rng.normal(size=3)
        after, before = model.fkine(q + FD_STEP * qd), model.fkine(q - FD_STEP * qd)
        velocity = (after[:3, 3] - before[:3, 3]) / (2 * FD_STEP)
        rotation_rate = (after[:3, :3] - before[:3, :3]) / (2 * FD_STEP)
        omega = vee(rotation_rate @ model.fkine(q)[:3, :3].T)
        twist = model.jacobian(q) @ qd
        scale = np.linalg.norm(twist)
        np.testing.assert_allclose(twist[:3], velocity, rtol=0, atol=1e-6 * scale)
        np.testing.assert_allclose(twist[3:], omega, rtol=0, atol=1e-6 * scale)


# --- inertia, gravity, energies -------------------------------------------------------


def test_inertia_symmetric_positive_definite(arm, rng):
    for q in random_joints(rng):
        inertia = arm.inertia(q)
        np.testing.assert_allclose(inertia, inertia.T, rtol=0, atol=1e-15)
        assert np.linalg.eigvalsh(inertia).min() > 0


def test_link_inertial_parameters_match_rods(arm):
    links = arm.link_inertial_parameters()
    assert len(links) == 3
    for link, mass, length in zip(links[1:], arm.masses, arm.lengths, strict=True):
        assert link["mass"] == mass
        np.testing.assert_allclose(link["com"], [-length / 2, 0, 0], atol=1e-15)
        np.testing.assert_allclose(
            np.diag(link["inertia"]), [0, mass * length**2 / 12, mass * length**2 / 12]
        )


def test_kinetic_energy_matches_discretized_rods(arm, rng):
    for q in random_joints(rng, 4):
        qd = rng.normal(size=3)
        expected = discretized_kinetic_energy(arm, q, qd)
        np.testing.assert_allclose(0.5 * qd @ arm.inertia(q) @ qd, expected, rtol=1e-5)


def test_potential_energy_matches_discretized_rods(arm, rng):
    for q in random_joints(rng, 4):
        expected = discretized_potential_energy(arm, q)
        scale = arm.g * sum(arm.masses) * (arm.shoulder_height + sum(arm.lengths))
        np.testing.assert_allclose(arm.potential_energy(q), expected, rtol=0, atol=1e-9 * scale)


def test_gravity_is_gradient_of_potential_energy(arm, rng):
    for q in random_joints(rng):
        gradient = central_difference(arm.potential_energy, q, 1e-6)
        scale = np.linalg.norm(arm.gravity(q)) + arm.g * sum(arm.masses) * 0.1
        np.testing.assert_allclose(arm.gravity(q), gradient, rtol=0, atol=1e-7 * scale)


def test_inertia_derivatives_match_finite_differences(arm, rng):
    for q in random_joints(rng):
        numeric = central_difference(arm.inertia, q, 1e-6)  # [i, j, k] = dH_ij/dq_k
        analytic = np.moveaxis(arm.inertia_derivatives(q), 0, -1)
        scale = np.abs(arm.inertia(q)).max()
        np.testing.assert_allclose(analytic, numeric, rtol=0, atol=1e-8 * scale)


# --- Coriolis ---------------------------------------------------------------------------


def test_hdot_minus_two_c_is_skew_symmetric(arm, rng):
    for q in random_joints(rng):
        qd = rng.normal(size=3)
        inertia_dot = (arm.inertia(q + FD_STEP * qd) - arm.inertia(q - FD_STEP * qd)) / (
            2 * FD_STEP
        )
        residual = inertia_dot - 2.0 * arm.coriolis(q, qd)
        scale = np.abs(inertia_dot).max()
        np.testing.assert_allclose(residual + residual.T, 0.0, rtol=0, atol=1e-8 * scale)


def test_coriolis_equals_generic_christoffel(arm, rng):
    for q in random_joints(rng):
        qd = rng.normal(size=3)
        expected = christoffel_coriolis(arm.inertia_derivatives(q), qd)
        np.testing.assert_allclose(arm.coriolis(q, qd), expected, rtol=0, atol=1e-15)


def test_dynamics_satisfy_euler_lagrange(arm, rng):
    """``d/dt(H qd) - dT/dq + G`` along ``q(t) = q + qd t + qdd t^2/2`` equals
    ``H qdd + C qd + G``."""
    step = 1e-5
    for q in random_joints(rng):
        qd, qdd = rng.normal(size=3), rng.normal(size=3)

        def momentum(t, q=q, qd=qd, qdd=qdd):
            return arm.inertia(q + qd * t + 0.5 * qdd * t**2) @ (qd + qdd * t)

        def kinetic(position, qd=qd):
            return 0.5 * qd @ arm.inertia(position) @ qd

        momentum_rate = (momentum(step) - momentum(-step)) / (2 * step)
        kinetic_gradient = central_difference(kinetic, q, step)
        tau = momentum_rate - kinetic_gradient + arm.gravity(q)
        model = arm.inertia(q) @ qdd + arm.coriolis(q, qd) @ qd + arm.gravity(q)
        np.testing.assert_allclose(model, tau, rtol=0, atol=1e-7 * np.abs(model).max())


def test_forward_dynamics_inverts_the_model(arm, rng):
    for q in random_joints(rng):
        qd, tau = rng.normal(size=3), rng.normal(size=3) * 0.1
        qdd = arm.forward_dynamics(q, qd, tau)
        recovered = arm.inertia(q) @ qdd + arm.coriolis(q, qd) @ qd + arm.gravity(q)
        np.testing.assert_allclose(recovered, tau, rtol=0, atol=1e-12 * max(1.0, np.abs(tau).max()))


# --- helpers and input checks -------------------------------------------------------------


def test_skew_is_cross_product(rng):
    first, second = rng.normal(size=3), rng.normal(size=3)
    np.testing.assert_allclose(skew(first) @ second, np.cross(first, second), atol=1e-15)


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda arm: arm.fkine([0.1, 0.2]), "q"),
        (lambda arm: arm.jacobian(np.zeros((3, 1))), "q"),
        (lambda arm: arm.inertia([0.1, np.nan, 0.2]), "q"),
        (lambda arm: arm.gravity([np.inf, 0.0, 0.0]), "q"),
        (lambda arm: arm.coriolis(np.zeros(3), np.zeros(4)), "qd"),
        (lambda arm: arm.forward_dynamics(np.zeros(3), [0.0, np.nan, 0.0], np.zeros(3)), "qd"),
        (lambda arm: arm.forward_dynamics(np.zeros(3), np.zeros(3), np.zeros(2)), "tau"),
    ],
)
def test_bad_joint_input_raises_shape_error(arm, call, name):
    with pytest.raises(ShapeError, match=rf"^{name}:"):
        call(arm)


def test_generic_dh_rejects_inconsistent_parameters():
    with pytest.raises(ShapeError):
        DHArm([0.0, 0.0], [0.1], [0.0, 0.0])


def test_paper_arm_rk4_hold_batch_is_rk4_hold_per_row():
    """The batched simulator's fused RK4 hold against `vslib.simulate.rk4_hold`, row by
    row, at states and torques far from rest (|qd| ~ 2 rad/s)."""
    from vslib.simulate import rk4_hold

    arm = PaperArm()
    rng = np.random.default_rng(7)
    Q, Qd, Tau = (rng.uniform(-2.0, 2.0, size=(25, 3)) for _ in range(3))
    q_end, qd_end = arm.rk4_hold_batch(Q, Qd, Tau, 0.015, 4)
    for i in range(25):
        q_ref, qd_ref = rk4_hold(arm, Q[i], Qd[i], Tau[i], 0.015, 4)
        np.testing.assert_allclose(q_end[i], q_ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(qd_end[i], qd_ref, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("make_arm", [PaperArm, Puma560], ids=["paper", "puma"])
def test_fkine_all_is_the_product_of_the_link_transforms_bit_for_bit(make_arm):
    arm = make_arm()
    rng = np.random.default_rng(8)
    for q in rng.uniform(-7.0, 7.0, size=(200, arm.n)):
        expected = [np.eye(4)]
        for i, qi in enumerate(q):
            expected.append(expected[-1] @ arm.link_transform(i, qi))
        np.testing.assert_array_equal(arm.fkine_all(q), np.array(expected))


@pytest.mark.parametrize("make_arm", [PaperArm, Puma560], ids=["paper", "puma"])
def test_kinematics_keeps_the_last_result_as_fresh_copies(make_arm):
    """`kinematics` serves a repeated ``q`` from its last result: the same bits as a new
    computation, as fresh arrays that the caller may change, and a new ``q`` (even one
    ulp away, or the same values in place of another array) is computed anew."""
    arm, fresh = make_arm(), make_arm()
    rng = np.random.default_rng(9)
    q = rng.uniform(-3.0, 3.0, arm.n)
    te, jac = arm.kinematics(q, check=False)
    te_again, jac_again = arm.kinematics(q.copy(), check=False)
    assert te_again is not te and jac_again is not jac
    np.testing.assert_array_equal(te_again, te)
    np.testing.assert_array_equal(jac_again, jac)
    te_again[:] = 0.0  # the caller's arrays are its own
    jac_again[:] = 0.0
    for expected, got in zip(fresh.kinematics(q), arm.kinematics(q, check=False), strict=True):
        np.testing.assert_array_equal(got, expected)
    moved = q.copy()
    moved[0] = np.nextafter(moved[0], np.inf)
    for expected, got in zip(fresh.kinematics(moved), arm.kinematics(moved), strict=True):
        np.testing.assert_array_equal(got, expected)
    for expected, got in zip(fresh.kinematics(q), arm.kinematics(list(q)), strict=True):
        np.testing.assert_array_equal(got, expected)
    # the same bytes in the other byte order are other angles
    swapped = q.view(q.dtype.newbyteorder())
    arm.kinematics(q, check=False)
    for expected, got in zip(
        fresh.kinematics(swapped, check=False), arm.kinematics(swapped, check=False), strict=True
    ):
        np.testing.assert_array_equal(got, expected)


def test_kinematics_computes_a_repeated_q_once():
    arm, calls = Puma560(), []
    compute = arm._kinematics
    arm._kinematics = lambda q: calls.append(q.copy()) or compute(q)
    q = np.linspace(0.1, 0.6, arm.n)
    for _ in range(3):
        arm.kinematics(q, check=False)
    arm.kinematics(q + 1e-3, check=False)
    arm.kinematics(q, check=False)
    assert len(calls) == 3
