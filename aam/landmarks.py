"""Landmark files: iBUG ``.pts``, AAM-API ``.asf`` and COCO keypoints JSON.

Inside the workbench a shape is an ``(N, 2)`` float64 array of 0-based (x, y) pixels and
visibility follows COCO (0 not labelled, 1 labelled but occluded, 2 visible). The conversions
happen here and nowhere else:

* ``.pts`` stores 1-based pixels (the centre of the top-left pixel is (1, 1));
* ``.asf`` stores coordinates relative to the image width and height;
* COCO stores 0-based pixels as flat ``[x, y, v, ...]`` lists.

Numbers are written with ``repr`` (shortest round-trip float), so write-then-read is exact.
Every reader raises :class:`~aam.errors.LandmarkFileError` naming the file and the problem.
"""

import json
import math
import os
from dataclasses import dataclass, field
from decimal import Context, Decimal, InvalidOperation

import numpy as np

from .atomic import atomic_write_json, atomic_write_text
from .errors import LandmarkFileError, file_error
from .safe_read import read_limited_text

#: Landmark files larger than this are refused before reading (a 100k-point file is ~3 MB).
MAX_LANDMARK_BYTES = 64_000_000
MAX_POINTS = 100_000
#: COCO coordinates and boxes beyond this are refused (their area would overflow when written back).
MAX_COCO_COORD = 1e7

VISIBILITY_NOT_LABELLED, VISIBILITY_OCCLUDED, VISIBILITY_VISIBLE = 0, 1, 2

# The 1-based shift of .pts done in binary floating point is not exact (0.1 + 1 - 1 != 0.1), so a
# save/reload would move points and mark an untouched image as edited. Decimal arithmetic with
# enough digits for any double (shortest repr has <= 17 significant digits, exponents -324..308)
# makes write-then-read the identity.
_EXACT = Context(prec=800)


def _read_text(path, what):
    return read_limited_text(path, MAX_LANDMARK_BYTES, LandmarkFileError, f"{what} file")


def _float(tok, path, where):
    try:
        v = float(tok)
    except ValueError:
        raise file_error(LandmarkFileError, path, f"{where}: {tok[:40]!r} is not a number") from None
    if not math.isfinite(v):
        raise file_error(LandmarkFileError, path, f"{where}: coordinate {tok!r} is not finite")
    return v


def _check_count(shape, n_expected, path):
    if n_expected is not None and len(shape) != n_expected:
        raise file_error(LandmarkFileError, path,
                         f"has {len(shape)} points, the template expects {n_expected}")


# --------------------------------------------------------------------------------------- .pts
def read_pts(path, n_points=None):
    """Read an iBUG ``.pts`` file (with or without its header) as 0-based (x, y).

    Parameters
    ----------
    path : str or os.PathLike
        The ``.pts`` file.
    n_points : int, optional
        Expected point count (e.g. ``template.n_points``); a mismatch raises.

    Returns
    -------
    numpy.ndarray
        ``(N, 2)`` float64, 0-based pixel coordinates.

    Examples
    --------
    >>> shape = read_pts("image_0001.pts")   # doctest: +SKIP
    >>> shape.shape
    (68, 2)
    """
    text = _read_text(path, ".pts")
    lines = [ln.strip() for ln in text.splitlines()]
    declared = None
    if "{" in text:
        try:
            start = next(i for i, ln in enumerate(lines) if ln.startswith("{"))
        except StopIteration:
            raise file_error(LandmarkFileError, path, "'{' must stand on a line of its own") from None
        for ln in lines[:start]:
            key, _, val = ln.partition(":")
            if key.strip().lower() == "n_points":
                try:
                    declared = int(val)
                except ValueError:
                    raise file_error(LandmarkFileError, path, f"bad n_points value {val.strip()!r}") from None
                if not 0 < declared <= MAX_POINTS:
                    raise file_error(LandmarkFileError, path, f"n_points {declared} is out of range")
        try:
            end = next(i for i in range(start + 1, len(lines)) if lines[i].startswith("}"))
        except StopIteration:
            raise file_error(LandmarkFileError, path, "no closing '}' (file truncated?)") from None
        body = [(i + 1, lines[i]) for i in range(start + 1, end)]
    else:
        body = [(i + 1, ln) for i, ln in enumerate(lines)]
    pts = []
    for lineno, ln in body:
        if not ln or ln.startswith("#"):
            continue
        toks = ln.split()
        if len(toks) != 2:
            raise file_error(LandmarkFileError, path, f"line {lineno}: expected 'x y', got {ln[:60]!r}")
        pts.append((_from_one_based(toks[0], path, f"line {lineno}"), _from_one_based(toks[1], path, f"line {lineno}")))
        if len(pts) > MAX_POINTS:
            raise file_error(LandmarkFileError, path, f"more than {MAX_POINTS} points")
    if not pts:
        raise file_error(LandmarkFileError, path, "no points")
    if declared is not None and declared != len(pts):
        raise file_error(LandmarkFileError, path, f"header says {declared} points, the file has {len(pts)}")
    shape = np.array(pts, dtype=np.float64)
    _check_count(shape, n_points, path)
    return shape


