"""The bad-input suite: mutations of the four experiment files, each loaded, built and (if
it builds) run briefly in sampled mode with the file's gain scale.

Every mutation ends "clear" (a `VslibError` whose message names the file and the key, or
for a file the YAML reader refuses, the cause) or "status" (the run ended with a status of
`vslib.simulate.STATUSES`); "other" is anything else (a bare KeyError, a scipy or numpy
exception, a message that names no key). Each mutation says which of the two it expects.
`test_tally` prints the tally and fails on any "other".
"""

from __future__ import annotations

import copy
import math
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import yaml

from vslib.config import load_config, validate_config
from vslib.errors import VslibError
from vslib.experiments import build_line_system, build_point_system, build_system
from vslib.simulate import STATUSES, simulate

DATA = Path(__file__).resolve().parents[1] / "data" / "experiments"
FILES = {"O": "one_point", "T": "three_points", "L": "line", "S": "six_dof"}
NAN, INF = float("nan"), float("inf")
#: Outcomes of the mutations run so far (name -> (outcome, detail)).
OUTCOMES: dict[str, tuple[str, str]] = {}
#: The xfail reason of a mutation the simulator cannot yet end with a status (tallied).
SIMULATOR = "the simulator cannot finish them"


class Mutation:
    """One bad input: ``change(raw)`` edits the parsed file, or ``text(source)`` returns
    the file's new text (str) or bytes. ``expect`` is "status" or the text a clear error
    must contain (the dotted key); ``builder`` replaces `build_system`."""

    def __init__(self, name, file, expect, change=None, text=None, builder=None, xfail=None):
        self.name, self.file, self.expect = name, FILES[file], expect
        self.change, self.text, self.builder, self.xfail = change, text, builder, xfail


def _node(raw, dotted):
    """The parent mapping and the key of ``dotted`` (``true`` is the key True of safe_load)."""
    *parents, last = dotted.split(".")
    node = raw
    for key in parents:
        node = node[True if key == "true" and True in node else key]
    return node, (True if last == "true" and True in node else last)


def put(dotted, value):
    def change(raw):
        node, key = _node(raw, dotted)
        node[key] = value

    return change


def drop(dotted):
    def change(raw):
        node, key = _node(raw, dotted)
        del node[key]

    return change


def rename(dotted, new):
    def change(raw):
        node, key = _node(raw, dotted)
        node[new] = node.pop(key)

    return change


def both(*changes):
    def change(raw):
        for item in changes:
            item(raw)

    return change


def replace_text(old, new):
    def text(source):
        assert old in source, old
        return source.replace(old, new, 1)

    return text


def append_text(extra):
    return lambda source: source + extra


def _laughs(levels=9, width=10):
    lines = ["lol0: &lol0 [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]"]
    for i in range(1, levels + 1):
        lines.append(f"lol{i}: &lol{i} [" + ", ".join([f"*lol{i - 1}"] * width) + "]")
    return "\n".join(lines) + "\n"


