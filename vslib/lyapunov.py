"""The Lyapunov function of the point controller and its derivative (Sec. III.D;
Eqs. (48)-(54)).

``V = (qd^T H qd + sum_s cz_s dy_s^T B dy_s + dtheta^T Gamma dtheta) / 2``          (48)

``Vdot = qd^T (H qdd + Hdot qd / 2) + dtheta^T Gamma dtheta_hat/dt
       + sum_s (cz_s dy_s^T B ydot_s + czdot_s dy_s^T B dy_s / 2)``                  (52)

``Vdot = -qd^T K1 qd - sum_j ep_j^T K3 ep_j``                                         (54)

``cz`` is the scaled depth (Eq. (9)); ``dtheta = theta_hat - theta``. (52) is evaluated
with the plant's acceleration under the applied torque, so comparing it with (54) checks
the regressors, the adaptive law and the controller together. ``V`` needs the truth:
it is a tool for checks, never for control.
"""

from __future__ import annotations

import numpy as np

__all__ = ["lyapunov_function", "lyapunov_along", "FrameTerms"]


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
        """Mask of the frames stored at time ``t``."""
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


def lyapunov_along(system, result):
    """``V`` (48), ``Vdot`` (52) and ``Vdot`` predicted by (54) at every logged sample.

    Works for any feature that provides ``closed_loop_terms`` (points: ``A``, ``cz``,
    ``a``; lines: ``L``, ``|b|``, ``c``, Eqs. (68)-(73)) and ``control_regressor``.

    Returns
    -------
    V, Vdot, Vdot_predicted : ndarray, shape (T,)
    """
    feature, ctrl, arm = system.feature, system.controller, system.arm
    terms = FrameTerms(
        feature, ctrl.K3, result.frame_t, result.frame_t_removed, result.frame_q, result.frame_y
    )
    count = result.t.size
    V = np.empty(count)
    Vdot = np.empty(count)
    predicted = np.empty(count)
    B, K1, Gamma = ctrl.B, ctrl.K1, ctrl.law.Gamma
    for i in range(count):
        t, q, qd, theta_hat = result.t[i], result.q[i], result.qd[i], result.theta_hat[i]
        measured = result.y[i].reshape(-1, feature.error_size)
        error = measured - ctrl.yd
        delta = theta_hat - system.theta
        interaction, depth, depth_rate = feature.closed_loop_terms(q, measured, system.theta)
        inertia = arm.inertia(q)
        V[i] = 0.5 * (
            qd @ inertia @ qd
            + np.sum(depth * np.einsum("si,ij,sj->s", error, B, error))
            + delta @ Gamma @ delta
        )
        predicted[i] = -qd @ K1 @ qd - terms.energy(t, theta_hat)
        # (52): each term from the model, with the plant's acceleration under tau
        qdd = arm.forward_dynamics(q, qd, result.tau[i])
        inertia_dot = np.einsum("kij,k->ij", arm.inertia_derivatives(q), qd)
        feature_rate = (interaction @ qd) / depth[:, None]
        regressor = feature.control_regressor(q, measured, error, B)
        theta_hat_dot = -ctrl.law.apply_inverse(regressor.T @ qd + terms.history_term(t, theta_hat))
        Vdot[i] = (
            qd @ (inertia @ qdd + 0.5 * inertia_dot @ qd)
            + delta @ Gamma @ theta_hat_dot
            + np.sum(depth * np.einsum("si,ij,sj->s", error, B, feature_rate))
            + 0.5 * np.sum((depth_rate @ qd) * np.einsum("si,ij,sj->s", error, B, error))
        )
    return V, Vdot, predicted
