"""Experiment configuration files: the file format, and typed, frozen, validated configs.

One YAML file per experiment (``data/experiments/*.yaml``) holds the paper's values of
Sec. V (gains, number of frames k, sampling period, true and initial intrinsics, initial
estimates) and our documented choices where the paper is silent (camera mount, feature
positions, joint angles, frame selection). `load_config` reads such a file and returns an
`ExperimentConfig`: typed, frozen sections validated by pydantic v2 (unknown keys
forbidden, no type coercion: ``width: 640.0`` or ``k: true`` is refused). Arrays are
read-only float ``ndarray`` of their exact shape. A changed copy is validated again:
``config.replace(**{"gains.Gamma": 1.0e3})``, ``config.replace(gains={"Gamma": 1.0e3})``
or ``config.model_copy(update=...)`` all re-run every check (a mapping merges into a
section, any other value replaces it).

Errors are `vslib.errors.ConfigError` and name the file and the dotted key, e.g.
``one_point.yaml: gains.K1: must be positive, got -1``; the builders of
`vslib.experiments` name the key the same way for what needs a built model (gain sizes,
features in view).

The file format
---------------
Units are SI (m, rad, s) and pixels. "≤ X" is an upper bound of this module (below).

``experiment`` (str, required), ``description`` (str, default "")
``robot`` (required): a name of `vslib.robots.ROBOT_MODELS` (``paper_arm``: 3 joints,
    ``puma560``: 6); every joint vector below has that many entries.
``camera.true`` (required): ``intrinsics`` {``au``, ``av`` > 0 px, ``u0``, ``v0`` px,
    ``skew`` px default 0; |each| ≤ MAX_PIXELS}, ``width``, ``height`` (int px,
    1..MAX_IMAGE_SIZE), ``T_ec`` {``rotation`` 3x3 with max|R'R - I| ≤ ROTATION_TOL and
    det R > 0, ``translation`` (3,) m, |.| ≤ MAX_LENGTH}: the camera in the end-effector
    frame.
``camera.initial_estimate`` (required): ``intrinsics`` as above, ``T_ce`` 4x4 (last row
    ``[0, 0, 0, 1]``, 3x3 block a rotation to ESTIMATE_ROTATION_TOL: the paper's T-hat has
    rows ``(-0.3, 0, 0.95)``, a defect of 0.0075, reported as ``rotation_defect``).
``features`` (required): exactly one of
    ``points`` {``true``, ``initial_estimate``: (S, 3) m, 1 ≤ S ≤ MAX_POINTS, same shape}
    ``lines`` (one line, Sec. V.C) {``true``, ``initial_estimate``: {``point`` (3,) m,
    ``direction`` (3,) non-zero}, ``parameterization`` one of
    `vslib.lines.LINE_PARAMETERIZATIONS` (default ``paper``), ``fixed_parameter`` (default
    `vslib.lines.DEFAULT_FIXED`, checked by `vslib.lines.LineFeature` when built),
    ``min_chord_px`` ≥ 0 (default 50, at most the image diagonal)}.
``joints`` (required): ``initial``, ``desired`` (n,) rad, |.| ≤ MAX_JOINT_ANGLE;
    ``initial_velocity`` (n,) rad/s, default zeros, |.| ≤ MAX_JOINT_SPEED.
``gains`` (required): ``K1``, ``B``, ``K3``, ``Gamma``, each as written: a positive
    scalar (times I), a vector of positive entries (a diagonal) or a symmetric
    positive-definite matrix. Kept as written; ``K1`` must fit the robot and ``Gamma`` the
    feature's parameter count (`vslib.points.n_point_parameters`, 27 S + 11; a line: the
    products of `vslib.lines.PARAMETERIZATIONS` less the fixed one, 107 or 53); the
    builders size all four from the built feature.
``sampled`` (optional, the zero-order-hold mode): ``gain_scale`` > 0 (default 1),
    ``substeps`` int 1..MAX_SUBSTEPS (default 4), ``duration`` s (default ``duration``,
    in a changed copy too).
``sampling_period`` (required) s, ≤ MAX_SAMPLING_PERIOD; ``duration`` (required) s.
``frames`` (required): ``k`` int 1..MAX_FRAMES, ``policy`` one of
    `vslib.estimation.FRAME_POLICIES`, ``spacing`` s (required for ``time``, default
    0.05), ``threshold`` rad (default 0.01), ``when_full`` one of
    `vslib.estimation.WHEN_FULL_POLICIES` (default ``keep``).
``image_margin`` px ≥ 0 (default 0), less than half the smaller image side.
``estimator`` (optional; default the paper's law (46) with ``gains.Gamma``): ``kind`` one
    of `vslib.estimation.ESTIMATOR_KINDS` (default ``gradient``), ``scaling`` one of
    `vslib.estimation.GAMMA_SCALINGS` (default ``none``; not for ``gradient``), ``gamma``
    > 0 (the scale of `vslib.estimation.problem_gamma`; default ``gains.Gamma``, which
    must then be a scalar), ``rate`` 1/s in (0, MAX_ESTIMATOR_RATE] (default 5) and
    ``rcond`` in (0, 1) (default 1e-6) of `vslib.estimation.LeastSquaresLaw`.
``excitation`` (optional; default none): ``amplitude`` rad/s in [0, MAX_JOINT_SPEED],
    ``frequency`` Hz in (0, MAX_EXCITATION_FREQUENCY], ``fade_out`` s > 0
    (`vslib.excitation.NullSpaceExcitation`).
``sensing`` (optional, the pybullet plant only; defaults `SENSING_DEFAULTS`):
    ``features`` one of `vslib.plant_pybullet.sensing.SENSING_FEATURES`; ``gear_ratios``
    (n, 2) motor:joint turns, entries in (0, MAX_GEAR]; ``encoder`` {``enabled``,
    ``pulses_per_turn`` int 1..MAX_PULSES}; ``velocity`` {``method`` one of
    ``VELOCITY_METHODS``, ``filter_time_constant`` s in [0, MAX_TIME_CONSTANT]};
    ``pixel_noise_std`` px in [0, MAX_PIXEL_NOISE]; ``camera_latency_frames`` int
    0..MAX_LATENCY_FRAMES; ``torque_limits`` {``enabled``, ``motor_power_W`` (n,) in
    (0, MAX_MOTOR_POWER], ``no_load_speed_rpm`` in NO_LOAD_SPEED_RPM}, and the stall torques
    they give (`torque_limits_from_power`) at most MAX_TORQUE_LIMIT. The defaults of
    ``gear_ratios`` and ``motor_power_W`` are the paper arm's; for another robot they are
    absent and encoders and torque limits default to disabled (enabling them without the
    values is an error).

Bounds (our choices, generous: they only keep a run finite and catch typos)
--------------------------------------------------------------------------
A run may take at most MAX_STEPS sampling periods (``duration / sampling_period`` and
``sampled.duration / sampling_period``); the continuous mode logs every third of a
period, at most MAX_LOG_POINTS points (`check_run_length`, also for a duration given
later). Gains are only required to be finite and positive (definite): how a run with
absurd gains ends is the simulator's to report. The values:

==================  ===============  ==================  ===============================
name                value            name                value
==================  ===============  ==================  ===============================
MAX_STEPS           100_000          MAX_LOG_POINTS      300_000
MAX_SUBSTEPS        100              MAX_SAMPLING_PERIOD 10.0 s
MAX_POINTS          25               MAX_FRAMES          1_000
MAX_LATENCY_FRAMES  100              MAX_IMAGE_SIZE      10_000 px
MAX_PIXELS          1.0e7 px         MAX_LENGTH          1.0e3 m
MAX_JOINT_ANGLE     1.0e3 rad        MAX_JOINT_SPEED     1.0e6 rad/s
MAX_GEAR            1.0e6            MAX_PULSES          100_000_000
MAX_MOTOR_POWER     1.0e6 W          NO_LOAD_SPEED_RPM   (1.0, 1.0e6) rpm
MAX_TORQUE_LIMIT    1.0e5 N m        MAX_PIXEL_NOISE     1.0e3 px
MAX_TIME_CONSTANT   1.0e3 s          MAX_FILE_BYTES      1_000_000
MAX_YAML_NODES      100_000          MAX_YAML_DEPTH      32
==================  ===============  ==================  ===============================

The YAML reader
---------------
A safe loader: ``!!python/...`` and other unknown tags are refused, keys are read as
written (YAML 1.1 would read the key ``true:`` as a boolean), a key written twice in one
mapping is refused, a merge key ``<<`` is accepted and the keys written beside it override
the merged ones (YAML's merge rule). The file must be UTF-8 text of at most MAX_FILE_BYTES;
aliases are expanded at most to MAX_YAML_NODES nodes in all (a "billion laughs" file is
refused before it is built) and nesting is at most MAX_YAML_DEPTH deep. A number that YAML
1.1 reads as text (``1e-5``, ``1.0e5``: it wants a dot and a signed exponent) is refused
with the spelling that works (``1.0e-5``, ``1.0e+5``).
"""

