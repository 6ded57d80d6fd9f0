"""Diagrams (Figs. 1-3 from the models, Fig. 4's pybullet counterpart, notebook 05's
figures): each is drawn from a real system or from arrays shaped like a run's, has the
artists it promises, agrees with the models it was drawn from, holds no NaN and closes."""

import io

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.figure import Figure

import vslib
from vslib import diagrams
from vslib.camera import invert_transform
from vslib.imagelines import image_line_segment, line_errors

VIEW = diagrams.CAMERA_VIEW


@pytest.fixture(autouse=True)
def close_figures():
    yield
    plt.close("all")


@pytest.fixture(scope="module")
def point_system(repo_root):
    return vslib.build_point_system(repo_root / "data" / "experiments" / "one_point.yaml")


@pytest.fixture(scope="module")
def line_system(repo_root):
    return vslib.build_line_system(repo_root / "data" / "experiments" / "line.yaml")


def by_gid(ax, gid):
    """Lines, collections, texts and patches of ``ax`` whose gid is ``gid``."""
    artists = [*ax.lines, *ax.collections, *ax.texts, *ax.patches, *ax.images]
    return [a for a in artists if a.get_gid() == gid]


def lines_by_gid(ax, gid):
    return [a for a in ax.lines if a.get_gid() == gid]


def data3d(line):
    return np.column_stack(line.get_data_3d())


def quiver_shaft(collection):
    """Tail and tip (3,) of a one-arrow 3-D quiver (matplotlib stores the shaft tip
    first; the head's two strokes start at the tip)."""
    segments = np.asarray(collection._segments3d, dtype=float)
    tip = segments[1, 0]
    tail = segments[0, 1] if np.allclose(segments[0, 0], tip) else segments[0, 0]
    return tail, tip


def camera_pose(system, q=None):
    te = system.arm.fkine(system.q0 if q is None else q)
    return te @ system.camera.T_ec


def assert_finite_and_renders(fig):
    """Every line's data is finite, and the figure draws (label placement included)."""
    for ax in fig.axes:
        for line in ax.lines:
            data = data3d(line) if hasattr(line, "get_data_3d") else line.get_xydata()
            assert np.all(np.isfinite(data)), f"NaN in {line.get_gid() or line.get_label()}"
    fig.savefig(io.BytesIO(), format="png", dpi=40)


def assert_equal_aspect(ax):
    """One metre is as long on every axis: the box aspect follows the axis ranges."""
    ranges = np.array([np.ptp(ax.get_xlim()), np.ptp(ax.get_ylim()), np.ptp(ax.get_zlim())])
    np.testing.assert_allclose(ax.get_box_aspect() / ranges, ax.get_box_aspect()[0] / ranges[0])


# -- Fig. 1 -----------------------------------------------------------------------------
def test_setup_point_draws_the_models(point_system):
    system = point_system
    before = len(plt.get_fignums())
    fig = diagrams.plot_setup(system)
    assert isinstance(fig, Figure) and len(plt.get_fignums()) == before + 1
    overview, hand = fig.axes
    tc = camera_pose(system)
    frames = system.arm.fkine_all(system.q0)
    for ax in (overview, hand):
        assert_equal_aspect(ax)
        for frame in ("base", "end-effector", "camera"):
            for axis in "xyz":
                assert len(by_gid(ax, f"triad:{frame}:{axis}")) == 1, (frame, axis)
        # the frustum: four edges from the camera centre and the far rectangle, whose
        # corners project to the image's corners
        frustum = lines_by_gid(ax, "frustum")
        assert len(frustum) == 5
        for edge in frustum[:4]:
            np.testing.assert_allclose(data3d(edge)[0], tc[:3, 3], atol=1e-12)
        te = system.arm.fkine(system.q0)
        corners = [system.camera.project(te, c)[0] for c in data3d(frustum[4])[:4]]
        w, h = system.camera.width, system.camera.height
        np.testing.assert_allclose(corners, [[0, 0], [w, 0], [w, h], [0, h]], atol=1e-6)
        (feature,) = lines_by_gid(ax, "feature")
        np.testing.assert_allclose(data3d(feature), system.points)
        (sight,) = lines_by_gid(ax, "sight")  # cut at the close-up's box
        start, end = data3d(sight)
        np.testing.assert_allclose(start, tc[:3, 3], atol=1e-12)
        towards = (system.points[0] - start) / np.linalg.norm(system.points[0] - start)
        np.testing.assert_allclose((end - start) / np.linalg.norm(end - start), towards)
        # the camera's z arrow leaves its centre along the optical axis
        start, end = quiver_shaft(by_gid(ax, "triad:camera:z")[0])
        np.testing.assert_allclose(start, tc[:3, 3], atol=1e-12)
        axis = (end - start) / np.linalg.norm(end - start)
        np.testing.assert_allclose(axis, tc[:3, 2], atol=1e-9)
    links = np.vstack([data3d(line) for line in lines_by_gid(overview, "links")])
    np.testing.assert_allclose(links[[0, 1, 3, 5]], frames[:, :3, 3], atol=1e-12)
    # the close-up cuts the arm at its box instead of drawing outside it
    low = np.array([hand.get_xlim()[0], hand.get_ylim()[0], hand.get_zlim()[0]])
    high = np.array([hand.get_xlim()[1], hand.get_ylim()[1], hand.get_zlim()[1]])
    for line in lines_by_gid(hand, "links"):
        assert np.all(data3d(line) >= low - 1e-12) and np.all(data3d(line) <= high + 1e-12)
    assert by_gid(overview, "label:base") and by_gid(hand, "label:end-effector")
    assert by_gid(hand, "label:camera")
    assert fig.legends, "the legend sits outside the axes, in the figure"
    assert_finite_and_renders(fig)
    plt.close(fig)
    assert len(plt.get_fignums()) == before


