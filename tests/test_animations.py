"""Animations of the image plane and of rendered camera images (`vslib.animations`).

Each animation is built from short synthetic arrays and from a short real run, saved as
a GIF into ``tmp_path`` and read back with PIL: a GIF of the expected frame count (PIL
merges identical consecutive frames, so the count also shows that every frame differs)
and size, small enough that 120 frames stay under 2 MB, and a player with its frames
embedded and no CDN reference. No figure is left open with pyplot.
"""

import base64
import dataclasses
import io
import re

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.animation import FuncAnimation
from matplotlib.figure import Figure
from PIL import Image

import vslib
from vslib import animations
from vslib.animations import (
    MAX_FRAMES,
    ImageAnimation,
    animate_frames,
    animate_image_line,
    animate_image_plane,
    animation_html,
    frame_indices,
    predicted_features,
    save_animation,
)
from vslib.errors import ShapeError

WIDTH, HEIGHT = 640, 480
#: The brief's bounds for MAX_FRAMES frames, checked per frame on short animations.
GIF_BYTES_PER_FRAME = 2e6 / MAX_FRAMES
HTML_BYTES_PER_FRAME = 5e6 / MAX_FRAMES


@pytest.fixture(autouse=True)
def no_figure_left_open():
    before = plt.get_fignums()
    yield
    assert plt.get_fignums() == before, "an animation left a pyplot figure open"


def read_gif(path):
    with Image.open(path) as image:
        assert image.format == "GIF"
        return image.n_frames, image.size


def check_saved(anim, tmp_path, name, expected_frames):
    saved = save_animation(anim, name, tmp_path)
    assert saved.gif == tmp_path / f"{name}.gif" and saved.gif.is_file()
    if saved.mp4 is not None:
        assert saved.mp4.is_file() and saved.mp4.stat().st_size > 0
    n_frames, size = read_gif(saved.gif)
    assert anim.n_frames == expected_frames
    assert n_frames == expected_frames
    assert size == anim.size
    assert saved.gif.stat().st_size < GIF_BYTES_PER_FRAME * expected_frames
    return saved


def check_html(anim):
    html = anim._repr_html_()
    assert html == animation_html(anim)
    assert "http" not in html.lower()  # no CDN: the icons' stylesheet is replaced
    assert "<link" not in html.lower()
    assert html.count("data:image/png;base64") == anim.n_frames  # frames embedded
    # played once (default_mode="once"): the "once" button is the checked one
    assert re.search(r'value="once"[^>]*\bchecked\b', html)
    assert not re.search(r'value="(loop|reflect)"[^>]*\bchecked\b', html)
    assert len(html.encode()) < HTML_BYTES_PER_FRAME * anim.n_frames
    # the player shows the frames themselves: the first embedded PNG is frame 0
    encoded = re.search(r'data:image/png;base64,([^"]+)"', html).group(1)
    data = base64.b64decode(re.sub(r"[^A-Za-z0-9+/=]", "", encoded))  # JS line breaks
    with Image.open(io.BytesIO(data)) as first:
        np.testing.assert_array_equal(np.asarray(first.convert("RGB")), anim.frame(0))


# -- frame selection ---------------------------------------------------------------------
@pytest.mark.parametrize("n_samples, max_frames", [(1, 5), (5, 5), (7, 120), (401, 120), (50, 2)])
def test_frame_indices(n_samples, max_frames):
    picks = frame_indices(n_samples, max_frames)
    assert len(picks) == min(n_samples, max_frames)
    assert picks[-1] == n_samples - 1
    if len(picks) > 1:
        assert picks[0] == 0
        assert np.all(np.diff(picks) >= 1)
        steps = np.diff(picks)
        assert steps.max() - steps.min() <= 1  # evenly spaced


def test_frame_indices_rejects_nothing_to_show():
    with pytest.raises(ShapeError):
        frame_indices(0)
    with pytest.raises(ValueError, match="max_frames"):
        frame_indices(10, 0)


