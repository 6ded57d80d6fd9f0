"""An independent numpy route to ``H`` and ``G`` of a DH chain, for the tests only.

``H = sum_i m_i Jv_i^T Jv_i + Jw_i^T R_i I_i R_i^T Jw_i`` and ``G = sum_i m_i g Jv_i^T e_z``
with the Jacobians of each link's centre of mass (link ``i`` moves with joints
``1..i``; joint ``k`` turns about ``z`` of DH frame ``k-1``).
"""

import numpy as np

from vslib.robots import DHArm


def link_jacobians(d, a, alpha, links, q):
    """Per link: COM position (3,), ``Jv`` (3, n), ``Jw`` (3, n), rotation (3, 3)."""
    frames = DHArm(d, a, alpha).fkine_all(q)
    n = len(links)
    out = []
    for i, link in enumerate(links):
        frame = frames[i + 1]
        com = frame[:3, :3] @ np.asarray(link["com"]) + frame[:3, 3]
        linear = np.zeros((3, n))
        angular = np.zeros((3, n))
        for k in range(i + 1):
            axis = frames[k, :3, 2]
            linear[:, k] = np.cross(axis, com - frames[k, :3, 3])
            angular[:, k] = axis
        out.append((com, linear, angular, frame[:3, :3]))
    return out


def reference_inertia(d, a, alpha, links, q):
    """``H(q)`` from the link Jacobians."""
    n = len(links)
    inertia = np.zeros((n, n))
    for link, (_, linear, angular, rotation) in zip(
        links, link_jacobians(d, a, alpha, links, q), strict=True
    ):
        world = rotation @ np.asarray(link["inertia"]) @ rotation.T
        inertia += link["mass"] * linear.T @ linear + angular.T @ world @ angular
    return inertia


def reference_gravity(d, a, alpha, links, q, g=9.81):
    """``G(q) = dU/dq`` from the link Jacobians (gravity along ``-z``)."""
    gravity = np.zeros(len(links))
    for link, (_, linear, _, _) in zip(links, link_jacobians(d, a, alpha, links, q), strict=True):
        gravity += link["mass"] * g * linear[2]
    return gravity
