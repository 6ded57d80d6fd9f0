"""The pinhole camera mounted on the end-effector (Sec. II.C, Eqs. (1)-(6)).

``M = K [I3 | 0] T_ec^-1`` maps a point given in the end-effector frame to homogeneous
pixel coordinates scaled by the depth: ``cz [y; 1] = M Te^-1 [x; 1]`` (Eq. (3)), where
``T_ec`` is the camera pose in the end-effector frame (the paper's ``Tc``) and ``Te``
the end-effector pose in the base frame.
"""

from __future__ import annotations

import numpy as np

from .errors import DegenerateLineError, FeatureBehindCameraError, FeatureOutOfViewError, ShapeError

__all__ = ["Camera", "intrinsic_matrix", "invert_transform", "projection_matrix"]


def intrinsic_matrix(au, av, u0, v0, skew=0.0):
    """``K = [[au, skew, u0], [0, av, v0], [0, 0, 1]]`` (the paper's camera has no skew)."""
    if not (np.isfinite(au) and np.isfinite(av) and au > 0 and av > 0):
        raise ValueError(f"focal lengths au, av must be positive and finite, got {au}, {av}")
    return np.array([[au, skew, u0], [0.0, av, v0], [0.0, 0.0, 1.0]], dtype=float)


def invert_transform(transform):
    """Inverse of a homogeneous transform ``[[R, p], [0, 1]]``: ``[[R^T, -R^T p], [0, 1]]``."""
    rotation = transform[:3, :3]
    inverse = np.eye(4)
    inverse[:3, :3] = rotation.T
    inverse[:3, 3] = -rotation.T @ transform[:3, 3]
    return inverse


def projection_matrix(K, T_ce):
    """``M = K [I3 | 0] T_ce``, shape (3, 4), with ``T_ce = T_ec^-1`` (Eq. (3))."""
    return K @ np.asarray(T_ce, dtype=float)[:3, :]


