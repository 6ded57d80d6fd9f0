"""Experiment configuration files: read, validate, convert, fill defaults (Sec. V).

One YAML file per experiment (``data/experiments/*.yaml``) holds the paper's values of
Sec. V (gains, number of frames k, sampling period, true and initial intrinsics, the
initial estimates) and our documented choices where the paper is silent (camera mount,
feature positions, joint angles, frame selection). `load_config` reads such a file,
checks it against a fixed schema and returns a plain nested ``dict``:

* every array is a float ``ndarray`` of its exact shape;
* the gains ``K1`` (n, n), ``B`` (2, 2), ``K3`` (2, 2) and ``Gamma`` (m, m) are
  matrices (`gain_matrix`), the values as written are kept under ``gains_raw``;
* ``features`` holds either ``points`` or ``lines`` (Sec. V.C: one line, ``true`` and
  ``initial_estimate`` as ``point``/``direction``, plus ``parameterization``,
  ``fixed_parameter`` and ``min_chord_px``); for a line ``B`` and ``K3`` are 3 x 3 and
  ``Gamma`` is 107 x 107 (``"paper"``) or 53 x 53 (``"minimal"``);
* optional keys get their defaults; the whole ``sensing`` section (the pybullet
  plant's encoders, velocity estimate, pixel noise, camera latency and torque limits)
  is optional, with the defaults `SENSING_DEFAULTS`;
* ``camera.initial_estimate.rotation_defect`` records how far the 3x3 block of the
  initial ``T_ce`` is from a rotation: the paper's estimate has rows
  ``(-0.3, 0, 0.95)``, ``0.3**2 + 0.95**2 = 0.9925``, a defect of 0.0075.

Any unknown key, at any level, is an error, so that a typo never silently falls back
to a default. Errors are `ConfigError` and name the file and the dotted key path, e.g.
``one_point.yaml: gains.K1: must be positive, got -1``.

Two YAML 1.1 habits are handled on purpose: keys are read as written (PyYAML would
read the key ``true:`` as the boolean ``True``), and a number such as ``1e-5``, which
YAML 1.1 reads as a string, is refused with a hint to write ``1.0e-5``.
"""

from __future__ import annotations

import math
import numbers
import os
import re
from collections.abc import Mapping
from typing import Any, NoReturn

import numpy as np
import yaml

from .errors import ConfigError, GainError
from .gains import as_gain

__all__ = [
    "ROBOTS",
    "ROBOT_DOF",
    "ROTATION_TOL",
    "ESTIMATE_ROTATION_TOL",
    "FRAME_POLICIES",
    "WHEN_FULL_POLICIES",
    "IMAGE_DIM",
    "LINE_DIM",
    "LINE_PARAMETERS",
    "load_config",
    "validate_config",
    "gain_matrix",
    "check_rotation",
    "n_point_parameters",
    "SENSING_DEFAULTS",
]

#: Robot models a configuration may name (extend together with `ROBOT_DOF`).
ROBOTS = {"paper_arm", "puma560"}
#: Degrees of freedom of each robot in `ROBOTS`: the length of every joint vector.
ROBOT_DOF = {"paper_arm": 3, "puma560": 6}

#: Tolerance on ``max|R^T R - I|`` for true (model) rotations.
ROTATION_TOL = 1e-6
#: Tolerance for initial estimates: the paper's T-hat has a defect of 0.0075.
ESTIMATE_ROTATION_TOL = 0.05

#: How the k stored frames of Eq. (41) are picked during the motion.
FRAME_POLICIES = ("time", "motion")
#: What happens when k frames are stored and a new one qualifies.
WHEN_FULL_POLICIES = ("keep", "replace_oldest")

#: Dimension of one point's image error (u, v): the size of the gains B and K3.
IMAGE_DIM = 2
#: Dimension of one line's image error (the normal n): the size of B and K3 for lines.
LINE_DIM = 3
#: Estimated parameters of one line per parameterization (`vslib.lines`): 108 - 1, 54 - 1.
LINE_PARAMETERS = {"paper": 107, "minimal": 53}

# Relative tolerance on |G - G^T| / max|G| for a gain given as a full matrix.

# Keys that `validate_config` itself adds to its result. They are accepted (and
# recomputed) on input so that a validated config can be tweaked and validated again.
_DERIVED_TOP = ("gains_raw",)
_DERIVED_ESTIMATE = ("rotation_defect",)


