"""Wavefront OBJ meshes and MakeHuman ``.target`` files, read strictly and written atomically.

Only what a head needs is understood: ``v``, ``vt``, ``vn``, ``f`` (polygons are fan-triangulated,
negative indices allowed), ``g``/``o`` (face groups) and ``usemtl``. Other statements (``s``,
``mtllib``, ``l``, ...) are skipped. Anything malformed raises :class:`aam.errors.MeshError` naming
the file and the line.
"""

import io
import os
from dataclasses import dataclass, field

import numpy as np

from aam.atomic import atomic_write_text
from aam.errors import MeshError, file_error
from aam.safe_read import read_limited

MAX_MESH_BYTES = 200_000_000
MAX_TARGET_BYTES = 50_000_000


@dataclass(eq=False)
class ObjMesh:
    """A triangulated OBJ mesh.

    Attributes
    ----------
    vertices : (V, 3) float64
    faces : (F, 3) int64
        0-based vertex indices, counter-clockwise as in the file.
    uvs : (T, 2) float64 or None
        Texture coordinates (``vt``), when the file has them.
    face_uvs : (F, 3) int64 or None
        Per-corner index into ``uvs`` (-1 where a corner has none).
    normals : (K, 3) float64 or None
        ``vn`` entries as written.
    face_normals : (F, 3) int64 or None
        Per-corner index into ``normals`` (-1 where a corner has none).
    face_groups : (F,) int64
        Index into ``group_names`` of the ``g``/``o`` group each face was in (0 = none given).
    group_names : tuple of str
    """

    vertices: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray = None
    face_uvs: np.ndarray = None
    normals: np.ndarray = None
    face_normals: np.ndarray = None
    face_groups: np.ndarray = None
    group_names: tuple = ("default",)
    materials: tuple = field(default=())

    def vertex_uvs(self):
        """One ``(V, 2)`` UV per vertex (the first one any face gives it; 0 where none).

        OBJ stores UVs per face corner; a vertex on a texture seam has several. The renderer wants
        one per vertex, so seams keep the UV of the first face that mentions the vertex.
        """
        out = np.zeros((len(self.vertices), 2))
        if self.uvs is None or self.face_uvs is None:
            return out
        fv = self.faces.ravel()
        ft = self.face_uvs.ravel()
        ok = ft >= 0
        fv, ft = fv[ok], ft[ok]
        # reversed so that the first occurrence wins (later writes overwrite earlier ones)
        out[fv[::-1]] = self.uvs[ft[::-1]]
        return out


def _read_text(path, limit):
    data = read_limited(path, limit, MeshError, "mesh file")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:  # OBJ exporters also write Latin-1 comments and group names
        return data.decode("latin-1")


