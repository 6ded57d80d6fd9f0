"""Point features: linear parameterization, depth-independent interaction matrix and
regressors (Sec. II.C, Sec. III; Eqs. (3)-(14), (38)-(43)).

The structure that makes everything linear
------------------------------------------
With ``Te^-1 = [[R, xi], [0, 1]]`` (Eq. (2)) and ``M = (Omega, chi)``, Eq. (8) reads

    cz [y; 1] = Omega R x + Omega xi + chi = Theta h(q),

where ``h(q) = [vec(R) (row-major, 9); xi (3); 1]`` is known from the kinematics and
``Theta`` is the 3 x 13 matrix whose row ``r`` is
``[Omega_r0 x_0, Omega_r0 x_1, ..., Omega_r2 x_2, Omega_r0, Omega_r1, Omega_r2, chi_r]``.
Its 39 entries are the paper's products ``phi_p`` (Eq. (7)): 27 ``Omega_ij x_k``,
9 ``Omega_ij`` and 3 ``chi_i``. Every quantity of the controller is a small product
with ``Theta``: the depth ``Theta_3 h``, ``a^T = Theta_3 dh/dq`` (Eq. (10)),
``A = D(y) Theta dh/dq`` with ``D(y) = [[1, 0, -u], [0, 1, -v]]`` (Eq. (12)), the
projection error ``ep = -D(y) Theta h`` (Eq. (41)).

Parameter layout (our choice; the paper gives none)
---------------------------------------------------
For ``S`` points sharing one camera: ``phi = [Omega (x) x_1 (27), ..., Omega (x) x_S (27),
vec(Omega) (9), chi (3)]``, with ``Omega_ij x_k`` at ``27 s + 9 i + 3 j + k``. The last
entry is ``chi_3 = M34 = pz``, the parameter fixed by Eq. (9). The paper's (9) is garbled
(both cases read ``pz > 0``); we divide by ``|pz|``: ``theta = phi[:-1] / |pz|`` and the
fixed estimate is ``sign(pz) = +-1``, so the scaled depth ``cz / |pz|`` stays positive.
One point has ``n_params = 38``; ``S`` points have ``27 S + 11``.

For comparison, ``shared=False`` gives every point its own copy of ``Omega`` and ``chi``
(independent per-point vectors, ``38 S`` parameters): point ``s`` owns the 38 entries
``38 s + [Omega (x) x_s (27), vec(Omega) (9), chi_1, chi_2]``, and all points share the
one fixed ``chi_3 = sign(pz)``, the last entry of ``phi`` (same camera, same
normalization). The math is the same: only the index map ``_layout`` differs.

What the paper overcounts
-------------------------
Only the parameters whose regressor columns are not identically zero can ever be
identified. For the 3-DOF arm, ``R_33`` and ``xi_3`` vanish for every ``q`` (link 3 and
the joint axes keep the end-effector z axis horizontal), so the 6 parameters
``Omega_i3 x_3`` and ``Omega_i3`` never enter the projection: at most 32 of the 38 are
identifiable, whatever the number of frames (Prop. 3 claims 38 with 19 frames). See
`vslib.checks.identifiability_rank` and the notebook ``01_one_point``.
"""

from __future__ import annotations

import numpy as np

from .errors import FeatureBehindCameraError, ShapeError, SingularEstimateError
from .gains import as_gain
from .linalg import as_joint_vector
from .robots import (
    inverse_pose_columns,
    inverse_pose_derivatives,
    inverse_pose_derivatives_batch,
)

__all__ = ["PointFeature", "n_point_parameters", "lift_pose", "lift_pose_batch"]

#: Length of the lifted pose vector ``h(q) = [vec(R); xi; 1]``.
N_LIFT = 13
_ONE = np.ones(1)


def n_point_parameters(n_points, shared=True):
    """Number of estimated parameters for ``n_points`` points: ``27 S + 12 - 1``.

    ``38 S`` with ``shared=False`` (independent per-point vectors).
    """
    return 27 * int(n_points) + 11 if shared else 38 * int(n_points)


