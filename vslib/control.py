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

import copy
from functools import partial

import numpy as np

from .errors import GainError, ShapeError
from .estimation import AdaptiveLaw, feature_gain
from .gains import as_gain
from .linalg import as_joint_vector, skew

__all__ = [
    "AdaptiveServoController",
    "PointController",
    "LineController",
    "FrozenLaw",
    "FrozenEstimateController",
    "CalibratedController",
    "ClassicalIBVSController",
    "point_interaction_matrix",
    "nearest_rotation",
    "IBVS_MAPPINGS",
    "IBVS_DEPTHS",
]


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
    Gamma : float, array_like or AdaptiveLaw
        Estimator gain, positive definite ``n_params x n_params``, or an adaptive law of
        `vslib.estimation` (`AdaptiveLaw`, `LeastSquaresLaw`) with its own ``Gamma``.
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
        if isinstance(Gamma, AdaptiveLaw):  # a law of vslib.estimation, Gamma included
            if Gamma.n_params != feature.n_params:
                raise GainError(
                    f"Gamma: the law has {Gamma.n_params} parameters, the feature"
                    f" {feature.n_params}"
                )
            self.law = Gamma
        else:
            self.law = AdaptiveLaw(Gamma, feature.n_params)
        self.gravity = gravity if gravity is not None else partial(self.arm.gravity, check=False)

    def with_gains(self, scale):
        """A copy with ``K1``, ``B``, ``K3`` and ``Gamma`` all multiplied by ``scale``."""
        if not scale > 0:
            raise GainError(f"gain scale must be positive, got {scale}")
        return self._scaled(scale, scale)

    def with_visual_gains(self, scale):
        """A copy with ``B``, ``K3`` and ``Gamma`` multiplied by ``scale``, ``K1`` kept.

        A stiffer image term under the same damping; the adaptation keeps its pace relative
        to the visual torque (``Yp`` scales with ``B``, the history term with ``K3``).
        """
        if not scale > 0:
            raise GainError(f"gain scale must be positive, got {scale}")
        return self._scaled(1.0, scale)

    def _scaled(self, damping_scale, visual_scale):
        """A shallow copy with ``K1`` times ``damping_scale`` and ``B``, ``K3``, ``Gamma``
        times ``visual_scale`` (everything else, e.g. a calibrated ``theta`` or the kind of
        adaptive law, kept)."""
        new = copy.copy(self)
        new.K1 = damping_scale * self.K1
        new.B = visual_scale * self.B
        new.K3 = visual_scale * self.K3
        new.law = self.law.scaled(visual_scale)
        return new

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
        theta_hat_dot = self.law.rate(regressor_qd, frames, theta_hat, check=False)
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


# -- baselines (notebook 06): the same protocol, no learning or no model ----------------
class FrozenLaw(AdaptiveLaw):
    """The adaptive law (46)/(66) switched off: ``Gamma^-1 = 0`` exactly, so
    ``dtheta_hat/dt = 0`` whatever the regressors (not a huge ``Gamma``, whose inverse
    would still move the estimate by round-off).

    ``Gamma`` is kept as given: it only weighs the (constant) parameter term of ``V``
    (48) that `vslib.lyapunov` evaluates along a run.
    """

    def __init__(self, Gamma, n_params):
        super().__init__(Gamma, n_params)
        self._gamma_inv_diag = np.zeros(n_params)
        self.Gamma_inv = np.zeros((n_params, n_params))

    def apply_inverse(self, vector):
        """``0 * vector``: zeros of the shape of ``vector``."""
        return np.zeros_like(np.asarray(vector, dtype=float))

    def apply_inverse_batch(self, vectors):
        """Zeros of the shape of ``vectors`` (T, n_params)."""
        return np.zeros_like(np.asarray(vectors, dtype=float))