def read_obj(path=None, text=None):
    """Read an OBJ mesh from ``path`` (or from the string ``text``).

    Parameters
    ----------
    path : str or os.PathLike, optional
    text : str, optional
        OBJ source; ``path`` is then only used in error messages.

    Returns
    -------
    ObjMesh

    Raises
    ------
    aam.errors.MeshError
        Unreadable file, bad numbers, faces with fewer than 3 corners, indices out of range,
        no vertices or no faces.
    """
    if text is None:
        text = _read_text(path, MAX_MESH_BYTES)
    verts, uvs, norms = [], [], []
    faces, fuv, fnorm, fgroup = [], [], [], []
    groups = ["default"]
    group_index = {"default": 0}
    materials = []
    current = 0

    def bad(lineno, what):
        return file_error(MeshError, path, f"line {lineno}: {what}")

    for lineno, line in enumerate(io.StringIO(text), 1):
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        tag = parts[0]
        if tag in ("v", "vn", "vt"):
            need = 2 if tag == "vt" else 3
            try:
                vals = [float(x) for x in parts[1:1 + (need if tag != "v" else 3)]]
            except ValueError:
                raise bad(lineno, f"'{tag}' needs numbers, got {line.strip()!r}") from None
            if len(vals) < need or not all(np.isfinite(vals)):
                raise bad(lineno, f"'{tag}' needs {need} finite numbers, got {line.strip()!r}")
            (verts if tag == "v" else norms if tag == "vn" else uvs).append(vals[:need])
        elif tag == "f":
            corners = parts[1:]
            if len(corners) < 3:
                raise bad(lineno, f"a face needs at least 3 corners, got {len(corners)}")
            vi, ti, ni = [], [], []
            for c in corners:
                fields = c.split("/")
                try:
                    v = int(fields[0])
                    t = int(fields[1]) if len(fields) > 1 and fields[1] else 0
                    n = int(fields[2]) if len(fields) > 2 and fields[2] else 0
                except ValueError:
                    raise bad(lineno, f"bad face corner {c!r}") from None
                if v == 0:
                    raise bad(lineno, "OBJ indices start at 1; got 0")
                # negative indices count back from the latest element
                vi.append(v - 1 if v > 0 else len(verts) + v)
                ti.append((t - 1 if t > 0 else len(uvs) + t) if t else -1)
                ni.append((n - 1 if n > 0 else len(norms) + n) if n else -1)
            for k in range(1, len(corners) - 1):  # fan triangulation (quads -> two triangles)
                faces.append((vi[0], vi[k], vi[k + 1]))
                fuv.append((ti[0], ti[k], ti[k + 1]))
                fnorm.append((ni[0], ni[k], ni[k + 1]))
                fgroup.append(current)
        elif tag in ("g", "o"):
            name = " ".join(parts[1:]) or "default"
            if name not in group_index:
                group_index[name] = len(groups)
                groups.append(name)
            current = group_index[name]
        elif tag == "usemtl":
            materials.append(" ".join(parts[1:]))
    if not verts:
        raise file_error(MeshError, path, "no vertices ('v' lines)")
    if not faces:
        raise file_error(MeshError, path, "no faces ('f' lines)")
    V = np.asarray(verts, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    if F.min() < 0 or F.max() >= len(V):
        raise file_error(MeshError, path, f"face refers to a vertex outside 1..{len(V)}")
    T = np.asarray(fuv, dtype=np.int64)
    N = np.asarray(fnorm, dtype=np.int64)
    if uvs:
        if T.max() >= len(uvs) or (T < -1).any():
            raise file_error(MeshError, path, f"face refers to a texture coordinate outside 1..{len(uvs)}")
    elif (T >= 0).any():
        raise file_error(MeshError, path, "faces refer to texture coordinates but there are no 'vt' lines")
    if norms:
        if N.max() >= len(norms) or (N < -1).any():
            raise file_error(MeshError, path, f"face refers to a normal outside 1..{len(norms)}")
    elif (N >= 0).any():
        raise file_error(MeshError, path, "faces refer to normals but there are no 'vn' lines")
    return ObjMesh(
        vertices=V, faces=F,
        uvs=np.asarray(uvs, dtype=np.float64) if uvs else None,
        face_uvs=T if uvs else None,
        normals=np.asarray(norms, dtype=np.float64) if norms else None,
        face_normals=N if norms else None,
        face_groups=np.asarray(fgroup, dtype=np.int64),
        group_names=tuple(groups),
        materials=tuple(materials),
    )


def format_obj(vertices, faces, uvs=None, normals=None, comment=None):
    """OBJ text for a triangle mesh with optional per-vertex UVs and normals (same indices)."""
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    out = []
    if comment:
        out += ["# " + ln for ln in str(comment).splitlines()]
    out += ["v %.6f %.6f %.6f" % tuple(v) for v in V]
    if uvs is not None:
        out += ["vt %.6f %.6f" % tuple(t) for t in np.asarray(uvs, dtype=np.float64)]
    if normals is not None:
        out += ["vn %.6f %.6f %.6f" % tuple(n) for n in np.asarray(normals, dtype=np.float64)]
    F1 = F + 1
    if uvs is not None and normals is not None:
        out += ["f %d/%d/%d %d/%d/%d %d/%d/%d" % (a, a, a, b, b, b, c, c, c) for a, b, c in F1]
    elif uvs is not None:
        out += ["f %d/%d %d/%d %d/%d" % (a, a, b, b, c, c) for a, b, c in F1]
    elif normals is not None:
        out += ["f %d//%d %d//%d %d//%d" % (a, a, b, b, c, c) for a, b, c in F1]
    else:
        out += ["f %d %d %d" % tuple(f) for f in F1]
    return "\n".join(out) + "\n"


def write_obj(path, vertices, faces, uvs=None, normals=None, comment=None):
    """Write a triangle mesh as OBJ atomically (see :func:`format_obj`)."""
    atomic_write_text(path, format_obj(vertices, faces, uvs, normals, comment))


def read_target(path=None, text=None, n_vertices=None):
    """Read a MakeHuman ``.target`` morph: lines ``vertex_index dx dy dz`` (0-based indices).

    Parameters
    ----------
    path : str or os.PathLike, optional
    text : str, optional
        Target source; ``path`` is then only used in error messages.
    n_vertices : int, optional
        Vertex count of the base mesh; indices must be below it.

    Returns
    -------
    indices : (K,) int64
    deltas : (K, 3) float64

    Raises
    ------
    aam.errors.MeshError
        Bad numbers, wrong column count, negative/out-of-range or repeated indices.
    """
    if text is None:
        text = _read_text(path, MAX_TARGET_BYTES)
    idx, d = [], []
    for lineno, line in enumerate(io.StringIO(text), 1):
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        if len(parts) != 4:
            raise file_error(MeshError, path, f"line {lineno}: expected 'index dx dy dz', got {line.strip()!r}")
        try:
            i = int(parts[0])
            vals = [float(x) for x in parts[1:]]
        except ValueError:
            raise file_error(MeshError, path, f"line {lineno}: bad number in {line.strip()!r}") from None
        if i < 0 or (n_vertices is not None and i >= n_vertices):
            raise file_error(MeshError, path, f"line {lineno}: vertex index {i} outside 0..{(n_vertices or 1) - 1}")
        if not all(np.isfinite(vals)):
            raise file_error(MeshError, path, f"line {lineno}: non-finite offset")
        idx.append(i)
        d.append(vals)
    indices = np.asarray(idx, dtype=np.int64)
    if len(np.unique(indices)) != len(indices):
        raise file_error(MeshError, path, "a vertex index appears more than once")
    return indices, np.asarray(d, dtype=np.float64).reshape(-1, 3)