def lift_pose(arm, q):
    """``h(q) = [vec(R); xi; 1]`` (13,) and ``dh/dq`` (13, n), from Eq. (2) and (8).

    ``cz [y; 1] = Theta h(q)`` for every point; see the module docstring.
    """
    rotation, xi, d_rotation, d_xi = inverse_pose_columns(arm, q)
    lifted = np.concatenate((rotation.ravel(), xi, _ONE))
    d_lifted = np.concatenate((d_rotation, d_xi, np.zeros((1, d_xi.shape[1]))))
    return lifted, d_lifted


def lift_pose_batch(arm, Q):
    """`lift_pose` at every row of ``Q`` (T, n): ``h`` (T, 13) and ``dh/dq`` (T, 13, n).

    From `vslib.robots.inverse_pose_derivatives_batch` (Eq. (2)); equal to `lift_pose`
    sample by sample (to round-off).
    """
    rotation, xi, d_rotation, d_xi = inverse_pose_derivatives_batch(arm, Q)
    count, n = d_xi.shape[:2]
    lifted = np.empty((count, N_LIFT))
    lifted[:, :9] = rotation.reshape(count, 9)
    lifted[:, 9:12] = xi
    lifted[:, 12] = 1.0
    d_lifted = np.zeros((count, N_LIFT, n))
    d_lifted[:, :9] = d_rotation.reshape(count, n, 9).transpose(0, 2, 1)
    d_lifted[:, 9:12] = d_xi.transpose(0, 2, 1)
    return lifted, d_lifted


def _layout(n_points, shared=True):
    """Index of each ``Theta_s[r, c]`` entry in ``phi``, shape ``(S, 3, 13)``.

    The fixed ``chi_3`` is always the last entry of ``phi`` (``n_params``).
    """
    index = np.empty((n_points, 3, N_LIFT), dtype=np.intp)
    fixed = n_point_parameters(n_points, shared)
    for s in range(n_points):
        start = 27 * s if shared else 38 * s
        offset_omega = 27 * n_points if shared else 38 * s + 27
        for r in range(3):
            index[s, r, :9] = start + 9 * r + np.arange(9)
            index[s, r, 9:12] = offset_omega + 3 * r + np.arange(3)
            index[s, r, 12] = offset_omega + 9 + r if r < 2 else fixed
    return index


