"""Gain matrices: positive scalars, positive diagonals or symmetric positive-definite
matrices (the paper's ``K1``, ``B``, ``K3`` and ``Gamma`` of Eqs. (38), (46))."""

from __future__ import annotations

import numpy as np

from .errors import GainError

__all__ = ["as_gain", "check_diagonal"]

#: Relative asymmetry tolerated in a matrix gain before it is refused.
SYMMETRY_RTOL = 1e-12


def as_gain(value, size, name):
    """Return a gain as a symmetric positive-definite ``size x size`` matrix.

    Parameters
    ----------
    value : float or array_like
        A positive scalar (``value * I``), a length-``size`` vector of positive entries
        (``diag(value)``) or a symmetric positive-definite ``size x size`` matrix
        (returned symmetrized to round-off).
    size : int
    name : str
        Used in error messages, e.g. ``"K1"``.

    Returns
    -------
    ndarray, shape (size, size)

    Raises
    ------
    GainError
        If ``value`` is not finite, not positive (definite) or of another shape.

    Examples
    --------
    >>> as_gain(40, 2, "K1")
    array([[40.,  0.],
           [ 0., 40.]])
    """
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise GainError(f"{name}: not a number or a rectangular array of numbers") from exc
    if not np.all(np.isfinite(array)):
        raise GainError(f"{name}: must be finite, got {array}")
    if array.ndim == 0:
        if not array > 0:
            raise GainError(f"{name}: must be positive, got {float(array):g}")
        return float(array) * np.eye(size)
    if array.shape == (size,):
        check_diagonal(array, name)
        return np.diag(array)
    if array.shape == (size, size):
        asymmetry = float(np.max(np.abs(array - array.T)))
        if asymmetry > SYMMETRY_RTOL * float(np.max(np.abs(array))):
            raise GainError(
                f"{name}: must be symmetric positive definite, max|G - G^T| = {asymmetry:.3g}"
            )
        symmetric = 0.5 * (array + array.T)
        smallest = float(np.linalg.eigvalsh(symmetric)[0])
        if smallest <= 0:
            raise GainError(
                f"{name}: must be symmetric positive definite, smallest eigenvalue {smallest:.3g}"
            )
        return symmetric
    raise GainError(
        f"{name}: wrong shape (got {array.shape}, expected scalar, ({size},) or ({size}, {size}))"
    )


def check_diagonal(array, name):
    """Refuse a vector gain (a diagonal) with an entry that is not finite and positive,
    without forming the matrix."""
    array = np.asarray(array, dtype=float)
    if not np.all(np.isfinite(array)):
        raise GainError(f"{name}: must be finite, got {array}")
    bad = np.flatnonzero(array <= 0)
    if bad.size:
        raise GainError(f"{name}: must be positive, got {array[bad[0]]:g} at index {bad[0]}")
