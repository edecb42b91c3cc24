"""Dense image features an AAM is built on.

* ``intensity`` - grey level in [0, 1];
* ``igo`` - image gradient orientations (Tzimiropoulos et al. 2012): ``cos`` and ``sin`` of the
  gradient angle, robust to illumination and occlusion;
* ``gradient`` - the gradient itself, normalised by the local gradient energy;
* ``hog`` - dense HOG (Dalal & Triggs 2005): at every pixel, the histogram of unsigned gradient
  orientations (9 bins) of the ``cell x cell`` box around it, L2-normalised;
* ``dsift`` - dense SIFT-like histograms (Lowe 2004; vlfeat's dsift): signed orientations (8 bins)
  pooled with SIFT's bilinear (triangular) spatial weights over a ``2 cell - 1`` window, L2-normalised.

Each function maps an ``(H, W)`` float32 grey image to ``(H, W, C)`` float32.

The orientation histograms are built the way dense SIFT/HOG implementations do it, with whole-image
operations instead of a loop over windows: each pixel's gradient magnitude is split between its two
nearest orientation bins (linear soft binning), which gives ``B`` per-pixel "orientation images";
pooling them over a cell is then one box filter per image (a triangle is two box filters), and the
cell histograms at *every* pixel come out at once. :func:`landmark_descriptors` samples those
pooled maps on a small grid of cells around points (the SIFT patches a cascaded fitter regresses
from). Gradients are central differences with the border pixel repeated; pooling windows repeat
the border too.
"""

import cv2
import numpy as np

from .errors import ModelError


def intensity(gray):
    """Grey level as a single channel."""
    return np.asarray(gray, dtype=np.float32)[:, :, None]


def _grad(gray):
    g = np.asarray(gray, dtype=np.float32)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE) / 8.0
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE) / 8.0
    return gx, gy


def igo(gray):
    """Image gradient orientation features: ``(cos phi, sin phi)`` of the gradient angle."""
    gx, gy = _grad(gray)
    mag = np.sqrt(gx * gx + gy * gy)
    # Flat regions have no orientation; a tiny floor keeps them near zero instead of random unit vectors.
    inv = 1.0 / np.maximum(mag, 1e-3)
    return np.dstack([gx * inv * np.minimum(mag * 1e3, 1.0), gy * inv * np.minimum(mag * 1e3, 1.0)]).astype(np.float32)


def gradient(gray, sigma=2.0):
    """Gradient normalised by its local energy (a Gaussian of width ``sigma``)."""
    gx, gy = _grad(gray)
    energy = cv2.GaussianBlur(gx * gx + gy * gy, (0, 0), sigma)
    inv = 1.0 / np.sqrt(energy + 1e-4)
    return np.dstack([gx * inv, gy * inv]).astype(np.float32)


#: Floor of the L2 norms that normalise histograms: flat regions go to zero instead of amplifying
#: noise into unit vectors. Grey levels are in [0, 1], so a mean gradient of 0.01 per pixel is faint.
HIST_EPS = 1e-2

#: Cell size (pixels of the canvas) of the dense ``hog`` and ``dsift`` AAM features.
DENSE_CELL = 4


def central_gradient(gray):
    """Central-difference gradient ``(gx, gy)`` with the border pixel repeated (float32)."""
    g = np.asarray(gray, dtype=np.float32)
    # ksize=1 is the plain [-1, 0, 1] kernel, no smoothing: (I[x+1] - I[x-1]) / 2
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=1, scale=0.5, borderType=cv2.BORDER_REPLICATE)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=1, scale=0.5, borderType=cv2.BORDER_REPLICATE)
    return gx, gy


