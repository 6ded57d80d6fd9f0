"""Checks of the paper's claims on simulation arrays: Lyapunov decrease (Eq. (54)),
the rank conditions (Prop. 1, Property 3, Prop. 3), convergence, and the stability of
the damping loop under a zero-order hold (python-control).

Checks read arrays (a `SimulationResult`) and return numbers; they never plot. The
statistics of many runs (`wilson_interval`) are here too.
"""

from __future__ import annotations

import copy
import math
import statistics
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from .errors import GainError, ShapeError, SimulationInputError, positive_number
from .imagelines import line_errors
from .linalg import RANK_RTOL, numerical_rank, singular_values
from .lines import DEFAULT_FIXED, LineFeature, lift_line_pose, lift_line_pose_batch
from .lyapunov import FrameTerms
from .points import lift_pose_batch
from .robots import inverse_pose_derivatives_batch
from .simulate import STOP_STATUSES, simulate
from .systems import LineServoSystem, ServoSystem

__all__ = [
    "CONVERGED_WINDOW_S",
    "final_window_max",
    "final_window_median",
    "CONFIDENCE",
    "wilson_interval",
    "RANK_RTOL",
    "numerical_rank",
    "singular_values",
    "identifiability_rank",
    "random_frames",
    "held_out_poses",
    "reprojection_errors",
    "reprojection_errors_batch",
    "IdentifiableSubspace",
    "identifiable_subspace",
    "ranks_along",
    "lyapunov_checks",
    "time_below",
    "ErrorRise",
    "error_rise",
    "rise_relative_to_decrease",
    "summarize",
    "damping_loop_poles",
    "max_stable_gain_scale",
    "visual_stiffness",
    "stacked_line_regressor",
    "line_rank_audit",
    "line_ranks_along",
    "summarize_line",
    "HoldStability",
    "hold_stability",
]

#: Seconds at the end of a run over which the error must stay below the tolerance for
#: ``status = "converged"`` (our choice; a run shorter than this is judged over all of it).
CONVERGED_WINDOW_S = 0.5


#: Confidence level of the intervals of the success rates (our choice).
CONFIDENCE = 0.95


def wilson_interval(hits, count, confidence=CONFIDENCE):
    r"""Wilson score interval of a success rate ``hits / count``, elementwise.

    With ``z`` the standard normal quantile of ``(1 + confidence) / 2`` and
    ``p = hits / count``, the interval is

    .. math::

        \frac{p + z^2 / (2 n) \pm z \sqrt{p (1 - p) / n + z^2 / (4 n^2)}}{1 + z^2 / n},

    which stays inside [0, 1] and keeps a width at ``p = 0`` or 1, where the normal
    approximation's collapses (Wilson, 1927). A sweep's bins hold tens of runs
    (`vslib.sweeps.success_by_size`): two rates whose intervals overlap may differ by
    chance.

    Parameters
    ----------
    hits, count : array_like
        Successes and runs (``count`` 0 gives NaN).
    confidence : float, optional
        In (0, 1).

    Returns
    -------
    low, high : ndarray

    Examples
    --------
    >>> low, high = wilson_interval(5, 10)
    >>> print(f"{float(low):.4f} {float(high):.4f}")
    0.2366 0.7634
    """
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), not {confidence}")
    hits, count = np.broadcast_arrays(np.asarray(hits, float), np.asarray(count, float))
    if np.any((hits < 0) | (hits > count)):
        raise ValueError("hits must lie between 0 and count")
    z = statistics.NormalDist().inv_cdf(0.5 + 0.5 * confidence)
    n = np.where(count > 0, count, np.nan)
    p = hits / n
    denominator = 1.0 + z**2 / n
    centre = (p + z**2 / (2.0 * n)) / denominator
    half = z * np.sqrt(p * (1.0 - p) / n + z**2 / (4.0 * n**2)) / denominator
    low = np.where(hits == 0, 0.0, np.clip(centre - half, 0.0, 1.0))
    high = np.where(hits == count, 1.0, np.clip(centre + half, 0.0, 1.0))
    return np.where(np.isnan(n), np.nan, low), np.where(np.isnan(n), np.nan, high)


def identifiability_rank(feature, frame_q, frame_y, rtol=RANK_RTOL):
    """Rank of the estimation regressors ``Wp`` stacked over frames (Prop. 3).

    Prop. 3 promises the full ``n_params`` (38 for one point) from "a sufficient number"
    of frames (the paper's experiment uses 19); on the paper's 3-DOF arm at most 32 of the
    38 are identifiable (``docs/equations.md#errata``). Returns ``(rank, singular_values)``.
    """
    if len(frame_q) == 0:
        return 0, np.zeros(0)
    stacked = np.vstack(
        [feature.estimation_regressor(q, y) for q, y in zip(frame_q, frame_y, strict=True)]
    )
    return numerical_rank(stacked, rtol), singular_values(stacked)


def random_frames(system, n_frames, rng, spread=0.3):
    """``n_frames`` random joint configurations around ``q0`` that keep every point in view.

    Returns ``(frame_q, frame_y)``. Used for the generic identifiability rank: frames far
    apart, as opposed to the frames a servo trajectory provides.

    The candidates ``q0 + U(-spread, spread)`` are drawn one configuration after the
    other from ``rng``, the first ``n_frames`` in view are kept, and ``rng`` is left just
    after the last one kept, as a loop over single draws would leave it; the candidates
    are tested in blocks (``system.measure_batch``, ``system.image_clearance_batch``).
    """
    n_frames, n = int(n_frames), system.arm.n
    limit = 1000 * n_frames
    frame_q, tries = [], 0
    while len(frame_q) < n_frames:
        if tries >= limit:
            raise RuntimeError("could not find configurations that keep the points in view")
        size = min(max(64, 4 * (n_frames - len(frame_q))), limit - tries)
        candidates = system.q0 + copy.deepcopy(rng).uniform(-spread, spread, size=(size, n))
        images, depths = system.measure_batch(candidates)
        in_view = np.all(depths > 0, axis=1) & (system.image_clearance_batch(images) >= 0)
        kept = np.flatnonzero(in_view)[: n_frames - len(frame_q)]
        used = size if len(frame_q) + kept.size < n_frames else int(kept[-1]) + 1
        rng.uniform(-spread, spread, size=(used, n))  # advance rng past the candidates used
        frame_q.extend(candidates[kept])
        tries += used
    frame_q = np.array(frame_q).reshape(-1, n)
    # the images of the kept configurations as one at a time gives them (same bits)
    frame_y = np.array([system.measure(q)[0] for q in frame_q])
    return frame_q, frame_y


