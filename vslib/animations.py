"""Animations of a run: the image plane (points or a line moving to their goals, with the
estimate's prediction) and the rendered camera view of a pybullet run.

Every ``animate_*`` function takes plain arrays (the fields of a
`vslib.simulate.SimulationResult`, or rendered RGB images) and returns an
`ImageAnimation`: a notebook displays it as a self-contained JS/HTML player (frames
embedded, no CDN), `save_animation` writes it as ``name.gif`` (Pillow) and, where ffmpeg
is available, ``name.mp4``. A run is subsampled to at most ``max_frames`` frames
(default `MAX_FRAMES`), evenly spaced in the samples, first and last included, so that
files stay small.

The figures are built with `matplotlib.figure.Figure`, not `pyplot`: nothing is
registered with pyplot, so nothing is left open (``plt.get_fignums()`` is unchanged) and
a notebook shows the player only, not a stray still of the last frame.

`predicted_features` computes what the current estimate ``theta_hat(t)`` predicts the
features to be: the ``y_predicted`` / ``n_predicted`` of the image-plane animations.
"""

from __future__ import annotations

import math
import re
import tempfile
from pathlib import Path
from typing import NamedTuple

import matplotlib as mpl
import numpy as np
from matplotlib.animation import FFMpegWriter, FuncAnimation, HTMLWriter, PillowWriter, writers
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from PIL import Image

from .errors import DegenerateLineError, ShapeError
from .figures import check_file_stem
from .imagelines import image_line_segment, line_errors

__all__ = [
    "MAX_FRAMES",
    "FPS",
    "DPI",
    "ImageAnimation",
    "SavedAnimation",
    "frame_indices",
    "predicted_features",
    "animate_image_plane",
    "animate_image_line",
    "animate_frames",
    "save_animation",
    "animation_html",
]

#: Largest number of frames of an animation (a run is subsampled to it).
MAX_FRAMES = 120
#: Frames per second of the players and files.
FPS = 12
#: Dots per inch of the frames (a 5 in wide figure is 400 px wide).
DPI = 80

#: Colour of the estimate's prediction of a line.
_PREDICTION_COLOUR = "C3"

#: Replaces the Font Awesome stylesheet that matplotlib's player loads from a CDN: the
#: same button icons drawn with plain characters, scoped to our player.
_ICON_STYLE = """<style>
.vslib-animation .fa {font-family: inherit; font-style: normal; display: inline-block;}
.vslib-animation .fa-flip-horizontal {transform: scaleX(-1);}
.vslib-animation .fa-minus::before {content: "\\2212";}
.vslib-animation .fa-plus::before {content: "+";}
.vslib-animation .fa-fast-backward::before {content: "|\\25C0\\25C0";}
.vslib-animation .fa-step-backward::before {content: "|\\25C0";}
.vslib-animation .fa-play::before {content: "\\25B6";}
.vslib-animation .fa-pause::before {content: "\\275A\\275A";}
.vslib-animation .fa-step-forward::before {content: "\\25B6|";}
.vslib-animation .fa-fast-forward::before {content: "\\25B6\\25B6|";}
</style>"""
_STYLESHEET_LINK = re.compile(r"<link\b[^>]*>", re.IGNORECASE)


class SavedAnimation(NamedTuple):
    """The files `save_animation` wrote: the GIF, and the MP4 or None (no ffmpeg)."""

    gif: Path
    mp4: Path | None

    def __repr__(self):
        names = [self.gif.name] + ([self.mp4.name] if self.mp4 is not None else [])
        return "saved " + ", ".join(names)

    def _repr_pretty_(self, printer, cycle):
        printer.text(repr(self))


