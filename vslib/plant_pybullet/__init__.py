"""The arm in a physics engine with a rendered eye-in-hand camera (Sec. V, Fig. 1, Fig. 4).

Split by concern: `vslib.plant_pybullet.sensing` (sensing models),
`vslib.plant_pybullet.scene` (the rendered scene) and `vslib.plant_pybullet.plant` (the
plant behind the sampled loop of `vslib.simulate`, and `simulate_pybullet`).

The exact ODE plant of `vslib.simulate` is the model the theory assumes; this module puts the same
controller (38)/(46) where a real robot would put it:

* **the plant** is pybullet (Featherstone dynamics, semi-implicit Euler at a 1 kHz
  physics step) with the arm loaded from the URDF that `vslib.urdf.dh_to_urdf` writes from
  `PaperArm.link_inertial_parameters` (one source of truth for masses, lengths and
  inertias); pybullet's default velocity motors are disabled (``VELOCITY_CONTROL`` with
  force 0), joint and body damping are 0, and torques are applied with ``TORQUE_CONTROL``;
* **the controller** runs at the sampling period with a zero-order hold on the torque
  (held over the physics steps of one period); its gravity compensation ``G(q)`` is our
  model's (the controller's ``G(q)`` of the arm model) evaluated at the *measured* joints;
* **the camera** is rendered with ``getCameraImage`` (TinyRenderer, CPU) at ``T_ec`` on
  the end-effector link, with an OpenGL projection built from ``au, av, u0, v0``, the
  image size and the near/far planes (`opengl_projection`); the features are measured
  from the pixels by `vslib.vision`: point markers by their blob centroids
  (`PointMeasurement`), a line (a `LineServoSystem`, its line rendered as a thin bar) by
  a Hough transform with a least-squares refinement, turned into ``n`` by the sign rule
  of `vslib.lines` (`LineMeasurement`). One loop runs both: only these measurement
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

Stop statuses are those of `vslib.simulate.STOP_STATUSES`; ``"feature_lost"`` is this
plant's own: the vision refused a measurement (no blob, a blob cut by the image border, a
sudden loss of area; no line, a line that jumped away from the tracked one, an undecidable
sign, a chord in the image shorter than ``min_chord_px``). A lost feature always stops the
run; it is never replaced by a guess.

The image convention
--------------------
Pixel ``(u, v)`` = (column, row) has its centre at integer coordinates, row 0 at the top,
as in `vslib.camera`. OpenGL's normalized device coordinates map the window so that
``x_ndc = 2 (u + cu) / W - 1`` and ``y_ndc = 1 - 2 (v + cv) / H``; TinyRenderer puts pixel
centres at integer window coordinates and flips the rows, which gives ``cu = 0``,
``cv = 1``: without ``cv`` its image comes out one row higher than the pinhole model
predicts. `opengl_projection` takes both offsets, and ``tests/test_plant_pybullet.py``
measures them against the pinhole model over the whole image.
"""

from .plant import (
    LineMeasurement,
    PointMeasurement,
    PybulletPlant,
    PybulletResult,
    measurement_for,
    run_sensing_variants,
    simulate_pybullet,
)
from .scene import (
    COLUMN_OFFSET,
    LINE_COLOUR,
    PHYSICS_DT,
    POINT_COLOURS,
    ROW_OFFSET,
    Scene,
    auto_backdrop,
    opengl_projection,
    opengl_view,
    project_overview,
)
from .sensing import (
    SENSING_FEATURES,
    VELOCITY_METHODS,
    SensingOptions,
    Sensors,
    encoder_resolution,
    sensing_record,
    sensing_variants,
    torque_limits_from_power,
)

__all__ = [
    "PHYSICS_DT",
    "ROW_OFFSET",
    "COLUMN_OFFSET",
    "POINT_COLOURS",
    "LINE_COLOUR",
    "SENSING_FEATURES",
    "VELOCITY_METHODS",
    "SensingOptions",
    "Sensors",
    "sensing_variants",
    "sensing_record",
    "encoder_resolution",
    "torque_limits_from_power",
    "opengl_projection",
    "opengl_view",
    "Scene",
    "auto_backdrop",
    "project_overview",
    "PybulletResult",
    "PybulletPlant",
    "PointMeasurement",
    "LineMeasurement",
    "measurement_for",
    "run_sensing_variants",
    "simulate_pybullet",
]
