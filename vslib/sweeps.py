"""Monte-Carlo sweeps over the uncertainties the paper claims to handle, run on Dask.

A sweep (a YAML file of ``data/sweeps``, read by `load_sweep` into a `SweepSpec`) names a
base experiment of ``data/experiments``, the distribution of each uncertain quantity, the
number of runs, the seed, the controllers and the success criterion. Run ``i`` draws its
perturbations from ``numpy.random.default_rng([seed, i])`` alone (`draw_run`), so a table
does not depend on how the runs are chunked or on how many workers run them, to the last
bit (the batched engine gives a run the same numbers in any batch: `vslib.batched.MIN_BATCH`).
Each run
perturbs the experiment's initial estimates (the paper's ``K_hat``, ``T_hat``, ``x_hat``:
a new ``theta_hat(0)`` by `vslib.points.PointFeature.initial_estimate`, Eq. (9)), the
true camera mount, the true features and the initial joints (`perturbed_system`), and is
run in sampled mode (the experiment's ``sampled.gain_scale``) by the batched engine
`vslib.batched.simulate_batch` with each controller of the spec:

``adaptive``
    the controller (38)/(62) with the adaptive law (46)/(66);
``frozen``
    the same controller whose estimate is never updated (``theta_hat = theta_hat(0)``);
``calibrated``
    the same controller with the true parameters, never updated.

``Gamma_variants`` adds adaptive runs with other estimator gains (``adaptive_<name>``).

`run_sweep` cuts the runs into chunks and hands each chunk to a Dask worker: by default on
an embedded ``LocalCluster`` (processes, one thread each, without the memory trim of Dask's
nanny: `MALLOC_TRIM_SETTING`; as many as `vslib.processes.default_processes`, and for one
worker no cluster: the chunks run in this process), with ``scheduler`` an address
(``tcp://host:port``) on an existing cluster, with ``scheduler="synchronous"`` one chunk
after the other in this process (no Dask); the chunks are `auto_chunk_size` unless given.
The result is a table, one row per run and controller (`COLUMNS`), written as
``results.parquet`` beside the spec as run (``sweep.yaml``, naming its copy of the
experiment file, ``experiment.yaml``: the folder can be run again) and a ``summary.json``
(`summarize_sweep` and the timings), all at once (`vslib.outputs.atomic_directory`).
``vslib sweep SPEC`` is the command; `success_curves`, `times_to_tolerance` and
`reprojection_pairs` read a table for the figures of notebook 07.

Statuses
--------
A row's ``status`` is the batched engine's (`vslib.simulate.STATUSES`) or
``"not_started"``: the draw gives no valid experiment (a true feature behind the camera or
outside the image at the initial or the desired joints, or truth and estimate disagreeing
on the sign of the fixed parameter, Eq. (9)). Such rows are counted in ``status_counts``
and left out of the success rates. A draw whose estimate gives a non-positive depth at the
start is the controller's failure: ``"estimated_depth_nonpositive"``, at ``t = 0``.

The file format
---------------
``sweep`` (str), ``description`` (str, default ""), ``experiment`` (path of the base
experiment file, relative to the sweep file), ``runs`` (int, 1..MAX_RUNS), ``seed`` (int
>= 0), ``design`` (``axes``: each run perturbs one quantity, drawn per run, so that the
success rate along each axis is the region of attraction along it; ``joint``: every
quantity at once), ``controllers`` (a non-empty list of `CONTROLLERS`, no repeats),
``Gamma_variants`` (name -> positive scalar ``Gamma`` as written in the experiment file,
before ``gain_scale``: adaptive runs labelled ``adaptive_<name>``; default none),
``duration`` (s, default the experiment's ``sampled.duration``), ``trace_dt`` (s, the
error trace's grid, default 0.1), ``chunk_size`` (runs per task; default null, automatic:
`auto_chunk_size`),
``success`` {``tolerance_px`` > 0 (default 1), ``by_time_s``}: a run succeeds when it
completed and its error is below ``tolerance_px`` from some time no later than
``by_time_s`` to the end (default `settled_by`: over the last 0.5 s, the rule of
`vslib.checks.summarize`, so that a dip below the tolerance at the last samples is not a
success); ``reprojection`` {``poses`` (default 50), ``seed``
(default 0), ``spread`` rad (default 0.3)}: the held-out poses of
`vslib.checks.held_out_poses`, the same for every run; ``uncertainty``: any of
`UNCERTAINTIES`, each ``{low, high}`` (the size is drawn uniformly in ``[low, high]``,
our choice) and, for ``T_hat_rotation_deg``, ``axis`` (``random`` or ``optical``).
Absent quantities are not perturbed.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import logging
import math
import numbers
import os
import re
import shutil
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
import yaml
from pydantic import Field, PrivateAttr, ValidationError, field_validator
from pydantic import model_validator as _model_validator
from pydantic_core import PydanticCustomError
from scipy.special import bdtr
from threadpoolctl import threadpool_limits

from . import batched
from .camera import Camera, intrinsic_matrix
from .checks import CONVERGED_WINDOW_S, held_out_poses, reprojection_errors_batch
from .config import (
    ExperimentConfig,
    Section,
    check_file_kind,
    check_run_length,
    config_error,
    integer,
    load_config,
    number,
    read_yaml,
    validate_config,
    with_changes,
)
from .errors import (
    ConfigError,
    MissingExtraError,
    SingularEstimateError,
    VslibError,
    refuse_string,
)
from .experiments import build_system, estimated_intrinsics
from .linalg import skew
from .outputs import (
    SWEEP_EXPERIMENT_FILE,
    SWEEP_FILES,
    SWEEP_SPEC_FILE,
    SWEEP_TABLE_FILE,
    atomic_directory,
    check_output_folder,
    write_summary,
)
from .processes import resolve_processes
from .simulate import STATUSES, check_start, sampled_steps, step_problem
from .systems import LineServoSystem

__all__ = [
    "CONTROLLERS",
    "UNCERTAINTIES",
    "COLUMNS",
    "NOT_STARTED",
    "SWEEP_STATUSES",
    "MAX_RUNS",
    "SweepSpec",
    "load_sweep",
    "validate_sweep",
    "settled_by",
    "RunDraw",
    "draw_run",
    "perturbed_system",
    "rotation_about",
    "SweepJob",
    "make_job",
    "run_chunk",
    "SweepResult",
    "run_sweep",
    "summarize_sweep",
    "read_table",
    "write_table",
    "TABLE_FILE",
    "SWEEP_FILES",
    "write_spec",
    "sweep_client",
    "run_system",
    "auto_chunk_size",
    "AUTO_CHUNK",
    "success_by_size",
    "success_curves",
    "paired_comparison",
    "times_to_tolerance",
    "reprojection_pairs",
]

#: Controllers a sweep can run (module docstring).
CONTROLLERS = ("adaptive", "frozen", "calibrated")
#: The uncertain quantities, in the order their sizes are drawn (module docstring).
UNCERTAINTIES = (
    "intrinsics_pct",
    "T_hat_rotation_deg",
    "x_hat_offset_m",
    "mount_rotation_deg",
    "mount_translation_m",
    "feature_offset_m",
    "joint_offset_rad",
)
#: Status of a draw that gives no valid experiment (module docstring).
NOT_STARTED = "not_started"
SWEEP_STATUSES = (*STATUSES, NOT_STARTED)
#: Bounds (our choices: they catch typos and keep a sweep finite).
MAX_RUNS = 1_000_000
MAX_CHUNK = 100_000
MAX_POSES = 10_000
#: The numeric outcome columns of the table (NaN where a run has none).
_NUMBERS = (
    "stop_time_s",
    "time_to_1px_s",
    "final_error_px",
    "joint_error_rad",
    "reprojection_error_px_start",
    "reprojection_error_px_end",
)
#: Columns of the table, in order: the run, its draw (one size column per quantity of
#: `UNCERTAINTIES`; ``axis`` the quantity perturbed in the ``axes`` design, ``"all"`` in
#: the ``joint`` one), the controller, and the outcome.
COLUMNS = (
    "run",
    "variant",
    "controller",
    "Gamma",
    "axis",
    *UNCERTAINTIES,
    "status",
    "message",
    *_NUMBERS,
    "success",
)
_NAME = re.compile(r"[A-Za-z0-9_]+")
#: Upper bounds of each quantity's size.
_LIMITS = {
    "intrinsics_pct": 99.0,
    "T_hat_rotation_deg": 180.0,
    "x_hat_offset_m": 10.0,
    "mount_rotation_deg": 180.0,
    "mount_translation_m": 10.0,
    "feature_offset_m": 10.0,
    "joint_offset_rad": math.pi,
}


def _fail(message, key=""):
    """Raise inside a validator; `vslib.config.config_error` names ``key`` under the field."""
    raise PydanticCustomError("vslib", "{message}", {"message": message, "key": key})


# -- the file ---------------------------------------------------------------------------
class Range(Section):
    """The size of one quantity: drawn uniformly in ``[low, high]`` (``low = high``: fixed)."""

    low: number(0.0) = 0.0
    high: number(0.0)

    @_model_validator(mode="after")
    def _ordered(self):
        if self.low > self.high:
            _fail(f"must be at most high = {self.high:g}, got {self.low:g}", "low")
        return self


class RotationRange(Range):
    """A rotation angle (deg) about a random axis or about the camera's optical axis."""

    axis: Literal["random", "optical"] = "random"


