"""The batched models (``*_batch``: over the ``T`` samples of a run) against their
per-sample counterparts, and the batched post-processing of `vslib.simulate` against a
per-sample reference (``benchmarks/per_sample_reference.py``, the loops the library ran
before), for the paper's arm, the PUMA 560 (pybullet, whose dynamics have no batched
path), one and three points and the line.

Equal to round-off: ``rtol`` 1e-12 of each array's largest entry (the Lyapunov rate
(52) is a sum of terms that cancel, so it is compared at that scale too).
"""

import sys
from pathlib import Path

import numpy as np
import pytest

from vslib.config import load_config
from vslib.estimation import AdaptiveLaw, FrameSet, MotionThresholdPolicy
from vslib.experiments import build_line_system, build_point_system, build_system
from vslib.lines import LineFeature, lift_line_pose, lift_line_pose_batch
from vslib.lyapunov import FrameTerms, controller_gravity, lyapunov_along, sample_terms
from vslib.points import PointFeature, lift_pose, lift_pose_batch
from vslib.robots import (
    DHArm,
    PaperArm,
    inverse_pose_columns,
    inverse_pose_derivatives,
    inverse_pose_derivatives_batch,
    kinematics_batch,
    over_samples,
)
from vslib.simulate import simulate

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from per_sample_reference import post_process_result  # noqa: E402

RTOL = 1e-12
DATA = Path(__file__).resolve().parents[1] / "data" / "experiments"


def assert_close(batched, reference, rtol=RTOL):
    """Equal to ``rtol`` of the largest entry of ``reference`` (entries near zero included)."""
    batched, reference = np.asarray(batched), np.asarray(reference)
    assert batched.shape == reference.shape
    scale = np.abs(reference).max() if reference.size else 0.0
    np.testing.assert_allclose(batched, reference, rtol=rtol, atol=rtol * scale)


def assert_rows(batched, function, *arrays, rtol=RTOL):
    """``batched`` (an array or a tuple of arrays) equals ``function`` row by row."""
    rows = [function(*row) for row in zip(*arrays, strict=True)]
    if isinstance(batched, tuple):
        for k, part in enumerate(batched):
            assert_close(part, np.array([np.reshape(r[k], np.shape(part)[1:]) for r in rows]), rtol)
    else:
        assert_close(batched, np.array(rows), rtol)


@pytest.fixture(scope="module")
def paper_arm():
    return PaperArm()


@pytest.fixture(scope="module")
def puma():
    pytest.importorskip("pybullet")
    from vslib.robots import Puma560

    arm = Puma560()
    yield arm
    arm.close()


@pytest.fixture(scope="module")
def point_system():
    return build_point_system(DATA / "one_point.yaml")


@pytest.fixture(scope="module")
def three_point_system():
    return build_point_system(DATA / "three_points.yaml")


@pytest.fixture(scope="module")
def line_system():
    return build_line_system(DATA / "line.yaml")


def joint_states(rng, n, count=25, speed=1.0):
    """Random joints over the whole circle and velocities with |qd| ~ ``speed``."""
    return rng.uniform(-np.pi, np.pi, size=(count, n)), rng.normal(scale=speed, size=(count, n))


# -- arms -------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["paper_arm", "generic", "puma"])
def test_kinematics_and_inverse_pose_batch(request, rng, name):
    if name == "generic":
        reference = PaperArm()
        arm = DHArm(reference.d, reference.a, reference.alpha)
    else:
        arm = request.getfixturevalue(name)
    Q, _ = joint_states(rng, arm.n)
    assert_rows(arm.kinematics_batch(Q), arm.kinematics, Q)
    assert_rows(kinematics_batch(arm, Q), arm.kinematics, Q)
    assert_rows(
        inverse_pose_derivatives_batch(arm, Q), lambda q: inverse_pose_derivatives(arm, q), Q
    )


def test_paper_arm_closed_form_inverse_pose_equals_the_generic_route(paper_arm, rng):
    generic = DHArm(paper_arm.d, paper_arm.a, paper_arm.alpha)
    Q, _ = joint_states(rng, 3, count=50)
    for q in Q:
        closed = paper_arm.inverse_pose_columns(q)
        for part, expected in zip(closed, inverse_pose_columns(generic, q), strict=True):
            assert_close(part, expected)