class ImageAnimation:
    """An animation of ``n_frames`` frames drawn by ``draw(i)`` on ``figure``.

    A notebook displays it as a JS/HTML player (`html`, `_repr_html_`); `save` writes a
    GIF (and an MP4 where ffmpeg is available); `frame` gives one frame as an RGB array.
    The frames are drawn once (`frames`, cached): the GIF is written from them with
    Pillow and the player shows them as images, so a notebook that shows and saves an
    animation draws each frame once. Given the ``animated`` artists (those ``draw``
    changes), the rest of the figure is drawn once and each frame draws only them over
    it (blitting): the same picture, except where an animated artist crosses a static
    one drawn above it (the axes frame, ticks).

    Attributes
    ----------
    figure : matplotlib.figure.Figure
        Not registered with pyplot: there is nothing to close.
    times : ndarray, shape (n_frames,)
        The time (s) each frame shows.
    fps, dpi : float
    animated : tuple of matplotlib.artist.Artist
        The artists ``draw`` changes; empty: every frame is a full redraw.
    """

    def __init__(self, figure, draw, times, fps=FPS, dpi=DPI, animated=()):
        if fps <= 0:
            raise ValueError(f"fps must be positive, not {fps!r}")
        if dpi <= 0:
            raise ValueError(f"dpi must be positive, not {dpi!r}")
        self.figure = figure
        self.times = np.asarray(times, dtype=float)
        self.fps = float(fps)
        self.dpi = float(dpi)
        self._draw = draw
        self.animated = tuple(animated)
        self._html = None
        self._frames = None

    def __repr__(self):
        width, height = self.size
        return f"<ImageAnimation: {self.n_frames} frames, {width}x{height} px, {self.fps:g} fps>"

    @property
    def n_frames(self):
        """Number of frames."""
        return int(self.times.size)

    @property
    def size(self):
        """``(width, height)`` of a frame in pixels."""
        width, height = self.figure.get_size_inches() * self.dpi
        return int(round(width)), int(round(height))

    def func_animation(self):
        """A new `matplotlib.animation.FuncAnimation` of the frames.

        Render it (``save`` or ``to_jshtml``): matplotlib warns when an animation is
        deleted without having been rendered.
        """
        return FuncAnimation(
            self.figure,
            self._draw,
            frames=self.n_frames,
            interval=1000.0 / self.fps,
            blit=False,
            repeat=False,
        )

    def _rc(self):
        # savefig.dpi: paper_style sets 300; the players must use the animation's own.
        return mpl.rc_context({"savefig.dpi": self.dpi, "animation.frame_format": "png"})

    def frames(self):
        """Every frame as an RGB array ``(height, width, 3)`` of uint8, drawn once."""
        if self._frames is None:
            canvas = FigureCanvasAgg(self.figure)
            if self.animated:
                self._frames = self._blitted_frames(canvas)
            else:
                frames = []
                for index in range(self.n_frames):
                    self._draw(index)
                    canvas.draw()
                    frames.append(np.asarray(canvas.buffer_rgba())[..., :3].copy())
                self._frames = frames
        return self._frames

    def _blitted_frames(self, canvas):
        """The frames with the static part of the figure drawn once: per frame, the
        background is restored and only the animated artists are drawn, by z-order."""
        order = sorted(self.animated, key=lambda artist: artist.get_zorder())
        for artist in order:
            artist.set_animated(True)
        try:
            canvas.draw()  # everything but the animated artists
            background = canvas.copy_from_bbox(self.figure.bbox)
            frames = []
            for index in range(self.n_frames):
                canvas.restore_region(background)
                self._draw(index)
                for artist in order:
                    self.figure.draw_artist(artist)
                frames.append(np.asarray(canvas.buffer_rgba())[..., :3].copy())
        finally:
            for artist in order:
                artist.set_animated(False)
        return frames

    def frame(self, index):
        """Frame ``index`` as an RGB array ``(height, width, 3)`` of uint8."""
        if not -self.n_frames <= index < self.n_frames:
            raise IndexError(f"frame {index} of an animation of {self.n_frames} frames")
        return self.frames()[index % self.n_frames]

    def _write(self, writer, path):
        """Feed the cached frames to a matplotlib movie ``writer`` (into ``path``)."""
        _CachedFrames(self.frames(), self.dpi).write(writer, path)

    def html(self):
        """The JS/HTML player: frames embedded as PNG, played once, no CDN reference.

        The player is matplotlib's (`matplotlib.animation.HTMLWriter`, as
        ``FuncAnimation.to_jshtml`` makes it), fed the cached frames; the CDN link of its
        button icons is replaced by a small stylesheet drawing them with characters.
        """
        if self._html is None:
            with tempfile.TemporaryDirectory() as folder, self._rc():
                # PNG frames (the rc above); embed_limit (MB) raised so that a large
                # animation is never cut silently
                writer = HTMLWriter(
                    fps=self.fps, embed_frames=True, default_mode="once", embed_limit=200.0
                )
                path = Path(folder) / "player.html"
                self._write(writer, path)
                text = path.read_text(encoding="utf-8")
            text = _STYLESHEET_LINK.sub("", text)
            self._html = f'<div class="vslib-animation">{_ICON_STYLE}{text}</div>'
        return self._html

    def _repr_html_(self):
        return self.html()

    def save(self, name, output_dir="figures"):
        """Write ``name.gif`` (and ``name.mp4`` where ffmpeg is available); see
        `save_animation`."""
        check_file_stem(name, ".gif", ".mp4", writer="save")
        output_dir = Path(output_dir)
        output_dir.mkdir(parents=True, exist_ok=True)
        gif = output_dir / f"{name}.gif"
        # one palette per frame by fast octree: a few of these plots' colours, not photos
        images = [
            Image.fromarray(frame).quantize(method=Image.Quantize.FASTOCTREE)
            for frame in self.frames()
        ]
        images[0].save(
            gif,
            save_all=True,
            append_images=images[1:],
            duration=int(round(1000.0 / self.fps)),
            loop=0,
        )
        mp4 = None
        if writers.is_available("ffmpeg"):
            mp4 = output_dir / f"{name}.mp4"
            self._write(FFMpegWriter(fps=self.fps, codec="h264"), mp4)
        return SavedAnimation(gif, mp4)


