"""Landmark templates: which points a scheme has, how they are grouped, drawn and mirrored.

A template is a plain description that travels with projects and model files:

* ``point_names`` - one name per point, in file order;
* ``paths`` - ordered runs of points (open or closed); drawing connectivity and the ``.asf``
  path ids come from them;
* ``groups`` - named sets (jaw, brows, eyes, nose, mouth) used for colours and group selection;
* ``mirror`` - left/right pairs, so a shape can be flipped (data augmentation, mirror helpers);
* ``normalising`` - the two points whose distance normalises errors (outer eye corners);
* ``mean_shape`` - a reference shape (outer-eye distance 1, centred on the origin, y down), the
  "initial model" placed on a detected face before any project model exists.

Built in: :data:`IBUG68` and :data:`IMM73`. Custom templates load from JSON (or YAML when PyYAML
is installed) with :func:`load_template`.
"""

import json
import os
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources

import numpy as np

from .errors import TemplateError, file_error
from .safe_read import read_limited_text

MAX_TEMPLATE_BYTES = 1_000_000
MAX_POINTS = 10_000


@dataclass(frozen=True)
class Path:
    """An ordered run of point indices; ``closed`` joins the last point back to the first."""

    points: tuple
    closed: bool = False


@dataclass(frozen=True, eq=False)
class Template:
    """A landmark scheme. See the module docstring for the meaning of each field."""

    name: str
    point_names: tuple
    paths: tuple
    groups: dict
    mirror: tuple
    normalising: tuple
    mean_shape: np.ndarray = field(default=None, repr=False)
    group_colors: dict = field(default_factory=dict)

    def __post_init__(self):
        _validate(self)

    @property
    def n_points(self):
        """Number of points in the scheme."""
        return len(self.point_names)

    @cached_property
    def edges(self):
        """``(E, 2)`` int array of point pairs joined when drawing, from the paths."""
        e = []
        for p in self.paths:
            pts = list(p.points)
            e += list(zip(pts[:-1], pts[1:]))
            if p.closed and len(pts) > 2:
                e.append((pts[-1], pts[0]))
        return np.array(e, dtype=np.int64).reshape(-1, 2)

    @cached_property
    def path_of_point(self):
        """``(N,)`` int array: index of the path each point belongs to (-1 when none)."""
        out = np.full(self.n_points, -1, dtype=np.int64)
        for k, p in enumerate(self.paths):
            out[list(p.points)] = k
        return out

    @cached_property
    def group_of_point(self):
        """List of the group name of each point ('' when none)."""
        out = [""] * self.n_points
        for g, idx in self.groups.items():
            for i in idx:
                out[i] = g
        return out

    @cached_property
    def mirror_permutation(self):
        """``(N,)`` index array ``p`` such that ``flipped_shape = shape[p]`` with x negated."""
        perm = np.arange(self.n_points)
        for a, b in self.mirror:
            perm[a], perm[b] = b, a
        return perm

    def normalising_distance(self, shape):
        """Distance between the two normalising points of ``shape`` (e.g. outer eye corners)."""
        s = np.asarray(shape, dtype=np.float64)
        return float(np.linalg.norm(s[self.normalising[0]] - s[self.normalising[1]]))

    def check_shape(self, shape, source=None):
        """Return ``shape`` as ``(N, 2)`` float64 or raise :class:`TemplateError` naming ``source``."""
        s = np.asarray(shape, dtype=np.float64)
        if s.shape != (self.n_points, 2):
            raise file_error(TemplateError, source,
                             f"expected {self.n_points} points of template {self.name!r}, got array of shape {s.shape}")
        if not np.all(np.isfinite(s)):
            raise file_error(TemplateError, source, "shape has NaN or infinite coordinates")
        return s

    def flip_shape(self, shape, width):
        """Mirror a shape horizontally in an image of the given width, relabelling left/right."""
        s = np.asarray(shape, dtype=np.float64)[self.mirror_permutation].copy()
        s[:, 0] = (width - 1) - s[:, 0]
        return s

    def to_dict(self):
        """JSON-ready description (inverse of :func:`template_from_dict`)."""
        d = {
            "name": self.name,
            "point_names": list(self.point_names),
            "paths": [{"points": list(map(int, p.points)), "closed": bool(p.closed)} for p in self.paths],
            "groups": {k: list(map(int, v)) for k, v in self.groups.items()},
            "mirror": [list(map(int, m)) for m in self.mirror],
            "normalising": list(map(int, self.normalising)),
            "group_colors": dict(self.group_colors),
        }
        if self.mean_shape is not None:
            d["mean_shape"] = np.round(self.mean_shape, 6).tolist()
        return d

    def __eq__(self, other):
        if not isinstance(other, Template):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    def __hash__(self):
        return hash((self.name, self.point_names))