# -- points ------------------------------------------------------------------------------
def synthetic_points(T=30):
    t = np.linspace(0.0, 1.5, T)
    start = np.array([[500.0, 400.0], [100.0, 80.0]])
    goal = np.array([[320.0, 240.0], [200.0, 150.0]])
    s = np.clip(np.linspace(0.0, 2.0, T), 0.0, 1.0)[:, None, None]  # still in the second half
    y = (start + s * (goal - start)).reshape(T, -1)
    return t, y, goal


def test_points_synthetic(tmp_path):
    t, y, goal = synthetic_points()
    predicted = y + 15.0
    predicted[3:8, :2] = np.nan  # a prediction behind the camera is not drawn
    anim = animate_image_plane(t, y, goal, WIDTH, HEIGHT, y_predicted=predicted, max_frames=6)
    assert isinstance(anim, ImageAnimation)
    np.testing.assert_allclose(anim.times, t[frame_indices(t.size, 6)])
    # the last frames are the same picture but for the time label: still 6 frames
    check_saved(anim, tmp_path, "points", 6)
    check_html(anim)


def test_points_frame_shows_points_in_their_colours():
    t, y, goal = synthetic_points(T=4)
    anim = animate_image_plane(t, y, goal, WIDTH, HEIGHT, max_frames=4)
    first, last = anim.frame(0), anim.frame(-1)
    assert first.shape == (anim.size[1], anim.size[0], 3) and first.dtype == np.uint8
    assert not np.array_equal(first, last)  # the points moved


def test_points_real_run(tmp_path):
    system = vslib.build_point_system("data/experiments/one_point.yaml").with_gains(5e-4)
    result = vslib.simulate(system, mode="sampled", duration=1.0)
    predicted = predicted_features(system, result)
    assert predicted.shape == result.y.shape
    assert np.all(np.isfinite(predicted))
    for k in (0, len(result.t) - 1):
        np.testing.assert_allclose(
            predicted[k], system.feature.project(result.q[k], result.theta_hat[k])
        )
    # the initial estimate is wrong: its prediction is not the measured point
    assert np.linalg.norm(predicted[0] - result.y[0]) > 10.0
    anim = animate_image_plane(
        result.t,
        result.y,
        result.yd,
        system.camera.width,
        system.camera.height,
        predicted,
        max_frames=5,
    )
    check_saved(anim, tmp_path, "one_point", 5)

    # a point predicted behind the camera is NaN, not an error: the depth is affine in
    # theta, so step theta_hat(0) along its gradient to a predicted depth of -1
    feature, q0, theta0 = system.feature, result.q[0], result.theta_hat[0]
    base = feature.depth(q0, theta0)
    grad = np.array([feature.depth(q0, theta0 + e) - base for e in np.eye(theta0.size)])
    behind = result.theta_hat.copy()
    behind[0] = theta0 - (base + 1.0) * grad / (grad @ grad)
    assert feature.depth(q0, behind[0]) == pytest.approx(-1.0)
    with pytest.raises(vslib.VslibError):
        feature.project(q0, behind[0])
    hidden = predicted_features(system, dataclasses.replace(result, theta_hat=behind))
    assert np.all(np.isnan(hidden[0])) and np.all(np.isfinite(hidden[1:]))
    # and the animation draws the other frames
    anim = animate_image_plane(result.t, result.y, result.yd, WIDTH, HEIGHT, hidden, max_frames=3)
    assert anim.frame(0).shape[2] == 3


def test_points_shape_errors():
    t, y, goal = synthetic_points(T=5)
    with pytest.raises(ShapeError, match="yd"):
        animate_image_plane(t, y, goal[:1], WIDTH, HEIGHT)
    with pytest.raises(ShapeError, match="y_predicted"):
        animate_image_plane(t, y, goal, WIDTH, HEIGHT, y_predicted=y[:, :2])
    with pytest.raises(ShapeError, match="y of shape"):
        animate_image_plane(t, y[:-1], goal, WIDTH, HEIGHT)