def n_point_parameters(n_points):
    """Number of estimated parameters of the point controller for ``n_points`` points.

    ``cz [y;1] = Phi(q) phi`` (Eqs. (7)-(8)) is linear in 27 products ``Omega_ij x_k``
    per point, the 9 entries of ``Omega`` and the 3 of ``chi``; one parameter,
    ``M34``, is fixed by the scale (Eq. (9)): ``27 S + 12 - 1 = 27 S + 11``.

    Parameters
    ----------
    n_points : int
        Number of points S, at least 1.

    Returns
    -------
    int

    Examples
    --------
    >>> n_point_parameters(1)
    38
    """
    if isinstance(n_points, bool) or not isinstance(n_points, numbers.Integral) or n_points < 1:
        raise ConfigError(f"number of points must be a positive integer, got {n_points!r}")
    return 27 * int(n_points) + 11


def load_config(path):
    """Read, validate and convert an experiment YAML file.

    Parameters
    ----------
    path : str or os.PathLike
        The YAML file, e.g. ``data/experiments/one_point.yaml``.

    Returns
    -------
    dict
        The validated configuration (see the module docstring).

    Raises
    ------
    ConfigError
        If the file is not valid YAML or does not match the schema; the message names
        the file and the dotted key path.
    OSError
        If the file cannot be read.
    """
    source = os.fspath(path)
    with open(path, encoding="utf-8") as stream:
        try:
            # _ConfigLoader is a SafeLoader: no arbitrary Python objects.
            raw = yaml.load(stream, Loader=_ConfigLoader)
        except yaml.YAMLError as error:
            raise ConfigError(f"{source}: not valid YAML: {error}") from None
    return validate_config(raw, source=source)


def validate_config(raw, source="<dict>"):
    """Validate and convert an already-parsed experiment configuration.

    Parameters
    ----------
    raw : Mapping
        The parsed YAML (e.g. from ``yaml.safe_load``, or a validated config that a
        notebook has tweaked: the keys this function adds are recomputed).
    source : str, optional
        Name used at the start of error messages (the file name).

    Returns
    -------
    dict
        A new dict; it shares no mutable object with ``raw``.

    Raises
    ------
    ConfigError
        ``"<source>: <dotted.key.path>: <what is wrong>"``.
    """
    try:
        return _validate(raw)
    except ConfigError as error:
        raise ConfigError(f"{source}: {error}") from None


def gain_matrix(value, size, name):
    """Convert a gain to a symmetric positive-definite ``size`` x ``size`` matrix.

    Parameters
    ----------
    value : float or array_like
        A positive scalar (gives ``value * I``), a length-``size`` vector of positive
        entries (gives ``diag(value)``) or a symmetric positive-definite
        ``size`` x ``size`` matrix (returned, symmetrized to round-off).
    size : int
    name : str
        Used in error messages, e.g. ``"gains.K1"``.

    Returns
    -------
    ndarray, shape (size, size)

    Raises
    ------
    ConfigError
        If ``value`` is not finite, not positive (definite), or of another shape.

    Examples
    --------
    >>> gain_matrix(40, 3, "K1")
    array([[40.,  0.,  0.],
           [ 0., 40.,  0.],
           [ 0.,  0., 40.]])
    """
    if isinstance(size, bool) or not isinstance(size, numbers.Integral) or size < 1:
        raise ConfigError(f"{name}: gain size must be a positive integer, got {size!r}")
    array = _numeric_array(value, name)
    try:
        return as_gain(array, size, name)
    except GainError as exc:
        _fail(name, str(exc).removeprefix(f"{name}: "))


def check_rotation(R, name, tol):
    """Check that ``R`` is a rotation matrix to within ``tol``.

    Parameters
    ----------
    R : array_like, shape (3, 3)
    name : str
        Used in error messages.
    tol : float
        Largest accepted ``max|R^T R - I|``.

    Returns
    -------
    float
        The defect ``max|R^T R - I|``.

    Raises
    ------
    ConfigError
        If ``R`` is not a finite 3x3 array, its defect exceeds ``tol``, or
        ``det R <= 0``.

    Examples
    --------
    >>> defect = check_rotation([[-0.3, 0, 0.95], [0, -1, 0], [0.95, 0, 0.3]], "T_hat", 0.05)
    >>> round(defect, 6)
    0.0075
    """
    matrix = _float_array(R, name, (3, 3))
    defect = float(np.max(np.abs(matrix.T @ matrix - np.eye(3))))
    if defect > tol:
        _fail(name, f"not a rotation: max|R^T R - I| = {defect:.3g} > tolerance {tol:g}")
    determinant = float(np.linalg.det(matrix))
    if determinant <= 0:
        _fail(name, f"not a rotation: det R = {determinant:.3g} <= 0")
    return defect