from __future__ import annotations

import math
import numbers
import os
import re
from collections.abc import Mapping
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    PlainValidator,
    PrivateAttr,
    ValidationError,
)
from pydantic import model_validator as _model_validator
from pydantic_core import PydanticCustomError

from .errors import ConfigError, GainError
from .estimation import ESTIMATOR_KINDS, FRAME_POLICIES, GAMMA_SCALINGS, WHEN_FULL_POLICIES
from .gains import as_gain, check_diagonal
from .lines import DEFAULT_FIXED, LINE_PARAMETERIZATIONS, PARAMETERIZATIONS
from .plant_pybullet.sensing import (
    SENSING_FEATURES,
    VELOCITY_METHODS,
    torque_limits_from_power,
)
from .points import n_point_parameters
from .robots import ROBOT_DOF

__all__ = [
    "ExperimentConfig",
    "load_config",
    "validate_config",
    "check_file_kind",
    "FILE_KINDS",
    "read_yaml",
    "config_error",
    "with_changes",
    "Section",
    "number",
    "integer",
    "check_rotation",
    "check_run_length",
    "ROTATION_TOL",
    "ESTIMATE_ROTATION_TOL",
    "SENSING_DEFAULTS",
    "MAX_STEPS",
    "MAX_LOG_POINTS",
]

#: Tolerance on ``max|R^T R - I|`` for true (model) rotations.
ROTATION_TOL = 1e-6
#: Tolerance for initial estimates: the paper's T-hat has a defect of 0.0075.
ESTIMATE_ROTATION_TOL = 0.05

# -- bounds (our choices; see the module docstring) ----------------------------------
#: Sampling periods a run may take.
MAX_STEPS = 100_000
#: Points of the continuous mode's logging grid (one every third of a period).
MAX_LOG_POINTS = 300_000
#: Logging points per sampling period in continuous mode (`vslib.simulate`'s default).
LOG_POINTS_PER_PERIOD = 3
MAX_SUBSTEPS = 100
MAX_SAMPLING_PERIOD = 10.0
MAX_POINTS = 25
MAX_FRAMES = 1_000
MAX_LATENCY_FRAMES = 100
MAX_IMAGE_SIZE = 10_000
#: Largest |intrinsic| (px).
MAX_PIXELS = 1.0e7
#: Largest |coordinate| of a position (m).
MAX_LENGTH = 1.0e3
MAX_JOINT_ANGLE = 1.0e3
MAX_JOINT_SPEED = 1.0e6
MAX_GEAR = 1.0e6
MAX_PULSES = 100_000_000
MAX_MOTOR_POWER = 1.0e6
NO_LOAD_SPEED_RPM = (1.0, 1.0e6)
#: Largest stall torque at a joint (N m) the torque limits may give.
MAX_TORQUE_LIMIT = 1.0e5
MAX_PIXEL_NOISE = 1.0e3
MAX_TIME_CONSTANT = 1.0e3
#: Largest rate (1/s) of the least-squares frame term and largest excitation frequency.
MAX_ESTIMATOR_RATE = 1.0e4
MAX_EXCITATION_FREQUENCY = 1.0e3
#: The YAML reader's bounds.
MAX_FILE_BYTES = 1_000_000
MAX_YAML_NODES = 100_000
MAX_YAML_DEPTH = 32

#: Defaults of the optional ``sensing`` section (the pybullet plant). The paper's values
#: (Sec. V) where it gives them: encoders of 2000 pulses per motor turn behind gear ratios
#: 480:49, 12:1, 384:49 (joint resolutions 3.21e-4, 2.62e-4 and 4.01e-4 rad), velocities
#: by differencing the angles, motors of 20, 10, 10 W. Our choices: no velocity filter, no
#: added pixel noise, one frame of camera latency, torque limits at the stall torque for
#: an assumed no-load speed of 8000 rpm, features measured from the rendered image.
#: ``gear_ratios`` and ``motor_power_W`` are the defaults of ``paper_arm`` only.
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
_PAPER_ARM = "paper_arm"


# -- errors -----------------------------------------------------------------------------
def _fail(message, key=""):
    """Raise inside a validator; ``key`` is appended to the location (``[0][1]`` or a
    dotted sub-key)."""
    raise PydanticCustomError("vslib", "{message}", {"message": message, "key": key})


def _dotted(parts):
    out = ""
    for part in parts:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part:
            out = f"{out}.{part}" if out and not part.startswith("[") else out + part
    return out