class Uncertainty(Section):
    """The quantities a sweep perturbs; absent ones are not."""

    intrinsics_pct: Range | None = None
    T_hat_rotation_deg: RotationRange | None = None
    x_hat_offset_m: Range | None = None
    mount_rotation_deg: Range | None = None
    mount_translation_m: Range | None = None
    feature_offset_m: Range | None = None
    joint_offset_rad: Range | None = None

    @_model_validator(mode="after")
    def _limits(self):
        for name, limit in _LIMITS.items():
            value = getattr(self, name)
            if value is not None and value.high > limit:
                _fail(f"must be at most {limit:g}, got {value.high:g}", f"{name}.high")
        return self

    @property
    def active(self):
        """The names of the perturbed quantities, in the order of `UNCERTAINTIES`."""
        return tuple(name for name in UNCERTAINTIES if getattr(self, name) is not None)


class Success(Section):
    """A run succeeds when it completed with its error below ``tolerance_px`` from a time
    no later than ``by_time_s`` to its end. The default, `settled_by`, is the rule of
    `vslib.checks.summarize`'s ``"converged"``: below the tolerance over the last
    `vslib.checks.CONVERGED_WINDOW_S` seconds (a dip below it at the last samples is not a
    success)."""

    tolerance_px: number(0.0, low_open=True) = 1.0
    by_time_s: number(0.0, low_open=True) | None = None


def settled_by(duration, period, window=CONVERGED_WINDOW_S):
    """The latest ``time_to_1px_s`` of a success by default: the first sampling instant
    at or after the last one minus ``window``, so that a run succeeds exactly when every
    logged sample of its last ``window`` seconds is below the tolerance, as
    `vslib.checks.summarize` judges ``"converged"`` (a run shorter than ``window``: all
    of it, from 0).

    >>> round(settled_by(8.0, 0.015), 6), round(settled_by(5.0, 0.027), 6)
    (7.5, 4.509)
    """
    last = sampled_steps(duration, period)
    first = max(math.ceil((last * period - window) / period - 1e-9), 0)
    return first * period


class Reprojection(Section):
    """The held-out poses (`vslib.checks.held_out_poses`) of the reprojection errors."""

    poses: integer(1, MAX_POSES) = 50
    seed: integer(0, 2**63 - 1) = 0
    spread: number(0.0, math.pi, low_open=True) = 0.3


class SweepSpec(Section):
    """One sweep file, validated (see the module docstring for the format)."""

    sweep: str
    description: str = ""
    experiment: str
    runs: integer(1, MAX_RUNS)
    seed: integer(0, 2**63 - 1)
    design: Literal["axes", "joint"] = "axes"
    controllers: Annotated[list[Literal[CONTROLLERS]], Field(min_length=1)]
    Gamma_variants: dict[str, number(0.0, low_open=True)] = {}
    duration: number(0.0, low_open=True) | None = None
    trace_dt: number(0.0, low_open=True) = 0.1
    chunk_size: integer(1, MAX_CHUNK) | None = None
    success: Success = Success()
    reprojection: Reprojection = Reprojection()
    uncertainty: Uncertainty

    _source: str = PrivateAttr(default="<sweep>")
    _base_dir: str = PrivateAttr(default=".")

    @field_validator("controllers")
    @classmethod
    def _distinct(cls, value):
        repeated = sorted({name for name in value if value.count(name) > 1})
        if repeated:
            _fail(f"{', '.join(repeated)} given more than once")
        return value

    @field_validator("Gamma_variants")
    @classmethod
    def _variant_names(cls, value):
        for name in value:
            if not _NAME.fullmatch(name):
                _fail(f"{name!r} is not a plain name (letters, digits, _)", name)
        return value

    @_model_validator(mode="after")
    def _consistent(self):
        if not self.uncertainty.active:
            _fail("perturbs nothing: give at least one of " + ", ".join(UNCERTAINTIES))
        return self

    @property
    def source(self):
        """The file this spec was read from (used in error messages)."""
        return self._source

    def replace(self, changes=None, /, **more):
        """A copy with some values changed, validated again like a file (dotted keys and
        mappings as in `vslib.config.ExperimentConfig.replace`), its paths still read
        against the sweep file's folder.

        Examples
        --------
        >>> here = os.path.dirname(__file__)
        >>> spec = load_sweep(os.path.join(here, "..", "data", "sweeps", "one_point.yaml"))
        >>> spec.replace(runs=20, **{"success.tolerance_px": 2.0}).success.tolerance_px
        2.0
        >>> spec.replace(seed=-1)
        Traceback (most recent call last):
        ...
        vslib.errors.ConfigError: ...one_point.yaml: seed: must be >= 0, got -1
        """
        data = with_changes(self.model_dump(), {**(changes or {}), **more}, self._source)
        return validate_sweep(data, self._source, base_dir=self._base_dir)

    def model_copy(self, *, update=None, deep=False):
        """Like `replace` (validated again); ``deep`` is accepted and has no effect."""
        return self.replace(update or {})

    @property
    def experiment_path(self):
        """The base experiment file, resolved against the sweep file's folder (an
        absolute path, without ``..``)."""
        return Path(self._base_dir, self.experiment).resolve()

    @property
    def variants(self):
        """``(label, controller, Gamma or None)`` of each row kind: the controllers, then the
        ``Gamma_variants`` (``adaptive_<name>``); ``None`` is the experiment's ``Gamma``."""
        out = [(name, name, None) for name in self.controllers]
        out += [
            (f"adaptive_{name}", "adaptive", value) for name, value in self.Gamma_variants.items()
        ]
        return tuple(out)


def validate_sweep(raw, source="<dict>", base_dir="."):
    """Validate an already-parsed sweep (a mapping) and return a `SweepSpec`.

    Raises
    ------
    ConfigError
        ``"<source>: <dotted.key>: <what is wrong>"``.
    """
    check_file_kind(raw, source, "a sweep spec")
    try:
        spec = SweepSpec.model_validate(raw)
    except ValidationError as error:
        raise config_error(error, source) from None
    spec._source = source
    spec._base_dir = os.fspath(base_dir)
    return spec


