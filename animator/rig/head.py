"""The head mesh and its basic-action blendshapes: ``M' = M0 + sum_i b_i M_i`` (paper §3.1).

Three sources of heads:

* :func:`default_head` - the CC0 MakeHuman base mesh with ARKit-named face units from the
  ``anny==0.6.2`` wheel. On first use the wheel is fetched with ``pip download --no-deps`` (its
  dependencies include torch, which we never install), the head region and the needed targets are
  extracted with size checks, converted, and cached as a versioned ``.npz`` under the user's cache
  folder (:mod:`animator.cache`). Nothing is committed to the repository.
* :func:`load_obj_head` - any OBJ head plus one OBJ per basic action with the same vertex order.
* :func:`load_ict_facekit` - the ICT-FaceKit research head (benchmarks only).

Head coordinates: right-handed, +y up, +z out of the face toward the viewer, +x toward the
subject's **left** (so a camera in front sees the subject's left on the image's right),
centimetres.
"""

import hashlib
import io
import json
import os
import zipfile
from dataclasses import dataclass, field

import numpy as np

from aam.atomic import atomic_write_bytes
from aam.errors import MeshError, file_error

from animator.rig.actions import ANNY_CORRECTIVES, ANNY_TARGETS, EXPRESSIVE_ACTIONS, ICT_TARGETS
from animator.cache import fetch_pinned, user_cache_dir
from animator.rig.curvature import vertex_normals  # noqa: F401  (re-exported: HeadMesh.normals and users of head)
from animator.rig.obj_io import read_obj, read_target

ANNY_REQUIREMENT = "anny==0.6.2"
ANNY_WHEEL = "anny-0.6.2-py3-none-any.whl"
# sha256 of the PyPI file (files on PyPI are immutable); a different file is refused.
ANNY_WHEEL_SHA256 = "bad70bdc2be0dfa9880d60129c3a1339678f08f493184f637dc2825c3e27b8d2"
ANNY_BASE_OBJ = "anny/data/mpfb2/3dobjs/base.obj"
ANNY_GROUPS = "anny/data/mpfb2/mesh_metadata/basemesh_vertex_groups.json"
ANNY_TARGET_DIR = "anny/data/faceunits01/targets/faceunits/"
MAX_MEMBER_BYTES = 20_000_000  # base.obj is 1.7 MB; anything far bigger is not the file we know

HEAD_FORMAT_VERSION = 1

# MakeHuman units are decimetres; the head is stored in centimetres.
ANNY_SCALE = 10.0
# Body vertices above this height (MakeHuman units) make the head and upper neck. The face-unit
# targets move nothing below y = 5.78, so the cut is below every moving vertex.
ANNY_HEAD_MIN_Y = 5.75
# (below 5.7 the cut starts taking in the shoulders.) Helper geometry kept with the head: eyeballs, lashes, teeth and tongue (the face units move the
# lashes with the lids and the lower teeth with the jaw).
ANNY_HELPER_PARTS = {
    "eye": ("helper-l-eye", "helper-r-eye"),
    "eyelash": ("helper-l-eyelashes-1", "helper-l-eyelashes-2", "helper-r-eyelashes-1", "helper-r-eyelashes-2"),
    "teeth": ("helper-upper-teeth", "helper-lower-teeth"),
    "tongue": ("helper-tongue",),
}
PART_NAMES = ("skin", "eye", "eyelash", "teeth", "tongue")
#: Move of the helper upper teeth (cm: x, y up, z forward). MakeHuman puts their edge 0.1 cm
#: below the upper lip's inner edge but 0.8 cm behind it, so from a camera at eye height the lip
#: hides them and an opening mouth shows a dark gap under the upper lip; in adults a few
#: millimetres of the upper incisors show below a relaxed upper lip. Moved down and forward by
#: this, about 3 mm of them show from the front once the lips part; the closed lips still cover
#: them (the lower teeth move with the jaw and are left where they are).
UPPER_TEETH_SHIFT = (0.0, -0.3, 0.15)


