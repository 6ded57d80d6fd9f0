"""The paper's figures (Sec. V, Figs. 5-13) and our diagnostic plots, from arrays.

Every function takes plain arrays (the fields of a `vslib.simulate.SimulationResult`)
and returns a matplotlib ``Figure``; nothing here simulates, shows or closes a figure
(the caller closes it). `save_figure` writes the PDF (for papers) and the PNG (for the
README) under the paper's figure names:

=============================  ==========================================================
``fig05_initial_desired``      Fig. 5 (Fig. 9 for three points): `plot_initial_desired`
``fig06a_image_error``         Fig. 6(a) (Fig. 10): `plot_image_error`
``fig06b_image_trajectory``    Fig. 6(b): `plot_image_trajectory`
``fig07_parameters``           Fig. 7 (Fig. 13 for the line): `plot_parameters`, with
                               `select_parameters` to pick Fig. 13's panels
``fig08_end_effector_3d``      Fig. 8: `plot_end_effector_3d`
``fig11_*``, ``fig12_*``       Figs. 11, 12: `plot_line_initial_desired`,
                               `plot_normal_error`, `plot_line_trajectory`
=============================  ==========================================================

Our additions: `plot_lyapunov_terms` (the three terms of V, Eq. (48) or (68), and its
rate (52) against (54), or (72) against (73)), `plot_lyapunov` (V alone),
`plot_mode_comparison` (several runs) and `plot_singular_values` (identifiability,
Prop. 3). Functions that serve points and lines take the equation labels from the
caller (`POINT_EQUATIONS`, `LINE_EQUATIONS`).

Rules every figure keeps: image errors on a log scale with a dashed "1 px" line;
legends outside the axes (to the right, or below an image plane), never over the data
or the image border; statuses in words (`STATUS_WORDS`), not codes; no offset tick
labels; no text inside the axes over a curve; nothing drawn from a NaN.
"""

from __future__ import annotations

import contextlib
import contextvars
import math
import os
import re
import textwrap
import weakref
from pathlib import Path
from typing import NamedTuple

import matplotlib as mpl
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.ticker import (
    FuncFormatter,
    LogLocator,
    MaxNLocator,
    NullFormatter,
    ScalarFormatter,
)

from .checks import CONFIDENCE, wilson_interval
from .errors import ShapeError
from .imagelines import image_line_segment

__all__ = [
    "SavedFigure",
    "paper_style",
    "save_figure",
    "check_file_stem",
    "figure_formats",
    "FIGURE_FORMATS",
    "FIGURE_FORMATS_VARIABLE",
    "POINT_EQUATIONS",
    "LINE_EQUATIONS",
    "STATUS_WORDS",
    "status_words",
    "plot_stored_ranks",
    "plot_reprojection_along",
    "plot_identifiable_error",
    "plot_initial_desired",
    "plot_image_error",
    "plot_error_climb",
    "plot_image_trajectory",
    "plot_parameters",
    "select_parameters",
    "identifiable_columns",
    "plot_end_effector_3d",
    "plot_lyapunov",
    "plot_lyapunov_terms",
    "plot_mode_comparison",
    "plot_singular_values",
    "plot_line_initial_desired",
    "plot_normal_error",
    "plot_line_trajectory",
    "SWEEP_AXIS_LABELS",
    "plot_success_by_size",
    "plot_time_to_tolerance",
    "plot_status_counts",
    "plot_reprojection_change",
    "plot_timing_readings",
    "plot_stability_chart",
    "plot_noise_latency",
    "CONTROLLER_LABELS",
    "plot_controller_comparison",
    "plot_gamma_sweep",
    "plot_region_of_attraction",
    "plot_p3p_case",
]

#: Column width (inches) that `save_figure` scales figures to inside `paper_style`.
_PAPER_WIDTH = contextvars.ContextVar("paper_width", default=None)
#: Journal column widths in inches (IEEE: 3.5 in single column, 7.16 in double).
COLUMN_WIDTHS = {1: 3.5, 2: 7.16}

#: Colours of successive image points (matplotlib's default cycle).
_COLOURS = plt.rcParams["axes.prop_cycle"].by_key()["color"]

#: Equation labels of ``V``, its rate from the dynamics and the predicted rate.
POINT_EQUATIONS = ("48", "52", "54")
LINE_EQUATIONS = ("68", "72", "73")

#: A run's status (`vslib.simulate.STATUSES`, and the checks' verdicts) in words.
STATUS_WORDS = {
    "completed": "completed",
    "converged": "converged",
    "not_converged": "did not converge",
    "left_image": "the feature left the image",
    "behind_camera": "the feature went behind the camera",
    "estimated_depth_nonpositive": "the estimated depth reached zero",
    "non_finite": "the state became infinite or NaN",
    "solver_failed": "the ODE solver failed",
    "feature_lost": "the feature was lost",
}


class SavedFigure(NamedTuple):
    """The files `save_figure` wrote (None for a format not written); shown by name only
    (a notebook's output line)."""

    pdf: Path | None
    png: Path | None

    def __repr__(self):
        names = [path.name for path in self if path is not None]
        return f"saved {', '.join(names)}"

    def _repr_pretty_(self, printer, cycle):
        printer.text(repr(self))


#: Environment variable with the formats `save_figure` writes, comma-separated, of
#: `FIGURE_FORMATS` (default both). The notebook runner's CI-size runs set ``png``: the
#: PDFs are for papers, and writing them was about a third of the smoke runs' time.
FIGURE_FORMATS_VARIABLE = "VSLIB_FIGURE_FORMATS"
FIGURE_FORMATS = ("pdf", "png")
#: Resolution of the PNG files.
PNG_DPI = 150


def figure_formats():
    """The formats `save_figure` writes now (`FIGURE_FORMATS_VARIABLE`)."""
    text = os.environ.get(FIGURE_FORMATS_VARIABLE, "")
    if not text.strip():
        return FIGURE_FORMATS
    formats = tuple(part.strip().lower() for part in text.split(",") if part.strip())
    unknown = sorted(set(formats) - set(FIGURE_FORMATS))
    if unknown:
        raise ValueError(
            f"{FIGURE_FORMATS_VARIABLE}={text!r}: unknown format(s) {unknown} "
            f"(allowed: {', '.join(FIGURE_FORMATS)})"
        )
    return formats


def _shown_inline():
    """True in a Jupyter kernel with the inline backend (the notebooks' runs)."""
    return "inline" in plt.get_backend()


def _show_png(fig, png_path):
    """Show the saved PNG as the cell's figure and close ``fig``, so the inline backend
    does not draw it a second time; displayed at the size the inline backend would use."""
    from IPython.display import Image, display

    data = Path(png_path).read_bytes()
    pixels = int.from_bytes(data[16:20], "big")  # the PNG header's width
    display(Image(data=data, format="png", width=max(1, round(pixels * fig.dpi / PNG_DPI))))
    plt.close(fig)


def _padded(box):
    """``box`` (a tight bounding box, inches) padded by ``savefig.pad_inches``, as
    ``savefig(bbox_inches="tight")`` pads it."""
    return box.padded(mpl.rcParams["savefig.pad_inches"])


def _has_animated_artists(fig):
    """True if an artist of ``fig`` or of one of its axes is animated. (``findobj`` would
    look deeper, but it makes every axis build its ticks: seconds on a notebook.)"""
    artists = [*fig.get_children(), *(a for ax in fig.axes for a in ax.get_children())]
    return any(artist.get_animated() for artist in artists)


def _write_png_cropped(fig, png_path):
    """Draw ``fig`` once at `PNG_DPI` on an Agg canvas (its layout engine runs in that
    draw), crop the pixels to its tight box and write them to ``png_path``.

    ``savefig(bbox_inches="tight")`` draws twice: once to lay out and measure, once to
    render the box. Here one draw does both: the file holds the pixels of the whole
    figure's drawing (as ``savefig`` without a box draws it), in savefig's tight box to a
    pixel (its corner rounded to a pixel). savefig's second draw may place a figure legend
    a few pixels differently, inside the cropped figure.

    Returns ``(box, written)``: the padded tight box (inches, measured at `PNG_DPI`, as
    savefig measures it), and False where nothing was written because the crop does not
    apply: an artist reaches outside the figure (the box is then larger than the drawn
    pixels). The box is None, and nothing drawn, where an artist is animated (a draw for
    the screen leaves those out, a saved file has them).
    """
    if _has_animated_artists(fig):
        return None, False
    original_canvas, original_dpi = fig.canvas, fig.dpi
    canvas = original_canvas if isinstance(original_canvas, FigureCanvasAgg) else None
    try:
        if canvas is None:
            canvas = FigureCanvasAgg(fig)  # attaches itself; the original comes back below
        fig.set_dpi(PNG_DPI)
        canvas.draw()
        renderer = canvas.get_renderer()
        dpi, height = PNG_DPI, renderer.height
        pixels = np.asarray(canvas.buffer_rgba())
        content = fig.get_tightbbox(renderer)
        # The padding may reach past the figure's edge: there savefig shows the figure's
        # face colour, and so does this
        box = _padded(content)
        if (
            content.x0 * dpi < -0.5
            or height - content.y1 * dpi < -0.5
            or content.x1 * dpi > pixels.shape[1] + 0.5
            or height - content.y0 * dpi > pixels.shape[0] + 0.5
        ):
            return box, False
        left, top = round(box.x0 * dpi), round(height - box.y1 * dpi)
        width, rows = int(box.width * dpi), int(box.height * dpi)
        face = np.round(255 * np.asarray(mpl.colors.to_rgba(fig.get_facecolor()))).astype(np.uint8)
        image = np.empty((rows, width, 4), dtype=np.uint8)
        image[:] = face
        src_rows = slice(max(top, 0), min(top + rows, pixels.shape[0]))
        src_cols = slice(max(left, 0), min(left + width, pixels.shape[1]))
        image[
            src_rows.start - top : src_rows.stop - top, src_cols.start - left : src_cols.stop - left
        ] = pixels[src_rows, src_cols]
        mpl.image.imsave(png_path, image, format="png", dpi=dpi)
        return box, True
    finally:
        fig.set_dpi(original_dpi)
        if fig.canvas is not original_canvas:
            fig.set_canvas(original_canvas)


@contextlib.contextmanager
def _layout_detached(fig):
    """Detach the layout engine of ``fig`` inside the block (the figure is laid out
    already), so that each file drawn there costs one draw; attached again after."""
    engine = fig.get_layout_engine()
    # set_layout_engine(None) detaches the engine only where no rcParam asks for one
    with mpl.rc_context({"figure.autolayout": False, "figure.constrained_layout.use": False}):
        fig.set_layout_engine(None)
    try:
        yield
    finally:
        if engine is not None:
            fig.set_layout_engine(engine)


def save_figure(fig, name, output_dir="figures"):
    """Save ``fig`` as ``name.pdf`` and ``name.png`` (`PNG_DPI`) into ``output_dir``.

    Inside `paper_style` the figure is first scaled to the journal column width, its
    aspect ratio kept. `FIGURE_FORMATS_VARIABLE` can restrict the formats. Each file
    costs one draw: the PNG's draw also lays the figure out and measures its tight box
    (the file is the drawn pixels, cropped to it), and the PDF is drawn once in that
    layout and box; ``savefig(bbox_inches="tight")`` draws twice per file. In a notebook
    with the inline backend the saved PNG is what the cell shows (the figure is then
    closed): one rendering serves the file and the notebook, instead of two.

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
        ``(pdf_path, png_path)``, a named tuple (None for a format not written).
    """
    formats = figure_formats()
    check_file_stem(name, ".pdf", ".png", writer="save_figure")
    directory = Path(output_dir)
    if directory.exists() and not directory.is_dir():
        raise ValueError(f"output_dir: {os.fspath(directory)!r} is a file, not a folder")
    directory.mkdir(parents=True, exist_ok=True)
    pdf_path, png_path = directory / f"{name}.pdf", directory / f"{name}.png"
    width = _PAPER_WIDTH.get()
    if width is not None:
        old_width, old_height = fig.get_size_inches()
        fig.set_size_inches(width, old_height * width / old_width)
    # One draw lays the figure out and renders the PNG, cropped to the tight box; the PDF
    # is then drawn once in that layout, inside the same box.
    bbox, png_written = _write_png_cropped(fig, png_path) if "png" in formats else (None, False)
    if bbox is None:
        fig.draw_without_rendering()
        bbox = _padded(fig.get_tightbbox())
    with _layout_detached(fig):
        if "pdf" in formats:
            fig.savefig(pdf_path, bbox_inches=bbox)
        if "png" in formats and not png_written:
            fig.savefig(png_path, dpi=PNG_DPI, bbox_inches=bbox)
    if "png" in formats and _shown_inline():
        _show_png(fig, png_path)
    return SavedFigure(
        pdf_path if "pdf" in formats else None, png_path if "png" in formats else None
    )