def _orientation_groups(gray, n_bins, signed):
    """Per-pixel soft-binned orientation histograms as ``(H, W, <=4)`` float32 channel groups.

    OpenCV filters 4-channel images about twice as fast per channel as single planes, so the
    histograms travel as groups of up to four bins.
    """
    n_bins = int(n_bins)
    if n_bins < 2:
        raise ModelError(f"orientation histograms need at least 2 bins, got {n_bins}")
    gx, gy = central_gradient(gray)
    mag = cv2.magnitude(gx, gy)
    # [0, 2 pi]; OpenCV's phase is within 0.01 degrees of numpy's arctan2 and about 40x faster
    # (arctan2 took 60 % of this function). An angle of exactly 2 pi is bin 0 by the circular
    # distance below.
    ang = cv2.phase(gx, gy)
    period = 2.0 * np.pi if signed else np.pi
    if not signed:
        ang -= np.float32(np.pi) * (ang >= np.float32(np.pi))  # [0, pi)
    u = ang * np.float32(n_bins / period)  # bin coordinate in [0, n_bins]
    planes = []
    for b in range(n_bins):
        d = cv2.absdiff(u, float(b))
        d = cv2.min(d, cv2.subtract(float(n_bins), d))  # circular distance to bin b
        w = cv2.max(cv2.subtract(1.0, d), 0.0)
        planes.append(cv2.multiply(w, mag))
    return [cv2.merge(planes[k:k + 4]) if len(planes[k:k + 4]) > 1 else planes[k][:, :, None]
            for k in range(0, n_bins, 4)]


def _concat(groups):
    g = [x if x.ndim == 3 else x[:, :, None] for x in groups]
    return np.ascontiguousarray(np.concatenate(g, axis=2)) if len(g) > 1 else g[0]


def orientation_images(gray, n_bins=8, signed=True):
    """Per-pixel gradient-orientation histograms with linear soft binning.

    Parameters
    ----------
    gray : (H, W) array
        Grey levels (any float scale).
    n_bins : int
        Orientation bins over ``2 pi`` (signed) or ``pi`` (unsigned). Bin ``b`` is centred on the
        angle ``b * period / n_bins``.
    signed : bool
        Signed orientations (SIFT) or unsigned, ``phi`` and ``phi + pi`` alike (HOG).

    Returns
    -------
    (H, W, n_bins) float32
        Each pixel's gradient magnitude split between the two bins nearest its orientation, in
        proportion to closeness (the channels sum to the magnitude).
    """
    return _concat(_orientation_groups(gray, n_bins, signed))


def pooled_groups(gray, n_bins=8, cell=4, signed=True, pooling="box"):
    """:func:`pooled_orientations` as ``(H, W, <=4)`` channel groups (what :func:`landmark_descriptors` reads fastest)."""
    if pooling not in ("box", "triangle"):
        raise ModelError(f"unknown pooling {pooling!r}; use 'box' or 'triangle'")
    cell = int(cell)
    if cell < 1:
        raise ModelError(f"cell size must be at least 1 pixel, got {cell}")
    groups = _orientation_groups(gray, n_bins, signed)
    if cell > 1:
        for _ in range(2 if pooling == "triangle" else 1):
            groups = [cv2.blur(g, (cell, cell), borderType=cv2.BORDER_REPLICATE).reshape(g.shape) for g in groups]
    return groups


def pooled_orientations(gray, n_bins=8, cell=4, signed=True, pooling="box"):
    """Orientation histograms of the cell around every pixel (unnormalised).

    Parameters
    ----------
    gray : (H, W) array
    n_bins, signed
        See :func:`orientation_images`.
    cell : int
        Cell side in pixels. ``'box'`` pooling averages the ``cell x cell`` window whose top-left
        corner is ``cell // 2`` pixels up and left of the pixel (OpenCV's box-filter anchor);
        ``'triangle'`` applies that box twice, SIFT's bilinear spatial weighting of a
        ``(2 cell - 1)``-wide window.
    pooling : {'box', 'triangle'}

    Returns
    -------
    (H, W, n_bins) float32, the mean (weighted mean for ``'triangle'``) of :func:`orientation_images`.
    """
    return _concat(pooled_groups(gray, n_bins, cell, signed, pooling))


def _normalise_groups(groups, eps=HIST_EPS):
    energy = None
    for g in groups:
        sq = cv2.transform(cv2.multiply(g, g), np.ones((1, g.shape[2]), np.float32)) if g.shape[2] > 1 \
            else cv2.multiply(g, g)
        sq = sq.reshape(g.shape[:2])
        energy = sq if energy is None else cv2.add(energy, sq)
    inv = 1.0 / np.sqrt(energy + np.float32(eps * eps))
    return _concat([cv2.multiply(g, cv2.merge([inv] * g.shape[2])).reshape(g.shape) for g in groups])


