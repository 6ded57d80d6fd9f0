"""The pybullet plant and its closed loop: the sampled loop of `vslib.simulate` with
pybullet's state, the rendered camera, the vision of `vslib.vision` and the sensing
models of `vslib.plant_pybullet.sensing` (see the package docstring).
"""

from __future__ import annotations

import collections
import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import DegenerateLineError, SimulationInputError
from ..imagelines import chord_length, image_line_segment, line_errors, orient_normal
from ..processes import run_side_by_side
from ..simulate import (
    SensorReading,
    SimulationResult,
    assemble_result,
    check_seed,
    check_start,
    check_system,
    resolve_duration,
    run_sampled,
)
from ..systems import LineServoSystem
from ..vision import BlobTracker, FeatureLostError, LineTracker
from .scene import LINE_COLOUR, POINT_COLOURS, Scene
from .sensing import SensingOptions, Sensors, sensing_record

__all__ = [
    "PybulletResult",
    "PybulletPlant",
    "PointMeasurement",
    "LineMeasurement",
    "measurement_for",
    "simulate_pybullet",
    "run_sensing_variants",
]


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
        """Simulated time over wall time (None for a run with no finite sample)."""
        if self.t.size == 0:
            return None
        return float(self.t[-1] / self.wall_time_s) if self.wall_time_s > 0 else math.inf


class PointMeasurement:
    """Point features from the image: one `BlobTracker` per marker (colour ``s``)."""

    kind = "point"
    behind = "a point is behind the camera"
    left = "a point left the image"

    @staticmethod
    def capture(scene, windows=False):
        """The image the trackers read: the whole camera image, or with ``windows`` only
        the markers' windows (`Scene.render_markers`; ``SensingOptions.render_windows``)."""
        return scene.render_markers() if windows else scene.render()

    def __init__(self, system, tracker_options):
        self.trackers = [
            BlobTracker(POINT_COLOURS[s % len(POINT_COLOURS)], **tracker_options)
            for s in range(system.points.shape[0])
        ]

    def detect(self, rgb):
        """``(S, 2)`` centroids (px); raises `FeatureLostError`."""
        return np.array([tracker.measure(rgb) for tracker in self.trackers])

    perturb = None  # Gaussian noise on each coordinate (`Sensors.image`)


class LineMeasurement:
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

    @staticmethod
    def capture(scene, windows=False):
        """The image the tracker reads: the whole camera image (a bar crosses the view,
        so ``windows`` is not used)."""
        return scene.render()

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
        normal = normals[0]
        segment = image_line_segment(normal, self.width, self.height)
        if segment is None:
            return normals
        across = normal[:2] / math.hypot(normal[0], normal[1])
        ends = segment + rng.normal(0.0, std, 2)[:, None] * across[None, :]
        line = np.cross(np.r_[ends[0], 1.0], np.r_[ends[1], 1.0])
        line /= np.linalg.norm(line)
        return (line if line @ normal > 0 else -line)[None, :]


def measurement_for(system, tracker_options):
    """The measurement object of a system: `LineMeasurement` or `PointMeasurement`."""
    if isinstance(system, LineServoSystem):
        return LineMeasurement(system, tracker_options)
    return PointMeasurement(system, tracker_options)


