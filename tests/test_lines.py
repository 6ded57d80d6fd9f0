"""Line features (Sec. II.D, IV): b, L, c against finite differences of the true image
line, the identities (64)-(65), the rank audit, the fixed parameter, the sign rule, the
invariant-set matrix (77)-(78), a short closed loop and bad inputs."""

from pathlib import Path

import numpy as np
import pytest

from vslib.camera import Camera, intrinsic_matrix
from vslib.checks import line_rank_audit, numerical_rank, stacked_line_regressor
from vslib.config import load_config
from vslib.control import LineController
from vslib.errors import DegenerateLineError, GainError, ShapeError, SingularEstimateError
from vslib.estimation import FrameSet
from vslib.experiments import build_line_system
from vslib.imagelines import (
    chord_length,
    line_errors,
    normal_from_hough,
    orient_normal,
    orient_sequence,
)
from vslib.lines import LineFeature, cofactor
from vslib.robots import DHArm, PaperArm
from vslib.simulate import simulate

CONFIG = Path(__file__).resolve().parents[1] / "data" / "experiments" / "line.yaml"
PARAMETERIZATIONS = ["paper", "minimal"]
#: Rank tolerance of the audit (relative, after column equilibration: vslib.checks).
RANK_RTOL = 1e-9


@pytest.fixture(scope="module")
def system():
    return build_line_system(load_config(CONFIG))


@pytest.fixture(scope="module")
def arm():
    return PaperArm()


@pytest.fixture(scope="module")
def camera(system):
    return system.camera


def generic_arm():
    """A 6-DOF kinematic DH arm with generic offsets, lengths and twists."""
    return DHArm(
        d=[0.3, 0.05, -0.1, 0.35, 0.07, 0.1],
        a=[0.05, 0.4, 0.08, 0.02, -0.03, 0.01],
        alpha=[1.2, -0.4, 1.4, -1.1, 0.9, 0.3],
    )


def true_line(system):
    return system.line_point, system.line_direction


def test_cofactor_identity(rng):
    omega = rng.normal(size=(3, 3))
    a, c = rng.normal(size=3), rng.normal(size=3)
    np.testing.assert_allclose(np.cross(omega @ a, omega @ c), cofactor(omega) @ np.cross(a, c))
    np.testing.assert_allclose(cofactor(omega), np.linalg.det(omega) * np.linalg.inv(omega).T)


