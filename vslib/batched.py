"""The sampled (zero-order-hold) closed loop of many runs at once, in lock step.

`simulate_batch` advances ``N`` runs of one kind of system together with arrays that have a
leading batch axis, and reproduces, run by run, `vslib.simulate.run_sampled` with the exact
plant `vslib.simulate.ExactPlant` (the single-run sampled mode,
``simulate(system, mode="sampled")``). At each sampling instant ``t_k = k T`` every active
run

1. stops with ``"non_finite"`` if its state ``(q, qd, theta_hat)`` is not finite;
2. measures its true features at ``q`` (the pinhole projection (3) of its own camera
   ``M`` for points, the image-line normal ``n = b / |b|`` of Eqs. (20), (28) for a line)
   and stops with ``"behind_camera"`` or ``"left_image"`` as `ExactPlant.sense` does;
3. stores a frame if its frame policy wants one (`vslib.estimation.TimeSpacedPolicy`,
   `vslib.estimation.MotionThresholdPolicy` with ``when_full`` ``"keep"`` or
   ``"replace_oldest"``), with the sums ``S = sum_j W_j^T K3 W_j`` and
   ``s = sum_j W_j^T K3 c_j`` of the history term of Eq. (46)/(66) (Eq. (43), (65));
4. evaluates the control law ``tau = G(q) - K1 qd - sum_s (A_hat_s^T + a_hat_s dy_s^T / 2)
   B dy_s`` of Eqs. (38), (61) for points, ``tau = G(q) - K1 qd - (L_hat^T + c_hat^T dn^T / 2)
   B dn`` of Eq. (62) for a line, and the adaptive law ``dtheta_hat/dt = -Gamma^-1 (Y^T qd +
   S theta_hat + s)`` of Eqs. (46), (66); stops with ``"estimated_depth_nonpositive"``
   or ``"non_finite"`` as `vslib.simulate.sampling_instant` does;
5. holds the torque for ``T`` and integrates the rigid-body model ``H qdd + C qd + G = tau``
   (Eq. (36)) by classical Runge-Kutta with ``substeps`` substeps (`vslib.simulate.rk4_hold`),
   and advances the estimate by one Euler step.

A run that stops is frozen with its own status (one of `vslib.simulate.STATUSES`) and
message while the others go on. A run's numbers do not depend on the batch it is in (a
batch below `MIN_BATCH` runs is padded), so a sweep's table is the same bits whatever its
chunks. The loop is numpy over the batch axis; with numba installed (the ``fast`` extra)
the RK4 hold of the paper's arm runs compiled (`vslib.kernels`), with the same bits.

What is batched (per run)
-------------------------
The initial estimate ``theta_hat0``, the true parameters ``theta``, the true camera
``M = K [I | 0] T_ec^-1`` (mount and intrinsics) and image size, the true features (points,
or the line's point and direction), the initial and desired joints and the goal image
``yd`` (or ``nd``), the gains ``K1``, ``B``, ``K3``, ``Gamma``, ``image_margin`` (and a line's
``min_chord_px``). `BatchedSystems.from_systems` takes them from servo systems,
`BatchedSystems.from_base` from one base system and per-run arrays (fast: no
configuration is validated per run).

What is shared (one kind of system)
-----------------------------------
The arm (a `vslib.robots.PaperArm`, or an arm with ``kinematics_batch``, ``gravity_batch``
and ``forward_dynamics_batch``), the feature model (the number of points and their
parameter layout, or the line's parameterization and fixed parameter, and the fixed sign),
the sampling period, the substeps, the frame policy (its type, ``k``, ``spacing``,
``threshold``, ``when_full``) and the duration. The gravity model of the controller is the
arm's own (the default of the controllers). Not covered: the pybullet plant, the
continuous mode, the PUMA, controllers other than the three of `CONTROLLERS`.

Controllers (`CONTROLLERS`)
---------------------------
``"adaptive"``
    The paper's law (38)/(61) or (62) with the adaptive law (46)/(66).
``"frozen"``
    The same torque law with the estimate never updated (``Gamma^-1 = 0``):
    ``theta_hat`` stays ``theta_hat0``; the estimator rate is exactly zero (never
    ``0 * inf``), and no frames are stored.
``"calibrated"``
    The same torque law with ``theta_hat = theta`` (the truth), never updated.

Returned columns (`BatchResult`)
--------------------------------
The "logged samples" of a run are those of ``simulate(system, mode="sampled")``: every
sampling instant up to the stop whose state was finite, less a last sample at which the
measurement, a depth, an estimated depth or the torque is not finite (which
`vslib.simulate.assemble_result` drops; a run that had completed is then
``"non_finite"``). The Lyapunov terms, which `assemble_result` also checks, are not
computed here.

``status``
    The simulator status (`vslib.simulate.STATUSES`), as ``SimulationResult.status``.
``message``
    Its cause and time, as `vslib.simulate.run_sampled` words it.
``stop_time_s``
    The time of the last logged sample (``SimulationResult.t[-1]``; the duration, rounded
    down to whole periods, for a completed run).
``time_to_1px_s``
    `vslib.checks.time_below` of the worst image error with ``tolerance_px``, as
    `vslib.checks.summarize` gives ``time_to_1px_s``: the first logged time after which the
    error stays below the tolerance up to the last logged sample; NaN when the error is
    not below it at the last sample.
``final_error_px``
    The worst image error at the last logged sample (``final_error_px`` of `summarize`):
    for points the largest ``|y_s - yd_s|`` over the points, for a line the largest
    distance of the desired chord's end points from the image line (``max_px`` of
    `vslib.imagelines.line_errors`, as `vslib.checks.summarize_line`).
``joint_error_rad``
    ``|q_end - q_desired|`` (Euclidean norm) when the desired joints are known (given to
    `BatchedSystems.from_systems` or `BatchedSystems.from_base`), else None: a servo
    system knows its goal image, not the joints that produce it.
``theta_hat_end``
    ``theta_hat`` at the last logged sample, ``(N, n_params)``.
``q_end``
    ``q`` at the last logged sample, ``(N, n)``.
``t_trace``, ``error_trace``
    The worst image error (px) on the coarse grid ``t_trace = 0, trace_dt, 2 trace_dt, ...``:
    at each grid time the value at the last sampling instant at or before it (the
    zero-order hold of the camera); NaN after the run's last logged sample.
``wall_time_s``
    Wall time of the whole batch.

Cost
----
The engine works with numpy on one BLAS thread (threadpoolctl); runs that stop are dropped
from the working arrays, so their cost ends with them. The adaptive controller keeps the
sums ``S`` of every run, ``N n_params^2`` floats (``n_params`` is 38 for one point, 92 for
three, 107 for the line of experiment C), and an image-error array of ``N`` times the
number of sampling instants; ``"frozen"`` and ``"calibrated"`` need no ``S``. The
benchmark ``benchmarks/bench_batched.py`` (``make bench``) times it against the single-run
loop.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from threadpoolctl import threadpool_limits

from .errors import GainError, ShapeError, SimulationInputError, SingularEstimateError
from .estimation import MotionThresholdPolicy, TimeSpacedPolicy
from .imagelines import image_line_segment
from .kernels import compiled
from .linalg import cross_rows
from .lines import LineFeature, lift_line_pose_batch
from .points import PointFeature, lift_pose_batch
from .robots import kinematics_batch
from .simulate import MAX_SAMPLES, resolve_duration, sampled_steps
from .systems import LineServoSystem, PointServoSystem

__all__ = ["CONTROLLERS", "MIN_BATCH", "BatchedSystems", "BatchResult", "simulate_batch"]

#: Controllers of `simulate_batch` (module docstring).
CONTROLLERS = ("adaptive", "frozen", "calibrated")
#: Smallest number of runs the engine advances together (a smaller batch is padded), so
#: that a run's numbers are the same bits in any batch (tests/test_batched.py checks it).
MIN_BATCH = 64


# -- the runs of a batch ----------------------------------------------------------------
def _batch_gain(value, count, size, name):
    """Per-run gains ``(N, size, size)`` from ``(N,)`` scalars, ``(N, size)`` diagonals or
    ``(N, size, size)`` symmetric positive-definite matrices, each read as
    `vslib.gains.as_gain` reads one gain (vectorized over the runs)."""
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ShapeError(f"{name}: not an array of numbers") from exc
    if array.shape[:1] != (count,) or array.ndim > 3:
        raise ShapeError(
            f"{name}: expected shape ({count},), ({count}, {size}) or ({count}, {size}, {size})"
            f" (one gain per run), got {array.shape}"
        )
    if not np.all(np.isfinite(array)):
        raise ShapeError(f"{name}: contains non-finite values")
    if array.ndim == 1:
        array = array[:, None] * np.ones(size)
    if array.ndim == 2:
        if array.shape[1] != size:
            raise ShapeError(f"{name}: expected ({count}, {size}) diagonals, got {array.shape}")
        bad = np.flatnonzero(np.any(array <= 0, axis=1))
        if bad.size:
            raise GainError(f"{name}: run {bad[0]}: a gain must be positive")
        out = np.zeros((count, size, size))
        out[:, np.arange(size), np.arange(size)] = array
        return out
    if array.shape[1:] != (size, size):
        raise ShapeError(f"{name}: expected ({count}, {size}, {size}) matrices, got {array.shape}")
    asymmetry = np.max(np.abs(array - array.transpose(0, 2, 1)), axis=(1, 2))
    bad = np.flatnonzero(asymmetry > 1e-12 * np.max(np.abs(array), axis=(1, 2)))
    if bad.size:
        raise GainError(f"{name}: run {bad[0]}: must be symmetric positive definite")
    array = 0.5 * (array + array.transpose(0, 2, 1))
    bad = np.flatnonzero(np.linalg.eigvalsh(array)[:, 0] <= 0)
    if bad.size:
        raise GainError(f"{name}: run {bad[0]}: must be symmetric positive definite")
    return array


def _per_run(value, count, shape, name):
    """``value`` as a finite float array ``(count, *shape)``, or raise `ShapeError`."""
    array = np.array(value, dtype=float)
    if array.shape != (count, *shape):
        expected = ", ".join(str(v) for v in (count, *shape))
        raise ShapeError(f"{name}: expected shape ({expected}) (one per run), got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ShapeError(f"{name}: contains non-finite values")
    return array


def _inverse_gains(Gamma):
    """``Gamma^-1`` per run: ``(N, m)`` diagonals when every ``Gamma`` is diagonal (as
    `vslib.estimation.AdaptiveLaw` applies them), else ``(N, m, m)``."""
    m = Gamma.shape[1]
    diagonal = Gamma[:, np.arange(m), np.arange(m)]
    off = Gamma.copy()
    off[:, np.arange(m), np.arange(m)] = 0.0
    if np.count_nonzero(off) == 0:
        return 1.0 / diagonal
    return np.linalg.inv(Gamma)


def _same(systems, name, value_of):
    """Raise if ``value_of(system)`` differs between the systems of a batch."""
    first = value_of(systems[0])
    for index, system in enumerate(systems[1:], start=1):
        value = value_of(system)
        if value != first:
            raise SimulationInputError(
                f"systems[{index}].{name}: {value!r} differs from systems[0].{name} = {first!r}:"
                " a batch runs one kind of system"
            )
    return first


def _policy_key(policy):
    if isinstance(policy, TimeSpacedPolicy):
        return ("time", policy.k, policy.spacing)
    if isinstance(policy, MotionThresholdPolicy):
        return ("motion", policy.k, policy.threshold, policy.when_full)
    raise SimulationInputError(
        f"policy: the batched engine runs TimeSpacedPolicy and MotionThresholdPolicy, got "
        f"{type(policy).__name__}"
    )


def _feature_key(feature):
    if isinstance(feature, PointFeature):
        return ("points", feature.n_points, feature.shared, feature.fixed_sign)
    if isinstance(feature, LineFeature):
        return ("lines", feature.parameterization, feature.fixed, feature.fixed_sign)
    raise SimulationInputError(
        f"feature: the batched engine runs PointFeature and LineFeature, got "
        f"{type(feature).__name__}"
    )


def _arm_key(arm):
    return (
        type(arm).__name__,
        arm.n,
        tuple(arm.d),
        tuple(arm.a),
        tuple(arm.alpha),
        getattr(arm, "g", None),
    )


def _uses_arm_gravity(controller, arm):
    gravity = controller.gravity
    return (
        isinstance(gravity, functools.partial)
        and gravity.func == arm.gravity
        and not gravity.args
        and gravity.keywords == {"check": False}
    )


@dataclass
class BatchedSystems:
    """``N`` runs of one kind of servo system: what is shared, and per-run arrays.

    Build it with `from_systems` or `from_base`; `simulate_batch` takes it (or a sequence
    of systems). ``N = len(self)``.

    Attributes
    ----------
    kind : {"points", "lines"}
    arm, feature, policy :
        Shared: the arm, the feature model and the frame policy of the first system.
    sampling_period : float
    substeps : int
    duration, sampled_duration : float, float or None
        The first system's (what `vslib.simulate.resolve_duration` reads).
    theta, theta_hat0 : ndarray, shape (N, n_params)
        True parameters and initial estimates.
    q0, qd0 : ndarray, shape (N, n)
    M : ndarray, shape (N, 3, 4)
        The true cameras' projection matrices.
    width, height, image_margin : ndarray, shape (N,)
    yd : ndarray, shape (N, S, 2) or (N, 1, 3)
        The goal images (points) or the desired normal (a line).
    K1, B, K3 : ndarray, shapes (N, n, n), (N, e, e), (N, n_errors, n_errors)
    Gamma_inv : ndarray, shape (N, n_params) or (N, n_params, n_params)
        ``Gamma^-1`` (diagonals when every ``Gamma`` is diagonal).
    points : ndarray, shape (N, S, 3), or None
    line_point, line_direction : ndarray, shape (N, 3), or None
        The true line, its direction oriented by the sign rule of `vslib.lines`.
    min_chord_px : ndarray, shape (N,), or None
    q_desired : ndarray, shape (N, n), or None
        The desired joints when known (for ``joint_error_rad``).
    name : str
    """

    kind: str
    arm: object
    feature: object
    policy: object
    sampling_period: float
    substeps: int
    duration: float
    sampled_duration: float | None
    theta: np.ndarray
    theta_hat0: np.ndarray
    q0: np.ndarray
    qd0: np.ndarray
    M: np.ndarray
    width: np.ndarray
    height: np.ndarray
    image_margin: np.ndarray
    yd: np.ndarray
    K1: np.ndarray
    B: np.ndarray
    K3: np.ndarray
    Gamma_inv: np.ndarray
    points: np.ndarray | None = None
    line_point: np.ndarray | None = None
    line_direction: np.ndarray | None = None
    min_chord_px: np.ndarray | None = None
    q_desired: np.ndarray | None = None
    name: str = "batch"

    #: Per-run arrays (leading axis ``N``), in the order of the dataclass fields.
    PER_RUN = (
        "theta theta_hat0 q0 qd0 M width height image_margin yd K1 B K3 Gamma_inv points "
        "line_point line_direction min_chord_px q_desired"
    ).split()

    def __len__(self):
        return int(self.q0.shape[0])

    def take(self, indices):
        """The runs ``indices`` (an index array, a slice or a boolean mask) as a new batch."""
        parts = {
            name: (getattr(self, name)[indices] if getattr(self, name) is not None else None)
            for name in self.PER_RUN
        }
        return replace(self, **parts)

    # -- from servo systems ------------------------------------------------------------
    @classmethod
    def from_systems(cls, systems, q_desired=None):
        """A batch from servo systems of one kind (`vslib.systems.PointServoSystem` or
        `vslib.systems.LineServoSystem`).

        Parameters
        ----------
        systems : sequence of PointServoSystem or LineServoSystem
            Of one kind: the same arm, feature model (number of points and layout, or the
            line parameterization and fixed parameter, and the fixed sign), sampling
            period, substeps and frame policy (type, ``k``, ``spacing``, ``threshold``,
            ``when_full``). Their controllers must use the arm's own gravity model.
        q_desired : array_like, shape (N, n) or (n,), optional
            The desired joints (for ``joint_error_rad``); ``(n,)`` for all runs.

        Raises
        ------
        SimulationInputError
            For an empty sequence or systems of different kinds (naming the field).
        """
        if isinstance(systems, (PointServoSystem, LineServoSystem)) or not isinstance(
            systems, Sequence
        ):
            raise SimulationInputError(
                "systems: expected a sequence of servo systems (or a BatchedSystems), got "
                f"{type(systems).__name__}"
            )
        systems = list(systems)
        if not systems:
            raise SimulationInputError("systems: a batch needs at least one system")
        for index, system in enumerate(systems):
            if not isinstance(system, (PointServoSystem, LineServoSystem)):
                raise SimulationInputError(
                    f"systems[{index}]: expected a PointServoSystem or LineServoSystem, got "
                    f"{type(system).__name__}"
                )
        _same(systems, "kind", lambda s: type(s).__name__)
        _same(systems, "arm", lambda s: _arm_key(s.arm))
        _same(systems, "feature", lambda s: _feature_key(s.feature))
        _same(systems, "n_params", lambda s: s.feature.n_params)
        _same(systems, "sampling_period", lambda s: float(s.sampling_period))
        _same(systems, "substeps", lambda s: int(s.substeps))
        _same(systems, "policy", lambda s: _policy_key(s.policy))
        first = systems[0]
        arm = first.arm
        for index, system in enumerate(systems):
            if not _uses_arm_gravity(system.controller, system.arm):
                raise SimulationInputError(
                    f"systems[{index}].controller.gravity: the batched engine uses the arm's"
                    " own gravity model G(q); this controller has another"
                )
        for method in ("kinematics_batch", "gravity_batch", "forward_dynamics_batch"):
            if not hasattr(arm, method):
                raise SimulationInputError(
                    f"arm: the batched engine needs an arm with {method} "
                    f"(vslib.robots.PaperArm); got {type(arm).__name__}"
                )
        kind = "points" if isinstance(first, PointServoSystem) else "lines"
        count = len(systems)

        def stack(get):
            return np.array([np.asarray(get(s), dtype=float) for s in systems])

        laws = [s.controller.law for s in systems]
        gammas = np.array([law.Gamma for law in laws])
        extra = {}
        if kind == "points":
            extra["points"] = stack(lambda s: s.points)
        else:
            extra["line_point"] = stack(lambda s: s.line_point)
            extra["line_direction"] = stack(lambda s: s.line_direction)
            extra["min_chord_px"] = stack(lambda s: s.min_chord_px)
        if q_desired is not None:
            q_desired = np.array(q_desired, dtype=float)
            if q_desired.shape == (arm.n,):
                q_desired = np.tile(q_desired, (count, 1))
            q_desired = _per_run(q_desired, count, (arm.n,), "q_desired")
        return cls(
            kind=kind,
            arm=arm,
            feature=first.feature,
            policy=first.policy,
            sampling_period=float(first.sampling_period),
            substeps=int(first.substeps),
            duration=first.duration,
            sampled_duration=first.sampled_duration,
            theta=stack(lambda s: s.theta),
            theta_hat0=stack(lambda s: s.theta_hat0),
            q0=stack(lambda s: s.q0),
            qd0=stack(lambda s: s.qd0),
            M=stack(lambda s: s.camera.M),
            width=stack(lambda s: s.camera.width),
            height=stack(lambda s: s.camera.height),
            image_margin=stack(lambda s: s.image_margin),
            yd=stack(lambda s: s.controller.yd),
            K1=stack(lambda s: s.controller.K1),
            B=stack(lambda s: s.controller.B),
            K3=stack(lambda s: s.controller.K3),
            Gamma_inv=_inverse_gains(gammas),
            q_desired=q_desired,
            name=first.name,
            **extra,
        )

    # -- from one base system and per-run arrays ---------------------------------------
    @classmethod
    def from_base(
        cls,
        base,
        *,
        n_runs=None,
        theta_hat0=None,
        M=None,
        points=None,
        line_point=None,
        line_direction=None,
        q0=None,
        qd0=None,
        q_desired=None,
        yd=None,
        K1=None,
        B=None,
        K3=None,
        Gamma=None,
        image_margin=None,
        theta=None,
    ):
        """``N`` runs of ``base`` (a servo system) with per-run arrays; fast (no
        configuration is validated, every array is checked once, vectorized).

        Every array is optional and has a leading axis ``N`` (the number of runs, taken from
        the arrays given, or ``n_runs``); what is not given is the base's.

        Parameters
        ----------
        base : PointServoSystem or LineServoSystem
        n_runs : int, optional
            ``N`` when no per-run array is given (copies of the base).
        theta_hat0 : (N, n_params)
        M : (N, 3, 4)
            The true cameras ``K [I | 0] T_ec^-1`` (mount and intrinsics).
        points : (N, S, 3)
            The true points (point systems).
        line_point, line_direction : (N, 3)
            The true line (line systems); the direction is oriented per run by rule 1 of
            the sign rule of `vslib.lines` (``n(q0) . b_hat(q0, theta_hat0) > 0``), as
            `vslib.experiments.build_line_system` does.
        q0, qd0, q_desired : (N, n)
        yd : (N, S, 2) for points, (N, 3) or (N, 1, 3) for a line
            The goal image. Default: the projection of each run's true features by its
            true camera at ``q_desired`` when that is given (as the experiment builders
            compute it), else the base's goal (for a line, negated in the runs whose
            oriented direction points against the base's).
        K1, B, K3, Gamma : (N,), (N, size) or (N, size, size)
            Per-run gains: scalars (``g I``), diagonals or full matrices; ``B`` and ``K3``
            of one feature's size (repeated over the features) or, for ``K3``, full.
        image_margin : (N,)
        theta : (N, n_params), optional
            The true parameters. Default: computed from ``M`` and the features when
            either is given (Eq. (9), or Remark 2 for a line), else the base's.

        Raises
        ------
        ShapeError
            For an array of the wrong shape, non-finite values or non-positive gains,
            naming the argument.
        """
        template = cls.from_systems([base])
        given = {
            "theta_hat0": theta_hat0,
            "M": M,
            "points": points,
            "line_point": line_point,
            "line_direction": line_direction,
            "q0": q0,
            "qd0": qd0,
            "q_desired": q_desired,
            "yd": yd,
            "K1": K1,
            "B": B,
            "K3": K3,
            "Gamma": Gamma,
            "image_margin": image_margin,
            "theta": theta,
        }
        given = {k: v for k, v in given.items() if v is not None}
        lines = template.kind == "lines"
        for name in ("points",) if lines else ("line_point", "line_direction"):
            if name in given:
                raise ShapeError(f"{name}: not a field of a {template.kind} system")
        counts = {k: np.shape(v)[0] for k, v in given.items() if np.ndim(v) > 0}
        if n_runs is not None:
            counts["n_runs"] = int(n_runs)
        if not counts:
            raise ShapeError("from_base: give n_runs or at least one per-run array")
        count = next(iter(counts.values()))
        for key, value in counts.items():
            if value != count:
                raise ShapeError(
                    f"{key}: {value} runs, but {next(iter(counts))} has {count}: every "
                    "per-run array needs the same leading length N"
                )
        if count < 1:
            raise ShapeError("from_base: a batch needs at least one run")
        feature, arm = template.feature, template.arm
        n, m = arm.n, feature.n_params

        def pick(name, shape):
            if name in given:
                return _per_run(given[name], count, shape, name)
            return np.repeat(getattr(template, name), count, axis=0)

        out = {
            "theta_hat0": pick("theta_hat0", (m,)),
            "M": pick("M", (3, 4)),
            "q0": pick("q0", (n,)),
            "qd0": pick("qd0", (n,)),
            "image_margin": pick("image_margin", ()),
            "width": np.repeat(template.width, count),
            "height": np.repeat(template.height, count),
        }
        if lines:
            out["line_point"] = pick("line_point", (3,))
            out["line_direction"] = pick("line_direction", (3,))
            out["min_chord_px"] = np.repeat(template.min_chord_px, count)
        else:
            out["points"] = pick("points", (feature.n_points, 3))
        if "q_desired" in given:
            out["q_desired"] = _per_run(given["q_desired"], count, (n,), "q_desired")
        error_size = feature.error_size
        out["K1"] = (
            _batch_gain(given["K1"], count, n, "K1")
            if "K1" in given
            else np.repeat(template.K1, count, axis=0)
        )
        out["B"] = (
            _batch_gain(given["B"], count, error_size, "B")
            if "B" in given
            else np.repeat(template.B, count, axis=0)
        )
        if "K3" in given:
            value = np.asarray(given["K3"], dtype=float)
            total = feature.n_errors
            if total != error_size and (value.ndim == 1 or value.shape[1] == error_size):
                # one feature's gain, repeated block-diagonally (vslib.estimation.feature_gain)
                block = _batch_gain(value, count, error_size, "K3")
                eye = np.eye(total // error_size)
                out["K3"] = np.einsum("st,nij->nsitj", eye, block).reshape(count, total, total)
            else:
                out["K3"] = _batch_gain(value, count, total, "K3")
        else:
            out["K3"] = np.repeat(template.K3, count, axis=0)
        if "Gamma" in given:
            out["Gamma_inv"] = _inverse_gains(_batch_gain(given["Gamma"], count, m, "Gamma"))
        else:
            out["Gamma_inv"] = np.repeat(template.Gamma_inv, count, axis=0)
        geometry = {"M", "points", "line_point", "line_direction"} & set(given)
        if lines:
            out["line_direction"] = _oriented_directions(
                template,
                out,
                given.keys() & {"M", "line_point", "line_direction", "q0", "theta_hat0"},
            )
        if lines:  # the orientation may flip with the estimate and the start
            geometry |= {"q0", "theta_hat0"} & set(given)
        if not lines:
            pz = out["M"][:, 2, 3]
            bad = np.flatnonzero(np.sign(pz) != feature.fixed_sign)
            if bad.size:
                raise SingularEstimateError(
                    f"M: run {bad[0]}: sign(M34) = {np.sign(pz[bad[0]]):+.0f} differs from the "
                    f"feature's fixed sign {feature.fixed_sign:+.0f} (Eq. (9))"
                )
        if "theta" in given:
            out["theta"] = _per_run(given["theta"], count, (m,), "theta")
        elif geometry:
            out["theta"], fixed_values = _true_parameters(template, out)
            bad = np.flatnonzero(np.sign(fixed_values) != feature.fixed_sign)
            if lines and bad.size:  # as LineFeature.true_parameters refuses it
                raise SingularEstimateError(
                    f"line_direction: run {bad[0]}: the truth's fixed product {feature.fixed}"
                    f" has the sign {np.sign(fixed_values[bad[0]]):+.0f}, the estimate's"
                    f" {feature.fixed_sign:+.0f}: they must agree (the sign rule of vslib.lines)"
                )
        else:
            out["theta"] = np.repeat(template.theta, count, axis=0)
        out["yd"] = _goals(template, out, given, count)
        return replace(template, **out)


def _point_layout(feature):
    """Index of each ``Theta_s[r, c]`` entry in ``phi`` (S, 3, 13), the fixed one at
    ``n_params``: read from the public `PointFeature.theta_matrices` (entry ``i`` of
    ``theta = i + 2`` lands where ``phi[i]`` goes; the fixed sign, +-1, marks ``n_params``)."""
    m = feature.n_params
    probe = feature.theta_matrices(np.arange(m, dtype=float) + 2.0)
    index = np.rint(probe).astype(np.intp) - 2
    index[np.abs(probe) < 1.5] = m
    return index


def _line_layout(feature):
    """``(E_free (54, n_params), e_fixed (54,))`` with ``vec(Theta) = E_free theta +
    fixed_sign e_fixed``, from the public `LineFeature.E` and the product names."""
    names = feature.product_names()
    free = [names.index(name) for name in feature.parameter_names()]
    return np.ascontiguousarray(feature.E[:, free]), feature.E[:, names.index(feature.fixed)].copy()


def _true_parameters(template, out):
    """The true ``theta`` of each run from its camera and features (Eq. (9) for points,
    Remark 2 for a line), and the unscaled fixed product of each run (``pz``, or the line's
    fixed product) for the sign checks that ``true_parameters`` makes."""
    feature = template.feature
    M = out["M"]
    count = M.shape[0]
    if template.kind == "points":
        index = _point_layout(feature)  # (S, 3, 13)
        omega, chi = M[:, :, :3], M[:, :, 3]
        points = out["points"]
        theta_matrices = np.empty((count, feature.n_points, 3, 13))
        theta_matrices[..., :9] = (
            omega[:, None, :, :, None] * points[:, :, None, None, :]
        ).reshape(count, feature.n_points, 3, 9)
        theta_matrices[..., 9:12] = omega[:, None]
        theta_matrices[..., 12] = chi[:, None]
        phi = np.empty((count, feature.n_params + 1))
        for s in range(feature.n_points):
            phi[:, index[s].ravel()] = theta_matrices[:, s].reshape(count, 39)
        return phi[:, :-1] / np.abs(phi[:, -1:]), phi[:, -1]
    names = feature.product_names()
    free = [names.index(name) for name in feature.parameter_names()]
    fixed = names.index(feature.fixed)
    phi = np.array(
        [
            feature.products(M[i], out["line_point"][i], out["line_direction"][i])
            for i in range(count)
        ]
    )
    return phi[:, free] / np.abs(phi[:, fixed : fixed + 1]), phi[:, fixed]


def _measure_points(lifted, M, points):
    """True image points (N, S, 2) and depths (N, S) from ``h = [vec(R); xi; 1]``, Eq. (3)."""
    count = lifted.shape[0]
    rotation = lifted[:, :9].reshape(count, 3, 3)
    xi = lifted[:, 9:12]
    in_ee = points @ rotation.transpose(0, 2, 1) + xi[:, None, :]  # R x + xi
    homogeneous = in_ee @ M[:, :, :3].transpose(0, 2, 1) + M[:, None, :, 3]
    depth = homogeneous[..., 2]
    return homogeneous[..., :2] / depth[..., None], depth


def _measure_lines(arm, Q, M, line_point, line_direction):
    """True image-line normals (N, 1, 3) and depths of the line's point (N, 1), Eqs. (20),
    (28) (`vslib.systems.LineServoSystem.measure` per run)."""
    te, _ = kinematics_batch(arm, Q)
    rotation_t = te[:, :3, :3]  # R^T = Re
    omega, chi = M[:, :, :3], M[:, :, 3]
    offset = line_point - te[:, :3, 3]
    in_camera = (offset[:, None, :] @ rotation_t)[:, 0, :]  # R (xP - pe)
    through = (omega @ in_camera[:, :, None])[:, :, 0] + chi
    along = (omega @ (line_direction[:, None, :] @ rotation_t).transpose(0, 2, 1))[:, :, 0]
    b = cross_rows(through, along)
    normals = b / np.sqrt(np.einsum("ni,ni->n", b, b))[:, None]
    return normals[:, None, :], through[:, 2:3]


def _oriented_directions(template, out, changed):
    """Rule 1 of the sign rule per run: the direction for which ``n(q0) . b_hat(q0,
    theta_hat0) > 0`` (`vslib.experiments.build_line_system`)."""
    direction = out["line_direction"]
    norm = np.sqrt(np.einsum("ni,ni->n", direction, direction))
    if np.any(norm == 0):
        raise ShapeError(f"line_direction: run {int(np.argmin(norm))}: a zero direction")
    direction = direction / norm[:, None]
    if not changed:
        return direction
    E_free, e_fixed = _line_layout(template.feature)
    sign = template.feature.fixed_sign
    normals, _ = _measure_lines(template.arm, out["q0"], out["M"], out["line_point"], direction)
    lifted, _ = lift_line_pose_batch(template.arm, out["q0"])
    theta_matrix = (out["theta_hat0"] @ E_free.T + sign * e_fixed).reshape(-1, 3, 18)
    b_hat = (theta_matrix @ lifted[:, :, None])[:, :, 0]
    flip = np.einsum("ni,ni->n", normals[:, 0], b_hat) < 0
    direction[flip] *= -1.0
    return direction


def _goals(template, out, given, count):
    """Per-run goal images (points ``(N, S, 2)``) or desired normals (a line, ``(N, 1, 3)``)."""
    lines = template.kind == "lines"
    shape = (1, 3) if lines else (template.feature.n_points, 2)
    if "yd" in given:
        value = np.asarray(given["yd"], dtype=float)
        if lines and value.shape == (count, 3):
            value = value[:, None, :]
        value = _per_run(value, count, shape, "yd")
        if lines:
            value = value / np.linalg.norm(value, axis=2, keepdims=True)
        return value
    if "q_desired" in given:
        q = out["q_desired"]
        if lines:
            normals, depth = _measure_lines(
                template.arm, q, out["M"], out["line_point"], out["line_direction"]
            )
        else:
            lifted, _ = lift_pose_batch(template.arm, q)
            normals, depth = _measure_points(lifted, out["M"], out["points"])
        if np.any(depth <= 0):
            bad = int(np.flatnonzero(np.any(depth <= 0, axis=1))[0])
            raise ShapeError(f"q_desired: run {bad}: a feature is behind the camera at the goal")
        return normals
    goal = np.repeat(template.yd, count, axis=0)
    if lines:
        against = np.einsum("ni,i->n", out["line_direction"], template.line_direction[0]) < 0
        goal[against] *= -1.0
    return goal


# -- per-run frame sets -------------------------------------------------------------------
class _Frames:
    """The frame sets of the active runs: counts, the last stored joints and the sums
    ``S = sum_j W_j^T K3 W_j``, ``s = sum_j W_j^T K3 c_j`` (`vslib.estimation.FrameSet`).

    A frame added to a set that removes none updates the sums by one term, which is the
    same sum, in the same order, as `FrameSet` rebuilds them. With ``when_full =
    "replace_oldest"`` the stored ``W_j, c_j`` are kept and the sums rebuilt after a
    replacement, oldest first.
    """

    def __init__(self, policy, count, n, m, n_errors):
        self.key = _policy_key(policy)
        self.kind = self.key[0]
        self.k = policy.k
        self.replace = self.kind == "motion" and policy.when_full == "replace_oldest"
        self.S = np.zeros((count, m, m))
        self.s = np.zeros((count, m))
        self.n_records = np.zeros(count, dtype=np.intp)
        self.n_log = np.zeros(count, dtype=np.intp)
        self.last_q = np.full((count, n), np.nan)
        self.any = False
        if self.replace:
            self.W = np.zeros((count, self.k, n_errors, m))
            self.c = np.zeros((count, self.k, n_errors))
            self.head = np.zeros(count, dtype=np.intp)  # slot of the oldest record

    def keep(self, mask):
        for name in ("S", "s", "n_records", "n_log", "last_q"):
            setattr(self, name, getattr(self, name)[mask])
        if self.replace:
            self.W, self.c, self.head = self.W[mask], self.c[mask], self.head[mask]

    def due(self, t, q):
        """Which runs store a frame at time ``t`` (`TimeSpacedPolicy.update`,
        `MotionThresholdPolicy.update`)."""
        if self.kind == "time":
            spacing = self.key[2]
            return (self.n_log < self.k) & (t + 1e-12 >= self.n_log * spacing)
        threshold = self.key[2]
        accepting = (self.k > 0) & ((self.n_records < self.k) | self.replace)
        step = q - self.last_q
        distance = np.sqrt(np.einsum("ni,ni->n", step, step))
        margin = np.where(self.n_records == 0, -1.0, threshold - distance)
        return accepting & (margin <= 1e-12)

    def add(self, rows, q, W, c, K3):
        """Store frame ``(W, c)`` for the runs ``rows`` (an index array)."""
        self.any = True
        weighted = W.transpose(0, 2, 1) @ K3  # W^T K3, (r, m, e)
        if self.replace:
            full = self.n_records[rows] >= self.k
            slot = np.where(full, self.head[rows], self.n_records[rows])
            self.W[rows, slot] = W
            self.c[rows, slot] = c
            self.head[rows] = np.where(full, (self.head[rows] + 1) % self.k, self.head[rows])
            if np.any(full):
                self._rebuild(rows[full], K3[full])
            grow = rows[~full]
            if grow.size:
                part = weighted[~full]
                self.S[grow] += part @ W[~full]
                self.s[grow] += (part @ c[~full][:, :, None])[:, :, 0]
        else:
            every = rows.size == self.S.shape[0]  # every run (the time policy): no gather
            where = slice(None) if every else rows
            self.S[where] += weighted @ W
            self.s[where] += (weighted @ c[:, :, None])[:, :, 0]
        self.n_records[rows] = np.minimum(self.n_records[rows] + 1, self.k)
        self.n_log[rows] += 1
        self.last_q[rows] = q

    def _rebuild(self, rows, K3):
        count = rows.size
        m = self.S.shape[1]
        S = np.zeros((count, m, m))
        s = np.zeros((count, m))
        for j in range(self.k):
            slot = (self.head[rows] + j) % self.k
            W = self.W[rows, slot]
            weighted = W.transpose(0, 2, 1) @ K3
            S += weighted @ W
            s += (weighted @ self.c[rows, slot][:, :, None])[:, :, 0]
        self.S[rows] = S
        self.s[rows] = s

    def history_term(self, theta_hat):
        """``S theta_hat + s`` of Eq. (46) per run."""
        if not self.any:
            return self.s.copy()
        return (self.S @ theta_hat[:, :, None])[:, :, 0] + self.s


# -- the feature models, batched over runs ------------------------------------------------
class _PointModel:
    """Points (Sec. III, III.E): measurement, clearance, errors and the terms of the
    controller (38)/(61) and of the estimator (43), per run."""

    def __init__(self, batch):
        self.feature = feature = batch.feature
        self.arm = batch.arm
        self.S = feature.n_points
        self.m = feature.n_params
        self.index = _point_layout(feature)  # (S, 3, 13)
        self.index_rows = self.index.reshape(3 * self.S, 13)
        self.index_points = self.index.reshape(self.S, 39)
        self.fixed_sign = feature.fixed_sign

    def lift(self, Q):
        return lift_pose_batch(self.arm, Q)

    def measure(self, Q, lifted, run):
        return _measure_points(lifted, run["M"], run["points"])

    def clearance(self, image, run):
        u, v = image[..., 0], image[..., 1]
        return (
            np.minimum(
                np.minimum(u.min(axis=1), run["width"] - u.max(axis=1)),
                np.minimum(v.min(axis=1), run["height"] - v.max(axis=1)),
            )
            - run["image_margin"]
        )

    def error_px(self, image, run):
        dy = image - run["yd"]
        return np.sqrt(np.einsum("nsi,nsi->ns", dy, dy)).max(axis=1)

    def _scatter(self, per_point):
        """``(N, ..., S, 39)`` Theta-layout entries summed into ``phi``: ``(N, ..., m)``
        and the fixed entry."""
        lead = per_point.shape[:-2]
        out = np.zeros(lead + (self.m + 1,))
        out[..., self.index_points[0]] = per_point[..., 0, :]
        for s in range(1, self.S):
            out[..., self.index_points[s]] += per_point[..., s, :]
        return out[..., :-1], out[..., -1]

    def control(self, lifted, d_lifted, qd, image, theta_hat, run, regressor=True):
        """Visual torque (38)/(61), ``Yp^T qd`` (46) (None without ``regressor``: a law
        that does not adapt needs none) and the estimated depths, per run."""
        count = lifted.shape[0]
        phi = np.empty((count, self.m + 1))
        phi[:, :-1] = theta_hat
        phi[:, -1] = self.fixed_sign
        theta_rows = phi[:, self.index_rows]  # (N, 3 S, 13)
        dy = image - run["yd"]
        b_dy = np.einsum("nij,nsj->nsi", run["B"], dy)  # B dy_s, (N, S, 2)
        weights = np.empty((count, self.S, 3))
        weights[..., :2] = -b_dy
        weights[..., 2] = -np.einsum("nsi,nsi->ns", 0.5 * dy - image, b_dy)
        weights = weights.reshape(count, 1, 3 * self.S)  # minus w_s, stacked
        visual = ((weights @ theta_rows) @ d_lifted)[:, 0, :]
        regressor_qd = None
        if regressor:
            rate = (d_lifted @ qd[:, :, None])[:, :, 0]  # dh/dq qd, (N, 13)
            per_point = (weights[:, 0, :, None] * rate[:, None, :]).reshape(count, self.S, 39)
            regressor_qd = self._scatter(per_point)[0]
        depth_hat = np.einsum("nsc,nc->ns", theta_rows[:, 2::3], lifted)
        return visual, regressor_qd, depth_hat

    def estimation(self, lifted, image):
        """``(Wp, c)`` of each frame, ``ep = Wp theta_hat + c`` (Eq. (43))."""
        count = lifted.shape[0]
        S = self.S
        per_point = np.zeros((count, 2 * S, S, 3, 13))
        for s in range(S):
            per_point[:, 2 * s, s, 0] = -lifted
            per_point[:, 2 * s + 1, s, 1] = -lifted
            per_point[:, 2 * s : 2 * s + 2, s, 2] = image[:, s, :, None] * lifted[:, None, :]
        W, w_fixed = self._scatter(per_point.reshape(count, 2 * S, S, 39))
        return W, w_fixed * self.fixed_sign


class _LineModel:
    """One line (Sec. IV): measurement, chord, errors in pixels and the terms of the
    controller (62) and the estimator (65), per run."""

    def __init__(self, batch):
        self.feature = feature = batch.feature
        self.arm = batch.arm
        self.m = feature.n_params
        self.E_free, self.e_fixed = _line_layout(feature)
        self.fixed_sign = feature.fixed_sign
        # the desired chord's end points (homogeneous), per run (line_errors' max_px)
        ends = np.zeros((len(batch), 2, 3))
        for i in range(len(batch)):
            segment = image_line_segment(batch.yd[i, 0], batch.width[i], batch.height[i])
            if segment is None:
                raise SimulationInputError(f"yd: run {i}: the desired image line misses the image")
            ends[i, :, :2] = segment
            ends[i, :, 2] = 1.0
        self.ends = ends

    def lift(self, Q):
        return lift_line_pose_batch(self.arm, Q)

    def measure(self, Q, lifted, run):
        return _measure_lines(self.arm, Q, run["M"], run["line_point"], run["line_direction"])

    def clearance(self, normals, run):
        """Chord (px) inside the image less ``min_chord_px``: `vslib.imagelines.chord_length`
        (`vslib.imagelines.image_line_segment`) per run."""
        n1, n2, n3 = normals[:, 0, 0], normals[:, 0, 1], normals[:, 0, 2]
        margin = run["image_margin"]
        size = np.hypot(n1, n2)
        with np.errstate(all="ignore"):
            start = -n3[:, None] * np.stack([n1, n2], axis=1) / (size**2)[:, None]
            direction = np.stack([-n2, n1], axis=1) / size[:, None]
            low = np.full(n1.shape, -np.inf)
            high = np.full(n1.shape, np.inf)
            missing = size == 0.0
            for axis, extent in ((0, run["width"]), (1, run["height"])):
                lo, hi = margin, extent - margin
                along = direction[:, axis]
                flat = np.abs(along) < 1e-15
                outside = ~((lo <= start[:, axis]) & (start[:, axis] <= hi))
                missing |= flat & outside
                t1 = (lo - start[:, axis]) / along
                t2 = (hi - start[:, axis]) / along
                low = np.where(flat, low, np.maximum(low, np.minimum(t1, t2)))
                high = np.where(flat, high, np.minimum(high, np.maximum(t1, t2)))
            missing |= ~(high > low)
            chord = np.hypot(*((high - low)[:, None] * direction).T)
        return np.where(missing, 0.0, chord) - run["min_chord_px"]

    def error_px(self, normals, run):
        """Largest distance (px) of the desired chord's end points from the line."""
        n = normals[:, 0]
        distance = np.abs(np.einsum("ni,nei->ne", n, run["ends"]))
        return distance.max(axis=1) / np.hypot(n[:, 0], n[:, 1])

    def _theta_matrix(self, theta_hat):
        return (theta_hat @ self.E_free.T + self.fixed_sign * self.e_fixed).reshape(-1, 3, 18)

    def control(self, lifted, d_lifted, qd, normals, theta_hat, run, regressor=True):
        """Visual torque (62), ``Yl^T qd`` (66) (None without ``regressor``) and
        ``|b_hat|``, per run."""
        count = lifted.shape[0]
        theta_matrix = self._theta_matrix(theta_hat)
        dn = normals - run["yd"]  # (N, 1, 3)
        b_dn = (run["B"] @ dn[:, 0, :, None])[:, None, :, 0]
        along = np.einsum("nsi,nsi->ns", normals, b_dn)
        quadratic = np.einsum("nsi,nsi->ns", dn, b_dn)
        weights = b_dn - normals * (along - 0.5 * quadratic)[..., None]  # (N, 1, 3)
        visual = -((weights @ theta_matrix) @ d_lifted)[:, 0, :]
        regressor_qd = None
        if regressor:
            rate = (d_lifted @ qd[:, :, None])[:, :, 0]  # (N, 18)
            per_theta = weights[:, 0, :, None] * rate[:, None, :]  # (N, 3, 18)
            regressor_qd = -(per_theta.reshape(count, 54) @ self.E_free)
        homogeneous = (theta_matrix @ lifted[:, :, None])[:, :, 0]
        depth_hat = np.sqrt(np.sum(homogeneous**2, axis=1))[:, None]
        return visual, regressor_qd, depth_hat

    def estimation(self, lifted, normals):
        """``(Wl, c)`` of each frame, ``el = Wl theta_hat + c`` (Eq. (65))."""
        n = normals[:, 0]
        projector = np.eye(3) - n[:, :, None] * n[:, None, :]
        per_theta = (projector[:, :, :, None] * lifted[:, None, None, :]).reshape(-1, 3, 54)
        return per_theta @ self.E_free, (per_theta @ self.e_fixed) * self.fixed_sign