def held_out_poses(system, count=200, seed=0, spread=0.3):
    """Joint configurations for judging an estimated camera model away from its data.

    ``count`` configurations ``q0 + U(-spread, spread)`` per joint (our choice: the
    neighbourhood the servo works in, as `random_frames`), each keeping every true feature
    in front of the camera and in the image, drawn from their own generator (``seed``) so
    that they are independent of the frames a run stores. Returns ``(count, n)``.

    Examples
    --------
    >>> from vslib.config import load_config
    >>> from vslib.experiments import build_point_system
    >>> system = build_point_system(load_config("data/experiments/one_point.yaml"))
    >>> held_out_poses(system, count=5).shape
    (5, 3)
    """
    frame_q, _ = random_frames(system, count, np.random.default_rng(seed), spread)
    return frame_q


def reprojection_errors(system, theta_hat, poses):
    """Pixel error of the camera model ``theta_hat`` at each of ``poses`` (``(P, n)``).

    For points: the largest distance (px) over the points between the image predicted by
    ``theta_hat`` (Eqs. (3)-(9): ``Theta_s h(q)`` normalized by its depth) and the true
    image. For a line: the largest distance (px) of the two end points of the true image
    line's chord across the image from the line predicted by ``theta_hat`` (Eq. (28)),
    as `vslib.imagelines.line_errors` measures the servo error. A pose at which the model
    puts a point behind its camera, or predicts no line, gets ``inf``: summarize the result
    with medians or quantiles (`numpy.median` of an array with a few ``inf`` is finite).
    One row of `reprojection_errors_batch`.

    Returns
    -------
    ndarray, shape (P,)
    """
    return reprojection_errors_batch(system, np.atleast_2d(theta_hat), poses)[0]


def reprojection_errors_batch(system, theta_hat, poses, theta=None):
    """`reprojection_errors` of many camera models at once: ``(N, P)`` px.

    Row ``i`` is the error of ``theta_hat[i]`` at each of ``poses`` against the truth
    ``theta[i]`` (default ``system.theta`` for every row): the true image is the one the
    true parameters give (``Theta(theta) h(q)``, Eqs. (7)-(9); for a line the chord of
    ``Theta(theta) h(q)``, Eq. (20)), which is what ``system.measure`` gives, so each row
    equals `reprojection_errors` of a system with that truth to round-off. The same rules:
    ``inf`` where the model puts a point behind its camera, predicts no line, or the true
    line misses the image. For sweeps (`vslib.sweeps`), where every run has its own truth
    and estimate.

    Parameters
    ----------
    system : PointServoSystem or LineServoSystem
        Gives the feature model, the arm and the image size.
    theta_hat : array_like, shape (N, n_params)
    poses : array_like, shape (P, n)
    theta : array_like, shape (N, n_params), optional

    Returns
    -------
    ndarray, shape (N, P)
    """
    feature = system.feature
    theta_hat = np.atleast_2d(np.asarray(theta_hat, dtype=float))
    truth = system.theta if theta is None else np.asarray(theta, dtype=float)
    truth = np.broadcast_to(truth, theta_hat.shape)
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    if theta_hat.shape[1] != feature.n_params:
        raise ShapeError(
            f"theta_hat: expected shape (N, {feature.n_params}), got {theta_hat.shape}"
        )
    lines = isinstance(system, LineServoSystem)
    with np.errstate(all="ignore"):
        if lines:
            lifted, _ = lift_line_pose_batch(system.arm, poses)
            predicted = _line_images(feature, theta_hat, lifted)
            true = _line_images(feature, truth, lifted)
            ends, seen = _line_chords(true, system.camera.width, system.camera.height)
            size = np.hypot(predicted[..., 0], predicted[..., 1])
            homogeneous = np.concatenate([ends, np.ones((*ends.shape[:-1], 1))], axis=-1)
            distance = np.abs(np.einsum("npkc,npc->npk", homogeneous, predicted))
            errors = distance.max(axis=-1) / size
            errors[~seen | ~(size > 0)] = np.inf
        else:
            lifted, _ = lift_pose_batch(system.arm, poses)
            predicted = _point_images(feature, theta_hat, lifted)
            true = _point_images(feature, truth, lifted)
            errors = np.linalg.norm(predicted[..., :2] - true[..., :2], axis=-1).max(axis=-1)
            errors[~np.all(predicted[..., 2] > 0, axis=-1)] = np.inf
    errors[~np.isfinite(errors)] = np.inf
    return errors


def _point_images(feature, thetas, lifted):
    """``(N, P, S, 3)``: the image points ``y`` (first two) and the depths ``Theta_3 h``."""
    matrices = np.stack([feature.theta_matrices(theta) for theta in thetas])  # (N, S, 3, 13)
    homogeneous = np.einsum("nsrc,pc->npsr", matrices, lifted)
    depth = homogeneous[..., 2:]
    return np.concatenate([homogeneous[..., :2] / depth, depth], axis=-1)


def _line_images(feature, thetas, lifted):
    """``(N, P, 3)``: the image lines ``b = Theta h(q)`` (Eq. (20)), not normalized."""
    matrices = np.stack([feature.theta_matrix(theta) for theta in thetas])  # (N, 3, 18)
    return np.einsum("nrc,pc->npr", matrices, lifted)


