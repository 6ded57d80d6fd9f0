"""Robot models: kinematics and rigid-body dynamics (Sec. III.A and Sec. V).

The dynamics follow the convention of Modern Robotics and of most libraries,

    H(q) qdd + C(q, qd) qd + G(q) = tau,                                   (36')

with ``C`` built from the Christoffel symbols of ``H``, so that ``Hdot - 2 C`` is
skew-symmetric. The paper writes the same equation as Eq. (36),
``H qdd + (Hdot/2 + C_paper) qd + G = tau`` with a skew-symmetric ``C_paper``: the two
are related by ``C_paper = C - Hdot/2``.

`PaperArm` is the 3-DOF arm of the experiments (Sec. V). The paper gives link 1's
inertia about the vertical axis (0.005 kg m^2), the masses (0.167, 0.1 kg) and lengths
(0.145, 0.1285 m) of links 2 and 3. Our documented choices where it is silent:

* standard DH, ``T_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``, ``d = (0.10, 0, 0)`` m
  (the shoulder height is ours), ``a = (0, 0.145, 0.1285)`` m, ``alpha = (pi/2, 0, 0)``;
* the end-effector frame is DH frame 3, at the tip of link 3;
* link 1 contributes only its 0.005 kg m^2 about the vertical axis (no mass);
* links 2 and 3 are uniform slender rods: centre of mass at mid-length, ``m l^2/12``
  about both transverse axes, zero about their own axis; ``g = 9.81`` m/s^2.

The arm interface
-----------------
What the controllers and simulators use of an arm, so that other arms can be added:
``n``; ``fkine(q)`` (4, 4); ``jacobian(q)`` (6, n) with rows ``[v; omega]`` in the base
frame, ``v`` at the end-effector origin; ``kinematics(q)`` both at once; ``inertia(q)``,
``inertia_derivatives(q)`` (n, n, n) indexed ``[k, i, j] = dH_ij/dq_k``,
``coriolis(q, qd)``, ``gravity(q)``, ``dynamics(q, qd)`` (``(H, C, G)`` at once),
``forward_dynamics(q, qd, tau)``: the `vslib.protocols.Arm` protocol. The methods check
their inputs; ``kinematics``, ``dynamics``, ``gravity`` and ``forward_dynamics`` take
``check=False`` for the simulators' hot path, which passes float arrays it made itself.

Batched over the samples of a run (the post-processing of `vslib.simulate`), optionally:
``kinematics_batch(Q)`` (every `DHArm`: ``(T, 4, 4)``, ``(T, 6, n)``) and, for `PaperArm`,
``inertia_batch``, ``inertia_derivatives_batch``, ``gravity_batch``, ``dynamics_batch``
and ``forward_dynamics_batch``, each equal to its per-sample method row by row. An arm
without them (the pybullet arms' dynamics) is evaluated sample by sample (`over_samples`).
"""

from __future__ import annotations

import functools
import math
import tempfile
from pathlib import Path

import numpy as np

from .errors import ShapeError
from .linalg import SKEW_BASIS, as_joint_vector, cross_rows
from .urdf import dh_to_urdf, import_pybullet, load_torque_controlled

__all__ = [
    "DHArm",
    "PaperArm",
    "PybulletArm",
    "Puma560",
    "ROBOT_MODELS",
    "ROBOT_DOF",
    "christoffel_coriolis",
    "paper_arm_accelerations",
    "inverse_pose_columns",
    "inverse_pose_derivatives",
    "inverse_pose_derivatives_batch",
    "kinematics_batch",
    "over_samples",
]


_IDENTITY4 = np.eye(4)
_IDENTITY4.flags.writeable = False


def _link_entries(qi, ca, sa, a, d):
    """The 16 entries (row-major) of ``T_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)`` at
    ``q_i``, from ``cos alpha_i``, ``sin alpha_i``, ``a_i`` and ``d_i``."""
    c, s = math.cos(qi), math.sin(qi)
    return (
        c, -s * ca, s * sa, a * c,
        s, c * ca, -c * sa, a * s,
        0.0, sa, ca, d,
        0.0, 0.0, 0.0, 1.0,
    )  # fmt: skip


