"""Identifiability beyond the paper (notebook 08): the information frame policy, the
least-squares law, the problem-built Gamma, the null-space excitation, pixel noise and
the rank certificate."""

import math

import numpy as np
import pytest

from vslib.checks import (
    held_out_poses,
    identifiability_rank,
    identifiable_subspace,
    lyapunov_checks,
)
from vslib.config import load_config
from vslib.errors import ConfigError, SimulationInputError
from vslib.estimation import (
    AdaptiveLaw,
    FrameSet,
    InformationPolicy,
    LeastSquaresLaw,
    frame_information,
    make_policy,
    problem_gamma,
)
from vslib.excitation import NullSpaceExcitation, null_direction
from vslib.experiments import build_point_system, build_system
from vslib.identification import (
    assess_run,
    distance_to_trajectory,
    generic_regressor,
    identifiable_error_along,
    rank_certificate,
    replay_policy,
    reprojection_along,
    stacked_regressor,
    stored_frames,
)
from vslib.simulate import simulate

ONE_POINT = "data/experiments/one_point.yaml"
EXCITATION = {"amplitude": 1.0, "frequency": 1.0, "fade_out": 1.0}
LEAST_SQUARES = {"kind": "least_squares", "scaling": "column_norms", "rate": 10.0}


@pytest.fixture(scope="module")
def config():
    return load_config(ONE_POINT)


@pytest.fixture(scope="module")
def system(config):
    return build_point_system(config)


@pytest.fixture(scope="module")
def subspace(system):
    return identifiable_subspace(system)


def frames_along(system, count, rng, spread=0.2):
    q = system.q0 + rng.uniform(-spread, spread, size=(count, system.arm.n))
    return q, [system.measure(x)[0] for x in q]


# -- the information policy ------------------------------------------------------------
def test_frame_information_ranks_then_log_det():
    rng = np.random.default_rng(1)
    full = rng.normal(size=(6, 4))
    deficient = full.copy()
    deficient[:, 3] = deficient[:, 0]
    rank, log_det = frame_information(full)
    assert rank == 4
    assert log_det == pytest.approx(np.linalg.slogdet(full.T @ full)[1], rel=1e-10)
    assert frame_information(deficient)[0] == 3
    assert frame_information(np.zeros((0, 4))) == (0, -math.inf)


def test_information_swap_never_lowers_the_criterion(system, subspace):
    """Every accepted offer raises (rank, log det) of the stored set; a refused one would
    have lowered it for every possible swap."""
    rng = np.random.default_rng(3)
    policy = InformationPolicy(6, 1e-9, subspace)
    frames = FrameSet(system.feature, system.controller.K3, 6)
    qs, ys = frames_along(system, 40, rng)

    def score(stack):
        return frame_information((stack / subspace.scale) @ subspace.basis)

    accepted = refused = 0
    for t, (q, y) in enumerate(zip(qs, ys, strict=True)):
        before = score(frames.stacked_regressor()) if frames.full else None
        was_full = frames.full
        stored = policy.update(float(t), q, y, frames)
        if not was_full:
            assert stored
            continue
        after = score(frames.stacked_regressor())
        if stored:
            accepted += 1
            assert after[0] > before[0] or (after[0] == before[0] and after[1] > before[1])
        else:
            refused += 1
            W_new, _ = frames.frame_terms(q, y)
            blocks = [r["W"] for r in frames._records]
            for j in range(len(blocks)):
                swapped = np.vstack(blocks[:j] + blocks[j + 1 :] + [W_new])
                trial = score(swapped)
                assert trial[0] < after[0] or (trial[0] == after[0] and trial[1] <= after[1] + 1e-6)
    assert accepted > 0 and refused > 0
    assert len(frames) == 6


def test_information_policy_keeps_at_least_the_rank_of_the_first_k(system, subspace):
    rng = np.random.default_rng(5)
    qs, ys = frames_along(system, 30, rng)
    first = FrameSet(system.feature, system.controller.K3, 8)
    best = FrameSet(system.feature, system.controller.K3, 8)
    policy = InformationPolicy(8, 1e-9, subspace)
    for t, (q, y) in enumerate(zip(qs, ys, strict=True)):
        if not first.full:
            first.add(float(t), q, y)
        policy.update(float(t), q, y, best)
    rank_first = frame_information((first.stacked_regressor() / subspace.scale) @ subspace.basis)
    rank_best = frame_information((best.stacked_regressor() / subspace.scale) @ subspace.basis)
    assert (rank_best[0], rank_best[1]) >= (rank_first[0], rank_first[1])