def check_file_stem(name, *extensions, writer):
    """Refuse a ``name`` that is no plain file stem: empty, with a folder, or ending in
    one of ``extensions`` (the files ``writer`` adds them to: ``"x.png"`` would give
    ``x.png.png``).

    Raises
    ------
    ValueError
        ``"name: ..."``, saying which files ``writer`` writes.
    """
    path = Path(name) if isinstance(name, str) else None
    if path is None or not name or path.name != name or path.suffix.lower() in extensions:
        files = " and ".join(f"<name>{extension}" for extension in extensions)
        raise ValueError(
            f"name: a file stem, without folder or extension ({writer} writes {files} into"
            f" output_dir), got {name!r}"
        )


def _points(y):
    """Image points as ``(S, 2)`` from ``(2,)``, ``(2 S,)`` or ``(S, 2)``."""
    return np.asarray(y, dtype=float).reshape(-1, 2)


def _colour(s):
    """Colour of point (or run) ``s`` (0-based): matplotlib's default cycle."""
    return _COLOURS[s % len(_COLOURS)]


def _figsize(width, height, narrow_height=None):
    """The figure size: ``(width, height)`` on screen; inside `paper_style`, the column
    width with the aspect ratio kept (so the layout is made for the final size), or
    ``narrow_height`` in a single column if given (stacked axes need the height)."""
    paper = _PAPER_WIDTH.get()
    if paper is None:
        return (width, height)
    if narrow_height is not None and _narrow():
        return (paper, narrow_height)
    return (paper, height * paper / width)


def _narrow():
    """Inside `paper_style(columns=1)`: too narrow for legends beside the axes."""
    paper = _PAPER_WIDTH.get()
    return paper is not None and paper < 5.0


def _subplots(nrows=1, ncols=1, *, size, **kwargs):
    """`plt.subplots` with constrained layout (legends outside the axes get their room)
    and `_figsize` (``size`` is ``(width, height)`` or ``(width, height, narrow_height)``)."""
    return plt.subplots(nrows, ncols, figsize=_figsize(*size), layout="constrained", **kwargs)


#: The legend entries a narrow figure has gathered below itself, per figure.
_BELOW = weakref.WeakKeyDictionary()
#: Height (in) of one row of a legend below a figure.
_LEGEND_ROW = 0.17


#: Characters a label may show and still share a row of a legend below a narrow figure
#: with another (two columns); a longer one puts the legend in one column.
_BELOW_PAIR_CHARS = 30
#: Characters of a plain-text label per line in that legend (longer ones are wrapped).
_BELOW_LINE_CHARS = 48


def _visible_length(label):
    """About how many characters ``label`` shows: mathtext's commands, braces and
    markers do not count."""
    return len(re.sub(r"[${}^_\\]", "", re.sub(r"\\[A-Za-z]+", "", label)))


def _below_columns(handles):
    """Two columns if every label is short enough to share a row, else one."""
    short = all(_visible_length(h.get_label()) <= _BELOW_PAIR_CHARS for h in handles)
    return 2 if short else 1


def _below_label(label):
    """A plain-text label wrapped to `_BELOW_LINE_CHARS` (mathtext is left whole)."""
    if "$" in label or len(label) <= _BELOW_LINE_CHARS:
        return label
    return textwrap.fill(label, _BELOW_LINE_CHARS)


def _figure_legend_below(ax, handles=None):
    """Add the entries of ``ax`` (or ``handles``) to one legend below the whole figure,
    duplicates merged, in two columns where the labels are short (`_below_columns`) and
    long plain labels wrapped, so that it fits a journal column; the figure grows by the
    rows it adds."""
    fig = ax.figure
    if handles is None:
        handles, _ = ax.get_legend_handles_labels()
    known = _BELOW.get(fig, [])
    seen = {h.get_label() for h in known}
    added = [h for h in handles if h.get_label() not in seen and not h.get_label().startswith("_")]

    def rows(entries):
        if not entries:
            return 0
        lines = [_below_label(h.get_label()).count("\n") + 1 for h in entries]
        columns = _below_columns(entries)
        return sum(max(lines[i : i + columns]) for i in range(0, len(lines), columns))

    rows_before = rows(known)
    known = known + added
    _BELOW[fig] = known
    for legend in list(fig.legends):
        legend.remove()
    fig.set_figheight(fig.get_figheight() + _LEGEND_ROW * (rows(known) - rows_before))
    labels = [_below_label(h.get_label()) for h in known]
    return fig.legend(
        handles=known,
        labels=labels,
        loc="outside lower center",
        ncol=_below_columns(known),
        frameon=False,
    )


def status_words(status):
    """A run's status in words for a legend or a title (`STATUS_WORDS`; unknown codes
    are returned with underscores replaced by spaces)."""
    return STATUS_WORDS.get(status, str(status).replace("_", " "))


def _words(label):
    """``label`` with every status code of `STATUS_WORDS` in it replaced by its words."""
    for code in sorted(STATUS_WORDS, key=len, reverse=True):
        if "_" in code:
            label = re.sub(rf"(?<![\w-]){re.escape(code)}(?![\w-])", STATUS_WORDS[code], label)
    return label


def _legend_right(ax, handles=None, **style):
    """A legend outside the axes, to the right of its top edge (never over the data);
    inside `paper_style(columns=1)`, below the figure instead (`_figure_legend_below`)."""
    if _narrow():
        return _figure_legend_below(ax, handles)
    kwargs = {"loc": "upper left", "bbox_to_anchor": (1.02, 1.0), "borderaxespad": 0.0}
    kwargs.update({"fontsize": 8} | style)
    if handles is not None:
        kwargs["handles"] = handles
    return ax.legend(**kwargs)


def _legend_below(ax, handles=None, ncol=3, **style):
    """A legend below an image-plane axes (its ``u`` ticks are on top): never over the
    image or its border. Inside `paper_style(columns=1)` long labels take fewer columns
    (`_below_columns`) and wrap, so that it fits the column."""
    kwargs = {
        "loc": "upper center",
        "bbox_to_anchor": (0.5, -0.02),
        "ncol": ncol,
        "fontsize": 8,
        "frameon": False,
    } | style
    if _narrow():
        if handles is None:
            handles, _ = ax.get_legend_handles_labels()
        kwargs["ncol"] = min(ncol, _below_columns(handles))
        kwargs["labels"] = [_below_label(h.get_label()) for h in handles]
    if handles is not None:
        kwargs["handles"] = handles
    return ax.legend(**kwargs)


def _runs(mask):
    """``(start, stop)`` of each run of consecutive ``True`` in a boolean array."""
    padded = np.concatenate(([False], np.asarray(mask, dtype=bool), [False]))
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return list(zip(edges[::2], edges[1::2], strict=True))


def _plot_positive(ax, x, values, label=None, **style):
    """Plot the positive finite samples of ``values`` as separate runs (a log axis shows
    neither zeros nor negative values, and a line must not bridge a gap); return the lines.

    Only the first run carries ``label``. A run of one sample is drawn as a marker.
    """
    x, values = np.asarray(x, dtype=float), np.asarray(values, dtype=float)
    lines = []
    for start, stop in _runs(np.isfinite(values) & (values > 0)):
        extra = {"marker": "."} if stop - start == 1 and "marker" not in style else {}
        lines += ax.plot(
            x[start:stop], values[start:stop], label=None if lines else label, **style, **extra
        )
    return lines


def _mark_last_sample(ax, t, error, colour, mark=True):
    """A cross at the last positive finite sample of ``error`` (where a run's curve on a
    log axis ends) when ``mark``; True when ``error`` has such a sample."""
    finite = np.flatnonzero(np.isfinite(error) & (error > 0))
    if mark and finite.size:
        ax.plot(t[finite[-1:]], error[finite[-1:]], "x", color=colour, ms=8, mew=2)
    return bool(finite.size)


def _one_pixel(ax, threshold=1.0):
    """The dashed ``threshold`` px reference line, labelled ``"1 px"`` (for 1)."""
    return ax.axhline(threshold, color="0.25", ls="--", lw=1.0, label=f"{threshold:g} px")


def _time_within(t, error, threshold):
    """The time from which ``error`` (T,) stays at or below ``threshold``; None if the
    last sample is above it."""
    above = np.flatnonzero(~(np.asarray(error) <= threshold))
    if above.size == 0:
        return float(t[0])
    if above[-1] == len(t) - 1:
        return None
    return float(t[above[-1] + 1])


def _mark_within(ax, t, error, threshold):
    """Mark `_time_within` of ``error`` (T,) with a dotted vertical line named "within ...
    from t", or "at the last sample only" when only the last sample is within (a run that
    dips below the line as it ends); returns that time (None: not within at the end)."""
    within = _time_within(t, error, threshold) if t.size else None
    if within is not None:
        if t.size > 1 and within == float(t[-1]):
            label = f"within {threshold:g} px at the last sample only ({within:.3g} s)"
        else:
            label = f"within {threshold:g} px from {within:.3g} s"
        ax.axvline(within, color="0.4", ls=":", lw=1.0, label=label)
    return within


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


def _label_spot(point, avoid, width, height, radius):
    """Where to write a label near ``point``: of eight directions at ``radius`` (px), the
    one farthest from the image border and from the ``avoid`` points (paths, markers)."""
    angles = np.linspace(0.0, 2.0 * np.pi, 8, endpoint=False) + np.pi / 4
    spots = point + radius * np.column_stack([np.cos(angles), np.sin(angles)])
    border = np.minimum.reduce(
        [
            np.abs(spots[:, 0]),
            np.abs(spots[:, 0] - width),
            np.abs(spots[:, 1]),
            np.abs(spots[:, 1] - height),
        ]
    )
    clearance = border
    if len(avoid):
        distance = np.linalg.norm(spots[:, None, :] - avoid[None, :, :], axis=2).min(axis=1)
        clearance = np.minimum(border, distance)
    return spots[int(np.argmax(clearance))]


def _number_points(ax, points, colours, width, height, avoid=()):
    """Write ``1 .. S`` beside each point (same colour), where it covers neither the
    image border nor the ``avoid`` points ((N, 2), e.g. the paths and markers)."""
    avoid = np.asarray(avoid, dtype=float).reshape(-1, 2)
    radius = 0.04 * max(width, height)
    for s, point in enumerate(np.asarray(points, dtype=float)):
        spot = _label_spot(point, avoid, width, height, radius)
        ax.text(
            *spot,
            str(s + 1),
            color=colours[s],
            fontsize=9,
            fontweight="bold",
            ha="center",
            va="center",
        )


def _marker_handles(path=False):
    """Legend proxies (grey) for the start / goal markers (and the path)."""
    handles = [
        Line2D(
            [], [], ls="none", marker="o", mfc="none", mec="0.2", ms=8, mew=1.6, label="initial"
        ),
        Line2D([], [], ls="none", marker="s", color="0.2", ms=7, label="desired"),
    ]
    if path:
        handles.insert(0, Line2D([], [], color="0.2", lw=1.5, label="path"))
    return handles


def plot_initial_desired(y0, yd, width, height):
    """Fig. 5 (one point) / Fig. 9 (several): the initial image points (open circles) and
    the desired ones (filled squares).

    Point ``s`` has one colour for its start and its goal, and for ``S > 1`` both are
    numbered ``s`` (1-based), so each start is paired with its goal. The legend lies below
    the image, never over it.

    Parameters
    ----------
    y0, yd : array_like
        Initial and desired image points (px), ``(2,)``, ``(2 S,)`` or ``(S, 2)``.
    width, height : float
        Image size (px); the border is drawn, ``v`` points down as in an image.

    Returns
    -------
    matplotlib.figure.Figure
        One axes: the border, then per point its start and its goal (``1 + 2 S`` lines);
        ``S`` pairs of number labels when ``S > 1``.
    """
    _check_pairs(yd, "plot_initial_desired")
    start, goal = _points(y0), _points(yd)
    colours = [_colour(s) for s in range(len(start))]
    fig, ax = _subplots(size=(5.0, 4.6))
    _image_axes(ax, width, height)
    for s in range(len(start)):
        ax.plot(*start[s], "o", mfc="none", mec=colours[s], ms=9, mew=1.8)
        ax.plot(*goal[s], "s", color=colours[s], mec="black", mew=0.6, ms=7)
    if len(start) > 1:
        markers = np.concatenate([start, goal])
        _number_points(ax, start, colours, width, height, markers)
        _number_points(ax, goal, colours, width, height, markers)
    _legend_below(ax, _marker_handles(), ncol=2)
    ax.set_title("Initial and desired image features")
    return fig