def test_setup_line_draws_the_line(line_system):
    system = line_system
    fig = diagrams.plot_setup(system, q=system.q0 + [0.02, 0.0, 0.0])
    overview = fig.axes[0]
    (line,) = lines_by_gid(overview, "feature")
    points = data3d(line)
    offsets = points - system.line_point
    direction = system.line_direction / np.linalg.norm(system.line_direction)
    np.testing.assert_allclose(np.cross(offsets, direction), 0.0, atol=1e-12)
    assert "[1.49, 0.78, -1.06]" in overview.get_title()
    assert_finite_and_renders(fig)


# -- the projection of a point --------------------------------------------------------
def test_point_projection_agrees_with_measure(point_system):
    system = point_system
    fig = diagrams.plot_point_projection(system, image_depth=0.2)
    space, image = fig.axes
    assert_equal_aspect(space)
    y, depth = system.measure(system.q0)
    x_c = (invert_transform(camera_pose(system)) @ np.append(system.points[0], 1.0))[:3]
    (feature,) = lines_by_gid(space, "feature")
    np.testing.assert_allclose(data3d(feature)[0], VIEW @ x_c, atol=1e-12)
    # the image p, drawn from the measured pixel, lies on the ray at the plane's depth
    (projection,) = lines_by_gid(space, "projection")
    p = VIEW.T @ data3d(projection)[0]
    np.testing.assert_allclose(p, 0.2 / depth[0] * x_c, atol=1e-12)
    assert any(f"{depth[0]:.3f} m" in t.get_text() for t in space.texts)
    (pixel,) = lines_by_gid(image, "projection")
    np.testing.assert_allclose(pixel.get_xydata()[0], y[0])
    (principal,) = lines_by_gid(image, "principal-point")
    np.testing.assert_allclose(principal.get_xydata()[0], [system.camera.u0, system.camera.v0])
    assert len(by_gid(space, "image-plane")) == 1 and lines_by_gid(space, "optical-axis")
    assert_finite_and_renders(fig)


def test_point_projection_on_the_normalized_plane_beyond_the_point(point_system):
    fig = diagrams.plot_point_projection(point_system, image_depth=1.0)
    space = fig.axes[0]
    (ray,) = lines_by_gid(space, "ray")
    (projection,) = lines_by_gid(space, "projection")
    p = VIEW.T @ data3d(projection)[0]
    assert p[2] == pytest.approx(1.0)
    np.testing.assert_allclose(VIEW.T @ data3d(ray)[1], p, atol=1e-12)  # the ray reaches it
    y = point_system.measure(point_system.q0)[0][0]
    np.testing.assert_allclose(p, np.linalg.solve(point_system.camera.K, [*y, 1.0]), atol=1e-12)


def test_point_projection_refuses_a_line_system(line_system):
    with pytest.raises(TypeError, match="PointServoSystem"):
        diagrams.plot_point_projection(line_system)