def _line_chords(normals, width, height):
    """End points ``(..., 2, 2)`` of the image lines ``normals`` (..., 3) inside the image
    and whether the line crosses it: `vslib.imagelines.image_line_segment`, vectorized."""
    n1, n2, n3 = normals[..., 0], normals[..., 1], normals[..., 2]
    size = np.hypot(n1, n2)
    start = -n3[..., None] * np.stack([n1, n2], axis=-1) / (size**2)[..., None]
    direction = np.stack([-n2, n1], axis=-1) / size[..., None]
    low = np.full(size.shape, -np.inf)
    high = np.full(size.shape, np.inf)
    seen = size > 0
    for axis, top in enumerate((width, height)):
        along, origin = direction[..., axis], start[..., axis]
        flat = np.abs(along) < 1e-15
        seen &= ~flat | ((origin >= 0.0) & (origin <= top))
        t1 = np.where(flat, -np.inf, (0.0 - origin) / np.where(flat, 1.0, along))
        t2 = np.where(flat, np.inf, (top - origin) / np.where(flat, 1.0, along))
        low = np.maximum(low, np.minimum(t1, t2))
        high = np.minimum(high, np.maximum(t1, t2))
    seen &= high > low
    ends = start[..., None, :] + np.stack([low, high], axis=-1)[..., None] * direction[..., None, :]
    return ends, seen


@dataclass(frozen=True)
class IdentifiableSubspace:
    """The parameter directions that generic frames determine (Prop. 3, Eq. (43)).

    ``basis`` (``n_params x r``) is an orthonormal basis of the row space of the stacked
    regressors ``W_j`` of many generic frames, column-equilibrated as in
    `vslib.linalg.singular_values` (the parameters differ in size by orders of magnitude):
    with ``scale`` the column norms of the stacked ``W``, ``W theta = (W / scale) psi`` in
    the coordinates ``psi = theta * scale``, and the basis spans the row space of
    ``W / scale``; ``r`` is the generic rank (32 for experiment A). Projection errors
    ``e_j = W_j (theta_hat - theta)`` see only this component of the error.
    """

    basis: np.ndarray
    scale: np.ndarray

    @property
    def rank(self):
        return self.basis.shape[1]

    def coordinates(self, theta):
        """Coordinates of ``theta`` (``(n_params,)`` or ``(T, n_params)``) in the basis."""
        return (np.asarray(theta, dtype=float) * self.scale) @ self.basis

    def relative_error(self, theta, theta_hat):
        """``|P (theta_hat - theta)| / |P theta|``, ``P`` the projection on the subspace;
        ``theta_hat`` may be ``(T, n_params)`` (one value per row)."""
        truth = self.coordinates(theta)
        difference = self.coordinates(theta_hat) - truth
        return np.linalg.norm(difference, axis=-1) / np.linalg.norm(truth)


def identifiable_subspace(system, n_frames=None, seed=0, spread=0.5, rtol=RANK_RTOL):
    """The `IdentifiableSubspace` of ``system`` from ``n_frames`` random frames
    (`random_frames`; default ``n_params`` frames, more than the rank needs)."""
    feature = system.feature
    n_frames = feature.n_params if n_frames is None else int(n_frames)
    frame_q, frame_y = random_frames(system, n_frames, np.random.default_rng(seed), spread)
    pairs = zip(frame_q, frame_y, strict=True)
    stacked = np.vstack([feature.estimation_terms(q, np.atleast_2d(y))[0] for q, y in pairs])
    scale = np.linalg.norm(stacked, axis=0)
    scale[scale == 0] = 1.0
    _, values, vt = np.linalg.svd(stacked / scale, full_matrices=False)
    rank = int(np.sum(values > rtol * values[0]))
    return IdentifiableSubspace(basis=vt[:rank].T.copy(), scale=scale)


def _check_pair(system, result, function, lines):
    """Refuse what is no servo system, a system of the other kind (``lines``: the
    function is for a line), or a ``result`` that another system made."""
    if not isinstance(system, ServoSystem):
        raise SimulationInputError(
            f"{function}: system: expected a servo system (vslib.build_system(config) builds"
            f" one), got {type(system).__name__}"
        )
    if isinstance(system, LineServoSystem) != lines:
        other = {"ranks_along": "line_ranks_along", "line_ranks_along": "ranks_along"}
        hint = f"; use {other[function]}" if function in other else ""
        wanted, given = ("a line", "points") if lines else ("points", "a line")
        raise SimulationInputError(
            f"{function}: is for {wanted}, and this system has {given}{hint}"
        )
    system.check_run(result)


def ranks_along(system, result):
    """Ranks of ``A`` (Property 3) and ``d(R x + xi)/dq`` (Prop. 1) at each logged sample.

    Returns ``(rank_A, rank_dXdq)``, arrays of shape ``(T,)`` (the smallest over points).
    Both matrices are built for every sample at once (`PointFeature.closed_loop_terms_batch`,
    `vslib.robots.inverse_pose_derivatives_batch`) and ranked as one stack, with
    ``numpy.linalg.matrix_rank``'s tolerance for each matrix. For a line run:
    `line_ranks_along`.
    """
    _check_pair(system, result, "ranks_along", lines=False)
    feature = system.feature
    count, n_points = result.t.size, feature.n_points
    if count == 0:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    Q = np.asarray(result.q, dtype=float)
    images = np.asarray(result.y, dtype=float).reshape(count, n_points, 2)
    interaction, _, _ = feature.closed_loop_terms_batch(Q, images, system.theta)
    _, _, d_rotation, d_xi = inverse_pose_derivatives_batch(system.arm, Q)
    points = np.asarray(system.points, dtype=float).reshape(n_points, 3)
    jac = np.einsum("tkjl,sl->tsjk", d_rotation, points) + d_xi.transpose(0, 2, 1)[:, None]
    rank_a = np.linalg.matrix_rank(interaction).min(axis=1)
    rank_x = np.linalg.matrix_rank(jac).min(axis=1)
    return rank_a.astype(int), rank_x.astype(int)


