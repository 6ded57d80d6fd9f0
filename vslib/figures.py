"""The paper's figures (Sec. V.A, Figs. 5-8) and our diagnostic plots, from arrays.

Every function takes plain arrays (the fields of a `vslib.simulate.SimulationResult`)
and returns a matplotlib ``Figure``; nothing here simulates, shows or closes a figure
(the caller closes it). `save_figure` writes the PDF (for papers) and the PNG (for the
README) under the paper's figure names:

======================  =====================================================
``fig05_initial_desired``   Fig. 5: initial and desired image points
``fig06a_image_error``      Fig. 6(a): image errors against time
``fig06b_image_trajectory`` Fig. 6(b): the feature's path in the image plane
``fig07_parameters``        Fig. 7: the estimated parameters
``fig08_end_effector_3d``   Fig. 8: the end-effector's 3-D trajectory
======================  =====================================================

Our additions: `plot_lyapunov` (V of Eq. (48), its derivative (52) and the identity
(54)), `plot_mode_comparison` (continuous / sampled runs) and `plot_singular_values`
(identifiability, Prop. 3).
"""

from __future__ import annotations

import contextlib
import contextvars
import math
from pathlib import Path
from typing import NamedTuple

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.ticker import MaxNLocator

from .imagelines import image_line_segment

__all__ = [
    "SavedFigure",
    "paper_style",
    "save_figure",
    "plot_initial_desired",
    "plot_image_error",
    "plot_image_trajectory",
    "plot_parameters",
    "plot_end_effector_3d",
    "plot_lyapunov",
    "plot_mode_comparison",
    "plot_singular_values",
    "plot_line_initial_desired",
    "plot_normal_error",
    "plot_line_trajectory",
]

#: Column width (inches) that `save_figure` scales figures to inside `paper_style`.
_PAPER_WIDTH = contextvars.ContextVar("paper_width", default=None)
#: Journal column widths in inches (IEEE: 3.5 in single column, 7.16 in double).
COLUMN_WIDTHS = {1: 3.5, 2: 7.16}

#: Colours of successive image points (matplotlib's default cycle).
_COLOURS = plt.rcParams["axes.prop_cycle"].by_key()["color"]


class SavedFigure(NamedTuple):
    """The files `save_figure` wrote; shown by name only (a notebook's output line)."""

    pdf: Path
    png: Path

    def __repr__(self):
        return f"saved {self.pdf.name}, {self.png.name}"

    def _repr_pretty_(self, printer, cycle):
        printer.text(repr(self))


def save_figure(fig, name, output_dir="figures"):
    """Save ``fig`` as ``name.pdf`` and ``name.png`` (150 dpi) into ``output_dir``.

    Inside `paper_style` the figure is first scaled to the journal column width, its
    aspect ratio kept.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    name : str
        File stem, named after the paper's figure, e.g. ``"fig06a_image_error"``.
    output_dir : str or Path, optional
        Created if missing.

    Returns
    -------
    SavedFigure
        ``(pdf_path, png_path)``, a named tuple.
    """
    directory = Path(output_dir)
    directory.mkdir(parents=True, exist_ok=True)
    pdf_path, png_path = directory / f"{name}.pdf", directory / f"{name}.png"
    width = _PAPER_WIDTH.get()
    if width is not None:
        old_width, old_height = fig.get_size_inches()
        fig.set_size_inches(width, old_height * width / old_width)
    fig.savefig(pdf_path, bbox_inches="tight")
    fig.savefig(png_path, dpi=150, bbox_inches="tight")
    return SavedFigure(pdf_path, png_path)


def _points(y):
    """Image points as ``(S, 2)`` from ``(2,)``, ``(2 S,)`` or ``(S, 2)``."""
    return np.asarray(y, dtype=float).reshape(-1, 2)


def _image_axes(ax, width, height):
    """Draw the image border and set pixel axes with ``v`` pointing down."""
    ax.plot([0, width, width, 0, 0], [0, 0, height, height, 0], color="0.4", lw=1.0)
    pad = 0.03 * max(width, height)
    ax.set_xlim(-pad, width + pad)
    ax.set_ylim(height + pad, -pad)  # image convention: v grows downwards
    ax.set_aspect("equal")
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    ax.xaxis.set_ticks_position("top")
    ax.xaxis.set_label_position("top")