def test_replace_logs_the_removed_frame(system):
    frames = FrameSet(system.feature, system.controller.K3, 2)
    rng = np.random.default_rng(0)
    qs, ys = frames_along(system, 3, rng)
    frames.add(0.0, qs[0], ys[0])
    frames.add(1.0, qs[1], ys[1])
    version = frames.version
    frames.replace(0, 2.0, qs[2], ys[2])
    assert frames.version > version
    t_added, t_removed, q, _ = frames.log_arrays()
    np.testing.assert_array_equal(t_added, [0.0, 1.0, 2.0])
    np.testing.assert_array_equal(t_removed, [2.0, math.inf, math.inf])
    R, r = frames.weighted_terms()
    np.testing.assert_allclose(R.T @ R, frames.S, rtol=1e-12, atol=1e-12 * np.abs(frames.S).max())
    with pytest.raises(IndexError):
        frames.replace(5, 3.0, qs[0], ys[0])


@pytest.mark.parametrize("mode", ["continuous", "sampled"])
def test_information_policy_keeps_V_non_increasing(system, subspace, mode):
    """V (48) does not depend on the frame set: swapping frames keeps Vdot <= 0."""
    policy = make_policy("information", 5, threshold=0.004, subspace=subspace)
    excited = system.with_policy(policy)
    scale = 1.0 if mode == "continuous" else 5e-4
    run = simulate(excited.with_gains(scale), mode, 1.0)
    assert run.status == "completed"
    swapped = np.isfinite(run.frame_t_removed)
    assert swapped.any(), "no frame was ever replaced: the test would not test a swap"
    rise, identity = lyapunov_checks(run)
    if mode == "continuous":
        assert rise < 1e-9 and identity < 1e-6
    else:
        assert np.max(np.diff(run.V)) <= 1e-9 * run.V[0]


# -- the least-squares law (E1), (E2) ----------------------------------------------------
def test_least_squares_rate_relaxes_the_identified_directions(system):
    rng = np.random.default_rng(2)
    qs, ys = frames_along(system, 25, rng)
    feature = system.feature
    frames = FrameSet(feature, system.controller.K3, 25)
    for t, (q, y) in enumerate(zip(qs, ys, strict=True)):
        frames.add(float(t), q, y)
    gamma = problem_gamma("initial_estimate", 5000.0, system.theta_hat0)
    law = LeastSquaresLaw(gamma, feature.n_params, 4.0, 1e-8)
    zero = np.zeros(feature.n_params)
    rate = law.rate(zero, frames, system.theta_hat0)
    # F rate = -rho Pi F dtheta (E1), Pi the projector on the kept right singular vectors
    F = np.sqrt(gamma)
    R, _ = frames.weighted_terms()
    _, values, vt = np.linalg.svd(R / F, full_matrices=False)
    kept = vt[: law.identified_rank(frames)]
    delta = system.theta_hat0 - system.theta
    expected = -4.0 * kept.T @ (kept @ (F * delta))
    np.testing.assert_allclose(F * rate, expected, rtol=0, atol=1e-6 * np.abs(expected).max())
    # the Jacobian of the rate is -rho Q R
    step = 1e-6 * np.abs(system.theta_hat0).max()
    direction = rng.normal(size=feature.n_params)
    moved = law.rate(zero, frames, system.theta_hat0 + step * direction)
    np.testing.assert_allclose(
        moved - rate, -step * law.frame_jacobian(frames) @ direction, rtol=1e-5, atol=1e-9
    )
    assert law.scaled(2.0).rho == 4.0
    np.testing.assert_allclose(law.scaled(2.0).Gamma, 2.0 * law.Gamma)


def test_least_squares_run_satisfies_its_lyapunov_identity(config):
    """Continuous mode: Vdot from the model (52) equals -qd'K1 qd - rho |S^-1 U' L'e|^2
    (E2), and V never rises."""
    system = build_point_system(
        config.replace(estimator=LEAST_SQUARES, **{"frames.policy": "information"})
    )
    assert isinstance(system.controller.law, LeastSquaresLaw)
    run = simulate(system, "continuous", 1.5)
    assert run.status == "completed"
    rise, identity = lyapunov_checks(run)
    assert identity < 1e-6
    assert rise < 1e-9
    assert np.all(run.Vdot_predicted <= 1e-12 * np.abs(run.Vdot_predicted).max())


