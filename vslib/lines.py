"""Line features: linear parameterization of ``b``, the depth-independent interaction
matrix ``L``, the regressors and the terms of the line controller
(Sec. II.D, Sec. IV; Eqs. (16)-(35), (62)-(78)). The controller itself is
`vslib.control.LineController`, the servo system `vslib.systems.LineServoSystem`, and the
image-line geometry (sign rule, chords, errors in pixels) `vslib.imagelines`.

The structure that makes everything linear
------------------------------------------
A 3-D line has a point ``xP`` and a direction ``u`` (base frame). With
``Te^-1 = [[R, xi], [0, 1]]`` (Eq. (2)) and ``M = (Omega, chi)``, Eq. (20) reads
``b = (Omega (R xP + xi) + chi) x (Omega R u)``. The product identity
``(Omega a) x (Omega c) = cof(Omega) (a x c)``, ``cof(Omega) = det(Omega) Omega^-T``, gives

    b = N R m + N sk(xi) R u + P R u,    N = cof(Omega),  P = sk(chi) Omega,  m = xP x u,

(``m``, the line's moment, does not depend on the point chosen on the line). So

    b = Theta h(q),   h = [vec(R) (9, row-major); vec(sk(xi) R) (9)],

where ``Theta`` is 3 x 18 with ``Theta[i, 3j+k] = N_ij m_k + P_ij u_k`` (the coefficient of
``R_jk``) and ``Theta[i, 9+3j+k] = N_ij u_k`` (the coefficient of ``(sk(xi) R)_jk``). Only
these 54 combinations can ever be identified: ``N_ij m_k`` and ``P_ij u_k`` multiply the
same function ``R_jk`` of ``q`` and enter only through their sum. Every quantity of the
controller is a small product with ``Theta``: ``db/dq = Theta dh/dq``,
``L = (I - n n^T) Theta dh/dq`` (34), ``c = n^T Theta dh/dq`` (33),
``el = (I - n n^T) Theta h`` (65).

Two parameterizations, one interface (``phi`` -> ``Theta`` is a fixed linear map ``E``)
------------------------------------------------------------------------------------
``"paper"`` (108 products, Eqs. (22)-(25)): term (23) ``Omega R xP x Omega R u`` as the 54
products ``N_il x_a u_b`` (``a != b``, the paper's Appendix), term (24) as the 27
``N_ij u_k``, term (25) as the 27 ``P_ij u_k``. Its columns are far from independent:
``x_a u_b`` and ``x_b u_a`` enter only through ``m``, and the term-(23) product
``N_ij x_a u_b`` has the same regressor column as the term-(25) product ``P_ij u_k``
(``{a, b, k} = {1, 2, 3}``), up to sign.

``"minimal"`` (54): the entries of ``Theta`` themselves, ``N_ij m_k + P_ij u_k`` and
``N_ij u_k``.

The fixed parameter (Prop. 2, Remark 2)
----------------------------------------
Fixing a parameter removes the scale only if its regressor column is not in the span of
the others; otherwise ``b_hat = 0`` (zero error on every frame, Eq. (65)) remains
reachable with the fixed parameter at ``+-1``: the trivial solution. Every term-(23)
product fails (its partner ``N_il x_b u_a`` cancels it), and so does every term-(25)
product (a term-(23) product cancels it). The paper's ``p_l`` of Eq. (26),
``xP_x f(M) u_x``, is worse: ``x_1 u_1`` does not enter ``b`` at all. The term-(24)
products ``N_ij u_k`` alone have their own column ``(sk(xi) R)_jk``; we fix one of them
(default ``N31*u2``, large for a camera looking along the end-effector x axis and a line
with a y component; see ``data/experiments/line.yaml``), in both parameterizations, so
the two share the normalization and give the same scaled ``b``:
``theta = phi[free] / |p_l|`` and the fixed estimate is ``sign(p_l) = +-1``.

The sign of ``n`` (Sec. II.D; the paper is silent)
--------------------------------------------------
The theory needs ``n = b / |b|`` for the true scaled ``b``; a measurement (a Hough
transform's ``(rho, angle)``) gives ``n`` only up to sign. Our rule:

1. at the start, pick the sign that agrees with the model: ``n . b_hat(q0, theta_hat0) > 0``;
2. after that, keep it continuous in time: ``n(t_k) . n(t_{k-1}) > 0``;
3. ``nd`` carries the convention of ``n`` at the goal (in simulation: computed from the
   true line, oriented as in 1, at the desired joints).

`orient_normal` and `orient_sequence` implement it. The true line's orientation that
matches the rule defines the truth: if its fixed parameter has the sign opposite to the
estimate's, no ``theta_hat`` with the fixed value can reach it (Eq. (65) is not
``Wl (theta_hat - theta)`` any more) and `LineFeature.true_parameters` refuses it. A
measurement of the opposite sign (``n -> -n``, ``nd -> -nd``) reverses the whole visual
torque of (62) (it is odd in ``(n, nd)``): the loop drives the line away from its goal.
"""