def test_paper_arm_dynamics_batch(paper_arm, rng):
    Q, Qd = joint_states(rng, 3)
    tau = rng.normal(scale=2.0, size=Q.shape)
    assert_rows(paper_arm.dynamics_batch(Q, Qd), paper_arm.dynamics, Q, Qd)
    assert_rows(paper_arm.inertia_batch(Q), paper_arm.inertia, Q)
    assert_rows(paper_arm.inertia_derivatives_batch(Q), paper_arm.inertia_derivatives, Q)
    assert_rows(paper_arm.gravity_batch(Q), paper_arm.gravity, Q)
    assert_rows(
        paper_arm.forward_dynamics_batch(Q, Qd, tau), paper_arm.forward_dynamics, Q, Qd, tau
    )


def test_batch_methods_refuse_wrong_shapes(paper_arm):
    with pytest.raises(ValueError, match="^Q:"):
        paper_arm.kinematics_batch(np.zeros(3))
    with pytest.raises(ValueError, match="^Qd:"):
        paper_arm.dynamics_batch(np.zeros((2, 3)), np.zeros((2, 4)))


def test_arm_without_batch_falls_back_to_a_loop(paper_arm, rng):
    class PerSampleArm:  # the Arm protocol only: no *_batch method
        n = 3
        kinematics = staticmethod(paper_arm.kinematics)

    Q, _ = joint_states(rng, 3)
    assert_rows(kinematics_batch(PerSampleArm(), Q), paper_arm.kinematics, Q)
    assert_rows(
        inverse_pose_derivatives_batch(PerSampleArm(), Q),
        lambda q: inverse_pose_derivatives(paper_arm, q),
        Q,
    )
    stacked = over_samples(lambda a, b: (a + b, a * b), Q, Q)
    assert isinstance(stacked, tuple) and stacked[0].shape == Q.shape


# -- features ---------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["paper_arm", "puma"])
def test_lifts_batch(request, rng, name):
    arm = request.getfixturevalue(name)
    Q, _ = joint_states(rng, arm.n)
    assert_rows(lift_pose_batch(arm, Q), lambda q: lift_pose(arm, q), Q)
    assert_rows(lift_line_pose_batch(arm, Q), lambda q: lift_line_pose(arm, q), Q)


def point_features(arm):
    return [
        PointFeature(arm, 1, fixed_sign=1.0),
        PointFeature(arm, 1, fixed_sign=-1.0),
        PointFeature(arm, 3, fixed_sign=1.0),
        PointFeature(arm, 3, fixed_sign=-1.0, shared=False),
    ]


def feature_inputs(feature, rng, count=25):
    """Random joints, velocities, measurements, goal, estimates and gain for ``feature``."""
    Q, Qd = joint_states(rng, feature.n, count)
    theta_hat = rng.normal(scale=1e3, size=(count, feature.n_params))
    if isinstance(feature, LineFeature):
        normals = rng.normal(size=(count, 1, 3))
        normals /= np.linalg.norm(normals, axis=2, keepdims=True)
        goal = np.array([[0.6, 0.0, 0.8]])
        gain = np.diag([1e-3, 2e-3, 3e-3]) + 1e-4
    else:
        normals = rng.uniform(0.0, 640.0, size=(count, feature.n_points, 2))
        goal = rng.uniform(0.0, 640.0, size=(feature.n_points, 2))
        gain = np.array([[1e-5, 2e-6], [2e-6, 2e-5]])
    return Q, Qd, normals, goal, theta_hat, gain


