"""The batched sampled-mode simulator (vslib.batched) against the single-run one.

Every comparison is with ``simulate(system, mode="sampled")`` (`run_sampled` with
`ExactPlant`) run by run: statuses, stop times, the final state and estimate, and the
summary numbers, to 1e-12 relative to each array's scale. Durations are short: agreement,
not convergence, is the point (``tolerance_px`` is raised so that the time below it is a
number in these short runs).
"""

import copy
import dataclasses

import numpy as np
import pytest

from vslib.batched import CONTROLLERS, BatchedSystems, simulate_batch
from vslib.camera import Camera
from vslib.config import load_config
from vslib.errors import (
    GainError,
    ShapeError,
    SimulationInputError,
    SingularEstimateError,
    VslibError,
)
from vslib.estimation import MotionThresholdPolicy, TimeSpacedPolicy
from vslib.experiments import build_system
from vslib.imagelines import line_errors
from vslib.simulate import STATUSES, ExactPlant, check_start, run_sampled, simulate
from vslib.systems import LineServoSystem

RTOL = 1e-12
EXPERIMENTS = ("one_point", "three_points", "line")
#: Short runs; the line's period is 27 ms, the points' 15 ms.
DURATION = {"one_point": 0.9, "three_points": 0.6, "line": 0.54}
TOLERANCE_PX = 150.0


@pytest.fixture(scope="module")
def configs():
    return {name: load_config(f"data/experiments/{name}.yaml") for name in EXPERIMENTS}


@pytest.fixture(scope="module")
def systems(configs):
    """The sampled-mode systems of the notebooks: the configuration's rescaled gains."""
    return {
        name: build_system(cfg).with_gains(cfg.sampled.gain_scale) for name, cfg in configs.items()
    }


def with_zero_rate(system, calibrated=False):
    """The single-run counterpart of "frozen" (and, with the truth as the initial estimate,
    of "calibrated"): the same controller with a zero estimator rate."""
    controller = system.controller
    base = type(controller)

    def step(self, q, qd, y, theta_hat, frames, check=True):
        tau, _, depth_hat = base.step(self, q, qd, y, theta_hat, frames, check=check)
        return tau, np.zeros_like(theta_hat), depth_hat

    frozen = copy.copy(controller)
    frozen.__class__ = type(f"ZeroRate{base.__name__}", (base,), {"step": step})
    theta_hat0 = system.theta if calibrated else system.theta_hat0
    return dataclasses.replace(system, controller=frozen, theta_hat0=np.array(theta_hat0))


def reference_system(system, controller):
    if controller == "adaptive":
        return system
    return with_zero_rate(system, calibrated=controller == "calibrated")


def worst_error(system, result):
    """The worst image error (px) per logged sample, as summarize reads it."""
    if isinstance(system, LineServoSystem):
        camera = system.camera
        return line_errors(result.y, result.yd, camera.width, camera.height)["max_px"]
    return result.image_error.max(axis=1)


def time_below(t, error, threshold):
    """vslib.checks.time_below, with NaN for None."""
    from vslib.checks import time_below as reference

    value = reference(t, error, threshold)
    return np.nan if value is None else value


def close(actual, expected, what):
    actual, expected = np.asarray(actual, dtype=float), np.asarray(expected, dtype=float)
    scale = max(float(np.max(np.abs(expected), initial=0.0)), 1e-300)
    difference = float(np.max(np.abs(actual - expected), initial=0.0))
    assert difference <= RTOL * scale, f"{what}: differs by {difference:.3g} (scale {scale:.3g})"


def assert_matches(batch, i, system, reference, tolerance_px=TOLERANCE_PX, trace=True):
    """Run ``i`` of a batch result against ``simulate(reference, mode="sampled")``."""
    # the single-run line measurement warns of an overflow when a run blows up (np.linalg.norm
    # outside any errstate in LineServoSystem.measure): not what is compared here
    with np.errstate(all="ignore"):
        result = simulate(reference, mode="sampled", duration=batch.info["duration_s"])
    assert batch.status[i] == result.status, (batch.message[i], result.message)
    assert batch.stop_time_s[i] == pytest.approx(result.t[-1], abs=1e-12)
    close(batch.q_end[i], result.q[-1], "q_end")
    close(batch.theta_hat_end[i], result.theta_hat[-1], "theta_hat_end")
    error = worst_error(system, result)
    close(batch.final_error_px[i], error[-1], "final_error_px")
    expected = time_below(result.t, error, tolerance_px)
    if np.isnan(expected):
        assert np.isnan(batch.time_to_1px_s[i])
    else:
        assert batch.time_to_1px_s[i] == pytest.approx(expected, abs=1e-12)
    if trace:
        period = reference.sampling_period
        picks = np.floor(batch.t_trace / period + 1e-9).astype(int)
        inside = picks < result.t.size
        close(batch.error_trace[i, inside], error[picks[inside]], "error_trace")
        assert np.all(np.isnan(batch.error_trace[i, ~inside]))
    return result


