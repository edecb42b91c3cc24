"""The expression database (paper §3.3): the mean aligned 2-D shape of each basic action.

``s0`` is the mean shape of 'normal'; ``s_i = mean_i - s0`` are the action deltas the weight
solver combines. The database lives in a normalised reference frame: ``s0`` is centred on the
origin with unit RMS radius (image orientation, y down): :func:`aam.procrustes.normalising_matrix`
with ``size="rms"``. Alignment and GPA are :mod:`aam.procrustes`'s.

Two ways to build it:

* :meth:`ExpressionDatabase.from_tagged` - labelled shapes tagged with their basic action,
  aligned together by generalised Procrustes analysis, then averaged per action;
* :meth:`ExpressionDatabase.from_head` - the head rig's landmark vertices projected per action
  (weight 1), frontal by default, all placed by the one similarity that normalises ``s0``.

Files: ``.json`` (readable) or ``.npz`` (no pickle), both written atomically with a format version.
"""

import io
import json
import os
import zipfile

import numpy as np

from aam.atomic import atomic_write_bytes, atomic_write_json
from aam.errors import ModelError, file_error
from aam.procrustes import apply_affine, generalised_procrustes, normalising_matrix
from aam.safe_read import read_limited

from animator.rig.actions import ACTIONS, EXPRESSIVE_ACTIONS

DB_FORMAT = "aam-workbench-expression-db"
DB_FORMAT_VERSION = 1
MAX_DB_BYTES = 50_000_000