# -- Fig. 2 -----------------------------------------------------------------------------
def test_line_projection_normal_is_the_measured_one(line_system):
    system = line_system
    fig = diagrams.plot_line_projection(system)
    space, image = fig.axes
    assert_equal_aspect(space)
    camera = system.camera
    n = system.measure(system.q0)[0][0]
    # the interpretation plane's normal, drawn in the camera frame, is K^T n
    start, end = (VIEW.T @ v for v in quiver_shaft(by_gid(space, "normal")[0]))
    normal_c = (end - start) / np.linalg.norm(end - start)
    pixel_normal = np.linalg.solve(camera.K.T, normal_c)
    np.testing.assert_allclose(
        np.cross(pixel_normal / np.linalg.norm(pixel_normal), n), 0.0, atol=1e-9
    )
    # P and P1 lie in that plane, on the true line, and project onto the image line n
    to_camera = invert_transform(camera_pose(system))
    point_c = (to_camera @ np.append(system.line_point, 1.0))[:3]
    direction_c = to_camera[:3, :3] @ system.line_direction
    for name in ("P", "P1"):
        (marker,) = lines_by_gid(space, name)
        x = VIEW.T @ data3d(marker)[0]
        assert abs(normal_c @ x) < 1e-12
        np.testing.assert_allclose(np.cross(x - point_c, direction_c), 0.0, atol=1e-12)
        homogeneous = camera.K @ (x / x[2])
        assert abs(n @ homogeneous) < 1e-9
    (patch,) = by_gid(space, "interpretation-plane")
    (chord,) = lines_by_gid(space, "image-line")
    depths = (VIEW.T @ data3d(chord).T)[2]
    np.testing.assert_allclose(depths, depths[0])  # the image line lies on the image plane
    (drawn,) = lines_by_gid(image, "image-line")
    np.testing.assert_allclose(
        drawn.get_xydata(), image_line_segment(n, camera.width, camera.height)
    )
    assert by_gid(space, "u") and by_gid(space, "iu") and by_gid(image, "iu")
    assert lines_by_gid(image, "principal-point")
    # the image plane lies between the camera and the part of L it sees
    seen = [VIEW.T @ data3d(m)[0] for m in (*lines_by_gid(space, "P"), *lines_by_gid(space, "P1"))]
    assert 0.0 < depths[0] < min(x[2] for x in seen)
    assert len(by_gid(space, "image-plane")) == 1 and patch is not None
    assert_finite_and_renders(fig)


def test_line_projection_says_when_the_line_misses_the_image(line_system, point_system):
    with pytest.raises(ValueError, match="misses the image"):
        diagrams.plot_line_projection(line_system, q=[1.0, 0.78, -1.06])
    with pytest.raises(TypeError, match="LineServoSystem"):
        diagrams.plot_line_projection(point_system)


# -- Fig. 3 -----------------------------------------------------------------------------
def test_multiview_projection_draws_the_chosen_frames(point_system):
    system = point_system
    qs = system.q0 + np.linspace(0.0, 1.0, 7)[:, None] * np.array([-0.05, 0.04, -0.08])
    times = np.arange(7) * 0.05
    fig = diagrams.plot_multiview_projection(system, qs, times=times, count=4)
    space, *images = fig.axes
    assert len(images) == 4
    assert_equal_aspect(space)
    picks = [0, 2, 4, 6]
    rays = lines_by_gid(space, "ray")
    assert len(rays) == 4 and len(lines_by_gid(space, "links")) == 4
    for ray, j in zip(rays, picks, strict=True):
        np.testing.assert_allclose(
            data3d(ray), [system.points[0], camera_pose(system, qs[j])[:3, 3]]
        )
    for image, j in zip(images, picks, strict=True):
        (projection,) = lines_by_gid(image, "projection")
        np.testing.assert_allclose(projection.get_xydata()[0], system.measure(qs[j])[0][0])
        (every,) = lines_by_gid(image, "projections")
        assert len(every.get_xdata()) == len(qs)
        assert f"j = {j + 1}, t = {times[j]:.2f} s" in image.get_title()
    assert_finite_and_renders(fig)


def test_multiview_projection_checks_its_input(point_system, line_system):
    with pytest.raises(ValueError, match="qs"):
        diagrams.plot_multiview_projection(point_system, np.zeros((4, 2)))
    with pytest.raises(ValueError, match="times"):
        diagrams.plot_multiview_projection(point_system, np.zeros((4, 3)), times=[0.0])
    with pytest.raises(TypeError, match="PointServoSystem"):
        diagrams.plot_multiview_projection(line_system, np.zeros((4, 3)))