def plot_image_error(t, y, yd, *, threshold=1.0, log=True):
    """Fig. 6(a) / Fig. 10: the image errors ``Δu``, ``Δv`` (px) of ``Δy = y - y_d`` (Eq. (37))
    against time, and the error norm per point on a log scale with the 1 px line.

    Parameters
    ----------
    t : array_like, shape (T,)
    y : array_like, shape (T, 2 S)
        Image points at ``t``.
    yd : array_like
        Desired image points, ``(2 S,)`` or ``(S, 2)``.
    threshold : float, optional
        The dashed reference line of the log panel (px), default 1 px.
    log : bool, optional
        Add the log panel (default). ``False`` gives the paper's linear plot alone.

    Returns
    -------
    matplotlib.figure.Figure
        ``axes[0]``: a zero line and ``2 S`` error lines (solid ``Δu``, dashed ``Δv``;
        one colour per point, as in `plot_image_trajectory`). ``axes[1]`` (``log``): the
        norm ``|Δy_s|`` per point (log scale), the dashed ``threshold`` line and, when
        the error ends below it, a dotted vertical line at the time from which every
        point stays within it. Legends lie outside the axes.
    """
    t, y, yd = _image_point_run(t, y, yd, "plot_image_error")
    error = y - yd[None, :]
    n_points = error.shape[1] // 2
    fig, axes = _subplots(
        2 if log else 1,
        1,
        size=(7.0, 5.6 if log else 3.4, 3.6 if log else 2.4),
        sharex=True,
        squeeze=False,
    )
    top = axes[0, 0]
    top.axhline(0.0, color="0.6", lw=0.8)
    for s in range(n_points):
        suffix = f", point {s + 1}" if n_points > 1 else ""
        top.plot(t, error[:, 2 * s], color=_colour(s), label=f"Δu{suffix}")
        top.plot(t, error[:, 2 * s + 1], color=_colour(s), ls="--", label=f"Δv{suffix}")
    top.set_ylabel("image error (px)")
    top.set_xlim(t[0], t[-1])
    top.grid(alpha=0.3)
    _legend_right(top)
    top.set_title("Image errors")
    if log:
        bottom = axes[1, 0]
        bottom.set_yscale("log")
        norm = np.hypot(error[:, 0::2], error[:, 1::2])
        for s in range(n_points):
            label = f"|Δy|, point {s + 1}" if n_points > 1 else "|Δy|"
            _plot_positive(bottom, t, norm[:, s], label=label, color=_colour(s))
        _one_pixel(bottom, threshold)
        within = _mark_within(bottom, t, norm.max(axis=1), threshold)
        if within is None and t.size:  # say it: the error ends above the line
            bottom.plot(
                [],
                [],
                ls="none",
                label=f"ends at {norm[-1].max():.3g} px: not within {threshold:g} px",
            )
        bottom.set_ylabel("|Δy| (px, log scale)")
        bottom.grid(alpha=0.3, which="both")
        _legend_right(bottom)
    axes[-1, 0].set_xlabel("time (s)")
    return fig


def _check_pairs(yd, function):
    """Refuse desired features that are not pairs (u, v) of image points (a line's normal
    has 3 values: its figures are `plot_line_initial_desired`, `plot_normal_error` and
    `plot_line_trajectory`)."""
    size = np.size(yd)
    if size == 0 or size % 2:
        raise ShapeError(
            f"{function}: yd has {size} value{'' if size == 1 else 's'}, not pairs (u, v) of"
            " image points (a line's normal has 3: plot_line_initial_desired,"
            " plot_normal_error and plot_line_trajectory draw a line run)"
        )


def _image_point_run(t, y, yd, function):
    """``(t (T,), y (T, 2 S), yd (2 S,))`` as float arrays, or a `ShapeError` naming what
    does not fit: image points come in pairs (a line's normal has 3 values: its figures
    are `plot_normal_error` and `plot_line_trajectory`), and every value is finite."""
    _check_pairs(yd, function)
    t, yd = np.asarray(t, dtype=float), np.ravel(np.asarray(yd, dtype=float))
    y = np.asarray(y, dtype=float)
    if t.ndim != 1 or y.size != t.size * yd.size:
        raise ShapeError(
            f"{function}: y has shape {y.shape}: expected ({t.size}, {yd.size}), one row of"
            f" {yd.size // 2} image point(s) per time of t"
        )
    y = y.reshape(t.size, yd.size)
    for name, values in (("t", t), ("y", y), ("yd", yd)):
        bad = ~np.isfinite(values)
        if bad.any():
            where = f" at t = {t[np.argmax(bad.any(axis=1))]:g} s" if name == "y" else ""
            raise ShapeError(f"{function}: {name} is not finite{where}: nothing is drawn from it")
    return t, y, yd


def plot_error_climb(t, image_error, rise, *, t_max=None):
    """The start of a run, where the error norms drop and climb back: ``|Δy_s|`` per
    feature (px) over the first ``t_max`` seconds, with the largest climb of
    `vslib.checks.error_rise` marked from its low to its peak.

    Parameters
    ----------
    t : array_like, shape (T,)
    image_error : array_like, shape (T, S)
        ``result.image_error``.
    rise : vslib.checks.ErrorRise
        Of the same arrays.
    t_max : float, optional
        The end of the time axis (s); default a little after the last rise
        (``1.2 last_rise_t``), or the whole run when no error ever rose.

    Returns
    -------
    matplotlib.figure.Figure
    """
    t = np.asarray(t, dtype=float)
    error = np.asarray(image_error, dtype=float).reshape(t.size, -1)
    if t_max is None:
        t_max = t[-1] if rise.last_rise_t is None else min(t[-1], 1.2 * rise.last_rise_t)
    shown = t <= t_max + 1e-12
    fig, ax = _subplots(size=(7.0, 3.4))
    for s in range(error.shape[1]):
        ax.plot(t[shown], error[shown, s], color=_colour(s), label=f"|Δy|, point {s + 1}")
    if rise.rise > 0:
        colour = _colour(rise.feature)
        ax.annotate(
            "", xy=(rise.t_high, rise.high), xytext=(rise.t_low, rise.low),
            arrowprops={"arrowstyle": "->", "color": "0.2", "lw": 1.2},
        )  # fmt: skip
        ax.plot([rise.t_low, rise.t_high], [rise.low, rise.high], ls="none", marker="o",
                mfc="none", ms=8, color=colour,
                label=f"largest climb: point {rise.feature + 1}, +{rise.rise:.1f} px")  # fmt: skip
    if rise.last_rise_t is not None and rise.last_rise_t <= t_max:
        ax.axvline(rise.last_rise_t, color="0.4", ls=":", lw=1.0,
                   label=f"last rise of any point ({rise.last_rise_t:.3g} s)")  # fmt: skip
    ax.set_xlim(t[0], t_max)
    ax.set_ylim(0.0, None)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("|Δy| (px)")
    ax.grid(alpha=0.3)
    _legend_right(ax)
    what = "the errors drop, then climb back" if rise.rise > 0 else "no error ever rises"
    ax.set_title(f"The first {t_max:.2g} s: {what}")
    return fig


def plot_image_trajectory(y, yd, width, height):
    """Fig. 6(b) / Fig. 10(b): the path of each image point from its start to its goal.

    Point ``s`` has one colour for its start (open circle), its path and its goal (filled
    square); for ``S > 1`` its start and goal are numbered ``s`` (1-based). The legend
    lies below the image.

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
        One axes: the border, then per point its path, its start and its goal
        (``1 + 3 S`` lines); number labels when ``S > 1``.
    """
    _check_pairs(yd, "plot_image_trajectory")
    y = np.asarray(y, dtype=float)
    path = y.reshape(y.shape[0], -1, 2)
    goal = _points(yd)
    colours = [_colour(s) for s in range(path.shape[1])]
    fig, ax = _subplots(size=(5.0, 4.6))
    _image_axes(ax, width, height)
    for s in range(path.shape[1]):
        ax.plot(path[:, s, 0], path[:, s, 1], color=colours[s], lw=1.5)
        ax.plot(*path[0, s], "o", mfc="none", mec=colours[s], ms=9, mew=1.8)
        ax.plot(*goal[s], "s", color=colours[s], mec="black", mew=0.6, ms=7)
    if path.shape[1] > 1:
        avoid = np.concatenate([path.reshape(-1, 2), goal])
        _number_points(ax, path[0], colours, width, height, avoid)
        _number_points(ax, goal, colours, width, height, avoid)
    _legend_below(ax, _marker_handles(path=True), ncol=3)
    ax.set_title("Image-plane trajectory")
    return fig


#: How `plot_parameters` normalizes a parameter: its own truth, or for a true value of 0
#: (the axis label names the rules used by the drawn panels).
_REFERENCE_NOTES = {
    "initial": r"$\theta_i = 0$: divided by $|\hat\theta_i(0)|$",
    "vector": r"$\theta_i = 0$: divided by $\|\theta\|_\infty$",
    "fallback": r"$\theta_i = \hat\theta_i(0) = 0$: divided by $\|\theta\|_\infty$",
}


def _parameter_references(theta, theta_hat0, zero_reference):
    """Per-parameter normalizers of `plot_parameters` and how each was chosen.

    Returns ``(reference (m,), kind (m,) of str)``: ``kind`` is ``"truth"`` (divided by
    ``|theta_i|``), ``"initial"`` (``|theta_hat_i(0)|``), ``"vector"`` (``max_j |theta_j|``),
    ``"fallback"`` (``max_j |theta_j|``, since ``theta_hat_i(0)`` is 0 as well) or
    ``"value"`` (a given number).
    """
    theta, theta_hat0 = np.asarray(theta, float), np.asarray(theta_hat0, float)
    vector_scale = float(np.abs(theta).max()) if theta.size else 0.0
    vector_scale = vector_scale if vector_scale > 0 else 1.0
    reference = np.abs(theta).astype(float)
    kind = np.full(theta.size, "truth", dtype=object)
    zero = reference == 0
    if isinstance(zero_reference, str):
        if zero_reference == "initial":
            initial = zero & (np.abs(theta_hat0) > 0)
            reference[initial] = np.abs(theta_hat0[initial])
            kind[initial] = "initial"
            reference[zero & ~initial] = vector_scale
            kind[zero & ~initial] = "fallback"
        elif zero_reference == "vector":
            reference[zero] = vector_scale
            kind[zero] = "vector"
        else:
            raise ValueError(
                f"zero_reference must be 'initial', 'vector' or a positive number, "
                f"not {zero_reference!r}"
            )
    else:
        value = float(zero_reference)
        if not value > 0:
            raise ValueError(f"zero_reference must be positive, not {zero_reference!r}")
        reference[zero] = value
        kind[zero] = "value"
    return reference, kind


def _reference_note(kinds, zero_reference):
    """The axis-label note for the normalizers of the drawn panels (``""`` if none is 0)."""
    notes = []
    for name in ("initial", "vector", "fallback"):
        if name in kinds:
            notes.append(_REFERENCE_NOTES[name])
    if "value" in kinds:
        notes.append(rf"$\theta_i = 0$: divided by {float(zero_reference):g}")
    return "\n".join(notes)


def _check_length(name, values, m):
    if values is not None and len(values) != m:
        raise ValueError(f"{name}: expected {m} entries (one per parameter), got {len(values)}")


def select_parameters(theta, theta_hat, identifiable=None, count=8):
    """Pick the ``count`` parameters whose estimates moved most relative to their truth.

    The rule (say it where the panels are shown): among the identifiable parameters with
    a nonzero true value, the ``count`` largest relative moves
    ``max_t |theta_hat_i(t) - theta_hat_i(0)| / |theta_i|``. If fewer than ``count``
    qualify, the identifiable parameters with true value 0 follow, by their move
    relative to ``max_j |theta_j|``, then the others in index order. Ties keep index
    order.

    Parameters
    ----------
    theta : array_like, shape (m,)
        True parameters.
    theta_hat : array_like, shape (T, m)
        Estimates along the run.
    identifiable : array_like of bool, shape (m,), optional
        ``False`` for parameters that can never be identified (e.g. an identically zero
        regressor column, `identifiable_columns`); default all ``True``.
    count : int, optional

    Returns
    -------
    ndarray of int
        0-based indices, ascending (the panels keep the parameters' order); pass them
        as ``indices`` to `plot_parameters`.
    """
    theta = np.ravel(np.asarray(theta, dtype=float))
    m = theta.size
    theta_hat = np.asarray(theta_hat, dtype=float).reshape(-1, m)
    usable = np.ones(m, bool) if identifiable is None else np.ravel(identifiable).astype(bool)
    _check_length("identifiable", usable, m)
    move = np.abs(theta_hat - theta_hat[:1]).max(axis=0)
    scale = float(np.abs(theta).max()) or 1.0
    nonzero = usable & (theta != 0)
    zero_truth = usable & (theta == 0)
    relative = np.where(theta != 0, move / np.where(theta != 0, np.abs(theta), 1.0), 0.0)
    order = list(np.flatnonzero(nonzero)[np.argsort(-relative[nonzero], kind="stable")])
    order += list(np.flatnonzero(zero_truth)[np.argsort(-move[zero_truth] / scale, kind="stable")])
    order += list(np.flatnonzero(~usable))
    return np.sort(np.array(order[: max(int(count), 0)], dtype=int))


def identifiable_columns(W, rtol=1e-12):
    """Mask of the columns of a stacked regressor that are not identically zero.

    A parameter whose column is zero in every frame (e.g. ``Omega_i3 x_3`` of the 3-DOF
    arm, see `vslib.points`) never enters the projection, so it can never be identified.

    Parameters
    ----------
    W : array_like, shape (..., m)
        Regressor rows (e.g. the ``W_p`` or ``W_l`` of many frames, stacked).
    rtol : float, optional
        Entries below ``rtol * max|W|`` count as zero.

    Returns
    -------
    ndarray of bool, shape (m,)
    """
    W = np.asarray(W, dtype=float)
    W = W.reshape(-1, W.shape[-1])
    largest = np.abs(W).max() if W.size else 0.0
    return np.any(np.abs(W) > rtol * largest, axis=0)