def load_sweep(path):
    """Read and validate a sweep YAML file (or return a `SweepSpec` as is).

    Raises
    ------
    ConfigError
        As `vslib.config.load_config`: the message names the file and the dotted key.
    """
    if isinstance(path, SweepSpec):
        return path
    raw, source = read_yaml(path, what="a sweep file")
    return validate_sweep(raw, source, base_dir=Path(path).parent)


# -- the draws --------------------------------------------------------------------------
@dataclass(frozen=True)
class RunDraw:
    """What run ``index`` of a sweep perturbs: ``sizes`` (one per `UNCERTAINTIES`, 0 for
    a quantity left as it is), ``axis`` (the perturbed quantity, ``"all"`` in the joint
    design) and the random directions that go with the sizes."""

    index: int
    axis: str
    sizes: dict
    intrinsics_signs: np.ndarray  # (4,) +-1 for au, av, u0, v0
    T_hat_axis: np.ndarray  # (3,) unit, camera frame
    x_hat_directions: np.ndarray  # (S, 3) unit, one per point (a line: its point)
    mount_axis: np.ndarray  # (3,) unit, camera frame
    mount_direction: np.ndarray  # (3,) unit, end-effector frame
    feature_directions: np.ndarray  # (S, 3) unit
    joint_direction: np.ndarray  # (n,) unit


def _unit(rng, shape):
    vectors = rng.standard_normal(shape)
    return vectors / np.linalg.norm(vectors, axis=-1, keepdims=True)


def draw_run(spec, index, n_points=1, n_joints=3):
    """The perturbations of run ``index``, from ``default_rng([spec.seed, index])`` only.

    Every quantity's size and direction is drawn, in a fixed order, whether it is
    perturbed or not; in the ``axes`` design one of the perturbed quantities is picked
    first and the others' sizes are set to 0.
    """
    rng = np.random.default_rng([spec.seed, int(index)])
    active = spec.uncertainty.active
    pick = int(rng.integers(len(active)))
    sizes = {}
    for name in UNCERTAINTIES:
        bounds = getattr(spec.uncertainty, name)
        value = rng.uniform(bounds.low, bounds.high) if bounds is not None else rng.uniform()
        sizes[name] = float(value) if bounds is not None else 0.0
    if spec.design == "axes":
        sizes = {name: (value if name == active[pick] else 0.0) for name, value in sizes.items()}
    optical = spec.uncertainty.T_hat_rotation_deg
    T_hat_axis = _unit(rng, 3)
    if optical is not None and optical.axis == "optical":
        T_hat_axis = np.array([0.0, 0.0, 1.0])
    return RunDraw(
        index=int(index),
        axis=active[pick] if spec.design == "axes" else "all",
        sizes=sizes,
        intrinsics_signs=rng.choice([-1.0, 1.0], size=4),
        T_hat_axis=T_hat_axis,
        x_hat_directions=_unit(rng, (n_points, 3)),
        mount_axis=_unit(rng, 3),
        mount_direction=_unit(rng, 3),
        feature_directions=_unit(rng, (n_points, 3)),
        joint_direction=_unit(rng, n_joints),
    )


def rotation_about(axis, angle_deg):
    """The rotation by ``angle_deg`` about the unit ``axis`` (Rodrigues' formula)."""
    k = skew(np.asarray(axis, dtype=float))
    angle = math.radians(angle_deg)
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


def perturbed_system(config, base, draw):
    """The servo system of one run: ``base`` (built from ``config`` with its sampled gains)
    with the draw's perturbations.

    * ``K_hat``: each of ``au, av, u0, v0`` of ``camera.initial_estimate`` times
      ``1 +- intrinsics_pct / 100``;
    * ``T_hat``: the estimate's camera frame turned by ``T_hat_rotation_deg`` about the
      draw's axis (``[R t] -> R_d [R t]``), ``x_hat`` (each point; a line: its point)
      moved by ``x_hat_offset_m``: a new ``theta_hat(0)`` (Eq. (9));
    * the true mount ``T_ec``: its rotation turned by ``mount_rotation_deg`` about an axis
      of the camera frame, its origin moved by ``mount_translation_m``; the true points (a
      line: its point) moved by ``feature_offset_m``: new ``theta`` (a line's direction
      oriented by the sign rule of `vslib.experiments.build_line_system`) and a new goal,
      the projection at the desired joints, as the builders make it;
    * ``q(0)`` moved by ``joint_offset_rad`` (the norm of the offset).

    The batched engine gets the same runs as arrays (`BatchedSystems.from_base`); this
    is one of them as a servo system, e.g. for `vslib.simulate.simulate`.

    Returns
    -------
    system : PointServoSystem or LineServoSystem
    problem : str or None
        Why the draw gives no valid experiment (module docstring), or None; the system
        is then not meant to be run.
    """
    system, problem = _perturbed_truth(config, base, draw)
    if problem is not None:
        return system, problem
    ctrl = system.controller
    goal, _ = system.measure(np.array(config.joints.desired))
    controller = type(ctrl)(ctrl.feature, goal, ctrl.K1, ctrl.B, ctrl.K3, ctrl.law.Gamma)
    return replace(system, controller=controller), None


def _perturbed_truth(config, base, draw):
    """`perturbed_system` but the controller's goal, which stays the base's, and the
    problem found by the start checks (`vslib.simulate.check_start`, the goal in view)."""
    sizes = draw.sizes
    estimate = config.camera.initial_estimate
    K_hat = estimated_intrinsics(estimate)
    if sizes["intrinsics_pct"]:
        factors = 1.0 + draw.intrinsics_signs * sizes["intrinsics_pct"] / 100.0
        intrinsics = estimate.intrinsics
        K_hat = intrinsic_matrix(
            intrinsics.au * factors[0],
            intrinsics.av * factors[1],
            intrinsics.u0 * factors[2],
            intrinsics.v0 * factors[3],
            intrinsics.skew,
        )
    T_hat = np.array(estimate.T_ce)
    if sizes["T_hat_rotation_deg"]:
        T_hat[:3] = rotation_about(draw.T_hat_axis, sizes["T_hat_rotation_deg"]) @ T_hat[:3]
    camera = base.camera
    if sizes["mount_rotation_deg"] or sizes["mount_translation_m"]:
        T_ec = np.array(camera.T_ec)
        T_ec[:3, :3] = T_ec[:3, :3] @ rotation_about(draw.mount_axis, sizes["mount_rotation_deg"])
        T_ec[:3, 3] += sizes["mount_translation_m"] * draw.mount_direction
        camera = Camera(
            camera.au, camera.av, camera.u0, camera.v0, T_ec, camera.width, camera.height,
            camera.skew,
        )  # fmt: skip
    q0 = np.array(base.q0) + sizes["joint_offset_rad"] * draw.joint_direction
    feature = base.feature
    try:
        if isinstance(base, LineServoSystem):
            lines = config.features.lines
            point_hat = np.array(lines.initial_estimate.point)
            point_hat = point_hat + sizes["x_hat_offset_m"] * draw.x_hat_directions[0]
            direction_hat = np.array(lines.initial_estimate.direction)
            theta_hat0 = feature.initial_estimate(K_hat, T_hat, point_hat, direction_hat)
            point = (
                np.array(base.line_point) + sizes["feature_offset_m"] * draw.feature_directions[0]
            )
            direction = np.array(base.line_direction)
            with np.errstate(all="ignore"):
                b_hat0 = feature.b(q0, theta_hat0)
                if camera.project_line(base.arm.fkine(q0), point, direction) @ b_hat0 < 0:
                    direction = -direction  # rule 1 of the sign rule (vslib.lines)
            theta = feature.true_parameters(camera.M, point, direction)
            truth = {"line_point": point, "line_direction": direction}
        else:
            x_hat = np.array(config.features.points.initial_estimate)
            x_hat = x_hat + sizes["x_hat_offset_m"] * draw.x_hat_directions
            points = np.array(base.points) + sizes["feature_offset_m"] * draw.feature_directions
            theta_hat0 = feature.initial_estimate(K_hat, T_hat, x_hat)
            theta = feature.true_parameters(camera.M, points)
            truth = {"points": points}
    except VslibError as error:
        return base, f"the draw gives no valid parameters: {error}"
    system = replace(base, camera=camera, theta=theta, theta_hat0=theta_hat0, q0=q0, **truth)
    return system, _start_problem(system, np.array(config.joints.desired))


