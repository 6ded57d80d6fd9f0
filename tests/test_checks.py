"""Tests of vslib.checks: numerical ranks, the damping-loop poles under a zero-order hold
(and `hold_stability`, the notebooks' block of them in one call), `time_below`,
`lyapunov_checks` and `error_rise`."""

import dataclasses
import sys
import types
from pathlib import Path

import numpy as np
import pytest

import vslib.checks
from vslib.checks import (
    HoldStability,
    damping_loop_poles,
    error_rise,
    final_window_median,
    hold_stability,
    lyapunov_checks,
    max_stable_gain_scale,
    numerical_rank,
    singular_values,
    time_below,
)
from vslib.config import load_config
from vslib.errors import GainError, ShapeError, SimulationInputError
from vslib.experiments import build_point_system, build_system
from vslib.robots import PaperArm
from vslib.simulate import STOP_STATUSES, simulate

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from per_sample_reference import random_frames_one_at_a_time, ranks_per_sample  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[1]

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


# --- error_rise ------------------------------------------------------------------------


def test_error_rise_measures_the_climb_above_the_lowest_value_so_far():
    t = np.arange(7) * 0.5
    error = np.array(
        [[9.0, 5.0], [2.0, 4.0], [4.0, 3.0], [3.0, 2.5], [6.0, 2.0], [1.0, 2.2], [0.5, 1.0]]
    )
    record = error_rise(t, error)
    # point 0 falls to 2 at t = 0.5 and climbs back to 6 at t = 2.0 (its step rises: 2, 3)
    assert (record.rise, record.feature) == (4.0, 0)
    assert (record.t_low, record.low, record.t_high, record.high) == (0.5, 2.0, 2.0, 6.0)
    assert record.step_rise == 3.0
    # the last increase of any error: point 1, 2.0 -> 2.2 at t = 2.5
    assert record.last_rise_t == 2.5 and not record.monotone


def test_error_rise_of_non_increasing_errors_is_zero():
    t = np.arange(4.0)
    record = error_rise(t, np.array([3.0, 2.0, 2.0, 1.0]))
    assert record.rise == 0.0 and record.step_rise == 0.0
    assert record.monotone and record.last_rise_t is None
    with pytest.raises(ShapeError, match="error_rise"):
        error_rise(t, np.ones((3, 2)))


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


# --- hold_stability: the notebooks' hold block in one call ------------------------------


@pytest.fixture(scope="module")
def one_point(repo_root):
    config = load_config(repo_root / "data" / "experiments" / "one_point.yaml")
    return config, build_point_system(config)


def test_hold_stability_gives_the_numbers_of_the_separate_calls(one_point):
    config, system = one_point
    scale, period = config.sampled.gain_scale, config.sampling_period
    hold = hold_stability(system, scale)
    K1 = system.controller.K1
    # what notebooks 01-03 computed cell by cell: the same calls, so bit for bit
    np.testing.assert_array_equal(hold.poles, damping_loop_poles(system.arm, system.q0, K1, period))
    np.testing.assert_array_equal(
        hold.scaled_poles, damping_loop_poles(system.arm, system.q0, scale * K1, period)
    )
    assert hold.max_stable_scale == max_stable_gain_scale(system.arm, system.q0, K1, period)
    assert hold.period == period and hold.scale == scale and hold.armature is None
    assert hold.max_modulus == np.abs(hold.poles).max() > 1 and not hold.stable
    assert hold.scaled_max_modulus == np.abs(hold.scaled_poles).max() < 1 and hold.scaled_stable
    assert hold.literal is None and hold.literal_stopped is None
    record = hold.record()
    assert record["max_stable_gain_scale"] == hold.max_stable_scale
    assert record["literal_max_pole_modulus"] == hold.max_modulus
    assert "literal_sampled_status" not in record
    text = str(hold)
    assert "unstable" in text and f"gains x {scale:g}" in text and "15 ms" in text


