"""Tests of vslib.checks: numerical ranks, the damping-loop poles under a zero-order hold,
`time_below` and `lyapunov_checks`."""

import types

import numpy as np
import pytest

from vslib.checks import (
    damping_loop_poles,
    lyapunov_checks,
    max_stable_gain_scale,
    numerical_rank,
    singular_values,
    time_below,
)
from vslib.robots import PaperArm

PERIOD = 0.015
Q_A = np.array([0.05, 0.46, -0.42])  # experiment A's initial joints


@pytest.fixture(scope="module")
def arm():
    return PaperArm()


# --- ranks -------------------------------------------------------------------------


@pytest.mark.parametrize("rank", [1, 3, 7])
def test_numerical_rank_of_random_products(rng, rank):
    matrix = rng.normal(size=(20, rank)) @ rng.normal(size=(rank, 12))
    assert numerical_rank(matrix) == rank
    assert numerical_rank(matrix, equilibrate=False) == rank


def test_scaling_a_column_does_not_change_the_rank(rng):
    matrix = rng.normal(size=(20, 4)) @ rng.normal(size=(4, 10))
    scaled = matrix.copy()
    scaled[:, 2] *= 1e6
    scaled[:, 5] *= 1e-6
    assert numerical_rank(scaled) == 4
    # equilibration makes the singular values scale-free (round-off ones aside)
    np.testing.assert_allclose(singular_values(scaled), singular_values(matrix), rtol=0, atol=1e-12)
    # an independent column in small units (1e-10) is a direction after equilibration,
    # but falls below the tolerance without it: the rank would depend on the units
    small_units = matrix.copy()
    small_units[:, 9] = 1e-10 * rng.normal(size=20)
    assert numerical_rank(small_units) == 5
    assert numerical_rank(small_units, equilibrate=False) == 4


def test_round_off_column_counts_as_zero(rng):
    matrix = rng.normal(size=(20, 4)) @ rng.normal(size=(4, 10))
    matrix[:, 3] = 1e-18 * rng.normal(size=20)
    # without the zero-column rule, equilibration would turn it into a full direction
    assert numerical_rank(matrix) == 4
    assert numerical_rank(np.zeros((5, 3))) == 0
    assert numerical_rank(np.zeros((0, 3))) == 0


# --- damping loop under a hold --------------------------------------------------------


@pytest.mark.parametrize("gain", [40.0, np.diag([1.0, 0.2, 0.05])])
def test_damping_loop_poles_equal_direct_eigenvalues(arm, gain):
    K1 = gain * np.eye(3) if np.ndim(gain) == 0 else gain
    poles = np.sort_complex(damping_loop_poles(arm, Q_A, gain, PERIOD))
    direct = np.sort_complex(
        np.linalg.eigvals(np.eye(3) - PERIOD * np.linalg.solve(arm.inertia(Q_A), K1))
    ).astype(complex)
    np.testing.assert_allclose(poles, direct, rtol=0, atol=1e-9 * np.abs(direct).max())


def test_literal_damping_gain_is_unstable_under_the_hold(arm):
    poles = damping_loop_poles(arm, Q_A, 40.0, PERIOD)
    assert np.abs(poles).max() > 1.0


def test_max_stable_gain_scale_is_the_stability_boundary(arm):
    K1 = 40.0 * np.eye(3)
    scale = max_stable_gain_scale(arm, Q_A, K1, PERIOD)
    assert 0 < scale < 1
    assert np.abs(damping_loop_poles(arm, Q_A, 0.99 * scale * K1, PERIOD)).max() < 1.0
    assert np.abs(damping_loop_poles(arm, Q_A, 1.01 * scale * K1, PERIOD)).max() > 1.0
    np.testing.assert_allclose(max_stable_gain_scale(arm, Q_A, 40.0, PERIOD), scale, rtol=1e-14)


# --- time_below ------------------------------------------------------------------------


def test_time_below_semantics():
    t = np.arange(6) * 0.5
    assert time_below(t, np.array([0.1, 0.2, 0.3, 0.1, 0.0, 0.5])) == 0.0
    assert time_below(t, np.array([3.0, 2.0, 0.5, 1.5, 0.9, 0.1])) == 2.0
    assert time_below(t, np.array([3.0, 2.0, 0.5, 0.4, 0.2, 1.0])) is None
    # threshold is strict: an error equal to it counts as above
    assert time_below(t, np.array([1.0, 1.0, 0.2, 0.2, 0.2, 0.2]), threshold=1.0) == 1.0
    assert time_below(t, np.array([5.0, 4.0, 3.0, 2.0, 2.0, 2.0]), threshold=2.5) == 1.5


# --- lyapunov_checks ---------------------------------------------------------------------


def test_lyapunov_checks_on_synthetic_result():
    result = types.SimpleNamespace(
        V=np.array([10.0, 8.0, 8.5, 7.0]),
        Vdot=np.array([-2.0, -1.1, -0.5, -0.2]),
        Vdot_predicted=np.array([-2.0, -1.0, -0.5, -0.25]),
    )
    rise, identity_error = lyapunov_checks(result)
    np.testing.assert_allclose(rise, 0.5 / 10.0, rtol=1e-14)
    np.testing.assert_allclose(identity_error, 0.1 / 2.0, rtol=1e-12)


def test_lyapunov_checks_decreasing_v_has_negative_rise():
    result = types.SimpleNamespace(
        V=np.array([4.0, 3.0, 1.0]), Vdot=np.zeros(3), Vdot_predicted=np.zeros(3)
    )
    rise, identity_error = lyapunov_checks(result)
    np.testing.assert_allclose(rise, -1.0 / 4.0, rtol=1e-14)
    assert identity_error == 0.0