class DHArm:
    """A serial arm of revolute joints in standard Denavit-Hartenberg form.

    ``T_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)`` and ``Te = T_1 T_2 ... T_n``.

    Parameters
    ----------
    d, a, alpha : array_like, shape (n,)
        DH offsets (m), link lengths (m) and twists (rad).
    name : str, optional
    """

    def __init__(self, d, a, alpha, name="arm"):
        self.d = np.asarray(d, dtype=float)
        self.a = np.asarray(a, dtype=float)
        self.alpha = np.asarray(alpha, dtype=float)
        if not (self.d.ndim == 1 and self.d.shape == self.a.shape == self.alpha.shape):
            raise ShapeError("d, a and alpha must be 1-D arrays of one length")
        self.n = self.d.size
        self.name = name
        self._cos_alpha = np.cos(self.alpha)
        self._sin_alpha = np.sin(self.alpha)
        # the constants of each link as floats, for `fkine_all`'s entries
        self._link_constants = list(
            zip(
                self._cos_alpha.tolist(),
                self._sin_alpha.tolist(),
                self.a.tolist(),
                self.d.tolist(),
                strict=True,
            )
        )
        self._last_kinematics = None  # (key, Te, J) of the last `kinematics` call

    def __repr__(self):
        return f"{type(self).__name__}(n={self.n})"

    def _check_q(self, q, name="q"):
        return as_joint_vector(q, self.n, name)

    def link_transform(self, i, qi):
        """DH transform ``T_i`` of joint ``i`` (0-based) at angle ``qi``."""
        return np.array(_link_entries(qi, *self._link_constants[i])).reshape(4, 4)

    def fkine_all(self, q):
        """Poses of DH frames 0..n in the base frame, shape ``(n+1, 4, 4)``:
        ``T_1 T_2 ... T_i`` of `link_transform`, bit for bit (the entries of every link
        are made in one array, a hot path of the controllers)."""
        q = self._check_q(q)
        entries = []
        for qi, constants in zip(q.tolist(), self._link_constants, strict=True):
            entries += _link_entries(qi, *constants)
        links = np.array(entries).reshape(self.n, 4, 4)
        frames = np.empty((self.n + 1, 4, 4))
        frames[0] = _IDENTITY4
        for i in range(self.n):
            np.matmul(frames[i], links[i], out=frames[i + 1])
        return frames

    def fkine(self, q):
        """End-effector pose ``Te(q)`` in the base frame, shape ``(4, 4)``."""
        return self._kinematics(self._check_q(q))[0]

    def _jacobian_from_frames(self, frames, point):
        axes = frames[:-1, :3, 2]
        origins = frames[:-1, :3, 3]
        lever = point - origins
        linear = cross_rows(axes, lever)
        return np.vstack([linear.T, axes.T])

    def jacobian(self, q):
        """Geometric Jacobian at the end-effector origin, rows ``[v; omega]`` in the base frame.

        Returns
        -------
        ndarray, shape (6, n)
            ``[v; omega] = J(q) qd`` with ``v`` the velocity of the end-effector origin.
        """
        return self._kinematics(self._check_q(q))[1]

    def _kinematics(self, q):
        frames = self.fkine_all(q)
        return frames[-1], self._jacobian_from_frames(frames, frames[-1, :3, 3])

    def kinematics(self, q, check=True):
        """``(Te, J)`` computed together (one forward pass).

        Parameters
        ----------
        q : array_like, shape (n,)
        check : bool, optional
            Check ``q`` (shape, finite). The simulators and controllers pass float arrays
            they made themselves and skip the check (``check=False``), as scipy's
            ``check_finite=False`` does.

        Returns
        -------
        Te : ndarray, shape (4, 4)
        J : ndarray, shape (6, n)
            Fresh arrays at every call. The last result is kept: a simulator's step asks
            for the same ``q`` more than once (the measurement, the law, its events),
            and a repeated ``q`` (the same bytes) gets copies of it, equal bit for bit to
            a new computation.
        """
        if check:
            q = self._check_q(q)
        if type(q) is not np.ndarray or q.dtype.kind != "f":
            return self._kinematics(q)
        key = (q.dtype.str, q.shape, q.tobytes())
        last = self._last_kinematics
        if last is None or last[0] != key:
            te, jac = self._kinematics(q)
            last = self._last_kinematics = (key, te, jac)
        return last[1].copy(), last[2].copy()

    def dynamics(self, q, qd, check=True):
        """``(H, C, G)`` at ``(q, qd)`` at once: inertia, Christoffel Coriolis matrix and
        gravity torque of ``H qdd + C qd + G = tau`` (Eq. (36)); ``check`` as in `kinematics`."""
        if check:
            q, qd = self._check_q(q), self._check_q(qd, "qd")
        return self._dynamics(q, qd)

    # -- batched over samples (post-processing of a run) ----------------------------
    def _check_batch(self, Q, name="Q"):
        Q = np.asarray(Q, dtype=float)
        if Q.ndim != 2 or Q.shape[1] != self.n:
            raise ShapeError(f"{name}: expected shape (T, {self.n}), got {Q.shape}")
        return Q

    def kinematics_batch(self, Q):
        """``(Te, J)`` of `kinematics` at every row of ``Q``: the DH product over the joints
        with ``(T, ...)`` arrays, ``Te = T_1 T_2 ... T_n``, ``J = [z_i x (pe - o_i); z_i]``.

        Parameters
        ----------
        Q : array_like, shape (T, n)
            Joint angles of ``T`` samples (not checked for finiteness: a non-finite row
            gives non-finite results in that row only).

        Returns
        -------
        Te : ndarray, shape (T, 4, 4)
        J : ndarray, shape (T, 6, n)
            Equal to ``kinematics(Q[t])`` for every ``t`` (to round-off).
        """
        Q = self._check_batch(Q)
        count = Q.shape[0]
        c, s = np.cos(Q), np.sin(Q)
        ca, sa = self._cos_alpha, self._sin_alpha
        links = np.zeros((count, self.n, 4, 4))
        links[..., 0, 0] = c
        links[..., 0, 1] = -s * ca
        links[..., 0, 2] = s * sa
        links[..., 0, 3] = self.a * c
        links[..., 1, 0] = s
        links[..., 1, 1] = c * ca
        links[..., 1, 2] = -c * sa
        links[..., 1, 3] = self.a * s
        links[..., 2, 1] = sa
        links[..., 2, 2] = ca
        links[..., 2, 3] = self.d
        links[..., 3, 3] = 1.0
        frames = np.empty((count, self.n + 1, 4, 4))
        frames[:, 0] = np.eye(4)
        for i in range(self.n):
            frames[:, i + 1] = frames[:, i] @ links[:, i]
        axes = frames[:, :-1, :3, 2]  # (T, n, 3)
        lever = frames[:, -1:, :3, 3] - frames[:, :-1, :3, 3]
        jac = np.concatenate(
            [cross_rows(axes, lever).transpose(0, 2, 1), axes.transpose(0, 2, 1)], axis=1
        )
        return frames[:, -1], jac


def paper_arm_accelerations(q2, q3, w1, w2, w3, t0, t1, t2, k):
    """``qdd = H^-1 (tau - C qd - G)`` of the paper's arm (Eq. (36)) with ``C qd`` written
    out (``C`` is never formed): floats for one run, or ``(T,)`` arrays for many.

    ``q1`` does not enter; ``k`` is `PaperArm.dynamics_constants`. The same operations in
    the same order serve `PaperArm.rk4_hold_batch` (on arrays) and the compiled kernel of
    `vslib.kernels` (on floats), so the two give the same bits. Returns
    ``(qdd1, qdd2, qdd3)``.
    """
    q23 = q2 + q3
    c2, s2, c3, s3 = np.cos(q2), np.sin(q2), np.cos(q3), np.sin(q3)
    c23, s23 = np.cos(q23), np.sin(q23)
    h11 = k[0] + (k[1] * c2 + k[2] * c23) * c2 + k[3] * c23 * c23
    h22 = k[4] + k[5] * c3
    h23 = k[6] + 0.5 * k[5] * c3
    cross = k[2] * s23
    a3 = -(cross * c2 + 2.0 * k[3] * c23 * s23)  # dH11/dq3
    a2 = a3 - (2.0 * k[1] * c2 + k[2] * c23) * s2  # dH11/dq2
    d3 = -k[5] * s3  # dH22/dq3
    g3 = k[9] * c23
    w11 = w1 * w1
    r1 = t0 - w1 * (a2 * w2 + a3 * w3)
    r2 = t1 + 0.5 * (a2 * w11 - d3 * w3 * (w2 + w2 + w3)) - (k[8] * c2 + g3)
    r3 = t2 + 0.5 * (a3 * w11 + d3 * w2 * w2) - g3
    det = h22 * k[7] - h23 * h23
    return r1 / h11, (k[7] * r2 - h23 * r3) / det, (h22 * r3 - h23 * r2) / det


