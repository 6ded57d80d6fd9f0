"""The arm in a physics engine with a rendered eye-in-hand camera (Sec. V, Fig. 1, Fig. 4).

The exact ODE plant of `vslib.simulate` proves the theory; this module puts the same
controller (38)/(46) where a real robot would put it:

* **the plant** is pybullet (Featherstone dynamics, semi-implicit Euler at a 1 kHz
  physics step) with the arm loaded from the URDF that `vslib.urdf.dh_to_urdf` writes from
  `PaperArm.link_inertial_parameters` (one source of truth for masses, lengths and
  inertias); pybullet's default velocity motors are disabled (``VELOCITY_CONTROL`` with
  force 0), joint and body damping are 0, and torques are applied with ``TORQUE_CONTROL``;
* **the controller** runs at the sampling period with a zero-order hold on the torque
  (held over the physics steps of one period); its gravity compensation ``G(q)`` is our
  model's (`PointController` uses ``arm._gravity``) evaluated at the *measured* joints;
* **the camera** is rendered with ``getCameraImage`` (TinyRenderer, CPU) at ``T_ec`` on
  the end-effector link, with an OpenGL projection built from ``au, av, u0, v0``, the
  image size and the near/far planes (`opengl_projection`); the features are measured
  from the pixels by `vslib.vision`: point markers by their blob centroids
  (`_PointMeasurement`), a line (a `LineServoSystem`, its line rendered as a thin bar) by
  a Hough transform with a least-squares refinement, turned into ``n`` by the sign rule
  of `vslib.lines` (`_LineMeasurement`). One loop runs both: only these measurement
  objects differ;
* **sensing** (`SensingOptions`, the ``sensing`` section of a configuration): encoder
  quantization, joint velocity by differencing, pixel noise, camera latency and torque
  limits.

A run returns a `PybulletResult`: the arrays of `vslib.simulate.SimulationResult`
(assembled by the same code, so the checks and figures work unchanged; ``y`` is the
*true* projection at the true joints, the quantity the paper's claim is about, and
``tau`` the torque actually applied) plus what the sensors gave: ``q_measured``,
``qd_measured``, ``y_measured`` (what the controller used), ``y_detected`` and
``y_true_capture`` (the raw detection and the true projection when each image was taken),
``render_ms`` and ``detect_ms``.

Stop statuses are those of `vslib.simulate.STOP_STATUSES` plus ``"feature_lost"``: the
vision refused a measurement (no blob, a blob cut by the image border, a sudden loss of
area; no line, a line that jumped away from the tracked one, an undecidable sign, a chord
in the image shorter than ``min_chord_px``). A lost feature always stops the run; it is
never replaced by a guess.

The image convention
--------------------
Pixel ``(u, v)`` = (column, row) has its centre at integer coordinates, row 0 at the top,
as in `vslib.camera`. OpenGL's normalized device coordinates map the window so that
``x_ndc = 2 (u + cu) / W - 1`` and ``y_ndc = 1 - 2 (v + cv) / H``; TinyRenderer puts pixel
centres at integer window coordinates and flips the rows, which gives ``cu = 0``,
``cv = 1`` (`NOTES.md`: "one row higher"). `opengl_projection` takes both offsets, and
``tests/test_plant_pybullet.py`` measures them against the pinhole model over the whole
image.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .camera import invert_transform
from .errors import DegenerateLineError
from .estimation import FrameSet
from .lyapunov import lyapunov_along
from .simulate import (
    STOP_STATUSES,
    SimulationResult,
    _assemble,
    _check_start,
    sampling_instant,
)
from .urdf import load_torque_controlled, write_urdf
from .vision import BlobTracker, FeatureLostError, LineTracker

__all__ = [
    "PHYSICS_DT",
    "ROW_OFFSET",
    "COLUMN_OFFSET",
    "PYBULLET_STOP_STATUSES",
    "POINT_COLOURS",
    "SensingOptions",
    "sensing_variants",
    "encoder_resolution",
    "torque_limits_from_power",
    "opengl_projection",
    "opengl_view",
    "Scene",
    "auto_backdrop",
    "project_overview",
    "PybulletResult",
    "simulate_pybullet",
]

#: Physics step of the plant (s): 1 kHz.
PHYSICS_DT = 1e-3
#: Offsets (px) of TinyRenderer's pixel grid against the pinhole model (see module doc).
ROW_OFFSET = 1.0
COLUMN_OFFSET = 0.0
#: Stop statuses of a pybullet run.
PYBULLET_STOP_STATUSES = (*STOP_STATUSES, "feature_lost")
#: Colours of the point markers, as the channels that are "on" (see `vslib.vision`).
POINT_COLOURS = ("r", "g", "rb", "rg", "gb")
#: Colour of the line bars.
LINE_COLOUR = "b"

_RGBA = {
    "r": (0.9, 0.05, 0.05, 1.0),
    "g": (0.05, 0.8, 0.05, 1.0),
    "b": (0.05, 0.1, 0.9, 1.0),
    "rb": (0.85, 0.05, 0.85, 1.0),
    "rg": (0.85, 0.85, 0.05, 1.0),
    "gb": (0.05, 0.8, 0.8, 1.0),
}


# -- sensing ----------------------------------------------------------------------------
def encoder_resolution(pulses_per_turn, gear_ratios):
    """Joint-angle resolution (rad) of motor encoders behind gearheads.

    One count is ``2 pi / (pulses_per_turn * N)`` at the joint, ``N`` = motor turns per
    joint turn. The paper's 2000 pulses/turn with ``480:49, 12:1, 384:49`` give
    ``3.21e-4, 2.62e-4, 4.01e-4`` rad (0.0184, 0.0150, 0.0230 deg). We count each pulse
    once (no x4 quadrature decoding: the paper does not say, and this is the coarser case).
    """
    ratios = np.asarray(gear_ratios, dtype=float)
    return 2.0 * math.pi / (float(pulses_per_turn) * ratios)


def torque_limits_from_power(motor_power_W, gear_ratios, no_load_speed_rpm):
    """Peak joint torques (N m) from the motors' powers, speed and gear ratios.

    A DC motor's torque falls linearly from the stall torque ``tau_s`` at rest to 0 at the
    no-load speed ``w0``; its largest mechanical power is ``tau_s w0 / 4`` (at half
    speed). Taking the rated power ``P`` as that largest power gives
    ``tau_s = 4 P / w0`` at the motor and ``4 P N / w0`` at the joint (gear efficiency 1).
    Assumed: ``w0`` = 8000 rpm by default (the paper gives only 20, 10, 10 W; small
    24 V DC motors of that size run at 5000-10000 rpm unloaded). With the paper's gear
    ratios this gives 0.94, 0.57 and 0.37 N m, against a static gravity torque of about
    0.29 N m at joint 2 in experiment A; continuous ratings are lower (about a third).
    """
    power = np.asarray(motor_power_W, dtype=float)
    ratios = np.asarray(gear_ratios, dtype=float)
    w0 = float(no_load_speed_rpm) * 2.0 * math.pi / 60.0
    return 4.0 * power * ratios / w0


@dataclass(frozen=True)
class SensingOptions:
    """What the controller sees, as in the ``sensing`` section of a configuration.

    Attributes
    ----------
    features : {"rendered", "model"}
        ``"rendered"``: image features measured from the rendered image (`vslib.vision`);
        ``"model"``: the pinhole projection at the true joints (ideal).
    encoder_resolution : ndarray or None
        Joint resolution (rad) of the encoders (`encoder_resolution`); None: exact angles.
        A reading is ``floor(q / res) res`` (an incremental count from ``q = 0``).
    velocity : {"difference", "true"}
        ``"difference"``: ``(q_k - q_{k-1}) / T`` of the measured angles at the sampling
        instants (zero at the first one), the paper's method; ``"true"``: pybullet's.
    velocity_filter_time_constant : float
        Time constant (s) of a first-order low-pass on the differenced velocity
        (``alpha = exp(-T / tc)``); 0: none.
    pixel_noise_std : float
        Standard deviation (px) of Gaussian noise added to each measured coordinate.
    camera_latency_frames : int
        The controller uses the image taken this many sampling periods ago. Stored frames
        pair an image with the joints read when it was taken (a time-stamped camera).
    torque_limits : ndarray or None
        Symmetric limits (N m) on the applied torque (`torque_limits_from_power`).
    """

    features: str = "rendered"
    encoder_resolution: np.ndarray | None = None
    velocity: str = "true"
    velocity_filter_time_constant: float = 0.0
    pixel_noise_std: float = 0.0
    camera_latency_frames: int = 0
    torque_limits: np.ndarray | None = None

    def __post_init__(self):
        if self.features not in ("rendered", "model"):
            raise ValueError(f"features must be 'rendered' or 'model', got {self.features!r}")
        if self.velocity not in ("difference", "true"):
            raise ValueError(f"velocity must be 'difference' or 'true', got {self.velocity!r}")
        if self.velocity_filter_time_constant < 0 or self.pixel_noise_std < 0:
            raise ValueError("filter time constant and pixel noise must be >= 0")
        if int(self.camera_latency_frames) != self.camera_latency_frames or (
            self.camera_latency_frames < 0
        ):
            raise ValueError("camera_latency_frames must be a non-negative integer")

    @classmethod
    def ideal(cls, features="model"):
        """Exact joint states, no noise, no latency, no limits (features as given)."""
        return cls(features=features)

    @classmethod
    def from_config(cls, sensing, **overrides):
        """Options from a validated ``sensing`` section (`vslib.config`), with overrides.

        ``overrides`` are attribute values of this class, e.g. ``camera_latency_frames=0``.
        """
        pairs = sensing["gear_ratios"]
        ratios = None if pairs is None else np.array([m / j for m, j in pairs], dtype=float)
        encoder = sensing["encoder"]
        limits = sensing["torque_limits"]
        velocity = sensing["velocity"]
        values = {
            "features": sensing["features"],
            "encoder_resolution": (
                encoder_resolution(encoder["pulses_per_turn"], ratios)
                if encoder["enabled"]
                else None
            ),
            "velocity": velocity["method"],
            "velocity_filter_time_constant": velocity["filter_time_constant"],
            "pixel_noise_std": sensing["pixel_noise_std"],
            "camera_latency_frames": sensing["camera_latency_frames"],
            "torque_limits": (
                torque_limits_from_power(
                    limits["motor_power_W"], ratios, limits["no_load_speed_rpm"]
                )
                if limits["enabled"]
                else None
            ),
        }
        values.update(overrides)
        return cls(**values)

    def replace(self, **changes):
        """A copy with some attributes changed."""
        return dataclasses.replace(self, **changes)


def sensing_variants(full, pixel_noise_std=0.5):
    """One option at a time: ideal sensing (rendered features), each option of ``full``
    alone, then all of ``full``. Returns ``{label: SensingOptions}``."""
    ideal = SensingOptions.ideal(features="rendered")
    return {
        "ideal joints, rendered image": ideal,
        "encoder quantization": ideal.replace(encoder_resolution=full.encoder_resolution),
        "differenced velocity": ideal.replace(
            velocity="difference",
            velocity_filter_time_constant=full.velocity_filter_time_constant,
        ),
        f"pixel noise {pixel_noise_std:g} px": ideal.replace(pixel_noise_std=pixel_noise_std),
        "one frame latency": ideal.replace(camera_latency_frames=1),
        "torque limits": ideal.replace(torque_limits=full.torque_limits),
        "all of the config": full,
    }


# -- camera matrices --------------------------------------------------------------------
def opengl_projection(camera, near=0.01, far=5.0, row_offset=ROW_OFFSET, col_offset=COLUMN_OFFSET):
    """OpenGL projection matrix (4, 4) of a pinhole camera (see the module docstring).

    ``[[2au/W, 0, 1 - 2(u0+cu)/W, 0], [0, 2av/H, 2(v0+cv)/H - 1, 0],
    [0, 0, -(f+n)/(f-n), -2fn/(f-n)], [0, 0, -1, 0]]``; the camera has no skew here (a
    skew would enter as ``-2 skew / W`` in row 0, column 1). pybullet wants it
    column-major: ``P.T.ravel()``.
    """
    width, height = camera.width, camera.height
    cu, cv = camera.u0 + col_offset, camera.v0 + row_offset
    return np.array(
        [
            [2.0 * camera.au / width, -2.0 * camera.skew / width, 1.0 - 2.0 * cu / width, 0.0],
            [0.0, 2.0 * camera.av / height, 2.0 * cv / height - 1.0, 0.0],
            [0.0, 0.0, -(far + near) / (far - near), -2.0 * far * near / (far - near)],
            [0.0, 0.0, -1.0, 0.0],
        ]
    )


#: Our camera frame (x right, y down, z forward) to OpenGL's (x right, y up, z backward).
_GL_FROM_CAMERA = np.diag([1.0, -1.0, -1.0, 1.0])


def opengl_view(T_wc):
    """OpenGL view matrix (4, 4) of a camera at pose ``T_wc`` (camera frame in the world)."""
    return _GL_FROM_CAMERA @ invert_transform(np.asarray(T_wc, dtype=float))


def _quaternion_from_matrix(rotation):
    """``(x, y, z, w)`` unit quaternion of a rotation matrix (pybullet's order)."""
    m = rotation
    trace = m[0, 0] + m[1, 1] + m[2, 2]
    if trace > 0:
        s = 2.0 * math.sqrt(trace + 1.0)
        w, x = 0.25 * s, (m[2, 1] - m[1, 2]) / s
        y, z = (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        w, x = (m[2, 1] - m[1, 2]) / s, 0.25 * s
        y, z = (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        w, x = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s
        y, z = 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        w, x = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s
        y, z = (m[1, 2] + m[2, 1]) / s, 0.25 * s
    return [x, y, z, w]


def _rotation_towards(direction):
    """A rotation whose z axis is ``direction`` (for cylinders and plates)."""
    z = np.asarray(direction, dtype=float)
    z = z / np.linalg.norm(z)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


# -- the scene --------------------------------------------------------------------------
class Scene:
    """A pybullet world: the arm, its camera, the point markers, line bars and a backdrop.

    Parameters
    ----------
    arm : PaperArm
        The arm; its URDF comes from ``arm.link_inertial_parameters()``.
    camera : Camera
        The true camera, mounted at ``camera.T_ec`` on the end-effector link.
    points : array_like, shape (S, 3), optional
        Base-frame positions of the point features: spheres of radius `sphere_radius`,
        coloured ``POINT_COLOURS[s]``.
    lines : sequence of (point, direction), optional
        3-D lines: bars of `bar_length` and `bar_radius` along ``direction`` centred at
        ``point``, coloured blue.
    backdrop : dict, optional
        ``{"centre", "normal", "size"}`` of a plain grey square plate; None: no plate.
    physics_dt : float, optional
        Physics step (s).
    sphere_radius, bar_radius, bar_length : float, optional
        Marker sizes (m).
    bar_piece : float, optional
        Length (m) of the pieces a bar is built from (one body each, see `_build`): 1 cm
        rendered fastest (14 ms at 640 x 480 for the bar of experiment C, against 17 ms
        with 2 cm and 23 ms with 4 cm pieces).
    near, far : float, optional
        Clipping planes of the rendered camera (m).
    row_offset, col_offset : float, optional
        Pixel-grid offsets of `opengl_projection` (TinyRenderer's: 1 and 0, measured by
        ``tests/test_plant_pybullet.py``).

    Notes
    -----
    The camera's body (a small dark box, for the overview render) is kept behind the
    optical centre, so the eye-in-hand camera never sees it. The URDF is written to a
    temporary folder that is deleted once pybullet has read it.
    """

    def __init__(
        self,
        arm,
        camera,
        points=(),
        lines=(),
        backdrop=None,
        physics_dt=PHYSICS_DT,
        sphere_radius=0.0025,
        bar_radius=0.001,
        bar_length=0.4,
        bar_piece=0.01,
        near=0.01,
        far=5.0,
        row_offset=ROW_OFFSET,
        col_offset=COLUMN_OFFSET,
    ):
        import pybullet

        self._p = pybullet
        self.arm = arm
        self.camera = camera
        self.n = arm.n
        self.physics_dt = float(physics_dt)
        self.near, self.far = float(near), float(far)
        self.client = pybullet.connect(pybullet.DIRECT)
        try:
            self._build(points, lines, backdrop, sphere_radius, bar_radius, bar_length, bar_piece)
        except Exception:
            self.close()
            raise
        self.projection = opengl_projection(camera, self.near, self.far, row_offset, col_offset)
        self._projection_list = self.projection.T.ravel().tolist()

    # -- construction ------------------------------------------------------------------
    def _build(self, points, lines, backdrop, sphere_radius, bar_radius, bar_length, bar_piece):
        p, cid = self._p, self.client
        p.setGravity(0.0, 0.0, -self.arm.g, physicsClientId=cid)
        p.setTimeStep(self.physics_dt, physicsClientId=cid)
        p.setPhysicsEngineParameter(numSubSteps=0, physicsClientId=cid)
        arm = self.arm
        with tempfile.TemporaryDirectory() as folder:
            path = write_urdf(
                Path(folder) / f"{arm.name}.urdf",
                arm.name,
                arm.d,
                arm.a,
                arm.alpha,
                arm.link_inertial_parameters(),
            )
            self.body = load_torque_controlled(p, path, cid)
        self.joints = list(range(self.n))
        self.ee_link = self.n  # the fixed "ee" link: DH frame n
        self.point_bodies = []
        markers = np.asarray(points, dtype=float).reshape(-1, 3)
        for s, x in enumerate(markers):
            shape = p.createVisualShape(
                p.GEOM_SPHERE,
                radius=sphere_radius,
                rgbaColor=_RGBA[POINT_COLOURS[s % len(POINT_COLOURS)]],
                physicsClientId=cid,
            )
            self.point_bodies.append(
                p.createMultiBody(
                    baseMass=0.0,
                    baseVisualShapeIndex=shape,
                    basePosition=x.tolist(),
                    physicsClientId=cid,
                )
            )
        self.line_bodies = []
        # TinyRenderer scans each triangle's screen bounding box: one long bar across the
        # view costs ~50 ms a frame, the same bar as short pieces a few ms (one body per
        # piece: createVisualShapeArray crashes pybullet 3.2.7 beyond about 16 shapes);
        # shorter pieces shrink the scanned boxes of an oblique bar, more bodies cost a
        # little per body: 1 cm was the fastest of 4, 2, 1 and 0.67 cm
        pieces = max(1, math.ceil(bar_length / float(bar_piece)))
        piece = bar_length / pieces
        shape = p.createVisualShape(
            p.GEOM_CYLINDER,
            radius=bar_radius,
            length=piece,
            rgbaColor=_RGBA[LINE_COLOUR],
            physicsClientId=cid,
        )
        for point, direction in lines:
            rotation = _rotation_towards(direction)
            orientation = _quaternion_from_matrix(rotation)
            bodies = []
            for j in range(pieces):
                centre = (
                    np.asarray(point, float)
                    + ((j + 0.5) * piece - 0.5 * bar_length) * (rotation[:, 2])
                )
                bodies.append(
                    p.createMultiBody(
                        baseMass=0.0,
                        baseVisualShapeIndex=shape,
                        basePosition=centre.tolist(),
                        baseOrientation=orientation,
                        physicsClientId=cid,
                    )
                )
            self.line_bodies.append(bodies)
        self.backdrop_body = None
        if backdrop is not None:
            half = 0.5 * float(backdrop["size"])
            shape = p.createVisualShape(
                p.GEOM_BOX,
                halfExtents=[half, half, 0.001],
                rgbaColor=[0.75, 0.75, 0.75, 1.0],
                physicsClientId=cid,
            )
            self.backdrop_body = p.createMultiBody(
                baseMass=0.0,
                baseVisualShapeIndex=shape,
                basePosition=np.asarray(backdrop["centre"], dtype=float).tolist(),
                baseOrientation=_quaternion_from_matrix(_rotation_towards(backdrop["normal"])),
                physicsClientId=cid,
            )
        # the camera's housing, behind the optical centre (invisible to the camera itself)
        self._housing_offset = np.eye(4)
        self._housing_offset[2, 3] = -0.014
        shape = p.createVisualShape(
            p.GEOM_BOX,
            halfExtents=[0.009, 0.007, 0.011],
            rgbaColor=[0.1, 0.1, 0.1, 1.0],
            physicsClientId=cid,
        )
        self.housing_body = p.createMultiBody(
            baseMass=0.0, baseVisualShapeIndex=shape, physicsClientId=cid
        )

    @classmethod
    def for_system(cls, system, lines=(), backdrop="auto", **options):
        """The scene of a `PointServoSystem` (its points) or a `LineServoSystem` (its line
        as a bar): the system's arm and camera.

        ``backdrop="auto"`` puts a small plate 15 cm behind the features, facing the camera
        at the initial joints (`auto_backdrop`; it fills part of the view: rendering cost
        grows with the pixels geometry covers, see `NOTES.md`).
        """
        if isinstance(backdrop, str) and backdrop == "auto":
            backdrop = auto_backdrop(system)
        if _is_line_system(system):
            lines = [(system.line_point, system.line_direction), *lines]
            points = ()
        else:
            points = system.points
        return cls(system.arm, system.camera, points, lines, backdrop, **options)

    # -- lifetime ------------------------------------------------------------------------
    def close(self):
        """Disconnect from pybullet (idempotent)."""
        if getattr(self, "client", None) is not None:
            try:
                self._p.disconnect(physicsClientId=self.client)
            finally:
                self.client = None

    def __enter__(self):
        return self

    def __exit__(self, *_exc):
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:  # interpreter shutdown: pybullet may be gone already
            pass

    def set_marker_position(self, index, x):
        """Move point marker ``index`` to the base-frame position ``x`` (tests, occlusions)."""
        self._p.resetBasePositionAndOrientation(
            self.point_bodies[index],
            np.asarray(x, dtype=float).tolist(),
            [0.0, 0.0, 0.0, 1.0],
            physicsClientId=self.client,
        )

    # -- state and dynamics ---------------------------------------------------------------
    def reset(self, q, qd=None):
        """Set the joint angles and velocities (and move the camera housing along)."""
        qd = np.zeros(self.n) if qd is None else qd
        for j in self.joints:
            self._p.resetJointState(
                self.body, j, float(q[j]), float(qd[j]), physicsClientId=self.client
            )
        self._place_housing()

    def joint_state(self):
        """``(q, qd)`` from pybullet."""
        states = self._p.getJointStates(self.body, self.joints, physicsClientId=self.client)
        return (
            np.array([s[0] for s in states], dtype=float),
            np.array([s[1] for s in states], dtype=float),
        )

    def step(self, tau, steps=1):
        """Hold torque ``tau`` for ``steps`` physics steps (zero-order hold)."""
        p, cid = self._p, self.client
        forces = [float(v) for v in tau]
        for _ in range(steps):
            # set before every step: the applied torque must not depend on what pybullet
            # keeps between steps
            p.setJointMotorControlArray(
                self.body, self.joints, p.TORQUE_CONTROL, forces=forces, physicsClientId=cid
            )
            p.stepSimulation(physicsClientId=cid)

    def mass_matrix(self, q):
        """pybullet's joint-space inertia matrix ``H(q)``."""
        return np.array(
            self._p.calculateMassMatrix(
                self.body, [float(v) for v in q], physicsClientId=self.client
            )
        )

    def inverse_dynamics(self, q, qd, qdd):
        """pybullet's ``tau = H qdd + C qd + G`` (gravity included)."""
        return np.array(
            self._p.calculateInverseDynamics(
                self.body,
                [float(v) for v in q],
                [float(v) for v in qd],
                [float(v) for v in qdd],
                physicsClientId=self.client,
            )
        )

    def ee_pose(self):
        """End-effector pose (4, 4) from pybullet's kinematics at the current state."""
        state = self._p.getLinkState(
            self.body, self.ee_link, computeForwardKinematics=True, physicsClientId=self.client
        )
        pose = np.eye(4)
        pose[:3, :3] = np.reshape(self._p.getMatrixFromQuaternion(state[5]), (3, 3))
        pose[:3, 3] = state[4]
        return pose

    def camera_pose(self):
        """Camera pose ``Te T_ec`` (4, 4) in the base frame."""
        return self.ee_pose() @ self.camera.T_ec

    def _place_housing(self, camera_pose=None):
        pose = (self.camera_pose() if camera_pose is None else camera_pose) @ self._housing_offset
        self._p.resetBasePositionAndOrientation(
            self.housing_body,
            pose[:3, 3].tolist(),
            _quaternion_from_matrix(pose[:3, :3]),
            physicsClientId=self.client,
        )

    # -- rendering -----------------------------------------------------------------------
    def render(self, camera_pose=None):
        """The eye-in-hand camera's RGB image (H, W, 3) uint8 at the current state."""
        pose = self.camera_pose() if camera_pose is None else camera_pose
        self._place_housing(pose)
        _, _, rgba, _, _ = self._p.getCameraImage(
            self.camera.width,
            self.camera.height,
            viewMatrix=opengl_view(pose).T.ravel().tolist(),
            projectionMatrix=self._projection_list,
            renderer=self._p.ER_TINY_RENDERER,
            shadow=0,
            flags=self._p.ER_NO_SEGMENTATION_MASK,
            physicsClientId=self.client,
        )
        shape = (self.camera.height, self.camera.width, 4)
        return np.asarray(rgba, dtype=np.uint8).reshape(shape)[..., :3]

    def render_overview(self, eye, target, width=800, height=600, fov_deg=40.0, up=(0, 0, 1)):
        """An outside view of the whole setup (arm, camera, features), RGB (H, W, 3).

        Also returns the (4, 4) view and projection matrices, so that known 3-D points can
        be marked on the picture (`project_overview`).
        """
        p = self._p
        view = np.array(p.computeViewMatrix(list(eye), list(target), list(up))).reshape(4, 4).T
        projection = (
            np.array(p.computeProjectionMatrixFOV(fov_deg, width / height, 0.01, 10.0))
            .reshape(4, 4)
            .T
        )
        self._place_housing()
        _, _, rgba, _, _ = p.getCameraImage(
            width,
            height,
            viewMatrix=view.T.ravel().tolist(),
            projectionMatrix=projection.T.ravel().tolist(),
            renderer=p.ER_TINY_RENDERER,
            lightDirection=[-0.5, -1.0, 1.5],
            shadow=1,
            flags=p.ER_NO_SEGMENTATION_MASK,
            physicsClientId=self.client,
        )
        image = np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[..., :3]
        return image, view, projection


def project_overview(points, view, projection, width, height):
    """Pixel coordinates of base-frame ``points`` (m, 3) in a `Scene.render_overview` image."""
    points = np.atleast_2d(np.asarray(points, dtype=float))
    clip = (projection @ view @ np.c_[points, np.ones(len(points))].T).T
    ndc = clip[:, :3] / clip[:, 3:4]
    return np.c_[(ndc[:, 0] + 1.0) * 0.5 * width, (1.0 - ndc[:, 1]) * 0.5 * height]


def auto_backdrop(system, distance=0.15, size=None):
    """A plate ``distance`` behind the features, facing the camera at ``q0``.

    Points: behind their centroid, 6 cm wide. A line: behind the point of the line
    closest to the camera's optical axis, 2 cm wide (the camera of experiment C sees the
    line at about 0.2 m: a 6 cm plate 15 cm behind would fill a third of the image; a 3 cm
    one cost 2.4 ms more per frame than none, a 2 cm one 0.4 ms).
    """
    te = system.arm.fkine(system.q0)
    camera_pose = te @ system.camera.T_ec
    camera_centre = camera_pose[:3, 3]
    if _is_line_system(system):
        axis = camera_pose[:3, 2]
        direction = system.line_direction / np.linalg.norm(system.line_direction)
        # closest points of the optical axis c + s axis and the line p + t direction
        matrix = np.column_stack([axis, -direction])
        _, t = np.linalg.lstsq(matrix, system.line_point - camera_centre, rcond=None)[0]
        centroid = system.line_point + t * direction
        size = 0.02 if size is None else size
    else:
        centroid = np.mean(np.atleast_2d(system.points), axis=0)
        size = 0.06 if size is None else size
    ray = centroid - camera_centre
    ray /= np.linalg.norm(ray)
    return {"centre": centroid + distance * ray, "normal": -ray, "size": size}


def _is_line_system(system):
    return hasattr(system, "line_point")


# -- the closed loop --------------------------------------------------------------------
@dataclass
class PybulletResult(SimulationResult):
    """A `SimulationResult` plus the sensor readings of a pybullet run (see module doc)."""

    q_measured: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    qd_measured: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    y_measured: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    y_detected: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    y_true_capture: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    render_ms: np.ndarray = field(default_factory=lambda: np.zeros(0))
    detect_ms: np.ndarray = field(default_factory=lambda: np.zeros(0))

    ARRAYS = (
        *SimulationResult.ARRAYS,
        "q_measured",
        "qd_measured",
        "y_measured",
        "y_detected",
        "y_true_capture",
        "render_ms",
        "detect_ms",
    )

    @property
    def centroid_error(self):
        """``|y_detected - y_true_capture|`` of each point at each image (px), ``(T, S)``
        (empty for a line run: see `line_detection_error`)."""
        if self.y_detected.size == 0 or self.info.get("feature") == "line":
            return np.zeros((0, 0))
        error = (self.y_detected - self.y_true_capture).reshape(len(self.y_detected), -1, 2)
        return np.linalg.norm(error, axis=2)

    def line_detection_error(self):
        """Errors of the detected image line against the true projection when each image
        was taken (a line run with rendered features), a dict of arrays ``(T,)``:

        * ``"normal"``: ``|n_detected - n_true|`` (both oriented by the sign rule, so a
          wrong sign would show as ~2);
        * ``"angle_deg"``: angle between the two image lines (deg, signed);
        * ``"offset_px"``: difference of their signed distances from the image centre;
        * ``"max_px"``: the largest distance of the true line's chord end points in the
          image from the detected line (the line's error in pixels over the image).

        Empty arrays for a point run or a run with model features.
        """
        from .lines import line_errors

        keys = ("normal", "angle_deg", "offset_px", "max_px")
        if self.y_detected.size == 0 or self.info.get("feature") != "line":
            return {key: np.zeros(0) for key in keys}
        width, height = self.info["image_size"]
        rows = [
            line_errors(detected[None], truth, width, height)
            for detected, truth in zip(self.y_detected, self.y_true_capture, strict=True)
        ]
        return {key: np.array([float(row[key][0]) for row in rows]) for key in keys}

    @property
    def realtime_factor(self):
        """Simulated time over wall time."""
        return float(self.t[-1] / self.wall_time_s) if self.wall_time_s > 0 else math.inf


class _Sensors:
    """Encoders, velocity estimate, camera latency and pixel noise of one run."""

    def __init__(self, options, period, q0, rng):
        self.options = options
        self.period = period
        self.rng = rng
        self.q_previous = None
        self.qd_filtered = None
        self.alpha = (
            math.exp(-period / options.velocity_filter_time_constant)
            if options.velocity_filter_time_constant > 0
            else 0.0
        )
        self.queue = collections.deque(maxlen=options.camera_latency_frames + 1)

    def joints(self, q, qd):
        resolution = self.options.encoder_resolution
        q_measured = q.copy() if resolution is None else np.floor(q / resolution) * resolution
        if self.options.velocity == "true":
            qd_measured = qd.copy()
        else:
            previous = q_measured if self.q_previous is None else self.q_previous
            raw = (q_measured - previous) / self.period
            if self.qd_filtered is None:
                self.qd_filtered = raw
            self.qd_filtered = self.alpha * self.qd_filtered + (1.0 - self.alpha) * raw
            qd_measured = self.qd_filtered.copy()
        self.q_previous = q_measured
        return q_measured, qd_measured

    def image(self, q_measured, image, perturb=None):
        """Push the image taken now; return ``(image_used, q_at_its_capture)``.

        Pixel noise: ``perturb(image, rng, std)`` when given (a line's noise is on its
        image position, `_LineMeasurement.perturb`), else Gaussian noise on each coordinate.
        """
        if self.options.pixel_noise_std > 0:
            if perturb is None:
                image = image + self.rng.normal(0.0, self.options.pixel_noise_std, image.shape)
            else:
                image = perturb(image, self.rng, self.options.pixel_noise_std)
        self.queue.append((image, q_measured))
        return self.queue[0]


class _PointMeasurement:
    """Point features from the image: one `BlobTracker` per marker (colour ``s``)."""

    kind = "point"
    behind = "a point is behind the camera"
    left = "a point left the image"

    def __init__(self, system, tracker_options):
        self.trackers = [
            BlobTracker(POINT_COLOURS[s % len(POINT_COLOURS)], **tracker_options)
            for s in range(system.points.shape[0])
        ]

    def detect(self, rgb):
        """``(S, 2)`` centroids (px); raises `FeatureLostError`."""
        return np.array([tracker.measure(rgb) for tracker in self.trackers])

    perturb = None  # Gaussian noise on each coordinate (`_Sensors.image`)


class _LineMeasurement:
    """A line feature from the image: `LineTracker` (Hough + refinement), then ``n`` with
    the sign rule of `vslib.lines`.

    ``n = l / |l|`` for the detected homogeneous line ``l = (a, b, c)`` (pixels), the
    uncalibrated normal of (16). Its sign: at the first image it agrees with the model,
    ``n . b_hat(q0, theta_hat0) > 0`` (rule 1); after that with the previous measured
    normal, ``n_k . n_{k-1} > 0`` (rule 2); ``nd`` is the controller's, which carries the
    convention at the goal (rule 3, `vslib.experiments.build_line_system`). A sign that
    cannot be decided (``n`` nearly orthogonal to its reference) or a line whose chord in
    the image is shorter than ``system.min_chord_px`` is a lost feature.
    """

    kind = "line"
    behind = "the line's reference point is behind the camera"
    left = "the line left the image"

    def __init__(self, system, tracker_options):
        self.tracker = LineTracker(LINE_COLOUR, **tracker_options)
        self.reference = system.feature.b(system.q0, system.theta_hat0)
        self.width, self.height = system.camera.width, system.camera.height
        self.min_chord_px = float(system.min_chord_px)
        self.margin = float(system.image_margin)

    def detect(self, rgb):
        """``(1, 3)`` oriented unit normal; raises `FeatureLostError`."""
        return self.orient(self.tracker.measure(rgb))[None, :]

    def orient(self, line):
        """The unit normal of the image line ``line`` (up to sign), oriented by the rule."""
        from .lines import chord_length, orient_normal

        normal = np.asarray(line, dtype=float) / np.linalg.norm(line)
        try:
            normal = orient_normal(normal, self.reference)
        except DegenerateLineError as error:
            raise FeatureLostError(
                f"the sign of the measured line is undecidable: {error}"
            ) from None
        chord = chord_length(normal, self.width, self.height, margin=self.margin)
        if chord < self.min_chord_px:
            raise FeatureLostError(
                f"the detected line crosses only {chord:.0f} px of the image "
                f"(< min_chord_px = {self.min_chord_px:g})"
            )
        self.reference = normal
        return normal

    def perturb(self, normals, rng, std):
        """Pixel noise on a line: each end of its chord in the image moves by ``N(0, std)``
        px across the line; the noisy line joins the two moved ends (same orientation)."""
        from .lines import image_line_segment

        normal = normals[0]
        segment = image_line_segment(normal, self.width, self.height)
        if segment is None:
            return normals
        across = normal[:2] / math.hypot(normal[0], normal[1])
        ends = segment + rng.normal(0.0, std, 2)[:, None] * across[None, :]
        line = np.cross(np.r_[ends[0], 1.0], np.r_[ends[1], 1.0])
        line /= np.linalg.norm(line)
        return (line if line @ normal > 0 else -line)[None, :]


def _measurement_for(system, tracker_options):
    if _is_line_system(system):
        return _LineMeasurement(system, tracker_options)
    return _PointMeasurement(system, tracker_options)


def simulate_pybullet(
    system,
    duration=3.0,
    sensing=None,
    scene=None,
    seed=0,
    tracker_options=None,
):
    """Run the closed loop with the pybullet plant and return a `PybulletResult`.

    Parameters
    ----------
    system : PointServoSystem or LineServoSystem
        The same object `vslib.simulate.simulate` takes (rescale its gains with
        ``system.with_gains(cfg["sampled"]["gain_scale"])``: the literal gains are unstable
        under a hold for this light arm, see `vslib.checks.damping_loop_poles`). A line
        system's line is rendered as a bar and measured by `vslib.vision.LineTracker`
        with the sign rule of `vslib.lines` (`_LineMeasurement`).
    duration : float
        Simulated time (s); the run has ``floor(duration / T)`` control periods.
    sensing : SensingOptions, optional
        Default `SensingOptions.ideal` with rendered features.
    scene : Scene, optional
        Default ``Scene.for_system(system)``, closed at the end (a given scene is reset
        to ``system.q0`` and left open).
    seed : int, optional
        Seed of the pixel noise.
    tracker_options : dict, optional
        Keyword arguments of `vslib.vision.BlobTracker` (points) or
        `vslib.vision.LineTracker` (a line): thresholds of the detection.

    Returns
    -------
    PybulletResult
        ``mode`` is ``"pybullet"``.
    """
    if not duration > 0:
        raise ValueError(f"duration must be positive, got {duration}")
    sensing = SensingOptions.ideal(features="rendered") if sensing is None else sensing
    own_scene = scene is None
    if own_scene:
        scene = Scene.for_system(system)
    try:
        return _run(system, duration, sensing, scene, seed, tracker_options or {})
    finally:
        if own_scene:
            scene.close()


def _run(system, duration, sensing, scene, seed, tracker_options):
    _check_start(system)
    ctrl, policy = system.controller, system.policy
    period = system.sampling_period
    physics_steps = round(period / scene.physics_dt)
    if abs(physics_steps * scene.physics_dt - period) > 1e-9 or physics_steps < 1:
        raise ValueError(
            f"sampling period {period} s is not a multiple of the physics step {scene.physics_dt} s"
        )
    steps = int(math.floor(duration / period + 1e-9))
    frames = FrameSet(system.feature, ctrl.K3, policy.k)
    measurement = _measurement_for(system, tracker_options)
    sensors = _Sensors(sensing, period, system.q0, np.random.default_rng(seed))
    scene.reset(system.q0, system.qd0)
    theta_hat = system.theta_hat0.copy()
    log = collections.defaultdict(list)
    times, states = [], []
    status, message = "completed", f"reached t = {steps * period:g} s"
    limits = sensing.torque_limits
    saturated = 0  # samples at which a torque limit cut the controller's torque
    start = time.perf_counter()
    for k in range(steps + 1):
        t = k * period
        q, qd = scene.joint_state()
        state = np.concatenate([q, qd, theta_hat])
        if not np.all(np.isfinite(state)):
            status, message = "non_finite", f"non-finite state at t = {t:.4g} s"
            break
        true_image, true_depth = system.measure(q)
        stop = None
        if sensing.features == "model":
            if np.any(true_depth <= 0):
                stop = ("behind_camera", measurement.behind)
            elif system.image_clearance(true_image) < 0:
                stop = ("left_image", measurement.left)
            captured = true_image
        else:
            tick = time.perf_counter()
            rgb = scene.render()
            tock = time.perf_counter()
            try:
                captured = measurement.detect(rgb)
            except FeatureLostError as error:
                stop = ("feature_lost", str(error))
            log["render_ms"].append(1e3 * (tock - tick))
            log["detect_ms"].append(1e3 * (time.perf_counter() - tock))
        times.append(t)
        states.append(state)
        if stop is not None:
            status, message = stop[0], f"{stop[1]} at t = {t:.4g} s"
            break
        q_measured, qd_measured = sensors.joints(q, qd)
        used, q_capture = sensors.image(q_measured, captured, measurement.perturb)
        log["q_measured"].append(q_measured)
        log["qd_measured"].append(qd_measured)
        log["y_measured"].append(used.ravel())
        if sensing.features == "rendered":
            log["y_detected"].append(captured.ravel())
            log["y_true_capture"].append(true_image.ravel())
        if k == steps:
            break
        tau, theta_hat_dot, stop = sampling_instant(
            ctrl, policy, frames, t, q_capture, q_measured, qd_measured, used, theta_hat
        )
        if stop is not None:
            status, message = stop
            break
        if limits is not None:
            # a physical actuator limit, not a hidden divergence: counted and reported
            saturated += int(np.any(np.abs(tau) > limits))
            tau = np.clip(tau, -limits, limits)
        log["tau"].append(tau)
        scene.step(tau, physics_steps)
        theta_hat = theta_hat + period * theta_hat_dot
    wall = time.perf_counter() - start
    base = _assemble(
        system, frames, np.array(times), np.array(states), status, message, "pybullet", wall
    )
    result = PybulletResult(**{f.name: getattr(base, f.name) for f in dataclasses.fields(base)})
    n, size = system.arm.n, system.feature.n_errors
    result.q_measured = np.array(log["q_measured"]).reshape(-1, n)
    result.qd_measured = np.array(log["qd_measured"]).reshape(-1, n)
    result.y_measured = np.array(log["y_measured"]).reshape(-1, size)
    result.y_detected = np.array(log["y_detected"]).reshape(-1, size)
    result.y_true_capture = np.array(log["y_true_capture"]).reshape(-1, size)
    result.render_ms = np.array(log["render_ms"])
    result.detect_ms = np.array(log["detect_ms"])
    applied = np.array(log["tau"]).reshape(-1, n)
    if applied.shape[0]:
        # the torque actually applied (sensing, limits), not the one of the true state
        result.tau[: applied.shape[0]] = applied
        result.V, result.Vdot, result.Vdot_predicted = lyapunov_along(system, result)
    result.info.update(
        {
            "plant": "pybullet",
            "physics_dt": scene.physics_dt,
            "sensing": _sensing_record(sensing),
            "realtime_factor": result.realtime_factor,
            "feature": measurement.kind,
            "image_size": [system.camera.width, system.camera.height],
            "torque_saturated_samples": saturated,
        }
    )
    return result


def _sensing_record(sensing):
    record = dataclasses.asdict(sensing)
    for key, value in record.items():
        if isinstance(value, np.ndarray):
            record[key] = value.tolist()
    return record