def test_gradient_default_is_the_paper_law(config, system):
    assert config.estimator.kind == "gradient" and config.excitation is None
    assert type(system.controller.law) is AdaptiveLaw
    np.testing.assert_array_equal(system.controller.law.Gamma, 5000.0 * np.eye(38))
    assert system.excitation is None


def test_preconditioned_gamma_from_the_config(config, system):
    built = build_point_system(
        config.replace(estimator={"kind": "preconditioned", "scaling": "initial_estimate"})
    )
    expected = problem_gamma("initial_estimate", 5000.0, system.theta_hat0)
    np.testing.assert_allclose(np.diag(built.controller.law.Gamma), expected)
    assert type(built.controller.law) is AdaptiveLaw
    # a constant PD Gamma: (54) holds along the run
    run = simulate(built, "continuous", 1.0)
    rise, identity = lyapunov_checks(run)
    assert rise < 1e-9 and identity < 1e-6
    scaled = build_point_system(config.replace(estimator=LEAST_SQUARES), gain_scale=5e-4)
    assert isinstance(scaled.controller.law, LeastSquaresLaw)


def test_problem_gamma_scalings(system):
    theta_hat0 = system.theta_hat0
    by_estimate = problem_gamma("initial_estimate", 2.0, theta_hat0)
    nonzero = theta_hat0 != 0
    reference = np.median(np.abs(theta_hat0[nonzero]))
    np.testing.assert_allclose(by_estimate[nonzero], 2.0 * (reference / theta_hat0[nonzero]) ** 2)
    np.testing.assert_array_equal(by_estimate[~nonzero], 2.0)
    regressor = np.array([[1.0, 2.0, 0.0], [0.0, 2.0, 0.0]])
    by_columns = problem_gamma("column_norms", 1.0, regressor=regressor)
    assert by_columns[2] == 1.0 and by_columns[1] / by_columns[0] == pytest.approx(8.0)
    np.testing.assert_array_equal(problem_gamma("none", 3.0, theta_hat0), 3.0)
    with pytest.raises(ValueError, match="unknown scaling"):
        problem_gamma("other", 1.0, theta_hat0)
    with pytest.raises(ValueError, match="gamma must be positive"):
        problem_gamma("none", -1.0, theta_hat0)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"estimator": {"scaling": "column_norms"}}, r"estimator\.scaling: 'column_norms' needs"),
        ({"estimator": {"kind": "newton"}}, r"estimator\.kind: must be one of"),
        ({"estimator": {"kind": "least_squares", "rcond": 1.0}}, r"estimator\.rcond: must be"),
        ({"estimator": {"kind": "least_squares", "rate": 0.0}}, r"estimator\.rate: must be"),
        ({"estimator": {"kind": "least_squares", "extra": 1}}, r"estimator\.extra: unknown key"),
        ({"excitation": {"amplitude": 1.0, "frequency": 1.0}}, r"excitation\.fade_out: missing"),
        ({"excitation": {**EXCITATION, "frequency": 0.0}}, r"excitation\.frequency: must be"),
        ({"excitation": {**EXCITATION, "amplitude": -1.0}}, r"excitation\.amplitude: must be"),
    ],
)
def test_bad_estimator_and_excitation_sections(config, changes, message):
    with pytest.raises(ConfigError, match=message):
        config.replace(**changes)


def test_estimator_gamma_required_for_a_matrix_gamma(config):
    with pytest.raises(ConfigError, match=r"estimator\.gamma: missing required key"):
        config.replace(**{"gains.Gamma": [5000.0] * 38, "estimator": {"kind": "least_squares"}})
    fine = config.replace(
        **{"gains.Gamma": [5000.0] * 38, "estimator": {"kind": "least_squares", "gamma": 1.0}}
    )
    assert fine.estimator.gamma == 1.0


# -- excitation (E3) -------------------------------------------------------------------
def test_null_direction_is_a_unit_null_vector():
    rng = np.random.default_rng(4)
    matrix = rng.normal(size=(2, 3))
    direction = null_direction(matrix)
    assert np.linalg.norm(direction) == pytest.approx(1.0)
    np.testing.assert_allclose(matrix @ direction, 0.0, atol=1e-12)
    np.testing.assert_array_equal(null_direction(rng.normal(size=(8, 6))), 0.0)
    wide = null_direction(rng.normal(size=(3, 5)))
    assert np.linalg.norm(wide) == pytest.approx(1.0) and wide.sum() >= 0