# ---------------------------------------------------------------------------------
# The schema, section by section. Each helper takes the raw value and its dotted path
# and returns the converted value, or raises ConfigError("<path>: <message>").


def _validate(raw):
    top = _mapping(
        raw,
        "",
        allowed=(
            "experiment",
            "description",
            "robot",
            "camera",
            "features",
            "joints",
            "gains",
            "sampled",
            "sampling_period",
            "duration",
            "frames",
            "image_margin",
            "sensing",
        ),
        required=(
            "experiment",
            "robot",
            "camera",
            "features",
            "joints",
            "gains",
            "sampling_period",
            "duration",
            "frames",
        ),
        derived=_DERIVED_TOP,
    )
    robot = _choice(top["robot"], "robot", sorted(ROBOTS))
    if robot not in ROBOT_DOF:
        _fail("robot", f"no number of joints for {robot!r} in ROBOT_DOF")
    dof = ROBOT_DOF[robot]
    features = _features(top["features"], "features")
    if "lines" in features:
        lines = features["lines"]
        gains, gains_raw = _gains(
            top["gains"],
            "gains",
            dof,
            LINE_PARAMETERS[lines["parameterization"]],
            error_dim=LINE_DIM,
        )
    else:
        n_points = features["points"]["true"].shape[0]
        gains, gains_raw = _gains(top["gains"], "gains", dof, n_point_parameters(n_points))
    return {
        "experiment": _string(top["experiment"], "experiment"),
        "description": _string(top.get("description", ""), "description"),
        "robot": robot,
        "camera": _camera(top["camera"], "camera"),
        "features": features,
        "joints": _joints(top["joints"], "joints", robot, dof),
        "gains": gains,
        "gains_raw": gains_raw,
        "sampled": _sampled(
            top.get("sampled", {}), "sampled", _positive(top["duration"], "duration")
        ),
        "sampling_period": _positive(top["sampling_period"], "sampling_period"),
        "duration": _positive(top["duration"], "duration"),
        "frames": _frames(top["frames"], "frames"),
        "image_margin": _nonnegative(top.get("image_margin", 0.0), "image_margin"),
        "sensing": _sensing(top.get("sensing", {}), "sensing", robot, dof),
    }


def _camera(value, path):
    section = _mapping(value, path, allowed=("true", "initial_estimate"))
    return {
        "true": _true_camera(section["true"], _join(path, "true")),
        "initial_estimate": _estimated_camera(
            section["initial_estimate"], _join(path, "initial_estimate")
        ),
    }


def _true_camera(value, path):
    section = _mapping(value, path, allowed=("intrinsics", "width", "height", "T_ec"))
    return {
        "intrinsics": _intrinsics(section["intrinsics"], _join(path, "intrinsics")),
        "width": _positive_int(section["width"], _join(path, "width")),
        "height": _positive_int(section["height"], _join(path, "height")),
        "T_ec": _pose(section["T_ec"], _join(path, "T_ec")),
    }


def _estimated_camera(value, path):
    section = _mapping(value, path, allowed=("intrinsics", "T_ce"), derived=_DERIVED_ESTIMATE)
    transform_path = _join(path, "T_ce")
    transform = _float_array(section["T_ce"], transform_path, (4, 4))
    if not np.array_equal(transform[3], [0.0, 0.0, 0.0, 1.0]):
        _fail(transform_path, f"last row must be [0, 0, 0, 1], got {_show(transform[3])}")
    defect = check_rotation(transform[:3, :3], f"{transform_path}[:3, :3]", ESTIMATE_ROTATION_TOL)
    return {
        "intrinsics": _intrinsics(section["intrinsics"], _join(path, "intrinsics")),
        "T_ce": transform,
        "rotation_defect": defect,
    }


