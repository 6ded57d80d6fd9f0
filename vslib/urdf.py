"""URDF export of a standard-DH chain of revolute joints (for pybullet, Sec. V).

`dh_to_urdf` writes a URDF whose joint angles are the DH joint variables, whose link
inertials are those of `PaperArm.link_inertial_parameters` (or any arm with the same
data) and whose fixed ``ee`` link is DH frame ``n``. pybullet then computes the same
``fkine``, ``jacobian``, ``H`` and ``G`` as the numpy models (see ``tests/test_urdf.py``).

Frames. DH link ``i`` is ``T_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``. URDF applies a
joint's fixed ``origin`` first and then the rotation about its axis, so URDF link
``link<i>`` (1-based) has the frame ``F_i = T_0..T_{i-1} Rz(q_i)``, that is DH frame
``i-1`` turned by ``q_i``; DH frame ``i`` is ``F_i A_i`` with the fixed
``A_i = Tz(d_i) Tx(a_i) Rx(alpha_i)``. Joint ``i+1`` (and the fixed ``ee`` joint after
joint ``n``) therefore has ``origin = A_i``; the link data, given in DH frame ``i``, are
written with an inertial ``origin`` of ``A_i`` (translation ``A_i com``, roll
``alpha_i``) so that the inertia tensor keeps the values it has in DH frame ``i``.

Masses and inertias. pybullet gives a link without ``<inertial>`` a mass of 1 kg, so
every link (base and ``ee`` included) gets an explicit inertial. Zero masses are kept:
pybullet 3.2.7 loads and steps a fixed-base chain with massless links (``PaperArm``'s
link 1 and the ``ee`` link) and then reproduces ``H`` and ``G`` to 1e-16; a tiny mass
such as 1e-9 kg was *not* needed and would bias ``H`` by about 1e-8 relative. pybullet
does reject (zeroes, with a warning) an inertia tensor whose principal moments violate
the triangle inequality ``I_a + I_b >= I_c``. `physical_inertia` lifts the two smaller
principal moments equally to the nearest valid tensor and leaves valid ones untouched.
For ``PaperArm`` this concerns link 1 only, ``diag(0, I1, 0)`` -> ``diag(I1/2, I1,
I1/2)``, which changes nothing: link 1 turns only about its ``y`` axis (the base
vertical) and its centre of mass is on that axis.

Joints have no damping, friction or limits (``type="continuous"``); there is no
collision geometry. Visual geometry: thin cylinders along ``d_i`` and ``a_i``.
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path

import numpy as np

from .errors import MissingExtraError

__all__ = ["dh_to_urdf", "physical_inertia", "write_urdf", "load_torque_controlled"]

_COLOURS = ("0.85 0.45 0.1 1", "0.2 0.4 0.8 1", "0.3 0.7 0.3 1")


def _fmt(value):
    return f"{float(value):.17g}"


def _vec(values):
    return " ".join(_fmt(v) for v in values)


def physical_inertia(inertia):
    """The nearest inertia tensor whose principal moments satisfy the triangle inequality.

    Parameters
    ----------
    inertia : array_like, shape (3, 3)
        Symmetric inertia tensor about the centre of mass (kg m^2).

    Returns
    -------
    ndarray, shape (3, 3)
        ``inertia`` itself if valid; otherwise, with principal moments
        ``I_1 <= I_2 <= I_3`` and ``I_1 + I_2 < I_3``, the tensor with the same principal
        axes and ``I_1, I_2`` both raised by ``(I_3 - I_1 - I_2) / 2``.
    """
    inertia = np.array(inertia, dtype=float)
    inertia = 0.5 * (inertia + inertia.T)
    moments, axes = np.linalg.eigh(inertia)
    deficit = moments[2] - moments[0] - moments[1]
    if deficit <= 0.0:
        return inertia
    moments = moments + np.array([0.5, 0.5, 0.0]) * deficit * (1.0 + 1e-12)
    return (axes * moments) @ axes.T


def _inertial_xml(link, d, a, alpha, indent="    "):
    mass = float(link["mass"])
    com = np.asarray(link["com"], dtype=float)
    inertia = physical_inertia(link["inertia"])
    # COM in F_i: A_i com = Tz(d) Tx(a) Rx(alpha) com
    ca, sa = math.cos(alpha), math.sin(alpha)
    com_f = np.array([a + com[0], ca * com[1] - sa * com[2], d + sa * com[1] + ca * com[2]])
    return (
        f"{indent}<inertial>\n"
        f'{indent}  <origin xyz="{_vec(com_f)}" rpy="{_fmt(alpha)} 0 0"/>\n'
        f'{indent}  <mass value="{_fmt(mass)}"/>\n'
        f'{indent}  <inertia ixx="{_fmt(inertia[0, 0])}" ixy="{_fmt(inertia[0, 1])}" '
        f'ixz="{_fmt(inertia[0, 2])}" iyy="{_fmt(inertia[1, 1])}" '
        f'iyz="{_fmt(inertia[1, 2])}" izz="{_fmt(inertia[2, 2])}"/>\n'
        f"{indent}</inertial>\n"
    )


def _visual_xml(d, a, radius, colour, indent="    "):
    parts = []
    if abs(d) > 1e-9:  # along z of F_i, from 0 to d
        parts.append(
            f"{indent}<visual>\n"
            f'{indent}  <origin xyz="0 0 {_fmt(d / 2)}" rpy="0 0 0"/>\n'
            f'{indent}  <geometry><cylinder radius="{_fmt(radius)}" '
            f'length="{_fmt(abs(d))}"/></geometry>\n'
            f'{indent}  <material name="c{colour[:3]}"><color rgba="{colour}"/></material>\n'
            f"{indent}</visual>\n"
        )
    if abs(a) > 1e-9:  # along x of F_i at height d
        parts.append(
            f"{indent}<visual>\n"
            f'{indent}  <origin xyz="{_fmt(a / 2)} 0 {_fmt(d)}" rpy="0 {_fmt(math.pi / 2)} 0"/>\n'
            f'{indent}  <geometry><cylinder radius="{_fmt(radius)}" '
            f'length="{_fmt(abs(a))}"/></geometry>\n'
            f'{indent}  <material name="c{colour[:3]}"><color rgba="{colour}"/></material>\n'
            f"{indent}</visual>\n"
        )
    # a small joint cylinder along the joint axis (z of F_i)
    parts.append(
        f"{indent}<visual>\n"
        f'{indent}  <origin xyz="0 0 0" rpy="0 0 0"/>\n'
        f'{indent}  <geometry><cylinder radius="{_fmt(1.4 * radius)}" '
        f'length="{_fmt(3 * radius)}"/></geometry>\n'
        f'{indent}  <material name="joint"><color rgba="0.3 0.3 0.3 1"/></material>\n'
        f"{indent}</visual>\n"
    )
    return "".join(parts)


def _origin_xml(d, a, alpha, indent="    "):
    # A = Tz(d) Tx(a) Rx(alpha): translation (a, 0, d), roll alpha
    return f'{indent}<origin xyz="{_fmt(a)} 0 {_fmt(d)}" rpy="{_fmt(alpha)} 0 0"/>\n'


def dh_to_urdf(name, d, a, alpha, links, base_link="base", radius=None):
    """URDF text of a standard-DH chain of revolute joints.

    Parameters
    ----------
    name : str
        Robot name.
    d, a, alpha : array_like, shape (n,)
        DH parameters, ``T_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)`` (m, m, rad).
    links : sequence of dict, length n
        ``{"mass", "com" (3,), "inertia" (3, 3)}`` of link ``i`` in DH frame ``i``,
        inertia about the centre of mass, as `PaperArm.link_inertial_parameters` returns.
    base_link : str, optional
        Name of the fixed base link (DH frame 0).
    radius : float, optional
        Radius of the visual cylinders; default 4% of the arm's largest dimension.

    Returns
    -------
    str
        URDF with links ``base_link, link1..link<n>, ee`` and joints ``joint1..joint<n>``
        (continuous, about ``z``) and ``ee_joint`` (fixed, DH frame ``n``). In pybullet
        joint index ``i`` moves ``link<i+1>`` and the ``ee`` link has index ``n``.
    """
    d = np.asarray(d, dtype=float)
    a = np.asarray(a, dtype=float)
    alpha = np.asarray(alpha, dtype=float)
    n = d.size
    if not (d.shape == a.shape == alpha.shape == (n,)) or len(links) != n:
        raise ValueError("d, a, alpha and links must have one length")
    if radius is None:
        radius = 0.04 * max(float(np.max(np.abs(np.concatenate([d, a])))), 0.05)
    zero = {"mass": 0.0, "com": np.zeros(3), "inertia": np.zeros((3, 3))}
    out = [f'<?xml version="1.0"?>\n<robot name="{name}">\n']
    out.append(f'  <link name="{base_link}">\n')
    out.append(_inertial_xml(zero, 0.0, 0.0, 0.0))
    out.append(
        "    <visual>\n"
        f'      <origin xyz="0 0 {_fmt(-radius)}" rpy="0 0 0"/>\n'
        f'      <geometry><cylinder radius="{_fmt(3 * radius)}" '
        f'length="{_fmt(2 * radius)}"/></geometry>\n'
        '      <material name="base"><color rgba="0.2 0.2 0.2 1"/></material>\n'
        "    </visual>\n"
    )
    out.append("  </link>\n")
    parent = base_link
    for i in range(n):
        child = f"link{i + 1}"
        out.append(f'  <joint name="joint{i + 1}" type="continuous">\n')
        out.append(f'    <parent link="{parent}"/>\n    <child link="{child}"/>\n')
        if i == 0:
            out.append('    <origin xyz="0 0 0" rpy="0 0 0"/>\n')
        else:
            out.append(_origin_xml(d[i - 1], a[i - 1], alpha[i - 1]))
        out.append('    <axis xyz="0 0 1"/>\n')
        out.append('    <dynamics damping="0" friction="0"/>\n')
        out.append("  </joint>\n")
        out.append(f'  <link name="{child}">\n')
        out.append(_inertial_xml(links[i], d[i], a[i], alpha[i]))
        out.append(_visual_xml(d[i], a[i], radius, _COLOURS[i % len(_COLOURS)]))
        out.append("  </link>\n")
        parent = child
    out.append('  <joint name="ee_joint" type="fixed">\n')
    out.append(f'    <parent link="{parent}"/>\n    <child link="ee"/>\n')
    out.append(_origin_xml(d[-1], a[-1], alpha[-1]))
    out.append("  </joint>\n")
    out.append('  <link name="ee">\n')
    out.append(_inertial_xml(zero, 0.0, 0.0, 0.0))
    out.append("  </link>\n</robot>\n")
    return "".join(out)


def write_urdf(path, name, d, a, alpha, links, base_link="base", radius=None):
    """Write `dh_to_urdf` to ``path`` (parent folders created) and return the `Path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(dh_to_urdf(name, d, a, alpha, links, base_link=base_link, radius=radius))
    return path


def load_torque_controlled(pb, path, client):
    """Load a URDF written by `dh_to_urdf` into pybullet, ready for torque control.

    Fixed base, the inertias of the file (``URDF_USE_INERTIA_FROM_FILE``), no link or joint
    damping (pybullet's defaults are 0.04), no joint-velocity cap, and pybullet's default
    velocity motors switched off (they would otherwise hold the joints).

    Parameters
    ----------
    pb : module
        The ``pybullet`` module.
    path : str or Path
        The URDF file.
    client : int
        The physics client id.

    Returns
    -------
    int
        The body id; its joints ``0 .. n-1`` are the DH joints.
    """
    body = pb.loadURDF(
        str(path), useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=client
    )
    n_joints = pb.getNumJoints(body, physicsClientId=client)
    for link in (-1, *range(n_joints)):
        pb.changeDynamics(
            body,
            link,
            linearDamping=0.0,
            angularDamping=0.0,
            jointDamping=0.0,
            maxJointVelocity=1e4,
            physicsClientId=client,
        )
    revolute = [
        j
        for j in range(n_joints)
        if pb.getJointInfo(body, j, physicsClientId=client)[2] == pb.JOINT_REVOLUTE
    ]
    pb.setJointMotorControlArray(
        body, revolute, pb.VELOCITY_CONTROL, forces=[0.0] * len(revolute), physicsClientId=client
    )
    return body


def import_pybullet():
    """The ``pybullet`` module (the ``pybullet`` extra), imported without its
    "pybullet build time" banner, which it prints from C to file descriptor 2, the
    process's standard error (so a notebook or a terminal would show it).

    Raises
    ------
    MissingExtraError
        (an ImportError) With the install hint, when pybullet is not installed.
    """
    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no real standard error (an embedded interpreter)
        saved = None
    try:
        if saved is not None:
            with open(os.devnull, "wb") as null:
                os.dup2(null.fileno(), 2)
        try:
            import pybullet
        except ImportError as error:
            raise MissingExtraError.of("pybullet", "pybullet") from error
    finally:
        if saved is not None:
            os.dup2(saved, 2)
            os.close(saved)
    return pybullet
