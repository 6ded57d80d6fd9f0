"""Closed-loop simulation of the arm with its eye-in-hand camera (Sec. III, Sec. V).

The plant is the exact rigid-body model ``H qdd + C qd + G = tau`` of `vslib.robots`; the
camera measures the true pinhole projection of `vslib.camera`. The state is
``(q, qd, theta_hat)``. Two modes:

``"continuous"``
    The controller (38)/(62) and the adaptive law (46)/(66) run inside the ODE right-hand
    side: the setting of the theory. With the paper's gains the loop is stiff (the
    largest rate of ``H^-1 K1`` is thousands of times the camera rate on this light arm:
    notebook 01 prints ``T lambda_max``), so scipy's implicit ``Radau`` solver is used
    (`vslib.ode.Radau`: scipy's, with its LU calls handed to LAPACK directly) with a
    Jacobian whose ``qd`` and ``theta_hat`` blocks are exact
    (``d(C qd)/d qd = 2 C`` for the Christoffel ``C``, ``d tau/d theta_hat = Yp``) and
    whose ``q`` block is a finite difference. Frames are stored at the policy's
    instants, which split the integration. BLAS runs on one thread inside the solver
    (threadpoolctl): its matrices are small, and two threads make ``lu_factor`` many times
    slower on two cores.
``"sampled"``
    Zero-order hold at the sampling period: camera frames and joint readings are taken at
    the sampling instants, the torque and the estimator rate are held in between (the
    estimate is advanced by one Euler step). One loop, `run_sampled`, serves every plant
    of the `vslib.protocols.Plant` protocol: `ExactPlant` integrates the exact model
    between instants by classical Runge-Kutta with a fixed number of substeps;
    `vslib.plant_pybullet.PybulletPlant` steps pybullet and renders the camera.

Statuses
--------
A run never raises once it has started and never returns a non-finite array. It ends with
one of these statuses, with ``message`` naming the cause and the time:

``"completed"``
    The duration was reached.
``"left_image"``
    A feature left the image (points: less than ``image_margin`` px from the border;
    a line: its chord in the image is shorter than ``min_chord_px``).
``"behind_camera"``
    A feature's true depth is not positive.
``"estimated_depth_nonpositive"``
    An estimated depth is not positive: the controller (38) divides by it.
``"non_finite"``
    The state, the torque or a logged quantity is not finite (a gain too large for the
    hold, an overflow).
``"solver_failed"``
    The implicit solver failed (step size underflow, a singular or non-finite Jacobian).
``"feature_lost"``
    The pybullet plant's vision lost the feature (no blob, no line, an undecidable sign).

The arrays run up to the last sample at which everything was finite. Nothing is clamped.
"""

from __future__ import annotations

import json
import math
import numbers
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp
from threadpoolctl import threadpool_limits

from .errors import (
    FeatureBehindCameraError,
    FeatureOutOfViewError,
    ShapeError,
    SimulationInputError,
    SingularEstimateError,
    positive_number,
)
from .estimation import FrameSet
from .lyapunov import controller_gravity, lyapunov_along, sample_terms
from .ode import Radau
from .systems import ServoSystem

__all__ = [
    "SimulationResult",
    "simulate",
    "run_sampled",
    "hold_torque",
    "ExactPlant",
    "SensorReading",
    "sampling_instant",
    "check_start",
    "check_system",
    "check_seed",
    "assemble_result",
    "strict_json",
    "resolve_duration",
    "sampled_steps",
    "step_problem",
    "MODES",
    "STOP_STATUSES",
    "STATUSES",
    "MAX_SAMPLES",
    "MAX_EVALUATIONS_BASE",
    "MAX_EVALUATIONS_PER_SECOND",
]

#: Modes of `simulate`.
MODES = ("continuous", "sampled")
#: Statuses of a run that stopped before its duration (module docstring).
STOP_STATUSES = (
    "left_image",
    "behind_camera",
    "estimated_depth_nonpositive",
    "non_finite",
    "solver_failed",
    "feature_lost",
)
#: Every status a run can end with.
STATUSES = ("completed", *STOP_STATUSES)
#: Largest number of logged samples (sampling instants, or continuous logging points) of
#: one run: a bound that keeps a mistyped duration or period from filling the memory.
MAX_SAMPLES = 2_000_000