def _from_one_based(tok, path, where):
    """0-based float of a 1-based ``.pts`` token, subtracting 1 exactly."""
    v = _float(tok, path, where)
    try:
        return float(_EXACT.subtract(Decimal(tok), 1))
    except (InvalidOperation, ValueError):  # a spelling float() accepts but Decimal does not
        return v - 1.0


def _to_one_based(v):
    """Text of ``v + 1`` computed exactly, for a finite float ``v``."""
    return str(_EXACT.add(Decimal(repr(v)), 1))


def format_pts(shape):
    """The text of an iBUG ``.pts`` file for a 0-based shape (written 1-based)."""
    s = np.asarray(shape, dtype=np.float64)
    if s.ndim != 2 or s.shape[1] != 2 or not np.all(np.isfinite(s)):
        raise LandmarkFileError(f"cannot write .pts: need finite (N, 2) coordinates, got {s.shape}")
    rows = "\n".join(f"{_to_one_based(x)} {_to_one_based(y)}" for x, y in s.tolist())
    return f"version: 1\nn_points: {len(s)}\n{{\n{rows}\n}}\n"


def write_pts(path, shape):
    """Write a 0-based ``(N, 2)`` shape as an iBUG ``.pts`` file (1-based), atomically."""
    atomic_write_text(path, format_pts(shape))


# --------------------------------------------------------------------------------------- .asf
@dataclass
class AsfShape:
    """Contents of an ``.asf`` file.

    Attributes
    ----------
    relative : ndarray
        ``(N, 2)`` coordinates relative to image width and height, as stored.
    path_ids, types, connects_from, connects_to : ndarray
        ``(N,)`` int columns of the file (type 0 = closed path, 4 = open path).
    host_image : str or None
        The image file named at the end, if any.
    """

    relative: np.ndarray
    path_ids: np.ndarray
    types: np.ndarray
    connects_from: np.ndarray
    connects_to: np.ndarray
    host_image: str = None

    def to_pixels(self, width, height):
        """0-based pixel coordinates for an image of ``width`` x ``height``."""
        return self.relative * np.array([width, height], dtype=np.float64)


