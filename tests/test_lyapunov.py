"""Tests of vslib.lyapunov: Eq. (54) pointwise, by differentiating V (48) numerically
along the true closed-loop vector field of the simulator."""

from dataclasses import replace

import numpy as np
import pytest

from vslib.checks import random_frames
from vslib.estimation import FrameSet
from vslib.experiments import build_line_system, build_point_system
from vslib.lyapunov import FrameTerms, lyapunov_function, lyapunov_terms
from vslib.simulate import _rhs_factory, simulate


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


@pytest.mark.parametrize(
    ("config", "builder", "from_truth"),
    [
        ("data/experiments/one_point.yaml", "point", False),
        ("data/experiments/one_point.yaml", "point", True),
        ("data/experiments/three_points.yaml", "point", True),
        ("data/experiments/line.yaml", "line", False),
        ("data/experiments/line.yaml", "line", True),
    ],
    ids=["one_point", "one_point_from_truth", "three_points_from_truth", "line", "line_from_truth"],
)
def test_lyapunov_terms_sum_to_V(config, builder, from_truth):
    """kinetic + image + parameter == result.V; started from the true parameters the
    parameter term no longer dwarfs the other two, so the sum tests them too."""
    build = build_point_system if builder == "point" else build_line_system
    system = build(config)
    if from_truth:
        system = replace(system, theta_hat0=system.theta.copy())
    result = simulate(system, duration=0.3)
    terms = lyapunov_terms(system, result)
    assert set(terms) == {"kinetic", "image", "parameter"}
    for values in terms.values():
        assert values.shape == result.t.shape
        assert np.all(values >= 0)
    total = terms["kinetic"] + terms["image"] + terms["parameter"]
    np.testing.assert_allclose(total, result.V, rtol=1e-9, atol=0)
    if from_truth:  # the kinetic and image terms carry V, not round-off of the third
        carried = terms["kinetic"] + terms["image"] > 100 * terms["parameter"]
        assert carried[:5].all()
    assert terms["image"][0] > 0 and terms["kinetic"][-1] > 0
    # each term by hand at a few samples, from the per-sample models
    ctrl = system.controller
    for k in (0, result.t.size // 2, result.t.size - 1):
        q, qd, theta_hat = result.q[k], result.qd[k], result.theta_hat[k]
        measured, _ = system.measure(q)
        error = measured - ctrl.yd
        depth = np.atleast_1d(system.feature.depth(q, system.theta))
        image = 0.5 * np.sum(depth * np.einsum("si,ij,sj->s", error, ctrl.B, error))
        delta = theta_hat - system.theta
        np.testing.assert_allclose(
            terms["kinetic"][k], 0.5 * qd @ system.arm.inertia(q) @ qd, rtol=1e-12
        )
        np.testing.assert_allclose(terms["image"][k], image, rtol=1e-9)
        np.testing.assert_allclose(
            terms["parameter"][k], 0.5 * delta @ ctrl.law.Gamma @ delta, rtol=1e-12
        )
