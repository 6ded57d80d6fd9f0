"""Servo systems: everything that defines one closed-loop run, for points and lines.

A servo system holds the plant's truth (the arm, the true camera and features, the true
parameters ``theta``), the controller with its gains and goal, the initial state and
estimate, the frame policy and the timing. It measures the true features at ``q``
(`PointServoSystem.measure`, `LineServoSystem.measure`) and says how far they are from
leaving the image; the simulators (`vslib.simulate`, `vslib.plant_pybullet`) run it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .camera import Camera
from .errors import GainError, ShapeError, positive_number
from .imagelines import chord_length
from .linalg import cross_rows
from .protocols import Arm, Controller, FramePolicy
from .robots import kinematics_batch

__all__ = ["ServoSystem", "PointServoSystem", "LineServoSystem"]


@dataclass(kw_only=True)
class ServoSystem:
    """What every servo system (points, lines) shares: the fields below (keyword-only),
    the controller's feature and goal, and copies with other gains or frame policies.

    The fields are typed with the protocols of `vslib.protocols`; a builder of
    `vslib.experiments` fills them from a configuration, durations included.

    Subclasses add their features and a ``measure(q)`` and
    ``image_clearance(measurement)`` of their own.
    """

    arm: Arm
    camera: Camera
    controller: Controller
    theta: np.ndarray
    theta_hat0: np.ndarray
    q0: np.ndarray
    qd0: np.ndarray
    policy: FramePolicy
    sampling_period: float
    image_margin: float = 0.0
    name: str = "servo"
    substeps: int = 4
    #: Simulated time (s) of a run when `vslib.simulate.simulate` is given none.
    duration: float = 3.0
    #: Simulated time (s) of a sampled-mode run when none is given (None: ``duration``).
    sampled_duration: float | None = None
    #: Optional excitation torque added to the control law (`vslib.excitation`).
    excitation: object | None = None

    @property
    def feature(self):
        """The controller's feature model."""
        return self.controller.feature

    @property
    def yd(self):
        """Desired feature values: image points ``(S, 2)`` or a normal ``(1, 3)``."""
        return self.controller.yd

    def check_run(self, result, what="result"):
        """Refuse a run whose arrays do not fit this system (a run of another experiment):
        ``q`` and ``qd`` need one column per joint, ``theta_hat`` one per parameter and
        ``y`` one per feature value (``2 S`` for ``S`` points, 3 for a line's normal).

        Raises
        ------
        ShapeError
            ``"<what>: ..."``, naming the first array that does not fit.
        """
        n, p, k = self.arm.n, int(np.size(self.theta_hat0)), int(np.size(self.yd))
        kind = "a line's normal" if isinstance(self, LineServoSystem) else "points"
        for name, size, of in (
            ("q", n, "joints"),
            ("qd", n, "joints"),
            ("theta_hat", p, "parameters"),
            ("y", k, f"feature values ({kind})"),
        ):
            shape = np.shape(getattr(result, name))
            if len(shape) != 2 or shape[1] != size:
                raise ShapeError(
                    f"{what}: {name} has shape {shape}, but this system ({self.name}) has "
                    f"{size} {of}: pass the system that made the run"
                )

    def with_gains(self, scale):
        """A copy whose four gains ``K1, B, K3, Gamma`` are all multiplied by ``scale``.

        Multiplying every gain by ``s`` gives the closed loop of the literal gains on an
        arm whose inertia is divided by ``s`` (``V / s`` is its Lyapunov function).

        Raises
        ------
        GainError
            If ``scale`` is not a positive, finite number.
        """
        return replace(self, controller=self.controller.with_gains(_scale(scale)))

    def with_visual_gains(self, scale):
        """A copy with ``B``, ``K3`` and ``Gamma`` multiplied by ``scale`` and ``K1`` kept."""
        return replace(self, controller=self.controller.with_visual_gains(_scale(scale)))

    def with_policy(self, policy):
        """A copy with another frame-selection policy."""
        return replace(self, policy=policy)

    def with_excitation(self, excitation):
        """A copy with another excitation (`vslib.excitation`; None: none)."""
        return replace(self, excitation=excitation)

    def with_law(self, law):
        """A copy whose controller uses another adaptive law (`vslib.estimation`)."""
        ctrl = self.controller
        controller = type(ctrl)(
            ctrl.feature, ctrl.yd, ctrl.K1, ctrl.B, ctrl.K3, law, gravity=ctrl.gravity
        )
        return replace(self, controller=controller)


def _scale(value):
    """A gain scale: a positive, finite number (a string is refused: "0.1" is text)."""
    return positive_number(value, "gain scale", error=GainError)