def read_asf(path, n_points=None):
    """Read an AAM-API ``.asf`` shape file.

    Returns
    -------
    AsfShape
        Use ``.to_pixels(w, h)`` for pixel coordinates.
    """
    text = _read_text(path, ".asf")
    rows = [(i + 1, ln.split()) for i, ln in enumerate(text.splitlines())
            if ln.strip() and not ln.lstrip().startswith("#")]
    if not rows:
        raise file_error(LandmarkFileError, path, "empty .asf file")
    lineno, first = rows[0]
    try:
        n = int(first[0])
    except ValueError:
        raise file_error(LandmarkFileError, path, f"line {lineno}: expected the point count, got {' '.join(first)[:40]!r}") from None
    if len(first) != 1 or not 0 < n <= MAX_POINTS:
        raise file_error(LandmarkFileError, path, f"line {lineno}: bad point count")
    if len(rows) < 1 + n:
        raise file_error(LandmarkFileError, path, f"declares {n} points but has only {len(rows) - 1} data lines (truncated?)")
    cols = np.zeros((n, 7))
    for k, (lineno, toks) in enumerate(rows[1:1 + n]):
        if len(toks) < 7:
            raise file_error(LandmarkFileError, path, f"line {lineno}: expected at least 7 columns, got {len(toks)}")
        for c in range(7):
            cols[k, c] = _float(toks[c], path, f"line {lineno}")
    ints = cols[:, [0, 1, 4, 5, 6]]
    if np.any(ints != np.round(ints)) or np.any(np.abs(ints) > 2**31):  # 1e300 would wrap in int64
        raise file_error(LandmarkFileError, path, "path, type, point and connection columns must be integers")
    ints = ints.astype(np.int64)
    if np.any(ints[:, 2] != np.arange(n)):
        raise file_error(LandmarkFileError, path, "point numbers must run 0, 1, 2, ... in order")
    if np.any((ints[:, 3:5] < 0) | (ints[:, 3:5] >= n)):
        raise file_error(LandmarkFileError, path, "a point connects to a point that does not exist")
    rel = cols[:, 2:4].copy()
    if np.any(np.abs(rel) > 100):
        raise file_error(LandmarkFileError, path, "relative coordinates must be fractions of the image size")
    extra = rows[1 + n:]
    host = " ".join(extra[0][1]) if extra else None
    if n_points is not None and n != n_points:
        raise file_error(LandmarkFileError, path, f"has {n} points, the template expects {n_points}")
    return AsfShape(rel, ints[:, 0], ints[:, 1], ints[:, 3], ints[:, 4], host)


def format_asf(shape, width, height, template=None, host_image=None, asf=None):
    """The text of an ``.asf`` file for a 0-based pixel shape.

    Path ids and connectivity come from ``asf`` (the file the shape was read from, for an exact
    round trip) or else from ``template``'s paths; with neither, every point is its own open path.
    """
    s = np.asarray(shape, dtype=np.float64)
    n = len(s)
    if s.ndim != 2 or s.shape[1] != 2 or not np.all(np.isfinite(s)):
        raise LandmarkFileError(f"cannot write .asf: need finite (N, 2) coordinates, got {s.shape}")
    if asf is not None:
        pid, typ, cf, ct = asf.path_ids, asf.types, asf.connects_from, asf.connects_to
        rel = asf.relative if np.array_equal(asf.to_pixels(width, height), s) else s / [width, height]
    else:
        rel = s / np.array([width, height], dtype=np.float64)
        if np.any(np.abs(rel) > 100):  # read_asf refuses these; never write a file we cannot read back
            raise LandmarkFileError(f"cannot write .asf: points lie over 100 image sizes outside the {width}x{height} image")
        pid = np.arange(n)
        typ = np.full(n, 4)
        cf, ct = np.arange(n), np.arange(n)
        if template is not None:
            for k, p in enumerate(template.paths):
                pts = list(p.points)
                for j, i in enumerate(pts):
                    pid[i], typ[i] = k, 0 if p.closed else 4
                    if p.closed:
                        cf[i], ct[i] = pts[j - 1], pts[(j + 1) % len(pts)]
                    else:
                        cf[i], ct[i] = pts[max(j - 1, 0)], pts[min(j + 1, len(pts) - 1)]
    lines = ["#", "# AAM Shape File - written by aam-workbench", "#", "", "# number of model points", str(n), "",
             "# model points", "# format: <path#> <type> <x rel.> <y rel.> <point#> <connects from> <connects to> "
             "<user1> <user2> <user3>"]
    rel = np.asarray(rel, dtype=np.float64).tolist()
    for i in range(n):
        lines.append(f"{int(pid[i])} \t{int(typ[i])} \t{rel[i][0]!r} \t{rel[i][1]!r} \t{i} \t{int(cf[i])} \t{int(ct[i])}"
                     "\t0.000000\t0.000000\t0.000000")
    lines += ["", "# host image", host_image or ""]
    return "\n".join(lines) + "\n"


