"""Tests of vslib.estimation: the frame set and its precomputed sums (Eqs. (41)-(46)),
the frame-selection policies and the adaptive law."""

import math

import numpy as np
import pytest

from vslib.checks import random_frames
from vslib.errors import GainError
from vslib.estimation import (
    AdaptiveLaw,
    FrameSet,
    MotionThresholdPolicy,
    TimeSpacedPolicy,
    make_policy,
)
from vslib.experiments import build_point_system

K3_MATRIX = np.array([[2e-3, 5e-4], [5e-4, 1e-3]])


@pytest.fixture(scope="module")
def system():
    return build_point_system("data/experiments/one_point.yaml")


@pytest.fixture
def stored(system, rng):
    """A FrameSet of capacity 6 holding 5 random frames, and those frames."""
    frame_q, frame_y = random_frames(system, 5, rng, spread=0.2)
    frames = FrameSet(system.feature, K3_MATRIX, capacity=6)
    for j, (q, y) in enumerate(zip(frame_q, frame_y, strict=True)):
        frames.add(0.1 * j, q, y)
    return frames, frame_q, frame_y


def perturbed(system, rng, size=0.2):
    return system.theta * (1.0 + size * rng.normal(size=system.theta.size))


def frame_by_frame(feature, frame_q, frame_y, theta_hat, K3):
    """``(sum_j W_j^T K3 e_j, sum_j e_j^T K3 e_j)`` from the feature's public methods."""
    history = np.zeros(feature.n_params)
    energy = 0.0
    for q, y in zip(frame_q, frame_y, strict=True):
        regressor = feature.estimation_regressor(q, y)
        error = feature.projection_error(q, y, theta_hat)
        history += regressor.T @ K3 @ error
        energy += error @ K3 @ error
    return history, energy


def test_history_term_and_energy_equal_frame_by_frame_sums(system, stored, rng):
    frames, frame_q, frame_y = stored
    theta_hat = perturbed(system, rng)
    history, energy = frame_by_frame(system.feature, frame_q, frame_y, theta_hat, K3_MATRIX)
    np.testing.assert_allclose(
        frames.history_term(theta_hat), history, rtol=0, atol=1e-10 * np.abs(history).max()
    )
    np.testing.assert_allclose(frames.error_energy(theta_hat), energy, rtol=1e-9)
    errors = np.array(
        [
            system.feature.projection_error(q, y, theta_hat)
            for q, y in zip(frame_q, frame_y, strict=True)
        ]
    )
    np.testing.assert_allclose(frames.errors(theta_hat), errors, rtol=1e-10, atol=1e-8)
    assert frames.stacked_regressor().shape == (10, 38)


def test_energy_vanishes_at_the_truth(system, stored, rng):
    frames, _, _ = stored
    theta_hat = perturbed(system, rng)
    assert frames.error_energy(system.theta) <= 1e-12 * frames.error_energy(theta_hat)


def test_removing_the_oldest_updates_the_sums(system, stored, rng):
    frames, frame_q, frame_y = stored
    theta_hat = perturbed(system, rng)
    frames.remove_oldest(1.0)
    assert len(frames) == 4
    history, energy = frame_by_frame(system.feature, frame_q[1:], frame_y[1:], theta_hat, K3_MATRIX)
    np.testing.assert_allclose(
        frames.history_term(theta_hat), history, rtol=0, atol=1e-10 * np.abs(history).max()
    )
    np.testing.assert_allclose(frames.error_energy(theta_hat), energy, rtol=1e-9)
    t_added, t_removed, log_q, _ = frames.log_arrays()
    assert t_removed[0] == 1.0
    assert np.all(np.isinf(t_removed[1:]))
    np.testing.assert_array_equal(log_q, frame_q)
    np.testing.assert_allclose(t_added, 0.1 * np.arange(5))


def test_weighted_regressor_factors_the_history_matrix(system, stored):
    frames, frame_q, frame_y = stored
    weighted = frames.weighted_regressor()
    assert weighted.shape == frames.stacked_regressor().shape == (10, 38)
    scale = np.abs(frames.S).max()
    np.testing.assert_allclose(weighted.T @ weighted, frames.S, rtol=0, atol=1e-12 * scale)
    # frame by frame: (L^T W_j)^T (L^T W_j) = W_j^T K3 W_j for the Cholesky factor L of K3
    first = weighted[:2]
    regressor = system.feature.estimation_regressor(frame_q[0], frame_y[0])
    np.testing.assert_allclose(
        first.T @ first, regressor.T @ K3_MATRIX @ regressor, rtol=0, atol=1e-12 * scale
    )
    # its squared singular values are the eigenvalues of S (to S's own round-off)
    squared = np.linalg.svd(weighted, compute_uv=False) ** 2
    eigenvalues = np.sort(np.linalg.eigvalsh(frames.S))[::-1][: squared.size]
    np.testing.assert_allclose(squared, eigenvalues, rtol=0, atol=1e-12 * scale)
    assert FrameSet(system.feature, 1e-3, capacity=2).weighted_regressor().shape == (0, 38)


def test_full_set_refuses_add(system, stored):
    frames, frame_q, frame_y = stored
    frames.add(1.0, frame_q[0], frame_y[0])
    assert frames.full
    with pytest.raises(RuntimeError, match="full"):
        frames.add(2.0, frame_q[1], frame_y[1])


def test_empty_set(system):
    frames = FrameSet(system.feature, 1e-3, capacity=3)
    assert len(frames) == 0 and not frames.full and frames.last_q is None
    assert frames.error_energy(system.theta) == 0.0
    assert frames.stacked_regressor().shape == (0, 38)
    with pytest.raises(ValueError, match="capacity"):
        FrameSet(system.feature, 1e-3, capacity=-1)