# -- the result ---------------------------------------------------------------------------
@dataclass
class BatchResult:
    """What `simulate_batch` returns for ``N`` runs (columns defined in the module
    docstring). `columns` gives the scalar columns as a dict of arrays, `to_records` one
    dict per run."""

    status: np.ndarray
    message: np.ndarray
    stop_time_s: np.ndarray
    time_to_1px_s: np.ndarray
    final_error_px: np.ndarray
    joint_error_rad: np.ndarray | None
    theta_hat_end: np.ndarray
    q_end: np.ndarray
    t_trace: np.ndarray
    error_trace: np.ndarray
    wall_time_s: float
    controller: str
    info: dict = field(default_factory=dict)

    SCALARS = ("status", "stop_time_s", "time_to_1px_s", "final_error_px", "joint_error_rad")

    def __len__(self):
        return int(self.status.shape[0])

    def columns(self):
        """The scalar columns (``run``, ``controller``, `SCALARS` less ``joint_error_rad``
        when the desired joints are unknown, ``message``) as a dict of ``(N,)`` arrays."""
        count = len(self)
        out = {"run": np.arange(count), "controller": np.full(count, self.controller)}
        for name in self.SCALARS:
            value = getattr(self, name)
            if value is not None:
                out[name] = value
        out["message"] = self.message
        return out

    def to_records(self):
        """One dict per run of the scalar columns (plain Python values)."""
        columns = self.columns()
        return [
            {name: values[i].item() for name, values in columns.items()} for i in range(len(self))
        ]


