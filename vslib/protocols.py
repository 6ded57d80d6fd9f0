"""The interfaces the controllers and simulators rely on, as `typing.Protocol` classes.

They declare what one layer uses of the layer below, so that another arm, feature,
controller or plant can be plugged in without reading the simulator's code:

* `Arm`: kinematics and rigid-body dynamics ``H qdd + C qd + G = tau`` (Eq. (36));
  `vslib.robots.PaperArm` and `vslib.robots.Puma560` implement it.
* `Feature`: the depth-independent model of a feature (points, Eqs. (7)-(14); lines,
  Eqs. (16)-(35)) and its regressors; `vslib.points.PointFeature`,
  `vslib.lines.LineFeature`.
* `FramePolicy`: when a frame is stored for the estimator (Sec. III.C);
  `vslib.estimation.TimeSpacedPolicy`, `vslib.estimation.MotionThresholdPolicy`,
  `vslib.estimation.InformationPolicy`.
* `Controller`: the control law (38)/(62) and the adaptive law (46)/(66);
  `vslib.control.PointController`, `vslib.control.LineController`.
* `Plant`: what the one sampled loop of `vslib.simulate` drives at every sampling
  instant; `vslib.simulate.ExactPlant` (zero-order hold, RK4) and
  `vslib.plant_pybullet.PybulletPlant` (rendered camera).

Methods with a ``check`` argument validate their inputs by default; the simulators pass
float arrays they made themselves with ``check=False`` (as scipy's ``check_finite``).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["Arm", "Feature", "FramePolicy", "Controller", "Plant", "Reading"]


@runtime_checkable
class Arm(Protocol):
    """A serial arm: ``n`` joints, kinematics and dynamics (Eq. (36))."""

    n: int

    def fkine(self, q) -> np.ndarray: ...

    def kinematics(self, q, check: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """``(Te (4, 4), J (6, n))``, the geometric Jacobian with rows ``[v; omega]``."""
        ...

    def inertia(self, q) -> np.ndarray: ...

    def inertia_derivatives(self, q) -> np.ndarray: ...

    def dynamics(self, q, qd, check: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(H, C, G)`` with the Christoffel ``C``."""
        ...

    def gravity(self, q, check: bool = True) -> np.ndarray: ...

    def forward_dynamics(self, q, qd, tau, check: bool = True) -> np.ndarray: ...


@runtime_checkable
class Feature(Protocol):
    """A feature model (points or a line), linear in its parameters ``theta``."""

    arm: Arm
    n: int
    n_params: int
    n_features: int
    n_errors: int
    error_size: int
    fixed_sign: float

    def check_measurement(self, value, name: str = ...) -> np.ndarray: ...

    def depth(self, q, theta): ...

    def closed_loop_terms(self, q, measurement, theta): ...

    def control_terms(self, q, qd, measurement, goal, theta_hat, B): ...

    def control_regressor(self, q, measurement, error, B) -> np.ndarray: ...

    def estimation_regressor(self, q, measurement) -> np.ndarray: ...

    def estimation_terms(self, q, measurement) -> tuple[np.ndarray, np.ndarray]: ...

    def projection_error(self, q, measurement, theta) -> np.ndarray: ...

    def parameter_names(self) -> list[str]: ...


@runtime_checkable
class FramePolicy(Protocol):
    """Decides, at each sampling instant, whether the frame ``(q, y)`` is stored."""

    name: str
    k: int

    def update(self, t, q, y, frames) -> None: ...


@runtime_checkable
class Controller(Protocol):
    """A control law with its adaptive law, gains and goal."""

    feature: Feature
    yd: np.ndarray
    K1: np.ndarray
    B: np.ndarray
    K3: np.ndarray

    def step(self, q, qd, y, theta_hat, frames, check: bool = True): ...

    def torque(self, q, qd, y, theta_hat, check: bool = True) -> np.ndarray: ...

    def with_gains(self, scale: float) -> Controller: ...

    def with_visual_gains(self, scale: float) -> Controller: ...


class Reading(Protocol):
    """What a plant's sensors give the controller at one sampling instant."""

    q_frame: np.ndarray  #: joints at the capture of ``measurement`` (for the frame set)
    q: np.ndarray  #: measured joint angles
    qd: np.ndarray  #: measured joint velocities
    measurement: np.ndarray  #: the feature measurement used by the controller
    stop: tuple[str, str] | None  #: ``(status, message)`` when the run must stop


@runtime_checkable
class Plant(Protocol):
    """What the sampled loop of `vslib.simulate` drives (one instance per run)."""

    #: The ``mode`` recorded in the result (``"sampled"``, ``"pybullet"``).
    mode: str

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """The true ``(q, qd)`` now."""
        ...

    def sense(self, t: float, q: np.ndarray, qd: np.ndarray) -> Reading:
        """Read the sensors at time ``t`` for the true state ``(q, qd)``."""
        ...

    def actuate(self, tau: np.ndarray, period: float) -> np.ndarray:
        """Apply ``tau`` held for ``period`` seconds, advance the plant, and return the
        torque actually applied (a torque limit may cut it)."""
        ...