def _intrinsics(value, path):
    section = _mapping(
        value, path, allowed=("au", "av", "u0", "v0", "skew"), required=("au", "av", "u0", "v0")
    )
    return {
        "au": _positive(section["au"], _join(path, "au")),
        "av": _positive(section["av"], _join(path, "av")),
        "u0": _real(section["u0"], _join(path, "u0")),
        "v0": _real(section["v0"], _join(path, "v0")),
        "skew": _real(section.get("skew", 0.0), _join(path, "skew")),
    }


def _pose(value, path):
    section = _mapping(value, path, allowed=("rotation", "translation"))
    rotation_path = _join(path, "rotation")
    rotation = _float_array(section["rotation"], rotation_path, (3, 3))
    check_rotation(rotation, rotation_path, ROTATION_TOL)
    return {
        "rotation": rotation,
        "translation": _float_array(section["translation"], _join(path, "translation"), (3,)),
    }


# Feature kinds: each validates its own sub-mapping of ``features``. Lines and other
# kinds will be added here; ``points`` is required for now.
def _points(value, path):
    section = _mapping(value, path, allowed=("true", "initial_estimate"))
    true_points = _float_array(section["true"], _join(path, "true"), ("S", 3))
    estimate_path = _join(path, "initial_estimate")
    estimate = _float_array(section["initial_estimate"], estimate_path, ("S", 3))
    if estimate.shape != true_points.shape:
        _fail(
            estimate_path,
            f"wrong shape (got {estimate.shape}, expected {true_points.shape},"
            f" the shape of {_join(path, 'true')})",
        )
    return {"true": true_points, "initial_estimate": estimate}


def _lines(value, path):
    """One 3-D line (Sec. V.C): ``true`` and ``initial_estimate`` as ``point``/``direction``."""
    section = _mapping(
        value,
        path,
        allowed=(
            "true",
            "initial_estimate",
            "parameterization",
            "fixed_parameter",
            "min_chord_px",
        ),
        required=("true", "initial_estimate"),
    )
    out = {}
    for key in ("true", "initial_estimate"):
        key_path = _join(path, key)
        line = _mapping(section[key], key_path, allowed=("point", "direction"))
        point = _float_array(line["point"], _join(key_path, "point"), (3,))
        direction = _float_array(line["direction"], _join(key_path, "direction"), (3,))
        if not np.any(direction):
            _fail(_join(key_path, "direction"), "must be non-zero (a line needs a direction)")
        out[key] = {"point": point, "direction": direction}
    out["parameterization"] = _choice(
        section.get("parameterization", "paper"),
        _join(path, "parameterization"),
        tuple(LINE_PARAMETERS),
    )
    fixed_path = _join(path, "fixed_parameter")
    fixed = _string(section.get("fixed_parameter", "N31*u2"), fixed_path)
    if not re.fullmatch(r"N[1-3][1-3]\*u[1-3]", fixed):
        _fail(
            fixed_path,
            f"must name a term-(24) product N{{i}}{{j}}*u{{k}} (1-based), got {fixed!r}: only "
            "those have their own regressor column (see vslib.lines)",
        )
    out["fixed_parameter"] = fixed
    out["min_chord_px"] = _nonnegative(
        section.get("min_chord_px", 50.0), _join(path, "min_chord_px")
    )
    return out


_FEATURE_KINDS = {"points": _points, "lines": _lines}


def _features(value, path):
    section = _mapping(value, path, allowed=tuple(_FEATURE_KINDS), required=())
    if not section:
        _fail(_join(path, "points"), "missing required key (or give features.lines)")
    if len(section) > 1:
        _fail(path, f"one feature kind per experiment, got {', '.join(sorted(section))}")
    return {
        kind: validator(section[kind], _join(path, kind))
        for kind, validator in _FEATURE_KINDS.items()
        if kind in section
    }


def _joints(value, path, robot, dof):
    section = _mapping(
        value,
        path,
        allowed=("initial", "desired", "initial_velocity"),
        required=("initial", "desired"),
    )
    joints = {}
    for key in ("initial", "desired", "initial_velocity"):
        key_path = _join(path, key)
        array = _float_array(section.get(key, np.zeros(dof)), key_path, ("n",))
        if array.shape != (dof,):
            _fail(
                key_path,
                f"wrong shape (got {array.shape}, expected ({dof},): {robot} has {dof} joints)",
            )
        joints[key] = array
    return joints