# -- the engine ---------------------------------------------------------------------------
def _as_batch(systems):
    if isinstance(systems, BatchedSystems):
        return systems
    return BatchedSystems.from_systems(systems)


def _finite_rows(*arrays):
    """Which rows (runs) of all ``arrays`` are finite."""
    finite = None
    for array in arrays:
        if math.isfinite(array.sum()):  # then every entry is finite: no row to look at
            continue
        flat = array.reshape(array.shape[0], -1)
        rows = np.isfinite(flat.sum(axis=1))  # a non-finite entry makes its row's sum so
        if not rows.all():  # and so may an overflowing sum of finite entries: look closer
            rows[~rows] = np.all(np.isfinite(flat[~rows]), axis=1)
        finite = rows if finite is None else finite & rows
    if finite is None:
        return np.ones(arrays[0].shape[0], dtype=bool)
    return finite


def simulate_batch(systems, duration=None, controller="adaptive", trace_dt=0.1, tolerance_px=1.0):
    """Run ``N`` sampled (zero-order-hold) closed loops in lock step (module docstring).

    Parameters
    ----------
    systems : sequence of PointServoSystem or LineServoSystem, or BatchedSystems
        Runs of one kind (`BatchedSystems.from_systems`). The sampled mode of the
        notebooks uses the rescaled gains: ``build_point_system(cfg).with_gains(
        cfg.sampled.gain_scale)``.
    duration : float, optional
        Simulated time (s); default ``sampled_duration or duration`` of the first system
        (`vslib.simulate.resolve_duration` in mode ``"sampled"``).
    controller : {"adaptive", "frozen", "calibrated"}
        See `CONTROLLERS`.
    trace_dt : float or None
        Spacing (s) of the coarse grid of ``error_trace``; None: every sampling instant.
    tolerance_px : float
        The threshold of ``time_to_1px_s``.

    Returns
    -------
    BatchResult

    Raises
    ------
    SimulationInputError
        For an unknown controller, a bad duration, ``trace_dt`` or ``tolerance_px``,
        systems of different kinds, or more than `vslib.simulate.MAX_SAMPLES` instants.

    Notes
    -----
    Unlike `vslib.simulate.simulate`, a run that cannot start (a feature behind the
    camera or outside the image at ``q0``, a non-positive estimated depth) is not refused:
    it stops at ``t = 0`` with the status `vslib.simulate.run_sampled` gives it.
    """
    start_wall = time.perf_counter()
    if controller not in CONTROLLERS:
        raise SimulationInputError(
            f"controller: must be one of {', '.join(CONTROLLERS)}; got {controller!r}"
        )
    batch = _as_batch(systems)
    duration = resolve_duration(batch, "sampled", duration)
    period = batch.sampling_period
    steps = sampled_steps(duration, period)
    if steps + 1 > MAX_SAMPLES:
        raise SimulationInputError(
            f"duration: the runs would take {steps + 1:.3g} samples, more than MAX_SAMPLES"
            f" = {MAX_SAMPLES:,}"
        )
    if trace_dt is not None:
        try:
            trace_dt = float(trace_dt)
        except (TypeError, ValueError):
            raise SimulationInputError("trace_dt: expected a number of seconds or None") from None
        if not (math.isfinite(trace_dt) and trace_dt > 0):
            raise SimulationInputError(f"trace_dt: must be positive and finite, got {trace_dt}")
    try:
        tolerance_px = float(tolerance_px)
    except (TypeError, ValueError):
        raise SimulationInputError("tolerance_px: expected a number of pixels") from None
    if not (math.isfinite(tolerance_px) and tolerance_px > 0):
        raise SimulationInputError(f"tolerance_px: must be positive and finite, got {tolerance_px}")
    count = len(batch)
    # A smaller batch is padded with copies of its first run: numpy and BLAS take other
    # code paths for a few rows, which changed a run's numbers in the last bits (below
    # about 40 rows); from MIN_BATCH rows on, a run's numbers do not depend on the batch.
    padded = batch
    if 0 < count < MIN_BATCH:
        padded = batch.take(np.r_[np.arange(count), np.zeros(MIN_BATCH - count, np.intp)])
    with threadpool_limits(limits=1, user_api="blas"), np.errstate(all="ignore"):
        outputs = tuple(part[:count] for part in _run(padded, controller, period, steps))
    return _result(batch, controller, outputs, period, steps, trace_dt, tolerance_px, start_wall)