def write_asf(path, shape, width, height, template=None, host_image=None, asf=None):
    """Write a 0-based pixel shape as an ``.asf`` file atomically (see :func:`format_asf`)."""
    atomic_write_text(path, format_asf(shape, width, height, template, host_image, asf))


# -------------------------------------------------------------------------------------- COCO
@dataclass
class CocoAnnotation:
    """One annotated face of a COCO keypoints file."""

    file_name: str
    width: int
    height: int
    shape: np.ndarray
    visibility: np.ndarray
    image_id: int = 0
    bbox: tuple = None
    extra: dict = field(default_factory=dict)


@dataclass
class CocoKeypoints:
    """A COCO keypoints file: the category's keypoint names and skeleton, and the annotations."""

    keypoint_names: list
    skeleton: list
    annotations: list
    category_name: str = "face"


def read_coco(path, n_points=None):
    """Read a COCO keypoints JSON file.

    Coordinates are taken as 0-based pixels; points with visibility 0 come back as NaN.

    Raises
    ------
    LandmarkFileError
        Not JSON, missing keys, a keypoint list of the wrong length, visibility outside 0..2,
        non-finite coordinates, annotations naming unknown images.
    """
    text = _read_text(path, "COCO")
    try:
        d = json.loads(text, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(f"{c} is not allowed")))
    except (json.JSONDecodeError, ValueError, RecursionError) as e:  # RecursionError: "[[[[..." nesting
        raise file_error(LandmarkFileError, path, f"not valid JSON ({e})") from None
    try:
        if not isinstance(d, dict):
            raise TypeError("top level must be an object")
        cats = d["categories"]
        if not isinstance(cats, list) or not cats:
            raise TypeError("'categories' must be a non-empty list")
        cat = next((c for c in cats if isinstance(c, dict) and "keypoints" in c), None)
        if cat is None:
            raise TypeError("no category has 'keypoints'")
        names = [str(s) for s in cat["keypoints"]]
        n = len(names)
        if not 0 < n <= MAX_POINTS:
            raise TypeError(f"bad keypoint count {n}")
        skeleton = []
        for link in cat.get("skeleton", []):
            a, b = link
            # 1-based keypoint numbers; a link to a point that does not exist would crash drawing later.
            if not all(isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= n for v in (a, b)):
                raise TypeError(f"skeleton link {link!r} does not join two of the {n} keypoints (1-based)")
            skeleton.append([a, b])
        images = {}
        for im in d["images"]:
            w, h = int(im["width"]), int(im["height"])
            if not (0 < w <= 1_000_000 and 0 < h <= 1_000_000):
                raise TypeError(f"image {im.get('file_name')!r} has impossible size {w}x{h}")
            images[int(im["id"])] = (str(im["file_name"]), w, h)
        anns = []
        for k, a in enumerate(d["annotations"]):
            kp = a["keypoints"]
            if not isinstance(kp, list) or len(kp) != 3 * n:
                raise TypeError(f"annotation {k}: expected {3 * n} keypoint numbers, got "
                                f"{len(kp) if isinstance(kp, list) else type(kp).__name__}")
            arr = np.array(kp, dtype=np.float64).reshape(n, 3)
            if not np.all(np.isfinite(arr)):
                raise TypeError(f"annotation {k}: keypoints are not finite")
            if np.any(np.abs(arr[:, :2]) > MAX_COCO_COORD):  # images are at most 1e6 pixels wide
                raise TypeError(f"annotation {k}: keypoints lie absurdly far outside the image")
            vis = arr[:, 2]
            if np.any((vis != 0) & (vis != 1) & (vis != 2)):
                raise TypeError(f"annotation {k}: visibility must be 0, 1 or 2")
            shape = arr[:, :2].copy()
            shape[vis == 0] = np.nan
            iid = int(a["image_id"])
            if iid not in images:
                raise TypeError(f"annotation {k}: image_id {iid} is not in 'images'")
            fn, w, h = images[iid]
            bbox = tuple(float(v) for v in a["bbox"]) if "bbox" in a else None
            if bbox is not None and (len(bbox) != 4 or not all(math.isfinite(v) and abs(v) <= MAX_COCO_COORD for v in bbox)):
                raise TypeError(f"annotation {k}: 'bbox' must be 4 finite numbers [x, y, w, h]")
            if n_points is not None and n != n_points:
                raise TypeError(f"has {n} keypoints, the template expects {n_points}")
            anns.append(CocoAnnotation(fn, w, h, shape, vis.astype(np.uint8), iid, bbox))
        return CocoKeypoints(names, skeleton, anns, str(cat.get("name", "face")))
    except LandmarkFileError:
        raise
    except (KeyError, TypeError, ValueError, AttributeError, OverflowError, IndexError) as e:
        # OverflowError: 1e999 (JSON's inf) as a size or id, or a 400-digit integer as a coordinate.
        what = f"missing key {e}" if isinstance(e, KeyError) else str(e)
        raise file_error(LandmarkFileError, path, f"malformed COCO keypoints ({what})") from None


