"""Build closed-loop systems from validated experiment configurations (Sec. V).

`vslib.config` reads and checks the YAML files in ``data/experiments``; this module turns
one into the objects of the library: the arm, the true camera, the feature model, the
controller with the paper's gains and the initial estimate. `build_system` takes either
kind of file; `build_point_system` and `build_line_system` refuse the other kind.

What needs a built model is checked here, with errors that name the file and the key:

* the gains fit the feature: ``K1`` the robot, ``B`` and ``K3`` one feature's error (or
  all of them), ``Gamma`` the feature's own parameter count (so a line's ``Gamma`` is
  sized for the parameterization actually used), each finite and positive (definite);
* the features lie in front of the camera and inside the image (shrunk by
  ``image_margin``; for a line, a chord of at least ``min_chord_px``) at the initial
  joints and at the desired joints (the desired image is the projection there);
* the initial estimate gives a positive depth at the start, and the truth and the
  estimate agree on the sign of the fixed parameter.
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping
from contextlib import contextmanager

import numpy as np

from .camera import Camera, intrinsic_matrix
from .checks import identifiable_subspace
from .config import ExperimentConfig, load_config, validate_config
from .control import LineController, PointController
from .errors import ConfigError, GainError, VslibError
from .estimation import AdaptiveLaw, LeastSquaresLaw, feature_gain, make_policy, problem_gamma
from .excitation import NullSpaceExcitation
from .gains import as_gain
from .lines import LineFeature
from .points import PointFeature
from .robots import ROBOT_MODELS
from .simulate import step_problem
from .systems import LineServoSystem, PointServoSystem

__all__ = [
    "ROBOT_MODELS",
    "make_robot",
    "make_camera",
    "estimated_intrinsics",
    "build_system",
    "build_point_system",
    "build_line_system",
    "build_law",
]


def make_robot(name):
    """The robot model called ``name`` in a configuration (`vslib.robots.ROBOT_MODELS`)."""
    try:
        return ROBOT_MODELS[name]()
    except KeyError:
        raise ConfigError(
            f"robot: unknown robot {name!r} (known: {sorted(ROBOT_MODELS)})"
        ) from None


def make_camera(camera):
    """The true `Camera` of a configuration's ``camera.true`` section (`TrueCamera`)."""
    intrinsics = camera.intrinsics
    return Camera(
        intrinsics.au,
        intrinsics.av,
        intrinsics.u0,
        intrinsics.v0,
        camera.T_ec.matrix(),
        width=camera.width,
        height=camera.height,
        skew=intrinsics.skew,
    )


def estimated_intrinsics(estimate):
    """``K_hat`` (3 x 3) of a configuration's ``camera.initial_estimate`` section (skew
    included): what the builders give `PointFeature.initial_estimate` and
    `LineFeature.initial_estimate`. ``K_hat @ estimate.T_ce[:3]`` is the estimate's
    projection matrix ``M_hat``.

    Examples
    --------
    >>> import os
    >>> here = os.path.dirname(__file__)
    >>> config = load_config(os.path.join(here, "..", "data", "experiments", "one_point.yaml"))
    >>> estimated_intrinsics(config.camera.initial_estimate).tolist()
    [[2000.0, 0.0, 300.0], [0.0, 2000.0, 300.0], [0.0, 0.0, 1.0]]
    """
    intrinsics = estimate.intrinsics
    return intrinsic_matrix(
        intrinsics.au, intrinsics.av, intrinsics.u0, intrinsics.v0, intrinsics.skew
    )


def _config(config, kind):
    """A validated `ExperimentConfig` of feature ``kind`` from a path, mapping or config."""
    if isinstance(config, Mapping):
        config = validate_config(config)
    elif not isinstance(config, ExperimentConfig):
        config = load_config(config)
    if kind is not None and config.kind != kind:
        builder = "build_point_system" if kind == "points" else "build_line_system"
        other = "build_line_system" if kind == "points" else "build_point_system"
        raise ConfigError(
            f"{config.source}: features: {builder} needs features.{kind}, but this is a"
            f" {config.kind} experiment (features.{config.kind}): use {other} or build_system"
        )
    return config


@contextmanager
def _naming(config, key, what=""):
    """Re-raise a model error (same type) with the file and the key in its message."""
    try:
        yield
    except ConfigError:
        raise
    except VslibError as exc:
        raise type(exc)(f"{config.source}: {key}: {what}{exc}") from exc


