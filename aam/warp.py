"""Piecewise-affine warp between a reference frame and an image, with cached barycentric maps.

The reference frame is a pixel grid over the mean shape. Every pixel inside the Delaunay
triangulation of the mean keeps its triangle and barycentric coordinates, so warping an image to
the frame for any shape is one sparse product (pixel positions in the image) plus ``cv2.remap``.
"""

import cv2
import numpy as np
from scipy import sparse
from scipy.spatial import Delaunay


#: triangles flatter than this (height / longest side) are dropped from a triangulation
MIN_TRIANGLE_ASPECT = 0.02


def delaunay_triangles(points, min_aspect=MIN_TRIANGLE_ASPECT):
    """``(T, 3)`` int triangles of the Delaunay triangulation of ``points``, counter-clockwise.

    Slivers, triangles whose height is under ``min_aspect`` times their longest side, are left
    out: Delaunay makes them on the hull where points are nearly collinear (a chin, a brow). They
    cover almost no pixels, but their affine maps are nearly singular, and the inverse of one
    spoils the warp composition of the fitters at its corners. A sliver is kept when leaving it
    out would leave one of its corners in no triangle.
    """
    p_all = np.asarray(points, dtype=np.float64)
    tri = Delaunay(p_all).simplices.astype(np.int64)
    p = p_all[tri]
    cross = (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0])
    tri[cross < 0] = tri[cross < 0][:, [0, 2, 1]]
    longest2 = np.max([np.sum((p[:, a] - p[:, b]) ** 2, axis=1) for a, b in ((0, 1), (1, 2), (2, 0))], axis=0)
    keep = np.abs(cross) > min_aspect * longest2
    for k in np.flatnonzero(~keep):
        covered = np.zeros(len(p_all), dtype=bool)
        covered[tri[keep].ravel()] = True
        if not covered[tri[k]].all():
            keep[k] = True
    return tri[keep]


