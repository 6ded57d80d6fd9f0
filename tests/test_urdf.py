"""Tests of vslib.urdf: pybullet loads the URDF of a DH chain and reproduces the arm.

For `PaperArm` (closed-form numpy dynamics) and for the PUMA 560 (numpy kinematics; the
dynamics are checked against an independent numpy route in ``test_puma.py``), pybullet on
the URDF of `dh_to_urdf` gives the same end-effector pose, Jacobian, mass matrix and
gravity torque.
"""

import numpy as np
import pytest
from dynamics_reference import reference_gravity, reference_inertia

from vslib.robots import PaperArm, Puma560
from vslib.urdf import dh_to_urdf, physical_inertia, write_urdf

pybullet = pytest.importorskip("pybullet")


def quaternion_matrix(quaternion):
    """Rotation matrix of a pybullet quaternion ``(x, y, z, w)``, in double precision."""
    x, y, z, w = quaternion
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


class Loaded:
    """A URDF written by `write_urdf` loaded into its own DIRECT client."""

    def __init__(self, arm, path, g=9.81):
        self.arm = arm
        self.client = pybullet.connect(pybullet.DIRECT)
        pybullet.setGravity(0, 0, -g, physicsClientId=self.client)
        write_urdf(path, arm.name, arm.d, arm.a, arm.alpha, arm.link_inertial_parameters())
        self.body = pybullet.loadURDF(
            str(path),
            useFixedBase=True,
            flags=pybullet.URDF_USE_INERTIA_FROM_FILE,
            physicsClientId=self.client,
        )

    def set_q(self, q):
        for j, value in enumerate(q):
            pybullet.resetJointState(self.body, j, value, physicsClientId=self.client)

    def ee_pose(self, q):
        self.set_q(q)
        state = pybullet.getLinkState(
            self.body, self.arm.n, computeForwardKinematics=True, physicsClientId=self.client
        )
        # the ee link's inertial frame is its link frame; pybullet reports the inertial
        # (COM) frame in double precision but the URDF link frame in single precision
        pose = np.eye(4)
        pose[:3, :3] = quaternion_matrix(state[1])
        pose[:3, 3] = state[0]
        return pose

    def close(self):
        pybullet.disconnect(physicsClientId=self.client)


@pytest.fixture(scope="module", params=["paper_arm", "puma560"])
def loaded(request, tmp_path_factory):
    arm = PaperArm() if request.param == "paper_arm" else Puma560()
    item = Loaded(arm, tmp_path_factory.mktemp("urdf") / f"{request.param}.urdf")
    yield item
    item.close()
    if isinstance(arm, Puma560):
        arm.close()


def test_urdf_structure():
    arm = PaperArm()
    text = dh_to_urdf("paper", arm.d, arm.a, arm.alpha, arm.link_inertial_parameters())
    for name in ("base", "link1", "link2", "link3", "ee", "joint1", "joint3", "ee_joint"):
        assert f'name="{name}"' in text
    assert text.count('type="continuous"') == 3
    assert "<collision" not in text
    with pytest.raises(ValueError):
        dh_to_urdf("bad", arm.d, arm.a[:2], arm.alpha, arm.link_inertial_parameters())


def test_physical_inertia():
    valid = np.diag([0.0, 0.2, 0.2])
    assert np.array_equal(physical_inertia(valid), valid)
    fixed = physical_inertia(np.diag([0.066, 0.086, 0.0125]))
    moments = np.sort(np.diag(fixed))
    assert moments[0] + moments[1] >= moments[2]
    assert np.isclose(moments[2], 0.086) and np.allclose(fixed, np.diag(np.diag(fixed)))


def test_loads_with_all_joints(loaded):
    n = loaded.arm.n
    assert pybullet.getNumJoints(loaded.body, physicsClientId=loaded.client) == n + 1
    for j in range(n):
        info = pybullet.getJointInfo(loaded.body, j, physicsClientId=loaded.client)
        assert info[2] == pybullet.JOINT_REVOLUTE
        assert info[6] == 0.0 and info[7] == 0.0  # damping, friction
    info = pybullet.getJointInfo(loaded.body, n, physicsClientId=loaded.client)
    assert info[2] == pybullet.JOINT_FIXED and info[12] == b"ee"


def test_ee_pose_and_jacobian(loaded, rng):
    arm = loaded.arm
    for q in rng.uniform(-np.pi, np.pi, size=(5, arm.n)):
        assert np.allclose(loaded.ee_pose(q), arm.fkine(q), rtol=0.0, atol=1e-9)
        linear, angular = pybullet.calculateJacobian(
            loaded.body,
            arm.n,
            [0.0, 0.0, 0.0],
            q.tolist(),
            [0.0] * arm.n,
            [0.0] * arm.n,
            physicsClientId=loaded.client,
        )
        jacobian = np.vstack([np.array(linear), np.array(angular)])
        assert np.allclose(jacobian, arm.jacobian(q), rtol=0.0, atol=1e-9)


def test_mass_matrix_and_gravity(loaded, rng):
    """pybullet on the plain URDF against ``arm.inertia`` / ``arm.gravity``.

    For the PUMA, whose published inertias of links 1 and 3 are not physically valid,
    the plain URDF carries their valid lift (`physical_inertia`): it is compared with the
    numpy route on those same lifted data (the `Puma560` object restores the published
    values after loading, see ``test_puma.py``), and also with ``arm.gravity`` (inertias
    do not enter ``G``).
    """
    arm = loaded.arm
    links = arm.link_inertial_parameters()
    for link in links:
        link["inertia"] = physical_inertia(link["inertia"])
    for q in rng.uniform(-np.pi, np.pi, size=(5, arm.n)):
        mass = np.array(
            pybullet.calculateMassMatrix(loaded.body, q.tolist(), physicsClientId=loaded.client)
        )
        if isinstance(arm, PaperArm):
            expected = arm.inertia(q)
        else:
            expected = reference_inertia(arm.d, arm.a, arm.alpha, links, q)
        assert np.max(np.abs(mass - expected)) <= 1e-9 * np.max(np.abs(expected))
        gravity = np.array(
            pybullet.calculateInverseDynamics(
                loaded.body,
                q.tolist(),
                [0.0] * arm.n,
                [0.0] * arm.n,
                physicsClientId=loaded.client,
            )
        )
        scale = max(np.max(np.abs(arm.gravity(q))), 1e-3)
        assert np.max(np.abs(gravity - arm.gravity(q))) <= 1e-9 * scale
        assert np.allclose(gravity, reference_gravity(arm.d, arm.a, arm.alpha, links, q))
