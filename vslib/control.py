"""The adaptive image-based controllers for points and lines, side by side
(Sec. III.B, III.E, IV.A-B; Eqs. (38), (46), (61), (62), (66)).

``tau = G(q) - K1 qd - sum_s (A_hat_s^T + a_hat_s dy_s^T / 2) B dy_s``        (38), (61)

``dtheta_hat/dt = -Gamma^-1 (Yp^T qd + sum_j Wp_j^T K3 ep_j)``                 (46)

``tau = G(q) - K1 qd - (L_hat^T + c_hat^T dn^T / 2) B dn``                     (62)

``dtheta_hat/dt = -Gamma^-1 (Yl^T qd + sum_j Wl_j^T K3 el_j)``                 (66)

Both use one pass over the kinematics. With ``w_s = D(y_s)^T B dy_s + e3 dy_s^T B dy_s/2``
the visual torque is ``-sum_s dh/dq^T Theta_hat_s^T w_s`` and ``Yp^T qd`` has the entries
``-w_s[r] (dh/dq qd)[c]`` in the ``Theta`` layout (see `vslib.points`), so neither ``A_hat``
nor ``Yp`` is formed explicitly in the control step; the line controller works the same
way (`vslib.lines.LineFeature.control_terms`).
"""

from __future__ import annotations

from functools import partial

import numpy as np

from .errors import GainError, ShapeError
from .estimation import AdaptiveLaw, feature_gain
from .gains import as_gain
from .linalg import as_joint_vector

__all__ = ["AdaptiveServoController", "PointController", "LineController"]


class AdaptiveServoController:
    """What the point (38) and line (62) controllers share: gains, input checks, the
    adaptive law (46)/(66) and the step.

    ``tau = G(q) - K1 qd + tau_visual``, ``dtheta_hat/dt = -Gamma^-1 (Y^T qd + sum_j W_j^T K3
    e_j)``. Subclasses provide ``_visual(q, qd, measurement, theta_hat)`` returning
    ``(tau_visual, Y^T qd, depth_hat)`` from one pass over the kinematics.

    Parameters
    ----------
    feature : PointFeature or LineFeature
    yd : array_like
        Desired feature values (image points or the image-line normal).
    K1 : float or array_like
        Joint damping, positive definite ``n x n`` (scalar means ``K1 I``).
    B : float or array_like
        Image-error gain, positive definite, of the size of one feature's error.
    K3 : float or array_like
        Weight of the stored frames' errors (one feature's size, repeated, or full).
    Gamma : float or array_like
        Estimator gain, positive definite ``n_params x n_params``.
    gravity : callable, optional
        ``G(q)``; default the arm's own model (the paper assumes ``G`` is known).
    """

    #: Name of the goal in error messages.
    _goal_name = "yd"

    def __init__(self, feature, yd, K1, B, K3, Gamma, gravity=None):
        self.feature = feature
        self.arm = feature.arm
        self.n = feature.n
        self.yd = feature.check_measurement(yd, self._goal_name)
        self.K1 = as_gain(K1, self.n, "K1")
        self.B = as_gain(B, feature.error_size, "B")
        self.K3 = feature_gain(K3, feature, "K3")
        self.law = AdaptiveLaw(Gamma, feature.n_params)
        self.gravity = gravity if gravity is not None else partial(self.arm.gravity, check=False)

    def with_gains(self, scale):
        """A copy with ``K1``, ``B``, ``K3`` and ``Gamma`` all multiplied by ``scale``."""
        if not scale > 0:
            raise GainError(f"gain scale must be positive, got {scale}")
        return type(self)(
            self.feature,
            self.yd,
            scale * self.K1,
            scale * self.B,
            scale * self.K3,
            scale * self.law.Gamma,
            gravity=self.gravity,
        )

    def with_visual_gains(self, scale):
        """A copy with ``B``, ``K3`` and ``Gamma`` multiplied by ``scale``, ``K1`` kept.

        A stiffer image term under the same damping; the adaptation keeps its pace relative
        to the visual torque (``Yp`` scales with ``B``, the history term with ``K3``).
        """
        if not scale > 0:
            raise GainError(f"gain scale must be positive, got {scale}")
        return type(self)(
            self.feature,
            self.yd,
            self.K1,
            scale * self.B,
            scale * self.K3,
            scale * self.law.Gamma,
            gravity=self.gravity,
        )

    def _check(self, q, qd, measurement, theta_hat):
        q = as_joint_vector(q, self.n, "q")
        qd = as_joint_vector(qd, self.n, "qd")
        measurement = self.feature.check_measurement(measurement)
        theta_hat = np.asarray(theta_hat, dtype=float)
        if theta_hat.shape != (self.feature.n_params,):
            raise ShapeError(
                f"theta_hat: expected shape ({self.feature.n_params},), got {theta_hat.shape}"
            )
        if not np.isfinite(theta_hat).all():
            raise ShapeError("theta_hat: contains non-finite values")
        return q, qd, measurement, theta_hat

    def _visual(self, q, qd, measurement, theta_hat):
        return self.feature.control_terms(q, qd, measurement, self.yd, theta_hat, self.B)

    def joint_torque(self, q, qd, check=True):
        """The joint-loop part ``G(q) - K1 qd`` of (38)/(62), shape ``(n,)``.

        What a servo drive can recompute at its own rate from the joint readings alone
        (`vslib.multirate`); `torque` is this plus the visual part of `torque_split`.
        """
        if check:
            q = as_joint_vector(q, self.n, "q")
            qd = as_joint_vector(qd, self.n, "qd")
        return self.gravity(q) - self.K1 @ qd

    def torque_split(self, q, qd, y, theta_hat, check=True):
        """``(joint, visual)``: the joint-loop part ``G(q) - K1 qd`` and the image part
        ``-sum_s (A_hat_s^T + a_hat_s dy_s^T / 2) B dy_s`` of (38)/(61) (``-(L_hat^T +
        c_hat^T dn^T / 2) B dn`` of (62)); their sum is `torque`."""
        if check:
            q, qd, y, theta_hat = self._check(q, qd, y, theta_hat)
        return self.joint_torque(q, qd, check=False), self._visual(q, qd, y, theta_hat)[0]

    def torque(self, q, qd, y, theta_hat, check=True):
        """Joint torque, shape ``(n,)``: Eq. (38)/(61) for points, Eq. (62) for a line.

        ``check=False`` skips the input checks (arrays of the right shape and dtype).
        """
        joint, visual = self.torque_split(q, qd, y, theta_hat, check=check)
        return joint + visual

    def step(self, q, qd, y, theta_hat, frames, check=True):
        """One control step: ``(tau, dtheta_hat/dt, depth_hat)``, Eqs. (38)/(62), (46)/(66).

        Parameters
        ----------
        q, qd : array_like, shape (n,)
            Measured joint angles and velocities.
        y : array_like
            Measured features: image points ``(2,)`` or ``(S, 2)``, or a normal ``(3,)``.
        theta_hat : array_like, shape (n_params,)
            Current estimate.
        frames : FrameSet
            The stored frames of the estimator.
        check : bool, optional
            Check the inputs (default). The simulators pass arrays they made themselves
            (float, the right shapes, a measurement as the feature's ``check_measurement``
            returns it) and skip the checks with ``check=False``.

        Returns
        -------
        tau : ndarray, shape (n,)
        theta_hat_dot : ndarray, shape (n_params,)
        depth_hat : ndarray
            The estimated scaled depths (``Theta_hat_3 h`` per point, ``|b_hat|`` for a
            line); the simulator stops when one is not positive.
        """
        if check:
            q, qd, y, theta_hat = self._check(q, qd, y, theta_hat)
        visual, regressor_qd, depth_hat = self._visual(q, qd, y, theta_hat)
        tau = self.gravity(q) - self.K1 @ qd + visual
        theta_hat_dot = -self.law.apply_inverse(regressor_qd + frames.history_term(theta_hat))
        return tau, theta_hat_dot, depth_hat