def _validate(t):
    n = len(t.point_names)
    if not isinstance(t.name, str) or not t.name:
        raise TemplateError("template needs a non-empty name")
    if not 3 <= n <= MAX_POINTS:
        raise TemplateError(f"template {t.name!r}: needs 3 to {MAX_POINTS} points, has {n}")

    def ok(i):
        return isinstance(i, (int, np.integer)) and 0 <= i < n

    for p in t.paths:
        if not all(ok(i) for i in p.points):
            raise TemplateError(f"template {t.name!r}: a path names a point outside 0..{n - 1}")
    for g, idx in t.groups.items():
        if not all(ok(i) for i in idx):
            raise TemplateError(f"template {t.name!r}: group {g!r} names a point outside 0..{n - 1}")
    seen = set()
    for m in t.mirror:
        if len(m) != 2 or not all(ok(i) for i in m) or m[0] in seen or m[1] in seen:
            raise TemplateError(f"template {t.name!r}: mirror pairs must be disjoint pairs of points")
        seen.update(m)
    if len(t.normalising) != 2 or not all(ok(i) for i in t.normalising) or t.normalising[0] == t.normalising[1]:
        raise TemplateError(f"template {t.name!r}: 'normalising' must name two different points")
    if t.mean_shape is not None:
        ms = np.asarray(t.mean_shape)
        # The reference shape has outer-eye distance 1; the bound also keeps to_dict's rounding
        # (which multiplies by 1e6) from overflowing to inf and making the template unsavable.
        if ms.shape != (n, 2) or not np.all(np.isfinite(ms)) or np.any(np.abs(ms) > 1e6):
            raise TemplateError(f"template {t.name!r}: mean_shape must be {n} finite (x, y) pairs of moderate size")


def template_from_dict(d, source=None):
    """Build a :class:`Template` from its JSON description, raising :class:`TemplateError` if malformed."""
    try:
        if not isinstance(d, dict):
            raise TypeError("top level must be an object")
        names = d["point_names"]
        if isinstance(names, int) and not isinstance(names, bool):  # shorthand: a count
            if not 3 <= names <= MAX_POINTS:  # checked before building the list (a count of 10**12 would hang)
                raise TemplateError(f"needs 3 to {MAX_POINTS} points, has {names}")
            names = [f"p{i}" for i in range(names)]
        if not isinstance(names, list) or not all(isinstance(s, str) for s in names):
            raise TypeError("'point_names' must be a list of strings")
        paths = tuple(Path(tuple(int(i) for i in p["points"]), bool(p.get("closed", False)))
                      for p in d.get("paths", []))
        groups = {str(k): tuple(int(i) for i in v) for k, v in d.get("groups", {}).items()}
        mirror = tuple(tuple(int(i) for i in m) for m in d.get("mirror", []))
        normalising = tuple(int(i) for i in d["normalising"])
        ms = d.get("mean_shape")
        ms = None if ms is None else np.asarray(ms, dtype=np.float64)
        colors = {str(k): str(v) for k, v in d.get("group_colors", {}).items()}
        return Template(str(d["name"]), tuple(names), paths, groups, mirror, normalising, ms, colors)
    except TemplateError as e:
        raise file_error(TemplateError, source, str(e)) from None
    except (KeyError, TypeError, ValueError, AttributeError, OverflowError) as e:
        # AttributeError: a list or null where an object belongs ("groups": null);
        # OverflowError: 1e999 (JSON's way to spell inf) or a 400-digit integer as an index.
        what = f"missing key {e}" if isinstance(e, KeyError) else str(e)
        raise file_error(TemplateError, source, f"malformed template ({what})") from None


def load_template(path):
    """Read a custom template from a JSON (or YAML) file.

    Parameters
    ----------
    path : str or os.PathLike
        File with the keys of :meth:`Template.to_dict`; ``point_names`` may be a count.

    Raises
    ------
    TemplateError
        Unreadable, too large, or inconsistent (indices out of range, overlapping mirror pairs...).
    """
    path = os.fspath(path)
    text = read_limited_text(path, MAX_TEMPLATE_BYTES, TemplateError, "template")
    if path.lower().endswith((".yaml", ".yml")):
        try:
            import yaml
        except ImportError:
            raise file_error(TemplateError, path, "YAML templates need PyYAML; use JSON instead") from None
        try:
            d = yaml.safe_load(text)
        except (yaml.YAMLError, ValueError, RecursionError) as e:
            raise file_error(TemplateError, path, f"not valid YAML ({e})") from None
    else:
        try:
            d = json.loads(text)
        except (ValueError, RecursionError) as e:
            # ValueError covers JSONDecodeError and integers over Python's digit limit;
            # RecursionError a file of nested brackets ("[[[[...").
            raise file_error(TemplateError, path, f"not valid JSON ({e})") from None
    return template_from_dict(d, source=path)


def save_template(template, path):
    """Write ``template`` as JSON, atomically."""
    from .atomic import atomic_write_json

    atomic_write_json(path, template.to_dict())


def _builtin(filename):
    with resources.files("aam").joinpath("data", filename).open("r", encoding="utf-8") as f:
        return template_from_dict(json.load(f), source=f"built-in {filename}")


#: iBUG / Multi-PIE 68-point scheme (300-W). Point 0 is the jaw's end on the image's left.
IBUG68 = _builtin("ibug68.json")
#: IMM Frontal Face DB 73-point scheme.
IMM73 = _builtin("imm73.json")

BUILTIN_TEMPLATES = {IBUG68.name: IBUG68, IMM73.name: IMM73}


def get_template(name_or_path):
    """A built-in template by name (``'ibug68'``, ``'imm73'``) or a custom one from a file path."""
    if isinstance(name_or_path, Template):
        return name_or_path
    key = str(name_or_path)
    if key.lower() in BUILTIN_TEMPLATES:
        return BUILTIN_TEMPLATES[key.lower()]
    if os.path.exists(key):
        return load_template(key)
    raise TemplateError(f"unknown template {key!r}: use one of {sorted(BUILTIN_TEMPLATES)} or a template file")


def template_for_point_count(n):
    """The built-in template with ``n`` points, or ``None``."""
    for t in BUILTIN_TEMPLATES.values():
        if t.n_points == n:
            return t
    return None
