"""Diagrams of the paper's Figs. 1-3 drawn from the models, and the pybullet figures.

The paper's first figures are drawings: Fig. 1 the eye-in-hand setup, Fig. 2 the
projection geometry of a line feature, Fig. 3 the projections of one feature point on the
image planes of several frames. Fig. 4 ("Experimental setup") is a photograph of the real
3-DOF arm; its counterpart here is the pybullet render of the simulated setup
(`plot_pybullet_setup`). The drawings are made from the same objects the simulations use
(a `vslib.systems.PointServoSystem` or `LineServoSystem`): the arm's DH frames
(``arm.fkine_all``), the camera's intrinsics and mount ``T_ec``, the true features, and the
system's own ``measure`` for the image coordinates, so a drawing cannot disagree with a run.

======================================  ============================================
`plot_setup`                            Fig. 1: arm, camera, feature, frames {b} {e} {c}
`plot_point_projection`                 the pinhole projection of a point, Eqs. (3)-(6)
`plot_line_projection`                  Fig. 2: a line, its interpretation plane, ``n``
`plot_multiview_projection`             Fig. 3: one point seen from several frames
`plot_pybullet_setup`, `plot_overview`  Fig. 4's counterpart: the rendered setup
======================================  ============================================

The 3-D axes are scaled equally (one metre is as long on every axis; the box aspect is
set from the data ranges) and drawn in orthographic projection, so angles and lengths
read true. Frames are RGB triads (x red, y green, z blue).

The rest draws the pybullet notebook's figures from plain arrays (the fields of a
`vslib.plant_pybullet.PybulletResult`, rendered images): `plot_rendered_view`,
`plot_camera_views`, `plot_rendered_line_view`, `plot_line_camera_views`,
`plot_image_error_panels` and `plot_line_error_panels` (the sensing-variants figure is
`vslib.figures.plot_mode_comparison`).

Every function returns a matplotlib ``Figure`` and closes nothing (the caller does, or
`vslib.figures.save_figure` saves it). Artists carry a ``gid`` (``"triad:camera:x"``,
``"frustum"``, ``"feature"``, ...) so that tests and readers can find them.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from matplotlib import patheffects
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle
from matplotlib.ticker import FuncFormatter, MaxNLocator
from matplotlib.transforms import offset_copy
from mpl_toolkits.mplot3d import proj3d
from mpl_toolkits.mplot3d.art3d import Poly3DCollection

from .camera import invert_transform
from .imagelines import image_line_segment, line_errors
from .plant_pybullet.scene import project_overview
from .systems import LineServoSystem, PointServoSystem

__all__ = [
    "AXIS_COLOURS",
    "CAMERA_VIEW",
    "plot_setup",
    "plot_point_projection",
    "plot_line_projection",
    "plot_multiview_projection",
    "overview_points",
    "plot_overview",
    "plot_pybullet_setup",
    "plot_rendered_view",
    "plot_camera_views",
    "plot_rendered_line_view",
    "plot_line_camera_views",
    "plot_image_error_panels",
    "plot_line_error_panels",
]

#: Colours of a frame's x, y and z axes.
AXIS_COLOURS = ("#d62728", "#2ca02c", "#1f77b4")
#: Colours of successive features (matplotlib's default cycle).
_COLOURS = plt.rcParams["axes.prop_cycle"].by_key()["color"]
_LINK = "0.35"
#: 3-D artists are clipped to the axes limits (a close-up cuts the arm, not the figure).
_CLIP = {"axlim_clip": True}
_FEATURE = "#d62728"
_PLANE = "#9467bd"


# -- geometry from the models --------------------------------------------------------
def _joints(system, q):
    return np.asarray(system.q0 if q is None else q, dtype=float)


def _poses(system, q):
    """DH frames (n+1, 4, 4), end-effector pose and camera pose (base frame) at ``q``."""
    frames = system.arm.fkine_all(q)
    te = frames[-1]
    return frames, te, te @ system.camera.T_ec


def _back_project(camera, pixels, depth):
    """Camera-frame points at depth ``depth`` whose images are ``pixels`` (N, 2)."""
    pixels = np.atleast_2d(np.asarray(pixels, dtype=float))
    rays = np.linalg.solve(camera.K, np.c_[pixels, np.ones(len(pixels))].T).T
    return depth * rays / rays[:, 2:3]


def _image_corners(camera):
    w, h = camera.width, camera.height
    return np.array([[0.0, 0.0], [w, 0.0], [w, h], [0.0, h]])


def _transform(pose, points):
    points = np.atleast_2d(np.asarray(points, dtype=float))
    return points @ pose[:3, :3].T + pose[:3, 3]


def _line_near_axis(system, camera_pose):
    """The point of the system's line closest to the camera's optical axis (base frame)."""
    centre, axis = camera_pose[:3, 3], camera_pose[:3, 2]
    direction = system.line_direction / np.linalg.norm(system.line_direction)
    matrix = np.column_stack([axis, -direction])
    _, s = np.linalg.lstsq(matrix, system.line_point - centre, rcond=None)[0]
    return system.line_point + s * direction


def _visible_span(camera, segment_px, point_c, direction_c):
    """Line parameters ``s`` (P + s u, camera frame) of the points seen at the two end
    points of the image chord ``segment_px`` (2, 2)."""
    rays = _back_project(camera, segment_px, 1.0)
    spans = []
    for ray in rays:
        matrix = np.column_stack([ray, -direction_c])
        _, s = np.linalg.lstsq(matrix, point_c, rcond=None)[0]
        spans.append(s)
    return sorted(spans)


# -- drawing helpers -------------------------------------------------------------------
def _gid(artist, gid):
    artist.set_gid(gid)
    return artist


def _arrow(ax, start, vector, colour, gid, lw=2.0, ratio=0.18):
    return _gid(
        ax.quiver(*start, *vector, color=colour, lw=lw, arrow_length_ratio=ratio, **_CLIP), gid
    )


def _triad(ax, pose, length, name, label=None, lw=2.0, fontsize=9):
    """Three arrows (x red, y green, z blue) of ``length`` m at ``pose``, and its label
    at the origin (moved off the arrows by `_place_triad_labels` once the view is set).

    Returns ``(text or None, origin, tips (3, 3))``."""
    origin = pose[:3, 3]
    for index, axis in enumerate("xyz"):
        _arrow(
            ax, origin, length * pose[:3, index], AXIS_COLOURS[index], f"triad:{name}:{axis}", lw
        )
    text = None
    if label is not None:
        text = ax.text(*origin, label, fontsize=fontsize, ha="center", va="center", **_CLIP)
        _gid(text, f"label:{name}")
    return text, origin, origin + length * pose[:3, :3].T


def _screen(ax, points):
    """Display coordinates (px) of 3-D data points (N, 3) in the current view."""
    points = np.atleast_2d(points)
    x, y, _ = proj3d.proj_transform(points[:, 0], points[:, 1], points[:, 2], ax.get_proj())
    return ax.transData.transform(np.column_stack([x, y]))


def _label3d(ax, xyz, text, offset_points, **style):
    """A text at a 3-D point, shifted by ``offset_points`` (dx, dy) on the screen."""
    style = {"ha": "center", "va": "center", **style, **_CLIP}
    label = ax.text(*np.asarray(xyz, dtype=float), text, **style)
    label.set_transform(
        offset_copy(
            ax.transData, fig=ax.figure, x=offset_points[0], y=offset_points[1], units="points"
        )
    )
    return label


def _ticks_by_screen_length(ax, most=4, spacing=25.0):
    """At most ``most`` ticks on each axis, and fewer (at least 2) where the current view
    shows the axis shorter than ``most`` times ``spacing`` points (our choice: about two
    tick labels' width), so that an axis seen nearly end-on does not pile its tick labels
    onto each other."""
    low = np.array([ax.get_xlim()[0], ax.get_ylim()[0], ax.get_zlim()[0]])
    high = np.array([ax.get_xlim()[1], ax.get_ylim()[1], ax.get_zlim()[1]])
    centre = 0.5 * (low + high)
    for i, axis in enumerate((ax.xaxis, ax.yaxis, ax.zaxis)):
        ends = np.vstack([centre, centre])
        ends[0, i], ends[1, i] = low[i], high[i]
        screen = _screen(ax, ends)
        points = float(np.linalg.norm(screen[1] - screen[0])) * 72.0 / ax.figure.dpi
        axis.set_major_locator(MaxNLocator(int(np.clip(points // spacing, 2, most))))


def _look(ax, eye, right):
    """View from direction ``eye`` (data coordinates; equal scales make them the box's),
    rolled so that the data direction ``right`` points to the right of the screen."""
    eye = np.asarray(eye, dtype=float) / np.linalg.norm(eye)
    elev = float(np.degrees(np.arcsin(np.clip(eye[2], -1.0, 1.0))))
    azim = float(np.degrees(np.arctan2(eye[1], eye[0])))
    ax.view_init(elev=elev, azim=azim, roll=0.0)
    ends = _screen(ax, np.vstack([np.zeros(3), right]))
    angle = float(np.degrees(np.arctan2(*(ends[1] - ends[0])[::-1])))
    for roll in (angle, -angle):
        ax.view_init(elev=elev, azim=azim, roll=roll)
        ends = _screen(ax, np.vstack([np.zeros(3), right]))
        if abs(np.arctan2(*(ends[1] - ends[0])[::-1])) < np.radians(1.0):
            break
    _ticks_by_screen_length(ax)


def _label_away(ax, anchor, away_from, text, distance=12.0, **style):
    """A label ``distance`` points from the 3-D ``anchor``, on the side away from
    ``away_from`` as the current view shows them (call after the limits and the view)."""
    screen = _screen(ax, np.vstack([anchor, away_from]))
    direction = screen[0] - screen[1]
    size = float(np.linalg.norm(direction))
    direction = np.array([0.7, 0.7]) if size < 1e-6 else direction / size
    return _label3d(ax, anchor, text, tuple(distance * direction), **style)


def _place_triad_labels(ax, labels, distance=16.0):
    """Shift each triad label ``distance`` points from its origin, away from its arrows
    as they appear in the current view (call after the limits and the view are set)."""
    for text, origin, tips in labels:
        if text is None:
            continue
        screen = _screen(ax, np.vstack([origin, tips]))
        away = -(screen[1:] - screen[0]).sum(axis=0)
        size = float(np.linalg.norm(away))
        away = np.array([-0.7, -0.7]) if size < 1e-6 else away / size
        text.set_transform(
            offset_copy(
                ax.transData,
                fig=ax.figure,
                x=distance * away[0],
                y=distance * away[1],
                units="points",
            )
        )


def _axis_letters(ax, pose, length, names, fontsize=8):
    """The names of a triad's axes at its arrow tips (e.g. ``x_c``)."""
    for index, name in enumerate(names):
        tip = pose[:3, 3] + 1.12 * length * pose[:3, index]
        ax.text(
            *tip,
            name,
            color=AXIS_COLOURS[index],
            fontsize=fontsize,
            ha="center",
            va="center",
            **_CLIP,
        )


def _frustum_corners(camera, pose, depth):
    """Base-frame corners (4, 3) of the image rectangle back-projected to ``depth``."""
    return _transform(pose, _back_project(camera, _image_corners(camera), depth))


def _frustum(ax, camera, pose, corners, colour="0.15", lw=1.0, gid="frustum"):
    """The camera's field of view: four edges from the centre to ``corners`` and the far
    rectangle (a translucent face)."""
    centre = pose[:3, 3]
    segments = [np.array([centre, corner]) for corner in corners]
    segments.append(np.vstack([corners, corners[:1]]))
    for segment in segments:
        ax.plot(*segment.T, color=colour, lw=lw, gid=gid, **_CLIP)
    face = Poly3DCollection([corners], facecolor="0.6", alpha=0.15, edgecolor="none")
    ax.add_collection3d(_gid(face, gid), **_CLIP)


def _clip_segment(start, end, low, high):
    """The part of the segment inside the box ``[low, high]`` (Liang-Barsky), or None."""
    delta = end - start
    t0, t1 = 0.0, 1.0
    for axis in range(3):
        if abs(delta[axis]) < 1e-15:
            if not low[axis] <= start[axis] <= high[axis]:
                return None
            continue
        ta = (low[axis] - start[axis]) / delta[axis]
        tb = (high[axis] - start[axis]) / delta[axis]
        t0, t1 = max(t0, min(ta, tb)), min(t1, max(ta, tb))
    if t1 <= t0:
        return None
    return np.array([start + t0 * delta, start + t1 * delta])


def _clipped_plot(ax, points, box, gid, ls, **style):
    """A 3-D polyline cut at the box ``(low, high)``: a close-up shows a link up to its
    edge instead of dropping it."""
    drawn = []
    for start, end in zip(points[:-1], points[1:], strict=True):
        part = _clip_segment(start, end, *box)
        if part is not None:
            drawn.append(ax.plot(*part.T, ls=ls, gid=gid, **style)[0])
    return drawn


def _image_plane(ax, camera, depth, pose=None, gid="image-plane", alpha=0.12):
    """The image rectangle at ``depth`` (camera frame, or ``pose`` applied): a patch."""
    corners = _back_project(camera, _image_corners(camera), depth)
    if pose is not None:
        corners = _transform(pose, corners)
    patch = Poly3DCollection(
        [corners], facecolor="#1f77b4", alpha=alpha, edgecolor="#1f77b4", linewidths=1.0
    )
    ax.add_collection3d(_gid(patch, gid), **_CLIP)
    return corners


def _equal_aspect(ax, points, pad=0.08, floor=0.3):
    """Limits around ``points`` (N, 3) with one scale on every axis: the box aspect is the
    ranges. A range shorter than ``floor`` times the longest is widened (empty space,
    the scale kept), so that a flat scene still gets a readable box."""
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    points = points[np.all(np.isfinite(points), axis=1)]
    low, high = points.min(axis=0), points.max(axis=0)
    span = high - low
    longest = max(float(span.max()), 1e-6)
    half = 0.5 * np.maximum(span, floor * longest) + pad * longest
    centre = 0.5 * (low + high)
    ax.set_xlim(centre[0] - half[0], centre[0] + half[0])
    ax.set_ylim(centre[1] - half[1], centre[1] + half[1])
    ax.set_zlim(centre[2] - half[2], centre[2] + half[2])
    ax.set_box_aspect(tuple(2.0 * half))
    ax.set_proj_type("ortho")
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_major_locator(MaxNLocator(4))
    return centre - half, centre + half


def _metre_labels(ax, names=("x", "y", "z"), frame="b"):
    ax.set_xlabel(f"{names[0]}$_{frame}$ (m)", labelpad=6)
    ax.set_ylabel(f"{names[1]}$_{frame}$ (m)", labelpad=6)
    ax.set_zlabel(f"{names[2]}$_{frame}$ (m)", labelpad=6)
    ax.tick_params(labelsize=7)


def _frame_legend_handles():
    return [
        Line2D([], [], color=AXIS_COLOURS[0], lw=2, label="frame x axis"),
        Line2D([], [], color=AXIS_COLOURS[1], lw=2, label="frame y axis"),
        Line2D([], [], color=AXIS_COLOURS[2], lw=2, label="frame z axis"),
    ]


def _image_axes(ax, width, height):
    """Pixel axes with the image border, ``v`` pointing down as in an image."""
    _gid(
        ax.plot([0, width, width, 0, 0], [0, 0, height, height, 0], color="0.4", lw=1.0)[0],
        "image-border",
    )
    pad = 0.04 * max(width, height)
    ax.set_xlim(-pad, width + pad)
    ax.set_ylim(height + pad, -pad)
    ax.set_aspect("equal")
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")


def _fmt(values, digits=2):
    return "[" + ", ".join(f"{v:.{digits}f}" for v in np.ravel(values)) + "]"


# -- Fig. 1: the setup -------------------------------------------------------------------
def plot_setup(system, q=None, frustum_depth=None):
    """Fig. 1: the eye-in-hand setup at joints ``q``, drawn from the system's models.

    Two 3-D panels in the base frame, equal scales: (a) the whole setup, (b) a close-up of
    the hand (what leaves its box is cut at the box). Each shows the arm (the origins of
    its DH frames ``arm.fkine_all(q)`` joined as links), the camera (its field of view as
    a frustum, from the intrinsics and ``T_ec``; the camera pose is ``Te(q) T_ec``), the
    feature (the true points ``system.points`` or the true line ``system.line_point``,
    ``line_direction``) with the camera's line of sight to it, and the base {b},
    end-effector {e} and camera {c} frames as RGB triads, labelled in (b) (in (a) the
    hand's two triads are too close to tell apart).

    Parameters
    ----------
    system : PointServoSystem or LineServoSystem
    q : array_like, shape (n,), optional
        Joint angles (rad); the system's ``q0`` by default.
    frustum_depth : float, optional
        Length (m) of the drawn field of view in panel (a); by default a fifth of the
        distance from the camera to the feature.

    Returns
    -------
    matplotlib.figure.Figure
        Two 3-D axes. Gids: ``"links"``, ``"triad:{base,end-effector,camera}:{x,y,z}"``,
        ``"label:{base,end-effector,camera}"``, ``"frustum"``, ``"feature"`` (the points or
        the line) and ``"sight"``.
    """
    q = _joints(system, q)
    frames, te, tc = _poses(system, q)
    camera = system.camera
    centre = tc[:3, 3]
    is_line = isinstance(system, LineServoSystem)
    if is_line:
        target = _line_near_axis(system, tc)
        direction = system.line_direction / np.linalg.norm(system.line_direction)
        half = max(0.6 * np.linalg.norm(target - centre), 0.05)
        feature = target + np.outer([-half, half], direction)
        targets = target[None, :]
    else:
        feature = np.atleast_2d(system.points)
        targets = feature
    distance = float(np.max(np.linalg.norm(targets - centre, axis=1)))
    depth = 0.2 * distance if frustum_depth is None else float(frustum_depth)
    origins = frames[:, :3, 3]
    # the same view of the arm whichever way joint 1 turned it
    azimuth = -62.0 + float(np.degrees(np.arctan2(te[1, 3], te[0, 3])))
    if is_line:  # from the side that shows the line longest (least foreshortened)
        sides = (azimuth, azimuth + 124.0)
        azimuth = min(
            sides,
            key=lambda a: abs(
                np.cos(np.radians(a)) * direction[0] + np.sin(np.radians(a)) * direction[1]
            ),
        )

    fig = plt.figure(figsize=(12.0, 5.8))
    overview = fig.add_subplot(1, 2, 1, projection="3d")
    hand = fig.add_subplot(1, 2, 2, projection="3d")
    hand_points = np.vstack([te[:3, 3], centre])
    hand_size = max(float(np.ptp(hand_points, axis=0).max()), 0.02)
    scene_size = float(np.ptp(np.vstack([origins, feature, centre]), axis=0).max())
    for ax in (overview, hand):
        in_hand = ax is hand
        length = 0.6 * hand_size if in_hand else 0.09 * scene_size
        corners = _frustum_corners(camera, tc, 2.0 * hand_size if in_hand else depth)
        if in_hand:
            tips = [pose[:3, 3] + 1.25 * length * pose[:3, :3].T for pose in (te, tc)]
            box = _equal_aspect(ax, np.vstack([hand_points, corners, *tips]), pad=0.05, floor=0.6)
        else:
            region = np.vstack([origins, feature, centre, corners])
            box = _equal_aspect(ax, region, pad=0.06, floor=0.35)
        _clipped_plot(ax, origins, box, "links", "-", color=_LINK, lw=4)
        inside = np.all((origins >= box[0]) & (origins <= box[1]), axis=1)
        ax.plot(*origins[inside].T, "o", color=_LINK, ms=5, mfc="white", ls="none", gid="joints")
        _frustum(ax, camera, tc, corners)
        for x in targets:
            _clipped_plot(ax, np.array([centre, x]), box, "sight", "--", color="0.45", lw=1.0)
        if is_line:
            _clipped_plot(ax, feature, box, "feature", "-", color=_FEATURE, lw=2.5)
        else:
            ax.plot(*feature.T, "o", color=_FEATURE, ms=7, ls="none", gid="feature", **_CLIP)
        labels = []
        if in_hand:
            labels.append(_triad(ax, frames[0], length, "base"))
            labels.append(_triad(ax, te, length, "end-effector", "{e}"))
            labels.append(_triad(ax, tc, length, "camera", "{c}"))
            _axis_letters(ax, te, length, ("x$_e$", "y$_e$", "z$_e$"))
            _axis_letters(ax, tc, length, ("x$_c$", "y$_c$", "z$_c$"))
        else:
            labels.append(_triad(ax, frames[0], length, "base", "{b} base"))
            _triad(ax, te, 0.6 * length, "end-effector")
            _triad(ax, tc, 0.6 * length, "camera")
            hand_centre = 0.5 * (te[:3, 3] + centre)
            _label3d(ax, hand_centre, "{e}, {c}: see (b)", (0, 22), fontsize=8)
        _metre_labels(ax)
        ax.view_init(elev=22, azim=azimuth)
        _place_triad_labels(ax, labels)
        if not in_hand:
            for i, x in enumerate(targets):
                if is_line:
                    name = "line L"
                else:
                    name = f"x$_{i + 1}$" if len(targets) > 1 else "feature point x"
                if len(targets) > 1:  # several points: each label away from the others
                    _label_away(ax, x, targets.mean(axis=0), name, fontsize=9)
                else:
                    _label3d(ax, x, name, (0, 12), fontsize=9)
    overview.set_title(f"(a) eye-in-hand setup (cf. Fig. 1), q = {_fmt(q)} rad", fontsize=10)
    hand.set_title("(b) the hand: end-effector {e} and camera {c}", fontsize=10)
    handles = [
        Line2D([], [], color=_LINK, lw=4, marker="o", mfc="white", label="arm (DH frame origins)"),
        *_frame_legend_handles(),
        Line2D([], [], color="0.15", lw=1, label="camera field of view"),
        Line2D([], [], color="0.45", lw=1, ls="--", label="line of sight"),
        Line2D(
            [],
            [],
            color=_FEATURE,
            lw=2.5 if is_line else 0,
            marker=None if is_line else "o",
            label="feature line" if is_line else "feature point(s)",
        ),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=7, fontsize=8, frameon=False)
    fig.subplots_adjust(left=0.03, right=0.96, bottom=0.1, top=0.92, wspace=0.12)
    return fig


# -- the projection of a point (Eqs. (3)-(6)) -------------------------------------------
#: Camera-frame drawings are turned rigidly so that the optical axis runs across the plot
#: and y_c points down: plot coordinates (X, Y, Z) = (z_c, -x_c, -y_c), a rotation. The
#: tick labels give camera-frame values (x_c = -Y, y_c = -Z).
CAMERA_VIEW = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _to_view(points):
    return np.asarray(points, dtype=float) @ CAMERA_VIEW.T


def _view_pose():
    pose = np.eye(4)
    pose[:3, :3] = CAMERA_VIEW
    return pose


def _camera_axes(ax):
    """Label a `CAMERA_VIEW` plot in camera-frame coordinates and set its view: z_c to
    the right, y_c down, x_c towards the reader."""
    negate = FuncFormatter(lambda value, _position: f"{-value + 0.0:.3g}")
    ax.yaxis.set_major_formatter(negate)
    ax.zaxis.set_major_formatter(negate)
    ax.set_xlabel("z$_c$ (m)", labelpad=6)
    ax.set_ylabel("x$_c$ (m)", labelpad=6)
    ax.set_zlabel("y$_c$ (m)", labelpad=6)
    ax.tick_params(labelsize=7)
    ax.view_init(elev=18, azim=-48)
    _ticks_by_screen_length(ax)


def plot_point_projection(system, q=None, point=0, image_depth=None):
    """The pinhole projection of a feature point (Eqs. (3)-(6)), in the camera frame.

    Left, 3-D (camera frame {c}, equal scales, turned by `CAMERA_VIEW` so that the optical
    axis runs across): the camera centre O_c and its triad, the optical axis, the image
    plane (a patch at depth ``image_depth``: the image's pixels back-projected there, so
    its size is the field of view), the principal point O_i, the feature ``c x`` (the true
    point in the camera frame), the ray from O_c to it, its image ``p`` where the ray
    crosses the plane (from the measured pixel ``y``), and its depth ``c z`` along the
    optical axis. Right: the same image in pixels, ``y = (u, v)`` from
    ``system.measure(q)`` and the principal point ``(u0, v0)``.

    Parameters
    ----------
    system : PointServoSystem
    q : array_like, optional
        Joint angles; ``system.q0`` by default.
    point : int, optional
        Which feature point.
    image_depth : float, optional
        Depth (m) at which the image plane is drawn: half the point's depth by default
        (the picture is the same at any depth, up to scale; ``1.0`` draws the normalized
        image plane ``K^-1 [u; v; 1]``, here beyond the point). The model has no metric
        focal length, only the focal lengths in pixels ``a_u, a_v``.

    Returns
    -------
    matplotlib.figure.Figure
        A 3-D axes and an image axes. Gids: ``"triad:camera:*"``, ``"optical-axis"``,
        ``"image-plane"``, ``"ray"``, ``"feature"``, ``"projection"``,
        ``"principal-point"``, ``"depth"``; on the image axes ``"image-border"``,
        ``"projection"`` and ``"principal-point"``. 3-D data are in `CAMERA_VIEW`
        coordinates.
    """
    if not isinstance(system, PointServoSystem):
        raise TypeError(
            f"plot_point_projection needs a PointServoSystem, got {type(system).__name__}"
        )
    q = _joints(system, q)
    _, _, tc = _poses(system, q)
    camera = system.camera
    x_c = _transform(invert_transform(tc), np.atleast_2d(system.points)[point])[0]
    image, depths = system.measure(q)
    y, cz = image[point], float(depths[point])
    which = f"feature point {point + 1}" if len(image) > 1 else "the feature point"
    depth = 0.5 * cz if image_depth is None else float(image_depth)
    p = _back_project(camera, y, depth)[0]  # the measured pixel, on the drawn plane
    principal = _back_project(camera, [camera.u0, camera.v0], depth)[0]
    plane = _back_project(camera, _image_corners(camera), depth)
    far = 1.12 * max(cz, depth)
    length = 0.15 * far
    rise = -0.6 * np.ptp(plane[:, 1])  # the depth's dimension line, above the axis
    bar = np.array([[0.0, rise, 0.0], [0.0, rise, cz]])
    foot = np.array([0.0, 0.0, cz])

    fig = plt.figure(figsize=(13.0, 5.4))
    grid = fig.add_gridspec(1, 2, width_ratios=[1.6, 1.0])
    ax = fig.add_subplot(grid[0], projection="3d")
    flat = fig.add_subplot(grid[1])
    _image_plane(ax, camera, depth, pose=_view_pose())
    ax.plot(*_to_view([[0, 0, 0], [0, 0, far]]).T, color="0.3", lw=1.0, ls="-.", gid="optical-axis")
    reach = max(1.0, depth / cz)  # through the point, and on to a plane drawn beyond it
    ax.plot(*_to_view([np.zeros(3), reach * x_c]).T, color="C1", lw=1.5, gid="ray")
    ax.plot(*_to_view(x_c), "o", color=_FEATURE, ms=7, gid="feature")
    ax.plot(*_to_view(p), "o", color="C1", ms=7, mfc="white", mew=1.8, gid="projection")
    ax.plot(*_to_view(principal), "+", color="0.2", ms=10, mew=1.5, gid="principal-point")
    ax.plot(*_to_view([x_c, foot]).T, color="0.5", lw=0.8, ls=":", gid="depth")
    ax.plot(*_to_view([[0, 0, cz], [0, rise, cz]]).T, color="0.5", lw=0.8, ls=":", gid="depth")
    ax.plot(*_to_view(bar).T, color="0.2", lw=1.0, marker="|", ms=9, gid="depth")
    _triad(ax, _view_pose(), length, "camera", lw=1.8)
    _axis_letters(ax, _view_pose(), length, ("x$_c$", "y$_c$", "z$_c$"))
    _label3d(ax, _to_view(bar.mean(axis=0)), f"$^c z$ = {cz:.3f} m", (0, 9), fontsize=9)
    _label3d(ax, [0, 0, 0], "O$_c$", (-12, 6), fontsize=10)
    _label3d(ax, _to_view(principal), "O$_i$", (-10, 8), fontsize=9)
    _label3d(ax, _to_view(p), "p", (9, -9), fontsize=10, color="C1")
    _label3d(ax, _to_view(x_c), "$^c$x", (9, -10), fontsize=10, color=_FEATURE)
    _label3d(
        ax,
        _to_view(plane[2]),
        f"image plane, z$_c$ = {depth:.3f} m",
        (0, -12),
        fontsize=8,
        color="#1f77b4",
    )
    _equal_aspect(
        ax, _to_view(np.vstack([plane, x_c, foot, [0, 0, far], bar, np.zeros(3)])), floor=0.3
    )
    _camera_axes(ax)
    ax.set_title(f"projection of {which}, camera frame {{c}}, q = {_fmt(q)} rad", fontsize=10)

    _image_axes(flat, camera.width, camera.height)
    flat.plot(*y, "o", color="C1", ms=8, mfc="white", mew=2, gid="projection")
    flat.plot(camera.u0, camera.v0, "+", color="0.2", ms=12, mew=1.5, gid="principal-point")
    flat.annotate(
        f"y = ({y[0]:.1f}, {y[1]:.1f}) px",
        y,
        xytext=(0, 14 if y[1] > 0.5 * camera.height else -14),  # towards the image centre
        textcoords="offset points",
        ha="center",
        va="center",
        fontsize=9,
        color="C1",
    )
    flat.annotate(
        f"(u$_0$, v$_0$) = ({camera.u0:.0f}, {camera.v0:.0f})",
        (camera.u0, camera.v0),
        xytext=(0, 12),
        textcoords="offset points",
        ha="center",
        fontsize=9,
    )
    flat.set_title(
        f"its image y = P T$_e^{{-1}}$x / $^c z$ (Eq. (4)), {camera.width} x {camera.height} px",
        fontsize=10,
    )
    handles = [
        Line2D([], [], color="C1", lw=1.5, label="ray from O$_c$ to the point"),
        Line2D([], [], color="0.3", lw=1, ls="-.", label="optical axis z$_c$"),
        Line2D([], [], color=_FEATURE, marker="o", lw=0, label="feature point $^c$x"),
        Line2D([], [], color="C1", marker="o", mfc="white", lw=0, label="its image p, y"),
        Line2D([], [], color="0.2", marker="+", lw=0, ms=9, label="principal point O$_i$"),
        Line2D([], [], color="#1f77b4", lw=6, alpha=0.3, label="image plane (field of view)"),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=6, fontsize=8, frameon=False)
    fig.subplots_adjust(left=0.02, right=0.97, bottom=0.12, top=0.9, wspace=0.12)
    return fig


# -- Fig. 2: the projection of a line ---------------------------------------------------
def plot_line_projection(system, q=None, image_depth=None, view=None):
    """Fig. 2: the projection geometry of a line feature, in the camera frame.

    Left, 3-D (camera frame, equal scales, turned by `CAMERA_VIEW`): the true 3-D line L
    (the part the camera sees, lengthened by a quarter at each end), two of its points P
    and P1 and its direction u; the camera centre O_c; the interpretation plane through
    O_c and L (a translucent patch) and its unit normal ``n_c`` (an arrow from the patch's
    centre); the image plane at depth ``image_depth`` (the image's pixels back-projected
    there: its size is the field of view) with the principal point, the images p, p1 of
    P, P1, the image line l and its direction ``iu``. The camera of the experiments sees
    about 17 deg across, so at true scale the image plane is small: the right panel shows
    it in pixels, with the line ``n`` from ``system.measure(q)``, p, p1, ``iu``, the
    principal point O_i and ``(n1, n2)``, the direction normal to the image line.

    The plane's normal in the camera frame is ``n_c ∝ O_cP × u`` (Eq. (15)); the
    controller's ``n = b / |b|`` (Eqs. (16), (20)) is the same plane's normal in pixel
    coordinates, ``n ∝ K^-T n_c`` (``(K a) × (K c) = det(K) K^-T (a × c)``).

    Parameters
    ----------
    system : LineServoSystem
    q : array_like, optional
        Joint angles; ``system.q0`` by default.
    image_depth : float, optional
        Depth (m) of the drawn image plane; by default 0.7 times the depth of the nearest
        point of L that the camera sees (so the plane lies between O_c and L).
    view : (a, b, c), optional
        The direction the 3-D panel is seen from, ``a z_c + b n_c + c (z_c × n_c)``
        (default ``(0.5, 0.85, 0.4)``: both planes seen obliquely); the view is rolled so
        that z_c runs to the right.

    Returns
    -------
    matplotlib.figure.Figure
        A 3-D axes and an image axes. Gids: ``"feature"`` (the line L), ``"P"``, ``"P1"``,
        ``"u"``, ``"interpretation-plane"``, ``"normal"``, ``"image-plane"``,
        ``"image-line"``, ``"p"``, ``"p1"``, ``"iu"``, ``"ray"``, ``"principal-point"``;
        on the image axes ``"image-border"``, ``"image-line"``, ``"p"``, ``"p1"``,
        ``"iu"``, ``"principal-point"``, ``"normal"``. 3-D data are in `CAMERA_VIEW`
        coordinates.

    Raises
    ------
    TypeError
        For a system that is not a `LineServoSystem`.
    ValueError
        If the image line misses the image at ``q``.
    """
    if not isinstance(system, LineServoSystem):
        raise TypeError(
            f"plot_line_projection needs a LineServoSystem, got {type(system).__name__}"
        )
    q = _joints(system, q)
    _, _, tc = _poses(system, q)
    camera = system.camera
    to_camera = invert_transform(tc)
    point_c = _transform(to_camera, system.line_point)[0]
    unit = system.line_direction / np.linalg.norm(system.line_direction)
    direction_c = to_camera[:3, :3] @ unit
    normals, _ = system.measure(q)
    n = normals[0]
    segment = image_line_segment(n, camera.width, camera.height)
    if segment is None:
        raise ValueError(f"the image of the system's line misses the image at q = {_fmt(q)}")
    s_low, s_high = _visible_span(camera, segment, point_c, direction_c)
    span = s_high - s_low
    big_p = point_c + (s_low + 0.2 * span) * direction_c
    big_p1 = point_c + (s_low + 0.8 * span) * direction_c
    ends = point_c + np.outer([s_low - 0.25 * span, s_high + 0.25 * span], direction_c)
    nearest = min(float((point_c + s * direction_c)[2]) for s in (s_low, s_high))
    depth = 0.7 * nearest if image_depth is None else float(image_depth)
    p, p1 = depth * big_p / big_p[2], depth * big_p1 / big_p1[2]
    chord = _back_project(camera, segment, depth)
    plane = _back_project(camera, _image_corners(camera), depth)
    normal_c = np.cross(big_p, direction_c)
    normal_c /= np.linalg.norm(normal_c)
    size = float(np.ptp(np.vstack([plane, ends, np.zeros(3)]), axis=0).max())
    arrow = 0.2 * size
    image_direction = (p1 - p) / np.linalg.norm(p1 - p)

    fig = plt.figure(figsize=(13.5, 5.8))
    grid = fig.add_gridspec(1, 2, width_ratios=[1.6, 1.0])
    ax = fig.add_subplot(grid[0], projection="3d")
    flat = fig.add_subplot(grid[1])
    _image_plane(ax, camera, depth, pose=_view_pose())
    triangle = Poly3DCollection(
        [_to_view(np.vstack([np.zeros(3), ends]))],
        facecolor=_PLANE,
        alpha=0.16,
        edgecolor=_PLANE,
        lw=0.6,
    )
    ax.add_collection3d(_gid(triangle, "interpretation-plane"))
    ax.plot(*_to_view(ends).T, color=_FEATURE, lw=2.5, gid="feature")
    ax.plot(*_to_view(chord).T, color="C1", lw=2.0, gid="image-line")
    for name, x, image_of in (("P", big_p, p), ("P1", big_p1, p1)):
        ax.plot(*_to_view([np.zeros(3), x]).T, color="0.45", lw=0.9, ls="--", gid="ray")
        ax.plot(*_to_view(x), "o", color=_FEATURE, ms=6, gid=name)
        ax.plot(*_to_view(image_of), "o", color="C1", ms=5, mfc="white", mew=1.5, gid=name.lower())
    principal = _back_project(camera, [camera.u0, camera.v0], depth)[0]
    ax.plot(*_to_view(principal), "+", color="0.2", ms=9, mew=1.5, gid="principal-point")
    along = 0.45 * float(np.linalg.norm(big_p1 - big_p))
    _arrow(ax, _to_view(big_p), _to_view(along * direction_c), "#7f0000", "u", lw=3.0, ratio=0.35)
    _arrow(ax, _to_view(p), _to_view(0.5 * arrow * image_direction), "C1", "iu", lw=2.0, ratio=0.3)
    middle = np.vstack([np.zeros(3), ends]).mean(axis=0)  # the normal at the patch's centre
    _arrow(
        ax, _to_view(middle), _to_view(1.5 * arrow * normal_c), _PLANE, "normal", lw=2.6, ratio=0.25
    )
    region = np.vstack([plane, ends, np.zeros(3), middle + 1.6 * arrow * normal_c])
    _equal_aspect(ax, _to_view(region), floor=0.35)
    _camera_axes(ax)
    # an oblique view that shows both planes: partly along the optical axis (the image
    # plane), partly along the interpretation plane's normal; z_c runs to the right
    mix = (0.5, 0.85, 0.4) if view is None else view
    across = np.cross([0.0, 0.0, 1.0], normal_c)
    eye = mix[0] * np.array([0.0, 0.0, 1.0]) + mix[1] * normal_c + mix[2] * across
    _look(ax, _to_view(eye), _to_view([0.0, 0.0, 1.0]))
    labels = (  # (anchor, away from, text, colour): each label is moved off its anchor
        (big_p, np.zeros(3), "P", _FEATURE),
        (big_p1, np.zeros(3), "P$_1$", _FEATURE),
        (big_p + 0.5 * along * direction_c, np.zeros(3), "u", _FEATURE),
        (middle + 1.5 * arrow * normal_c, middle, "n$_c$", _PLANE),
        (np.zeros(3), principal, "O$_c$", "black"),
        (ends[1], ends[0], "L", _FEATURE),
    )
    for anchor, away, text, colour in labels:
        _label_away(ax, _to_view(anchor), _to_view(away), text, color=colour, fontsize=10)
    lowest = plane[np.argmin(_screen(ax, _to_view(plane))[:, 1])]
    _label3d(
        ax,
        _to_view(lowest),
        "image plane (right: in pixels)",
        (4, -12),
        color="#1f77b4",
        fontsize=9,
        ha="right",
    )
    ax.set_title(
        f"projection of a line, camera frame {{c}} (cf. Fig. 2), q = {_fmt(q)} rad", fontsize=10
    )

    _image_axes(flat, camera.width, camera.height)
    flat.plot(*segment.T, color="C1", lw=2.0, gid="image-line")
    p_px = (camera.K @ (p / p[2]))[:2]
    p1_px = (camera.K @ (p1 / p1[2]))[:2]
    for name, pixel, text in (("p", p_px, "p"), ("p1", p1_px, "p$_1$")):
        flat.plot(*pixel, "o", color="C1", ms=7, mfc="white", mew=1.8, gid=name)
        flat.annotate(
            text,
            pixel,
            xytext=(0, 10),
            textcoords="offset points",
            ha="center",
            color="C1",
            fontsize=10,
        )
    flat.plot(camera.u0, camera.v0, "+", color="0.2", ms=12, mew=1.5, gid="principal-point")
    flat.annotate(
        "O$_i$", (camera.u0, camera.v0), xytext=(8, 8), textcoords="offset points", fontsize=9
    )
    step = 0.18 * (p1_px - p_px)
    flat.annotate(
        "",
        xy=p_px + step,
        xytext=p_px,
        arrowprops={"arrowstyle": "-|>", "color": "C1", "lw": 2.5, "mutation_scale": 18},
    ).set_gid("iu")
    flat.annotate(
        "$^i$u", p_px + step, xytext=(4, -14), textcoords="offset points", color="C1", fontsize=10
    )
    middle = 0.5 * (p_px + p1_px)
    towards = n[:2] / np.linalg.norm(n[:2])
    if towards @ (np.array([camera.u0, camera.v0]) - middle) > 0:
        towards = -towards  # away from O_i; the image line gives (n1, n2) up to its sign
    reach = 0.12 * max(camera.width, camera.height)
    flat.annotate(
        "",
        xy=middle + reach * towards,
        xytext=middle,
        arrowprops={"arrowstyle": "-|>", "color": _PLANE, "lw": 2.0, "mutation_scale": 18},
    ).set_gid("normal")
    flat.annotate(
        "±(n$_1$, n$_2$)",
        middle + reach * towards,
        xytext=(16 * towards[0], -16 * towards[1]),
        textcoords="offset points",
        color=_PLANE,
        ha="center",
        va="center",
        fontsize=9,
    )
    flat.set_title(f"its image l: n$^T$[u, v, 1] = 0, n = {_fmt(n, 4)} (Eq. (16))", fontsize=10)
    handles = [
        Line2D(
            [], [], color=_FEATURE, lw=2.5, label="3-D line L, its points P, P$_1$, direction u"
        ),
        Line2D([], [], color="C1", lw=2.0, label="image line l, p, p$_1$, $^i$u"),
        Line2D(
            [], [], color=_PLANE, lw=6, alpha=0.35, label="interpretation plane through O$_c$ and L"
        ),
        Line2D([], [], color=_PLANE, lw=2.4, label="its normal n$_c$ ∝ K$^T$n"),
        Line2D(
            [], [], color="#1f77b4", lw=6, alpha=0.3, label=f"image plane, z$_c$ = {depth:.3f} m"
        ),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=5, fontsize=8, frameon=False)
    fig.subplots_adjust(left=0.02, right=0.97, bottom=0.12, top=0.9, wspace=0.12)
    return fig


# -- Fig. 3: one point, several frames ------------------------------------------------
def plot_multiview_projection(system, qs, times=None, count=4, point=0):
    """Fig. 3: the projections of one feature point on the image planes of several frames.

    The estimator (Eq. (41)) stores images ``y(t_j)`` taken at joints ``q(t_j)``. Left,
    3-D (base frame, equal scales): the arm at ``count`` of the frames, picked evenly from
    ``qs`` (dark to light), the camera's field of view there, and the ray from the point
    ``b x`` to each camera centre. Right: the image plane of each drawn frame in pixels,
    with ``y(t_j)`` from ``system.measure(q(t_j))`` and, faint, the point's images in all
    the frames of ``qs``. The rays of a real run's frames are close together (a few cm of
    camera motion at half a metre): the images on the right show what differs.

    Parameters
    ----------
    system : PointServoSystem
    qs : array_like, shape (k, n)
        Joint angles of the frames, e.g. a run's ``frame_q``.
    times : array_like, shape (k,), optional
        Their times (s), e.g. ``frame_t``, shown in the titles.
    count : int, optional
        How many frames to draw (evenly spaced, the first and last included).
    point : int, optional
        Which feature point.

    Returns
    -------
    matplotlib.figure.Figure
        A 3-D axes and ``count`` image axes. Gids (3-D): ``"feature"``, ``"triad:base:*"``,
        and one ``"links"``, ``"frustum"``, ``"ray"`` per drawn frame; on each image axes
        ``"image-border"``, ``"projection"`` (this frame) and ``"projections"`` (all).
    """
    if not isinstance(system, PointServoSystem):
        raise TypeError(
            f"plot_multiview_projection needs a PointServoSystem, got {type(system).__name__}"
        )
    qs = np.atleast_2d(np.asarray(qs, dtype=float))
    if qs.ndim != 2 or qs.shape[1] != system.arm.n or not np.all(np.isfinite(qs)):
        raise ValueError(
            f"qs: expected finite joint angles of shape (k, {system.arm.n}), got {qs.shape}"
        )
    if times is not None and len(np.ravel(times)) != len(qs):
        raise ValueError(
            f"times: expected {len(qs)} values (one per row of qs), got {len(np.ravel(times))}"
        )
    picks = np.unique(np.linspace(0, len(qs) - 1, min(int(count), len(qs))).round().astype(int))
    x = np.atleast_2d(system.points)[point]
    camera = system.camera
    images = np.array([system.measure(q)[0][point] for q in qs])
    cmap = plt.get_cmap("viridis")
    colours = [cmap(0.85 * rank / max(len(picks) - 1, 1)) for rank in range(len(picks))]

    fig = plt.figure(figsize=(13.0, 6.0))
    columns = 2 if len(picks) > 1 else 1
    rows = int(np.ceil(len(picks) / columns))
    grid = fig.add_gridspec(rows, 1 + columns, width_ratios=[2.2] + [1.0] * columns)
    ax = fig.add_subplot(grid[:, 0], projection="3d")
    everything = [x[None, :]]
    distance = float(np.linalg.norm(x - _poses(system, qs[picks[0]])[2][:3, 3]))
    for colour, j in zip(colours, picks, strict=True):
        frames, _, tc = _poses(system, qs[j])
        origins = frames[:, :3, 3]
        ax.plot(*origins.T, "-o", color=colour, lw=2.5, ms=3, gid="links")
        corners = _frustum_corners(camera, tc, 0.15 * distance)
        _frustum(ax, camera, tc, corners, colour=colour, lw=0.8)
        ax.plot(*np.array([x, tc[:3, 3]]).T, color=colour, lw=0.9, ls="--", gid="ray")
        everything += [origins, corners]
    ax.plot(*x, "o", color=_FEATURE, ms=8, gid="feature")
    _label3d(ax, x, "$^b$x", (0, 12), color=_FEATURE, fontsize=11)
    scene = np.vstack(everything)
    length = 0.08 * float(np.ptp(scene, axis=0).max())
    labels = [_triad(ax, np.eye(4), length, "base", "{b}")]
    _equal_aspect(ax, scene, floor=0.35)
    _metre_labels(ax)
    heading = _poses(system, qs[picks[0]])[1]
    ax.view_init(elev=22, azim=-62.0 + float(np.degrees(np.arctan2(heading[1, 3], heading[0, 3]))))
    _place_triad_labels(ax, labels)
    ax.set_title(
        f"one point seen from {len(picks)} of the {len(qs)} frames q(t$_j$) (cf. Fig. 3)",
        fontsize=10,
    )
    for rank, (colour, j) in enumerate(zip(colours, picks, strict=True)):
        flat = fig.add_subplot(grid[rank // columns, 1 + rank % columns])
        _image_axes(flat, camera.width, camera.height)
        flat.plot(*images.T, ".", color="0.75", ms=3, gid="projections")
        flat.plot(*images[j], "o", color=colour, ms=7, mec="black", mew=0.6, gid="projection")
        when = "" if times is None else f", t = {float(np.ravel(times)[j]):.2f} s"
        flat.set_title(f"frame j = {j + 1}{when}", fontsize=9, color=colour)
        flat.annotate(
            f"({images[j][0]:.0f}, {images[j][1]:.0f})",
            images[j],
            xytext=(0, -12),
            textcoords="offset points",
            ha="center",
            fontsize=8,
        )
        flat.tick_params(labelsize=7)
        flat.xaxis.label.set_size(8)
        flat.yaxis.label.set_size(8)
    handles = [
        Line2D([], [], color=colours[0], lw=2.5, label="arm and camera at the first frame drawn"),
        Line2D([], [], color=colours[-1], lw=2.5, label="... at the last"),
        Line2D(
            [], [], color="0.3", lw=0.9, ls="--", label="ray from the point to the camera centre"
        ),
        Line2D([], [], color=_FEATURE, marker="o", lw=0, label="feature point"),
        Line2D([], [], color="0.75", marker=".", lw=0, label=f"its image in all {len(qs)} frames"),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=5, fontsize=8, frameon=False)
    fig.subplots_adjust(left=0.02, right=0.98, bottom=0.12, top=0.92, wspace=0.35, hspace=0.45)
    return fig


# -- Fig. 4's counterpart: the rendered setup --------------------------------------------
def overview_points(system, q=None):
    """Base-frame points to mark on an outside view: ``{"feature": (S, 3), "camera": (3,),
    "end_effector": (3,)}`` (for a line, the point of it closest to the optical axis)."""
    _, te, tc = _poses(system, _joints(system, q))
    if isinstance(system, LineServoSystem):
        feature = _line_near_axis(system, tc)[None, :]
    else:
        feature = np.atleast_2d(system.points)
    return {"feature": feature, "camera": tc[:3, 3], "end_effector": te[:3, 3]}


def plot_overview(
    image, feature=None, camera=None, end_effector=None, title=None, feature_label="feature point"
):
    """An outside render of the setup with the feature, the camera and the end-effector
    marked (pixels of the render, e.g. from `vslib.plant_pybullet.project_overview`).

    Parameters
    ----------
    image : ndarray, shape (H, W, 3)
    feature : array_like, shape (S, 2) or (2,), optional
    camera, end_effector : array_like, shape (2,), optional
    title : str, optional
    feature_label : str, optional

    Returns
    -------
    matplotlib.figure.Figure
        One image axes. Gids: ``"render"``, ``"feature"``, ``"camera"``, ``"end-effector"``,
        ``"sight"`` (camera to each feature); the legend sits below the picture.
    """
    image = np.asarray(image)
    height, width = image.shape[:2]
    fig, ax = plt.subplots(figsize=(9.6, 6.6))
    _gid(ax.imshow(image), "render")
    if feature is not None:
        feature = np.atleast_2d(np.asarray(feature, dtype=float))
        if camera is not None:
            for x in feature:
                ax.plot(
                    *np.array([camera, x]).T, color="C2", lw=1.0, ls="--", label="line of sight"
                )[0].set_gid("sight")
        _gid(
            ax.plot(
                *feature.T, "o", mfc="none", mec="red", ms=12, mew=2, ls="none", label=feature_label
            )[0],
            "feature",
        )
    if camera is not None:
        _gid(
            ax.plot(*camera, "s", mfc="none", mec="black", ms=10, mew=1.5, label="camera")[0],
            "camera",
        )
    if end_effector is not None:
        _gid(
            ax.plot(
                *end_effector,
                "^",
                mfc="none",
                mec="C1",
                ms=10,
                mew=1.5,
                label="end-effector (DH frame n)",
            )[0],
            "end-effector",
        )
    ax.set_xlim(-0.5, width - 0.5)
    ax.set_ylim(height - 0.5, -0.5)
    ax.set_axis_off()
    handles, labels = ax.get_legend_handles_labels()
    unique = dict(zip(labels, handles, strict=True))
    if unique:
        ax.legend(
            unique.values(),
            unique.keys(),
            loc="upper center",
            bbox_to_anchor=(0.5, -0.01),
            ncol=len(unique),
            frameon=False,
        )
    ax.set_title(title or "Eye-in-hand setup in pybullet (cf. Figs. 1 and 4)")
    fig.tight_layout()
    return fig


def plot_pybullet_setup(
    scene, system, eye=(0.30, -0.75, 0.45), target=(0.38, 0.0, 0.12), width=960, height=600, q=None
):
    """Fig. 4's counterpart: an outside render of ``scene`` (a `vslib.plant_pybullet.Scene`)
    in its current state, with the feature, the camera and the end-effector of ``system``
    at ``q`` (default ``q0``; pass the scene's joints) marked. See `plot_overview`."""
    image, view, projection = scene.render_overview(
        list(eye), list(target), width=width, height=height
    )
    marks = {
        key: project_overview(x, view, projection, width, height)
        for key, x in overview_points(system, q).items()
    }
    label = (
        "feature line (closest to the optical axis)"
        if isinstance(system, LineServoSystem)
        else "feature point"
    )
    return plot_overview(
        image,
        feature=marks["feature"],
        camera=marks["camera"][0],
        end_effector=marks["end_effector"][0],
        feature_label=label,
    )


# -- the rendered camera views ----------------------------------------------------------
def _zoom_box(ax, centre, half, gid="zoom-box"):
    """The zoomed square on the full view: black dashes on a white stroke (visible on
    any background)."""
    box = Rectangle(
        (centre[0] - half, centre[1] - half),
        2 * half,
        2 * half,
        fill=False,
        ec="black",
        lw=1.0,
        ls="--",
    )
    box.set_path_effects([patheffects.withStroke(linewidth=2.5, foreground="white")])
    ax.add_patch(_gid(box, gid))


def _view_axes(ax, image, title):
    image = np.asarray(image)
    height, width = image.shape[:2]
    _gid(ax.imshow(image), "render")
    ax.set_xlim(-0.5, width - 0.5)
    ax.set_ylim(height - 0.5, -0.5)
    ax.set_xlabel("u (px)")
    ax.set_ylabel("v (px)")
    if title:
        ax.set_title(title, fontsize=10)


def _point_marks(ax, desired, detected, ms=12):
    goal = np.asarray(desired, dtype=float).reshape(-1, 2)
    _gid(
        ax.plot(*goal.T, "s", mfc="none", mec="black", ms=ms, mew=1.5, ls="none", label="desired")[
            0
        ],
        "desired",
    )
    if detected is not None:
        found = np.asarray(detected, dtype=float).reshape(-1, 2)
        _gid(
            ax.plot(*found.T, "+", color="C2", ms=ms + 2, mew=2, ls="none", label="detected")[0],
            "detected",
        )


def _view_and_zoom_axes(zoom):
    """A new figure with an image axis and, when ``zoom``, a zoom axis beside it."""
    _, axes = plt.subplots(
        1,
        2 if zoom else 1,
        figsize=(9.5 if zoom else 6.4, 4.2),
        squeeze=False,
        gridspec_kw={"width_ratios": [4, 2.2] if zoom else [1]},
        layout="constrained",
    )
    return axes[0, 0], (axes[0, 1] if zoom else None)


def plot_rendered_view(
    rgb, desired=None, detected=None, zoom=30.0, title=None, ax=None, zoom_ax=None
):
    """One rendered camera image with the desired points (squares) and the detected ones
    (crosses), and a zoom of ``2 zoom`` px about the first detected (else desired) point
    in a separate axes beside it (nothing covers the image).

    Parameters
    ----------
    rgb : ndarray, shape (H, W, 3)
    desired, detected : array_like, shape (2 S,) or (S, 2), optional
    zoom : float or None, optional
        Half width (px) of the zoom; None: no zoom axes.
    title : str, optional
    ax, zoom_ax : Axes, optional
        Draw into these (a new figure with both otherwise).

    Returns
    -------
    matplotlib.figure.Figure
    """
    own = ax is None
    if own:
        ax, zoom_ax = _view_and_zoom_axes(zoom)
    fig = ax.figure
    _view_axes(ax, rgb, title)
    if desired is not None:
        _point_marks(ax, desired, detected)
    if zoom and zoom_ax is not None and (desired is not None or detected is not None):
        source = detected if detected is not None else desired
        centre = np.asarray(source, dtype=float).reshape(-1, 2)[0]
        _zoom_box(ax, centre, zoom)
        _gid(zoom_ax.imshow(np.asarray(rgb), interpolation="nearest"), "render")
        if desired is not None:
            _point_marks(zoom_ax, desired, detected, ms=16)
        zoom_ax.set_xlim(centre[0] - zoom, centre[0] + zoom)
        zoom_ax.set_ylim(centre[1] + zoom, centre[1] - zoom)
        zoom_ax.set_title(f"zoom, {2 * zoom:.0f} px square", fontsize=9)
        zoom_ax.tick_params(labelsize=7)
    handles, labels = ax.get_legend_handles_labels()
    if own and handles:  # a caller that gave the axes places the legend itself
        fig.legend(handles, labels, loc="outside lower center", ncol=len(handles), frameon=False)
    return fig


def _view_titles(count, times, labels):
    """ "camera view at the {label} (t = ... s)" for each of ``count`` images (labels
    beyond the given ones: "image {i}")."""
    labels = list(labels or ())
    if times is not None and len(np.ravel(times)) != count:
        raise ValueError(
            f"times: expected {count} values (one per image), got {len(np.ravel(times))}"
        )
    titles = []
    for i in range(count):
        when = "" if times is None else f" (t = {float(np.ravel(times)[i]):.2f} s)"
        what = f"at the {labels[i]}" if i < len(labels) else f"image {i + 1}"
        titles.append(f"camera view {what}{when}")
    return titles


def plot_camera_views(
    images, desired, detected=None, times=None, labels=("start", "end"), zoom=30.0
):
    """The rendered camera views (e.g. at the start and the end of a run): one row per
    image, the image with the desired (squares) and detected (crosses) points, and a zoom
    beside it (`plot_rendered_view`).

    Parameters
    ----------
    images : sequence of ndarray (H, W, 3)
    desired : array_like, shape (2 S,)
        ``result.yd``.
    detected : sequence of array_like or None, optional
        Detected points per image (e.g. ``result.y_detected[0]``, ``[-1]``); None, or an
        entry None, for none (``"model"`` features).
    times : sequence of float, optional
        Time of each image, shown in the titles.
    labels : sequence of str, optional
        "camera view at the {label}".

    Returns
    -------
    matplotlib.figure.Figure
        ``2 len(images)`` axes (image, zoom per row), one legend below.
    """
    detected = [None] * len(images) if detected is None else list(detected)

    def draw(image, found, title, ax, zoom_ax):
        plot_rendered_view(image, desired, found, zoom=zoom, title=title, ax=ax, zoom_ax=zoom_ax)

    return _view_grid(images, detected, "detected", times, labels, draw)


def _view_grid(images, found, name, times, labels, draw):
    """One row per image (the image, its zoom beside it) drawn by ``draw(image, found_i,
    title, ax, zoom_ax)``, one legend below: `plot_camera_views`, `plot_line_camera_views`."""
    count = len(images)
    if len(found) != count:
        raise ValueError(f"{name}: expected {count} entries (one per image), got {len(found)}")
    fig, axes = plt.subplots(
        count,
        2,
        figsize=(9.0, 3.9 * count),
        squeeze=False,
        gridspec_kw={"width_ratios": [4, 2.2]},
        layout="constrained",
    )
    for row, (image, entry, title) in enumerate(
        zip(images, found, _view_titles(count, times, labels), strict=True)
    ):
        draw(image, entry, title, axes[row, 0], axes[row, 1])
    handles, names = axes[0, 0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, names, loc="outside lower center", ncol=len(handles), frameon=False)
    return fig


def _closest_to_centre(segment, width, height):
    start, end = segment
    direction = (end - start) / np.linalg.norm(end - start)
    centre = np.array([0.5 * width, 0.5 * height])
    s = np.clip((centre - start) @ direction, 0.0, np.linalg.norm(end - start))
    return start + s * direction


def plot_rendered_line_view(
    rgb,
    desired=None,
    found=None,
    found_label="measured",
    zoom=40.0,
    title=None,
    ax=None,
    zoom_ax=None,
):
    """One rendered camera image with the desired image line (dashed, black) and the
    measured one (green), given as normals ``n`` (``n . [u, v, 1] = 0``), and a zoom on
    the measured line where it passes closest to the image centre, beside the image.

    Returns
    -------
    matplotlib.figure.Figure
        Gids: ``"render"``, ``"desired"``, ``"found"``, ``"zoom-box"``.
    """
    own = ax is None
    if own:
        ax, zoom_ax = _view_and_zoom_axes(zoom)
    fig = ax.figure
    height, width = np.asarray(rgb).shape[:2]
    _view_axes(ax, rgb, title)
    segments = {}
    for key, normal, style in (
        ("desired", desired, {"color": "black", "ls": "--", "lw": 1.2, "label": "desired"}),
        ("found", found, {"color": "C2", "lw": 1.2, "label": found_label}),
    ):
        if normal is None:
            continue
        segment = image_line_segment(np.ravel(normal), width, height)
        if segment is None:
            continue
        segments[key] = (segment, style)
        _gid(ax.plot(*segment.T, **style)[0], key)
    anchor = segments.get("found", segments.get("desired"))
    if zoom and zoom_ax is not None and anchor is not None:
        centre = _closest_to_centre(anchor[0], width, height)
        _zoom_box(ax, centre, zoom)
        _gid(zoom_ax.imshow(np.asarray(rgb), interpolation="nearest"), "render")
        for key, (segment, style) in segments.items():
            _gid(zoom_ax.plot(*segment.T, **style)[0], key)
        zoom_ax.set_xlim(centre[0] - zoom, centre[0] + zoom)
        zoom_ax.set_ylim(centre[1] + zoom, centre[1] - zoom)
        zoom_ax.set_title(f"zoom, {2 * zoom:.0f} px square", fontsize=9)
        zoom_ax.tick_params(labelsize=7)
    handles, labels = ax.get_legend_handles_labels()
    if own and handles:  # a caller that gave the axes places the legend itself
        fig.legend(handles, labels, loc="outside lower center", ncol=len(handles), frameon=False)
    return fig


def plot_line_camera_views(
    images, desired, found, times=None, labels=("start", "end"), found_label="measured", zoom=40.0
):
    """The rendered camera views of a line run: one row per image, the image with the
    desired line ``desired`` (``result.yd``) and the measured ones ``found`` (one normal
    per image, e.g. ``result.y_detected[0]``, ``[-1]``; in ``"model"`` mode the true
    ``result.y[0]``, ``[-1]`` with ``found_label="true (model mode)"``), and a zoom.

    Returns
    -------
    matplotlib.figure.Figure
        ``2 len(images)`` axes, one legend below.
    """

    def draw(image, normal, title, ax, zoom_ax):
        plot_rendered_line_view(
            image,
            desired,
            normal,
            found_label=found_label,
            zoom=zoom,
            title=title,
            ax=ax,
            zoom_ax=zoom_ax,
        )

    return _view_grid(images, list(found), "found", times, labels, draw)


# -- runs side by side -----------------------------------------------------------------
def _positive(values):
    """``values`` with the non-positive or non-finite samples masked (NaN): a log axis
    shows neither, and a line must not bridge the gap."""
    values = np.asarray(values, dtype=float).copy()
    values[~(np.isfinite(values) & (values > 0))] = np.nan
    return values


def _one_pixel(ax, threshold):
    return ax.axhline(threshold, color="0.25", ls="--", lw=1.0, label=f"{threshold:g} px")


def plot_image_error_panels(panels, threshold=1.0):
    """Image errors of several runs side by side: one column per run, rows sharing their
    y axis. Top: ``Δu`` (solid) and ``Δv`` (dashed) per point (px); bottom: ``|Δy|`` per
    point on a log scale with the dashed ``threshold`` line, so "within 1 px" is visible.

    Parameters
    ----------
    panels : dict of str to (t, y, yd)
        Column title to a run's times ``(T,)``, image points ``(T, 2 S)`` and goal
        ``(2 S,)``, e.g. ``{"exact ODE plant": (exact.t, exact.y, exact.yd),
        "pybullet": (result.t, result.y, result.yd)}``.
    threshold : float, optional
        The reference line of the log row (px).

    Returns
    -------
    matplotlib.figure.Figure
        A ``2 x len(panels)`` grid (point ``s`` in colour ``C{s}``); one legend below.
    """
    columns = len(panels)
    fig, axes = plt.subplots(
        2,
        columns,
        figsize=(5.5 * columns, 5.6),
        sharex="col",
        sharey="row",
        squeeze=False,
        layout="constrained",
    )
    for column, (title, (t, y, yd)) in enumerate(panels.items()):
        t = np.asarray(t, dtype=float)
        error = (np.asarray(y, dtype=float).reshape(t.size, -1) - np.ravel(yd)[None, :]).reshape(
            t.size, -1, 2
        )
        top, bottom = axes[0, column], axes[1, column]
        top.axhline(0.0, color="0.6", lw=0.8)
        bottom.set_yscale("log")
        for s in range(error.shape[1]):
            colour = _COLOURS[s % len(_COLOURS)]
            name = f", point {s + 1}" if error.shape[1] > 1 else ""
            top.plot(t, error[:, s, 0], color=colour, label=f"Δu{name}")
            top.plot(t, error[:, s, 1], color=colour, ls="--", label=f"Δv{name}")
            bottom.plot(
                t,
                _positive(np.hypot(error[:, s, 0], error[:, s, 1])),
                color=colour,
                lw=1.2,
                label=f"|Δy|{name}",
            )
        _one_pixel(bottom, threshold)
        top.set_title(title)
        bottom.set_xlabel("time (s)")
        top.grid(alpha=0.3)
        bottom.grid(alpha=0.3, which="both")
        if t.size:
            bottom.set_xlim(t[0], t[-1])
    axes[0, 0].set_ylabel("image error (px)")
    axes[1, 0].set_ylabel("|Δy| (px, log scale)")
    handles, labels = [], []
    for ax in axes[:, 0]:
        more, names = ax.get_legend_handles_labels()
        handles += more
        labels += names
    fig.legend(
        handles,
        labels,
        loc="outside lower center",
        ncol=min(len(handles), 6),
        fontsize=8,
        frameon=False,
    )
    return fig


def plot_line_error_panels(panels, width, height, threshold=1.0):
    """Line errors of several groups of runs, one column per group, on log scales (the
    magnitudes): top, the image line's offset at the image centre and its largest
    distance over the image (px, with the dashed ``threshold`` line); bottom, its angle
    (deg), each against the goal (`vslib.imagelines.line_errors`). Rows share their y
    axis.

    Parameters
    ----------
    panels : dict of str to dict of str to (t, n, nd)
        Column title to {run label: (times (T,), normals (T, 3), goal (3,))}, e.g.
        ``{"exact ODE plant": {"ideal sensing": (line_exact.t, line_exact.y,
        line_exact.yd)}, "pybullet": {"config sensing": (...), "ideal joints": (...)}}``.
        The runs of one column get the line styles ``-``, ``--``, ``:`` in turn.
    width, height : float
        Image size (px).
    threshold : float, optional

    Returns
    -------
    matplotlib.figure.Figure
        A ``2 x len(panels)`` grid; a legend below each column.
    """
    styles = ("-", "--", ":", "-.")
    columns = len(panels)
    fig, axes = plt.subplots(
        2,
        columns,
        figsize=(5.6 * columns, 6.4),
        sharex="col",
        sharey="row",
        squeeze=False,
        layout="constrained",
    )
    for column, (title, runs) in enumerate(panels.items()):
        top, bottom = axes[0, column], axes[1, column]
        top.set_yscale("log")
        bottom.set_yscale("log")
        for k, (label, (t, n, nd)) in enumerate(runs.items()):
            style = styles[k % len(styles)]
            errors = line_errors(n, nd, width, height)
            top.plot(
                t,
                _positive(np.abs(errors["offset_px"])),
                "C0",
                ls=style,
                label=f"|offset|, {label}",
            )
            top.plot(
                t, _positive(errors["max_px"]), "C1", ls=style, label=f"largest distance, {label}"
            )
            bottom.plot(
                t, _positive(np.abs(errors["angle_deg"])), "C2", ls=style, label=f"|angle|, {label}"
            )
        _one_pixel(top, threshold)
        top.set_title(title)
        bottom.set_xlabel("time (s)")
        for ax in (top, bottom):
            ax.grid(alpha=0.3, which="both")
        handles, labels = [], []
        for ax in (top, bottom):
            more, names = ax.get_legend_handles_labels()
            handles += more
            labels += names
        bottom.legend(
            handles,
            labels,
            loc="upper center",
            bbox_to_anchor=(0.5, -0.18),
            ncol=2,
            fontsize=8,
            frameon=False,
        )
    axes[0, 0].set_ylabel("line error (px, log scale)")
    axes[1, 0].set_ylabel("|angle error| (deg, log scale)")
    return fig