def plot_parameters(
    t,
    theta_hat,
    names=None,
    theta=None,
    ncols=6,
    *,
    identifiable=None,
    indices=None,
    zero_reference="initial",
    title=None,
):
    """Figs. 7 and 13: the estimates against the truth, on one scale shared by all panels.

    With the true ``theta``, each panel shows the relative error
    ``(theta_hat_i(t) - theta_i) / |theta_i|``: 0 (the dashed line) is the true value,
    -1 an estimate of 0, and every panel has the same y axis, so a reader can compare
    them. A true value of 0 has no size of its own: its error is divided by
    ``|theta_hat_i(0)|`` (``zero_reference="initial"``: its error starts at +-1), by
    ``max_j |theta_j|`` (``"vector"``) or by a given number; the axis label says which.
    Without ``theta`` the panels show ``(theta_hat_i(t) - theta_hat_i(0)) / |theta_hat_i(0)|``.

    Each panel's title gives the index (1-based), the name, the true value and how far
    the estimate ever moved on this scale (``max_t |theta_hat_i(t) - theta_hat_i(0)|``
    over the normalizer): no text lies inside the axes. Never-identifiable parameters
    (``identifiable`` False) have a grey panel and say so in the title.

    Parameters
    ----------
    t : array_like, shape (T,)
    theta_hat : array_like, shape (T, m)
        Estimates along the run (all parameters, or only those to draw if ``indices``
        is not given).
    names : sequence of str, optional
        One per parameter (e.g. ``feature.parameter_names()``); default ``theta1 ...``.
    theta : array_like, shape (m,), optional
        True values.
    ncols : int, optional
        Panels per row.
    identifiable : array_like of bool, shape (m,), optional
        ``False`` marks a parameter that can never be identified (a zero regressor
        column, `identifiable_columns`).
    indices : array_like of int, optional
        The parameters to draw (0-based, e.g. from `select_parameters`); default all.
    zero_reference : {"initial", "vector"} or float, optional
        Normalizer of the parameters whose true value is 0 (see above). For
        ``"initial"``, a parameter with ``theta_hat_i(0) = 0`` too is divided by
        ``max_j |theta_j|``.
    title : str, optional
        Figure title.

    Returns
    -------
    matplotlib.figure.Figure
        One axes per drawn parameter (unused grid cells are removed), each with the
        true-value line and the estimate (two lines), a shared y scale, and a figure
        legend below the panels.
    """
    t = np.asarray(t, dtype=float)
    theta_hat = np.asarray(theta_hat, dtype=float).reshape(t.size, -1)
    m = theta_hat.shape[1]
    names = list(names) if names is not None else [f"theta{i + 1}" for i in range(m)]
    _check_length("names", names, m)
    truth = None if theta is None else np.ravel(np.asarray(theta, dtype=float))
    _check_length("theta", truth, m)
    usable = np.ones(m, bool) if identifiable is None else np.ravel(identifiable).astype(bool)
    _check_length("identifiable", usable, m)
    shown = np.arange(m) if indices is None else np.ravel(np.asarray(indices, dtype=int))
    if shown.size == 0:
        raise ValueError("indices: no parameter to draw")
    if shown.min() < 0 or shown.max() >= m:
        raise ValueError(f"indices: expected 0-based indices below {m}, got {shown.tolist()}")
    if truth is None:
        reference, kind = _parameter_references(theta_hat[0], theta_hat[0], "vector")
        values = (theta_hat - theta_hat[:1]) / reference
        ylabel = r"$(\hat\theta_i(t) - \hat\theta_i(0))\,/\,|\hat\theta_i(0)|$"
        if np.any(kind[shown] != "truth"):
            ylabel += "\n" + r"$\hat\theta_i(0) = 0$: divided by $\|\hat\theta(0)\|_\infty$"
        default_title = "Estimated parameters: change relative to the initial estimate"
    else:
        reference, kind = _parameter_references(truth, theta_hat[0], zero_reference)
        values = (theta_hat - truth) / reference
        ylabel = r"relative error $(\hat\theta_i - \theta_i)\,/\,|\theta_i|$"
        note = _reference_note(set(kind[shown]), zero_reference)
        if note:
            ylabel += "\n" + note
        default_title = "Estimated parameters against the truth (0 = true value)"
    moved = np.abs(theta_hat - theta_hat[:1]).max(axis=0) / reference
    count = shown.size
    ncols = max(1, min(int(ncols), count))
    nrows = math.ceil(count / ncols)
    width = _PAPER_WIDTH.get() or 1.9 * ncols + 0.7
    # narrow panels (a journal column): the title's second line is split in two
    split = width / ncols < 1.5
    fig, axes = plt.subplots(
        nrows,
        ncols,
        figsize=(width, (1.05 if split else 1.3) * nrows + 1.2),
        sharex=True,
        sharey=True,
        squeeze=False,
        layout="constrained",
    )
    flat = axes.ravel()
    low = min(0.0, float(values[:, shown].min()))
    high = max(0.0, float(values[:, shown].max()))
    pad = 0.08 * (high - low) if high > low else 1.0
    for panel, i in enumerate(shown):
        ax = flat[panel]
        ax.axhline(0.0, color="black", ls="--", lw=0.9, zorder=3)  # visible over the estimate
        if usable[i]:
            ax.plot(t, values[:, i], color="C0", lw=1.4)
            detail = f"moved {moved[i]:.2g}"
        else:
            ax.set_facecolor("0.88")
            ax.plot(t, values[:, i], color="0.45", lw=1.2)
            detail = "never identifiable"
        if truth is not None:
            if truth[i] != 0:
                value = rf"$\theta$ = {truth[i]:.3g}"
            elif kind[i] == "fallback":
                value = r"$\theta = \hat\theta(0)$ = 0"
            else:
                value = r"$\theta$ = 0"
            detail = value + ("\n" if split else ", ") + detail
        ax.set_title(f"{i + 1}: {names[i]}\n{detail}", fontsize=5.5 if split else 6.5, pad=2)
        ax.tick_params(labelsize=6, pad=1)
        ax.ticklabel_format(axis="y", useOffset=False)
        ax.grid(alpha=0.25)
    flat[0].set_xlim(t[0], t[-1])
    flat[0].set_ylim(low - pad, high + pad)
    for ax in flat[count:]:
        ax.remove()
    for ax in flat[:count][-ncols:]:
        ax.xaxis.set_tick_params(labelbottom=True)
        ax.set_xlabel("time (s)", fontsize=7)
    fig.supylabel(ylabel, fontsize=8)
    heading = title or default_title
    # in a journal column the one-line title would be wider than the figure
    fig.suptitle(textwrap.fill(heading, 44) if _narrow() else heading, fontsize=10)
    handles = [
        Line2D([], [], color="C0", lw=1.4, label="estimate"),
        Line2D([], [], color="black", ls="--", lw=0.9, label="true value"),
    ]
    if not usable[shown].all():
        handles.append(
            Patch(fc="0.88", ec="0.6", label="never identifiable (zero regressor column)")
        )
    # what a title's "moved" means, as a legend entry without a mark
    moved_words = r"moved: $\max_t |\hat\theta_i(t) - \hat\theta_i(0)|$ on the panel's scale"
    handles.append(Line2D([], [], ls="none", label=moved_words))
    # one row where there is room; stacked in a journal column, which one row would overrun
    ncol = 1 if _narrow() else len(handles)
    fig.legend(handles=handles, loc="outside lower center", ncol=ncol, fontsize=7, frameon=False)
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
        scaled equally, so the path keeps its true shape; tick labels are absolute (no
        offset); the legend lies outside the axes.
    """
    path = 1e3 * np.asarray(positions, dtype=float).reshape(-1, 3)
    fig = plt.figure(figsize=_figsize(6.0, 4.5), layout="constrained")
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
        axis.set_major_formatter(ScalarFormatter(useOffset=False))
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8)
    ax.set_title("End-effector trajectory")
    return fig


def _equations(equations):
    """``(V, Vdot from the dynamics, Vdot predicted)`` labels as ``"(48)"`` strings."""
    labels = tuple(str(e).strip("() ") for e in equations)
    if len(labels) != 3:
        raise ValueError(
            f"equations: expected three labels (V, dV/dt, prediction), got {equations!r}"
        )
    return tuple(f"({e})" for e in labels)


def _plot_signed_log(ax, x, values, positive_label, negative_label, **style):
    """``values`` on a log axis: positive runs solid with ``positive_label``, the
    magnitude of negative runs dashed with ``negative_label``."""
    values = np.asarray(values, dtype=float)
    lines = _plot_positive(ax, x, values, label=positive_label, **style)
    lines += _plot_positive(ax, x, -values, label=negative_label, **(style | {"ls": "--"}))
    return lines


def _plot_rates(ax, t, Vdot, Vdot_predicted, labels):
    """``-dV/dt`` from the dynamics against the prediction, log scale."""
    v, rate, prediction = labels
    ax.set_yscale("log")
    Vdot, Vdot_predicted = np.asarray(Vdot, float), np.asarray(Vdot_predicted, float)
    _plot_positive(
        ax, t, -Vdot, label=f"−dV/dt from the dynamics {rate}", color="C1", lw=2.4, alpha=0.6
    )
    _plot_positive(
        ax,
        t,
        Vdot,
        label=f"dV/dt > 0 {rate} (should not happen)",
        color="C3",
        ls="none",
        marker="x",
        ms=4,
    )
    _plot_positive(
        ax,
        t,
        -Vdot_predicted,
        label=f"{prediction}: " + r"$\dot q^TK_1\dot q + \sum_j e_j^TK_3e_j$",
        color="black",
        ls="--",
        lw=1.0,
    )
    ax.set_ylabel("−dV/dt (log scale)")
    ax.grid(alpha=0.3, which="both")
    _legend_right(ax)


def plot_lyapunov(t, V, Vdot, Vdot_predicted, *, equations=POINT_EQUATIONS):
    """``V`` of Eq. (48) (Eq. (68) for a line) and its rate: (52) against (54), or (72)
    against (73) for a line. See `plot_lyapunov_terms` for the terms of ``V`` one by one.

    Parameters
    ----------
    t, V, Vdot, Vdot_predicted : array_like, shape (T,)
        As in `vslib.simulate.SimulationResult`.
    equations : tuple of three str, optional
        Labels of ``V``, of its rate from the dynamics and of the predicted rate:
        `POINT_EQUATIONS` ``("48", "52", "54")`` (default) or `LINE_EQUATIONS`
        ``("68", "72", "73")``.

    Returns
    -------
    matplotlib.figure.Figure
        Two axes, log scale: the decrease ``V(0) - V(t)`` (solid; an increase is drawn
        dashed as ``V(t) - V(0)``; ``V(0)`` is in the title, since the parameter term
        usually dwarfs the change); ``-dV/dt`` from the dynamics (thick) and the
        prediction (dashed). Legends lie outside the axes.
    """
    labels = _equations(equations)
    t = np.asarray(t, dtype=float)
    V = np.asarray(V, dtype=float)
    fig, (top, bottom) = _subplots(2, 1, size=(7.0, 5.0, 3.6), sharex=True)
    top.set_yscale("log")
    if V.size:
        _plot_signed_log(top, t, V[0] - V, "V(0) − V(t)", "V(t) − V(0) (increase)", color="C0")
    top.set_ylabel("change of V (log scale)")
    top.grid(alpha=0.3, which="both")
    start = f"V(0) = {V[0]:.4g}" if V.size else "no samples"
    top.set_title(f"Lyapunov function {labels[0]}: {start}")
    _legend_right(top)
    _plot_rates(bottom, t, Vdot, Vdot_predicted, labels)
    bottom.set_xlabel("time (s)")
    if t.size:
        bottom.set_xlim(t[0], t[-1])
    return fig


def plot_lyapunov_terms(
    t,
    kinetic,
    image_term,
    parameter_term,
    Vdot,
    Vdot_predicted,
    equations=POINT_EQUATIONS,
    *,
    image_label=None,
):
    """The terms of ``V`` (Eq. (48); (68) for a line) one by one, and its rate (52)
    against (54) ((72) against (73) for a line).

    ``V = q̇ᵀHq̇/2 + Σ_s cz_s Δy_sᵀBΔy_s/2 + ΔθᵀΓΔθ/2``: the parameter term is usually
    orders of magnitude larger than the others and nearly constant, so ``V(t) - V(0)``
    shows only its slow change. Here each term has its own line on a log axis, and the
    parameter term is drawn as its change ``V_θ(0) - V_θ(t)`` (its value at ``t = 0`` is
    in the title).

    Parameters
    ----------
    t : array_like, shape (T,)
    kinetic, image_term, parameter_term : array_like, shape (T,)
        The three terms, e.g. from `vslib.lyapunov.lyapunov_terms` (``"kinetic"``,
        ``"image"``, ``"parameter"``).
    Vdot, Vdot_predicted : array_like, shape (T,)
        The rate from the dynamics, (52) or (72), and the prediction, (54) or (73)
        (``result.Vdot``, ``result.Vdot_predicted``).
    equations : tuple of three str, optional
        Labels of ``V``, its rate and the prediction: `POINT_EQUATIONS` (default) or
        `LINE_EQUATIONS`. With the line's labels the image term reads
        ``|b| ΔnᵀBΔn/2``.
    image_label : str, optional
        Legend text of the image term, replacing the default.

    Returns
    -------
    matplotlib.figure.Figure
        Three axes, log scale: (a) the kinetic term, the image term, the decrease of
        the parameter term (solid; an increase dashed); (b) ``-dV/dt`` from the
        dynamics and the prediction; (c) ``|dV/dt - prediction|``. Samples at which a
        quantity is zero or negative are not drawn on a log axis (only a sign change is
        drawn, dashed or as crosses). Legends lie outside the axes.
    """
    labels = _equations(equations)
    line = labels == _equations(LINE_EQUATIONS)
    t = np.asarray(t, dtype=float)
    kinetic, image_term, parameter_term = (
        np.asarray(a, dtype=float) for a in (kinetic, image_term, parameter_term)
    )
    Vdot, Vdot_predicted = np.asarray(Vdot, float), np.asarray(Vdot_predicted, float)
    if image_label is None:
        image_label = (
            r"image term $\|b\|\,\Delta n^TB\,\Delta n/2$"
            if line
            else r"image term $\sum_s\ {}^{c}z_s\,\Delta y_s^TB\,\Delta y_s/2$"
        )
    fig, (terms, rates, gap) = _subplots(3, 1, size=(8.8, 7.6, 5.4), sharex=True)
    terms.set_yscale("log")
    _plot_positive(terms, t, kinetic, label=r"kinetic $\dot q^TH\dot q/2$", color="C0")
    _plot_positive(terms, t, image_term, label=image_label, color="C1")
    if parameter_term.size:
        _plot_signed_log(
            terms,
            t,
            parameter_term[0] - parameter_term,
            r"parameter term's decrease $V_\theta(0) - V_\theta(t)$",
            r"parameter term's increase $V_\theta(t) - V_\theta(0)$",
            color="C2",
        )
        start = rf"$V_\theta(0) = \Delta\theta^T\Gamma\Delta\theta/2$ = {parameter_term[0]:.4g}"
    else:
        start = "no samples"
    terms.set_ylabel("term of V (log scale)")
    terms.grid(alpha=0.3, which="both")
    terms.set_title(f"Terms of V {labels[0]}\n{start}")
    _legend_right(terms)
    _plot_rates(rates, t, Vdot, Vdot_predicted, labels)
    rates.set_title(f"Rate of V: {labels[1]} from the dynamics against {labels[2]}")
    gap.set_yscale("log")
    difference = np.abs(Vdot - Vdot_predicted)
    drawn = np.isfinite(difference) & (difference > 0)
    # round-off: points, not a line (a line would join samples across the exact zeros)
    gap.plot(
        t[drawn],
        difference[drawn],
        ls="none",
        marker=".",
        ms=3,
        color="C4",
        label=f"|{labels[1]} − {labels[2]}|",
    )
    gap.set_ylabel("difference (log scale)")
    gap.grid(alpha=0.3, which="both")
    exact = int(np.sum(Vdot == Vdot_predicted))
    scale = (
        f"\nat most {np.abs(Vdot - Vdot_predicted).max():.2g}; "
        f"|{labels[2]}| is up to {np.abs(Vdot_predicted).max():.2g}"
        if t.size
        else ""
    )
    gap.set_title(
        f"Difference {labels[1]} − {labels[2]}{scale}"
        + (f"\nequal at {exact} of {t.size} samples (not drawn)" if exact else "")
    )
    _legend_right(gap)
    gap.set_xlabel("time (s)")
    if t.size:
        gap.set_xlim(t[0], t[-1])
    return fig


def _run(value):
    """``(t, error, status)`` from ``(t, error)`` or ``(t, error, status)``."""
    if len(value) == 3:
        return value
    t, error = value
    return t, error, None


def plot_mode_comparison(results, threshold=1.0, *, title=None):
    """Image error norm (log scale) against time for several runs, with the 1 px line.

    Parameters
    ----------
    results : dict of str to tuple
        Label to ``(t (T,), error (T,) or (T, S))`` or ``(t, error, status)``; for
        several points the largest error is drawn. A run that stopped early simply ends
        early; its last sample is marked with a cross. A ``status`` other than
        ``"completed"`` is added to the label in words (`status_words`), and status
        codes written in a label (``"left_image"``) are replaced by their words.
    threshold : float, optional
        The dashed reference line (px), default 1 px, labelled ``"1 px"``.
    title : str, optional
        Default "Image error: continuous and sampled control".

    Returns
    -------
    matplotlib.figure.Figure
        One axes with one line per run, a cross per run, and the threshold line; the
        legend (a figure legend) below the axes.
    """
    fig, ax = _subplots(size=(7.0, 4.6))
    ax.set_yscale("log")
    for i, (label, value) in enumerate(results.items()):
        t, error, status = _run(value)
        t = np.asarray(t, dtype=float)
        error = np.asarray(error, dtype=float).reshape(t.size, -1).max(axis=1)
        text = _words(str(label))
        if status is not None and status != "completed":
            text += f" (stopped: {status_words(status)})"
        drawn = _plot_positive(ax, t, error, label=text, color=_colour(i))
        _mark_last_sample(ax, t, error, _colour(i))
        if not drawn:  # no positive sample: keep the run in the legend
            ax.plot([], [], color=_colour(i), label=text)
    _one_pixel(ax, threshold)
    ax.plot([], [], "x", color="0.3", ms=7, mew=2, label="last sample of a run")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("image error |Δy| (px, log scale)")
    ax.grid(alpha=0.3, which="both")
    # long run labels: below the axes, so the axes keep the figure's width
    if _narrow():
        _figure_legend_below(ax)  # in a journal column: columns and wrapping that fit it
    else:
        fig.legend(loc="outside lower center", ncol=2, fontsize=8, frameon=False)
    ax.set_title(title or "Image error: continuous and sampled control")
    return fig


def plot_singular_values(values, rtol=None, *, regressor="W_p"):
    """Singular values (log scale) of stacked regressors: ``W_p`` of Prop. 3 (points) or
    ``W_l`` (lines, Eq. (65)).

    Parameters
    ----------
    values : dict of str to array_like
        Label to the singular values of one stacked regressor (largest first), as
        returned by `vslib.checks.identifiability_rank`. Exact zeros are not drawn (a log
        axis has no place for them); the legend gives their count.
    rtol : float, optional
        Draw the rank threshold ``rtol * max`` of each set (dotted, same colour).
    regressor : str, optional
        The regressor's name in the title, as TeX: ``"W_p"`` (default) or ``"W_l"``.

    Returns
    -------
    matplotlib.figure.Figure
        One axes with one marker line per set (plus one threshold line per set); the
        legend outside the axes.
    """
    fig, ax = _subplots(size=(7.0, 3.6))
    for i, (label, sv) in enumerate(values.items()):
        sv = np.asarray(sv, dtype=float)
        index = np.arange(1, sv.size + 1)
        positive = sv > 0
        zeros = int(sv.size - np.count_nonzero(positive))
        # a log axis cannot show the zeros: the legend says how many there are
        shown = f"{label} ({zeros} of {sv.size} exactly 0, not drawn)" if zeros else label
        ax.semilogy(index[positive], sv[positive], "o-", color=_colour(i), ms=4, lw=1, label=shown)
        if rtol is not None and sv.size:
            # one threshold per set (rtol times its largest value), each named
            ax.axhline(
                rtol * sv[0], color=_colour(i), ls=":", lw=1.0, label=f"rank threshold, {label}"
            )
    if rtol is not None:
        # below the threshold lies round-off: do not spend the axis on it
        ax.set_ylim(bottom=max(ax.get_ylim()[0], 1e-9 * rtol))
    ax.set_xlabel("index")
    ax.set_ylabel("singular value (equilibrated)")
    ax.grid(alpha=0.3, which="both")
    _legend_right(ax)
    ax.set_title(f"Identifiability: singular values of the stacked ${regressor}$")
    return fig


# -- line features (Sec. V.C, Figs. 11-13) ----------------------------------------------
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
        One axes: the border and one line per image line that crosses the image; the
        legend below the image.
    """
    fig, ax = _subplots(size=(5.0, 4.6))
    _image_axes(ax, width, height)
    _draw_image_line(ax, np.ravel(n0), width, height, color="C0", lw=2.0, label="initial")
    _draw_image_line(
        ax, np.ravel(nd), width, height, color="black", ls="--", lw=1.8, label="desired"
    )
    if n_estimated is not None:
        drawn = _draw_image_line(
            ax,
            np.ravel(n_estimated),
            width,
            height,
            color="C3",
            ls=":",
            lw=1.5,
            label="initial estimate's prediction",
        )
        if drawn is None:  # say so rather than leave it out silently
            ax.plot(
                [],
                [],
                color="C3",
                ls=":",
                lw=1.5,
                label="initial estimate's prediction (outside the image)",
            )
    _legend_below(ax, ncol=3)
    ax.set_title("Initial and desired image lines")
    return fig


