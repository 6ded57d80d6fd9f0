"""Tests of the builders' options that notebooks used to do by hand: independent per-point
parameters (``build_point_system(shared=False)``, notebook 02) and the PUMA's motor
inertias in the hold analysis (``hold_stability(armature=True)``, notebook 04); and
`build_system`'s pass-through of the options."""

from dataclasses import replace

import numpy as np
import pytest

import vslib.checks
import vslib.linalg
from vslib.camera import intrinsic_matrix
from vslib.checks import damping_loop_poles, hold_stability, max_stable_gain_scale
from vslib.config import load_config
from vslib.control import PointController
from vslib.errors import ConfigError
from vslib.experiments import build_point_system, build_system, estimated_intrinsics
from vslib.points import PointFeature
from vslib.simulate import SimulationResult, simulate


@pytest.fixture(scope="module")
def three_points(repo_root):
    return load_config(repo_root / "data" / "experiments" / "three_points.yaml")


def hand_built_independent(cfg, sys_main, scale):
    """Notebook 02's cell b7ae2521 before the builder option, verbatim but for names."""
    system = build_point_system(cfg)
    independent = PointFeature(
        system.arm, n_points=3, fixed_sign=system.feature.fixed_sign, shared=False
    )
    estimate = cfg.camera.initial_estimate
    intrinsics = estimate.intrinsics
    K_hat = intrinsic_matrix(intrinsics.au, intrinsics.av, intrinsics.u0, intrinsics.v0)
    gains = cfg.gains
    return replace(
        sys_main,
        controller=PointController(
            independent, system.yd, gains.K1, gains.B, gains.K3, gains.Gamma
        ).with_gains(scale),
        theta=independent.true_parameters(system.camera.M, system.points),
        theta_hat0=independent.initial_estimate(
            K_hat, estimate.T_ce, cfg.features.points.initial_estimate
        ),
    )


def test_independent_parameters_from_the_builder_equal_the_hand_built_system(three_points):
    scale = three_points.sampled.gain_scale
    sys_main = build_point_system(three_points).with_gains(scale)
    by_hand = hand_built_independent(three_points, sys_main, scale)
    built = build_point_system(three_points, shared=False).with_gains(scale)

    assert not built.feature.shared and built.feature.n_params == 3 * 38
    assert built.feature.fixed_sign == by_hand.feature.fixed_sign
    np.testing.assert_array_equal(built.theta_hat0, by_hand.theta_hat0)
    np.testing.assert_array_equal(built.theta, by_hand.theta)
    assert built.controller.law.Gamma.shape == (114, 114)
    for name in ("K1", "B", "K3"):
        np.testing.assert_array_equal(
            getattr(built.controller, name), getattr(by_hand.controller, name)
        )
    np.testing.assert_array_equal(built.controller.law.Gamma, by_hand.controller.law.Gamma)
    np.testing.assert_array_equal(built.yd, by_hand.yd)

    run_built = simulate(built, mode="sampled", duration=0.2)
    run_by_hand = simulate(by_hand, mode="sampled", duration=0.2)
    assert run_built.status == run_by_hand.status == "completed"
    assert run_built.t.size > 10
    for name in SimulationResult.ARRAYS:
        np.testing.assert_array_equal(getattr(run_built, name), getattr(run_by_hand, name), name)
    # and the option changes something: the shared system is another loop
    shared_run = simulate(sys_main, mode="sampled", duration=0.2)
    assert shared_run.theta_hat.shape[1] == 92
    assert not np.array_equal(shared_run.q, run_built.q)


def test_build_system_passes_shared_through(three_points):
    built = build_system(three_points, shared=False)
    assert built.feature.n_params == 114
    assert build_system(three_points).feature.n_params == 92


def test_shared_false_needs_a_scalar_gamma(three_points):
    vector = three_points.replace(**{"gains.Gamma": [1.0e4] * 92})
    assert build_point_system(vector).controller.law.Gamma.shape == (92, 92)
    with pytest.raises(ConfigError, match=r"gains\.Gamma.*shared=False: use a scalar Gamma"):
        build_point_system(vector, shared=False)


def test_shared_false_is_the_shared_model_for_one_point(repo_root):
    config = load_config(repo_root / "data" / "experiments" / "one_point.yaml")
    independent = build_point_system(config, shared=False)
    shared = build_point_system(config)
    assert independent.feature.shared and independent.feature.n_params == 38
    np.testing.assert_array_equal(independent.theta_hat0, shared.theta_hat0)


def test_build_system_names_an_option_of_the_other_kind(repo_root):
    line = load_config(repo_root / "data" / "experiments" / "line.yaml")
    with pytest.raises(TypeError, match="shared: not an option of build_line_system"):
        build_system(line, shared=False)
    points = load_config(repo_root / "data" / "experiments" / "one_point.yaml")
    with pytest.raises(TypeError, match="parameterization: not an option of build_point"):
        build_system(points, parameterization="minimal")


def test_puma_motor_inertias_in_the_hold_analysis_equal_the_stand_in(repo_root):
    """Notebook 04's stand-in arm (link inertia plus the motors' Jm G^2) against
    ``hold_stability(armature=True)``."""
    pytest.importorskip("pybullet")
    config = load_config(repo_root / "data" / "experiments" / "six_dof.yaml")
    system = build_point_system(config)
    arm = system.arm

    class WithMotors:
        n = arm.n

        def inertia(self, q):
            return arm.inertia(q) + np.diag(arm.armature_inertia())

    period, K1 = config.sampling_period, system.controller.K1
    motors = hold_stability(system, config.sampled.gain_scale, armature=True)
    links = hold_stability(system, config.sampled.gain_scale)
    np.testing.assert_array_equal(motors.armature, arm.armature_inertia())
    np.testing.assert_array_equal(
        WithMotors().inertia(system.q0), arm.inertia(system.q0) + np.diag(motors.armature)
    )
    assert motors.max_stable_scale == max_stable_gain_scale(WithMotors(), system.q0, K1, period)
    np.testing.assert_array_equal(
        motors.poles, damping_loop_poles(WithMotors(), system.q0, K1, period)
    )
    assert links.max_stable_scale == max_stable_gain_scale(arm, system.q0, K1, period)
    # the motors make the joints far heavier: a much larger stable scale
    assert motors.max_stable_scale > 10 * links.max_stable_scale
    assert config.sampled.gain_scale < links.max_stable_scale < 1.0


def test_estimated_intrinsics_is_the_hand_written_K_hat(repo_root):
    """Notebooks 02 and 03 built ``K_hat`` by hand from ``camera.initial_estimate``."""
    config = load_config(repo_root / "data" / "experiments" / "line.yaml")
    estimate = config.camera.initial_estimate
    by_hand = intrinsic_matrix(
        **{k: getattr(estimate.intrinsics, k) for k in ("au", "av", "u0", "v0")}
    )
    np.testing.assert_array_equal(estimated_intrinsics(estimate), by_hand)
    skewed = config.replace(**{"camera.initial_estimate.intrinsics.skew": 3.0})
    assert estimated_intrinsics(skewed.camera.initial_estimate)[0, 1] == 3.0


def test_rank_tolerance_is_public_where_the_notebooks_read_it():
    assert "RANK_RTOL" in vslib.checks.__all__
    assert vslib.checks.RANK_RTOL is vslib.linalg.RANK_RTOL
