"""Identifiability of a run: rank certificates of the stored frames and the model's
quality against time (Prop. 3, Eq. (43); beyond the paper: notebook 08).

Prop. 3 promises that "a sufficient number" of frames determines the parameters up to a
scale. What the frames of a run actually determine is the rank of their stacked
regressor ``W`` (Eq. (43)); `rank_certificate` reports it beside the generic rank (what
frames spread over the workspace reach, `vslib.checks.identifiable_subspace`) and the
rank of every sample of the trajectory (what any policy could have kept from this run).
`reprojection_along` (on held-out poses, `vslib.checks.held_out_poses`) and
`identifiable_error_along` (on generic frames) measure the estimated model against time.

Checks read arrays and return numbers; they never plot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .checks import RANK_RTOL, lyapunov_checks, random_frames, reprojection_errors_batch, time_below
from .estimation import FrameSet

__all__ = [
    "RankCertificate",
    "rank_certificate",
    "replay_policy",
    "stored_frames",
    "stacked_regressor",
    "subspace_singular_values",
    "reprojection_along",
    "identifiable_error_along",
    "generic_regressor",
    "time_to_reprojection",
    "distance_to_trajectory",
    "assess_run",
    "TRAJECTORY_SAMPLES",
]

#: Largest number of logged samples stacked for the trajectory's rank (evenly spaced,
#: our choice: more than enough rows for 119 parameters).
TRAJECTORY_SAMPLES = 400


def stored_frames(result, t=None):
    """``(frame_q, frame_y)`` of the frames stored at time ``t`` (default: the end)."""
    t = result.t[-1] if t is None else float(t)
    active = (result.frame_t <= t + 1e-12) & (result.frame_t_removed > t + 1e-12)
    return result.frame_q[active], result.frame_y[active]


def stacked_regressor(feature, frame_q, frame_y):
    """``W_j`` of Eq. (43) stacked over the frames, ``(rows, n_params)``."""
    if len(frame_q) == 0:
        return np.zeros((0, feature.n_params))
    return np.vstack(
        [
            feature.estimation_terms(np.asarray(q, float), feature.check_measurement(y))[0]
            for q, y in zip(frame_q, frame_y, strict=True)
        ]
    )


def subspace_singular_values(subspace, W):
    """Singular values of ``W`` restricted to the identifiable subspace: of
    ``(W / scale) @ basis`` (`vslib.checks.IdentifiableSubspace`), ``(r,)`` (zeros pad
    a ``W`` with fewer rows)."""
    values = np.zeros(subspace.rank)
    if W.shape[0]:
        found = np.linalg.svd((W / subspace.scale) @ subspace.basis, compute_uv=False)
        values[: found.size] = found[: subspace.rank]
    return values


def _rank(W, rtol):
    if W.shape[0] == 0:
        return 0
    norms = np.linalg.norm(W, axis=0)
    zero = norms <= 1e-12 * norms.max()
    norms[zero] = 1.0
    values = np.linalg.svd(np.where(zero, 0.0, W / norms), compute_uv=False)
    return int(np.sum(values > rtol * values[0])) if values[0] > 0 else 0


@dataclass(frozen=True)
class RankCertificate:
    """What a run's frames determine (`rank_certificate`).

    ``rank_stored``: rank of the frames stored at the end; ``rank_generic``: the generic
    rank (many random frames); ``rank_trajectory``: rank of the regressors of the run's
    logged samples (up to `TRAJECTORY_SAMPLES` of them), the most any policy could keep
    from this trajectory; ``n_frames`` the stored frames; ``condition_stored``: ratio of
    the largest to the smallest singular value of the stored frames in the identifiable
    subspace (``inf`` when they do not span it); ``log_det_stored``: ``2 sum log sigma``
    over the non-zero ones (the criterion of `vslib.estimation.InformationPolicy`);
    ``condition_nonzero``: the same ratio over the non-zero singular values only (the
    conditioning of the directions the stored frames do determine).
    """

    rank_stored: int
    rank_generic: int
    rank_trajectory: int
    n_params: int
    n_frames: int
    condition_stored: float
    log_det_stored: float
    condition_nonzero: float

    @property
    def trajectory_could_reach_more(self):
        """True when the trajectory's samples reach a higher rank than the stored frames."""
        return self.rank_trajectory > self.rank_stored

    def record(self):
        """The certificate as a plain dict (for a summary)."""
        return {
            "rank_stored": self.rank_stored,
            "rank_generic": self.rank_generic,
            "rank_trajectory": self.rank_trajectory,
            "n_params": self.n_params,
            "n_frames": self.n_frames,
            "condition_stored": self.condition_stored,
            "log_det_stored": self.log_det_stored,
            "condition_nonzero": self.condition_nonzero,
        }


