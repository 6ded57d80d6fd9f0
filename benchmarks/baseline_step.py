"""A frozen copy of the point control step as it was before the engine redesign (vslib at
commit 5df22ed): controller (38) + adaptive law (46), checked and unchecked.

The baseline of ``bench_control_step.py`` when the pre-redesign tree is not at hand
(``/tmp/wt``, or ``VSLIB_BASELINE_ROOT``). Same arithmetic, call for call, as the old
``AdaptiveServoController.step`` -> ``PointFeature.control_terms`` -> ``lift_pose`` ->
``inverse_pose_derivatives`` -> ``PaperArm._kinematics``, ``FrameSet.history_term`` and
``AdaptiveLaw.apply_inverse``, with the parameters read from today's objects (the
paper's arm, one or more points, the frame set's sums ``S`` and ``s``). Not for use
outside the benchmark.
"""

from __future__ import annotations

import math

import numpy as np

from vslib.linalg import SKEW_BASIS

N_LIFT = 13


def _as_joint_vector(value, n, name="q"):
    array = np.asarray(value, dtype=float)
    if array.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name}: contains non-finite values {array}")
    return array


def _layout(n_points, shared=True):
    index = np.empty((n_points, 3, N_LIFT), dtype=np.intp)
    fixed = 27 * n_points + 11 if shared else 38 * n_points
    for s in range(n_points):
        start = 27 * s if shared else 38 * s
        offset_omega = 27 * n_points if shared else 38 * s + 27
        for r in range(3):
            index[s, r, :9] = start + 9 * r + np.arange(9)
            index[s, r, 9:12] = offset_omega + 3 * r + np.arange(3)
            index[s, r, 12] = offset_omega + 9 + r if r < 2 else fixed
    return index


