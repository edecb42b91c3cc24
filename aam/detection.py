"""Rotation-invariant face detection over orientation bins, searched by priority (paper §3.3).

OpenCV's frontal Haar cascades only find faces within about ±15° of upright. To find a face at any
roll, the image (or a region of interest) is rotated into a set of *orientation bins* and the
upright cascade runs in each. Bins are searched by *priority*: the start bin first (upright, or the
previous frame's bin in a video), then its neighbours outward. In a stream, :class:`FaceTracker`
searches a rotated region of interest around the previous face first, stops at the first bin that
finds a face, and falls back to the full search when the face is lost.

Conventions
-----------
* Coordinates are 0-based (x, y) pixels of the **original** image, y down; pixel centres are at
  integer coordinates. A cascade box ``(x, y, w, h)`` in a warped image has its centre at
  ``(x + (w - 1) / 2, y + (h - 1) / 2)``, which is mapped back through the exact inverse of the
  warp (downscale and rotation composed into one affine matrix).
* ``roll_deg`` is the face's in-plane rotation, **positive = counter-clockwise as seen on the
  screen** (the subject's left eye, on the image's right, moves up). It is measured along the eye
  line: ``roll = degrees(atan2(-(yl - yr), xl - xr))`` with ``r`` the eye on the image's left.
  A bin angle is the roll it assumes; to search it the image is rotated clockwise by that angle.
* Bins are multiples of ``bin_step_deg`` inside the detection range. The full circle (a range
  within one bin of 360°) uses ``round(360 / bin_step_deg)`` equal bins in ``(-180, 180]``.

Errors
------
Unusable images (``None``, empty arrays, wrong dtype or number of dimensions, NaN, or more than
:data:`MAX_PIXELS` pixels) raise :class:`aam.errors.ImageLoadError`. An image that is valid but
smaller than ``min_size`` pixels, so too small to contain a face, gives an empty result.
"""

import math
import os
from dataclasses import dataclass

import numpy as np

from .errors import ImageLoadError, ModelError
from .imageio import MAX_PIXELS as _IMAGE_MAX_PIXELS

try:  # cv2 is a hard dependency of aam/, but keep the import error readable
    import cv2
except ImportError as e:  # pragma: no cover
    raise ImportError("aam.detection needs OpenCV (opencv-python-headless)") from e

#: Largest image accepted (pixels), the same guard as :func:`aam.imageio.load_image`.
MAX_PIXELS = _IMAGE_MAX_PIXELS  # the same limit as image files

#: Cascades shipped with OpenCV that make sense as face detectors here.
CASCADES = ("haarcascade_frontalface_alt2.xml", "haarcascade_frontalface_alt.xml",
            "haarcascade_frontalface_default.xml")


# ----------------------------------------------------------------------------------------- results


@dataclass
class Detection:
    """One detected face.

    Attributes
    ----------
    center : tuple of float
        Box centre ``(x, y)`` in original-image pixels (0-based).
    size : float
        Side of the square face box in original-image pixels (the cascade's box, rotated).
    roll_deg : float
        Refined roll of the face, degrees, positive counter-clockwise as seen (see module doc).
    neighbours : int
        Number of raw cascade windows merged into the box (OpenCV's ``numDetections``); a
        confidence measure, larger is surer.
    score : float
        Confidence used to rank faces: with refinement (the default), the largest neighbour
        count among the de-rolled refinement crops (``minNeighbors=1``; real faces typically
        20-70); without, the neighbour count summed over the bins that found the face.
    bin_deg : float
        The orientation bin (roll hypothesis) whose search found the face.
    source : str
        ``"full"`` (full-frame bin search), ``"roi"`` (tracker's region of interest) or
        ``"shape"`` (derived from a fitted shape, see :func:`aam.placement.shape_to_detection`).
    """

    center: tuple
    size: float
    roll_deg: float
    neighbours: int = 0
    score: float = 0.0
    bin_deg: float = 0.0
    source: str = "full"

    def corners(self):
        """``(4, 2)`` corners of the rotated face box: top-left, top-right, bottom-right,
        bottom-left in the face's own (de-rolled) frame."""
        h = self.size / 2.0
        local = np.array([[-h, -h], [h, -h], [h, h], [-h, h]])
        return local @ rotation_matrix(self.roll_deg).T + np.asarray(self.center, dtype=np.float64)

    @property
    def box(self):
        """Axis-aligned bounding rectangle ``(x, y, w, h)`` (floats) of the rotated box."""
        c = self.corners()
        lo, hi = c.min(axis=0), c.max(axis=0)
        return (float(lo[0]), float(lo[1]), float(hi[0] - lo[0]), float(hi[1] - lo[1]))

    def to_dict(self):
        """JSON-ready dict."""
        return {"center": [float(self.center[0]), float(self.center[1])], "size": float(self.size),
                "roll_deg": float(self.roll_deg), "neighbours": int(self.neighbours),
                "score": float(self.score), "bin_deg": float(self.bin_deg), "source": self.source}