# --- policies ------------------------------------------------------------------------


def test_time_spaced_policy_stores_k_frames_spacing_apart(system):
    frames = FrameSet(system.feature, 1e-3, capacity=4)
    policy = TimeSpacedPolicy(k=4, spacing=0.05)
    q, y = system.q0, system.measure(system.q0)[0]
    stored_at = [t for t in np.arange(0, 61) * 0.01 if policy.update(t, q, y, frames)]
    np.testing.assert_allclose(stored_at, [0.0, 0.05, 0.10, 0.15], atol=1e-12)
    assert policy.next_time(frames) == math.inf
    assert len(frames) == 4


def _walk(system, policy, frames, steps, step_size):
    """Move the joints along a fixed unit direction; return the step indices stored."""
    direction = np.array([1.0, 2.0, 2.0]) / 3.0
    image = system.measure(system.q0)[0]
    stored = []
    for k in range(steps):
        q = system.q0 + k * step_size * direction
        if policy.update(0.01 * k, q, image, frames):
            stored.append(k)
    return stored


def test_motion_policy_stores_after_threshold_and_keeps(system):
    frames = FrameSet(system.feature, 1e-3, capacity=3)
    policy = MotionThresholdPolicy(k=3, threshold=0.1)
    # 0.04 rad per step: 0.08 < 0.1 < 0.12, so every third step
    assert _walk(system, policy, frames, 20, 0.04) == [0, 3, 6]
    assert len(frames) == 3 and not policy.accepting(frames)


def test_motion_policy_replace_oldest(system):
    frames = FrameSet(system.feature, 1e-3, capacity=3)
    policy = MotionThresholdPolicy(k=3, threshold=0.1, when_full="replace_oldest")
    assert _walk(system, policy, frames, 14, 0.04) == [0, 3, 6, 9, 12]
    assert len(frames) == 3
    t_added, t_removed, _, _ = frames.log_arrays()
    np.testing.assert_allclose(t_added, [0.0, 0.03, 0.06, 0.09, 0.12])
    np.testing.assert_allclose(t_removed[:2], [0.09, 0.12])
    assert np.all(np.isinf(t_removed[2:]))
    kept = [record["t"] for record in frames._records]
    np.testing.assert_allclose(kept, [0.06, 0.09, 0.12])


@pytest.mark.parametrize(
    "build",
    [
        lambda: TimeSpacedPolicy(k=-1, spacing=0.05),
        lambda: TimeSpacedPolicy(k=2.5, spacing=0.05),
        lambda: TimeSpacedPolicy(k=3, spacing=0.0),
        lambda: MotionThresholdPolicy(k=3, threshold=0.0),
        lambda: MotionThresholdPolicy(k=-2, threshold=0.1),
        lambda: MotionThresholdPolicy(k=3, threshold=0.1, when_full="bogus"),
        lambda: make_policy("bogus", 3),
    ],
)
def test_bad_policy_arguments_raise(build):
    with pytest.raises(ValueError):
        build()


def test_make_policy_by_name():
    assert isinstance(make_policy("time", 3, spacing=0.1), TimeSpacedPolicy)
    policy = make_policy("motion", 3, threshold=0.2, when_full="replace_oldest")
    assert isinstance(policy, MotionThresholdPolicy)
    assert policy.threshold == 0.2 and policy.when_full == "replace_oldest"


# --- adaptive law ----------------------------------------------------------------------


@pytest.mark.parametrize(
    "Gamma", [0.0, -5000.0, np.nan, [1.0, 0.0, 2.0], np.diag([1.0, -1.0, 1.0])]
)
def test_non_positive_gamma_raises(Gamma):
    with pytest.raises(GainError, match="Gamma"):
        AdaptiveLaw(Gamma, 3)


def test_diagonal_and_full_gamma_give_the_same_rate(system, stored, rng):
    frames, _, _ = stored
    diagonal = rng.uniform(1000.0, 9000.0, size=38)
    regressor_qd = rng.normal(size=38)
    theta_hat = perturbed(system, rng)
    by_vector = AdaptiveLaw(diagonal, 38).rate(regressor_qd, frames, theta_hat)
    by_matrix = AdaptiveLaw(np.diag(diagonal), 38).rate(regressor_qd, frames, theta_hat)
    expected = -(regressor_qd + frames.history_term(theta_hat)) / diagonal
    np.testing.assert_allclose(by_vector, expected, rtol=1e-13)
    np.testing.assert_allclose(by_matrix, expected, rtol=1e-13)


def test_full_gamma_rate_solves_gamma(system, stored, rng):
    frames, _, _ = stored
    factor = rng.normal(size=(38, 38))
    Gamma = 100.0 * (factor @ factor.T + 38 * np.eye(38))
    regressor_qd = rng.normal(size=38)
    theta_hat = perturbed(system, rng)
    rate = AdaptiveLaw(Gamma, 38).rate(regressor_qd, frames, theta_hat)
    np.testing.assert_allclose(
        Gamma @ rate, -(regressor_qd + frames.history_term(theta_hat)), rtol=1e-9, atol=1e-9
    )


def test_small_full_gamma_is_not_treated_as_diagonal():
    # entries below np.allclose's absolute tolerance must not be taken for a diagonal Gamma
    Gamma = 1e-9 * np.array([[1.0, 0.5], [0.5, 1.0]])
    vector = np.array([1.0, 0.0])
    np.testing.assert_allclose(
        AdaptiveLaw(Gamma, 2).apply_inverse(vector), np.linalg.solve(Gamma, vector), rtol=1e-10
    )
