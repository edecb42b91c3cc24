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
            crop = gray[y0:y1, x0:x1]
            nw = max(int(round((x1 - x0) * zoom)), 1)
            nh = max(int(round((y1 - y0) * zoom)), 1)
            small = cv2.resize(crop, (nw, nh), interpolation=cv2.INTER_AREA)
            fx, fy = nw / (x1 - x0), nh / (y1 - y0)
            R = np.array([[fx, 0.0, fx * (0.5 - x0) - 0.5], [0.0, fy, fy * (0.5 - y0) - 0.5]])
            M = compose_affine(M, invert_affine(R))
            img = small
    return cv2.warpAffine(np.asarray(img, dtype=np.float32), M, (w, h), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REPLICATE)