def test_hold_stability_flags_follow_the_boundary(one_point):
    _, system = one_point
    boundary = hold_stability(system, 1.0).max_stable_scale
    assert hold_stability(system, 0.99 * boundary).scaled_stable
    assert not hold_stability(system, 1.01 * boundary).scaled_stable
    # a shorter hold allows a larger scale: s_max = 2 / (period lambda_max)
    shorter = hold_stability(system, 1.0, period=system.sampling_period / 2)
    np.testing.assert_allclose(shorter.max_stable_scale, 2 * boundary, rtol=1e-12)


def test_hold_stability_runs_the_literal_gains_when_asked(one_point):
    config, system = one_point
    hold = hold_stability(system, config.sampled.gain_scale, literal_duration=0.1)
    reference = simulate(system, mode="sampled", duration=0.1)
    assert hold.literal.status == reference.status and hold.literal.status in STOP_STATUSES
    assert hold.literal_stopped is True
    np.testing.assert_array_equal(hold.literal.q, reference.q)
    assert hold.record()["literal_sampled_status"] == reference.status
    assert reference.status in str(hold)


def test_hold_stability_with_motor_inertias_equals_the_stand_in_arm(one_point):
    _, system = one_point
    arm = system.arm
    armature = np.array([0.5, 0.2, 0.1])

    class WithMotors:  # the stand-in notebook 04 defined
        n = arm.n

        def inertia(self, q):
            return arm.inertia(q) + np.diag(armature)

    period, K1 = system.sampling_period, system.controller.K1
    hold = hold_stability(system, 1e-4, armature=armature)
    assert hold.max_stable_scale == max_stable_gain_scale(WithMotors(), system.q0, K1, period)
    stand_in = damping_loop_poles(WithMotors(), system.q0, K1, period)
    np.testing.assert_array_equal(hold.poles, stand_in)
    np.testing.assert_array_equal(hold.armature, armature)
    # heavier joints: the loop tolerates larger gains
    assert hold.max_stable_scale > hold_stability(system, 1e-4).max_stable_scale
    assert "motor inertias" in str(hold)
    # armature=True asks the arm; the paper's arm has no motor model
    with pytest.raises(ShapeError, match="armature: PaperArm has no motor inertias"):
        hold_stability(system, 1e-4, armature=True)


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"scale": 0.0}, GainError, "scale: the gain scale must be positive"),
        ({"scale": float("nan")}, GainError, "scale:"),
        ({"scale": 1e-4, "period": 0.0}, SimulationInputError, "period: the hold"),
        ({"scale": 1e-4, "armature": [1.0, 2.0]}, ShapeError, "armature: expected 3"),
        ({"scale": 1e-4, "armature": [1.0, -2.0, 0.0]}, ShapeError, "non-negative"),
    ],
)
def test_hold_stability_refuses_bad_input(one_point, kwargs, error, match):
    _, system = one_point
    with pytest.raises(error, match=match):
        hold_stability(system, **kwargs)


def test_hold_stability_is_frozen(one_point):
    _, system = one_point
    hold = hold_stability(system, 1e-4)
    assert isinstance(hold, HoldStability)
    with pytest.raises(AttributeError):
        hold.scale = 2.0


def test_hold_stability_text_near_the_unit_circle():
    hold = HoldStability(
        period=0.015,
        scale=1e-4,
        poles=np.array([-2.5, 0.5]),
        scaled_poles=np.array([0.3, 0.99999]),
        max_stable_scale=2e-4,
    )
    text = str(hold)
    # three digits would print 1 beside "stable"
    assert "(largest |z| 1 - 1e-05, stable)" in text
    assert "(largest |z| 2.5, unstable)" in text and "0.0002" in text
    complex_poles = dataclasses.replace(hold, poles=np.array([0.5 + 0.5j, 0.5 - 0.5j]))
    assert "0.5+0.5j" in str(complex_poles)