from __future__ import annotations

import math
import re

import numpy as np

from .errors import DegenerateLineError, ShapeError, SingularEstimateError
from .gains import as_gain
from .linalg import SKEW_BASIS, as_joint_vector, numerical_rank, skew
from .robots import inverse_pose_columns, inverse_pose_derivatives_batch

__all__ = [
    "LineFeature",
    "PARAMETERIZATIONS",
    "LINE_PARAMETERIZATIONS",
    "cofactor",
    "lift_line_pose",
    "lift_line_pose_batch",
]

#: Length of the lifted pose vector ``h(q) = [vec(R); vec(sk(xi) R)]``.
N_LIFT = 18
#: The two parameterizations and their number of products ``phi`` (one is fixed).
PARAMETERIZATIONS = {"paper": 108, "minimal": 54}
#: Names of the parameterizations (what a configuration may ask for).
LINE_PARAMETERIZATIONS = tuple(PARAMETERIZATIONS)
#: Default fixed parameter (a term-(24) product ``N_ij u_k``, 1-based names).
DEFAULT_FIXED = "N31*u2"
#: ``|n| - 1`` tolerated in a measured normal.
UNIT_TOL = 1e-6

#: Ordered pairs ``(a, b)``, ``a != b``, of the paper's term (23) products ``x_a u_b``.
_PAIRS = [(a, b) for a in range(3) for b in range(3) if a != b]


def cofactor(matrix):
    """``cof(A)`` with ``(A a) x (A c) = cof(A) (a x c)``: columns ``a2 x a3, a3 x a1, a1 x a2``.

    Equal to ``det(A) A^-T`` when ``A`` is invertible, defined for every 3 x 3 ``A``.
    """
    a = np.asarray(matrix, dtype=float)
    if a.shape != (3, 3):
        raise ShapeError(f"expected a 3 x 3 matrix, got shape {a.shape}")
    c1, c2, c3 = a[:, 0], a[:, 1], a[:, 2]
    return np.column_stack([np.cross(c2, c3), np.cross(c3, c1), np.cross(c1, c2)])


def _skew_times_map():
    """``L`` (9, 27) with ``vec(G) = vec(R) @ L`` for ``G[3 i + j, a] = (sk(e_a) R)_ij``, so that
    ``vec(sk(x) R) = G x`` (row-major ``vec``)."""
    out = np.zeros((3, 3, 3, 3, 3))  # [l, j', i, j, a]
    for a_, i, l_, j in np.ndindex(3, 3, 3, 3):
        out[l_, j, i, j, a_] = SKEW_BASIS[a_, 3 * i + l_]
    return out.reshape(9, 27)


_SKEW_TIMES = _skew_times_map()


def lift_line_pose(arm, q):
    """``h(q) = [vec(R); vec(sk(xi) R)]`` (18,) and ``dh/dq`` (18, n), Eqs. (2), (20).

    ``b = Theta h(q)`` for every line; see the module docstring.
    ``d(sk(xi) R)/dq_k = sk(dxi/dq_k) R + sk(xi) dR/dq_k``.
    """
    rotation, xi, d_rotation, d_xi = inverse_pose_columns(arm, q)
    n = d_xi.shape[1]
    skew_xi = xi.dot(SKEW_BASIS).reshape(3, 3)
    lifted = np.concatenate((rotation.ravel(), skew_xi.dot(rotation).ravel()))
    # columns k: vec(sk(dxi_k) R) = G(R) dxi_k, and vec(sk(xi) dR_k) with (j, k) as columns
    d_skew = rotation.ravel().dot(_SKEW_TIMES).reshape(9, 3).dot(d_xi)
    d_skew += skew_xi.dot(d_rotation.reshape(3, 3 * n)).reshape(9, n)
    return lifted, np.concatenate((d_rotation, d_skew))