class PaperArm(DHArm):
    """The 3-DOF arm of the paper's experiments (Sec. V), with exact closed-form dynamics.

    Joint 1 turns about the vertical axis; joints 2 and 3 turn about horizontal axes, so
    the arm is a two-link planar arm in a vertical plane that turns about the vertical.
    See the module docstring for the parameters and our documented choices.

    Examples
    --------
    >>> arm = PaperArm()
    >>> arm.n
    3
    >>> H = arm.inertia([0.0, 0.3, -0.4])
    >>> bool(np.allclose(H, H.T))
    True
    """

    #: Inertia of link 1 about the vertical axis (kg m^2), Sec. V.
    I1 = 0.005
    #: Masses of links 2 and 3 (kg), Sec. V.
    masses = (0.167, 0.1)
    #: Lengths of links 2 and 3 (m), Sec. V.
    lengths = (0.145, 0.1285)
    #: Shoulder height (m): our choice, the paper gives none.
    shoulder_height = 0.10

    def __init__(self, g=9.81):
        l2, l3 = self.lengths
        super().__init__(
            d=(self.shoulder_height, 0.0, 0.0),
            a=(0.0, l2, l3),
            alpha=(math.pi / 2, 0.0, 0.0),
            name="paper_arm",
        )
        self.g = float(g)
        m2, m3 = self.masses
        # Coefficients of the closed-form H (line integrals over the two rods).
        self._h11_c2 = (m2 / 3.0 + m3) * l2**2
        self._h11_c2c23 = m3 * l2 * l3
        self._h11_c23 = m3 * l3**2 / 3.0
        self._h22 = m2 * l2**2 / 3.0 + m3 * (l2**2 + l3**2 / 3.0)
        self._h22_c3 = m3 * l2 * l3
        self._h23 = m3 * l3**2 / 3.0
        self._h33 = m3 * l3**2 / 3.0
        self._g2 = self.g * (m2 * l2 / 2.0 + m3 * l2)
        self._g23 = self.g * m3 * l3 / 2.0

    # -- link data (one source of truth for the URDF and the tests) -----------------
    def link_inertial_parameters(self):
        """Mass, centre of mass and inertia of each link in its own DH frame.

        Returns
        -------
        list of dict
            One dict per link with ``mass`` (kg), ``com`` (3,) in DH frame ``i`` (m) and
            ``inertia`` (3, 3) about the centre of mass in DH frame ``i`` (kg m^2).
            Link ``i`` (1-based) spans from the origin of frame ``i-1`` to that of
            frame ``i``; in frame ``i`` the rods lie along ``x`` from ``-a_i`` to 0.
        """
        links = [
            {
                "mass": 0.0,
                "com": np.zeros(3),
                # frame 1's y axis is the base z (vertical) axis since alpha_1 = pi/2
                "inertia": np.diag([0.0, self.I1, 0.0]),
            }
        ]
        for mass, length in zip(self.masses, self.lengths, strict=True):
            transverse = mass * length**2 / 12.0
            links.append(
                {
                    "mass": mass,
                    "com": np.array([-length / 2.0, 0.0, 0.0]),
                    "inertia": np.diag([0.0, transverse, transverse]),
                }
            )
        return links

    # -- kinematics in closed form (the generic DH code is the test's independent route) --
    def _pose_entries(self, c1, s1, c2, s2, c23, s23):
        """Entries of ``Te`` (16, row-major) and ``J`` (18, row-major) in closed form, from
        the cosines and sines of ``q1``, ``q2`` and ``q2 + q3``: floats for one sample,
        ``(T,)`` arrays for many (`kinematics_batch`); one formula for both."""
        l2, l3 = self.lengths
        reach = l2 * c2 + l3 * c23  # horizontal distance of the tip from the vertical axis
        height = self.shoulder_height + l2 * s2 + l3 * s23
        reach2 = l2 * c2  # horizontal distance of joint 3
        height2 = self.shoulder_height + l2 * s2
        dz = height - self.shoulder_height
        dz3 = height - height2
        dr3 = reach - reach2
        te = (
            c1 * c23, -c1 * s23, s1, c1 * reach,
            s1 * c23, -s1 * s23, -c1, s1 * reach,
            s23, c23, 0.0, height,
            0.0, 0.0, 0.0, 1.0,
        )  # fmt: skip
        # joint axes z0 = (0,0,1), z1 = z2 = (s1, -c1, 0); v_i = z_i x (pe - o_i)
        jac = (
            -s1 * reach, -c1 * dz, -c1 * dz3,
            c1 * reach, -s1 * dz, -s1 * dz3,
            0.0, reach, dr3,
            0.0, s1, s1,
            0.0, -c1, -c1,
            1.0, 0.0, 0.0,
        )  # fmt: skip
        return te, jac

    def _kinematics(self, q):
        """``(Te, J)`` in closed form; equal to the generic `DHArm` result."""
        q1, q2, q3 = q
        q23 = q2 + q3
        te, jac = self._pose_entries(
            math.cos(q1), math.sin(q1), math.cos(q2), math.sin(q2), math.cos(q23), math.sin(q23)
        )
        entries = np.array(te + jac)  # one array for both (cheaper than two)
        return entries[:16].reshape(4, 4), entries[16:].reshape(6, 3)

    def _inverse_pose_entries(self, c1, s1, c3, s3, c23, s23):
        """Entries of ``R`` (9, row-major), ``xi`` (3), ``dR`` (27: entry by joint) and
        ``dxi`` (9: entry by joint) from the cosines and sines of ``q1``, ``q3`` and
        ``q2 + q3``: floats for one sample, ``(T,)`` arrays for many; one formula for both."""
        l2, l3 = self.lengths
        h = self.shoulder_height
        c1c23, s1c23, c1s23, s1s23 = c1 * c23, s1 * c23, c1 * s23, s1 * s23
        along = l2 * s3 - h * c23  # xi_2, and dxi_1/dq3
        across = l2 * c3 + h * s23  # -(xi_1 + l3), and dxi_2/dq3
        return (
            c1c23, s1c23, s23, -c1s23, -s1s23, c23, s1, -c1, 0.0,  # R, row-major
            -(across + l3), along, 0.0,  # xi
            # dR: entry (row-major) by joint
            -s1c23, -c1s23, -c1s23,
            c1c23, -s1s23, -s1s23,
            0.0, c23, c23,
            s1s23, -c1c23, -c1c23,
            -c1s23, -s1c23, -s1c23,
            0.0, -s23, -s23,
            c1, 0.0, 0.0,
            s1, 0.0, 0.0,
            0.0, 0.0, 0.0,
            # dxi: entry by joint
            0.0, -h * c23, along,
            0.0, h * s23, across,
            0.0, 0.0, 0.0,
        )  # fmt: skip

    def inverse_pose_columns(self, q):
        """`vslib.robots.inverse_pose_columns` in closed form: ``Te^-1 = [[R, xi], [0, 1]]``
        (Eq. (2)) and its derivatives, ``(R (3, 3), xi (3,), dR (9, 3), dxi (3, 3))``.

        ``R = Re^T`` has rows ``(c1 c23, s1 c23, s23)``, ``(-c1 s23, -s1 s23, c23)``,
        ``(s1, -c1, 0)``; ``xi = -R pe = (-(l2 c3 + l3 + h s23), l2 s3 - h c23, 0)`` with
        ``h`` the shoulder height (``xi`` does not depend on ``q1``); ``dR/dq2 = dR/dq3``.
        Equal to the generic route from `kinematics` (to round-off; tested). No input checks.
        """
        q1, q2, q3 = q
        q23 = q2 + q3
        entries = np.array(
            self._inverse_pose_entries(
                math.cos(q1),
                math.sin(q1),
                math.cos(q3),
                math.sin(q3),
                math.cos(q23),
                math.sin(q23),
            )  # fmt: skip
        )
        return (
            entries[:9].reshape(3, 3),
            entries[9:12],
            entries[12:39].reshape(9, 3),
            entries[39:].reshape(3, 3),
        )

    def inverse_pose_derivatives_batch(self, Q):
        """`vslib.robots.inverse_pose_derivatives_batch` in closed form (the formulas of
        `inverse_pose_columns`, evaluated on arrays): ``R (T, 3, 3)``, ``xi (T, 3)``,
        ``dR (T, 3, 3, 3)`` with ``dR[t, k] = dR/dq_k``, ``dxi (T, 3, 3)`` with
        ``dxi[t, k] = dxi/dq_k``."""
        Q = self._check_batch(Q)
        count = Q.shape[0]
        q23 = Q[:, 1] + Q[:, 2]
        entries = self._inverse_pose_entries(
            np.cos(Q[:, 0]), np.sin(Q[:, 0]), np.cos(Q[:, 2]), np.sin(Q[:, 2]),
            np.cos(q23), np.sin(q23),
        )  # fmt: skip
        rows = np.empty((len(entries), count))  # entry-major: contiguous writes
        for i, entry in enumerate(entries):
            rows[i] = entry
        columns = rows.T
        return (
            columns[:, :9].reshape(count, 3, 3),
            columns[:, 9:12].copy(),
            columns[:, 12:39].reshape(count, 3, 3, 3).transpose(0, 3, 1, 2),
            columns[:, 39:].reshape(count, 3, 3).transpose(0, 2, 1),
        )

    def kinematics_batch(self, Q):
        """``(Te (T, 4, 4), J (T, 6, 3))`` at every row of ``Q`` (T, 3), in closed form (the
        formulas of `kinematics`, evaluated on arrays)."""
        Q = self._check_batch(Q)
        q23 = Q[:, 1] + Q[:, 2]
        te, jac = self._pose_entries(
            np.cos(Q[:, 0]), np.sin(Q[:, 0]), np.cos(Q[:, 1]), np.sin(Q[:, 1]),
            np.cos(q23), np.sin(q23),
        )  # fmt: skip
        count = Q.shape[0]
        return _stack_entries(te, count, (4, 4)), _stack_entries(jac, count, (6, 3))

    # -- dynamics --------------------------------------------------------------------
    def _inertia_entries(self, c2, s2, c3, s3, c23, s23):
        """``(H11, H22, H23, dH11/dq2, dH11/dq3, dH22/dq3)`` from the cosines and sines of
        ``q2``, ``q3`` and ``q2 + q3``: floats for one sample, ``(T,)`` arrays for many."""
        h11 = (
            self.I1
            + self._h11_c2 * c2 * c2
            + self._h11_c2c23 * c2 * c23
            + self._h11_c23 * c23 * c23
        )
        h22 = self._h22 + self._h22_c3 * c3
        h23 = self._h23 + 0.5 * self._h22_c3 * c3
        dh11_dq2 = (
            -2.0 * self._h11_c2 * c2 * s2
            - self._h11_c2c23 * (s2 * c23 + c2 * s23)
            - 2.0 * self._h11_c23 * c23 * s23
        )
        dh11_dq3 = -self._h11_c2c23 * c2 * s23 - 2.0 * self._h11_c23 * c23 * s23
        dh22_dq3 = -self._h22_c3 * s3
        return h11, h22, h23, dh11_dq2, dh11_dq3, dh22_dq3

    def _inertia_terms(self, q):
        q23 = q[1] + q[2]
        return self._inertia_entries(
            math.cos(q[1]), math.sin(q[1]), math.cos(q[2]), math.sin(q[2]),
            math.cos(q23), math.sin(q23),
        )  # fmt: skip

    def _inertia_terms_batch(self, Q):
        q23 = Q[:, 1] + Q[:, 2]
        return self._inertia_entries(
            np.cos(Q[:, 1]), np.sin(Q[:, 1]), np.cos(Q[:, 2]), np.sin(Q[:, 2]),
            np.cos(q23), np.sin(q23),
        )  # fmt: skip

    def _inertia_matrix_entries(self, terms):
        h11, h22, h23 = terms[:3]
        return (h11, 0.0, 0.0, 0.0, h22, h23, 0.0, h23, self._h33)

    def inertia(self, q):
        """Joint-space inertia matrix ``H(q)``, shape ``(3, 3)``, Eq. (36).

        ``H11 = I1 + (m2/3 + m3) l2^2 c2^2 + m3 l2 l3 c2 c23 + m3 l3^2 c23^2 / 3`` (both
        rods' squared distances to the vertical axis); the planar block is the usual
        two-rod one; ``H12 = H13 = 0`` because the rods' motion in their plane is
        orthogonal to the motion the first joint gives them.
        """
        terms = self._inertia_terms(self._check_q(q))
        return np.array(self._inertia_matrix_entries(terms)).reshape(3, 3)

    def inertia_batch(self, Q):
        """``H`` of `inertia` at every row of ``Q`` (T, 3): shape ``(T, 3, 3)``, Eq. (36)."""
        Q = self._check_batch(Q)
        terms = self._inertia_terms_batch(Q)
        return _stack_entries(self._inertia_matrix_entries(terms), Q.shape[0], (3, 3))

    def inertia_derivatives(self, q):
        """Partial derivatives ``dH/dq_k``, shape ``(3, 3, 3)`` indexed ``[k, i, j]``."""
        *_, dh11_dq2, dh11_dq3, dh22_dq3 = self._inertia_terms(self._check_q(q))
        dh = np.zeros((3, 3, 3))
        dh[1, 0, 0] = dh11_dq2
        dh[2, 0, 0] = dh11_dq3
        dh[2, 1, 1] = dh22_dq3
        dh[2, 1, 2] = dh[2, 2, 1] = 0.5 * dh22_dq3
        return dh

    def inertia_derivatives_batch(self, Q):
        """``dH/dq`` of `inertia_derivatives` at every row of ``Q`` (T, 3): shape
        ``(T, 3, 3, 3)`` indexed ``[t, k, i, j] = dH_ij/dq_k``."""
        Q = self._check_batch(Q)
        *_, dh11_dq2, dh11_dq3, dh22_dq3 = self._inertia_terms_batch(Q)
        dh = np.zeros((Q.shape[0], 3, 3, 3))
        dh[:, 1, 0, 0] = dh11_dq2
        dh[:, 2, 0, 0] = dh11_dq3
        dh[:, 2, 1, 1] = dh22_dq3
        dh[:, 2, 1, 2] = dh[:, 2, 2, 1] = 0.5 * dh22_dq3
        return dh

    @staticmethod
    def _coriolis_entries(terms, w1, w2, w3):
        """``2 C`` (9, row-major) from the ``dH`` terms and ``qd``: floats or arrays."""
        *_, a2, a3, d3 = terms
        return (
            a2 * w2 + a3 * w3, a2 * w1, a3 * w1,
            -a2 * w1, d3 * w3, d3 * (w2 + w3),
            -a3 * w1, -d3 * w2, 0.0,
        )  # fmt: skip

    def _coriolis(self, q, qd, terms=None):
        terms = terms if terms is not None else self._inertia_terms(q)
        return 0.5 * np.array(self._coriolis_entries(terms, *qd)).reshape(3, 3)

    def coriolis(self, q, qd):
        """Coriolis and centrifugal matrix ``C(q, qd)`` from the Christoffel symbols.

        ``C_kj = sum_i c_ijk qd_i`` with
        ``c_ijk = (dH_kj/dq_i + dH_ki/dq_j - dH_ij/dq_k) / 2``; then ``Hdot - 2C`` is
        skew-symmetric. The paper's skew-symmetric ``C`` of Eq. (36) is ``C - Hdot/2``.
        Written out in closed form here; `christoffel_coriolis` is the generic route.
        """
        return self._coriolis(self._check_q(q), self._check_q(qd, "qd"))

    def _gravity_entries(self, c2, c23):
        g3 = self._g23 * c23
        return (0.0, self._g2 * c2 + g3, g3)

    def _gravity(self, q):
        return np.array(self._gravity_entries(math.cos(q[1]), math.cos(q[1] + q[2])))

    def gravity(self, q, check=True):
        """Gravity torque ``G(q) = dU/dq``, shape ``(3,)``; ``check`` as in `kinematics`."""
        return self._gravity(self._check_q(q) if check else q)

    def gravity_batch(self, Q):
        """``G`` of `gravity` at every row of ``Q`` (T, 3): shape ``(T, 3)``."""
        Q = self._check_batch(Q)
        entries = self._gravity_entries(np.cos(Q[:, 1]), np.cos(Q[:, 1] + Q[:, 2]))
        return _stack_entries(entries, Q.shape[0], (3,))

    def potential_energy(self, q):
        """Gravitational potential energy ``U(q)`` (J), zero at the base plane."""
        q = self._check_q(q)
        m2, m3 = self.masses
        l2, l3 = self.lengths
        s2, s23 = math.sin(q[1]), math.sin(q[1] + q[2])
        height2 = self.shoulder_height + 0.5 * l2 * s2
        height3 = self.shoulder_height + l2 * s2 + 0.5 * l3 * s23
        return self.g * (m2 * height2 + m3 * height3)

    def _dynamics(self, q, qd):
        """``(H, C, G)`` at once, without input checks (the simulator's hot path)."""
        terms = self._inertia_terms(q)
        inertia = np.array(self._inertia_matrix_entries(terms)).reshape(3, 3)
        return inertia, self._coriolis(q, qd, terms), self._gravity(q)

    def dynamics_batch(self, Q, Qd):
        """``(H, C, G)`` of `dynamics` at every row of ``(Q, Qd)`` (T, 3): shapes
        ``(T, 3, 3)``, ``(T, 3, 3)``, ``(T, 3)``; Eq. (36) with the Christoffel ``C``."""
        return self._dynamics_batch(self._check_batch(Q), self._check_batch(Qd, "Qd"))[1:]

    def _dynamics_batch(self, Q, Qd):
        count = Q.shape[0]
        terms = self._inertia_terms_batch(Q)
        inertia = _stack_entries(self._inertia_matrix_entries(terms), count, (3, 3))
        coriolis = 0.5 * _stack_entries(
            self._coriolis_entries(terms, Qd[:, 0], Qd[:, 1], Qd[:, 2]), count, (3, 3)
        )
        gravity = _stack_entries(
            self._gravity_entries(np.cos(Q[:, 1]), np.cos(Q[:, 1] + Q[:, 2])), count, (3,)
        )
        return terms, inertia, coriolis, gravity

    def _solve_entries(self, terms, r1, r2, r3):
        """``H^-1 r`` by hand: ``H`` is block diagonal, ``diag(h11, 2 x 2 planar block)``."""
        h11, h22, h23 = terms[:3]
        h33 = self._h33
        det = h22 * h33 - h23 * h23
        return (r1 / h11, (h33 * r2 - h23 * r3) / det, (h22 * r3 - h23 * r2) / det)

    def _forward_dynamics(self, q, qd, tau):
        terms = self._inertia_terms(q)
        coriolis = self._coriolis(q, qd, terms)
        r1, r2, r3 = (tau - coriolis @ qd - self._gravity(q)).tolist()
        return np.array(self._solve_entries(terms, r1, r2, r3))

    def forward_dynamics_batch(self, Q, Qd, Tau):
        """``qdd = H^-1 (tau - C qd - G)`` of `forward_dynamics` at every row of
        ``(Q, Qd, Tau)`` (T, 3): shape ``(T, 3)``, Eq. (36)."""
        Q, Qd, Tau = (
            self._check_batch(Q),
            self._check_batch(Qd, "Qd"),
            self._check_batch(Tau, "Tau"),
        )
        # entry by entry, without forming H, C or G (the batched simulator's hot path)
        q23 = Q[:, 1] + Q[:, 2]
        c2, c23 = np.cos(Q[:, 1]), np.cos(q23)
        terms = self._inertia_entries(
            c2, np.sin(Q[:, 1]), np.cos(Q[:, 2]), np.sin(Q[:, 2]), c23, np.sin(q23)
        )
        w1, w2, w3 = Qd[:, 0], Qd[:, 1], Qd[:, 2]
        c = self._coriolis_entries(terms, w1, w2, w3)  # 2 C, row-major
        g = self._gravity_entries(c2, c23)
        r1, r2, r3 = (
            Tau[:, i] - 0.5 * (c[3 * i] * w1 + c[3 * i + 1] * w2 + c[3 * i + 2] * w3) - g[i]
            for i in range(3)
        )
        return _stack_entries(self._solve_entries(terms, r1, r2, r3), Tau.shape[0], (3,))

    @functools.cached_property
    def dynamics_constants(self):
        """The constants of the closed-form ``H``, ``G`` (Eq. (36)) as
        `paper_arm_accelerations` reads them: ``I1``, the coefficients of ``H11``
        (``c2^2``, ``c2 c23``, ``c23^2``), ``H22`` (constant, ``c3``), ``H23``, ``H33``,
        ``G2``, ``G23`` (computed once; read-only)."""
        constants = np.array(
            [
                self.I1,
                self._h11_c2,
                self._h11_c2c23,
                self._h11_c23,
                self._h22,
                self._h22_c3,
                self._h23,
                self._h33,
                self._g2,
                self._g23,
            ]
        )
        constants.flags.writeable = False
        return constants

    def _accelerations_rows(self, x, tau, out):
        """``qdd`` of Eq. (36) into ``out[3:]`` (and ``qd`` into ``out[:3]``) for the state
        rows ``x = (q1, q2, q3, w1, w2, w3)`` (6, T) and torques ``tau`` (3, T)
        (`paper_arm_accelerations` on rows)."""
        out[:3] = x[3:]
        out[3], out[4], out[5] = paper_arm_accelerations(
            x[1], x[2], x[3], x[4], x[5], tau[0], tau[1], tau[2], self.dynamics_constants
        )
        return out

    def rk4_hold_batch(self, Q, Qd, Tau, period, substeps):
        """`vslib.simulate.rk4_hold` for every row of ``(Q, Qd, Tau)`` (T, 3): the state
        ``H qdd + C qd + G = tau`` (Eq. (36)) advanced over ``period`` with ``tau`` held, in
        ``substeps`` classical Runge-Kutta steps. Returns ``(Q, Qd)`` at the end.

        The batched simulator's hot path: the state is kept as six contiguous rows and
        `forward_dynamics_batch`'s formulas are evaluated on them with ``C qd`` written out,
        so an evaluation costs about 60 array operations on ``(T,)`` rows. `vslib.kernels`
        compiles the same steps with numba (the ``fast`` extra), run by run.
        """
        h = period / substeps
        state = np.concatenate([Q, Qd], axis=1).T.copy()  # (6, T)
        tau = np.ascontiguousarray(np.asarray(Tau, dtype=float).T)
        k1, k2, k3, k4 = (np.empty_like(state) for _ in range(4))
        for _ in range(substeps):
            self._accelerations_rows(state, tau, k1)
            self._accelerations_rows(state + (0.5 * h) * k1, tau, k2)
            self._accelerations_rows(state + (0.5 * h) * k2, tau, k3)
            self._accelerations_rows(state + h * k3, tau, k4)
            state = state + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return state[:3].T.copy(), state[3:].T.copy()

    def forward_dynamics(self, q, qd, tau, check=True):
        """Joint accelerations ``qdd = H^-1 (tau - C qd - G)``; ``check`` as in `kinematics`."""
        if check:
            q = self._check_q(q)
            qd = self._check_q(qd, "qd")
            tau = self._check_q(tau, "tau")
        return self._forward_dynamics(q, qd, tau)


