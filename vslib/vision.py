"""Image features measured from rendered pixels (Sec. V: the paper's camera measurements).

* **Points** (Sec. II.C): a coloured marker's blob, found by colour, measured by its
  centroid (the mean of its pixel coordinates: sub-pixel, since the blob covers hundreds
  of pixels). `blob_centroid`, and `BlobTracker` which also refuses suspicious blobs.
* **Lines** (Sec. II.D): the paper used a Hough transform. `detect_line` runs
  scikit-image's `skimage.transform.hough_line` on the edge pixels of a coloured bar,
  then refines the strongest peak by total least squares on the edge pixels near it
  (both edges of a thin bar, so the fit is its centre line), and returns the image line
  ``l = (a, b, c)``, ``a u + b v + c = 0``, ``a^2 + b^2 = 1``.

Pixel ``(u, v)`` = (column, row), centres at integer coordinates, as in `vslib.camera`.

Colours are named by the RGB channels that are "on": ``"r"`` red, ``"rb"`` magenta, ...
A pixel belongs to the colour when its weakest "on" channel exceeds its strongest "off"
channel by ``margin`` (shading changes the brightness, not this order; white, grey and
black backgrounds never pass).

A lost feature raises `FeatureLostError` with the reason: no blob, a blob cut by the image
border (its centroid would be biased), several blobs of the colour, or a sudden drop of
the blob's area (partly occluded). Never a silent wrong measurement.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from .errors import MissingExtraError, VslibError
from .imagelines import image_line_segment

__all__ = [
    "FeatureLostError",
    "colour_mask",
    "blob_centroid",
    "BlobTracker",
    "edge_pixels",
    "detect_line",
    "line_from_points",
    "LineTracker",
]

_CHANNELS = {"r": 0, "g": 1, "b": 2}


class FeatureLostError(VslibError, RuntimeError):
    """A feature could not be measured in the image (absent, cut, ambiguous, occluded)."""


def _split_channels(colour):
    if not colour or any(c not in _CHANNELS for c in colour) or len(set(colour)) != len(colour):
        raise ValueError(f"colour must name distinct channels of 'rgb', got {colour!r}")
    on = [_CHANNELS[c] for c in colour]
    off = [i for i in range(3) if i not in on]
    if not off:
        raise ValueError("colour 'rgb' (white) cannot be told from the background")
    return on, off


def colour_mask(rgb, colour, margin=40):
    """Boolean mask of the pixels of ``colour`` in an RGB image (H, W, 3) uint8.

    ``min(on channels) - max(off channels) > margin`` (see the module docstring).
    """
    on, off = _split_channels(colour)
    image = np.asarray(rgb)
    low = image[..., on[0]].astype(np.int16)
    for c in on[1:]:
        low = np.minimum(low, image[..., c])
    high = image[..., off[0]].astype(np.int16)
    for c in off[1:]:
        high = np.maximum(high, image[..., c])
    return (low - high) > margin


def blob_centroid(rgb, colour, margin=40, min_area=12, stride=4):
    """Centroid ``(u, v)`` (px) and area (pixels) of the one blob of ``colour``.

    A coarse search on every ``stride``-th pixel finds the blob; the mask is then taken
    at full resolution in a window around it (a full-resolution search follows before a
    blob is declared absent, so small blobs are not missed).

    Raises
    ------
    FeatureLostError
        No blob of at least ``min_area`` pixels, a blob touching the image border, or
        more than one blob of that size.
    """
    image = np.asarray(rgb)
    height, width = image.shape[:2]
    coarse = colour_mask(image[::stride, ::stride], colour, margin)
    rows, cols = np.nonzero(coarse)
    if rows.size:
        r0 = max(rows.min() * stride - stride - 1, 0)
        r1 = min(rows.max() * stride + stride + 2, height)
        c0 = max(cols.min() * stride - stride - 1, 0)
        c1 = min(cols.max() * stride + stride + 2, width)
    else:
        r0, r1, c0, c1 = 0, height, 0, width
    mask = colour_mask(image[r0:r1, c0:c1], colour, margin)
    area = int(mask.sum())
    if area < min_area:
        raise FeatureLostError(
            f"no blob of colour {colour!r} in the image ({area} pixels < {min_area})"
        )
    rows, cols = np.nonzero(mask)
    rows = rows + r0
    cols = cols + c0
    if rows.min() == 0 or cols.min() == 0 or rows.max() == height - 1 or cols.max() == width - 1:
        raise FeatureLostError(
            f"the blob of colour {colour!r} touches the image border: it is partly out of view"
        )
    labels, count = ndimage.label(mask)
    if count > 1:
        sizes = np.bincount(labels.ravel())[1:]
        big = int(np.sum(sizes >= min_area))
        if big > 1:
            raise FeatureLostError(f"{big} blobs of colour {colour!r}: the feature is ambiguous")
        keep = labels == (int(np.argmax(sizes)) + 1)
        rows, cols = np.nonzero(keep)
        rows, cols = rows + r0, cols + c0
        area = int(keep.sum())
    return np.array([cols.mean(), rows.mean()]), area


class BlobTracker:
    """Measure one point marker frame after frame; refuse a sudden loss of area.

    Parameters
    ----------
    colour : str
        Channels that are "on" (see the module docstring).
    margin, min_area, stride
        As in `blob_centroid`.
    max_area_drop : float
        A blob that shrinks by more than this fraction from one frame to the next is
        taken as partly occluded (its centroid would move with the occluder): lost.
    """

    def __init__(self, colour, margin=40, min_area=12, stride=4, max_area_drop=0.5):
        _split_channels(colour)
        self.colour = colour
        self.margin = margin
        self.min_area = min_area
        self.stride = stride
        self.max_area_drop = float(max_area_drop)
        self.area = None

    def measure(self, rgb):
        """The blob's centroid ``(u, v)`` (px); raises `FeatureLostError`."""
        centroid, area = blob_centroid(rgb, self.colour, self.margin, self.min_area, self.stride)
        if self.area is not None and area < (1.0 - self.max_area_drop) * self.area:
            raise FeatureLostError(
                f"the blob of colour {self.colour!r} shrank from {self.area} to {area} pixels:"
                " partly occluded"
            )
        self.area = area
        return centroid