def plot_normal_error(t, n, nd, angle_deg=None, offset_px=None, *, threshold_px=1.0):
    """Fig. 12: the errors of the normal vector ``Δn = n - n_d`` (three components), and,
    when given, the line's offset (px) and angle (deg) errors, each on its own log axes.

    On separate log axes the reader sees which of offset and angle converges faster
    (the slope of each line), and the offset against the dashed 1 px line.

    Parameters
    ----------
    t : array_like, shape (T,)
    n : array_like, shape (T, 3)
        Image-line normals along the run.
    nd : array_like, shape (3,)
        Desired normal.
    angle_deg, offset_px : array_like, shape (T,), optional
        Angle and offset errors of the image line (e.g. from
        `vslib.imagelines.line_errors`); their magnitudes are drawn.
    threshold_px : float, optional
        The dashed reference line of the offset axes (px), default 1 px.

    Returns
    -------
    matplotlib.figure.Figure
        ``axes[0]``: a zero line and the three components of ``Δn`` (linear, as in the
        paper); then, for each of ``offset_px`` and ``angle_deg`` given, one log axes
        with ``|offset|`` and the 1 px line, or ``|angle|``. Legends lie outside.
    """
    t = np.asarray(t, dtype=float)
    error = np.asarray(n, dtype=float).reshape(t.size, 3) - np.ravel(nd)[None, :]
    extra = [a for a in (offset_px, angle_deg) if a is not None]
    fig, axes = _subplots(
        1 + len(extra),
        1,
        size=(7.0, 3.2 + 2.2 * len(extra), 2.2 + 1.4 * len(extra)),
        sharex=True,
        squeeze=False,
    )
    ax = axes[0, 0]
    ax.axhline(0.0, color="0.6", lw=0.8)
    largest = float(np.abs(error).max()) if error.size else 0.0
    exponent = int(math.floor(math.log10(largest))) if largest > 0 else 0
    exponent = exponent if abs(exponent) >= 3 else 0  # the scale goes into the label
    for i in range(3):
        ax.plot(t, error[:, i] / 10.0**exponent, color=_colour(i), label=f"Δn{i + 1}")
    ax.set_ylabel("normal error Δn" + (rf" ($\times 10^{{{exponent}}}$)" if exponent else ""))
    ax.ticklabel_format(axis="y", style="plain", useOffset=False)
    ax.grid(alpha=0.3)
    _legend_right(ax)
    ax.set_title(r"Errors of the normal vector $\Delta n = n - n_d$")
    row = 1
    if offset_px is not None:
        offset = axes[row, 0]
        offset.set_yscale("log")
        magnitude = np.abs(np.asarray(offset_px, dtype=float))
        _plot_positive(offset, t, magnitude, label="|offset error|", color="C0")
        _one_pixel(offset, threshold_px)
        _mark_within(offset, t, magnitude, threshold_px)
        offset.set_ylabel("|offset error| (px)")
        offset.set_title("Offset of the image line at the image centre")
        offset.grid(alpha=0.3, which="both")
        _legend_right(offset)
        row += 1
    if angle_deg is not None:
        angle = axes[row, 0]
        angle.set_yscale("log")
        _plot_positive(
            angle, t, np.abs(np.asarray(angle_deg, dtype=float)), label="|angle error|", color="C3"
        )
        angle.set_ylabel("|angle error| (deg)")
        angle.set_title("Angle of the image line")
        angle.grid(alpha=0.3, which="both")
        _legend_right(angle)
    axes[-1, 0].set_xlabel("time (s)")
    if t.size:
        axes[-1, 0].set_xlim(t[0], t[-1])
    return fig


def plot_line_trajectory(n, nd, width, height, count=8):
    """The image line along a run: ``count`` snapshots coloured from the start (dark
    purple) to the end (yellow, viridis), and the goal (dashed, black).

    Parameters
    ----------
    n : array_like, shape (T, 3)
        Image-line normals along the run.
    nd : array_like, shape (3,)
    width, height : float
        Image size (px).
    count : int, optional
        Number of snapshots, evenly spaced in samples.

    Returns
    -------
    matplotlib.figure.Figure
        One axes: the border, the snapshots that cross the image and the goal; the
        legend below the image.
    """
    normals = np.asarray(n, dtype=float).reshape(-1, 3)
    fig, ax = _subplots(size=(5.0, 4.6))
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
    _legend_below(ax, ncol=3)
    ax.set_title("Image line along the run")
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