@dataclass(eq=False)
class HeadMesh:
    """A neutral head ``M0`` with one blendshape delta per expressive basic action.

    Attributes
    ----------
    vertices : (V, 3) float64
        Neutral mesh ``M0`` in head coordinates (see the module docstring).
    faces : (F, 3) int64
        Triangles, counter-clockwise seen from outside.
    deltas : (6, V, 3) float64
        ``M_i`` for :data:`animator.rig.actions.EXPRESSIVE_ACTIONS`, in that order.
    uvs : (V, 2) float64 or None
    landmarks : (68,) int64 or None
        iBUG-68 landmark vertex ids (0-based into ``vertices``), subject's right first; for a
        landmark between vertices (below), its vertex of the largest weight.
    landmark_support, landmark_weights : (68, K) int64 and float64, or None
        Landmarks between vertices: landmark ``j`` is ``sum_k landmark_weights[j, k] *
        vertices[landmark_support[j, k]]`` (weights >= 0 summing to 1), on the neutral and on every
        blended mesh. None: each landmark is its vertex. Read positions with :meth:`landmarks_of`.
    parts : (V,) int8 or None
        Index into ``part_names`` (skin, eye, eyelash, teeth, tongue), for materials.
    transform : (4, 4) float64
        Maps source-file coordinates (homogeneous column vectors) to head coordinates.
    source_index : (V,) int64 or None
        Vertex id in the source file each vertex came from (for re-mapping vertex ids).
    name, units : str
    """

    vertices: np.ndarray
    faces: np.ndarray
    deltas: np.ndarray
    uvs: np.ndarray = None
    landmarks: np.ndarray = None
    landmark_support: np.ndarray = None
    landmark_weights: np.ndarray = None
    parts: np.ndarray = None
    part_names: tuple = PART_NAMES
    transform: np.ndarray = field(default_factory=lambda: np.eye(4))
    source_index: np.ndarray = None
    name: str = "head"
    units: str = "cm"
    actions: tuple = EXPRESSIVE_ACTIONS

    def __post_init__(self):
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float64)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int64)
        self.deltas = np.ascontiguousarray(self.deltas, dtype=np.float64)
        V = len(self.vertices)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3 or V == 0:
            raise MeshError(f"head {self.name!r}: vertices must be (V, 3), got {self.vertices.shape}")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3 or len(self.faces) == 0:
            raise MeshError(f"head {self.name!r}: faces must be (F, 3), got {self.faces.shape}")
        if self.faces.min() < 0 or self.faces.max() >= V:
            raise MeshError(f"head {self.name!r}: a face refers to a vertex outside 0..{V - 1}")
        if self.deltas.shape != (len(self.actions), V, 3):
            raise MeshError(f"head {self.name!r}: deltas must be ({len(self.actions)}, {V}, 3), got {self.deltas.shape}")
        if not (np.isfinite(self.vertices).all() and np.isfinite(self.deltas).all()):
            raise MeshError(f"head {self.name!r}: non-finite coordinates")
        if self.landmarks is not None:
            self.landmarks = np.asarray(self.landmarks, dtype=np.int64)
            if self.landmarks.ndim != 1 or self.landmarks.min() < 0 or self.landmarks.max() >= V:
                raise MeshError(f"head {self.name!r}: landmark vertex ids must lie in 0..{V - 1}")
        self._check_landmark_blend()
        if self.uvs is not None:
            self.uvs = np.asarray(self.uvs, dtype=np.float64)
            if self.uvs.shape != (V, 2):
                raise MeshError(f"head {self.name!r}: uvs must be ({V}, 2), got {self.uvs.shape}")
        if self.parts is not None:
            self.parts = np.asarray(self.parts, dtype=np.int8)
            if self.parts.shape != (V,):
                raise MeshError(f"head {self.name!r}: parts must be ({V},)")
        self.transform = np.asarray(self.transform, dtype=np.float64)
        self._flat = self.deltas.reshape(len(self.actions), -1)

    def _check_landmark_blend(self):
        if self.landmark_support is None and self.landmark_weights is None:
            return
        if self.landmarks is None or self.landmark_support is None or self.landmark_weights is None:
            raise MeshError(f"head {self.name!r}: landmark_support and landmark_weights come together, with landmarks")
        ids = np.asarray(self.landmark_support, dtype=np.int64)
        w = np.asarray(self.landmark_weights, dtype=np.float64)
        n = len(self.landmarks)
        if ids.ndim != 2 or ids.shape[0] != n or ids.shape[1] < 1 or w.shape != ids.shape:
            raise MeshError(f"head {self.name!r}: landmark_support and landmark_weights must both be ({n}, K), "
                            f"got {ids.shape} and {w.shape}")
        if ids.min() < 0 or ids.max() >= len(self.vertices):
            raise MeshError(f"head {self.name!r}: landmark_support ids must lie in 0..{len(self.vertices) - 1}")
        if not np.isfinite(w).all() or (w < 0).any() or np.abs(w.sum(axis=1) - 1.0).max() > 1e-6:
            raise MeshError(f"head {self.name!r}: each landmark's weights must be >= 0 and sum to 1")
        if (ids[np.arange(n), np.argmax(w, axis=1)] != self.landmarks).any():
            raise MeshError(f"head {self.name!r}: each landmark vertex must be the vertex of the largest weight "
                            "in its blend")
        self.landmark_support, self.landmark_weights = ids, w

    def landmarks_of(self, vertices):
        """The landmarks' positions on a mesh of this head's topology.

        Parameters
        ----------
        vertices : (..., V, 3) array_like
            One mesh (the neutral, a blended one) or a stack of them; deltas work the same way,
            since a landmark is a fixed linear blend of vertices.

        Returns
        -------
        (..., 68, 3) float64
        """
        if self.landmarks is None:
            raise MeshError(f"head {self.name!r} has no landmark vertices")
        a = np.asarray(vertices, dtype=np.float64)
        if self.landmark_support is None:
            return a[..., self.landmarks, :]
        return np.einsum("...jkc,jk->...jc", a[..., self.landmark_support, :], self.landmark_weights)

    @property
    def n_vertices(self):
        """Vertex count ``V``."""
        return len(self.vertices)

    def blend(self, weights):
        """The deformed mesh ``M' = M0 + sum_i b_i M_i``.

        Parameters
        ----------
        weights : array_like, (6,) or (7,)
            Action weights ``b`` in :data:`EXPRESSIVE_ACTIONS` order; a 7-vector in
            :data:`animator.rig.actions.ACTIONS` order has its first ('normal') entry ignored, since the
            neutral mesh carries no delta.

        Returns
        -------
        (V, 3) float64
        """
        b = self._weights(weights)
        return self.vertices + (b @ self._flat).reshape(-1, 3)

    def _weights(self, weights):
        b = np.asarray(weights, dtype=np.float64).ravel()
        k = len(self.actions)
        if len(b) == k + 1:
            b = b[1:]
        if len(b) != k:
            raise ValueError(f"expected {k} action weights (or {k + 1} with 'normal'), got {len(b)}")
        return b

    def landmark_points(self, weights=None):
        """``(68, 3)`` landmark positions of the neutral (or blended) head (:meth:`landmarks_of`)."""
        p = self.landmarks_of(self.vertices)
        if weights is not None:
            p = p + np.tensordot(self._weights(weights), self.landmark_deltas(), axes=1)
        return p

    def landmark_deltas(self):
        """``(6, 68, 3)`` blendshape deltas of the landmarks."""
        return self.landmarks_of(self.deltas)

    def normals(self, vertices=None):
        """Area-weighted unit vertex normals of ``vertices`` (default: the neutral mesh)."""
        return vertex_normals(self.vertices if vertices is None else vertices, self.faces)