def plot_initial_desired(y0, yd, width, height):
    """Fig. 5: the initial image point(s) (circles) and the desired one(s) (black squares).

    Parameters
    ----------
    y0, yd : array_like
        Initial and desired image points (px), ``(2,)``, ``(2 S,)`` or ``(S, 2)``.
    width, height : float
        Image size (px); the border is drawn, ``v`` points down as in an image.

    Returns
    -------
    matplotlib.figure.Figure
        One axes with three lines: border, initial points, desired points.
    """
    start, goal = _points(y0), _points(yd)
    fig, ax = plt.subplots(figsize=(5.0, 4.2))
    _image_axes(ax, width, height)
    ax.plot(start[:, 0], start[:, 1], "o", mfc="none", mec="C0", ms=9, mew=1.8, label="initial")
    ax.plot(goal[:, 0], goal[:, 1], "s", color="black", ms=7, label="desired")
    ax.legend(loc="best")  # the least crowded corner: never over a feature
    ax.set_title("Initial and desired image features", pad=28)
    return fig


def plot_image_error(t, y, yd):
    """Fig. 6(a): the image errors ``Δu`` and ``Δv`` (px) against time, Eq. (37).

    Parameters
    ----------
    t : array_like, shape (T,)
    y : array_like, shape (T, 2 S)
        Image points at ``t``.
    yd : array_like
        Desired image points, ``(2 S,)`` or ``(S, 2)``.

    Returns
    -------
    matplotlib.figure.Figure
        One axes with ``2 S`` error lines (solid ``Δu``, dashed ``Δv``; one colour per
        point) and a zero reference line.
    """
    t = np.asarray(t, dtype=float)
    error = np.asarray(y, dtype=float).reshape(t.size, -1) - np.ravel(yd)[None, :]
    n_points = error.shape[1] // 2
    fig, ax = plt.subplots(figsize=(5.5, 3.5))
    ax.axhline(0.0, color="0.6", lw=0.8)
    for s in range(n_points):
        colour = _COLOURS[s % len(_COLOURS)]
        suffix = f" (point {s + 1})" if n_points > 1 else ""
        ax.plot(t, error[:, 2 * s], color=colour, label=f"Δu{suffix}")
        ax.plot(t, error[:, 2 * s + 1], color=colour, ls="--", label=f"Δv{suffix}")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("image error (px)")
    ax.set_xlim(t[0], t[-1])
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title("Image errors")
    return fig


def plot_image_trajectory(y, yd, width, height):
    """Fig. 6(b): the path of the image point(s) from the start to the goal.

    Parameters
    ----------
    y : array_like, shape (T, 2 S)
    yd : array_like
        Desired image points, ``(2 S,)`` or ``(S, 2)``.
    width, height : float
        Image size (px).

    Returns
    -------
    matplotlib.figure.Figure
        One axes: the border, then per point its path and its start (circle), then the
        goals (black squares): ``2 + 2 S`` lines.
    """
    y = np.asarray(y, dtype=float)
    path = y.reshape(y.shape[0], -1, 2)
    goal = _points(yd)
    fig, ax = plt.subplots(figsize=(5.0, 4.2))
    _image_axes(ax, width, height)
    for s in range(path.shape[1]):
        colour = _COLOURS[s % len(_COLOURS)]
        ax.plot(
            path[:, s, 0], path[:, s, 1], color=colour, lw=1.5, label="path" if s == 0 else None
        )
        ax.plot(
            path[0, s, 0],
            path[0, s, 1],
            "o",
            mfc="none",
            mec=colour,
            ms=9,
            mew=1.8,
            label="start" if s == 0 else None,
        )
    ax.plot(goal[:, 0], goal[:, 1], "s", color="black", ms=7, label="goal")
    ax.legend(loc="best")
    ax.set_title("Image-plane trajectory", pad=28)
    return fig