def test_converged_means_below_tolerance_over_the_final_window():
    """A run whose error dips below 1 px only at its last sample is not converged."""
    import dataclasses

    from vslib.checks import CONVERGED_WINDOW_S, summarize
    from vslib.experiments import build_point_system
    from vslib.simulate import simulate

    system = build_point_system("data/experiments/one_point.yaml")
    result = simulate(system, mode="continuous", duration=0.6)
    assert result.status == "completed"
    # the true error of this short run is far above 1 px: put the last point on the goal
    y = result.y.copy()
    y[-1] = result.yd
    dipped = dataclasses.replace(result, y=y)
    assert dipped.image_error[-1, 0] == 0.0
    assert summarize(system, dipped)["status"] == "not_converged"
    # on the goal over the whole final window: converged
    window = result.t >= result.t[-1] - CONVERGED_WINDOW_S
    y[window] = result.yd
    settled = dataclasses.replace(result, y=y)
    assert summarize(system, settled)["status"] == "converged"


# -- the quality of an estimated camera model: held-out poses, identifiable subspace --------
@pytest.mark.parametrize("name", ["one_point", "line"])
def test_reprojection_errors_vanish_at_the_truth_and_not_at_the_initial_estimate(name):
    system = build_system(load_config(REPO_ROOT / "data" / "experiments" / f"{name}.yaml"))
    poses = vslib.checks.held_out_poses(system, count=40, seed=3)
    assert poses.shape == (40, system.arm.n)
    at_truth = vslib.checks.reprojection_errors(system, system.theta, poses)
    at_start = vslib.checks.reprojection_errors(system, system.theta_hat0, poses)
    assert np.max(at_truth) < 1e-9
    assert np.median(at_start) > 50.0
    # the same held-out poses for the same seed, others for another
    assert np.array_equal(poses, vslib.checks.held_out_poses(system, count=40, seed=3))
    assert not np.allclose(poses, vslib.checks.held_out_poses(system, count=40, seed=4))


def test_reprojection_error_is_inf_where_the_model_puts_the_point_behind_the_camera():
    system = build_system(load_config(REPO_ROOT / "data" / "experiments" / "one_point.yaml"))
    poses = vslib.checks.held_out_poses(system, count=5)
    errors = vslib.checks.reprojection_errors(system, -system.theta, poses)
    assert np.all(np.isinf(errors))


@pytest.mark.parametrize(("name", "rank"), [("one_point", 32), ("line", 44)])
def test_identifiable_subspace_has_the_generic_rank_and_ignores_unseen_directions(name, rank):
    system = build_system(load_config(REPO_ROOT / "data" / "experiments" / f"{name}.yaml"))
    subspace = vslib.checks.identifiable_subspace(system)
    assert subspace.rank == rank
    assert subspace.relative_error(system.theta, system.theta) == 0.0
    # the frames of the subspace (the same seed), their stacked regressor in theta's units
    frame_q, frame_y = vslib.checks.random_frames(
        system, system.feature.n_params, np.random.default_rng(0), spread=0.5
    )
    pairs = zip(frame_q, frame_y, strict=True)
    W = np.vstack([system.feature.estimation_terms(q, np.atleast_2d(y))[0] for q, y in pairs])
    _, values, vt = np.linalg.svd(W)
    size = 0.1 * np.linalg.norm(system.theta)
    # a change that no frame sees (W delta = 0) leaves the identifiable error at 0 ...
    unseen = vt[-1]
    assert np.linalg.norm(W @ unseen) < 1e-9 * values[0]
    assert subspace.relative_error(system.theta, system.theta + size * unseen) < 1e-9
    # ... and one that the frames see does not
    seen = vt[0]
    assert subspace.relative_error(system.theta, system.theta + size * seen) > 1e-3
    assert subspace.relative_error(system.theta, system.theta_hat0) > 0.1


# -- the stacked forms against one sample at a time ---------------------------------------
EXPERIMENTS_DIR = Path(__file__).resolve().parents[1] / "data" / "experiments"