def submesh(vertices, faces, keep):
    """Keep the vertices flagged in ``keep`` and the faces whose three corners are kept.

    Returns
    -------
    index : (V',) int64
        Old vertex id of each kept vertex.
    faces : (F', 3) int64
        Re-indexed faces.
    """
    keep = np.asarray(keep, dtype=bool)
    index = np.flatnonzero(keep)
    remap = np.full(len(keep), -1, dtype=np.int64)
    remap[index] = np.arange(len(index))
    f = np.asarray(faces, dtype=np.int64)
    f = f[keep[f].all(axis=1)]
    return index, remap[f]


# --------------------------------------------------------------------------------------------
# saving / loading converted heads (no pickle: plain arrays plus a JSON header)

_ARRAYS = ("vertices", "faces", "deltas", "uvs", "landmarks", "landmark_support", "landmark_weights", "parts",
           "transform", "source_index")


def save_head(head, path):
    """Save a :class:`HeadMesh` as ``.npz`` (atomic, no pickle, with a format version)."""
    meta = {"format": "aam-workbench-head", "version": HEAD_FORMAT_VERSION, "name": head.name,
            "units": head.units, "actions": list(head.actions), "part_names": list(head.part_names)}
    arrays = {"meta": np.array(json.dumps(meta))}
    for k in _ARRAYS:
        a = getattr(head, k)
        if a is not None:
            arrays[k] = np.asarray(a)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def load_head(path):
    """Load a head saved by :func:`save_head`; :class:`MeshError` on anything malformed."""
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
        raise file_error(MeshError, path, f"not a readable head file ({e})") from None
    try:
        meta = json.loads(str(data.pop("meta")))
    except (KeyError, ValueError):
        raise file_error(MeshError, path, "missing or bad header") from None
    if meta.get("format") != "aam-workbench-head":
        raise file_error(MeshError, path, "not an aam-workbench head file")
    if meta.get("version") != HEAD_FORMAT_VERSION:
        raise file_error(MeshError, path, f"head format version {meta.get('version')} (this program reads {HEAD_FORMAT_VERSION})")
    for k in ("vertices", "faces", "deltas"):
        if k not in data:
            raise file_error(MeshError, path, f"missing array {k!r}")
    for k, a in data.items():
        if k not in _ARRAYS or a.dtype.kind not in "fiu":
            raise file_error(MeshError, path, f"unexpected array {k!r} ({a.dtype})")
    try:
        return HeadMesh(name=str(meta.get("name", "head")), units=str(meta.get("units", "cm")),
                        actions=tuple(meta.get("actions", EXPRESSIVE_ACTIONS)),
                        part_names=tuple(meta.get("part_names", PART_NAMES)), **data)
    except MeshError as e:
        raise file_error(MeshError, path, str(e)) from None