def _start_problem(system, desired):
    """None if the run can start (`vslib.simulate.check_start`) and its goal is in view,
    else ``"estimated_depth_nonpositive"`` or the reason it is not a valid experiment."""
    try:
        check_start(system)
    except SingularEstimateError:
        return "estimated_depth_nonpositive"
    except VslibError as error:
        return f"not a valid start: {error}"
    with np.errstate(all="ignore"):
        image, depth = system.measure(desired)
    if not (np.all(depth > 0) and system.image_clearance(image) >= 0):
        return "the true feature is not in view at the desired joints"
    return None


# -- the work of one task ---------------------------------------------------------------
@dataclass(frozen=True)
class SweepJob:
    """What every task of a sweep needs, sent once to each worker: the spec, the base
    experiment (validated again on the worker: a remote worker needs no file) and the
    duration. ``key`` names the job in the workers' cache of built base systems."""

    spec: SweepSpec
    experiment: dict
    experiment_source: str
    duration: float
    key: str
    #: The latest time_to_1px_s of a success: ``success.by_time_s``, or `settled_by`.
    success_deadline_s: float


def make_job(spec):
    """The `SweepJob` of ``spec``: its experiment read and checked, the duration fixed.

    Raises
    ------
    ConfigError
        For a bad experiment file or duration (named by file and key).
    """
    config = load_config(spec.experiment_path)
    duration = spec.duration if spec.duration is not None else config.sampled.duration
    check_run_length(duration, config.sampling_period, key=f"{spec.source}: duration")
    # the sweeps' loop is sampled: the spec's duration must take a step (build_system,
    # below, refuses an experiment's own sampled.duration that takes none)
    problem = None if spec.duration is None else step_problem(duration, config.sampling_period)
    if problem:
        raise ConfigError(f"{spec.source}: duration: {problem}")
    base = build_system(config, gain_scale=config.sampled.gain_scale)
    try:
        check_start(base)
    except VslibError as error:
        raise ConfigError(
            f"{spec.source}: experiment: the base experiment cannot start: {error}"
        ) from None
    text = repr((spec.model_dump(mode="json"), config.source, duration)).encode()
    key = hashlib.sha256(text + Path(spec.experiment_path).read_bytes()).hexdigest()[:16]
    deadline = spec.success.by_time_s
    if deadline is None:
        deadline = settled_by(duration, config.sampling_period)
    return SweepJob(spec, config.to_dict(), config.source, float(duration), key, float(deadline))


@dataclass
class _Prepared:
    config: ExperimentConfig
    base: object
    poses: np.ndarray


_PREPARED: dict = {}


def _prepare(job):
    """The base system and held-out poses of ``job``, built once per process."""
    if job.key not in _PREPARED:
        config = validate_config(job.experiment, source=job.experiment_source)
        base = build_system(config, gain_scale=config.sampled.gain_scale)
        poses = held_out_poses(
            base,
            job.spec.reprojection.poses,
            job.spec.reprojection.seed,
            job.spec.reprojection.spread,
        )
        if len(_PREPARED) >= 4:
            _PREPARED.clear()
        _PREPARED[job.key] = _Prepared(config, base, poses)
    return _PREPARED[job.key]


def _median_rows(errors):
    return np.median(errors, axis=1) if errors.size else np.zeros(len(errors))


def run_chunk(job, start, stop):
    """Runs ``start .. stop - 1`` of a sweep, every variant: the columns of their rows
    (`COLUMNS`, ordered by run then variant) and the time spent, ``timing`` (s):
    ``build`` (draws and systems), ``engine`` (`vslib.batched.simulate_batch`),
    ``reprojection``. What a Dask task runs; the same on any worker."""
    with threadpool_limits(limits=1, user_api="blas"):
        return _run_chunk(job, int(start), int(stop))


def _run_chunk(job, start, stop):
    clock = time.perf_counter()
    spec, prepared = job.spec, _prepare(job)
    base, config = prepared.base, prepared.config
    n_points = getattr(base.feature, "n_points", 1)
    desired = np.array(config.joints.desired)
    draws, systems, problems = [], [], []
    for index in range(start, stop):
        draw = draw_run(spec, index, n_points, base.arm.n)
        system, problem = _perturbed_truth(config, base, draw)
        draws.append(draw)
        systems.append(system)
        problems.append(problem)
    count = len(draws)
    live = np.array([problem is None for problem in problems])
    runs = [systems[i] for i in np.flatnonzero(live)]
    arrays = {}
    if runs:
        arrays = {
            "theta_hat0": np.array([s.theta_hat0 for s in runs]),
            "theta": np.array([s.theta for s in runs]),
            "M": np.array([s.camera.M for s in runs]),
            "q0": np.array([s.q0 for s in runs]),
            "q_desired": np.repeat(desired[None], len(runs), axis=0),
        }
        if isinstance(base, LineServoSystem):
            arrays["line_point"] = np.array([s.line_point for s in runs])
            arrays["line_direction"] = np.array([s.line_direction for s in runs])
        else:
            arrays["points"] = np.array([s.points for s in runs])
    timing = {"build": time.perf_counter() - clock, "engine": 0.0, "reprojection": 0.0}
    clock = time.perf_counter()
    start_error = np.full(count, np.nan)
    if runs:
        errors = reprojection_errors_batch(
            base, arrays["theta_hat0"], prepared.poses, arrays["theta"]
        )
        start_error[live] = _median_rows(errors)
    timing["reprojection"] += time.perf_counter() - clock
    by_time = job.success_deadline_s
    base_Gamma = config.gains.Gamma
    parts = []
    for label, controller, Gamma in spec.variants:
        part = _empty_part(problems)
        part["reprojection_error_px_start"] = (
            np.where(live, 0.0, np.nan) if controller == "calibrated" else start_error.copy()
        )
        if runs:
            clock = time.perf_counter()
            gains = (
                {}
                if Gamma is None
                else {"Gamma": np.full(len(runs), Gamma * config.sampled.gain_scale)}
            )
            batch = batched.BatchedSystems.from_base(base, **arrays, **gains)
            timing["build"] += time.perf_counter() - clock
            clock = time.perf_counter()
            result = batched.simulate_batch(
                batch,
                duration=job.duration,
                controller=controller,
                trace_dt=spec.trace_dt,
                tolerance_px=spec.success.tolerance_px,
            )
            timing["engine"] += time.perf_counter() - clock
            part["status"][live] = np.asarray(result.status, dtype=object)
            part["message"][live] = np.asarray(result.message, dtype=object)
            for name in ("stop_time_s", "time_to_1px_s", "final_error_px", "joint_error_rad"):
                part[name][live] = np.asarray(getattr(result, name), dtype=float)
            clock = time.perf_counter()
            end = reprojection_errors_batch(
                base, np.asarray(result.theta_hat_end, dtype=float), prepared.poses, arrays["theta"]
            )
            part["reprojection_error_px_end"][live] = _median_rows(end)
            timing["reprojection"] += time.perf_counter() - clock
        part["success"] = (
            (part["status"] == "completed")
            & (np.nan_to_num(part["time_to_1px_s"], nan=np.inf) <= by_time + 1e-9)
            & (np.nan_to_num(part["final_error_px"], nan=np.inf) < spec.success.tolerance_px)
        )
        part["variant"] = np.full(count, label, dtype=object)
        part["controller"] = np.full(count, controller, dtype=object)
        written = (
            Gamma if Gamma is not None else (base_Gamma if np.ndim(base_Gamma) == 0 else np.nan)
        )
        part["Gamma"] = np.full(count, float(written))
        part["run"] = np.arange(start, stop, dtype=np.int64)
        part["axis"] = np.array([d.axis for d in draws], dtype=object)
        for name in UNCERTAINTIES:
            part[name] = np.array([d.sizes[name] for d in draws], dtype=float)
        parts.append(part)
    # rows ordered by run, then variant
    columns = {
        name: np.stack([part[name] for part in parts], axis=1).reshape(count * len(parts))
        for name in COLUMNS
    }
    return {"columns": columns, "timing": timing, "rows": count * len(parts), "runs": count}


