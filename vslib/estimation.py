"""The adaptive estimator: stored frames, frame-selection policies and the adaptive law
(Sec. III.C; Eqs. (41)-(46); for lines Eqs. (65)-(66)).

For a stored frame ``j`` the projection error is affine in the current estimate,
``e_j(theta_hat) = W_j theta_hat + c_j`` (Eq. (43): ``e_j = W_j (theta_hat - theta)``,
and ``c_j`` carries the fixed parameter). So the k-frame history term of Eq. (46) is

    sum_j W_j^T K3 e_j = S theta_hat + s,  S = sum_j W_j^T K3 W_j,  s = sum_j W_j^T K3 c_j,

one matrix-vector product per control step whatever ``k`` is. The sums are rebuilt from
the stored regressors whenever the set changes (rare), so they never drift.

Frame selection is not specified by the paper. Two policies are provided:
`TimeSpacedPolicy` keeps the first ``k`` frames, one every ``spacing`` seconds, and
`MotionThresholdPolicy` stores a frame whenever the joints have moved by more than
``threshold`` (Euclidean norm, rad) since the last stored one. The Lyapunov function
(48) does not depend on the frame set, so a changing set keeps ``Vdot <= 0``.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import ShapeError
from .gains import as_gain

__all__ = [
    "FrameSet",
    "feature_gain",
    "TimeSpacedPolicy",
    "MotionThresholdPolicy",
    "make_policy",
    "FRAME_POLICIES",
    "WHEN_FULL_POLICIES",
    "AdaptiveLaw",
]

#: Names of the frame-selection policies (`make_policy`).
FRAME_POLICIES = ("time", "motion")
#: What `MotionThresholdPolicy` does when ``k`` frames are stored and a new one qualifies.
WHEN_FULL_POLICIES = ("keep", "replace_oldest")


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

    def remove_oldest(self, t):
        """Drop the oldest stored frame at time ``t``."""
        oldest = self._records.pop(0)
        for entry in self.log:
            if entry[0] == oldest["t"] and entry[1] == math.inf:
                entry[1] = float(t)
                break
        self._rebuild()

    def _rebuild(self):
        m = self.n_params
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
        if not self._records:
            return np.zeros((0, self.n_params))
        root = np.linalg.cholesky(self.K3).T
        return np.vstack([root @ r["W"] for r in self._records])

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


def make_policy(name, k, spacing=0.05, threshold=0.01, when_full="keep"):
    """Build a frame-selection policy by name (``"time"`` or ``"motion"``)."""
    if name == "time":
        return TimeSpacedPolicy(k, spacing)
    if name == "motion":
        return MotionThresholdPolicy(k, threshold, when_full)
    raise ValueError(f"unknown frame policy {name!r} (allowed: 'time', 'motion')")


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

    def rate(self, regressor_qd, frames, theta_hat):
        """``dtheta_hat/dt`` from ``Y^T qd`` (already formed) and the frame set."""
        theta_hat = np.asarray(theta_hat, dtype=float)
        if theta_hat.shape != (self.n_params,):
            raise ShapeError(f"theta_hat: expected shape ({self.n_params},), got {theta_hat.shape}")
        return -self.apply_inverse(regressor_qd + frames.history_term(theta_hat))