class PointController(AdaptiveServoController):
    """Adaptive controller (38)/(61) and adaptive law (46) for ``S`` image points.

    Parameters
    ----------
    feature : PointFeature
    yd : array_like
        Desired image points, ``(2,)`` or ``(S, 2)`` (pixels).
    K1 : float or array_like
        Joint damping, positive definite ``n x n`` (scalar means ``K1 I``).
    B : float or array_like
        Image-error gain, positive definite ``2 x 2`` (the same for every point).
    K3 : float or array_like
        Weight of the stored frames' projection errors, ``2 x 2``.
    Gamma : float or array_like
        Estimator gain, positive definite ``n_params x n_params``.
    gravity : callable, optional
        ``G(q)``; default the arm's own model (the paper assumes ``G`` is known).

    Examples
    --------
    >>> from vslib.robots import PaperArm
    >>> from vslib.points import PointFeature
    >>> ctrl = PointController(PointFeature(PaperArm()), [320.0, 240.0], 40, 1e-5, 1e-3, 5000)
    >>> ctrl.K1.shape, ctrl.law.Gamma.shape
    ((3, 3), (38, 38))
    """


class LineController(AdaptiveServoController):
    """Adaptive controller (62) and adaptive law (66) for one image line.

    ``tau = G(q) - K1 qd - (L_hat^T + c_hat^T dn^T / 2) B dn``, ``dn = n - nd``. With
    ``w = (I - n n^T) B dn + n dn^T B dn / 2`` the visual torque is
    ``-dh/dq^T Theta_hat^T w`` and ``Yl^T qd`` has the entries ``-w[r] (dh/dq qd)[c]`` in the
    ``Theta`` layout, so neither ``L_hat`` nor ``Yl`` is formed in the control step.

    Parameters
    ----------
    feature : LineFeature
    nd : array_like, shape (3,)
        Desired image-line normal (unit, with the convention of the measured ``n``).
    K1 : float or array_like
        Joint damping, ``n x n``.
    B : float or array_like
        Image-error gain, ``3 x 3``.
    K3 : float or array_like
        Weight of the stored frames' errors, ``3 x 3``.
    Gamma : float or array_like
        Estimator gain, ``n_params x n_params``.
    gravity : callable, optional
        ``G(q)``; default the arm's own model.
    """

    _goal_name = "nd"

    def __init__(self, feature, nd, K1, B, K3, Gamma, gravity=None):
        super().__init__(feature, nd, K1, B, K3, Gamma, gravity=gravity)

    @property
    def nd(self):
        """Desired normal, shape (3,)."""
        return self.yd[0]