@dataclass(kw_only=True)
class PointServoSystem(ServoSystem):
    """Everything that defines one closed-loop point-servo run.

    Attributes
    ----------
    arm : PaperArm
        The plant (its true dynamics) and the kinematics known to the controller.
    camera : Camera
        The true camera (unknown to the controller).
    points : ndarray, shape (S, 3)
        The true feature points in the base frame (unknown to the controller).
    controller : PointController
        Controller (38)/(61) with its gains, the desired image points and the adaptive law.
        Any `vslib.protocols.Controller` works.
    theta : ndarray
        The true scaled parameters (for the checks and V only).
    theta_hat0 : ndarray
        The initial estimate.
    q0, qd0 : ndarray
        Initial joint angles and velocities.
    policy : TimeSpacedPolicy or MotionThresholdPolicy
        Frame selection; ``policy.k`` frames at most.
    sampling_period : float
        Seconds between camera frames in sampled mode.
    image_margin : float
        Pixels at the border treated as outside the image.
    name : str
        Experiment name, carried into the summary.
    """

    points: np.ndarray
    name: str = "point_servo"

    def measure(self, q):
        """True image points ``(S, 2)`` and depths ``cz`` (m, ``(S,)``) at joints ``q``."""
        te, _ = self.arm.kinematics(q, check=False)
        rotation = te[:3, :3].T
        in_ee = self.points @ rotation.T - rotation @ te[:3, 3]  # R x + xi, (S, 3)
        homogeneous = in_ee @ self.camera.M[:, :3].T + self.camera.M[:, 3]
        depth = homogeneous[:, 2]
        return homogeneous[:, :2] / depth[:, None], depth

    def measure_batch(self, Q):
        """`measure` at every row of ``Q`` (T, n): image points ``(T, S, 2)`` and depths
        ``cz`` (m, ``(T, S)``), the pinhole projection of Eq. (3) at each sample."""
        te, _ = kinematics_batch(self.arm, Q)
        rotation = te[:, :3, :3].transpose(0, 2, 1)
        xi = -(rotation @ te[:, :3, 3:])  # (T, 3, 1)
        in_ee = self.points @ te[:, :3, :3] + xi.transpose(0, 2, 1)  # R x + xi, (T, S, 3)
        homogeneous = in_ee @ self.camera.M[:, :3].T + self.camera.M[:, 3]
        depth = homogeneous[..., 2]
        return homogeneous[..., :2] / depth[..., None], depth

    def image_clearance_batch(self, images):
        """`image_clearance` of each row of ``images`` (T, S, 2): ``(T,)`` px."""
        images = np.asarray(images, dtype=float)
        width, height = self.camera.width, self.camera.height
        u, v = images[..., 0], images[..., 1]
        nearest = np.minimum(
            np.minimum(u.min(axis=-1), width - u.max(axis=-1)),
            np.minimum(v.min(axis=-1), height - v.max(axis=-1)),
        )
        return nearest - self.image_margin

    def image_clearance(self, image):
        """Smallest distance (px) of the image points to the border, less the margin."""
        width, height = self.camera.width, self.camera.height
        return float(
            min(
                image[:, 0].min(),
                width - image[:, 0].max(),
                image[:, 1].min(),
                height - image[:, 1].max(),
            )
            - self.image_margin
        )


@dataclass(kw_only=True)
class LineServoSystem(ServoSystem):
    """Everything that defines one closed-loop line-servo run (the line twin of
    `PointServoSystem`).

    Attributes
    ----------
    arm, camera : the plant and the true camera.
    line_point, line_direction : ndarray, shape (3,)
        The true line (base frame), ``line_direction`` oriented by the sign rule, so that
        the measurement ``n = b / |b|`` agrees with the model at the start.
    controller : LineController
    theta, theta_hat0 : ndarray
        True scaled parameters (checks only) and the initial estimate.
    q0, qd0, policy, sampling_period, image_margin, name, substeps :
        As for points.
    min_chord_px : float
        The image line counts as visible while its chord inside the image (shrunk by
        ``image_margin``) is at least this long (px).
    """

    line_point: np.ndarray
    line_direction: np.ndarray
    name: str = "line_servo"
    min_chord_px: float = 50.0

    def measure(self, q):
        """True image-line normal ``(1, 3)`` and depth ``cz`` of ``line_point`` (m, ``(1,)``).

        ``n = b / |b|`` (Eqs. (20), (28)) with the oriented ``line_direction``: continuous
        in ``q`` as long as the line does not pass through the camera centre, which is
        rule 2 of the sign rule. The depth-like value is the camera-frame depth of the
        line's reference point: the simulator stops when it is not positive.
        """
        te, _ = self.arm.kinematics(q, check=False)
        rotation = te[:3, :3].T
        omega, chi = self.camera.M[:, :3], self.camera.M[:, 3]
        through = omega @ (rotation @ (self.line_point - te[:3, 3])) + chi
        along = omega @ (rotation @ self.line_direction)
        b = np.cross(through, along)
        return (b / np.linalg.norm(b))[None, :], np.array([through[2]])

    def measure_batch(self, Q):
        """`measure` at every row of ``Q`` (T, n): normals ``(T, 1, 3)`` and the depths of
        ``line_point`` (m, ``(T, 1)``), Eqs. (20), (28) at each sample."""
        te, _ = kinematics_batch(self.arm, Q)
        rotation_t = te[:, :3, :3]  # R^T = Re
        omega, chi = self.camera.M[:, :3], self.camera.M[:, 3]
        offset = self.line_point - te[:, :3, 3]  # (T, 3)
        through = (offset[:, None, :] @ rotation_t)[:, 0, :] @ omega.T + chi  # R (xP - pe)
        along = (self.line_direction @ rotation_t) @ omega.T  # R u, then Omega
        b = cross_rows(through, along)
        normals = b / np.linalg.norm(b, axis=1)[:, None]
        return normals[:, None, :], through[:, 2:3]

    def image_clearance(self, normals):
        """Chord (px) of the image line inside the image (less ``image_margin`` at the
        border) minus ``min_chord_px``: ``>= 0`` while the line is visible."""
        chord = chord_length(
            normals[0], self.camera.width, self.camera.height, margin=self.image_margin
        )
        return chord - self.min_chord_px

    def image_clearance_batch(self, normals):
        """`image_clearance` of each row of ``normals`` (T, 1, 3): ``(T,)`` px."""
        return np.array([self.image_clearance(row) for row in np.asarray(normals, dtype=float)])
