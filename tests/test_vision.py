"""Tests of vslib.vision on synthetic images: colour masks, sub-pixel blob centroids, the
Hough line with its least-squares refinement, and lost-feature handling.

Accuracy on *rendered* images (pybullet) is tested in tests/test_plant_pybullet.py.
"""

import numpy as np
import pytest

from vslib.vision import (
    BlobTracker,
    FeatureLostError,
    LineTracker,
    blob_centroid,
    colour_mask,
    detect_line,
    edge_pixels,
    line_from_points,
)

pytest.importorskip("skimage")

HEIGHT, WIDTH = 480, 640


def _canvas(value=255):
    return np.full((HEIGHT, WIDTH, 3), value, dtype=np.uint8)


def _disc(image, centre, radius, rgb):
    rows, cols = np.mgrid[0:HEIGHT, 0:WIDTH]
    inside = (cols - centre[0]) ** 2 + (rows - centre[1]) ** 2 <= radius**2
    image[inside] = rgb
    return image


def _bar(image, through, direction, half_width, rgb):
    rows, cols = np.mgrid[0:HEIGHT, 0:WIDTH]
    normal = np.array([-direction[1], direction[0]]) / np.hypot(*direction)
    distance = (cols - through[0]) * normal[0] + (rows - through[1]) * normal[1]
    image[np.abs(distance) <= half_width] = rgb
    return image, np.array([normal[0], normal[1], -(normal @ np.asarray(through, float))])


def test_colour_mask_ignores_white_grey_black_and_shading():
    image = _canvas()
    image[:10] = 128  # grey
    image[10:20] = 0  # black
    image[100:110, 100:110] = (200, 30, 30)  # lit red
    image[120:130, 100:110] = (90, 5, 5)  # shaded red
    image[140:150, 100:110] = (200, 30, 200)  # magenta: not red
    mask = colour_mask(image, "r")
    assert mask.sum() == 200
    assert colour_mask(image, "rb").sum() == 100
    with pytest.raises(ValueError):
        colour_mask(image, "rgb")
    with pytest.raises(ValueError):
        colour_mask(image, "x")


@pytest.mark.parametrize("centre", [(320.3, 240.7), (20.25, 30.5), (610.8, 455.1)])
def test_blob_centroid_is_sub_pixel(centre):
    image = _disc(_canvas(), centre, 9.3, (220, 10, 10))
    found, area = blob_centroid(image, "r")
    np.testing.assert_allclose(found, centre, atol=0.1)  # a binary disc: ~0.06 px
    assert area == pytest.approx(np.pi * 9.3**2, rel=0.03)


def test_blob_centroid_finds_a_blob_smaller_than_the_coarse_stride():
    image = _canvas()
    image[101:104, 201:205] = (220, 10, 10)  # 12 pixels, between coarse samples
    found, area = blob_centroid(image, "r", min_area=12, stride=8)
    assert area == 12
    np.testing.assert_allclose(found, [202.5, 102.0])


def test_absent_blob_is_lost():
    with pytest.raises(FeatureLostError, match="no blob"):
        blob_centroid(_canvas(), "r")


def test_blob_cut_by_the_border_is_lost():
    image = _disc(_canvas(), (3.0, 200.0), 8.0, (220, 10, 10))
    with pytest.raises(FeatureLostError, match="border"):
        blob_centroid(image, "r")


def test_two_blobs_are_ambiguous():
    image = _disc(_canvas(), (100.0, 100.0), 6.0, (220, 10, 10))
    image = _disc(image, (300.0, 200.0), 6.0, (220, 10, 10))
    with pytest.raises(FeatureLostError, match="ambiguous"):
        blob_centroid(image, "r")


def test_isolated_speckle_does_not_move_the_centroid():
    image = _disc(_canvas(), (100.0, 100.0), 6.0, (220, 10, 10))
    image[300, 400] = (220, 10, 10)  # one stray pixel: below min_area, ignored
    found, _ = blob_centroid(image, "r")
    np.testing.assert_allclose(found, [100.0, 100.0], atol=1e-9)