def _empty_part(problems):
    """The columns of runs that were not simulated: ``"not_started"`` (or
    ``"estimated_depth_nonpositive"`` at ``t = 0``) with their reason; NaN numbers."""
    count = len(problems)
    part = {name: np.full(count, np.nan) for name in _NUMBERS}
    status = [
        None if p is None else (p if p == "estimated_depth_nonpositive" else NOT_STARTED)
        for p in problems
    ]
    part["status"] = np.array(status, dtype=object)
    words = {"estimated_depth_nonpositive": "an estimated depth is not positive at t = 0 s"}
    part["message"] = np.array([None if p is None else words.get(p, p) for p in problems], object)
    part["stop_time_s"][part["status"] == "estimated_depth_nonpositive"] = 0.0
    return part


# -- the sweep --------------------------------------------------------------------------
#: Files of a sweep's output folder (named in `vslib.outputs`, whose check of an output
#: folder knows every kind; ``SWEEP_FILES``, imported from there, is all of them).
TABLE_FILE = SWEEP_TABLE_FILE
SPEC_FILE = SWEEP_SPEC_FILE
EXPERIMENT_FILE = SWEEP_EXPERIMENT_FILE


@dataclass
class SweepResult:
    """What `run_sweep` did: ``table`` (column name -> array, `COLUMNS`, one row per run
    and variant, ordered by run then variant), ``summary`` (`summarize_sweep`), the output
    folder (None when nothing was written) and the spec as run (overrides applied)."""

    table: dict
    summary: dict
    out_dir: Path | None
    spec: SweepSpec


#: Seconds `run_sweep` waits for a first worker of an existing cluster (our choice).
WAIT_FOR_WORKERS_S = 60.0
#: The Dask setting that the embedded `LocalCluster` turns off (None: glibc's own dynamic
#: rule). Dask's nanny starts each worker with ``MALLOC_TRIM_THRESHOLD_=65536``, so that
#: glibc hands freed memory back to the system at once; the batched engine allocates and
#: frees arrays of the whole chunk at every step, and with that trim each chunk costs
#: about twice the CPU time (``benchmarks/bench_sweeps.py`` measures both). A nanny reads
#: the setting when it is made, so workers added to the cluster later (``cluster.scale``)
#: get Dask's value again; ``data/dask_workers.yaml`` turns it off for one's own workers.
MALLOC_TRIM_SETTING = "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_"
#: Runs per task for experiment A's 38 parameters when chunks are automatic (our choice:
#: the batched engine's cost per run falls with the batch up to about this size).
AUTO_CHUNK = 2000


def auto_chunk_size(runs, workers, n_params=38):
    """Runs per task: as few tasks as keep every worker busy, a multiple of ``workers``,
    of at most `AUTO_CHUNK` runs scaled by ``(38 / n_params)^2`` (the engine's per-run
    arrays grow with the square of the parameter count)."""
    cap = max(50, int(AUTO_CHUNK * (38 / max(1, n_params)) ** 2))
    tasks = workers * math.ceil(runs / (workers * cap))
    return math.ceil(runs / tasks)


def _chunks(runs, size):
    return [(start, min(start + size, runs)) for start in range(0, runs, size)]


def _missing(error):
    """The error for a missing optional package (the ``sweeps`` extra)."""
    return MissingExtraError(
        f"vslib.sweeps needs {error.name or 'an optional package'}: install the sweeps extra"
        " (pip install -e '.[sweeps]'; make installs it)"
    )


def _progress(total, enabled):
    try:
        from tqdm import tqdm
    except ImportError as error:
        raise _missing(error) from None

    return tqdm(total=total, unit="run", desc="sweep", disable=not enabled, file=sys.stderr)


def _run_synchronous(job, chunks, bar):
    parts = []
    for start, stop in chunks:
        parts.append(run_chunk(job, start, stop))
        bar.update(stop - start)
    return parts


def _run_dask(job, chunks, bar, client):
    from distributed import as_completed  # imported by _open_client already

    shared = client.scatter(job, broadcast=True, hash=False)
    futures = [client.submit(run_chunk, shared, start, stop, pure=False) for start, stop in chunks]
    parts = []
    for future in as_completed(futures):
        part = future.result()
        parts.append(part)
        bar.update(part["runs"])
    return parts


#: ``scheduler`` (and the ``client`` of `sweep_client`) that runs the chunks in this process.
SYNCHRONOUS = "synchronous"


def _in_this_process(scheduler, client, workers):
    """Whether `run_sweep` runs the chunks here: ``"synchronous"``, or no client and an
    embedded cluster of one worker (its one process would do the same work as this one,
    after its start-up, and send the tables back)."""
    if client is not None:
        return False
    if scheduler == SYNCHRONOUS:
        return True
    return scheduler is None and resolve_processes(workers, "workers") == 1


def _check_workers(scheduler, workers):
    """``workers`` sizes the embedded cluster only: refuse it beside a ``scheduler``, whose
    own workers run the chunks (it would be ignored)."""
    if scheduler is not None and workers is not None:
        reason = (
            "it runs the chunks in this process"
            if scheduler == SYNCHRONOUS
            else "that scheduler's own workers run the chunks"
        )
        raise ConfigError(
            f"workers: only for the embedded cluster (scheduler=None), not with"
            f" scheduler={scheduler!r}: {reason}"
        )


def _where(client, scheduler, info):
    """The summary's ``scheduler`` and ``workers`` for a sweep run on ``client``:
    ``"local"`` for a client of a LocalCluster (an embedded one, `sweep_client`'s too),
    else the address given, else the scheduler's (a remote cluster's client)."""
    from distributed import LocalCluster  # the sweeps extra, there when a client is

    if isinstance(getattr(client, "cluster", None), LocalCluster):
        name = "local"
    else:
        name = str(scheduler) if scheduler else info.get("address")
    return {"scheduler": name, "workers": len(info.get("workers", {}))}


def _check_client(client, scheduler, workers):
    """A ``client`` given beside ``scheduler`` and ``workers`` must agree with them (as
    `sweep_client` makes it from the same two): ``"synchronous"`` with no address and at
    most one worker, a Dask client with no ``scheduler="synchronous"``."""
    if client is None:
        return
    if isinstance(client, str):
        if client != SYNCHRONOUS:
            raise ConfigError(f"client: a Dask client or {SYNCHRONOUS!r}, got {client!r}")
        if scheduler not in (None, SYNCHRONOUS):
            raise ConfigError(
                f"scheduler: {scheduler!r} beside client={SYNCHRONOUS!r}, which runs the"
                " chunks in this process"
            )
        if workers not in (None, 1):
            raise ConfigError(
                f"workers: {workers!r} beside client={SYNCHRONOUS!r}, which runs the chunks"
                " in this process (one worker)"
            )
    elif scheduler == SYNCHRONOUS:
        raise ConfigError(
            f"scheduler: {SYNCHRONOUS!r} beside a Dask client, which runs the chunks on its"
            " cluster; give one of them"
        )


