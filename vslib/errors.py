"""Exceptions raised by vslib.

Every error names the problem (a wrong shape, a non-positive gain, a feature behind
the camera, ...) so that a notebook or a simulation never goes on with a silent NaN.
"""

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