#: ``vec(-sk(w)) = _NEG_SKEW_COLUMNS @ w`` and ``sk(-x).ravel() = x @ _NEG_SKEW_BASIS``.
_NEG_SKEW_COLUMNS = -SKEW_BASIS.T
_NEG_SKEW_BASIS = -SKEW_BASIS


def inverse_pose_columns(arm, q):
    """``Te^-1 = [[R, xi], [0, 1]]`` (Eq. (2)) and its partial derivatives as columns.

    With the geometric Jacobian columns ``(v_k, omega_k)`` (base frame, at the end-effector
    origin ``pe``): ``dR/dq_k = -R sk(omega_k)`` and ``dxi/dq_k = R (omega_k x pe - v_k)``,
    because ``R = Re^T`` and ``xi = -Re^T pe``. The control step's route: a few small
    products (``ndarray.dot``, cheaper than ``@`` on arrays this small).

    Parameters
    ----------
    arm : DHArm
    q : ndarray, shape (n,)
        Joint angles (not checked: this is a hot path; callers check).

    Returns
    -------
    R : ndarray, shape (3, 3)
    xi : ndarray, shape (3,)
    dR : ndarray, shape (9, n)
        Column ``k`` is ``dR/dq_k`` flattened row-major.
    dxi : ndarray, shape (3, n)
        Column ``k`` is ``dxi/dq_k``.

    An arm with a closed form of its own (`PaperArm.inverse_pose_columns`) gives it.
    """
    closed_form = getattr(arm, "inverse_pose_columns", None)
    if closed_form is not None:
        return closed_form(q)
    te, jac = arm.kinematics(q, check=False)
    rotation = te[:3, :3].T
    position = te[:3, 3]
    omega = jac[3:]
    n = omega.shape[1]
    xi = -rotation.dot(position)
    # -R sk(omega_k) for every k: (R [-sk(omega_k)]_{l, j}) with (j, k) as columns
    d_rotation = rotation.dot(_NEG_SKEW_COLUMNS.dot(omega).reshape(3, 3 * n)).reshape(9, n)
    # omega_k x pe = sk(-pe) omega_k
    d_xi = rotation.dot(position.dot(_NEG_SKEW_BASIS).reshape(3, 3).dot(omega) - jac[:3])
    return rotation, xi, d_rotation, d_xi


