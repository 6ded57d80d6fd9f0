"""The Lyapunov function of the controllers and its derivative: for points (Sec. III.D;
Eqs. (48)-(54), below) and for a line (Sec. IV; Eqs. (68)-(73): ``|b|`` in place of
``cz``, the normal's error ``dn`` in place of ``dy``).

``V = (qd^T H qd + sum_s cz_s dy_s^T B dy_s + dtheta^T Gamma dtheta) / 2``          (48)

``Vdot = qd^T (H qdd + Hdot qd / 2) + dtheta^T Gamma dtheta_hat/dt
       + sum_s (cz_s dy_s^T B ydot_s + czdot_s dy_s^T B dy_s / 2)``                  (52)

``Vdot = -qd^T K1 qd - sum_j ep_j^T K3 ep_j``                                         (54)

``cz`` is the scaled depth (Eq. (9)); ``dtheta = theta_hat - theta``. (52) is evaluated
with the plant's acceleration under the applied torque, so comparing it with (54) checks
the regressors, the adaptive law and the controller together. ``V`` needs the truth:
it is a tool for checks, never for control.

Along a run, every term is evaluated for all logged samples at once (`sample_terms`,
`lyapunov_along`): the models' batched methods (``kinematics_batch``,
``control_terms_batch``, ...) take ``(T, ...)`` arrays; a model without them (the pybullet
arms' dynamics) is evaluated sample by sample (`vslib.robots.over_samples`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import numpy as np

from .estimation import LeastSquaresLaw
from .robots import over_samples

__all__ = [
    "lyapunov_function",
    "lyapunov_along",
    "FrameTerms",
    "SampleTerms",
    "sample_terms",
    "controller_gravity",
]


class FrameTerms:
    """Regressors ``(W_j, c_j)`` of every frame in a run's log, with their active times."""

    def __init__(self, feature, K3, frame_t, frame_t_removed, frame_q, frame_y):
        self.K3 = K3
        self.t_added = np.asarray(frame_t, dtype=float)
        self.t_removed = np.asarray(frame_t_removed, dtype=float)
        terms = [
            feature.estimation_terms(np.asarray(q, float), feature.check_measurement(y))
            for q, y in zip(frame_q, frame_y, strict=True)
        ]
        m = feature.n_params
        self.W = np.array([w for w, _ in terms]).reshape(len(terms), feature.n_errors, m)
        self.c = np.array([c * feature.fixed_sign for _, c in terms]).reshape(
            len(terms), feature.n_errors
        )

    def active(self, t):
        """Mask of the frames stored at time ``t``; ``(T, F)`` for an array of times."""
        t = np.asarray(t, dtype=float)[..., None]
        return (self.t_added <= t + 1e-12) & (self.t_removed > t + 1e-12)

    def errors(self, t, theta_hat):
        """Errors ``e_j = W_j theta_hat + c_j`` of the frames active at ``t``, ``(k, m)``."""
        mask = self.active(t)
        return self.W[mask] @ theta_hat + self.c[mask], mask

    def history_term(self, t, theta_hat):
        """``sum_j W_j^T K3 e_j`` at time ``t``."""
        errors, mask = self.errors(t, theta_hat)
        return np.einsum("kem,ef,kf->m", self.W[mask], self.K3, errors)

    def energy(self, t, theta_hat):
        """``sum_j e_j^T K3 e_j`` at time ``t``."""
        errors, _ = self.errors(t, theta_hat)
        return float(np.einsum("ke,ef,kf->", errors, self.K3, errors))

    def runs(self, t):
        """``(rows, mask)`` for each run of consecutive samples of ``t`` with one non-empty
        set of active frames: ``rows`` a slice of the samples, ``mask`` the frames."""
        masks = self.active(t)
        count = masks.shape[0]
        if count == 0 or masks.shape[1] == 0:
            return []
        starts = np.flatnonzero(np.any(masks[1:] != masks[:-1], axis=1)) + 1
        bounds = np.concatenate(([0], starts, [count]))
        return [
            (slice(first, end), masks[first])
            for first, end in zip(bounds[:-1], bounds[1:], strict=True)
            if masks[first].any()
        ]

    def weighted_groups(self, t):
        """``(rows, R, r)`` per run of `runs`: the active frames' ``L^T W_j`` and
        ``L^T c_j`` stacked (``K3 = L L^T``), as `vslib.estimation.FrameSet.weighted_terms`."""
        root = np.linalg.cholesky(self.K3).T
        m = self.W.shape[2]
        return [
            (
                rows,
                np.einsum("ab,kbm->kam", root, self.W[mask]).reshape(-1, m),
                (self.c[mask] @ root.T).ravel(),
            )
            for rows, mask in self.runs(t)
        ]

    def batch(self, t, theta_hat):
        """`history_term` and `energy` at every sample, grouped by the set of active frames.

        The set changes only when a frame is added or removed, so each run of samples with
        one set is evaluated at once: ``e_j = W_j theta_hat + c_j`` frame by frame
        (not from the sums of `vslib.estimation.FrameSet`, whose expansion cancels large
        terms near the truth), ``sum_j W_j^T K3 e_j`` (46) and ``sum_j e_j^T K3 e_j`` (54).

        Parameters
        ----------
        t : array_like, shape (T,)
        theta_hat : array_like, shape (T, n_params)

        Returns
        -------
        history : ndarray, shape (T, n_params)
        energy : ndarray, shape (T,)
        """
        theta_hat = np.asarray(theta_hat, dtype=float)
        count, m = theta_hat.shape
        history = np.zeros((count, m))
        energy = np.zeros(count)
        for rows, mask in self.runs(t):
            first, end = rows.start, rows.stop
            W = self.W[mask].reshape(-1, m)  # (k e, m)
            errors = (theta_hat[rows] @ W.T).reshape(end - first, -1, self.K3.shape[0])
            errors += self.c[mask]
            weighted = errors @ self.K3.T  # (K3 e_j) per frame
            history[rows] = weighted.reshape(end - first, -1) @ W
            energy[rows] = np.einsum("tke,tke->t", errors, weighted)
        return history, energy


