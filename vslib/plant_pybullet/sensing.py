"""Sensing models of the pybullet plant: encoders behind gearheads, joint velocities by
differencing (optionally low-passed), camera latency, pixel noise and torque limits from
the motors' power (Sec. V), as the ``sensing`` section of a configuration describes them.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import numbers
from dataclasses import dataclass

import numpy as np

__all__ = [
    "SENSING_FEATURES",
    "VELOCITY_METHODS",
    "SensingOptions",
    "Sensors",
    "sensing_variants",
    "encoder_resolution",
    "torque_limits_from_power",
    "sensing_record",
]

#: How the image features are obtained: measured from the rendered image, or the ideal
#: pinhole projection at the true joints.
SENSING_FEATURES = ("rendered", "model")
#: How the joint velocities are obtained: differenced angles (the paper's), or pybullet's.
VELOCITY_METHODS = ("difference", "true")


def encoder_resolution(pulses_per_turn, gear_ratios):
    """Joint-angle resolution (rad) of motor encoders behind gearheads.

    One count is ``2 pi / (pulses_per_turn * N)`` at the joint, ``N`` = motor turns per
    joint turn. The paper's 2000 pulses/turn with ``480:49, 12:1, 384:49`` give
    ``3.21e-4, 2.62e-4, 4.01e-4`` rad (0.0184, 0.0150, 0.0230 deg). We count each pulse
    once (no x4 quadrature decoding: the paper does not say, and this is the coarser case).
    """
    ratios = np.asarray(gear_ratios, dtype=float)
    return 2.0 * math.pi / (float(pulses_per_turn) * ratios)


def torque_limits_from_power(motor_power_W, gear_ratios, no_load_speed_rpm):
    """Peak joint torques (N m) from the motors' powers, speed and gear ratios.

    A DC motor's torque falls linearly from the stall torque ``tau_s`` at rest to 0 at the
    no-load speed ``w0``; its largest mechanical power is ``tau_s w0 / 4`` (at half
    speed). Taking the rated power ``P`` as that largest power gives
    ``tau_s = 4 P / w0`` at the motor and ``4 P N / w0`` at the joint (gear efficiency 1).
    Assumed: ``w0`` = 8000 rpm by default (the paper gives only 20, 10, 10 W; small
    24 V DC motors of that size run at 5000-10000 rpm unloaded). With the paper's gear
    ratios this gives 0.94, 0.57 and 0.37 N m, against a static gravity torque of about
    0.29 N m at joint 2 in experiment A; continuous ratings are lower (about a third).
    """
    power = np.asarray(motor_power_W, dtype=float)
    ratios = np.asarray(gear_ratios, dtype=float)
    w0 = float(no_load_speed_rpm) * 2.0 * math.pi / 60.0
    return 4.0 * power * ratios / w0


@dataclass(frozen=True)
class SensingOptions:
    """What the controller sees, as in the ``sensing`` section of a configuration.

    Attributes
    ----------
    features : {"rendered", "model"}
        ``"rendered"``: image features measured from the rendered image (`vslib.vision`);
        ``"model"``: the pinhole projection at the true joints (ideal).
    encoder_resolution : ndarray or None
        Joint resolution (rad) of the encoders (`encoder_resolution`); None: exact angles.
        A reading is ``floor(q / res) res`` (an incremental count from ``q = 0``).
    velocity : {"difference", "true"}
        ``"difference"``: ``(q_k - q_{k-1}) / T`` of the measured angles at the sampling
        instants (zero at the first one), the paper's method; ``"true"``: pybullet's.
    velocity_filter_time_constant : float
        Time constant (s) of a first-order low-pass on the differenced velocity
        (``alpha = exp(-T / tc)``); 0: none.
    pixel_noise_std : float
        Standard deviation (px) of Gaussian noise added to each measured coordinate.
    camera_latency_frames : int
        The controller uses the image taken this many sampling periods ago. Stored frames
        pair an image with the joints read when it was taken (a time-stamped camera).
    torque_limits : ndarray or None
        Symmetric limits (N m) on the applied torque (`torque_limits_from_power`).
    render_windows : bool
        With rendered point features, render only a window around each marker
        (`vslib.plant_pybullet.Scene.render_markers`) instead of the whole image: much
        cheaper (notebook 05 prints the ratio), the same pixels but for a rare edge pixel
        of a marker (a 0.02 px change of one centroid now and then). Off by default; the
        one-option runs of `sensing_variants` use it. A line is always measured on the
        whole image.
    """

    features: str = "rendered"
    encoder_resolution: np.ndarray | None = None
    velocity: str = "true"
    velocity_filter_time_constant: float = 0.0
    pixel_noise_std: float = 0.0
    camera_latency_frames: int = 0
    torque_limits: np.ndarray | None = None
    render_windows: bool = False

    def __post_init__(self):
        if self.features not in SENSING_FEATURES:
            raise ValueError(f"features must be one of {SENSING_FEATURES}, got {self.features!r}")
        if self.velocity not in VELOCITY_METHODS:
            raise ValueError(f"velocity must be one of {VELOCITY_METHODS}, got {self.velocity!r}")
        for name in ("velocity_filter_time_constant", "pixel_noise_std"):
            value = getattr(self, name)
            if not (isinstance(value, numbers.Real) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name}: must be a finite number >= 0, got {value!r}")
        if int(self.camera_latency_frames) != self.camera_latency_frames or (
            self.camera_latency_frames < 0
        ):
            raise ValueError("camera_latency_frames must be a non-negative integer")

    @classmethod
    def ideal(cls, features="model"):
        """Exact joint states, no noise, no latency, no limits (features as given)."""
        return cls(features=features)

    @classmethod
    def from_config(cls, sensing, **overrides):
        """Options from a validated ``sensing`` section (`vslib.config.SensingConfig`),
        with overrides.

        ``overrides`` are attribute values of this class, e.g. ``camera_latency_frames=0``.
        """
        pairs = sensing.gear_ratios
        ratios = None if pairs is None else np.array([m / j for m, j in pairs], dtype=float)
        encoder = sensing.encoder
        limits = sensing.torque_limits
        velocity = sensing.velocity
        values = {
            "features": sensing.features,
            "encoder_resolution": (
                encoder_resolution(encoder.pulses_per_turn, ratios) if encoder.enabled else None
            ),
            "velocity": velocity.method,
            "velocity_filter_time_constant": velocity.filter_time_constant,
            "pixel_noise_std": sensing.pixel_noise_std,
            "camera_latency_frames": sensing.camera_latency_frames,
            "torque_limits": (
                torque_limits_from_power(limits.motor_power_W, ratios, limits.no_load_speed_rpm)
                if limits.enabled
                else None
            ),
        }
        values.update(overrides)
        return cls(**values)

    def replace(self, **changes):
        """A copy with some attributes changed."""
        return dataclasses.replace(self, **changes)


def sensing_variants(full, pixel_noise_std=0.5):
    """One option at a time: ideal sensing (rendered features), each option of ``full``
    alone, then all of ``full``. Returns ``{label: SensingOptions}``.

    The one-option runs render only the markers' windows (``render_windows``: notebook
    05's full-size runs end at the same numbers either way); "all of the config" is
    ``full`` itself, whose chattering run ends at another error after one pixel's change."""
    ideal = SensingOptions.ideal(features="rendered").replace(render_windows=True)
    return {
        "ideal joints, rendered image": ideal,
        "encoder quantization": ideal.replace(encoder_resolution=full.encoder_resolution),
        "differenced velocity": ideal.replace(
            velocity="difference",
            velocity_filter_time_constant=full.velocity_filter_time_constant,
        ),
        f"pixel noise {pixel_noise_std:g} px": ideal.replace(pixel_noise_std=pixel_noise_std),
        "one frame latency": ideal.replace(camera_latency_frames=1),
        "torque limits": ideal.replace(torque_limits=full.torque_limits),
        "all of the config": full,
    }