def test_excitation_envelope_fades_out():
    excitation = NullSpaceExcitation(0.5, 2.0, 1.0)
    t = np.linspace(0.0, 2.0, 201)
    envelope = excitation.envelope(t)
    assert np.all(np.abs(envelope) <= 0.5 + 1e-15)
    assert np.all(envelope[t >= 1.0] == 0.0)
    assert np.abs(envelope).max() > 0.3
    for bad in ((-1.0, 1.0, 1.0), (1.0, 0.0, 1.0), (1.0, 1.0, 0.0)):
        with pytest.raises(ValueError):
            NullSpaceExcitation(*bad)


def test_excitation_moves_the_arm_and_respects_its_energy_bound(config):
    """Vdot (52) = (54) + qd' tau_x; V(t) <= V(0) + (1/4) int v'K1 v (E3); V non-increasing
    after the fade-out; and the stored frames reach a higher rank than without it."""
    plain = build_point_system(config.replace(**{"frames.policy": "information"}))
    excited = build_point_system(
        config.replace(excitation=EXCITATION, **{"frames.policy": "information"})
    )
    assert isinstance(excited.excitation, NullSpaceExcitation)
    duration = 2.0
    runs = [simulate(s, "continuous", duration) for s in (plain, excited)]
    assert all(r.status == "completed" for r in runs)
    run = runs[1]
    _, identity = lyapunov_checks(run)
    assert identity < 1e-6
    velocity = excited.excitation.velocity_batch(
        run.t, run.q, run.y.reshape(len(run.t), -1, 2), excited.feature, run.theta_hat
    )
    power = 0.25 * np.einsum("ti,ij,tj->t", velocity, excited.controller.K1, velocity)
    budget = np.concatenate([[0.0], np.cumsum(0.5 * (power[1:] + power[:-1]) * np.diff(run.t))])
    assert np.all(run.V - run.V[0] <= budget + 1e-9 * run.V[0])
    after = run.t >= EXCITATION["fade_out"]
    assert np.max(np.diff(run.V[after])) <= 1e-12 * run.V[0]
    subspace = identifiable_subspace(plain)
    pairs = zip((plain, excited), runs, strict=True)
    ranks = [rank_certificate(s, r, subspace).rank_stored for s, r in pairs]
    assert ranks[1] > ranks[0]


# -- noise and the certificate ----------------------------------------------------------
def test_pixel_noise_reaches_the_frames_only(system):
    scaled = system.with_gains(5e-4)
    clean = simulate(scaled, "sampled", 1.0)
    noisy = simulate(scaled, "sampled", 1.0, pixel_noise_std=0.5, seed=1)
    again = simulate(scaled, "sampled", 1.0, pixel_noise_std=0.5, seed=1)
    np.testing.assert_array_equal(noisy.q, again.q)
    noise = noisy.frame_y - np.array([system.measure(q)[0].ravel() for q in noisy.frame_q])
    assert 0.3 < np.std(noise) < 0.7  # 0.5 px, 38 draws of a fixed seed
    exact = clean.frame_y - np.array([system.measure(q)[0].ravel() for q in clean.frame_q])
    assert np.abs(exact).max() < 1e-9
    truth = np.array([system.measure(q)[0].ravel() for q in noisy.q])
    np.testing.assert_allclose(noisy.y, truth, atol=1e-9)
    with pytest.raises(SimulationInputError, match="pixel_noise_std"):
        simulate(system, "continuous", 0.1, pixel_noise_std=0.5)
    with pytest.raises(SimulationInputError, match="pixel_noise_std"):
        simulate(scaled, "sampled", 0.1, pixel_noise_std=-1.0)


def test_rank_certificate_of_experiment_a(system, subspace):
    run = simulate(system, "continuous", 1.0)
    certificate = rank_certificate(system, run, subspace)
    frame_q, frame_y = stored_frames(run)
    W = stacked_regressor(system.feature, frame_q, frame_y)
    assert certificate.rank_stored == identifiability_rank(system.feature, frame_q, frame_y)[0]
    assert W.shape == (2 * len(frame_q), 38)
    assert certificate.rank_stored <= certificate.rank_trajectory <= certificate.n_params
    assert certificate.rank_generic == 32
    assert certificate.n_frames == len(frame_q) == 19
    assert math.isinf(certificate.condition_stored)  # 15-ish of 32: not spanned
    assert set(certificate.record()) >= {"rank_stored", "rank_generic", "rank_trajectory"}
    poses = held_out_poses(system, 10)
    t, median, worst = reprojection_along(system, run, poses, count=5)
    assert t.shape == median.shape == worst.shape == (5,)
    assert np.all(median <= worst)