def _run(batch, controller, period, steps):
    """The lock-step loop; returns per-run arrays of the whole batch."""
    count = len(batch)
    model = _PointModel(batch) if batch.kind == "points" else _LineModel(batch)
    arm = batch.arm
    n, m = arm.n, model.m
    adaptive = controller == "adaptive"
    theta_hat0 = batch.theta if controller == "calibrated" else batch.theta_hat0
    run = {
        name: np.array(getattr(batch, name), dtype=float)
        for name in ("M", "width", "height", "image_margin", "yd", "K1", "B", "K3", "Gamma_inv")
    }
    if batch.kind == "points":
        run["points"] = np.array(batch.points, dtype=float)
    else:
        run["line_point"] = np.array(batch.line_point, dtype=float)
        run["line_direction"] = np.array(batch.line_direction, dtype=float)
        run["min_chord_px"] = np.array(batch.min_chord_px, dtype=float)
        run["ends"] = model.ends
    gamma_diagonal = run["Gamma_inv"].ndim == 2
    frames = _Frames(batch.policy, count if adaptive else 0, n, m, batch.feature.n_errors)
    rows = np.arange(count)  # original index of each active run
    q = np.array(batch.q0, dtype=float)
    qd = np.array(batch.qd0, dtype=float)
    theta_hat = np.array(theta_hat0, dtype=float)
    q_prev, theta_prev = q.copy(), theta_hat.copy()
    errors = np.full((count, steps + 1), np.nan)
    status = np.full(count, "completed", dtype=object)
    message = np.full(count, f"reached t = {steps * period:g} s", dtype=object)
    last_k = np.full(count, -1, dtype=np.intp)
    q_end = np.array(batch.q0, dtype=float)
    theta_end = np.array(theta_hat0, dtype=float)
    h = period / batch.substeps

    def stop(mask, logged, k, why, text):
        """Freeze the runs ``mask`` (of the active ones) with status ``why``."""
        idx = rows[mask]
        status[idx] = why
        message[idx] = text
        use_now = mask & logged
        use_prev = mask & ~logged
        q_end[rows[use_now]] = q[use_now]
        theta_end[rows[use_now]] = theta_hat[use_now]
        last_k[rows[use_now]] = k
        q_end[rows[use_prev]] = q_prev[use_prev]
        theta_end[rows[use_prev]] = theta_prev[use_prev]
        last_k[rows[use_prev]] = k - 1

    for k in range(steps + 1):
        if rows.size == 0:
            break
        t = k * period
        stopped = np.zeros(rows.size, dtype=bool)
        state_ok = _finite_rows(q, qd, theta_hat)
        if not state_ok.all():
            stop(~state_ok, state_ok, k, "non_finite", f"non-finite state at t = {t:.4g} s")
            stopped |= ~state_ok
        lifted, d_lifted = model.lift(q)
        measurement, depth = model.measure(q, lifted, run)
        visual, regressor_qd, depth_hat = model.control(
            lifted, d_lifted, qd, measurement, theta_hat, run, regressor=adaptive
        )
        tau = arm.gravity_batch(q) - np.einsum("nij,nj->ni", run["K1"], qd) + visual
        # what simulate() logs of this sample (assemble_result drops it when not finite)
        logged = ~stopped & _finite_rows(measurement, depth, depth_hat, tau)
        err = model.error_px(measurement, run)
        errors[rows[logged], k] = err[logged]
        behind = ~stopped & np.any(depth <= 0, axis=1)
        if behind.any():
            stop(
                behind,
                logged,
                k,
                "behind_camera",
                f"a feature is behind the camera at t = {t:.4g} s",
            )
            stopped |= behind
        left = ~stopped & (model.clearance(measurement, run) < 0)
        if left.any():
            stop(left, logged, k, "left_image", f"a feature left the image at t = {t:.4g} s")
            stopped |= left
        if k == steps:
            done = ~stopped
            stop(done & logged, logged, k, "completed", f"reached t = {steps * period:g} s")
            dropped = done & ~logged
            stop(
                dropped,
                logged,
                k,
                "non_finite",
                f"a logged quantity is not finite at t = {t:.4g} s",
            )
            break
        going = ~stopped
        if adaptive:
            due = going & frames.due(t, q)
            if due.any():
                picked = np.flatnonzero(due)
                W, c = model.estimation(lifted[picked], measurement[picked])
                frames.add(picked, q[picked], W, c, run["K3"][picked])
            history = frames.history_term(theta_hat) + regressor_qd
            if gamma_diagonal:
                theta_hat_dot = -(run["Gamma_inv"] * history)
            else:
                theta_hat_dot = -(run["Gamma_inv"] @ history[:, :, None])[:, :, 0]
        else:
            theta_hat_dot = np.zeros_like(theta_hat)
        nonpositive = going & np.any(depth_hat <= 0, axis=1)
        if nonpositive.any():
            stop(
                nonpositive,
                logged,
                k,
                "estimated_depth_nonpositive",
                f"an estimated depth is not positive at t = {t:.4g} s",
            )
            stopped |= nonpositive
        bad = ~stopped & ~_finite_rows(tau, theta_hat_dot)
        if bad.any():
            stop(
                bad,
                logged,
                k,
                "non_finite",
                f"the control law gave a non-finite torque or estimator rate at t = {t:.4g} s",
            )
            stopped |= bad
        if stopped.any():
            keep = ~stopped
            rows = rows[keep]
            q, qd, theta_hat = q[keep], qd[keep], theta_hat[keep]
            tau, theta_hat_dot = tau[keep], theta_hat_dot[keep]
            for name in run:
                run[name] = run[name][keep]
            if adaptive:
                frames.keep(keep)
            if rows.size == 0:
                break
        q_prev, theta_prev = q, theta_hat
        q, qd = _rk4_hold(arm, q, qd, tau, h, batch.substeps)
        theta_hat = theta_hat + period * theta_hat_dot
    return status, message, last_k, q_end, theta_end, errors


