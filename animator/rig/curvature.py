"""Vertex normals and per-vertex curvature of triangle meshes, fast enough to redo every frame.

The skin shader indexes its pre-integrated diffuse table by curvature ``1/r``.  Penner &
Borshukov estimate it per pixel as ``|dN| / |dP|``; here the same ratio is taken over the mesh
edges, ``|n_i - n_j| / |p_i - p_j|``, and averaged over the edges of each vertex.  For a sphere of
radius ``r`` with exact normals every edge gives exactly ``1 / r``.  The signed mean curvature from
the cotangent Laplacian is available too (:func:`mean_curvature`).

Topology (edges, the vertex-face incidence) depends only on the faces, so
:class:`MeshCurvature` builds it once and each frame costs a few sparse products.

Examples
--------
>>> est = MeshCurvature(faces, len(vertices))          # doctest: +SKIP
>>> normals = est.normals(vertices)                    # doctest: +SKIP
>>> kappa = est.curvature(vertices, normals)           # 1 / mesh units   # doctest: +SKIP
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from aam.errors import MeshError


def _check_mesh(vertices, faces):
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise MeshError(f"vertices must be (V, 3), got shape {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        raise MeshError(f"faces must be (F, 3) integers, got shape {f.shape} dtype {f.dtype}")
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise MeshError(f"face indices must lie in [0, {len(v) - 1}], got [{f.min()}, {f.max()}]")
    return v, f.astype(np.int64, copy=False)


def face_normals(vertices, faces, normalize: bool = True) -> np.ndarray:
    """Face normals ``(p1 - p0) x (p2 - p0)``; their length is twice the face area when not normalised.

    Parameters
    ----------
    vertices : (V, 3) array_like
    faces : (F, 3) int array_like, counter-clockwise seen from outside
    normalize : bool

    Returns
    -------
    numpy.ndarray, shape (F, 3)
    """
    v, f = _check_mesh(vertices, faces)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    if normalize:
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    return n


def _normalize_rows(n: np.ndarray) -> np.ndarray:
    length = np.sqrt(np.einsum("ij,ij->i", n, n))[:, None]
    # isolated vertices have no faces: give them +z instead of NaN
    out = np.divide(n, length, out=np.zeros_like(n), where=length > 1e-300)
    out[length[:, 0] <= 1e-300] = (0.0, 0.0, 1.0)
    return out


def vertex_normals(vertices, faces) -> np.ndarray:
    """Area-weighted unit vertex normals (the sum of the adjacent faces' area vectors).

    Parameters
    ----------
    vertices : (V, 3) array_like
    faces : (F, 3) int array_like, counter-clockwise seen from outside

    Returns
    -------
    numpy.ndarray, shape (V, 3), float64; vertices in no face get ``(0, 0, 1)``.
    """
    v, f = _check_mesh(vertices, faces)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    idx = f.ravel()
    acc = np.empty((len(v), 3))
    for c in range(3):  # bincount is several times faster than np.add.at
        acc[:, c] = np.bincount(idx, weights=np.repeat(fn[:, c], 3), minlength=len(v))
    return _normalize_rows(acc)


def mesh_edges(faces) -> np.ndarray:
    """Unique undirected edges ``(E, 2)`` (``i < j``) of a triangle mesh."""
    f = np.asarray(faces, dtype=np.int64)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e.sort(axis=1)
    return np.unique(e, axis=0)


class MeshCurvature:
    """Normals and curvature for one topology; call per frame with the deformed vertices.

    Parameters
    ----------
    faces : (F, 3) int array_like
    n_vertices : int
    """

    def __init__(self, faces, n_vertices: int):
        f = np.asarray(faces, dtype=np.int64)
        if f.ndim != 2 or f.shape[1] != 3:
            raise MeshError(f"faces must be (F, 3), got shape {f.shape}")
        if f.size and (f.min() < 0 or f.max() >= n_vertices):
            raise MeshError(f"face indices must lie in [0, {n_vertices - 1}]")
        self.faces = f
        self.n_vertices = int(n_vertices)
        # contiguous index columns: gathering from 1-D coordinate arrays is several times faster
        # than fancy-indexing rows of a (V, 3) array and np.cross/np.linalg.norm on the result
        self._f0, self._f1, self._f2 = (np.ascontiguousarray(f[:, k]) for k in range(3))
        n_f = len(f)
        # vertex x face incidence: vertex normal = incidence @ face area vectors
        rows = f.ravel()
        cols = np.repeat(np.arange(n_f), 3)
        self._incidence = sp.csr_matrix((np.ones(rows.size), (rows, cols)), shape=(n_vertices, n_f))
        self.edges = mesh_edges(f)
        i, j = self.edges[:, 0], self.edges[:, 1]
        self._ei, self._ej = np.ascontiguousarray(i), np.ascontiguousarray(j)
        n_e = len(self.edges)
        # vertex x edge incidence for averaging edge values onto their two end vertices
        ve = sp.csr_matrix((np.ones(2 * n_e), (np.concatenate([i, j]), np.tile(np.arange(n_e), 2))),
                           shape=(n_vertices, n_e))
        degree = np.asarray(ve.sum(axis=1)).ravel()
        self._edge_mean = sp.diags(1.0 / np.maximum(degree, 1)) @ ve
        adj = sp.csr_matrix((np.ones(2 * n_e), (np.concatenate([i, j]), np.concatenate([j, i]))),
                            shape=(n_vertices, n_vertices))
        # one-ring average including the vertex itself, for optional smoothing
        adj = adj + sp.identity(n_vertices, format="csr")
        self._ring_mean = (sp.diags(1.0 / np.asarray(adj.sum(axis=1)).ravel()) @ adj).tocsr()

    def _check_vertices(self, vertices) -> np.ndarray:
        v = np.asarray(vertices, dtype=np.float64)
        if v.shape != (self.n_vertices, 3):
            raise MeshError(f"vertices must be ({self.n_vertices}, 3), got shape {v.shape}")
        return v

    def normals(self, vertices) -> np.ndarray:
        """Area-weighted unit vertex normals ``(V, 3)`` of the deformed mesh."""
        x, y, z = self._check_vertices(vertices).T.copy()
        f0, f1, f2 = self._f0, self._f1, self._f2
        ax, ay, az = x[f1] - x[f0], y[f1] - y[f0], z[f1] - z[f0]
        bx, by, bz = x[f2] - x[f0], y[f2] - y[f0], z[f2] - z[f0]
        fn = np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], axis=1)
        return _normalize_rows(self._incidence @ fn)

    def curvature(self, vertices, normals=None, smooth: int = 0) -> np.ndarray:
        """Per-vertex curvature ``mean over edges of |n_i - n_j| / |p_i - p_j|`` (1 / mesh units).

        Parameters
        ----------
        vertices : (V, 3) array_like
        normals : (V, 3) array_like, optional
            Unit vertex normals; computed with :meth:`normals` when omitted.
        smooth : int
            Number of one-ring averaging passes over the result (reduces triangulation noise).

        Returns
        -------
        numpy.ndarray, shape (V,), float64, >= 0
        """
        v = self._check_vertices(vertices)
        n = self.normals(v) if normals is None else np.asarray(normals, dtype=np.float64)
        if n.shape != v.shape:
            raise MeshError(f"normals must be ({self.n_vertices}, 3), got shape {n.shape}")
        i, j = self._ei, self._ej
        x, y, z = v.T.copy()
        nx, ny, nz = n.T.copy()
        dx, dy, dz = x[i] - x[j], y[i] - y[j], z[i] - z[j]
        mx, my, mz = nx[i] - nx[j], ny[i] - ny[j], nz[i] - nz[j]
        dp2 = dx * dx + dy * dy + dz * dz
        dn2 = mx * mx + my * my + mz * mz
        k_edge = np.sqrt(np.divide(dn2, dp2, out=np.zeros_like(dp2), where=dp2 > 1e-24))
        k = self._edge_mean @ k_edge
        for _ in range(int(smooth)):
            k = self._ring_mean @ k
        return k


def vertex_curvature(vertices, faces, normals=None, smooth: int = 0) -> np.ndarray:
    """Per-vertex curvature ``|ΔN| / |ΔP|`` averaged over each vertex's edges (1 / mesh units).

    One-off convenience around :class:`MeshCurvature`; build that once for meshes that deform
    every frame.

    Parameters
    ----------
    vertices : (V, 3) array_like
    faces : (F, 3) int array_like
    normals : (V, 3) array_like, optional
    smooth : int
        One-ring averaging passes.

    Returns
    -------
    numpy.ndarray, shape (V,)
    """
    v, f = _check_mesh(vertices, faces)
    return MeshCurvature(f, len(v)).curvature(v, normals, smooth)


def mean_curvature(vertices, faces) -> np.ndarray:
    """Signed mean curvature from the cotangent Laplacian (positive where convex, 1 / mesh units).

    ``H = (Δp · n) / 2`` with the cotangent Laplace-Beltrami operator normalised by the
    barycentric vertex area (one third of the adjacent faces).  For a sphere of radius ``r``
    this is ``1 / r``.

    Parameters
    ----------
    vertices : (V, 3) array_like
    faces : (F, 3) int array_like, counter-clockwise seen from outside

    Returns
    -------
    numpy.ndarray, shape (V,)
    """
    v, f = _check_mesh(vertices, faces)
    n_v = len(v)
    p0, p1, p2 = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    cross = np.cross(p1 - p0, p2 - p0)
    double_area = np.maximum(np.linalg.norm(cross, axis=1), 1e-300)

    def cot(a, b, c):  # cotangent of the angle at a in triangle (a, b, c)
        u, w = b - a, c - a
        return np.einsum("ij,ij->i", u, w) / double_area

    c0, c1, c2 = cot(p0, p1, p2), cot(p1, p2, p0), cot(p2, p0, p1)
    # the edge opposite vertex k gets weight cot(angle at k) / 2
    i = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    j = np.concatenate([f[:, 2], f[:, 0], f[:, 1]])
    w = 0.5 * np.concatenate([c0, c1, c2])
    L = sp.csr_matrix((np.concatenate([w, w]), (np.concatenate([i, j]), np.concatenate([j, i]))),
                      shape=(n_v, n_v))
    L = L - sp.diags(np.asarray(L.sum(axis=1)).ravel())
    area = np.bincount(f.ravel(), weights=np.repeat(double_area / 6.0, 3), minlength=n_v)
    lap = (L @ v) / np.maximum(area, 1e-300)[:, None]   # = -2 H n for the outward normal n
    normals = vertex_normals(v, f)
    return -0.5 * np.einsum("ij,ij->i", lap, normals)