# -- lines ------------------------------------------------------------------------------
def edge_pixels(mask):
    """Boundary pixels of a mask: in the mask, with a 4-neighbour outside it.

    Pixels on the image border are never edges: where a bar leaves the image the mask is
    cut, not bounded, and those pixels would tilt the line fit.
    """
    mask = np.asarray(mask, dtype=bool)
    inner = mask.copy()
    inner[1:, :] &= mask[:-1, :]
    inner[:-1, :] &= mask[1:, :]
    inner[:, 1:] &= mask[:, :-1]
    inner[:, :-1] &= mask[:, 1:]
    edges = mask & ~inner
    edges[0, :] = edges[-1, :] = False
    edges[:, 0] = edges[:, -1] = False
    return edges


def line_from_points(u, v):
    """Total-least-squares line through pixels: ``a u + b v + c = 0`` with ``a^2 + b^2 = 1``."""
    centre = np.array([np.mean(u), np.mean(v)])
    spread = np.c_[u - centre[0], v - centre[1]]
    _, _, vt = np.linalg.svd(spread, full_matrices=False)
    normal = vt[-1]
    return np.array([normal[0], normal[1], -normal @ centre])


def detect_line(rgb, colour="b", margin=40, min_pixels=30, n_angles=360, band_px=None):
    """The image line of a coloured bar: Hough transform, then least squares on its edges.

    Parameters
    ----------
    rgb : ndarray (H, W, 3) uint8
    colour : str
        The bar's channels (see the module docstring).
    margin : int
    min_pixels : int
        Fewer edge pixels than this: the line is lost.
    n_angles : int
        Angular resolution of the Hough accumulator over ``[-pi/2, pi/2)``.
    band_px : float, optional
        Edge pixels within this distance of the Hough line are refined; default 1.5 times
        the bar's apparent width (area over length; perspective widens its near end) plus
        3 px (the peak may lie on either edge).

    Returns
    -------
    line : ndarray, shape (3,)
        ``(a, b, c)`` with ``a u + b v + c = 0`` and ``a^2 + b^2 = 1``, its sign not yet
        fixed (the sign rule of the line features does that).
    n_edge : int
        Edge pixels used by the refinement.

    Raises
    ------
    FeatureLostError
        Too few pixels of the colour, or a refinement on too few pixels.
    """

    mask = colour_mask(rgb, colour, margin)
    edges = edge_pixels(mask)
    rows, cols = np.nonzero(edges)
    if rows.size < min_pixels:
        raise FeatureLostError(
            f"no line of colour {colour!r} in the image ({rows.size} edge pixels < {min_pixels})"
        )
    angles = np.linspace(-np.pi / 2, np.pi / 2, n_angles, endpoint=False)
    a, b, c = _hough_peak(edges, angles, colour)
    if band_px is None:
        extent = max(np.ptp(cols), np.ptp(rows), 1)
        band_px = 1.5 * mask.sum() / extent + 3.0
    near = np.abs(a * cols + b * rows + c) <= band_px
    if near.sum() < min_pixels:
        raise FeatureLostError(
            f"only {int(near.sum())} edge pixels near the Hough line of colour {colour!r}"
        )
    u, v = cols[near], rows[near]
    return _centre_line(u, v, line_from_points(u, v)), int(near.sum())