#: Pydantic's error types, in our words ("{got}": the type and a short text of the input).
_MESSAGES = {
    "missing": "missing required key",
    "float_type": "must be a number, got {got}",
    "int_type": "must be an integer, got {got}",
    "bool_type": "must be true or false, got {got}",
    "string_type": "must be a string, got {got}",
    "finite_number": "must be finite, got {got}",
    "literal_error": "must be one of {expected}, got {got}",
    "greater_than": "must be > {gt}, got {got}",
    "greater_than_equal": "must be >= {ge}, got {got}",
    "less_than_equal": "must be at most {le}, got {got}",
}


def _describe(problem):
    """``(dotted key, message)`` of one pydantic error, without a dump of the input."""
    ctx = problem.get("ctx") or {}
    key = _dotted([*problem["loc"], ctx.get("key", "")])
    kind = problem["type"]
    if kind == "vslib":
        return key, ctx["message"]
    if kind not in _MESSAGES:
        return key, problem["msg"]
    value = problem.get("input")
    words = {
        name: f"{item:g}" if isinstance(item, float) else str(item) for name, item in ctx.items()
    }
    words["got"] = f"{_type(value)} {_show(value)}"
    if kind in ("float_type", "int_type"):
        words["got"] += _hint(value)
    elif kind in ("string_type", "literal_error"):
        words["got"] += _hint(value, name=True)
    if kind == "greater_than" and ctx.get("gt") == 0:
        return key, f"must be positive, got {_show(value)}"
    if kind in ("greater_than", "greater_than_equal", "less_than_equal"):
        words["got"] = _show(value)
    return key, _MESSAGES[kind].format(**words)


def _to_config_error(error, source):
    problems = error.errors(include_url=False)
    key, message = _describe(problems[0])
    text = f"{source}: {key}: {message}" if key else f"{source}: {message}"
    if len(problems) > 1:
        others = [_describe(p)[0] or "top level" for p in problems[1:4]]
        more = ", ".join(others) + (", ..." if len(problems) > 4 else "")
        text += f" (and {len(problems) - 1} more: {more})"
    return ConfigError(text)


def config_error(error, source):
    """The `ConfigError` ``"<source>: <dotted.key>: <message>"`` of a pydantic
    ``ValidationError`` raised by a model built on `Section` (for other validated files,
    e.g. `vslib.sweeps`; `validate_config` uses it too)."""
    return _to_config_error(error, source)