class PybulletPlant:
    """The pybullet plant behind the sampled loop of `vslib.simulate.run_sampled`
    (`vslib.protocols.Plant`): pybullet's state, the rendered camera and the sensing
    models; it keeps the sensor log of the run.

    ``joint_period`` (default the sampling period) is the period of the joint readings:
    the multi-rate loop of `vslib.multirate` reads the joints every ``joint_period``
    (`sense_joints`, and `sense` at the camera instants; velocities are differenced over
    it) and applies torques held for ``joint_period``; `actuate` holds ``tau`` for the
    physics steps of the ``period`` it is given.
    """

    mode = "pybullet"

    def __init__(self, system, scene, sensing, seed=0, tracker_options=None, joint_period=None):
        period = system.sampling_period
        self.physics_dt = scene.physics_dt
        self.physics_steps = self._steps(period, "sampling_period")
        joint_period = period if joint_period is None else float(joint_period)
        self._steps(joint_period, "joint_period")
        self.system, self.scene, self.sensing = system, scene, sensing
        self.measurement = measurement_for(system, tracker_options or {})
        self.sensors = Sensors(sensing, joint_period, system.q0, np.random.default_rng(seed))
        self.limits = sensing.torque_limits
        self.saturated = 0  # samples at which a torque limit cut the controller's torque
        self.log = collections.defaultdict(list)
        scene.reset(system.q0, system.qd0)

    def _steps(self, period, key):
        steps = round(period / self.physics_dt)
        if abs(steps * self.physics_dt - period) > 1e-9 or steps < 1:
            raise SimulationInputError(
                f"{key}: {period} s is not a multiple of the physics step {self.physics_dt} s"
            )
        return steps

    def state(self):
        return self.scene.joint_state()

    def sense_joints(self, t, q, qd):
        """The joint readings ``(q_measured, qd_measured)`` alone (encoders and velocity
        estimate, no image), between camera instants of the multi-rate loop."""
        return self.sensors.joints(q, qd)

    def sense(self, t, q, qd):
        system, measurement, log = self.system, self.measurement, self.log
        true_image, true_depth = system.measure(q)
        stop = None
        if self.sensing.features == "model":
            if np.any(true_depth <= 0):
                stop = ("behind_camera", measurement.behind)
            elif system.image_clearance(true_image) < 0:
                stop = ("left_image", measurement.left)
            captured = true_image
        else:
            tick = time.perf_counter()
            rgb = measurement.capture(self.scene, self.sensing.render_windows)
            tock = time.perf_counter()
            try:
                captured = measurement.detect(rgb)
            except FeatureLostError as error:
                stop = ("feature_lost", str(error))
            log["render_ms"].append(1e3 * (tock - tick))
            log["detect_ms"].append(1e3 * (time.perf_counter() - tock))
        if stop is not None:
            return SensorReading(q, q, qd, true_image, (stop[0], f"{stop[1]} at t = {t:.4g} s"))
        q_measured, qd_measured = self.sensors.joints(q, qd)
        used, q_capture = self.sensors.image(q_measured, captured, measurement.perturb)
        log["q_measured"].append(q_measured)
        log["qd_measured"].append(qd_measured)
        log["y_measured"].append(used.ravel())
        if self.sensing.features == "rendered":
            log["y_detected"].append(captured.ravel())
            log["y_true_capture"].append(true_image.ravel())
        return SensorReading(q_capture, q_measured, qd_measured, used)

    def actuate(self, tau, period):
        if self.limits is not None:
            # a physical actuator limit, not a hidden divergence: counted and reported
            self.saturated += int(np.any(np.abs(tau) > self.limits))
            tau = np.clip(tau, -self.limits, self.limits)
        steps = (
            self.physics_steps
            if period == self.system.sampling_period
            else self._steps(period, "period")
        )
        self.scene.step(tau, steps)
        return tau


def _run(system, duration, sensing, scene, seed, tracker_options, loop=None, joint_period=None):
    check_start(system)
    plant = PybulletPlant(system, scene, sensing, seed, tracker_options, joint_period)
    loop = run_sampled if loop is None else loop
    start = time.perf_counter()
    t, states, frames, status, message, applied = loop(system, plant, duration)
    wall = time.perf_counter() - start
    base = assemble_result(system, frames, t, states, status, message, "pybullet", wall, applied)
    result = PybulletResult(**{f.name: getattr(base, f.name) for f in dataclasses.fields(base)})
    n, size, log = system.arm.n, system.feature.n_errors, plant.log
    count = result.t.size  # samples dropped as non-finite drop their sensor rows too
    result.q_measured = np.array(log["q_measured"]).reshape(-1, n)[:count]
    result.qd_measured = np.array(log["qd_measured"]).reshape(-1, n)[:count]
    result.y_measured = np.array(log["y_measured"]).reshape(-1, size)[:count]
    result.y_detected = np.array(log["y_detected"]).reshape(-1, size)[:count]
    result.y_true_capture = np.array(log["y_true_capture"]).reshape(-1, size)[:count]
    result.render_ms = np.array(log["render_ms"])[:count]
    result.detect_ms = np.array(log["detect_ms"])[:count]
    result.info.update(
        {
            "plant": "pybullet",
            "physics_dt": scene.physics_dt,
            "sensing": sensing_record(sensing),
            "realtime_factor": result.realtime_factor,
            "feature": plant.measurement.kind,
            "image_size": [system.camera.width, system.camera.height],
            "torque_saturated_samples": plant.saturated,
        }
    )
    return result