@pytest.mark.parametrize("arm_name", ["paper_arm", "puma"])
@pytest.mark.parametrize(
    "kind", ["one", "one_negative", "three", "three_unshared", "paper", "minimal"]
)
def test_feature_terms_batch(request, rng, arm_name, kind):
    arm = request.getfixturevalue(arm_name)
    if kind in ("paper", "minimal"):
        feature = LineFeature(arm, kind, check_fixed=False)
    else:
        feature = point_features(arm)[
            ["one", "one_negative", "three", "three_unshared"].index(kind)
        ]
    Q, Qd, measured, goal, theta_hat, gain = feature_inputs(feature, rng)
    assert_rows(
        feature.control_terms_batch(Q, Qd, measured, goal, theta_hat, gain),
        lambda q, qd, y, th: feature.control_terms(q, qd, y, goal, th, gain),
        Q,
        Qd,
        measured,
        theta_hat,
    )
    theta = theta_hat[0]
    assert_rows(
        feature.closed_loop_terms_batch(Q, measured, theta),
        lambda q, y: feature.closed_loop_terms(q, y, theta),
        Q,
        measured,
    )


@pytest.mark.parametrize("name", ["point_system", "three_point_system", "line_system"])
def test_measure_batch(request, rng, name):
    system = request.getfixturevalue(name)
    Q = system.q0 + rng.uniform(-0.1, 0.1, size=(25, system.arm.n))
    assert_rows(system.measure_batch(Q), system.measure, Q)


# -- estimation -------------------------------------------------------------------------
@pytest.mark.parametrize("fixed_sign", [1.0, -1.0])
def test_frame_terms_batch_at_every_instant(point_system, rng, fixed_sign):
    """Frames added and removed: the batch groups the samples by their set of frames, at
    the exact instants a frame is added and removed too."""
    system = point_system
    feature = PointFeature(system.arm, 1, fixed_sign=fixed_sign)
    frames = FrameSet(feature, system.controller.K3, capacity=3)
    for j in range(5):
        if frames.full:
            frames.remove_oldest(0.1 * j)
        q = system.q0 + rng.uniform(-0.05, 0.05, size=3)
        frames.add(0.1 * j, q, system.measure(q)[0])
    terms = FrameTerms(feature, frames.K3, *frames.log_arrays())
    t = np.concatenate([np.linspace(-0.05, 0.6, 40), 0.1 * np.arange(6)])
    theta_hat = rng.normal(scale=1e3, size=(t.size, feature.n_params))
    history, energy = terms.batch(t, theta_hat)
    assert len(np.unique(terms.active(t), axis=0)) >= 4
    assert_close(
        history, np.array([terms.history_term(*a) for a in zip(t, theta_hat, strict=True)])
    )
    assert_close(energy, np.array([terms.energy(*a) for a in zip(t, theta_hat, strict=True)]))


def test_frame_terms_batch_without_frames(point_system):
    terms = FrameTerms(point_system.feature, point_system.controller.K3, [], [], [], [])
    history, energy = terms.batch(np.zeros(3), np.ones((3, 38)))
    assert np.all(history == 0.0) and np.all(energy == 0.0)


@pytest.mark.parametrize("diagonal", [True, False])
def test_apply_inverse_batch(rng, diagonal):
    gamma = np.diag(rng.uniform(1.0, 5.0, size=6))
    if not diagonal:
        factor = rng.normal(size=(6, 6))
        gamma = gamma + factor @ factor.T
    law = AdaptiveLaw(gamma, 6)
    vectors = rng.normal(size=(10, 6))
    assert_rows(law.apply_inverse_batch(vectors), law.apply_inverse, vectors)


# -- whole runs against the per-sample reference ---------------------------------------
LOGGED = ("y", "tau", "depth", "depth_hat", "V", "Vdot", "Vdot_predicted")


def assert_run_matches_reference(system, result):
    assert result.t.size > 5
    reference = post_process_result(system, result)
    for name in LOGGED:
        assert_close(getattr(result, name), reference[name])


@pytest.mark.parametrize(
    ("config", "mode", "duration"),
    [
        ("one_point", "continuous", 5.0),  # experiment A, the literal gains
        ("one_point", "sampled", 8.0),  # experiment A, gains x 5e-4
        ("three_points", "continuous", 1.0),
        ("three_points", "sampled", 2.0),
        ("line", "continuous", 0.5),
        ("line", "sampled", 2.0),
    ],
)
def test_simulate_matches_per_sample_reference(config, mode, duration):
    loaded = load_config(DATA / f"{config}.yaml")
    system = build_system(loaded)
    if mode == "sampled":
        system = system.with_gains(loaded.sampled.gain_scale)
    result = simulate(system, mode=mode, duration=duration)
    assert result.status == "completed"
    assert_run_matches_reference(system, result)


