"""Build closed-loop systems from validated experiment configurations (Sec. V).

`vslib.config` reads and checks the YAML files in ``data/experiments``; this module turns
one into the objects of the library: the arm, the true camera, the feature model, the
controller with the paper's gains and the initial estimate.
"""

from __future__ import annotations

import numpy as np

from .camera import Camera, intrinsic_matrix
from .config import load_config
from .control import LineController, PointController
from .estimation import make_policy
from .gains import as_gain
from .lines import LineFeature
from .points import PointFeature
from .robots import PaperArm, Puma560
from .systems import LineServoSystem, PointServoSystem

__all__ = [
    "ROBOT_MODELS",
    "make_robot",
    "make_camera",
    "build_point_system",
    "build_line_system",
]

#: Robot constructors by the names used in the configuration files.
ROBOT_MODELS = {"paper_arm": PaperArm, "puma560": Puma560}


def make_robot(name):
    """The robot model called ``name`` in a configuration."""
    try:
        return ROBOT_MODELS[name]()
    except KeyError:
        raise ValueError(f"unknown robot {name!r} (known: {sorted(ROBOT_MODELS)})") from None


def make_camera(camera_config):
    """The true `Camera` of a configuration's ``camera.true`` section."""
    intrinsics = camera_config["intrinsics"]
    T_ec = np.eye(4)
    T_ec[:3, :3] = camera_config["T_ec"]["rotation"]
    T_ec[:3, 3] = camera_config["T_ec"]["translation"]
    return Camera(
        intrinsics["au"],
        intrinsics["av"],
        intrinsics["u0"],
        intrinsics["v0"],
        T_ec,
        width=camera_config["width"],
        height=camera_config["height"],
        skew=intrinsics.get("skew", 0.0),
    )


def _estimated_intrinsics(estimate):
    """``K_hat`` of a configuration's ``camera.initial_estimate`` section."""
    intrinsics = estimate["intrinsics"]
    return intrinsic_matrix(
        intrinsics["au"],
        intrinsics["av"],
        intrinsics["u0"],
        intrinsics["v0"],
        intrinsics.get("skew", 0.0),
    )


def _run_settings(config, policy=None):
    """Start state, frame policy and timing shared by every servo system."""
    joints, frames = config["joints"], config["frames"]
    return {
        "q0": joints["initial"].copy(),
        "qd0": joints["initial_velocity"].copy(),
        "policy": make_policy(
            policy or frames["policy"],
            frames["k"],
            spacing=frames["spacing"],
            threshold=frames["threshold"],
            when_full=frames["when_full"],
        ),
        "sampling_period": config["sampling_period"],
        "image_margin": config["image_margin"],
        "name": config["experiment"],
        "substeps": config["sampled"]["substeps"],
    }


def build_point_system(config, policy=None, gain_scale=1.0):
    """A `PointServoSystem` from a configuration (a path or a validated dict).

    Parameters
    ----------
    config : str, Path or dict
        An experiment file of ``data/experiments`` or the output of `load_config`.
    policy : str, optional
        Override the frame-selection policy (``"time"`` or ``"motion"``).
    gain_scale : float, optional
        Multiply all four gains by this (see `PointServoSystem.with_gains`).

    Returns
    -------
    PointServoSystem
    """
    if not isinstance(config, dict):
        config = load_config(config)
    arm = make_robot(config["robot"])
    camera = make_camera(config["camera"]["true"])
    points = config["features"]["points"]["true"]
    feature = PointFeature(arm, n_points=points.shape[0], fixed_sign=np.sign(camera.pz))
    theta = feature.true_parameters(camera.M, points)
    estimate = config["camera"]["initial_estimate"]
    K_hat = _estimated_intrinsics(estimate)
    theta_hat0 = feature.initial_estimate(
        K_hat, estimate["T_ce"], config["features"]["points"]["initial_estimate"]
    )
    joints = config["joints"]
    yd = np.array([camera.project(arm.fkine(joints["desired"]), x)[0] for x in points])
    gains = config["gains"]
    controller = PointController(feature, yd, gains["K1"], gains["B"], gains["K3"], gains["Gamma"])
    system = PointServoSystem(
        arm=arm,
        camera=camera,
        points=points,
        controller=controller,
        theta=theta,
        theta_hat0=theta_hat0,
        **_run_settings(config, policy),
    )
    return system.with_gains(gain_scale) if gain_scale != 1.0 else system


# -- line features (Sec. V.C) ---------------------------------------------------------
def build_line_system(
    config, policy=None, gain_scale=1.0, parameterization=None, flip_measurement_sign=False
):
    """A `vslib.lines.LineServoSystem` from a configuration with ``features.lines``.

    The sign rule of `vslib.lines`: the true line's direction is oriented so that the
    measured ``n(q0) = b / |b|`` agrees with the model, ``n(q0) . b_hat(q0, theta_hat0) > 0``;
    ``nd`` is the true line's normal at the desired joints with the same orientation.

    Parameters
    ----------
    config : str, Path or dict
    policy : str, optional
        Override the frame-selection policy.
    gain_scale : float, optional
        Multiply all four gains by this.
    parameterization : {"paper", "minimal"}, optional
        Override the configuration's parameterization (``Gamma`` must then be a scalar or
        a vector written for the new size).
    flip_measurement_sign : bool, optional
        Measure ``-n`` (and ``-nd``) instead: the sign rule violated on purpose, to show
        what happens. ``theta`` stays the truth of the rule's convention, so ``V`` and the
        (73) check do not describe that run.

    Raises
    ------
    SingularEstimateError
        If the truth oriented by the rule has a fixed parameter of the sign opposite to
        the estimate's (no estimate with the fixed value can reach it).
    """
    if not isinstance(config, dict):
        config = load_config(config)
    lines = config["features"]["lines"]
    parameterization = parameterization or lines["parameterization"]
    arm = make_robot(config["robot"])
    camera = make_camera(config["camera"]["true"])
    feature = LineFeature(arm, parameterization, fixed=lines["fixed_parameter"])
    estimate = config["camera"]["initial_estimate"]
    K_hat = _estimated_intrinsics(estimate)
    line_hat = lines["initial_estimate"]
    theta_hat0 = feature.initial_estimate(
        K_hat, estimate["T_ce"], line_hat["point"], line_hat["direction"]
    )
    joints = config["joints"]
    point = lines["true"]["point"].copy()
    direction = lines["true"]["direction"] / np.linalg.norm(lines["true"]["direction"])
    b_hat0 = feature.b(joints["initial"], theta_hat0)
    if camera.project_line(arm.fkine(joints["initial"]), point, direction) @ b_hat0 < 0:
        direction = -direction  # rule 1: the measurement agrees with the model at the start
    theta = feature.true_parameters(camera.M, point, direction)
    nd = camera.project_line(arm.fkine(joints["desired"]), point, direction)
    if flip_measurement_sign:
        direction, nd = -direction, -nd
    gains = config["gains"]
    Gamma = gains["Gamma"]
    if Gamma.shape[0] != feature.n_params:
        raw = np.asarray(config["gains_raw"]["Gamma"], dtype=float)
        Gamma = as_gain(raw, feature.n_params, "Gamma")
    controller = LineController(feature, nd, gains["K1"], gains["B"], gains["K3"], Gamma)
    system = LineServoSystem(
        arm=arm,
        camera=camera,
        line_point=point,
        line_direction=direction,
        controller=controller,
        theta=theta,
        theta_hat0=theta_hat0,
        **_run_settings(config, policy),
        min_chord_px=lines["min_chord_px"],
    )
    return system.with_gains(gain_scale) if gain_scale != 1.0 else system