# -- N = 1 against the single-run simulator ----------------------------------------------
@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("name", EXPERIMENTS)
def test_single_run_agrees(systems, name, controller):
    system = systems[name]
    reference = reference_system(system, controller)
    # a tolerance the error stays below over the last third of this short run (just above
    # its largest value there, so that round-off cannot put a sample on either side of it)
    error = worst_error(system, simulate(reference, mode="sampled", duration=DURATION[name]))
    tolerance = float(error[2 * error.size // 3 :].max() * (1 + 1e-6))
    assert tolerance < error.max()
    batch = simulate_batch(
        [system], duration=DURATION[name], controller=controller, tolerance_px=tolerance
    )
    assert batch.status[0] == "completed"
    result = assert_matches(batch, 0, system, reference, tolerance_px=tolerance)
    assert not np.isnan(batch.time_to_1px_s[0])  # the comparison compared numbers
    if controller == "frozen":
        np.testing.assert_array_equal(batch.theta_hat_end[0], system.theta_hat0)
    elif controller == "calibrated":
        np.testing.assert_array_equal(batch.theta_hat_end[0], system.theta)
    else:
        assert np.max(np.abs(result.theta_hat[-1] - system.theta_hat0)) > 0


def test_default_duration_is_the_sampled_one(systems):
    """``duration=None``: ``sampled_duration``, else ``duration`` (resolve_duration)."""
    system = dataclasses.replace(systems["one_point"], sampled_duration=0.5, duration=9.0)
    batch = simulate_batch([system], trace_dt=0.1)
    assert batch.info["duration_s"] == pytest.approx(33 * 0.015)  # the last whole period
    assert batch.t_trace[-1] == pytest.approx(0.4)
    unset = dataclasses.replace(system, sampled_duration=None, duration=0.3)
    assert simulate_batch([unset]).info["duration_s"] == pytest.approx(0.3)


def stopping_variants(system, cfg, name):
    """Systems of the same kind that stop early, each with the status it gets."""
    literal = build_system(cfg)
    scale = cfg.sampled.gain_scale
    c = system.controller
    small_gamma = dataclasses.replace(
        system, controller=type(c)(c.feature, c.yd, c.K1, c.B, c.K3, 1e-6 * c.law.Gamma)
    )
    variants = {
        "behind": dataclasses.replace(system, qd0=np.array([0.0, 200.0, 0.0])),
        "left": dataclasses.replace(system, qd0=np.array([2.0, 0.0, 0.0])),
        # the image margin keeps a blowing-up loop "in the image": it ends non-finite
        "blowup": dataclasses.replace(literal.with_gains(1e3 * scale), image_margin=-1e300),
    }
    if name != "line":
        variants["depth"] = small_gamma
    return variants


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_stopping_runs_agree(systems, configs, name):
    """Runs that stop (behind the camera, out of the image, a non-positive estimated
    depth, a blow-up) stop at the same instant with the same status, in one batch."""
    variants = stopping_variants(systems[name], configs[name], name)
    batch = simulate_batch(list(variants.values()), duration=0.3, tolerance_px=TOLERANCE_PX)
    expected = {
        "behind": "behind_camera",
        "left": "left_image",
        "blowup": "non_finite",
        "depth": "estimated_depth_nonpositive",
    }
    for i, (key, variant) in enumerate(variants.items()):
        assert batch.status[i] == expected[key], (key, batch.message[i])
        assert_matches(batch, i, variant, variant)
        assert batch.stop_time_s[i] < 0.3
        assert np.all(np.isfinite(batch.theta_hat_end[i])) and np.isfinite(batch.final_error_px[i])


@pytest.mark.parametrize("name", ["one_point", "line"])
def test_a_run_has_the_same_bits_in_every_batch(systems, name):
    """Alone, in a small batch or in a large one, at any place in it: the same numbers to
    the last bit (what makes a sweep's table independent of its chunks and workers)."""
    system = systems[name]
    rng = np.random.default_rng(3)
    count = 90
    theta_hat0 = system.theta_hat0 * (1.0 + 0.01 * rng.standard_normal((count, system.theta.size)))
    batch = BatchedSystems.from_base(system, n_runs=count, theta_hat0=theta_hat0)
    whole = simulate_batch(batch, duration=DURATION[name])
    for size, place in ((1, 0), (5, 2), (70, 69)):
        picked = [(40 - place + j) % count for j in range(size)]
        part = simulate_batch(batch.take(picked), duration=DURATION[name])
        for field in ("q_end", "theta_hat_end", "error_trace"):
            got, expected = getattr(part, field)[place], getattr(whole, field)[40]
            assert np.array_equal(got, expected, equal_nan=True), (field, size)


def test_mixed_batch_runs_do_not_affect_each_other(systems, configs):
    """Runs that stop early leave the others exactly as in a batch without them."""
    system = systems["one_point"]
    variants = list(stopping_variants(system, configs["one_point"], "one_point").values())
    moved = dataclasses.replace(system, q0=system.q0 + np.array([0.01, -0.01, 0.02]))
    alone = simulate_batch([system, moved], duration=0.6, tolerance_px=TOLERANCE_PX)
    mixed = simulate_batch(
        [variants[0], system, variants[1], variants[2], moved, variants[3]],
        duration=0.6,
        tolerance_px=TOLERANCE_PX,
    )
    assert list(mixed.status) == [
        "behind_camera", "completed", "left_image", "non_finite", "completed",
        "estimated_depth_nonpositive",
    ]  # fmt: skip
    for i, j in ((1, 0), (4, 1)):
        close(mixed.theta_hat_end[i], alone.theta_hat_end[j], "theta_hat_end")
        close(mixed.q_end[i], alone.q_end[j], "q_end")
        close(mixed.error_trace[i], alone.error_trace[j], "error_trace")
        assert mixed.time_to_1px_s[i] == alone.time_to_1px_s[j] > 0
    assert_matches(mixed, 4, moved, moved)


def test_runs_that_cannot_start_stop_at_zero(systems):
    """simulate() refuses them (check_start); the batch gives the status run_sampled gives."""
    system = systems["one_point"]
    cases = {
        "left_image": dataclasses.replace(system, image_margin=1e4),
        "estimated_depth_nonpositive": dataclasses.replace(
            system, theta_hat0=-100.0 * np.asarray(system.theta_hat0)
        ),
    }
    batch = simulate_batch(list(cases.values()), duration=0.3)
    for i, (status, variant) in enumerate(cases.items()):
        t, states, _, expected, _, _ = run_sampled(variant, ExactPlant(variant), 0.3)
        assert expected == status and batch.status[i] == status
        assert batch.stop_time_s[i] == t[-1] == 0.0
        close(batch.theta_hat_end[i], states[-1, 6:], "theta_hat_end")


# -- many random runs in one batch --------------------------------------------------------
def random_rotation(rng, angle):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def random_point_system(system, cfg, rng):
    """experiment A with perturbed estimate, mount, intrinsics, point, joints and gains
    (drawn again until simulate() accepts the start)."""
    while True:
        run = draw_point_system(system, cfg, rng)
        try:
            check_start(run)
        except VslibError:
            continue
        return run


def draw_point_system(system, cfg, rng):
    camera = system.camera
    T_ec = camera.T_ec.copy()
    T_ec[:3, :3] = random_rotation(rng, rng.uniform(0, 0.02)) @ T_ec[:3, :3]
    T_ec[:3, 3] += rng.uniform(-0.003, 0.003, 3)
    true = Camera(
        camera.au * rng.uniform(0.97, 1.03),
        camera.av * rng.uniform(0.97, 1.03),
        camera.u0 + rng.uniform(-10, 10),
        camera.v0 + rng.uniform(-10, 10),
        T_ec,
        width=camera.width,
        height=camera.height,
    )
    points = system.points + rng.uniform(-0.005, 0.005, system.points.shape)
    feature = system.feature
    desired = np.array(cfg.joints.desired) + rng.uniform(-0.02, 0.02, 3)
    yd = np.array([true.project(system.arm.fkine(desired), x)[0] for x in points])
    c = system.controller
    controller = type(c)(
        feature,
        yd,
        c.K1 * rng.uniform(0.7, 1.4),
        c.B * rng.uniform(0.7, 1.4),
        c.K3 * rng.uniform(0.5, 2.0),
        c.law.Gamma * rng.uniform(0.5, 2.0),
    )
    return dataclasses.replace(
        system,
        camera=true,
        points=points,
        controller=controller,
        theta=feature.true_parameters(true.M, points),
        theta_hat0=system.theta_hat0 * (1 + 0.05 * rng.standard_normal(feature.n_params)),
        q0=system.q0 + rng.uniform(-0.02, 0.02, 3),
        qd0=rng.uniform(-0.05, 0.05, 3),
    )


def test_fifty_random_runs_in_one_batch(systems, configs):
    rng = np.random.default_rng(11)
    system = systems["one_point"]
    runs = [random_point_system(system, configs["one_point"], rng) for _ in range(50)]
    batch = simulate_batch(runs, duration=0.45, tolerance_px=TOLERANCE_PX)
    assert len(batch) == 50
    for i, run in enumerate(runs):
        assert_matches(batch, i, run, run, trace=False)
    assert len(set(np.round(batch.final_error_px, 6))) == 50  # the runs differ
    assert np.isfinite(batch.time_to_1px_s).sum() >= 10  # times were compared


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_random_runs_other_controllers(systems, configs, controller):
    rng = np.random.default_rng(5)
    system = systems["one_point"]
    runs = [random_point_system(system, configs["one_point"], rng) for _ in range(4)]
    batch = simulate_batch(runs, duration=0.3, controller=controller, tolerance_px=TOLERANCE_PX)
    for i, run in enumerate(runs):
        assert_matches(batch, i, run, reference_system(run, controller), trace=False)


def test_random_line_runs(systems):
    """Lines: perturbed estimates, joints and gains (one batch)."""
    rng = np.random.default_rng(3)
    system = systems["line"]
    c = system.controller
    runs = []
    for _ in range(5):
        controller = type(c)(
            c.feature, c.yd, c.K1 * rng.uniform(0.7, 1.3), c.B * rng.uniform(0.7, 1.3), c.K3,
            c.law.Gamma * rng.uniform(0.5, 2.0),
        )  # fmt: skip
        runs.append(
            dataclasses.replace(
                system,
                controller=controller,
                theta_hat0=system.theta_hat0 * (1 + 0.02 * rng.standard_normal(c.feature.n_params)),
                q0=system.q0 + rng.uniform(-0.01, 0.01, 3),
            )
        )
    batch = simulate_batch(runs, duration=0.3, tolerance_px=TOLERANCE_PX)
    for i, run in enumerate(runs):
        assert_matches(batch, i, run, run, trace=False)


# -- frame policies ------------------------------------------------------------------------
@pytest.mark.parametrize("when_full", ["keep", "replace_oldest"])
def test_motion_policy(systems, when_full):
    system = systems["one_point"].with_policy(MotionThresholdPolicy(3, 0.004, when_full))
    runs = [system, dataclasses.replace(system, qd0=np.array([0.02, -0.03, 0.01]))]
    batch = simulate_batch(runs, duration=0.6, tolerance_px=TOLERANCE_PX)
    for i, run in enumerate(runs):
        result = assert_matches(batch, i, run, run)
        assert result.frame_t.size >= 3  # the set filled up
        if when_full == "replace_oldest":
            assert np.isfinite(result.frame_t_removed).sum() >= 1  # and frames were replaced


# -- building batches -----------------------------------------------------------------------
def test_from_base_equals_from_systems(systems, configs):
    rng = np.random.default_rng(2)
    system = systems["one_point"]
    runs = [random_point_system(system, configs["one_point"], rng) for _ in range(3)]
    from_systems = BatchedSystems.from_systems(runs)
    from_base = BatchedSystems.from_base(
        system,
        theta_hat0=[r.theta_hat0 for r in runs],
        M=[r.camera.M for r in runs],
        points=[r.points for r in runs],
        q0=[r.q0 for r in runs],
        qd0=[r.qd0 for r in runs],
        yd=[r.yd for r in runs],
        K1=[r.controller.K1 for r in runs],
        B=[r.controller.B[0, 0] for r in runs],  # scalars
        K3=[np.diag(r.controller.K3)[:2] for r in runs],  # one point's diagonal
        Gamma=[r.controller.law.Gamma[0, 0] for r in runs],
    )
    for name in BatchedSystems.PER_RUN:
        first, second = getattr(from_systems, name), getattr(from_base, name)
        if first is None:
            assert second is None
        else:
            close(second, first, name)
    a = simulate_batch(from_systems, duration=0.3)
    b = simulate_batch(from_base, duration=0.3)
    np.testing.assert_array_equal(a.theta_hat_end, b.theta_hat_end)


def test_from_base_goal_and_line_orientation(systems, configs):
    """``q_desired`` gives the builders' goal image; a line is oriented by the sign rule."""
    for name in EXPERIMENTS:
        system, cfg = systems[name], configs[name]
        desired = np.array(cfg.joints.desired)
        batch = BatchedSystems.from_base(system, q_desired=[desired, desired])
        close(batch.yd, np.repeat(system.yd[None], 2, axis=0), f"{name}: yd")
        close(batch.theta, np.repeat(system.theta[None], 2, axis=0), f"{name}: theta")
    line = systems["line"]
    flipped = BatchedSystems.from_base(
        line, line_direction=[line.line_direction, -line.line_direction], q0=[line.q0, line.q0]
    )
    close(flipped.line_direction[1], line.line_direction, "oriented direction")
    close(flipped.yd[1], line.yd, "nd")


def test_joint_error_and_records(systems, configs):
    system = systems["one_point"]
    desired = np.array(configs["one_point"].joints.desired)
    batch = simulate_batch(BatchedSystems.from_systems([system], q_desired=desired), duration=0.3)
    assert batch.joint_error_rad[0] == pytest.approx(np.linalg.norm(batch.q_end[0] - desired))
    record = batch.to_records()[0]
    assert set(record) == {
        "run", "controller", "status", "stop_time_s", "time_to_1px_s", "final_error_px",
        "joint_error_rad", "message",
    }  # fmt: skip
    assert record["status"] in STATUSES and record["controller"] == "adaptive"
    without = simulate_batch([system], duration=0.3)
    assert without.joint_error_rad is None and "joint_error_rad" not in without.columns()


# -- bad input --------------------------------------------------------------------------------
def test_bad_input(systems):
    point, line = systems["one_point"], systems["line"]
    with pytest.raises(SimulationInputError, match="controller"):
        simulate_batch([point], controller="pid")
    with pytest.raises(SimulationInputError, match="at least one"):
        simulate_batch([])
    with pytest.raises(SimulationInputError, match="kind"):
        simulate_batch([point, line])
    with pytest.raises(SimulationInputError, match="sampling_period"):
        simulate_batch([point, dataclasses.replace(point, sampling_period=0.02)])
    with pytest.raises(SimulationInputError, match="substeps"):
        simulate_batch([point, dataclasses.replace(point, substeps=8)])
    with pytest.raises(SimulationInputError, match="policy"):
        simulate_batch([point, point.with_policy(TimeSpacedPolicy(5, 0.05))])
    with pytest.raises(SimulationInputError, match="feature"):
        simulate_batch([point, systems["three_points"]])
    with pytest.raises(SimulationInputError, match="trace_dt"):
        simulate_batch([point], trace_dt=-1.0)
    with pytest.raises(SimulationInputError, match="tolerance_px"):
        simulate_batch([point], tolerance_px=0.0)
    with pytest.raises(SimulationInputError, match="duration"):
        simulate_batch([point], duration=-1.0)
    with pytest.raises(SimulationInputError, match="systems"):
        simulate_batch(point)
    with pytest.raises(ShapeError, match="theta_hat0"):
        BatchedSystems.from_base(point, theta_hat0=np.zeros((2, 5)))
    with pytest.raises(ShapeError, match="q0: 3 runs"):
        BatchedSystems.from_base(point, theta_hat0=np.zeros((2, 38)), q0=np.zeros((3, 3)))
    with pytest.raises(GainError, match="K1"):
        BatchedSystems.from_base(point, K1=[1.0, -1.0])
    with pytest.raises(ShapeError, match="points"):
        BatchedSystems.from_base(point, points=np.full((2, 1, 3), np.nan))
    with pytest.raises(ShapeError, match="line_point"):
        BatchedSystems.from_base(point, line_point=np.zeros((2, 3)))
    flipped = np.repeat(point.camera.M[None], 2, axis=0)
    flipped[1] *= -1.0
    with pytest.raises(SingularEstimateError, match="M: run 1"):
        BatchedSystems.from_base(point, M=flipped)


@pytest.mark.parametrize("name", EXPERIMENTS)
def test_from_base_equals_the_builders(configs, systems, name):
    """Per-run mount, features, start and estimate through from_base give the system that
    the experiment builder makes from the changed configuration: theta, the goal, the
    line's orientation, and the run."""
    cfg = configs[name]
    lines = name == "line"
    changes = {
        "camera.true.T_ec": {"translation": [-0.031, 0.002, 0.019]},
        "joints.initial": list(np.array(cfg.joints.initial) + [0.004, -0.003, 0.002]),
    }
    if lines:
        true = cfg.features.lines.true
        # the reversed direction: the sign rule must turn it back
        changes["features.lines.true"] = {
            "point": list(np.array(true.point) + [0.002, -0.001, 0.001]),
            "direction": list(-np.array(true.direction)),
        }
    else:
        changes["features.points.true"] = (np.array(cfg.features.points.true) + 0.002).tolist()
    changed = cfg.replace(**changes)
    reference = build_system(changed).with_gains(changed.sampled.gain_scale)
    arrays = {
        "M": [reference.camera.M],
        "q0": [reference.q0],
        "q_desired": [np.array(cfg.joints.desired)],
    }
    if lines:
        direction = np.array(changed.features.lines.true.direction)
        arrays["line_point"] = [reference.line_point]
        arrays["line_direction"] = [direction / np.linalg.norm(direction)]
        assert reference.line_direction @ arrays["line_direction"][0] < 0  # from_base turns it
    else:
        arrays["points"] = [reference.points]
    batch = BatchedSystems.from_base(systems[name], **arrays)
    close(batch.theta[0], reference.theta, "theta")
    close(batch.yd[0], reference.yd, "yd")
    if lines:
        close(batch.line_direction[0], reference.line_direction, "line_direction")
    result = simulate_batch(batch, duration=0.3, tolerance_px=TOLERANCE_PX)
    assert_matches(result, 0, reference, reference)


def test_full_gains(systems):
    """A non-diagonal Gamma and K1 (Gamma^-1 applied as a matrix), per-feature and full K3."""
    system = systems["three_points"]
    c = system.controller
    m = c.feature.n_params
    rng = np.random.default_rng(4)
    mixing = np.eye(m) + 0.05 * rng.standard_normal((m, m))
    Gamma = c.law.Gamma[0, 0] * (mixing @ mixing.T)
    K1 = c.K1 + 0.2 * c.K1[0, 0] * np.array([[0, 1, 0], [1, 0, 0], [0, 0, 0]])
    run = dataclasses.replace(
        system, controller=type(c)(c.feature, c.yd, K1, c.B, 2.0 * c.K3, Gamma)
    )
    batch = simulate_batch([run, system], duration=0.3, tolerance_px=TOLERANCE_PX)
    assert batch.info["n_runs"] == 2
    assert_matches(batch, 0, run, run)
    assert_matches(batch, 1, system, system)
    scale = c.K3[0, 0]
    block = BatchedSystems.from_base(system, K3=[scale, 2 * scale])
    close(block.K3[1], 2 * c.K3, "K3 from scalars")
    diagonal = BatchedSystems.from_base(system, K3=[[scale, 3 * scale]] * 2)
    close(diagonal.K3[0], np.kron(np.eye(3), np.diag([scale, 3 * scale])), "K3 repeated")
    full = BatchedSystems.from_base(system, K3=[2 * c.K3], Gamma=[Gamma])
    close(full.K3[0], 2 * c.K3, "K3 full")
    close(full.Gamma_inv[0], np.linalg.inv(Gamma), "Gamma_inv")


def test_from_base_refuses_a_line_whose_fixed_product_changes_sign(systems):
    """As `LineFeature.true_parameters` does: the truth's fixed product must have the
    estimate's sign (a perturbed line direction can flip it)."""
    base = systems["line"]
    rng = np.random.default_rng(0)
    directions = base.line_direction + rng.normal(0.0, 0.6, size=(200, 3))
    directions /= np.linalg.norm(directions, axis=1)[:, None]
    points = base.line_point + rng.normal(0.0, 0.05, size=(200, 3))
    with pytest.raises(SingularEstimateError, match=r"line_direction: run \d+: .*sign"):
        BatchedSystems.from_base(base, line_point=points, line_direction=directions)
    # small perturbations keep the sign, and the batch is built
    batch = BatchedSystems.from_base(
        base, line_point=base.line_point + 1e-3 * rng.normal(size=(5, 3)),
    )  # fmt: skip
    assert len(batch) == 5