def lyapunov_function(system, q, qd, theta_hat):
    """``V`` of Eq. (48) (Eq. (68) for lines) at one state, with the true parameters."""
    feature, ctrl = system.feature, system.controller
    measured, _ = system.measure(q)
    error = measured - ctrl.yd
    depth = np.atleast_1d(feature.depth(q, system.theta))
    delta = theta_hat - system.theta
    kinetic = qd @ system.arm.inertia(q) @ qd
    visual = float(np.sum(depth * np.einsum("si,ij,sj->s", error, ctrl.B, error)))
    return 0.5 * (kinetic + visual + delta @ ctrl.law.Gamma @ delta)


@dataclass
class SampleTerms:
    """The per-sample terms of a run that the post-processing shares, each ``(T, ...)``.

    ``measured`` ``(T, S, e)`` the true features (``e`` = 2 for a point, 3 for a line's
    normal); ``visual`` ``(T, n)``, ``regressor_qd`` ``(T, m)`` and ``depth_hat``
    ``(T, S)`` the controller's terms (``control_terms``) at the estimate; ``interaction``
    ``(T, S, e, n)``, ``depth`` ``(T, S)`` and ``depth_rate`` ``(T, S, n)`` the true
    closed-loop terms (``closed_loop_terms``: ``A``, ``cz``, ``a`` for points; ``L``,
    ``|b|``, ``c`` for a line).
    """

    measured: np.ndarray
    visual: np.ndarray
    regressor_qd: np.ndarray
    depth_hat: np.ndarray
    interaction: np.ndarray
    depth: np.ndarray
    depth_rate: np.ndarray


def _batched(model, name, per_sample, *arrays):
    """``model.<name>_batch(*arrays)`` if the model has it, else ``per_sample`` row by row."""
    batched = getattr(model, f"{name}_batch", None)
    if batched is not None:
        return batched(*arrays)
    return over_samples(per_sample, *arrays)