class BaselinePointStep:
    """The pre-redesign ``PointController.step`` for a `vslib.control.PointController` on
    the paper's arm (``PaperArm``), frozen.

    Parameters
    ----------
    controller : PointController
        Gains, goal and feature (number of points, sharing, fixed sign) are read from it.
    """

    def __init__(self, controller):
        feature, arm = controller.feature, controller.arm
        self.n = arm.n
        self.n_points = feature.n_points
        self.n_params = feature.n_params
        self.fixed_sign = feature.fixed_sign
        self._index = _layout(feature.n_points, feature.shared)
        self._index_flat = self._index.reshape(-1)
        self._n_phi = self.n_params + 1
        self.lengths = arm.lengths
        self.shoulder_height = arm.shoulder_height
        m2, m3 = arm.masses
        l2, l3 = arm.lengths
        self._g2 = arm.g * (m2 * l2 / 2.0 + m3 * l2)
        self._g23 = arm.g * m3 * l3 / 2.0
        self.yd = controller.yd
        self.K1 = controller.K1
        self.B = controller.B
        gamma = controller.law.Gamma
        diagonal = np.diag(gamma)
        if np.count_nonzero(gamma - np.diag(diagonal)) == 0:
            self._gamma_inv_diag = 1.0 / diagonal
        else:
            self._gamma_inv_diag = None
            self.Gamma_inv = np.linalg.inv(gamma)

    # -- PaperArm -------------------------------------------------------------------
    def _kinematics(self, q):
        c1, s1 = math.cos(q[0]), math.sin(q[0])
        c2, s2 = math.cos(q[1]), math.sin(q[1])
        c23, s23 = math.cos(q[1] + q[2]), math.sin(q[1] + q[2])
        l2, l3 = self.lengths
        reach = l2 * c2 + l3 * c23
        height = self.shoulder_height + l2 * s2 + l3 * s23
        reach2 = l2 * c2
        height2 = self.shoulder_height + l2 * s2
        te = np.array(
            [
                [c1 * c23, -c1 * s23, s1, c1 * reach],
                [s1 * c23, -s1 * s23, -c1, s1 * reach],
                [s23, c23, 0.0, height],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
        dz = height - self.shoulder_height
        dz3 = height - height2
        dr3 = reach - reach2
        jac = np.array(
            [
                [-s1 * reach, -c1 * dz, -c1 * dz3],
                [c1 * reach, -s1 * dz, -s1 * dz3],
                [0.0, reach, dr3],
                [0.0, s1, s1],
                [0.0, -c1, -c1],
                [1.0, 0.0, 0.0],
            ]
        )
        return te, jac

    def _gravity(self, q):
        c2, c23 = math.cos(q[1]), math.cos(q[1] + q[2])
        g3 = self._g23 * c23
        return np.array([0.0, self._g2 * c2 + g3, g3])

    # -- points -----------------------------------------------------------------------
    def _inverse_pose_derivatives(self, q):
        te, jac = self._kinematics(q)
        rotation = te[:3, :3].T
        position = te[:3, 3]
        xi = -rotation @ position
        skews = (jac[3:].T @ SKEW_BASIS).reshape(-1, 3, 3)
        d_rotation = -(rotation @ skews)
        d_xi = (skews @ position - jac[:3].T) @ rotation.T
        return rotation, xi, d_rotation, d_xi

    def _lift_pose(self, q):
        rotation, xi, d_rotation, d_xi = self._inverse_pose_derivatives(q)
        lifted = np.empty(N_LIFT)
        lifted[:9] = rotation.ravel()
        lifted[9:12] = xi
        lifted[12] = 1.0
        d_lifted = np.zeros((N_LIFT, self.n))
        d_lifted[:9] = d_rotation.reshape(self.n, 9).T
        d_lifted[9:12] = d_xi.T
        return lifted, d_lifted

    def _scatter(self, per_point):
        lead = per_point.shape[:-3]
        flat = per_point.reshape(lead + (-1,))
        out = np.zeros(lead + (self._n_phi,))
        if self.n_points == 1:
            out[..., self._index_flat] = flat
        else:
            np.add.at(out, (..., self._index_flat), flat)
        return out[..., :-1], out[..., -1]

    @staticmethod
    def _weights(image, dy, B):
        b_dy = dy @ B.T
        weights = np.empty((image.shape[0], 3))
        weights[:, :2] = b_dy
        weights[:, 2] = np.einsum("si,si->s", 0.5 * dy - image, b_dy)
        return weights

    def _control_terms(self, q, qd, image, yd, theta_hat, B):
        lifted, d_lifted = self._lift_pose(q)
        theta_matrices = np.append(theta_hat, self.fixed_sign)[self._index]
        weights = self._weights(image, image - yd, B)
        visual = -np.einsum("src,cn,sr->n", theta_matrices, d_lifted, weights)
        regressor_qd = self._scatter(-weights[:, :, None] * (d_lifted @ qd)[None, None, :])[0]
        return visual, regressor_qd, theta_matrices[:, 2, :] @ lifted

    def _image(self, y, name="y"):
        image = np.asarray(y, dtype=float)
        if image.size != 2 * self.n_points:
            raise ValueError(f"{name}: expected {2 * self.n_points} image coordinates")
        image = image.reshape(self.n_points, 2)
        if not np.all(np.isfinite(image)):
            raise ValueError(f"{name}: contains non-finite values {image.ravel()}")
        return image

    # -- controller -------------------------------------------------------------------
    def _check(self, q, qd, measurement, theta_hat):
        q = _as_joint_vector(q, self.n, "q")
        qd = _as_joint_vector(qd, self.n, "qd")
        measurement = self._image(measurement)
        theta_hat = np.asarray(theta_hat, dtype=float)
        if theta_hat.shape != (self.n_params,):
            raise ValueError(f"theta_hat: expected shape ({self.n_params},)")
        if not np.all(np.isfinite(theta_hat)):
            raise ValueError("theta_hat: contains non-finite values")
        return q, qd, measurement, theta_hat

    def _apply_inverse(self, vector):
        if self._gamma_inv_diag is not None:
            return self._gamma_inv_diag * vector
        return self.Gamma_inv @ vector

    def step(self, q, qd, y, theta_hat, frames, check=True):
        """``(tau, dtheta_hat/dt, depth_hat)``, as the pre-redesign controller computed it."""
        if check:
            q, qd, y, theta_hat = self._check(q, qd, y, theta_hat)
        visual, regressor_qd, depth_hat = self._control_terms(q, qd, y, self.yd, theta_hat, self.B)
        tau = self._gravity(q) - self.K1 @ qd + visual
        history = frames.S @ theta_hat + frames.s  # FrameSet.history_term
        theta_hat_dot = -self._apply_inverse(regressor_qd + history)
        return tau, theta_hat_dot, depth_hat
