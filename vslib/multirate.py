"""Multi-rate timing of the controller (38)/(46): a fast joint loop inside, the camera
loop outside (the timing question of notebook 06).

The literal gains of Sec. V.A (``K1 = 40``, ``B = 1e-5``, ``K3 = 1e-3``, ``Gamma = 5000``)
diverge under a 15 ms zero-order hold of the whole law (`vslib.checks.hold_stability`):
the damping loop ``H qdd = -K1 qd`` has ``T lambda_max(H^-1 K1) >> 2``. A real arm runs
the law in two parts, which `vslib.control.AdaptiveServoController.torque_split` gives:

``tau = [G(q) - K1 qd] + tau_visual``,
``tau_visual = -sum_s (A_hat_s^T + a_hat_s dy_s^T / 2) B dy_s``

* the **joint loop** ``G(q) - K1 qd`` is recomputed every ``joint_period`` (a servo
  rate, 1 kHz here) from the joint readings of that instant;
* the **visual term** and the **adaptive law** (46) are evaluated at the camera instants
  (the sampling period, the camera's frame period) and held in between; the estimate
  advances by one Euler step per camera period, as in `vslib.simulate.run_sampled`.

`run_hybrid` is that loop for any plant of the `vslib.protocols.Plant` protocol, built as
`vslib.simulate.run_sampled` (which it reproduces exactly when ``joint_period`` equals
the camera period). ``joint_period = 0`` closes the joint loop in continuous time inside
the plant (an analog servo drive: `AnalogJointLoopPlant`). `simulate_hybrid` runs it
with the exact plant or pybullet and returns a `vslib.simulate.SimulationResult` of mode
``"hybrid"`` (``"pybullet"`` for pybullet, with ``info["loop"] = "hybrid"``), so that
`vslib.checks.summarize` reads it.

What ``V`` means in a hybrid run
--------------------------------
The result's ``V`` is the function (48) of the logged state (at the camera instants), the
same function as in a continuous run. Its rates are not the theory's: ``Vdot`` (52) is
evaluated with the torque applied right after each camera instant and ``Vdot_predicted``
(54) assumes the continuous law; between instants the visual torque is held, so (54) is
not the rate of ``V`` and ``V`` need not decrease. Read ``V`` as a measure of distance to
the goal (kinetic energy, depth-weighted image error, parameter error), not as a proof.

The stability chart
-------------------
`stability_chart` linearizes the loop around a configuration (the goal): with the
gravity compensated exactly, ``H dq'' = -K1 dq' + u`` and, near the goal, the visual
term ``u = -s P dq`` with ``P = sum_s A_hat_s^T B A_s / cz_s`` (``dy_s = A_s dq / cz_s``,
Eq. (13); ``A_hat`` from the estimate) and ``s`` a scale of the visual gains (``B``,
``K3``, ``Gamma``; the estimator is left out: frozen near the goal). The damping loop is
discretized at ``joint_period`` (python-control: ``sample_system`` with a zero-order
hold, ``feedback`` with ``K1``), lifted over the ``m = T / joint_period`` servo ticks of
one camera period ``T`` with ``u`` held, and closed by the held visual term at ``T``
(optionally ``latency_frames`` camera periods late). The largest stable ``s`` is found
by a log scan and bisection.

Noise and latency
-----------------
`noise_latency_study` runs each controller in the pybullet plant over a grid of pixel
noise (``sensing.pixel_noise_std``) and camera latency (``sensing.camera_latency_frames``)
with model features (the ideal projection at the true joints; pixel rendering is not what
it tests, and costs 9-83 ms a frame), everything else as configured.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from scipy.integrate import solve_ivp

from .checks import final_window_max, final_window_median, summarize
from .config import ExperimentConfig, check_file_kind, load_config, read_yaml
from .errors import ConfigError, SimulationInputError, VslibError, refuse_string
from .experiments import build_point_system
from .kernels import compiled
from .ode import Radau
from .plant_pybullet import SensingOptions, simulate_pybullet
from .robots import PaperArm
from .simulate import (
    ExactPlant,
    assemble_result,
    check_start,
    check_system,
    resolve_duration,
    run_sampled,
    simulate,
)

__all__ = [
    "READINGS",
    "HYBRID_MODE",
    "DEFAULT_JOINT_PERIOD",
    "LATE_WINDOW_S",
    "joint_loop_torque",
    "AnalogJointLoopPlant",
    "run_hybrid",
    "simulate_hybrid",
    "reading_record",
    "timing_study",
    "timing_summary",
    "config_chart",
    "linearized_loop",
    "multirate_poles",
    "max_stable_visual_scale",
    "stability_chart",
    "TIMING_GRIDS",
    "TimingGrids",
    "ChartGrid",
    "NoiseLatencyGrid",
    "load_timing_grids",
    "noise_latency_study",
]

#: The readings of `timing_study`, in the order they are drawn (notebook 06's contract).
READINGS = (
    "continuous",
    "full_hold_literal",
    "hybrid_15ms",
    "hybrid_10ms",
    "full_hold_rescaled",
    "pybullet_hybrid_15ms",
    "pybullet_rescaled",
)
#: Extra readings `timing_study` can add (``extra_readings``): the joint loop closed in
#: continuous time (an analog servo drive) with the visual term held at 15 ms / 10 ms; and
#: the 1 kHz joint loop with every gain times ``hybrid_gain_scale`` (a damping the servo
#: rate keeps stable), exact plant and pybullet.
EXTRA_READINGS = (
    "hybrid_15ms_analog",
    "hybrid_10ms_analog",
    "hybrid_15ms_scaled",
    "pybullet_hybrid_15ms_scaled",
)
#: The last seconds of a run of `noise_latency_study` over which the error it holds is
#: taken (our choice: a quarter of the 8 s runs, 133 camera periods).
LATE_WINDOW_S = 2.0
#: ``mode`` of a hybrid run with the exact plant.
HYBRID_MODE = "hybrid"
#: The servo period of the joint loop (s): 1 kHz, our choice (a common servo rate, and
#: pybullet's physics step).
DEFAULT_JOINT_PERIOD = 1e-3

_NUMERIC_ERRORS = (ArithmeticError, ValueError, np.linalg.LinAlgError)
_DATA = Path(__file__).resolve().parent.parent / "data"


def joint_loop_torque(ctrl, q, qd):
    """The joint-loop part ``G(q) - K1 qd`` of a controller's torque at the readings.

    ``ctrl.joint_torque`` when the controller has it (`vslib.control`), else
    ``ctrl.gravity(q) - ctrl.K1 @ qd``.

    Raises
    ------
    VslibError
        For a controller with neither (no joint loop to run at the servo rate).
    """
    method = getattr(ctrl, "joint_torque", None)
    if method is not None:
        return method(q, qd, check=False)
    if hasattr(ctrl, "gravity") and hasattr(ctrl, "K1"):
        return ctrl.gravity(q) - ctrl.K1 @ qd
    raise VslibError(
        f"controller: {type(ctrl).__name__} has no joint_torque(q, qd) (nor gravity and K1):"
        " the multi-rate loop cannot split its torque"
    )


def _period_ticks(camera_period, joint_period):
    if joint_period == 0:
        return 0
    if not (math.isfinite(joint_period) and joint_period > 0):
        raise SimulationInputError(
            f"joint_period: must be positive and finite (or 0: continuous), got {joint_period}"
        )
    ticks = round(camera_period / joint_period)
    if ticks < 1 or abs(ticks * joint_period - camera_period) > 1e-9 * max(1.0, camera_period):
        raise SimulationInputError(
            f"joint_period: the camera period {camera_period} s is not a multiple of"
            f" {joint_period} s"
        )
    return ticks


class AnalogJointLoopPlant(ExactPlant):
    """The exact model with the joint loop closed in continuous time (an analog servo
    drive): between camera instants ``H qdd + C qd + G = G_c(q) - K1 qd + tau_visual`` with
    ``tau_visual`` held, integrated by scipy's implicit ``Radau`` (`vslib.ode.Radau`; the
    loop is stiff: ``lambda(H^-1 K1)`` is about 2e5 1/s for the paper's arm and gains).

    `run_hybrid` with ``joint_period = 0`` calls `hold_visual`; `actuate` (the whole
    torque held, as `ExactPlant`) is kept for `vslib.simulate.run_sampled`.
    """

    mode = HYBRID_MODE

    def __init__(self, system, rtol=1e-8, atol=1e-10):
        super().__init__(system)
        self.rtol, self.atol = float(rtol), float(atol)

    def hold_visual(self, visual, period, joint_law):
        """Advance ``period`` seconds with ``visual`` held and ``joint_law(q, qd)`` live.

        For the paper's arm with numba installed, the accelerations are the compiled
        `vslib.robots.paper_arm_accelerations` (`vslib.kernels`), which equal
        ``forward_dynamics`` to rounding at a fraction of its cost
        (``benchmarks/bench_ode.py``); a non-finite one raises ``FloatingPointError``, as
        numpy does in the solver here.
        """
        arm, n = self.system.arm, self.q.size
        accelerations = compiled("accelerations") if isinstance(arm, PaperArm) else None

        if accelerations is None:

            def rhs(_t, x):
                q, qd = x[:n], x[n:]
                tau = joint_law(q, qd) + visual
                return np.concatenate([qd, arm.forward_dynamics(q, qd, tau, check=False)])

        else:
            constants = arm.dynamics_constants

            def rhs(_t, x):
                tau = joint_law(x[:3], x[3:]) + visual
                a1, a2, a3 = accelerations(
                    x[1], x[2], x[3], x[4], x[5], tau[0], tau[1], tau[2], constants
                )
                if not (math.isfinite(a1) and math.isfinite(a2) and math.isfinite(a3)):
                    raise FloatingPointError("non-finite joint accelerations")
                return np.array([x[3], x[4], x[5], a1, a2, a3])

        with np.errstate(over="raise", invalid="raise", divide="raise", under="ignore"):
            solution = solve_ivp(
                rhs,
                (0.0, period),
                np.concatenate([self.q, self.qd]),
                method=Radau,
                rtol=self.rtol,
                atol=self.atol,
            )
        if solution.status != 0:
            raise ArithmeticError(f"the implicit solver failed: {solution.message}")
        self.q, self.qd = solution.y[:n, -1].copy(), solution.y[n:, -1].copy()


def run_hybrid(system, plant, duration, joint_period=DEFAULT_JOINT_PERIOD):
    """The multi-rate loop: joint loop every ``joint_period``, camera loop every
    ``system.sampling_period``, for any `vslib.protocols.Plant`.

    At each camera instant ``t_k = k T``: read the true state (stop if not finite), read
    the sensors (`Plant.sense`, which may stop the run), log, store a frame if the policy
    wants it, evaluate the control law (38) and the adaptive law (46) on the readings
    (`vslib.simulate.sampling_instant`), split the torque into its joint part
    ``G(q) - K1 qd`` (`joint_loop_torque`) and its visual part, and apply the whole torque
    for the first servo tick. At each of the other ``T / joint_period - 1`` ticks: read the
    joints (``plant.sense_joints(t, q, qd)`` when the plant has it, e.g. encoders and
    differenced velocities in pybullet; the true state otherwise), recompute the joint
    part there and apply it plus the held visual part. The estimate advances by
    ``T dtheta_hat/dt`` per camera period.

    Parameters
    ----------
    system : ServoSystem
    plant : Plant
        Fresh, at the system's initial state. ``joint_period = 0`` needs a plant with
        ``hold_visual(visual, period, joint_law)`` (`AnalogJointLoopPlant`).
    duration : float
        Seconds; ``floor(duration / T)`` camera periods.
    joint_period : float
        The servo period (s), dividing ``T``; ``T`` reproduces
        `vslib.simulate.run_sampled` exactly; 0 closes the joint loop in continuous time.

    Returns
    -------
    t, states, frames, status, message, applied
        As `vslib.simulate.run_sampled`: logged at the camera instants; ``applied`` is the
        torque handed to the plant right after each instant.
    """
    ctrl = system.controller
    period = system.sampling_period
    ticks = _period_ticks(period, joint_period)
    if ticks == 0 and not hasattr(plant, "hold_visual"):
        raise SimulationInputError(
            f"joint_period: 0 (a continuous joint loop) needs a plant with hold_visual;"
            f" {type(plant).__name__} has none (use AnalogJointLoopPlant)"
        )
    read_joints = getattr(plant, "sense_joints", None)

    def joint_law(q, qd):
        return joint_loop_torque(ctrl, q, qd)

    def hold(plant, tau, reading, t, period):
        with np.errstate(all="ignore"):
            visual = tau - joint_law(reading.q, reading.qd)
        return tau, _advance(plant, tau, visual, joint_law, read_joints, t, period, ticks)

    return run_sampled(system, plant, duration, hold=hold)


def _advance(plant, tau, visual, joint_law, read_joints, t, period, ticks):
    """One camera period of the plant: the servo ticks (or the analog loop); a stop or None."""
    try:
        if ticks == 0:
            plant.hold_visual(visual, period, joint_law)
            return None
        tick = period / ticks
        plant.actuate(tau, tick)
        for j in range(1, ticks):
            q, qd = plant.state()
            if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
                return "non_finite", f"non-finite state at t = {t + j * tick:.4g} s (servo tick)"
            if read_joints is not None:
                q, qd = read_joints(t + j * tick, q, qd)
            with np.errstate(all="ignore"):
                torque = joint_law(q, qd) + visual
            if not np.all(np.isfinite(torque)):
                return "non_finite", f"non-finite joint torque at t = {t + j * tick:.4g} s"
            plant.actuate(torque, tick)
    except _NUMERIC_ERRORS as error:
        return "non_finite", f"the plant blew up after t = {t:.4g} s: {error}"
    return None


def simulate_hybrid(
    system,
    duration=None,
    joint_period=DEFAULT_JOINT_PERIOD,
    camera_period=None,
    plant="exact",
    sensing=None,
    seed=0,
):
    """A multi-rate run (`run_hybrid`) as a `vslib.simulate.SimulationResult`.

    Parameters
    ----------
    system : ServoSystem
    duration : float, optional
        Seconds; default the system's sampled duration (as `vslib.simulate.simulate`).
    joint_period : float
        Servo period (s) of the joint loop ``G(q) - K1 qd``; 0: continuous (exact plant
        only, `AnalogJointLoopPlant`).
    camera_period : float, optional
        The camera period (s) at which the visual term and the adaptive law are evaluated
        and held; default ``system.sampling_period``.
    plant : {"exact", "pybullet"}
        The exact model (`vslib.simulate.ExactPlant`, RK4 with ``system.substeps`` substeps
        per servo tick) or `vslib.plant_pybullet.PybulletPlant` (whose physics step must
        divide ``joint_period``).
    sensing : SensingOptions, optional
        pybullet only; default ideal sensing with model features.
    seed : int
        Seed of the pixel noise (pybullet).

    Returns
    -------
    SimulationResult
        ``mode`` ``"hybrid"`` (exact plant) or a `vslib.plant_pybullet.PybulletResult`
        of mode ``"pybullet"``; ``info`` adds ``loop``, ``joint_period_s`` and
        ``camera_period_s``. Logged at the camera instants; in pybullet the sensor log is
        that of the camera instants too, and ``info["torque_saturated_samples"]`` counts
        servo ticks at which a torque limit cut the torque.
    """
    check_system(system)
    if camera_period is not None:
        camera_period = float(camera_period)
        if not (math.isfinite(camera_period) and camera_period > 0):
            raise SimulationInputError(f"camera_period: must be positive, got {camera_period}")
        system = dataclasses.replace(system, sampling_period=camera_period)
    joint_period = float(joint_period)
    _period_ticks(system.sampling_period, joint_period)
    duration = resolve_duration(system, "sampled", duration)
    extra = {
        "loop": "hybrid",
        "joint_period_s": joint_period,
        "camera_period_s": system.sampling_period,
    }
    if plant == "pybullet":
        if joint_period == 0:
            raise SimulationInputError("joint_period: 0 (continuous) is for the exact plant only")
        sensing = SensingOptions.ideal() if sensing is None else sensing
        result = simulate_pybullet(
            system,
            duration=duration,
            sensing=sensing,
            seed=seed,
            loop=lambda s, p, d: run_hybrid(s, p, d, joint_period),
            joint_period=joint_period,
        )
        result.info.update(extra)
        return result
    if plant != "exact":
        raise SimulationInputError(f"plant: must be 'exact' or 'pybullet', got {plant!r}")
    check_start(system)
    start = time.perf_counter()
    exact = AnalogJointLoopPlant(system) if joint_period == 0 else ExactPlant(system)
    t, states, frames, status, message, applied = run_hybrid(system, exact, duration, joint_period)
    wall = time.perf_counter() - start
    # as `vslib.simulate.simulate`: the exact plant applies the law's torque as it is, and
    # tau is recomputed from the logged states (equal to round-off)
    del applied
    result = assemble_result(system, frames, t, states, status, message, HYBRID_MODE, wall)
    result.info.update(extra)
    return result


# -- the readings side by side -------------------------------------------------------------
def reading_record(system, result, description="", label=None, gain_scale=1.0):
    """What `timing_study` keeps of one run: strict-JSON-able numbers (None where a run
    has none), the words ``description`` and a short ``label`` (for a legend), the factor
    ``gain_scale`` of the gains over the configuration's (1: the literal gains), and the
    arrays ``t`` (s) and ``image_error`` (the worst feature's, px).

    ``status`` is that of `vslib.checks.summarize` (``converged``, ``not_converged`` or
    the stop status); ``time_to_1px_s`` the time from which the error stays below 1 px.
    """
    record = summarize(system, result)
    t = np.asarray(result.t, dtype=float)
    error = result.image_error.max(axis=1) if t.size else np.zeros(0)
    return {
        "status": record["status"],
        "simulator_status": result.status,
        "message": result.message,
        "time_to_1px_s": record["time_to_1px_s"],
        "final_error_px": record["final_error_px"],
        "duration_s": float(t[-1]) if t.size else 0.0,
        "wall_time_s": float(result.wall_time_s),
        "torque_saturated_samples": result.info.get("torque_saturated_samples"),
        "description": description,
        "label": description if label is None else label,
        "gain_scale": float(gain_scale),
        "t": t,
        "image_error": np.asarray(error, dtype=float),
    }


def timing_study(
    config,
    duration=None,
    pybullet=True,
    joint_period=DEFAULT_JOINT_PERIOD,
    features="model",
    extra_readings=(),
    seed=0,
    hybrid_gain_scale=None,
):
    """The readings of the paper's timing side by side, on one configuration (points).

    ``continuous``
        The literal gains in continuous time (`vslib.simulate.simulate`).
    ``full_hold_literal``
        The literal gains, the whole law held at the camera period (diverges).
    ``hybrid_15ms``, ``hybrid_10ms``
        The literal gains, the joint loop ``G(q) - K1 qd`` every ``joint_period`` (1 kHz),
        the visual term and the adaptive law held at 15 ms and at 10 ms (`simulate_hybrid`).
    ``full_hold_rescaled``
        Every gain times ``sampled.gain_scale``, the whole law held (today's sampled mode).
    ``pybullet_hybrid_15ms``, ``pybullet_rescaled``
        The hybrid 15 ms reading and the rescaled full hold in the pybullet plant with the
        configuration's sensing (encoders, differenced velocities, latency, torque
        limits) but ``features`` (default ``"model"``: the ideal projection, no
        rendering). ``None`` when ``pybullet`` is False.

    Parameters
    ----------
    config : str, Path or ExperimentConfig
        A points experiment (e.g. ``data/experiments/one_point.yaml``) with a ``sensing``
        section for the pybullet readings.
    duration : float, optional
        Seconds of every run; default the configuration's ``sampled.duration``.
    pybullet : bool
        Run the two pybullet readings (needs the ``pybullet`` extra).
    joint_period : float
        The servo period (s) of the hybrid readings.
    features : {"model", "rendered"}
        How the pybullet readings measure the image.
    extra_readings : sequence of str
        Of `EXTRA_READINGS`: the analog joint loop (``joint_period = 0``), the scaled
        gains under the 1 kHz joint loop.
    seed : int
        Pixel-noise seed of the pybullet runs.
    hybrid_gain_scale : float, optional
        The gain scale of the ``*_scaled`` readings; default ``hybrid_gain_scale`` of
        ``data/timing.yaml``.

    Returns
    -------
    dict
        One entry per reading of `READINGS` (then ``extra_readings``), each a
        `reading_record` (``status``, ``time_to_1px_s``, ``final_error_px``, ..., arrays
        ``t`` and ``image_error``), or None for a reading not run.
    """
    cfg = config if isinstance(config, ExperimentConfig) else load_config(config)
    refuse_string(extra_readings, "extra_readings")
    unknown = [name for name in extra_readings if name not in EXTRA_READINGS]
    if unknown:
        raise ConfigError(f"extra_readings: unknown {unknown}; known {list(EXTRA_READINGS)}")
    system = build_point_system(cfg)
    duration = float(cfg.sampled.duration if duration is None else duration)
    scale = cfg.sampled.gain_scale
    rescaled = system.with_gains(scale)
    out = {}
    out["continuous"] = reading_record(
        system,
        simulate(system, "continuous", duration),
        "literal gains, continuous law",
        "continuous law",
    )
    out["full_hold_literal"] = reading_record(
        system,
        simulate(system, "sampled", duration),
        f"literal gains, whole law held {system.sampling_period * 1e3:g} ms",
        f"whole law held {system.sampling_period * 1e3:g} ms",
    )
    servo = f"joint loop {joint_period * 1e3:g} ms"
    for name, period in (("hybrid_15ms", 0.015), ("hybrid_10ms", 0.010)):
        run = simulate_hybrid(system, duration, joint_period, camera_period=period)
        out[name] = reading_record(
            system,
            run,
            f"literal gains, joint loop every {joint_period * 1e3:g} ms, visual term and"
            f" adaptive law held {period * 1e3:g} ms",
            f"{servo}, visual held {period * 1e3:g} ms",
        )
    out["full_hold_rescaled"] = reading_record(
        rescaled,
        simulate(rescaled, "sampled", duration),
        f"gains x {scale:g}, whole law held {system.sampling_period * 1e3:g} ms",
        f"gains x {scale:g}, whole law held {system.sampling_period * 1e3:g} ms",
        gain_scale=scale,
    )
    out["pybullet_hybrid_15ms"] = out["pybullet_rescaled"] = None
    if pybullet:
        sensing = SensingOptions.from_config(cfg.sensing, features=features)
        run = simulate_hybrid(
            system, duration, joint_period, 0.015, plant="pybullet", sensing=sensing, seed=seed
        )
        out["pybullet_hybrid_15ms"] = reading_record(
            system,
            run,
            f"pybullet ({features} features, config sensing): literal gains, joint loop every"
            f" {joint_period * 1e3:g} ms, visual term and adaptive law held 15 ms",
            f"pybullet: {servo}, visual held 15 ms",
        )
        run = simulate_pybullet(rescaled, duration=duration, sensing=sensing, seed=seed)
        out["pybullet_rescaled"] = reading_record(
            rescaled,
            run,
            f"pybullet ({features} features, config sensing): gains x {scale:g}, whole law"
            f" held {system.sampling_period * 1e3:g} ms",
            f"pybullet: gains x {scale:g}, whole law held {system.sampling_period * 1e3:g} ms",
            gain_scale=scale,
        )
    if hybrid_gain_scale is None:
        hybrid_gain_scale = load_timing_grids().hybrid_gain_scale
    scaled = system.with_gains(float(hybrid_gain_scale))
    for name in extra_readings:
        if name.endswith("_analog"):
            period = 0.015 if name == "hybrid_15ms_analog" else 0.010
            run = simulate_hybrid(system, duration, 0.0, camera_period=period)
            words = (
                f"literal gains, joint loop in continuous time, visual term and adaptive law"
                f" held {period * 1e3:g} ms"
            )
            label = f"continuous joint loop, visual held {period * 1e3:g} ms"
            out[name] = reading_record(system, run, words, label)
            continue
        pybullet_run = name.startswith("pybullet")
        sensing = (
            SensingOptions.from_config(cfg.sensing, features=features) if pybullet_run else None
        )
        run = simulate_hybrid(
            scaled,
            duration,
            joint_period,
            0.015,
            plant="pybullet" if pybullet_run else "exact",
            sensing=sensing,
            seed=seed,
        )
        where = f"pybullet ({features} features, config sensing): " if pybullet_run else ""
        words = (
            f"{where}gains x {hybrid_gain_scale:g}, joint loop every {joint_period * 1e3:g} ms,"
            " visual term and adaptive law held 15 ms"
        )
        label = f"{'pybullet: ' if pybullet_run else ''}gains x {hybrid_gain_scale:g}, {servo}"
        out[name] = reading_record(
            scaled, run, words, label + ", visual held 15 ms", gain_scale=hybrid_gain_scale
        )
    return out


# -- the linearized multi-rate loop (python-control) ----------------------------------------
def _scalar_gain(K1, n):
    K1 = np.asarray(K1, dtype=float)
    return float(K1) * np.eye(n) if K1.ndim == 0 else K1


def linearized_loop(system, q=None, step=1e-6):
    """``(H, P)`` of the loop linearized at ``q``: the inertia and the stiffness of the
    visual term, ``P = -d tau_visual / dq`` with the image at ``q``.

    At the goal (``dy = 0``) the visual torque of (38) is ``-A_hat^T B dy`` to first order
    and ``dy = A dq / cz`` (Eq. (13)), so ``P = sum_s A_hat_s^T B A_s / cz_s`` (``A_hat``
    from the estimate, not symmetric in general). Computed by central differences of the
    controller's `torque_split` with the estimate ``system.theta_hat0`` (the paper's
    estimate moves little; ``P`` is what the held visual term feeds back).

    Parameters
    ----------
    system : ServoSystem
    q : array_like, optional
        The configuration; default ``system.q0`` (pass the goal's joints, e.g.
        ``config.joints.desired``).
    step : float
        Difference step (rad).

    Returns
    -------
    H : ndarray, shape (n, n)
    P : ndarray, shape (n, n)
    """
    ctrl, n = system.controller, system.arm.n
    q = np.array(system.q0 if q is None else q, dtype=float)
    theta_hat = np.asarray(system.theta_hat0, dtype=float)
    zero = np.zeros(n)

    def visual(x):
        image, _ = system.measure(x)
        return ctrl.torque_split(x, zero, image, theta_hat)[1]

    P = np.empty((n, n))
    for j in range(n):
        shift = np.zeros(n)
        shift[j] = step
        P[:, j] = -(visual(q + shift) - visual(q - shift)) / (2.0 * step)
    return system.arm.inertia(q), P


def _inner_lifted(H, K1, camera_period, joint_period):
    """``(F, G)``: the state ``x = (dq, dqd)`` over one camera period under the joint
    loop ``u = -K1 dqd + v`` with ``v`` held: ``x+ = F x + G v`` (python-control)."""
    import control  # python-control costs about 1.2 s to import: only here

    n = H.shape[0]
    Hinv = np.linalg.inv(H)
    A = np.block([[np.zeros((n, n)), np.eye(n)], [np.zeros((n, n)), np.zeros((n, n))]])
    B = np.vstack([np.zeros((n, n)), Hinv])
    C = np.hstack([np.zeros((n, n)), np.eye(n)])  # the joint loop reads qd
    if joint_period == 0:
        closed = control.ss(A - B @ K1 @ C, B, np.eye(2 * n), np.zeros((2 * n, n)))
        sampled = control.sample_system(closed, camera_period, method="zoh")
        return np.asarray(sampled.A), np.asarray(sampled.B)
    ticks = _period_ticks(camera_period, joint_period)
    plant = control.ss(A, B, np.vstack([np.eye(2 * n), C]), np.zeros((3 * n, n)))
    discrete = control.sample_system(plant, joint_period, method="zoh")
    gain = np.hstack([np.zeros((n, 2 * n)), K1])  # u = v - K1 qd, from the outputs (x, qd)
    inner = control.feedback(discrete, control.ss([], [], [], gain, dt=joint_period))
    A_in, B_in = np.asarray(inner.A), np.asarray(inner.B)
    F = np.linalg.matrix_power(A_in, ticks)
    G = sum(np.linalg.matrix_power(A_in, i) for i in range(ticks)) @ B_in
    return F, G


def _outer_matrix(F, G, P, scale, latency_frames):
    """The closed camera loop ``v_k = -scale P dq_{k - latency}`` on the augmented state
    ``(x_k, dq_{k-1}, ..., dq_{k-latency})``."""
    n = P.shape[0]
    size = 2 * n + n * latency_frames
    M = np.zeros((size, size))
    M[: 2 * n, : 2 * n] = F
    delayed = slice(0, n) if latency_frames == 0 else slice(size - n, size)
    M[: 2 * n, delayed] -= scale * G @ P
    if latency_frames:
        M[2 * n : 3 * n, :n] = np.eye(n)  # dq_{k} becomes dq_{k-1}
        for i in range(1, latency_frames):
            rows = slice(2 * n + i * n, 2 * n + (i + 1) * n)
            M[rows, 2 * n + (i - 1) * n : 2 * n + i * n] = np.eye(n)
    return M


def _null_count(P):
    values = np.linalg.svd(P, compute_uv=False)
    return int(np.sum(values <= 1e-9 * max(float(values.max(initial=0.0)), 1e-300)))


def _spectral_radius(M, ignore):
    """Largest ``|z|`` of ``M`` after dropping the ``ignore`` eigenvalues nearest 1 (the
    directions the image does not see keep a pole at 1: no stiffness there)."""
    poles = np.linalg.eigvals(M)
    if ignore:
        order = np.argsort(np.abs(poles - 1.0))
        if np.all(np.abs(poles[order[:ignore]] - 1.0) < 1e-6):
            poles = poles[order[ignore:]]
    return float(np.abs(poles).max()) if poles.size else 0.0


def multirate_poles(H, K1, P, camera_period, joint_period, scale=1.0, latency_frames=0):
    """Poles of the linearized multi-rate loop over one camera period.

    The damping loop ``H dq'' = -K1 dq' + v`` discretized at ``joint_period`` (zero-order
    hold; 0: continuous), lifted over the camera period with ``v`` held, closed by
    ``v = -scale P dq`` read ``latency_frames`` camera periods late. ``joint_period =
    camera_period`` is the full hold of `vslib.checks.hold_stability`.

    Returns
    -------
    ndarray
        The poles (the loop is stable when every one lies inside the unit circle, but for
        one pole at 1 per direction that ``P`` does not see).
    """
    n = H.shape[0]
    K1 = _scalar_gain(K1, n)
    F, G = _inner_lifted(H, K1, camera_period, joint_period)
    return np.linalg.eigvals(_outer_matrix(F, G, P, scale, int(latency_frames)))


def _joint_loop_stable(H, K1, joint_period):
    if joint_period == 0:
        return True
    lam = np.linalg.eigvals(np.linalg.solve(H, K1))
    return bool(np.all(np.abs(1.0 - joint_period * lam) < 1.0))


def max_stable_visual_scale(
    H, K1, P, camera_period, joint_period, latency_frames=0, low=1e-6, high=1e6
):
    """The largest ``s`` such that the visual gains times every ``s' <= s`` keep the
    linearized multi-rate loop stable (`multirate_poles`): 0 when the joint loop alone is
    unstable at ``joint_period``; ``high`` when every scanned scale is stable.

    A log scan of ``[low, high]`` (10 points per decade), then a bisection in ``log s``
    between the last stable and the first unstable scale (relative width 1e-6).
    """
    n = H.shape[0]
    K1 = _scalar_gain(K1, n)
    if not _joint_loop_stable(H, K1, joint_period):
        return 0.0
    F, G = _inner_lifted(H, K1, camera_period, joint_period)
    ignore = _null_count(P)  # one pole at 1 per unseen direction, latency or not

    def stable(s):
        return _spectral_radius(_outer_matrix(F, G, P, s, int(latency_frames)), ignore) < 1.0

    scales = np.logspace(math.log10(low), math.log10(high), 10 * round(math.log10(high / low)) + 1)
    last = 0.0
    for s in scales:
        if not stable(s):
            break
        last = s
    else:
        return float(high)
    if last == 0.0:
        return 0.0
    a, b = math.log(last), math.log(s)
    while b - a > 1e-6:
        middle = 0.5 * (a + b)
        a, b = (middle, b) if stable(math.exp(middle)) else (a, middle)
    return float(math.exp(a))


def stability_chart(
    system,
    K1_values,
    periods,
    joint_period=DEFAULT_JOINT_PERIOD,
    q=None,
    latency_frames=0,
    visual_scale=1.0,
    marks=None,
):
    """The largest stable visual-gain scale of the linearized multi-rate loop over the
    damping ``K1`` and the camera period, with the system's own point marked.

    Parameters
    ----------
    system : ServoSystem
        Its arm, controller (``B``, the estimate) and sampling period; ``K1 I`` replaces
        the controller's damping at each chart point.
    K1_values : array_like
        Scalar dampings (N m s/rad).
    periods : array_like
        Camera periods (s).
    joint_period : float or None
        The servo period (s) of the joint loop; 0: continuous (analog); None: the whole law
        held at the camera period (today's sampled mode).
    q : array_like, optional
        Where to linearize (`linearized_loop`); default ``system.q0``.
    latency_frames : int
        Camera frames of latency of the visual term.
    visual_scale : float
        The scale judged: ``stable`` is ``max_visual_scale > visual_scale`` (1: the
        system's own ``B``).
    marks : list of dict, optional
        Points to mark, each ``{"label", "K1", "period"}`` and optionally
        ``"visual_scale"``; default the system's ``K1`` (its first diagonal entry) at its
        sampling period.

    Returns
    -------
    dict
        ``K1 (nK,)``, ``periods (nT,)``, ``max_visual_scale (nK, nT)``, ``stable (nK, nT)``,
        ``joint_loop_stable (nK, nT)``, ``joint_period``, ``latency_frames``,
        ``visual_scale``, ``q`` and ``marks`` (each with its ``max_visual_scale`` and
        ``stable``).
    """
    K1_values = np.atleast_1d(np.asarray(K1_values, dtype=float))
    periods = np.atleast_1d(np.asarray(periods, dtype=float))
    if np.any(K1_values <= 0) or np.any(periods <= 0) or not np.all(np.isfinite(periods)):
        raise SimulationInputError("K1_values, periods: must be positive and finite")
    H, P = linearized_loop(system, q)
    n = H.shape[0]

    def inner(period):
        return period if joint_period is None else float(joint_period)

    def scale_at(K1, period):
        return max_stable_visual_scale(H, K1 * np.eye(n), P, period, inner(period), latency_frames)

    table = np.array([[scale_at(K1, period) for period in periods] for K1 in K1_values])
    joint_ok = np.array(
        [[_joint_loop_stable(H, K1 * np.eye(n), inner(p)) for p in periods] for K1 in K1_values]
    )
    if marks is None:
        K1_own = float(np.asarray(system.controller.K1)[0, 0])
        marks = [
            {
                "label": f"this system: K1 = {K1_own:g}, T = {system.sampling_period * 1e3:g} ms",
                "K1": K1_own,
                "period": float(system.sampling_period),
            }
        ]
    marked = []
    for mark in marks:
        entry = dict(mark)
        entry.setdefault("visual_scale", float(visual_scale))
        entry["max_visual_scale"] = scale_at(float(entry["K1"]), float(entry["period"]))
        entry["stable"] = bool(entry["max_visual_scale"] > entry["visual_scale"])
        marked.append(entry)
    return {
        "K1": K1_values,
        "periods": periods,
        "max_visual_scale": table,
        "stable": table > visual_scale,
        "joint_loop_stable": joint_ok,
        "joint_period": joint_period,
        "latency_frames": int(latency_frames),
        "visual_scale": float(visual_scale),
        "q": np.asarray(system.q0 if q is None else q, dtype=float),
        "marks": marked,
    }


def timing_summary(study):
    """``{reading: {status, time_to_1px_s, final_error_px}}`` of a `timing_study`, strict
    JSON (None for a reading not run): the ``timing`` entry of notebook 06's summary."""
    keys = ("status", "time_to_1px_s", "final_error_px")
    return {
        name: None if record is None else {key: record[key] for key in keys}
        for name, record in study.items()
    }


def config_chart(config, joint_period=DEFAULT_JOINT_PERIOD, grids=None, latency_frames=0):
    """`stability_chart` of a points configuration on the grid of ``data/timing.yaml``,
    linearized at the goal (``joints.desired``), with two points marked: the paper's
    (the configured ``K1`` at the sampling period, the configured visual gains) and the
    rescaled gains of the sampled mode (``K1`` and the visual gains times
    ``sampled.gain_scale``).

    Parameters
    ----------
    config : str, Path or ExperimentConfig
    joint_period : float or None
        As `stability_chart` (None: the whole law held).
    grids : TimingGrids, optional
        Default `load_timing_grids`.
    latency_frames : int
    """
    cfg = config if isinstance(config, ExperimentConfig) else load_config(config)
    grids = load_timing_grids() if grids is None else grids
    system = build_point_system(cfg)
    K1 = float(np.asarray(system.controller.K1)[0, 0])
    period = float(system.sampling_period)
    scale = float(cfg.sampled.gain_scale)
    marks = [
        {
            "label": f"paper: K1 = {K1:g}, T = {period * 1e3:g} ms",
            "K1": K1,
            "period": period,
        },
        {
            "label": f"rescaled: K1 = {K1 * scale:g}, visual gains x {scale:g}",
            "K1": K1 * scale,
            "period": period,
            "visual_scale": scale,
        },
    ]
    return stability_chart(
        system,
        grids.stability_chart.K1,
        grids.stability_chart.periods,
        joint_period=joint_period,
        q=np.asarray(cfg.joints.desired, dtype=float),
        latency_frames=latency_frames,
        marks=marks,
    )


# -- noise and latency in the pybullet plant ------------------------------------------------
class _Grids(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ChartGrid(_Grids):
    """``stability_chart`` of ``data/timing.yaml``: a log grid of ``K1`` and camera periods."""

    K1_min: float = Field(gt=0)
    K1_max: float = Field(gt=0)
    K1_count: int = Field(ge=1, le=200)
    camera_periods_ms: list[float] = Field(min_length=1, max_length=200)

    @property
    def K1(self):
        """The dampings (N m s/rad), log-spaced."""
        return np.logspace(math.log10(self.K1_min), math.log10(self.K1_max), self.K1_count)

    @property
    def periods(self):
        """The camera periods (s)."""
        return 1e-3 * np.asarray(self.camera_periods_ms, dtype=float)


class NoiseLatencyGrid(_Grids):
    """``noise_latency`` of ``data/timing.yaml``."""

    pixel_noise_std: list[float] = Field(min_length=1, max_length=20)
    camera_latency_frames: list[int] = Field(min_length=1, max_length=20)
    duration: float = Field(gt=0, le=60)


class TimingGrids(_Grids):
    """The whole of ``data/timing.yaml`` (`load_timing_grids`)."""

    joint_period: float = Field(gt=0, le=1)
    hybrid_gain_scale: float = Field(gt=0, le=1)
    stability_chart: ChartGrid
    noise_latency: NoiseLatencyGrid


#: The grids file of notebook 06.
TIMING_GRIDS = _DATA / "timing.yaml"


def load_timing_grids(path=TIMING_GRIDS):
    """The grids of ``data/timing.yaml`` as a frozen `TimingGrids`.

    Raises
    ------
    ConfigError
        ``file: dotted.key: message`` for a missing or unknown key or a bad value.
    """
    path = Path(path)
    raw, _ = read_yaml(path, what="a timing-grids file")
    check_file_kind(raw, path, "a timing-grids file")
    try:
        grids = TimingGrids.model_validate(raw)
    except ValidationError as error:
        problem = error.errors(include_url=False)[0]
        key = ".".join(str(part) for part in problem["loc"])
        raise ConfigError(f"{path}: {key}: {problem['msg']}") from None
    values = grids.noise_latency
    if any(v < 0 for v in values.pixel_noise_std) or any(
        v < 0 for v in values.camera_latency_frames
    ):
        raise ConfigError(f"{path}: noise_latency: noise and latency must be >= 0")
    if grids.stability_chart.K1_max < grids.stability_chart.K1_min:
        raise ConfigError(f"{path}: stability_chart.K1_max: must be >= K1_min")
    return grids


def _controller_factories(controllers):
    """``{label: system -> system}`` from names, callables or a mapping."""
    refuse_string(controllers, "controllers", "a list or mapping of controllers")
    if isinstance(controllers, dict):
        items = list(controllers.items())
    else:
        items = []
        for entry in controllers:
            if isinstance(entry, str):
                items.append((entry, entry))
            elif callable(entry):
                items.append((getattr(entry, "__name__", "controller"), entry))
            else:
                items.append(tuple(entry))
    factories = {}
    for label, factory in items:
        if factory == "adaptive":
            factories[str(label)] = lambda system: system
        elif callable(factory):
            factories[str(label)] = factory
        else:
            raise ConfigError(
                f"controllers: {label!r}: only 'adaptive' is known by name here; pass other"
                " controllers as {label: callable(system) -> system}, e.g. a system with"
                " another controller (dataclasses.replace(system, controller=...))"
            )
    if not factories:
        raise ConfigError("controllers: give at least one")
    return factories


def noise_latency_study(
    config,
    noise_levels_px,
    latencies_frames,
    controllers=("adaptive",),
    duration=None,
    reading="rescaled",
    joint_period=DEFAULT_JOINT_PERIOD,
    features="model",
    seed=0,
    gain_scale=None,
    late_window_s=None,
):
    """Final error, the error held at the end, and time to 1 px against pixel noise and
    camera latency, per controller, in the pybullet plant.

    Every other sensing option is the configuration's (encoders, differenced velocities,
    torque limits); the image is the ideal projection with ``features="model"``
    (rendering is not what this tests). One run per (controller, noise, latency), all with
    the pixel-noise ``seed``: a noisy run's numbers are one draw, not a distribution.

    Parameters
    ----------
    config : str, Path or ExperimentConfig
        A points experiment with a ``sensing`` section.
    noise_levels_px : sequence of float
        ``sensing.pixel_noise_std`` values (px).
    latencies_frames : sequence of int
        ``sensing.camera_latency_frames`` values.
    controllers : sequence or dict
        ``"adaptive"`` (the system of the configuration), callables ``system -> system``
        or ``{label: callable}``; resolved at call time, so controllers added later
        (frozen estimate, calibrated, classical IBVS) plug in as factories.
    duration : float, optional
        Seconds per run; default ``sampled.duration``.
    reading : {"rescaled", "hybrid"}
        ``"rescaled"``: the whole law held at the sampling period (today's sampled mode);
        ``"hybrid"``: the joint loop every ``joint_period`` (`run_hybrid`).
    gain_scale : float, optional
        Every gain times this; default ``sampled.gain_scale`` for ``"rescaled"`` and 1
        (the literal gains) for ``"hybrid"``.
    joint_period : float
        The servo period of the hybrid reading.
    features : {"model", "rendered"}
    seed : int
    late_window_s : float, optional
        The last seconds of each run over which ``late_median_error_px`` is taken;
        default `LATE_WINDOW_S`.

    Returns
    -------
    dict
        ``noise_levels_px (nN,)``, ``latencies_frames (nL,)``, ``controllers`` (labels),
        ``final_error_px (nC, nN, nL)`` (the last sample: one noise draw),
        ``late_median_error_px (nC, nN, nL)`` (the median over the last
        ``late_window_s``: the level the run holds, `vslib.checks.final_window_median`),
        ``time_to_1px_s (nC, nN, nL)`` (NaN where the error never stays below 1 px),
        ``status`` (nested lists), ``records`` (one strict-JSON-able dict per run),
        ``reading``, ``duration_s``, ``late_window_s``.
    """
    if reading not in ("rescaled", "hybrid"):
        raise ConfigError(f"reading: must be 'rescaled' or 'hybrid', got {reading!r}")
    cfg = config if isinstance(config, ExperimentConfig) else load_config(config)
    noise = np.asarray(noise_levels_px, dtype=float).reshape(-1)
    latency = np.asarray(latencies_frames).reshape(-1)
    if np.any(noise < 0) or np.any(latency < 0) or np.any(latency != np.round(latency)):
        raise ConfigError("noise_levels_px, latencies_frames: must be >= 0 (latency integers)")
    latency = latency.astype(int)
    factories = _controller_factories(controllers)
    duration = float(cfg.sampled.duration if duration is None else duration)
    base = build_point_system(cfg)
    if gain_scale is None:
        gain_scale = cfg.sampled.gain_scale if reading == "rescaled" else 1.0
    if float(gain_scale) != 1.0:
        base = base.with_gains(float(gain_scale))
    late_window = float(LATE_WINDOW_S if late_window_s is None else late_window_s)
    if not (math.isfinite(late_window) and late_window > 0):
        raise ConfigError(f"late_window_s: must be positive and finite, got {late_window_s}")
    shape = (len(factories), noise.size, latency.size)
    final = np.full(shape, np.nan)
    late = np.full(shape, np.nan)
    below = np.full(shape, np.nan)
    statuses = [[[None] * latency.size for _ in noise] for _ in factories]
    records = []
    for c, (label, factory) in enumerate(factories.items()):
        system = factory(base)
        for i, sigma in enumerate(noise):
            for j, frames in enumerate(latency):
                sensing = SensingOptions.from_config(
                    cfg.sensing,
                    features=features,
                    pixel_noise_std=float(sigma),
                    camera_latency_frames=int(frames),
                )
                if reading == "rescaled":
                    run = simulate_pybullet(system, duration=duration, sensing=sensing, seed=seed)
                else:
                    run = simulate_hybrid(
                        system, duration, joint_period, plant="pybullet", sensing=sensing, seed=seed
                    )
                record = summarize(system, run)
                window = final_window_max(run.t, run.image_error) if run.t.size else None
                held = None
                if run.t.size:
                    held = final_window_median(run.t, run.image_error, late_window)
                    late[c, i, j] = held
                    held = held if math.isfinite(held) else None  # strict JSON
                statuses[c][i][j] = record["status"]
                if record["final_error_px"] is not None:
                    final[c, i, j] = record["final_error_px"]
                if record["time_to_1px_s"] is not None:
                    below[c, i, j] = record["time_to_1px_s"]
                records.append(
                    {
                        "controller": label,
                        "pixel_noise_std": float(sigma),
                        "camera_latency_frames": int(frames),
                        "status": record["status"],
                        "time_to_1px_s": record["time_to_1px_s"],
                        "final_error_px": record["final_error_px"],
                        "final_window_max_px": window,
                        "late_median_error_px": held,
                        "message": run.message,
                    }
                )
    return {
        "noise_levels_px": noise,
        "latencies_frames": latency,
        "controllers": list(factories),
        "final_error_px": final,
        "late_median_error_px": late,
        "time_to_1px_s": below,
        "status": statuses,
        "records": records,
        "reading": reading,
        "gain_scale": float(gain_scale),
        "duration_s": duration,
        "late_window_s": late_window,
        "seed": int(seed),
    }