def _open_client(scheduler, workers):
    """A Dask client and what to close after: an embedded LocalCluster, or ``scheduler``."""
    try:
        import dask
        from distributed import Client, LocalCluster
    except ImportError as error:
        raise _missing(error) from None

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="10s")
        except ValueError as error:  # not an address at all ("synchronus")
            raise ConfigError(
                f"scheduler: {scheduler!r} is not an address ({error}): give a scheduler's"
                f" address, tcp://host:port, or {SYNCHRONOUS!r}"
            ) from None
        except (OSError, TimeoutError) as error:
            raise ConfigError(f"scheduler: cannot connect to {scheduler!r}: {error}") from None
        try:
            client.wait_for_workers(1, timeout=WAIT_FOR_WORKERS_S)
        except TimeoutError:
            client.close()
            raise ConfigError(
                f"scheduler: no worker joined {scheduler!r} in {WAIT_FOR_WORKERS_S:g} s"
                " (start some: dask worker ADDRESS)"
            ) from None
        return client, [client]
    workers = resolve_processes(workers, "workers")
    with dask.config.set({MALLOC_TRIM_SETTING: None}):
        cluster = LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",
            silence_logs=logging.ERROR,
        )
    client = Client(cluster)
    return client, [client, cluster]


def run_sweep(
    spec,
    runs=None,
    scheduler=None,
    workers=None,
    chunk_size=None,
    out=None,
    progress=True,
    client=None,
    controllers=None,
    overrides=None,
    *,
    out_key="out",
):
    """Run a sweep and return its `SweepResult` (and write it into ``out``).

    Parameters
    ----------
    spec : str, Path or SweepSpec
        A sweep file (`load_sweep`).
    runs : int, optional
        Number of runs (default the spec's); runs ``0 .. runs - 1``, whatever the chunks.
    scheduler : str, optional
        None: an embedded Dask ``LocalCluster`` of ``workers`` processes, one thread each
        (for one worker, the chunks run in this process, as with ``"synchronous"``: a
        worker process would only add its start-up and the transfers); an address
        (``tcp://127.0.0.1:8786``): an existing cluster, the same tasks;
        ``"synchronous"``: the chunks one after the other in this process, no Dask.
    workers : int, optional
        Worker processes of the embedded cluster; default
        `vslib.processes.default_processes` (``VSLIB_PROCESSES``, else the cores).
        Refused beside a ``scheduler``, whose own workers run the chunks.
    chunk_size : int, optional
        Runs per task (default the spec's ``chunk_size``, or `auto_chunk_size` for the
        workers of the cluster).
    out : str or Path, optional
        Output folder: ``results.parquet``, ``sweep.yaml``, ``experiment.yaml`` and
        ``summary.json``, moved into place when all are written
        (`vslib.outputs.atomic_directory`), replacing the folder: it must be new, empty
        or an earlier output (`vslib.outputs.check_output_folder`, checked first).
    progress : bool
        A progress bar of the runs done (tqdm, on stderr).
    client : distributed.Client or "synchronous", optional
        Use this client (not closed here) instead of opening one; ``"synchronous"``
        (what `sweep_client` gives where there is no cluster) runs the chunks here.
        ``scheduler`` and ``workers`` may be given beside it, as `sweep_client` got
        them, but not against it: ``"synchronous"`` with an address or more than one
        worker, or a Dask client with ``scheduler="synchronous"``, is refused.
    controllers : sequence of str, optional
        Run only these of the spec's variants (labels of `SweepSpec.variants`).
    overrides : mapping, optional
        Changes to the spec, as `SweepSpec.replace` takes them (``{"seed": 1,
        "duration": 1.0}``, ``{"success.tolerance_px": 3.0}``; a mapping merges into its
        section), validated again.
    out_key : str
        The name an error about ``out`` gives it (``vslib sweep``: ``"--out"``).

    Returns
    -------
    SweepResult
        Its summary's ``scheduler`` is ``"local"`` (an embedded cluster), the address of
        an existing one, or ``"synchronous"`` (the chunks ran in this process: asked for,
        or one worker), and ``workers`` the workers that ran the tasks (1 in this
        process). ``worker_*_s`` sum the chunks' times wherever they ran.

    Raises
    ------
    ConfigError
        For a bad spec, experiment, run count, chunk size, worker count (or
        ``VSLIB_PROCESSES``, for the embedded cluster's default; or any ``workers`` beside a
        ``scheduler``) or scheduler address.
    """
    started = time.perf_counter()
    _check_workers(scheduler, workers)  # the caller's scheduler, not "synchronous" below
    _check_client(client, scheduler, workers)
    if isinstance(client, str):
        client, scheduler = None, SYNCHRONOUS
    spec = load_sweep(spec)
    runs = spec.runs if runs is None else runs
    chunk_size = spec.chunk_size if chunk_size is None else chunk_size
    for key, value, high in (("runs", runs, MAX_RUNS), ("chunk_size", chunk_size, MAX_CHUNK)):
        if value is None and key == "chunk_size":
            continue
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            raise ConfigError(f"{key}: must be an integer in 1..{high}, got {value!r}")
        if not 1 <= value <= high:
            raise ConfigError(f"{key}: must be an integer in 1..{high}, got {int(value)}")
    runs = int(runs)
    chunk_size = None if chunk_size is None else int(chunk_size)
    if workers is not None:  # None: resolved where the embedded cluster is made
        workers = resolve_processes(workers, "workers")
    if out is not None:
        check_output_folder(out, out_key, SWEEP_FILES, keep=_output_keeps(spec))
        if importlib.util.find_spec("pyarrow") is None:  # its table, before the sweep runs
            raise _missing(ModuleNotFoundError(name="pyarrow"))
    if overrides:
        spec = spec.replace(dict(overrides))
    if controllers is not None:
        refuse_string(controllers, "controllers", "a list of variant labels")
        spec = _only(spec, controllers)
    job = make_job(spec)
    n_params = len(_prepare(job).base.theta)
    closing = []
    timing = {"startup": 0.0}
    here = _in_this_process(scheduler, client, workers)
    if not here and client is None:  # a bad address is refused before the progress bar
        clock = time.perf_counter()
        client, closing = _open_client(scheduler, workers)
        timing["startup"] = time.perf_counter() - clock
    try:
        with _progress(runs, progress) as bar:
            if here:
                chunk_size = chunk_size or auto_chunk_size(runs, 1, n_params)
                chunks = _chunks(runs, chunk_size)
                engine_started = time.perf_counter()
                parts = _run_synchronous(job, chunks, bar)
                where = {"scheduler": SYNCHRONOUS, "workers": 1}
            else:
                info = client.scheduler_info()
                count = max(1, len(info.get("workers", {})))
                chunk_size = chunk_size or auto_chunk_size(runs, count, n_params)
                chunks = _chunks(runs, chunk_size)
                engine_started = time.perf_counter()
                parts = _run_dask(job, chunks, bar, client)
                where = _where(client, scheduler, info)
    finally:
        for item in closing:
            item.close()
    timing["tasks"] = time.perf_counter() - engine_started
    parts.sort(key=lambda part: int(part["columns"]["run"][0]))
    table = {name: np.concatenate([part["columns"][name] for part in parts]) for name in COLUMNS}
    for name in ("build", "engine", "reprojection"):
        timing[name] = float(sum(part["timing"][name] for part in parts))
    wall = time.perf_counter() - started
    summary = summarize_sweep(spec, table, runs=runs)
    summary.update(
        sweep=spec.sweep,
        experiment=job.experiment_source,
        seed=spec.seed,
        design=spec.design,
        duration_s=job.duration,
        success_deadline_s=job.success_deadline_s,
        chunk_size=chunk_size,
        n_chunks=len(chunks),
        **where,
        wall_time_s=wall,
        runs_per_s=runs / wall,
        simulations_per_s=len(table["run"]) / wall,
        startup_s=timing["startup"],
        tasks_s=timing["tasks"],
        worker_build_s=timing["build"],
        worker_engine_s=timing["engine"],
        worker_reprojection_s=timing["reprojection"],
    )
    out_dir = None
    if out is not None:
        out_dir = Path(out).resolve()
        with atomic_directory(out_dir, out_key, SWEEP_FILES, _output_keeps(spec)) as folder:
            write_table(table, folder / TABLE_FILE)
            write_spec(spec, folder / SPEC_FILE, experiment=EXPERIMENT_FILE, runs=runs)
            shutil.copyfile(job.experiment_source, folder / EXPERIMENT_FILE)
            summary = write_summary(folder, summary)
    return SweepResult(table=table, summary=summary, out_dir=out_dir, spec=spec)