def _hough_peak(edges, angles, colour):
    """``(cos t, sin t, -rho)`` of the strongest line of an edge image (skimage Hough).

    The peak is the accumulator's global maximum: what ``hough_line_peaks(...,
    num_peaks=1)`` returns first, without its peak-suppression filter over the whole
    accumulator (9-23 ms at 640 x 480 with 360 angles, against 0.3 ms).
    """
    try:
        from skimage.transform import hough_line
    except ImportError as error:
        raise MissingExtraError.of(
            "scikit-image", "pybullet", "the line tracker's Hough transform"
        ) from error

    accumulator, theta, distance = hough_line(edges, theta=angles)
    index = int(np.argmax(accumulator))
    row, column = divmod(index, accumulator.shape[1])
    if accumulator[row, column] < 2:
        raise FeatureLostError(f"the Hough transform found no line of colour {colour!r}")
    # skimage: x cos(theta) + y sin(theta) = rho, x = column (u), y = row (v)
    return np.cos(theta[column]), np.sin(theta[column]), -distance[row]


def _centre_line(u, v, provisional, min_gap_px=2.0):
    """The centre line of a bar from the pixels of its two edges (least squares).

    Each edge (the pixels on one side of ``provisional``) gets its own total-least-squares
    line; the centre line is their bisector, the locus of points equidistant from both
    (``l1 + l2`` for unit normals oriented alike). In perspective the two silhouette edges
    of a cylinder converge towards the vanishing point of its axis, and the image of the
    axis is (to second order in their small angle) that bisector: on rendered bars a
    common-normal fit of two parallel edges was off by up to 0.9 px over the image, the
    bisector by 0.13 px (``tests/test_plant_pybullet.py``). Fitting each edge about its
    own centroid also keeps the line straight when the image border cuts the two edges at
    different places.
    """
    residual = provisional[0] * u + provisional[1] * v + provisional[2]
    sides = [residual > 0, residual <= 0]
    if min(s.sum() for s in sides) < 3 or np.ptp(residual) < min_gap_px:
        return provisional
    first, second = (line_from_points(u[s], v[s]) for s in sides)
    if first[:2] @ second[:2] < 0:
        second = -second
    middle = first + second
    size = math.hypot(middle[0], middle[1])
    if size < 1e-9:
        return provisional
    return middle / size


def _strip_pixels(rgb, line, half_width, colour, margin):
    """The colour mask in a band of ``half_width`` px about ``line``, gathered column by
    column (rows by row for a steep line), and its edge pixels across the band.

    Returns ``(u, v, width_px, contained)``: the edge pixels (a mask pixel whose
    neighbour across the band is not in the mask; pixels on the image border are never
    edges), the bar's apparent width (px, across the line) and whether the bar lies inside
    the band (no mask pixel on the band's two outer rows).
    """
    image = np.asarray(rgb)
    a, b, c = line
    steep = abs(a) > abs(b)
    if steep:  # work on the transposed image: the line becomes shallow
        image = image.transpose(1, 0, 2)
        a, b = b, a
    height, width = image.shape[:2]
    reach = int(math.ceil(half_width / abs(b)))
    major = np.arange(width)
    centre = np.rint(-(a * major + c) / b).astype(int)
    offsets = np.arange(-reach, reach + 1)
    rows = centre[:, None] + offsets[None, :]
    keep = (rows[:, -1] >= 0) & (rows[:, 0] < height) & (major > 0) & (major < width - 1)
    rows, major = rows[keep], major[keep]
    valid = (rows >= 0) & (rows < height)
    pixels = image[np.clip(rows, 0, height - 1), major[:, None]]
    mask = colour_mask(pixels, colour, margin) & valid
    # a band's outer rows inside the image must be clear, else the bar may leave the band
    contained = not (mask[:, 0].any() or mask[:, -1].any())
    inner = (rows > 0) & (rows < height - 1)
    up = np.zeros_like(mask)
    down = np.zeros_like(mask)
    up[:, 1:] = mask[:, :-1]
    down[:, :-1] = mask[:, 1:]
    edges = mask & inner & ~(up & down)
    edges[:, 0] = edges[:, -1] = False
    i, k = np.nonzero(edges)
    u, v = major[i], rows[i, k]
    columns = np.count_nonzero(mask.any(axis=1))
    width_px = (mask.sum() / columns) * abs(b) if columns else 0.0
    if steep:
        u, v = v, u
    return u.astype(float), v.astype(float), float(width_px), contained