class _CachedFrames:
    """Cached frames posed as the figure a matplotlib movie writer saves: ``savefig``
    writes the current frame (raw RGBA for a pipe, else through Pillow) instead of
    drawing one."""

    def __init__(self, frames, dpi):
        self.frames = frames
        self.dpi = dpi
        height, width = frames[0].shape[:2]
        self._inches = np.array([width / dpi, height / dpi])
        self._index = 0

    def get_size_inches(self):
        return self._inches.copy()

    def set_size_inches(self, width, height=None, forward=True):
        # writers call it with the size they read (h264 wants even pixel counts, which
        # _new_figure gives); any other size would need a new drawing
        if not np.allclose([width, height], self._inches):
            raise ValueError(f"the frames are {self._inches} in, not ({width}, {height})")

    def savefig(self, sink, format=None, dpi=None, **kwargs):
        frame = self.frames[self._index]
        if format == "rgba":
            alpha = np.full(frame.shape[:2] + (1,), 255, dtype=np.uint8)
            sink.write(np.concatenate([frame, alpha], axis=2).tobytes())
        else:
            Image.fromarray(frame).save(sink, format=format)

    def write(self, writer, path):
        with writer.saving(self, path, self.dpi):
            for index in range(len(self.frames)):
                self._index = index
                writer.grab_frame()


