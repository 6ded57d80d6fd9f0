"""Closed-loop simulation of the arm with its eye-in-hand camera (Sec. III, Sec. V).

The plant is the exact rigid-body model ``H qdd + C qd + G = tau`` of `vslib.robots`; the
camera measures the true pinhole projection of `vslib.camera`. The state is
``(q, qd, theta_hat)``. Two modes:

``"continuous"``
    The controller (38) and the adaptive law (46) run inside the ODE right-hand side:
    the setting of the theory. With the paper's gains the loop is stiff (``K1 / H`` is
    about 10^4 1/s for this light arm), so scipy's implicit ``Radau`` solver is used with
    a Jacobian whose ``qd`` and ``theta_hat`` blocks are exact (``d(C qd)/d qd = 2 C`` for
    the Christoffel ``C``, ``d tau/d theta_hat = Yp``) and whose ``q`` block is a finite
    difference. Frames are stored at the policy's instants, which split the integration.
``"sampled"``
    Zero-order hold at the sampling period: camera frames and joint readings are taken at
    the sampling instants, the torque and the estimator rate are held in between (the
    estimate is advanced by one Euler step), and the plant is integrated between instants
    by classical Runge-Kutta with a fixed number of substeps.

A run never returns NaN arrays: it stops with a status when the feature leaves the image
(``"left_image"``), goes behind the camera (``"behind_camera"``), an estimated depth is no
longer positive (``"estimated_depth_nonpositive"``), the state is non-finite
(``"non_finite"``) or the solver fails (``"solver_failed"``); otherwise the status is
``"completed"``. Nothing is clamped.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

from .errors import (
    FeatureBehindCameraError,
    FeatureOutOfViewError,
    ShapeError,
    SingularEstimateError,
)
from .estimation import FrameSet

__all__ = [
    "ServoSystem",
    "PointServoSystem",
    "SimulationResult",
    "simulate",
    "sampling_instant",
    "STOP_STATUSES",
]

#: Statuses of a run that stopped before its duration.
STOP_STATUSES = (
    "left_image",
    "behind_camera",
    "estimated_depth_nonpositive",
    "non_finite",
    "solver_failed",
)


@dataclass(kw_only=True)
class ServoSystem:
    """What every servo system (points, lines) shares: the fields below (keyword-only),
    the controller's feature and goal, and copies with other gains or frame policies.

    Subclasses add their features and a ``measure(q)`` and
    ``image_clearance(measurement)`` of their own.
    """

    arm: object
    camera: object
    controller: object
    theta: np.ndarray
    theta_hat0: np.ndarray
    q0: np.ndarray
    qd0: np.ndarray
    policy: object
    sampling_period: float
    image_margin: float = 0.0
    name: str = "servo"
    substeps: int = 4

    @property
    def feature(self):
        """The controller's feature model."""
        return self.controller.feature

    @property
    def yd(self):
        """Desired feature values: image points ``(S, 2)`` or a normal ``(1, 3)``."""
        return self.controller.yd

    def with_gains(self, scale):
        """A copy whose four gains ``K1, B, K3, Gamma`` are all multiplied by ``scale``.

        Multiplying every gain by ``s`` gives the closed loop of the literal gains on an
        arm whose inertia is divided by ``s`` (``V / s`` is its Lyapunov function).
        """
        return replace(self, controller=self.controller.with_gains(scale))

    def with_visual_gains(self, scale):
        """A copy with ``B``, ``K3`` and ``Gamma`` multiplied by ``scale`` and ``K1`` kept."""
        return replace(self, controller=self.controller.with_visual_gains(scale))

    def with_policy(self, policy):
        """A copy with another frame-selection policy."""
        return replace(self, policy=policy)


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
        Any controller with ``_step``, ``torque``, ``with_gains``, ``yd``, ``B``, ``K1``,
        ``K3`` and ``law`` works, with a feature that has ``depth``, ``n_errors``,
        ``error_size``, ``closed_loop_terms``, ``control_regressor`` and
        ``_estimation_terms`` (the line feature does).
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
        te, _ = self.arm._kinematics(q)
        rotation = te[:3, :3].T
        in_ee = self.points @ rotation.T - rotation @ te[:3, 3]  # R x + xi, (S, 3)
        homogeneous = in_ee @ self.camera.M[:, :3].T + self.camera.M[:, 3]
        depth = homogeneous[:, 2]
        return homogeneous[:, :2] / depth[:, None], depth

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