def lyapunov_checks(result):
    """``(V_max_rise_rel, vdot_identity_max_rel_error)`` of a run.

    ``V_max_rise_rel`` is the largest ``V(t_{k+1}) - V(t_k)`` over the logged samples over
    ``V(0)`` (negative when ``V`` decreases everywhere). ``vdot_identity_max_rel_error``
    is ``max |Vdot_(52) - Vdot_(54)| / max |Vdot_(54)|``.
    """
    V = result.V
    rise = float(np.max(np.diff(V)) / V[0]) if V.size > 1 else 0.0
    scale = float(np.max(np.abs(result.Vdot_predicted)))
    error = float(np.max(np.abs(result.Vdot - result.Vdot_predicted)))
    return rise, (error / scale if scale > 0 else error)


def rise_relative_to_decrease(V):
    """Largest ``V(t_{k+1}) - V(t_k)`` over the total decrease ``V(0) - min V``.

    A sharper monotonicity test than ``V_max_rise_rel``: ``V(0)`` is mostly the
    Gamma-weighted parameter error, which hardly changes during a run. None when ``V``
    never decreases.
    """
    V = np.asarray(V, dtype=float)
    decrease = float(V[0] - V.min())
    if V.size < 2 or decrease <= 0:
        return None
    return float(np.max(np.diff(V)) / decrease)


def time_below(t, error, threshold=1.0):
    """First time after which ``error`` stays below ``threshold`` (None if it never does)."""
    above = np.flatnonzero(error >= threshold)
    if above.size == 0:
        return float(t[0])
    if above[-1] == len(t) - 1:
        return None
    return float(t[above[-1] + 1])


@dataclass(frozen=True)
class ErrorRise:
    """How far errors that should fall rise again (what `error_rise` returns).

    Attributes
    ----------
    rise : float
        The largest ``e_s(t) - min_{t' <= t} e_s(t')`` over features ``s`` and logged
        times ``t``: how far an error climbs back above its lowest value so far (0 when
        every error is non-increasing).
    feature : int
        The feature ``s`` with that rise (0-based).
    t_low, low, t_high, high : float
        The minimum it rises from and the peak it reaches (time, value).
    step_rise : float
        The largest increase between two consecutive samples, ``max e_s(t_{k+1}) - e_s(t_k)``,
        or 0 (it depends on the logging step; ``rise`` does not, beyond the sampling).
    last_rise_t : float or None
        The last time ``t_{k+1}`` at which an error increased; None when none ever did.
    """

    rise: float
    feature: int
    t_low: float
    low: float
    t_high: float
    high: float
    step_rise: float
    last_rise_t: float | None

    @property
    def monotone(self):
        """Whether no error ever increased between logged samples."""
        return self.last_rise_t is None


def error_rise(t, error):
    """The largest rise of per-feature errors (``result.image_error``, px) along a run.

    Parameters
    ----------
    t : array_like, shape (T,)
    error : array_like, shape (T,) or (T, S)

    Returns
    -------
    ErrorRise

    Examples
    --------
    >>> record = error_rise([0.0, 1.0, 2.0, 3.0], [[4.0, 3.0], [1.0, 2.0], [3.0, 1.5], [2.0, 1.0]])
    >>> record.rise, record.feature, record.t_low, record.t_high, record.last_rise_t
    (2.0, 0, 1.0, 2.0, 2.0)
    """
    t = np.asarray(t, dtype=float)
    error = np.asarray(error, dtype=float)
    error = error[:, None] if error.ndim == 1 else error
    if error.ndim != 2 or error.shape[0] != t.size or t.size == 0:
        raise ShapeError(f"error_rise: error must be (T,) or (T, S) with T = {t.size}")
    above = error - np.minimum.accumulate(error, axis=0)
    k, s = np.unravel_index(int(np.argmax(above)), above.shape)
    low = int(np.argmin(error[: k + 1, s]))
    steps = np.diff(error, axis=0)
    rising = np.flatnonzero((steps > 0).any(axis=1))
    return ErrorRise(
        rise=float(above[k, s]),
        feature=int(s),
        t_low=float(t[low]),
        low=float(error[low, s]),
        t_high=float(t[k]),
        high=float(error[k, s]),
        step_rise=max(0.0, float(steps.max())) if steps.size else 0.0,
        last_rise_t=float(t[rising[-1] + 1]) if rising.size else None,
    )


def final_window_max(t, error, window=CONVERGED_WINDOW_S):
    """The largest ``error`` over the last ``window`` seconds of a run (all of it if the
    run is shorter): below the tolerance means converged (`summarize`).

    ``error`` is ``(T,)`` or ``(T, S)`` (then the worst feature at each sample).
    """
    error = np.asarray(error, dtype=float).reshape(len(t), -1)
    return float(error[_final_window(t, window)].max())


def final_window_median(t, error, window):
    """The median of ``error`` over the last ``window`` seconds of a run (all of it if the
    run is shorter): the level a noisy run holds, where its last sample is one draw.

    Parameters
    ----------
    t : array_like, shape (T,)
        Sample times (s), increasing; the window is ``t >= t[-1] - window`` (its first
        sample included).
    error : array_like, shape (T,) or (T, S)
        Errors (px); with ``S`` features, the worst at each sample.
    window : float
        Seconds.

    Returns
    -------
    float

    Examples
    --------
    >>> t = np.arange(5) * 1.0
    >>> final_window_median(t, [9.0, 9.0, 1.0, 3.0, 2.0], window=2.0)
    2.0
    """
    error = np.asarray(error, dtype=float).reshape(len(t), -1).max(axis=1)
    return float(np.median(error[_final_window(t, window)]))


def _final_window(t, window):
    """The samples of the last ``window`` seconds of a run, its first one included."""
    return np.asarray(t) >= t[-1] - window - 1e-12