def _rk4_hold(arm, q, qd, tau, h, substeps):
    """`vslib.simulate.rk4_hold` per run: ``H qdd + C qd + G = tau`` (Eq. (36)) with ``tau``
    held, ``substeps`` classical Runge-Kutta steps of ``h``."""
    constants = getattr(arm, "dynamics_constants", None)
    kernel = compiled("rk4_hold") if constants is not None else None
    if kernel is not None:  # numba (the `fast` extra): the same steps, run by run
        q_end, qd_end = np.empty_like(q), np.empty_like(qd)
        kernel(*(np.ascontiguousarray(a) for a in (q, qd, tau)), h * substeps, substeps,
               constants, q_end, qd_end)  # fmt: skip
        return q_end, qd_end
    fused = getattr(arm, "rk4_hold_batch", None)
    if fused is not None:  # the paper's arm: its closed form on contiguous rows
        return fused(q, qd, tau, h * substeps, substeps)
    n = q.shape[1]
    state = np.concatenate([q, qd], axis=1)

    def f(x):
        out = np.empty_like(x)
        out[:, :n] = x[:, n:]
        out[:, n:] = arm.forward_dynamics_batch(x[:, :n], x[:, n:], tau)
        return out

    for _ in range(substeps):
        k1 = f(state)
        k2 = f(state + 0.5 * h * k1)
        k3 = f(state + 0.5 * h * k2)
        k4 = f(state + h * k3)
        state = state + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return state[:, :n], state[:, n:]