class Camera:
    """A pinhole camera with intrinsics ``au, av, u0, v0`` mounted at ``T_ec``.

    Parameters
    ----------
    au, av : float
        Focal lengths in pixels (positive).
    u0, v0 : float
        Principal point in pixels.
    T_ec : array_like, shape (4, 4)
        Camera pose in the end-effector frame (the extrinsic parameters, the paper's
        ``Tc``). Its rotation must be orthonormal.
    width, height : int, optional
        Image size in pixels; pixel ``(u, v)`` lies in the image when
        ``0 <= u <= width`` and ``0 <= v <= height``.
    skew : float, optional

    Examples
    --------
    >>> import numpy as np
    >>> cam = Camera(2000.0, 2000.0, 320.0, 240.0, np.eye(4))
    >>> y, depth = cam.project(np.eye(4), [0.0, 0.0, 2.0])
    >>> y.tolist(), depth
    ([320.0, 240.0], 2.0)
    """

    def __init__(self, au, av, u0, v0, T_ec, width=640, height=480, skew=0.0):
        T_ec = np.asarray(T_ec, dtype=float)
        if T_ec.shape != (4, 4):
            raise ShapeError(f"T_ec: expected shape (4, 4), got {T_ec.shape}")
        rotation = T_ec[:3, :3]
        defect = np.abs(rotation.T @ rotation - np.eye(3)).max()
        if defect > 1e-6 or np.linalg.det(rotation) <= 0:
            raise ValueError(
                f"T_ec: rotation is not a proper orthonormal matrix (defect {defect:.3g})"
            )
        if not np.allclose(T_ec[3], [0.0, 0.0, 0.0, 1.0]):
            raise ValueError(f"T_ec: last row must be [0, 0, 0, 1], got {T_ec[3]}")
        if int(width) <= 0 or int(height) <= 0:
            raise ValueError(f"image size must be positive, got {width} x {height}")
        self.au, self.av, self.u0, self.v0, self.skew = (float(v) for v in (au, av, u0, v0, skew))
        self.K = intrinsic_matrix(self.au, self.av, self.u0, self.v0, self.skew)
        self.T_ec = T_ec
        self.T_ce = invert_transform(T_ec)
        self.width = int(width)
        self.height = int(height)
        self.M = projection_matrix(self.K, self.T_ce)

    def __repr__(self):
        return (
            f"Camera(au={self.au}, av={self.av}, u0={self.u0}, v0={self.v0}, "
            f"width={self.width}, height={self.height})"
        )

    @property
    def pz(self):
        """``M34``, the parameter the estimator fixes (Eq. (9)): the depth of the EE origin."""
        return self.M[2, 3]

    def in_image(self, y, margin=0.0):
        """True when pixel ``y`` lies inside the image shrunk by ``margin`` pixels."""
        u, v = y
        return margin <= u <= self.width - margin and margin <= v <= self.height - margin

    def project(self, Te, x, check_in_image=False, margin=0.0):
        """Project the base-frame point ``x`` seen from end-effector pose ``Te``, Eq. (3)-(6).

        Parameters
        ----------
        Te : array_like, shape (4, 4)
            End-effector pose in the base frame.
        x : array_like, shape (3,)
            The point in the base frame.
        check_in_image : bool, optional
            Raise `FeatureOutOfViewError` when the projection leaves the image.
        margin : float, optional
            Pixels kept free at the image border by ``check_in_image``.

        Returns
        -------
        y : ndarray, shape (2,)
            Pixel coordinates ``(u, v)``.
        depth : float
            ``cz``, the depth of the point in the camera frame (m).

        Raises
        ------
        FeatureBehindCameraError
            If the depth is not positive.
        """
        Te = np.asarray(Te, dtype=float)
        x = np.asarray(x, dtype=float)
        if Te.shape != (4, 4):
            raise ShapeError(f"Te: expected shape (4, 4), got {Te.shape}")
        if x.shape != (3,):
            raise ShapeError(f"x: expected shape (3,), got {x.shape}")
        homogeneous = self.M @ (invert_transform(Te) @ np.append(x, 1.0))
        depth = homogeneous[2]
        if not depth > 0:
            raise FeatureBehindCameraError(
                f"point {x} has depth {depth:.4g} m <= 0: it is behind the camera"
            )
        y = homogeneous[:2] / depth
        if check_in_image and not self.in_image(y, margin):
            raise FeatureOutOfViewError(
                f"point {x} projects to ({y[0]:.1f}, {y[1]:.1f}) px, outside the "
                f"{self.width} x {self.height} image (margin {margin} px)"
            )
        return y, float(depth)

    def project_line(self, Te, xP, u):
        """Unit normal ``n`` of the image of the line ``(xP, u)`` seen from ``Te``, Eqs. (16)-(20).

        ``n = b / |b|`` with ``b = (M Te^-1 [xP; 1]) x (M Te^-1 [u; 0])`` (Eq. (20)): the
        normalized homogeneous image line in pixel coordinates, ``n . [y; 1] = 0`` for every
        pixel ``y`` on the image line. The sign follows the orientation of ``u`` (``-u``
        gives ``-n``), which is the sign the theory needs (``n = b / |b|``); a measured
        image line is oriented by `vslib.lines.orient_normal`.

        Parameters
        ----------
        Te : array_like, shape (4, 4)
            End-effector pose in the base frame.
        xP : array_like, shape (3,)
            A point of the line, base frame (m).
        u : array_like, shape (3,)
            Its direction, base frame (any non-zero length).

        Returns
        -------
        ndarray, shape (3,)

        Raises
        ------
        ShapeError
            On wrong shapes.
        DegenerateLineError
            If ``u = 0`` or the line passes through the camera centre (``b = 0``).
        """
        Te = np.asarray(Te, dtype=float)
        xP = np.asarray(xP, dtype=float)
        u = np.asarray(u, dtype=float)
        if Te.shape != (4, 4):
            raise ShapeError(f"Te: expected shape (4, 4), got {Te.shape}")
        for name, value in (("xP", xP), ("u", u)):
            if value.shape != (3,):
                raise ShapeError(f"{name}: expected shape (3,), got {value.shape}")
            if not np.all(np.isfinite(value)):
                raise ShapeError(f"{name}: contains non-finite values {value}")
        scale = float(np.linalg.norm(u))
        if scale == 0.0:
            raise DegenerateLineError("u = 0: a line needs a non-zero direction")
        inverse = invert_transform(Te)
        point = inverse @ np.append(xP, 1.0)
        through = self.M @ point
        along = self.M @ (inverse @ np.append(u / scale, 0.0))
        if abs(along[2]) <= 1e-12 * float(np.linalg.norm(along)) and through[2] <= 0:
            raise FeatureBehindCameraError(
                f"the line through {xP} along {u} is parallel to the image plane and behind "
                "the camera: no point of it is in front"
            )
        b = np.cross(through, along)
        size = float(np.linalg.norm(b))
        if size <= 1e-12 * float(np.linalg.norm(self.M) ** 2 * np.linalg.norm(point)):
            raise DegenerateLineError(
                f"the line through {xP} along {u} passes through the camera centre: b = 0, "
                "its image is a point"
            )
        return b / size