# -- a line ------------------------------------------------------------------------------
def horizontal(v):
    """The image line v = const."""
    n = np.array([0.0, 1.0, -v])
    return n / np.linalg.norm(n)


def test_line_synthetic(tmp_path):
    t = np.linspace(0.0, 0.2, 12)
    n = np.array([horizontal(v) for v in np.linspace(400.0, 240.0, t.size)])
    predicted = np.array([horizontal(v) for v in np.linspace(900.0, 250.0, t.size)])
    predicted[0] = np.nan
    # the prediction starts below the image (v = 900 px): no chord, a note instead
    anim = animate_image_line(
        t, n, horizontal(240.0), WIDTH, HEIGHT, n_predicted=predicted, max_frames=5
    )
    check_saved(anim, tmp_path, "line", 5)
    check_html(anim)


def test_line_real_run(tmp_path):
    system = vslib.build_line_system("data/experiments/line.yaml")
    result = vslib.simulate(system, mode="continuous", duration=0.3)
    predicted = predicted_features(system, result)
    assert predicted.shape == (len(result.t), 3)
    np.testing.assert_allclose(np.linalg.norm(predicted, axis=1), 1.0)
    np.testing.assert_allclose(
        predicted[-1], system.feature.normal(result.q[-1], result.theta_hat[-1])
    )
    anim = animate_image_line(
        result.t,
        result.y,
        result.yd,
        system.camera.width,
        system.camera.height,
        predicted,
        max_frames=4,
    )
    check_saved(anim, tmp_path, "line_run", 4)


def test_line_shape_errors():
    t = np.linspace(0.0, 1.0, 3)
    n = np.array([horizontal(200.0)] * 3)
    with pytest.raises(ShapeError, match="n of shape"):
        animate_image_line(t, n[:2], horizontal(240.0), WIDTH, HEIGHT)
    with pytest.raises(ShapeError, match="n_predicted"):
        animate_image_line(t, n, horizontal(240.0), WIDTH, HEIGHT, n_predicted=n[:2])


# -- rendered frames ---------------------------------------------------------------------
def synthetic_images(T=10, height=120, width=160):
    images = []
    for k in range(T):
        image = np.full((height, width, 3), 200, dtype=np.uint8)
        image[40:60, 10 + 10 * k : 30 + 10 * k] = (200, 30, 30)  # a red block moving right
        images.append(image)
    return images


def test_frames_synthetic(tmp_path):
    images = synthetic_images()
    t = np.linspace(0.0, 0.9, len(images))
    y = np.array([[20.0 + 10 * k, 50.0] for k in range(len(images))])
    anim = animate_frames(images, t, y=y, yd=[120.0, 50.0], max_frames=4)
    saved = check_saved(anim, tmp_path, "camera", 4)
    check_html(anim)
    # the GIF shows the images: the red block is there in the first frame
    with Image.open(saved.gif) as gif:
        rgb = np.asarray(gif.convert("RGB"))
    red = (rgb[..., 0] > 150) & (rgb[..., 1] < 80) & (rgb[..., 2] < 80)
    assert red.sum() > 50


def blitted_and_redrawn(make):
    """Frames of two copies of one animation: drawn by blitting, and by full redraws."""
    blitted, redrawn = make(), make()
    assert blitted.animated  # every animate_* function names its moving artists
    redrawn.animated = ()
    return blitted.frames(), redrawn.frames()


@pytest.mark.parametrize("kind", ["points", "line", "frames"])
def test_blitted_frames_are_the_redrawn_frames(kind):
    t, y, goal = synthetic_points(T=8)
    n = np.array([horizontal(v) for v in np.linspace(400.0, 240.0, 8)])
    makers = {
        "points": lambda: animate_image_plane(t, y, goal, WIDTH, HEIGHT, y_predicted=y + 15.0),
        "line": lambda: animate_image_line(
            t, n, horizontal(240.0), WIDTH, HEIGHT, n_predicted=n[::-1]
        ),
        "frames": lambda: animate_frames(synthetic_images(T=8), t, y=y[:, :2] / 4, yd=goal[0] / 4),
    }
    blitted, redrawn = blitted_and_redrawn(makers[kind])
    assert len(blitted) == len(redrawn) == 8
    for index, (a, b) in enumerate(zip(blitted, redrawn, strict=True)):
        # the same picture but where a moving artist crosses the axes frame or a tick
        differing = np.any(a != b, axis=2).mean()
        assert differing < 1e-3, f"frame {index}: {differing:.2%} of the pixels differ"
    assert not np.array_equal(blitted[0], blitted[-1])  # and the frames do change