def replay_policy(system, result, policy):
    """The frames that ``policy`` would store along a logged run (without re-running it).

    The policy sees the logged samples ``(t, q, y)`` in order, as the sampled loop's
    instants (a continuous run's logging grid stands in for its events). The trajectory is
    the run's own, so policies compare on one trajectory. Returns
    ``(frame_q, frame_y)`` of the frames stored at the end.
    """
    feature = system.feature
    frames = FrameSet(feature, system.controller.K3, policy.k)
    measured = result.y.reshape(result.t.size, -1, feature.error_size)
    for t, q, y in zip(result.t, result.q, measured, strict=True):
        policy.update(float(t), q, y, frames)
    if not len(frames):
        return np.zeros((0, feature.n)), np.zeros((0, feature.n_errors))
    _, t_removed, frame_q, frame_y = frames.log_arrays()
    kept = np.isinf(t_removed)
    return frame_q[kept], frame_y[kept]


def rank_certificate(system, result, subspace, rtol=RANK_RTOL, frames=None):
    """The `RankCertificate` of a run: stored, generic and trajectory ranks (Prop. 3).

    Parameters
    ----------
    system : PointServoSystem or LineServoSystem
    result : SimulationResult
    subspace : IdentifiableSubspace
        Of ``system`` (`vslib.checks.identifiable_subspace`): its rank is the generic one.
    rtol : float
        Relative tolerance of the ranks (after column equilibration, as
        `vslib.checks.identifiability_rank`).
    frames : tuple, optional
        ``(frame_q, frame_y)`` to certify instead of the frames the run stored (e.g.
        `replay_policy` of another policy along the same trajectory).
    """
    feature = system.feature
    frame_q, frame_y = stored_frames(result) if frames is None else frames
    W = stacked_regressor(feature, frame_q, frame_y)
    count = result.t.size
    picks = np.unique(np.linspace(0, count - 1, min(count, TRAJECTORY_SAMPLES)).astype(int))
    measured = result.y.reshape(count, -1, feature.error_size)
    trajectory = stacked_regressor(feature, result.q[picks], measured[picks])
    values = subspace_singular_values(subspace, W)
    positive = values > rtol * values.max() if values.size and values.max() > 0 else values > 0
    full = bool(positive.all()) and values.size > 0
    log_det = float(2.0 * np.sum(np.log(values[positive]))) if positive.any() else -math.inf
    return RankCertificate(
        rank_stored=_rank(W, rtol),
        rank_generic=subspace.rank,
        rank_trajectory=_rank(trajectory, rtol),
        n_params=feature.n_params,
        n_frames=len(frame_q),
        condition_stored=float(values.max() / values.min()) if full else math.inf,
        log_det_stored=log_det,
        condition_nonzero=(
            float(values[positive].max() / values[positive].min()) if positive.any() else math.inf
        ),
    )


def reprojection_along(system, result, poses, count=40):
    """Reprojection error (px) of the estimate on held-out ``poses`` against time.

    At ``count`` evenly spaced logged samples: ``(t, median, worst)``, each ``(count,)``,
    the median and the largest of `vslib.checks.reprojection_errors` over the poses (a pose
    where the model puts a feature behind its camera counts as ``inf``).
    """
    picks = np.unique(np.linspace(0, result.t.size - 1, min(count, result.t.size)).astype(int))
    errors = reprojection_errors_batch(system, result.theta_hat[picks], poses)
    return result.t[picks], np.median(errors, axis=1), np.max(errors, axis=1)