class PointFeature:
    """Model of ``S`` fixed points seen by the eye-in-hand camera of ``arm``.

    All quantities are the paper's, scaled by ``|pz|`` (Eq. (9)): with the true
    parameters of `true_parameters`, ``depth`` is ``cz / |pz|`` and ``ydot = A qd / depth``.
    Methods take ``theta`` of shape ``(n_params,)`` and, for ``S > 1``, image points as
    ``(S, 2)`` or ``(2 S,)`` arrays, and return stacked results.

    Parameters
    ----------
    arm : DHArm
        The robot (kinematics only are used).
    n_points : int, optional
        Number of points ``S`` sharing the camera (Sec. III.E); default 1.
    fixed_sign : {+1, -1, None}, optional
        ``sign(pz)``, the fixed value of the normalized ``M34`` (Eq. (9)), known once the
        system is set up (Remark 1): ``+1`` when the end-effector origin lies in front of
        the camera. ``None`` (default) takes it from the first ``M`` given to
        `true_parameters` or `initial_estimate` (``+1`` until then); once given or taken it
        is fixed, and an ``M`` of the other sign is refused.
    shared : bool, optional
        True (default): one ``Omega``, ``chi`` for all points, ``27 S + 11`` parameters.
        False: independent per-point copies, ``38 S`` parameters (see the module
        docstring); the same as True for ``S = 1``.

    Examples
    --------
    >>> from vslib.robots import PaperArm
    >>> PointFeature(PaperArm()).n_params
    38
    """

    def __init__(self, arm, n_points=1, fixed_sign=None, shared=True):
        if int(n_points) != n_points or n_points < 1:
            raise ValueError(f"n_points must be a positive integer, got {n_points}")
        if fixed_sign not in (None, 1, -1, 1.0, -1.0):
            raise SingularEstimateError(f"fixed_sign must be +1, -1 or None, got {fixed_sign}")
        self._sign_fixed = fixed_sign is not None
        fixed_sign = 1.0 if fixed_sign is None else fixed_sign
        self.arm = arm
        self.n = arm.n
        self.n_points = int(n_points)
        self.shared = bool(shared) or self.n_points == 1
        self.n_params = n_point_parameters(self.n_points, self.shared)
        self.fixed_sign = float(fixed_sign)
        #: Size of one feature's image error and the number of stacked error components.
        self.error_size = 2
        self.n_errors = 2 * self.n_points
        #: Number of features (points here), each with one depth (what simulators size by).
        self.n_features = self.n_points
        self._index = _layout(self.n_points, self.shared)
        #: ``Theta`` rows ``(S 3, 13)`` and, per point, the 39 distinct entries of ``phi``
        self._index_rows = self._index.reshape(3 * self.n_points, N_LIFT)
        self._index_points = self._index.reshape(self.n_points, 3 * N_LIFT)
        self._n_phi = self.n_params + 1
        # one point: phi is a permutation of its Theta entries (the control step's scatter)
        self._gather = np.argsort(self._index_points[0])[:-1] if self.n_points == 1 else None

    @property
    def fixed_sign(self):
        """``sign(pz)``, the fixed value of the normalized ``M34`` (Eq. (9)): a float."""
        return self._fixed_sign

    @fixed_sign.setter
    def fixed_sign(self, value):
        self._fixed_sign = float(value)
        self._fixed = np.array([self._fixed_sign])  # what the control step appends

    def __repr__(self):
        shared = "" if self.shared else ", shared=False"
        return (
            f"PointFeature(n={self.n}, n_points={self.n_points}, n_params={self.n_params}{shared})"
        )

    # -- parameters -----------------------------------------------------------------
    def parameter_names(self):
        """Human-readable names of the ``n_params`` estimated parameters (1-based indices)."""
        names = [""] * self._n_phi
        if not self.shared:
            for s in range(self.n_points):
                for r, c in np.ndindex(3, N_LIFT):
                    if c < 9:
                        label = f"Omega{r + 1}{c // 3 + 1}*x{s + 1}_{c % 3 + 1}"
                    elif c < 12:
                        label = f"Omega{r + 1}{c - 8}[{s + 1}]"
                    else:
                        label = f"chi{r + 1}[{s + 1}]"
                    names[self._index[s, r, c]] = label
            return names[:-1]
        for s in range(self.n_points):
            for i in range(3):
                for j in range(3):
                    for k in range(3):
                        suffix = f"x{s + 1}_{k + 1}" if self.n_points > 1 else f"x{k + 1}"
                        names[27 * s + 9 * i + 3 * j + k] = f"Omega{i + 1}{j + 1}*{suffix}"
        offset = 27 * self.n_points
        for i in range(3):
            for j in range(3):
                names[offset + 3 * i + j] = f"Omega{i + 1}{j + 1}"
            names[offset + 9 + i] = f"chi{i + 1}"
        return names[:-1]

    def products(self, M, x):
        """Unscaled products ``phi`` (``n_params + 1``) of Eq. (7) for ``M`` and points ``x``."""
        M = np.asarray(M, dtype=float)
        if M.shape != (3, 4):
            raise ShapeError(f"M: expected shape (3, 4), got {M.shape}")
        points = self._points(x)
        omega, chi = M[:, :3], M[:, 3]
        phi = np.empty(self._n_phi)
        if not self.shared:
            for s, point in enumerate(points):
                theta_s = np.column_stack([np.einsum("ij,k->ijk", omega, point).reshape(3, 9), M])
                phi[self._index[s]] = theta_s
            return phi
        for s, point in enumerate(points):
            phi[27 * s : 27 * (s + 1)] = np.einsum("ij,k->ijk", omega, point).ravel()
        offset = 27 * self.n_points
        phi[offset : offset + 9] = omega.ravel()
        phi[offset + 9 :] = chi
        return phi

    def true_parameters(self, M, x):
        """``theta = phi[:-1] / |pz|`` for the projection matrix ``M`` and points ``x``, Eq. (9).

        Parameters
        ----------
        M : array_like, shape (3, 4)
            Perspective projection matrix ``K [I | 0] T_ec^-1`` (Eq. (3)).
        x : array_like, shape (3,) or (S, 3)
            The points in the base frame (m).

        Returns
        -------
        ndarray, shape (n_params,)
            The scaled products; the fixed one, ``sign(pz)``, is not part of it.

        Raises
        ------
        SingularEstimateError
            If ``pz = M34`` is zero, or zero to 1e-12 of the largest product (the
            normalization is undefined), or its sign differs
            from ``fixed_sign``.
        """
        phi = self.products(M, x)
        pz = phi[-1]
        scale = float(np.max(np.abs(phi)))
        if not np.isfinite(pz) or abs(pz) <= 1e-12 * scale:
            raise SingularEstimateError(
                f"M34 = pz = {pz}: the end-effector origin lies in the camera's focal plane, "
                "so the normalization of Eq. (9) is undefined"
            )
        if not self._sign_fixed:
            self.fixed_sign = float(np.sign(pz))
            self._sign_fixed = True
        elif np.sign(pz) != self.fixed_sign:
            raise SingularEstimateError(
                f"sign(M34) = {np.sign(pz):+.0f} but this feature's fixed parameter is "
                f"{self.fixed_sign:+.0f}: the estimate and the truth must agree on sign(pz)"
            )
        return phi[:-1] / abs(pz)

    def initial_estimate(self, K_hat, T_ce_hat, x_hat):
        """``theta_hat(0)`` from estimates of ``K``, ``T_ec^-1`` and the points, over ``|M34|``.

        The paper's initial ``T_hat`` is only approximately a rotation; it is used as given.
        """
        M_hat = np.asarray(K_hat, dtype=float) @ np.asarray(T_ce_hat, dtype=float)[:3, :]
        return self.true_parameters(M_hat, x_hat)

    def projection_matrix(self, theta):
        """``M`` recovered from ``theta`` (up to the scale ``|pz|``), shape (3, 4).

        With ``shared=False`` each point has its own copy: shape ``(S, 3, 4)``.
        """
        if not self.shared:
            return self.theta_matrices(theta)[:, :, 9:]
        phi = self._phi(theta)
        offset = 27 * self.n_points
        return np.column_stack([phi[offset : offset + 9].reshape(3, 3), phi[offset + 9 :]])

    def theta_matrices(self, theta):
        """``Theta_s`` (``S``, 3, 13) with ``cz_s [y_s; 1] = Theta_s h(q)``."""
        return self._phi(theta)[self._index]

    # -- checks ---------------------------------------------------------------------
    def _phi(self, theta):
        theta = np.asarray(theta, dtype=float)
        if theta.shape != (self.n_params,):
            raise ShapeError(f"theta: expected shape ({self.n_params},), got {theta.shape}")
        if not np.isfinite(theta).all():
            raise ShapeError("theta: contains non-finite values")
        return np.concatenate((theta, (self.fixed_sign,)))

    def _points(self, x):
        points = np.asarray(x, dtype=float)
        if points.shape == (3,) and self.n_points == 1:
            points = points[None, :]
        if points.shape != (self.n_points, 3):
            raise ShapeError(f"x: expected shape ({self.n_points}, 3), got {points.shape}")
        return points

    def _image(self, y, name="y"):
        image = np.asarray(y, dtype=float)
        if image.size != 2 * self.n_points:
            raise ShapeError(
                f"{name}: expected {2 * self.n_points} image coordinates "
                f"(shape ({self.n_points}, 2) or ({2 * self.n_points},)), got shape {image.shape}"
            )
        image = image.reshape(self.n_points, 2)
        if not np.isfinite(image).all():
            raise ShapeError(f"{name}: contains non-finite values {image.ravel()}")
        return image

    def check_measurement(self, y, name="y"):
        """``y`` as ``(S, 2)`` finite image points (px), or raise `ShapeError`."""
        return self._image(y, name)

    def _q(self, q):
        return as_joint_vector(q, self.n)

    def _squeeze(self, value):
        return value[0] if self.n_points == 1 else value

    # -- kinematic quantities (Eqs. (6), (10), (12)) --------------------------------
    def homogeneous(self, q, theta):
        """``Theta_s h(q) = cz_s [y_s; 1]`` (scaled), shape ``(S, 3)``."""
        lifted, _ = lift_pose(self.arm, self._q(q))
        return self.theta_matrices(theta) @ lifted

    def project(self, q, theta):
        """Image points predicted by ``theta`` at ``q``: ``(2,)`` or ``(S, 2)``.

        Raises `FeatureBehindCameraError` when a predicted depth is not positive.
        """
        homogeneous = self.homogeneous(q, theta)
        depth = homogeneous[:, 2]
        if np.any(depth <= 0):
            raise FeatureBehindCameraError(f"predicted depth {depth} is not positive")
        return self._squeeze(homogeneous[:, :2] / depth[:, None])

    def depth(self, q, theta):
        """Scaled depth ``cz / |pz|`` of each point, Eq. (6).

        Parameters
        ----------
        q : array_like, shape (n,)
        theta : array_like, shape (n_params,)

        Returns
        -------
        float, or ndarray of shape (S,) for several points
        """
        depth = self.homogeneous(q, theta)[:, 2]
        return float(depth[0]) if self.n_points == 1 else depth

    def depth_rate(self, q, theta):
        """``a`` with ``d(cz)/dt = a^T qd`` (scaled), Eq. (10).

        Parameters
        ----------
        q : array_like, shape (n,)
        theta : array_like, shape (n_params,)

        Returns
        -------
        ndarray, shape (n,), or (S, n) for several points
        """
        _, d_lifted = lift_pose(self.arm, self._q(q))
        rates = self.theta_matrices(theta)[:, 2, :] @ d_lifted
        return self._squeeze(rates)

    def interaction_matrix(self, q, y, theta):
        """Depth-independent interaction matrix ``A`` (scaled), Eq. (12): ``(2 S, n)``.

        ``A = D(y) Theta dh/dq`` with ``D(y) = [[1, 0, -u], [0, 1, -v]]``; with the true
        parameters ``ydot = A qd / depth`` (Eq. (11)).

        Parameters
        ----------
        q : array_like, shape (n,)
        y : array_like, shape (2,) or (S, 2)
            Image points (px).
        theta : array_like, shape (n_params,)
            The true parameters give ``A``; an estimate gives ``A_hat``.

        Returns
        -------
        ndarray, shape (2 S, n)
        """
        image = self._image(y)
        _, d_lifted = lift_pose(self.arm, self._q(q))
        theta_dq = self.theta_matrices(theta) @ d_lifted  # (S, 3, n)
        interaction = theta_dq[:, :2, :] - image[:, :, None] * theta_dq[:, 2:3, :]
        return interaction.reshape(2 * self.n_points, self.n)

    def closed_loop_terms(self, q, y, theta):
        """``(A, depth, a)`` stacked per point: ``(S, 2, n)``, ``(S,)``, ``(S, n)``.

        What the Lyapunov rate (52) needs: ``ydot_s = A_s qd / depth_s`` and
        ``d(depth_s)/dt = a_s . qd``. The line feature provides the same triple.
        """
        interaction = self.interaction_matrix(q, y, theta).reshape(self.n_points, 2, self.n)
        depth = np.atleast_1d(self.depth(q, theta))
        rate = np.reshape(self.depth_rate(q, theta), (self.n_points, self.n))
        return interaction, depth, rate

    def closed_loop_terms_batch(self, Q, images, theta):
        """`closed_loop_terms` at every sample: ``(A, depth, a)`` of shapes ``(T, S, 2, n)``,
        ``(T, S)``, ``(T, S, n)`` (Eqs. (6), (10), (12)).

        Parameters
        ----------
        Q : array_like, shape (T, n)
        images : array_like, shape (T, S, 2)
            Image points (px) of each sample; not checked.
        theta : array_like, shape (n_params,)
            One parameter vector for all samples (the truth, for the Lyapunov rate (52)).
        """
        lifted, d_lifted = lift_pose_batch(self.arm, Q)
        theta_matrices = self.theta_matrices(theta)  # (S, 3, 13)
        theta_dq = theta_matrices[None] @ d_lifted[:, None]  # (T, S, 3, n)
        images = np.asarray(images, dtype=float)
        interaction = theta_dq[:, :, :2, :] - images[..., None] * theta_dq[:, :, 2:3, :]
        depth = lifted @ theta_matrices[:, 2, :].T  # (T, S)
        return interaction, depth, theta_dq[:, :, 2, :]

    def point_jacobian(self, q, x):
        """``d(R x + xi)/dq`` (3, n) of each point, Prop. 1 / Eq. (13): ``(3, n)`` or ``(S, 3, n)``.

        Computed from ``dR/dq`` and ``dxi/dq``; the paper's printed form of (13) has the
        wrong sign and order (see docs/equations.md), ours is checked against finite
        differences in the tests.
        """
        points = self._points(x)
        _, _, d_rotation, d_xi = inverse_pose_derivatives(self.arm, self._q(q))
        jac = np.einsum("kjl,sl->sjk", d_rotation, points) + d_xi.T[None, :, :]
        return self._squeeze(jac)

    # -- regressors (Eqs. (40), (41), (43)) -------------------------------------------
    def _scatter(self, per_point):
        """Sum ``(..., S, 3, 13)`` Theta-layout gradients into ``phi``; split off the fixed one.

        Point by point, in the order of the points (the entries of one point are distinct;
        points share ``Omega`` and ``chi``).
        """
        lead = per_point.shape[:-3]
        flat = per_point.reshape(lead + (self.n_points, 3 * N_LIFT))
        out = np.zeros(lead + (self._n_phi,))
        out[..., self._index_points[0]] = flat[..., 0, :]
        for s in range(1, self.n_points):
            out[..., self._index_points[s]] += flat[..., s, :]
        return out[..., :-1], out[..., -1]

    @staticmethod
    def _weights(image, dy, B):
        """``w_s = D(y_s)^T B dy_s + e3 (dy_s^T B dy_s) / 2`` (3 per point): the control
        torque is ``-sum_s dh/dq^T Theta_s^T w_s``, Eq. (38) and (61).

        ``image`` and ``dy`` are ``(..., S, 2)``: one sample or ``(T, S, 2)`` for many.
        """
        b_dy = dy.dot(B.T)  # (..., S, 2)
        weights = np.empty(dy.shape[:-1] + (3,))
        weights[..., :2] = b_dy
        weights[..., 2] = np.einsum("...i,...i->...", 0.5 * dy - image, b_dy)
        return weights

    def _gain(self, B):
        return as_gain(B, 2, "B")

    def control_regressor(self, q, y, dy, B):
        """``Yp`` (n, n_params) of Eq. (40) for the image error ``dy = y - yd``.

        For every ``theta_hat``,
        ``Yp (theta_hat - theta) = -((A_hat - A)^T + (a_hat - a) dy^T / 2) B dy``.
        For ``S`` points the right side is summed over the points (Eq. (61)).

        Parameters
        ----------
        q : array_like, shape (n,)
        y : array_like, shape (2,) or (S, 2)
            Measured image points (px).
        dy : array_like, shape (2,) or (S, 2)
            Image errors ``y - yd`` (px).
        B : float or array_like, shape (2, 2)
            Positive-definite image-error gain (the same for every point).

        Returns
        -------
        ndarray, shape (n, n_params)
        """
        image = self._image(y)
        error = self._image(dy, "dy")
        _, d_lifted = lift_pose(self.arm, self._q(q))
        weights = self._weights(image, error, self._gain(B))  # (S, 3)
        # d/dTheta_s[r, c] of -dh/dq^T Theta_s^T w_s is -w_s[r] dh/dq[c, :]
        per_point = -np.einsum("sr,cm->msrc", weights, d_lifted)
        return self._scatter(per_point)[0]

    def estimation_regressor(self, q, y):
        """``Wp`` of Eq. (43): ``ep(theta_hat) = Wp (theta_hat - theta)``.

        Parameters
        ----------
        q : array_like, shape (n,)
            Joint angles of the stored frame.
        y : array_like, shape (2,) or (S, 2)
            Image points of the stored frame (px).

        Returns
        -------
        ndarray, shape (2 S, n_params)
            Independent of the unknown parameters.
        """
        return self.estimation_terms(self._q(q), self._image(y))[0]

    def estimation_terms(self, q, image):
        """``(Wp, w_fixed)`` with ``ep(theta_hat) = Wp theta_hat + w_fixed * fixed_sign``
        (Eq. (43)); no input checks (``q`` float ``(n,)``, ``image`` ``(S, 2)``)."""
        lifted, _ = lift_pose(self.arm, q)
        n_points = self.n_points
        # ep_s = -D(y_s) Theta_s h: d ep_s[e] / d Theta_s[r, c] = -D_s[e, r] h_c
        per_point = np.zeros((2 * n_points, n_points, 3, N_LIFT))
        for s in range(n_points):
            per_point[2 * s, s, 0] = -lifted
            per_point[2 * s + 1, s, 1] = -lifted
            per_point[2 * s : 2 * s + 2, s, 2] = image[s][:, None] * lifted[None, :]
        return self._scatter(per_point)

    def projection_error(self, q, y, theta):
        """``ep = cz_hat y - P_hat Te^-1 [x_hat; 1]`` (scaled) of Eq. (41): ``(2 S,)``.

        Zero at the true parameters (Eq. (42)).

        Parameters
        ----------
        q : array_like, shape (n,)
        y : array_like, shape (2,) or (S, 2)
            Image points of the frame (px).
        theta : array_like, shape (n_params,)
            The current estimate.

        Returns
        -------
        ndarray, shape (2 S,)
        """
        image = self._image(y)
        lifted, _ = lift_pose(self.arm, self._q(q))
        homogeneous = self.theta_matrices(theta) @ lifted  # (S, 3)
        return (image * homogeneous[:, 2:3] - homogeneous[:, :2]).ravel()

    def control_terms(self, q, qd, image, yd, theta_hat, B):
        """The visual torque of Eqs. (38)/(61), ``Yp^T qd`` of Eq. (46) and the estimated
        depths, in one pass over the kinematics.

        ``tau_visual = -sum_s (A_hat_s^T + a_hat_s dy_s^T / 2) B dy_s`` with
        ``dy_s = y_s - yd_s``. With ``w_s = D(y_s)^T B dy_s + e3 dy_s^T B dy_s / 2`` it is
        ``-sum_s dh/dq^T Theta_hat_s^T w_s``, and ``Yp^T qd`` has the entries
        ``-w_s[r] (dh/dq qd)[c]`` in the ``Theta`` layout, so neither ``A_hat`` nor ``Yp`` is
        formed. No input checks (the controller's hot path).

        Returns
        -------
        tau_visual : ndarray, shape (n,)
        regressor_qd : ndarray, shape (n_params,)
        depth_hat : ndarray, shape (S,)
        """
        lifted, d_lifted = lift_pose(self.arm, q)
        theta_rows = np.concatenate((theta_hat, self._fixed))[self._index_rows]  # (3 S, 13)
        # minus w_s, stacked (3 S,): the visual torque is (-w . Theta_hat) dh/dq
        weights = -self._weights(image, image - yd, B).ravel()
        visual = weights.dot(theta_rows).dot(d_lifted)
        per_point = np.multiply.outer(weights, d_lifted.dot(qd))
        if self._gather is not None:
            regressor_qd = per_point.ravel()[self._gather]
        else:
            regressor_qd = self._scatter(per_point.reshape(self.n_points, 3, N_LIFT))[0]
        return visual, regressor_qd, theta_rows[2::3].dot(lifted)

    def control_terms_batch(self, Q, Qd, images, yd, Theta_hat, B):
        """`control_terms` at every sample of a run (Eqs. (38)/(61), (46)).

        Parameters
        ----------
        Q, Qd : array_like, shape (T, n)
        images : array_like, shape (T, S, 2)
            Measured image points (px) of each sample.
        yd : array_like, shape (S, 2)
            Desired image points (the same for all samples).
        Theta_hat : array_like, shape (T, n_params)
            The estimate at each sample.
        B : ndarray, shape (2, 2)

        Returns
        -------
        tau_visual : ndarray, shape (T, n)
        regressor_qd : ndarray, shape (T, n_params)
            ``Yp^T qd`` at each sample.
        depth_hat : ndarray, shape (T, S)
        """
        lifted, d_lifted = lift_pose_batch(self.arm, Q)
        Qd, Theta_hat = np.asarray(Qd, dtype=float), np.asarray(Theta_hat, dtype=float)
        images = np.asarray(images, dtype=float)
        count = lifted.shape[0]
        phi = np.concatenate((Theta_hat, np.full((count, 1), self.fixed_sign)), axis=1)
        theta_rows = phi[:, self._index_rows]  # (T, 3 S, 13)
        weights = -self._weights(images, images - yd, B).reshape(count, 1, -1)
        visual = ((weights @ theta_rows) @ d_lifted)[:, 0, :]
        rate = (d_lifted @ Qd[:, :, None])[:, None, :, 0]  # dh/dq qd, (T, 1, 13)
        per_point = (weights.transpose(0, 2, 1) * rate).reshape(count, self.n_points, 3, N_LIFT)
        regressor_qd = self._scatter(per_point)[0]
        depth_hat = (theta_rows[:, 2::3] @ lifted[:, :, None])[:, :, 0]
        return visual, regressor_qd, depth_hat