def sample_terms(system, q, qd, theta_hat, measured=None):
    """The `SampleTerms` of the states ``(q, qd, theta_hat)`` (each ``(T, ...)``, ``T >= 1``).

    ``measured`` (``(T, S, e)``) defaults to the system's true measurement at ``q``. A
    controller with a ``visual_terms_batch(Q, Qd, measured, theta_hat)`` method gives the
    controller terms itself (a law that is not (38)/(62): the classical IBVS baseline).
    """
    feature, ctrl = system.feature, system.controller
    if measured is None:
        measured = _batched(system, "measure", system.measure, q)[0]
    own_terms = getattr(ctrl, "visual_terms_batch", None)
    if own_terms is not None:
        # a controller whose torque is not the feature's law (38)/(62), e.g.
        # vslib.control.ClassicalIBVSController: G - K1 qd + visual is its torque
        control = own_terms(q, qd, measured, theta_hat)
    elif hasattr(feature, "control_terms_batch"):
        control = feature.control_terms_batch(q, qd, measured, ctrl.yd, theta_hat, ctrl.B)
    else:
        control = over_samples(
            lambda q_, qd_, y_, theta_: feature.control_terms(q_, qd_, y_, ctrl.yd, theta_, ctrl.B),
            *(q, qd, measured, theta_hat),
        )
    if hasattr(feature, "closed_loop_terms_batch"):
        closed_loop = feature.closed_loop_terms_batch(q, measured, system.theta)
    else:
        closed_loop = over_samples(
            lambda q_, y_: feature.closed_loop_terms(q_, y_, system.theta), q, measured
        )
    visual, regressor_qd, depth_hat = control
    return SampleTerms(
        measured, visual, regressor_qd, np.reshape(depth_hat, (len(q), -1)), *closed_loop
    )


def controller_gravity(ctrl, arm, q):
    """``G(q)`` of the controller (its ``gravity``) at every row of ``q`` (T, n): the arm's
    ``gravity_batch`` when the controller uses the arm's own model (the default), else its
    ``gravity`` sample by sample."""
    gravity = ctrl.gravity
    batched = getattr(arm, "gravity_batch", None)
    if (
        batched is not None
        and isinstance(gravity, partial)
        and gravity.func == arm.gravity
        and not gravity.args
    ):
        return batched(q)
    return over_samples(gravity, q)


def _quadratic(left, B, right):
    """``left_s^T B right_s`` for ``(T, S, e)`` arrays: ``(T, S)``."""
    return np.einsum("tsj,tsj->ts", left @ B, right)


def lyapunov_along(system, result, terms=None):
    """``V`` (48), ``Vdot`` (52) and ``Vdot`` predicted by (54) at every logged sample.

    Works for any feature that provides ``closed_loop_terms`` (points: ``A``, ``cz``,
    ``a``; lines: ``L``, ``|b|``, ``c``, Eqs. (68)-(73)) and ``control_terms`` (``Yp^T qd``),
    batched over the samples when it has ``*_batch`` methods; the dynamics likewise.

    Parameters
    ----------
    system : PointServoSystem or LineServoSystem
    result : SimulationResult
        Its ``t, q, qd, theta_hat, y, tau`` and frame log are used.
    terms : SampleTerms, optional
        The per-sample terms of ``result`` if already computed (`sample_terms` with
        ``measured`` from ``result.y``).

    Returns
    -------
    V, Vdot, Vdot_predicted : ndarray, shape (T,)
    """
    system.check_run(result)
    feature, ctrl, arm = system.feature, system.controller, system.arm
    count = result.t.size
    if count == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    q, qd, theta_hat = result.q, result.qd, result.theta_hat
    if terms is None:
        measured = result.y.reshape(count, -1, feature.error_size)
        terms = sample_terms(system, q, qd, theta_hat, measured)
    frames = FrameTerms(
        feature, ctrl.K3, result.frame_t, result.frame_t_removed, result.frame_q, result.frame_y
    )
    history, energy = frames.batch(result.t, theta_hat)
    B, K1, Gamma = ctrl.B, ctrl.K1, ctrl.law.Gamma
    error = terms.measured - ctrl.yd  # (T, S, e)
    delta = theta_hat - system.theta
    depth = terms.depth
    inertia = _batched(arm, "inertia", arm.inertia, q)
    visual_energy = _quadratic(error, B, error)  # (T, S)
    kinetic = np.einsum("ti,ti->t", (inertia @ qd[:, :, None])[:, :, 0], qd)
    V = 0.5 * (
        kinetic
        + np.sum(depth * visual_energy, axis=1)
        + np.einsum("ti,ti->t", delta @ Gamma, delta)
    )
    # (52): each term from the model, with the plant's acceleration under tau
    qdd = _batched(
        arm,
        "forward_dynamics",
        lambda q_, qd_, tau_: arm.forward_dynamics(q_, qd_, tau_, check=False),
        q,
        qd,
        result.tau,
    )
    inertia_dot = np.einsum(
        "tkij,tk->tij", _batched(arm, "inertia_derivatives", arm.inertia_derivatives, q), qd
    )
    feature_rate = (terms.interaction @ qd[:, None, :, None])[..., 0] / depth[..., None]
    groups = frames.weighted_groups(result.t) if isinstance(ctrl.law, LeastSquaresLaw) else []
    theta_hat_dot = ctrl.law.rate_batch(terms.regressor_qd, history, theta_hat, groups)
    predicted = -np.einsum("ti,ti->t", qd @ K1, qd) - ctrl.law.frame_dissipation_batch(
        energy, theta_hat, groups
    )
    excitation = getattr(system, "excitation", None)
    if excitation is not None:  # its power qd^T tau_x (vslib.excitation)
        torque = excitation.torque_batch(result.t, q, terms.measured, ctrl, theta_hat)
        predicted = predicted + np.einsum("ti,ti->t", qd, torque)
    power = (inertia @ qdd[:, :, None] + 0.5 * inertia_dot @ qd[:, :, None])[:, :, 0]
    depth_rate = np.einsum("tsn,tn->ts", terms.depth_rate, qd)
    Vdot = (
        np.einsum("ti,ti->t", qd, power)
        + np.einsum("ti,ti->t", delta @ Gamma, theta_hat_dot)
        + np.sum(depth * _quadratic(error, B, feature_rate), axis=1)
        + 0.5 * np.sum(depth_rate * visual_energy, axis=1)
    )
    return V, Vdot, predicted


