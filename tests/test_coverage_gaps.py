"""Behaviours that no other test reached: a bug planted in any of them
passed the whole suite. Each test below fails on such a bug.

1. frame sets and the Lyapunov frame terms with ``sign(pz) = -1`` (points) and
   ``sign(p_l) = -1`` (lines);
2. the line sign rule on a normal that turns through 180 degrees, and image lines through
   the pixel origin (``n3 = 0``);
3. frame activity at the exact instants a frame is added and removed;
4. the continuous solver's Jacobian at the rescaled gains with ``|qd| ~ 1``, where the
   Coriolis block is not hidden by ``K1``;
5. every logged array of a `SimulationResult` against its definition;
6. `lyapunov_along` itself, at states with ``|qd| = 1``;

and that every module of vslib imports without the optional extras, which is what lets
`make test` collect the package's doctests (``--doctest-modules``) where they are missing.
"""

import copy
import subprocess
import sys
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from vslib.camera import Camera
from vslib.control import PointController
from vslib.estimation import FrameSet, MotionThresholdPolicy
from vslib.experiments import build_line_system, build_point_system
from vslib.imagelines import (
    chord_length,
    image_line_segment,
    line_angle_offset,
    line_errors,
    normal_from_hough,
    orient_normal,
    orient_sequence,
)
from vslib.lines import LineFeature
from vslib.lyapunov import FrameTerms, lyapunov_along, lyapunov_function
from vslib.points import PointFeature
from vslib.simulate import _rhs_factory, simulate

#: The gain scales of sampled mode (``sampled.gain_scale`` of each experiment file).
POINT_SAMPLED_SCALE = 5e-4
LINE_SAMPLED_SCALE = 1e-4


@pytest.fixture(scope="module")
def point_system(repo_root):
    return build_point_system(repo_root / "data" / "experiments" / "one_point.yaml")


@pytest.fixture(scope="module")
def line_system(repo_root):
    return build_line_system(repo_root / "data" / "experiments" / "line.yaml")


def _unit(vector):
    vector = np.asarray(vector, dtype=float)
    return vector / np.linalg.norm(vector)


def _random_unit(rng, size):
    return _unit(rng.standard_normal(size))


# -- 1. sign(pz) = -1 ------------------------------------------------------------------
def _camera_in_front_of_the_origin(camera):
    """The same camera moved along its optical axis past the end-effector origin, so that
    the origin lies behind it: ``pz = M34`` changes sign."""
    T_ec = camera.T_ec.copy()
    T_ec[:3, 3] += 2.0 * camera.pz * T_ec[:3, 2]  # pz = -(optical axis) . translation
    return Camera(
        camera.au,
        camera.av,
        camera.u0,
        camera.v0,
        T_ec,
        width=camera.width,
        height=camera.height,
        skew=camera.skew,
    )


def _negative_point_setup(point_system, fixed_sign=-1):
    """A one-point feature with ``fixed_sign = -1`` (given, or with ``fixed_sign=None``
    taken from ``M``): its truth and its measurement."""
    arm = point_system.arm
    camera = _camera_in_front_of_the_origin(point_system.camera)
    assert camera.pz < 0
    feature = PointFeature(arm, fixed_sign=fixed_sign)
    theta = feature.true_parameters(camera.M, point_system.points)
    assert feature.fixed_sign == -1.0

    def measure(q):
        image, depth = camera.project(arm.fkine(q), point_system.points[0])
        assert depth > 0
        return image

    return feature, theta, measure, camera


def _negative_line_setup(line_system):
    """The line feature with ``fixed_sign = -1``: the true line with its direction
    reversed, measured with the normal of that orientation (``-n``)."""
    arm, camera = line_system.arm, line_system.camera
    feature = LineFeature(
        arm, line_system.feature.parameterization, fixed=line_system.feature.fixed, fixed_sign=-1
    )
    direction = -line_system.line_direction
    # refuses a truth whose fixed parameter is positive
    theta = feature.true_parameters(camera.M, line_system.line_point, direction)

    def measure(q):
        return camera.project_line(arm.fkine(q), line_system.line_point, direction)

    return feature, theta, measure, camera


@pytest.fixture(params=["point", "line"])
def negative_setup(request, point_system, line_system):
    if request.param == "point":
        return (point_system, *_negative_point_setup(point_system))
    return (line_system, *_negative_line_setup(line_system))