# -- camera matrices --------------------------------------------------------------------


class Sensors:
    """Encoders, velocity estimate, camera latency and pixel noise of one run."""

    def __init__(self, options, period, q0, rng):
        self.options = options
        self.period = period
        self.rng = rng
        self.q_previous = None
        self.qd_filtered = None
        self.alpha = (
            math.exp(-period / options.velocity_filter_time_constant)
            if options.velocity_filter_time_constant > 0
            else 0.0
        )
        self.queue = collections.deque(maxlen=options.camera_latency_frames + 1)

    def joints(self, q, qd):
        resolution = self.options.encoder_resolution
        q_measured = q.copy() if resolution is None else np.floor(q / resolution) * resolution
        if self.options.velocity == "true":
            qd_measured = qd.copy()
        else:
            previous = q_measured if self.q_previous is None else self.q_previous
            raw = (q_measured - previous) / self.period
            if self.qd_filtered is None:
                self.qd_filtered = raw
            self.qd_filtered = self.alpha * self.qd_filtered + (1.0 - self.alpha) * raw
            qd_measured = self.qd_filtered.copy()
        self.q_previous = q_measured
        return q_measured, qd_measured

    def image(self, q_measured, image, perturb=None):
        """Push the image taken now; return ``(image_used, q_at_its_capture)``.

        Pixel noise: ``perturb(image, rng, std)`` when given (a line's noise is on its
        image position, `LineMeasurement.perturb`), else Gaussian noise on each coordinate.
        """
        if self.options.pixel_noise_std > 0:
            if perturb is None:
                image = image + self.rng.normal(0.0, self.options.pixel_noise_std, image.shape)
            else:
                image = perturb(image, self.rng, self.options.pixel_noise_std)
        self.queue.append((image, q_measured))
        return self.queue[0]


def sensing_record(sensing):
    """The options of a run as a JSON-ready dict (for ``info["sensing"]``)."""
    record = dataclasses.asdict(sensing)
    for key, value in record.items():
        if isinstance(value, np.ndarray):
            record[key] = value.tolist()
    return record