def lift_line_pose_batch(arm, Q):
    """`lift_line_pose` at every row of ``Q`` (T, n): ``h`` (T, 18) and ``dh/dq`` (T, 18, n).

    From `vslib.robots.inverse_pose_derivatives_batch` (Eqs. (2), (20)); equal to
    `lift_line_pose` sample by sample (to round-off).
    """
    rotation, xi, d_rotation, d_xi = inverse_pose_derivatives_batch(arm, Q)
    count, n = d_xi.shape[:2]
    skew_xi = (xi @ SKEW_BASIS).reshape(count, 3, 3)
    lifted = np.empty((count, N_LIFT))
    lifted[:, :9] = rotation.reshape(count, 9)
    lifted[:, 9:] = (skew_xi @ rotation).reshape(count, 9)
    d_skew = (d_xi @ SKEW_BASIS).reshape(count, n, 3, 3)  # sk(dxi/dq_k)
    d_lifted = np.empty((count, N_LIFT, n))
    d_lifted[:, :9] = d_rotation.reshape(count, n, 9).transpose(0, 2, 1)
    d_product = d_skew @ rotation[:, None] + skew_xi[:, None] @ d_rotation
    d_lifted[:, 9:] = d_product.reshape(count, n, 9).transpose(0, 2, 1)
    return lifted, d_lifted


def _product_names(parameterization):
    names = []
    if parameterization == "paper":
        for i in range(3):
            for l_ in range(3):
                for a, b in _PAIRS:
                    names.append(f"N{i + 1}{l_ + 1}*x{a + 1}u{b + 1}")
        names += [f"N{i + 1}{j + 1}*u{k + 1}" for i in range(3) for j in range(3) for k in range(3)]
        names += [f"P{i + 1}{j + 1}*u{k + 1}" for i in range(3) for j in range(3) for k in range(3)]
    else:
        names += [
            f"N{i + 1}{j + 1}*m{k + 1}+P{i + 1}{j + 1}*u{k + 1}"
            for i in range(3)
            for j in range(3)
            for k in range(3)
        ]
        names += [f"N{i + 1}{j + 1}*u{k + 1}" for i in range(3) for j in range(3) for k in range(3)]
    return names


def _theta_map(parameterization):
    """``E`` (54, n_phi) with ``vec(Theta) = E phi`` (``Theta`` row-major, 3 x 18)."""
    n_phi = PARAMETERIZATIONS[parameterization]
    E = np.zeros((3 * N_LIFT, n_phi))

    def theta_index(i, col):
        return N_LIFT * i + col

    if parameterization == "minimal":
        # the layout is [C (27, i-major), D (27, i-major)]
        for i in range(3):
            for jk in range(9):
                E[theta_index(i, jk), 9 * i + jk] = 1.0
                E[theta_index(i, 9 + jk), 27 + 9 * i + jk] = 1.0
        return E
    # paper: [term (23): N_il x_a u_b (54) | term (24): N_ij u_k (27) | term (25): P_ij u_k]
    for i in range(3):
        for l_ in range(3):
            for p, (a, b) in enumerate(_PAIRS):
                k = 3 - a - b  # m_k = x_a u_b - x_b u_a when (k, a, b) is cyclic
                sign = 1.0 if (a - k) % 3 == 1 else -1.0
                E[theta_index(i, 3 * l_ + k), 18 * i + 6 * l_ + p] = sign
        for jk in range(9):
            E[theta_index(i, 9 + jk), 54 + 9 * i + jk] = 1.0
            E[theta_index(i, jk), 81 + 9 * i + jk] = 1.0
    return E