class FrozenEstimateController(AdaptiveServoController):
    """The depth-independent controller (38)/(62) with the estimate frozen at
    ``theta_hat(0)``: ``Gamma^-1 = 0`` in (46)/(66) (`FrozenLaw`).

    ``tau = G(q) - K1 qd - sum_s (A_hat_s^T + a_hat_s dy_s^T / 2) B dy_s`` with
    ``A_hat, a_hat`` of the initial, wrong estimate for the whole run: what the adaptive
    controller does when it learns nothing. Points or a line, whichever ``feature`` is.

    Parameters
    ----------
    feature, yd, K1, B, K3, Gamma, gravity :
        As `PointController` (``yd`` the line's ``nd`` for a `LineFeature`). ``Gamma``
        only weighs the constant parameter term of ``V`` (48).
    """

    def __init__(self, feature, yd, K1, B, K3, Gamma, gravity=None):
        super().__init__(feature, yd, K1, B, K3, Gamma, gravity=gravity)
        self.law = FrozenLaw(self.law.Gamma, feature.n_params)

    @property
    def nd(self):
        """Desired image-line normal, shape (3,), when the feature is a line."""
        if self.feature.error_size != 3:
            raise AttributeError("nd: this controller servoes points (its goal is yd)")
        return self.yd[0]

    def step(self, q, qd, y, theta_hat, frames, check=True):
        """``(tau, 0, depth_hat)``: the torque (38)/(62) at ``theta_hat``, no update."""
        if check:
            q, qd, y, theta_hat = self._check(q, qd, y, theta_hat)
        visual, _, depth_hat = self._visual(q, qd, y, theta_hat)
        tau = self.gravity(q) - self.K1 @ qd + visual
        return tau, np.zeros(self.feature.n_params), depth_hat


class CalibratedController(FrozenEstimateController):
    """The depth-independent controller (38)/(62) with the true parameters ``theta``
    and no update: the ideal that the adaptive controller should approach.

    Whatever estimate the simulator passes, the torque uses ``theta`` (build the system
    with ``theta_hat0 = theta`` so that the logged estimate says so too:
    `vslib.baselines.build_baseline`).

    Parameters
    ----------
    feature, yd, K1, B, K3, Gamma, gravity :
        As `FrozenEstimateController`.
    theta : array_like, shape (n_params,)
        The true scaled parameters (Eq. (9)).
    """

    def __init__(self, feature, yd, K1, B, K3, Gamma, theta, gravity=None):
        super().__init__(feature, yd, K1, B, K3, Gamma, gravity=gravity)
        theta = np.asarray(theta, dtype=float)
        if theta.shape != (feature.n_params,) or not np.all(np.isfinite(theta)):
            raise ShapeError(
                f"theta: expected {feature.n_params} finite parameters, got shape {theta.shape}"
            )
        self.theta = theta

    def _visual(self, q, qd, measurement, theta_hat):
        return super()._visual(q, qd, measurement, self.theta)


def point_interaction_matrix(image, depth, K):
    """The classical interaction matrix of image points in pixels, ``(2 S, 6)``
    (Chaumette and Hutchinson 2006, Eq. (11); Corke's ``CentralCamera.visjac_p``).

    ``ydot_s = L_s v_c`` for the camera twist ``v_c = [v; omega]`` in the camera frame,
    ``L_s = K_2 [[-1/Z, 0, x/Z, x y, -(1 + x^2), y], [0, -1/Z, y/Z, 1 + y^2, -x y, -x]]``
    with ``(x, y, 1) = K^-1 (u, v, 1)`` the normalized coordinates, ``Z`` the depth (m)
    and ``K_2`` the upper-left 2 x 2 block of ``K``.

    Parameters
    ----------
    image : array_like, shape (S, 2)
        Image points (px).
    depth : array_like, shape (S,)
        Their depths ``Z`` in the camera frame (m), true or estimated.
    K : array_like, shape (3, 3)
        Intrinsic matrix (true or estimated).
    """
    image = np.atleast_2d(np.asarray(image, dtype=float))
    depth = np.broadcast_to(np.asarray(depth, dtype=float), (image.shape[0],))
    K = np.asarray(K, dtype=float)
    return _interaction(image, depth, K[:2, :2], np.linalg.inv(K))


def _interaction(image, depth, K2, K_inv):
    """`point_interaction_matrix` with ``K_inv`` given (the controller's hot path)."""
    scale = image @ K_inv[2, :2] + K_inv[2, 2]
    x = (image @ K_inv[0, :2] + K_inv[0, 2]) / scale
    y = (image @ K_inv[1, :2] + K_inv[1, 2]) / scale
    inv_z = 1.0 / depth
    rows = np.zeros((image.shape[0], 2, 6))
    rows[:, 0, 0] = rows[:, 1, 1] = -inv_z
    rows[:, 0, 2], rows[:, 1, 2] = x * inv_z, y * inv_z
    rows[:, 0, 3], rows[:, 1, 4] = x * y, -x * y
    rows[:, 0, 4], rows[:, 1, 3] = -(1.0 + x * x), 1.0 + y * y
    rows[:, 0, 5], rows[:, 1, 5] = y, -x
    return (K2 @ rows).reshape(-1, 6)


