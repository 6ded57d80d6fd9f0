"""Checks of the paper's claims on simulation arrays: Lyapunov decrease (Eq. (54)),
the rank conditions (Prop. 1, Property 3, Prop. 3), convergence, and the stability of
the damping loop under a zero-order hold (python-control).

Checks read arrays (a `SimulationResult`) and return numbers; they never plot.
"""

from __future__ import annotations

import math

import control
import numpy as np

from .lyapunov import FrameTerms

__all__ = [
    "numerical_rank",
    "singular_values",
    "identifiability_rank",
    "random_frames",
    "ranks_along",
    "lyapunov_checks",
    "time_below",
    "summarize",
    "damping_loop_poles",
    "max_stable_gain_scale",
]

#: Relative tolerance of the numerical ranks (after column equilibration).
RANK_RTOL = 1e-9


def singular_values(matrix, equilibrate=True):
    """Singular values of ``matrix``, after scaling its non-zero columns to unit norm.

    Column equilibration makes the rank independent of the units of the parameters
    (pixels times metres, metres, ...). Columns that are zero up to round-off (norm below
    ``1e-12`` of the largest) are set to zero first, so that equilibration cannot blow
    round-off up into a spurious direction.
    """
    matrix = np.asarray(matrix, dtype=float)
    if equilibrate and matrix.size:
        norms = np.linalg.norm(matrix, axis=0)
        zero = norms <= 1e-12 * norms.max()
        norms[zero] = 1.0
        matrix = np.where(zero[None, :], 0.0, matrix / norms)
    if matrix.size == 0:
        return np.zeros(0)
    return np.linalg.svd(matrix, compute_uv=False)


def numerical_rank(matrix, rtol=RANK_RTOL, equilibrate=True):
    """Number of singular values above ``rtol`` times the largest (see `singular_values`)."""
    values = singular_values(matrix, equilibrate)
    if values.size == 0 or values[0] == 0:
        return 0
    return int(np.sum(values > rtol * values[0]))


def identifiability_rank(feature, frame_q, frame_y, rtol=RANK_RTOL):
    """Rank of the estimation regressors ``Wp`` stacked over frames (Prop. 3).

    The paper claims ``n_params`` (38 for one point) with 19 frames. Returns
    ``(rank, singular_values)``.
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
    """
    frame_q, frame_y = [], []
    tries = 0
    while len(frame_q) < n_frames:
        tries += 1
        if tries > 1000 * n_frames:
            raise RuntimeError("could not find configurations that keep the points in view")
        q = system.q0 + rng.uniform(-spread, spread, size=system.arm.n)
        image, depth = system.measure(q)
        if np.all(depth > 0) and system.image_clearance(image) >= 0:
            frame_q.append(q)
            frame_y.append(image)
    return np.array(frame_q), np.array(frame_y)


def ranks_along(system, result):
    """Ranks of ``A`` (Property 3) and ``d(R x + xi)/dq`` (Prop. 1) at each logged sample.

    Returns ``(rank_A, rank_dXdq)``, arrays of shape ``(T,)`` (the smallest over points).
    """
    feature = system.feature
    rank_a = np.empty(result.t.size, dtype=int)
    rank_x = np.empty(result.t.size, dtype=int)
    for i, q in enumerate(result.q):
        image = result.y[i]
        interaction = feature.interaction_matrix(q, image, system.theta).reshape(
            -1, 2, system.arm.n
        )
        rank_a[i] = min(np.linalg.matrix_rank(block) for block in interaction)
        jac = np.reshape(feature.point_jacobian(q, system.points), (-1, 3, system.arm.n))
        rank_x[i] = min(np.linalg.matrix_rank(block) for block in jac)
    return rank_a, rank_x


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


def time_below(t, error, threshold=1.0):
    """First time after which ``error`` stays below ``threshold`` (None if it never does)."""
    above = np.flatnonzero(error >= threshold)
    if above.size == 0:
        return float(t[0])
    if above[-1] == len(t) - 1:
        return None
    return float(t[above[-1] + 1])


def summarize(system, result, tolerance_px=1.0, rtol=RANK_RTOL):
    """The ``summary.json`` record of a point-feature run (keys of issue #2).

    ``status`` is ``"converged"`` when the run completed with every final image error
    below ``tolerance_px``, ``"not_converged"`` when it completed above it, and the
    simulator's stop status otherwise.
    """
    errors = result.image_error
    final = errors[-1]
    rank_a, rank_x = ranks_along(system, result)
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
    decrease = float(result.V[0] - result.V.min())
    if result.status == "completed":
        status = "converged" if np.all(final < tolerance_px) else "not_converged"
    else:
        status = result.status
    worst = errors.max(axis=1)
    return {
        "experiment": system.name,
        "mode": result.mode,
        "duration_s": float(result.t[-1]),
        "final_error_px": float(final.max()),
        "time_to_1px_s": time_below(result.t, worst, tolerance_px),
        "V_initial": float(result.V[0]),
        "V_final": float(result.V[-1]),
        "V_max_rise_rel": rise,
        # V(0) is mostly Gamma-weighted parameter error, so also relate the rise to the
        # decrease of V, a much sharper test of monotonicity
        "V_max_rise_rel_decrease": (rise * float(result.V[0]) / decrease) if decrease > 0 else None,
        "vdot_identity_max_rel_error": vdot_error,
        "min_rank_A": int(rank_a.min()),
        "min_rank_dXdq": int(rank_x.min()),
        "identifiability_rank": int(rank),
        "n_params": int(system.feature.n_params),
        "n_frames": int(np.sum(active)),
        "wall_time_s": float(result.wall_time_s),
        "status": status,
        "simulator_status": result.status,
        "message": result.message,
    }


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