#: Budget of right-hand-side evaluations of a continuous run (see `simulate`): a base
#: plus so many per simulated second. Experiment A takes about 340 per second and the
#: PUMA a few thousand; a loop whose steps shrink to 1e-12 s would take 1e9.
MAX_EVALUATIONS_BASE = 50_000
MAX_EVALUATIONS_PER_SECOND = 200_000

#: What numpy, scipy and the models raise when a state has blown up.
_NUMERIC_ERRORS = (ArithmeticError, ValueError, np.linalg.LinAlgError)


@dataclass
class SimulationResult:
    """Arrays of one run, logged at ``t``; saved as ``arrays.npz`` plus ``summary.json``.

    ``t`` ``(T,)`` the logged times (s); ``q``, ``qd`` ``(T, n)`` the joints (rad) and
    their rates (rad/s); ``theta_hat`` ``(T, p)`` the estimate, laid out as the true
    ``system.theta`` (`vslib.points`, *Parameter layout*; names from the feature's
    ``parameter_names()``); ``yd`` the desired image features, shaped as one row of
    ``y``. ``y`` is ``(T, 2 S)`` (pixels; ``(T, 3)``, the normal, for a line), ``depth``
    ``(T, S)`` the scaled depth of the truth and ``depth_hat`` ``(T, S)`` that of the
    estimate (``Theta_hat_3 h`` per point, ``|b_hat|`` for a line), ``tau`` the torque
    applied after each sample (the control law at the logged state),
    ``V`` Eq. (48), ``Vdot`` from the closed-loop dynamics (52), ``Vdot_predicted``
    Eq. (54). Every per-sample array is finite. ``frame_*`` describe every stored frame:
    the time it was added and removed (``inf`` if kept), its joints and image points.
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
        """Image error norm of each point (px), shape ``(T, S)``.

        Raises
        ------
        SimulationInputError
            For a line run, whose ``y`` is the line's normal: its errors in pixels and
            degrees need the image size (`vslib.imagelines.line_errors`, or `summarize`).
        """
        if self.y.shape[-1] != 2 * self.depth.shape[-1]:
            raise SimulationInputError(
                "image_error: a line run's y is the line's normal, not image points; its"
                " errors are vslib.imagelines.line_errors(result.y, result.yd, width,"
                " height), or vslib.summarize(system, result)"
            )
        error = (self.y - self.yd[None, :]).reshape(len(self.t), -1, 2)
        return np.linalg.norm(error, axis=2)

    def save(self, directory, summary=None):
        """Write ``arrays.npz`` and ``summary.json`` (``summary`` or the run's own info).

        The summary is strict JSON: a number that is not finite is written as ``null``.
        It is made before anything is written (a value that JSON cannot hold is refused
        with nothing written), and written last: a folder without ``summary.json`` is not
        a finished save. `vslib.outputs.run_experiment` writes a whole output folder
        atomically.

        Raises
        ------
        TypeError
            If ``summary`` holds a value that is not a number, string, bool, None, list or
            mapping (numpy scalars and arrays are converted).
        """
        record = {
            "status": self.status,
            "message": self.message,
            "mode": self.mode,
            "wall_time_s": self.wall_time_s,
            "info": self.info,
        }
        if summary is not None:
            record.update(summary)
        try:
            text = strict_json(record)
        except TypeError as error:
            raise TypeError(f"summary: cannot be written as JSON: {error}") from None
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(directory / "arrays.npz", **{k: getattr(self, k) for k in self.ARRAYS})
        (directory / "summary.json").write_text(text, encoding="utf-8")
        return directory

    @classmethod
    def load(cls, directory):
        """Read a result written by `save`.

        Raises
        ------
        FileNotFoundError
            If ``directory`` holds no ``summary.json`` and ``arrays.npz`` (the message
            names the folder).
        """
        directory = Path(directory)
        missing = [n for n in ("summary.json", "arrays.npz") if not (directory / n).is_file()]
        if missing:
            raise FileNotFoundError(
                f"{directory}: no {' or '.join(missing)}: not a folder written by save"
            )
        with np.load(directory / "arrays.npz") as data:
            arrays = {k: data[k] for k in cls.ARRAYS}
        record = json.loads((directory / "summary.json").read_text(encoding="utf-8"))
        return cls(
            **arrays,
            status=record["status"],
            message=record["message"],
            mode=record["mode"],
            wall_time_s=record["wall_time_s"],
            info=record.get("info", {}),
        )


def _finite_or_none(value):
    if isinstance(value, dict):
        return {str(k): _finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_or_none(v) for v in value]
    if isinstance(value, np.ndarray):
        return _finite_or_none(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Path):
        return str(value)
    return value


def strict_json(record):
    """``record`` as strict JSON text (RFC 8259): numpy values converted, and every
    number that is not finite written as ``null``."""
    return json.dumps(_finite_or_none(record), indent=2, allow_nan=False) + "\n"


def check_system(system):
    """Refuse what is not a servo system (a configuration, say), before it is used as one.

    Raises
    ------
    SimulationInputError
        ``"system: expected a servo system ..."``, naming what was given.
    """
    if not isinstance(system, ServoSystem):
        hint = ""
        if hasattr(system, "gains") and hasattr(system, "features"):
            hint = ": this is a configuration; build its system with vslib.build_system(config)"
        raise SimulationInputError(
            f"system: expected a servo system (vslib.build_system builds one from a"
            f" configuration), got {type(system).__name__}{hint}"
        )


def check_seed(seed):
    """Refuse a seed of the pixel noise that is not a non-negative integer (numpy's
    generators take no other).

    Raises
    ------
    SimulationInputError
        ``"seed: must be a non-negative integer, got ..."``.
    """
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise SimulationInputError(f"seed: must be a non-negative integer, got {seed!r}")


def check_start(system):
    """Refuse a system that cannot start: a non-finite initial state, a feature behind
    the camera or outside the image, or an initial estimate with a non-positive depth.

    Raises
    ------
    SimulationInputError, FeatureBehindCameraError, FeatureOutOfViewError, SingularEstimateError
    """
    check_system(system)
    for name in ("q0", "qd0", "theta_hat0"):
        value = np.asarray(getattr(system, name), dtype=float)
        if not np.all(np.isfinite(value)):
            raise ShapeError(f"{name}: the initial state must be finite")
    image, depth = system.measure(system.q0)
    if np.any(depth <= 0):
        raise FeatureBehindCameraError(f"initial depth {depth} m: a feature is behind the camera")
    if system.image_clearance(image) < 0:
        raise FeatureOutOfViewError(f"initial image points {image.ravel()} leave the image")
    if np.any(np.atleast_1d(system.feature.depth(system.q0, system.theta_hat0)) <= 0):
        raise SingularEstimateError(
            "the initial estimate gives a non-positive depth: the controller cannot start"
        )


def resolve_duration(system, mode, duration):
    """The simulated time (s) of a run: ``duration``, or by default the system's
    (``sampled_duration`` for the sampled and pybullet plants, where it is set).

    Raises
    ------
    SimulationInputError
        If the duration is not a positive, finite number (a string is refused too), or,
        for the sampled and pybullet plants (any ``mode`` but ``"continuous"``), shorter
        than one sampling period: such a run would take no step (`step_problem`).
    """
    key = "duration"  # the argument, or the system's own default below
    if duration is None:
        duration, key = system.duration, "system.duration"
        if mode != "continuous" and getattr(system, "sampled_duration", None) is not None:
            duration, key = system.sampled_duration, "system.sampled_duration"
    duration = positive_number(duration, key, "a number of seconds")
    if mode != "continuous":
        problem = step_problem(duration, system.sampling_period, mode)
        if problem:
            raise SimulationInputError(f"{key}: {problem}")
    return duration


def step_problem(duration, period, plant="sampled"):
    """What is wrong with a run of ``duration`` s of the ``plant`` that steps whole
    sampling periods of ``period`` s, or None: a duration shorter than one period takes
    no step (`sampled_steps` is 0), and would report a run of no time as completed.

    >>> step_problem(0.3, 0.015) is None
    True
    >>> step_problem(0.01, 0.015)
    '0.01 s is shorter than one sampling period (0.015 s): the sampled plant would take no step'
    """
    if sampled_steps(duration, period) >= 1:
        return None
    return (
        f"{duration:.12g} s is shorter than one sampling period ({period:g} s): the {plant}"
        " plant would take no step"
    )


def sampled_steps(duration, period):
    """The number of whole sampling periods a sampled run of ``duration`` takes: the last
    sample is at ``sampled_steps(duration, period) * period <= duration`` (to 1e-9 of a
    period, so that 0.3 s at 0.015 s is 20 periods despite rounding).

    >>> sampled_steps(0.3, 0.015), sampled_steps(2.0, 0.015), sampled_steps(0.01, 0.015)
    (20, 133, 0)
    """
    return int(math.floor(duration / period + 1e-9))


def _check_samples(count, what):
    if count > MAX_SAMPLES:
        raise SimulationInputError(
            f"{what}: the run would log {count:.3g} samples, more than MAX_SAMPLES = "
            f"{MAX_SAMPLES:,}; shorten the duration or lengthen the period"
        )


def simulate(
    system,
    mode="continuous",
    duration=None,
    log_dt=None,
    rtol=1e-7,
    atol=1e-9,
    max_evaluations=None,
    pixel_noise_std=0.0,
    seed=0,
):
    """Run the closed loop and return a `SimulationResult`.

    Parameters
    ----------
    system : PointServoSystem or LineServoSystem
    mode : {"continuous", "sampled"}
        The exact plant, in continuous time, or under the controller's zero-order hold
        at the sampling period. The gains are the system's own: for the paper's
        experiments the literal gains are unstable under the hold (this light arm, see
        `vslib.checks.hold_stability`), so build a sampled system with
        ``build_system(config, gain_scale=config.sampled.gain_scale)``, as ``vslib run
        --mode sampled`` and the notebooks do.
    duration : float, optional
        Simulated time (s). Default: the system's own (``system.duration``, or
        ``system.sampled_duration`` in sampled mode), as the configuration gives it.
    log_dt : float, optional
        Logging interval in continuous mode (default ``sampling_period / 3``). Sampled
        mode logs every sampling instant.
    rtol, atol : float
        Tolerances of the implicit solver (continuous mode).
    max_evaluations : int, optional
        Continuous mode: the most right-hand-side evaluations the solver may take before
        the run stops with ``"solver_failed"`` (a loop so stiff that the solver's steps
        shrink to nothing would otherwise run for hours). Default
        `MAX_EVALUATIONS_BASE` + `MAX_EVALUATIONS_PER_SECOND` x ``duration``.
    pixel_noise_std : float, optional
        Sampled mode, image points: Gaussian noise (px per coordinate) on the image the
        controller and the frames receive (`ExactPlant`); the logged ``y`` stays the true
        image and ``tau`` the applied torque.
    seed : int, optional
        Seed of that noise.

    Returns
    -------
    SimulationResult
        With a status of `STATUSES` (module docstring); a run that stops returns its
        arrays up to the stop.

    Raises
    ------
    SimulationInputError
        For a bad mode, duration or logging interval, or more than `MAX_SAMPLES` samples.
    VslibError
        When the system cannot start (`check_start`).
    """
    check_system(system)
    if mode not in MODES:
        hint = "; the pybullet plant is vslib.simulate_pybullet" if mode == "pybullet" else ""
        raise SimulationInputError(f"mode: must be one of {', '.join(MODES)}; got {mode!r}{hint}")
    duration = resolve_duration(system, mode, duration)
    if pixel_noise_std and mode != "sampled":
        raise SimulationInputError("pixel_noise_std: pixel noise needs mode='sampled'")
    check_start(system)
    start = time.perf_counter()
    if mode == "continuous":
        log_dt = system.sampling_period / 3.0 if log_dt is None else float(log_dt)
        if not (math.isfinite(log_dt) and log_dt > 0):
            raise SimulationInputError(f"log_dt: must be positive and finite, got {log_dt}")
        _check_samples(duration / log_dt, "log_dt")
        frames = FrameSet(system.feature, system.controller.K3, system.policy.k)
        with threadpool_limits(limits=1, user_api="blas"):
            budget = (
                MAX_EVALUATIONS_BASE + MAX_EVALUATIONS_PER_SECOND * duration
                if max_evaluations is None
                else max_evaluations
            )
            t, states, status, message = _run_continuous(
                system, frames, duration, log_dt, rtol, atol, int(budget)
            )
    else:
        _check_samples(duration / system.sampling_period, "sampling_period")
        # without noise the exact plant applies the control law's torque as it is: tau is
        # recomputed from the logged states (the same law, equal to round-off)
        plant = ExactPlant(system, pixel_noise_std, seed)
        t, states, frames, status, message, applied = run_sampled(system, plant, duration)
        wall = time.perf_counter() - start
        applied = applied if pixel_noise_std > 0 else None
        return assemble_result(system, frames, t, states, status, message, mode, wall, applied)
    wall = time.perf_counter() - start
    return assemble_result(system, frames, t, states, status, message, mode, wall)


# -- continuous mode -------------------------------------------------------------------
def _split(z, n):
    return z[:n], z[n : 2 * n], z[2 * n :]


def _rhs_factory(system, frames):
    arm, ctrl, n = system.arm, system.controller, system.arm.n

    excitation = system.excitation

    def rhs(t, z):
        q, qd, theta_hat = _split(z, n)
        image, _ = system.measure(q)
        tau, theta_hat_dot, _ = ctrl.step(q, qd, image, theta_hat, frames, check=False)
        if excitation is not None:
            tau = tau + excitation.torque(t, q, image, ctrl, theta_hat)
        return np.concatenate([qd, arm.forward_dynamics(q, qd, tau, check=False), theta_hat_dot])

    def jac(t, z):
        q, qd, theta_hat = _split(z, n)
        m = theta_hat.size
        image, _ = system.measure(q)
        regressor = ctrl.feature.control_regressor(q, image, image - ctrl.yd, ctrl.B)
        inertia, coriolis, _ = arm.dynamics(q, qd, check=False)
        inertia_inv = np.linalg.inv(inertia)
        out = np.zeros((2 * n + m, 2 * n + m))
        out[:n, n : 2 * n] = np.eye(n)
        out[n : 2 * n, n : 2 * n] = -inertia_inv @ (ctrl.K1 + 2.0 * coriolis)
        out[n : 2 * n, 2 * n :] = inertia_inv @ regressor
        out[2 * n :, n : 2 * n] = -(ctrl.law.Gamma_inv @ regressor.T)
        out[2 * n :, 2 * n :] = -ctrl.law.frame_jacobian(frames)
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
    if callable(getattr(policy, "distance_margin", None)):  # motion, information

        def motion_frame(_t, z):
            if not policy.accepting(frames):
                return 1.0
            return policy.distance_margin(z[:n], frames)

        events["frame"] = motion_frame
    for function in events.values():
        function.terminal = True
        function.direction = -1
    return events


def _as_solution(solution, size):
    """``(t, y)`` of a solve_ivp solution as arrays ``(K,)``, ``(size, K)``, even when the
    solver stopped before the first logging point (scipy then leaves lists)."""
    t = np.asarray(solution.t, dtype=float).reshape(-1)
    y = np.asarray(solution.y, dtype=float).reshape(size, -1) if t.size else np.zeros((size, 0))
    return t, y


class _EvaluationBudgetSpent(Exception):
    """Raised inside the solver when the right-hand side was evaluated too often."""


def _budgeted(rhs, budget):
    count = [0]

    def counted(t, z):
        count[0] += 1
        if count[0] > budget:
            raise _EvaluationBudgetSpent(t)
        return rhs(t, z)

    return counted


def _run_continuous(system, frames, duration, log_dt, rtol, atol, budget):
    n = system.arm.n
    rhs, jac = _rhs_factory(system, frames)
    rhs = _budgeted(rhs, budget)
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
        # a logging point within 1e-12 s of the segment end (one ulp above it, say) is
        # the segment end: solve_ivp refuses a t_eval outside t_span
        t_eval = np.minimum(t_eval, t_next)
        if t_eval.size == 0 or t_eval[-1] < t_next - 1e-12:
            t_eval = np.append(t_eval, t_next)
        try:
            with np.errstate(over="raise", invalid="raise", divide="raise", under="ignore"):
                solution = solve_ivp(
                    rhs,
                    (t, t_next),
                    z,
                    method=Radau,
                    jac=jac,
                    t_eval=t_eval,
                    events=functions,
                    rtol=rtol,
                    atol=atol,
                )
        except FloatingPointError as error:
            status, message = "non_finite", f"{error} in the closed loop after t = {t:.4g} s"
            break
        except _EvaluationBudgetSpent as spent:
            status = "solver_failed"
            message = (
                f"the solver evaluated the closed loop {budget:,} times and only reached "
                f"t = {float(spent.args[0]):.4g} s: its steps shrank to nothing (a loop far "
                "too stiff for the tolerances, e.g. an absurd gain)"
            )
            break
        except _NUMERIC_ERRORS as error:
            status, message = "solver_failed", f"the solver failed after t = {t:.4g} s: {error}"
            break
        sol_t, sol_y = _as_solution(solution, z.size)
        for k in range(sol_t.size):
            if sol_t[k] > times[-1] + 1e-12 and np.all(np.isfinite(sol_y[:, k])):
                times.append(float(sol_t[k]))
                states.append(sol_y[:, k].copy())
        if solution.status == -1:
            status, message = "solver_failed", f"{solution.message} (after t = {t:.4g} s)"
            break
        if not np.all(np.isfinite(sol_y)):
            status, message = "non_finite", f"non-finite state after t = {t:.4g} s"
            break
        if solution.status == 1:
            fired = [i for i, te in enumerate(solution.t_events) if te.size]
            index = fired[0]
            t = float(solution.t_events[index][0])
            z = np.asarray(solution.y_events[index][0], dtype=float).copy()
            if names[index] != "frame":
                if t > times[-1] + 1e-12:
                    times.append(t)
                    states.append(z.copy())
                status = names[index]
                message = f"{names[index].replace('_', ' ')} at t = {t:.4g} s"
                break
            continue
        t = float(sol_t[-1])
        z = sol_y[:, -1].copy()
    return np.array(times), np.array(states), status, message


# -- sampled mode: one loop, several plants --------------------------------------------
@dataclass
class SensorReading:
    """What the sensors give the controller at one sampling instant
    (`vslib.protocols.Reading`)."""

    q_frame: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    measurement: np.ndarray
    stop: tuple[str, str] | None = None


def rk4_hold(arm, q, qd, tau, period, substeps):
    """Integrate ``H qdd + C qd + G = tau`` over ``period`` with ``tau`` held (RK4)."""
    h = period / substeps
    n = q.size
    state = np.concatenate([q, qd])

    def f(x):
        return np.concatenate([x[n:], arm.forward_dynamics(x[:n], x[n:], tau, check=False)])

    for _ in range(substeps):
        k1 = f(state)
        k2 = f(state + 0.5 * h * k1)
        k3 = f(state + 0.5 * h * k2)
        k4 = f(state + h * k3)
        state = state + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return state[:n], state[n:]


class ExactPlant:
    """The exact model under a zero-order hold: true joint readings, the true projection,
    and `rk4_hold` between sampling instants (``system.substeps`` substeps).

    ``pixel_noise_std`` (px, image points only) adds independent Gaussian noise to each
    image coordinate the controller receives (drawn from ``numpy.random.default_rng(seed)``);
    the view checks and the logged image use the true projection.
    """

    mode = "sampled"

    def __init__(self, system, pixel_noise_std=0.0, seed=0):
        self.system = system
        self.q = np.array(system.q0, dtype=float)
        self.qd = np.array(system.qd0, dtype=float)
        if not (math.isfinite(pixel_noise_std) and pixel_noise_std >= 0):
            raise SimulationInputError(
                f"pixel_noise_std: must be finite and non-negative, got {pixel_noise_std}"
            )
        if pixel_noise_std > 0 and system.feature.error_size != 2:
            raise SimulationInputError(
                "pixel_noise_std: pixel noise applies to image points only, not to a line's normal"
            )
        self.pixel_noise_std = float(pixel_noise_std)
        self._rng = np.random.default_rng(seed)

    def state(self):
        return self.q, self.qd

    def sense(self, t, q, qd):
        image, depth = self.system.measure(q)
        stop = None
        if np.any(depth <= 0):
            stop = ("behind_camera", f"a feature is behind the camera at t = {t:.4g} s")
        elif self.system.image_clearance(image) < 0:
            stop = ("left_image", f"a feature left the image at t = {t:.4g} s")
        if self.pixel_noise_std > 0:
            image = image + self._rng.normal(0.0, self.pixel_noise_std, size=image.shape)
        return SensorReading(q, q, qd, image, stop)

    def actuate(self, tau, period):
        with np.errstate(over="ignore", invalid="ignore"):
            self.q, self.qd = rk4_hold(
                self.system.arm, self.q, self.qd, tau, period, self.system.substeps
            )
        return tau


def sampling_instant(
    ctrl, policy, frames, t, q_frame, q, qd, measurement, theta_hat, excitation=None
):
    """What the controller does at one sampling instant of a sampled (held) loop.

    Store the frame ``(q_frame, measurement)`` if the policy wants it, then evaluate the
    control law (38)/(62) and the adaptive law (46)/(66) on the readings ``(q, qd)``, plus
    the ``excitation`` torque if one is given (`vslib.excitation`).

    Returns
    -------
    tau, theta_hat_dot : ndarray
    stop : None or (status, message)
        ``("estimated_depth_nonpositive", ...)`` when an estimated depth is not positive,
        ``("non_finite", ...)`` when the torque or the estimator rate is not finite.
    """
    policy.update(t, np.array(q_frame, dtype=float), measurement, frames)
    with np.errstate(all="ignore"):
        tau, theta_hat_dot, depth_hat = ctrl.step(
            q, qd, measurement, theta_hat, frames, check=False
        )
        if excitation is not None:
            tau = tau + excitation.torque(t, q, measurement, ctrl, theta_hat)
    if np.any(depth_hat <= 0):
        message = f"an estimated depth is not positive at t = {t:.4g} s"
        return tau, theta_hat_dot, ("estimated_depth_nonpositive", message)
    if not (np.all(np.isfinite(tau)) and np.all(np.isfinite(theta_hat_dot))):
        message = f"the control law gave a non-finite torque or estimator rate at t = {t:.4g} s"
        return tau, theta_hat_dot, ("non_finite", message)
    return tau, theta_hat_dot, None


def hold_torque(plant, tau, reading, t, period):
    """What `run_sampled` does between two instants by default: the whole torque held for
    the period (`Plant.actuate`). Returns ``(applied torque, None)``: no stop."""
    return plant.actuate(tau, period), None


def run_sampled(system, plant, duration, hold=hold_torque):
    """The sampled (zero-order-hold) loop, for any `vslib.protocols.Plant`.

    At each instant ``t_k = k T``: read the true state, stop if it is not finite, read
    the sensors (which may stop the run: the feature left the image, ...), log, store a
    frame if the policy wants it, evaluate the control and adaptive laws on the readings,
    apply the torque held for ``T`` and advance the estimate by one Euler step.

    ``hold(plant, tau, reading, t, period)`` advances the plant over one period and
    returns ``(applied, stop)``: the torque handed to the plant right after ``t`` and
    ``None`` or ``(status, message)``. The default, `hold_torque`, holds ``tau``;
    `vslib.multirate.run_hybrid` passes one that runs a faster joint loop inside.

    Returns
    -------
    t : ndarray, shape (K,)
    states : ndarray, shape (K, 2 n + n_params)
        ``(q, qd, theta_hat)`` at each instant.
    frames : FrameSet
    status, message : str
    applied : ndarray, shape (K', n)
        The torque handed to the plant after each instant (``K' <= K``).
    """
    ctrl, policy = system.controller, system.policy
    period = system.sampling_period
    steps = sampled_steps(duration, period)
    frames = FrameSet(system.feature, ctrl.K3, policy.k)
    theta_hat = np.array(system.theta_hat0, dtype=float)
    times, states, applied = [], [], []
    status, message = "completed", f"reached t = {steps * period:g} s"
    for k in range(steps + 1):
        t = k * period
        q, qd = plant.state()
        state = np.concatenate([q, qd, theta_hat])
        if not np.all(np.isfinite(state)):
            status, message = "non_finite", f"non-finite state at t = {t:.4g} s"
            break
        reading = plant.sense(t, q, qd)
        times.append(t)
        states.append(state)
        if reading.stop is not None:
            status, message = reading.stop
            break
        if k == steps:
            break
        tau, theta_hat_dot, stop = sampling_instant(
            ctrl,
            policy,
            frames,
            t,
            reading.q_frame,
            reading.q,
            reading.qd,
            reading.measurement,
            theta_hat,
            system.excitation,
        )
        if stop is not None:
            status, message = stop
            break
        try:
            tau, stop = hold(plant, tau, reading, t, period)
        except _NUMERIC_ERRORS as error:
            status, message = "non_finite", f"the plant blew up after t = {t:.4g} s: {error}"
            break
        if stop is not None:
            status, message = stop
            break
        applied.append(tau)
        theta_hat = theta_hat + period * theta_hat_dot
    n = system.arm.n
    return (
        np.array(times),
        np.array(states),
        frames,
        status,
        message,
        np.array(applied).reshape(-1, n),
    )


# -- post-processing -------------------------------------------------------------------
def assemble_result(system, frames, t, states, status, message, mode, wall, applied=None):
    """The `SimulationResult` of a run from its states: the logged measurements, torques,
    depths and the Lyapunov terms (48), (52), (54).

    ``applied``, if given, is the torque the plant received after each sample (sensing and
    limits make it differ from the control law at the true state); it replaces ``tau`` on
    those samples. Samples from the first one at which a derived quantity is not finite
    are dropped, and a run that had completed is then ``"non_finite"``.
    """
    n = system.arm.n
    q, qd, theta_hat = states[:, :n], states[:, n : 2 * n], states[:, 2 * n :]
    frame_t, frame_t_removed, frame_q, frame_y = frames.log_arrays()
    feature, ctrl = system.feature, system.controller
    count = t.size
    terms = None
    if count:
        # every sample at once (the models' batched methods; see vslib.lyapunov), on one
        # BLAS thread: the products are small, and two threads make them far slower
        with np.errstate(all="ignore"), threadpool_limits(limits=1, user_api="blas"):
            terms = sample_terms(system, q, qd, theta_hat)
            gravity = controller_gravity(ctrl, system.arm, q)
            tau = gravity - qd @ ctrl.K1.T + terms.visual
            if system.excitation is not None:
                tau += system.excitation.torque_batch(t, q, terms.measured, ctrl, theta_hat)
        image = terms.measured.reshape(count, feature.n_errors)
        depth, depth_hat = terms.depth, terms.depth_hat
    else:
        image = np.zeros((0, feature.n_errors))
        tau = np.zeros((0, n))
        depth = depth_hat = np.zeros((0, feature.n_features))
    if applied is not None and len(applied):
        tau[: len(applied)] = applied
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
    # drop the samples from the first non-finite one before the Lyapunov terms, which
    # need finite states, torques and measurements (a NaN torque under a torque clip)
    result = _drop_non_finite(result)
    if result.t.size < count:
        terms = None
    with np.errstate(all="ignore"), threadpool_limits(limits=1, user_api="blas"):
        result.V, result.Vdot, result.Vdot_predicted = lyapunov_along(system, result, terms)
    return _drop_non_finite(result)


_PER_SAMPLE = "t q qd theta_hat y tau depth depth_hat V Vdot Vdot_predicted".split()


def _drop_non_finite(result):
    finite = np.ones(result.t.size, dtype=bool)
    for name in _PER_SAMPLE:
        values = getattr(result, name).reshape(result.t.size, -1)
        finite &= np.all(np.isfinite(values), axis=1)
    if finite.all():
        return result
    keep = int(np.argmin(finite))  # the first sample with a non-finite quantity
    for name in _PER_SAMPLE:
        setattr(result, name, getattr(result, name)[:keep])
    when = f"t = {result.t[-1]:.4g} s" if keep else "the start"
    if result.status == "completed":
        result.status = "non_finite"
        result.message = f"a logged quantity is not finite after {when}"
    else:
        result.message += f" (samples after {when} dropped: not finite)"
    return result