def test_negative_fixed_sign_frame_set_and_frame_terms(negative_setup, rng):
    system, feature, theta, measure, _ = negative_setup
    assert feature.fixed_sign == -1.0
    K3 = system.controller.K3
    frames = FrameSet(feature, K3, capacity=4)
    stored = []
    for j in range(5):
        q = system.q0 + 0.05 * rng.standard_normal(system.arm.n)
        y = measure(q)
        if frames.full:
            frames.remove_oldest(0.1 * j)
            stored.pop(0)
        frames.add(0.1 * j, q, y)
        stored.append((q, y))
    theta_hat = theta * (1.0 + 0.2 * rng.standard_normal(theta.size)) + 0.01 * np.abs(
        theta
    ).max() * rng.standard_normal(theta.size)

    # e_j(theta_hat) = W_j theta_hat + c_j is the feature's own projection error (41)/(65)
    direct = np.array([feature.projection_error(q, y, theta_hat) for q, y in stored])
    scale = np.abs(direct).max()
    assert scale > 0
    np.testing.assert_allclose(frames.errors(theta_hat), direct, rtol=0, atol=1e-10 * scale)
    # and vanishes at the truth (Eq. (42)): c_j carries sign(pz) = -1
    assert np.abs(frames.errors(theta)).max() < 1e-10 * scale
    for q, y in stored:
        assert np.abs(feature.projection_error(q, y, theta)).max() < 1e-10 * scale

    # history term (46) and error energy (54) against frame-by-frame sums
    regressors = [feature.estimation_regressor(q, y) for q, y in stored]
    history = sum(W.T @ frames.K3 @ e for W, e in zip(regressors, direct, strict=True))
    energy = sum(e @ frames.K3 @ e for e in direct)
    np.testing.assert_allclose(
        frames.history_term(theta_hat), history, rtol=0, atol=1e-10 * np.abs(history).max()
    )
    assert frames.error_energy(theta_hat) == pytest.approx(energy, rel=1e-10)
    assert np.abs(frames.history_term(theta)).max() < 1e-9 * np.abs(history).max()

    # the Lyapunov frame terms rebuilt from the log agree with the live set at t = 0.45
    terms = FrameTerms(feature, frames.K3, *frames.log_arrays())
    assert terms.active(0.45).sum() == len(frames) == 4
    np.testing.assert_allclose(
        terms.history_term(0.45, theta_hat),
        frames.history_term(theta_hat),
        rtol=0,
        atol=1e-10 * np.abs(history).max(),
    )
    assert terms.energy(0.45, theta_hat) == pytest.approx(frames.error_energy(theta_hat), rel=1e-10)
    assert terms.energy(0.45, theta) < 1e-18 * energy


def _negative_point_system(point_system):
    """Experiment A's arm and gains with the camera of `_camera_in_front_of_the_origin`:
    a whole point servo system with ``sign(pz) = -1``. Its feature takes the sign from
    ``M`` (``fixed_sign=None``; the builders pass ``np.sign(pz)`` instead), so a sign
    cached before `PointFeature.true_parameters` has set it shows."""
    feature, theta, measure, camera = _negative_point_setup(point_system, fixed_sign=None)
    ctrl = point_system.controller
    yd = measure(point_system.q0 + np.array([0.02, 0.03, -0.05]))
    controller = PointController(feature, yd, ctrl.K1, ctrl.B, ctrl.K3, ctrl.law.Gamma)
    rng = np.random.default_rng(3)
    theta_hat0 = theta * (1.0 + 0.1 * rng.standard_normal(theta.size))
    system = replace(
        point_system, camera=camera, controller=controller, theta=theta, theta_hat0=theta_hat0
    )
    np.testing.assert_allclose(system.measure(system.q0)[0][0], measure(system.q0), atol=1e-9)
    return system