def _gains(value, path, dof, n_parameters, error_dim=IMAGE_DIM):
    sizes = {"K1": dof, "B": error_dim, "K3": error_dim, "Gamma": n_parameters}
    section = _mapping(value, path, allowed=tuple(sizes))
    gains = {}
    gains_raw = {}
    for key, size in sizes.items():
        key_path = _join(path, key)
        gains[key] = gain_matrix(section[key], size, key_path)
        raw = _numeric_array(section[key], key_path)
        gains_raw[key] = float(raw) if raw.ndim == 0 else raw
    return gains, gains_raw


def _sampled(value, path, duration):
    section = _mapping(value, path, allowed=("gain_scale", "substeps", "duration"), required=())
    return {
        "gain_scale": _positive(section.get("gain_scale", 1.0), _join(path, "gain_scale")),
        "substeps": _positive_int(section.get("substeps", 4), _join(path, "substeps")),
        "duration": _positive(section.get("duration", duration), _join(path, "duration")),
    }


#: Defaults of the optional ``sensing`` section (the pybullet plant, `vslib.plant_pybullet`).
#: The paper's values (Sec. V) where it gives them: encoders of 2000 pulses per motor
#: turn behind gear ratios 480:49, 12:1, 384:49 (joint resolutions 3.21e-4, 2.62e-4 and
#: 4.01e-4 rad), joint velocities by differencing the angles, motors of 20, 10, 10 W.
#: Our choices: no velocity filter, no added pixel noise (the rendered image has its own
#: quantization), one frame of camera latency, torque limits at the motors' stall torque
#: for an assumed no-load speed of 8000 rpm (see `torque_limits_from_power`), and
#: features measured from the rendered image.
SENSING_DEFAULTS = {
    "features": "rendered",
    "gear_ratios": [[480.0, 49.0], [12.0, 1.0], [384.0, 49.0]],
    "encoder": {"enabled": True, "pulses_per_turn": 2000},
    "velocity": {"method": "difference", "filter_time_constant": 0.0},
    "pixel_noise_std": 0.0,
    "camera_latency_frames": 1,
    "torque_limits": {
        "enabled": True,
        "motor_power_W": [20.0, 10.0, 10.0],
        "no_load_speed_rpm": 8000.0,
    },
}
#: How the pybullet plant measures the image features.
SENSING_FEATURES = ("rendered", "model")
#: How the pybullet plant measures the joint velocities.
VELOCITY_METHODS = ("difference", "true")


def _boolean(value, path):
    if not isinstance(value, (bool, np.bool_)):
        _fail(path, f"must be true or false, got {_type_name(value)} {value!r}")
    return bool(value)


def _nonnegative_int(value, path):
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        _fail(path, f"must be an integer, got {_type_name(value)} {value!r}")
    if value < 0:
        _fail(path, f"must be >= 0, got {_show(value)}")
    return int(value)


def _per_joint(value, path, dof, shape):
    array = _float_array(value, path, shape)
    if array.shape[0] != dof:
        _fail(path, f"wrong shape (got {array.shape}, expected {dof} rows: one per joint)")
    if np.any(array <= 0):
        _fail(path, f"must be positive, got {_show(array)}")
    return array