def write_spec(spec, path, experiment=None, runs=None):
    """Write ``spec`` as a sweep file (``experiment`` replaces its experiment path: the
    output folder of `run_sweep` names its own copy, so that it can be run again;
    ``runs``, the number of runs that were run, replaces the spec's)."""
    raw = spec.model_dump(mode="json")
    if experiment is not None:
        raw["experiment"] = experiment
    if runs is not None:
        raw["runs"] = int(runs)
    text = f"# The sweep as run (vslib.sweeps.run_sweep), from {spec.source}.\n"
    Path(path).write_text(text + yaml.safe_dump(raw, sort_keys=False), encoding="utf-8")


@contextlib.contextmanager
def sweep_client(scheduler=None, workers=None):
    """A Dask client for several `run_sweep` calls (pass it as ``client``), closed at the
    end: an embedded LocalCluster of ``workers`` processes (``scheduler=None``; default
    `vslib.processes.default_processes`), an existing cluster (an address), or the string
    ``"synchronous"`` for ``scheduler="synchronous"`` and for an embedded cluster of one
    worker: `run_sweep` then runs the chunks in this process.

    Raises
    ------
    ConfigError
        If the scheduler cannot be reached, or for a bad ``workers`` (or
        ``VSLIB_PROCESSES``, for the embedded cluster's default), or ``workers`` beside a
        ``scheduler``.
    """
    _check_workers(scheduler, workers)
    if _in_this_process(scheduler, None, workers):
        yield SYNCHRONOUS
        return
    client, closing = _open_client(scheduler, workers)
    try:
        yield client
    finally:
        for item in closing:
            item.close()


def _output_keeps(spec):
    """The files a sweep's output must not replace: its spec and its experiment file."""
    return tuple(
        path for path in (spec.source, spec.experiment_path) if not str(path).startswith("<")
    )


def run_system(spec, index):
    """Run ``index`` of ``spec`` as a servo system (`perturbed_system`), to run it alone
    with `vslib.simulate.simulate` (mode ``"sampled"``): ``(system, problem)``."""
    spec = load_sweep(spec)
    config = load_config(spec.experiment_path)
    base = build_system(config, gain_scale=config.sampled.gain_scale)
    draw = draw_run(spec, index, getattr(base.feature, "n_points", 1), base.arm.n)
    return perturbed_system(config, base, draw)


def _only(spec, labels):
    """``spec`` with only the variants ``labels`` (a copy, validated again)."""
    known = [label for label, _, _ in spec.variants]
    labels = list(labels)
    unknown = [label for label in labels if label not in known]
    if unknown or not labels:
        raise ConfigError(
            f"controllers: {', '.join(unknown) or 'none given'}: not a variant of"
            f" {spec.source} (its variants: {', '.join(known)})"
        )
    raw = spec.model_dump()
    raw["controllers"] = [name for name in spec.controllers if name in labels]
    raw["Gamma_variants"] = {
        name: value for name, value in spec.Gamma_variants.items() if f"adaptive_{name}" in labels
    }
    if not raw["controllers"]:  # only Gamma variants: keep the validator's non-empty rule
        raise ConfigError("controllers: give at least one of " + ", ".join(spec.controllers))
    return validate_sweep(raw, spec.source, base_dir=spec._base_dir)


def summarize_sweep(spec, table, runs=None):
    """The numbers of a sweep's table, per variant (`SweepSpec.variants`).

    ``n_runs``; ``tolerance_px``, ``success_window_s`` (the final seconds over which a
    success stays below it, the default rule of `settled_by`; None when the spec gives
    ``success.by_time_s``; `run_sweep` adds the deadline itself, ``success_deadline_s``);
    ``success_rate`` (successes
    over the rows that started, i.e. all but
    ``"not_started"``), ``time_to_1px_s_median`` and ``time_to_1px_s_p90`` (the time
    from which the error stays below ``tolerance_px``, over the rows whose error got
    below it; None when none did: the names keep "1px", the default tolerance, also for
    a spec with another, such as ``data/sweeps/three_points.yaml``'s 3 px), ``status_counts``,
    ``n_not_started``, and the medians of ``reprojection_error_px_start`` and ``_end``
    over the rows that started; with an ``adaptive`` variant, ``paired_with_adaptive``:
    each other variant against it on the same draws (`paired_comparison`, the other
    variant ``first``; None where either has no run that started). A dict of plain
    numbers, ready for `vslib.outputs.write_summary`.
    """
    labels = [label for label, _, _ in spec.variants]
    variant = np.asarray(table["variant"])
    status = np.asarray(table["status"])
    record = {
        "n_runs": int(runs if runs is not None else len(np.unique(table["run"]))),
        "n_rows": int(variant.size),
        "variants": labels,
        "tolerance_px": spec.success.tolerance_px,
        # the default rule (settled_by): below the tolerance over this many final seconds
        "success_window_s": CONVERGED_WINDOW_S if spec.success.by_time_s is None else None,
    }
    keys = (
        "success_rate",
        "time_to_1px_s_median",
        "time_to_1px_s_p90",
        "status_counts",
        "n_not_started",
        "reprojection_error_px_start_median",
        "reprojection_error_px_end_median",
    )
    for key in keys:
        record[key] = {}
    for label in labels:
        rows = variant == label
        started = rows & (status != NOT_STARTED)
        reached = started & np.isfinite(np.asarray(table["time_to_1px_s"], dtype=float))
        times = np.asarray(table["time_to_1px_s"], dtype=float)[reached]
        record["success_rate"][label] = (
            float(np.mean(np.asarray(table["success"])[started])) if started.any() else None
        )
        record["time_to_1px_s_median"][label] = float(np.median(times)) if times.size else None
        record["time_to_1px_s_p90"][label] = float(np.quantile(times, 0.9)) if times.size else None
        names, counts = np.unique(status[rows], return_counts=True)
        record["status_counts"][label] = {
            str(n): int(c) for n, c in zip(names, counts, strict=True)
        }
        record["n_not_started"][label] = int(np.sum(rows & (status == NOT_STARTED)))
        for which in ("start", "end"):
            values = np.asarray(table[f"reprojection_error_px_{which}"], dtype=float)[started]
            values = values[~np.isnan(values)]
            record[f"reprojection_error_px_{which}_median"][label] = (
                float(np.median(values)) if values.size else None
            )
    if "adaptive" in labels:
        started = {label: bool(_started(table, label).any()) for label in labels}
        record["paired_with_adaptive"] = {
            label: (
                paired_comparison(table, label, "adaptive")
                if started[label] and started["adaptive"]
                else None
            )
            for label in labels
            if label != "adaptive"
        }
    return record