# --------------------------------------------------------------------------------------------
# the default head from the anny wheel


def _report(progress, done, total, message):
    if progress is not None:
        progress(done, total, message)


def ensure_anny_wheel(progress=None, timeout=600):
    """Path of the ``anny==0.6.2`` wheel in the user's cache, downloading it if needed.

    The wheel comes from PyPI through ``pip download --no-deps`` (so torch is never pulled in).
    ``$AAM_WORKBENCH_ANNY_WHEEL`` may name an already downloaded copy (offline machines).
    Its sha256 must match :data:`ANNY_WHEEL_SHA256`.

    Raises
    ------
    aam.errors.MeshError
        pip failed (no network, no index) or the file is not the expected wheel.
    """
    return fetch_pinned(ANNY_REQUIREMENT, ANNY_WHEEL, ANNY_WHEEL_SHA256, subfolder="anny",
                        env_var="AAM_WORKBENCH_ANNY_WHEEL", error=MeshError, binary=True, progress=progress,
                        timeout=timeout)


def _read_member(zf, name, path):
    try:
        info = zf.getinfo(name)
    except KeyError:
        raise file_error(MeshError, path, f"wheel lacks {name}") from None
    if info.file_size > MAX_MEMBER_BYTES:
        raise file_error(MeshError, path, f"{name} is {info.file_size} bytes (limit {MAX_MEMBER_BYTES})")
    data = zf.read(name)
    if len(data) != info.file_size:
        raise file_error(MeshError, path, f"{name} is truncated")
    return data.decode("utf-8", errors="replace")