def _right_inverse_apply(matrix, vector):
    """``matrix^+ vector``: for a wide matrix of full row rank ``A^T (A A^T)^-1 v`` (one
    small solve), else (tall, or a near-singular ``A A^T``) the SVD pseudo-inverse."""
    rows, cols = matrix.shape
    if rows <= cols:
        gram = matrix @ matrix.T
        # the determinant against the trace's power: scale-free, zero when singular
        if abs(np.linalg.det(gram)) > 1e-12 * (np.trace(gram) / rows) ** rows:
            return matrix.T @ np.linalg.solve(gram, vector)
    return np.linalg.pinv(matrix) @ vector


def nearest_rotation(matrix):
    """The rotation closest to ``matrix`` (3 x 3) in the Frobenius norm (SVD)."""
    left, _, right = np.linalg.svd(np.asarray(matrix, dtype=float))
    rotation = left @ right
    if np.linalg.det(rotation) < 0:
        left[:, -1] *= -1
        rotation = left @ right
    return rotation


#: Joint-velocity mappings of `ClassicalIBVSController`.
IBVS_MAPPINGS = ("joint", "camera")
#: Depths of the interaction matrix of `ClassicalIBVSController`.
IBVS_DEPTHS = ("current", "desired")


class ClassicalIBVSController:
    """Classical image-based visual servoing (Chaumette and Hutchinson 2006; ViSP,
    Corke's toolbox) on the dynamic arm, through a joint-velocity loop.

    ``qd_ref = -lambda (L_hat J_c_hat(q))^+ (y - yd)``        (``mapping="joint"``)

    ``qd_ref = -lambda J_c_hat(q)^+ L_hat^+ (y - yd)``         (``mapping="camera"``)

    ``tau = G(q) + Kv (qd_ref - qd)``

    ``L_hat`` is `point_interaction_matrix` of the measured points with the controller's
    intrinsics ``K_hat`` and depths ``Z_hat``; ``J_c_hat`` maps joint velocities to the
    camera twist in the camera frame through the controller's camera pose ``T_ec_hat``
    (``v_c = R_bc^T (v_e + omega x r)``, ``omega_c = R_bc^T omega``, ``r`` the camera
    origin from the end-effector origin). ``mapping="joint"`` is the joint-space law of
    Chaumette and Hutchinson (``e_dot = L J_c qd``): with a 3-DOF arm the camera can only
    move in a 3-dimensional set of twists, and ``J_c^+ L^+ e`` (the camera-space law
    followed as well as the arm can) is not even a descent direction of ``|e|`` in
    general, while ``(L J_c)^+ e`` is exact when ``L J_c`` has full row rank. For 6
    joints and ``L J_c`` of full column rank (3 or more points) the two are equal.

    Parameters
    ----------
    feature : PointFeature
        The system's feature model (for the frame log and the protocol; its parameters
        are not used by this law).
    yd : array_like, shape (S, 2)
        Desired image points (px).
    K_hat : array_like, shape (3, 3)
        The controller's intrinsics.
    T_ce_hat : array_like, shape (4, 4)
        The controller's end-effector pose seen from the camera (``T_ec^-1``, as a
        configuration's ``camera.initial_estimate.T_ce``); its rotation block is replaced
        by the nearest rotation (the paper's ``T_hat`` is not quite one).
    x_hat : array_like, shape (S, 3)
        The controller's point positions (base frame, m), for ``depth="current"``.
    lambda_gain : float
        ``lambda`` (1/s), the rate of the exponential decrease of the error.
    Kv : float or array_like
        Joint-velocity loop gain, ``n x n`` (N m s/rad); ``K1`` of the protocol.
    B, K3, Gamma : float or array_like
        Not used by the law: ``B`` and ``Gamma`` weigh the terms of ``V`` (48) that the
        simulators log, ``K3`` the frame set (the estimate never changes).
    depth : {"current", "desired"}
        ``"current"``: ``Z_hat`` of ``x_hat`` in the controller's camera frame at the
        current joints (ViSP's ``vpServo::CURRENT``); ``"desired"``: the constant
        ``desired_depth`` (ViSP's ``DESIRED``).
    desired_depth : array_like, shape (S,), optional
        Depths at the goal (m), required for ``depth="desired"``.
    mapping : {"joint", "camera"}
    gravity : callable, optional
        ``G(q)``; default the arm's own model.
    """

    _goal_name = "yd"

    def __init__(
        self,
        feature,
        yd,
        K_hat,
        T_ce_hat,
        x_hat,
        lambda_gain,
        Kv,
        B,
        K3,
        Gamma,
        depth="current",
        desired_depth=None,
        mapping="joint",
        gravity=None,
    ):
        self.feature = feature
        self.arm = feature.arm
        self.n = feature.n
        self.yd = feature.check_measurement(yd, self._goal_name)
        self.K_hat = np.asarray(K_hat, dtype=float)
        if self.K_hat.shape != (3, 3) or not np.all(np.isfinite(self.K_hat)):
            raise ShapeError(f"K_hat: expected a finite 3 x 3 matrix, got {self.K_hat.shape}")
        self._K_inv = np.linalg.inv(self.K_hat)
        T_ce_hat = np.asarray(T_ce_hat, dtype=float)
        if T_ce_hat.shape != (4, 4) or not np.all(np.isfinite(T_ce_hat)):
            raise ShapeError(f"T_ce_hat: expected a finite 4 x 4 matrix, got {T_ce_hat.shape}")
        self.T_ce_hat = np.eye(4)
        self.T_ce_hat[:3, :3] = nearest_rotation(T_ce_hat[:3, :3])
        self.T_ce_hat[:3, 3] = T_ce_hat[:3, 3]
        # the camera pose in the end-effector frame: R_ec = R_ce^T, t_ec = -R_ec t_ce
        self._R_ec = self.T_ce_hat[:3, :3].T
        self._t_ec = -self._R_ec @ self.T_ce_hat[:3, 3]
        self.x_hat = np.asarray(x_hat, dtype=float).reshape(-1, 3)
        if self.x_hat.shape[0] != self.yd.shape[0]:
            raise ShapeError(
                f"x_hat: expected {self.yd.shape[0]} points, got {self.x_hat.shape[0]}"
            )
        if not (np.isfinite(lambda_gain) and lambda_gain > 0):
            raise GainError(f"lambda_gain: must be positive and finite, got {lambda_gain}")
        self.lambda_gain = float(lambda_gain)
        self.K1 = as_gain(Kv, self.n, "Kv")
        self.B = as_gain(B, feature.error_size, "B")
        self.K3 = feature_gain(K3, feature, "K3")
        self.law = FrozenLaw(Gamma, feature.n_params)
        if depth not in IBVS_DEPTHS:
            raise ValueError(f"depth: must be one of {', '.join(IBVS_DEPTHS)}; got {depth!r}")
        if mapping not in IBVS_MAPPINGS:
            raise ValueError(f"mapping: must be one of {', '.join(IBVS_MAPPINGS)}; got {mapping!r}")
        self.depth_mode, self.mapping = depth, mapping
        if depth == "desired":
            if desired_depth is None:
                raise ValueError("desired_depth: required with depth='desired'")
            desired_depth = np.broadcast_to(
                np.asarray(desired_depth, dtype=float), (self.yd.shape[0],)
            ).copy()
            if not np.all(desired_depth > 0):
                raise ValueError(f"desired_depth: must be positive, got {desired_depth}")
        self.desired_depth = desired_depth
        self.gravity = gravity if gravity is not None else partial(self.arm.gravity, check=False)

    @property
    def Kv(self):
        """The joint-velocity loop gain (the protocol's ``K1``), ``n x n``."""
        return self.K1

    def with_gains(self, scale):
        """A copy with ``Kv`` (and ``B``, ``K3``, ``Gamma`` of ``V``) times ``scale``;
        ``lambda`` kept: the closed loop of the original gains on an arm of inertia
        ``H / scale``, as `AdaptiveServoController.with_gains`."""
        if not scale > 0:
            raise GainError(f"gain scale must be positive, got {scale}")
        return self._scaled(scale, scale, 1.0)

    def with_visual_gains(self, scale):
        """A copy with ``lambda`` (and ``B``, ``K3``, ``Gamma``) times ``scale``, ``Kv`` kept."""
        if not scale > 0:
            raise GainError(f"gain scale must be positive, got {scale}")
        return self._scaled(1.0, scale, scale)

    def _scaled(self, damping_scale, visual_scale, lambda_scale):
        new = copy.copy(self)
        new.K1 = damping_scale * self.K1
        new.B = visual_scale * self.B
        new.K3 = visual_scale * self.K3
        new.law = FrozenLaw(visual_scale * self.law.Gamma, self.law.n_params)
        new.lambda_gain = lambda_scale * self.lambda_gain
        return new

    def camera_pose(self, q):
        """The controller's camera in the base frame at ``q``: ``(R_bc, p_c, Te, J)``,
        with the end-effector pose ``Te`` and the arm's geometric Jacobian ``J`` (6 x n)."""
        te, jac = self.arm.kinematics(q, check=False)
        rotation = te[:3, :3] @ self._R_ec
        return rotation, te[:3, :3] @ self._t_ec + te[:3, 3], te, jac

    def _camera_jacobian(self, pose):
        rotation, _, te, jac = pose
        offset = te[:3, :3] @ self._t_ec  # camera origin from the end-effector origin
        linear = jac[:3] - skew(offset) @ jac[3:]
        out = np.empty((6, jac.shape[1]))
        out[:3] = rotation.T @ linear
        out[3:] = rotation.T @ jac[3:]
        return out

    def _depths(self, pose):
        if self.depth_mode == "desired":
            return self.desired_depth
        rotation, origin, _, _ = pose
        return (self.x_hat - origin) @ rotation[:, 2]

    def camera_jacobian(self, q):
        """``J_c_hat`` (6 x n): joint velocities to the camera twist ``[v; omega]`` in
        the controller's camera frame."""
        return self._camera_jacobian(self.camera_pose(q))

    def estimated_depths(self, q):
        """``Z_hat`` (m, ``(S,)``) of the law: ``x_hat`` in the controller's camera frame
        at ``q`` (``depth="current"``) or ``desired_depth``."""
        return self._depths(self.camera_pose(q))

    def joint_velocity_reference(self, q, y):
        """``qd_ref`` (n,) and ``Z_hat`` (S,) at joints ``q`` and image points ``y``."""
        pose = self.camera_pose(q)
        depth = self._depths(pose)
        interaction = _interaction(y, depth, self.K_hat[:2, :2], self._K_inv)
        error = (y - self.yd).ravel()
        jac = self._camera_jacobian(pose)
        if self.mapping == "joint":
            reference = -self.lambda_gain * _right_inverse_apply(interaction @ jac, error)
        else:
            twist = -self.lambda_gain * _right_inverse_apply(interaction, error)
            reference = np.linalg.pinv(jac) @ twist
        return reference, depth

    def _check(self, q, qd, measurement, theta_hat):
        q = as_joint_vector(q, self.n, "q")
        qd = as_joint_vector(qd, self.n, "qd")
        return q, qd, self.feature.check_measurement(measurement), theta_hat

    def joint_torque(self, q, qd, check=True):
        """The joint-loop part ``G(q) - Kv qd`` (as `AdaptiveServoController.joint_torque`)."""
        if check:
            q = as_joint_vector(q, self.n, "q")
            qd = as_joint_vector(qd, self.n, "qd")
        return self.gravity(q) - self.K1 @ qd

    def torque_split(self, q, qd, y, theta_hat=None, check=True):
        """``(G(q) - Kv qd, Kv qd_ref)``: the joint-loop part and the visual part; their
        sum is `torque`."""
        if check:
            q, qd, y, theta_hat = self._check(q, qd, y, theta_hat)
        reference, _ = self.joint_velocity_reference(q, y)
        return self.joint_torque(q, qd, check=False), self.K1 @ reference

    def torque(self, q, qd, y, theta_hat=None, check=True):
        """``tau = G(q) + Kv (qd_ref - qd)``, shape ``(n,)`` (``theta_hat`` unused)."""
        joint, visual = self.torque_split(q, qd, y, theta_hat, check=check)
        return joint + visual

    def step(self, q, qd, y, theta_hat, frames, check=True):
        """``(tau, 0, Z_hat)``: the torque, no estimator rate, and the law's depths
        (the simulators stop when one is not positive)."""
        if check:
            q, qd, y, theta_hat = self._check(q, qd, y, theta_hat)
        reference, depth = self.joint_velocity_reference(q, y)
        tau = self.gravity(q) + self.K1 @ (reference - qd)
        return tau, np.zeros(self.feature.n_params), depth

    def visual_terms_batch(self, Q, Qd, images, theta_hat):
        """What `vslib.lyapunov.sample_terms` logs, at every sample: ``Kv qd_ref`` (T, n)
        (so that ``G - K1 qd + visual`` is the torque), zeros for ``Y^T qd`` and ``Z_hat``
        (T, S)."""
        count = len(Q)
        visual = np.zeros((count, self.n))
        depth = np.zeros((count, self.yd.shape[0]))
        for k in range(count):
            reference, depth[k] = self.joint_velocity_reference(Q[k], np.asarray(images[k]))
            visual[k] = self.K1 @ reference
        return visual, np.zeros((count, self.feature.n_params)), depth