def _result(batch, controller, outputs, period, steps, trace_dt, tolerance_px, start_wall):
    status, message, last_k, q_end, theta_end, errors = outputs
    count = len(batch)
    index = np.arange(count)
    has_sample = last_k >= 0
    final = np.full(count, np.nan)
    final[has_sample] = errors[index[has_sample], last_k[has_sample]]
    # time_below: the first logged time after which the error stays below the tolerance
    above = errors >= tolerance_px  # NaN (not logged) is never above
    last_above = np.where(above.any(axis=1), steps - np.argmax(above[:, ::-1], axis=1), -1)
    to_1px = np.where(last_above < 0, 0.0, (last_above + 1) * period)
    to_1px = np.where((last_above >= 0) & (last_above >= last_k), np.nan, to_1px)
    to_1px = np.where(has_sample, to_1px, np.nan)
    # time_below gives t[last_above + 1] = (last_above + 1) * period, as k * period
    stop_time = np.where(has_sample, last_k * period, 0.0)
    if trace_dt is None:
        grid = np.arange(steps + 1) * period
        picks = np.arange(steps + 1)
    else:
        grid = np.arange(0.0, steps * period + 1e-9, trace_dt)
        picks = np.minimum(np.floor(grid / period + 1e-9).astype(np.intp), steps)
    joint_error = None
    if batch.q_desired is not None:
        joint_error = np.linalg.norm(q_end - batch.q_desired, axis=1)
    return BatchResult(
        status=status.astype(str),
        message=message.astype(str),
        stop_time_s=stop_time,
        time_to_1px_s=to_1px,
        final_error_px=final,
        joint_error_rad=joint_error,
        theta_hat_end=theta_end,
        q_end=q_end,
        t_trace=grid,
        error_trace=errors[:, picks],
        wall_time_s=time.perf_counter() - start_wall,
        controller=controller,
        info={
            "experiment": batch.name,
            "kind": batch.kind,
            "n_runs": count,
            "duration_s": steps * period,
            "sampling_period": period,
            "tolerance_px": tolerance_px,
        },
    )