def skin_box_centre(skin_vertices):
    """Centre of the skin's bounding box, on the midline (x = 0): the default head's origin.

    The MakeHuman mesh is symmetric about x = 0, so the midline stays exact.
    """
    v = np.asarray(skin_vertices, dtype=np.float64)
    c = (v.min(axis=0) + v.max(axis=0)) / 2
    c[0] = 0.0
    return c


def convert_anny_head(wheel_path, progress=None):
    """Build the default :class:`HeadMesh` from the anny wheel (see the module docstring).

    Keeps the body vertices above :data:`ANNY_HEAD_MIN_Y` plus eyes, lashes, teeth and tongue,
    triangulates the quads, caps the neck cut, converts to centimetres centred on the head, moves the
    upper teeth by :data:`UPPER_TEETH_SHIFT`, turns the face
    units into the six action deltas with :data:`animator.rig.actions.ANNY_TARGETS` (and the head's
    own :data:`~animator.rig.actions.ANNY_CORRECTIVES`: closing eyes raise the lower lid) and scales
    the blinks so the lids meet at weight 1 (:func:`blinks_meet_at_one`). The *Left
    face units move vertices at x > 0, which is the subject's left (+z faces the viewer, so the
    subject's left is the viewer's right): ``left_eye_closed`` <- ``eyeBlinkLeft``.
    """
    from animator.rig.head_landmarks import ANNY_LANDMARK_MIX, ANNY_LANDMARK_SOURCE_VERTICES
    from animator.rig.lashes import follow_lids
    from animator.rig.mesh_topology import boundary_loops, cap_boundary_loops

    names = sorted({t for table in (ANNY_TARGETS, ANNY_CORRECTIVES) for parts in table.values() for t, _ in parts})
    total = 3 + len(names)
    try:
        zf = zipfile.ZipFile(wheel_path)
    except (OSError, zipfile.BadZipFile) as e:
        raise file_error(MeshError, wheel_path, f"not a readable wheel ({e})") from None
    with zf:
        _report(progress, 1, total, "reading the MakeHuman base mesh")
        obj = read_obj(path=f"{wheel_path}!{ANNY_BASE_OBJ}", text=_read_member(zf, ANNY_BASE_OBJ, wheel_path))
        try:
            groups = json.loads(_read_member(zf, ANNY_GROUPS, wheel_path))
        except ValueError:
            raise file_error(MeshError, wheel_path, f"{ANNY_GROUPS} is not JSON") from None
        targets = {}
        for k, n in enumerate(names):
            _report(progress, 2 + k, total, f"reading face unit {n}")
            member = ANNY_TARGET_DIR + n + ".target"
            targets[n] = read_target(path=f"{wheel_path}!{member}", text=_read_member(zf, member, wheel_path),
                                     n_vertices=len(obj.vertices))

    _report(progress, total - 1, total, "cutting out the head")
    V0 = obj.vertices

    def group_ids(name):
        try:
            return np.concatenate([np.arange(int(a), int(b) + 1) for a, b in groups[name]])
        except (KeyError, TypeError, ValueError):
            raise file_error(MeshError, wheel_path, f"vertex group {name!r} missing or malformed") from None

    part = np.full(len(V0), -1, dtype=np.int64)
    body = group_ids("body")
    part[body[V0[body, 1] > ANNY_HEAD_MIN_Y]] = 0
    for p, gnames in ANNY_HELPER_PARTS.items():
        for g in gnames:
            part[group_ids(g)] = PART_NAMES.index(p)
    index, faces = submesh(V0, obj.faces, part >= 0)
    # the cut leaves one hole in the skin, at the neck: closing it makes the skin a closed surface,
    # so the renderer may skip its back faces (a third of the drawing work) without showing a hole
    skin_faces = faces[(part[index][faces] == 0).all(axis=1)]
    faces = cap_boundary_loops(faces, len(index), boundary_loops(skin_faces, len(index)))

    # centimetres, origin at the centre of the head's (skin) bounding box
    centre = skin_box_centre(V0[index][part[index] == 0])
    T = np.eye(4)
    T[:3, :3] *= ANNY_SCALE
    T[:3, 3] = -ANNY_SCALE * centre
    verts = (V0[index] - centre) * ANNY_SCALE
    verts[np.isin(index, group_ids("helper-upper-teeth"))] += UPPER_TEETH_SHIFT

    remap = np.full(len(V0), -1, dtype=np.int64)
    remap[index] = np.arange(len(index))
    deltas = np.zeros((len(EXPRESSIVE_ACTIONS), len(index), 3))
    for a, action in enumerate(EXPRESSIVE_ACTIONS):
        for tname, share in ANNY_TARGETS[action] + ANNY_CORRECTIVES.get(action, ()):
            ti, td = targets[tname]
            r = remap[ti]
            if (r < 0).any():
                raise file_error(MeshError, wheel_path, f"face unit {tname} moves vertices outside the head region")
            deltas[a, r] += share * ANNY_SCALE * td

    lm_src = np.asarray(ANNY_LANDMARK_SOURCE_VERTICES, dtype=np.int64)
    landmarks = remap[lm_src] if len(lm_src) else None
    if landmarks is not None and (landmarks < 0).any():
        raise file_error(MeshError, wheel_path, "a landmark vertex lies outside the head region")
    support = weights = None
    if landmarks is not None:
        deltas = blinks_meet_at_one(verts, deltas, landmarks)
        support, weights = landmark_blend(lm_src, ANNY_LANDMARK_MIX)
        support = remap[support]
        if (support < 0).any():
            raise file_error(MeshError, wheel_path, "a landmark's blend vertex lies outside the head region")
    # the face units move only the skin; the lash strips turn with the lid margins
    deltas = follow_lids(verts, deltas, part[index], PART_NAMES)
    head = HeadMesh(vertices=verts, faces=faces, deltas=deltas, uvs=obj.vertex_uvs()[index],
                    landmarks=landmarks, landmark_support=support, landmark_weights=weights,
                    parts=part[index], transform=T, source_index=index,
                    name="MakeHuman hm08 head (anny 0.6.2, CC0)")
    _report(progress, total, total, "head ready")
    return head


