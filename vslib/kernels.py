"""Optional compiled kernels (numba) of the hot loops of the paper's arm: the batched
simulator's RK4 hold, and the accelerations of the analog joint loop.

The sampled simulator of many runs (`vslib.batched`) spent half of its time in the RK4
hold of the paper's arm (Eq. (36) with the torque held over a camera period): about 60
numpy operations per evaluation, 16 evaluations per camera period. This module compiles
that loop with numba, one run at a time: the stages of the numpy path
(`vslib.robots.PaperArm.rk4_hold_batch`) around the same accelerations
(`vslib.robots.paper_arm_accelerations`, on floats here, on rows there), so the two give
the same bits (tests check it). (The history term ``S theta_hat + s`` of
(46) stays with BLAS: a compiled loop was no faster.) The analog joint loop of
`vslib.multirate.AnalogJointLoopPlant` evaluates the right-hand side of Eq. (36) hundreds
of times per camera period inside scipy's Radau: there the compiled accelerations replace
``PaperArm.forward_dynamics`` (equal to rounding: the two write ``C qd`` differently;
``benchmarks/bench_ode.py`` counts the evaluations and times both).

numba is optional (the ``fast`` extra): `compiled` returns None without it, or when the
environment sets ``VSLIB_NUMBA=0``, and the callers keep their numpy path. The first call
in a process compiles the kernels (about a second), or loads them from numba's cache
next to this file; `benchmarks/bench_batched.py` reports that warm-up.
"""

from __future__ import annotations

import os

from .robots import paper_arm_accelerations

__all__ = ["NUMBA_VARIABLE", "compiled"]

#: Environment variable: ``0`` keeps the numpy paths even where numba is installed.
NUMBA_VARIABLE = "VSLIB_NUMBA"

_KERNELS = {}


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


_accelerations_kernel = paper_arm_accelerations


def compiled(name):
    """The compiled kernel ``name``, or None without numba or with ``VSLIB_NUMBA=0``.

    ``"rk4_hold"``: the RK4 hold of many runs (`_rk4_hold`); ``"accelerations"``:
    `vslib.robots.paper_arm_accelerations` on floats (the analog joint loop of
    `vslib.multirate.AnalogJointLoopPlant`)."""
    if os.environ.get(NUMBA_VARIABLE, "").strip() == "0":
        return None
    if not _KERNELS:
        try:
            import numba
        except ImportError:
            _KERNELS["unavailable"] = True
            return None
        global _accelerations_kernel
        _accelerations_kernel = numba.njit(cache=True)(paper_arm_accelerations)
        _KERNELS["rk4_hold"] = numba.njit(cache=True)(_rk4_hold)
        _KERNELS["accelerations"] = _accelerations_kernel
    return _KERNELS.get(name)