# -- Fig. 4's counterpart ---------------------------------------------------------------
def test_overview_marks_and_legend_below():
    image = np.full((300, 480, 3), 255, dtype=np.uint8)
    fig = diagrams.plot_overview(
        image, feature=[[400.0, 150.0]], camera=[200.0, 140.0], end_effector=[220.0, 130.0]
    )
    (ax,) = fig.axes
    for gid in ("render", "feature", "camera", "end-effector", "sight"):
        assert by_gid(ax, gid), gid
    np.testing.assert_allclose(lines_by_gid(ax, "sight")[0].get_xydata(), [[200, 140], [400, 150]])
    fig.canvas.draw()
    legend = ax.get_legend().get_window_extent()
    assert legend.y1 <= ax.get_window_extent().y0 + 1.0, "the legend lies below the picture"
    assert_finite_and_renders(fig)


def test_pybullet_setup_marks_the_model_points(point_system):
    pytest.importorskip("pybullet")
    from vslib.plant_pybullet import Scene, project_overview

    system = point_system
    with Scene.for_system(system) as scene:
        scene.reset(system.q0)
        fig = diagrams.plot_pybullet_setup(scene, system, width=320, height=200)
        _, view, projection = scene.render_overview(
            [0.30, -0.75, 0.45], [0.38, 0.0, 0.12], width=320, height=200
        )
    (ax,) = fig.axes
    (render,) = by_gid(ax, "render")
    assert render.get_array().shape == (200, 320, 3)
    expected = project_overview(system.points, view, projection, 320, 200)
    np.testing.assert_allclose(lines_by_gid(ax, "feature")[0].get_xydata(), expected)
    camera = project_overview(camera_pose(system)[:3, 3], view, projection, 320, 200)
    np.testing.assert_allclose(lines_by_gid(ax, "camera")[0].get_xydata(), camera)
    assert_finite_and_renders(fig)


# -- notebook 05's figures, from arrays shaped like a run's -----------------------------
def image_with_dot(centre, shape=(480, 640)):
    image = np.full((*shape, 3), 128, dtype=np.uint8)
    v, u = np.ogrid[: shape[0], : shape[1]]
    image[(u - centre[0]) ** 2 + (v - centre[1]) ** 2 <= 25] = (230, 20, 20)
    return image


def test_camera_views_mark_points_and_zoom():
    yd = np.array([331.3, 231.8])
    detected = [np.array([491.0, 314.4]), np.array([333.0, 232.5])]
    images = [image_with_dot(d) for d in detected]
    fig = diagrams.plot_camera_views(images, yd, detected, times=[0.0, 7.995])
    assert len(fig.axes) == 4
    for row, found in enumerate(detected):
        view, zoom = fig.axes[2 * row], fig.axes[2 * row + 1]
        np.testing.assert_allclose(lines_by_gid(view, "desired")[0].get_xydata(), [yd])
        np.testing.assert_allclose(lines_by_gid(view, "detected")[0].get_xydata(), [found])
        np.testing.assert_allclose(sorted(zoom.get_xlim()), found[0] + np.array([-30, 30]))
        assert by_gid(view, "zoom-box") and by_gid(zoom, "render")
    assert "t = 8.00 s" in fig.axes[2].get_title() and "end" in fig.axes[2].get_title()
    assert len(fig.legends) == 1
    assert_finite_and_renders(fig)


def test_camera_views_without_detection_zoom_on_the_goal():
    yd = np.array([331.3, 231.8, 300.0, 200.0])
    fig = diagrams.plot_camera_views(
        [image_with_dot((331, 232))], yd, detected=[None], labels=["start"]
    )
    view, zoom = fig.axes
    assert not lines_by_gid(view, "detected")
    assert lines_by_gid(view, "desired")[0].get_xydata().shape == (2, 2)
    np.testing.assert_allclose(sorted(zoom.get_xlim()), 331.3 + np.array([-30, 30]))


def test_line_camera_views_draw_both_lines():
    nd = np.array([0.001, 0.0018, -1.0]) / np.linalg.norm([0.001, 0.0018, -1.0])
    found = [np.array([0.0012, 0.0019, -1.0]), nd]
    images = [np.full((480, 640, 3), 200, dtype=np.uint8)] * 2
    fig = diagrams.plot_line_camera_views(
        images, nd, found, times=[0.0, 5.0], found_label="measured"
    )
    assert len(fig.axes) == 4
    for row, normal in enumerate(found):
        view = fig.axes[2 * row]
        np.testing.assert_allclose(
            lines_by_gid(view, "found")[0].get_xydata(), image_line_segment(normal, 640, 480)
        )
        np.testing.assert_allclose(
            lines_by_gid(view, "desired")[0].get_xydata(), image_line_segment(nd, 640, 480)
        )
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels == ["desired", "measured"]
    assert_finite_and_renders(fig)


