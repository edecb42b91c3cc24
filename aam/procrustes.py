"""Similarity transforms between point sets, and generalised Procrustes alignment (GPA).

A 2-D similarity is stored as a 2x3 matrix ``[[a, -b, tx], [b, a, ty]]`` acting on (x, y) rows:
``y = x @ M[:, :2].T + M[:, 2]``. ``a = s cos(theta)``, ``b = s sin(theta)``; with the image's y
axis pointing down, a positive ``theta`` turns points clockwise as seen on screen.
"""

import numpy as np


def similarity_matrix(src, dst, weights=None):
    """Least-squares similarity (rotation, uniform scale, translation) mapping ``src`` onto ``dst``.

    Parameters
    ----------
    src, dst : (N, 2) array_like
        Corresponding points; rows with a NaN in either are ignored.
    weights : (N,) array_like, optional
        Non-negative per-point weights.

    Returns
    -------
    numpy.ndarray
        ``(2, 3)`` matrix ``M`` with ``dst ≈ src @ M[:, :2].T + M[:, 2]``.

    Examples
    --------
    >>> src = np.array([[0., 0.], [1., 0.], [0., 1.]])
    >>> M = similarity_matrix(src, 2 * src + 5)
    >>> np.allclose(apply_affine(M, src), 2 * src + 5)
    True
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    ok = np.all(np.isfinite(src), axis=1) & np.all(np.isfinite(dst), axis=1)
    w = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=np.float64)
    w = np.where(ok, w, 0.0)
    src, dst = np.where(ok[:, None], src, 0.0), np.where(ok[:, None], dst, 0.0)
    sw = w.sum()
    if sw <= 0:
        raise ValueError("similarity_matrix needs at least one valid point pair")
    mu_s = (w @ src) / sw
    mu_d = (w @ dst) / sw
    xs, xd = src - mu_s, dst - mu_d
    norm = np.sum(w * np.sum(xs * xs, axis=1))
    if norm <= 1e-300:
        a, b = 1.0, 0.0
    else:
        a = np.sum(w * (xs[:, 0] * xd[:, 0] + xs[:, 1] * xd[:, 1])) / norm
        b = np.sum(w * (xs[:, 0] * xd[:, 1] - xs[:, 1] * xd[:, 0])) / norm
    R = np.array([[a, -b], [b, a]])
    t = mu_d - R @ mu_s
    return np.hstack([R, t[:, None]])


def affine_matrix(src, dst):
    """Least-squares affine 2x3 matrix mapping ``src`` onto ``dst`` (at least 3 non-collinear points)."""
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    A = np.hstack([src, np.ones((len(src), 1))])
    M, *_ = np.linalg.lstsq(A, dst, rcond=None)
    return M.T


def apply_affine(M, points):
    """Apply a 2x3 affine (or similarity) matrix to ``(N, 2)`` points."""
    p = np.asarray(points, dtype=np.float64)
    return p @ M[:, :2].T + M[:, 2]


def invert_affine(M):
    """Inverse of a 2x3 affine matrix."""
    A = np.linalg.inv(M[:, :2])
    return np.hstack([A, (-A @ M[:, 2])[:, None]])


def compose_affine(M2, M1):
    """The 2x3 matrix of applying ``M1`` first, then ``M2``."""
    A = M2[:, :2] @ M1[:, :2]
    return np.hstack([A, (M2[:, :2] @ M1[:, 2] + M2[:, 2])[:, None]])


def similarity_params(M):
    """``(scale, angle_rad, tx, ty)`` of a similarity matrix."""
    return float(np.hypot(M[0, 0], M[1, 0])), float(np.arctan2(M[1, 0], M[0, 0])), float(M[0, 2]), float(M[1, 2])


def similarity_align(src, dst):
    """``src`` moved onto ``dst`` by the best similarity; returns ``(aligned, matrix)``."""
    M = similarity_matrix(src, dst)
    return apply_affine(M, src), M


def normalise_shape(shape):
    """Centre a shape on the origin and scale it to unit Frobenius norm."""
    s = np.asarray(shape, dtype=np.float64)
    c = s - s.mean(axis=0)
    n = np.linalg.norm(c)
    return c / n if n > 0 else c


def generalised_procrustes(shapes, max_iters=100, tol=1e-10):
    """Generalised Procrustes alignment of a set of shapes.

    Each shape is aligned by a similarity to the running mean; the mean is renormalised (centred,
    unit norm, orientation of the first shape) until it stops changing.

    Parameters
    ----------
    shapes : sequence of (N, 2) arrays
    max_iters : int
    tol : float
        Stop when the mean moves less than this (Frobenius norm).

    Returns
    -------
    aligned : (K, N, 2) ndarray
        The shapes in the mean's frame.
    mean : (N, 2) ndarray
        Centred, unit-norm mean shape.
    """
    X = np.asarray(shapes, dtype=np.float64)
    if X.ndim != 3 or X.shape[2] != 2 or len(X) == 0:
        raise ValueError(f"generalised_procrustes needs a (K, N, 2) stack of shapes, got {X.shape}")
    mean = normalise_shape(X[0])
    aligned = X.copy()
    for _ in range(max_iters):
        aligned = np.stack([similarity_align(s, mean)[0] for s in X])
        new = aligned.mean(axis=0)
        new = similarity_align(normalise_shape(new), mean)[0]
        new = normalise_shape(new)
        moved = np.linalg.norm(new - mean)
        mean = new
        if moved < tol:
            break
    aligned = np.stack([similarity_align(s, mean)[0] for s in X])
    return aligned, mean
