"""Optional compiled kernels (numba) of the batched simulator's hot loops.

The sampled simulator of many runs (`vslib.batched`) spent half of its time in the RK4
hold of the paper's arm (Eq. (36) with the torque held over a camera period): about 60
numpy operations per evaluation, 16 evaluations per camera period. This module holds that
loop as a plain Python function written for numba, one run at a time, with the same
operations in the same order as the numpy path (`vslib.robots.PaperArm.rk4_hold_batch`),
so the two give the same bits (tests check it). (The history term ``S theta_hat + s`` of
(46) stays with BLAS: a compiled loop was no faster.)

numba is optional (the ``fast`` extra): `compiled` returns None without it, or when the
environment sets ``VSLIB_NUMBA=0``, and the callers keep their numpy path. The first call
in a process compiles the kernels (about a second), or loads them from numba's cache
next to this file; `benchmarks/bench_batched.py` reports that warm-up.
"""

from __future__ import annotations

import math
import os

__all__ = ["NUMBA_VARIABLE", "compiled"]

#: Environment variable: ``0`` keeps the numpy paths even where numba is installed.
NUMBA_VARIABLE = "VSLIB_NUMBA"

_KERNELS = {}


def _accelerations(q2, q3, w1, w2, w3, t0, t1, t2, k):
    """``qdd`` of the paper's arm, Eq. (36): the formulas of
    `vslib.robots.PaperArm.rk4_hold_batch` for one run (same operations, same order);
    ``k`` is `vslib.robots.PaperArm.dynamics_constants`."""
    q23 = q2 + q3
    c2, s2, c3, s3 = math.cos(q2), math.sin(q2), math.cos(q3), math.sin(q3)
    c23, s23 = math.cos(q23), math.sin(q23)
    h11 = k[0] + (k[1] * c2 + k[2] * c23) * c2 + k[3] * c23 * c23
    h22 = k[4] + k[5] * c3
    h23 = k[6] + 0.5 * k[5] * c3
    cross = k[2] * s23
    a3 = -(cross * c2 + 2.0 * k[3] * c23 * s23)
    a2 = a3 - (2.0 * k[1] * c2 + k[2] * c23) * s2
    d3 = -k[5] * s3
    g3 = k[9] * c23
    w11 = w1 * w1
    r1 = t0 - w1 * (a2 * w2 + a3 * w3)
    r2 = t1 + 0.5 * (a2 * w11 - d3 * w3 * (w2 + w2 + w3)) - (k[8] * c2 + g3)
    r3 = t2 + 0.5 * (a3 * w11 + d3 * w2 * w2) - g3
    det = h22 * k[7] - h23 * h23
    return r1 / h11, (k[7] * r2 - h23 * r3) / det, (h22 * r3 - h23 * r2) / det


def _rk4_hold(Q, Qd, Tau, period, substeps, k, Q_out, Qd_out):
    """The RK4 hold of `vslib.simulate.rk4_hold` for each row: ``substeps`` classical steps
    of ``period / substeps`` with the torque held; writes ``Q_out``, ``Qd_out``. The stages
    are those of `vslib.robots.PaperArm.rk4_hold_batch`, operation for operation."""
    h = period / substeps
    half = 0.5 * h
    sixth = h / 6.0
    for i in range(Q.shape[0]):
        x0, x1, x2 = Q[i, 0], Q[i, 1], Q[i, 2]
        x3, x4, x5 = Qd[i, 0], Qd[i, 1], Qd[i, 2]
        t0, t1, t2 = Tau[i, 0], Tau[i, 1], Tau[i, 2]
        for _ in range(substeps):
            a1, b1, c1 = _accelerations_kernel(x1, x2, x3, x4, x5, t0, t1, t2, k)
            y1, y2 = x1 + half * x4, x2 + half * x5
            y3, y4, y5 = x3 + half * a1, x4 + half * b1, x5 + half * c1
            a2, b2, c2 = _accelerations_kernel(y1, y2, y3, y4, y5, t0, t1, t2, k)
            z1, z2 = x1 + half * y4, x2 + half * y5
            z3, z4, z5 = x3 + half * a2, x4 + half * b2, x5 + half * c2
            a3, b3, c3 = _accelerations_kernel(z1, z2, z3, z4, z5, t0, t1, t2, k)
            u1, u2 = x1 + h * z4, x2 + h * z5
            u3, u4, u5 = x3 + h * a3, x4 + h * b3, x5 + h * c3
            a4, b4, c4 = _accelerations_kernel(u1, u2, u3, u4, u5, t0, t1, t2, k)
            x0 = x0 + sixth * (x3 + 2.0 * y3 + 2.0 * z3 + u3)
            x1 = x1 + sixth * (x4 + 2.0 * y4 + 2.0 * z4 + u4)
            x2 = x2 + sixth * (x5 + 2.0 * y5 + 2.0 * z5 + u5)
            x3 = x3 + sixth * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
            x4 = x4 + sixth * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
            x5 = x5 + sixth * (c1 + 2.0 * c2 + 2.0 * c3 + c4)
        Q_out[i, 0], Q_out[i, 1], Q_out[i, 2] = x0, x1, x2
        Qd_out[i, 0], Qd_out[i, 1], Qd_out[i, 2] = x3, x4, x5


_accelerations_kernel = _accelerations


def compiled(name):
    """The compiled kernel ``name`` (``"rk4_hold"``), or None without numba or with
    ``VSLIB_NUMBA=0``."""
    if os.environ.get(NUMBA_VARIABLE, "").strip() == "0":
        return None
    if not _KERNELS:
        try:
            import numba
        except ImportError:
            _KERNELS["unavailable"] = True
            return None
        global _accelerations_kernel
        _accelerations_kernel = numba.njit(cache=True)(_accelerations)
        _KERNELS["rk4_hold"] = numba.njit(cache=True)(_rk4_hold)
    return _KERNELS.get(name)