# -- 2. the line sign rule -------------------------------------------------------------
def test_sign_rule_follows_a_normal_through_180_degrees(rng):
    # image lines turning by 180 degrees about the pixel (250, 170): u cos a + v sin a = rho.
    # On the way the line passes through the pixel origin (rho changes sign), where the
    # unit normal in pixels turns about |pivot| times faster than the line: the steps are
    # small enough for consecutive normals to stay within 90 degrees of each other there.
    pivot = np.array([250.0, 170.0])
    angles = np.linspace(0.0, np.pi, 2001)
    smooth = np.array(
        [_unit([np.cos(a), np.sin(a), -pivot @ [np.cos(a), np.sin(a)]]) for a in angles]
    )
    assert np.einsum("ki,ki->k", smooth[1:], smooth[:-1]).min() > 0.5
    signs = rng.choice([-1.0, 1.0], size=angles.size)
    measured = signs[:, None] * smooth  # what a Hough transform gives: n up to sign
    b_hat0 = smooth[0] + 0.3 * _random_unit(rng, 3) * np.linalg.norm(smooth[0])
    assert b_hat0 @ smooth[0] > 0

    oriented = orient_sequence(measured, b_hat0)
    assert oriented[0] @ b_hat0 > 0
    np.testing.assert_allclose(np.abs(np.einsum("ki,ki->k", oriented, measured)), 1.0)
    assert np.all(np.einsum("ki,ki->k", oriented[1:], oriented[:-1]) > 0)  # continuous
    np.testing.assert_allclose(oriented, smooth, atol=1e-12)
    # the same image line as at the start, with the opposite normal
    np.testing.assert_allclose(oriented[-1], -oriented[0], atol=1e-12)
    # a reference fixed at b_hat0 (no rule 2) would flip the sign half way
    assert orient_normal(measured[-1], b_hat0) @ oriented[-1] < 0


def test_lines_through_the_pixel_origin():
    width, height = 640, 480
    diagonal = _unit([1.0, -1.0, 0.0])  # u = v
    segment = image_line_segment(diagonal, width, height)
    ends = sorted(map(tuple, np.round(segment, 9)))
    np.testing.assert_allclose(ends, [(0.0, 0.0), (480.0, 480.0)], atol=1e-9)
    assert chord_length(diagonal, width, height) == pytest.approx(480.0 * np.sqrt(2.0))
    assert chord_length(diagonal, width, height, margin=10.0) == pytest.approx(460.0 * np.sqrt(2.0))
    angle, offset = line_angle_offset(diagonal, (320.0, 240.0))
    assert angle[0] == pytest.approx(-45.0)
    assert offset[0] == pytest.approx((320.0 - 240.0) / np.sqrt(2.0))
    # the opposite normal: the same line, angle turned by 180 degrees, offset negated
    angle, offset = line_angle_offset(-diagonal, (320.0, 240.0))
    assert angle[0] == pytest.approx(135.0)
    assert offset[0] == pytest.approx(-(320.0 - 240.0) / np.sqrt(2.0))

    # u + v = 0 touches the image at the corner (0, 0) only
    assert image_line_segment(_unit([1.0, 1.0, 0.0]), width, height) is None
    assert chord_length(_unit([1.0, 1.0, 0.0]), width, height) == 0.0
    # v = 0 and u = 0, the top and left borders: in the image, out with a margin
    for normal, length in (([0.0, 1.0, 0.0], width), ([1.0, 0.0, 0.0], height)):
        assert chord_length(normal, width, height) == pytest.approx(length)
        assert chord_length(normal, width, height, margin=1.0) == 0.0
    # from a Hough transform with rho = 0
    hough = normal_from_hough(0.0, np.radians(-45.0))
    assert hough[2] == 0.0
    np.testing.assert_allclose(hough, diagonal, atol=1e-15)
    errors = line_errors(np.array([diagonal, -diagonal]), diagonal, width, height)
    np.testing.assert_allclose(errors["normal"], [0.0, 2.0], atol=1e-12)
    np.testing.assert_allclose(errors["angle_deg"], [0.0, -180.0], atol=1e-9)
    np.testing.assert_allclose(errors["max_px"], [0.0, 0.0], atol=1e-9)
    # the sign rule decides n3 = 0 normals like any other
    np.testing.assert_array_equal(orient_normal(-diagonal, [1.0, -0.5, 0.0]), diagonal)