@pytest.mark.parametrize("experiment", ["one_point", "three_points", "six_dof"])
def test_ranks_along_are_the_ranks_of_each_sample(experiment):
    system = build_point_system(EXPERIMENTS_DIR / f"{experiment}.yaml")
    result = simulate(system, mode="continuous", duration=0.3)
    ours = vslib.checks.ranks_along(system, result)
    reference = ranks_per_sample(system, result)
    np.testing.assert_array_equal(ours[0], reference[0])
    np.testing.assert_array_equal(ours[1], reference[1])
    assert ours[0].min() == 2 and ours[1].min() == 3


@pytest.mark.parametrize("experiment, count", [("one_point", 40), ("six_dof", 30), ("line", 30)])
def test_random_frames_keep_the_configurations_drawn_one_at_a_time(experiment, count):
    system = build_system(EXPERIMENTS_DIR / f"{experiment}.yaml")
    ours, reference = np.random.default_rng(5), np.random.default_rng(5)
    frame_q, frame_y = vslib.checks.random_frames(system, count, ours)
    kept_q, kept_y = random_frames_one_at_a_time(system, count, reference)
    np.testing.assert_array_equal(frame_q, kept_q)
    np.testing.assert_array_equal(frame_y, kept_y)
    assert ours.random() == reference.random()  # the generator is left where the loop leaves it


@pytest.mark.parametrize("experiment", ["three_points", "line"])
def test_image_clearance_batch_is_the_clearance_of_each_row(experiment):
    system = build_system(EXPERIMENTS_DIR / f"{experiment}.yaml")
    Q = system.q0 + np.random.default_rng(2).uniform(-0.08, 0.08, size=(40, system.arm.n))
    images, _ = system.measure_batch(Q)
    clearance = system.image_clearance_batch(images)
    assert clearance.shape == (40,) and (clearance < 0).any() and (clearance >= 0).any()
    np.testing.assert_array_equal(clearance, [system.image_clearance(image) for image in images])


# -- the intervals of success rates ------------------------------------------------------
@pytest.mark.parametrize("confidence", [0.95, 0.9])
def test_wilson_interval_is_scipy_s(confidence):
    """Against scipy.stats' Wilson interval, including the ends 0 and n."""
    import scipy.stats

    cases = [(0, 1), (0, 10), (3, 24), (5, 10), (24, 24), (117, 143), (1, 1000)]
    low, high = vslib.checks.wilson_interval(*np.array(cases).T, confidence=confidence)
    for (hits, count), lo, hi in zip(cases, low, high, strict=True):
        reference = scipy.stats.binomtest(hits, count).proportion_ci(confidence, method="wilson")
        assert lo == pytest.approx(reference.low, abs=1e-12)
        assert hi == pytest.approx(reference.high, abs=1e-12)
    assert low[0] == 0.0 and high[4] == 1.0  # exactly, at no success and at all of them


def test_wilson_interval_of_an_empty_bin_is_nan_and_the_level_is_checked():
    low, high = vslib.checks.wilson_interval([0, 2], [0, 4])
    assert np.isnan(low[0]) and np.isnan(high[0]) and 0.0 < low[1] < 0.5 < high[1] < 1.0
    for confidence in (0.0, 1.0, 1.5):
        with pytest.raises(ValueError, match="confidence"):
            vslib.checks.wilson_interval(1, 2, confidence=confidence)
    for hits in (-1, 3):
        with pytest.raises(ValueError, match="hits"):
            vslib.checks.wilson_interval(hits, 2)