def _run_record(system, result, worst_error, tolerance_px, rtol):
    """The keys every summary shares, from the worst feature error (px) at each sample.

    ``status`` is ``"converged"`` when the run completed with the worst error below
    ``tolerance_px`` over its last `CONVERGED_WINDOW_S` seconds (a dip below it at the last
    sample is not convergence), ``"not_converged"`` when it completed otherwise, and the
    simulator's stop status when it stopped. ``identifiability_rank`` is that of the
    frames stored at the end.
    """
    active = FrameTerms(
        system.feature,
        system.controller.K3,
        result.frame_t,
        result.frame_t_removed,
        result.frame_q,
        result.frame_y,
    ).active(result.t[-1])
    rank, _ = identifiability_rank(
        system.feature, result.frame_q[active], result.frame_y[active], rtol
    )
    rise, vdot_error = lyapunov_checks(result)
    final = float(worst_error[-1])
    if result.status == "completed":
        settled = final_window_max(result.t, worst_error) < tolerance_px
        status = "converged" if settled else "not_converged"
    else:
        status = result.status
    return {
        "experiment": system.name,
        "mode": result.mode,
        "duration_s": float(result.t[-1]),
        "final_error_px": final,
        "time_to_1px_s": time_below(result.t, worst_error, tolerance_px),
        "V_initial": float(result.V[0]),
        "V_final": float(result.V[-1]),
        "V_max_rise_rel": rise,
        "V_max_rise_rel_decrease": rise_relative_to_decrease(result.V),
        "vdot_identity_max_rel_error": vdot_error,
        "identifiability_rank": int(rank),
        "n_params": int(system.feature.n_params),
        "n_frames": int(np.sum(active)),
        "wall_time_s": float(result.wall_time_s),
        "status": status,
        "simulator_status": result.status,
        "message": result.message,
    }


def _empty_record(system, result, extra_keys):
    """The summary of a run with no finite sample: the status and message, no numbers."""
    record = {
        key: None
        for key in (
            "final_error_px time_to_1px_s V_initial V_final V_max_rise_rel "
            "V_max_rise_rel_decrease vdot_identity_max_rel_error identifiability_rank "
            "n_frames".split()
        )
    }
    record.update({key: None for key in extra_keys})
    record.update(
        {
            "experiment": system.name,
            "mode": result.mode,
            "duration_s": 0.0,
            "n_params": int(system.feature.n_params),
            "wall_time_s": float(result.wall_time_s),
            "status": result.status,
            "simulator_status": result.status,
            "message": result.message,
        }
    )
    return record


def summarize(system, result, tolerance_px=1.0, rtol=RANK_RTOL):
    """The ``summary.json`` record of a run: points here, a line by `summarize_line`.

    Parameters
    ----------
    system : PointServoSystem or LineServoSystem
    result : SimulationResult
        The run of ``system`` (`vslib.simulate.simulate`, or the pybullet plant's).
    tolerance_px : float
        The error below which a run counts as converged.
    rtol : float
        Relative tolerance of the rank of the stored frames.

    Returns
    -------
    dict
        Plain numbers and strings, ready for strict JSON; a number that a run too short
        to have it cannot give (a run stopped at its first sample) is None (``null``):

        * ``experiment``, ``mode``; ``duration_s``, the last logged time (s);
        * ``status``: ``"converged"`` when the run completed with its worst error below
          ``tolerance_px`` over its last `CONVERGED_WINDOW_S` seconds, ``"not_converged"``
          when it completed otherwise, else the simulator's stop status (`vslib.simulate.
          STOP_STATUSES`); ``simulator_status`` (``"completed"`` or that stop) and
          ``message``, the simulator's words;
        * ``final_error_px``: the worst feature's image error at the end (px; for a line,
          the largest distance of the desired line's chord ends from the final line);
          ``time_to_1px_s``: the time from which that error stays below ``tolerance_px``
          (None if it never does);
        * ``V_initial``, ``V_final``: the Lyapunov function, Eq. (48) (a line: (68));
          ``V_max_rise_rel``: its largest rise between logged samples over ``V(0)``
          (negative when it falls everywhere); ``V_max_rise_rel_decrease``: that rise over
          the total decrease ``V(0) - min V`` (the sharper test, None if ``V`` never
          falls); ``vdot_identity_max_rel_error``: the largest gap between the model's
          ``Vdot`` (52) and the predicted (54) (a line: (72) and (73)), over the largest
          predicted;
        * ``identifiability_rank``: the rank of the stored frames' regressors at the end
          (Prop. 3) out of ``n_params``; ``n_frames``, the frames stored then;
        * ``min_rank_A`` (Property 3) and ``min_rank_dXdq`` (Prop. 1): their smallest
          ranks along the run; for a line instead (`summarize_line`): the initial and
          final normal, offset (px) and angle (deg) errors, ``min_rank_L`` (Eq. (34)),
          ``min_rank_invariant_matrix`` (Eq. (77); None also where the normal error is
          exactly zero at every sample) and ``parameterization``;
        * ``wall_time_s``: the simulation's wall time.

    Examples
    --------
    Experiment A (run from the repository's root):

    >>> import vslib
    >>> system = vslib.build_system("data/experiments/one_point.yaml")
    >>> record = vslib.summarize(system, vslib.simulate(system))
    >>> record["status"], record["time_to_1px_s"] < 3.5, record["identifiability_rank"] < 32
    ('converged', True, True)
    """
    if isinstance(system, LineServoSystem):
        return summarize_line(system, result, tolerance_px, rtol)
    _check_pair(system, result, "summarize", lines=False)
    tolerance_px = positive_number(tolerance_px, "tolerance_px", "a number of pixels")
    if result.t.size == 0:
        return _empty_record(system, result, ("min_rank_A", "min_rank_dXdq"))
    rank_a, rank_x = ranks_along(system, result)
    record = _run_record(system, result, result.image_error.max(axis=1), tolerance_px, rtol)
    record["min_rank_A"] = int(rank_a.min())
    record["min_rank_dXdq"] = int(rank_x.min())
    return record