# -- identifiability (notebook 08) -----------------------------------------------------
def plot_stored_ranks(ranks, generic):
    """Rank of the stored frames per frame policy and experiment, against the generic rank.

    Parameters
    ----------
    ranks : dict of str to dict of str to int
        Experiment to policy to the rank its stored frames reach
        (`vslib.identification.RankCertificate.rank_stored`).
    generic : dict of str to int
        Experiment to its generic rank (drawn as a black bar edge).

    Returns
    -------
    matplotlib.figure.Figure
    """
    experiments = list(ranks)
    policies = sorted({p for values in ranks.values() for p in values})
    fig, ax = _subplots(size=(7.0, 3.6))
    width = 0.8 / max(len(policies), 1)
    for i, policy in enumerate(policies):
        x = np.arange(len(experiments)) + (i - (len(policies) - 1) / 2) * width
        values = [ranks[e].get(policy, 0) / generic[e] for e in experiments]
        ax.bar(x, values, width=width, color=_colour(i), label=f"policy {policy}")
    ax.axhline(1.0, color="0.1", lw=1.2, ls="--", label="generic rank")
    ax.set_xticks(np.arange(len(experiments)))
    ax.set_xticklabels([f"{e}\n(generic {generic[e]})" for e in experiments])
    ax.set_ylabel("stored rank / generic rank")
    ax.set_ylim(0, 1.1)
    ax.grid(alpha=0.3, axis="y")
    _legend_right(ax)
    ax.set_title("Rank of the stored frames, by frame policy")
    return fig


def plot_reprojection_along(curves, threshold=1.0):
    """Reprojection error (px, log scale) of the estimated model on held-out poses.

    Parameters
    ----------
    curves : dict of str to tuple
        Label to ``(t, median, worst)`` (`vslib.identification.reprojection_along`): the
        median over the poses drawn solid, the worst dashed, in one colour per label.
    threshold : float
        The dashed reference line (px).

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig, ax = _subplots(size=(7.0, 3.8))
    for i, (label, (t, median, worst)) in enumerate(curves.items()):
        _plot_positive(
            ax,
            t,
            np.where(np.isfinite(median), median, np.nan),
            label=label,
            color=_colour(i),
            lw=1.6,
        )
        _plot_positive(
            ax, t, np.where(np.isfinite(worst), worst, np.nan), color=_colour(i), lw=1.0, ls="--"
        )
    ax.set_yscale("log")
    _one_pixel(ax, threshold)
    handles = ax.get_legend_handles_labels()[0]
    handles += [
        Line2D([], [], color="0.4", lw=1.6, label="median over poses"),
        Line2D([], [], color="0.4", lw=1.0, ls="--", label="worst pose"),
    ]
    ax.set_xlabel("time (s)")
    ax.set_ylabel("reprojection error (px)")
    ax.grid(alpha=0.3, which="both")
    _legend_right(ax, handles)
    ax.set_title("Estimated camera model on held-out poses")
    return fig


def plot_identifiable_error(curves):
    """Relative error of the identifiable parameter combinations against time.

    Parameters
    ----------
    curves : dict of str to tuple
        Label to ``(t, error)`` (`vslib.identification.identifiable_error_along`: the
        relative projection error ``|W dtheta| / |W theta|`` on generic frames).

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig, ax = _subplots(size=(7.0, 3.4))
    for i, (label, (t, error)) in enumerate(curves.items()):
        _plot_positive(ax, t, error, label=label, color=_colour(i), lw=1.4)
    ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel(r"$|W_g\,\delta\theta| \,/\, |W_g\,\theta|$ (generic frames)")
    ax.grid(alpha=0.3, which="both")
    _legend_right(ax)
    ax.set_title("Error of the identifiable parameter combinations")
    return fig


# -- sweeps (notebook 07) ---------------------------------------------------------------
#: Axis labels of the uncertain quantities of a sweep (`vslib.sweeps.UNCERTAINTIES`).
SWEEP_AXIS_LABELS = {
    "intrinsics_pct": "error of each intrinsic of K̂ (%)",
    "T_hat_rotation_deg": "rotation of T̂ (deg)",
    "x_hat_offset_m": "offset of x̂ (m)",
    "mount_rotation_deg": "rotation of the true mount (deg)",
    "mount_translation_m": "offset of the true mount (m)",
    "feature_offset_m": "offset of the true feature (m)",
    "joint_offset_rad": "offset of q(0) (rad, norm)",
}


#: Line styles of successive controllers of a sweep (their curves often coincide).
_VARIANT_STYLES = (
    {"ls": "-", "marker": "o", "lw": 2.4, "ms": 5},
    {"ls": "--", "marker": "s", "lw": 1.8, "ms": 4},
    {"ls": ":", "marker": "^", "lw": 1.8, "ms": 4},
    {"ls": "-.", "marker": "v", "lw": 1.2, "ms": 3},
)


def _variant_style(i, markers=True):
    style = dict(_VARIANT_STYLES[i % len(_VARIANT_STYLES)], color=_colour(i))
    if not markers:
        style.pop("marker")
        style.pop("ms")
    return style


def _finite_pairs(x, y):
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    keep = np.isfinite(x) & np.isfinite(y)
    return x[keep], y[keep]