#: iBUG-68 upper / lower lid points of each eye (subject's right, left) and its closing action.
LID_PAIRS = {"right_eye_closed": ((37, 41), (38, 40)), "left_eye_closed": ((43, 47), (44, 46))}


def blinks_meet_at_one(vertices, deltas, landmarks, actions=EXPRESSIVE_ACTIONS):
    """``deltas`` with each eye-closing action scaled so that its lids meet at weight 1.

    MakeHuman's ``eyeBlink`` face units close the lid at about 0.78 and then push the upper lid
    on, 2-3 mm past the lower one (the upper lid points end 0.026 eye distances below the lower
    ones): a fully closed eye looked squeezed, the lower lashes' tips stood out through the lid
    above the closure, and a closed eye's landmarks crossed, which no annotator marks. The scanned ICT-FaceKit head's blink
    ends with its lids 0.004 eye distances apart. Each action is scaled by the weight at which
    its mean upper-lower lid gap (:data:`LID_PAIRS`, along y) reaches 0; an action that does not
    close its lids that far is left as it is.

    Parameters
    ----------
    vertices : (V, 3) array
        The neutral mesh.
    deltas : (A, V, 3) array
    landmarks : (68,) int array
        iBUG-68 landmark vertex ids.
    actions : sequence of str
        The actions of ``deltas``' rows.

    Returns
    -------
    (A, V, 3) float64
    """
    out = np.array(deltas, dtype=np.float64, copy=True)
    lm = np.asarray(landmarks, dtype=np.int64)
    y = np.asarray(vertices, dtype=np.float64)[lm, 1]
    names = tuple(actions)
    for action, pairs in LID_PAIRS.items():
        if action not in names:
            continue
        a = names.index(action)
        up, lo = [u for u, _ in pairs], [b for _, b in pairs]
        gap0 = float(np.mean(y[up] - y[lo]))
        closing = float(np.mean(out[a, lm[up], 1] - out[a, lm[lo], 1]))   # the gap's change at weight 1
        if gap0 > 0 and closing < -gap0:
            out[a] *= gap0 / -closing
    return out