def _sensing(value, path, robot, dof):
    """The optional ``sensing`` section: every key optional, defaults `SENSING_DEFAULTS`.

    The defaults of ``gear_ratios`` and ``torque_limits.motor_power_W`` are the paper's
    arm's; for another robot they are None, and the encoders and torque limits, which
    need them, default to disabled (enabling them without the values is an error).
    """
    defaults = SENSING_DEFAULTS
    paper = robot == "paper_arm"
    section = _mapping(value, path, allowed=tuple(defaults), required=())
    encoder_path, velocity_path = _join(path, "encoder"), _join(path, "velocity")
    limits_path = _join(path, "torque_limits")
    encoder = _mapping(
        section.get("encoder", {}), encoder_path, allowed=tuple(defaults["encoder"]), required=()
    )
    velocity = _mapping(
        section.get("velocity", {}),
        velocity_path,
        allowed=tuple(defaults["velocity"]),
        required=(),
    )
    limits = _mapping(
        section.get("torque_limits", {}),
        limits_path,
        allowed=tuple(defaults["torque_limits"]),
        required=(),
    )

    def pick(sub, key, default_section):
        return sub.get(key, defaults[default_section][key])

    ratios_path = _join(path, "gear_ratios")
    ratios = section.get("gear_ratios", defaults["gear_ratios"] if paper else None)
    ratios = None if ratios is None else _per_joint(ratios, ratios_path, dof, ("n", 2))
    power_path = _join(limits_path, "motor_power_W")
    power = limits.get(
        "motor_power_W", defaults["torque_limits"]["motor_power_W"] if paper else None
    )
    power = None if power is None else _per_joint(power, power_path, dof, ("n",))
    encoder_on = _boolean(
        encoder.get("enabled", paper and defaults["encoder"]["enabled"]),
        _join(encoder_path, "enabled"),
    )
    limits_on = _boolean(
        limits.get("enabled", paper and defaults["torque_limits"]["enabled"]),
        _join(limits_path, "enabled"),
    )
    if (encoder_on or limits_on) and ratios is None:
        _fail(ratios_path, "missing required key (required when encoders or limits are enabled)")
    if limits_on and power is None:
        _fail(power_path, "missing required key (required when torque limits are enabled)")
    return {
        "features": _choice(
            section.get("features", defaults["features"]),
            _join(path, "features"),
            SENSING_FEATURES,
        ),
        "gear_ratios": ratios,
        "encoder": {
            "enabled": encoder_on,
            "pulses_per_turn": _positive_int(
                pick(encoder, "pulses_per_turn", "encoder"), _join(encoder_path, "pulses_per_turn")
            ),
        },
        "velocity": {
            "method": _choice(
                pick(velocity, "method", "velocity"),
                _join(velocity_path, "method"),
                VELOCITY_METHODS,
            ),
            "filter_time_constant": _nonnegative(
                pick(velocity, "filter_time_constant", "velocity"),
                _join(velocity_path, "filter_time_constant"),
            ),
        },
        "pixel_noise_std": _nonnegative(
            section.get("pixel_noise_std", defaults["pixel_noise_std"]),
            _join(path, "pixel_noise_std"),
        ),
        "camera_latency_frames": _nonnegative_int(
            section.get("camera_latency_frames", defaults["camera_latency_frames"]),
            _join(path, "camera_latency_frames"),
        ),
        "torque_limits": {
            "enabled": limits_on,
            "motor_power_W": power,
            "no_load_speed_rpm": _positive(
                pick(limits, "no_load_speed_rpm", "torque_limits"),
                _join(limits_path, "no_load_speed_rpm"),
            ),
        },
    }


def _frames(value, path):
    section = _mapping(
        value,
        path,
        allowed=("k", "policy", "spacing", "threshold", "when_full"),
        required=("k", "policy"),
    )
    policy = _choice(section["policy"], _join(path, "policy"), FRAME_POLICIES)
    if policy == "time" and "spacing" not in section:
        _fail(_join(path, "spacing"), "missing required key (required when policy is 'time')")
    return {
        "k": _positive_int(section["k"], _join(path, "k")),
        "policy": policy,
        "spacing": _positive(section.get("spacing", 0.05), _join(path, "spacing")),
        "threshold": _positive(section.get("threshold", 0.01), _join(path, "threshold")),
        "when_full": _choice(
            section.get("when_full", "keep"), _join(path, "when_full"), WHEN_FULL_POLICIES
        ),
    }


# ---------------------------------------------------------------------------------
# Generic checks.


def _fail(path, message) -> NoReturn:
    raise ConfigError(f"{path}: {message}" if path else message)


def _join(path, key):
    return f"{path}.{key}" if path else str(key)


def _show(value):
    if isinstance(value, np.ndarray):
        return str(value.tolist())
    if isinstance(value, np.generic):
        return str(value.item())
    return str(value)


def _type_name(value):
    return type(value).__name__


def _mapping(value, path, allowed, required=None, derived=()):
    """Check a mapping's keys; return a plain dict with string keys, derived keys dropped.

    ``required`` defaults to all of ``allowed``.
    """
    where = path or "top level"
    if not isinstance(value, Mapping):
        _fail(path, f"must be a mapping, got {_type_name(value)}")
    section = {}
    for key, item in value.items():
        # yaml.safe_load reads the key `true:` as the boolean True.
        if isinstance(key, bool):
            key = "true" if key else "false"
        if not isinstance(key, str):
            _fail(path, f"keys must be strings, got {key!r} in {where}")
        if key in derived:
            continue
        if key not in allowed:
            _fail(
                _join(path, key),
                f"unknown key {key!r} (allowed: {', '.join(allowed)})",
            )
        section[key] = item
    for key in allowed if required is None else required:
        if key not in section:
            _fail(_join(path, key), "missing required key")
    return section


