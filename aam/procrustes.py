"""Similarity transforms between point sets, and generalised Procrustes alignment (GPA).

This module is the workbench's one home for 2-D similarity alignment: the AAM's shape model and
training, the expression database and the weight solver all call it.

A 2-D similarity is stored as a 2x3 matrix ``[[a, -b, tx], [b, a, ty]]`` acting on (x, y) rows:
``y = x @ M[:, :2].T + M[:, 2]``. ``a = s cos(theta)``, ``b = s sin(theta)``; with the image's y
axis pointing down, a positive ``theta`` turns points clockwise as seen on screen. The functions
that estimate or apply one accept a single ``(N, 2)`` shape or a ``(K, N, 2)`` batch (matrices
``(K, 2, 3)``).

Two size normalisations are in use, and every function that normalises names the one it applies
(``size=``): ``"norm"`` (unit Frobenius norm of the centred shape, the AAM shape model's frame)
and ``"rms"`` (unit RMS distance of the points from their centroid, i.e. ``norm / sqrt(N)``, the
expression database's frame).
"""

import numpy as np

from .errors import ModelError

#: the size normalisations :func:`normalising_matrix` knows
SIZES = ("norm", "rms")


def similarity_matrix(src, dst, weights=None):
    """Least-squares similarity (rotation, uniform scale, translation) mapping ``src`` onto ``dst``.

    Parameters
    ----------
    src, dst : (N, 2) or (K, N, 2) array_like
        Corresponding points (broadcast over a leading batch axis); rows with a NaN in either are
        ignored.
    weights : (N,) or (K, N) array_like, optional
        Non-negative per-point weights.

    Returns
    -------
    numpy.ndarray
        ``(2, 3)`` (or ``(K, 2, 3)``) matrix ``M`` with ``dst ≈ src @ M[:, :2].T + M[:, 2]``. When
        the valid ``src`` points all coincide, rotation and scale are undefined and ``M`` is the
        translation taking their centroid onto ``dst``'s.

    Raises
    ------
    ValueError
        No point pair is valid (all NaN or zero weight).

    Examples
    --------
    >>> src = np.array([[0., 0.], [1., 0.], [0., 1.]])
    >>> M = similarity_matrix(src, 2 * src + 5)
    >>> np.allclose(apply_affine(M, src), 2 * src + 5)
    True
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    src, dst = np.broadcast_arrays(src, dst)
    if src.ndim not in (2, 3) or src.shape[-1] != 2:
        raise ValueError(f"similarity_matrix needs (N, 2) or (K, N, 2) points, got {src.shape}")
    if weights is None and src.ndim == 2 and len(src) and np.isfinite(src).all() and np.isfinite(dst).all():
        return _similarity_one(src, dst)
    ok = np.all(np.isfinite(src), axis=-1) & np.all(np.isfinite(dst), axis=-1)
    w = np.ones(src.shape[:-1]) if weights is None else np.broadcast_to(
        np.asarray(weights, dtype=np.float64), src.shape[:-1])
    w = np.where(ok, w, 0.0)
    src, dst = np.where(ok[..., None], src, 0.0), np.where(ok[..., None], dst, 0.0)
    sw = w.sum(axis=-1)
    if np.any(sw <= 0):
        raise ValueError("similarity_matrix needs at least one valid point pair")
    mu_s = np.einsum("...n,...nd->...d", w, src) / sw[..., None]
    mu_d = np.einsum("...n,...nd->...d", w, dst) / sw[..., None]
    xs, xd = src - mu_s[..., None, :], dst - mu_d[..., None, :]
    norm = np.einsum("...n,...n->...", w, np.sum(xs * xs, axis=-1))
    dot = np.einsum("...n,...n->...", w, xs[..., 0] * xd[..., 0] + xs[..., 1] * xd[..., 1])
    crs = np.einsum("...n,...n->...", w, xs[..., 0] * xd[..., 1] - xs[..., 1] * xd[..., 0])
    degenerate = norm <= 1e-300
    safe = np.where(degenerate, 1.0, norm)
    a = np.where(degenerate, 1.0, dot / safe)
    b = np.where(degenerate, 0.0, crs / safe)
    M = np.empty(src.shape[:-2] + (2, 3))
    M[..., 0, 0], M[..., 0, 1] = a, -b
    M[..., 1, 0], M[..., 1, 1] = b, a
    M[..., 0, 2] = mu_d[..., 0] - (a * mu_s[..., 0] - b * mu_s[..., 1])
    M[..., 1, 2] = mu_d[..., 1] - (b * mu_s[..., 0] + a * mu_s[..., 1])
    return M


def _similarity_one(src, dst):
    """:func:`similarity_matrix` of one finite, unweighted ``(N, 2)`` pair, in a few numpy calls.

    The general path's masks and einsums cost about 0.2 ms per call whatever the size; a fit
    calls this several times per image.
    """
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    xs, xd = src - mu_s, dst - mu_d
    norm = float(np.vdot(xs, xs))
    if norm <= 1e-300:
        a, b = 1.0, 0.0
    else:
        a = float(np.vdot(xs, xd)) / norm
        b = float(xs[:, 0] @ xd[:, 1] - xs[:, 1] @ xd[:, 0]) / norm
    return np.array([[a, -b, mu_d[0] - (a * mu_s[0] - b * mu_s[1])],
                     [b, a, mu_d[1] - (b * mu_s[0] + a * mu_s[1])]])


def affine_matrix(src, dst):
    """Least-squares affine 2x3 matrix mapping ``src`` onto ``dst`` (at least 3 non-collinear points)."""
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    A = np.hstack([src, np.ones((len(src), 1))])
    M, *_ = np.linalg.lstsq(A, dst, rcond=None)
    return M.T


def apply_affine(M, points):
    """Apply a 2x3 affine (or similarity) matrix to ``(..., N, 2)`` points.

    ``M`` may be one ``(2, 3)`` matrix (applied to every shape) or a ``(K, 2, 3)`` batch matching
    ``(K, N, 2)`` points.
    """
    p = np.asarray(points, dtype=np.float64)
    M = np.asarray(M, dtype=np.float64)
    if M.ndim == 2:
        return p @ M[:, :2].T + M[:, 2]
    return p @ np.swapaxes(M[..., :2], -1, -2) + M[..., None, :, 2]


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
    """``src`` moved onto ``dst`` by the best similarity (:func:`similarity_matrix`).

    Parameters
    ----------
    src, dst : (N, 2) or (K, N, 2) array_like
        Broadcast over a leading batch axis.

    Returns
    -------
    aligned : ndarray, the broadcast shape of ``src`` and ``dst``
    matrix : (2, 3) or (K, 2, 3) ndarray
    """
    M = similarity_matrix(src, dst)
    src = np.broadcast_to(np.asarray(src, dtype=np.float64), np.broadcast_shapes(np.shape(src), np.shape(dst)))
    return apply_affine(M, src), M


def normalising_matrix(shape, size="norm"):
    """The similarity (translation and uniform scale, no rotation) that normalises ``shape``.

    Parameters
    ----------
    shape : (N, 2) array_like
    size : {"norm", "rms"}
        ``"norm"``: the centred shape gets unit Frobenius norm; ``"rms"``: its points get unit RMS
        distance from the centroid (``"norm"`` times ``sqrt(N)``).

    Returns
    -------
    (2, 3) ndarray
        ``apply_affine(M, shape)`` is centred on the origin with unit size.

    Raises
    ------
    aam.errors.ModelError
        The points all coincide (no size to normalise).
    """
    if size not in SIZES:
        raise ValueError(f"size must be one of {SIZES}, got {size!r}")
    s = np.asarray(shape, dtype=np.float64)
    if s.ndim != 2 or s.shape[1] != 2:
        raise ValueError(f"expected an (N, 2) shape, got {s.shape}")
    m = s.mean(axis=0)
    n = np.linalg.norm(s - m)
    if size == "rms":
        n /= np.sqrt(len(s))
    if not n > 1e-300:
        raise ModelError("cannot normalise a shape whose points all coincide")
    k = 1.0 / n
    return np.array([[k, 0.0, -k * m[0]], [0.0, k, -k * m[1]]])


def normalise_shape(shape, size="norm"):
    """Centre a shape on the origin and scale it to unit size (see :func:`normalising_matrix`)."""
    return apply_affine(normalising_matrix(shape, size), shape)


def generalised_procrustes(shapes, max_iters=100, tol=1e-10, size="norm"):
    """Generalised Procrustes alignment of a set of shapes.

    Each shape is aligned by a similarity to the running mean; the mean is renormalised (centred,
    unit size, orientation tied to the first shape) until it stops changing.

    Parameters
    ----------
    shapes : sequence of (N, 2) arrays
    max_iters : int
    tol : float
        Stop when the mean moves less than this (Frobenius norm, in units of the normalised size).
    size : {"norm", "rms"}
        The mean's size normalisation (:func:`normalising_matrix`).

    Returns
    -------
    aligned : (K, N, 2) ndarray
        The shapes in the mean's frame.
    mean : (N, 2) ndarray
        Centred mean shape of unit ``size``.

    Raises
    ------
    ValueError
        ``shapes`` is not a non-empty ``(K, N, 2)`` stack.
    aam.errors.ModelError
        The first shape's points all coincide.
    """
    X = np.asarray(shapes, dtype=np.float64)
    if X.ndim != 3 or X.shape[2] != 2 or len(X) == 0:
        raise ValueError(f"generalised_procrustes needs a (K, N, 2) stack of shapes, got {X.shape}")
    mean = normalise_shape(X[0], size)
    for _ in range(max_iters):
        aligned = similarity_align(X, mean)[0]
        new = normalise_shape(aligned.mean(axis=0), size)
        # keep the mean's orientation tied to the previous one (the gauge), then renormalise
        new = normalise_shape(similarity_align(new, mean)[0], size)
        moved = np.linalg.norm(new - mean)
        mean = new
        if moved < tol:
            break
    return similarity_align(X, mean)[0], mean
