"""The optional compiled kernels (numba, the `fast` extra) against the numpy paths: the
same operations in the same order, so the same bits (`vslib.kernels`)."""

import dataclasses
import os

import numpy as np
import pytest

from vslib import kernels, multirate
from vslib.batched import BatchedSystems, simulate_batch
from vslib.config import load_config
from vslib.experiments import build_system
from vslib.robots import PaperArm

if os.environ.get("VSLIB_REQUIRE_EXTRAS") == "1":  # make test installs the fast extra
    import numba  # noqa: F401
else:
    pytest.importorskip("numba")


def numpy_path(monkeypatch, function):
    """``function()`` with the numpy paths (``VSLIB_NUMBA=0``)."""
    with monkeypatch.context() as patch:
        patch.setenv(kernels.NUMBA_VARIABLE, "0")
        assert kernels.compiled("rk4_hold") is None
        return function()


def compiled_hold(arm, Q, Qd, Tau, period, substeps):
    kernel = kernels.compiled("rk4_hold")
    assert kernel is not None
    Q_out, Qd_out = np.empty_like(Q), np.empty_like(Qd)
    kernel(Q, Qd, Tau, period, substeps, arm.dynamics_constants, Q_out, Qd_out)
    return Q_out, Qd_out


def test_the_compiled_rk4_hold_gives_the_numpy_bits():
    arm = PaperArm()
    rng = np.random.default_rng(11)
    Q, Qd, Tau = (rng.uniform(-3.0, 3.0, size=(200, 3)) for _ in range(3))
    fast = compiled_hold(arm, Q, Qd, Tau, 0.015, 4)
    slow = arm.rk4_hold_batch(Q, Qd, Tau, 0.015, 4)
    for got, expected in zip(fast, slow, strict=True):
        assert np.array_equal(got, expected)
    # and a hold that blows up gives the same non-finite entries
    with np.errstate(all="ignore"):  # as in the batched simulator
        wild = compiled_hold(arm, Q, 1e150 * Qd, Tau, 0.015, 4)
        tame = arm.rk4_hold_batch(Q, 1e150 * Qd, Tau, 0.015, 4)
    assert not np.all(np.isfinite(wild[1]))
    assert np.array_equal(wild[1], tame[1], equal_nan=True)


@pytest.mark.parametrize("name", ["one_point", "three_points", "line"])
def test_the_batched_engine_gives_the_same_bits_with_and_without_numba(monkeypatch, name):
    cfg = load_config(f"data/experiments/{name}.yaml")
    system = build_system(cfg).with_gains(cfg.sampled.gain_scale)
    rng = np.random.default_rng(5)
    theta_hat0 = system.theta_hat0 * (1.0 + 0.02 * rng.standard_normal((80, system.theta.size)))
    batch = BatchedSystems.from_base(system, n_runs=80, theta_hat0=theta_hat0)
    fast = simulate_batch(batch, duration=0.6)
    slow = numpy_path(monkeypatch, lambda: simulate_batch(batch, duration=0.6))
    assert list(fast.status) == list(slow.status)
    for field in ("q_end", "theta_hat_end", "error_trace", "final_error_px"):
        assert np.array_equal(getattr(fast, field), getattr(slow, field), equal_nan=True), field


def test_the_compiled_accelerations_equal_forward_dynamics():
    arm = PaperArm()
    kernel = kernels.compiled("accelerations")
    assert kernel is not None
    rng = np.random.default_rng(3)
    for _ in range(50):
        q, qd, tau = (rng.uniform(-3.0, 3.0, size=3) for _ in range(3))
        fast = kernel(
            q[1], q[2], qd[0], qd[1], qd[2], tau[0], tau[1], tau[2], arm.dynamics_constants
        )
        # other operations than forward_dynamics's (C qd written out): equal to rounding
        np.testing.assert_allclose(fast, arm.forward_dynamics(q, qd, tau), rtol=1e-12, atol=1e-12)


def test_the_analog_joint_loop_with_and_without_numba(monkeypatch):
    system = build_system(load_config("data/experiments/one_point.yaml"))
    calls = []
    kernel = kernels.compiled("accelerations")

    def counted(*args):
        calls.append(1)
        return kernel(*args)

    with monkeypatch.context() as patch:
        patch.setattr(multirate, "compiled", lambda name: counted)
        fast = multirate.simulate_hybrid(system, 0.3, joint_period=0.0)
    assert len(calls) > 1000  # the compiled accelerations ran the loop
    slow = numpy_path(monkeypatch, lambda: multirate.simulate_hybrid(system, 0.3, joint_period=0.0))
    assert fast.status == slow.status == "completed"
    for name in ("q", "qd", "theta_hat", "image_error"):
        np.testing.assert_allclose(getattr(fast, name), getattr(slow, name), rtol=1e-9, atol=1e-12)
    assert not np.array_equal(fast.q, slow.q)  # two routes, not one run twice


def test_non_finite_accelerations_of_the_analog_loop_end_in_a_status(monkeypatch):
    # qd1 = 1e160: the joint torque is finite, the centrifugal term qd1^2 is not
    system = build_system(load_config("data/experiments/one_point.yaml"))
    wild = dataclasses.replace(system, qd0=np.array([1e160, 0.0, 0.0]))
    fast = multirate.simulate_hybrid(wild, 0.3, joint_period=0.0)
    assert fast.status == "non_finite" and "non-finite joint accelerations" in fast.message
    slow = numpy_path(monkeypatch, lambda: multirate.simulate_hybrid(wild, 0.3, joint_period=0.0))
    assert slow.status == "non_finite"
    for name in "t q qd theta_hat y tau depth depth_hat V Vdot Vdot_predicted".split():
        assert np.all(np.isfinite(getattr(fast, name))), name