def damping_loop_poles(arm, q, K1, period):
    """Discrete poles of the joint damping loop ``H qdd = -K1 qd`` under a zero-order hold.

    The velocity loop is the fastest loop of the controller (38): with ``qd' = H^-1 tau``
    sampled with a hold of ``period`` and ``tau_k = -K1 qd_k``, the closed-loop poles are
    the eigenvalues of ``I - period H^-1 K1``. Computed with python-control (``ss``,
    ``sample_system``, ``feedback``).

    Returns
    -------
    ndarray
        The poles; the loop is stable when all lie inside the unit circle.
    """
    n = arm.n
    K1 = np.asarray(K1, dtype=float) * (np.eye(n) if np.ndim(K1) == 0 else 1.0)
    import control  # python-control costs about 1.2 s and 53 MiB to import: only here

    plant = control.ss(np.zeros((n, n)), np.linalg.inv(arm.inertia(q)), np.eye(n), np.zeros((n, n)))
    discrete = control.sample_system(plant, period, method="zoh")
    loop = control.feedback(discrete, control.ss([], [], [], K1, dt=period))
    return np.asarray(control.poles(loop))


def max_stable_gain_scale(arm, q, K1, period):
    """Largest factor ``s`` for which ``s K1`` keeps the hold-sampled damping loop stable.

    From ``|1 - s period lambda| < 1`` for the eigenvalues ``lambda`` of ``H^-1 K1``:
    ``s < 2 / (period lambda_max)``.
    """
    K1 = np.asarray(K1, dtype=float) * (np.eye(arm.n) if np.ndim(K1) == 0 else 1.0)
    lam = np.linalg.eigvals(np.linalg.solve(arm.inertia(q), K1)).real.max()
    return 2.0 / (period * lam) if lam > 0 else math.inf


def visual_stiffness(system, q=None):
    """Stiffness of the image term of (48) at ``q`` and the time constants it gives with ``K1``.

    Near the goal the visual torque of (38)/(61) with the true parameters is ``-P dq``
    with ``P = sum_s A_s^T B A_s / cz_s`` (the Gauss-Newton Hessian of
    ``sum_s cz_s dy_s^T B dy_s / 2``), and the damping ``K1`` dominates the slow motion,
    so each eigen-direction of ``P`` relaxes with the time constant ``K1 / lambda``
    (scalar ``K1``; generalized eigenvalues of ``(P, K1)`` otherwise).

    Returns
    -------
    eigenvalues : ndarray, shape (n,)
        Of ``P`` relative to ``K1`` (ascending; N m/rad over the damping in N m s/rad).
    time_constants : ndarray, shape (n,)
        ``1 / eigenvalues`` (s); ``inf`` for a direction the image does not see.
    directions : ndarray, shape (n, n)
        Joint-space directions (columns).
    """

    q = system.q0 if q is None else np.asarray(q, dtype=float)
    feature = system.feature
    image, _ = system.measure(q)
    interaction, depth, _ = feature.closed_loop_terms(q, image, system.theta)
    B = system.controller.B
    stiffness = sum(a.T @ B @ a / z for a, z in zip(interaction, depth, strict=True))
    values, vectors = scipy.linalg.eigh(stiffness, system.controller.K1)
    with np.errstate(divide="ignore"):
        constants = np.where(values > 0, 1.0 / np.maximum(values, 1e-300), np.inf)
    return values, constants, vectors


# -- line features (Sec. IV, V.C) -------------------------------------------------------
def stacked_line_regressor(feature, theta, configurations):
    """``Wl`` (Eq. (65)) stacked over ``configurations`` (k, n), with ``n = b / |b|`` of
    ``theta`` at each; shape ``(3 k, n_params)``. Configurations where ``b = 0`` are skipped."""
    blocks = []
    for q in configurations:
        b = feature.b(q, theta)
        size = float(np.linalg.norm(b))
        if size > 0:
            blocks.append(feature.estimation_regressor(q, b / size))
    return np.vstack(blocks) if blocks else np.zeros((0, feature.n_params))


def line_rank_audit(arm, M, xP, u, n_configurations=200, rng=None, rtol=RANK_RTOL, fixed=None):
    """Ranks of the line regressors over random configurations, both parameterizations.

    Joint angles uniform in ``[-pi, pi]`` (the rank is a property of the arm's kinematics,
    not of visibility). Returns a dict with, per parameterization ``p``: ``n_params_p``,
    ``rank_p`` (stacked ``Wl``, the identifiable count), ``rank_products_p`` (stacked
    ``Phi_l``, the independent products before the scale is removed) and the lifted rank
    ``rank_lifted`` (independent functions in ``h(q)``, at most 18).
    """

    rng = np.random.default_rng(0) if rng is None else rng
    configurations = rng.uniform(-np.pi, np.pi, size=(n_configurations, arm.n))
    out = {
        "rank_lifted": numerical_rank(
            np.array([lift_line_pose(arm, q)[0] for q in configurations]), rtol
        )
    }
    for name in ("paper", "minimal"):
        feature = LineFeature(arm, name, fixed=fixed or DEFAULT_FIXED, check_fixed=False)
        theta = feature.true_parameters(M, xP, u)
        products = np.vstack([feature.product_regressor(q) for q in configurations])
        out[f"n_params_{name}"] = int(feature.n_params)
        out[f"rank_{name}"] = numerical_rank(
            stacked_line_regressor(feature, theta, configurations), rtol
        )
        out[f"rank_products_{name}"] = numerical_rank(products, rtol)
    return out


