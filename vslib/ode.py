"""The implicit solver of the continuous-time simulators: scipy's ``Radau``, with its small
dense LU factorizations and solves handed to LAPACK directly.

The closed loops of `vslib.simulate` (continuous mode) and `vslib.multirate` (the analog
joint loop) are stiff, so they are integrated by the three-stage Radau IIA method of
scipy (``solve_ivp(method=...)`` takes any `scipy.integrate.OdeSolver` subclass). Each
Newton iteration of a step solves two linear systems (one real, one complex) with the
factors of ``mu/h I - J``. For the 6 to 131 states of these runs, scipy's ``lu_solve``
and ``lu_factor`` spend most of their time in their argument checks, several times the
LAPACK call they wrap on the small systems (``benchmarks/bench_ode.py`` prints both).
`Radau` calls ``getrf`` and ``getrs`` itself, with the same arguments, so it
computes the same bits: only the checks around the calls are cheaper (the finiteness
tests of the matrix and of the right-hand side that scipy makes, without the rest).

The solver's ``lu`` and ``solve_lu`` attributes, which this class replaces after scipy's
constructor has set them, are scipy's internals (scipy 1.17 here, pinned in
``constraints.txt``); ``tests/test_ode.py`` checks that the replacements are the ones
called and that the results are bitwise those of scipy's own ``Radau``. A scipy whose
solver lacks them keeps its own LU here (slower, the same results).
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
    those of `scipy.integrate.Radau`, and so are its errors: a matrix or right-hand side
    that is not finite raises the ``ValueError`` of ``lu_factor`` and ``lu_solve``, and a
    singular matrix warns as ``lu_factor`` does (its solves then return what LAPACK gives,
    and Radau retries with a smaller step). A sparse Jacobian keeps scipy's sparse LU, and
    so does a scipy whose solver no longer has the dense attributes replaced here.

    Parameters
    ----------
    fun, t0, y0, t_bound, **options
        As `scipy.integrate.Radau` (``solve_ivp`` passes them).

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
        dense = isinstance(getattr(self, "I", None), np.ndarray)
        if not (dense and hasattr(self, "lu") and hasattr(self, "solve_lu")):
            return  # a sparse Jacobian (scipy's splu), or other scipy internals

        def lu(A):
            self.nlu += 1
            if not np.isfinite(A).all():
                raise ValueError(_NOT_FINITE)
            getrf, _ = _COMPLEX if np.iscomplexobj(A) else _REAL
            factors, pivots, info = getrf(A, overwrite_a=True)
            if info < 0:
                raise ValueError(f"illegal value in {-info}th argument of internal getrf")
            if info > 0:
                warnings.warn(
                    f"Diagonal number {info} is exactly zero. Singular matrix.",
                    LinAlgWarning,
                    stacklevel=2,
                )
            return factors, pivots

        def solve_lu(LU, b):
            if not np.isfinite(b).all():
                raise ValueError(_NOT_FINITE)
            factors, pivots = LU
            _, getrs = _COMPLEX if np.iscomplexobj(factors) or np.iscomplexobj(b) else _REAL
            x, info = getrs(factors, pivots, b, overwrite_b=True)
            if info != 0:
                raise ValueError(f"illegal value in {-info}th argument of internal getrs")
            return x

        self.lu = lu
        self.solve_lu = solve_lu