def _checked_gains(config, feature, note=""):
    """The gains as written, after checking them against the feature's sizes."""
    gains = config.gains
    checks = (
        ("K1", lambda value, name: as_gain(value, feature.n, name)),
        ("B", lambda value, name: as_gain(value, feature.error_size, name)),
        ("K3", lambda value, name: feature_gain(value, feature, name)),
        ("Gamma", lambda value, name: as_gain(value, feature.n_params, name)),
    )
    for name, check in checks:
        try:
            check(getattr(gains, name), f"gains.{name}")
        except GainError as exc:
            extra = note if name == "Gamma" else ""
            raise ConfigError(f"{config.source}: {exc}{extra}") from None
    return gains.K1, gains.B, gains.K3, gains.Gamma


def _run_settings(config, policy=None):
    """Start state, frame policy and timing shared by every servo system."""
    joints, frames = config.joints, config.frames
    return {
        "q0": np.array(joints.initial),
        "qd0": np.array(joints.initial_velocity),
        "policy": make_policy(
            policy or frames.policy,
            frames.k,
            spacing=frames.spacing,
            threshold=frames.threshold,
            when_full=frames.when_full,
        ),
        "sampling_period": config.sampling_period,
        "image_margin": config.image_margin,
        "name": config.experiment,
        "substeps": config.sampled.substeps,
        "duration": config.duration,
        "sampled_duration": config.sampled.duration,
    }


def _check_view(config, system, q, key, when):
    """The features are in front of the camera and inside the image at joints ``q``."""
    camera = system.camera
    with np.errstate(all="ignore"):
        image, depth = system.measure(q)
    lines = config.kind == "lines"
    what = "the line's point" if lines else "feature point"
    for index, value in enumerate(np.atleast_1d(depth)):
        if not value > 0:
            label = what if lines else f"{what} {index + 1}"
            raise ConfigError(
                f"{config.source}: {key}: {label} is behind the camera {when} (depth {value:.3g} m)"
            )
    clearance = system.image_clearance(image) if np.all(np.isfinite(image)) else -np.inf
    if not clearance >= 0:
        size = f"the {camera.width} x {camera.height} image (margin {config.image_margin:g} px)"
        if lines:
            chord = clearance + system.min_chord_px
            message = (
                f"the image line has a chord of {max(chord, 0.0):.1f} px inside {size} {when},"
                f" less than min_chord_px = {system.min_chord_px:g}"
            )
        else:
            inside = [camera.in_image(y, config.image_margin) for y in image]
            index = inside.index(False)
            u, v = image[index]
            message = (
                f"feature point {index + 1} projects to ({u:.1f}, {v:.1f}) px {when}, outside"
                f" {size}"
            )
        raise ConfigError(f"{config.source}: {key}: {message}")


def build_law(config, system):
    """The adaptive law of a configuration's ``estimator`` section for ``system``.

    ``gradient``: None (the controller keeps law (46) with ``gains.Gamma``).
    ``preconditioned``: law (46) with the diagonal ``Gamma`` of
    `vslib.estimation.problem_gamma` (``estimator.scaling``, ``estimator.gamma`` or the
    scalar ``gains.Gamma``; ``column_norms`` reads the regressor ``W`` of the frame at the
    initial joints). ``least_squares``: `vslib.estimation.LeastSquaresLaw` with that
    ``Gamma``, ``estimator.rate`` and ``estimator.rcond``.
    """
    estimator = config.estimator
    if estimator.kind == "gradient":
        return None
    feature = system.feature
    gamma = estimator.gamma if estimator.gamma is not None else float(config.gains.Gamma)
    image, _ = system.measure(system.q0)
    regressor, _ = feature.estimation_terms(system.q0, feature.check_measurement(image))
    with _naming(config, "estimator"):
        diagonal = problem_gamma(estimator.scaling, gamma, system.theta_hat0, regressor)
        if estimator.kind == "preconditioned":
            return AdaptiveLaw(diagonal, feature.n_params)
        return LeastSquaresLaw(diagonal, feature.n_params, estimator.rate, estimator.rcond)