def _rotation_z(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _merged(source, extra):
    """The estimate's intrinsics written as a merge of the true ones, with overrides."""
    truth = "    intrinsics: {au: 2182.0, av: 2186.0, u0: 340.0, v0: 199.0}"
    estimate = "    intrinsics: {au: 2000.0, av: 2000.0, u0: 300.0, v0: 300.0}"
    assert truth in source and estimate in source
    source = source.replace(truth, truth.replace("intrinsics: ", "intrinsics: &truth "), 1)
    merged = "    intrinsics: {<<: *truth, au: 2000.0, av: 2000.0, u0: 300.0, v0: 300.0"
    return source.replace(estimate, merged + extra + "}", 1)


PAPER_T_HAT = [[-0.3, 0.0, 0.95, 0.0], [0.0, -1.0, 0.0, 0.0], [0.95, 0.0, 0.3, 1.0], [0, 0, 0, 1]]
_ROTATED = np.eye(4)
_ROTATED[:3] = _rotation_z(math.radians(100)) @ np.array(PAPER_T_HAT, dtype=float)[:3]
ASYMMETRIC_119 = np.eye(119) * 1.0e4
ASYMMETRIC_119[3, 7] = 1.0
THIRTY = [[0.726, 0.01 * i, 0.16] for i in range(30)]

M = Mutation
MUTATIONS = [
    # -- missing keys
    M("missing experiment", "O", "experiment: missing required key", drop("experiment")),
    M("missing robot", "O", "robot: missing", drop("robot")),
    M("missing au", "O", "camera.true.intrinsics.au: missing", drop("camera.true.intrinsics.au")),
    M(
        "missing T_ce",
        "O",
        "camera.initial_estimate.T_ce: missing",
        drop("camera.initial_estimate.T_ce"),
    ),
    M(
        "missing point estimate",
        "O",
        "features.points.initial_estimate: missing",
        drop("features.points.initial_estimate"),
    ),
    M("missing desired joints", "O", "joints.desired: missing", drop("joints.desired")),
    M("missing Gamma", "O", "gains.Gamma: missing", drop("gains.Gamma")),
    M("missing k", "O", "frames.k: missing", drop("frames.k")),
    M("missing sampling period", "O", "sampling_period: missing", drop("sampling_period")),
    M("missing duration", "O", "duration: missing", drop("duration")),
    M(
        "missing line direction",
        "L",
        "features.lines.true.direction: missing",
        drop("features.lines.true.direction"),
    ),
    M("missing spacing (time policy)", "O", "frames.spacing: missing", drop("frames.spacing")),
    M("missing features", "O", "features: missing", drop("features")),
    M(
        "missing translation",
        "L",
        "camera.true.T_ec.translation: missing",
        drop("camera.true.T_ec.translation"),
    ),
    # -- unknown and misspelled keys
    M("unknown top-level key", "O", "gain: unknown key 'gain'", put("gain", {"K1": 40})),
    M(
        "misspelled when_full",
        "O",
        "frames.when_ful: unknown key",
        rename("frames.when_full", "when_ful"),
    ),
    M(
        "unknown intrinsic",
        "O",
        "camera.true.intrinsics.focal: unknown key",
        put("camera.true.intrinsics.focal", 0.008),
    ),
    M(
        "misspelled parameterization",
        "L",
        "features.lines.parametrization: unknown key",
        put("features.lines.parametrization", "paper"),
    ),
    M(
        "unknown sensing key",
        "T",
        "sensing.camera_latency: unknown key",
        put("sensing", {"camera_latency": 1}),
    ),
    M("lower-case gamma", "O", "gains.gamma: unknown key", rename("gains.Gamma", "gamma")),
    M("unknown joints key", "S", "joints.final: unknown key", put("joints.final", [0.0] * 6)),
    M(
        "misspelled substeps",
        "O",
        "sampled.sub_steps: unknown key",
        rename("sampled.substeps", "sub_steps"),
    ),
    # -- wrong types
    M(
        "width a float",
        "O",
        "camera.true.width: must be an integer",
        put("camera.true.width", 640.5),
    ),
    M(
        "width a string",
        "O",
        "camera.true.width: must be an integer",
        put("camera.true.width", "640"),
    ),
    M("k a boolean", "O", "frames.k: must be an integer", put("frames.k", True)),
    M(
        "period as YAML 1.1 text",
        "O",
        "sampling_period: must be a number",
        put("sampling_period", "15e-3"),
    ),
    M("gain as YAML 1.1 text", "O", "write 1.0e+5", put("gains.B", "1.0e5")),
    M("experiment a number", "O", "experiment: must be a string", put("experiment", 5)),
    M("robot a list", "O", "robot: must be one of", put("robot", ["paper_arm"])),
    M("policy a number", "O", "frames.policy: must be one of", put("frames.policy", 3)),
    M(
        "enabled a string",
        "O",
        "sensing.encoder.enabled: must be true or false",
        put("sensing.encoder.enabled", "yes"),
    ),
    M("section null", "O", "sampled: must be a mapping", put("sampled", None)),
    M("joints a list", "O", "joints: must be a mapping", put("joints", [1, 2, 3])),
    M(
        "points a string",
        "O",
        "features.points.true: must be a number or a list",
        put("features.points.true", "0.7, 0, 0.1"),
    ),
    M(
        "parameterization a boolean",
        "L",
        "features.lines.parameterization: must be one of",
        put("features.lines.parameterization", True),
    ),
    M(
        "intrinsics a list",
        "O",
        "camera.initial_estimate.intrinsics: must be a mapping",
        put("camera.initial_estimate.intrinsics", [2000, 2000, 300, 300]),
    ),
    M(
        "string in an array",
        "O",
        "features.points.true[0][1]: must be a number",
        put("features.points.true", [[0.726, "a", 0.162]]),
    ),
    # -- wrong shapes
    M(
        "2-D points",
        "O",
        "features.points.true: wrong shape",
        put("features.points.true", [[0.726, -0.018]]),
    ),
    M(
        "estimate of another shape",
        "O",
        "features.points.initial_estimate: wrong shape",
        put("features.points.initial_estimate", [[1.0, -0.1, 0.2], [1.0, 0.0, 0.2]]),
    ),
    M("two desired joints", "O", "joints.desired: wrong shape", put("joints.desired", [0.0, 0.5])),
    M(
        "three joints on the PUMA",
        "S",
        "joints.initial: wrong shape",
        put("joints.initial", [0.0, 0.8, 3.1]),
    ),
    M(
        "2x2 rotation",
        "O",
        "camera.true.T_ec.rotation: wrong shape",
        put("camera.true.T_ec.rotation", [[1.0, 0.0], [0.0, 1.0]]),
    ),
    M(
        "3x4 T_ce",
        "O",
        "camera.initial_estimate.T_ce: wrong shape",
        put("camera.initial_estimate.T_ce", PAPER_T_HAT[:3]),
    ),
    M("Gamma of 39", "O", "gains.Gamma: wrong shape", put("gains.Gamma", [5000.0] * 39)),
    M("K1 of 2x2", "O", "gains.K1: wrong shape", put("gains.K1", [[40.0, 0.0], [0.0, 40.0]])),
    M("B of 3", "O", "gains.B: wrong shape", put("gains.B", [1e-5, 1e-5, 1e-5])),
    M(
        "line Gamma of 53 for paper",
        "L",
        "gains.Gamma: wrong shape",
        put("gains.Gamma", [1.0e7] * 53),
    ),
    M(
        "one gear ratio",
        "O",
        "sensing.gear_ratios: wrong shape",
        put("sensing.gear_ratios", [[1.0, 2.0]]),
    ),
    M(
        "three motor powers on the PUMA",
        "S",
        "sensing.torque_limits.motor_power_W: wrong shape",
        put("sensing.torque_limits.motor_power_W", [1.0, 2.0, 3.0]),
    ),
    M(
        "ragged points",
        "T",
        "features.points.true: rows of different lengths",
        put("features.points.true", [[0.7, 0.0, 0.1], [0.7, 0.0], [0.7, 0.1, 0.1]]),
    ),
    M("3-D gain", "O", "gains.K3: wrong shape", put("gains.K3", [[[0.001]]])),
    M("empty gain", "O", "gains.K1: must not be empty", put("gains.K1", [])),
    M("rectangular gain", "T", "gains.K1: wrong shape", put("gains.K1", [[1.0, 0.0, 0.0]] * 2)),
    # -- NaN and inf
    M("period NaN", "O", "sampling_period: must be finite", put("sampling_period", NAN)),
    M("K1 inf", "O", "gains.K1: must be finite", put("gains.K1", INF)),
    M(
        "NaN joint",
        "O",
        "joints.initial: must be finite",
        put("joints.initial", [NAN, 0.46, -0.42]),
    ),
    M(
        "au inf",
        "O",
        "camera.true.intrinsics.au: must be finite",
        put("camera.true.intrinsics.au", INF),
    ),
    M(
        "line point inf",
        "L",
        "features.lines.true.point: must be finite",
        put("features.lines.true.point", [INF, 0.38, 0.09]),
    ),
    M(
        "pixel noise NaN",
        "O",
        "sensing.pixel_noise_std: must be finite",
        put("sensing.pixel_noise_std", NAN),
    ),
    M(
        "NaN in Gamma",
        "O",
        "gains.Gamma: must be finite",
        put("gains.Gamma", [5000.0] * 37 + [NAN]),
    ),
    M(
        "NaN translation",
        "T",
        "camera.true.T_ec.translation: must be finite",
        put("camera.true.T_ec.translation", [NAN, 0.0, 0.02]),
    ),
    M("duration -inf", "L", "duration: must be finite", put("duration", -INF)),
    # -- zero, negative and absurd values
    M("period zero", "O", "sampling_period: must be positive", put("sampling_period", 0)),
    M("duration negative", "O", "duration: must be positive", put("duration", -1.0)),
    M("K1 zero", "O", "gains.K1: must be positive", put("gains.K1", 0)),
    M("Gamma negative", "O", "gains.Gamma: must be positive", put("gains.Gamma", -5000)),
    M("k zero", "O", "frames.k: must be >= 1", put("frames.k", 0)),
    M("k a million", "O", "frames.k: must be at most", put("frames.k", 10**6)),
    M("width zero", "O", "camera.true.width: must be >= 1", put("camera.true.width", 0)),
    M(
        "av negative",
        "O",
        "camera.true.intrinsics.av: must be positive",
        put("camera.true.intrinsics.av", -2186.0),
    ),
    M("margin negative", "O", "image_margin: must be >= 0", put("image_margin", -1.0)),
    M(
        "margin wider than the image",
        "O",
        "image_margin: 300.0 px leaves no image",
        put("image_margin", 300.0),
    ),
    M("line margin of half the image", "L", "image_margin:", put("image_margin", 240.0)),
    M("a million seconds", "O", "duration: 1000000 s is more than", put("duration", 1.0e6)),
    M("sampled duration too long", "O", "sampled.duration:", put("sampled.duration", 1.0e5)),
    M(
        "a million substeps",
        "O",
        "sampled.substeps: must be at most",
        put("sampled.substeps", 10**6),
    ),
    M(
        "latency of a million frames",
        "O",
        "sensing.camera_latency_frames: must be at most",
        put("sensing.camera_latency_frames", 10**6),
    ),
    M(
        "no-load speed 1e-12 rpm",
        "O",
        "sensing.torque_limits.no_load_speed_rpm",
        put("sensing.torque_limits.no_load_speed_rpm", 1.0e-12),
    ),
    M(
        "gigawatt motors",
        "O",
        "sensing.torque_limits.motor_power_W: entries must be at most",
        put("sensing.torque_limits.motor_power_W", [1.0e9, 1.0e9, 1.0e9]),
    ),
    M(
        "absurd stall torque",
        "O",
        "sensing.torque_limits: these motors give stall torques",
        both(
            put("sensing.torque_limits.no_load_speed_rpm", 1.0),
            put("sensing.torque_limits.motor_power_W", [1.0e5, 1.0e5, 1.0e5]),
        ),
    ),
    M(
        "gear ratio 1e12",
        "O",
        "sensing.gear_ratios: entries must be at most",
        put("sensing.gear_ratios", [[1.0e12, 1.0], [12.0, 1.0], [384.0, 49.0]]),
    ),
    M(
        "zero pulses",
        "O",
        "sensing.encoder.pulses_per_turn: must be >= 1",
        put("sensing.encoder.pulses_per_turn", 0),
    ),
    M("zero spacing", "O", "frames.spacing: must be positive", put("frames.spacing", 0.0)),
    M(
        "negative threshold",
        "O",
        "frames.threshold: must be positive",
        put("frames.threshold", -0.01),
    ),
    M("gain scale zero", "O", "sampled.gain_scale: must be positive", put("sampled.gain_scale", 0)),
    M(
        "chord longer than the diagonal",
        "L",
        "features.lines.min_chord_px:",
        put("features.lines.min_chord_px", 1.0e4),
    ),
    M(
        "principal point 1e12",
        "O",
        "camera.true.intrinsics.u0: must be at most",
        put("camera.true.intrinsics.u0", 1.0e12),
    ),
    M(
        "initial velocity 1e9",
        "O",
        "joints.initial_velocity: entries must be at most",
        put("joints.initial_velocity", [1.0e9, 0.0, 0.0]),
    ),
    M(
        "thirty points",
        "T",
        "features.points.true: at most",
        both(put("features.points.true", THIRTY), put("features.points.initial_estimate", THIRTY)),
    ),
    M("period of 100 s", "O", "sampling_period: must be at most", put("sampling_period", 100.0)),
    M(
        "point 1e6 m away",
        "T",
        "features.points.initial_estimate: entries must be at most",
        put("features.points.initial_estimate", [[1.0e6, 0.0, 0.0]] * 3),
    ),
    # -- indefinite and asymmetric gains
    M(
        "indefinite B",
        "O",
        "gains.B: must be symmetric positive definite",
        put("gains.B", [[1.0, 2.0], [2.0, 1.0]]),
    ),
    M(
        "asymmetric K3",
        "O",
        "gains.K3: must be symmetric positive definite",
        put("gains.K3", [[1.0, 0.1], [0.0, 1.0]]),
    ),
    M(
        "zero entry of K1",
        "O",
        "gains.K1: must be positive, got 0 at index 1",
        put("gains.K1", [40, 0, 40]),
    ),
    M(
        "negative eigenvalue of K1",
        "O",
        "gains.K1: must be symmetric positive definite",
        put("gains.K1", [[40.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 40.0]]),
    ),
    M(
        "indefinite line B",
        "L",
        "gains.B: must be symmetric positive definite",
        put("gains.B", [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]),
    ),
    M(
        "asymmetric 119x119 Gamma",
        "S",
        "gains.Gamma: must be symmetric positive definite",
        put("gains.Gamma", ASYMMETRIC_119.tolist()),
    ),
    M(
        "K3 of the wrong size for three points",
        "T",
        "gains.K3: wrong shape",
        put("gains.K3", [0.001] * 5),
    ),
    # -- rotations that are not rotations
    M(
        "non-orthonormal rotation",
        "O",
        "camera.true.T_ec.rotation: not a rotation",
        put("camera.true.T_ec.rotation", [[0, 0, 1], [0, -1, 0], [1, 0, 0.001]]),
    ),
    M(
        "reflection",
        "O",
        "camera.true.T_ec.rotation: not a rotation: det R",
        put("camera.true.T_ec.rotation", [[0, 0, 1], [0, 1, 0], [1, 0, 0]]),
    ),
    M(
        "estimate beyond tolerance",
        "O",
        "camera.initial_estimate.T_ce[:3, :3]: not a rotation",
        put(
            "camera.initial_estimate.T_ce",
            [[-0.3, 0, 0.95, 0], [0, -0.9, 0, 0], [0.95, 0, 0.3, 1], [0, 0, 0, 1]],
        ),
    ),
    M(
        "estimate last row",
        "O",
        "camera.initial_estimate.T_ce: last row must be",
        put("camera.initial_estimate.T_ce", PAPER_T_HAT[:3] + [[0.0, 0.0, 1.0, 1.0]]),
    ),
    M(
        "scaled identity",
        "S",
        "camera.true.T_ec.rotation: not a rotation",
        put("camera.true.T_ec.rotation", (2 * np.eye(3)).tolist()),
    ),
    M(
        "mirrored estimate",
        "L",
        "camera.initial_estimate.T_ce[:3, :3]: not a rotation: det",
        put(
            "camera.initial_estimate.T_ce",
            [[0.3, 0, -0.95, 0], [0, -1, 0, 0], [0.95, 0, 0.3, 1], [0, 0, 0, 1]],
        ),
    ),
    # -- features behind the camera or outside the image, unreachable goals
    M(
        "point behind the camera",
        "O",
        "joints.desired: the desired image",
        put("features.points.true", [[-0.7, 0.0, 0.16]]),
    ),
    M(
        "point far to the side",
        "O",
        "joints.initial: feature point 1 projects to",
        put("features.points.true", [[0.726, 0.3, 0.162]]),
    ),
    M(
        "goal outside the image",
        "O",
        "joints.desired: feature point 1 projects to",
        put("joints.desired", [0.6, 0.5, -0.5]),
    ),
    M(
        "start outside the image",
        "T",
        "joints.initial: feature point",
        put("joints.initial", [0.5, 0.46, -0.42]),
    ),
    M("goal facing away", "O", "joints.desired", put("joints.desired", [3.0, 0.5, -0.5])),
    M("goal folded back", "T", "joints.desired", put("joints.desired", [0.0, 0.5, 2.5])),
    M("line goal facing away", "L", "joints.desired", put("joints.desired", [-1.7, 0.75, -1.05])),
    M("line start facing away", "L", "joints.initial", put("joints.initial", [-1.7, 0.78, -1.06])),
    M(
        "line behind the camera",
        "L",
        "joints.",
        put("features.lines.true.point", [-0.03, -0.38, 0.09]),
    ),
    M(
        "estimate behind the estimated camera",
        "O",
        "camera.initial_estimate",
        put("features.points.initial_estimate", [[-1.0, 0.0, 0.2]]),
    ),
    M(
        "a PUMA point outside the image",
        "S",
        "joints.initial: feature point",
        put(
            "features.points.true",
            [
                [1.026, -0.075, 0.633],
                [1.026, -0.075, 0.683],
                [1.026, 0.4, 0.683],
                [1.046, -0.125, 0.633],
            ],
        ),
    ),
    M("margin hides the start", "O", "joints.initial:", put("image_margin", 200.0)),
    M("line margin hides the line", "L", "joints.initial:", put("image_margin", 230.0)),
    M(
        "line chord too short",
        "L",
        "joints.initial: the image line has a chord",
        put("features.lines.min_chord_px", 700.0),
    ),
    M("start at the goal", "O", "status", put("joints.initial", [0.0, 0.5, -0.5])),
    M("a nearby goal", "O", "status", put("joints.desired", [0.0, 0.52, -0.5])),
    M(
        "line of the other sign",
        "L",
        "features.lines.true",
        both(
            put("features.lines.true", {"point": [0.75, 0.0, 0.17], "direction": [0.2, 0.5, 0.85]}),
            put("joints.initial", [0.05, 0.46, -0.42]),
            put("joints.desired", [0.0, 0.5, -0.5]),
        ),
    ),
    M(
        "zero line direction",
        "L",
        "features.lines.initial_estimate.direction: must be non-zero",
        put("features.lines.initial_estimate.direction", [0.0, 0.0, 0.0]),
    ),
    M(
        "fixed parameter not a term-(24) product",
        "L",
        "features.lines.fixed_parameter",
        put("features.lines.fixed_parameter", "N11*x1u2"),
    ),
    M(
        "line Gamma vector for minimal",
        "L",
        "status",
        both(put("features.lines.parameterization", "minimal"), put("gains.Gamma", [1.0e7] * 53)),
    ),
    # -- the wrong kind of file
    M(
        "line file to the point builder",
        "L",
        "features: build_point_system needs features.points",
        builder=build_point_system,
    ),
    M(
        "point file to the line builder",
        "O",
        "features: build_line_system needs features.lines",
        builder=build_line_system,
    ),
    M(
        "two feature kinds",
        "O",
        "features: one feature kind per experiment",
        put(
            "features.lines",
            {
                "true": {"point": [0, 0, 1], "direction": [1, 0, 0]},
                "initial_estimate": {"point": [0, 0, 1], "direction": [1, 0, 0]},
            },
        ),
    ),
    # -- runs that must end with a status (the simulator's side)
    M("K1 of 1e12 on three points", "T", "status", put("gains.K1", 1.0e12)),
    M("B of 1e6 on one point", "O", "status", put("gains.B", 1.0e6)),
    M("Gamma of 1e-300", "O", "status", put("gains.Gamma", 1.0e-300)),
    M("initial velocity 1e6", "O", "status", put("joints.initial_velocity", [1.0e6, 0.0, 0.0])),
    M(
        "T_hat turned 100 deg",
        "O",
        "status",
        put("camera.initial_estimate.T_ce", _ROTATED.tolist()),
    ),
    M("line B of 1e300", "L", "status", put("gains.B", 1.0e300)),
    M("merge key that overrides a key", "O", "status", text=lambda s: _merged(s, "")),
    # -- files the YAML reader refuses
    M("billion laughs", "O", "aliases expand to more than", text=append_text(_laughs())),
    M(
        "alias bomb in a gain",
        "O",
        "aliases expand to more than",
        text=lambda s: _laughs() + s.replace("  Gamma: 5000 ", "  Gamma: *lol9 "),
    ),
    M(
        "recursive alias",
        "O",
        "an alias refers to a value that contains it",
        text=append_text("loop: &loop [*loop]\n"),
    ),
    M(
        "5000 levels deep",
        "O",
        "nested more than",
        text=append_text("deep: " + "[" * 5000 + "]" * 5000 + "\n"),
    ),
    M(
        "40 levels deep in a gain",
        "O",
        "nested more than",
        text=replace_text("  K1: 40 ", "  K1: " + "[" * 40 + "40" + "]" * 40 + " "),
    ),
    M(
        "python object tag",
        "O",
        "is not allowed",
        text=replace_text(
            "experiment: one_point", "experiment: !!python/object/apply:os.system ['true']"
        ),
    ),
    M(
        "python name tag",
        "O",
        "is not allowed",
        text=replace_text("experiment: one_point", "experiment: !!python/name:os.system"),
    ),
    M(
        "latin-1 file",
        "O",
        "not UTF-8 text",
        text=lambda s: ("# Expérience A\n" + s).encode("latin-1"),
    ),
    M("UTF-16 file", "O", "not UTF-8 text", text=lambda s: s.encode("utf-16")),
    M("duplicate key", "O", "duplicate key 'duration'", text=append_text("duration: 1.0\n")),
    M(
        "duplicate key beside a merge",
        "O",
        "duplicate key 'au'",
        text=lambda s: _merged(s, ", au: 3000.0"),
    ),
    M("tab indentation", "O", "not valid YAML", text=replace_text("  k: 19", "\tk: 19")),
    M("empty file", "O", "the file is empty", text=lambda s: ""),
    M("a list at the top", "O", "must be a mapping", text=lambda s: "- 1\n- 2\n"),
    M(
        "1.0e5 unquoted",
        "O",
        "gains.K1: must be a number or a list of numbers, got str '1.0e5'",
        text=replace_text("  K1: 40 ", "  K1: 1.0e5 "),
    ),
    M("1e-5 unquoted", "O", "write 1.0e-5", text=replace_text("  B: 1.0e-5 ", "  B: 1e-5 ")),
    M("NUL byte", "O", "not valid YAML", text=lambda s: s.replace("experiment:", "exper\0iment:")),
    M("two megabytes", "O", "larger than", text=lambda s: s + ("#" * 99 + "\n") * 20000),
    M(
        "a date for a name",
        "O",
        "experiment: must be a string, got date",
        text=replace_text("experiment: one_point", "experiment: 2008-07-01"),
    ),
    M("the key on", "O", "on: unknown key 'on'", text=append_text("on: 1\n")),
    M("no such file", "O", "cannot read the file", text=lambda s: None),
]


def _outcome(mutation, tmp_dir):
    """Load, build and briefly run one mutation: ``(outcome, detail)``."""
    path = DATA / f"{mutation.file}.yaml"
    source = f"{mutation.file}.yaml"
    try:
        if mutation.text is not None:
            content = mutation.text(path.read_text(encoding="utf-8"))
            target = tmp_dir / f"{mutation.file}.yaml"
            if content is not None:
                if isinstance(content, str):
                    target.write_text(content, encoding="utf-8")
                else:
                    target.write_bytes(content)
            started = time.perf_counter()
            config = load_config(target)
            elapsed = time.perf_counter() - started
        else:
            raw = yaml.safe_load(path.read_text(encoding="utf-8"))
            if mutation.change is not None:
                mutation.change(raw)
            config = validate_config(copy.deepcopy(raw), source=source)
        system = (mutation.builder or build_system)(config)
    except VslibError as exc:
        message = str(exc)
        named = mutation.expect in message and message.startswith((source, str(tmp_dir / source)))
        return ("clear" if named else "other"), f"{type(exc).__name__}: {message}"
    except Exception as exc:  # anything else is what the suite exists to find
        return "other", f"{type(exc).__name__}: {exc}"
    if mutation.text is not None and elapsed > 1.0:
        return "other", f"loading took {elapsed:.1f} s"
    try:
        scaled = system.with_gains(config.sampled.gain_scale)
        result = simulate(scaled, mode="sampled", duration=0.3)
    except Exception as exc:
        return "other", f"the run raised {type(exc).__name__}: {exc}"
    if result.status in STATUSES:
        return "status", f"{result.status}: {result.message}"
    return "other", f"unknown status {result.status!r}"


def _record(mutation, tmp_dir):
    if mutation.name not in OUTCOMES:
        OUTCOMES[mutation.name] = _outcome(mutation, tmp_dir)
    return OUTCOMES[mutation.name]


def _param(mutation):
    marks = []
    if mutation.xfail:
        marks.append(pytest.mark.xfail(strict=True, reason=mutation.xfail))
    return pytest.param(mutation, id=mutation.name, marks=marks)


def test_mutation_names_are_distinct():
    names = [m.name for m in MUTATIONS]
    assert len(names) == len(set(names))
    assert len(names) >= 100


@pytest.mark.parametrize("mutation", [_param(m) for m in MUTATIONS])
def test_mutation(mutation, tmp_path):
    outcome, detail = _record(mutation, tmp_path)
    expected = "status" if mutation.expect == "status" else "clear"
    assert outcome == expected, f"{mutation.name}: {outcome} ({detail})"


def test_tally(tmp_path_factory, capsys, record_property):
    """Every mutation (running any that was deselected), the tally, and no "other"."""
    for mutation in MUTATIONS:
        _record(mutation, tmp_path_factory.mktemp("mutation"))
    known = {m.name for m in MUTATIONS if m.xfail}
    tally = Counter(outcome for outcome, _ in OUTCOMES.values())
    unexpected = {
        name: detail
        for name, (outcome, detail) in OUTCOMES.items()
        if outcome == "other" and name not in known
    }
    text = (
        f"bad-input tally over {len(OUTCOMES)} mutations: clear {tally['clear']}, "
        f"status {tally['status']}, other {tally['other']} "
        f"({len(known)} of them marked xfail: {SIMULATOR})"
    )
    with capsys.disabled():
        print(f"\n{text}")
    # also in the terminal summary, which pytest-xdist workers reach (tests/conftest.py)
    record_property("summary_line", text)
    assert not unexpected, f"{text}; other: {unexpected}"