def inverse_pose_derivatives(arm, q):
    """``Te^-1 = [[R, xi], [0, 1]]`` (Eq. (2)) and its partial derivatives in ``q``.

    `inverse_pose_columns` with the derivatives stacked per joint:
    ``dR/dq_k = -R sk(omega_k)``, ``dxi/dq_k = R (omega_k x pe - v_k)``.

    Parameters
    ----------
    arm : DHArm
    q : ndarray, shape (n,)
        Joint angles (not checked: this is a hot path; callers check).

    Returns
    -------
    R : ndarray, shape (3, 3)
    xi : ndarray, shape (3,)
    dR : ndarray, shape (n, 3, 3)
        ``dR[k] = dR/dq_k``.
    dxi : ndarray, shape (n, 3)
        ``dxi[k] = dxi/dq_k``.
    """
    rotation, xi, d_rotation, d_xi = inverse_pose_columns(arm, q)
    n = d_xi.shape[1]
    return rotation, xi, d_rotation.reshape(3, 3, n).transpose(2, 0, 1), d_xi.T


def _stack_entries(entries, count, shape):
    """``(count, *shape)`` array from row-major entries, each a float or a ``(count,)`` array
    (the closed-form formulas of `PaperArm`, evaluated on arrays of samples)."""
    out = np.empty((count, len(entries)))
    for i, entry in enumerate(entries):
        out[:, i] = entry
    return out.reshape((count, *shape))