def rotation_matrix(roll_deg):
    """2x2 matrix turning face-frame vectors into image vectors for a face rolled ``roll_deg``.

    Positive roll is counter-clockwise as seen with y down, so the face's +x axis maps to
    ``(cos a, -sin a)``.
    """
    a = math.radians(roll_deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, s], [-s, c]])


def wrap_deg(a):
    """Wrap angles to ``(-180, 180]``."""
    a = np.asarray(a, dtype=np.float64)
    w = -((-a + 180.0) % 360.0 - 180.0)
    return float(w) if w.ndim == 0 else w


def roll_from_points(right_eye, left_eye):
    """Roll (degrees, CCW positive as seen) of the line from the image-left eye to the image-right one."""
    d = np.asarray(left_eye, dtype=np.float64) - np.asarray(right_eye, dtype=np.float64)
    return math.degrees(math.atan2(-d[1], d[0]))


# ---------------------------------------------------------------------------------- input handling


def as_gray_uint8(image, max_pixels=MAX_PIXELS):
    """Validate an image and return it as a contiguous gray uint8 array.

    Accepts gray ``(H, W)``, ``(H, W, 1)``, RGB ``(H, W, 3)`` or RGBA ``(H, W, 4)`` arrays of
    uint8, or float32/float64 in ``[0, 1]`` (what :func:`aam.imageio.to_gray` returns).

    Raises
    ------
    ImageLoadError
        ``None``, not an array, empty, wrong number of dimensions or channels, unsupported
        dtype, non-finite values, or more than ``max_pixels`` pixels.
    """
    if image is None:
        raise ImageLoadError("no image given (None)")
    if not isinstance(image, np.ndarray):
        try:
            image = np.asarray(image)
        except Exception as e:  # ragged lists etc.
            raise ImageLoadError(f"cannot interpret {type(image).__name__} as an image array: {e}") from e
    if image.ndim not in (2, 3):
        raise ImageLoadError(f"an image must be (H, W) gray or (H, W, 3) RGB; got an array of shape {image.shape}")
    if image.ndim == 3 and image.shape[2] not in (1, 3, 4):
        raise ImageLoadError(f"an image must have 1, 3 or 4 channels; got shape {image.shape}")
    if image.shape[0] == 0 or image.shape[1] == 0:
        raise ImageLoadError(f"empty image (shape {image.shape})")
    if image.shape[0] * image.shape[1] > max_pixels:
        raise ImageLoadError(f"image of {image.shape[1]}x{image.shape[0]} pixels is larger than the "
                             f"{max_pixels:,}-pixel limit; downscale it first")
    if image.dtype == np.uint8:
        pass
    elif image.dtype in (np.float32, np.float64):
        if not np.all(np.isfinite(image)):
            raise ImageLoadError("image has NaN or infinite values")
        if image.size and (image.min() < -1e-6 or image.max() > 1.0 + 1e-6):
            raise ImageLoadError("a float image must have values in [0, 1] (pass uint8 for 0-255)")
        image = np.clip(image * 255.0 + 0.5, 0, 255).astype(np.uint8)
    else:
        raise ImageLoadError(f"unsupported image dtype {image.dtype}: pass uint8 (0-255) or float in [0, 1]")
    if image.ndim == 3:
        if image.shape[2] == 1:
            image = image[:, :, 0]
        elif image.shape[2] == 3:
            image = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
        else:
            image = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGBA2GRAY)
    return np.ascontiguousarray(image)