def l2_normalise(h, eps=HIST_EPS):
    """Divide each vector along the last axis by ``sqrt(|h|^2 + eps^2)``."""
    h = np.asarray(h, dtype=np.float32)
    flat = h.reshape(-1, h.shape[-1])
    energy = np.einsum("ij,ij->i", flat, flat)
    return (flat * (1.0 / np.sqrt(energy + np.float32(eps * eps)))[:, None]).reshape(h.shape)


def hog(gray, n_bins=9, cell=DENSE_CELL):
    """Dense HOG: unsigned orientation histogram of the ``cell x cell`` box at every pixel, L2-normalised."""
    return _normalise_groups(pooled_groups(gray, n_bins, cell, signed=False, pooling="box"))


def dsift(gray, n_bins=8, cell=DENSE_CELL):
    """Dense SIFT-like features: signed histograms with bilinear spatial weights, L2-normalised."""
    return _normalise_groups(pooled_groups(gray, n_bins, cell, signed=True, pooling="triangle"))


def grid_offsets(grid, cell):
    """``(grid * grid, 2)`` (dx, dy) offsets of the cell centres of a ``grid x grid`` patch, row-major.

    The patch is centred on the point; see :func:`pooling_anchor_shift` for OpenCV's box anchor.
    """
    c = (np.arange(grid) - (grid - 1) / 2.0) * cell
    dy, dx = np.meshgrid(c, c, indexing="ij")
    return np.column_stack([dx.ravel(), dy.ravel()])


def landmark_descriptors(pooled, points, grid, cell, eps=HIST_EPS, anchor_shift=0.0):
    """SIFT-like descriptors of points, sampled from pooled orientation maps.

    Parameters
    ----------
    pooled : (H, W, B) float32 array, or the list of channel groups of :func:`pooled_groups`
        Pooled with the same ``cell``.
    points : (..., N, 2) array
        (x, y) in the map's pixels; leading axes (e.g. many shapes) are kept.
    grid : int
        The patch around each point is ``grid x grid`` cells.
    cell : int
    anchor_shift : float
        Added to the sampling positions (see :func:`pooling_anchor_shift`).

    Returns
    -------
    (..., N, grid * grid * B) float32
        For each point the cell histograms (bilinearly interpolated at the cell centres, border
        repeated), concatenated cell by cell (row-major cells, bins within a cell), and the whole
        vector L2-normalised.
    """
    pts = np.asarray(points, dtype=np.float32)
    lead = pts.shape[:-1]
    off = grid_offsets(grid, cell).astype(np.float32) + np.float32(anchor_shift)
    pos = (pts.reshape(-1, 1, 2) + off[None]).reshape(-1, 2)
    mx = np.ascontiguousarray(pos[:, 0]).reshape(1, -1)
    my = np.ascontiguousarray(pos[:, 1]).reshape(1, -1)
    groups = list(pooled) if isinstance(pooled, (list, tuple)) else \
        [np.ascontiguousarray(pooled[:, :, k:k + 4]) for k in range(0, pooled.shape[2], 4)]
    B = sum(g.shape[2] if g.ndim == 3 else 1 for g in groups)
    vals = np.empty((mx.shape[1], B), dtype=np.float32)
    k = 0
    for g in groups:
        c = g.shape[2] if g.ndim == 3 else 1
        v = cv2.remap(g, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        vals[:, k:k + c] = v.reshape(mx.shape[1], c)
        k += c
    desc = vals.reshape(lead + (grid * grid * B,))
    return l2_normalise(desc, eps)


def pooling_anchor_shift(cell, pooling):
    """Offset (pixels, both axes) between a pooled value's pixel and its window's centre.

    OpenCV's box filter of an even ``cell`` averages ``[x - cell/2, x + cell/2 - 1]``, centred half
    a pixel before ``x``; the triangle is two such boxes. Sampling at ``point + shift`` centres the
    window on the point.
    """
    per_pass = 0.5 if int(cell) % 2 == 0 else 0.0
    return per_pass * (2 if pooling == "triangle" else 1)


FEATURES = {"intensity": (intensity, 1), "igo": (igo, 2), "gradient": (gradient, 2),
            "hog": (hog, 9), "dsift": (dsift, 8)}


def feature_function(name):
    """The feature function called ``name`` and its channel count."""
    try:
        return FEATURES[name]
    except KeyError:
        raise ModelError(f"unknown feature {name!r}; choose one of {sorted(FEATURES)}") from None