def _identification(config, system):
    """The system with the configuration's estimator, excitation and (for the
    ``information`` policy) the identifiable subspace of the frame policy
    (`vslib.checks.identifiable_subspace`: random frames, under 0.1 s for experiment A and
    seconds for the PUMA, whose random poses often leave the image)."""
    law = build_law(config, system)
    if law is not None:
        system = system.with_law(law)
    if config.excitation is not None:
        excitation = config.excitation
        system = system.with_excitation(
            NullSpaceExcitation(excitation.amplitude, excitation.frequency, excitation.fade_out)
        )
    if system.policy.name == "information":
        frames = config.frames
        with _naming(config, "frames.policy"):
            subspace = identifiable_subspace(system)
        system = system.with_policy(
            make_policy("information", frames.k, threshold=frames.threshold, subspace=subspace)
        )
    return system


def _check_start(config, system):
    _check_view(config, system, system.q0, "joints.initial", "at the initial joints")
    _check_view(
        config,
        system,
        np.array(config.joints.desired),
        "joints.desired",
        "at the desired joints (the goal)",
    )
    depth_hat = np.atleast_1d(system.feature.depth(system.q0, system.theta_hat0))
    if not np.all(depth_hat > 0):
        raise ConfigError(
            f"{config.source}: camera.initial_estimate: the initial estimate gives a"
            f" non-positive depth ({np.min(depth_hat):.3g}) at the initial joints: the"
            " controller cannot start"
        )
    # the sampled and pybullet plants step whole periods: less than one is no run
    problem = step_problem(config.sampled.duration, config.sampling_period)
    if problem:
        if config.sampled.duration == config.duration:
            problem += " (sampled.duration is duration's value where the file leaves it out)"
        raise ConfigError(f"{config.source}: sampled.duration: {problem}")


def _scaled(system, gain_scale):
    """``system`` with its gains times ``gain_scale`` (itself where that is 1; a bool is
    no scale: `ServoSystem.with_gains` refuses it)."""
    unscaled = gain_scale == 1.0 and not isinstance(gain_scale, bool)
    return system if unscaled else system.with_gains(gain_scale)


def build_system(config, **options):
    """A point or line servo system, whichever the configuration describes.

    Parameters
    ----------
    config : str, Path, mapping or ExperimentConfig
    **options
        Passed to `build_point_system` (``policy``, ``gain_scale``, ``shared``) or
        `build_line_system` (``policy``, ``gain_scale``, ``parameterization``,
        ``flip_measurement_sign``).

    Raises
    ------
    TypeError
        For an option the builder of this kind of experiment does not take (``shared``
        for a line, ``parameterization`` for points), naming the option and the kind.
    """
    config = _config(config, None)
    builder = build_point_system if config.kind == "points" else build_line_system
    known = set(inspect.signature(builder).parameters) - {"config"}
    unknown = sorted(set(options) - known)
    if unknown:
        raise TypeError(
            f"build_system: {', '.join(unknown)}: not an option of {builder.__name__} (a"
            f" {config.kind} experiment); its options are {', '.join(sorted(known))}"
        )
    return builder(config, **options)


def build_point_system(config, policy=None, gain_scale=1.0, shared=True):
    """A `PointServoSystem` from a configuration with ``features.points``.

    Parameters
    ----------
    config : str, Path, mapping or ExperimentConfig
        An experiment file of ``data/experiments`` or the output of `load_config`.
    policy : str, optional
        Override the frame-selection policy (``"time"`` or ``"motion"``).
    gain_scale : float, optional
        Multiply all four gains by this (see `PointServoSystem.with_gains`).
    shared : bool, optional
        True (default): the points share one ``Omega``, ``chi`` (the paper's (92) layout,
        ``27 S + 11`` parameters). False: independent per-point parameters (``38 S``,
        `vslib.points.PointFeature` with ``shared=False``); ``Gamma`` must then be a
        scalar (a vector or matrix in the file is written for the shared layout). The
        same as True for one point.

    Returns
    -------
    PointServoSystem

    Raises
    ------
    ConfigError
        For a line experiment, gains that do not fit (a non-scalar ``Gamma`` with
        ``shared=False``), features out of view (see the module docstring); model errors
        (`SingularEstimateError`, ...) name the key too.
    """
    config = _config(config, "points")
    arm = make_robot(config.robot)
    camera = make_camera(config.camera.true)
    points = np.array(config.features.points.true)
    with _naming(config, "camera.true.T_ec"):
        feature = PointFeature(
            arm, n_points=points.shape[0], fixed_sign=np.sign(camera.pz), shared=shared
        )
        theta = feature.true_parameters(camera.M, points)
    estimate = config.camera.initial_estimate
    with _naming(config, "camera.initial_estimate"):
        theta_hat0 = feature.initial_estimate(
            estimated_intrinsics(estimate),
            estimate.T_ce,
            np.array(config.features.points.initial_estimate),
        )
    desired = config.joints.desired
    with _naming(config, "joints.desired", "the desired image: "):
        yd = np.array([camera.project(arm.fkine(desired), x)[0] for x in points])
    note = (
        ""
        if feature.shared
        else f" ({feature.n_params} = 38 S independent parameters with shared=False: use a"
        " scalar Gamma)"
    )
    controller = PointController(feature, yd, *_checked_gains(config, feature, note))
    system = PointServoSystem(
        arm=arm,
        camera=camera,
        points=points,
        controller=controller,
        theta=theta,
        theta_hat0=theta_hat0,
        **_run_settings(config, policy),
    )
    _check_start(config, system)
    system = _identification(config, system)
    return _scaled(system, gain_scale)