def plot_success_by_size(curves, *, title="Success rate against the size of each uncertainty"):
    """The region of attraction along each axis: success rate against the size of one
    uncertainty, one panel per quantity, one line per controller, each rate with a bar of
    its `vslib.checks.CONFIDENCE` Wilson interval (`vslib.checks.wilson_interval`); the
    controllers' points are set a little apart in each bin, so that equal rates keep
    their bars apart. The title's second line gives the level and the fewest and most
    runs in a bin.

    Parameters
    ----------
    curves : dict
        Quantity name (`SWEEP_AXIS_LABELS`) -> controller label -> ``(centres, rate,
        count)`` of `vslib.sweeps.success_by_size` (bins without runs, NaN, are not
        drawn).
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    names = list(curves)
    if not names or not any(curves[name] for name in names):
        raise ValueError("curves: no quantity with a controller's curve: nothing to draw")
    ncols = min(4, max(1, len(names)))
    nrows = max(1, math.ceil(len(names) / ncols))
    fig, axes = _grid(nrows, ncols, 3.0, 2.6, bottom=0.9, top=0.7, wspace=0.15, sharey=True)
    labels, counts = [], []
    for ax, name in zip(axes.ravel(), names, strict=False):
        per_label = curves[name]
        for i, (label, (centres, rate, count)) in enumerate(per_label.items()):
            centres, rate, count = (np.asarray(a, dtype=float) for a in (centres, rate, count))
            full = (count > 0) & np.isfinite(rate)
            # each controller's points a little aside, so that equal rates keep apart bars
            width = float(np.min(np.diff(centres))) if centres.size > 1 else 0.0
            x = centres[full] + (i - 0.5 * (len(per_label) - 1)) * 0.06 * width
            y = rate[full]
            low, high = wilson_interval(np.round(y * count[full]), count[full])
            ax.errorbar(
                x, y, yerr=[y - low, high - y], fmt="none", ecolor=_colour(i),
                elinewidth=0.9, capsize=2.0, alpha=0.7,
            )  # fmt: skip
            ax.plot(x, y, label=label, **_variant_style(i))
            counts.extend(int(c) for c in count[full])
            if label not in labels:
                labels.append(label)
        ax.set_ylim(-0.03, 1.03)
        ax.set_xlabel(SWEEP_AXIS_LABELS.get(name, name.replace("_", " ")), fontsize=8)
        ax.xaxis.set_major_locator(MaxNLocator(4))
        ax.grid(alpha=0.3)
    for ax in axes[:, 0]:
        ax.set_ylabel("success rate")
    for ax in axes.ravel()[len(names) :]:
        ax.set_axis_off()
    handles = [Line2D([], [], **_variant_style(i)) for i in range(len(labels))]
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), frameon=False)
    per_bin = f"{min(counts)}-{max(counts)}" if counts and min(counts) < max(counts) else None
    per_bin = per_bin or (f"{counts[0]}" if counts else "no")
    fig.suptitle(
        f"{title}\nbars: {100 * CONFIDENCE:g} % interval of each rate (Wilson);"
        f" {per_bin} runs per bin"
    )
    return fig


def _grid(
    nrows, ncols, width, height, *, bottom, top=0.8, left=0.75, right=0.15, wspace=0.35, **kwargs
):
    """Panels of ``width x height`` in with fixed margins (in): a legend below, a title
    above. The sweep figures lay themselves out (constrained layout costs more than the
    drawing for many small panels); `_figsize` still applies."""
    size = (width * ncols + left + right, height * nrows + bottom + top)
    fig, axes = plt.subplots(nrows, ncols, figsize=_figsize(*size), squeeze=False, **kwargs)
    w, h = fig.get_size_inches()
    fig.subplots_adjust(
        left=left / w, right=1 - right / w, bottom=bottom / h, top=1 - top / h,
        wspace=wspace, hspace=0.55,
    )  # fmt: skip
    return fig, axes


def _panels(count, width, height, *, bottom=1.0):
    """A row of ``count`` panels (`_grid`) and their axes, flat."""
    fig, axes = _grid(1, count, width, height, bottom=bottom)
    return fig, list(axes.ravel())


def plot_time_to_tolerance(panels, *, threshold=1.0, duration=None, deadline=None, title=None):
    """The distribution of the time to reach the tolerance: for each controller the
    fraction of the runs that started whose error stays below ``threshold`` from time
    ``t`` on (an empirical distribution that ends at the fraction that got there).

    Parameters
    ----------
    panels : dict
        Panel title (an experiment) -> controller label -> ``(time_to_1px_s of the runs
        that got below, number of runs that started)`` (`vslib.sweeps.times_to_tolerance`).
    threshold : float or dict
        The tolerance (px), for the axis label; a dict gives one per panel.
    duration : float or dict, optional
        The simulated time (s), the right end of the axis; a dict gives one per panel.
    deadline : float or dict, optional
        The latest time of a success (``success_deadline_s`` of a sweep's summary): a
        dashed line, so that the runs to its right, which got below the tolerance too late
        to count, are told apart; a dict gives one per panel.
    title : str, optional
    """
    fig, axes = _panels(len(panels), 4.0, 3.6, bottom=1.2)
    labels = []
    for ax, (name, times) in zip(axes, panels.items(), strict=True):
        tolerance = threshold[name] if isinstance(threshold, dict) else threshold
        end_time = duration.get(name) if isinstance(duration, dict) else duration
        for i, (label, (values, started)) in enumerate(times.items()):
            values = np.sort(np.asarray(values, dtype=float)[np.isfinite(values)])
            if started <= 0:
                continue
            fraction = np.arange(1, values.size + 1) / started
            end = end_time if end_time else (values[-1] if values.size else 0.0)
            x = np.concatenate([[0.0], values, [end]])
            y = np.concatenate([[0.0], fraction, fraction[-1:] if values.size else [0.0]])
            ax.step(x, y, where="post", **_variant_style(i, markers=False))
            if label not in labels:
                labels.append(label)
        latest = deadline.get(name) if isinstance(deadline, dict) else deadline
        if latest is not None:
            ax.axvline(latest, color="0.3", ls="--", lw=1.0)
        if end_time:
            ax.set_xlim(0.0, end_time)
        ax.set_ylim(0.0, 1.02)
        ax.set_xlabel(f"time from which the error stays below {tolerance:g} px (s)", fontsize=8)
        ax.set_ylabel("fraction of the runs that started")
        ax.grid(alpha=0.3)
        ax.set_title(name)
    handles = [Line2D([], [], **_variant_style(i, markers=False)) for i in range(len(labels))]
    if deadline is not None:
        handles.append(Line2D([], [], color="0.3", ls="--", lw=1.0))
        labels = [*labels, "latest time of a success"]
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), frameon=False)
    fig.suptitle(title or "Time to reach the tolerance")
    return fig


def plot_status_counts(panels, *, title="How the runs ended"):
    """Failure modes: the number of runs of each status (in words, `STATUS_WORDS`; a
    draw that gave no valid experiment is "not started"), per controller, as bars.

    Parameters
    ----------
    panels : dict
        Panel title (an experiment) -> controller label -> status -> number of runs
        (``status_counts`` of a sweep's summary).
    """
    statuses = []
    for counts in panels.values():
        for per_status in counts.values():
            statuses += [s for s in per_status if s not in statuses]
    most = max((len(counts) for counts in panels.values()), default=1)
    fig, axes = _grid(1, len(panels), 3.2, 0.6 + 0.16 * most * max(1, len(statuses)),
                      bottom=1.1, left=1.4, wspace=0.75)  # fmt: skip
    axes = list(axes.ravel())
    height = 0.8 / max(1, len(statuses))
    for ax, (name, counts) in zip(axes, panels.items(), strict=True):
        labels = list(counts)
        rows = np.arange(len(labels))
        for j, status in enumerate(statuses):
            values = [counts[label].get(status, 0) for label in labels]
            offset = (j - (len(statuses) - 1) / 2) * height
            ax.barh(rows + offset, values, height=height, color=_colour(j))
        ax.set_yticks(rows, labels)
        ax.invert_yaxis()
        ax.set_xlabel("number of runs")
        ax.grid(alpha=0.3, axis="x")
        ax.set_title(name)
    handles = [Patch(color=_colour(j)) for j in range(len(statuses))]
    words = [status_words(status) for status in statuses]
    ncol = min(3, max(1, len(statuses)))
    fig.legend(handles, words, loc="lower center", ncol=ncol, frameon=False)
    fig.suptitle(title)
    return fig


def _plain_log_ticks(axis, fine=False):
    """1-2-5 ticks in plain numbers on a log axis that spans less than two decades, where
    matplotlib labels every minor tick and the labels overlap on a narrow panel (over
    more decades its own labels of the powers of ten are the better ones); ``fine``: every
    digit, 1-9, for an axis within one decade, where 1-2-5 leaves one or two labels."""
    subs = tuple(float(digit) for digit in range(1, 10)) if fine else (1.0, 2.0, 5.0)
    axis.set_major_locator(LogLocator(subs=subs))
    axis.set_major_formatter(FuncFormatter(lambda value, _: f"{value:g}"))
    axis.set_minor_formatter(NullFormatter())


def plot_reprojection_change(panels, *, title="Does the estimated model improve?"):
    """How the reprojection error of the estimate changed over each run: the ratio of the
    error at the end to the error at the start (median over held-out poses, log scale)
    against the error at the start (px, log scale), one colour per controller; below the
    line at 1 the model improved. Runs whose error is not finite (a model that puts the
    feature behind its camera) are counted in the legend, not drawn. The first controller's
    markers are filled, the others' hollow, so that runs that coincide show both.

    Parameters
    ----------
    panels : dict
        Panel title (an experiment) -> controller label -> ``(start (R,), end (R,))``
        (`vslib.sweeps.reprojection_pairs`).

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig, axes = _panels(len(panels), 4.0, 3.8, bottom=1.9)
    for ax, (name, pairs) in zip(axes, panels.items(), strict=True):
        ratios, starts = [], []
        for i, (label, (start, end)) in enumerate(pairs.items()):
            start, end = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
            keep = np.isfinite(start) & np.isfinite(end) & (start > 0) & (end > 0)
            better = int(np.sum(end[keep] < start[keep]))
            dropped = int(np.sum(~keep))
            extra = f", {dropped} not finite" if dropped else ""
            text = f"{label}: {better} of {int(keep.sum())} improved{extra}"
            marker = _VARIANT_STYLES[i % len(_VARIANT_STYLES)]["marker"]
            ratio = end[keep] / start[keep]
            # the first variant filled, the others hollow: where two runs coincide, both show
            face = _colour(i) if i == 0 else "none"
            ax.scatter(start[keep], ratio, s=9, alpha=0.5, facecolors=face,
                       edgecolors=_colour(i), marker=marker, label=text)  # fmt: skip
            ratios += list(ratio)
            starts += list(start[keep])
        ax.axhline(1.0, ls="--", color="0.4", lw=1, label="no change (below: improved)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        if starts and max(starts) < 100.0 * min(starts):
            _plain_log_ticks(ax.xaxis)
        if ratios and max(ratios) < 100.0 * min(ratios):
            _plain_log_ticks(ax.yaxis, fine=max(ratios) < 10.0 * min(ratios))
        ax.set_xlabel("reprojection error at the start (px)")
        ax.set_ylabel("error at the end / error at the start")
        ax.grid(alpha=0.3, which="both")
        ax.set_title(name)
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.18), fontsize=7, frameon=False)
    fig.suptitle(title + " (median over held-out poses)")
    return fig


# -- multi-rate timing (notebook 06) ----------------------------------------------------
#: Colours of the loops of `vslib.multirate.timing_study` (a reading in pybullet takes
#: the colour of the same loop in the exact plant, dashed).
_READING_COLOURS = {
    "continuous": 0,
    "full_hold_literal": 1,
    "hybrid_15ms": 2,
    "hybrid_10ms": 3,
    "full_hold_rescaled": 4,
    "rescaled": 4,
    "hybrid_15ms_analog": 5,
    "hybrid_10ms_analog": 6,
    "hybrid_15ms_scaled": 9,
}


def _seconds_text(value):
    return "never" if value is None else f"{value:.3g} s"


def _reading_label(name, record):
    """A reading's legend text: its label, its status in words, when it stays below 1 px."""
    label = record.get("label") or record.get("description") or _words(str(name))
    below = record.get("time_to_1px_s")
    when = "never below 1 px" if below is None else f"< 1 px from {_seconds_text(below)}"
    return f"{label} ({status_words(record.get('status'))}; {when})"


def plot_timing_readings(study, threshold=1.0, *, title=None):
    """Image error (worst point, px, log scale) against time for the readings of the
    paper's timing (`vslib.multirate.timing_study`): the paper's gains as printed in the
    top panel, the rescaled gains (``gain_scale`` other than 1) in the bottom one, on the
    same axes' ranges.

    Parameters
    ----------
    study : dict
        Reading name to a record with arrays ``t``, ``image_error`` and ``status``,
        ``time_to_1px_s`` and optionally ``label`` (the legend text; default the
        ``description``, then the name) and ``gain_scale`` (default 1: the literal
        gains); None entries are skipped. Names starting with ``pybullet_`` are dashed,
        in the colour of the same loop in the exact plant.
    threshold : float, optional
        The dashed reference line (px).
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
        One axes per kind of gains present (literal, rescaled), one line per reading, a
        cross at the last sample of a run that stopped; each label carries the status in
        words and the time to 1 px; each panel's legend is below it.
    """
    records = [(i, name, r) for i, (name, r) in enumerate(study.items()) if r is not None]
    groups = [
        ("(a) the paper's gains, as printed", [e for e in records if _literal(e[2])]),
        (
            "(b) every gain rescaled (the factor in each label)",
            [e for e in records if not _literal(e[2])],
        ),
    ]
    groups = [(heading, group) for heading, group in groups if group] or [("", [])]
    rows = len(groups)
    size = (7.5, 1.0 + 3.6 * rows, 1.0 + 4.6 * rows)  # a column: room for wrapped labels
    fig, axes = _subplots(rows, 1, size=size, sharex=True, sharey=True, squeeze=False)
    for ax, (heading, group) in zip(axes[:, 0], groups, strict=True):
        ax.set_yscale("log")
        any_stopped = False
        for i, name, record in group:
            t = np.asarray(record["t"], dtype=float)
            error = np.asarray(record["image_error"], dtype=float).reshape(t.size, -1).max(axis=1)
            label = _reading_label(name, record)
            colour = _colour(_READING_COLOURS.get(str(name).removeprefix("pybullet_"), i))
            style = {"ls": "--"} if str(name).startswith("pybullet") else {}
            if not _plot_positive(ax, t, error, label=label, color=colour, **style):
                ax.plot([], [], color=colour, label=label, **style)
            stopped = record.get("simulator_status", record.get("status")) not in (
                "completed",
                None,
            )
            marked = _mark_last_sample(ax, t, error, colour, mark=stopped)
            any_stopped = any_stopped or (stopped and marked)
        _one_pixel(ax, threshold)
        if any_stopped:
            ax.plot(
                [], [], "x", color="0.3", ms=7, mew=2, label="last sample of a run that stopped"
            )
        ax.set_ylabel("image error |Δy| (px, log)")
        ax.grid(alpha=0.3, which="both")
        ax.set_title(heading, loc="left", fontsize=10)
        if ax is not axes[-1, 0]:  # no tick labels under it (shared x): its legend there
            _legend_below(ax, ncol=1)
        elif _narrow():
            _figure_legend_below(ax)
        else:
            fig.legend(
                handles=ax.get_legend_handles_labels()[0],
                loc="outside lower center",
                fontsize=8,
                frameon=False,
            )
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(title or "Image error under each reading of the paper's timing")
    return fig


def _literal(record):
    return float(record.get("gain_scale", 1.0)) == 1.0


def _joint_loop_words(joint_period):
    if joint_period is None:
        return "whole law held at the camera period"
    if joint_period == 0:
        return "joint loop in continuous time"
    return f"joint loop every {joint_period * 1e3:g} ms"


_UNSTABLE_LEVEL = 0.25  # a light grey of the "Greys" colour map
_UNSTABLE_FILL = plt.get_cmap("Greys")(_UNSTABLE_LEVEL)
_UNSTABLE_EDGE = "#ff7f0e"


def plot_stability_chart(chart, *, title=None):
    """The largest stable visual-gain scale of the linearized multi-rate loop over the
    damping ``K1`` and the camera period (`vslib.multirate.stability_chart`).

    Colour: ``log10`` of the largest stable scale of ``B`` (and ``K3``, ``Gamma``);
    grey: the joint loop alone is unstable (no visual gain is stable); the orange
    contour: the scale ``chart["visual_scale"]`` (the configured gains); markers: the
    chart's marked points (filled: stable at their own scale, open: unstable).

    Returns
    -------
    matplotlib.figure.Figure
    """
    K1 = np.asarray(chart["K1"], dtype=float)
    periods_ms = 1e3 * np.asarray(chart["periods"], dtype=float)
    scale = np.asarray(chart["max_visual_scale"], dtype=float)
    fig, ax = _subplots(size=(7.5, 4.8))
    positive = scale > 0
    shown = np.where(positive, np.log10(np.where(positive, scale, 1.0)), np.nan).T
    mesh = None
    if np.any(positive):
        mesh = ax.pcolormesh(K1, periods_ms, shown, shading="nearest", cmap="viridis")
        cbar = fig.colorbar(mesh, ax=ax)
        cbar.set_label("log10 of the largest stable visual-gain scale")
        level = math.log10(float(chart["visual_scale"]))
        if K1.size > 1 and periods_ms.size > 1 and np.nanmin(shown) < level < np.nanmax(shown):
            ax.contour(
                K1,
                periods_ms,
                np.ma.masked_invalid(shown),
                levels=[level],
                colors=_UNSTABLE_EDGE,
                linewidths=2.0,
            )
            configured = f"largest scale = {chart['visual_scale']:g} (the gains as configured)"
            ax.plot([], [], color=_UNSTABLE_EDGE, lw=2.0, label=configured)
    if np.any(~positive):
        unstable = np.where(positive, np.nan, _UNSTABLE_LEVEL).T
        ax.pcolormesh(K1, periods_ms, unstable, shading="nearest", cmap="Greys", vmin=0, vmax=1)
    for i, mark in enumerate(chart.get("marks", [])):
        filled = bool(mark["stable"])
        ax.plot(
            mark["K1"],
            1e3 * mark["period"],
            marker="*",
            ms=16,
            mew=1.5,
            color=_colour(3 + i),
            mfc=_colour(3 + i) if filled else "none",
            ls="none",
            label=f"{mark['label']} ({'stable' if filled else 'unstable'};"
            f" largest scale {mark['max_visual_scale']:.3g})",
        )
    ax.set_xscale("log")
    ax.set_xlabel("joint damping K1 (N m s/rad, log scale)")
    ax.set_ylabel("camera period T (ms)")
    handles, _ = ax.get_legend_handles_labels()
    if np.any(~positive):
        handles.append(
            Patch(facecolor=_UNSTABLE_FILL, edgecolor="0.4", label="joint loop unstable")
        )
    fig.legend(handles=handles, loc="outside lower center", ncol=1, fontsize=8, frameon=False)
    latency = chart.get("latency_frames", 0)
    late = f", {latency} frame(s) of latency" if latency else ""
    ax.set_title(title or f"Linearized loop: {_joint_loop_words(chart.get('joint_period'))}{late}")
    return fig


_LINESTYLES = ("-", "--", ":", "-.")


def plot_noise_latency(study, threshold=1.0, *, title=None):
    """Final image error and the error held at the end against pixel noise, one column per
    controller and one line per camera latency (colour)
    (`vslib.multirate.noise_latency_study`).

    The top row is the last sample of each run (one noise draw); the bottom row the median
    over the run's last ``late_window_s`` seconds, the level the run holds. Both are log
    scales with the 1 px line and one scale for all columns.

    Returns
    -------
    matplotlib.figure.Figure
        Two rows of axes, one column per controller.
    """
    noise = np.asarray(study["noise_levels_px"], dtype=float)
    latencies = list(np.asarray(study["latencies_frames"]).reshape(-1))
    final = np.asarray(study["final_error_px"], dtype=float)
    late = np.asarray(study["late_median_error_px"], dtype=float)
    # a run shorter than the window (a short CI run) gives the median of all of it
    window = min(float(study["late_window_s"]), float(study["duration_s"]))
    controllers = list(study["controllers"])
    count = len(controllers)
    fig, axes = _subplots(
        2, count, size=(max(4.5, 2.6 * count), 5.2), sharex=True, sharey=True, squeeze=False
    )
    for c, controller in enumerate(controllers):
        top, bottom = axes[0, c], axes[1, c]
        for j, frames in enumerate(latencies):
            label = f"latency {int(frames)} frame(s)"
            _plot_positive(top, noise, final[c, :, j], label=label, color=_colour(j), marker="o")
            _plot_positive(bottom, noise, late[c, :, j], color=_colour(j), marker="o")
        for ax in (top, bottom):
            ax.set_yscale("log")
            _one_pixel(ax, threshold)
            ax.grid(alpha=0.3, which="both")
        top.set_title(CONTROLLER_LABELS.get(controller, controller), fontsize=9)
        bottom.set_xlabel("pixel noise σ (px)")
    axes[0, 0].set_ylabel("final image error\n(px, log scale)")
    axes[1, 0].set_ylabel(f"median error over\nthe last {window:g} s (px)")
    handles = axes[0, 0].get_legend_handles_labels()[0]
    fig.legend(
        handles=handles, loc="outside lower center", ncol=min(4, len(handles)), fontsize=8,
        frameon=False,
    )  # fmt: skip
    reading = study.get("reading", "")
    fig.suptitle(title or f"Pixel noise and camera latency in the pybullet plant ({reading} gains)")
    return fig


# -- baselines (notebook 06) ------------------------------------------------------------
#: Legend names of the controllers of `vslib.baselines.CONTROLLERS` (their colours follow
#: this order in every figure).
CONTROLLER_LABELS = {
    "adaptive": "adaptive, (38) + (46)",
    "frozen": "frozen estimate, Γ⁻¹ = 0",
    "calibrated": "calibrated, true θ",
    "ibvs_true": "classical IBVS, true calibration",
    "ibvs_wrong": "classical IBVS, paper's initial calibration",
}
#: Line styles of the controllers in `plot_controller_comparison` (solid otherwise): the
#: frozen estimate is dashed, so that where it is the adaptive run (at the paper's
#: ``Gamma`` the estimate hardly moves) the adaptive curve shows between its dashes.
CONTROLLER_LINESTYLES = {"frozen": (0, (5, 4))}


def _controller_style(name, index):
    """``(label, colour)`` of a controller: `CONTROLLER_LABELS` order, else ``index``."""
    names = list(CONTROLLER_LABELS)
    position = names.index(name) if name in names else len(names) + index
    return CONTROLLER_LABELS.get(name, _words(str(name))), _colour(position)


def plot_controller_comparison(panels, threshold=1.0, *, title=None):
    """Image error (worst feature, px, log scale) against time for every controller on
    one axis, one axis per panel (e.g. continuous and sampled mode).

    Parameters
    ----------
    panels : dict of str to dict
        Panel title to ``{controller: (t, error) or (t, error, status)}``; ``error`` is
        ``(T,)`` or ``(T, S)`` (the largest is drawn). Controller names of
        `CONTROLLER_LABELS` get their words and fixed colours (and the styles of
        `CONTROLLER_LINESTYLES`: the frozen estimate is dashed). A run that stopped is
        marked with a cross at its last sample and its status is added in words.
    threshold : float, optional
        The dashed reference line (px).
    title : str, optional
        The figure's title.

    Returns
    -------
    matplotlib.figure.Figure
        One axes per panel, each with its legend below it.
    """
    count = max(len(panels), 1)
    fig, axes = _subplots(1, count, size=(6.2 * count, 5.0), squeeze=False, sharey=True)
    for ax, (panel, runs) in zip(axes[0], panels.items(), strict=False):
        ax.set_yscale("log")
        for index, (name, value) in enumerate(runs.items()):
            t, error, status = _run(value)
            t = np.asarray(t, dtype=float)
            error = np.asarray(error, dtype=float).reshape(t.size, -1).max(axis=1)
            label, colour = _controller_style(name, index)
            if status is not None and status not in ("completed", "converged"):
                label += f" ({status_words(status)})"
            style = {"color": colour, "linestyle": CONTROLLER_LINESTYLES.get(name, "-")}
            drawn = _plot_positive(ax, t, error, label=label, **style)
            if not drawn:
                ax.plot([], [], label=label, **style)
            stopped = status is not None and status not in (
                "completed",
                "converged",
                "not_converged",
            )
            _mark_last_sample(ax, t, error, colour, mark=stopped)
        _one_pixel(ax, threshold)
        ax.set_xlabel("time (s)")
        ax.grid(alpha=0.3, which="both")
        ax.set_title(_words(str(panel)))
        _legend_below(ax, ncol=1, bbox_to_anchor=(0.5, -0.12))
    axes[0, 0].set_ylabel("image error, worst feature (px, log scale)")
    if title:
        fig.suptitle(title)
    return fig


def plot_gamma_sweep(
    Gamma, reprojection_end, time_to_1px, *, reprojection_start=None, paper_Gamma=None, title=None
):
    """What the estimator gain buys: the reprojection error of the final estimate on
    held-out poses, and the time to 1 px, against ``Gamma`` (log scale).

    Parameters
    ----------
    Gamma : array_like, shape (G,)
    reprojection_end : array_like, shape (G,)
        Median reprojection error (px) of the final estimate (None or inf: not drawn).
    time_to_1px : array_like, shape (G,)
        Seconds (None: never below 1 px, drawn as an open marker at the top).
    reprojection_start : float, optional
        The initial estimate's error (px): a dashed reference line.
    paper_Gamma : float, optional
        The paper's ``Gamma``: a dotted vertical line.
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
        Two axes sharing the ``Gamma`` axis.
    """
    Gamma = np.asarray(Gamma, dtype=float)

    def as_float(values):
        return np.array([np.nan if v is None else float(v) for v in values], dtype=float)

    error, times = as_float(reprojection_end), as_float(time_to_1px)
    fig, (top, bottom) = _subplots(2, 1, size=(7.0, 5.6, 5.0), sharex=True)
    shown = np.isfinite(error)
    top.plot(Gamma[shown], error[shown], "o-", color=_colour(0), label="final estimate")
    if reprojection_start is not None:
        top.axhline(
            reprojection_start, color="0.3", ls="--", lw=1.0, label="initial estimate (paper's)"
        )
    top.set_ylabel("reprojection error,\nheld-out poses (px, median)")
    top.set_ylim(bottom=0)
    top.set_title(title or "Experiment A: what the estimator gain Γ buys")
    reached = np.isfinite(times)
    bottom.plot(Gamma[reached], times[reached], "o-", color=_colour(1), label="time to 1 px")
    if np.any(~reached):
        ceiling = np.nanmax(times) if reached.any() else 1.0
        bottom.plot(
            Gamma[~reached],
            np.full((~reached).sum(), ceiling),
            "o",
            mfc="none",
            color=_colour(1),
            label="never below 1 px (drawn at the top)",
        )
    bottom.set_ylabel("time to 1 px (s)")
    bottom.set_xlabel("estimator gain Γ (log scale)")
    bottom.set_xscale("log")
    for ax in (top, bottom):
        if paper_Gamma is not None:
            ax.axvline(
                paper_Gamma, color="0.4", ls=":", lw=1.2, label=f"paper's Γ = {paper_Gamma:g}"
            )
        ax.grid(alpha=0.3, which="both")
        _legend_right(ax)
    return fig


#: Axis words of the slices of `vslib.baselines.roa_estimates`.
_SLICE_LABELS = {
    "rotation": "T̂ turned about the optical axis (deg)",
    "intrinsics": "intrinsics error scale s: K̂ = K + s (K̂_paper − K)",
    "x_hat": "point error scale s: x̂ = x + s (x̂_paper − x)",
}


#: Titles of the slices of `vslib.baselines.roa_estimates`.
_SLICE_TITLES = {
    "rotation": "camera rotation estimate",
    "intrinsics": "intrinsics estimate",
    "x_hat": "point position estimate",
}


def plot_region_of_attraction(rows, threshold=1.0, *, title=None):
    """Where each controller stops working: final image error (px, log scale) over the
    slices of initial estimates of `vslib.baselines.region_of_attraction`.

    Parameters
    ----------
    rows : list of dict
        With ``slice``, ``value``, ``controller``, ``success``, ``status`` and
        ``final_error_px`` (None for a run that could not start: drawn at the bottom
        with a triangle).
    threshold : float, optional
        The success tolerance (px): a dashed line.
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
        One axes per slice; filled circles: success, open circles: completed without
        staying below the tolerance to the end (the final error may still be below it, as
        a last-moment dip), crosses: stopped (the error when it stopped).
    """
    slices = list(dict.fromkeys(row["slice"] for row in rows))
    names = list(dict.fromkeys(row["controller"] for row in rows))
    count = max(len(slices), 1)
    fig, axes = _subplots(1, count, size=(4.6 * count, 4.4), squeeze=False, sharey=True)
    values = [row["final_error_px"] for row in rows if row["final_error_px"] is not None]
    floor = min([v for v in values if v > 0] + [threshold]) / 3.0
    offsets = np.linspace(-0.12, 0.12, max(len(names), 1))
    for ax, slice_name in zip(axes[0], slices, strict=False):
        ax.set_yscale("log")
        mine = [row for row in rows if row["slice"] == slice_name]
        grid = sorted({row["value"] for row in mine})
        spacing = float(np.min(np.diff(grid))) if len(grid) > 1 else 1.0
        for index, name in enumerate(names):
            label, colour = _controller_style(name, index)
            for row in (r for r in mine if r["controller"] == name):
                x = row["value"] + offsets[index] * spacing
                error = row["final_error_px"]
                if error is None:
                    ax.plot(x, floor, "v", color=colour, ms=8)
                elif row["success"]:
                    ax.plot(x, max(error, floor), "o", color=colour, ms=7)
                elif row["status"] in ("completed", "not_converged"):
                    ax.plot(x, max(error, floor), "o", color=colour, mfc="none", ms=7, mew=1.5)
                else:
                    ax.plot(x, max(error, floor), "x", color=colour, ms=8, mew=2)
        _one_pixel(ax, threshold)
        ax.set_xlabel(_SLICE_LABELS.get(slice_name, _words(str(slice_name))))
        ax.grid(alpha=0.3, which="both")
        rate = np.mean([row["success"] for row in mine]) if mine else 0.0
        words = _SLICE_TITLES.get(slice_name, _words(str(slice_name)))
        ax.set_title(f"{words}\n{100 * rate:.0f}% of the runs succeed (all controllers)")
    axes[0, 0].set_ylabel(f"final image error (px, log; below {floor:.2g}: drawn at it)")
    handles = [
        Line2D(
            [], [], color=_controller_style(name, i)[1], lw=6, label=_controller_style(name, i)[0]
        )
        for i, name in enumerate(names)
    ]
    handles += [
        Line2D([], [], marker="o", color="0.3", ls="none", label="converged (success)"),
        Line2D(
            [],
            [],
            marker="o",
            color="0.3",
            mfc="none",
            ls="none",
            label=f"completed, not within {threshold:g} px for good",
        ),
        Line2D(
            [], [], marker="x", color="0.3", ls="none", mew=2, label="stopped (error at the stop)"
        ),
        Line2D([], [], marker="v", color="0.3", ls="none", label="could not start"),
        Line2D([], [], color="0.25", ls="--", label=f"{threshold:g} px"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncol=3, fontsize=8, frameon=False)
    fig.suptitle(title or "Region of attraction in the initial estimate (experiment A)")
    return fig


def plot_p3p_case(
    t, image_error, position_error_m, rotation_error_deg, threshold=1.0, *, title=None
):
    """One run whose image error goes to zero while the camera pose stays wrong.

    Parameters
    ----------
    t : array_like, shape (T,)
    image_error : array_like, shape (T, S)
        Per-point image error (px).
    position_error_m, rotation_error_deg : array_like, shape (T,)
        The true camera's distance (m) and rotation angle (deg) from its desired pose.
    threshold : float, optional
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
        Top: image error per point (log) with the 1 px line; bottom: the camera pose
        error (cm, left axis; degrees, right axis).
    """
    t = np.asarray(t, dtype=float)
    image_error = np.asarray(image_error, dtype=float).reshape(t.size, -1)
    fig, (top, bottom) = _subplots(2, 1, size=(7.0, 5.6, 5.0), sharex=True)
    top.set_yscale("log")
    for s in range(image_error.shape[1]):
        _plot_positive(top, t, image_error[:, s], label=f"|Δy|, point {s + 1}", color=_colour(s))
    _one_pixel(top, threshold)
    top.set_ylabel("image error (px, log scale)")
    top.grid(alpha=0.3, which="both")
    _legend_right(top)
    top.set_title(title or "Three points: the image converges, the pose does not")
    position = 100.0 * np.asarray(position_error_m, dtype=float)
    bottom.plot(t, position, color=_colour(3), label="camera position error (cm)")
    bottom.set_ylabel("camera position error (cm)")
    bottom.set_ylim(bottom=0)
    twin = bottom.twinx()
    twin.plot(t, rotation_error_deg, color=_colour(4), ls="--", label="camera rotation error (deg)")
    twin.set_ylabel("camera rotation error (deg)")
    twin.set_ylim(bottom=0)
    bottom.set_xlabel("time (s)")
    bottom.set_xlim(t[0], t[-1])
    bottom.grid(alpha=0.3)
    handles = bottom.get_legend_handles_labels()[0] + twin.get_legend_handles_labels()[0]
    _legend_right(bottom, handles=handles)
    if not _narrow():
        bottom.get_legend().set_bbox_to_anchor((1.12, 1.0))
    return fig
