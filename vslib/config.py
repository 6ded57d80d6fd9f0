"""Experiment configuration files: read, validate, convert, fill defaults (Sec. V).

One YAML file per experiment (``data/experiments/*.yaml``) holds the paper's values of
Sec. V (gains, number of frames k, sampling period, true and initial intrinsics, the
initial estimates) and our documented choices where the paper is silent (camera mount,
feature positions, joint angles, frame selection). `load_config` reads such a file,
checks it against a fixed schema and returns a plain nested ``dict``:

* every array is a float ``ndarray`` of its exact shape;
* the gains ``K1`` (n, n), ``B`` (2, 2), ``K3`` (2, 2) and ``Gamma`` (m, m) are
  matrices (`gain_matrix`), the values as written are kept under ``gains_raw``;
* optional keys get their defaults;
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
    "load_config",
    "validate_config",
    "gain_matrix",
    "check_rotation",
    "n_point_parameters",
]

#: Robot models a configuration may name (extend together with `ROBOT_DOF`).
ROBOTS = {"paper_arm"}
#: Degrees of freedom of each robot in `ROBOTS`: the length of every joint vector.
ROBOT_DOF = {"paper_arm": 3}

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


_FEATURE_KINDS = {"points": _points}
_REQUIRED_FEATURES = ("points",)


def _features(value, path):
    section = _mapping(value, path, allowed=tuple(_FEATURE_KINDS), required=_REQUIRED_FEATURES)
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


def _gains(value, path, dof, n_parameters):
    sizes = {"K1": dof, "B": IMAGE_DIM, "K3": IMAGE_DIM, "Gamma": n_parameters}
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