@pytest.mark.parametrize("parameterization", PARAMETERIZATIONS)
def test_b_is_eq_20_and_normal_is_projection(system, arm, rng, parameterization):
    feature = LineFeature(arm, parameterization)
    xP, u = true_line(system)
    theta = feature.true_parameters(system.camera.M, xP, u)
    for _ in range(5):
        q = system.q0 + rng.uniform(-0.2, 0.2, 3)
        te = arm.fkine(q)
        inverse = np.linalg.inv(te)
        M = system.camera.M
        b = np.cross(M @ inverse @ np.append(xP, 1.0), M @ inverse @ np.append(u, 0.0))
        phi = feature.products(M, xP, u)
        p_l = phi[feature.product_names().index(feature.fixed)]
        np.testing.assert_allclose(feature.b(q, theta), b / abs(p_l), rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(feature.product_regressor(q) @ phi, b, rtol=1e-10)
        n = system.camera.project_line(te, xP, u)
        np.testing.assert_allclose(feature.normal(q, theta), n, atol=1e-12)


@pytest.mark.parametrize("parameterization", PARAMETERIZATIONS)
def test_ndot_and_depth_rate_against_true_projection(system, arm, rng, parameterization):
    """Eqs. (33)-(34): ndot = L qd / |b|, d|b|/dt = c . qd, by central differences of the
    true projection of the 3-D line (cam.project_line) along qd."""
    feature = LineFeature(arm, parameterization)
    xP, u = true_line(system)
    theta = feature.true_parameters(system.camera.M, xP, u)
    step = 1e-6
    for _ in range(5):
        q = system.q0 + rng.uniform(-0.1, 0.1, 3)
        qd = rng.normal(size=3)
        n = system.camera.project_line(arm.fkine(q), xP, u)
        forward = system.camera.project_line(arm.fkine(q + step * qd), xP, u)
        backward = system.camera.project_line(arm.fkine(q - step * qd), xP, u)
        ndot = (forward - backward) / (2 * step)
        depth = feature.depth(q, theta)
        L = feature.interaction_matrix(q, n, theta)
        np.testing.assert_allclose(L @ qd / depth, ndot, rtol=1e-6, atol=1e-7 * abs(ndot).max())
        rate = (feature.depth(q + step * qd, theta) - feature.depth(q - step * qd, theta)) / (
            2 * step
        )
        np.testing.assert_allclose(feature.depth_rate(q, n, theta) @ qd, rate, rtol=1e-6)


def test_both_parameterizations_give_the_same_b(system, arm, rng):
    paper, minimal = LineFeature(arm, "paper"), LineFeature(arm, "minimal")
    M = system.camera.M
    xP, u = true_line(system)
    theta_p, theta_m = paper.true_parameters(M, xP, u), minimal.true_parameters(M, xP, u)
    for _ in range(5):
        q = rng.uniform(-np.pi, np.pi, 3)
        np.testing.assert_allclose(paper.b(q, theta_p), minimal.b(q, theta_m), rtol=1e-12)
        np.testing.assert_allclose(paper.theta_matrix(theta_p), minimal.theta_matrix(theta_m))


@pytest.mark.parametrize("parameterization", PARAMETERIZATIONS)
def test_identities_64_65_at_random_estimates(system, arm, rng, parameterization):
    feature = LineFeature(arm, parameterization)
    xP, u = true_line(system)
    theta = feature.true_parameters(system.camera.M, xP, u)
    nd = system.controller.nd
    B = np.diag([2.0e6, 5.0e6, 3.0e6])
    for _ in range(5):
        q = system.q0 + rng.uniform(-0.1, 0.1, 3)
        n = feature.normal(q, theta)
        dn = n - nd
        theta_hat = theta + rng.normal(scale=0.3, size=theta.size)

        def visual(th, n=n, q=q, dn=dn):
            L = feature.interaction_matrix(q, n, th)
            c = feature.depth_rate(q, n, th)
            return (L.T + 0.5 * np.outer(c, dn)) @ B @ dn

        Y = feature.control_regressor(q, n, dn, B)
        np.testing.assert_allclose(
            Y @ (theta_hat - theta), visual(theta) - visual(theta_hat), rtol=1e-9, atol=1e-12
        )
        W = feature.estimation_regressor(q, n)
        el = feature.projection_error(q, n, theta_hat)
        np.testing.assert_allclose(W @ (theta_hat - theta), el, rtol=1e-9, atol=1e-14)
        np.testing.assert_allclose(feature.projection_error(q, n, theta), 0.0, atol=1e-15)
        assert np.linalg.matrix_rank(W) == 2
        # the controller's torque is -(L_hat' + c_hat dn'/2) B dn plus gravity and damping
        ctrl = LineController(feature, nd, 100.0, B, 0.01, 1.0)
        qd = rng.normal(size=3)
        tau = ctrl.torque(q, qd, n, theta_hat)
        np.testing.assert_allclose(
            tau, arm.gravity(q) - 100.0 * qd - visual(theta_hat), rtol=1e-9, atol=1e-12
        )


def test_rank_audit_exact_numbers(system):
    """Tolerance RANK_RTOL = 1e-9 relative to the largest singular value after column
    equilibration (vslib.checks.numerical_rank), 200 random configurations."""
    xP, u = true_line(system)
    M = system.camera.M
    paper_arm = line_rank_audit(PaperArm(), M, xP, u, rtol=RANK_RTOL)
    # R_33 = 0, (sk(xi) R)_13 = (sk(xi) R)_23 = 0 for every q: 15 of the 18 lifted functions
    assert paper_arm == {
        "rank_lifted": 15,
        "n_params_paper": 107,
        "rank_paper": 44,
        "rank_products_paper": 45,
        "n_params_minimal": 53,
        "rank_minimal": 44,
        "rank_products_minimal": 45,
    }
    six = line_rank_audit(generic_arm(), M, xP, u, rtol=RANK_RTOL)
    assert six == {
        "rank_lifted": 18,
        "n_params_paper": 107,
        "rank_paper": 53,
        "rank_products_paper": 54,
        "n_params_minimal": 53,
        "rank_minimal": 53,
        "rank_products_minimal": 54,
    }


def test_rank_against_number_of_frames(system, rng):
    """Each frame adds at most 2 (rank Wl = 2): 27 generic frames reach the full 53 of the
    6-DOF arm (the paper's 54 frames for 107 unknowns count columns that cannot be told
    apart); the 3-DOF arm saturates at 44 from 22 frames."""
    xP, u = true_line(system)
    for arm, full in ((generic_arm(), 53), (PaperArm(), 44)):
        feature = LineFeature(arm, "minimal")
        theta = feature.true_parameters(system.camera.M, xP, u)
        configurations = rng.uniform(-np.pi, np.pi, size=(60, arm.n))
        ranks = [
            numerical_rank(stacked_line_regressor(feature, theta, configurations[:k]), RANK_RTOL)
            for k in (1, 5, 10, 20, 30, 60)
        ]
        assert ranks[:3] == [2, 10, 20]
        assert ranks[-1] == full
        assert ranks == sorted(ranks)


def test_paper_fixed_parameter_leaves_trivial_solution(arm, rng):
    """A term-(23) product and its partner (x_a u_b, x_b u_a) cancel: b_hat = 0 on every
    frame with the 'fixed' parameter at 1. So does a term-(25) product P_ij u_k with the
    term-(23) product of the same column. The paper's (26), x_1 u_1, is not even a product
    of b."""
    feature = LineFeature(arm, "paper")
    names = feature.product_names()
    assert not any(name.endswith("x1u1") for name in names)
    pairs = [("N31*x1u2", "N31*x2u1", +1.0), ("P31*u3", "N31*x1u2", -1.0)]
    for fixed, partner, sign in pairs:
        phi = np.zeros(len(names))
        phi[names.index(fixed)] = 1.0
        phi[names.index(partner)] = sign
        for _ in range(20):
            q = rng.uniform(-np.pi, np.pi, 3)
            np.testing.assert_allclose(feature.product_regressor(q) @ phi, 0.0, atol=1e-15)
        with pytest.raises(SingularEstimateError, match="term-\\(24\\)"):
            LineFeature(arm, "paper", fixed=fixed)


@pytest.mark.parametrize("parameterization", PARAMETERIZATIONS)
def test_chosen_fixed_parameter_removes_the_scale(arm, rng, parameterization):
    """b_hat = 0 on many frames forces the fixed coefficient to 0: its column is not in the
    span of the others (rank drops by one when it is removed)."""
    feature = LineFeature(arm, parameterization)
    stacked = np.vstack(
        [feature.product_regressor(rng.uniform(-np.pi, np.pi, 3)) for _ in range(60)]
    )
    index = feature.product_names().index("N31*u2")
    others = np.delete(stacked, index, axis=1)
    assert numerical_rank(stacked) == numerical_rank(others) + 1
    # least squares: the best b_hat = 0 fit with the fixed coefficient 1 leaves a residual
    coefficients = np.linalg.lstsq(others, -stacked[:, index], rcond=None)[0]
    residual = np.sum((others @ coefficients + stacked[:, index]) ** 2)
    assert residual > 1e-6 * np.sum(stacked[:, index] ** 2)
    # a fixed parameter the 3-DOF arm never excites ((sk(xi) R)_13 = 0) is refused
    with pytest.raises(SingularEstimateError, match="span"):
        LineFeature(arm, parameterization, fixed="N11*u3")


def test_sign_rule(system, rng):
    """n(q0) . b_hat(q0, theta_hat0) > 0, continuity, nd in the same convention."""
    feature = system.feature
    n0, _ = system.measure(system.q0)
    assert n0[0] @ feature.b(system.q0, system.theta_hat0) > 0
    assert n0[0] @ feature.b(system.q0, system.theta) > 0  # n = b / |b| for the truth
    desired = np.array(load_config(CONFIG).joints.desired)
    np.testing.assert_allclose(system.controller.nd, system.measure(desired)[0][0])
    np.testing.assert_allclose(system.controller.nd, feature.normal(desired, system.theta))
    # a Hough-like measurement gives n up to sign; orient_sequence recovers b / |b|
    path = system.q0 + np.linspace(0.0, 1.0, 30)[:, None] * (desired - system.q0)
    truth = np.array([system.measure(q)[0][0] for q in path])
    signs = rng.choice([-1.0, 1.0], size=len(path))
    oriented = orient_sequence(signs[:, None] * truth, feature.b(system.q0, system.theta_hat0))
    np.testing.assert_allclose(oriented, truth)
    # Hough (rho, angle) of the line gives the same normal up to sign
    n = truth[0]
    angle = np.arctan2(n[1], n[0])
    rho = -n[2] / np.hypot(n[0], n[1])
    assert abs(abs(normal_from_hough(rho, angle) @ n) - 1.0) < 1e-12
    with pytest.raises(DegenerateLineError, match="sign"):
        orient_normal([1.0, 0.0, 0.0], [0.0, 1.0, 0.0])


def test_flipped_sign_reverses_the_visual_torque(system, rng):
    """The visual torque of (62) is odd in (n, nd): a measurement of the wrong sign pushes
    the line away from its goal."""
    ctrl = system.controller
    flipped = LineController(system.feature, -ctrl.nd, ctrl.K1, ctrl.B, ctrl.K3, ctrl.law.Gamma)
    q = system.q0
    n, _ = system.measure(q)
    gravity = system.arm.gravity(q)
    zero = np.zeros(3)
    np.testing.assert_allclose(
        flipped.torque(q, zero, -n, system.theta_hat0) - gravity,
        -(ctrl.torque(q, zero, n, system.theta_hat0) - gravity),
    )
    wrong = build_line_system(load_config(CONFIG), flip_measurement_sign=True)
    result = simulate(wrong, mode="continuous", duration=0.3)
    errors = line_errors(result.y, result.yd, 640, 480)
    assert errors["offset_px"][-1] ** 2 > errors["offset_px"][0] ** 2


def test_sign_mismatch_is_refused(system, arm):
    feature = LineFeature(arm, "paper", fixed_sign=+1)
    xP, u = true_line(system)
    feature.true_parameters(system.camera.M, xP, u)
    with pytest.raises(SingularEstimateError, match="disagree on the sign"):
        feature.true_parameters(system.camera.M, xP, -u)
    # a steep line straight ahead: the rule orients it against the estimate's fixed sign
    config = load_config(CONFIG).replace(
        {
            "features.lines.true": {"point": [0.75, 0.0, 0.17], "direction": [0.2, 0.5, 0.85]},
            "joints.initial": [0.05, 0.46, -0.42],
            "joints.desired": [0.0, 0.5, -0.5],
        }
    )
    with pytest.raises(SingularEstimateError, match="disagree on the sign"):
        build_line_system(config)


def test_invariant_set_matrix_77_78(system, rng):
    feature, theta = system.feature, system.theta
    nd = system.controller.nd
    for _ in range(10):
        q = system.q0 + rng.uniform(-0.05, 0.05, 3)
        n = feature.normal(q, theta)
        dn = n - nd
        X = feature.invariant_set_matrix(q, n, nd, theta)
        L = feature.interaction_matrix(q, n, theta)
        c = feature.depth_rate(q, n, theta)
        np.testing.assert_allclose(X, L.T + 0.5 * np.outer(c, dn), atol=1e-15)
        Q = np.eye(3) - np.outer(0.5 * (n + nd), n)
        np.testing.assert_allclose(np.linalg.det(Q), 0.5 * (1.0 - n @ nd), rtol=1e-6, atol=1e-14)
        np.testing.assert_allclose(Q.T @ dn, dn, atol=1e-15)  # so X dn = (db/dq)' dn
        values = np.linalg.svd(X, compute_uv=False)
        # rank >= 2 as the paper needs; for this arm db/dq has full rank, so it is 3
        assert np.sum(values > 1e-8 * values[0]) == 3
        assert np.linalg.matrix_rank(L, tol=1e-10 * np.abs(L).max()) == 2


def test_short_closed_loop(system):
    """Continuous mode, 0.6 s: V never rises, (73) holds pointwise, the line approaches."""
    result = simulate(system, mode="continuous", duration=0.6)
    assert result.status == "completed"
    assert np.max(np.diff(result.V)) <= 1e-12 * result.V[0]
    scale = np.max(np.abs(result.Vdot_predicted))
    assert np.max(np.abs(result.Vdot - result.Vdot_predicted)) <= 1e-8 * scale
    errors = line_errors(result.y, result.yd, 640, 480)
    assert errors["max_px"][-1] < 0.7 * errors["max_px"][0]


def test_controller_step_matches_generic_terms(system, rng):
    ctrl = system.controller
    frames = FrameSet(system.feature, ctrl.K3, 54)
    for k in range(5):
        q = system.q0 + rng.uniform(-0.05, 0.05, 3)
        frames.add(0.027 * k, q, system.measure(q)[0])
    q, qd = system.q0, rng.normal(size=3)
    n, _ = system.measure(q)
    theta_hat = system.theta_hat0
    tau, rate, depth_hat = ctrl.step(q, qd, n, theta_hat, frames)
    Y = system.feature.control_regressor(q, n, n - ctrl.yd, ctrl.B)
    expected = -ctrl.law.apply_inverse(Y.T @ qd + frames.history_term(theta_hat))
    np.testing.assert_allclose(rate, expected, rtol=1e-10)
    np.testing.assert_allclose(depth_hat, [system.feature.depth(q, theta_hat)])
    np.testing.assert_allclose(tau, ctrl.torque(q, qd, n, theta_hat))


def test_bad_inputs(system, arm):
    camera = system.camera
    te = arm.fkine(system.q0)
    feature = system.feature
    n, _ = system.measure(system.q0)
    with pytest.raises(ShapeError):
        camera.project_line(te, [0.0, 0.0], [1.0, 0.0, 0.0])
    with pytest.raises(ShapeError):
        camera.project_line(te[:3], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0])
    with pytest.raises(DegenerateLineError, match="u = 0"):
        camera.project_line(te, [0.5, 0.0, 0.1], [0.0, 0.0, 0.0])
    with pytest.raises(DegenerateLineError, match="u = 0"):
        feature.products(camera.M, [0.5, 0.0, 0.1], [0.0, 0.0, 0.0])
    centre = (te @ camera.T_ec)[:3, 3]  # the camera centre in the base frame
    with pytest.raises(DegenerateLineError, match="camera centre"):
        camera.project_line(te, centre, [0.3, 0.2, 0.1])
    with pytest.raises(ShapeError):
        feature.b(system.q0, np.zeros(3))
    with pytest.raises(ShapeError):
        feature.interaction_matrix(system.q0, n[0][:2], system.theta)
    with pytest.raises(DegenerateLineError, match="unit"):
        feature.estimation_regressor(system.q0, 2.0 * n)
    with pytest.raises(ShapeError):
        feature.control_regressor(system.q0, n, np.zeros(2), 5.0)
    with pytest.raises(GainError, match="B: wrong shape"):
        feature.control_regressor(system.q0, n, np.zeros(3), np.eye(2))
    with pytest.raises(GainError, match="B: must be positive"):
        feature.control_regressor(system.q0, n, np.zeros(3), -5.0)
    with pytest.raises(ValueError, match="parameterization"):
        LineFeature(arm, "plucker")
    with pytest.raises(SingularEstimateError, match="term-\\(24\\)"):
        LineFeature(arm, "minimal", fixed="N31*m2+P31*u2")
    # a fixed parameter that is zero for this camera and line
    with pytest.raises(SingularEstimateError, match="zero"):
        LineFeature(arm, "paper", fixed="N11*u1").true_parameters(
            camera.M, system.line_point, system.line_direction
        )


def test_image_line_geometry():
    cam = Camera(1000.0, 1000.0, 320.0, 240.0, np.eye(4))
    n = cam.project_line(np.eye(4), [0.0, 0.0, 2.0], [1.0, 0.0, 0.0])  # the row v = 240
    assert abs(chord_length(n, 640, 480) - 640.0) < 1e-9
    assert chord_length(n, 640, 480, margin=10.0) == pytest.approx(620.0)
    missed = cam.project_line(np.eye(4), [0.0, 1.0, 1.0], [1.0, 0.0, 0.0])  # v = 1240
    assert chord_length(missed, 640, 480) == 0.0
    K = intrinsic_matrix(1000.0, 1000.0, 320.0, 240.0)
    assert K.shape == (3, 3)