def line_ranks_along(system, result, rtol=1e-8):
    """Along a line run: singular values of ``L`` (3 per sample, Eq. (34)) and the rank of
    the invariant-set matrix of Eq. (77) with the true parameters.

    Returns ``(sv_L (T, 3), rank_L (T,), rank_77 (T,))``; ``rank_77`` is computed with
    ``rtol`` relative to the largest singular value (-1 where ``dn = 0`` exactly). For
    points: `ranks_along`.
    """
    _check_pair(system, result, "line_ranks_along", lines=True)
    feature = system.feature
    count = result.t.size
    sv = np.empty((count, 3))
    rank_l = np.empty(count, dtype=int)
    rank_77 = np.empty(count, dtype=int)
    nd = system.controller.nd
    for i, q in enumerate(result.q):
        normal = result.y[i]
        interaction = feature.interaction_matrix(q, normal, system.theta)
        sv[i] = np.linalg.svd(interaction, compute_uv=False)
        rank_l[i] = int(np.sum(sv[i] > rtol * sv[i, 0]))
        if np.allclose(normal, nd, rtol=0.0, atol=0.0):
            rank_77[i] = -1
            continue
        values = np.linalg.svd(
            feature.invariant_set_matrix(q, normal, nd, system.theta), compute_uv=False
        )
        rank_77[i] = int(np.sum(values > rtol * values[0]))
    return sv, rank_l, rank_77


#: The line's errors a summary gives at the start and at the end (``initial_``/``final_``
#: before each name), and the `vslib.imagelines.line_errors` array each is the magnitude of.
LINE_ERROR_KEYS = {
    "normal_error": "normal",
    "offset_error_px": "offset_px",
    "angle_error_deg": "angle_deg",
}


def summarize_line(system, result, tolerance_px=1.0, rtol=RANK_RTOL, audit=None):
    """The ``summary.json`` record of a line run (keys of experiment A where they apply).

    ``final_error_px`` is the largest distance (px) of the desired image line's chord end
    points from the final image line; ``status`` is ``"converged"`` when the run
    completed with it below ``tolerance_px``. ``audit`` (from `line_rank_audit`) adds
    ``n_params_paper, rank_paper, n_params_minimal, rank_minimal``.
    """
    _check_pair(system, result, "summarize_line", lines=True)
    tolerance_px = positive_number(tolerance_px, "tolerance_px", "a number of pixels")
    if result.t.size == 0:
        keys = [f"{when}_{name}" for when in ("final", "initial") for name in LINE_ERROR_KEYS]
        record = _empty_record(system, result, (*keys, "min_rank_L", "min_rank_invariant_matrix"))
        record["parameterization"] = system.feature.parameterization
    else:
        record = _line_record(system, result, tolerance_px, rtol)
    if audit is not None:
        for key in ("n_params_paper", "rank_paper", "n_params_minimal", "rank_minimal"):
            record[key] = int(audit[key])
    return record


def _line_record(system, result, tolerance_px, rtol):
    """`summarize_line`'s record of a run with samples."""
    camera = system.camera
    errors = line_errors(result.y, result.yd, camera.width, camera.height)
    _, rank_l, rank_77 = line_ranks_along(system, result)
    record = _run_record(system, result, errors["max_px"], tolerance_px, rtol)
    for when, sample in (("final", -1), ("initial", 0)):
        for name, source in LINE_ERROR_KEYS.items():
            record[f"{when}_{name}"] = float(abs(errors[source][sample]))
    record.update(
        {
            "min_rank_L": int(rank_l.min()),
            "min_rank_invariant_matrix": int(rank_77[rank_77 >= 0].min())
            if np.any(rank_77 >= 0)
            else None,
            "parameterization": system.feature.parameterization,
        }
    )
    return record


# -- the damping loop under the zero-order hold, in one call (notebooks 01-04) ------------
class _ArmatureLoaded:
    """The arm's link inertia plus a diagonal of motor inertias (only ``n`` and ``inertia``,
    what `damping_loop_poles` and `max_stable_gain_scale` read)."""

    def __init__(self, arm, armature):
        self.n = arm.n
        self._arm = arm
        self._armature = np.diag(armature)

    def inertia(self, q):
        return self._arm.inertia(q) + self._armature


def _armature_of(arm, armature):
    """``None`` or the motor inertias (n,) that `hold_stability` adds to ``H``."""
    if armature is None or armature is False:
        return None
    if armature is True:
        if not hasattr(arm, "armature_inertia"):
            raise ShapeError(
                f"armature: {type(arm).__name__} has no motor inertias (armature_inertia);"
                f" pass them as {arm.n} numbers (kg m^2, at the joint)"
            )
        armature = arm.armature_inertia()
    values = np.asarray(armature, dtype=float)
    if values.shape != (arm.n,) or not np.all(np.isfinite(values)) or np.any(values < 0):
        raise ShapeError(
            f"armature: expected {arm.n} finite, non-negative joint inertias (kg m^2), got"
            f" {np.array2string(np.ravel(values), precision=3)}"
        )
    return values


def _format_poles(poles):
    poles = np.asarray(poles)
    if np.all(np.abs(poles.imag) <= 1e-12 * max(1.0, float(np.abs(poles).max(initial=0.0)))):
        return "[" + ", ".join(f"{value:.3g}" for value in poles.real) + "]"
    return "[" + ", ".join(f"{value:.3g}" for value in poles) + "]"


def _format_modulus(value):
    """``|z|`` in a few digits, as ``1 - 2.3e-05`` close to the unit circle (where 3
    digits would read 1 and hide the verdict)."""
    if abs(value - 1.0) < 1e-3:
        return f"1 {'-' if value < 1 else '+'} {abs(value - 1.0):.2g}"
    return f"{value:.3g}"


