"""A per-sample reference of the post-processing of a run (the loops that
`vslib.simulate.assemble_result` and `vslib.lyapunov.lyapunov_along` ran before they were
batched over the samples).

Not part of the library (which has one copy of the math, batched): kept here as the
reference of ``tests/test_batch.py`` and as the baseline post-processing of
``bench_control_step.py``. Sample by sample, it calls only the per-sample public methods
of the models: ``system.measure``, ``feature.control_terms``, ``feature.depth``,
``feature.closed_loop_terms``, ``feature.control_regressor``, ``arm.inertia``,
``arm.forward_dynamics``, ``arm.inertia_derivatives``, and `vslib.lyapunov.FrameTerms`
one time at a time.
"""

from __future__ import annotations

import numpy as np

from vslib.lyapunov import FrameTerms
from vslib.simulate import SimulationResult


def post_process(system, t, q, qd, theta_hat, frame_log, applied=None):
    """Logged arrays of a run, sample by sample.

    Parameters
    ----------
    system : PointServoSystem or LineServoSystem
    t : ndarray, shape (T,)
    q, qd, theta_hat : ndarray, shape (T, ...)
    frame_log : tuple
        ``(frame_t, frame_t_removed, frame_q, frame_y)`` of the run.
    applied : ndarray, optional
        Torques the plant received (replace ``tau`` on their samples), as in
        `vslib.simulate.assemble_result`.

    Returns
    -------
    dict
        ``y, tau, depth, depth_hat, V, Vdot, Vdot_predicted``.
    """
    feature, ctrl, arm = system.feature, system.controller, system.arm
    count, n = t.size, arm.n
    image = np.empty((count, feature.n_errors))
    tau = np.empty((count, n))
    depth = np.empty((count, feature.n_features))
    depth_hat = np.empty((count, feature.n_features))
    with np.errstate(all="ignore"):
        for i in range(count):
            measured, _ = system.measure(q[i])
            image[i] = measured.ravel()
            visual, _, estimated = feature.control_terms(
                q[i], qd[i], measured, ctrl.yd, theta_hat[i], ctrl.B
            )
            tau[i] = ctrl.gravity(q[i]) - ctrl.K1 @ qd[i] + visual
            depth_hat[i] = estimated
            depth[i] = feature.depth(q[i], system.theta)
    if applied is not None and len(applied):
        tau[: len(applied)] = applied
    with np.errstate(all="ignore"):
        V, Vdot, predicted = lyapunov_per_sample(system, t, q, qd, theta_hat, image, tau, frame_log)
    return {
        "y": image,
        "tau": tau,
        "depth": depth,
        "depth_hat": depth_hat,
        "V": V,
        "Vdot": Vdot,
        "Vdot_predicted": predicted,
    }


def lyapunov_per_sample(system, t, q, qd, theta_hat, y, tau, frame_log):
    """``V`` (48), ``Vdot`` (52) and ``Vdot`` of (54) at every sample, one at a time."""
    feature, ctrl, arm = system.feature, system.controller, system.arm
    terms = FrameTerms(feature, ctrl.K3, *frame_log)
    count = t.size
    V = np.empty(count)
    Vdot = np.empty(count)
    predicted = np.empty(count)
    B, K1, Gamma = ctrl.B, ctrl.K1, ctrl.law.Gamma
    for i in range(count):
        measured = y[i].reshape(-1, feature.error_size)
        error = measured - ctrl.yd
        delta = theta_hat[i] - system.theta
        interaction, depth, depth_rate = feature.closed_loop_terms(q[i], measured, system.theta)
        inertia = arm.inertia(q[i])
        V[i] = 0.5 * (
            qd[i] @ inertia @ qd[i]
            + np.sum(depth * np.einsum("si,ij,sj->s", error, B, error))
            + delta @ Gamma @ delta
        )
        predicted[i] = -qd[i] @ K1 @ qd[i] - terms.energy(t[i], theta_hat[i])
        qdd = arm.forward_dynamics(q[i], qd[i], tau[i], check=False)
        inertia_dot = np.einsum("kij,k->ij", arm.inertia_derivatives(q[i]), qd[i])
        feature_rate = (interaction @ qd[i]) / depth[:, None]
        regressor = feature.control_regressor(q[i], measured, error, B)
        history = terms.history_term(t[i], theta_hat[i])
        theta_hat_dot = -ctrl.law.apply_inverse(regressor.T @ qd[i] + history)
        Vdot[i] = (
            qd[i] @ (inertia @ qdd + 0.5 * inertia_dot @ qd[i])
            + delta @ Gamma @ theta_hat_dot
            + np.sum(depth * np.einsum("si,ij,sj->s", error, B, feature_rate))
            + 0.5 * np.sum((depth_rate @ qd[i]) * np.einsum("si,ij,sj->s", error, B, error))
        )
    return V, Vdot, predicted


def post_process_result(system, result, applied=None):
    """`post_process` of a `vslib.simulate.SimulationResult`'s states and frame log."""
    frame_log = (result.frame_t, result.frame_t_removed, result.frame_q, result.frame_y)
    return post_process(system, result.t, result.q, result.qd, result.theta_hat, frame_log, applied)


def assemble_per_sample(system, frames, t, states, status, message, mode, wall, applied=None):
    """A drop-in for `vslib.simulate.assemble_result` with the per-sample post-processing
    (the benchmark's baseline run: the same loop, the old post-processing; samples that
    are not finite are not dropped)."""
    n = system.arm.n
    q, qd, theta_hat = states[:, :n], states[:, n : 2 * n], states[:, 2 * n :]
    frame_log = frames.log_arrays()
    arrays = post_process(system, t, q, qd, theta_hat, frame_log, applied)
    return SimulationResult(
        t=t,
        q=q,
        qd=qd,
        theta_hat=theta_hat,
        yd=system.controller.yd.ravel().copy(),
        frame_t=frame_log[0],
        frame_t_removed=frame_log[1],
        frame_q=frame_log[2],
        frame_y=frame_log[3],
        status=status,
        message=message,
        mode=mode,
        wall_time_s=wall,
        **arrays,
    )


def ranks_per_sample(system, result):
    """`vslib.checks.ranks_along` one sample at a time: the smallest rank over the points
    of ``A`` (``feature.interaction_matrix``) and of ``d(R x + xi)/dq``
    (``feature.point_jacobian``) at each logged sample."""
    feature, n = system.feature, system.arm.n
    rank_a = np.empty(result.t.size, dtype=int)
    rank_x = np.empty(result.t.size, dtype=int)
    for i, q in enumerate(result.q):
        interaction = feature.interaction_matrix(q, result.y[i], system.theta).reshape(-1, 2, n)
        rank_a[i] = min(np.linalg.matrix_rank(block) for block in interaction)
        jac = np.reshape(feature.point_jacobian(q, system.points), (-1, 3, n))
        rank_x[i] = min(np.linalg.matrix_rank(block) for block in jac)
    return rank_a, rank_x


def random_frames_one_at_a_time(system, n_frames, rng, spread=0.3):
    """`vslib.checks.random_frames` one candidate at a time: ``q0 + U(-spread, spread)``
    drawn from ``rng``, kept when every point is in front of the camera and in the image."""
    frame_q, frame_y = [], []
    while len(frame_q) < n_frames:
        q = system.q0 + rng.uniform(-spread, spread, size=system.arm.n)
        image, depth = system.measure(q)
        if np.all(depth > 0) and system.image_clearance(image) >= 0:
            frame_q.append(q)
            frame_y.append(image)
    return np.array(frame_q), np.array(frame_y)