def _load_cascade(name):
    path = name if os.path.isabs(name) or os.path.exists(name) else os.path.join(cv2.data.haarcascades, name)
    cc = cv2.CascadeClassifier(path)
    if cc.empty():
        raise ModelError(f"{path}: not a readable OpenCV cascade")
    return cc


def _affine(scale, angle_deg, src_size):
    """Affine map original -> working pixels: downscale by ``scale`` then rotate clockwise by
    ``angle_deg`` (undoing a face roll of ``angle_deg``) on a canvas grown to hold the whole image.

    Returns ``(M (2x3), (width, height))``.
    """
    w0, h0 = src_size
    # Scaling with pixel-centre convention: x' = s (x + 0.5) - 0.5.
    S = np.array([[scale, 0, 0.5 * scale - 0.5], [0, scale, 0.5 * scale - 0.5], [0, 0, 1.0]])
    ws, hs = w0 * scale, h0 * scale
    if angle_deg % 360 == 0:
        return S[:2], (max(1, int(round(ws))), max(1, int(round(hs))))
    # Undo roll a: apply rotation by -a (CCW-positive as seen) = rotation_matrix(-a).
    R = rotation_matrix(-angle_deg)
    a = math.radians(angle_deg)
    c, s = abs(math.cos(a)), abs(math.sin(a))
    wn, hn = int(math.ceil(ws * c + hs * s)), int(math.ceil(ws * s + hs * c))
    cs = np.array([(ws - 1) / 2.0, (hs - 1) / 2.0])
    cn = np.array([(wn - 1) / 2.0, (hn - 1) / 2.0])
    T = np.eye(3)
    T[:2, :2] = R
    T[:2, 2] = cn - R @ cs
    return (T @ S)[:2], (wn, hn)


def _invert(M):
    A = np.vstack([M, [0, 0, 1.0]])
    return np.linalg.inv(A)[:2]


def _roi_affine(center, side, angle_deg, out_px):
    """Affine map original -> a square crop ``out_px`` wide, centred on ``center``, covering
    ``side`` original pixels, de-rolled by ``angle_deg``."""
    k = out_px / float(side)
    R = rotation_matrix(-angle_deg) * k
    c_out = np.array([(out_px - 1) / 2.0, (out_px - 1) / 2.0])
    t = c_out - R @ np.asarray(center, dtype=np.float64)
    return np.hstack([R, t[:, None]])


# ------------------------------------------------------------------------------------- the detector


@dataclass
class _Raw:
    """A cascade box mapped back to original coordinates (internal)."""

    center: np.ndarray
    size: float
    angle: float
    neighbours: int


