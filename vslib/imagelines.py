"""Image-line geometry (Sec. II.D): the sign rule for the normal ``n`` of an image line,
lines from a Hough transform, chords of a line inside the image, and line errors in
pixels and degrees.

An image line is ``n1 u + n2 v + n3 = 0`` in pixels with a unit normal ``n``
(Eq. (16)); ``n`` is known only up to sign, and the rule that fixes it is in
`vslib.lines` (module docstring) and implemented by `orient_normal`.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import DegenerateLineError

__all__ = [
    "orient_normal",
    "orient_sequence",
    "normal_from_hough",
    "image_line_segment",
    "chord_length",
    "line_angle_offset",
    "line_errors",
]


def orient_normal(n, reference, tol=1e-3):
    """``+n`` or ``-n``, whichever has a positive dot product with ``reference``.

    Rule 1 with ``reference = b_hat(q0, theta_hat0)`` and rule 2 with ``reference`` the
    previous normal (module docstring). Raises `DegenerateLineError` when
    ``|n . reference| <= tol |reference|``: the sign cannot be decided.
    """
    n = np.asarray(n, dtype=float).reshape(3)
    reference = np.asarray(reference, dtype=float).reshape(3)
    dot = float(n @ reference)
    if not abs(dot) > tol * float(np.linalg.norm(reference)) * float(np.linalg.norm(n)):
        raise DegenerateLineError(
            f"cannot decide the sign of n: n . reference = {dot:.3g} is too close to 0"
        )
    return n if dot > 0 else -n


def orient_sequence(normals, b_hat0):
    """Orient a sequence of normals known up to sign (e.g. from a Hough transform).

    The first agrees with the model, ``n_0 . b_hat0 > 0``; each next one with its
    predecessor, ``n_k . n_{k-1} > 0``. Returns an array of the shape of ``normals``.
    """
    normals = np.asarray(normals, dtype=float).reshape(-1, 3)
    out = np.empty_like(normals)
    reference = b_hat0
    for k, normal in enumerate(normals):
        out[k] = orient_normal(normal, reference)
        reference = out[k]
    return out


def normal_from_hough(rho, angle):
    """Unit normal of the image line ``u cos(angle) + v sin(angle) = rho`` (px, rad), up to sign."""
    n = np.array([math.cos(angle), math.sin(angle), -float(rho)])
    return n / np.linalg.norm(n)


def image_line_segment(n, width, height, margin=0.0):
    """End points ``(2, 2)`` (px) of the image line ``n`` inside the image, or None.

    The rectangle is ``[margin, width - margin] x [margin, height - margin]``.
    """
    n1, n2, n3 = np.asarray(n, dtype=float).reshape(3)
    size = math.hypot(n1, n2)
    if size == 0.0:
        return None
    start = -n3 * np.array([n1, n2]) / size**2  # the point of the line closest to (0, 0)
    direction = np.array([-n2, n1]) / size
    low, high = -math.inf, math.inf
    bounds = ((margin, width - margin), (margin, height - margin))
    for axis in range(2):
        lo, hi = bounds[axis]
        if abs(direction[axis]) < 1e-15:
            if not lo <= start[axis] <= hi:
                return None
            continue
        t1 = (lo - start[axis]) / direction[axis]
        t2 = (hi - start[axis]) / direction[axis]
        low, high = max(low, min(t1, t2)), min(high, max(t1, t2))
    if high <= low:
        return None
    return np.array([start + low * direction, start + high * direction])


def chord_length(n, width, height, margin=0.0):
    """Length (px) of the image line ``n`` inside the image (0 if it misses it)."""
    segment = image_line_segment(n, width, height, margin)
    return 0.0 if segment is None else float(np.linalg.norm(segment[1] - segment[0]))


def line_angle_offset(n, centre):
    """Angle (deg) of the oriented normal ``(n1, n2)`` and signed distance (px) of the line
    from ``centre``: ``n1 u + n2 v + n3 = 0`` is ``(u, v) . (cos a, sin a) = offset + ...``."""
    normals = np.asarray(n, dtype=float).reshape(-1, 3)
    size = np.hypot(normals[:, 0], normals[:, 1])
    angle = np.degrees(np.arctan2(normals[:, 1], normals[:, 0]))
    offset = (normals[:, 0] * centre[0] + normals[:, 1] * centre[1] + normals[:, 2]) / size
    return angle, offset


def line_errors(n, nd, width, height):
    """Errors of image lines ``n`` (T, 3) against ``nd``: ``|dn|``, angle (deg), offset (px)
    at the image centre and the largest distance (px) of the desired chord's end points
    from the current line (the line's error in pixels over the image).

    Returns a dict of arrays of shape (T,).
    """
    normals = np.asarray(n, dtype=float).reshape(-1, 3)
    goal = np.asarray(nd, dtype=float).reshape(3)
    centre = (0.5 * width, 0.5 * height)
    angle, offset = line_angle_offset(normals, centre)
    angle_d, offset_d = line_angle_offset(goal, centre)
    segment = image_line_segment(goal, width, height)
    if segment is None:
        raise DegenerateLineError("the desired image line misses the image")
    ends = np.column_stack([segment, np.ones(2)])  # (2, 3) homogeneous
    distance = np.abs(normals @ ends.T) / np.hypot(normals[:, 0], normals[:, 1])[:, None]
    return {
        "normal": np.linalg.norm(normals - goal, axis=1),
        "angle_deg": (angle - angle_d + 180.0) % 360.0 - 180.0,
        "offset_px": offset - offset_d,
        "max_px": distance.max(axis=1),
    }