# -- 3. frame activity at the instants of adding and removing --------------------------
class _RecordingPolicy:
    """A frame policy that keeps a copy of the live frame set after each update: the set
    the controller uses at that instant."""

    def __init__(self, policy):
        self.policy = policy
        self.live = {}

    def __getattr__(self, name):
        return getattr(self.policy, name)

    def update(self, t, q, y, frames):
        stored = self.policy.update(t, q, y, frames)
        self.live[t] = copy.deepcopy(frames, memo={id(frames.feature): frames.feature})
        return stored


@pytest.fixture(scope="module")
def replacing_run(point_system):
    recorder = _RecordingPolicy(MotionThresholdPolicy(3, 0.001, when_full="replace_oldest"))
    system = point_system.with_gains(POINT_SAMPLED_SCALE).with_policy(recorder)
    result = simulate(system, mode="sampled", duration=0.3)
    assert result.status == "completed"
    return system, recorder.live, result


def test_frames_active_exactly_from_added_to_removed(replacing_run):
    system, _, result = replacing_run
    removed = np.isfinite(result.frame_t_removed)
    assert removed.sum() >= 3 and (~removed).sum() == 3
    # a frame is replaced at the instant its successor is added
    assert set(result.frame_t_removed[removed]) <= set(result.frame_t)
    terms = FrameTerms(
        system.feature,
        system.controller.K3,
        result.frame_t,
        result.frame_t_removed,
        result.frame_q,
        result.frame_y,
    )
    eps = 1e-9
    for j, (added, gone) in enumerate(zip(result.frame_t, result.frame_t_removed, strict=True)):
        assert terms.active(added)[j]
        assert terms.active(added + eps)[j]
        assert not terms.active(added - eps)[j]
        if np.isfinite(gone):
            assert gone > added
            assert terms.active(gone - eps)[j]
            assert not terms.active(gone)[j]
            assert not terms.active(gone + eps)[j]
        else:
            assert terms.active(result.t[-1])[j]


def test_motion_policy_frames_follow_the_threshold(replacing_run):
    system, _, result = replacing_run
    threshold = system.policy.threshold
    assert result.frame_t[0] == 0.0
    for j, t in enumerate(result.frame_t):
        at = int(np.flatnonzero(result.t == t)[0])
        np.testing.assert_array_equal(result.frame_q[j], result.q[at])
        np.testing.assert_allclose(
            result.frame_y[j], system.measure(result.q[at])[0].ravel(), rtol=1e-12
        )
        if j == 0:
            continue
        # stored at the first instant the joints are threshold away from the last frame
        since = slice(int(np.flatnonzero(result.t == result.frame_t[j - 1])[0]) + 1, at)
        moved = np.linalg.norm(result.q - result.frame_q[j - 1], axis=1)
        assert moved[at] >= threshold - 1e-12
        assert np.all(moved[since] < threshold)


def test_frame_terms_equal_the_live_frame_set_at_every_instant(replacing_run):
    system, live, result = replacing_run
    ctrl = system.controller
    terms = FrameTerms(
        system.feature,
        ctrl.K3,
        result.frame_t,
        result.frame_t_removed,
        result.frame_q,
        result.frame_y,
    )
    changes = set(result.frame_t) | set(result.frame_t_removed[np.isfinite(result.frame_t_removed)])
    checked = set()
    for i, t in enumerate(result.t[:-1]):  # no update at the final instant
        frames, theta_hat = live[t], result.theta_hat[i]
        assert terms.active(t).sum() == len(frames)
        history = frames.history_term(theta_hat)
        np.testing.assert_allclose(
            terms.history_term(t, theta_hat),
            history,
            rtol=0,
            atol=1e-10 * max(np.abs(history).max(), 1e-300),
        )
        assert terms.energy(t, theta_hat) == pytest.approx(
            frames.error_energy(theta_hat), rel=1e-10
        )
        # (54) with the set the controller used at t
        qd = result.qd[i]
        predicted = -qd @ ctrl.K1 @ qd - frames.error_energy(theta_hat)
        assert result.Vdot_predicted[i] == pytest.approx(predicted, rel=1e-10, abs=1e-300)
        checked |= {t} & changes
    assert checked == changes  # every add and remove instant was compared