def _show(value, limit=60):
    """A short text of ``value`` for a message (never the repr of a large value)."""
    if isinstance(value, np.ndarray):
        if value.size > 12:
            return f"an array of shape {value.shape}"
        value = value.tolist()
    elif isinstance(value, (list, tuple, Mapping)) and len(value) > 12:
        return f"a {type(value).__name__} of {len(value)} entries"
    if isinstance(value, float) and value.is_integer() and abs(value) < 1e16:
        text = f"{value:g}" if abs(value) >= 1e6 else str(value)
    else:
        text = repr(value) if isinstance(value, str) else str(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _type(value):
    return type(value).__name__


_YAML_NUMBER = re.compile(r"[-+]?(\d[\d_]*)?(\.[\d_]*)?([eE][-+]?\d+)?")


def _hint(value, name=False):
    """Why a value that is not what it should be may have been read so by YAML 1.1
    (``name``: a string was expected)."""
    if isinstance(value, bool) and name:
        return " (YAML 1.1 reads true/false, yes/no and on/off as booleans: quote a name)"
    if isinstance(value, str):
        text = value.strip()
        if text and _YAML_NUMBER.fullmatch(text) and any(c.isdigit() for c in text):
            mantissa, _, exponent = text.lower().partition("e")
            if "." not in mantissa:
                mantissa += ".0"
            if exponent and exponent[0] not in "+-":
                exponent = "+" + exponent
            fixed = mantissa + ("e" + exponent if exponent else "")
            if exponent or "e" in text.lower():
                return (
                    f" (YAML 1.1 reads {text} as text: it wants a dot and a signed exponent,"
                    f" write {fixed})"
                )
            return " (a number in quotes is text: remove the quotes)"
    if type(value).__name__ in ("date", "datetime"):
        return " (YAML reads 2008-07-01 as a date: quote it)"
    return ""


# -- scalar and array validators ------------------------------------------------------
def _is_number(value):
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _number(low=None, high=None, low_open=False):
    """A finite float (an int is accepted), with bounds (pydantic's ``Field``)."""
    bound = {"gt" if low_open else "ge": low} if low is not None else {}
    return Annotated[float, Field(allow_inf_nan=False, le=high, **bound)]


def _plain_integer(value):
    """A numpy integer as the int it is (``np.int64(10)`` for ``k``, from an array or a
    sweep); strict validation refuses everything else that is not an int."""
    return int(value) if isinstance(value, np.integer) else value


def _integer(low, high):
    return Annotated[int, BeforeValidator(_plain_integer), Field(ge=low, le=high)]


def _check_leaves(value, index="", depth=0):
    """Refuse anything but (nested lists of) real numbers, naming the bad entry."""
    if isinstance(value, (list, tuple)):
        if depth >= 3:
            _fail("nested too deeply for an array", index)
        for i, item in enumerate(value):
            _check_leaves(item, f"{index}[{i}]", depth + 1)
    elif not _is_number(value):
        _fail(f"must be a number, got {_type(value)} {_show(value)}{_hint(value)}", index)


def _numeric_array(value):
    """``value`` as a new finite float ndarray (any shape), or fail."""
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "iuf":
            _fail(f"must contain only numbers, got an array of dtype {value.dtype}")
        array = value.astype(float)
    else:
        if not isinstance(value, (list, tuple)) and not _is_number(value):
            _fail(
                f"must be a number or a list of numbers, got {_type(value)} "
                f"{_show(value)}{_hint(value)}"
            )
        _check_leaves(value)
        try:
            array = np.array(value, dtype=float)
        except ValueError:
            _fail("rows of different lengths")
    if not np.all(np.isfinite(array)):
        _fail(f"must be finite, got {_show(array)}")
    return array


def _shape_text(shape):
    return "(" + ", ".join(str(axis) for axis in shape) + ("," if len(shape) == 1 else "") + ")"


def _array_validator(shape, magnitude=None, positive=False, optional=False):
    """An array of ``shape`` (ints, or names for any length >= 1), read-only."""

    def validate(value):
        if value is None and optional:
            return None
        array = _numeric_array(value)
        fits = array.ndim == len(shape) and all(
            (length >= 1) if isinstance(axis, str) else (length == axis)
            for length, axis in zip(array.shape, shape, strict=True)
        )
        if not fits:
            _fail(f"wrong shape (got {array.shape}, expected {_shape_text(shape)})")
        if positive and np.any(array <= 0):
            _fail(f"must be positive, got {_show(array)}")
        if magnitude is not None and np.any(np.abs(array) > magnitude):
            _fail(f"entries must be at most {magnitude:g} in magnitude, got {_show(array)}")
        array.flags.writeable = False
        return array

    return PlainValidator(validate)


def _gain(value):
    """A gain as written: positive scalar, positive vector or SPD matrix (any size)."""
    if _is_number(value):
        number = float(value)
        if not math.isfinite(number):
            _fail(f"must be finite, got {_show(value)}")
        if not number > 0:
            _fail(f"must be positive, got {_show(value)}")
        return number
    array = _numeric_array(value)
    if array.ndim == 0:
        return _gain(float(array))
    if array.size == 0:
        _fail("must not be empty")
    if array.ndim > 2 or (array.ndim == 2 and array.shape[0] != array.shape[1]):
        _fail(
            f"wrong shape (got {array.shape}): a gain is a scalar, a vector (a diagonal) or a"
            " square matrix"
        )
    try:
        if array.ndim == 1:  # checked as entries: the matrix of a long one is large
            check_diagonal(array, "gain")
        else:
            as_gain(array, array.shape[0], "gain")
    except GainError as exc:
        _fail(str(exc).removeprefix("gain: "))
    array.flags.writeable = False
    return array


def _rotation_problem(matrix, tol):
    defect = float(np.max(np.abs(matrix.T @ matrix - np.eye(3))))
    if defect > tol:
        return defect, f"not a rotation: max|R^T R - I| = {defect:.3g} > tolerance {tol:g}"
    determinant = float(np.linalg.det(matrix))
    if determinant <= 0:
        return defect, f"not a rotation: det R = {determinant:.3g} <= 0"
    return defect, None


def _rotation(value):
    matrix = _numeric_array(value)
    if matrix.shape != (3, 3):
        _fail(f"wrong shape (got {matrix.shape}, expected (3, 3))")
    _, problem = _rotation_problem(matrix, ROTATION_TOL)
    if problem:
        _fail(problem)
    matrix.flags.writeable = False
    return matrix


def _transform_estimate(value):
    matrix = _numeric_array(value)
    if matrix.shape != (4, 4):
        _fail(f"wrong shape (got {matrix.shape}, expected (4, 4))")
    if not np.array_equal(matrix[3], [0.0, 0.0, 0.0, 1.0]):
        _fail(f"last row must be [0, 0, 0, 1], got {_show(matrix[3])}")
    _, problem = _rotation_problem(matrix[:3, :3], ESTIMATE_ROTATION_TOL)
    if problem:
        _fail(problem, "[:3, :3]")
    if np.any(np.abs(matrix[:3, 3]) > MAX_LENGTH):
        _fail(f"translation entries must be at most {MAX_LENGTH:g} m in magnitude")
    matrix.flags.writeable = False
    return matrix


Real = _number(-MAX_PIXELS, MAX_PIXELS)
Pixels = _number(0.0, MAX_PIXELS, low_open=True)
Positive = _number(0.0, low_open=True)
Gain = Annotated[Any, PlainValidator(_gain)]
Position = Annotated[np.ndarray, _array_validator((3,), magnitude=MAX_LENGTH)]
JointVector = Annotated[np.ndarray, _array_validator(("n",), magnitude=MAX_JOINT_ANGLE)]


# -- sections ---------------------------------------------------------------------------
class _Section(BaseModel):
    """A frozen, strictly validated section of a configuration (no unknown keys)."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    @_model_validator(mode="before")
    @classmethod
    def _keys(cls, data):
        if isinstance(data, _Section):
            data = data.to_dict()
        if not isinstance(data, Mapping):
            _fail(f"must be a mapping, got {_type(data)}")
        section = {}
        allowed = tuple(cls.model_fields)
        for key, value in data.items():
            if isinstance(key, bool):  # yaml.safe_load reads the key `true:` as True
                key = "true" if key else "false"
            if not isinstance(key, str):
                _fail(f"keys must be strings, got {_type(key)} {_show(key)}")
            if key not in allowed:
                _fail(f"unknown key {_show(key)} (allowed: {', '.join(allowed)})", key)
            section[key] = value
        return cls._prepare(section)

    @classmethod
    def _prepare(cls, section):
        """Fill defaults that depend on other keys (subclasses)."""
        return section

    def __setattr__(self, name, value):
        if name in type(self).model_fields:
            if type(self).__name__ in ("ExperimentConfig", "SweepSpec"):
                how = f"replace({name}=...)"
            else:  # a section: the copy is made of the whole file's configuration
                how = f"replace(**{{'<section>.{name}': ...}}) on what the file gave"
            raise ConfigError(
                f"{name}: {type(self).__name__} is frozen: make a changed copy with {how}"
                " (validated again)"
            )
        super().__setattr__(name, value)

    def to_dict(self):
        """The section as nested plain dicts (arrays stay read-only arrays)."""
        return {
            name: value.to_dict() if isinstance(value, _Section) else value
            for name, value in self.__dict__.items()
        }

    def __eq__(self, other):
        if type(other) is not type(self):
            return NotImplemented
        return all(
            _equal(getattr(self, name), getattr(other, name)) for name in type(self).model_fields
        )


def _equal(a, b):
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and np.array_equal(a, b)
    return a == b


class Intrinsics(_Section):
    """``au, av`` (px, focal length over pixel size), ``u0, v0`` (px), ``skew`` (px)."""

    au: Pixels
    av: Pixels
    u0: Real
    v0: Real
    skew: Real = 0.0


class Pose(_Section):
    """A rigid transform: ``rotation`` (3, 3) and ``translation`` (3,) m."""

    rotation: Annotated[np.ndarray, PlainValidator(_rotation)]
    translation: Position

    def matrix(self):
        """The 4x4 homogeneous matrix."""
        out = np.eye(4)
        out[:3, :3] = self.rotation
        out[:3, 3] = self.translation
        return out


class TrueCamera(_Section):
    """The camera of the plant (unknown to the controller)."""

    intrinsics: Intrinsics
    width: _integer(1, MAX_IMAGE_SIZE)
    height: _integer(1, MAX_IMAGE_SIZE)
    T_ec: Pose


class EstimatedCamera(_Section):
    """The controller's initial estimate of the camera."""

    intrinsics: Intrinsics
    T_ce: Annotated[np.ndarray, PlainValidator(_transform_estimate)]

    @property
    def rotation_defect(self):
        """``max|R^T R - I|`` of the 3x3 block of ``T_ce`` (0.0075 for the paper's)."""
        block = self.T_ce[:3, :3]
        return float(np.max(np.abs(block.T @ block - np.eye(3))))


class CameraConfig(_Section):
    true: TrueCamera
    initial_estimate: EstimatedCamera


class PointsConfig(_Section):
    """``S`` fixed points in the base frame (m) and their initial estimates."""

    true: Annotated[np.ndarray, _array_validator(("S", 3), magnitude=MAX_LENGTH)]
    initial_estimate: Annotated[np.ndarray, _array_validator(("S", 3), magnitude=MAX_LENGTH)]

    @_model_validator(mode="after")
    def _same_shape(self):
        if self.true.shape[0] > MAX_POINTS:
            _fail(f"at most {MAX_POINTS} points, got {self.true.shape[0]}", "true")
        if self.initial_estimate.shape != self.true.shape:
            _fail(
                f"wrong shape (got {self.initial_estimate.shape}, expected {self.true.shape},"
                " the shape of true)",
                "initial_estimate",
            )
        return self

    @property
    def n_points(self):
        return int(self.true.shape[0])


class Line3D(_Section):
    """A 3-D line: a ``point`` on it (m) and a non-zero ``direction``."""

    point: Position
    direction: Position

    @_model_validator(mode="after")
    def _direction(self):
        if not np.any(self.direction):
            _fail("must be non-zero (a line needs a direction)", "direction")
        return self


class LinesConfig(_Section):
    """One 3-D line (Sec. V.C), its estimate and the line model's options."""

    true: Line3D
    initial_estimate: Line3D
    parameterization: Literal[LINE_PARAMETERIZATIONS] = "paper"
    fixed_parameter: str = DEFAULT_FIXED
    min_chord_px: _number(0.0) = 50.0


class FeaturesConfig(_Section):
    """Exactly one feature kind: ``points`` or ``lines``."""

    points: PointsConfig | None = None
    lines: LinesConfig | None = None

    @classmethod
    def _prepare(cls, section):
        given = sorted(key for key, value in section.items() if value is not None)
        if not given:
            _fail("missing required key (or give features.lines)", "points")
        if len(given) > 1:
            _fail(f"one feature kind per experiment, got {', '.join(given)}")
        return section

    @property
    def kind(self):
        """``"points"`` or ``"lines"``."""
        return "points" if self.points is not None else "lines"


class JointsConfig(_Section):
    initial: JointVector
    desired: JointVector
    initial_velocity: Annotated[np.ndarray, _array_validator(("n",), magnitude=MAX_JOINT_SPEED)]


class GainsConfig(_Section):
    """The four gains as written (scalar, vector or matrix)."""

    K1: Gain
    B: Gain
    K3: Gain
    Gamma: Gain


class SampledConfig(_Section):
    gain_scale: Positive = 1.0
    substeps: _integer(1, MAX_SUBSTEPS) = 4
    duration: Positive


class FramesConfig(_Section):
    k: _integer(1, MAX_FRAMES)
    policy: Literal[FRAME_POLICIES]
    spacing: Positive = 0.05
    threshold: Positive = 0.01
    when_full: Literal[WHEN_FULL_POLICIES] = "keep"

    @classmethod
    def _prepare(cls, section):
        if section.get("policy") == "time" and "spacing" not in section:
            _fail("missing required key (required when policy is 'time')", "spacing")
        return section


class EstimatorConfig(_Section):
    """Which adaptive law (`vslib.estimation`); the default is the paper's (46)."""

    kind: Literal[ESTIMATOR_KINDS] = "gradient"
    scaling: Literal[GAMMA_SCALINGS] = "none"
    gamma: _number(0.0, low_open=True) | None = None
    rate: _number(0.0, MAX_ESTIMATOR_RATE, low_open=True) = 5.0
    rcond: _number(0.0, 1.0, low_open=True) = 1.0e-6

    @_model_validator(mode="after")
    def _consistent(self):
        if self.kind == "gradient" and self.scaling != "none":
            _fail(
                f"{_show(self.scaling)} needs kind 'preconditioned' or 'least_squares' (the"
                " gradient law uses gains.Gamma as written)",
                "scaling",
            )
        if self.rcond >= 1.0:
            _fail(f"must be less than 1, got {_show(self.rcond)}", "rcond")
        return self


class ExcitationConfig(_Section):
    """Null-space excitation (`vslib.excitation`): ``amplitude`` rad/s (peak joint speed
    of the velocity reference), ``frequency`` Hz, ``fade_out`` s."""

    amplitude: _number(0.0, MAX_JOINT_SPEED)
    frequency: _number(0.0, MAX_EXCITATION_FREQUENCY, low_open=True)
    fade_out: _number(0.0, low_open=True)


class EncoderConfig(_Section):
    enabled: bool
    pulses_per_turn: _integer(1, MAX_PULSES) = 2000


class VelocityConfig(_Section):
    method: Literal[VELOCITY_METHODS] = "difference"
    filter_time_constant: _number(0.0, MAX_TIME_CONSTANT) = 0.0


class TorqueLimitsConfig(_Section):
    enabled: bool
    motor_power_W: Annotated[
        Any, _array_validator(("n",), magnitude=MAX_MOTOR_POWER, positive=True, optional=True)
    ] = None
    no_load_speed_rpm: _number(*NO_LOAD_SPEED_RPM) = 8000.0


class SensingConfig(_Section):
    """What the pybullet plant's controller sees (`vslib.plant_pybullet.sensing`)."""

    features: Literal[SENSING_FEATURES] = "rendered"
    gear_ratios: Annotated[
        Any, _array_validator(("n", 2), magnitude=MAX_GEAR, positive=True, optional=True)
    ] = None
    encoder: EncoderConfig
    velocity: VelocityConfig = VelocityConfig(method="difference")
    pixel_noise_std: _number(0.0, MAX_PIXEL_NOISE) = 0.0
    camera_latency_frames: _integer(0, MAX_LATENCY_FRAMES) = 1
    torque_limits: TorqueLimitsConfig


#: For other validated files (`vslib.sweeps`): the base of a frozen section that refuses
#: unknown keys and coerces no type (`Section.to_dict` gives plain dicts), and the bounded
#: number types of this module's fields (``number(low, high, low_open)``: a finite float;
#: ``integer(low, high)``).
Section = _Section
number = _number
integer = _integer


class ExperimentConfig(_Section):
    """One experiment file, validated (see the module docstring for the format).

    Frozen: make a changed copy with `replace` (validated again). ``kind`` is
    ``"points"`` or ``"lines"``, ``feature`` that section, ``source`` the file name.
    """

    experiment: str
    description: str = ""
    robot: Literal[tuple(ROBOT_DOF)]
    camera: CameraConfig
    features: FeaturesConfig
    joints: JointsConfig
    gains: GainsConfig
    sampling_period: _number(0.0, MAX_SAMPLING_PERIOD, low_open=True)
    duration: Positive
    sampled: SampledConfig
    frames: FramesConfig
    image_margin: _number(0.0) = 0.0
    sensing: SensingConfig
    estimator: EstimatorConfig = EstimatorConfig()
    excitation: ExcitationConfig | None = None

    _source: str = PrivateAttr(default="<config>")
    #: True where the file left ``sampled.duration`` out: it then follows ``duration``,
    #: in the changed copies of `replace` too.
    _sampled_follows: bool = PrivateAttr(default=False)

    @_model_validator(mode="wrap")
    @classmethod
    def _record_follows(cls, data, handler):
        """Record whether ``sampled.duration`` was left out (it then follows
        ``duration`` in `replace`), however the config is validated."""
        if isinstance(data, _Section):
            data = data.to_dict()
        sampled = data.get("sampled", {}) if isinstance(data, Mapping) else None
        config = handler(data)
        config._sampled_follows = isinstance(sampled, Mapping) and "duration" not in sampled
        return config

    @classmethod
    def _prepare(cls, section):
        """Defaults that depend on other keys: ``sampled.duration``, the joint velocity,
        the sensing section's per-robot defaults."""
        robot = section.get("robot")
        dof = ROBOT_DOF.get(robot) if isinstance(robot, str) else None
        sampled = section.get("sampled", {})
        if isinstance(sampled, Mapping) and "duration" not in sampled:
            if "duration" in section:
                section["sampled"] = {**sampled, "duration": section["duration"]}
        joints = section.get("joints")
        if isinstance(joints, Mapping) and "initial_velocity" not in joints and dof:
            section["joints"] = {**joints, "initial_velocity": [0.0] * dof}
        sensing = section.get("sensing", {})
        if isinstance(sensing, Mapping):
            sensing = dict(sensing)
            paper = robot == _PAPER_ARM
            defaults = SENSING_DEFAULTS
            if paper:
                sensing.setdefault("gear_ratios", defaults["gear_ratios"])
            for name in ("encoder", "torque_limits"):
                sub = sensing.get(name, {})
                if isinstance(sub, Mapping):
                    sub = {**sub}
                    sub.setdefault("enabled", paper and defaults[name]["enabled"])
                    if name == "torque_limits" and paper:
                        sub.setdefault("motor_power_W", defaults[name]["motor_power_W"])
                    sensing[name] = sub
            section["sensing"] = sensing
        return section

    @_model_validator(mode="after")
    def _consistent(self):
        dof = ROBOT_DOF[self.robot]
        for name in ("initial", "desired", "initial_velocity"):
            array = getattr(self.joints, name)
            if array.shape != (dof,):
                _fail(
                    f"wrong shape (got {array.shape}, expected ({dof},): {self.robot} has"
                    f" {dof} joints)",
                    f"joints.{name}",
                )
        _sized_gain(self.gains.K1, dof, "gains.K1", f"{self.robot} has {dof} joints")
        n_params, why = self._parameter_count()
        _sized_gain(self.gains.Gamma, n_params, "gains.Gamma", why)
        if self.estimator.kind != "gradient" and self.estimator.gamma is None:
            if np.ndim(self.gains.Gamma) != 0:
                _fail(
                    "missing required key (required when kind is not 'gradient' and"
                    " gains.Gamma is not a scalar)",
                    "estimator.gamma",
                )
        for key, length in (
            ("duration", self.duration),
            ("sampled.duration", self.sampled.duration),
        ):
            problem = _run_length_problem(length, self.sampling_period)
            if problem:
                _fail(problem, key)
        true = self.camera.true
        half = min(true.width, true.height) / 2.0
        if self.image_margin >= half:
            _fail(
                f"{_show(self.image_margin)} px leaves no image ({true.width} x {true.height}"
                f" image: the margin must be less than {half:g} px)",
                "image_margin",
            )
        if self.features.lines is not None:
            diagonal = math.hypot(true.width, true.height)
            if self.features.lines.min_chord_px > diagonal:
                _fail(
                    f"{_show(self.features.lines.min_chord_px)} px is longer than the image"
                    f" diagonal ({diagonal:.0f} px): the line could never be seen",
                    "features.lines.min_chord_px",
                )
        self._check_sensing(dof)
        return self

    def _parameter_count(self):
        if self.features.points is not None:
            count = self.features.points.n_points
            points = f"{count} point" + ("s" if count > 1 else "")
            return n_point_parameters(count), f"27 S + 11 parameters for {points}"
        parameterization = self.features.lines.parameterization
        # PARAMETERIZATIONS counts the products phi; one of them is fixed (vslib.lines)
        n_params = PARAMETERIZATIONS[parameterization] - 1
        return n_params, f"{n_params} parameters of the {parameterization!r} line model"

    def _check_sensing(self, dof):
        sensing = self.sensing
        limits = sensing.torque_limits
        if sensing.gear_ratios is not None and sensing.gear_ratios.shape[0] != dof:
            _fail(
                f"wrong shape (got {sensing.gear_ratios.shape}, expected {dof} rows: one per"
                " joint)",
                "sensing.gear_ratios",
            )
        if limits.motor_power_W is not None and limits.motor_power_W.shape != (dof,):
            _fail(
                f"wrong shape (got {limits.motor_power_W.shape}, expected ({dof},): one per joint)",
                "sensing.torque_limits.motor_power_W",
            )
        if (sensing.encoder.enabled or limits.enabled) and sensing.gear_ratios is None:
            _fail(
                "missing required key (required when encoders or torque limits are enabled)",
                "sensing.gear_ratios",
            )
        if limits.enabled:
            if limits.motor_power_W is None:
                _fail(
                    "missing required key (required when torque limits are enabled)",
                    "sensing.torque_limits.motor_power_W",
                )
            ratios = sensing.gear_ratios[:, 0] / sensing.gear_ratios[:, 1]
            torque = torque_limits_from_power(
                limits.motor_power_W, ratios, limits.no_load_speed_rpm
            )
            if float(np.max(torque)) > MAX_TORQUE_LIMIT:
                _fail(
                    f"these motors give stall torques up to {float(np.max(torque)):.3g} N m at"
                    f" the joints, more than {MAX_TORQUE_LIMIT:g} N m: check motor_power_W,"
                    " no_load_speed_rpm and gear_ratios",
                    "sensing.torque_limits",
                )

    # -- use ------------------------------------------------------------------------
    def to_dict(self):
        """The configuration as nested plain dicts, as a file would give it: a
        ``sampled.duration`` that the file left out stays out (it follows ``duration``)."""
        data = super().to_dict()
        if self._sampled_follows:
            data["sampled"] = {k: v for k, v in data["sampled"].items() if k != "duration"}
        return data

    @property
    def source(self):
        """The file this configuration was read from (used in error messages)."""
        return self._source

    @property
    def kind(self):
        """``"points"`` or ``"lines"``."""
        return self.features.kind

    @property
    def feature(self):
        """The feature section: a `PointsConfig` or a `LinesConfig`."""
        return getattr(self.features, self.kind)

    @property
    def dof(self):
        """Number of joints of the robot."""
        return ROBOT_DOF[self.robot]

    def replace(self, changes=None, /, **more):
        """A copy with some values changed, validated again like a file.

        Keys are top-level names or dotted paths (``"gains.Gamma"``,
        ``"features.lines.true.point"``); a mapping merges into the section it names, any
        other value (a number, a list, an array, a section object) replaces the value.

        Examples
        --------
        >>> here = os.path.dirname(__file__)
        >>> config = load_config(os.path.join(here, "..", "data", "experiments", "one_point.yaml"))
        >>> config.replace(**{"gains.K1": 30.0}).gains.K1, config.gains.K1
        (30.0, 40.0)
        >>> config.replace(gains={"K1": -1.0})
        Traceback (most recent call last):
        ...
        vslib.errors.ConfigError: ...one_point.yaml: gains.K1: must be positive, got -1.0

        A ``sampled.duration`` that the file leaves out follows ``duration``:

        >>> line = load_config(os.path.join(here, "..", "data", "experiments", "line.yaml"))
        >>> shorter = line.replace(duration=1.0)
        >>> line.sampled.duration, shorter.duration, shorter.sampled.duration
        (5.0, 1.0, 1.0)
        """
        data = with_changes(self.to_dict(), {**(changes or {}), **more}, self._source)
        return validate_config(data, source=self._source)

    def model_copy(self, *, update=None, deep=False):
        """Like `replace` (validated again); ``deep`` is accepted and has no effect."""
        return self.replace(update or {})


def with_changes(data, changes, source="<config>"):
    """``data`` (nested dicts, e.g. a section's `to_dict`) with ``changes`` merged in, the
    way `ExperimentConfig.replace` merges them: a dotted key names a nested value, a mapping
    merges into the section it names, any other value replaces it. ``data`` is changed in
    place and returned; nothing is validated here.

    Raises
    ------
    ConfigError
        ``"<source>: <key>: not a section"`` where a dotted key runs through a value.
    """
    for key, value in dict(changes).items():
        _merge(data, str(key).split("."), value, source)
    return data


def _merge(data, path, value, source):
    node = data
    for depth, key in enumerate(path[:-1]):
        child = node.get(key)
        if isinstance(child, _Section):
            child = child.to_dict()
        if child is None:
            child = {}
        if not isinstance(child, dict):
            raise ConfigError(f"{source}: {'.'.join(path[: depth + 1])}: not a section")
        node[key] = child = dict(child)
        node = child
    last = path[-1]
    if isinstance(value, Mapping) and isinstance(node.get(last), (dict, _Section)):
        current = node[last]
        merged = dict(current.to_dict() if isinstance(current, _Section) else current)
        for key, item in value.items():
            _merge(merged, [key], item, source)
        node[last] = merged
    else:
        node[last] = value


def _sized_gain(value, size, key, why):
    try:
        as_gain(value, size, "gain")
    except GainError as exc:
        _fail(f"{str(exc).removeprefix('gain: ')} ({why})", key)


def _run_length_problem(duration, sampling_period):
    steps = duration / sampling_period
    if steps > MAX_STEPS:
        shown = f"{steps:,.2f}"
        if float(shown.replace(",", "")) <= MAX_STEPS:  # just past the bound: every digit
            shown = f"{steps:,.12g}"
        return (
            f"{duration:.12g} s is more than {MAX_STEPS:,} sampling periods of"
            f" {sampling_period:g} s ({shown}): a run may take at most {MAX_STEPS:,}"
            " (MAX_STEPS)"
        )
    points = LOG_POINTS_PER_PERIOD * steps
    if points > MAX_LOG_POINTS:
        return (
            f"{duration:.12g} s needs {points:,.0f} logging points in continuous mode: at"
            f" most {MAX_LOG_POINTS:,} (MAX_LOG_POINTS)"
        )
    return None


def check_run_length(duration, sampling_period, key="duration"):
    """Refuse a run longer than the bounds (`MAX_STEPS`, `MAX_LOG_POINTS`).

    For a duration given after loading (a notebook parameter, ``vslib run --duration``).

    Raises
    ------
    ConfigError
        ``"<key>: ..."`` if ``duration`` is not a positive finite number or too long.
    """
    if not _is_number(duration) or not math.isfinite(duration) or not duration > 0:
        raise ConfigError(f"{key}: must be a positive, finite number, got {_show(duration)}")
    problem = _run_length_problem(float(duration), float(sampling_period))
    if problem:
        raise ConfigError(f"{key}: {problem}")


def check_rotation(R, name, tol):
    """Check that ``R`` is a rotation matrix to within ``tol``; return its defect.

    Raises
    ------
    ConfigError
        If ``R`` is not a finite 3x3 array, ``max|R^T R - I| > tol`` or ``det R <= 0``.

    Examples
    --------
    >>> defect = check_rotation([[-0.3, 0, 0.95], [0, -1, 0], [0.95, 0, 0.3]], "T_hat", 0.05)
    >>> round(defect, 6)
    0.0075
    """
    matrix = np.asarray(R, dtype=float)
    if matrix.shape != (3, 3) or not np.all(np.isfinite(matrix)):
        raise ConfigError(f"{name}: must be a finite 3x3 array, got shape {matrix.shape}")
    defect, problem = _rotation_problem(matrix, tol)
    if problem:
        raise ConfigError(f"{name}: {problem}")
    return defect


# -- reading ----------------------------------------------------------------------------
#: The top-level keys that mark each kind of YAML file of the project (every one of them
#: present) and what reads that kind: for the message when a file of one kind is given
#: where another is wanted (`check_file_kind`).
FILE_KINDS = {
    "an experiment file": (("robot", "camera", "gains"), "vslib run or vslib.load_config"),
    "a sweep spec": (("sweep", "uncertainty"), "vslib sweep or vslib.sweeps.load_sweep"),
    "a baselines file": (
        ("roa", "p3p", "gamma_sweep"),
        "vslib.baselines.load_baselines (notebook 06)",
    ),
    "a timing-grids file": (
        ("hybrid_gain_scale", "noise_latency"),
        "vslib.multirate.load_timing_grids (notebook 06)",
    ),
}


def check_file_kind(raw, source, wanted):
    """Refuse a file of another kind of `FILE_KINDS` than ``wanted``, saying which kind
    it is and what reads it (instead of an "unknown key" about its first key).

    >>> spec = {"sweep": "A", "uncertainty": {}}
    >>> check_file_kind(spec, "A.yaml", "an experiment file")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    vslib.errors.ConfigError: A.yaml: this is a sweep spec (it has sweep, uncertainty), ...
    """
    if not isinstance(raw, dict) or all(key in raw for key in FILE_KINDS[wanted][0]):
        return
    for kind, (keys, reader) in FILE_KINDS.items():
        if kind != wanted and all(key in raw for key in keys):
            raise ConfigError(
                f"{source}: this is {kind} (it has {', '.join(keys)}), not {wanted}:"
                f" read it with {reader}"
            )


def validate_config(raw, source="<dict>"):
    """Validate an already-parsed configuration (a mapping, e.g. from ``yaml.safe_load``,
    or the `ExperimentConfig.to_dict` of a config) and return an `ExperimentConfig`.

    Raises
    ------
    ConfigError
        ``"<source>: <dotted.key>: <what is wrong>"``.
    """
    check_file_kind(raw, source, "an experiment file")
    try:
        config = ExperimentConfig.model_validate(raw)
    except ValidationError as error:
        raise config_error(error, source) from None
    config._source = source
    return config


def load_config(path):
    """Read and validate an experiment YAML file (or return a validated config as is).

    Parameters
    ----------
    path : str, os.PathLike or ExperimentConfig

    Returns
    -------
    ExperimentConfig

    Raises
    ------
    ConfigError
        If the file cannot be read, is not UTF-8 YAML within the reader's bounds, or does
        not match the format; the message names the file and the dotted key.
    """
    if isinstance(path, ExperimentConfig):
        return path
    raw, source = read_yaml(path, what="an experiment file")
    return validate_config(raw, source=source)


def read_yaml(path, what="a configuration file"):
    """Read a YAML file with this module's bounded, safe reader (see "The YAML reader").

    For other validated files (`vslib.sweeps`) as for experiment files.

    Parameters
    ----------
    path : str or os.PathLike
    what : str
        What the file should be, for the message when it is too large.

    Returns
    -------
    raw : object
        The parsed document (plain dicts, lists, numbers and strings).
    source : str
        ``os.fspath(path)``, the name used in error messages.

    Raises
    ------
    ConfigError
        If the file cannot be read, is larger than MAX_FILE_BYTES, is not UTF-8 or not
        YAML within the reader's bounds; the message starts with the file name.
    """
    source = os.fspath(path)
    try:
        with open(path, "rb") as stream:
            data = stream.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ConfigError(f"{source}: cannot read the file: {exc.strerror or exc}") from None
    if len(data) > MAX_FILE_BYTES:
        raise ConfigError(f"{source}: larger than {MAX_FILE_BYTES} bytes: not {what}")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"{source}: not UTF-8 text: byte 0x{data[exc.start]:02x} at offset {exc.start}"
            " cannot be decoded (save the file as UTF-8)"
        ) from None
    return _parse_yaml(text, source), source