def simulate_pybullet(
    system,
    duration=None,
    sensing=None,
    scene=None,
    seed=0,
    tracker_options=None,
    loop=None,
    joint_period=None,
):
    """Run the closed loop with the pybullet plant and return a `PybulletResult`.

    Parameters
    ----------
    system : PointServoSystem or LineServoSystem
        The same object `vslib.simulate.simulate` takes (rescale its gains with
        ``system.with_gains(config.sampled.gain_scale)``, or build it with
        ``build_system(config, gain_scale=config.sampled.gain_scale)``: the literal gains
        are unstable under a hold for this light arm, see
        `vslib.checks.damping_loop_poles`). A line
        system's line is rendered as a bar and measured by `vslib.vision.LineTracker`
        with the sign rule of `vslib.lines` (`LineMeasurement`).
    duration : float, optional
        Simulated time (s); the run has ``floor(duration / T)`` control periods. Default
        the system's ``sampled_duration`` (or ``duration``), as for sampled mode.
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
    loop : callable, optional
        ``loop(system, plant, duration)`` with the return values of
        `vslib.simulate.run_sampled` (the default); `vslib.multirate` passes its
        multi-rate loop.
    joint_period : float, optional
        The plant's joint-reading period (`PybulletPlant`); default the sampling period.

    Returns
    -------
    PybulletResult
        ``mode`` is ``"pybullet"``.
    """
    check_system(system)
    check_seed(seed)
    duration = resolve_duration(system, "pybullet", duration)
    sensing = SensingOptions.ideal(features="rendered") if sensing is None else sensing
    if not isinstance(sensing, SensingOptions):
        raise SimulationInputError(
            f"sensing: expected SensingOptions, got {type(sensing).__name__} (a configuration's"
            " sensing section: SensingOptions.from_config(config.sensing))"
        )
    own_scene = scene is None
    if own_scene:
        scene = Scene.for_system(system)
    else:
        _check_scene(scene, system)
    try:
        return _run(
            system, duration, sensing, scene, seed, tracker_options or {}, loop, joint_period
        )
    finally:
        if own_scene:
            scene.close()


def _check_scene(scene, system):
    """Refuse a scene that is closed, or that was not built for ``system``'s arm and kind
    of feature (a line system in a points scene ran until the line was "lost")."""
    if getattr(scene, "client", None) is None:
        raise SimulationInputError(
            "scene: it is closed (a with block closes it); build another with"
            " Scene.for_system(system)"
        )
    lines = isinstance(system, LineServoSystem)
    count = 0 if lines else system.feature.n_points
    points = len(scene.point_bodies)
    if scene.n != system.arm.n or points != count or (lines and not scene.line_bodies):
        raise SimulationInputError(
            f"scene: built for a {scene.n}-joint arm with {points} point(s)"
            f" and {len(scene.line_bodies)} line(s), not for this system ({system.arm.n} joints,"
            f" {'a line' if lines else f'{count} point(s)'}): use Scene.for_system(system)"
        )


def _run_variant(system, duration, sensing, seed):
    """One run in a worker process, in its own scene (`run_sensing_variants`)."""
    return simulate_pybullet(system, duration=duration, sensing=sensing, seed=seed)


def run_sensing_variants(system, variants, duration=None, seed=0, processes=None):
    """`simulate_pybullet` of ``system`` once per sensing option, ``processes`` runs at a
    time, each in its own process with its own `Scene` (a run is single-threaded, so
    two runs on two cores take the time of one).

    Parameters
    ----------
    system : PointServoSystem or LineServoSystem
        Sent to the workers by pickling (the same object for every run).
    variants : sequence of SensingOptions
        E.g. ``list(sensing_variants(full).values())``.
    duration : float, optional
        As in `simulate_pybullet` (default the system's sampled duration).
    seed : int, optional
        The pixel-noise seed of every run.
    processes : int, optional
        Worker processes (`vslib.processes.run_side_by_side`: a fresh interpreter each,
        safe from a Jupyter kernel's threads, that exits with its parent); 1 runs them one
        after the other in this process; None: `vslib.processes.default_processes`
        (``VSLIB_PROCESSES``, else the cores). As with any
        ``spawn`` pool, a script calls this under ``if __name__ == "__main__":`` (the
        workers import the script's main module); a notebook needs nothing.

    Returns
    -------
    list of PybulletResult
        In the order of ``variants``; each the same arrays as a `simulate_pybullet` run
        with that option in this process.

    Raises
    ------
    ConfigError
        For a ``processes`` that is not a positive integer (or a bad ``VSLIB_PROCESSES``).
    """
    calls = [
        (_run_variant, {"system": system, "duration": duration, "sensing": options, "seed": seed})
        for options in variants
    ]
    return run_side_by_side(calls, processes)