def over_samples(function, *arrays):
    """``function(*row)`` for the rows of ``arrays`` (each ``(T, ...)``), stacked.

    The fallback of the batched methods (``kinematics_batch``, ``dynamics_batch``, ...) for
    models that have only the per-sample ones (the pybullet arms' dynamics). A function
    returning a tuple gives a tuple of stacked arrays.
    """
    rows = [function(*row) for row in zip(*arrays, strict=True)]
    if rows and isinstance(rows[0], tuple):
        return tuple(np.array(part) for part in zip(*rows, strict=True))
    return np.array(rows)


def kinematics_batch(arm, Q):
    """``(Te (T, 4, 4), J (T, 6, n))`` at the rows of ``Q``: ``arm.kinematics_batch`` when
    the arm has it (every `DHArm`), else `over_samples` of ``arm.kinematics``."""
    batched = getattr(arm, "kinematics_batch", None)
    if batched is not None:
        return batched(Q)
    return over_samples(lambda q: arm.kinematics(q, check=False), np.asarray(Q, dtype=float))


def inverse_pose_derivatives_batch(arm, Q):
    """`inverse_pose_derivatives` at every row of ``Q`` (T, n), Eq. (2).

    ``dR/dq_k = -R sk(omega_k)`` and ``dxi/dq_k = R (omega_k x pe - v_k)`` with the
    Jacobian columns of ``kinematics_batch``, as in the per-sample function.

    Returns
    -------
    R : ndarray, shape (T, 3, 3)
    xi : ndarray, shape (T, 3)
    dR : ndarray, shape (T, n, 3, 3)
    dxi : ndarray, shape (T, n, 3)

    An arm with a closed form of its own (`PaperArm.inverse_pose_derivatives_batch`)
    gives it.
    """
    closed_form = getattr(arm, "inverse_pose_derivatives_batch", None)
    if closed_form is not None:
        return closed_form(Q)
    te, jac = kinematics_batch(arm, Q)
    count, n = jac.shape[0], jac.shape[2]
    rotation = te[:, :3, :3].transpose(0, 2, 1)
    position = te[:, :3, 3]
    xi = -(rotation @ position[:, :, None])[:, :, 0]
    skews = (jac[:, 3:].transpose(0, 2, 1) @ SKEW_BASIS).reshape(count, n, 3, 3)
    d_rotation = -(rotation[:, None] @ skews)
    d_xi = ((skews @ position[:, None, :, None])[..., 0] - jac[:, :3].transpose(0, 2, 1)) @ (
        rotation.transpose(0, 2, 1)
    )
    return rotation, xi, d_rotation, d_xi