def test_tracker_refuses_a_sudden_drop_of_area():
    tracker = BlobTracker("r")
    full = _disc(_canvas(), (200.0, 200.0), 10.0, (220, 10, 10))
    tracker.measure(full)
    half = full.copy()
    half[:, 200:] = 255  # the right half is occluded by something white
    half[190:210, 195:200] = 255
    with pytest.raises(FeatureLostError, match="occluded"):
        tracker.measure(half)


def test_edge_pixels_are_the_boundary():
    mask = np.zeros((10, 10), dtype=bool)
    mask[2:7, 3:8] = True
    edges = edge_pixels(mask)
    assert edges.sum() == 5 * 5 - 3 * 3
    mask[:, :] = True
    assert not edge_pixels(mask).any()  # the image border cuts, it does not bound


def test_line_from_points_is_total_least_squares():
    u = np.linspace(0.0, 100.0, 50)
    v = 0.5 * u + 3.0
    line = line_from_points(u, v)
    assert np.hypot(line[0], line[1]) == pytest.approx(1.0)
    np.testing.assert_allclose(line[0] * u + line[1] * v + line[2], 0.0, atol=1e-9)


@pytest.mark.parametrize(
    ("through", "direction"),
    [((320.0, 240.0), (1.0, 0.3)), ((200.5, 100.0), (0.2, 1.0)), ((400.0, 300.0), (1.0, -1.0))],
)
def test_detect_line_recovers_the_centre_line(through, direction):
    image, truth = _bar(_canvas(), through, direction, 2.5, (10, 20, 220))
    line, used = detect_line(image, "b")
    assert used > 100
    sign = np.sign(line @ truth)
    np.testing.assert_allclose(sign * line[:2], truth[:2], atol=2e-3)
    # distance of two far-apart image points of the true line to the detected one
    d = np.asarray(direction) / np.hypot(*direction)
    for s in (-150.0, 150.0):
        point = np.asarray(through) + s * d
        assert abs(line[0] * point[0] + line[1] * point[1] + line[2]) < 0.3


def test_absent_line_is_lost():
    with pytest.raises(FeatureLostError, match="no line"):
        detect_line(_canvas(), "b")


def test_line_tracker_follows_a_moving_bar_in_its_band():
    tracker = LineTracker()
    for shift in (0.0, 3.0, 6.5, 9.0):
        image, truth = _bar(_canvas(), (320.0, 240.0 + shift), (1.0, 0.3), 2.5, (10, 20, 220))
        line = tracker.measure(image)
        line *= np.sign(line @ truth)
        np.testing.assert_allclose(line[:2], truth[:2], atol=2e-3)
        assert abs(line[2] - truth[2]) < 0.3
    assert tracker.last_method == "track"


def test_line_tracker_refuses_a_jump_to_another_line():
    tracker = LineTracker(max_jump_px=40.0)
    image, _ = _bar(_canvas(), (320.0, 240.0), (1.0, 0.3), 2.5, (10, 20, 220))
    tracker.measure(image)
    elsewhere, _ = _bar(_canvas(), (320.0, 100.0), (1.0, -0.3), 2.5, (10, 20, 220))
    with pytest.raises(FeatureLostError, match="jumped"):
        tracker.measure(elsewhere)
    with pytest.raises(FeatureLostError, match="no line"):
        tracker.measure(_canvas())


def test_a_missing_scikit_image_names_the_extra(monkeypatch):
    """The Hough transform of the line tracker comes with the pybullet extra: without it
    the error says so (a `MissingExtraError`, which ``vslib run`` turns into exit 2)."""
    import builtins

    from vslib import vision
    from vslib.errors import MissingExtraError

    real_import = builtins.__import__

    def no_skimage(name, *args, **kwargs):
        if name.startswith("skimage"):
            raise ImportError("No module named 'skimage'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_skimage)
    with pytest.raises(MissingExtraError, match=r"scikit-image .* pip install -e '\.\[pybullet\]'"):
        vision._hough_peak(np.zeros((4, 4), dtype=bool), np.linspace(0.0, 3.0, 4), "red")
