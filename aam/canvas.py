"""Normalised image patches ("canvases") that training and fitting both work in.

A canvas is the image resampled by a similarity so that a given shape lands on the model's
reference shape. Fitting in the canvas makes the AAM invariant to the face's position, size and
roll, and bounds the cost of every iteration whatever the image size. Downscaling goes through
``cv2.INTER_AREA`` first so small canvases of big faces do not alias.
"""

import cv2
import numpy as np

from .procrustes import apply_affine, compose_affine, invert_affine


def level_matrix(scale):
    """2x3 map from scale-1 canvas pixels to a canvas ``scale`` times smaller or larger (pixel centres kept)."""
    s = float(scale)
    return np.array([[s, 0.0, 0.5 * s - 0.5], [0.0, s, 0.5 * s - 0.5]])


def area_reduced(gray, x0, y0, x1, y1, zoom):
    """The part ``[y0:y1, x0:x1]`` of ``gray`` area-averaged by ``zoom`` (< 1), and its matrix.

    One ``INTER_AREA`` step costs in proportion to the pixels it reads, so a big face (a
    12-megapixel photo's, 2000 pixels across) took 17 ms per canvas scale. A reduction by
    ``f = 1 / zoom`` of 4 or more therefore first area-averages by the integer ``k = floor(f / 2)``,
    which OpenCV does on a fast path, and then takes the remaining factor, between 2 and 3, in one
    ``INTER_AREA`` step. That last step still spans at least two source pixels per output pixel,
    so the result stays close to one step: a model trained with one step fits LFPW and HELEN test
    to the same NME (0.0324, 0.0354), and HELEN's faces enlarged twice (about 1000 pixels across,
    ``benchmarks.cascade --upscale 2``) in 16.0 ms instead of 26.2. The crop loses its last
    ``< k`` rows and columns so that ``k`` divides it; callers crop with a margin.

    Returns
    -------
    small : float32 array
    R : (2, 3) array
        Maps ``gray``'s pixels to ``small``'s (pixel centres kept).
    """
    crop = np.asarray(gray[y0:y1, x0:x1], dtype=np.float32)
    w, h = x1 - x0, y1 - y0
    k = int(0.5 / zoom) if zoom > 0 else 1
    if k >= 2 and w >= 2 * k and h >= 2 * k:
        w, h = w // k * k, h // k * k
        crop = cv2.resize(crop[:h, :w], (w // k, h // k), interpolation=cv2.INTER_AREA)
    nw = max(int(round(w * zoom)), 1)
    nh = max(int(round(h * zoom)), 1)
    small = cv2.resize(crop, (nw, nh), interpolation=cv2.INTER_AREA)
    fx, fy = nw / w, nh / h
    return small, np.array([[fx, 0.0, fx * (0.5 - x0) - 0.5], [0.0, fy, fy * (0.5 - y0) - 0.5]])


def extract_canvas(gray, matrix, size):
    """Resample ``gray`` into a canvas of ``size = (width, height)`` by the image->canvas ``matrix``.

    Parameters
    ----------
    gray : (H, W) float32 array
    matrix : (2, 3) array
        Maps image pixel coordinates to canvas coordinates (a similarity or affine map).
    size : (int, int)

    Returns
    -------
    (height, width) float32 array; pixels from outside the image repeat the border.
    """
    w, h = int(size[0]), int(size[1])
    M = np.asarray(matrix, dtype=np.float64)
    zoom = np.sqrt(abs(np.linalg.det(M[:, :2])))
    img = gray
    if zoom < 0.75:
        # Crop the part of the image the canvas sees, area-average it down to about the canvas's
        # resolution, then finish with the (now mild) affine warp.
        inv = invert_affine(M)
        corners = apply_affine(inv, np.array([[0, 0], [w, 0], [0, h], [w, h]], dtype=np.float64))
        x0, y0 = np.floor(corners.min(axis=0)).astype(int) - 2
        x1, y1 = np.ceil(corners.max(axis=0)).astype(int) + 2
        H, W = gray.shape[:2]
        x0, y0 = max(x0, 0), max(y0, 0)
        x1, y1 = min(x1, W), min(y1, H)
        if x1 - x0 >= 2 and y1 - y0 >= 2:
            img, R = area_reduced(gray, x0, y0, x1, y1, zoom)
            M = compose_affine(M, invert_affine(R))
    return cv2.warpAffine(np.asarray(img, dtype=np.float32), M, (w, h), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REPLICATE)