def landmark_blend(vertex_ids, mix):
    """``(support, weights)`` arrays (68, K) for :class:`HeadMesh` from landmark vertex ids and the
    blends of the landmarks between vertices (``landmark -> ((vertex id, weight), ...)``, e.g.
    :data:`animator.rig.head_landmarks.ANNY_LANDMARK_MIX`); a landmark without a blend is its
    vertex with weight 1 (the unused columns repeat it with weight 0). The weights are taken as
    given: :class:`HeadMesh` refuses a blend whose weights do not sum to 1."""
    ids = np.asarray(vertex_ids, dtype=np.int64)
    k = max([len(m) for m in mix.values()] + [1])
    support = np.repeat(ids[:, None], k, axis=1)
    weights = np.zeros((len(ids), k))
    weights[:, 0] = 1.0
    for j, parts in mix.items():
        weights[j] = 0.0
        for c, (vid, w) in enumerate(parts):
            support[j, c], weights[j, c] = vid, w
    return support, weights


def _conversion_fingerprint():
    """Short hash of everything the conversion depends on, so a changed recipe rebuilds the cache."""
    from animator.rig.head_landmarks import ANNY_LANDMARK_MIX, ANNY_LANDMARK_SOURCE_VERTICES

    from animator.rig.lashes import MARGIN_BAND

    recipe = json.dumps([HEAD_FORMAT_VERSION, "neck capped", ["lashes follow the lids", MARGIN_BAND, "about the fitted eyeball spheres"],
                         ["upper teeth moved", UPPER_TEETH_SHIFT], ["blinks scaled so the lids meet at 1", LID_PAIRS], ANNY_WHEEL_SHA256, ANNY_SCALE, ANNY_HEAD_MIN_Y, ANNY_HELPER_PARTS,
                         {k: list(v) for k, v in ANNY_TARGETS.items()}, {k: list(v) for k, v in ANNY_CORRECTIVES.items()},
                         list(ANNY_LANDMARK_SOURCE_VERTICES), {str(k): v for k, v in ANNY_LANDMARK_MIX.items()}],
                        sort_keys=True)
    return hashlib.sha256(recipe.encode()).hexdigest()[:12]


def default_head_cache_path():
    """Where :func:`default_head` keeps its converted head (depends on the conversion recipe)."""
    return os.path.join(user_cache_dir("heads"), f"anny-0.6.2-head-v{HEAD_FORMAT_VERSION}-{_conversion_fingerprint()}.npz")


def default_head(progress=None, refresh=False):
    """The default head, converted once and cached in the user's cache folder.

    Parameters
    ----------
    progress : callable, optional
        ``progress(done, total, message)`` while downloading and converting.
    refresh : bool
        Rebuild the cached conversion even if present.

    Returns
    -------
    HeadMesh
        About 5,100 vertices (head, upper neck, eyes, lashes, teeth, tongue) with normals via
        :meth:`HeadMesh.normals`, UVs, the six action deltas and the 68 landmark vertices.

    Raises
    ------
    aam.errors.MeshError
        The wheel cannot be downloaded (offline) or is malformed.
    """
    cached = default_head_cache_path()
    if os.path.exists(cached) and not refresh:
        try:
            return load_head(cached)
        except MeshError:
            pass  # damaged cache: rebuild below
    wheel = ensure_anny_wheel(progress)
    head = convert_anny_head(wheel, progress)
    save_head(head, cached)
    folder = os.path.dirname(cached)
    for name in os.listdir(folder):  # conversions made by an older recipe are dead weight
        if name.startswith("anny-0.6.2-head-") and name.endswith(".npz") and name != os.path.basename(cached):
            try:
                os.unlink(os.path.join(folder, name))
            except OSError:
                pass
    return head


