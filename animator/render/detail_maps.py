"""A tiling skin detail map: pores and fine wrinkles as a normal map plus a roughness multiplier.

:func:`skin_detail_map` generates it procedurally (seeded, so the same every time) and caches it
under the user cache (``maps/``) like the skin LUTs.  Layout of the (size, size, 4) uint8 image:
``r, g`` the tangent-plane normal offset ``* 0.5 + 0.5``, ``b`` the roughness multiplier ``* 0.5``
(pores are rougher, the skin between them smoother), ``a`` the height (for looking at it).

The height field is a sum of pores (small Gaussian pits at random places), a weak cellular
"crosshatch" of fine wrinkles (two sets of thin lines at about +-35 degrees, broken up by
noise) and a little low-amplitude noise; everything is built in the Fourier domain or with
wrap-around filters, so the map tiles without seams.
"""

from __future__ import annotations

import hashlib
import os

import numpy as np

_VERSION = 2


def _wrap_blur(img, sigma):
    """Gaussian blur with wrap-around (a tiling image stays tiling)."""
    n = img.shape[0]
    f = np.fft.fftfreq(n)
    g = np.exp(-2.0 * (np.pi * sigma) ** 2 * (f[:, None] ** 2 + f[None, :] ** 2))
    return np.real(np.fft.ifft2(np.fft.fft2(img) * g))


def skin_height(size=256, seed=0, pores_per_tile=900):
    """The tiling height field (size, size) float64, zero mean, unit standard deviation."""
    rng = np.random.default_rng(seed)
    h = np.zeros((size, size))
    # pores: impulses blurred into pits of random depth
    ij = rng.integers(0, size, (pores_per_tile, 2))
    np.add.at(h, (ij[:, 0], ij[:, 1]), -rng.uniform(0.5, 1.0, pores_per_tile))
    pores = _wrap_blur(h, size / 256 * 1.1)
    pores /= max(pores.std(), 1e-12)
    # fine wrinkles: two line sets, modulated by smooth noise
    y, x = np.mgrid[0:size, 0:size] / size
    k = 2 * np.pi * 14
    lines = (np.abs(np.sin(k * (x * np.cos(0.6) + y * np.sin(0.6)))) ** 8
             + np.abs(np.sin(k * 1.3 * (x * np.cos(-0.6) + y * np.sin(-0.6)))) ** 8)
    mod = _wrap_blur(rng.normal(size=(size, size)), size / 16)
    mod = (mod - mod.min()) / max(np.ptp(mod), 1e-12)
    wrinkles = -_wrap_blur(lines * mod, 0.8)
    wrinkles /= max(wrinkles.std(), 1e-12)
    grain = _wrap_blur(rng.normal(size=(size, size)), 1.5)
    grain /= max(grain.std(), 1e-12)
    hgt = pores + 0.2 * wrinkles + 0.35 * grain
    return (hgt - hgt.mean()) / max(hgt.std(), 1e-12), pores


def bake_skin_detail_map(size=256, seed=0, strength=1.0):
    """Generate the detail map (see the module docstring): (size, size, 4) uint8."""
    if size < 16 or size & (size - 1):
        raise ValueError(f"detail map size must be a power of two >= 16, got {size}")
    hgt, pores = skin_height(size, seed)
    # slopes with wrap-around central differences; the scale sets how much the normals tilt
    gx = (np.roll(hgt, -1, axis=1) - np.roll(hgt, 1, axis=1)) * 0.5
    gy = (np.roll(hgt, -1, axis=0) - np.roll(hgt, 1, axis=0)) * 0.5
    s = 0.35 * strength
    n = np.stack([-gx * s, -gy * s, np.ones_like(gx)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    rough = np.clip(1.0 - 0.25 * np.tanh(pores), 0.6, 1.6)   # pits (pores < 0) rougher
    out = np.empty((size, size, 4), dtype=np.uint8)
    out[..., 0] = np.clip(np.round((n[..., 0] * 0.5 + 0.5) * 255), 0, 255)
    out[..., 1] = np.clip(np.round((n[..., 1] * 0.5 + 0.5) * 255), 0, 255)
    out[..., 2] = np.clip(np.round(rough * 0.5 * 255), 0, 255)
    out[..., 3] = np.clip(np.round((np.tanh(hgt / 2) * 0.5 + 0.5) * 255), 0, 255)
    return out


def skin_detail_map(size=256, seed=0, strength=1.0, progress=None):
    """:func:`bake_skin_detail_map`, cached under the user cache (``maps/``)."""
    from animator.cache import user_cache_dir

    key = hashlib.sha256(f"{_VERSION}-{size}-{seed}-{strength}".encode()).hexdigest()[:16]
    path = os.path.join(user_cache_dir("maps"), f"skin-detail-{key}.npy")
    if os.path.exists(path):
        try:
            arr = np.load(path, allow_pickle=False)
            if arr.shape == (size, size, 4) and arr.dtype == np.uint8:
                return arr
        except (OSError, ValueError):
            pass  # rebuilt below
    if progress is not None:
        progress(0, 1, "generating the skin detail map")
    arr = bake_skin_detail_map(size, seed, strength)
    tmp = path + ".part.npy"
    np.save(tmp, arr)
    os.replace(tmp, path)
    if progress is not None:
        progress(1, 1, "skin detail map ready")
    return arr