def _is_number(value):
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _number_hint(value):
    if isinstance(value, str):
        try:
            float(value)
        except ValueError:
            return ""
        return (
            " (YAML 1.1 reads a number without a decimal point, like 1e-5, as a string:"
            " write 1.0e-5)"
        )
    return ""


def _real(value, path):
    if not _is_number(value):
        _fail(path, f"must be a number, got {_type_name(value)} {value!r}{_number_hint(value)}")
    number = float(value)
    if not math.isfinite(number):
        _fail(path, f"must be finite, got {_show(value)}")
    return number


def _positive(value, path):
    number = _real(value, path)
    if not number > 0:
        _fail(path, f"must be positive, got {_show(value)}")
    return number


def _nonnegative(value, path):
    number = _real(value, path)
    if not number >= 0:
        _fail(path, f"must be >= 0, got {_show(value)}")
    return number


def _positive_int(value, path):
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        _fail(path, f"must be an integer, got {_type_name(value)} {value!r}")
    if value < 1:
        _fail(path, f"must be positive, got {_show(value)}")
    return int(value)


def _string(value, path):
    if not isinstance(value, str):
        _fail(path, f"must be a string, got {_type_name(value)} {value!r}")
    return value


def _choice(value, path, choices):
    if not isinstance(value, str) or value not in choices:
        listed = ", ".join(repr(choice) for choice in choices)
        _fail(path, f"must be one of {listed}, got {value!r}")
    return value


def _check_leaves(value, path):
    """Refuse anything but (nested lists of) real numbers, naming the bad entry."""
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "iuf":
            _fail(path, f"must contain only numbers, got an array of dtype {value.dtype}")
    elif isinstance(value, (list, tuple)):
        for index, item in enumerate(value):
            _check_leaves(item, f"{path}[{index}]")
    elif not _is_number(value):
        _fail(path, f"must be a number, got {_type_name(value)} {value!r}{_number_hint(value)}")


def _numeric_array(value, path):
    """Return ``value`` as a finite float ndarray of any shape (a rectangular nest)."""
    _check_leaves(value, path)
    try:
        array = np.array(value, dtype=float)
    except ValueError:
        array = None
    if array is None:
        _fail(path, "rows of different lengths")
    if not np.all(np.isfinite(array)):
        _fail(path, f"must be finite, got {_show(array)}")
    return array


def _float_array(value, path, shape):
    """Return ``value`` as a finite float ndarray of shape ``shape``.

    ``shape`` holds ints and names (e.g. ``("S", 3)``); a named axis may have any
    length >= 1.
    """
    array = _numeric_array(value, path)
    expected = "(" + ", ".join(str(axis) for axis in shape) + ("," if len(shape) == 1 else "") + ")"
    fits = array.ndim == len(shape) and all(
        (length >= 1) if isinstance(axis, str) else (length == axis)
        for length, axis in zip(array.shape, shape, strict=True)
    )
    if not fits:
        _fail(path, f"wrong shape (got {array.shape}, expected {expected})")
    return array


class _ConfigLoader(yaml.SafeLoader):
    """SafeLoader that reads mapping keys as written and refuses duplicate keys."""


def _construct_mapping(loader, node, deep=False):
    if not isinstance(node, yaml.MappingNode):
        raise yaml.constructor.ConstructorError(
            None, None, f"expected a mapping, found {node.id}", node.start_mark
        )
    loader.flatten_mapping(node)
    mapping: dict[str, Any] = {}
    for key_node, value_node in node.value:
        if not isinstance(key_node, yaml.ScalarNode):
            raise yaml.constructor.ConstructorError(
                "while reading a mapping",
                node.start_mark,
                "keys must be plain strings",
                key_node.start_mark,
            )
        key = key_node.value
        if key in mapping:
            raise yaml.constructor.ConstructorError(
                "while reading a mapping",
                node.start_mark,
                f"duplicate key {key!r}",
                key_node.start_mark,
            )
        mapping[key] = loader.construct_object(value_node, deep=deep)
    return mapping


_ConfigLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)