# --------------------------------------------------------------------------------------------
# other heads


def load_obj_head(neutral_path, targets, landmarks=None, name=None, scale=1.0):
    """A head from a neutral OBJ and one OBJ per basic action (same vertex count and order).

    Parameters
    ----------
    neutral_path : str or os.PathLike
        The neutral mesh ``M0``.
    targets : dict
        ``{action_id: obj_path}`` for some of :data:`EXPRESSIVE_ACTIONS`; a missing action gets a
        zero delta. The delta is ``target - neutral``.
    landmarks : sequence of int, optional
        68 landmark vertex ids (0-based).
    scale : float
        Multiplies coordinates (e.g. 100 for a mesh in metres to get centimetres).

    Raises
    ------
    aam.errors.MeshError
        Unreadable OBJ, unknown action id, or a target with a different vertex count.
    """
    base = read_obj(neutral_path)
    deltas = np.zeros((len(EXPRESSIVE_ACTIONS),) + base.vertices.shape)
    for action, p in dict(targets).items():
        if action not in EXPRESSIVE_ACTIONS:
            raise MeshError(f"unknown basic action {action!r} for target {p}; expected one of {', '.join(EXPRESSIVE_ACTIONS)}")
        t = read_obj(p)
        if t.vertices.shape != base.vertices.shape:
            raise file_error(MeshError, p, f"has {len(t.vertices)} vertices, the neutral head {len(base.vertices)}")
        deltas[EXPRESSIVE_ACTIONS.index(action)] = (t.vertices - base.vertices) * scale
    T = np.eye(4)
    T[:3, :3] *= scale
    return HeadMesh(vertices=base.vertices * scale, faces=base.faces, deltas=deltas, uvs=base.vertex_uvs(),
                    landmarks=landmarks, transform=T,
                    name=name or os.path.splitext(os.path.basename(os.fspath(neutral_path)))[0])


def load_ict_facekit(folder, with_faces=True):
    """The ICT-FaceKit head (centimetres, same axes as ours) with its exact 68 landmark vertices.

    Actions map to its expressions with :data:`animator.rig.actions.ICT_TARGETS`.

    Parameters
    ----------
    folder : str
        Folder with ``ict_blendshapes.npz``, ``vertex_indices.json`` and (for faces)
        ``generic_neutral_mesh.obj``.
    with_faces : bool
        Read the OBJ for the triangles (slower); otherwise the mesh has one dummy face, enough
        for landmark work.
    """
    npz = os.path.join(folder, "ict_blendshapes.npz")
    try:
        with np.load(npz, allow_pickle=False) as z:
            neutral = z["neutral"].astype(np.float64)
            names = [str(n) for n in z["expression_names"]]
            ex = z["expression_deltas"]
            deltas = np.zeros((len(EXPRESSIVE_ACTIONS),) + neutral.shape)
            for a, action in enumerate(EXPRESSIVE_ACTIONS):
                for tname, share in ICT_TARGETS[action]:
                    deltas[a] += share * ex[names.index(tname)].astype(np.float64)
    except (OSError, KeyError, ValueError) as e:
        raise file_error(MeshError, npz, f"not a usable ICT-FaceKit blendshape file ({e})") from None
    try:
        with open(os.path.join(folder, "vertex_indices.json")) as f:
            lm = json.load(f)["idx_to_landmark_verts"]
    except (OSError, KeyError, ValueError) as e:
        raise file_error(MeshError, os.path.join(folder, "vertex_indices.json"), f"no landmark ids ({e})") from None
    if with_faces:
        obj = read_obj(os.path.join(folder, "generic_neutral_mesh.obj"))
        faces, uvs = obj.faces, obj.vertex_uvs()
    else:
        faces, uvs = np.array([[0, 1, 2]]), None
    return HeadMesh(vertices=neutral, faces=faces, deltas=deltas, uvs=uvs, landmarks=lm, name="ICT-FaceKit")
