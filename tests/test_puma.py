"""Tests of the PUMA 560 (`vslib.robots.Puma560`): pybullet dynamics against independent
routes.

``H`` and ``G`` come from pybullet; they are checked against a numpy route from the link
Jacobians, the kinetic energy from pybullet's own link velocities, ``G = dU/dq`` by finite
differences of the link COM heights, and pybullet's forward dynamics (``stepSimulation``).
"""

import numpy as np
import pytest
from dynamics_reference import reference_gravity, reference_inertia

from vslib.errors import ShapeError
from vslib.robots import Puma560, christoffel_coriolis

pybullet = pytest.importorskip("pybullet")


@pytest.fixture(scope="module")
def arm():
    puma = Puma560()
    yield puma
    puma.close()


def states(rng, count=4):
    q = rng.uniform(-np.pi, np.pi, size=(count, 6))
    qd = rng.normal(size=(count, 6))
    return zip(q, qd, strict=True)


def link_states(arm, q, qd):
    for j in range(arm.n):
        pybullet.resetJointState(arm.body, j, q[j], qd[j], physicsClientId=arm.client)
    return pybullet.getLinkStates(
        arm.body,
        list(range(arm.n)),
        computeLinkVelocity=1,
        computeForwardKinematics=1,
        physicsClientId=arm.client,
    )


def quaternion_matrix(quaternion):
    x, y, z, w = quaternion
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def test_interface(arm):
    assert arm.n == 6
    q = arm.qn
    te, jac = arm.kinematics(q)
    assert te.shape == (4, 4) and jac.shape == (6, 6)
    assert arm.inertia(q).shape == (6, 6)
    assert arm.inertia_derivatives(q).shape == (6, 6, 6)
    assert arm.coriolis(q, q).shape == (6, 6)
    H, C, G = arm.dynamics(q, q)
    assert np.allclose(H, arm.inertia(q)) and np.allclose(G, arm.gravity(q))
    assert np.allclose(C, arm.coriolis(q, q))
    assert np.allclose(arm.forward_dynamics(q, q, G, check=False), arm.forward_dynamics(q, q, G))
    with pytest.raises(ShapeError):
        arm.inertia(np.zeros(3))
    # the published parameters, as in Corke's toolbox
    links = arm.link_inertial_parameters()
    assert [link["mass"] for link in links] == [0.0, 17.4, 4.8, 0.82, 0.34, 0.09]
    assert np.allclose(np.diag(links[2]["inertia"]), [0.066, 0.086, 0.0125])


def test_inertia_and_gravity_against_link_jacobians(arm, rng):
    links = arm.link_inertial_parameters()
    for q, _ in states(rng):
        expected = reference_inertia(arm.d, arm.a, arm.alpha, links, q)
        assert np.allclose(arm.inertia(q), expected, rtol=0.0, atol=1e-12)
        assert np.allclose(
            arm.gravity(q), reference_gravity(arm.d, arm.a, arm.alpha, links, q), atol=1e-11
        )
        assert np.all(np.linalg.eigvalsh(expected) > 0)


def test_kinetic_energy_from_pybullet_link_velocities(arm, rng):
    links = arm.link_inertial_parameters()
    for q, qd in states(rng):
        energy = 0.0
        for link, state in zip(links, link_states(arm, q, qd), strict=True):
            velocity, omega = np.array(state[6]), np.array(state[7])
            rotation = quaternion_matrix(state[1])  # the COM frame: axes of DH frame i
            world = rotation @ link["inertia"] @ rotation.T
            energy += 0.5 * (link["mass"] * velocity @ velocity + omega @ world @ omega)
        assert np.isclose(0.5 * qd @ arm.inertia(q) @ qd, energy, rtol=1e-12, atol=1e-14)


def test_gravity_is_gradient_of_com_heights(arm, rng):
    masses = np.array([link["mass"] for link in arm.link_inertial_parameters()])
    zero = np.zeros(6)

    def potential(q):
        heights = np.array([state[0][2] for state in link_states(arm, q, zero)])
        return arm.g * masses @ heights

    step = 1e-6
    for q, _ in states(rng, 3):
        gradient = np.array(
            [(potential(q + step * e) - potential(q - step * e)) / (2 * step) for e in np.eye(6)]
        )
        assert np.allclose(arm.gravity(q), gradient, rtol=0.0, atol=1e-7)
        assert np.isclose(arm.potential_energy(q), potential(q), rtol=1e-12)


def test_coriolis_identities(arm, rng):
    for q, qd in states(rng, 3):
        dinertia = arm.inertia_derivatives(q)
        coriolis = arm.coriolis(q, qd)
        assert np.allclose(coriolis, christoffel_coriolis(dinertia, qd))
        inertia_dot = np.einsum("kij,k->ij", dinertia, qd)
        skew_part = inertia_dot - 2.0 * coriolis
        assert np.max(np.abs(skew_part + skew_part.T)) < 1e-9
        # C qd against pybullet's own inverse dynamics at zero acceleration
        bias = np.array(
            pybullet.calculateInverseDynamics(
                arm.body, q.tolist(), qd.tolist(), [0.0] * 6, physicsClientId=arm.client
            )
        )
        velocity_term = bias - arm.gravity(q)
        assert np.allclose(coriolis @ qd, velocity_term, rtol=0.0, atol=1e-7 * np.abs(bias).max())
        # Hdot along the velocity by a time difference
        h = 1e-6
        difference = (arm.inertia(q + h * qd) - arm.inertia(q - h * qd)) / (2 * h)
        assert np.allclose(inertia_dot, difference, rtol=0.0, atol=1e-8)


def test_forward_dynamics_against_step_simulation(arm, rng):
    """One semi-implicit Euler step of pybullet: ``qd1 = qd + dt qdd``, ``q1 = q + dt qd1``."""
    dt = 1e-4
    pybullet.setTimeStep(dt, physicsClientId=arm.client)
    for q, qd in states(rng, 3):
        tau = arm.gravity(q) + rng.normal(scale=5.0, size=6)
        expected = arm.forward_dynamics(q, qd, tau)
        link_states(arm, q, qd)
        pybullet.setJointMotorControlArray(
            arm.body,
            list(range(6)),
            pybullet.TORQUE_CONTROL,
            forces=tau.tolist(),
            physicsClientId=arm.client,
        )
        pybullet.stepSimulation(physicsClientId=arm.client)
        joint = pybullet.getJointStates(arm.body, list(range(6)), physicsClientId=arm.client)
        qd1 = np.array([s[1] for s in joint])
        q1 = np.array([s[0] for s in joint])
        scale = np.abs(expected).max()
        assert np.allclose((qd1 - qd) / dt, expected, rtol=0.0, atol=1e-9 * scale)
        assert np.allclose(q1, q + dt * qd1, rtol=0.0, atol=1e-12)


def test_close_releases_the_client():
    puma = Puma560()
    client = puma.client
    assert pybullet.isConnected(physicsClientId=client)
    puma.close()
    assert not pybullet.isConnected(physicsClientId=client)
    puma.close()  # idempotent
