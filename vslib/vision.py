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

import numpy as np

from .errors import VslibError

__all__ = [
    "FeatureLostError",
    "colour_mask",
    "blob_centroid",
    "BlobTracker",
    "edge_pixels",
    "detect_line",
    "line_from_points",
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
    from scipy import ndimage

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
        Edge pixels within this distance of the Hough line are refined; default the bar's
        apparent width (area over length) plus 3 px.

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
    from skimage.transform import hough_line, hough_line_peaks

    mask = colour_mask(rgb, colour, margin)
    edges = edge_pixels(mask)
    rows, cols = np.nonzero(edges)
    if rows.size < min_pixels:
        raise FeatureLostError(
            f"no line of colour {colour!r} in the image ({rows.size} edge pixels < {min_pixels})"
        )
    angles = np.linspace(-np.pi / 2, np.pi / 2, n_angles, endpoint=False)
    accumulator, theta, distance = hough_line(edges, theta=angles)
    _, peak_theta, peak_distance = hough_line_peaks(accumulator, theta, distance, num_peaks=1)
    if peak_theta.size == 0:
        raise FeatureLostError(f"the Hough transform found no line of colour {colour!r}")
    # skimage: x cos(theta) + y sin(theta) = rho, x = column (u), y = row (v)
    a, b, c = np.cos(peak_theta[0]), np.sin(peak_theta[0]), -peak_distance[0]
    if band_px is None:
        extent = max(np.ptp(cols), np.ptp(rows), 1)
        band_px = mask.sum() / extent + 3.0
    near = np.abs(a * cols + b * rows + c) <= band_px
    if near.sum() < min_pixels:
        raise FeatureLostError(
            f"only {int(near.sum())} edge pixels near the Hough line of colour {colour!r}"
        )
    u, v = cols[near], rows[near]
    return _centre_line(u, v, line_from_points(u, v)), int(near.sum())


def _centre_line(u, v, provisional, min_gap_px=2.0):
    """The centre line of a bar from the pixels of its two edges (least squares).

    The two edges are fitted as parallel lines, each about its own centroid, with one
    common normal (the smallest principal direction of the pooled, per-edge centred
    pixels); the centre line lies midway. Pooling the raw pixels instead would tilt the
    line whenever the image border cuts the two edges at different places.
    """
    residual = provisional[0] * u + provisional[1] * v + provisional[2]
    sides = [residual > 0, residual <= 0]
    if min(s.sum() for s in sides) < 2 or np.ptp(residual) < min_gap_px:
        return provisional
    centres = [np.array([u[s].mean(), v[s].mean()]) for s in sides]
    pooled = np.vstack([np.c_[u[s], v[s]] - c for s, c in zip(sides, centres, strict=True)])
    _, _, vt = np.linalg.svd(pooled, full_matrices=False)
    normal = vt[-1]
    offset = -0.5 * (normal @ centres[0] + normal @ centres[1])
    return np.array([normal[0], normal[1], offset])
