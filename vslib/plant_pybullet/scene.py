"""The rendered scene of the pybullet plant: the arm loaded from its URDF, the feature
markers (coloured spheres for points, a bar of short pieces for a line), an optional
backdrop, and the eye-in-hand camera rendered by TinyRenderer with the OpenGL matrices
of a pinhole camera (`opengl_projection`, `opengl_view`; the image convention is in
`vslib.plant_pybullet`).
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np

from ..camera import Camera, invert_transform
from ..systems import LineServoSystem
from ..urdf import import_pybullet, load_torque_controlled, write_urdf

__all__ = [
    "PHYSICS_DT",
    "ROW_OFFSET",
    "COLUMN_OFFSET",
    "POINT_COLOURS",
    "LINE_COLOUR",
    "opengl_projection",
    "opengl_view",
    "Scene",
    "auto_backdrop",
    "project_overview",
]

#: Physics step of the plant (s): 1 kHz.
PHYSICS_DT = 1e-3
#: Offsets (px) of TinyRenderer's pixel grid against the pinhole model (see module doc).
ROW_OFFSET = 1.0
COLUMN_OFFSET = 0.0
#: Pixels added around each point marker's apparent radius by `Scene.marker_windows`: more
#: than the coarse search step of `vslib.vision.blob_centroid` and the pixel-grid offsets.
WINDOW_PAD_PX = 12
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
        pybullet = import_pybullet()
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
        self._row_offset, self._col_offset = float(row_offset), float(col_offset)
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
        self.point_bodies, self.marker_positions = [], []
        self.sphere_radius = float(sphere_radius)
        markers = np.asarray(points, dtype=float).reshape(-1, 3)
        for s, x in enumerate(markers):
            shape = p.createVisualShape(
                p.GEOM_SPHERE,
                radius=sphere_radius,
                rgbaColor=_RGBA[POINT_COLOURS[s % len(POINT_COLOURS)]],
                physicsClientId=cid,
            )
            self.marker_positions.append(x.copy())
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
        at the initial joints (`auto_backdrop`; it fills part of the view, and
        TinyRenderer's cost grows with the pixels that geometry covers).
        """
        if isinstance(backdrop, str) and backdrop == "auto":
            backdrop = auto_backdrop(system)
        if isinstance(system, LineServoSystem):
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
        self.marker_positions[index] = np.asarray(x, dtype=float).copy()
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

    def marker_windows(self, camera_pose=None, pad=WINDOW_PAD_PX):
        """Pixel windows ``(r0, r1, c0, c1)`` that hold the image of each point marker.

        Each marker's centre is projected with the rendering camera's own matrices; the
        half-width is the sphere's apparent radius ``f R / (z - R)`` (``f`` the larger focal
        length in pixels), times 1.5 for the elongation of an off-axis sphere, plus ``pad``
        pixels. Windows are clipped to the image (one outside it is dropped). None where
        a window cannot be trusted: a marker within twice its radius of the near plane,
        or a scene with line bars (another coloured object the windows would miss).
        """
        if self.line_bodies or not self.marker_positions:
            return None
        pose = self.camera_pose() if camera_pose is None else camera_pose
        width, height = self.camera.width, self.camera.height
        view = opengl_view(pose)
        focal = 0.5 * max(self.projection[0, 0] * width, self.projection[1, 1] * height)
        radius = self.sphere_radius
        windows = []
        for x in self.marker_positions:
            eye = view @ np.r_[x, 1.0]
            depth = -eye[2]  # OpenGL looks down -z
            if depth - radius <= self.near + radius:
                return None
            clip = self.projection @ eye
            u = (clip[0] / clip[3] + 1.0) * 0.5 * width
            v = (1.0 - clip[1] / clip[3]) * 0.5 * height
            half = 1.5 * focal * radius / (depth - radius) + pad
            r0, r1 = max(math.floor(v - half), 0), min(math.ceil(v + half) + 1, height)
            c0, c1 = max(math.floor(u - half), 0), min(math.ceil(u + half) + 1, width)
            if r0 < r1 and c0 < c1:
                windows.append((r0, r1, c0, c1))
        return windows

    def render_markers(self, camera_pose=None):
        """The camera image (H, W, 3) uint8 rendered only in the `marker_windows`, white
        elsewhere: what a point marker's detection sees, at a fraction of `render`'s cost.

        A window is rendered by the same camera with its principal point shifted, so its
        pixels are those of the whole image but for a rare pixel on a marker's edge, which
        the shifted projection's rounding rasterizes the other way (tested: the markers'
        colour masks equal the whole image's at random poses). Falls back to `render` where
        `marker_windows` is None.
        """
        pose = self.camera_pose() if camera_pose is None else camera_pose
        windows = self.marker_windows(pose)
        if windows is None:
            return self.render(pose)
        self._place_housing(pose)
        camera = self.camera
        image = np.full((camera.height, camera.width, 3), 255, dtype=np.uint8)
        view = opengl_view(pose).T.ravel().tolist()
        for r0, r1, c0, c1 in windows:
            window = Camera(
                camera.au,
                camera.av,
                camera.u0 - c0,
                camera.v0 - r0,
                camera.T_ec,
                width=c1 - c0,
                height=r1 - r0,
                skew=camera.skew,
            )
            projection = opengl_projection(
                window, self.near, self.far, self._row_offset, self._col_offset
            )
            _, _, rgba, _, _ = self._p.getCameraImage(
                c1 - c0,
                r1 - r0,
                viewMatrix=view,
                projectionMatrix=projection.T.ravel().tolist(),
                renderer=self._p.ER_TINY_RENDERER,
                shadow=0,
                flags=self._p.ER_NO_SEGMENTATION_MASK,
                physicsClientId=self.client,
            )
            pixels = np.asarray(rgba, dtype=np.uint8).reshape(r1 - r0, c1 - c0, 4)
            image[r0:r1, c0:c1] = pixels[..., :3]
        return image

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
    if isinstance(system, LineServoSystem):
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
