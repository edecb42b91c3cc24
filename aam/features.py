"""Dense image features an AAM is built on.

* ``intensity`` - grey level in [0, 1];
* ``igo`` - image gradient orientations (Tzimiropoulos et al. 2012): ``cos`` and ``sin`` of the
  gradient angle, robust to illumination and occlusion;
* ``gradient`` - the gradient itself, normalised by the local gradient energy.

Each function maps an ``(H, W)`` float32 grey image to ``(H, W, C)`` float32.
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


FEATURES = {"intensity": (intensity, 1), "igo": (igo, 2), "gradient": (gradient, 2)}


def feature_function(name):
    """The feature function called ``name`` and its channel count."""
    try:
        return FEATURES[name]
    except KeyError:
        raise ModelError(f"unknown feature {name!r}; choose one of {sorted(FEATURES)}") from None