def test_run_with_frames_replaced_matches_reference(point_system):
    system = point_system.with_policy(MotionThresholdPolicy(3, 0.002, "replace_oldest"))
    result = simulate(system, mode="continuous", duration=0.5)
    assert np.sum(np.isfinite(result.frame_t_removed)) >= 2  # frames were replaced
    assert_run_matches_reference(system, result)


def test_puma_run_matches_reference(puma):
    """Six joints, four points; the pybullet dynamics are evaluated sample by sample."""
    loaded = load_config(DATA / "six_dof.yaml")
    system = build_system(loaded).with_gains(loaded.sampled.gain_scale)
    assert not hasattr(system.arm, "forward_dynamics_batch")
    result = simulate(system, mode="sampled", duration=0.3)
    assert result.status == "completed"
    assert_run_matches_reference(system, result)


def test_models_without_batch_methods_give_the_same_terms(three_point_system, rng):
    """A feature and a system with only the per-sample protocol: the loop fallback."""
    system = three_point_system

    class PerSample:
        def __init__(self, wrapped):
            self._wrapped = wrapped

        def __getattr__(self, name):
            if name.endswith("_batch"):
                raise AttributeError(name)
            return getattr(self._wrapped, name)

    Q = system.q0 + rng.uniform(-0.05, 0.05, size=(20, 3))
    Qd = rng.normal(size=Q.shape)
    theta_hat = system.theta * (1.0 + 0.1 * rng.normal(size=(20, system.theta.size)))
    batched = sample_terms(system, Q, Qd, theta_hat)

    class Proxy(PerSample):
        feature = PerSample(system.feature)

    proxy = Proxy(system)
    looped = sample_terms(proxy, Q, Qd, theta_hat)
    for name in batched.__dataclass_fields__:
        assert_close(getattr(batched, name), getattr(looped, name))


def test_custom_gravity_is_evaluated_sample_by_sample(point_system, rng):
    Q = point_system.q0 + rng.uniform(-0.1, 0.1, size=(10, 3))
    ctrl = point_system.controller
    assert_rows(controller_gravity(ctrl, point_system.arm, Q), ctrl.gravity, Q)

    class Custom:
        gravity = staticmethod(lambda q: 2.0 * point_system.arm.gravity(q))

    assert_rows(controller_gravity(Custom(), point_system.arm, Q), Custom.gravity, Q)


def test_lyapunov_along_recomputes_the_terms(point_system):
    result = simulate(point_system, mode="continuous", duration=0.3)
    V, Vdot, predicted = lyapunov_along(point_system, result)
    assert_close(V, result.V)
    assert_close(Vdot, result.Vdot)
    assert_close(predicted, result.Vdot_predicted)


def test_terms_follow_a_sign_taken_from_the_projection_matrix(point_system, rng):
    """``fixed_sign=None`` takes sign(pz) from the first ``M``: the cached copy the control
    step appends to ``theta_hat`` must follow it."""
    feature = PointFeature(point_system.arm)
    M = -point_system.camera.M  # the same projection with pz < 0
    feature.true_parameters(M, point_system.points)
    assert feature.fixed_sign == -1.0
    Q, Qd, images, goal, theta_hat, gain = feature_inputs(feature, rng, count=5)
    for q, qd, y, th in zip(Q, Qd, images, theta_hat, strict=True):
        _, _, depth_hat = feature.control_terms(q, qd, y, goal, th, gain)
        assert_close(depth_hat, np.atleast_1d(feature.depth(q, th)))
    _, _, depth_hat = feature.control_terms_batch(Q, Qd, images, goal, theta_hat, gain)
    assert_close(
        depth_hat[:, 0], [feature.depth(q, th) for q, th in zip(Q, theta_hat, strict=True)]
    )
