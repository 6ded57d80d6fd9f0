"""Small linear-algebra helpers shared by every layer: skew matrices, row-wise cross
products, joint-vector checks, and numerical ranks.

One copy each; every other module imports them from here.
"""

from __future__ import annotations

import numpy as np

from .errors import ShapeError

__all__ = [
    "RANK_RTOL",
    "SKEW_BASIS",
    "skew",
    "cross_rows",
    "as_joint_vector",
    "singular_values",
    "numerical_rank",
]

#: ``sk(w).ravel() = w @ SKEW_BASIS``: skew matrices of many vectors in one matrix product.
SKEW_BASIS = np.array(
    [
        [0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0],
        [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    ]
)


def skew(vector):
    """Skew-symmetric matrix ``sk(x)`` with ``sk(x) y = x x y``.

    Parameters
    ----------
    vector : array_like, shape (3,)

    Returns
    -------
    ndarray, shape (3, 3)
    """
    x, y, z = vector
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def cross_rows(first, second):
    """Row-wise cross products of two ``(m, 3)`` arrays (cheaper than ``np.cross``)."""
    out = np.empty(np.broadcast_shapes(first.shape, second.shape))
    out[..., 0] = first[..., 1] * second[..., 2] - first[..., 2] * second[..., 1]
    out[..., 1] = first[..., 2] * second[..., 0] - first[..., 0] * second[..., 2]
    out[..., 2] = first[..., 0] * second[..., 1] - first[..., 1] * second[..., 0]
    return out


def as_joint_vector(value, n, name="q"):
    """Return ``value`` as a finite float array of shape ``(n,)`` or raise `ShapeError`."""
    array = np.asarray(value, dtype=float)
    if array.shape != (n,):
        raise ShapeError(f"{name}: expected shape ({n},), got {array.shape}")
    if not np.isfinite(array).all():
        raise ShapeError(f"{name}: contains non-finite values {array}")
    return array


#: Relative tolerance of the numerical ranks (after column equilibration).
RANK_RTOL = 1e-9


def singular_values(matrix, equilibrate=True):
    """Singular values of ``matrix``, after scaling its non-zero columns to unit norm.

    Column equilibration makes the rank independent of the units of the parameters
    (pixels times metres, metres, ...). Columns that are zero up to round-off (norm below
    ``1e-12`` of the largest) are set to zero first, so that equilibration cannot blow
    round-off up into a spurious direction.
    """
    matrix = np.asarray(matrix, dtype=float)
    if equilibrate and matrix.size:
        norms = np.linalg.norm(matrix, axis=0)
        zero = norms <= 1e-12 * norms.max()
        norms[zero] = 1.0
        matrix = np.where(zero[None, :], 0.0, matrix / norms)
    if matrix.size == 0:
        return np.zeros(0)
    return np.linalg.svd(matrix, compute_uv=False)


def numerical_rank(matrix, rtol=RANK_RTOL, equilibrate=True):
    """Number of singular values above ``rtol`` times the largest (see `singular_values`)."""
    values = singular_values(matrix, equilibrate)
    if values.size == 0 or values[0] == 0:
        return 0
    return int(np.sum(values > rtol * values[0]))