def christoffel_coriolis(dinertia, qd):
    """``C_kj = sum_i (dH_kj/dq_i + dH_ki/dq_j - dH_ij/dq_k)/2 qd_i`` from ``dH[k, i, j]``."""
    first = np.einsum("ikj,i->kj", dinertia, qd)
    second = np.einsum("jki,i->kj", dinertia, qd)
    third = np.einsum("kij,i->kj", dinertia, qd)
    return 0.5 * (first + second - third)


# -- arms whose dynamics come from pybullet ------------------------------------------------
class PybulletArm(DHArm):
    """A standard-DH arm whose rigid-body dynamics are computed by pybullet.

    Kinematics (``fkine``, ``jacobian``) are the numpy DH model of `DHArm`. ``H``, ``G``
    and ``C qd`` come from pybullet's Featherstone algorithms (``calculateMassMatrix``,
    ``calculateInverseDynamics``) on the URDF that `vslib.urdf.dh_to_urdf` writes from the
    same DH parameters and link data, loaded with a fixed base and the inertias of the file
    in a DIRECT (headless) client owned by this object (`close` releases it).

    Why pybullet: it is already a project dependency (the camera plant), it ships binary
    wheels, and its Featherstone implementation (Bullet's ``btMultiBody``) is long used and
    maintained; these calls run in double precision, so ``H`` and ``G`` agree with an
    independent numpy route to about 1e-15. pinocchio would do as well but adds a heavy
    dependency for nothing more here.

    Exactness of the data. pybullet refuses inertia tensors that violate the triangle
    inequality (it zeroes them at load). Published data sometimes do (the PUMA 560's links
    1 and 3); the URDF carries the nearest valid tensor (`vslib.urdf.physical_inertia`)
    and, after loading, the published principal moments are restored with
    ``changeDynamics(localInertiaDiagonal=...)``, which does not check. So pybullet
    computes with the data exactly as given (inertias must be diagonal in the DH frame).

    ``C`` as a matrix (for the interface, the implicit solver's Jacobian and the Lyapunov
    checks) uses the Christoffel symbols of ``dH/dq``, taken by central differences of
    ``calculateMassMatrix`` with step `FD_STEP` (1e-5 rad): truncation (``h^2 / 6`` times
    the third derivative of ``H``) and round-off (``1e-16 |H| / h``) are both near 1e-11
    relative, so ``Hdot - 2 C`` is skew-symmetric and ``C qd`` equals pybullet's own
    ``calculateInverseDynamics(q, qd, 0) - G`` to about 1e-10 relative (the tests check
    1e-7). ``forward_dynamics`` does not use the differences: it solves
    ``H qdd = tau - (C qd + G)`` with both terms from pybullet.

    Parameters
    ----------
    d, a, alpha : array_like, shape (n,)
        Standard DH parameters.
    links : list of dict
        ``{"mass", "com", "inertia"}`` per link in DH frame ``i`` (see
        `PaperArm.link_inertial_parameters`).
    g : float, optional
        Gravity (m/s^2) along ``-z`` of the base frame.
    name : str, optional
    """

    #: Step (rad) of the central differences of ``H`` behind ``inertia_derivatives``.
    FD_STEP = 1e-5

    def __init__(self, d, a, alpha, links, g=9.81, name="pybullet_arm"):
        pybullet = import_pybullet()

        super().__init__(d, a, alpha, name=name)
        self.g = float(g)
        self._links = [
            {
                "mass": float(link["mass"]),
                "com": np.array(link["com"], dtype=float),
                "inertia": np.array(link["inertia"], dtype=float),
            }
            for link in links
        ]
        if len(self._links) != self.n:
            raise ShapeError(f"expected {self.n} links, got {len(self._links)}")
        self._pb = pybullet
        self._client = None
        self.urdf = dh_to_urdf(name, self.d, self.a, self.alpha, self._links)
        self._connect()

    def _connect(self):
        pb = self._pb
        self._client = pb.connect(pb.DIRECT)
        client = self._client
        pb.setGravity(0.0, 0.0, -self.g, physicsClientId=client)
        with tempfile.TemporaryDirectory() as folder:
            path = Path(folder) / f"{self.name}.urdf"
            path.write_text(self.urdf)
            self.body = load_torque_controlled(pb, path, client)
        for i, link in enumerate(self._links):
            inertia = link["inertia"]
            if not np.allclose(inertia, np.diag(np.diag(inertia)), rtol=0.0, atol=1e-15):
                raise ValueError(f"link {i + 1}: only inertias diagonal in the DH frame")
            # the published moments, which the URDF may carry only approximately (see above)
            pb.changeDynamics(
                self.body, i, localInertiaDiagonal=list(np.diag(inertia)), physicsClientId=client
            )
        self._zeros = [0.0] * self.n

    def close(self):
        """Disconnect the pybullet client (the arm cannot compute dynamics afterwards)."""
        client, self._client = getattr(self, "_client", None), None
        if client is not None:
            try:
                self._pb.disconnect(physicsClientId=client)
            except Exception:  # noqa: BLE001 - the server may already be gone at exit
                pass

    def __del__(self):
        self.close()

    def __deepcopy__(self, memo):
        # one arm is one pybullet client: copies of a system share it
        return self

    @property
    def client(self):
        """The pybullet physics client id (DIRECT)."""
        return self._client

    def link_inertial_parameters(self):
        """Mass, centre of mass and inertia of each link in its DH frame (copies)."""
        return [
            {"mass": link["mass"], "com": link["com"].copy(), "inertia": link["inertia"].copy()}
            for link in self._links
        ]

    # -- pybullet calls ---------------------------------------------------------------
    def _inertia(self, q):
        return np.array(
            self._pb.calculateMassMatrix(self.body, q.tolist(), physicsClientId=self._client)
        )

    def _inverse_dynamics(self, q, qd, qdd):
        return np.array(
            self._pb.calculateInverseDynamics(
                self.body, q.tolist(), qd.tolist(), qdd, physicsClientId=self._client
            )
        )

    def _gravity(self, q):
        return self._inverse_dynamics(q, np.zeros(self.n), self._zeros)

    def _bias(self, q, qd):
        """``C(q, qd) qd + G(q)`` from pybullet's inverse dynamics at ``qdd = 0``."""
        return self._inverse_dynamics(q, qd, self._zeros)

    def _inertia_derivatives(self, q):
        step = self.FD_STEP
        out = np.empty((self.n, self.n, self.n))
        for k in range(self.n):
            plus, minus = q.copy(), q.copy()
            plus[k] += step
            minus[k] -= step
            out[k] = (self._inertia(plus) - self._inertia(minus)) / (2.0 * step)
        return 0.5 * (out + out.transpose(0, 2, 1))

    # -- the arm interface ------------------------------------------------------------
    def inertia(self, q):
        """Joint-space inertia matrix ``H(q)`` (pybullet ``calculateMassMatrix``)."""
        return self._inertia(self._check_q(q))

    def inertia_derivatives(self, q):
        """``dH/dq_k`` indexed ``[k, i, j]``, by central differences (step `FD_STEP`)."""
        return self._inertia_derivatives(self._check_q(q))

    def coriolis(self, q, qd):
        """``C(q, qd)`` from the Christoffel symbols of the differenced ``dH/dq``."""
        q = self._check_q(q)
        return christoffel_coriolis(self._inertia_derivatives(q), self._check_q(qd, "qd"))

    def gravity(self, q, check=True):
        """Gravity torque ``G(q)`` (pybullet ``calculateInverseDynamics(q, 0, 0)``)."""
        return self._gravity(self._check_q(q) if check else q)

    def potential_energy(self, q):
        """Gravitational potential energy ``U(q) = g sum_i m_i z_i`` (J), from the DH frames."""
        frames = self.fkine_all(q)
        return self.g * sum(
            link["mass"] * (frames[i + 1, 2, :3] @ link["com"] + frames[i + 1, 2, 3])
            for i, link in enumerate(self._links)
        )

    def _dynamics(self, q, qd):
        """``(H, C, G)`` without input checks; ``C`` from the differenced ``dH/dq``."""
        return (
            self._inertia(q),
            christoffel_coriolis(self._inertia_derivatives(q), qd),
            self._gravity(q),
        )

    def _forward_dynamics(self, q, qd, tau):
        return np.linalg.solve(self._inertia(q), tau - self._bias(q, qd))

    def forward_dynamics(self, q, qd, tau, check=True):
        """Joint accelerations ``qdd = H^-1 (tau - C qd - G)``, all terms from pybullet."""
        if check:
            q = self._check_q(q)
            qd = self._check_q(qd, "qd")
            tau = self._check_q(tau, "tau")
        return self._forward_dynamics(q, qd, tau)