def plot_parameters(t, theta_hat, names=None, theta=None, ncols=6):
    """Fig. 7: the estimated parameters, one small subplot each, as ``theta_hat(t) - theta_hat(0)``.

    The 38 scaled parameters differ by orders of magnitude (products ``Omega_ij x_k`` of
    order ``10^4``, others of order ``10^-1``), several start at exactly zero, and with
    the paper's large ``Gamma`` they move by a tiny fraction of their size. So neither one
    shared axis nor normalizing by the initial value reads well: each parameter gets its
    own small subplot showing its change from the initial estimate on its own scale, with
    ``theta_hat(0)`` (and the true value, when given) written in the corner. Parameters
    that never move (those with identically zero regressor columns, see `vslib.points`)
    show as flat lines at zero.

    Parameters
    ----------
    t : array_like, shape (T,)
    theta_hat : array_like, shape (T, m)
    names : sequence of str, optional
        Subplot titles (e.g. ``PointFeature.parameter_names()``); default
        ``theta1 ... theta_m``. Panels are numbered from 1.
    theta : array_like, shape (m,), optional
        True values, written in each panel (the estimate need not converge to them:
        convergence of the image error does not require it).
    ncols : int, optional
        Subplots per row.

    Returns
    -------
    matplotlib.figure.Figure
        ``m`` axes (unused grid cells are removed), each with one line.
    """
    t = np.asarray(t, dtype=float)
    theta_hat = np.asarray(theta_hat, dtype=float).reshape(t.size, -1)
    m = theta_hat.shape[1]
    names = list(names) if names is not None else [f"theta{i + 1}" for i in range(m)]
    truth = None if theta is None else np.ravel(theta)
    nrows = math.ceil(m / ncols)
    fig, axes = plt.subplots(
        nrows, ncols, figsize=(1.95 * ncols, 1.4 * nrows), sharex=True, squeeze=False
    )
    flat = axes.ravel()
    change = theta_hat - theta_hat[:1]
    for i in range(m):
        ax = flat[i]
        ax.plot(t, change[:, i], color="C0", lw=1.2)
        ax.set_title(f"{i + 1}: {names[i]}", fontsize=7, pad=2)
        note = f"$\\hat\\theta(0)$ = {theta_hat[0, i]:.3g}"
        if truth is not None:
            note += f"\ntrue = {truth[i]:.3g}"
        ax.text(
            0.97,
            0.06,
            note,
            transform=ax.transAxes,
            ha="right",
            va="bottom",
            fontsize=5.5,
            color="0.25",
            bbox={"fc": "white", "ec": "none", "alpha": 0.75, "pad": 0.5},
        )
        ax.tick_params(labelsize=6, pad=1)
        ax.yaxis.get_offset_text().set_fontsize(6)
        ax.ticklabel_format(axis="y", style="sci", scilimits=(-2, 3), useOffset=False)
        ax.set_xlim(t[0], t[-1])
        if np.ptp(change[:, i]) == 0:
            ax.set_ylim(-1.0, 1.0)
    for ax in flat[m:]:
        ax.remove()
    for ax in flat[:m][-ncols:]:
        ax.set_xlabel("time (s)", fontsize=7)
        ax.xaxis.set_tick_params(labelbottom=True)
    fig.suptitle("Estimated parameters: change from the initial estimate", fontsize=10)
    fig.tight_layout(h_pad=0.4, w_pad=0.3)
    return fig


def plot_end_effector_3d(positions):
    """Fig. 8: the end-effector trajectory in the base frame (3-D, shown in mm).

    Parameters
    ----------
    positions : array_like, shape (T, 3)
        End-effector positions in metres (e.g. ``arm.fkine(q)[:3, 3]`` along a run).

    Returns
    -------
    matplotlib.figure.Figure
        One 3-D axes with three lines: the path, its start and its end. The axes are
        scaled equally, so the path keeps its true shape.
    """
    path = 1e3 * np.asarray(positions, dtype=float).reshape(-1, 3)
    fig = plt.figure(figsize=(5.0, 4.5))
    ax = fig.add_subplot(projection="3d")
    ax.plot(path[:, 0], path[:, 1], path[:, 2], color="C0", lw=1.5, label="path")
    ax.plot(*path[0], "o", mfc="none", mec="C2", ms=8, mew=1.8, label="start")
    ax.plot(*path[-1], "s", color="black", ms=6, label="end")
    centre = 0.5 * (path.min(axis=0) + path.max(axis=0))
    half = 0.55 * max(np.ptp(path, axis=0).max(), 1e-3)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1.0, 1.0, 1.0))
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_major_locator(MaxNLocator(5))
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.legend(loc="upper left")
    ax.set_title("End-effector trajectory")
    return fig


def plot_lyapunov(t, V, Vdot, Vdot_predicted):
    """``V`` of Eq. (48) and its derivative: (52) from the dynamics against (54).

    Parameters
    ----------
    t, V, Vdot, Vdot_predicted : array_like, shape (T,)
        As in `vslib.simulate.SimulationResult`.

    Returns
    -------
    matplotlib.figure.Figure
        Two axes: ``V(t) - V(0)`` (one line; ``V(0)`` is in the title, since the
        parameter-error term usually dwarfs the decrease); ``Vdot`` (52) solid and (54)
        dashed (two lines).
    """
    t = np.asarray(t, dtype=float)
    V = np.asarray(V, dtype=float)
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(5.5, 4.8), sharex=True)
    top.plot(t, V - V[0], color="C0")
    top.set_ylabel("V(t) - V(0)")
    top.grid(alpha=0.3)
    top.set_title(f"Lyapunov function (48), V(0) = {V[0]:.4g}")
    bottom.plot(t, Vdot, color="C1", lw=2.2, alpha=0.7, label="dV/dt from the dynamics (52)")
    bottom.plot(
        t, Vdot_predicted, color="black", ls="--", lw=1.0, label="(54): -qd'K1 qd - Σ e'K3 e"
    )
    bottom.set_xlabel("time (s)")
    bottom.set_ylabel("dV/dt")
    bottom.set_xlim(t[0], t[-1])
    bottom.grid(alpha=0.3)
    bottom.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    return fig