def save_animation(anim, name, output_dir="figures"):
    """Save ``anim`` as ``name.gif`` (Pillow) and, where ffmpeg is available
    (``matplotlib.animation.writers.is_available("ffmpeg")``), as ``name.mp4``.

    Parameters
    ----------
    anim : ImageAnimation or matplotlib.animation.FuncAnimation
        A ``FuncAnimation`` is saved at `FPS` frames per second and the figure's dpi.
    name : str
        File name without extension.
    output_dir : str or Path
        Created if missing.

    Returns
    -------
    SavedAnimation
        ``(gif, mp4)`` paths; ``mp4`` is None without ffmpeg.
    """
    if isinstance(anim, ImageAnimation):
        return anim.save(name, output_dir)
    if not isinstance(anim, FuncAnimation):
        raise TypeError(f"expected an ImageAnimation or a FuncAnimation, not {type(anim)!r}")
    output_dir = Path(output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    gif = output_dir / f"{name}.gif"
    anim.save(gif, writer=PillowWriter(fps=FPS))
    mp4 = None
    if writers.is_available("ffmpeg"):
        mp4 = output_dir / f"{name}.mp4"
        anim.save(mp4, writer=FFMpegWriter(fps=FPS, codec="h264"))
    return SavedAnimation(gif, mp4)


def animation_html(anim):
    """The self-contained JS/HTML player of ``anim`` (a string; see `ImageAnimation.html`).

    A notebook needs no call: an `ImageAnimation` displays itself (``_repr_html_``).
    A ``FuncAnimation`` is given ``to_jshtml(default_mode="once")`` without its CDN link.
    """
    if isinstance(anim, ImageAnimation):
        return anim.html()
    if not isinstance(anim, FuncAnimation):
        raise TypeError(f"expected an ImageAnimation or a FuncAnimation, not {type(anim)!r}")
    text = _STYLESHEET_LINK.sub("", anim.to_jshtml(default_mode="once"))
    return f'<div class="vslib-animation">{_ICON_STYLE}{text}</div>'


# -- frames and predictions ------------------------------------------------------------
def frame_indices(n_samples, max_frames=MAX_FRAMES):
    """Indices of the samples shown: ``min(n_samples, max_frames)`` evenly spaced ones,
    first and last included, strictly increasing."""
    n_samples, max_frames = int(n_samples), int(max_frames)
    if n_samples < 1:
        raise ShapeError("an animation needs at least one sample")
    if max_frames < 1:
        raise ValueError(f"max_frames must be at least 1, not {max_frames}")
    count = min(n_samples, max_frames)
    if count == 1:
        return np.array([n_samples - 1])
    # a step >= 1 keeps the rounded indices distinct
    return np.round(np.linspace(0, n_samples - 1, count)).astype(int)


def predicted_features(system, result):
    """The features the run's current estimate predicts at each logged sample.

    Points: ``system.feature`` projects with ``theta_hat(t)`` at ``q(t)``, shape
    ``(T, 2 S)`` like ``result.y``; a point whose predicted depth is not positive is NaN
    (an animation does not draw it). A line: the predicted normal
    ``feature.normal(q, theta_hat)``, shape ``(T, 3)``, NaN where ``b = 0`` (its sign is
    the estimate's own, not oriented to the measured normal).

    Parameters
    ----------
    system : PointServoSystem or LineServoSystem
    result : SimulationResult
        A run of ``system`` (``q`` and ``theta_hat`` are used).
    """
    system.check_run(result)
    feature = system.feature
    q = np.asarray(result.q, dtype=float)
    theta_hat = np.asarray(result.theta_hat, dtype=float)
    if len(q) != len(theta_hat):
        raise ShapeError(f"result.q has {len(q)} samples but result.theta_hat {len(theta_hat)}")
    if hasattr(feature, "normal"):  # a line feature
        normals = np.full((len(q), 3), np.nan)
        for k in range(len(q)):
            try:
                normals[k] = feature.normal(q[k], theta_hat[k])
            except DegenerateLineError:
                pass
        return normals
    points = np.full((len(q), feature.n_points, 2), np.nan)
    for k in range(len(q)):
        # feature.project, point by point: one point behind the camera hides only itself
        homogeneous = feature.homogeneous(q[k], theta_hat[k])
        ahead = homogeneous[:, 2] > 0
        points[k, ahead] = homogeneous[ahead, :2] / homogeneous[ahead, 2:3]
    return points.reshape(len(q), -1)


# -- drawing helpers -------------------------------------------------------------------
def _new_figure(width_in, height_in, dpi):
    """A figure (not registered with pyplot) whose pixel size is even (for H.264)."""
    width_px = 2 * math.ceil(width_in * dpi / 2)
    height_px = 2 * math.ceil(height_in * dpi / 2)
    fig = Figure(figsize=(width_px / dpi, height_px / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def _image_axes(ax, width, height, border=True):
    """Pixel axes with ``v`` pointing down (as in the paper), ``u`` labelled on top."""
    if border:
        ax.plot([0, width, width, 0, 0], [0, 0, height, height, 0], color="0.35", lw=1.0)
    pad = 0.03 * max(width, height)
    ax.set_xlim(-pad, width + pad)
    ax.set_ylim(height + pad, -pad)
    ax.set_aspect("equal")
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    ax.xaxis.set_ticks_position("top")
    ax.xaxis.set_label_position("top")


def _time_format(times):
    """A format with enough decimals that consecutive frame times differ."""
    steps = np.diff(times)
    steps = steps[steps > 0]
    decimals = 2 if steps.size == 0 else int(np.clip(math.ceil(-math.log10(steps.min())), 1, 4))
    return f"t = {{:.{decimals}f}} s"


def _samples(t, what):
    t = np.asarray(t, dtype=float).ravel()
    if t.size == 0:
        raise ShapeError(f"{what}: t is empty")
    return t


def _legend_below(ax, handles, ncol):
    ax.legend(
        handles=handles,
        loc="upper center",
        bbox_to_anchor=(0.5, -0.02),
        ncol=ncol,
        fontsize=8,
        frameon=False,
        handlelength=1.6,
        columnspacing=1.2,
    )


def _colours():
    return mpl.rcParams["axes.prop_cycle"].by_key()["color"]


# -- the image plane: points -----------------------------------------------------------
def animate_image_plane(
    t,
    y,
    yd,
    width,
    height,
    y_predicted=None,
    fps=FPS,
    max_frames=MAX_FRAMES,
    dpi=DPI,
    title="Image plane",
):
    """The image points moving to their goals.

    Each point has its colour (the default colour cycle, as in `vslib.figures`): its
    goal is a hollow square of that colour, its start a faint hollow circle, its path a
    trail and the point itself a filled circle; with several points, each point and its
    goal carry the point's number. The estimate's prediction of each point (a cross,
    joined to the point by a thin dashed line) shows how far the estimated model is
    from the measurement. The label gives the time and the largest image error.

    Parameters
    ----------
    t : array_like, shape (T,)
    y : array_like, shape (T, 2 S)
        Measured image points (px).
    yd : array_like, ``(2 S,)`` or ``(S, 2)``
        Desired image points (px).
    width, height : float
        Image size (px): the border is drawn, ``v`` points down.
    y_predicted : array_like, shape (T, 2 S), optional
        The estimate's prediction (`predicted_features`); NaN entries are not drawn.
    fps : float
    max_frames : int
        The run is subsampled to at most this many frames (`frame_indices`).
    dpi : float
        A frame is 400 x 384 px at the default 80 dpi.
    title : str

    Returns
    -------
    ImageAnimation
    """
    t = _samples(t, "animate_image_plane")
    y = np.asarray(y, dtype=float)
    if y.size % (2 * t.size):
        raise ShapeError(
            f"y of shape {y.shape} does not hold 2 S values for each of {t.size} times"
        )
    path = y.reshape(t.size, -1, 2)
    n_points = path.shape[1]
    goal = np.asarray(yd, dtype=float).reshape(-1, 2)
    if goal.shape[0] != n_points:
        raise ShapeError(f"yd has {goal.shape[0]} points but y has {n_points}")
    predicted = None
    if y_predicted is not None:
        predicted = np.asarray(y_predicted, dtype=float)
        if predicted.size != path.size:
            raise ShapeError(f"y_predicted of shape {predicted.shape} does not match y {y.shape}")
        predicted = predicted.reshape(path.shape)
    picks = frame_indices(t.size, max_frames)
    times = t[picks]
    stamp = _time_format(times)
    error = np.linalg.norm(path - goal[None], axis=2).max(axis=1)
    error_word = "largest image error" if n_points > 1 else "image error"

    fig = _new_figure(5.0, 4.8, dpi)
    ax = fig.add_subplot()
    _image_axes(ax, width, height)
    colours = _colours()
    numbered = n_points > 1
    artists = []
    for s in range(n_points):
        colour = colours[s % len(colours)]
        ax.plot(*path[0, s], "o", mfc="none", mec=colour, ms=8, mew=1.2, alpha=0.5)
        ax.plot(*goal[s], "s", mfc="none", mec=colour, ms=10, mew=2.0)
        if numbered:
            ax.annotate(
                str(s + 1),
                goal[s],
                xytext=(7, -7),
                textcoords="offset points",
                color=colour,
                fontsize=8,
                ha="left",
                va="top",
            )
        trail = ax.plot([], [], color=colour, lw=1.4)[0]
        link = ax.plot([], [], color=colour, lw=0.8, ls="--", alpha=0.7)[0]
        guess = ax.plot([], [], "x", color=colour, ms=8, mew=2.0)[0]
        point = ax.plot([], [], "o", color=colour, mec="black", mew=0.8, ms=8, zorder=5)[0]
        number = None
        if numbered:
            number = ax.annotate(
                str(s + 1),
                path[0, s],
                xytext=(6, 6),
                textcoords="offset points",
                color=colour,
                fontsize=9,
                fontweight="bold",
                zorder=6,
            )
        artists.append((trail, link, guess, point, number))
    label = ax.set_title(" ", fontsize=9, pad=26)
    fig.suptitle(title, fontsize=11)
    grey = "0.25"
    handles = [
        Line2D([], [], marker="o", ls="none", color=grey, mec="black", ms=7, label="feature"),
        Line2D([], [], marker="s", ls="none", mfc="none", mec=grey, mew=2, ms=8, label="goal"),
        Line2D([], [], color=grey, lw=1.4, label="path"),
        Line2D([], [], marker="o", ls="none", mfc="none", mec=grey, ms=7, alpha=0.5, label="start"),
    ]
    if predicted is not None:
        handles.append(
            Line2D(
                [],
                [],
                marker="x",
                ls="none",
                color=grey,
                ms=7,
                mew=2,
                label="estimate's prediction",
            )
        )
    _legend_below(ax, handles, ncol=3)

    def draw(i):
        k = picks[i]
        for s, (trail, link, guess, point, number) in enumerate(artists):
            trail.set_data(path[: k + 1, s, 0], path[: k + 1, s, 1])
            point.set_data([path[k, s, 0]], [path[k, s, 1]])
            if number is not None:
                number.xy = tuple(path[k, s])
            if predicted is not None:
                guess.set_data([predicted[k, s, 0]], [predicted[k, s, 1]])
                link.set_data(
                    [path[k, s, 0], predicted[k, s, 0]], [path[k, s, 1], predicted[k, s, 1]]
                )
        label.set_text(f"{stamp.format(t[k])}    {error_word} {error[k]:.1f} px")
        return []

    draw(0)
    fig.tight_layout()
    moving = [a for group in artists for a in group if a is not None] + [label]
    return ImageAnimation(fig, draw, times, fps=fps, dpi=dpi, animated=moving)


# -- the image plane: a line -----------------------------------------------------------
def animate_image_line(
    t,
    n,
    nd,
    width,
    height,
    n_predicted=None,
    fps=FPS,
    max_frames=MAX_FRAMES,
    dpi=DPI,
    title="Image plane: the line",
):
    """The image line (its chord inside the image) moving to the desired line.

    The desired line is dashed black, the start faint, the current line solid, and the
    estimate's prediction dotted red (the label says when it misses the image). The
    label gives the time and the line's angle and offset errors at the image centre
    (`vslib.imagelines.line_errors`).

    Parameters
    ----------
    t : array_like, shape (T,)
    n : array_like, shape (T, 3)
        Measured image-line normals (``n . [u, v, 1] = 0``).
    nd : array_like, shape (3,)
        Desired normal.
    width, height : float
        Image size (px).
    n_predicted : array_like, shape (T, 3), optional
        The estimate's prediction (`predicted_features`); NaN rows are not drawn.
    fps, max_frames, dpi, title
        As in `animate_image_plane`.

    Returns
    -------
    ImageAnimation
    """
    t = _samples(t, "animate_image_line")
    normals = np.asarray(n, dtype=float)
    if normals.size != 3 * t.size:
        raise ShapeError(f"n of shape {normals.shape} is not (T, 3) for {t.size} times")
    normals = normals.reshape(t.size, 3)
    goal = np.asarray(nd, dtype=float).reshape(3)
    predicted = None
    if n_predicted is not None:
        predicted = np.asarray(n_predicted, dtype=float)
        if predicted.size != normals.size:
            raise ShapeError(
                f"n_predicted of shape {predicted.shape} does not match n {normals.shape}"
            )
        predicted = predicted.reshape(normals.shape)
    picks = frame_indices(t.size, max_frames)
    times = t[picks]
    stamp = _time_format(times)
    try:
        errors = line_errors(normals, goal, width, height)
    except DegenerateLineError:  # the desired line misses the image: no errors to show
        errors = None

    def chord(normal):
        if not np.all(np.isfinite(normal)):
            return None
        return image_line_segment(normal, width, height)

    # with a prediction the label has a second line (a note, or blank): the same layout
    # in every frame
    fig = _new_figure(5.0, 5.0 if predicted is not None else 4.8, dpi)
    ax = fig.add_subplot()
    _image_axes(ax, width, height)
    goal_chord = chord(goal)
    if goal_chord is not None:
        ax.plot(goal_chord[:, 0], goal_chord[:, 1], color="black", ls="--", lw=1.6)
    start = chord(normals[0])
    if start is not None:
        ax.plot(start[:, 0], start[:, 1], color="C0", lw=1.4, alpha=0.35)
    current = ax.plot([], [], color="C0", lw=2.2, zorder=4)[0]
    guess = ax.plot([], [], color=_PREDICTION_COLOUR, ls=":", lw=2.0, zorder=3)[0]
    label = ax.set_title(" ", fontsize=9, pad=26)
    fig.suptitle(title, fontsize=11)
    handles = [
        Line2D([], [], color="C0", lw=2.2, label="image line"),
        Line2D([], [], color="black", ls="--", lw=1.6, label="desired"),
        Line2D([], [], color="C0", lw=1.4, alpha=0.35, label="start"),
    ]
    if predicted is not None:
        handles.append(
            Line2D([], [], color=_PREDICTION_COLOUR, ls=":", lw=2.0, label="estimate's prediction")
        )
    _legend_below(ax, handles, ncol=2)

    def draw(i):
        k = picks[i]
        segment = chord(normals[k])
        current.set_data(*(([], []) if segment is None else segment.T))
        text = stamp.format(t[k])
        if errors is not None:
            angle, offset = errors["angle_deg"][k], errors["offset_px"][k]
            text += f"    error: angle {angle:+.2f}°, offset {offset:+.1f} px"
        if predicted is not None:
            segment = chord(predicted[k])
            guess.set_data(*(([], []) if segment is None else segment.T))
            text += "\n(the estimate's line misses the image)" if segment is None else "\n "
        label.set_text(text)
        return []

    draw(0)
    fig.tight_layout()
    return ImageAnimation(fig, draw, times, fps=fps, dpi=dpi, animated=[current, guess, label])


# -- rendered camera images ------------------------------------------------------------
def animate_frames(
    images,
    t,
    y=None,
    yd=None,
    fps=FPS,
    max_frames=MAX_FRAMES,
    dpi=DPI,
    title="Camera view",
):
    """Rendered camera images (a pybullet run) with a time label, in pixel axes.

    Parameters
    ----------
    images : sequence of array_like, each (H, W, 3) uint8
        The RGB images, one per time.
    t : array_like, shape (T,)
    y : array_like, shape (T, 2 S), optional
        Measured image points, drawn as small rings in each point's colour.
    yd : array_like, ``(2 S,)`` or ``(S, 2)``, optional
        Goals, drawn as hollow squares in each point's colour.
    fps, max_frames, dpi, title
        As in `animate_image_plane`.

    Returns
    -------
    ImageAnimation
    """
    t = _samples(t, "animate_frames")
    if len(images) != t.size:
        raise ShapeError(f"{len(images)} images for {t.size} times")
    picks = frame_indices(t.size, max_frames)
    shown = [np.asarray(images[k]) for k in picks]
    shape = shown[0].shape
    for k, image in zip(picks, shown, strict=True):
        if image.ndim != 3 or image.shape[2] not in (3, 4) or image.shape != shape:
            raise ShapeError(f"image {k} has shape {image.shape}; expected {shape[:2] + (3,)}")
        if image.dtype != np.uint8:
            raise ShapeError(f"image {k} is {image.dtype}; expected uint8 RGB")
    height, width = shape[:2]
    path = None if y is None else np.asarray(y, dtype=float).reshape(t.size, -1, 2)
    goal = None if yd is None else np.asarray(yd, dtype=float).reshape(-1, 2)
    times = t[picks]
    stamp = _time_format(times)

    fig = _new_figure(5.0, 5.0 * height / width + 0.9, dpi)
    ax = fig.add_subplot()
    picture = ax.imshow(shown[0][..., :3], interpolation="antialiased")
    _image_axes(ax, width, height, border=False)
    ax.set_xlim(-0.5, width - 0.5)
    ax.set_ylim(height - 0.5, -0.5)
    colours = _colours()
    rings, goals = [], []
    if goal is not None:
        for s, g in enumerate(goal):
            goals += ax.plot(*g, "s", mfc="none", mec=colours[s % len(colours)], ms=10, mew=2.0)
    if path is not None:
        for s in range(path.shape[1]):
            colour = colours[s % len(colours)]
            rings.append(ax.plot([], [], "o", mfc="none", mec=colour, ms=12, mew=1.5)[0])
    label = ax.set_title(" ", fontsize=9, pad=26)
    fig.suptitle(title, fontsize=11)

    def draw(i):
        picture.set_data(shown[i][..., :3])
        for s, ring in enumerate(rings):
            ring.set_data([path[picks[i], s, 0]], [path[picks[i], s, 1]])
        label.set_text(stamp.format(times[i]))
        return []

    draw(0)
    fig.tight_layout()
    # the picture changes, and what is drawn over it (goals, frame) is drawn again over it
    over = [picture, *goals, *rings, *ax.spines.values(), label]
    return ImageAnimation(fig, draw, times, fps=fps, dpi=dpi, animated=over)
