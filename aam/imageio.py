"""The one way images enter the workbench: :func:`load_image` returns RGB uint8 or raises.

Pillow does the decoding (it ships with scikit-image) because it reports truncated files and lets
us check the pixel count *before* decoding, which stops decompression bombs.
"""

import os
import warnings

import numpy as np
from PIL import Image, ImageOps, UnidentifiedImageError

from .errors import ImageLoadError, file_error

#: Largest image accepted, in pixels (Pillow's own decompression-bomb limit, about 9,500 x 9,500).
#: Larger ones are refused from the header, before any pixel is decoded.
MAX_PIXELS = Image.MAX_IMAGE_PIXELS

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp", ".pgm", ".ppm")

#: The only decoders Pillow may pick (by content, whatever the suffix). Others stay out: EPS
#: hands the file to Ghostscript (a history of code-execution bugs), and the many rarely used
#: plugins (PSD, FITS, DDS, ...) only widen what a hostile file can reach. (Phone MPO files
#: open through the JPEG decoder.)
DECODERS = ("JPEG", "PNG", "BMP", "DIB", "TIFF", "WEBP", "PPM", "GIF")


def is_image_file(path):
    """True when ``path`` has one of the image suffixes the workbench reads."""
    return os.fspath(path).lower().endswith(IMAGE_SUFFIXES)


def load_image(path, max_pixels=MAX_PIXELS):
    """Read an image file as an RGB uint8 array of shape ``(H, W, 3)``.

    Grayscale, palette, RGBA (composited on black), CMYK and 16-bit images are converted;
    the EXIF orientation is applied.

    Parameters
    ----------
    path : str or os.PathLike
        The image file.
    max_pixels : int
        Refuse images with more pixels than this (decompression-bomb guard).

    Returns
    -------
    numpy.ndarray
        ``(H, W, 3)`` uint8, C-contiguous.

    Raises
    ------
    ImageLoadError
        Missing, unreadable, truncated, empty, too large or unsupported file.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise file_error(ImageLoadError, path, "no such image file")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            with Image.open(path, formats=DECODERS) as im:
                w, h = im.size
                if w < 1 or h < 1:
                    raise file_error(ImageLoadError, path, f"image has no pixels ({w}x{h})")
                if w * h > max_pixels:
                    raise file_error(ImageLoadError, path,
                                     f"image is too large ({w}x{h} = {w * h:,} pixels; limit {max_pixels:,})")
                im.load()
                im = ImageOps.exif_transpose(im)
                return _to_rgb8(im, path)
    except ImageLoadError:
        raise
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as e:
        raise file_error(ImageLoadError, path, f"image is too large to decode safely ({e})") from None
    except UnidentifiedImageError:
        raise file_error(ImageLoadError, path, "not an image, or an unsupported image format") from None
    except OSError as e:
        msg = str(e)
        if "truncated" in msg.lower() or "broken data stream" in msg.lower():
            raise file_error(ImageLoadError, path, "image file is truncated or corrupt") from None
        raise file_error(ImageLoadError, path, f"cannot read image ({msg})") from None
    except (ValueError, SyntaxError, MemoryError) as e:
        raise file_error(ImageLoadError, path, f"cannot decode image ({e})") from None


def _to_rgb8(im, path):
    mode = im.mode
    if mode in ("I;16", "I;16B", "I;16L", "I"):
        a = np.asarray(im, dtype=np.float64)
        top = 65535.0 if a.max(initial=0) > 255 else 255.0
        g = np.clip(a / top * 255.0 + 0.5, 0, 255).astype(np.uint8)
        return np.ascontiguousarray(np.repeat(g[:, :, None], 3, axis=2))
    if mode == "F":
        a = np.nan_to_num(np.asarray(im, dtype=np.float64))
        lo, hi = a.min(initial=0), a.max(initial=1)
        g = ((a - lo) / max(hi - lo, 1e-12) * 255).astype(np.uint8)
        return np.ascontiguousarray(np.repeat(g[:, :, None], 3, axis=2))
    if mode in ("RGBA", "LA", "PA") or (mode == "P" and "transparency" in im.info):
        im = im.convert("RGBA")
        rgba = np.asarray(im, dtype=np.float32)
        rgb = rgba[:, :, :3] * (rgba[:, :, 3:4] / 255.0)
        return np.ascontiguousarray((rgb + 0.5).astype(np.uint8))
    if mode != "RGB":
        im = im.convert("RGB")
    a = np.asarray(im, dtype=np.uint8)
    if a.ndim != 3 or a.shape[2] != 3:
        raise file_error(ImageLoadError, path, f"unsupported image layout {a.shape}")
    return np.ascontiguousarray(a)


def to_gray(image, dtype=np.float64):
    """RGB (or gray) image to gray in [0, 1] for uint8 input (ITU-R 601 luma), as ``dtype``.

    OpenCV does the weighted sum in float32 (about 10x faster than numpy on a video frame).
    """
    import cv2

    a = np.asarray(image)
    scale = 1.0 / 255.0 if a.dtype == np.uint8 else 1.0
    f = a.astype(np.float32) * np.float32(scale)
    if f.ndim == 3:
        f = cv2.cvtColor(np.ascontiguousarray(f[:, :, :3]), cv2.COLOR_RGB2GRAY)
    return f.astype(dtype, copy=False)


def save_image(path, image):
    """Write an RGB uint8 (or gray) array to ``path`` atomically; format from the suffix."""
    import io

    from .atomic import atomic_write_bytes

    buf = io.BytesIO()
    fmt = {".jpg": "JPEG", ".jpeg": "JPEG", ".png": "PNG", ".bmp": "BMP"}.get(
        os.path.splitext(os.fspath(path))[1].lower(), "PNG")
    Image.fromarray(np.ascontiguousarray(image)).save(buf, format=fmt)
    atomic_write_bytes(path, buf.getvalue())