class LineFeature:
    """Model of one fixed 3-D line seen by the eye-in-hand camera of ``arm`` (Sec. II.D, IV).

    All quantities are the paper's, scaled by ``|p_l|`` (Remark 2): with the parameters of
    `true_parameters`, ``b(q, theta)`` is ``b / |p_l|``, ``ndot = L qd / |b|`` and
    ``d|b|/dt = c . qd``. Image normals ``n`` are ``(3,)`` (or ``(1, 3)``) unit vectors.

    Parameters
    ----------
    arm : DHArm
        The robot (kinematics only).
    parameterization : {"paper", "minimal"}
        The paper's 108 products or the 54 independent combinations (module docstring).
    fixed : str, optional
        Name of the fixed parameter ``p_l``, a term-(24) product ``"N{i}{j}*u{k}"``
        (1-based). Default ``"N31*u2"``.
    fixed_sign : {+1, -1, None}, optional
        ``sign(p_l)``, the fixed estimate. ``None`` takes it from the first products given
        to `true_parameters` or `initial_estimate`; an ``M`` and line of the other sign are
        refused afterwards.
    check_fixed : bool, optional
        Check (over 40 random configurations of the arm) that the fixed parameter's
        regressor column is not in the span of the others, i.e. that fixing it removes the
        scale and leaves no trivial solution ``b_hat = 0``. Default True.

    Examples
    --------
    >>> from vslib.robots import PaperArm
    >>> LineFeature(PaperArm()).n_params, LineFeature(PaperArm(), "minimal").n_params
    (107, 53)
    """

    def __init__(
        self, arm, parameterization="paper", fixed=DEFAULT_FIXED, fixed_sign=None, check_fixed=True
    ):
        if parameterization not in PARAMETERIZATIONS:
            raise ValueError(
                f"unknown parameterization {parameterization!r} (allowed: 'paper', 'minimal')"
            )
        if fixed_sign not in (None, 1, -1, 1.0, -1.0):
            raise SingularEstimateError(f"fixed_sign must be +1, -1 or None, got {fixed_sign}")
        self.arm = arm
        self.n = arm.n
        self.parameterization = parameterization
        self._names = _product_names(parameterization)
        if fixed not in self._names or not re.fullmatch(r"N[1-3][1-3]\*u[1-3]", fixed):
            raise SingularEstimateError(
                f"fixed parameter {fixed!r}: must be a term-(24) product 'N{{i}}{{j}}*u{{k}}' "
                "(the only products whose regressor column is their own; others leave the "
                "trivial solution b_hat = 0)"
            )
        self.fixed = fixed
        self._fixed_index = self._names.index(fixed)
        self._n_phi = len(self._names)
        self._free = np.array([i for i in range(self._n_phi) if i != self._fixed_index])
        self.n_params = self._n_phi - 1
        self._sign_fixed = fixed_sign is not None
        self.fixed_sign = 1.0 if fixed_sign is None else float(fixed_sign)
        #: One line: one feature with one depth ``|b|`` (what simulators size by).
        self.n_lines = 1
        self.n_features = 1
        self.error_size = 3
        self.n_errors = 3
        self.E = _theta_map(parameterization)
        self._E_free = np.ascontiguousarray(self.E[:, self._free])
        self._e_fixed = self.E[:, self._fixed_index].copy()
        if check_fixed:
            self._check_fixed()

    def __repr__(self):
        return (
            f"LineFeature(n={self.n}, parameterization={self.parameterization!r}, "
            f"n_params={self.n_params}, fixed={self.fixed!r})"
        )

    # -- parameters -----------------------------------------------------------------
    def product_names(self):
        """Names of all products ``phi`` (1-based indices), the fixed one included."""
        return list(self._names)

    def parameter_names(self):
        """Names of the ``n_params`` estimated parameters, in the order of ``theta``."""
        return [self._names[i] for i in self._free]

    def products(self, M, xP, u):
        """Unscaled products ``phi`` of Eqs. (22)-(25) for ``M`` and the line ``(xP, u)``."""
        M = np.asarray(M, dtype=float)
        if M.shape != (3, 4):
            raise ShapeError(f"M: expected shape (3, 4), got {M.shape}")
        xP, u = _line(xP, u)
        omega, chi = M[:, :3], M[:, 3]
        N = cofactor(omega)
        P = skew(chi) @ omega
        if self.parameterization == "paper":
            pairs = np.array([xP[a] * u[b] for a, b in _PAIRS])
            return np.concatenate(
                [
                    np.einsum("il,p->ilp", N, pairs).ravel(),
                    np.einsum("ij,k->ijk", N, u).ravel(),
                    np.einsum("ij,k->ijk", P, u).ravel(),
                ]
            )
        m = np.cross(xP, u)
        return np.concatenate(
            [
                (np.einsum("ij,k->ijk", N, m) + np.einsum("ij,k->ijk", P, u)).ravel(),
                np.einsum("ij,k->ijk", N, u).ravel(),
            ]
        )

    def true_parameters(self, M, xP, u):
        """``theta = phi[free] / |p_l|`` for ``M`` and the line ``(xP, u)`` (Remark 2).

        Raises
        ------
        SingularEstimateError
            If ``p_l = 0`` (choose another fixed parameter or line) or its sign differs
            from ``fixed_sign`` (the estimate and the truth disagree on the sign: see
            the module docstring).
        """
        phi = self.products(M, xP, u)
        p_l = phi[self._fixed_index]
        scale = float(np.max(np.abs(phi)))
        if not np.isfinite(p_l) or abs(p_l) <= 1e-12 * scale:
            raise SingularEstimateError(
                f"the fixed parameter {self.fixed} = {p_l:.3g} is zero for this camera and "
                "line: the normalization of Remark 2 is undefined; fix another N_ij u_k"
            )
        sign = float(np.sign(p_l))
        if not self._sign_fixed:
            self.fixed_sign = sign
            self._sign_fixed = True
        elif sign != self.fixed_sign:
            raise SingularEstimateError(
                f"sign({self.fixed}) = {sign:+.0f} but the fixed estimate is "
                f"{self.fixed_sign:+.0f}: the estimate and the truth disagree on the sign, "
                "so no estimate with the fixed value can reach the truth (orient u, or the "
                "measured n, consistently: see the sign rule of vslib.lines)"
            )
        return phi[self._free] / abs(p_l)

    def initial_estimate(self, K_hat, T_ce_hat, xP_hat, u_hat):
        """``theta_hat(0)`` from estimates of ``K``, ``T_ec^-1`` and the line, over ``|p_l|``."""
        M_hat = np.asarray(K_hat, dtype=float) @ np.asarray(T_ce_hat, dtype=float)[:3, :]
        return self.true_parameters(M_hat, xP_hat, u_hat)

    def theta_matrix(self, theta):
        """``Theta`` (3, 18) with ``b = Theta h(q)``, from ``theta`` and the fixed parameter."""
        return (self._E_free @ self._theta(theta) + self.fixed_sign * self._e_fixed).reshape(
            3, N_LIFT
        )

    def _theta(self, theta):
        theta = np.asarray(theta, dtype=float)
        if theta.shape != (self.n_params,):
            raise ShapeError(f"theta: expected shape ({self.n_params},), got {theta.shape}")
        if not np.all(np.isfinite(theta)):
            raise ShapeError("theta: contains non-finite values")
        return theta

    def _check_fixed(self, n_configurations=40):
        """Refuse a fixed parameter whose regressor column lies in the span of the others."""
        rng = np.random.default_rng(0)
        stacked = np.vstack(
            [
                self.product_regressor(rng.uniform(-np.pi, np.pi, self.n))
                for _ in range(n_configurations)
            ]
        )
        others = np.delete(stacked, self._fixed_index, axis=1)
        if numerical_rank(stacked) == numerical_rank(others):
            raise SingularEstimateError(
                f"fixed parameter {self.fixed}: its regressor column is in the span of the "
                f"others for this arm ({type(self.arm).__name__}), so b_hat = 0 stays "
                "reachable (trivial solution); fix another N_ij u_k"
            )

    # -- checks ---------------------------------------------------------------------
    def check_measurement(self, n, name="n"):
        """``n`` as a ``(1, 3)`` unit normal, or raise `ShapeError`/`DegenerateLineError`."""
        normal = np.asarray(n, dtype=float)
        if normal.shape not in ((3,), (1, 3)):
            raise ShapeError(f"{name}: expected shape (3,) or (1, 3), got {normal.shape}")
        normal = normal.reshape(1, 3)
        if not np.all(np.isfinite(normal)):
            raise ShapeError(f"{name}: contains non-finite values {normal.ravel()}")
        if abs(float(np.linalg.norm(normal)) - 1.0) > UNIT_TOL:
            raise DegenerateLineError(
                f"{name}: an image-line normal must be a unit vector, |{name}| = "
                f"{np.linalg.norm(normal):.6g}"
            )
        return normal

    def _error(self, dn, name="dn"):
        error = np.asarray(dn, dtype=float)
        if error.shape not in ((3,), (1, 3)):
            raise ShapeError(f"{name}: expected shape (3,) or (1, 3), got {error.shape}")
        if not np.all(np.isfinite(error)):
            raise ShapeError(f"{name}: contains non-finite values {error.ravel()}")
        return error.reshape(1, 3)

    def _q(self, q):
        return as_joint_vector(q, self.n)

    def _gain(self, B):
        return as_gain(B, 3, "B")

    # -- kinematic quantities (Eqs. (20), (27), (29)-(34)) --------------------------
    def b(self, q, theta):
        """Scaled ``b = Theta h(q)`` of Eq. (27), shape (3,)."""
        lifted, _ = lift_line_pose(self.arm, self._q(q))
        return self.theta_matrix(theta) @ lifted

    def normal(self, q, theta):
        """``b / |b|`` predicted by ``theta`` at ``q`` (Eq. (28)); raises if ``b = 0``."""
        b = self.b(q, theta)
        size = float(np.linalg.norm(b))
        if size == 0.0:
            raise DegenerateLineError("b = 0: the line passes through the camera centre")
        return b / size

    def depth(self, q, theta):
        """``|b|`` (scaled), the line's depth-like quantity of Eq. (34)."""
        return float(np.linalg.norm(self.b(q, theta)))

    def b_jacobian(self, q, theta):
        """``db/dq = Theta dh/dq`` (3, n), equal to ``F diag(R, R) J`` of Eq. (29)."""
        _, d_lifted = lift_line_pose(self.arm, self._q(q))
        return self.theta_matrix(theta) @ d_lifted

    def depth_rate(self, q, n, theta):
        """``c = n^T db/dq`` (n,), ``d|b|/dt = c . qd`` for ``n = b/|b|``, Eq. (33)."""
        normal = self.check_measurement(n)[0]
        return normal @ self.b_jacobian(q, theta)

    def interaction_matrix(self, q, n, theta):
        """Depth-independent ``L = (I - n n^T) db/dq`` (3, n), ``ndot = L qd / |b|``, Eq. (34)."""
        normal = self.check_measurement(n)[0]
        jac = self.b_jacobian(q, theta)
        return jac - np.outer(normal, normal @ jac)

    def closed_loop_terms(self, q, n, theta):
        """``(L, |b|, c)`` stacked per line: ``(1, 3, n)``, ``(1,)``, ``(1, n)`` (Eqs. (33)-(34)).

        What the Lyapunov rate (72) needs: ``ndot = L qd / |b|``, ``d|b|/dt = c . qd``.
        """
        q = self._q(q)
        normal = self.check_measurement(n)[0]
        lifted, d_lifted = lift_line_pose(self.arm, q)
        theta_matrix = self.theta_matrix(theta)
        jac = theta_matrix @ d_lifted
        rate = normal @ jac
        interaction = jac - np.outer(normal, rate)
        depth = np.linalg.norm(theta_matrix @ lifted)
        return interaction[None], np.array([depth]), rate[None]

    def closed_loop_terms_batch(self, Q, normals, theta):
        """`closed_loop_terms` at every sample: ``(L, |b|, c)`` of shapes ``(T, 1, 3, n)``,
        ``(T, 1)``, ``(T, 1, n)`` (Eqs. (33)-(34)).

        Parameters
        ----------
        Q : array_like, shape (T, n)
        normals : array_like, shape (T, 1, 3)
            Unit image-line normals of each sample; not checked.
        theta : array_like, shape (n_params,)
            One parameter vector for all samples (the truth).
        """
        lifted, d_lifted = lift_line_pose_batch(self.arm, Q)
        normals = np.asarray(normals, dtype=float)
        theta_matrix = self.theta_matrix(theta)
        jac = theta_matrix @ d_lifted  # (T, 3, n)
        rate = normals @ jac  # (T, 1, n)
        interaction = jac - normals.transpose(0, 2, 1) * rate
        depth = np.linalg.norm(lifted @ theta_matrix.T, axis=1)
        return interaction[:, None], depth[:, None], rate

    def invariant_set_matrix(self, q, n, nd, theta):
        """The matrix of Eq. (77): ``J^T diag(R^T, R^T) F^T (I - (n/2 + nd/2) n^T)^T`` (n, 3).

        Equal to ``L^T + c^T dn^T / 2`` with ``dn = n - nd``. At the invariant set (76) it
        multiplies ``B dn``; ``det(I - (n/2 + nd/2) n^T) = (1 - n^T nd)/2`` (78).
        """
        normal = self.check_measurement(n)[0]
        goal = self.check_measurement(nd, "nd")[0]
        jac = self.b_jacobian(q, theta)
        return jac.T @ (np.eye(3) - np.outer(0.5 * (normal + goal), normal)).T

    # -- regressors (Eqs. (64), (65)) -----------------------------------------------
    def product_regressor(self, q):
        """``Phi_l(q)`` (3, n_phi) with ``b = Phi_l(q) phi`` (unscaled), Eq. (21)."""
        lifted, _ = lift_line_pose(self.arm, self._q(q))
        # d b_i / d Theta[r, c] = delta_ir h_c, then through E
        per_theta = np.einsum("ir,c->irc", np.eye(3), lifted).reshape(3, -1)
        return per_theta @ self.E

    def _scatter(self, per_theta):
        """``(..., 3, 18)`` Theta-layout gradients into ``(free, fixed)`` parameter space."""
        flat = per_theta.reshape(per_theta.shape[:-2] + (3 * N_LIFT,))
        return flat @ self._E_free, flat @ self._e_fixed

    @staticmethod
    def _weights(normals, dn, B):
        """``w = (I - n n^T) B dn + n (dn^T B dn) / 2`` (3 per line): the visual torque of
        Eq. (62) is ``-dh/dq^T Theta_hat^T w``."""
        b_dn = dn.dot(B.T)  # (..., S, 3)
        along = np.einsum("...i,...i->...", normals, b_dn)
        quadratic = np.einsum("...i,...i->...", dn, b_dn)
        return b_dn - normals * (along - 0.5 * quadratic)[..., None]

    def control_regressor(self, q, n, dn, B):
        """``Yl`` (n, n_params) of Eq. (64) for the image error ``dn = n - nd``.

        For every ``theta_hat``,
        ``Yl (theta_hat - theta) = (L^T + c^T dn^T/2) B dn - (L_hat^T + c_hat^T dn^T/2) B dn``.
        """
        normal = self.check_measurement(n)
        error = self._error(dn)
        _, d_lifted = lift_line_pose(self.arm, self._q(q))
        weights = self._weights(normal, error, self._gain(B))[0]
        per_theta = -np.einsum("r,cm->mrc", weights, d_lifted)
        return self._scatter(per_theta)[0]

    def estimation_regressor(self, q, n):
        """``Wl`` (3, n_params) of Eq. (65): ``el(theta_hat) = Wl (theta_hat - theta)``."""
        return self.estimation_terms(self._q(q), self.check_measurement(n))[0]

    def estimation_terms(self, q, normals):
        """``(Wl, w_fixed)`` with ``el(theta_hat) = Wl theta_hat + w_fixed * fixed_sign``
        (Eq. (65)); no input checks (``q`` float ``(n,)``, ``normals`` ``(1, 3)`` unit)."""
        lifted, _ = lift_line_pose(self.arm, q)
        normal = normals[0]
        projector = np.eye(3) - np.outer(normal, normal)
        per_theta = np.einsum("er,c->erc", projector, lifted)
        return self._scatter(per_theta)

    def projection_error(self, q, n, theta):
        """``el = b_hat - (b_hat^T n) n`` (3,) of Eq. (65); zero at the true parameters."""
        normal = self.check_measurement(n)[0]
        b = self.b(q, theta)
        return b - (b @ normal) * normal

    def control_terms(self, q, qd, normals, nd, theta_hat, B):
        """The visual torque of Eq. (62), ``Yl^T qd`` of Eq. (66) and ``|b_hat|``, in one pass.

        ``tau_visual = -(L_hat^T + c_hat^T dn^T / 2) B dn`` with ``dn = n - nd``. With
        ``w = (I - n n^T) B dn + n dn^T B dn / 2`` it is ``-dh/dq^T Theta_hat^T w``, and
        ``Yl^T qd`` has the entries ``-w[r] (dh/dq qd)[c]`` in the ``Theta`` layout, so
        neither ``L_hat`` nor ``Yl`` is formed. No input checks (the controller's hot path).

        Returns
        -------
        tau_visual : ndarray, shape (n,)
        regressor_qd : ndarray, shape (n_params,)
            ``Yl^T qd`` (the paper's (66) prints ``Yl qd``; the transpose is meant).
        depth_hat : ndarray, shape (1,)
        """
        lifted, d_lifted = lift_line_pose(self.arm, q)
        theta_matrix = (self._E_free @ theta_hat + self.fixed_sign * self._e_fixed).reshape(
            3, N_LIFT
        )
        weights = self._weights(normals, normals - nd, B)[0]
        visual = -(weights @ theta_matrix) @ d_lifted
        regressor_qd = -np.outer(weights, d_lifted @ qd).ravel() @ self._E_free
        depth_hat = np.array([math.sqrt(float(np.sum((theta_matrix @ lifted) ** 2)))])
        return visual, regressor_qd, depth_hat

    def control_terms_batch(self, Q, Qd, normals, nd, Theta_hat, B):
        """`control_terms` at every sample of a run (Eqs. (62), (66)).

        Parameters
        ----------
        Q, Qd : array_like, shape (T, n)
        normals : array_like, shape (T, 1, 3)
            Measured unit normals of each sample.
        nd : array_like, shape (1, 3)
            The desired normal.
        Theta_hat : array_like, shape (T, n_params)
        B : ndarray, shape (3, 3)

        Returns
        -------
        tau_visual : ndarray, shape (T, n)
        regressor_qd : ndarray, shape (T, n_params)
            ``Yl^T qd`` at each sample.
        depth_hat : ndarray, shape (T, 1)
        """
        lifted, d_lifted = lift_line_pose_batch(self.arm, Q)
        Qd, Theta_hat = np.asarray(Qd, dtype=float), np.asarray(Theta_hat, dtype=float)
        normals = np.asarray(normals, dtype=float)
        count = lifted.shape[0]
        theta_matrix = (Theta_hat @ self._E_free.T + self.fixed_sign * self._e_fixed).reshape(
            count, 3, N_LIFT
        )
        weights = self._weights(normals, normals - nd, B)  # (T, 1, 3)
        visual = -((weights @ theta_matrix) @ d_lifted)[:, 0, :]
        rate = (d_lifted @ Qd[:, :, None])[:, None, :, 0]  # dh/dq qd, (T, 1, 18)
        per_theta = weights.transpose(0, 2, 1) * rate  # (T, 3, 18)
        regressor_qd = -(per_theta.reshape(count, 3 * N_LIFT) @ self._E_free)
        homogeneous = (theta_matrix @ lifted[:, :, None])[:, :, 0]
        depth_hat = np.sqrt(np.sum(homogeneous**2, axis=1))[:, None]
        return visual, regressor_qd, depth_hat


def _line(xP, u):
    xP = np.asarray(xP, dtype=float)
    u = np.asarray(u, dtype=float)
    for name, value in (("xP", xP), ("u", u)):
        if value.shape != (3,):
            raise ShapeError(f"{name}: expected shape (3,), got {value.shape}")
        if not np.all(np.isfinite(value)):
            raise ShapeError(f"{name}: contains non-finite values {value}")
    if not np.any(u):
        raise DegenerateLineError("u = 0: a line needs a non-zero direction")
    return xP, u