def test_frames_reject_bad_images():
    images = synthetic_images(T=3)
    t = np.arange(3.0)
    with pytest.raises(ShapeError, match="images"):
        animate_frames(images[:2], t)
    with pytest.raises(ShapeError, match="uint8"):
        animate_frames([image.astype(float) for image in images], t)
    with pytest.raises(ShapeError, match="shape"):
        animate_frames([images[0], images[1][:10], images[2]], t)


# -- saving and embedding ----------------------------------------------------------------
def test_no_mp4_without_ffmpeg(tmp_path, monkeypatch):
    monkeypatch.setattr(animations.writers, "is_available", lambda name: False)
    t, y, goal = synthetic_points(T=3)
    saved = save_animation(animate_image_plane(t, y, goal, WIDTH, HEIGHT), "p", tmp_path)
    assert saved.mp4 is None and saved.gif.is_file()
    assert repr(saved) == "saved p.gif"
    assert not (tmp_path / "p.mp4").exists()


def test_a_plain_func_animation(tmp_path):
    fig = Figure(figsize=(2, 2), dpi=50)
    ax = fig.add_subplot()
    (line,) = ax.plot([], [])
    ax.set(xlim=(0, 3), ylim=(0, 3))

    def draw(i):
        line.set_data([0, i], [0, i])
        return [line]

    anim = FuncAnimation(fig, draw, frames=3, blit=False)
    html = animation_html(anim)
    assert "http" not in html.lower() and html.count("data:image/png;base64") == 3
    saved = save_animation(anim, "plain", tmp_path)
    assert read_gif(saved.gif) == (3, (100, 100))
    with pytest.raises(TypeError):
        save_animation(fig, "x", tmp_path)


def test_mp4_where_ffmpeg_is_available(tmp_path):
    """With ffmpeg installed the MP4 holds every frame at the GIF's size."""
    import shutil
    import subprocess

    from matplotlib.animation import writers

    if not (writers.is_available("ffmpeg") and shutil.which("ffprobe")):
        pytest.skip("ffmpeg is not installed (apt-get install ffmpeg)")
    from vslib.animations import animate_image_plane

    t = np.linspace(0.0, 1.0, 8)
    y = np.column_stack([320.0 + 100.0 * (1.0 - t), 240.0 + 50.0 * (1.0 - t)])
    anim = animate_image_plane(t, y, np.array([320.0, 240.0]), 640, 480, max_frames=8)
    saved = anim.save("clip", tmp_path)
    probe = subprocess.run(
        [
            "ffprobe",
            "-v",
            "error",
            "-count_frames",
            "-select_streams",
            "v:0",
            "-show_entries",
            "stream=nb_read_frames,width,height",
            "-of",
            "csv=p=0",
            str(saved.mp4),
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    width, height, frames = (int(v) for v in probe.stdout.strip().split(","))
    assert (width, height) == anim.size and frames == anim.n_frames


def test_save_refuses_a_name_with_a_folder_or_an_extension(tmp_path):
    """ "x.gif" wrote x.gif.gif."""
    from vslib.animations import animate_frames

    frames = [np.zeros((8, 8, 3), dtype=np.uint8)] * 2
    animation = animate_frames(frames, np.arange(2.0), max_frames=2)
    for name in ("x.gif", "a/b", ""):
        with pytest.raises(ValueError, match="name: a file stem, without folder or extension"):
            animation.save(name, tmp_path)
    assert not list(tmp_path.iterdir())