def coco_dict(coco):
    """The JSON object of a :class:`CocoKeypoints` (skeleton 1-based, as COCO has it)."""
    n = len(coco.keypoint_names)
    images, anns = [], []
    ids = {}
    for a in coco.annotations:
        key = a.file_name
        if key not in ids:
            ids[key] = a.image_id if a.image_id not in ids.values() else len(ids) + 1
            images.append({"id": int(ids[key]), "file_name": a.file_name, "width": int(a.width), "height": int(a.height)})
        s = np.asarray(a.shape, dtype=np.float64)
        v = np.asarray(a.visibility, dtype=np.int64)
        if s.shape != (n, 2) or v.shape != (n,):
            raise LandmarkFileError(f"cannot write COCO: {a.file_name} has {len(s)} points, expected {n}")
        kp = []
        for (x, y), vi in zip(s.tolist(), v.tolist()):
            if vi == 0 or not (math.isfinite(x) and math.isfinite(y)):
                kp += [0.0, 0.0, 0]
            else:
                kp += [x, y, int(vi)]
        lab = s[v > 0]
        lab = lab[np.all(np.isfinite(lab), axis=1)]
        if a.bbox is not None:
            bbox = list(a.bbox)
        elif len(lab):
            x0, y0 = lab.min(0)
            x1, y1 = lab.max(0)
            bbox = [float(x0), float(y0), float(x1 - x0), float(y1 - y0)]
        else:
            bbox = [0.0, 0.0, 0.0, 0.0]
        anns.append({"id": len(anns) + 1, "image_id": int(ids[key]), "category_id": 1, "keypoints": kp,
                     "num_keypoints": int(np.sum(v > 0)), "bbox": bbox, "area": float(bbox[2] * bbox[3]),
                     "iscrowd": 0})
    return {"info": {"description": "written by aam-workbench"}, "images": images, "annotations": anns,
            "categories": [{"id": 1, "name": coco.category_name, "supercategory": "person",
                            "keypoints": list(coco.keypoint_names),
                            "skeleton": [[int(a), int(b)] for a, b in coco.skeleton]}]}


def write_coco(path, coco):
    """Write a :class:`CocoKeypoints` as JSON, atomically."""
    atomic_write_json(path, coco_dict(coco), indent=None)


def coco_skeleton(template):
    """COCO's 1-based skeleton list from a template's drawing edges."""
    return [[int(a) + 1, int(b) + 1] for a, b in template.edges]


# ----------------------------------------------------------------------------------- any file
def read_landmarks(path, n_points=None, image_size=None):
    """Read a ``.pts`` or ``.asf`` file as a 0-based pixel shape.

    ``.asf`` needs ``image_size=(width, height)`` to turn relative coordinates into pixels.
    """
    p = os.fspath(path).lower()
    if p.endswith(".pts"):
        return read_pts(path, n_points)
    if p.endswith(".asf"):
        if image_size is None:
            raise LandmarkFileError(f"{path}: .asf coordinates are relative; the image size is needed")
        return read_asf(path, n_points).to_pixels(*image_size)
    raise LandmarkFileError(f"{path}: unknown landmark format (expected .pts or .asf)")