def write_table(table, path):
    """Write a sweep table (column -> array) as Parquet (pyarrow)."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError as error:
        raise _missing(error) from None

    arrays = {}
    for name in COLUMNS:
        values = np.asarray(table[name])
        arrays[name] = pa.array(values.tolist() if values.dtype == object else values)
    pq.write_table(pa.table(arrays), path)


def read_table(path):
    """A sweep table from ``results.parquet`` (a file or the output folder): column ->
    numpy array (strings as object arrays)."""
    try:
        import pyarrow.parquet as pq
    except ImportError as error:
        raise _missing(error) from None

    path = Path(path)
    if path.is_dir():
        path = path / TABLE_FILE
    table = pq.read_table(path)
    out = {}
    for name in table.column_names:
        column = table.column(name).to_numpy(zero_copy_only=False)
        out[name] = column.astype(object) if column.dtype.kind in "OUS" else column
    return out


# -- reading a table (notebook 07) ------------------------------------------------------
def _started(table, label):
    """The rows of ``label``'s runs that started; a label the table does not hold is
    refused (a misspelled one gave empty results)."""
    variants = np.asarray(table["variant"])
    known = list(dict.fromkeys(variants.tolist()))
    if label not in known:
        raise ConfigError(
            f"{label!r}: not a variant of this table (its variants: {', '.join(known)})"
        )
    return (variants == label) & (np.asarray(table["status"]) != NOT_STARTED)


def success_by_size(table, quantity, label, bins=6, high=None):
    """The success rate of ``label``'s runs against the size of ``quantity``: the runs
    that perturbed it (all of them in the ``joint`` design) and started, binned on
    ``[0, high]`` (default the largest size drawn) in ``bins`` equal bins.

    Returns
    -------
    centres, rate, count : ndarray, shape (bins,)
        Bin centres (the quantity's unit), success rates (NaN for an empty bin) and the
        number of runs in each bin.
    """
    if quantity not in UNCERTAINTIES:
        raise ConfigError(f"quantity: {quantity!r} is not one of {', '.join(UNCERTAINTIES)}")
    rows = _started(table, label)
    axis = np.asarray(table["axis"])
    rows &= (axis == quantity) | (axis == "all")
    sizes = np.asarray(table[quantity], dtype=float)[rows]
    success = np.asarray(table["success"], dtype=bool)[rows]
    top = float(high if high is not None else (sizes.max() if sizes.size else 1.0)) or 1.0
    edges = np.linspace(0.0, top, bins + 1)
    which = np.clip(np.digitize(sizes, edges[1:-1]), 0, bins - 1)
    count = np.bincount(which, minlength=bins)
    hits = np.bincount(which, weights=success.astype(float), minlength=bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        rate = np.where(count > 0, hits / np.maximum(count, 1), np.nan)
    return 0.5 * (edges[:-1] + edges[1:]), rate, count


def paired_comparison(table, first, second):
    """Two controllers of one sweep on the same draws: the runs that started for both,
    how many each alone succeeded on, and McNemar's exact test of "as likely to succeed".

    The variants of a run share its draw, so the rates of two controllers are paired: only
    the runs on which they disagree tell them apart. With ``b`` the runs where ``first``
    alone succeeded and ``c`` those where ``second`` alone did, under the hypothesis that
    the two are as likely to succeed, ``b`` is binomial(``b + c``, 1/2); the two-sided
    p-value is ``min(1, 2 P(X <= min(b, c)))`` (exact, no normal approximation). The
    rates' own intervals are `vslib.checks.wilson_interval`.

    On the draws where both succeeded, the difference of their times to the tolerance
    (``time_to_1px_s`` of ``first`` minus that of ``second``) says whether one is faster.

    Returns
    -------
    dict
        ``runs``, ``both``, ``neither``, ``only_first``, ``only_second`` (ints),
        ``p_value`` (1.0 when they never disagree); ``first_faster`` and
        ``second_faster`` (of the ``both`` draws, strictly) and ``time_difference_s``:
        ``{median, p05, p95}`` of the difference over them (None when ``both`` is 0).

    Raises
    ------
    ValueError
        When a variant has no started run, or a run appears twice for one variant.
    """
    outcome = {}
    for label in (first, second):
        rows = _started(table, label)
        if not rows.any():
            raise ValueError(f"no run of {label!r} started in this table")
        runs = np.asarray(table["run"])[rows].tolist()
        success = np.asarray(table["success"], bool)[rows]
        times = np.asarray(table["time_to_1px_s"], dtype=float)[rows]
        values, counts = np.unique(runs, return_counts=True)
        if np.any(counts > 1):
            repeated = values[counts > 1][:5].tolist()
            raise ValueError(
                f"variant {label!r}: the runs {repeated} appear more than once in this table;"
                " a paired comparison needs one row per run and variant"
            )
        outcome[label] = dict(zip(runs, zip(success, times, strict=True), strict=True))
    shared = sorted(set(outcome[first]) & set(outcome[second]))
    a = np.array([outcome[first][run][0] for run in shared], dtype=bool)
    b = np.array([outcome[second][run][0] for run in shared], dtype=bool)
    only_first, only_second = int(np.sum(a & ~b)), int(np.sum(b & ~a))
    disagree = only_first + only_second
    tail = bdtr(min(only_first, only_second), disagree, 0.5) if disagree else 0.5
    both = [run for run, ok in zip(shared, a & b, strict=True) if ok]
    difference = np.array([outcome[first][run][1] - outcome[second][run][1] for run in both])
    spread = None
    if difference.size:
        p05, median, p95 = np.quantile(difference, [0.05, 0.5, 0.95])
        spread = {"median": float(median), "p05": float(p05), "p95": float(p95)}
    return {
        "runs": len(shared),
        "both": len(both),
        "neither": int(np.sum(~a & ~b)),
        "only_first": only_first,
        "only_second": only_second,
        "p_value": float(min(1.0, 2.0 * tail)),
        "first_faster": int(np.sum(difference < 0)),
        "second_faster": int(np.sum(difference > 0)),
        "time_difference_s": spread,
    }


def success_curves(table, spec, bins=6):
    """`success_by_size` of every perturbed quantity of ``spec`` and every variant:
    quantity -> label -> ``(centres, rate, count)`` (bins on ``[0, high]`` of the spec)."""
    labels = [label for label, _, _ in spec.variants if label in set(table["variant"])]
    return {
        name: {
            label: success_by_size(table, name, label, bins, getattr(spec.uncertainty, name).high)
            for label in labels
        }
        for name in spec.uncertainty.active
    }


def times_to_tolerance(table, labels):
    """label -> ``(time_to_1px_s of the started runs that got below the tolerance,
    number of started runs)``."""
    out = {}
    for label in labels:
        rows = _started(table, label)
        times = np.asarray(table["time_to_1px_s"], dtype=float)[rows]
        out[label] = (times[np.isfinite(times)], int(rows.sum()))
    return out


def reprojection_pairs(table, labels):
    """label -> ``(reprojection_error_px_start, reprojection_error_px_end)`` of its
    started runs."""
    out = {}
    for label in labels:
        rows = _started(table, label)
        out[label] = tuple(
            np.asarray(table[f"reprojection_error_px_{which}"], dtype=float)[rows]
            for which in ("start", "end")
        )
    return out