def test_image_error_panels_linear_and_log_rows():
    t = np.linspace(0.0, 2.0, 41)
    yd = np.array([320.0, 240.0, 300.0, 200.0])
    runs = {
        "exact ODE plant": (t, yd + np.outer(np.exp(-3 * t), [100.0, -50.0, 80.0, 60.0]), yd),
        "pybullet": (t, yd + np.outer(np.exp(-2 * t), [100.0, -50.0, 80.0, 60.0]), yd),
    }
    fig = diagrams.plot_image_error_panels(runs)
    assert len(fig.axes) == 4
    top, bottom = fig.axes[0], fig.axes[2]
    assert [ax.get_title() for ax in fig.axes[:2]] == list(runs)
    assert bottom.get_yscale() == "log" and top.get_yscale() == "linear"
    assert len(top.lines) == 1 + 4  # zero line, du and dv of two points
    error = runs["exact ODE plant"][1] - yd
    np.testing.assert_allclose(bottom.lines[0].get_ydata(), np.hypot(error[:, 0], error[:, 1]))
    assert any(line.get_label() == "1 px" for line in bottom.lines)
    assert len(fig.legends) == 1
    fig.savefig(io.BytesIO(), format="png", dpi=40)


def test_line_error_panels_log_magnitudes():
    t = np.linspace(0.0, 1.0, 11)
    nd = np.array([0.001, 0.0018, -1.0])
    n = nd[None, :] + np.outer(np.exp(-t), [0.0002, 0.0001, 0.0])
    panels = {
        "exact ODE plant": {"ideal": (t, n, nd)},
        "pybullet": {"config": (t, n, nd), "ideal": (t, n, nd)},
    }
    fig = diagrams.plot_line_error_panels(panels, 640, 480)
    top, bottom = fig.axes[0], fig.axes[2]
    assert top.get_yscale() == bottom.get_yscale() == "log"
    errors = line_errors(n, nd, 640, 480)
    np.testing.assert_allclose(top.lines[0].get_ydata(), np.abs(errors["offset_px"]))
    np.testing.assert_allclose(bottom.lines[0].get_ydata(), np.abs(errors["angle_deg"]))
    assert len(fig.axes[1].lines) == 2 * 2 + 1  # offset and largest per run, the 1 px line
    assert fig.axes[3].lines[1].get_linestyle() == "--"  # the second run's style
    fig.savefig(io.BytesIO(), format="png", dpi=40)


def test_camera_views_check_their_lengths_and_name_extra_images():
    images = [image_with_dot((320, 240))] * 3
    fig = diagrams.plot_camera_views(images, [320.0, 240.0], times=[0.0, 1.0, 2.0])
    titles = [ax.get_title() for ax in fig.axes[::2]]
    assert titles == [
        "camera view at the start (t = 0.00 s)",
        "camera view at the end (t = 1.00 s)",
        "camera view image 3 (t = 2.00 s)",
    ]
    with pytest.raises(ValueError, match="detected"):
        diagrams.plot_camera_views(images, [320.0, 240.0], detected=[None])
    with pytest.raises(ValueError, match="times"):
        diagrams.plot_camera_views(images, [320.0, 240.0], times=[0.0])
    with pytest.raises(ValueError, match="found"):
        diagrams.plot_line_camera_views(images, [0.0, 1.0, -240.0], [[0.0, 1.0, -240.0]])


def _ticks_within(axis, limits):
    low, high = sorted(limits)
    return [t for t in axis.get_majorticklocs() if low - 1e-12 <= t <= high + 1e-12]


def test_an_axis_seen_nearly_end_on_keeps_two_ticks(point_system, line_system):
    """Each 3-D axis of the projection figures gets as many ticks as its length on the
    screen leaves room for: the line's y_c, seen nearly end-on, keeps two (with the four of
    the other axes its labels piled up), the point's axes keep their usual number."""
    line = next(a for a in diagrams.plot_line_projection(line_system).axes if a.name == "3d")
    counts = [
        len(_ticks_within(axis, limits))
        for axis, limits in zip(
            (line.xaxis, line.yaxis, line.zaxis),
            (line.get_xlim(), line.get_ylim(), line.get_zlim()),
            strict=True,
        )
    ]
    assert counts[2] == 2 and min(counts[:2]) >= 4, counts
    point = next(a for a in diagrams.plot_point_projection(point_system).axes if a.name == "3d")
    assert len(_ticks_within(point.zaxis, point.get_zlim())) >= 3
