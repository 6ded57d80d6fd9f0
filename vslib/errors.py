"""Exceptions raised by vslib, and the two checks of plain arguments that every layer
shares (`positive_number`, `refuse_string`).

Every error names the problem (a wrong shape, a non-positive gain, a feature behind
the camera, ...) so that a notebook or a simulation never goes on with a silent NaN.
"""

import math
import numbers

__all__ = [
    "VslibError",
    "ConfigError",
    "ShapeError",
    "GainError",
    "FeatureBehindCameraError",
    "FeatureOutOfViewError",
    "SingularEstimateError",
    "DegenerateLineError",
    "SimulationInputError",
    "MissingExtraError",
    "positive_number",
    "refuse_string",
]


class VslibError(Exception):
    """Base class of every vslib error."""


class ConfigError(VslibError, ValueError):
    """An experiment configuration is invalid (unknown key, wrong shape, bad value)."""


class ShapeError(VslibError, ValueError):
    """An array argument has the wrong shape."""


class GainError(VslibError, ValueError):
    """A gain is not positive (definite) or not finite."""


class FeatureBehindCameraError(VslibError, ValueError):
    """A feature has non-positive depth: it is behind (or in the plane of) the camera."""


class FeatureOutOfViewError(VslibError, ValueError):
    """A feature projects outside the image."""


class SingularEstimateError(VslibError, ValueError):
    """An estimate is degenerate: zero fixed parameter, non-positive estimated depth."""


class DegenerateLineError(VslibError, ValueError):
    """A line feature is degenerate: a zero direction, a line through the camera centre
    (``b = 0``: its image is a point), an image normal that is not a unit vector, or a
    sign of the image normal that cannot be decided (Sec. II.D)."""


class SimulationInputError(VslibError, ValueError):
    """A simulator was asked for something it cannot run: an unknown mode, a duration
    that is not positive, more samples than the simulator's bound."""


class MissingExtraError(VslibError, ImportError):
    """An optional package is not installed; the message names the extra that has it
    and how to install it (``vslib run`` and ``vslib sweep`` exit 2 with it)."""

    @classmethod
    def of(cls, package, extra, purpose=None):
        """The error for ``package`` of the extra ``extra``, what it is needed for in
        ``purpose``.

        >>> print(MissingExtraError.of("pybullet", "pybullet"))
        pybullet is not installed: pip install -e '.[pybullet]' (make installs it)
        """
        needed = f" ({purpose})" if purpose else ""
        return cls(
            f"{package} is not installed{needed}: pip install -e '.[{extra}]' (make installs it)"
        )


def positive_number(value, key, what="a positive number", error=None):
    """``value`` as a float if it is a positive, finite real number, else ``error``
    (default `SimulationInputError`) naming ``key``: a bool or a string is no number
    (``float("0.1")`` would take text).

    >>> positive_number(2, "duration")
    2.0
    >>> positive_number("0.1", "duration", "a number of seconds")
    Traceback (most recent call last):
    ...
    vslib.errors.SimulationInputError: duration: expected a number of seconds, got str
    """
    error = SimulationInputError if error is None else error
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise error(f"{key}: expected {what}, got {type(value).__name__}")
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise error(f"{key}: must be positive and finite, got {value}")
    return value


def refuse_string(value, key, what="a list of names", error=None):
    """Refuse a bare string where a sequence is meant (it would be read as its letters),
    with ``error`` (default `ConfigError`) naming ``key``.

    >>> refuse_string(["frozen"], "controllers")
    >>> refuse_string("frozen", "controllers")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    vslib.errors.ConfigError: controllers: a list of names, got the string 'frozen' (give ...)
    """
    if isinstance(value, str):
        error = ConfigError if error is None else error
        raise error(f"{key}: {what}, got the string {value!r} (give [{value!r}])")