@dataclass(frozen=True)
class HoldStability:
    """The joint damping loop of a system under the zero-order hold, at ``q0``: with the
    literal gains and with the gains times ``scale`` (what `hold_stability` returns).

    Attributes
    ----------
    period : float
        The hold (the sampling period, s).
    scale : float
        The gain scale of the sampled runs (``sampled.gain_scale`` of the configuration).
    poles : ndarray
        Discrete poles of the damping loop with the literal ``K1`` (`damping_loop_poles`).
    scaled_poles : ndarray
        The same with ``scale * K1``.
    max_stable_scale : float
        The largest stable gain scale (`max_stable_gain_scale`); ``inf`` if every one is.
    armature : ndarray or None
        Motor inertias added to the diagonal of ``H`` for the analysis (None: links only).
    literal : SimulationResult or None
        The sampled run with the literal gains, when `hold_stability` was asked for one.
    """

    period: float
    scale: float
    poles: np.ndarray
    scaled_poles: np.ndarray
    max_stable_scale: float
    armature: np.ndarray | None = None
    literal: object | None = None

    @property
    def max_modulus(self):
        """Largest ``|z|`` of the literal-gain poles (above 1: unstable)."""
        return float(np.abs(self.poles).max())

    @property
    def scaled_max_modulus(self):
        """Largest ``|z|`` of the scaled-gain poles."""
        return float(np.abs(self.scaled_poles).max())

    @property
    def stable(self):
        """Whether the literal gains keep the loop stable (every pole inside the unit circle)."""
        return self.max_modulus < 1.0

    @property
    def scaled_stable(self):
        """Whether the gains times ``scale`` keep the loop stable."""
        return self.scaled_max_modulus < 1.0

    @property
    def literal_stopped(self):
        """Whether the literal-gain sampled run stopped early (None when there is none)."""
        return None if self.literal is None else self.literal.status in STOP_STATUSES

    def record(self):
        """Summary keys: ``max_stable_gain_scale`` (the key the notebooks' summaries carry),
        the hold, the scale, the largest pole moduli, and the literal run's status if any."""
        record = {
            "max_stable_gain_scale": float(self.max_stable_scale),
            "hold_period_s": float(self.period),
            "sampled_gain_scale": float(self.scale),
            "literal_max_pole_modulus": self.max_modulus,
            "scaled_max_pole_modulus": self.scaled_max_modulus,
        }
        if self.literal is not None:
            record["literal_sampled_status"] = self.literal.status
        return record

    def __str__(self):
        def verdict(stable):
            return "stable" if stable else "unstable"

        motors = "" if self.armature is None else ", with motor inertias"
        text = (
            f"hold {self.period * 1e3:.3g} ms{motors}: literal poles {_format_poles(self.poles)}"
            f" (largest |z| {_format_modulus(self.max_modulus)}, {verdict(self.stable)}); gains"
            f" x {self.scale:g}: {_format_poles(self.scaled_poles)} (largest |z|"
            f" {_format_modulus(self.scaled_max_modulus)}, {verdict(self.scaled_stable)});"
            " largest stable"
            f" gain scale {self.max_stable_scale:.3g}"
        )
        if self.literal is not None:
            text += (
                f"\nsampled run, literal gains: {self.literal.status} at"
                f" {self.literal.t[-1] if self.literal.t.size else 0.0:.3g} s"
            )
        return text


def hold_stability(system, scale, period=None, armature=None, literal_duration=None):
    """The damping loop ``H qdd = -K1 qd`` of ``system`` under a zero-order hold, at ``q0``.

    What the notebooks check before a sampled run: the literal gains are unstable under
    the hold (`damping_loop_poles`), the largest stable gain scale
    (`max_stable_gain_scale`) and the poles with the configuration's scale; optionally
    the sampled run with the literal gains that shows the divergence.

    Parameters
    ----------
    system : ServoSystem
        Its arm, ``q0``, ``controller.K1`` and (by default) ``sampling_period`` are used.
    scale : float
        The gain scale of the sampled runs, e.g. ``config.sampled.gain_scale``.
    period : float, optional
        The hold (s); default ``system.sampling_period``.
    armature : bool or array_like, optional
        Motor inertias (kg m^2 at the joints) added to the diagonal of ``H``: ``True``
        takes the arm's ``armature_inertia()`` (`vslib.robots.Puma560`). Only the
        analysis sees them; the simulated plants do not.
    literal_duration : float, optional
        Also run ``simulate(system, mode="sampled", duration=literal_duration)`` with the
        literal gains and keep it as ``literal`` (it stops early when the loop is unstable).

    Returns
    -------
    HoldStability

    Raises
    ------
    GainError
        If ``scale`` is not positive and finite.
    SimulationInputError
        If ``period`` is not positive and finite.
    ShapeError
        If ``armature`` does not give ``n`` non-negative inertias.

    Examples
    --------
    >>> import os
    >>> from vslib.experiments import build_point_system
    >>> here = os.path.dirname(__file__)
    >>> path = os.path.join(here, "..", "data", "experiments", "one_point.yaml")
    >>> system = build_point_system(path)
    >>> hold = hold_stability(system, 5e-4)  # sampled.gain_scale of one_point.yaml
    >>> hold.stable, hold.scaled_stable, hold.scale < hold.max_stable_scale
    (False, True, True)
    """
    scale = float(scale)
    if not (math.isfinite(scale) and scale > 0):
        raise GainError(f"scale: the gain scale must be positive and finite, got {scale}")
    period = float(system.sampling_period if period is None else period)
    if not (math.isfinite(period) and period > 0):
        raise SimulationInputError(f"period: the hold must be positive and finite, got {period}")
    arm = system.arm
    motors = _armature_of(arm, armature)
    loaded = arm if motors is None else _ArmatureLoaded(arm, motors)
    K1 = system.controller.K1
    literal = None
    if literal_duration is not None:
        literal = simulate(system, mode="sampled", duration=literal_duration)
    return HoldStability(
        period=period,
        scale=scale,
        poles=damping_loop_poles(loaded, system.q0, K1, period),
        scaled_poles=damping_loop_poles(loaded, system.q0, scale * K1, period),
        max_stable_scale=float(max_stable_gain_scale(loaded, system.q0, K1, period)),
        armature=motors,
        literal=literal,
    )