def lyapunov_terms(system, result):
    """The three terms of ``V`` (48) (Eq. (68) for a line) at every logged sample.

    ``V = kinetic + image + parameter``, with

    - ``kinetic = qd^T H(q) qd / 2``,
    - ``image = sum_s cz_s dy_s^T B dy_s / 2``: the depth-weighted image term (``cz``
      the scaled depth (9) of point ``s``; for a line ``|b| dn^T B dn / 2``, Eq. (68)),
    - ``parameter = dtheta^T Gamma dtheta / 2`` with ``dtheta = theta_hat - theta``.

    The depth is the true one (``closed_loop_terms`` of the feature, as in
    `lyapunov_along`) and the image error is that of the logged measurement ``result.y``,
    so the sum equals ``result.V`` to round-off.

    Parameters
    ----------
    system : PointServoSystem or LineServoSystem
        The system that produced ``result`` (its true ``theta``, ``B``, ``Gamma``, arm).
    result : SimulationResult
        Its ``q, qd, theta_hat, y`` are used.

    Returns
    -------
    dict of str to ndarray, shape (T,)
        ``"kinetic"``, ``"image"`` and ``"parameter"``.
    """
    system.check_run(result)
    feature, ctrl, arm = system.feature, system.controller, system.arm
    count = result.t.size
    if count == 0:
        return {"kinetic": np.zeros(0), "image": np.zeros(0), "parameter": np.zeros(0)}
    q, qd = np.asarray(result.q, dtype=float), np.asarray(result.qd, dtype=float)
    measured = np.asarray(result.y, dtype=float).reshape(count, -1, feature.error_size)
    if hasattr(feature, "closed_loop_terms_batch"):
        depth = feature.closed_loop_terms_batch(q, measured, system.theta)[1]
    else:
        depth = over_samples(
            lambda q_, y_: feature.closed_loop_terms(q_, y_, system.theta)[1], q, measured
        )
    depth = np.reshape(depth, (count, -1))
    error = measured - ctrl.yd
    inertia = _batched(arm, "inertia", arm.inertia, q)
    delta = np.asarray(result.theta_hat, dtype=float) - system.theta
    return {
        "kinetic": 0.5 * np.einsum("ti,tij,tj->t", qd, inertia, qd),
        "image": 0.5 * np.sum(depth * _quadratic(error, ctrl.B, error), axis=1),
        "parameter": 0.5 * np.einsum("ti,ij,tj->t", delta, ctrl.law.Gamma, delta),
    }