def _nested_shape(value):
    """Shape of a rectangular nested list of (non-bool) numbers, or None when it is not one."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return ()
    if not isinstance(value, list):
        return None
    shapes = {_nested_shape(v) for v in value}
    if len(shapes) > 1 or None in shapes:
        return None
    return (len(value),) + (shapes.pop() if shapes else ())


# ------------------------------------------------------------------ the database

class ExpressionDatabase:
    """Mean shape per basic action in a normalised frame.

    Parameters
    ----------
    mean_shapes : (7, N, 2) array
        Mean aligned shape of each of :data:`animator.rig.actions.ACTIONS`, in that order ('normal'
        first). It is re-expressed so that ``s0`` is centred with unit RMS radius.
    counts : sequence of int, optional
        How many examples each mean came from (0 for a rig-derived database: it is exact).
    source : str
        Free text: where the database came from.
    template : str, optional
        Name of the landmark template (e.g. ``"ibug68"``).
    """

    def __init__(self, mean_shapes, counts=None, source="", template=None):
        m = np.asarray(mean_shapes, dtype=np.float64)
        if m.ndim != 3 or m.shape[0] != len(ACTIONS) or m.shape[2] != 2 or m.shape[1] < 3:
            raise ModelError(f"expression database needs ({len(ACTIONS)}, N, 2) mean shapes with N >= 3, got {m.shape}")
        if not np.isfinite(m).all():
            raise ModelError("expression database mean shapes must be finite")
        M = normalising_matrix(m[0], size="rms")  # ModelError when s0's points coincide
        if np.abs(M - np.eye(2, 3)).max() < 1e-12:
            self.mean_shapes = m.copy()  # already normalised (e.g. loaded from a file): keep bits exact
        else:
            self.mean_shapes = apply_affine(M, m)  # one similarity for all seven means
        self.counts = tuple(int(c) for c in (counts if counts is not None else [0] * len(ACTIONS)))
        if len(self.counts) != len(ACTIONS):
            raise ModelError("counts must have one entry per basic action")
        self.source = str(source)
        self.template = template

    @property
    def n_points(self):
        """Landmarks per shape."""
        return self.mean_shapes.shape[1]

    @property
    def s0(self):
        """``(N, 2)`` neutral mean shape."""
        return self.mean_shapes[0]

    @property
    def deltas(self):
        """``(6, N, 2)`` action deltas ``s_i = mean_i - s0`` (:data:`EXPRESSIVE_ACTIONS` order)."""
        return self.mean_shapes[1:] - self.mean_shapes[0]

    def synthesize(self, weights):
        """``s0 + sum_i b_i s_i`` for 6 action weights (or 7 with 'normal' first)."""
        b = np.asarray(weights, dtype=np.float64).ravel()
        if len(b) == len(ACTIONS):
            b = b[1:]
        if len(b) != len(EXPRESSIVE_ACTIONS):
            raise ValueError(f"expected {len(EXPRESSIVE_ACTIONS)} action weights, got {len(b)}")
        return self.s0 + np.tensordot(b, self.deltas, axes=1)

    # ---------------------------------------------------------------- builders

    @classmethod
    def from_tagged(cls, tagged, template=None, min_per_action=1, source="tagged labelled shapes"):
        """Build from ``[(shape, action_id), ...]`` (paper §3.3).

        All shapes are aligned together by generalised Procrustes analysis, then averaged per
        action.

        Raises
        ------
        aam.errors.ModelError
            Unknown action id, inconsistent point counts, or an action with fewer than
            ``min_per_action`` examples ('normal' is always required).
        """
        shapes, tags = [], []
        for item in tagged:
            shape, tag = item
            if tag not in ACTIONS:
                raise ModelError(f"unknown basic action {tag!r}; expected one of {', '.join(ACTIONS)}")
            shapes.append(np.asarray(shape, dtype=np.float64))
            tags.append(ACTIONS.index(tag))
        if not shapes:
            raise ModelError("no tagged shapes")
        n = {s.shape for s in shapes}
        if len(n) != 1 or next(iter(n))[-1] != 2:
            raise ModelError(f"tagged shapes must all be (N, 2) with the same N; got {sorted(n)}")
        tags = np.asarray(tags)
        counts = np.bincount(tags, minlength=len(ACTIONS))
        missing = [ACTIONS[i] for i in range(len(ACTIONS)) if counts[i] < max(1, min_per_action)]
        if missing:
            raise ModelError("too few tagged examples for: " + ", ".join(
                f"{m} ({counts[ACTIONS.index(m)]})" for m in missing))
        aligned, _ = generalised_procrustes(np.stack(shapes), size="rms")  # the database frame
        means = np.stack([aligned[tags == i].mean(0) for i in range(len(ACTIONS))])
        return cls(means, counts=counts, source=source, template=template)

    @classmethod
    def from_head(cls, head, pose=None, camera=None, template="ibug68"):
        """Derive from a head rig: its landmark vertices projected with each action at weight 1.

        Parameters
        ----------
        head : animator.rig.head.HeadMesh
        pose, camera : animator.solve.projection.Pose, Camera, optional
            Default: frontal orthographic view (x right, y down), for which the 2-D deltas are
            exactly linear in the weights.
        """
        X0 = head.landmark_points()
        D = head.landmark_deltas()
        pts = np.concatenate([X0[None], X0[None] + D])  # (7, 68, 3)
        if pose is None and camera is None:
            shapes = np.stack([pts[..., 0], -pts[..., 1]], axis=-1)
        else:
            from animator.solve.projection import Camera, Pose, project
            shapes = project(pts, pose or Pose(), camera or Camera())
        return cls(shapes, counts=[0] * len(ACTIONS), source=f"rig: {head.name}", template=template)

    # ---------------------------------------------------------------- files

    def to_dict(self):
        """JSON-ready description (format, version, actions, mean shapes)."""
        return {"format": DB_FORMAT, "version": DB_FORMAT_VERSION, "actions": list(ACTIONS),
                "template": self.template, "source": self.source, "counts": list(self.counts),
                "mean_shapes": self.mean_shapes.tolist()}

    def save(self, path):
        """Write atomically; ``.npz`` gives a compact binary file, anything else JSON."""
        if os.fspath(path).lower().endswith(".npz"):
            d = self.to_dict()
            ms = d.pop("mean_shapes")
            buf = io.BytesIO()
            np.savez(buf, meta=np.array(json.dumps(d)), mean_shapes=np.asarray(ms, dtype=np.float64))
            atomic_write_bytes(path, buf.getvalue())
        else:
            atomic_write_json(path, self.to_dict())

    @classmethod
    def from_dict(cls, d, path=None):
        """Inverse of :meth:`to_dict`; :class:`ModelError` naming ``path`` when malformed."""
        if not isinstance(d, dict) or d.get("format") != DB_FORMAT:
            raise file_error(ModelError, path, "not an expression database")
        if d.get("version") != DB_FORMAT_VERSION:
            raise file_error(ModelError, path, f"expression database version {d.get('version')} "
                                               f"(this program reads {DB_FORMAT_VERSION})")
        if list(d.get("actions", [])) != list(ACTIONS):
            raise file_error(ModelError, path, "its basic actions differ from " + ", ".join(ACTIONS))
        def bad(problem):
            return file_error(ModelError, path, f"bad expression database: {problem}")

        if "mean_shapes" not in d:
            raise bad("no 'mean_shapes'")
        ms = d["mean_shapes"]
        if isinstance(ms, np.ndarray):
            if ms.dtype.kind not in "fiu":
                raise bad(f"'mean_shapes' has dtype {ms.dtype}, expected numbers")
        elif _nested_shape(ms) is None:
            raise bad("'mean_shapes' must be a rectangular nested list of numbers")
        counts = d.get("counts")
        if counts is not None and not (isinstance(counts, list)
                                       and all(isinstance(c, int) and not isinstance(c, bool) and c >= 0 for c in counts)):
            raise bad("'counts' must be a list of non-negative integers")
        source, template = d.get("source", ""), d.get("template")
        if not isinstance(source, str) or not (template is None or isinstance(template, str)):
            raise bad("'source' and 'template' must be strings")
        try:
            return cls(np.asarray(ms, dtype=np.float64), counts=counts, source=source, template=template)
        except ModelError as e:  # our own validation of the values: add the file name
            raise bad(str(e)) from None

    @classmethod
    def load(cls, path):
        """Read a database written by :meth:`save` (JSON or ``.npz``, never pickle)."""
        data = read_limited(path, MAX_DB_BYTES, ModelError, "expression database")
        if os.fspath(path).lower().endswith(".npz"):
            try:
                with np.load(io.BytesIO(data), allow_pickle=False) as z:
                    d = json.loads(str(z["meta"]))
                    d["mean_shapes"] = z["mean_shapes"]
            except (OSError, KeyError, ValueError, zipfile.BadZipFile, EOFError) as e:
                raise file_error(ModelError, path, f"not a readable expression database ({e})") from None
        else:
            try:
                d = json.loads(data.decode("utf-8"))
            except (ValueError, UnicodeDecodeError, RecursionError) as e:
                raise file_error(ModelError, path, f"not a readable expression database ({e})") from None
        return cls.from_dict(d, path)
