"""The adaptive estimator: stored frames, frame-selection policies and the adaptive law
(Sec. III.C; Eqs. (41)-(46); for lines Eqs. (65)-(66)).

For a stored frame ``j`` the projection error is affine in the current estimate,
``e_j(theta_hat) = W_j theta_hat + c_j`` (Eq. (43): ``e_j = W_j (theta_hat - theta)``,
and ``c_j`` carries the fixed parameter). So the k-frame history term of Eq. (46) is

    sum_j W_j^T K3 e_j = S theta_hat + s,  S = sum_j W_j^T K3 W_j,  s = sum_j W_j^T K3 c_j,

one matrix-vector product per control step whatever ``k`` is. The sums are rebuilt from
the stored regressors whenever the set changes (rare), so they never drift.

Frame selection is not specified by the paper. Three policies are provided:
`TimeSpacedPolicy` keeps the first ``k`` frames, one every ``spacing`` seconds,
`MotionThresholdPolicy` stores a frame whenever the joints have moved by more than
``threshold`` (Euclidean norm, rad) since the last stored one, and `InformationPolicy`
(not the paper's) offers such a frame to a full set and keeps it only if it makes the
stacked regressor better conditioned (`frame_information`). The Lyapunov function (48)
does not depend on the frame set, so a changing set keeps ``Vdot <= 0``.

Two estimators beside the paper's law (46) (`AdaptiveLaw`): the same law with a constant
positive-definite ``Gamma`` built from the problem (`problem_gamma`), and the composite
law `LeastSquaresLaw` (not the paper's, ``docs/equations.md#eq-E1``), whose frame term is
the truncated Gauss-Newton step of the stored frames' least-squares fit.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from .errors import ShapeError
from .gains import as_gain

__all__ = [
    "FrameSet",
    "feature_gain",
    "TimeSpacedPolicy",
    "MotionThresholdPolicy",
    "InformationPolicy",
    "frame_information",
    "make_policy",
    "FRAME_POLICIES",
    "WHEN_FULL_POLICIES",
    "AdaptiveLaw",
    "LeastSquaresLaw",
    "problem_gamma",
    "ESTIMATOR_KINDS",
    "GAMMA_SCALINGS",
]

#: Names of the frame-selection policies (`make_policy`).
FRAME_POLICIES = ("time", "motion", "information")
#: Kinds of estimator (`vslib.config` ``estimator.kind``): the paper's law (46) with the
#: configured ``Gamma``, law (46) with a ``Gamma`` built from the problem, and the
#: composite least-squares law `LeastSquaresLaw`.
ESTIMATOR_KINDS = ("gradient", "preconditioned", "least_squares")
#: How `problem_gamma` weighs the parameters.
GAMMA_SCALINGS = ("none", "initial_estimate", "column_norms")
#: What `MotionThresholdPolicy` does when ``k`` frames are stored and a new one qualifies.
WHEN_FULL_POLICIES = ("keep", "replace_oldest")


#: Source of `FrameSet.version`: one counter for every frame set, so that a version never
#: names two different sets (a set's ``id`` may be reused once it is freed).
_FRAME_SET_VERSIONS = itertools.count(1)


def feature_gain(value, feature, name):
    """A per-feature gain (``B`` or ``K3``) as a matrix over the stacked feature errors.

    A scalar, a vector or matrix of the size of one feature's error (2 for a point) is
    repeated block-diagonally over the ``S`` features; a full ``n_errors`` matrix is kept.
    """
    block, total = feature.error_size, feature.n_errors
    array = np.asarray(value, dtype=float)
    if array.ndim > 0 and array.shape[0] == block and total != block:
        return np.kron(np.eye(total // block), as_gain(array, block, name))
    return as_gain(array, total, name)


class FrameSet:
    """Frames ``(q_j, y_j)`` stored for the estimator, with their regressors and sums.

    Parameters
    ----------
    feature : PointFeature, LineFeature or another `vslib.protocols.Feature`
        Gives ``(W_j, w_fixed_j)`` for a frame.
    K3 : array_like
        Weight of the projection errors (scalar or ``m x m``, ``m`` error components).
    capacity : int
        Largest number of frames kept at once (the paper's ``k``).
    """

    def __init__(self, feature, K3, capacity):
        self.feature = feature
        if int(capacity) != capacity or capacity < 0:
            raise ValueError(f"capacity must be a non-negative integer, got {capacity}")
        self.capacity = int(capacity)
        self.n_params = feature.n_params
        self.K3 = feature_gain(K3, feature, "K3")
        self._fixed = feature.fixed_sign
        self._records = []  # dicts: t_added, q, y, W, c
        self.log = []  # every frame ever stored: (t_added, t_removed, q, y)
        #: Joints of the last frame offered to the set (`InformationPolicy`), None before.
        self.last_offered_q = None
        #: Column scale of `InformationPolicy` (set when first needed).
        self.information_scale = None
        #: A new value whenever the stored set changes, unique across frame sets (the
        #: laws cache per version).
        self.version = 0
        self._root = np.linalg.cholesky(self.K3).T
        self._rebuild()

    def __len__(self):
        return len(self._records)

    @property
    def full(self):
        """True when ``capacity`` frames are stored."""
        return len(self._records) >= self.capacity

    @property
    def last_q(self):
        """Joint angles of the most recently stored frame (None if empty)."""
        return self._records[-1]["q"] if self._records else None

    def add(self, t, q, y):
        """Store frame ``(q, y)`` taken at time ``t`` (raises when full)."""
        if self.full:
            raise RuntimeError(f"frame set is full ({self.capacity} frames)")
        q = np.array(q, dtype=float)
        y = np.array(y, dtype=float)
        W, w_fixed = self.feature.estimation_terms(q, self.feature.check_measurement(y))
        self._records.append({"t": float(t), "q": q, "y": y, "W": W, "c": w_fixed * self._fixed})
        self.log.append([float(t), math.inf, q, y])
        self._rebuild()

    def frame_terms(self, q, y):
        """``(W, c)`` of a frame ``(q, y)`` that is not stored (Eq. (43))."""
        q = np.array(q, dtype=float)
        W, w_fixed = self.feature.estimation_terms(q, self.feature.check_measurement(y))
        return W, w_fixed * self._fixed

    def remove_oldest(self, t):
        """Drop the oldest stored frame at time ``t``."""
        self._remove(0, t)
        self._rebuild()

    def replace(self, index, t, q, y):
        """Replace the stored frame number ``index`` (0 = oldest) by ``(q, y)`` at time ``t``."""
        if not 0 <= index < len(self._records):
            raise IndexError(f"no stored frame {index} (holding {len(self._records)})")
        self._remove(index, t)
        q = np.array(q, dtype=float)
        y = np.array(y, dtype=float)
        W, c = self.frame_terms(q, y)
        self._records.append({"t": float(t), "q": q, "y": y, "W": W, "c": c})
        self.log.append([float(t), math.inf, q, y])
        self._rebuild()

    def _remove(self, index, t):
        removed = self._records.pop(index)
        for entry in self.log:
            if entry[0] == removed["t"] and entry[1] == math.inf:
                entry[1] = float(t)
                break

    def weighted_terms(self):
        """``(R, r)``: the stored ``L^T W_j`` and ``L^T c_j`` stacked (``K3 = L L^T``),
        so that the weighted errors are ``R theta_hat + r`` (see `weighted_regressor`)."""
        return self._weighted, self._weighted_offset

    def _rebuild(self):
        self.version = next(_FRAME_SET_VERSIONS)
        m = self.n_params
        if self._records:
            self._weighted = np.vstack([self._root @ r["W"] for r in self._records])
            self._weighted_offset = np.concatenate([self._root @ r["c"] for r in self._records])
        else:
            self._weighted = np.zeros((0, m))
            self._weighted_offset = np.zeros(0)
        self.S = np.zeros((m, m))
        self.s = np.zeros(m)
        for record in self._records:
            weighted = record["W"].T @ self.K3
            self.S += weighted @ record["W"]
            self.s += weighted @ record["c"]

    def history_term(self, theta_hat):
        """``sum_j W_j^T K3 e_j(theta_hat)`` of Eq. (46), as ``S theta_hat + s``."""
        return self.S.dot(theta_hat) + self.s

    def error_energy(self, theta_hat):
        """``sum_j e_j^T K3 e_j`` (the second term of Eq. (54)), frame by frame.

        Not from the sums ``S, s, r``: near the truth their expansion cancels large terms
        and can even come out negative.
        """
        errors = self.errors(theta_hat)
        return float(np.einsum("ke,ef,kf->", errors, self.K3, errors))

    def errors(self, theta_hat):
        """Projection errors ``e_j(theta_hat)`` of the stored frames, shape ``(k, m)``."""
        if not self._records:
            return np.zeros((0, self.feature.n_errors))
        return np.array([r["W"] @ theta_hat + r["c"] for r in self._records])

    def stacked_regressor(self):
        """The stored ``W_j`` stacked, shape ``(k m, n_params)`` (Prop. 3)."""
        if not self._records:
            return np.zeros((0, self.n_params))
        return np.vstack([r["W"] for r in self._records])

    def weighted_regressor(self):
        """The stored ``L^T W_j`` stacked, with ``K3 = L L^T`` (Cholesky), so that
        ``S = sum_j W_j^T K3 W_j = R^T R`` for the result ``R``, shape ``(k m, n_params)``.

        The history term of (46) alone relaxes with the time constants ``Gamma / lambda(S)``
        (scalar ``Gamma``). The squared singular values of ``R`` are the eigenvalues of
        ``S``, resolved down to about ``eps**2 * lambda_max`` where an eigensolver on ``S``
        itself stops at ``eps * lambda_max`` (and may return a small negative value).
        """
        return self._weighted.copy()

    def log_arrays(self):
        """Every frame ever stored as arrays ``(t_added, t_removed, q, y)``."""
        if not self.log:
            n = self.feature.n
            return np.zeros(0), np.zeros(0), np.zeros((0, n)), np.zeros((0, self.feature.n_errors))
        t_added = np.array([e[0] for e in self.log])
        t_removed = np.array([e[1] for e in self.log])
        q = np.array([e[2] for e in self.log])
        y = np.array([np.ravel(e[3]) for e in self.log])
        return t_added, t_removed, q, y


class TimeSpacedPolicy:
    """Keep the first ``k`` frames, taken ``spacing`` seconds apart from ``t = 0``."""

    name = "time"

    def __init__(self, k, spacing):
        if not (int(k) == k and k >= 0):
            raise ValueError(f"k must be a non-negative integer, got {k}")
        if not spacing > 0:
            raise ValueError(f"spacing must be positive, got {spacing}")
        self.k = int(k)
        self.spacing = float(spacing)

    def next_time(self, frames):
        """Time of the next frame to store, or ``inf`` when the set is complete."""
        if len(frames.log) >= self.k:
            return math.inf
        return len(frames.log) * self.spacing

    def update(self, t, q, y, frames):
        """Store ``(q, y)`` if a frame is due at time ``t``; return True if stored."""
        if t + 1e-12 >= self.next_time(frames):
            frames.add(t, q, y)
            return True
        return False


class MotionThresholdPolicy:
    """Store a frame when the joints have moved more than ``threshold`` since the last one.

    Parameters
    ----------
    k : int
        Capacity.
    threshold : float
        Joint displacement (Euclidean norm, rad) that triggers a new frame.
    when_full : {"keep", "replace_oldest"}
        Once ``k`` frames are stored, either keep them, or drop the oldest for the new one.
    """

    name = "motion"

    def __init__(self, k, threshold, when_full="keep"):
        if not (int(k) == k and k >= 0):
            raise ValueError(f"k must be a non-negative integer, got {k}")
        if not threshold > 0:
            raise ValueError(f"threshold must be positive, got {threshold}")
        if when_full not in WHEN_FULL_POLICIES:
            raise ValueError(f"when_full must be 'keep' or 'replace_oldest', got {when_full!r}")
        self.k = int(k)
        self.threshold = float(threshold)
        self.when_full = when_full

    def accepting(self, frames):
        """True while the policy may still store frames."""
        return self.k > 0 and (not frames.full or self.when_full == "replace_oldest")

    def distance_margin(self, q, frames):
        """``threshold - |q - q_last|``: a new frame is due when it crosses zero."""
        if frames.last_q is None:
            return -1.0
        return self.threshold - float(np.linalg.norm(q - frames.last_q))

    def update(self, t, q, y, frames):
        """Store ``(q, y)`` if the joints moved far enough; return True if stored."""
        if not self.accepting(frames) or self.distance_margin(q, frames) > 1e-12:
            return False
        if frames.full:
            frames.remove_oldest(t)
        frames.add(t, q, y)
        return True


#: Relative tolerance of `frame_information`'s rank (that of `vslib.linalg.RANK_RTOL`).
INFORMATION_RTOL = 1e-9


def frame_information(matrix, rtol=INFORMATION_RTOL):
    """``(rank, log_det)`` of a stacked regressor: its numerical rank (singular values
    above ``rtol`` times the largest) and ``log det`` of ``M^T M`` restricted to its row
    space, ``2 sum_{i < rank} log sigma_i`` (the D-optimality criterion).

    Sets are compared lexicographically: a higher rank first, then a larger ``log_det``.
    """
    matrix = np.asarray(matrix, dtype=float)
    if matrix.size == 0:
        return 0, -math.inf
    values = np.linalg.svd(matrix, compute_uv=False)
    if not values[0] > 0:
        return 0, -math.inf
    rank = int(np.sum(values > rtol * values[0]))
    return rank, float(2.0 * np.sum(np.log(values[:rank])))


class InformationPolicy(MotionThresholdPolicy):
    """Keep the ``k`` frames whose stacked regressor is best conditioned (not the paper's).

    A frame is offered whenever the joints have moved more than ``threshold`` (rad) since
    the last offered one (as `MotionThresholdPolicy`, so continuous mode finds the
    instants as events). While the set is not full it is stored. Once it is full, the
    offered frame replaces the stored frame whose swap most raises the information of the
    stacked regressor ``M``: the rank first, then ``log det`` of ``M^T M`` restricted to
    its row space (`frame_information`); if no swap raises it, the frame is dropped.

    ``M`` is ``W`` stacked over the frames (``W_j`` of Eq. (43)), column-equilibrated
    (``W / scale``), and projected on the identifiable subspace when one is
    given (``M = (W / scale) @ basis``, `vslib.checks.IdentifiableSubspace`), so that only
    the directions that generic frames can determine are counted.

    Our choice of criterion: ``log det`` (D-optimality) rather than the smallest non-zero
    singular value. The stored spectrum spans many decades (notebook 08 draws it); the
    smallest value is set by the one weakest direction and jumps whenever a direction
    crosses the rank tolerance, while ``log det`` rewards every direction, is smooth in
    the frames, and all ``k + 1`` swaps are scored from one SVD: with
    ``M_all = U S V^T`` (the stored frames and the offered one, rank ``d``), removing
    frame ``j`` (rows ``U_j``) leaves ``log det = log det(M_all) + log det(I - U_j U_j^T)``
    and keeps rank ``d`` iff ``I - U_j U_j^T`` is non-singular (the matrix determinant
    lemma).

    Parameters
    ----------
    k : int
        Capacity.
    threshold : float
        Joint displacement (Euclidean norm, rad) between offered frames.
    subspace : IdentifiableSubspace, optional
        ``basis`` (``n_params x r``) and ``scale`` (``n_params``); default: no projection
        and the column norms of the first full set as ``scale``.
    """

    name = "information"

    def __init__(self, k, threshold, subspace=None):
        super().__init__(k, threshold, "keep")
        self.subspace = subspace

    def accepting(self, frames):
        """True while the policy may offer frames (always, when ``k > 0``)."""
        return self.k > 0

    def distance_margin(self, q, frames):
        """``threshold - |q - q_offered|``: a frame is offered when it crosses zero."""
        if frames.last_offered_q is None:
            return -1.0
        return self.threshold - float(np.linalg.norm(q - frames.last_offered_q))

    def _coordinates(self, W, frames):
        if self.subspace is not None:
            return (W / self.subspace.scale) @ self.subspace.basis
        if getattr(frames, "information_scale", None) is None:
            scale = np.linalg.norm(frames.stacked_regressor(), axis=0)
            positive = scale > 0
            scale[~positive] = scale[positive].min() if positive.any() else 1.0
            frames.information_scale = scale
        return W / frames.information_scale

    def choose(self, frames, W_new):
        """Index of the stored frame that ``W_new`` should replace, or None to drop it."""
        blocks = [r["W"] for r in frames._records] + [W_new]
        rows = np.cumsum([0] + [b.shape[0] for b in blocks])
        stacked = self._coordinates(np.vstack(blocks), frames)
        u, values, _ = np.linalg.svd(stacked, full_matrices=False)
        if not values[0] > 0:
            return None
        rank = int(np.sum(values > INFORMATION_RTOL * values[0]))
        u = u[:, :rank]
        change = np.full(len(blocks), -math.inf)  # log det(I - U_j U_j^T); -inf: rank lost
        for j in range(len(blocks)):
            block = u[rows[j] : rows[j + 1]]
            kept = np.linalg.eigvalsh(np.eye(block.shape[0]) - block @ block.T)
            if kept.min() > INFORMATION_RTOL:
                change[j] = float(np.sum(np.log(kept)))
        best = int(np.argmax(change[:-1]))
        if not math.isfinite(change[best]):
            # every swap loses a direction of the stored set and the offered frame
            # together: score each swap directly (rare)
            current = frame_information(stacked[: rows[-2]])
            scores = [
                frame_information(np.vstack([stacked[: rows[j]], stacked[rows[j + 1] :]]))
                for j in range(len(blocks) - 1)
            ]
            best = max(range(len(scores)), key=lambda j: scores[j])
            rank, log_det = scores[best]
            better = rank > current[0] or (rank == current[0] and log_det > current[1] + 1e-9)
            return best if better else None
        if math.isfinite(change[-1]) and change[best] <= change[-1] + 1e-9:
            return None
        return best

    def update(self, t, q, y, frames):
        """Offer ``(q, y)`` if the joints moved far enough; return True if stored."""
        if self.k == 0 or self.distance_margin(q, frames) > 1e-12:
            return False
        q = np.array(q, dtype=float)
        frames.last_offered_q = q
        if not frames.full:
            frames.add(t, q, y)
            return True
        W_new, _ = frames.frame_terms(q, y)
        index = self.choose(frames, W_new)
        if index is None:
            return False
        frames.replace(index, t, q, y)
        return True


def make_policy(name, k, spacing=0.05, threshold=0.01, when_full="keep", subspace=None):
    """Build a frame-selection policy by name (`FRAME_POLICIES`).

    ``subspace`` (an `vslib.checks.IdentifiableSubspace`) is used by ``"information"``.
    """
    if name == "time":
        return TimeSpacedPolicy(k, spacing)
    if name == "motion":
        return MotionThresholdPolicy(k, threshold, when_full)
    if name == "information":
        return InformationPolicy(k, threshold, subspace)
    raise ValueError(
        f"unknown frame policy {name!r} (allowed: {', '.join(repr(p) for p in FRAME_POLICIES)})"
    )


class AdaptiveLaw:
    """The adaptive law of Eq. (46) (and (66) for lines).

    ``dtheta_hat/dt = -Gamma^-1 (Y^T qd + sum_j W_j^T K3 e_j)``.

    Parameters
    ----------
    Gamma : array_like
        Positive-definite gain (scalar, vector or matrix of size ``n_params``).
    n_params : int
    """

    def __init__(self, Gamma, n_params):
        self.Gamma = as_gain(Gamma, n_params, "Gamma")
        diagonal = np.diag(self.Gamma)
        if np.count_nonzero(self.Gamma - np.diag(diagonal)) == 0:
            self._gamma_inv_diag = 1.0 / diagonal
            self.Gamma_inv = np.diag(self._gamma_inv_diag)
        else:
            self._gamma_inv_diag = None
            self.Gamma_inv = np.linalg.inv(self.Gamma)
        self.n_params = n_params

    def apply_inverse(self, vector):
        """``Gamma^-1 vector`` (cheap for diagonal ``Gamma``)."""
        if self._gamma_inv_diag is not None:
            return self._gamma_inv_diag * vector
        return self.Gamma_inv.dot(vector)

    def apply_inverse_batch(self, vectors):
        """``Gamma^-1 v`` for every row ``v`` of ``vectors`` (T, n_params), as `apply_inverse`."""
        if self._gamma_inv_diag is not None:
            return self._gamma_inv_diag * vectors
        return vectors @ self.Gamma_inv.T

    def check_estimate(self, theta_hat):
        """``theta_hat`` as a float array of shape ``(n_params,)``, or `ShapeError`."""
        theta_hat = np.asarray(theta_hat, dtype=float)
        if theta_hat.shape != (self.n_params,):
            raise ShapeError(f"theta_hat: expected shape ({self.n_params},), got {theta_hat.shape}")
        return theta_hat

    def rate(self, regressor_qd, frames, theta_hat, check=True):
        """``dtheta_hat/dt`` from ``Y^T qd`` (already formed) and the frame set."""
        if check:
            theta_hat = self.check_estimate(theta_hat)
        return -self.apply_inverse(regressor_qd + frames.history_term(theta_hat))

    def frame_jacobian(self, frames):
        """``-d(dtheta_hat/dt)/d theta_hat``: ``Gamma^-1 S`` for law (46)."""
        return self.Gamma_inv @ frames.S

    def rate_batch(self, regressor_qd, history, theta_hat, groups):
        """`rate` at every sample: ``regressor_qd`` ``(T, m)``, ``history`` ``(T, m)`` the
        frame terms ``sum_j W_j^T K3 e_j`` (``groups``, see `LeastSquaresLaw`, unused)."""
        return -self.apply_inverse_batch(regressor_qd + history)

    def frame_dissipation_batch(self, energy, theta_hat, groups):
        """The frame term of ``-Vdot``: ``sum_j e_j^T K3 e_j`` of Eq. (54) (``energy``)."""
        return energy

    def scaled(self, scale):
        """The same law (of the same class) with ``Gamma`` multiplied by ``scale``."""
        return type(self)(scale * self.Gamma, self.n_params)


def _factor(Gamma):
    """``(F, F^-1)`` with ``Gamma = F^T F`` (the square root of a diagonal ``Gamma``)."""
    diagonal = np.diag(Gamma)
    if np.count_nonzero(Gamma - np.diag(diagonal)) == 0:
        root = np.sqrt(diagonal)
        return np.diag(root), np.diag(1.0 / root)
    upper = np.linalg.cholesky(Gamma).T
    return upper, np.linalg.inv(upper)


class LeastSquaresLaw(AdaptiveLaw):
    """Composite adaptive law with a truncated Gauss-Newton frame term (not the paper's).

    ``dtheta_hat/dt = -Gamma^-1 Y^T qd - rho F^-1 (R F^-1)^+_c (R theta_hat + r)``  (E1)

    ``R, r`` the stored frames' weighted regressors (`FrameSet.weighted_terms`: the
    weighted errors are ``L^T e_j = R theta_hat + r``), ``Gamma = F^T F`` and ``(.)^+_c``
    the pseudo-inverse truncated to the singular values above ``rcond`` times the
    largest. The frame term is ``rho`` times the step to the least-squares fit of the
    stored frames in the directions they determine: with exact measurements
    ``R theta_hat + r = R dtheta`` and ``F dtheta`` relaxes along the kept right singular
    vectors with the one rate ``rho`` (1/s), whatever their singular values. With ``V`` of
    Eq. (48) (this ``Gamma``),

    ``Vdot = -qd^T K1 qd - rho |Pi F dtheta|^2 = -qd^T K1 qd - rho |S_c^-1 U_c^T L^T e|^2``  (E2)

    ``Pi`` the projector on the kept right singular vectors of ``R F^-1 = U S V^T``: the
    frame term is ``-rho F^-1 Pi F dtheta``, and ``Gamma F^-1 Pi F = F^T Pi F`` is
    symmetric positive semi-definite, so ``Vdot <= 0`` whatever set is stored
    (``docs/equations.md#eq-E1``). The truncation bounds the gain: at most
    ``rho |F^-1| / (rcond s_max)``.

    Parameters
    ----------
    Gamma : array_like
        Positive-definite ``n_params x n_params`` (scalar or vector: a diagonal).
    n_params : int
    rate : float
        ``rho`` (1/s), the rate of the frame term.
    rcond : float
        Relative truncation of the singular values of ``R F^-1``.
    """

    def __init__(self, Gamma, n_params, rate, rcond):
        super().__init__(Gamma, n_params)
        if not (math.isfinite(rate) and rate > 0):
            raise ValueError(f"rate must be positive and finite, got {rate}")
        if not 0 < rcond < 1:
            raise ValueError(f"rcond must be in (0, 1), got {rcond}")
        self.rho = float(rate)
        self.rcond = float(rcond)
        self._F, self._F_inv = _factor(self.Gamma)
        self._cache = (None, None, None)

    def solver(self, R):
        """``(Q, Z, rank)`` for weighted regressors ``R``: the frame term is
        ``-rho Q (R theta_hat + r)`` and its dissipation ``rho |Z (R theta_hat + r)|^2``."""
        m = self.n_params
        if R.shape[0] == 0:
            return np.zeros((m, 0)), np.zeros((0, 0)), 0
        u, values, vt = np.linalg.svd(R @ self._F_inv, full_matrices=False)
        rank = int(np.sum(values > self.rcond * values[0])) if values[0] > 0 else 0
        Z = u[:, :rank].T / values[:rank, None]
        return self._F_inv @ vt[:rank].T @ Z, Z, rank

    def _solved(self, frames):
        key = frames.version
        if self._cache[0] != key:
            R, r = frames.weighted_terms()
            self._cache = (key, (R, r), self.solver(R))
        return self._cache[1], self._cache[2]

    def identified_rank(self, frames):
        """Number of directions the frame term acts on (the kept singular values)."""
        return self._solved(frames)[1][2]

    def rate(self, regressor_qd, frames, theta_hat, check=True):
        """``dtheta_hat/dt`` of Eq. (E1)."""
        if check:
            theta_hat = self.check_estimate(theta_hat)
        (R, r), (Q, _, _) = self._solved(frames)
        out = -self.apply_inverse(regressor_qd)
        if R.shape[0]:
            out -= self.rho * (Q @ (R @ theta_hat + r))
        return out

    def frame_jacobian(self, frames):
        """``-d(dtheta_hat/dt)/d theta_hat`` of the frame term: ``rho Q R``."""
        (R, _), (Q, _, _) = self._solved(frames)
        return self.rho * (Q @ R) if R.shape[0] else np.zeros((self.n_params,) * 2)

    def rate_batch(self, regressor_qd, history, theta_hat, groups):
        """Eq. (E1) at every sample; ``groups`` lists ``(rows, R, r)``: the samples
        (a slice) during which the weighted regressors ``R, r`` were stored."""
        out = -self.apply_inverse_batch(regressor_qd)
        for rows, R, r in groups:
            Q, _, _ = self.solver(R)
            out[rows] -= self.rho * ((theta_hat[rows] @ R.T + r) @ Q.T)
        return out

    def frame_dissipation_batch(self, energy, theta_hat, groups):
        """``rho |S_c^-1 U_c^T L^T e|^2`` of Eq. (E2) at every sample (``energy`` unused)."""
        out = np.zeros(len(theta_hat))
        for rows, R, r in groups:
            _, Z, _ = self.solver(R)
            z = (theta_hat[rows] @ R.T + r) @ Z.T
            out[rows] = self.rho * np.einsum("ti,ti->t", z, z)
        return out

    def scaled(self, scale):
        """The same law with ``Gamma`` multiplied by ``scale`` (``rho``, ``rcond`` kept:
        the frame term ``rho F^-1 (R F^-1)^+ R`` does not change when ``K3`` and ``Gamma``
        are scaled together)."""
        return LeastSquaresLaw(scale * self.Gamma, self.n_params, self.rho, self.rcond)


def problem_gamma(scaling, gamma, theta_hat0=None, regressor=None):
    """A constant diagonal ``Gamma`` built from the problem (not the paper's scalar).

    Parameters
    ----------
    scaling : {"none", "initial_estimate", "column_norms"}
        ``"none"``: ``gamma`` for every parameter. ``"initial_estimate"``:
        ``Gamma_i = gamma (ref / theta_hat0_i)^2`` with ``ref`` the median of the non-zero
        ``|theta_hat0_i|``, so that every parameter moves at the same rate relative to its
        own size (a zero entry has no size: it gets ``gamma``, our choice).
        ``"column_norms"``: ``Gamma_i = gamma (|W[:, i]| / ref)^2``, the column norms of
        a regressor (e.g. ``W`` of the first frame) over ``ref``, the median of the
        non-zero ones, so that ``Gamma^-1 W^T W`` has a constant diagonal (Jacobi); a zero
        column gets ``gamma``.
    gamma : float
        Positive scale.
    theta_hat0, regressor : array_like
        What the scaling needs.

    Returns
    -------
    ndarray, shape (n_params,)
        The diagonal of ``Gamma``.
    """
    if not (math.isfinite(gamma) and gamma > 0):
        raise ValueError(f"gamma must be positive and finite, got {gamma}")
    if scaling == "none":
        size = len(theta_hat0) if theta_hat0 is not None else np.shape(regressor)[1]
        return np.full(size, float(gamma))
    if scaling == "initial_estimate":
        size = np.abs(np.asarray(theta_hat0, dtype=float))
        power = -2.0  # Gamma_i ~ 1 / theta_hat0_i^2
    elif scaling == "column_norms":
        size = np.linalg.norm(np.asarray(regressor, dtype=float), axis=0)
        power = 2.0  # Gamma_i ~ |W[:, i]|^2
    else:
        raise ValueError(f"unknown scaling {scaling!r} (allowed: {', '.join(GAMMA_SCALINGS)})")
    positive = np.isfinite(size) & (size > 0)
    weights = np.ones(size.size)
    if positive.any():
        weights[positive] = (size[positive] / np.median(size[positive])) ** power
    return gamma * weights