def generic_regressor(system, n_frames=None, seed=0, spread=0.3):
    """``W`` of Eq. (43) stacked over ``n_frames`` random frames (`vslib.checks.random_frames`,
    default ``n_params`` of them): the images a camera model must predict away from a run."""
    feature = system.feature
    n_frames = feature.n_params if n_frames is None else int(n_frames)
    frame_q, frame_y = random_frames(system, n_frames, np.random.default_rng(seed), spread)
    return stacked_regressor(feature, frame_q, frame_y)


def identifiable_error_along(system, theta_hat, generic):
    """Relative error of the identifiable parameter combinations, weighted by the images
    they make: ``|W (theta_hat - theta)| / |W theta|`` for the generic regressor ``W``
    (`generic_regressor`), at each row of ``theta_hat`` (``(T, n_params)``).

    ``W (theta_hat - theta)`` are the projection errors (43) of the estimate at the
    generic frames: only the identifiable combinations enter, each with the weight the
    images give it (an unweighted norm over the identifiable subspace is dominated by the
    directions that the images hardly see).
    """
    theta_hat = np.atleast_2d(np.asarray(theta_hat, dtype=float))
    truth = generic @ system.theta
    return np.linalg.norm((theta_hat - system.theta) @ generic.T, axis=1) / np.linalg.norm(truth)


def distance_to_trajectory(poses, q):
    """Joint-space distance (rad, Euclidean) of each pose ``(P, n)`` to the nearest
    logged configuration ``q`` ``(T, n)`` of a run: how far the model extrapolates there."""
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    q = np.asarray(q, dtype=float)
    return np.array([float(np.min(np.linalg.norm(q - pose, axis=1))) for pose in poses])


def time_to_reprojection(t, worst, threshold=1.0):
    """First time after which the worst reprojection error stays below ``threshold`` px
    (None if it never does), as `vslib.checks.time_below`."""
    return time_below(np.asarray(t), np.asarray(worst), threshold)


def assess_run(system, result, poses, generic, count=40, threshold=1.0):
    """What notebook 08 reports of one run: the model's quality against time and the
    servo's and Lyapunov checks.

    Returns
    -------
    dict
        ``t_model`` ``(count,)`` with ``reprojection_median_px`` and
        ``reprojection_worst_px`` (`reprojection_along`); ``identifiable_error`` per logged
        sample (`identifiable_error_along` with the generic regressor ``generic``);
        scalars ``time_to_reprojection_1px_s`` (the median over the poses stays below
        ``threshold`` px from then on, None if never),
        ``time_to_reprojection_1px_worst_s`` (the same for the worst pose),
        ``reprojection_error_px_end`` and ``reprojection_error_worst_px_end``,
        ``time_to_1px_s`` of the image error (the largest over the points,
        `vslib.checks.time_below`), ``final_error_px``, ``V_max_rise_rel`` and
        ``vdot_identity_max_rel_error`` (`vslib.checks.lyapunov_checks`),
        ``identifiable_error_end``, and the run's ``status``.
    """
    t_model, median, worst = reprojection_along(system, result, poses, count)
    error = np.max(result.image_error, axis=1)
    rise, identity = lyapunov_checks(result)
    identifiable = identifiable_error_along(system, result.theta_hat, generic)
    return {
        "t_model": t_model,
        "reprojection_median_px": median,
        "reprojection_worst_px": worst,
        "identifiable_error": identifiable,
        "time_to_reprojection_1px_s": time_below(t_model, median, threshold),
        "time_to_reprojection_1px_worst_s": time_below(t_model, worst, threshold),
        "reprojection_error_px_end": float(median[-1]),
        "reprojection_error_worst_px_end": float(worst[-1]),
        "time_to_1px_s": time_below(result.t, error, threshold),
        "final_error_px": float(error[-1]),
        "V_max_rise_rel": rise,
        "vdot_identity_max_rel_error": identity,
        "identifiable_error_end": float(identifiable[-1]),
        "status": result.status,
    }
