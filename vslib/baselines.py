"""What the adaptation buys: the paper's controller among its peers (notebook 06).

The same scenarios (``data/experiments``) and the same plants, five controllers:

``adaptive``
    The paper's controller (38)/(62) with the adaptive law (46)/(66)
    (`vslib.control.PointController`, `vslib.control.LineController`).
``frozen``
    The same law with ``Gamma^-1 = 0``: the initial estimate forever
    (`vslib.control.FrozenEstimateController`).
``calibrated``
    The same law with the true parameters (`vslib.control.CalibratedController`).
``ibvs_true``, ``ibvs_wrong``
    Classical IBVS, ``qd_ref = -lambda (L_hat J_c_hat)^+ e`` tracked by
    ``tau = G + Kv (qd_ref - qd)`` (`vslib.control.ClassicalIBVSController`), with the
    true camera model and with the paper's initial (wrong) one; points only.

The studies return plain dicts and arrays: `run_controllers` (the table of an
experiment), `gamma_sweep`, `policy_runs`, `region_of_attraction` and `p3p_study`. Their
grids and the IBVS gains are in ``data/baselines.yaml`` (`load_baselines`).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from . import multirate
from .checks import held_out_poses, identifiable_subspace, reprojection_errors, summarize
from .config import check_file_kind, load_config, read_yaml, validate_config
from .control import (
    CalibratedController,
    ClassicalIBVSController,
    FrozenEstimateController,
)
from .errors import ConfigError, SimulationInputError, VslibError, refuse_string
from .experiments import build_system, estimated_intrinsics
from .identification import generic_regressor, identifiable_error_along
from .imagelines import line_errors
from .processes import run_side_by_side
from .simulate import MODES, resolve_duration, simulate
from .systems import LineServoSystem

__all__ = [
    "CONTROLLERS",
    "POINT_ONLY",
    "REFUSED",
    "BaselinesConfig",
    "IBVSSettings",
    "P3PSettings",
    "load_baselines",
    "controller_names",
    "camera_estimate",
    "build_baseline",
    "with_controller",
    "baseline_factory",
    "ibvs_error_rate",
    "run_record",
    "Evaluator",
    "error_curve",
    "run_controllers",
    "gamma_sweep",
    "policy_runs",
    "rotate_about_optical_axis",
    "roa_estimates",
    "ROA_SLICES",
    "region_of_attraction",
    "roa_success_rates",
    "p3p_config",
    "camera_pose_error",
    "camera_pose_errors_along",
    "p3p_study",
    "in_workers",
    "TABLE_COLUMNS",
    "format_table",
    "EXPERIMENTS",
    "EXPERIMENT_TITLES",
    "study_calls",
    "merge_roa",
    "SUMMARY_CONTROLLER_KEYS",
    "summary_record",
]

#: The controllers of the comparison, in the order of the tables.
CONTROLLERS = ("adaptive", "frozen", "calibrated", "ibvs_true", "ibvs_wrong")
#: Controllers that need image points (the classical IBVS law is written for points).
POINT_ONLY = ("ibvs_true", "ibvs_wrong")
#: Status of a region-of-attraction run whose estimate cannot even start (an estimated
#: depth not positive at q0): not a simulator status, the run never started.
REFUSED = "refused_at_start"


# -- the grid file ------------------------------------------------------------------------
class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)


_Controller = Literal["adaptive", "frozen", "calibrated", "ibvs_true", "ibvs_wrong"]
_Mode = Literal["continuous", "sampled"]


class IBVSSettings(_Section):
    """Gains of the classical IBVS baseline (our choices; ``depth`` and ``mapping`` as
    `vslib.control.IBVS_DEPTHS` and `vslib.control.IBVS_MAPPINGS`)."""

    lambda_gain: float = Field(alias="lambda", gt=0)
    Kv: float | None = Field(default=None, gt=0)
    depth: Literal["current", "desired"] = "current"
    mapping: Literal["joint", "camera"] = "joint"


class GammaSweepSettings(_Section):
    exponents: list[float] = Field(min_length=10)
    duration: float = Field(gt=0)


class RoaSettings(_Section):
    rotation_deg: list[float] = Field(min_length=1)
    intrinsics_error_scale: list[float] = Field(min_length=1)
    x_hat_error_scale: list[float] = Field(min_length=1)
    duration: float = Field(gt=0)
    tolerance_px: float = Field(default=1.0, gt=0)
    mode: _Mode = "continuous"
    controllers: list[_Controller] = Field(min_length=1)


class P3PSettings(_Section):
    experiment: str
    points: list[int] = Field(min_length=3, max_length=3)
    starts: int = Field(gt=0)
    spread_rad: float = Field(gt=0)
    duration: float = Field(gt=0)
    mode: _Mode = "continuous"
    controller: _Controller = "adaptive"
    tolerance_px: float = Field(default=1.0, gt=0)
    position_tolerance_m: float = Field(gt=0)
    rotation_tolerance_deg: float = Field(gt=0)


class ExperimentRun(_Section):
    file: str


class BaselinesConfig(_Section):
    """``data/baselines.yaml``: the IBVS gains, the experiments and the grids."""

    ibvs: IBVSSettings
    held_out_poses: int = Field(gt=0)
    experiments: dict[str, ExperimentRun]
    gamma_sweep: GammaSweepSettings
    policies: list[Literal["time", "motion"]] = Field(min_length=1)
    roa: RoaSettings
    p3p: P3PSettings
    source: str = ""

    def experiment_path(self, name):
        """The experiment file of ``name`` (relative to the grid file's folder)."""
        return Path(self.source).parent / self.experiments[name].file


def _dotted(location):
    return ".".join(str(part) for part in location)


def load_baselines(path):
    """Read and validate ``data/baselines.yaml``.

    Raises
    ------
    ConfigError
        ``"<file>: <dotted.key>: <what is wrong>"``.
    """
    raw, source = read_yaml(path, what="a baselines file")
    if not isinstance(raw, dict):
        raise ConfigError(f"{source}: expected a mapping of sections")
    check_file_kind(raw, source, "a baselines file")
    try:
        settings = BaselinesConfig.model_validate({**raw, "source": source})
    except ValidationError as error:
        problem = error.errors(include_url=False)[0]
        raise ConfigError(f"{source}: {_dotted(problem['loc'])}: {problem['msg']}") from None
    names = sorted(settings.experiments)
    if "A" not in settings.experiments:
        raise ConfigError(f"{source}: experiments: needs A (experiment A), has {names}")
    if settings.p3p.experiment not in settings.experiments:
        raise ConfigError(
            f"{source}: p3p.experiment: {settings.p3p.experiment!r} is not one of {names}"
        )
    return settings


# -- building the five controllers --------------------------------------------------------
def controller_names(system):
    """The controllers of `CONTROLLERS` that apply to ``system`` (no IBVS for a line)."""
    lines = isinstance(system, LineServoSystem)
    return [name for name in CONTROLLERS if not (lines and name in POINT_ONLY)]


def camera_estimate(config):
    """``(K_hat, T_ce_hat, x_hat)`` of a configuration's initial estimate (points)."""
    config = load_config(config)
    estimate = config.camera.initial_estimate
    return (
        estimated_intrinsics(estimate),
        np.array(estimate.T_ce, dtype=float),
        np.array(config.features.points.initial_estimate, dtype=float),
    )


def _true_estimate(system):
    camera = system.camera
    return camera.K.copy(), camera.T_ce.copy(), np.array(system.points)


def build_baseline(
    config, controller, ibvs=None, Gamma=None, policy=None, estimate=None, gain_scale=1.0
):
    """The servo system of experiment ``config`` run by ``controller``.

    Parameters
    ----------
    config : str, Path or ExperimentConfig
    controller : str
        One of `CONTROLLERS`.
    ibvs : IBVSSettings, optional
        Gains of the IBVS baselines (required for them). ``Kv`` None means the
        experiment's ``K1``.
    Gamma : float, optional
        Replace the adaptive controller's ``Gamma`` (the sweep).
    policy : str, optional
        Frame policy (``"time"``, ``"motion"``).
    estimate : tuple, optional
        ``(K_hat, T_ce_hat, x_hat)`` replacing the configuration's initial estimate
        (points only): the adaptive and frozen controllers start from its
        ``theta_hat(0)``, ``ibvs_wrong`` uses it as its camera model.
    gain_scale : float
        All gains times this (`vslib.systems.ServoSystem.with_gains`): the sampled mode.

    Returns
    -------
    PointServoSystem or LineServoSystem
    """
    config = load_config(config)
    if controller not in CONTROLLERS:
        raise ValueError(f"controller: must be one of {', '.join(CONTROLLERS)}; got {controller!r}")
    system = build_system(config, policy=policy)
    lines = isinstance(system, LineServoSystem)
    if lines and controller in POINT_ONLY:
        raise ValueError(f"controller {controller!r}: for points only, {config.source} is a line")
    if estimate is not None:
        if lines:
            raise ValueError("estimate: for point experiments only")
        system = replace(system, theta_hat0=system.feature.initial_estimate(*estimate))
    if Gamma is not None:
        ctrl = system.controller
        ctrl = type(ctrl)(
            ctrl.feature, ctrl.yd, ctrl.K1, ctrl.B, ctrl.K3, Gamma, gravity=ctrl.gravity
        )
        system = replace(system, controller=ctrl)
    if not lines:
        estimate = camera_estimate(config) if estimate is None else estimate
    system = with_controller(
        system, controller, ibvs, estimate, np.array(config.joints.desired, dtype=float)
    )
    return system.with_gains(gain_scale) if gain_scale != 1.0 else system


def with_controller(system, controller, ibvs=None, estimate=None, q_desired=None):
    """``system`` (built with the paper's controller, perhaps rescaled) run by
    ``controller`` of `CONTROLLERS` with the same gains.

    ``frozen`` keeps ``theta_hat(0)``; ``calibrated`` gets ``theta_hat(0) = theta``;
    ``ibvs_true`` the true camera model, ``ibvs_wrong`` the camera model ``estimate``
    ``(K_hat, T_ce_hat, x_hat)`` (required) and the system's ``theta_hat(0)`` (its
    estimate, for the logs). The IBVS ``Kv`` is the system's ``K1`` unless ``ibvs.Kv``
    is given; ``q_desired`` (the goal's joints) is needed for ``ibvs.depth = "desired"``.
    `baseline_factory` makes this a ``system -> system`` callable
    (`vslib.multirate.noise_latency_study` takes such factories).
    """
    if controller not in CONTROLLERS:
        raise ValueError(f"controller: must be one of {', '.join(CONTROLLERS)}; got {controller!r}")
    ctrl = system.controller
    feature = ctrl.feature
    gains = (ctrl.K1, ctrl.B, ctrl.K3, ctrl.law.Gamma)
    if controller == "adaptive":
        return system
    if controller == "frozen":
        frozen = FrozenEstimateController(feature, ctrl.yd, *gains, ctrl.gravity)
        return replace(system, controller=frozen)
    if controller == "calibrated":
        calibrated = CalibratedController(feature, ctrl.yd, *gains, system.theta, ctrl.gravity)
        return replace(system, controller=calibrated, theta_hat0=system.theta.copy())
    if isinstance(system, LineServoSystem):
        raise ValueError(f"controller {controller!r}: for points only, not a line")
    if ibvs is None:
        raise ValueError(f"controller {controller!r}: needs the ibvs settings")
    truth = controller == "ibvs_true"
    if not truth and estimate is None:
        raise ValueError("ibvs_wrong: needs the camera model estimate (K_hat, T_ce_hat, x_hat)")
    model = _true_estimate(system) if truth else estimate
    Kv = ctrl.K1 if ibvs.Kv is None else ibvs.Kv
    options = {"depth": ibvs.depth, "mapping": ibvs.mapping, "gravity": ctrl.gravity}
    if ibvs.depth == "desired":
        if q_desired is None:
            raise ValueError("q_desired: needed for ibvs.depth = 'desired'")
        # the depths the model gives at the goal, where the desired image was taken
        probe = ClassicalIBVSController(feature, ctrl.yd, *model, ibvs.lambda_gain, Kv, *gains[1:])
        options["desired_depth"] = probe.estimated_depths(np.asarray(q_desired, dtype=float))
    law = ClassicalIBVSController(
        feature, ctrl.yd, *model, ibvs.lambda_gain, Kv, *gains[1:], **options
    )
    theta_hat0 = system.theta.copy() if truth else system.theta_hat0
    return replace(system, controller=law, theta_hat0=theta_hat0)


def ibvs_error_rate(system, q=None):
    """How fast classical IBVS makes the image error fall at ``q``, against the rate its
    gain asks for: ``-(e . de/dt) / (lambda |e|^2)``.

    ``de/dt = J(q) qd_ref``, with ``qd_ref`` the law's joint-velocity reference
    (`ClassicalIBVSController.joint_velocity_reference`, the velocity loop taken as
    perfect) and ``J`` the true image Jacobian, the depth-independent interaction matrix
    of the true parameters over the depth of the same scale, ``A(q, y, theta) / z``
    (Eq. (11)). With the
    true camera model and ``L J_c`` of full row rank the law inverts ``J`` exactly and
    the rate is 1; a wrong model that under-predicts how far the image moves for a joint
    motion asks for larger joint velocities, and the error falls faster than ``lambda``.

    Parameters
    ----------
    system : PointServoSystem
        Run by a `ClassicalIBVSController` (`build_baseline` with ``ibvs_true`` or
        ``ibvs_wrong``).
    q : array_like, optional
        Joints; ``system.q0`` by default.

    Returns
    -------
    float
    """
    controller = system.controller
    if not isinstance(controller, ClassicalIBVSController):
        raise TypeError(
            f"ibvs_error_rate needs a ClassicalIBVSController, got {type(controller).__name__}"
        )
    q = np.asarray(system.q0 if q is None else q, dtype=float)
    image, _ = system.measure(q)
    reference, _ = controller.joint_velocity_reference(q, image)
    # A and the depth in the units of the parameters (both scaled by 1 / |M34|, Eq. (9))
    interaction = system.feature.interaction_matrix(q, image, system.theta)
    depth = np.atleast_1d(system.feature.depth(q, system.theta))
    error_rate = (interaction @ reference) / np.repeat(depth, 2)
    error = (image - controller.yd).ravel()
    return float(-(error @ error_rate) / (controller.lambda_gain * (error @ error)))


def baseline_factory(config, controller, ibvs=None):
    """A picklable ``system -> system`` callable: `with_controller` with the camera
    estimate and the goal of ``config`` (for `vslib.multirate.noise_latency_study`)."""
    config = load_config(config)
    points = config.kind == "points"
    return partial(
        with_controller,
        controller=controller,
        ibvs=ibvs,
        estimate=camera_estimate(config) if points else None,
        q_desired=np.array(config.joints.desired, dtype=float),
    )


# -- measuring a run -----------------------------------------------------------------------
def _median(values):
    values = np.asarray(values, dtype=float)
    return float(np.median(values)) if values.size else math.inf


def run_record(system, result, poses, subspace, q_desired, reprojection=None, generic=None):
    """The numbers of one run: `vslib.checks.summarize` (status, time to 1 px, final
    error) plus the joint error, the median reprojection error of the estimated camera
    model over the held-out ``poses`` (`vslib.checks.reprojection_errors`, px) at the
    start and end, and the relative parameter error in the identifiable subspace
    (`vslib.checks.IdentifiableSubspace.relative_error`, unweighted) at the start and end.

    ``reprojection(system, theta_hat)``, if given, replaces the median reprojection
    error over ``poses`` (a cached one: `Evaluator.reprojection`). With a generic
    regressor ``generic`` (`vslib.identification.generic_regressor`), the record also
    has ``identifiable_error_start`` and ``identifiable_error_end``: the error of the
    identifiable combinations weighted by the images they make
    (`vslib.identification.identifiable_error_along`). The unweighted error hardly moves
    for any estimator, even one that reprojects within a pixel (notebook 08); the
    weighted one follows what the images teach.
    """
    if reprojection is None:

        def reprojection(system_, theta_hat):
            return _median(reprojection_errors(system_, theta_hat, poses))

    summary = summarize(system, result)
    theta_start = np.asarray(system.theta_hat0, dtype=float)
    theta_end = result.theta_hat[-1] if result.t.size else theta_start
    q_end = result.q[-1] if result.t.size else system.q0
    weighted = {}
    if generic is not None:  # one at a time, as before: both in one call round differently
        for when, theta in (("start", theta_start), ("end", theta_end)):
            error = identifiable_error_along(system, theta, generic)[0]
            weighted[f"identifiable_error_{when}"] = float(error)
    return {
        "status": summary["status"],
        "time_to_1px_s": summary["time_to_1px_s"],
        "final_error_px": summary["final_error_px"],
        "final_joint_error_rad": float(np.linalg.norm(q_end - q_desired)),
        "reprojection_error_px_start": reprojection(system, theta_start),
        "reprojection_error_px_end": reprojection(system, theta_end),
        "parameter_error_start": float(subspace.relative_error(system.theta, theta_start)),
        "parameter_error_end": float(subspace.relative_error(system.theta, theta_end)),
        **weighted,
        "estimate_change": float(
            np.linalg.norm(theta_end - theta_start) / np.linalg.norm(theta_start)
        ),
        "duration_s": summary["duration_s"],
        "wall_time_s": summary["wall_time_s"],
        "message": summary["message"],
    }


class Evaluator:
    """The shared yardsticks of one experiment: held-out poses, the identifiable
    subspace, a generic regressor and the desired joints (computed once, for every
    controller).

    Parameters
    ----------
    config : str, Path or ExperimentConfig
    n_poses : int
        Held-out poses (`vslib.checks.held_out_poses`).
    seed : int
        Seed of the poses and of the subspace's random frames; the generic regressor's
        frames use ``seed + 2``, as notebook 08 does, so that the two notebooks report
        the same weighted error for the same estimate.
    """

    def __init__(self, config, n_poses=200, seed=0):
        self.config = load_config(config)
        system = build_system(self.config)
        self.poses = held_out_poses(system, count=n_poses, seed=seed)
        self.subspace = identifiable_subspace(system, seed=seed)
        self.generic = generic_regressor(system, seed=seed + 2)
        self.q_desired = np.array(self.config.joints.desired, dtype=float)
        self._reprojection = {}

    def reprojection(self, system, theta_hat):
        """The median of `vslib.checks.reprojection_errors` of ``theta_hat`` over the
        held-out poses (px), cached by the estimate's value: the controllers that do not
        learn share their start and end, and several share ``theta_hat(0)``."""
        theta_hat = np.asarray(theta_hat, dtype=float)
        key = theta_hat.tobytes()
        if key not in self._reprojection:
            errors = reprojection_errors(system, theta_hat, self.poses)
            self._reprojection[key] = _median(errors)
        return self._reprojection[key]

    def run(self, system, mode="continuous", duration=None):
        """Simulate ``system`` and return ``(record, result)`` (`run_record`)."""
        result = simulate(system, mode=mode, duration=duration)
        record = run_record(
            system,
            result,
            self.poses,
            self.subspace,
            self.q_desired,
            self.reprojection,
            generic=self.generic,
        )
        return record, result


def error_curve(system, result):
    """``(t, error)``: the worst image error (px) at each sample of a run: the largest
    point error, or for a line the largest distance of the desired chord's end points
    from the image line (`vslib.imagelines.line_errors`, as `vslib.checks.summarize`)."""
    if isinstance(system, LineServoSystem):
        camera = system.camera
        error = line_errors(result.y, result.yd, camera.width, camera.height)["max_px"]
    else:
        error = result.image_error.max(axis=1) if result.t.size else np.zeros(0)
    return result.t, np.asarray(error, dtype=float)


def run_controllers(config, settings, modes=("continuous", "sampled"), durations=None, seed=0):
    """Every applicable controller on experiment ``config`` in each of ``modes``.

    Sampled mode uses the configuration's ``sampled.gain_scale`` for every controller.
    ``durations`` maps a mode to seconds (None: the configuration's).

    Returns
    -------
    records : dict
        ``records[mode][controller]`` = `run_record`.
    curves : dict
        ``curves[mode][controller]`` = ``(t, error, status)``, `error_curve` and the
        record's status (for `vslib.figures.plot_controller_comparison`).
    """
    config = load_config(config)
    modes = _names(modes, "modes", MODES)
    if durations is not None and not isinstance(durations, Mapping):
        raise SimulationInputError(
            f"durations: a mapping of mode to seconds (e.g. {{'sampled': 2.0}}), got"
            f" {type(durations).__name__}"
        )
    if durations is not None:
        _names(list(durations), "durations", modes)
    evaluator = Evaluator(config, settings.held_out_poses, seed)
    durations = durations or {}
    records, curves = {}, {}
    for mode in modes:
        scale = config.sampled.gain_scale if mode == "sampled" else 1.0
        records[mode], curves[mode] = {}, {}
        for name in controller_names(build_system(config)):
            system = build_baseline(config, name, ibvs=settings.ibvs, gain_scale=scale)
            record, result = evaluator.run(system, mode, durations.get(mode))
            records[mode][name] = record
            curves[mode][name] = (*error_curve(system, result), record["status"])
    return records, curves


def gamma_sweep(config, settings, Gammas=None, duration=None, seed=0, evaluator=None, stride=1):
    """The adaptive controller of ``config`` (continuous) at each ``Gamma`` (default
    ``10 ** settings.gamma_sweep.exponents``, every ``stride``-th): a list of
    ``{Gamma, **run_record}``. ``duration`` None: ``settings.gamma_sweep.duration``."""
    config = load_config(config)
    evaluator = evaluator or Evaluator(config, settings.held_out_poses, seed)
    if Gammas is None:
        Gammas = [10.0**exponent for exponent in settings.gamma_sweep.exponents[::stride]]
    Gammas = _numbers(Gammas, "Gammas")
    duration = settings.gamma_sweep.duration if duration is None else duration
    rows = []
    for Gamma in Gammas:
        system = build_baseline(config, "adaptive", Gamma=float(Gamma))
        record, _ = evaluator.run(system, "continuous", duration)
        rows.append({"Gamma": float(Gamma), **record})
    return rows


def policy_runs(config, settings, Gammas, duration=None, seed=0, evaluator=None):
    """The adaptive controller with each frame policy of ``settings.policies`` at each of
    ``Gammas`` (continuous): ``{(policy, Gamma): run_record}`` as a list of dicts."""
    config = load_config(config)
    Gammas = _numbers(Gammas, "Gammas")
    evaluator = evaluator or Evaluator(config, settings.held_out_poses, seed)
    rows = []
    for policy in settings.policies:
        for Gamma in Gammas:
            system = build_baseline(config, "adaptive", Gamma=float(Gamma), policy=policy)
            record, _ = evaluator.run(system, "continuous", duration)
            rows.append({"policy": policy, "Gamma": float(Gamma), **record})
    return rows


def _names(value, what, allowed):
    """``value`` as a list of names of ``allowed``; a bare string (which would be read as
    its letters) or a name not allowed is refused, naming ``what``."""
    refuse_string(value, what, error=SimulationInputError)
    names = list(value)
    unknown = [name for name in names if name not in allowed]
    if unknown:
        raise SimulationInputError(
            f"{what}: {', '.join(map(repr, unknown))}: not one of {', '.join(allowed)}"
        )
    return names


def _numbers(value, what):
    """``value`` as a list of floats; a single number is refused, naming ``what``."""
    if isinstance(value, (str, numbers.Number)) or np.ndim(value) == 0:
        raise SimulationInputError(f"{what}: a list of numbers, got {value!r} (give [{value!r}])")
    return [float(item) for item in value]


# -- region of attraction in the initial estimate (experiment A) --------------------------
#: The slices of `roa_estimates`.
ROA_SLICES = ("rotation", "intrinsics", "x_hat")


def rotate_about_optical_axis(T_ce, angle_deg):
    """``Rz(angle) T_ce``: the estimated camera turned about its own optical axis."""
    angle = math.radians(angle_deg)
    turn = np.eye(4)
    turn[:2, :2] = [[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]]
    return turn @ np.asarray(T_ce, dtype=float)


def roa_estimates(config, roa):
    """The initial estimates of the region-of-attraction grid: three one-dimensional
    slices through the paper's estimate ``(K_hat, T_hat, x_hat)``.

    * ``rotation``: ``T_hat`` turned by each ``roa.rotation_deg`` about the optical axis;
    * ``intrinsics``: ``K_hat = K + s (K_hat_paper - K)`` for each
      ``roa.intrinsics_error_scale`` ``s`` (0: the true intrinsics, 1: the paper's);
    * ``x_hat``: ``x_hat = x + s (x_hat_paper - x)`` for each ``roa.x_hat_error_scale``.

    The other two factors stay the paper's. Returns a list of
    ``(slice, value, (K_hat, T_ce_hat, x_hat))``.
    """
    config = load_config(config)
    K_hat, T_hat, x_hat = camera_estimate(config)
    K_true, _, x_true = _true_estimate(build_system(config))
    grid = [
        ("rotation", a, (K_hat, rotate_about_optical_axis(T_hat, a), x_hat))
        for a in roa.rotation_deg
    ]
    grid += [
        ("intrinsics", s, (K_true + s * (K_hat - K_true), T_hat, x_hat))
        for s in roa.intrinsics_error_scale
    ]
    grid += [
        ("x_hat", s, (K_hat, T_hat, x_true + s * (x_hat - x_true))) for s in roa.x_hat_error_scale
    ]
    return grid


def region_of_attraction(config, settings, duration=None, stride=1, slices=None):
    """Success of each controller of ``settings.roa.controllers`` over `roa_estimates`
    (every ``stride``-th value of each slice; ``duration`` None: ``roa.duration``;
    ``slices``, e.g. ``["rotation"]``, to run some slices only, in separate workers).

    Success: the run completes (no stop) with the image error below
    ``roa.tolerance_px`` at the end (`vslib.checks.summarize` status ``"converged"``:
    below it over the last 0.5 s) within ``roa.duration`` seconds. An estimate whose
    depth is not positive at ``q0`` cannot start: status `REFUSED`, a failure.

    Returns
    -------
    list of dict
        ``{slice, value, controller, success, status, final_error_px, time_to_1px_s}``.
    """
    config = load_config(config)
    if config.kind != "points":
        raise SimulationInputError(
            f"region_of_attraction: its slices perturb a point's estimate (x_hat), and"
            f" {config.source} is a line"
        )
    if slices is not None:
        slices = _names(slices, "slices", ROA_SLICES)
    roa = settings.roa
    roa = roa.model_copy(
        update={
            "rotation_deg": roa.rotation_deg[::stride],
            "intrinsics_error_scale": roa.intrinsics_error_scale[::stride],
            "x_hat_error_scale": roa.x_hat_error_scale[::stride],
        }
    )
    duration = roa.duration if duration is None else duration
    scale = config.sampled.gain_scale if roa.mode == "sampled" else 1.0
    # a bad duration is the caller's, not a start that cannot begin: refused here, once
    resolve_duration(build_system(config, gain_scale=scale), roa.mode, duration)
    rows = []
    for slice_name, value, estimate in roa_estimates(config, roa):
        if slices is not None and slice_name not in slices:
            continue
        for name in roa.controllers:
            row = {"slice": slice_name, "value": float(value), "controller": name}
            try:
                system = build_baseline(
                    config, name, ibvs=settings.ibvs, estimate=estimate, gain_scale=scale
                )
                result = simulate(system, mode=roa.mode, duration=duration)
            except VslibError as error:
                row.update(
                    success=False,
                    status=REFUSED,
                    final_error_px=None,
                    time_to_1px_s=None,
                    message=str(error),
                )
                rows.append(row)
                continue
            summary = summarize(system, result, tolerance_px=roa.tolerance_px)
            row.update(
                success=summary["status"] == "converged",
                status=summary["status"],
                final_error_px=summary["final_error_px"],
                time_to_1px_s=summary["time_to_1px_s"],
                message=summary["message"],
            )
            rows.append(row)
    return rows


def roa_success_rates(rows):
    """The fraction of successful grid points per controller."""
    rates = {}
    for name in dict.fromkeys(row["controller"] for row in rows):
        mine = [row["success"] for row in rows if row["controller"] == name]
        rates[name] = float(np.mean(mine))
    return rates


# -- three points and six joints: P3P ------------------------------------------------------
def p3p_config(config, points):
    """The experiment ``config`` with only the feature points of indices ``points``."""
    config = load_config(config)
    raw = config.to_dict()
    section = raw["features"]["points"]
    section["true"] = [np.asarray(section["true"][i], dtype=float).tolist() for i in points]
    section["initial_estimate"] = [
        np.asarray(section["initial_estimate"][i], dtype=float).tolist() for i in points
    ]
    raw["experiment"] = f"{config.experiment}_S{len(points)}"
    return validate_config(raw, source=f"{config.source} (points {list(points)})")


def camera_pose_error(system, q, q_reference):
    """``(position error (m), rotation error (deg))`` of the true camera at ``q`` against
    the camera at ``q_reference``."""
    T_ec = np.asarray(system.camera.T_ec, dtype=float)
    first = system.arm.fkine(q) @ T_ec
    second = system.arm.fkine(q_reference) @ T_ec
    position = float(np.linalg.norm(first[:3, 3] - second[:3, 3]))
    relative = first[:3, :3].T @ second[:3, :3]
    cosine = np.clip((np.trace(relative) - 1.0) / 2.0, -1.0, 1.0)
    return position, math.degrees(math.acos(cosine))


def camera_pose_errors_along(system, q_path, q_reference):
    """`camera_pose_error` at every row of ``q_path`` (T, n): two arrays ``(T,)``, metres
    and degrees."""
    pairs = [camera_pose_error(system, q, q_reference) for q in np.atleast_2d(q_path)]
    errors = np.array(pairs, dtype=float).reshape(-1, 2)
    return errors[:, 0], errors[:, 1]


def _random_start(system, q_desired, spread, rng, tries=100_000):
    for _ in range(tries):
        q = q_desired + rng.uniform(-spread, spread, size=q_desired.size)
        image, depth = system.measure(q)
        if np.all(depth > 0) and system.image_clearance(image) >= 0:
            if np.all(np.atleast_1d(system.feature.depth(q, system.theta_hat0)) > 0):
                return q
    raise RuntimeError("no random start keeps the points in view")


def p3p_study(settings, seed=0, starts=None, duration=None):
    """How often the image error of three points goes to zero while the camera pose is
    wrong, on the experiment ``settings.p3p.experiment`` (the PUMA) from random starts.

    Starts ``q0 = qd + U(-spread, spread)`` per joint (``p3p.spread_rad``), drawn with
    ``seed``, each keeping the three points in view and the estimated depths positive.
    A start *reaches the image goal* when its run converges (error below
    ``p3p.tolerance_px`` over the last 0.5 s); its pose is *wrong* when the true camera
    is more than ``p3p.position_tolerance_m`` or ``p3p.rotation_tolerance_deg`` from
    the camera at the desired joints. ``starts`` and ``duration`` (None: the settings')
    shorten the study.

    Returns
    -------
    dict
        ``starts``, ``converged``, ``wrong_pose`` (counts), ``wrong_pose_rate``
        (wrong-pose runs over the starts tried), ``rows`` (one per start) and ``case``:
        the arrays of the first wrong-pose run (else of the last run) for
        `vslib.figures.plot_p3p_case`: ``start``, ``t``, ``image_error`` (T, 3),
        ``position_error_m``, ``rotation_error_deg`` (T,), ``wrong_pose``.
    """
    p3p = settings.p3p
    base = p3p_config(settings.experiment_path(p3p.experiment), p3p.points)
    template = build_baseline(base, p3p.controller, ibvs=settings.ibvs)
    q_desired = np.array(base.joints.desired, dtype=float)
    scale = base.sampled.gain_scale if p3p.mode == "sampled" else 1.0
    duration = p3p.duration if duration is None else duration
    rng = np.random.default_rng(seed)
    count = p3p.starts if starts is None else int(starts)
    rows, case = [], None
    for index in range(count):
        q0 = _random_start(template, q_desired, p3p.spread_rad, rng)
        system = replace(template, q0=q0)
        system = system.with_gains(scale) if scale != 1.0 else system
        result = simulate(system, mode=p3p.mode, duration=duration)
        summary = summarize(system, result, tolerance_px=p3p.tolerance_px)
        q_end = result.q[-1] if result.t.size else q0
        position, rotation = camera_pose_error(system, q_end, q_desired)
        converged = summary["status"] == "converged"
        wrong = converged and (
            position > p3p.position_tolerance_m or rotation > p3p.rotation_tolerance_deg
        )
        rows.append(
            {
                "start": index,
                "q0": q0.tolist(),
                "status": summary["status"],
                "final_error_px": summary["final_error_px"],
                "camera_position_error_m": position,
                "camera_rotation_error_deg": rotation,
                "joint_error_rad": float(np.linalg.norm(q_end - q_desired)),
                "converged": converged,
                "wrong_pose": wrong,
            }
        )
        if case is None and (wrong or index == count - 1):
            positions, rotations = camera_pose_errors_along(system, result.q, q_desired)
            case = {
                "start": index,
                "t": result.t,
                "image_error": result.image_error,
                "position_error_m": positions,
                "rotation_error_deg": rotations,
                "wrong_pose": wrong,
            }
    wrong_count = sum(row["wrong_pose"] for row in rows)
    return {
        "starts": count,
        "converged": sum(row["converged"] for row in rows),
        "wrong_pose": wrong_count,
        "wrong_pose_rate": wrong_count / count,
        "rows": rows,
        "case": case,
    }


# -- running independent studies side by side -----------------------------------------------
def in_workers(calls, processes=None):
    """Run independent studies ``processes`` at a time, each in its own process.

    Parameters
    ----------
    calls : dict
        Name to ``(function, kwargs)``; ``function`` a module-level function (it is sent
        to the worker by name) whose arguments and result pickle (dicts, arrays,
        `SimulationResult`).
    processes : int, optional
        Worker processes (`vslib.processes.run_side_by_side`: a fresh interpreter each,
        safe from a Jupyter kernel's threads, that exits with its parent); 1 runs the
        calls one after the other in this process; None:
        `vslib.processes.default_processes` (``VSLIB_PROCESSES``, else the cores). A
        script calls this under ``if __name__ == "__main__":``; a notebook needs nothing.

    Returns
    -------
    dict
        Name to the function's result, in the order of ``calls``. The studies are
        deterministic, so the results do not depend on ``processes``.

    Raises
    ------
    ConfigError
        For a ``processes`` that is not a positive integer (or a bad ``VSLIB_PROCESSES``).
    """
    return dict(zip(calls, run_side_by_side(calls.values(), processes), strict=True))


# -- tables -----------------------------------------------------------------------------------
#: The columns of an experiment's table: record key -> heading.
TABLE_COLUMNS = {
    "status": "status",
    "time_to_1px_s": "t(<1 px) s",
    "final_error_px": "final px",
    "final_joint_error_rad": "|q-qd| rad",
    "reprojection_error_px_start": "reproj0 px",
    "reprojection_error_px_end": "reproj px",
    "parameter_error_end": "subspace err",
    "identifiable_error_end": "weighted err",
    "estimate_change": "estimate moved",
}


def _cell(value):
    if value is None:
        return "never"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        if not math.isfinite(value):
            return "inf"
        return f"{value:.4g}"
    return str(value)


def format_table(rows, columns=None, label="controller"):
    """A plain-text table: ``rows`` maps a row name to a record (`run_record`, or any
    dict); ``columns`` maps record keys to headings (default `TABLE_COLUMNS`)."""
    columns = TABLE_COLUMNS if columns is None else columns
    header = [label, *columns.values()]
    body = [
        [str(name), *(_cell(record.get(key)) for key in columns)] for name, record in rows.items()
    ]
    widths = [max(len(line[i]) for line in [header, *body]) for i in range(len(header))]
    lines = [
        "  ".join(text.ljust(width) for text, width in zip(line, widths, strict=True))
        for line in [header, *body]
    ]
    lines.insert(1, "  ".join("-" * width for width in widths))
    return "\n".join(lines)


# -- notebook 06: every study at once ---------------------------------------------------------
#: The experiments of the tables, in the order of the notebook.
EXPERIMENTS = ("A", "B", "C", "six_dof")
#: How the tables and figures name them (``six_dof`` is the PUMA 560 with four points).
EXPERIMENT_TITLES = {
    "A": "Experiment A",
    "B": "Experiment B",
    "C": "Experiment C",
    "six_dof": "The PUMA 560 (four points)",
}
#: The studies of `study_calls` from the costliest down (CPU seconds at full size, measured
#: one at a time in one process: p3p 13.7, timing 11.7, six_dof 8.0, roa_rotation 7.3,
#: noise 7.2, sweep 4.4, the rest 3.3 or less), so that `in_workers` hands out the long
#: ones first and its workers finish close together.
STUDY_ORDER = (
    "p3p", "timing", "six_dof", "roa_rotation", "noise", "sweep", "roa_intrinsics",
    "roa_x_hat", "C", "B", "A", "policies", "chart",
)  # fmt: skip


def study_calls(
    settings,
    modes=("continuous", "sampled"),
    experiments=EXPERIMENTS,
    duration=None,
    seed=0,
    grid_stride=1,
    p3p_starts=None,
    timing=True,
):
    """The independent studies of notebook 06 as ``{name: (function, kwargs)}`` for
    `in_workers`, the longest first (`STUDY_ORDER`).

    ``A`` (the table of experiment A) is always included; ``timing`` adds the readings of
    the paper's timing (`vslib.multirate.timing_study`), the stability chart
    (`vslib.multirate.config_chart`) and the noise-and-latency grid of every point
    controller in the pybullet plant (`vslib.multirate.noise_latency_study`, the grids
    of ``data/timing.yaml``). ``duration`` shortens every run; ``grid_stride`` keeps every
    n-th value of the region-of-attraction and ``Gamma`` grids.
    """
    path_A = settings.experiment_path("A")
    durations = {} if duration is None else dict.fromkeys(modes, duration)
    Gamma = float(np.max(build_system(path_A).controller.law.Gamma))
    calls = {}
    for name in ROA_SLICES:
        options = {"slices": [name], "stride": grid_stride, "duration": duration}
        calls[f"roa_{name}"] = (
            region_of_attraction,
            {"config": path_A, "settings": settings, **options},
        )
    calls["p3p"] = (
        p3p_study,
        {"settings": settings, "seed": seed, "starts": p3p_starts, "duration": duration},
    )
    for name in ("six_dof", "B", "C", "A"):
        if name in experiments or name == "A":
            options = {"modes": modes, "durations": durations, "seed": seed}
            path = settings.experiment_path(name)
            calls[name] = (run_controllers, {"config": path, "settings": settings, **options})
    common = {"config": path_A, "settings": settings, "seed": seed, "duration": duration}
    calls["sweep"] = (gamma_sweep, {**common, "stride": grid_stride})
    calls["policies"] = (policy_runs, {**common, "Gammas": [Gamma, 0.01]})
    if timing:
        grids = multirate.load_timing_grids()
        noise = grids.noise_latency
        factories = {name: baseline_factory(path_A, name, settings.ibvs) for name in CONTROLLERS}
        calls["timing"] = (
            multirate.timing_study,
            {
                "config": path_A,
                "duration": duration,
                "seed": seed,
                "extra_readings": multirate.EXTRA_READINGS,
            },
        )
        calls["chart"] = (multirate.config_chart, {"config": path_A})
        calls["noise"] = (
            multirate.noise_latency_study,
            {
                "config": path_A,
                "noise_levels_px": noise.pixel_noise_std,
                "latencies_frames": noise.camera_latency_frames,
                "controllers": factories,
                "duration": noise.duration if duration is None else duration,
                "seed": seed,
            },
        )
    rank = {name: index for index, name in enumerate(STUDY_ORDER)}
    return dict(sorted(calls.items(), key=lambda item: rank.get(item[0], len(rank))))


def merge_roa(studies):
    """The rows of the ``roa_*`` studies of `study_calls`, in slice order."""
    return [row for name in ROA_SLICES for row in studies.get(f"roa_{name}", [])]


#: The keys of each controller in the ``controllers`` entry of notebook 06's summary.
SUMMARY_CONTROLLER_KEYS = (
    "time_to_1px_s",
    "final_error_px",
    "reprojection_error_px_start",
    "reprojection_error_px_end",
    "status",
)


def summary_record(studies):
    """The contract of notebook 06's ``summary.json`` from the results of `study_calls`:
    ``controllers`` (experiment A, continuous: `SUMMARY_CONTROLLER_KEYS` per controller),
    ``gamma_sweep`` (``{Gamma, time_to_1px_s, reprojection_error_px_end}`` per value),
    ``timing`` (`vslib.multirate.timing_summary`; empty without the timing study),
    ``roa_success_rate`` per controller, ``p3p_wrong_pose_rate`` and ``p3p_starts``,
    ``adaptive_reprojection_px``: per experiment run (``A``, ``B``, ``C``, ``six_dof``),
    the adaptive controller's median reprojection error on held-out poses at the start
    and the end of its continuous run (``{"start": px, "end": px}``), and ``status``: the
    adaptive controller's on experiment A in continuous time."""
    records = studies["A"][0]["continuous"]
    timing = multirate.timing_summary(studies.get("timing") or {})
    reprojection = {}
    for name in ("A", "B", "C", "six_dof"):
        if name in studies:
            adaptive = studies[name][0]["continuous"]["adaptive"]
            reprojection[name] = {
                "start": adaptive["reprojection_error_px_start"],
                "end": adaptive["reprojection_error_px_end"],
            }
    return {
        "status": records["adaptive"]["status"],
        "adaptive_reprojection_px": reprojection,
        "controllers": {
            name: {key: record[key] for key in SUMMARY_CONTROLLER_KEYS}
            for name, record in records.items()
        },
        "gamma_sweep": [
            {key: row[key] for key in ("Gamma", "time_to_1px_s", "reprojection_error_px_end")}
            for row in studies["sweep"]
        ],
        "timing": timing,
        "roa_success_rate": roa_success_rates(merge_roa(studies)),
        "p3p_wrong_pose_rate": studies["p3p"]["wrong_pose_rate"],
        "p3p_starts": studies["p3p"]["starts"],
    }