def test_final_window_median_takes_the_worst_feature_over_the_last_seconds():
    t = np.arange(0.0, 8.0001, 0.015)
    rng = np.random.default_rng(2)
    error = np.column_stack([rng.uniform(0, 1, t.size), rng.uniform(0, 3, t.size)])
    error[t < 6.0] = 100.0  # before the window: must not count
    last = t >= t[-1] - 2.0 - 1e-12
    expected = np.median(np.max(error[last], axis=1))
    assert final_window_median(t, error, 2.0) == expected
    assert final_window_median(t, error[:, 0], 2.0) == np.median(error[last, 0])
    assert final_window_median(t[:10], error[:10], 2.0) == 100.0  # shorter: all of it


def test_a_gain_scale_is_a_positive_number():
    """build_system(config, gain_scale="0.1") raised "'>' not supported"."""
    from vslib.errors import GainError

    path = REPO_ROOT / "data" / "experiments" / "one_point.yaml"
    assert build_system(path, gain_scale=1).controller is not None
    with pytest.raises(GainError, match="gain scale: expected a positive number, got bool"):
        build_system(path, gain_scale=True)  # True == 1.0: it ran unscaled
    for value, words in (
        ("0.1", "expected a positive number, got str"),
        (0.0, "positive"),
        (float("nan"), "finite"),
    ):
        with pytest.raises(GainError, match=f"gain scale: .*{words}"):
            build_system(path, gain_scale=value)
    system = build_system(path)
    with pytest.raises(GainError, match="gain scale: must be positive"):
        system.with_visual_gains(-2.0)
    assert build_system(path, gain_scale=2).controller.K1 == pytest.approx(2 * system.controller.K1)


def test_a_run_is_summarized_with_the_system_that_made_it():
    """A run of one experiment passed with another's system (or a configuration, or the
    wrong kind of system) raised from numpy's reshape or from pydantic; a tolerance that
    is no positive number gave time_to_1px_s 0 beside a final error of 100 px."""
    experiments = Path(__file__).resolve().parents[1] / "data" / "experiments"
    one, three, line = (
        build_system(experiments / f"{n}.yaml") for n in ("one_point", "three_points", "line")
    )
    run_one, run_line = simulate(one, duration=0.05), simulate(line, duration=0.05)
    with pytest.raises(
        ShapeError,
        match=r"result: theta_hat has shape \(\d+, 38\), but this system \(three_points\) has 92",
    ):
        vslib.checks.summarize(three, run_one)
    with pytest.raises(ShapeError, match="this system .one_point. has 38 parameters"):
        vslib.checks.summarize(one, run_line)
    with pytest.raises(
        SimulationInputError, match="ranks_along: is for points.*use line_ranks_along"
    ):
        vslib.checks.ranks_along(line, run_line)
    with pytest.raises(
        SimulationInputError, match="line_ranks_along: is for a line.*use ranks_along"
    ):
        vslib.checks.line_ranks_along(one, run_one)
    config = load_config(experiments / "one_point.yaml")
    with pytest.raises(SimulationInputError, match="summarize: system: expected a servo system"):
        vslib.checks.summarize(config, run_one)
    with pytest.raises(SimulationInputError, match="this is a configuration; build its system"):
        simulate(config, duration=0.05)
    with pytest.raises(SimulationInputError, match="pybullet plant is vslib.simulate_pybullet"):
        simulate(one, mode="pybullet", duration=0.05)
    from vslib.animations import predicted_features
    from vslib.lyapunov import lyapunov_along, lyapunov_terms

    for function in (lyapunov_terms, lyapunov_along, predicted_features):
        with pytest.raises(ShapeError, match="result: theta_hat has shape"):
            function(line, run_one)
    for bad, words in (
        (float("nan"), "positive and finite"),
        (0.0, "positive"),
        ("1", "a number of pixels"),
    ):
        for summary in (vslib.checks.summarize, vslib.checks.summarize_line):
            system, run = (one, run_one) if summary is vslib.checks.summarize else (line, run_line)
            with pytest.raises(SimulationInputError, match=f"tolerance_px: .*{words}"):
                summary(system, run, tolerance_px=bad)
    assert vslib.checks.summarize(one, run_one, tolerance_px=2)["status"] == "not_converged"