@dataclass
class SimulationResult:
    """Arrays of one run, logged at ``t``; saved as ``arrays.npz`` plus ``summary.json``.

    ``y`` is ``(T, 2 S)`` (pixels), ``depth`` and ``depth_hat`` ``(T, S)`` (scaled),
    ``V`` Eq. (48), ``Vdot`` from the closed-loop dynamics (52), ``Vdot_predicted``
    Eq. (54). ``frame_*`` describe every stored frame: the time it was added and removed
    (``inf`` if kept), its joints and image points.
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    theta_hat: np.ndarray
    y: np.ndarray
    yd: np.ndarray
    tau: np.ndarray
    depth: np.ndarray
    depth_hat: np.ndarray
    V: np.ndarray
    Vdot: np.ndarray
    Vdot_predicted: np.ndarray
    frame_t: np.ndarray
    frame_t_removed: np.ndarray
    frame_q: np.ndarray
    frame_y: np.ndarray
    status: str
    message: str
    mode: str
    wall_time_s: float
    info: dict = field(default_factory=dict)

    ARRAYS = (
        "t q qd theta_hat y yd tau depth depth_hat V Vdot Vdot_predicted "
        "frame_t frame_t_removed frame_q frame_y"
    ).split()

    @property
    def image_error(self):
        """Image error norm of each point (px), shape ``(T, S)``."""
        error = (self.y - self.yd[None, :]).reshape(len(self.t), -1, 2)
        return np.linalg.norm(error, axis=2)

    def save(self, directory, summary=None):
        """Write ``arrays.npz`` and ``summary.json`` (``summary`` or the run's own info)."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(directory / "arrays.npz", **{k: getattr(self, k) for k in self.ARRAYS})
        record = {
            "status": self.status,
            "message": self.message,
            "mode": self.mode,
            "wall_time_s": self.wall_time_s,
            "info": self.info,
        }
        if summary is not None:
            record.update(summary)
        (directory / "summary.json").write_text(json.dumps(record, indent=2, default=_json_default))
        return directory

    @classmethod
    def load(cls, directory):
        """Read a result written by `save`."""
        directory = Path(directory)
        with np.load(directory / "arrays.npz") as data:
            arrays = {k: data[k] for k in cls.ARRAYS}
        record = json.loads((directory / "summary.json").read_text())
        return cls(
            **arrays,
            status=record["status"],
            message=record["message"],
            mode=record["mode"],
            wall_time_s=record["wall_time_s"],
            info=record.get("info", {}),
        )


def _json_default(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON serializable: {type(value).__name__}")


def _check_start(system):
    for name in ("q0", "qd0", "theta_hat0"):
        value = np.asarray(getattr(system, name), dtype=float)
        if not np.all(np.isfinite(value)):
            raise ShapeError(f"{name}: the initial state must be finite, got {value}")
    image, depth = system.measure(system.q0)
    if np.any(depth <= 0):
        raise FeatureBehindCameraError(f"initial depth {depth} m: a feature is behind the camera")
    if system.image_clearance(image) < 0:
        raise FeatureOutOfViewError(f"initial image points {image.ravel()} leave the image")
    if np.any(np.atleast_1d(system.feature.depth(system.q0, system.theta_hat0)) <= 0):
        raise SingularEstimateError(
            "the initial estimate gives a non-positive depth: the controller cannot start"
        )


def simulate(system, mode="continuous", duration=3.0, log_dt=None, rtol=1e-7, atol=1e-9):
    """Run the closed loop and return a `SimulationResult`.

    Parameters
    ----------
    system : PointServoSystem
    mode : {"continuous", "sampled"}
    duration : float
        Simulated time (s).
    log_dt : float, optional
        Logging interval in continuous mode (default ``sampling_period / 3``). Sampled
        mode logs every sampling instant.
    rtol, atol : float
        Tolerances of the implicit solver (continuous mode).

    Returns
    -------
    SimulationResult
    """
    if mode not in ("continuous", "sampled"):
        raise ValueError(f"mode must be 'continuous' or 'sampled', got {mode!r}")
    if not duration > 0:
        raise ValueError(f"duration must be positive, got {duration}")
    _check_start(system)
    frames = FrameSet(system.feature, system.controller.K3, system.policy.k)
    start = time.perf_counter()
    if mode == "continuous":
        log_dt = system.sampling_period / 3.0 if log_dt is None else float(log_dt)
        t, states, status, message = _run_continuous(system, frames, duration, log_dt, rtol, atol)
    else:
        t, states, status, message = _run_sampled(system, frames, duration)
    wall = time.perf_counter() - start
    return _assemble(system, frames, t, states, status, message, mode, wall)


# -- continuous mode -------------------------------------------------------------------
def _split(z, n):
    return z[:n], z[n : 2 * n], z[2 * n :]


def _rhs_factory(system, frames):
    arm, ctrl, n = system.arm, system.controller, system.arm.n

    def rhs(_t, z):
        q, qd, theta_hat = _split(z, n)
        image, _ = system.measure(q)
        tau, theta_hat_dot, _ = ctrl._step(q, qd, image, theta_hat, frames)
        return np.concatenate([qd, arm._forward_dynamics(q, qd, tau), theta_hat_dot])

    def jac(t, z):
        q, qd, theta_hat = _split(z, n)
        m = theta_hat.size
        image, _ = system.measure(q)
        regressor = ctrl.feature.control_regressor(q, image, image - ctrl.yd, ctrl.B)
        inertia, coriolis, _ = arm._dynamics(q, qd)
        inertia_inv = np.linalg.inv(inertia)
        out = np.zeros((2 * n + m, 2 * n + m))
        out[:n, n : 2 * n] = np.eye(n)
        out[n : 2 * n, n : 2 * n] = -inertia_inv @ (ctrl.K1 + 2.0 * coriolis)
        out[n : 2 * n, 2 * n :] = inertia_inv @ regressor
        out[2 * n :, n : 2 * n] = -(ctrl.law.Gamma_inv @ regressor.T)
        out[2 * n :, 2 * n :] = -(ctrl.law.Gamma_inv @ frames.S)
        base = rhs(t, z)
        for k in range(n):
            step = 1e-7 * max(1.0, abs(q[k]))
            shifted = z.copy()
            shifted[k] += step
            out[:, k] = (rhs(t, shifted) - base) / step
        return out

    return rhs, jac


def _events_factory(system, frames):
    n = system.arm.n
    feature = system.feature

    def behind_camera(_t, z):
        return float(system.measure(z[:n])[1].min())

    def left_image(_t, z):
        return system.image_clearance(system.measure(z[:n])[0])

    def depth_hat(_t, z):
        return float(np.min(feature.depth(z[:n], z[2 * n :])))

    events = {
        "behind_camera": behind_camera,
        "left_image": left_image,
        "estimated_depth_nonpositive": depth_hat,
    }
    policy = system.policy
    if policy.name == "motion":

        def motion_frame(_t, z):
            if not policy.accepting(frames):
                return 1.0
            return policy.distance_margin(z[:n], frames)

        events["frame"] = motion_frame
    for function in events.values():
        function.terminal = True
        function.direction = -1
    return events


def _run_continuous(system, frames, duration, log_dt, rtol, atol):
    n = system.arm.n
    rhs, jac = _rhs_factory(system, frames)
    events = _events_factory(system, frames)
    names, functions = list(events), list(events.values())
    z = np.concatenate([system.q0, system.qd0, system.theta_hat0])
    grid = np.arange(0.0, duration + 0.5 * log_dt, log_dt)
    grid = grid[grid <= duration + 1e-12]
    times, states = [0.0], [z.copy()]
    t = 0.0
    status, message = "completed", f"reached t = {duration:g} s"
    policy = system.policy
    while True:
        image, _ = system.measure(z[:n])
        policy.update(t, z[:n].copy(), image, frames)
        if t >= duration - 1e-12:
            break
        t_next = duration
        if policy.name == "time":
            t_next = min(duration, policy.next_time(frames))
        if t_next <= t + 1e-12:
            t_next = min(duration, t + log_dt)
        t_eval = grid[(grid > t + 1e-12) & (grid <= t_next + 1e-12)]
        if t_eval.size == 0 or t_eval[-1] < t_next - 1e-12:
            t_eval = np.append(t_eval, t_next)
        solution = solve_ivp(
            rhs,
            (t, t_next),
            z,
            method="Radau",
            jac=jac,
            t_eval=t_eval,
            events=functions,
            rtol=rtol,
            atol=atol,
        )
        for k in range(solution.t.size):
            if solution.t[k] > times[-1] + 1e-12:
                times.append(float(solution.t[k]))
                states.append(solution.y[:, k].copy())
        if solution.status == -1:
            status, message = "solver_failed", solution.message
            break
        if not np.all(np.isfinite(solution.y)):
            status, message = "non_finite", f"non-finite state near t = {solution.t[-1]:.4g} s"
            break
        if solution.status == 1:
            fired = [i for i, te in enumerate(solution.t_events) if te.size]
            index = fired[0]
            t = float(solution.t_events[index][0])
            z = solution.y_events[index][0].copy()
            if names[index] != "frame":
                if t > times[-1] + 1e-12:
                    times.append(t)
                    states.append(z.copy())
                status = names[index]
                message = f"{names[index].replace('_', ' ')} at t = {t:.4g} s"
                break
            continue
        t = float(solution.t[-1])
        z = solution.y[:, -1].copy()
    return np.array(times), np.array(states), status, message


# -- sampled mode ----------------------------------------------------------------------
def _rk4_hold(arm, q, qd, tau, period, substeps):
    """Integrate ``H qdd + C qd + G = tau`` over ``period`` with ``tau`` held (RK4)."""
    h = period / substeps
    n = q.size
    state = np.concatenate([q, qd])

    def f(x):
        return np.concatenate([x[n:], arm._forward_dynamics(x[:n], x[n:], tau)])

    for _ in range(substeps):
        k1 = f(state)
        k2 = f(state + 0.5 * h * k1)
        k3 = f(state + 0.5 * h * k2)
        k4 = f(state + h * k3)
        state = state + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return state[:n], state[n:]


def sampling_instant(ctrl, policy, frames, t, q_frame, q, qd, measurement, theta_hat):
    """What the controller does at one sampling instant of a sampled (held) loop.

    Store the frame ``(q_frame, measurement)`` if the policy wants it, then evaluate the
    control law (38)/(62) and the adaptive law (46)/(66) on the readings ``(q, qd)``.

    Returns
    -------
    tau, theta_hat_dot : ndarray
    stop : None or (status, message)
        ``("estimated_depth_nonpositive", ...)`` when an estimated depth is not positive.
    """
    policy.update(t, np.array(q_frame, dtype=float), measurement, frames)
    tau, theta_hat_dot, depth_hat = ctrl._step(q, qd, measurement, theta_hat, frames)
    if np.any(depth_hat <= 0):
        message = f"an estimated depth is not positive at t = {t:.4g} s"
        return tau, theta_hat_dot, ("estimated_depth_nonpositive", message)
    return tau, theta_hat_dot, None


def _run_sampled(system, frames, duration):
    arm, ctrl, policy = system.arm, system.controller, system.policy
    period = system.sampling_period
    steps = int(math.floor(duration / period + 1e-9))
    q, qd, theta_hat = system.q0.copy(), system.qd0.copy(), system.theta_hat0.copy()
    times, states = [], []
    status, message = "completed", f"reached t = {steps * period:g} s"
    for k in range(steps + 1):
        t = k * period
        state = np.concatenate([q, qd, theta_hat])
        if not np.all(np.isfinite(state)):
            status, message = "non_finite", f"non-finite state at t = {t:.4g} s"
            break
        image, depth = system.measure(q)
        if np.any(depth <= 0):
            status, message = "behind_camera", f"a feature is behind the camera at t = {t:.4g} s"
            times.append(t)
            states.append(state)
            break
        if system.image_clearance(image) < 0:
            status, message = "left_image", f"a feature left the image at t = {t:.4g} s"
            times.append(t)
            states.append(state)
            break
        times.append(t)
        states.append(state)
        if k == steps:
            break
        tau, theta_hat_dot, stop = sampling_instant(
            ctrl, policy, frames, t, q, q, qd, image, theta_hat
        )
        if stop is not None:
            status, message = stop
            break
        with np.errstate(over="ignore", invalid="ignore"):
            q, qd = _rk4_hold(arm, q, qd, tau, period, system.substeps)
        theta_hat = theta_hat + period * theta_hat_dot
    return np.array(times), np.array(states), status, message


# -- post-processing -------------------------------------------------------------------
def _assemble(system, frames, t, states, status, message, mode, wall):
    from .lyapunov import lyapunov_along

    n = system.arm.n
    q, qd, theta_hat = states[:, :n], states[:, n : 2 * n], states[:, 2 * n :]
    frame_t, frame_t_removed, frame_q, frame_y = frames.log_arrays()
    feature, ctrl = system.feature, system.controller
    count = t.size
    image = np.empty((count, feature.n_errors))
    tau = np.empty((count, n))
    depth = np.empty((count, feature.n_features))
    depth_hat = np.empty((count, feature.n_features))
    for i in range(count):
        measured, _ = system.measure(q[i])
        image[i] = measured.ravel()
        tau[i] = ctrl.torque(q[i], qd[i], measured, theta_hat[i])
        depth[i] = feature.depth(q[i], system.theta)
        depth_hat[i] = feature.depth(q[i], theta_hat[i])
    result = SimulationResult(
        t=t,
        q=q,
        qd=qd,
        theta_hat=theta_hat,
        y=image,
        yd=ctrl.yd.ravel().copy(),
        tau=tau,
        depth=depth,
        depth_hat=depth_hat,
        V=np.zeros(count),
        Vdot=np.zeros(count),
        Vdot_predicted=np.zeros(count),
        frame_t=frame_t,
        frame_t_removed=frame_t_removed,
        frame_q=frame_q,
        frame_y=frame_y,
        status=status,
        message=message,
        mode=mode,
        wall_time_s=wall,
        info={"experiment": system.name, "policy": system.policy.name, "n_frames": len(frames)},
    )
    result.V, result.Vdot, result.Vdot_predicted = lyapunov_along(system, result)
    return result
