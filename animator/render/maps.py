"""Surface maps a custom head brings: albedo, tangent-space normal and roughness PNGs, checked on load.

:func:`load_surface_map` reads one file and checks it the way every file of the workbench is
checked; :func:`load_surface_maps` reads a set. A problem raises
:class:`aam.errors.TextureMapError` naming the file and what is wrong:

* not a file, unreadable or truncated, or not a PNG;
* smaller than :data:`MIN_SIZE` or larger than :data:`MAX_SIZE` on a side, or not square
  (the UV square is mapped; a non-square image is almost always the wrong file);
* the wrong kind of image: albedo must be RGB or RGBA (8-bit; alpha is dropped), a normal map
  RGB 8-bit with a tangent-space look (blue, the normal's z, mostly above 0.5), a roughness map
  single-channel (8- or 16-bit grey);
* maps of one set with different sizes.

The maps are then given to :meth:`animator.render.renderer.HeadRenderer.set_surface_maps`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from aam.errors import TextureMapError, file_error

MIN_SIZE = 4
MAX_SIZE = 8192
KINDS = ("albedo", "normal", "roughness")


@dataclass
class SurfaceMaps:
    """Loaded maps (any may be None), rows top to bottom as in the files.

    Attributes
    ----------
    albedo : (H, W, 3) uint8 sRGB
    normal : (H, W, 3) uint8, tangent-space normal * 127.5 + 127.5
    roughness : (H, W) float32, Beckmann roughness in [0, 1]
    """

    albedo: np.ndarray = None
    normal: np.ndarray = None
    roughness: np.ndarray = None


def load_surface_map(path, kind):
    """Read and check one map (see the module docstring).

    Parameters
    ----------
    path : str or os.PathLike
    kind : {"albedo", "normal", "roughness"}

    Returns
    -------
    numpy.ndarray
        As the matching :class:`SurfaceMaps` field.

    Raises
    ------
    aam.errors.TextureMapError
    ValueError
        For an unknown ``kind`` (a programming error, not the file's).
    """
    from PIL import Image, UnidentifiedImageError

    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise file_error(TextureMapError, path, f"{kind} map: no such file")
    try:
        with Image.open(path) as im:
            fmt, mode, size = im.format, im.mode, im.size
            if fmt != "PNG":
                raise file_error(TextureMapError, path, f"{kind} map must be a PNG, this is {fmt or 'not an image'}")
            if not (MIN_SIZE <= size[0] <= MAX_SIZE and MIN_SIZE <= size[1] <= MAX_SIZE):
                raise file_error(TextureMapError, path, f"{kind} map is {size[0]}x{size[1]}; each side must be "
                                 f"{MIN_SIZE}-{MAX_SIZE} pixels")
            if size[0] != size[1]:
                raise file_error(TextureMapError, path, f"{kind} map is {size[0]}x{size[1]}; it must be square "
                                 "(it covers the UV square)")
            im.load()
            arr = np.asarray(im)
    except (UnidentifiedImageError, OSError, SyntaxError) as e:
        raise file_error(TextureMapError, path, f"{kind} map is unreadable or truncated ({e})") from None
    if kind == "albedo":
        if mode not in ("RGB", "RGBA"):
            raise file_error(TextureMapError, path, f"albedo map must be RGB or RGBA (8-bit), this is mode {mode}")
        return np.ascontiguousarray(arr[..., :3], dtype=np.uint8)
    if kind == "normal":
        if mode != "RGB":
            raise file_error(TextureMapError, path, f"normal map must be RGB (8-bit), this is mode {mode}")
        if np.mean(arr[..., 2] > 127) < 0.9:
            raise file_error(TextureMapError, path, "normal map does not look tangent-space (its blue channel, "
                             "the normal's z, should be above 0.5 almost everywhere)")
        return np.ascontiguousarray(arr, dtype=np.uint8)
    # roughness
    if mode == "L":
        return (arr.astype(np.float32) / 255.0)
    if mode in ("I;16", "I;16B", "I;16L", "I"):
        a = arr.astype(np.float32)
        if a.max() > 65535 or a.min() < 0:
            raise file_error(TextureMapError, path, "roughness map values outside 16 bits")
        return a / 65535.0
    raise file_error(TextureMapError, path, f"roughness map must be single-channel grey (8- or 16-bit), this is mode {mode}")


def load_surface_maps(albedo=None, normal=None, roughness=None):
    """Load any of the three maps (paths or None) into a :class:`SurfaceMaps`; all must share one size.

    Raises
    ------
    aam.errors.TextureMapError
    """
    out = SurfaceMaps()
    first = None
    for kind, path in (("albedo", albedo), ("normal", normal), ("roughness", roughness)):
        if path is None:
            continue
        arr = load_surface_map(path, kind)
        if first is None:
            first = (path, arr.shape[:2])
        elif arr.shape[:2] != first[1]:
            raise file_error(TextureMapError, path, f"{kind} map is {arr.shape[1]}x{arr.shape[0]}, but "
                             f"{first[0]} is {first[1][1]}x{first[1][0]}; the maps of one head must share a size")
        setattr(out, kind, arr)
    return out


#: the file names :func:`load_head_maps` looks for in a head's folder
MAP_FILES = {"albedo": "albedo.png", "normal": "normal.png", "roughness": "roughness.png"}


def load_head_maps(folder):
    """A custom head's maps from one folder: ``albedo.png``, ``normal.png``, ``roughness.png``.

    Any of the three may be missing, not all of them; each present file is checked as
    :func:`load_surface_maps` checks it.

    Parameters
    ----------
    folder : str or os.PathLike

    Returns
    -------
    SurfaceMaps

    Raises
    ------
    aam.errors.TextureMapError
        When ``folder`` is not a folder, holds none of the three files, or a file is bad (the
        message names the file).
    """
    folder = os.fspath(folder)
    if not os.path.isdir(folder):
        raise file_error(TextureMapError, folder, "head maps: not a folder")
    paths = {k: os.path.join(folder, name) for k, name in MAP_FILES.items()}
    present = {k: p for k, p in paths.items() if os.path.exists(p)}
    if not present:
        raise file_error(TextureMapError, folder, "head maps: none of " + ", ".join(MAP_FILES.values())
                         + " is in this folder")
    return load_surface_maps(**present)