class PiecewiseAffineWarp:
    """Warp from a fixed reference shape (its pixel grid) to any shape in an image.

    Parameters
    ----------
    reference_shape : (N, 2) array
        Landmarks in frame pixel coordinates (all inside ``frame_size``).
    frame_size : (width, height)
        Size of the reference frame grid.
    triangles : (T, 3) int array, optional
        Triangulation; Delaunay of ``reference_shape`` by default.

    Attributes
    ----------
    pixels : (P, 2) int array
        (x, y) of the frame pixels inside the triangulation.
    triangle_of_pixel : (P,) int array
    barycentric : (P, 3) array
    matrix : scipy.sparse.csr_matrix
        ``(P, N)``; ``matrix @ shape`` gives each pixel's position in the image.
    """

    def __init__(self, reference_shape, frame_size, triangles=None):
        ref = np.asarray(reference_shape, dtype=np.float64)
        self.reference_shape = ref
        self.frame_size = (int(frame_size[0]), int(frame_size[1]))
        self.triangles = delaunay_triangles(ref) if triangles is None else np.asarray(triangles, dtype=np.int64)
        w, h = self.frame_size
        ys, xs = np.mgrid[0:h, 0:w]
        grid = np.column_stack([xs.ravel(), ys.ravel()]).astype(np.float64)
        tri_idx, bary = self._locate(grid)
        inside = tri_idx >= 0
        self.pixels = grid[inside].astype(np.int64)
        self.triangle_of_pixel = tri_idx[inside]
        self.barycentric = bary[inside]
        n_px = len(self.pixels)
        cols = self.triangles[self.triangle_of_pixel].ravel()
        rows = np.repeat(np.arange(n_px), 3)
        self.matrix = sparse.csr_matrix((self.barycentric.ravel(), (rows, cols)), shape=(n_px, len(ref)))
        self._pixel_vertices = self.triangles[self.triangle_of_pixel]  # (P, 3)
        self.mask = np.zeros((h, w), dtype=bool)
        self.mask[self.pixels[:, 1], self.pixels[:, 0]] = True
        self._neighbours = self._neighbour_index()
        self._gradient_index()
        self._vertex_pairs()

    @property
    def n_pixels(self):
        """Number of frame pixels inside the triangulation."""
        return len(self.pixels)

    def _locate(self, pts):
        """Triangle index (-1 outside) and barycentric coordinates of points in the reference mesh."""
        ref = self.reference_shape
        a, b, c = (ref[self.triangles[:, k]] for k in range(3))
        # Per-triangle inverse of [[b-a], [c-a]] for barycentric solves.
        m = np.stack([b - a, c - a], axis=2)  # (T, 2, 2) columns
        det = m[:, 0, 0] * m[:, 1, 1] - m[:, 0, 1] * m[:, 1, 0]
        good = np.abs(det) > 1e-12
        tri_idx = np.full(len(pts), -1, dtype=np.int64)
        bary = np.zeros((len(pts), 3))
        for t in np.nonzero(good)[0]:
            lo = np.floor(np.minimum(np.minimum(a[t], b[t]), c[t]) - 1e-9)
            hi = np.ceil(np.maximum(np.maximum(a[t], b[t]), c[t]) + 1e-9)
            sel = np.nonzero((pts[:, 0] >= lo[0]) & (pts[:, 0] <= hi[0]) & (pts[:, 1] >= lo[1]) & (pts[:, 1] <= hi[1])
                             & (tri_idx < 0))[0]
            if not len(sel):
                continue
            d = pts[sel] - a[t]
            inv = np.array([[m[t, 1, 1], -m[t, 0, 1]], [-m[t, 1, 0], m[t, 0, 0]]]) / det[t]
            uv = d @ inv.T
            l1, l2 = uv[:, 0], uv[:, 1]
            l0 = 1 - l1 - l2
            eps = -1e-9
            ins = (l0 >= eps) & (l1 >= eps) & (l2 >= eps)
            tri_idx[sel[ins]] = t
            bary[sel[ins]] = np.column_stack([l0, l1, l2])[ins]
        return tri_idx, bary

    def _neighbour_index(self):
        """For each frame pixel, the index of its left/right/up/down neighbour in ``pixels`` (-1 if outside)."""
        w, h = self.frame_size
        index = np.full((h, w), -1, dtype=np.int64)
        index[self.pixels[:, 1], self.pixels[:, 0]] = np.arange(self.n_pixels)
        x, y = self.pixels[:, 0], self.pixels[:, 1]

        def at(xx, yy):
            ok = (xx >= 0) & (xx < w) & (yy >= 0) & (yy < h)
            out = np.full(len(xx), -1, dtype=np.int64)
            out[ok] = index[yy[ok], xx[ok]]
            return out

        return at(x - 1, y), at(x + 1, y), at(x, y - 1), at(x, y + 1)

    def _gradient_index(self):
        """Per pixel and axis: the two samples a mask-aware difference uses, and its 1 / spacing."""
        own = np.arange(self.n_pixels)
        self._grad_index = []
        for lo, hi in (self._neighbours[:2], self._neighbours[2:]):
            has_lo, has_hi = lo >= 0, hi >= 0
            denom = has_lo.astype(np.float64) + has_hi.astype(np.float64)
            inv = np.where(denom > 0, 1.0 / np.maximum(denom, 1.0), 0.0)
            self._grad_index.append((np.where(has_lo, lo, own), np.where(has_hi, hi, own), inv))

    def _vertex_pairs(self):
        """(vertex, triangle) incidences and inverse reference triangle matrices, for composition."""
        tri = self.triangles
        self._pair_vertex = tri.ravel()
        self._pair_triangle = np.repeat(np.arange(len(tri)), 3)
        ref = self.reference_shape[tri]  # (T, 3, 2)
        hom = np.concatenate([ref.transpose(0, 2, 1), np.ones((len(tri), 1, 3))], axis=1)  # (T, 3, 3)
        self._ref_inv = np.linalg.pinv(hom)
        count = np.bincount(self._pair_vertex, minlength=len(self.reference_shape)).astype(np.float64)
        pairs = len(self._pair_vertex)
        # (N, pairs) averaging matrix: row i averages the mapped copies of vertex i.
        self._average = sparse.csr_matrix((1.0 / count[self._pair_vertex], (self._pair_vertex, np.arange(pairs))),
                                          shape=(len(self.reference_shape), pairs)).toarray()

    # ------------------------------------------------------------------ warping
    def source_points(self, shape):
        """``(P, 2)`` positions in the image of the frame pixels, for the given image shape."""
        s = np.asarray(shape, dtype=np.float64)
        return np.einsum("pk,pkd->pd", self.barycentric, s[self._pixel_vertices])

    def warp(self, image, shape=None, source=None):
        """Sample ``image`` (H, W) or (H, W, C) float32 at the frame pixels for ``shape``.

        ``source`` may give the pixel positions directly (``(P, 2)``, e.g. from a fitter's Jacobian).

        Returns
        -------
        (P, C) float32 array (C = 1 for a 2-D image).
        """
        src = (self.source_points(shape) if source is None else source).astype(np.float32)
        mx = src[:, 0].reshape(1, -1)
        my = src[:, 1].reshape(1, -1)
        img = np.asarray(image, dtype=np.float32)
        chans = img.shape[2] if img.ndim == 3 else 1
        if chans <= 4:
            out = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            return out.reshape(-1, chans)
        parts = [cv2.remap(np.ascontiguousarray(img[:, :, k:k + 4]), mx, my, cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REPLICATE).reshape(mx.shape[1], -1) for k in range(0, chans, 4)]
        return np.hstack(parts)

    def to_image(self, values, fill=0.0):
        """Scatter ``(P,)`` or ``(P, C)`` frame values into an ``(H, W[, C])`` image."""
        v = np.asarray(values)
        w, h = self.frame_size
        out = np.full((h, w) + v.shape[1:], fill, dtype=np.float64)
        out[self.pixels[:, 1], self.pixels[:, 0]] = v
        return out

    def gradient(self, values, dtype=np.float64):
        """Mask-aware image gradient of frame values.

        Central differences where both neighbours are in the frame, one-sided at the border
        (zero for a pixel with neither neighbour).

        Parameters
        ----------
        values : (P, ...) array
        dtype : numpy dtype
            Of the computation and the result (float32 is faster, for per-iteration use).

        Returns
        -------
        (gx, gy) : two arrays shaped like ``values``
        """
        v = np.asarray(values, dtype=dtype)
        out = []
        for lo, hi, inv in self._grad_index:
            out.append((v[hi] - v[lo]) * _expand(inv.astype(dtype, copy=False), v))
        return out[0], out[1]

    # ------------------------------------------------------------------ composition
    def compose(self, shape, reference_points):
        """Map points given in the reference frame through the warp reference -> ``shape``.

        Each point ``reference_points[i]`` belongs to vertex ``i``; it is mapped by the affine maps
        of all triangles around vertex ``i`` and the results are averaged (Matthews & Baker 2004,
        the standard approximation of inverse-compositional updates for piecewise-affine warps).
        Every such map takes reference vertex ``i`` exactly to ``shape[i]``, so the average is
        ``shape[i] + J_i (q_i - ref_i)`` with ``J_i`` the mean linear part of those maps.
        """
        cur = np.asarray(shape, dtype=np.float64)
        lin = np.matmul(cur[self.triangles].transpose(0, 2, 1), self._ref_inv[:, :, :2])  # (T, 2, 2)
        J = (self._average @ lin[self._pair_triangle].reshape(-1, 4)).reshape(-1, 2, 2)  # (N, 2, 2)
        d = np.asarray(reference_points, dtype=np.float64) - self.reference_shape
        return cur + np.matmul(J, d[:, :, None])[:, :, 0]


def _expand(a, like):
    return a.reshape(a.shape + (1,) * (like.ndim - 1))