# -- 4. the continuous solver's Jacobian -----------------------------------------------
@pytest.mark.parametrize("kind", ["point", "line"])
def test_solver_jacobian_at_rescaled_gains(kind, point_system, line_system, rng):
    if kind == "point":
        system = point_system.with_gains(POINT_SAMPLED_SCALE)
    else:
        system = line_system.with_gains(LINE_SAMPLED_SCALE)
    n, arm = system.arm.n, system.arm
    frames = FrameSet(system.feature, system.controller.K3, 4)
    for j in range(4):
        q = system.q0 + 0.05 * rng.standard_normal(n)
        frames.add(0.1 * j, q, system.measure(q)[0])
    theta_hat = system.theta_hat0 + 0.05 * np.abs(system.theta_hat0) * rng.standard_normal(
        system.theta_hat0.size
    )
    q = system.q0 + 0.02 * rng.standard_normal(n)
    qd = _random_unit(rng, n)  # |qd| = 1 rad/s
    z = np.concatenate([q, qd, theta_hat])
    rhs, jac = _rhs_factory(system, frames)
    analytic = jac(0.0, z)
    # The right-hand side is quadratic in qd and affine in theta_hat, so their central
    # differences are exact at any step up to round-off: a large step keeps that small. The
    # solver's q block is itself a forward difference (step 1e-7): compared loosely.
    numeric = np.empty_like(analytic)
    for k in range(z.size):
        step = (1e-6 if k < n else 0.1) * max(1.0, abs(z[k]))
        up, down = z.copy(), z.copy()
        up[k] += step
        down[k] -= step
        numeric[:, k] = (rhs(0.0, up) - rhs(0.0, down)) / (2.0 * step)

    blocks = {"q": slice(0, n), "qd": slice(n, 2 * n), "theta_hat": slice(2 * n, None)}
    rtol = {"q": 1e-5, "qd": 1e-9, "theta_hat": 1e-9}  # by the column block
    for row, rows in blocks.items():
        for column, columns in blocks.items():
            size = np.abs(numeric[rows, columns]).max()
            error = np.abs(analytic[rows, columns] - numeric[rows, columns]).max()
            assert error <= rtol[column] * size + 1e-14, (
                f"{kind}: d {row}_dot / d {column} off by {error:.2e} (entries up to {size:.2e})"
            )

    # the Coriolis part of d qdd / d qd = -H^-1 (K1 + 2 C) is a few percent of it at these
    # gains, far above the tolerance (at K1 = 40 it is 2000 times smaller)
    inertia, coriolis, _ = arm.dynamics(q, qd)
    coriolis_part = np.abs(np.linalg.solve(inertia, 2.0 * coriolis)).max()
    assert coriolis_part > 1e-2 * np.abs(numeric[blocks["qd"], blocks["qd"]]).max()


# -- 5. every logged array against its definition --------------------------------------
def _short_run(system, mode, scale):
    if mode == "sampled":
        system = system.with_gains(scale)
        duration = 0.3
    else:
        duration = 0.15
    result = simulate(system, mode=mode, duration=duration)
    assert result.status == "completed", result.message
    return system, result


@pytest.fixture(
    scope="module",
    params=[
        "point-continuous",
        "point-sampled",
        "negative_point-sampled",
        "line-continuous",
        "line-sampled",
    ],
)
def short_run(request, point_system, line_system):
    kind, mode = request.param.split("-")
    if kind == "point":
        return (mode, *_short_run(point_system, mode, POINT_SAMPLED_SCALE))
    if kind == "negative_point":  # sign(pz) = -1
        return (mode, *_short_run(_negative_point_system(point_system), mode, POINT_SAMPLED_SCALE))
    return (mode, *_short_run(line_system, mode, LINE_SAMPLED_SCALE))


def _expected_frame_times(system, mode, result):
    """The instants at which the time-spaced policy stores its frames in this run."""
    policy = system.policy
    assert policy.name == "time"
    duration = result.t[-1]
    if mode == "continuous":
        times = policy.spacing * np.arange(policy.k)
        return times[times <= duration + 1e-12]
    instants = result.t[:-1]  # the loop does not sample at its final instant
    times = []
    for j in range(policy.k):
        later = instants[instants >= j * policy.spacing - 1e-12]
        if later.size:
            times.append(later[0])
    return np.array(times)