class LineTracker:
    """Measure one line frame after frame: a full-image Hough detection (`detect_line`)
    the first time, then a Hough transform restricted to a band about the previous line.

    Tracking step (``measure`` after a first success):

    1. gather the colour mask in a band of ``search_px`` plus half the bar's width about
       the previous line (one strip per column; `_strip_pixels`), and its edge pixels
       across the band;
    2. Hough transform (`skimage.transform.hough_line`) of those edge pixels over
       ``+-window_deg`` about the previous angle in steps of ``step_deg``;
    3. least-squares refinement of the two parallel edges near the peak (`_centre_line`),
       as in `detect_line`.

    When the bar is not inside the band (it moved more than ``search_px`` in a frame) or
    too few edge pixels are found, a full-image detection follows; its result is refused
    (`FeatureLostError`) if it lies more than ``max_jump_px`` from the previous line over
    the image (a different object, not the tracked line). So the measurement is never a
    silent switch to something else.

    Returns lines ``(a, b, c)``, ``a^2 + b^2 = 1``, up to sign (the sign rule of
    `vslib.lines` orients them).
    """

    def __init__(
        self,
        colour="b",
        margin=40,
        min_pixels=30,
        n_angles=360,
        search_px=20.0,
        window_deg=2.0,
        step_deg=0.05,
        max_jump_px=40.0,
    ):
        _split_channels(colour)
        self.colour = colour
        self.margin = margin
        self.min_pixels = int(min_pixels)
        self.n_angles = int(n_angles)
        self.search_px = float(search_px)
        self.window_deg = float(window_deg)
        self.step_deg = float(step_deg)
        self.max_jump_px = float(max_jump_px)
        self.line = None
        self.width_px = None
        #: How each measurement was made: "full" or "track".
        self.last_method = None

    def reset(self):
        """Forget the previous line (the next measurement is a full detection)."""
        self.line = None
        self.width_px = None

    def measure(self, rgb):
        """The line ``(a, b, c)`` in this image; raises `FeatureLostError`."""
        line = None
        if self.line is not None:
            line = self._track(rgb)
        if line is None:
            line, _ = detect_line(rgb, self.colour, self.margin, self.min_pixels, self.n_angles)
            if self.line is not None:
                jump = _line_distance(line, self.line, rgb.shape[1], rgb.shape[0])
                if jump > self.max_jump_px:
                    raise FeatureLostError(
                        f"the line of colour {self.colour!r} jumped {jump:.0f} px from the "
                        f"tracked one (> {self.max_jump_px:g} px): another object, not the line"
                    )
            self.last_method = "full"
            # refine once more in the band, so that every measurement uses the same edges
            self.line = line
            tracked = self._track(rgb)
            line = line if tracked is None else tracked
        else:
            self.last_method = "track"
        self.line = line
        return line.copy()

    def _track(self, rgb):
        previous = self.line
        mask_width = 0.0 if self.width_px is None else self.width_px
        half = self.search_px + 0.5 * mask_width + 2.0
        u, v, width_px, contained = _strip_pixels(rgb, previous, half, self.colour, self.margin)
        if not contained or u.size < self.min_pixels:
            return None
        angle = math.atan2(previous[1], previous[0])
        window = math.radians(self.window_deg)
        step = math.radians(self.step_deg)
        angles = angle + np.arange(-window, window + 0.5 * step, step)
        # the Hough image is the edges' bounding box (rho shifted back to the full image)
        cols, rows = u.astype(int), v.astype(int)
        c0, r0 = cols.min(), rows.min()
        edges = np.zeros((rows.max() - r0 + 1, cols.max() - c0 + 1), dtype=bool)
        edges[rows - r0, cols - c0] = True
        a, b, c = _hough_peak(edges, angles, self.colour)
        c -= a * c0 + b * r0
        band = 1.5 * width_px + 3.0
        near = np.abs(a * u + b * v + c) <= band
        if near.sum() < self.min_pixels:
            return None
        self.width_px = width_px
        u, v = u[near], v[near]
        return _centre_line(u, v, line_from_points(u, v))


def _line_distance(line, other, width, height):
    """Largest distance (px) of ``other``'s chord end points in the image from ``line``."""

    segment = image_line_segment(other, width, height)
    if segment is None:
        return math.inf
    ends = np.c_[segment, np.ones(2)]
    return float(np.max(np.abs(ends @ line)) / math.hypot(line[0], line[1]))
