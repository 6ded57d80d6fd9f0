"""The implicit solver of the continuous-time simulators: scipy's ``Radau``, with its small
dense LU factorizations and solves handed to LAPACK directly.

The closed loops of `vslib.simulate` (continuous mode) and `vslib.multirate` (the analog
joint loop) are stiff, so they are integrated by the three-stage Radau IIA method of
scipy (``solve_ivp(method=...)`` takes any `scipy.integrate.OdeSolver` subclass). Each
Newton iteration of a step solves two linear systems (one real, one complex) with the
factors of ``mu/h I - J``: for the 6 to 113 states of these runs, scipy's
``lu_solve`` spends about 20 us per call in its argument checks around a 2 us LAPACK
``getrs`` (``lu_factor``: about 14 us around 3 us). `Radau` calls ``getrf`` and
``getrs`` itself, with the same arguments, so it computes the same bits: only the
checks around the calls are cheaper (one finiteness test of each result).

The solver's ``lu`` and ``solve_lu`` attributes, which this class replaces after scipy's
constructor has set them, are scipy's internals (scipy 1.17 here, pinned in
``constraints.txt``); ``tests/test_ode.py`` checks that the replacements are the ones
called and that the results are bitwise those of scipy's own ``Radau``.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.integrate import Radau as _ScipyRadau
from scipy.linalg import LinAlgWarning
from scipy.linalg.lapack import get_lapack_funcs

__all__ = ["Radau"]

_NOT_FINITE = "array must not contain infs or NaNs"


def _lapack(dtype):
    """``(getrf, getrs)`` of LAPACK for matrices of ``dtype`` (real or complex double)."""
    return get_lapack_funcs(("getrf", "getrs"), dtype=dtype)


_REAL, _COMPLEX = _lapack(np.float64), _lapack(np.complex128)


class Radau(_ScipyRadau):
    """scipy's ``Radau`` whose dense LU factorizations and solves call LAPACK directly.

    Pass the class as ``solve_ivp(..., method=Radau)``. Options, steps and results are
    those of `scipy.integrate.Radau`; a matrix or right-hand side that is not finite
    raises the ``ValueError`` that ``lu_factor`` and ``lu_solve`` raise, and a singular
    matrix warns as ``lu_factor`` does. A sparse Jacobian keeps scipy's sparse LU.

    Examples
    --------
    >>> from scipy.integrate import solve_ivp
    >>> def decay(t, y):
    ...     return -1000.0 * y
    >>> ours = solve_ivp(decay, (0.0, 0.01), [1.0], method=Radau, rtol=1e-8, atol=1e-10)
    >>> theirs = solve_ivp(decay, (0.0, 0.01), [1.0], method="Radau", rtol=1e-8, atol=1e-10)
    >>> bool((ours.y == theirs.y).all())
    True
    """

    def __init__(self, fun, t0, y0, t_bound, **options):
        super().__init__(fun, t0, y0, t_bound, **options)
        if not isinstance(self.I, np.ndarray):  # a sparse Jacobian: scipy's splu
            return

        def lu(A):
            self.nlu += 1
            getrf, _ = _COMPLEX if np.iscomplexobj(A) else _REAL
            factors, pivots, info = getrf(A, overwrite_a=True)
            if not np.isfinite(factors).all():
                raise ValueError(_NOT_FINITE)
            if info > 0:
                warnings.warn(
                    f"Diagonal number {info} is exactly zero. Singular matrix.",
                    LinAlgWarning,
                    stacklevel=2,
                )
            return factors, pivots

        def solve_lu(LU, b):
            factors, pivots = LU
            _, getrs = _COMPLEX if np.iscomplexobj(factors) or np.iscomplexobj(b) else _REAL
            x, info = getrs(factors, pivots, b, overwrite_b=True)
            if info != 0 or not np.isfinite(x).all():
                raise ValueError(_NOT_FINITE)
            return x

        self.lu = lu
        self.solve_lu = solve_lu