def test_identifiable_error_sees_only_what_the_images_see(system):
    generic = generic_regressor(system, n_frames=30, seed=4)
    assert generic.shape == (60, 38)
    theta = system.theta
    assert identifiable_error_along(system, theta, generic)[0] == 0.0
    _, values, vt = np.linalg.svd(generic)
    invisible = vt[-1] * np.linalg.norm(theta)  # a direction no generic frame sees
    assert identifiable_error_along(system, theta + invisible, generic)[0] < 1e-9
    both = identifiable_error_along(system, np.array([theta, system.theta_hat0]), generic)
    assert both.shape == (2,) and both[1] > 0.1


def test_assess_run_reports_the_contract_numbers(system):
    run = simulate(system, "continuous", 0.5)
    poses = held_out_poses(system, 8)
    generic = generic_regressor(system, n_frames=25)
    report = assess_run(system, run, poses, generic, count=6)
    assert report["V_max_rise_rel"] == lyapunov_checks(run)[0]
    assert report["reprojection_error_px_end"] == pytest.approx(
        report["reprojection_median_px"][-1]
    )
    assert report["time_to_reprojection_1px_s"] is None  # the paper's law stays ~200 px off
    assert report["reprojection_error_px_end"] > 50
    assert report["identifiable_error"].shape == run.t.shape
    assert report["status"] == "completed"


def test_distance_to_trajectory():
    q = np.array([[0.0, 0.0], [1.0, 0.0]])
    poses = np.array([[0.0, 0.5], [2.0, 0.0], [1.0, 0.0]])
    np.testing.assert_allclose(distance_to_trajectory(poses, q), [0.5, 1.0, 0.0])


def test_least_squares_and_excitation_on_the_line():
    """The line (Eqs. (62), (66)): the least-squares law keeps its identity (E2) and the
    excitation moves along the null space of the estimated 3 x 3 L (rank 2)."""
    line = load_config("data/experiments/line.yaml")
    system = build_system(
        line.replace(
            estimator=LEAST_SQUARES,
            excitation={"amplitude": 0.5, "frequency": 1.0, "fade_out": 0.5},
            **{"frames.policy": "information"},
        )
    )
    y = system.measure(system.q0)[0]
    L_hat = system.feature.interaction_matrix(system.q0, y, system.theta_hat0)
    direction = null_direction(L_hat)
    assert np.linalg.norm(L_hat @ direction) < 1e-9 * np.linalg.norm(L_hat)
    run = simulate(system, "continuous", 1.0)
    assert run.status == "completed"
    rise, identity = lyapunov_checks(run)
    assert identity < 1e-6
    after = run.t >= 0.5
    assert np.max(np.diff(run.V[after])) <= 1e-12 * run.V[0]


def test_replay_reproduces_the_stored_frames_and_compares_policies(system, subspace):
    """Replaying the run's own time policy along its samples stores the same frames;
    the information policy along the same trajectory reaches at least its rank."""
    run = simulate(system.with_gains(5e-4), "sampled", 1.5)
    scaled = system.with_gains(5e-4)
    same = replay_policy(scaled, run, make_policy("time", 19, spacing=0.05))
    np.testing.assert_allclose(same[0], stored_frames(run)[0], rtol=0, atol=1e-12)
    informed = replay_policy(
        scaled, run, make_policy("information", 19, threshold=1e-3, subspace=subspace)
    )
    by_time = rank_certificate(scaled, run, subspace).rank_stored
    by_information = rank_certificate(scaled, run, subspace, frames=informed).rank_stored
    assert by_information >= by_time
    assert by_information <= rank_certificate(scaled, run, subspace).rank_trajectory


def test_frame_set_versions_never_repeat(system):
    """The least-squares law caches its solve per version: two sets with the same history
    must not share one (a freed set's id may be reused)."""
    first = FrameSet(system.feature, system.controller.K3, 3)
    second = FrameSet(system.feature, system.controller.K3, 3)
    y = system.measure(system.q0)[0]
    first.add(0.0, system.q0, y)
    second.add(0.0, system.q0, y)
    assert first.version != second.version
    law = LeastSquaresLaw(np.ones(38), 38, 1.0, 1e-6)
    law.rate(np.zeros(38), first, system.theta_hat0)
    empty = FrameSet(system.feature, system.controller.K3, 3)
    np.testing.assert_array_equal(law.rate(np.zeros(38), empty, system.theta_hat0), 0.0)