# -- line features (Sec. V.C) ---------------------------------------------------------
def build_line_system(
    config, policy=None, gain_scale=1.0, parameterization=None, flip_measurement_sign=False
):
    """A `vslib.systems.LineServoSystem` from a configuration with ``features.lines``.

    The sign rule of `vslib.lines`: the true line's direction is oriented so that the
    measured ``n(q0) = b / |b|`` agrees with the model, ``n(q0) . b_hat(q0, theta_hat0) > 0``;
    ``nd`` is the true line's normal at the desired joints with the same orientation.

    Parameters
    ----------
    config : str, Path, mapping or ExperimentConfig
    policy : str, optional
        Override the frame-selection policy.
    gain_scale : float, optional
        Multiply all four gains by this.
    parameterization : {"paper", "minimal"}, optional
        Override the configuration's parameterization (``Gamma`` must then be a scalar or
        a vector or matrix written for the new size).
    flip_measurement_sign : bool, optional
        Measure ``-n`` (and ``-nd``) instead: the sign rule violated on purpose, to show
        what happens. ``theta`` stays the truth of the rule's convention, so ``V`` and the
        (73) check do not describe that run.

    Raises
    ------
    ConfigError
        As `build_point_system`.
    SingularEstimateError
        If the truth oriented by the rule has a fixed parameter of the sign opposite to
        the estimate's (no estimate with the fixed value can reach it); the message names
        ``features.lines.true``.
    """
    config = _config(config, "lines")
    lines = config.features.lines
    parameterization = parameterization or lines.parameterization
    arm = make_robot(config.robot)
    camera = make_camera(config.camera.true)
    with _naming(config, "features.lines.fixed_parameter"):
        feature = LineFeature(arm, parameterization, fixed=lines.fixed_parameter)
    estimate = config.camera.initial_estimate
    line_hat = lines.initial_estimate
    with _naming(config, "features.lines.initial_estimate"):
        theta_hat0 = feature.initial_estimate(
            estimated_intrinsics(estimate),
            estimate.T_ce,
            np.array(line_hat.point),
            np.array(line_hat.direction),
        )
    joints = config.joints
    point = np.array(lines.true.point)
    direction = lines.true.direction / np.linalg.norm(lines.true.direction)
    with _naming(config, "joints.initial", "the true line at the initial joints: "):
        b_hat0 = feature.b(joints.initial, theta_hat0)
        if camera.project_line(arm.fkine(joints.initial), point, direction) @ b_hat0 < 0:
            direction = -direction  # rule 1: the measurement agrees with the model at the start
    with _naming(config, "features.lines.true"):
        theta = feature.true_parameters(camera.M, point, direction)
    with _naming(config, "joints.desired", "the desired image line: "):
        nd = camera.project_line(arm.fkine(joints.desired), point, direction)
    if flip_measurement_sign:
        direction, nd = -direction, -nd
    note = f" ({feature.n_params} parameters of the {parameterization!r} line parameterization)"
    controller = LineController(feature, nd, *_checked_gains(config, feature, note))
    system = LineServoSystem(
        arm=arm,
        camera=camera,
        line_point=point,
        line_direction=direction,
        controller=controller,
        theta=theta,
        theta_hat0=theta_hat0,
        **_run_settings(config, policy),
        min_chord_px=lines.min_chord_px,
    )
    _check_start(config, system)
    system = _identification(config, system)
    return _scaled(system, gain_scale)