def test_logged_arrays_equal_their_definitions(short_run):
    mode, system, result = short_run
    feature, ctrl = system.feature, system.controller
    count = result.t.size
    assert count > 10
    np.testing.assert_array_equal(result.yd, ctrl.yd.ravel())
    for i in range(count):
        q, qd, theta_hat = result.q[i], result.qd[i], result.theta_hat[i]
        image, _ = system.measure(q)
        np.testing.assert_allclose(result.y[i], image.ravel(), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(
            result.depth[i], np.atleast_1d(feature.depth(q, system.theta)), rtol=1e-12
        )
        np.testing.assert_allclose(
            result.depth_hat[i], np.atleast_1d(feature.depth(q, theta_hat)), rtol=1e-12
        )
        tau = ctrl.torque(q, qd, image, theta_hat)
        np.testing.assert_allclose(result.tau[i], tau, rtol=1e-10, atol=1e-12 * np.abs(tau).max())
        V = lyapunov_function(system, q, qd, theta_hat)
        assert result.V[i] == pytest.approx(V, rel=1e-10)
        active = (result.frame_t <= result.t[i] + 1e-12) & (
            result.frame_t_removed > result.t[i] + 1e-12
        )
        energy = sum(
            e @ ctrl.K3 @ e
            for e in (
                feature.projection_error(fq, fy, theta_hat)
                for fq, fy in zip(result.frame_q[active], result.frame_y[active], strict=True)
            )
        )
        predicted = -qd @ ctrl.K1 @ qd - energy
        assert result.Vdot_predicted[i] == pytest.approx(predicted, rel=1e-9, abs=1e-300)
    # the estimate and the truth differ: depth_hat is not depth
    assert np.abs(result.depth_hat - result.depth).max() > 1e-3 * np.abs(result.depth).max()

    # frame_*: the time-spaced policy's instants, the state and the measurement there
    expected = _expected_frame_times(system, mode, result)
    assert expected.size >= 3
    np.testing.assert_allclose(result.frame_t, expected, rtol=0, atol=1e-12)
    assert np.all(np.isinf(result.frame_t_removed))
    for t, fq, fy in zip(result.frame_t, result.frame_q, result.frame_y, strict=True):
        at = np.flatnonzero(np.abs(result.t - t) <= 1e-12)
        assert at.size == 1
        np.testing.assert_allclose(fq, result.q[at[0]], rtol=0, atol=1e-12)
        np.testing.assert_allclose(fy, system.measure(fq)[0].ravel(), rtol=1e-12, atol=1e-12)


# -- 6. lyapunov_along at states with |qd| = 1 -----------------------------------------
@pytest.fixture(
    params=["point", "point-rescaled", "point-negative-rescaled", "line", "line-rescaled"]
)
def lyapunov_system(request, point_system, line_system):
    """A system and the tolerance of the finite difference of V along its closed loop.

    At the literal gains the damping is stiff (``|qdd| ~ 3e5`` at ``|qd| = 1``), so the
    step is ~1e-7 s, over which ``theta_hat`` (entries ~2e3) moves by ~1e-9: the
    difference keeps 4 to 5 digits. At the rescaled gains the step is ~2e-4 s and the
    difference keeps about 7.
    """
    systems = {
        "point": lambda: (point_system, 3e-4),
        "point-rescaled": lambda: (point_system.with_gains(POINT_SAMPLED_SCALE), 1e-6),
        "point-negative-rescaled": lambda: (
            _negative_point_system(point_system).with_gains(POINT_SAMPLED_SCALE),
            1e-6,
        ),
        "line": lambda: (line_system, 3e-4),
        "line-rescaled": lambda: (line_system.with_gains(LINE_SAMPLED_SCALE), 1e-6),
    }
    return systems[request.param]()


def _rk4(rhs, t, z, h):
    k1 = rhs(t, z)
    k2 = rhs(t + h / 2, z + h / 2 * k1)
    k3 = rhs(t + h / 2, z + h / 2 * k2)
    k4 = rhs(t + h, z + h * k3)
    return z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def test_lyapunov_along_at_given_states(lyapunov_system, rng):
    system, rtol = lyapunov_system
    feature, ctrl, n = system.feature, system.controller, system.arm.n
    # four frames stored, the first replaced at t = 0.3: three active at t >= 0.3
    frames = FrameSet(feature, ctrl.K3, 3)
    for j in range(4):
        q = system.q0 + 0.05 * rng.standard_normal(n)
        if frames.full:
            frames.remove_oldest(0.1 * j)
        frames.add(0.1 * j, q, system.measure(q)[0])
    frame_t, frame_t_removed, frame_q, frame_y = frames.log_arrays()
    assert np.isfinite(frame_t_removed).sum() == 1

    times = np.array([0.3, 0.5])
    q = system.q0 + 0.02 * rng.standard_normal((2, n))
    qd = np.array([_random_unit(rng, n) for _ in times])  # |qd| = 1 rad/s
    # estimates one unit of Gamma away from the truth: V stays O(1), so that its central
    # difference is not lost in round-off
    spread = 1.0 / np.sqrt(np.diag(ctrl.law.Gamma))
    theta_hat = system.theta + spread * rng.standard_normal((2, system.theta.size))
    images = [system.measure(qi)[0] for qi in q]
    result = SimpleNamespace(
        t=times,
        q=q,
        qd=qd,
        theta_hat=theta_hat,
        y=np.array([image.ravel() for image in images]),
        tau=np.array([ctrl.torque(*state) for state in zip(q, qd, images, theta_hat, strict=True)]),
        frame_t=frame_t,
        frame_t_removed=frame_t_removed,
        frame_q=frame_q,
        frame_y=frame_y,
    )
    V, Vdot, predicted = lyapunov_along(system, result)

    rhs, _ = _rhs_factory(system, frames)  # the live set: the three active frames

    def lyapunov(z):
        return lyapunov_function(system, z[:n], z[n : 2 * n], z[2 * n :])

    def central_difference(t, z, h):
        return (lyapunov(_rk4(rhs, t, z, h)) - lyapunov(_rk4(rhs, t, z, -h))) / (2.0 * h)

    for i, t in enumerate(times):
        z = np.concatenate([q[i], qd[i], theta_hat[i]])
        assert V[i] == pytest.approx(lyapunov(z), rel=1e-12)
        # the controller's estimated depth (what the simulators stop on) is the feature's
        _, _, depth_hat = ctrl.step(q[i], qd[i], images[i], theta_hat[i], frames)
        np.testing.assert_allclose(
            depth_hat, np.atleast_1d(feature.depth(q[i], theta_hat[i])), rtol=1e-12
        )
        # (52) against a central difference of V along the closed loop, Richardson-
        # extrapolated, with a step well below the time scale |qd| / |qdd| of the damping
        h = 3e-2 / np.abs(rhs(t, z)[n : 2 * n]).max()
        numeric = (4.0 * central_difference(t, z, h / 2) - central_difference(t, z, h)) / 3.0
        assert Vdot[i] == pytest.approx(numeric, rel=rtol)
        # (54) from the active frames' projection errors
        errors = [
            feature.projection_error(fq, fy, theta_hat[i])
            for fq, fy in zip(frame_q[1:], frame_y[1:], strict=True)
        ]
        energy = sum(e @ frames.K3 @ e for e in errors)
        assert energy > 0
        expected = -qd[i] @ ctrl.K1 @ qd[i] - energy
        assert predicted[i] == pytest.approx(expected, rel=1e-10)
        # and the closed loop obeys (54): Vdot = Vdot_predicted
        assert Vdot[i] == pytest.approx(predicted[i], rel=1e-8)


# -- the doctests of vslib are collected without the extras ----------------------------
#: Import names of the optional extras (pybullet, notebooks).
EXTRAS = (
    "pybullet",
    "pybullet_data",
    "skimage",
    "papermill",
    "nbformat",
    "nbclient",
    "ipykernel",
    "psutil",
)


def test_every_module_imports_without_the_extras(repo_root):
    code = f"""
import importlib, pkgutil, sys
for name in {EXTRAS!r}:
    sys.modules[name] = None  # import name -> ModuleNotFoundError
import vslib
names = [m.name for m in pkgutil.walk_packages(vslib.__path__, "vslib.")]
for name in names:
    if name != "vslib.__main__":  # runs the command
        importlib.import_module(name)
print(len(names))
"""
    run = subprocess.run(
        [sys.executable, "-c", code], cwd=repo_root, capture_output=True, text=True, timeout=120
    )
    assert run.returncode == 0, run.stderr[-2000:]
    assert int(run.stdout) > 20
