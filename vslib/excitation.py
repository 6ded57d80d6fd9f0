"""Excitation along the null space of the estimated interaction matrix (not the paper's).

With one image point and three joints the image task ``ydot = A qd / cz`` (Eq. (11))
leaves a one-dimensional self-motion of the arm along which the point does not move. The
controller knows only the estimate ``A_hat`` (Eq. (12) at ``theta_hat``), so this module
moves the arm along the null space of ``A_hat``: the image then moves only as much as the
estimate is wrong, while the frames stored along the way see new configurations.

The excitation is a torque ``tau_x = K1 v(t, q)`` added to the control law (38)/(62),
with the velocity reference

``v = a sin(2 pi f t) s(t) n_hat(q, theta_hat)``,  ``s(t) = (1 + cos(pi t / T_f)) / 2``
for ``t < T_f`` and 0 after (a smooth fade-out),

``n_hat`` a unit vector of the null space of ``A_hat`` (stacked over the points), ``a``
the amplitude (rad/s: the peak joint speed of the reference; the damping ``K1`` turns it
into a torque), ``f`` the frequency (Hz) and ``T_f`` the fade-out time (s).

Lyapunov: with the excitation, ``Vdot = -qd^T K1 qd - sum_j e_j^T K3 e_j + qd^T K1 v``
(Eq. (54) plus the excitation's power), and ``-qd^T K1 qd + qd^T K1 v <= v^T K1 v / 4``,
so ``V(t) <= V(0) + (1/4) int_0^t v^T K1 v ds`` (E3, ``docs/equations.md#eq-E3``): ``V``
may rise by at most the excitation's energy, which is finite, and after ``T_f`` it is
non-increasing again.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["NullSpaceExcitation", "null_direction"]

#: Relative tolerance below which a singular value of ``A_hat`` counts as zero.
NULL_RTOL = 1e-9


def null_direction(interaction):
    """A unit vector of the null space of ``interaction`` (``(rows, n)``), or zeros.

    For a ``2 x 3`` matrix (one point, three joints) the cross product of its rows, which
    is continuous in the matrix; otherwise the last right singular vector (when the rank
    is below ``n``), signed so that its sum is not negative (our choice of orientation).
    """
    interaction = np.asarray(interaction, dtype=float)
    rows, n = interaction.shape
    if rows == 2 and n == 3:
        (a0, a1, a2), (b0, b1, b2) = interaction  # the cross product (np.cross is slow)
        direction = np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])
        size = math.sqrt(direction @ direction)
        scale = math.sqrt((a0 * a0 + a1 * a1 + a2 * a2) * (b0 * b0 + b1 * b1 + b2 * b2))
        return direction / size if size > NULL_RTOL * scale else np.zeros(3)
    _, values, vt = np.linalg.svd(interaction)
    rank = int(np.sum(values > NULL_RTOL * values[0])) if values.size and values[0] > 0 else 0
    if rank >= n:
        return np.zeros(n)
    direction = vt[-1]
    return direction if direction.sum() >= 0 else -direction


class NullSpaceExcitation:
    """The excitation torque ``tau_x = K1 v(t, q)`` (module docstring).

    Parameters
    ----------
    amplitude : float
        ``a`` (rad/s), at least 0.
    frequency : float
        ``f`` (Hz), positive.
    fade_out : float
        ``T_f`` (s), positive: the excitation is zero from then on.
    """

    def __init__(self, amplitude, frequency, fade_out):
        if not (math.isfinite(amplitude) and amplitude >= 0):
            raise ValueError(f"amplitude must be finite and non-negative, got {amplitude}")
        if not (math.isfinite(frequency) and frequency > 0):
            raise ValueError(f"frequency must be positive and finite, got {frequency}")
        if not (math.isfinite(fade_out) and fade_out > 0):
            raise ValueError(f"fade_out must be positive and finite, got {fade_out}")
        self.amplitude = float(amplitude)
        self.frequency = float(frequency)
        self.fade_out = float(fade_out)

    def envelope(self, t):
        """``a sin(2 pi f t) s(t)`` (rad/s), for a scalar or an array of times."""
        t = np.asarray(t, dtype=float)
        fade = np.where(t < self.fade_out, 0.5 * (1.0 + np.cos(np.pi * t / self.fade_out)), 0.0)
        return self.amplitude * np.sin(2.0 * np.pi * self.frequency * t) * fade

    def velocity(self, t, q, y, feature, theta_hat):
        """``v`` (rad/s, ``(n,)``) at time ``t``, joints ``q`` and measurement ``y``."""
        scale = float(self.envelope(t))
        if scale == 0.0:
            return np.zeros(feature.n)
        return scale * null_direction(feature.interaction_matrix(q, y, theta_hat))

    def torque(self, t, q, y, controller, theta_hat):
        """``tau_x = K1 v`` (N m, ``(n,)``) for ``controller`` (its ``K1`` and feature)."""
        return controller.K1 @ self.velocity(t, q, y, controller.feature, theta_hat)

    def velocity_batch(self, t, q, y, feature, theta_hat):
        """`velocity` at every sample (``(T,)``, ``(T, n)``, ``(T, ...)``, ``(T, m)``)."""
        out = np.zeros((len(t), feature.n))
        scale = self.envelope(t)
        for i in np.flatnonzero(scale):
            out[i] = scale[i] * null_direction(feature.interaction_matrix(q[i], y[i], theta_hat[i]))
        return out

    def torque_batch(self, t, q, y, controller, theta_hat):
        """`torque` at every sample, ``(T, n)``."""
        return self.velocity_batch(t, q, y, controller.feature, theta_hat) @ controller.K1.T
