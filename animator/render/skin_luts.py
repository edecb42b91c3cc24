"""Look-up tables for the skin shader: pre-integrated diffuse and Beckmann specular.

Two tables are baked with numpy and sampled by ``shaders/skin.frag``:

* **Pre-integrated diffuse** ``D(N·L, curvature)`` (Penner & Borshukov, "Pre-Integrated Skin
  Shading", GPU Pro 2, 2011).  Light falling on a ring of radius ``r`` is blurred by the skin's
  diffusion profile ``R(d)``; for a point whose normal makes angle ``theta`` with the light::

      D(theta, r) = ∫ max(cos(theta + x), 0) R(2 r sin(x / 2)) dx  /  ∫ R(2 r sin(x / 2)) dx

  where ``x`` runs around the ring and ``2 r sin(x/2)`` is the chord distance.  ``R`` is the
  six-Gaussian fit of d'Eon & Luebke (GPU Gems 3, ch. 14, "Advanced Techniques for Realistic
  Real-Time Skin Rendering"), variances in mm², per-channel RGB weights, see
  :data:`SKIN_PROFILE`.  Each Gaussian is integrated on its own and normalised by its own ring
  integral, then the channels are mixed with the profile weights.  That is the same as
  normalising the sum whenever a Gaussian fits on the ring, keeps the weights meaning what the
  profile says (the 1-D marginal of a 2-D Gaussian keeps its weight), and lets every Gaussian
  be sampled finely where it is non-zero -- the narrowest one is 0.08 mm wide, which a uniform
  grid over the whole ring could not resolve.

  Layout: ``lut[k, j, c]`` float32, shape ``(n_curvature, n_ndotl, 3)``, linear RGB in [0, 1].
  Column ``j`` is ``u = j / (n_ndotl - 1)`` with ``N·L = 2 u - 1``; row ``k`` is
  ``v = k / (n_curvature - 1)`` with curvature ``1/r = v / r_min`` (in 1/mm), so ``v = 0`` is a
  flat surface (plain ``max(N·L, 0)``) and ``v = 1`` a ring of radius ``r_min`` mm.  Samples
  sit on the table's edges, so a shader sampling it with linear filtering must map
  ``t -> (t * (n - 1) + 0.5) / n`` (``skin.frag`` does).

* **Beckmann** ``P_H(N·H, m)`` as used by the Kelemen/Szirmay-Kalos specular term in GPU Gems 3
  ch. 14: ``P_H = exp(-tan²α / m²) / (m² cos⁴α)`` with ``cos α = N·H``.  ``P_H / π`` is the
  normalised Beckmann distribution, so ``∫ P_H cos α dω = π`` over the hemisphere and the peak is
  ``P_H(1, m) = 1 / m²``.  Because the peak is very sharp for small ``m``, the table stores the
  GPU Gems encoding ``0.5 * P_H ** 0.1`` (decode with ``(2 t) ** 10``, :func:`decode_beckmann`),
  which interpolates well in a texture.  Layout ``lut[k, j]`` float32 ``(n_roughness, n_ndoth)``,
  column ``j``: ``N·H = j / (n_ndoth - 1)``; row ``k``: ``m = m_min + (1 - m_min) k / (n - 1)``
  (shader: ``v = (m - m_min) / (1 - m_min)``).

Both are cached as ``.npy`` (``allow_pickle=False``) under ``luts/`` in the workbench's cache folder
(:func:`animator.cache.cache_root`, so ``$AAM_WORKBENCH_CACHE`` moves it), keyed by every
parameter that changes their values.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np

from animator.cache import cache_root

# d'Eon & Luebke, GPU Gems 3 ch. 14, table of the six-Gaussian skin diffusion profile:
# (variance in mm^2, red weight, green weight, blue weight).  Each colour column sums to 1.
SKIN_PROFILE = (
    (0.0064, 0.233, 0.455, 0.649),
    (0.0484, 0.100, 0.336, 0.344),
    (0.187, 0.118, 0.198, 0.000),
    (0.567, 0.113, 0.007, 0.007),
    (1.99, 0.358, 0.004, 0.000),
    (7.41, 0.078, 0.000, 0.000),
)

#: default radius (mm) of the most curved ring the diffuse table covers (v = 1).
DEFAULT_R_MIN_MM = 2.0
#: smallest roughness the Beckmann table covers (v = 0).
DEFAULT_M_MIN = 0.05
#: bump when the baking code changes its results, so stale caches are not reused.
_LUT_VERSION = 2


def _cache_path(kind: str, params: dict) -> Path:
    key = json.dumps({"kind": kind, "version": _LUT_VERSION, **params}, sort_keys=True)
    digest = hashlib.sha256(key.encode()).hexdigest()[:16]
    return Path(cache_root()) / "luts" / f"{kind}-{digest}.npy"


def _load_cached(path: Path, shape: tuple) -> np.ndarray | None:
    try:
        arr = np.load(path, allow_pickle=False)
    except (OSError, ValueError):
        return None
    # a truncated or foreign file is rebaked, never trusted
    if arr.shape != shape or arr.dtype != np.float32 or not np.all(np.isfinite(arr)):
        return None
    return arr


def _save_cached(path: Path, arr: np.ndarray) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        with open(tmp, "wb") as fh:
            np.save(fh, arr, allow_pickle=False)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError:
        pass  # a read-only cache only costs a rebake next time


# --------------------------------------------------------------------------- diffuse

def _integrate_gaussian_on_ring(theta: np.ndarray, radius_mm: float, variance: float,
                                n_samples: int) -> np.ndarray:
    """``∫ cos⁺(θ+x) g(2r sin(x/2)) dx / ∫ g(...) dx`` for one Gaussian of ``variance``."""
    sigma = np.sqrt(variance)
    # sample only where the Gaussian is non-zero: chord distance up to 5 sigma
    half = np.pi if 5.0 * sigma >= 2.0 * radius_mm else 2.0 * np.arcsin(5.0 * sigma / (2.0 * radius_mm))
    x = np.linspace(-half, half, n_samples)
    chord = 2.0 * radius_mm * np.sin(np.abs(x) / 2.0)
    w = np.exp(-0.5 * chord * chord / variance)
    w /= w.sum()  # normalised by its own ring integral (uniform grid: the dx cancels)
    light = np.maximum(np.cos(theta[:, None] + x[None, :]), 0.0)
    return light @ w


def diffuse_lut_values(ndotl: np.ndarray, curvature_mm: float, n_samples: int = 257,
                       profile=SKIN_PROFILE) -> np.ndarray:
    """Pre-integrated diffuse ``D(N·L, 1/r)`` for one curvature, linear RGB.

    Parameters
    ----------
    ndotl : array_like, shape (n,)
        Cosines between surface normal and light direction, in [-1, 1].
    curvature_mm : float
        Curvature ``1/r`` in 1/mm; 0 means a flat surface (returns ``max(N·L, 0)``).
    n_samples : int
        Samples across each Gaussian.
    profile : sequence of (variance_mm2, w_r, w_g, w_b)
        Sum-of-Gaussians diffusion profile (default d'Eon & Luebke's skin fit).

    Returns
    -------
    numpy.ndarray, shape (n, 3), float64
    """
    ndotl = np.clip(np.asarray(ndotl, dtype=np.float64), -1.0, 1.0)
    if curvature_mm <= 0:
        return np.repeat(np.maximum(ndotl, 0.0)[:, None], 3, axis=1)
    theta = np.arccos(ndotl)
    radius = 1.0 / curvature_mm
    out = np.zeros((ndotl.size, 3))
    for variance, *weights in profile:
        weights = np.asarray(weights)
        if not np.any(weights):
            continue
        out += _integrate_gaussian_on_ring(theta, radius, variance, n_samples)[:, None] * weights[None, :]
    return out


def bake_diffuse_lut(n_ndotl: int = 256, n_curvature: int = 256, r_min_mm: float = DEFAULT_R_MIN_MM,
                     n_samples: int = 257, progress=None) -> np.ndarray:
    """Bake the pre-integrated diffuse table (no cache; see :func:`diffuse_lut`).

    Parameters
    ----------
    n_ndotl, n_curvature : int
        Table width (N·L axis) and height (curvature axis).
    r_min_mm : float
        Ring radius in mm at the top row (curvature ``1 / r_min_mm``).
    n_samples : int
        Integration samples per Gaussian.
    progress : callable(done, total, message), optional

    Returns
    -------
    numpy.ndarray, shape (n_curvature, n_ndotl, 3), float32, linear RGB
    """
    if n_ndotl < 2 or n_curvature < 2 or r_min_mm <= 0:
        raise ValueError("diffuse LUT needs n_ndotl, n_curvature >= 2 and r_min_mm > 0")
    ndotl = np.linspace(-1.0, 1.0, n_ndotl)
    lut = np.empty((n_curvature, n_ndotl, 3), dtype=np.float32)
    for k in range(n_curvature):
        curvature = (k / (n_curvature - 1)) / r_min_mm
        lut[k] = diffuse_lut_values(ndotl, curvature, n_samples)
        if progress is not None and (k % 16 == 15 or k == n_curvature - 1):
            progress(k + 1, n_curvature, "baking pre-integrated skin LUT")
    return lut


def diffuse_lut(n_ndotl: int = 256, n_curvature: int = 256, r_min_mm: float = DEFAULT_R_MIN_MM,
                n_samples: int = 257, progress=None, use_cache: bool = True) -> np.ndarray:
    """The pre-integrated diffuse table, from the cache when it was baked before.

    Same parameters and result as :func:`bake_diffuse_lut`; ``use_cache=False`` always bakes
    and writes nothing.  Axes: ``u = N·L * 0.5 + 0.5`` along columns, ``v = r_min_mm / r``
    (curvature, linear in ``1/r``) along rows.

    Examples
    --------
    >>> lut = diffuse_lut(n_ndotl=64, n_curvature=32)   # doctest: +SKIP
    >>> lut.shape
    (32, 64, 3)
    """
    params = dict(n_ndotl=n_ndotl, n_curvature=n_curvature, r_min_mm=float(r_min_mm), n_samples=n_samples)
    path = _cache_path("diffuse", params)
    if use_cache:
        cached = _load_cached(path, (n_curvature, n_ndotl, 3))
        if cached is not None:
            if progress is not None:
                progress(n_curvature, n_curvature, "pre-integrated skin LUT (cached)")
            return cached
    lut = bake_diffuse_lut(n_ndotl, n_curvature, r_min_mm, n_samples, progress)
    if use_cache:
        _save_cached(path, lut)
    return lut


# --------------------------------------------------------------------------- specular

def beckmann_ph(ndoth, m):
    """Kelemen/Szirmay-Kalos ``P_H(N·H, m) = exp(-tan²α/m²) / (m² cos⁴α)`` (GPU Gems 3 ch. 14).

    ``P_H / π`` is the normalised Beckmann distribution of half vectors.

    Parameters
    ----------
    ndoth : array_like
        ``cos α = N·H``; values <= 0 give 0.
    m : array_like
        Beckmann roughness (RMS slope), > 0.

    Returns
    -------
    numpy.ndarray
    """
    c = np.asarray(ndoth, dtype=np.float64)
    m = np.asarray(m, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        c2 = c * c
        tan2 = (1.0 - c2) / c2
        val = np.exp(-tan2 / (m * m)) / (m * m * c2 * c2)
    return np.where(c > 0, np.nan_to_num(val, nan=0.0, posinf=0.0), 0.0)


def decode_beckmann(encoded):
    """Undo the table encoding: ``P_H = (2 t) ** 10``."""
    return (2.0 * np.asarray(encoded, dtype=np.float64)) ** 10


def bake_beckmann_lut(n_ndoth: int = 256, n_roughness: int = 256, m_min: float = DEFAULT_M_MIN,
                      progress=None) -> np.ndarray:
    """Bake the encoded Beckmann table ``0.5 * P_H(N·H, m) ** 0.1`` (no cache).

    Parameters
    ----------
    n_ndoth, n_roughness : int
        Table width (N·H in [0, 1]) and height (m in [m_min, 1]).
    m_min : float
        Roughness of the first row, > 0.
    progress : callable(done, total, message), optional

    Returns
    -------
    numpy.ndarray, shape (n_roughness, n_ndoth), float32
    """
    if n_ndoth < 2 or n_roughness < 2 or not 0 < m_min < 1:
        raise ValueError("Beckmann LUT needs n_ndoth, n_roughness >= 2 and 0 < m_min < 1")
    ndoth = np.linspace(0.0, 1.0, n_ndoth)
    m = np.linspace(m_min, 1.0, n_roughness)
    lut = (0.5 * beckmann_ph(ndoth[None, :], m[:, None]) ** 0.1).astype(np.float32)
    if progress is not None:
        progress(n_roughness, n_roughness, "baking Beckmann LUT")
    return lut


def beckmann_lut(n_ndoth: int = 256, n_roughness: int = 256, m_min: float = DEFAULT_M_MIN,
                 progress=None, use_cache: bool = True) -> np.ndarray:
    """The encoded Beckmann table, from the cache when it was baked before.

    Same parameters and result as :func:`bake_beckmann_lut`.
    """
    params = dict(n_ndoth=n_ndoth, n_roughness=n_roughness, m_min=float(m_min))
    path = _cache_path("beckmann", params)
    if use_cache:
        cached = _load_cached(path, (n_roughness, n_ndoth))
        if cached is not None:
            if progress is not None:
                progress(n_roughness, n_roughness, "Beckmann LUT (cached)")
            return cached
    lut = bake_beckmann_lut(n_ndoth, n_roughness, m_min, progress)
    if use_cache:
        _save_cached(path, lut)
    return lut
