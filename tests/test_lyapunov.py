"""Tests of vslib.lyapunov: Eq. (54) pointwise, by differentiating V (48) numerically
along the true closed-loop vector field of the simulator."""

import numpy as np
import pytest

from vslib.checks import random_frames
from vslib.estimation import FrameSet
from vslib.experiments import build_point_system
from vslib.lyapunov import FrameTerms, lyapunov_function
from vslib.simulate import _rhs_factory


@pytest.fixture(scope="module")
def system():
    return build_point_system("data/experiments/one_point.yaml")


def _frames(system, rng, count=5):
    frames = FrameSet(system.feature, system.controller.K3, capacity=count)
    frame_q, frame_y = random_frames(system, count, rng, spread=0.1)
    for j, (q, y) in enumerate(zip(frame_q, frame_y, strict=True)):
        frames.add(0.05 * j, q, y)
    return frames


def _random_state(system, rng, relative_error=1e-6, speed=0.2):
    """A moderate state near q0 where the point stays in view.

    ``theta_hat`` is ``relative_error * max|theta|`` from the truth: ``theta`` is of order
    7e4 (pixels over |pz| = 0.03 m), so larger errors make the Gamma term of V so big that
    its round-off swamps the central difference.
    """
    while True:
        q = system.q0 + rng.uniform(-0.05, 0.05, size=3)
        image, depth = system.measure(q)
        if np.all(depth > 0) and system.image_clearance(image) > 20:
            break
    qd = rng.normal(scale=speed, size=3)
    theta_hat = system.theta + relative_error * np.abs(system.theta).max() * rng.normal(
        size=system.theta.size
    )
    return q, qd, theta_hat


def _lyapunov(system, z):
    return lyapunov_function(system, z[:3], z[3:6], z[6:])


def _lie_derivative(system, z, field, step):
    """dV/dt along ``field`` by central differences of V (48), Richardson-extrapolated
    over the steps ``step`` and ``2 step`` (the h^2 error term cancels)."""

    def central(h):
        return (_lyapunov(system, z + h * field) - _lyapunov(system, z - h * field)) / (2 * h)

    return (4.0 * central(step) - central(2.0 * step)) / 3.0


@pytest.mark.parametrize("n_frames", [0, 5])
@pytest.mark.parametrize(
    ("gain_scale", "relative_error", "speed", "step", "rtol"),
    [
        # The scaled gains (sampled mode's 5e-4) give the same loop on a 2000x lighter
        # time scale (see PointServoSystem.with_gains): the difference can use large steps.
        (5e-4, 1e-6, 0.2, 1e-2, 1e-5),
        # The literal gains: qdd ~ 1e5 rad/s^2 forces steps of microseconds, where the
        # round-off of theta_hat + h theta_hat_dot (eps * 7e4 per entry) limits the
        # difference to ~1e-5 relative, hence the looser tolerance.
        (1.0, 2e-8, 0.05, 3e-6, 1e-4),
    ],
    ids=["scaled_gains", "literal_gains"],
)
def test_vdot_equals_equation_54_along_the_vector_field(
    system, rng, n_frames, gain_scale, relative_error, speed, step, rtol
):
    scaled = system.with_gains(gain_scale) if gain_scale != 1.0 else system
    frames = (
        _frames(scaled, rng, n_frames)
        if n_frames
        else FrameSet(scaled.feature, scaled.controller.K3, 1)
    )
    rhs, _ = _rhs_factory(scaled, frames)
    for _ in range(4):
        q, qd, theta_hat = _random_state(scaled, rng, relative_error, speed)
        z = np.concatenate([q, qd, theta_hat])
        numeric = _lie_derivative(scaled, z, rhs(0.0, z), step)
        damping = qd @ scaled.controller.K1 @ qd
        energy = frames.error_energy(theta_hat)
        if n_frames:
            assert energy > 10 * rtol * damping  # the frame term of (54) is tested too
        np.testing.assert_allclose(numeric, -damping - energy, rtol=rtol)


def test_lyapunov_function_terms(system, rng):
    q, qd, theta_hat = _random_state(system, rng)
    image, _ = system.measure(q)
    error = image[0] - system.yd[0]
    depth = system.feature.depth(q, system.theta)
    delta = theta_hat - system.theta
    expected = 0.5 * (
        qd @ system.arm.inertia(q) @ qd
        + depth * error @ system.controller.B @ error
        + delta @ system.controller.law.Gamma @ delta
    )
    np.testing.assert_allclose(lyapunov_function(system, q, qd, theta_hat), expected, rtol=1e-12)


def test_frame_terms_match_frame_set(system, rng):
    frames = _frames(system, rng, 4)
    frames.remove_oldest(0.5)
    t_added, t_removed, frame_q, frame_y = frames.log_arrays()
    terms = FrameTerms(system.feature, frames.K3, t_added, t_removed, frame_q, frame_y)
    theta_hat = _random_state(system, rng)[2]
    np.testing.assert_array_equal(terms.active(0.6), [False, True, True, True])
    np.testing.assert_array_equal(terms.active(0.07), [True, True, False, False])
    np.testing.assert_allclose(
        terms.energy(0.6, theta_hat), frames.error_energy(theta_hat), rtol=1e-12
    )
    history = frames.history_term(theta_hat)
    scale = np.abs(frames.s).max()
    np.testing.assert_allclose(
        terms.history_term(0.6, theta_hat), history, rtol=0, atol=1e-12 * scale
    )