def plot_mode_comparison(results, threshold=1.0):
    """Image error norm (log scale) against time for several runs.

    Parameters
    ----------
    results : dict of str to (t, error_norm)
        Label to ``(t (T,), error (T,) or (T, S))``; for several points the largest
        error is drawn. A run that stopped early simply ends early; its last sample is
        marked with a cross.
    threshold : float, optional
        Reference line (px), default the 1 px tolerance.

    Returns
    -------
    matplotlib.figure.Figure
        One axes with one line per run, a cross per run, and the threshold line.
    """
    fig, ax = plt.subplots(figsize=(6.0, 3.8))
    for i, (label, (t, error)) in enumerate(results.items()):
        t = np.asarray(t, dtype=float)
        error = np.asarray(error, dtype=float).reshape(t.size, -1).max(axis=1)
        colour = _COLOURS[i % len(_COLOURS)]
        ax.semilogy(t, error, color=colour, label=label)
        ax.semilogy(t[-1:], error[-1:], "x", color=colour, ms=8, mew=2)
    ax.axhline(threshold, color="0.4", ls=":", lw=1.0, label=f"{threshold:g} px")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("image error |Δy| (px)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax.set_title("Image error: continuous and sampled control")
    return fig


def plot_singular_values(values, rtol=None):
    """Singular values (log scale) of stacked regressors, e.g. ``Wp`` of Prop. 3.

    Parameters
    ----------
    values : dict of str to array_like
        Label to the singular values of one stacked regressor (largest first), as
        returned by `vslib.checks.identifiability_rank`. Exact zeros are not drawn.
    rtol : float, optional
        Draw the rank threshold ``rtol * max`` of each set (dotted, same colour).

    Returns
    -------
    matplotlib.figure.Figure
        One axes with one marker line per set (plus one threshold line per set).
    """
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for i, (label, sv) in enumerate(values.items()):
        sv = np.asarray(sv, dtype=float)
        colour = _COLOURS[i % len(_COLOURS)]
        index = np.arange(1, sv.size + 1)
        positive = sv > 0
        ax.semilogy(index[positive], sv[positive], "o-", color=colour, ms=4, lw=1, label=label)
        if rtol is not None and sv.size:
            label = "rank threshold" if i == 0 else None
            ax.axhline(rtol * sv[0], color=colour, ls=":", lw=1.0, label=label)
    if rtol is not None:
        # below the threshold lies round-off: do not spend the axis on it
        ax.set_ylim(bottom=max(ax.get_ylim()[0], 1e-9 * rtol))
    ax.set_xlabel("index")
    ax.set_ylabel("singular value (equilibrated)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax.set_title("Identifiability: singular values of the stacked Wp")
    return fig


# -- line features (Sec. V.C, Figs. 11-13): owned by the line-feature work -------------
def _draw_image_line(ax, normal, width, height, **style):
    """Draw the chord of the image line ``normal`` inside the image; return the line."""

    segment = image_line_segment(normal, width, height)
    if segment is None:
        return None
    return ax.plot(segment[:, 0], segment[:, 1], **style)[0]


def plot_line_initial_desired(n0, nd, width, height, n_estimated=None):
    """Fig. 11: the initial image line (solid) and the desired one (dashed, black).

    Parameters
    ----------
    n0, nd : array_like, shape (3,)
        Initial and desired image-line normals (``n . [u, v, 1] = 0``).
    width, height : float
        Image size (px).
    n_estimated : array_like, shape (3,), optional
        The line predicted by the initial estimate (dotted), when it crosses the image.

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig, ax = plt.subplots(figsize=(5.0, 4.2))
    _image_axes(ax, width, height)
    _draw_image_line(ax, np.ravel(n0), width, height, color="C0", lw=2.0, label="initial")
    _draw_image_line(
        ax, np.ravel(nd), width, height, color="black", ls="--", lw=1.8, label="desired"
    )
    if n_estimated is not None:
        _draw_image_line(
            ax,
            np.ravel(n_estimated),
            width,
            height,
            color="C3",
            ls=":",
            lw=1.5,
            label="initial estimate's prediction",
        )
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title("Initial and desired image lines", pad=28)
    return fig


def plot_normal_error(t, n, nd, angle_deg=None, offset_px=None):
    """Fig. 12: the errors of the normal vector ``dn = n - nd`` (three components), and,
    when given, the line's angle (deg) and offset (px) errors on a second axes.

    Returns
    -------
    matplotlib.figure.Figure
    """
    t = np.asarray(t, dtype=float)
    error = np.asarray(n, dtype=float).reshape(t.size, 3) - np.ravel(nd)[None, :]
    extra = angle_deg is not None and offset_px is not None
    fig, axes = plt.subplots(
        2 if extra else 1, 1, figsize=(5.5, 5.6 if extra else 3.5), sharex=True, squeeze=False
    )
    ax = axes[0, 0]
    ax.axhline(0.0, color="0.6", lw=0.8)
    for i in range(3):
        ax.plot(t, error[:, i], color=_COLOURS[i], label=f"Δn{i + 1}")
    ax.set_ylabel("normal error Δn")
    ax.ticklabel_format(axis="y", style="sci", scilimits=(-2, 3))
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title("Errors of the normal vector")
    if extra:
        bottom = axes[1, 0]
        bottom.plot(t, offset_px, color="C0", label="offset at the image centre (px)")
        bottom.set_ylabel("offset error (px)")
        bottom.grid(alpha=0.3)
        twin = bottom.twinx()
        twin.plot(t, angle_deg, color="C3", ls="--", label="angle (deg)")
        twin.set_ylabel("angle error (deg)", color="C3")
        bottom.legend(loc="upper right", fontsize=8)
        twin.legend(loc="lower right", fontsize=8)
    axes[-1, 0].set_xlabel("time (s)")
    axes[-1, 0].set_xlim(t[0], t[-1])
    fig.tight_layout()
    return fig


def plot_line_trajectory(n, nd, width, height, count=8):
    """The image line along a run: ``count`` snapshots from start (light) to end (dark),
    and the goal (dashed, black).

    Returns
    -------
    matplotlib.figure.Figure
    """
    normals = np.asarray(n, dtype=float).reshape(-1, 3)
    fig, ax = plt.subplots(figsize=(5.0, 4.2))
    _image_axes(ax, width, height)
    cmap = plt.get_cmap("viridis")
    picks = np.unique(np.linspace(0, len(normals) - 1, count).astype(int))
    for rank, index in enumerate(picks):
        _draw_image_line(
            ax,
            normals[index],
            width,
            height,
            color=cmap(rank / max(len(picks) - 1, 1)),
            lw=1.3,
            label="start" if rank == 0 else ("end" if index == picks[-1] else None),
        )
    _draw_image_line(ax, np.ravel(nd), width, height, color="black", ls="--", lw=1.5, label="goal")
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title("Image line along the run", pad=28)
    return fig


@contextlib.contextmanager
def paper_style(columns=1):
    """Figures for a manuscript: journal column width and TrueType fonts in the PDFs.

    Inside the ``with`` block, figures use 8 pt text and thin lines, `save_figure`
    scales each figure to the width of ``columns`` journal columns (3.5 in or 7.16 in,
    the aspect ratio kept), and PDFs embed their fonts as TrueType (``pdf.fonttype``
    42) instead of Type 3, as publishers ask. Outside it the screen defaults apply.

    Parameters
    ----------
    columns : {1, 2}
        Single- or double-column width.

    Examples
    --------
    >>> with paper_style(columns=1):
    ...     fig = plot_image_error(t, y, yd)  # doctest: +SKIP
    ...     save_figure(fig, "fig06a_image_error", "paper")  # doctest: +SKIP
    """
    if columns not in COLUMN_WIDTHS:
        raise ValueError(f"columns must be 1 or 2, not {columns!r}")
    width = COLUMN_WIDTHS[columns]
    rc = {
        "figure.figsize": (width, width * (0.75 if columns == 1 else 0.4)),
        "font.size": 8,
        "axes.titlesize": 8,
        "axes.labelsize": 8,
        "xtick.labelsize": 7,
        "ytick.labelsize": 7,
        "legend.fontsize": 7,
        "lines.linewidth": 1.0,
        "lines.markersize": 4,
        "axes.linewidth": 0.6,
        "grid.linewidth": 0.4,
        "pdf.fonttype": 42,
        "ps.fonttype": 42,
        "savefig.dpi": 300,
    }
    token = _PAPER_WIDTH.set(width)
    try:
        with plt.rc_context(rc):
            yield width
    finally:
        _PAPER_WIDTH.reset(token)