class RotationInvariantDetector:
    """Haar-cascade face detector over orientation bins searched by priority.

    Parameters
    ----------
    bin_step_deg : float
        Width of an orientation bin. OpenCV's frontal cascades tolerate about ±12-15° of roll,
        so 15-30° bins cover the circle (default 15, i.e. 24 bins over the full circle).
    max_roll_deg : float or (float, float)
        The detection range: a number ``m`` searches rolls in ``[-m, m]`` (``180`` = all
        orientations); a pair ``(lo, hi)`` searches ``[lo, hi]`` (the paper's "detection ranges").
    cascade : str
        File name in ``cv2.data.haarcascades`` or a path to a cascade XML.
    min_size : float
        Smallest face side searched, in original pixels. Images smaller than that give no face.
    work_side : int
        Full-frame searches run on the image downscaled so its longer side is at most this many
        pixels (never below what ``min_size`` needs); speed is set mostly by this.
    min_neighbours : int
        OpenCV's ``minNeighbors``: raw windows needed for a box; higher = fewer false faces.
    scale_factor : float
        OpenCV's ``scaleFactor`` between pyramid levels.
    refine : bool
        Refine each face's roll (and centre/size) by re-running the cascade on de-rolled crops at
        sub-bin angles and taking the neighbour-weighted mean angle; without it the roll is the
        neighbour-weighted mean over the bins that found the face.
    roi_px : int
        In crops (tracking and refinement) the face is resampled to about this many pixels.
    confirm_neighbours : int
        With ``refine``, a face is kept only if one of its refinement crops (cascade with
        ``minNeighbors=1``) merges at least this many windows; this rejects most false faces.
    strong_neighbours : int
        ``detect(stop_at_first=True)`` stops at the first bin with a face at least this sure;
        weaker faces are kept but the search goes on (typical real faces score 20-70).

    Examples
    --------
    >>> det = RotationInvariantDetector(bin_step_deg=15, max_roll_deg=(-90, 90))  # doctest: +SKIP
    >>> faces = det.detect(image)                                                   # doctest: +SKIP
    >>> faces[0].center, faces[0].size, faces[0].roll_deg                           # doctest: +SKIP
    """

    def __init__(self, bin_step_deg=15.0, max_roll_deg=180.0, cascade=CASCADES[0], min_size=40.0,
                 work_side=400, min_neighbours=3, scale_factor=1.1, refine=True, roi_px=56,
                 confirm_neighbours=8, strong_neighbours=20, max_pixels=MAX_PIXELS):
        bin_step_deg = float(bin_step_deg)
        if not (1.0 <= bin_step_deg <= 180.0):
            raise ModelError(f"bin_step_deg must be in [1, 180], got {bin_step_deg}")
        if np.ndim(max_roll_deg) == 0:
            m = float(max_roll_deg)
            if not (0.0 <= m <= 180.0):
                raise ModelError(f"max_roll_deg must be in [0, 180], got {m}")
            lo, hi = -m, m
        else:
            lo, hi = (float(v) for v in max_roll_deg)
            if not (-180.0 <= lo <= hi <= 180.0):
                raise ModelError(f"detection range must satisfy -180 <= lo <= hi <= 180, got ({lo}, {hi})")
        if min_size < 8:
            raise ModelError(f"min_size must be at least 8 pixels, got {min_size}")
        self.bin_step_deg = bin_step_deg
        self.range_deg = (lo, hi)
        self.cascade_name = os.path.basename(cascade)
        self._cascade = _load_cascade(cascade)
        self.window = self._cascade_window(cascade)
        self.min_size = float(min_size)
        self.work_side = int(work_side)
        self.min_neighbours = int(min_neighbours)
        self.scale_factor = float(scale_factor)
        self.refine = bool(refine)
        self.confirm_neighbours = int(confirm_neighbours)
        self.strong_neighbours = int(strong_neighbours)
        #: ``detect(stop_at_first=True)`` ends once the bins beside a weak face scoring at least
        #: this were searched (a third of the way from confirmed to sure, see :meth:`detect`).
        self.settle_neighbours = self.confirm_neighbours + -(-(self.strong_neighbours - self.confirm_neighbours) // 3)
        self.roi_px = int(roi_px)
        self.max_pixels = int(max_pixels)
        #: Angle offsets (degrees) tried around a new face's roll, see :meth:`_refine`.
        self.refine_offsets = (-18.0, -6.0, 6.0, 18.0)
        #: Cheaper offsets while tracking (the start is already within a few degrees).
        self.track_offsets = (-18.0, 0.0, 18.0)
        self.full_circle = (hi - lo) >= 360.0 - bin_step_deg - 1e-9
        if self.full_circle:
            n = int(round(360.0 / bin_step_deg))
            bins = [wrap_deg(k * 360.0 / n) for k in range(n)]
        else:
            k0, k1 = math.ceil(lo / bin_step_deg - 1e-9), math.floor(hi / bin_step_deg + 1e-9)
            bins = [k * bin_step_deg for k in range(k0, k1 + 1)] or [0.5 * (lo + hi)]
        self.bins = sorted(set(float(b) for b in bins))
        self._pyr_cache = None
        #: Number of cascade runs (full frames, ROIs and refinement crops) since construction.
        self.cascade_runs = 0
        #: Of these, the full-frame bin searches (the costly ones: tens of ms each on a photo).
        self.full_frame_runs = 0

    @staticmethod
    def _cascade_window(cascade):
        # The training window (20x20 for the frontal cascades) bounds the smallest detectable face.
        path = cascade if os.path.exists(cascade) else os.path.join(cv2.data.haarcascades, cascade)
        fs = cv2.FileStorage(path, cv2.FILE_STORAGE_READ)
        try:
            node = fs.getNode("cascade")
            w, h = int(node.getNode("width").real()), int(node.getNode("height").real())
            if w <= 0 or h <= 0:
                raise ValueError
            return (w, h)
        except (cv2.error, ValueError):
            # an old-format cascade file has no window size node: OpenCV's classic 24x24 window
            return (24, 24)
        finally:
            fs.release()

    # -------------------------------------------------------------------------- bins and priority

    def angle_distance(self, a, b):
        """Distance between two roll angles (wrapping around only for the full circle)."""
        d = abs(float(a) - float(b))
        return min(d, 360.0 - d) if self.full_circle else d

    def nearest_bin(self, roll_deg):
        """The bin closest to ``roll_deg``."""
        return min(self.bins, key=lambda b: (self.angle_distance(b, roll_deg), -b))

    def bins_in_priority_order(self, start_bin=None):
        """Bins in search order: ``start_bin`` (default: the one nearest upright) first, then its
        neighbours outward, alternating counter-clockwise (+) and clockwise (-) at equal distance.
        """
        start = self.nearest_bin(0.0 if start_bin is None else start_bin)

        def key(b):
            d = self.angle_distance(b, start)
            # at equal distance the counter-clockwise neighbour (positive side) goes first
            ccw = wrap_deg(b - start) > 0 if self.full_circle else b > start
            return (round(d, 6), 0 if ccw else 1)

        return sorted(self.bins, key=key)

    # ---------------------------------------------------------------------------------- low level

    def _work_scale(self, shape):
        h, w = shape[:2]
        # Faces smaller than window / s are not seen: the effective minimum face size is
        # max(min_size, cascade window / s); raise work_side to find smaller faces in big images.
        return min(1.0, self.work_side / float(max(h, w)))

    def _run(self, img, min_px, max_px=None):
        """Run the cascade; return ``(boxes (K, 4), neighbours (K,))``."""
        self.cascade_runs += 1
        min_px = max(int(math.ceil(min_px)), self.window[0])
        if img.shape[0] < min_px or img.shape[1] < min_px:
            return np.zeros((0, 4), int), np.zeros(0, int)
        kw = dict(scaleFactor=self.scale_factor, minNeighbors=self.min_neighbours, minSize=(min_px, min_px))
        if max_px is not None:
            kw["maxSize"] = (int(max_px), int(max_px))
        boxes, nb = self._cascade.detectMultiScale2(img, **kw)
        if len(boxes) == 0:
            return np.zeros((0, 4), int), np.zeros(0, int)
        return np.asarray(boxes).reshape(-1, 4), np.asarray(nb).reshape(-1)

    def _search_full_bin(self, small, scale, angle, orig_size):
        """Cascade on the whole (downscaled) frame rotated into bin ``angle``; raw faces in original
        coordinates."""
        self.full_frame_runs += 1
        M, (wn, hn) = _affine(1.0, angle, (small.shape[1], small.shape[0]))
        img = small if angle % 360 == 0 else cv2.warpAffine(small, M, (wn, hn), flags=cv2.INTER_LINEAR,
                                                              borderMode=cv2.BORDER_REPLICATE)
        boxes, nb = self._run(img, self.min_size * scale)
        if len(boxes) == 0:
            return []
        # working -> original: inverse rotation, then inverse downscale
        Minv = _invert(M)
        out = []
        for (x, y, w, h), n in zip(boxes, nb):
            cw = Minv @ np.array([x + (w - 1) / 2.0, y + (h - 1) / 2.0, 1.0])
            co = (cw + 0.5) / scale - 0.5
            out.append(_Raw(co, w / scale, float(angle), int(n)))
        return out

    def _search_roi(self, gray, center, size, angle, size_range=(0.6, 1.7), min_neighbours=None,
                    roi_scale=2.2):
        """Cascade on a de-rolled square crop around ``center`` (side ``roi_scale * size``)."""
        out_px = int(round(roi_scale * self.roi_px))
        M = _roi_affine(center, roi_scale * size, angle, out_px)
        k = out_px / (roi_scale * size)
        # Sample from a pyramid level so the warp never shrinks by more than 2 (bilinear sampling
        # of a big face straight down to ~56 px would alias). pyrDown's pixel i sits on 2i.
        level = 0
        while k * 2 ** (level + 1) <= 1.0 and level < 6:
            level += 1
        src = self._pyramid(gray, level)
        ML = M.copy()
        ML[:, :2] *= 2 ** level
        img = cv2.warpAffine(src, ML, (out_px, out_px), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        lo = max(self.window[0], size_range[0] * self.roi_px)
        hi = size_range[1] * self.roi_px
        old = self.min_neighbours
        if min_neighbours is not None:
            self.min_neighbours = min_neighbours
        try:
            boxes, nb = self._run(img, lo, hi)
        finally:
            self.min_neighbours = old
        Minv = _invert(M)
        out = []
        for (x, y, w, h), n in zip(boxes, nb):
            co = Minv @ np.array([x + (w - 1) / 2.0, y + (h - 1) / 2.0, 1.0])
            out.append(_Raw(co, w / k, float(angle), int(n)))
        return out

    def _pyramid(self, gray, level):
        """Level ``level`` of a Gaussian pyramid of ``gray``, cached for the last image seen."""
        if level == 0:
            return gray
        cache = self._pyr_cache
        if cache is None or cache[0] is not gray:
            cache = self._pyr_cache = (gray, [gray])
        levels = cache[1]
        while len(levels) <= level:
            levels.append(cv2.pyrDown(levels[-1]))
        return levels[level]

    def _prepare(self, image):
        gray = as_gray_uint8(image, self.max_pixels)
        if min(gray.shape) < self.min_size:
            return gray, None, None
        scale = self._work_scale(gray.shape)
        if scale < 1.0:
            small = cv2.resize(gray, (max(1, int(round(gray.shape[1] * scale))),
                                      max(1, int(round(gray.shape[0] * scale)))), interpolation=cv2.INTER_AREA)
            # the exact per-axis factor after rounding; use the mean (they differ by < 1/width)
            scale = 0.5 * (small.shape[1] / gray.shape[1] + small.shape[0] / gray.shape[0])
        else:
            small = gray
        return gray, small, scale

    # ------------------------------------------------------------------------------- merging faces

    def _merge(self, raws):
        """Group raw boxes of the same face (over bins); one Detection per group."""
        if not raws:
            return []
        order = sorted(range(len(raws)), key=lambda i: -raws[i].neighbours)
        groups = []
        for i in order:
            r = raws[i]
            for g in groups:
                lead = raws[g[0]]
                d = np.linalg.norm(r.center - lead.center)
                if d < 0.5 * max(r.size, lead.size) and max(r.size, lead.size) < 1.8 * min(r.size, lead.size):
                    g.append(i)
                    break
            else:
                groups.append([i])
        dets = []
        for g in groups:
            rs = [raws[i] for i in g]
            wts = np.array([max(r.neighbours, 1) for r in rs], dtype=np.float64)
            c = np.average([r.center for r in rs], axis=0, weights=wts)
            size = float(np.average([r.size for r in rs], weights=wts))
            roll = _circular_mean([r.angle for r in rs], wts)
            lead = rs[0]
            dets.append(Detection(center=(float(c[0]), float(c[1])), size=size, roll_deg=roll,
                                  neighbours=int(lead.neighbours), score=float(wts.sum()), bin_deg=lead.angle))
        dets.sort(key=lambda d: -d.score)
        return dets

    def _profile(self, gray, center, size, angles):
        """Neighbour count of the face near ``center`` in de-rolled crops at each of ``angles``."""
        out = []
        c0 = np.asarray(center, dtype=np.float64)
        for a in angles:
            hits = self._search_roi(gray, center, size, a, size_range=(0.7, 1.45), min_neighbours=1,
                                    roi_scale=1.6)
            near = [r for r in hits if np.linalg.norm(r.center - c0) < 0.35 * size]
            if near:
                out.append(max(near, key=lambda r: r.neighbours))
        return out

    def _refine(self, gray, det, source="full", offsets=None):
        """Sharpen roll, centre and size with cascade runs on de-rolled crops at sub-bin angles.

        The cascade's neighbour count, as a function of the angle a crop is de-rolled by, is a
        bell peaking at the face's roll, half height at about ±15° and zero beyond ±27° (mean over
        40 LFPW faces). The neighbour-weighted mean of a few angles spanning ±18° around the first
        guess estimates the peak: simulated on those profiles it has a median error under 2° for
        starts up to 12° off, and a second pass does not improve it. Returns ``None`` when the best
        crop has fewer than ``confirm_neighbours`` neighbours: a false detection that does not
        survive a closer look (real faces give 10-70 there, false ones mostly under 10).
        """
        offs = self.refine_offsets if offsets is None else offsets
        got = self._profile(gray, det.center, det.size, [det.roll_deg + o for o in offs])
        if not got:
            return None
        w = np.array([r.neighbours for r in got], dtype=np.float64)
        if w.max() < self.confirm_neighbours:
            return None
        est = _circular_mean([r.angle for r in got], w)
        if abs(wrap_deg(est - det.roll_deg)) > 6.0:
            # the first guess was far off (a coarse bin, a fast turn): the window was lopsided,
            # so look again centred on the new estimate
            again = self._profile(gray, det.center, det.size, [est + o for o in self.track_offsets])
            if again:
                got = again
                w = np.array([r.neighbours for r in got], dtype=np.float64)
                est = _circular_mean([r.angle for r in got], w)
        c = np.average([r.center for r in got], axis=0, weights=w)
        size = float(np.average([r.size for r in got], weights=w))
        return Detection(center=(float(c[0]), float(c[1])), size=size, roll_deg=wrap_deg(est),
                         neighbours=det.neighbours, score=float(w.max()), bin_deg=det.bin_deg,
                         source=source)

    # --------------------------------------------------------------------------------- public API

    def detect(self, image, start_bin=None, stop_at_first=False, bins=None):
        """Detect faces at any roll in the detection range, searching bins by priority.

        Parameters
        ----------
        image : ndarray
            RGB/RGBA uint8, gray uint8 or gray float in [0, 1].
        start_bin : float, optional
            Roll to start from (e.g. the previous frame's); default upright.
        stop_at_first : bool
            Stop after the first bin (in priority order) that finds a sure face (score at least
            ``strong_neighbours``): the fast mode. Weaker faces found on the way are returned too.
            Otherwise every bin is searched and faces seen in several bins are merged.
        bins : sequence of float, optional
            Search only these bins (in this order) instead of the priority order.

        Returns
        -------
        list of Detection
            Best first (by score).

        Raises
        ------
        ImageLoadError
            The image is not a usable array (see :func:`as_gray_uint8`).
        """
        self._pyr_cache = None  # the caller may reuse its frame buffer: never trust an old pyramid
        gray, small, scale = self._prepare(image)
        if small is None:
            return []
        order = self.bins_in_priority_order(start_bin) if bins is None else [float(b) for b in bins]
        raws, weak, searched = [], [], set()
        best_weak = None  # (score, bin) of the surest weak face so far
        for b in order:
            found = self._search_full_bin(small, scale, b, gray.shape)
            searched.add(b)
            if stop_at_first and found:
                dets = self._confirm(gray, self._merge(found))
                if dets and (not self.refine or dets[0].score >= self.strong_neighbours):
                    return self._suppress(sorted(dets + weak, key=lambda d: -d.score))
                # nothing here survived a closer look, or only weakly: keep searching the next
                # bins (a false face must not end the search), remember the weak ones
                weak += dets
                if dets and dets[0].score >= self.settle_neighbours and (
                        best_weak is None or dets[0].score > best_weak[0]):
                    best_weak = (dets[0].score, b)
            elif not stop_at_first:
                raws += found
            if stop_at_first and best_weak is not None and self._neighbours_searched(best_weak[1], searched):
                # A face is seen best within one bin of its roll, so once the bins beside a fairly
                # sure weak face (score at least settle_neighbours) are searched without a sure
                # face, the farther bins could only add other faces, which the fast mode never
                # waits for (it stops at the first sure face too). Without this, a weakly seen face
                # (about 1 photo in 8) cost every bin. Barely confirmed faces (often false ones)
                # do not end the search: a real face rolled far away must still be found.
                break
        if stop_at_first:
            return self._suppress(sorted(weak, key=lambda d: -d.score))
        dets = self._confirm(gray, self._merge(raws))
        return self._suppress(dets)

    def _neighbours_searched(self, b, searched):
        """Whether every bin within one bin step of bin ``b`` is in ``searched``."""
        spacing = 360.0 / len(self.bins) if self.full_circle else self.bin_step_deg
        near = [c for c in self.bins if self.angle_distance(c, b) <= 1.5 * spacing]
        return all(c in searched for c in near)

    def _confirm(self, gray, dets):
        if not self.refine:
            return dets
        return sorted((r for r in (self._refine(gray, d) for d in dets) if r is not None), key=lambda d: -d.score)

    def detect_exhaustive(self, image):
        """The baseline: every bin on the full frame, merged (no priorities, no early stop)."""
        return self.detect(image, bins=self.bins)

    def detect_in_roi(self, image, center, size, roll_deg, angles=None, gray=None):
        """Look for one face near ``center`` (side about ``size``) at rolls ``angles`` (default
        ``roll_deg``, then one bin either side), stopping at the first angle that finds it.

        Only a de-rolled crop of ``2.2 * size`` around ``center`` is searched, for faces of 0.6
        to 1.7 times ``size``: the tracker's region of interest.

        Returns the best :class:`Detection` (``source="roi"``) or ``None``.
        """
        self._pyr_cache = None
        if gray is None:
            gray = as_gray_uint8(image, self.max_pixels)
        if angles is None:
            s = self.bin_step_deg
            angles = [roll_deg, roll_deg + s, roll_deg - s]
        for a in angles:
            hits = self._search_roi(gray, center, size, a)
            if hits:
                best = min(hits, key=lambda r: (np.linalg.norm(r.center - np.asarray(center)) / size
                                                - 0.05 * r.neighbours))
                d = Detection(center=(float(best.center[0]), float(best.center[1])), size=best.size,
                              roll_deg=wrap_deg(a), neighbours=best.neighbours, score=float(best.neighbours),
                              bin_deg=self.nearest_bin(wrap_deg(a)), source="roi")
                if self.refine:
                    r = self._refine(gray, d, source="roi", offsets=self.track_offsets)
                    if r is None:
                        continue
                    d = r
                return d
        return None

    def _suppress(self, dets):
        """Drop faces that overlap a better one (refinement can make two groups converge)."""
        keep = []
        for d in dets:
            if all(np.linalg.norm(np.subtract(d.center, k.center)) >= 0.5 * max(d.size, k.size) for k in keep):
                keep.append(d)
        return keep


def _circular_mean(angles_deg, weights):
    a = np.radians(np.asarray(angles_deg, dtype=np.float64))
    w = np.asarray(weights, dtype=np.float64)
    return wrap_deg(math.degrees(math.atan2(np.sum(w * np.sin(a)), np.sum(w * np.cos(a)))))