def _parse_yaml(text, source):
    loader = None
    try:
        loader = _ConfigLoader(text)  # the reader refuses control characters here
        node = loader.get_single_node()
        if node is None:
            raise ConfigError(f"{source}: the file is empty")
        _check_expanded_size(node)
        return loader.construct_document(node)
    except yaml.YAMLError as error:
        raise ConfigError(f"{source}: not valid YAML: {_yaml_message(error)}") from None
    finally:
        if loader is not None:
            loader.dispose()


def _yaml_message(error):
    if isinstance(error, yaml.reader.ReaderError):
        char = error.character
        shown = f"#x{char:04x}" if isinstance(char, int) else repr(char)
        return f"character {shown} at offset {error.position} is not allowed in YAML"
    mark = getattr(error, "problem_mark", None)
    problem = getattr(error, "problem", None) or str(error)
    context = getattr(error, "context", None)
    where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
    return where + (f"{context}: " if context else "") + problem


def _children(node):
    if isinstance(node, yaml.SequenceNode):
        return node.value
    if isinstance(node, yaml.MappingNode):
        return [item for pair in node.value for item in pair]
    return ()


def _check_expanded_size(root):
    """Refuse a document whose aliases expand to more than MAX_YAML_NODES nodes, or that
    refers to itself; linear in the number of distinct nodes."""
    sizes, started = {}, set()
    stack = [(root, False)]
    while stack:
        node, done = stack.pop()
        ident = id(node)
        if done:
            sizes[ident] = 1 + sum(sizes[id(child)] for child in _children(node))
            started.discard(ident)
            if sizes[ident] > MAX_YAML_NODES:
                raise yaml.composer.ComposerError(
                    None,
                    None,
                    f"aliases expand to more than {MAX_YAML_NODES} values (MAX_YAML_NODES):"
                    " refused (an alias bomb?)",
                    node.start_mark,
                )
            continue
        if ident in sizes:
            continue
        started.add(ident)
        stack.append((node, True))
        for child in _children(node):
            if id(child) in started:
                raise yaml.composer.ComposerError(
                    None,
                    None,
                    "an alias refers to a value that contains it: refused",
                    child.start_mark,
                )
            if id(child) not in sizes:
                stack.append((child, False))