class Puma560(PybulletArm):
    """The Unimation PUMA 560, standard DH, with the dynamics of Armstrong et al.

    Numbers (SI units) from ``Puma560`` of Peter Corke's Robotics Toolbox for Python
    (``roboticstoolbox/models/DH/Puma560.py``; ``mdl_puma560`` in the MATLAB toolbox),
    which cites B. Armstrong, O. Khatib, J. Burdick, "The explicit dynamic model and
    inertial parameters of the PUMA 560 arm", ICRA 1986, and P. Corke,
    B. Armstrong-Helouvry, "A search for consensus among model parameters reported for the
    PUMA 560 robot", ICRA 1994:

    ====  =======  ======  =====  =====  ========================  ====================
    link  d (m)    a (m)   alpha  m kg   COM r in frame i (m)      I diag (kg m^2)
    ====  =======  ======  =====  =====  ========================  ====================
    1     0.672    0       pi/2   0      (0, 0, 0)                 (0, 0.35, 0)
    2     0        0.4318  0      17.4   (-0.3638, 0.006, 0.2275)  (0.13, 0.524, 0.539)
    3     0.15005  0.0203  -pi/2  4.8    (-0.0203, -0.0141, 0.07)  (0.066, 0.086, 0.0125)
    4     0.4318   0       pi/2   0.82   (0, 0.019, 0)             (1.8, 1.3, 1.8) e-3
    5     0        0       -pi/2  0.34   (0, 0, 0)                 (0.3, 0.4, 0.3) e-3
    6     0        0       0      0.09   (0, 0, 0.032)             (0.15, 0.15, 0.04) e-3
    ====  =======  ======  =====  =====  ========================  ====================

    ``d1 = 0.672`` m is the toolbox's mounting-surface-to-shoulder height. Inertias are
    about the centre of mass, in the DH frame of the link. Left out: the motor armature
    inertias ``Jm G^2`` (0.78 kg m^2 on joint 1, for instance), viscous and Coulomb
    friction, and the joint limits; the end-effector frame is DH frame 6 (the flange, no
    tool). Links 1 and 3 violate the triangle inequality of rigid-body inertia; see
    `PybulletArm` for how pybullet is made to use them as given.

    Configurations of the toolbox: ``qz`` (zeros), ``qr`` (ready, arm up), ``qs``
    (stretched), ``qn`` (nominal, table-top picking).
    """

    d_dh = (0.672, 0.0, 0.15005, 0.4318, 0.0, 0.0)
    a_dh = (0.0, 0.4318, 0.0203, 0.0, 0.0, 0.0)
    alpha_dh = (math.pi / 2, 0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, 0.0)
    masses = (0.0, 17.4, 4.8, 0.82, 0.34, 0.09)
    coms = (
        (0.0, 0.0, 0.0),
        (-0.3638, 0.006, 0.2275),
        (-0.0203, -0.0141, 0.070),
        (0.0, 0.019, 0.0),
        (0.0, 0.0, 0.0),
        (0.0, 0.0, 0.032),
    )
    inertia_diagonals = (
        (0.0, 0.35, 0.0),
        (0.13, 0.524, 0.539),
        (0.066, 0.086, 0.0125),
        (1.8e-3, 1.3e-3, 1.8e-3),
        (0.3e-3, 0.4e-3, 0.3e-3),
        (0.15e-3, 0.15e-3, 0.04e-3),
    )
    #: Motor armature inertias ``Jm`` (kg m^2, at the motor) and gear ratios ``G`` of the
    #: toolbox: documented, *not* part of ``H`` (see `armature_inertia`).
    motor_inertias = (200e-6, 200e-6, 200e-6, 33e-6, 33e-6, 33e-6)
    gear_ratios = (-62.6111, 107.815, -53.7063, 76.0364, 71.923, 76.686)
    qz = np.zeros(6)
    qr = np.array([0.0, math.pi / 2, -math.pi / 2, 0.0, 0.0, 0.0])
    qs = np.array([0.0, 0.0, -math.pi / 2, 0.0, 0.0, 0.0])
    qn = np.array([0.0, math.pi / 4, math.pi, 0.0, math.pi / 4, 0.0])

    def __init__(self, g=9.81):
        links = [
            {"mass": m, "com": np.array(r), "inertia": np.diag(diagonal)}
            for m, r, diagonal in zip(self.masses, self.coms, self.inertia_diagonals, strict=True)
        ]
        super().__init__(self.d_dh, self.a_dh, self.alpha_dh, links, g=g, name="puma560")

    def armature_inertia(self):
        """``Jm G^2`` per joint (kg m^2): what the motors would add to the diagonal of ``H``.

        Left out of the model (``H`` is the links' only); used to discuss how heavy the
        real arm's joints are, e.g. for the sampled-gain analysis.
        """
        return np.array(self.motor_inertias) * np.array(self.gear_ratios) ** 2


#: The robot models by the names the experiment files use.
ROBOT_MODELS = {"paper_arm": PaperArm, "puma560": Puma560}
#: Their numbers of joints, known without building a model (a `Puma560` loads pybullet).
ROBOT_DOF = {"paper_arm": 3, "puma560": len(Puma560.d_dh)}