class _ConfigLoader(yaml.SafeLoader):
    """SafeLoader with bounded nesting, keys read as written, duplicate keys refused,
    merge keys with YAML's override rule, and a clear word on unknown tags."""

    _depth = 0

    def compose_node(self, parent, index):
        self._depth += 1
        try:
            if self._depth > MAX_YAML_DEPTH:
                raise yaml.composer.ComposerError(
                    None,
                    None,
                    f"nested more than {MAX_YAML_DEPTH} levels deep (MAX_YAML_DEPTH): refused",
                    self.peek_event().start_mark,
                )
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_undefined(self, node):
        raise yaml.constructor.ConstructorError(
            None,
            None,
            f"the tag {node.tag!r} is not allowed: a configuration holds plain numbers,"
            " strings, lists and mappings",
            node.start_mark,
        )


def _construct_mapping(loader, node, deep=False):
    if not isinstance(node, yaml.MappingNode):
        raise yaml.constructor.ConstructorError(
            None, None, f"expected a mapping, found {node.id}", node.start_mark
        )
    seen = set()
    for key_node, _ in node.value:
        if not isinstance(key_node, yaml.ScalarNode):
            raise yaml.constructor.ConstructorError(
                "while reading a mapping",
                node.start_mark,
                "keys must be plain strings",
                key_node.start_mark,
            )
        if key_node.value in seen:
            raise yaml.constructor.ConstructorError(
                "while reading a mapping",
                node.start_mark,
                f"duplicate key {key_node.value!r}",
                key_node.start_mark,
            )
        seen.add(key_node.value)
    # Merge keys: the merged pairs come first, the keys written here override them.
    loader.flatten_mapping(node)
    mapping: dict[str, Any] = {}
    for key_node, value_node in node.value:
        mapping[key_node.value] = loader.construct_object(value_node, deep=deep)
    return mapping


_ConfigLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)
_ConfigLoader.add_constructor(None, _ConfigLoader.construct_undefined)
