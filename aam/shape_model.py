"""Point distribution model: GPA-aligned PCA shape modes plus an orthonormal similarity basis.

A shape instance in the model's frame is ``s = mean + U @ p`` (shapes flattened as
``x0, y0, x1, y1, ...``), where the columns of ``U`` are the four similarity directions of the
mean (scale-rotation ``a``, ``b`` and the two translations) followed by the PCA modes. All columns
are orthonormal, so projecting a shape is one matrix product: ``p = U.T @ (s - mean)``
(Matthews & Baker 2004, "global shape normalising transform").
"""

from dataclasses import dataclass

import numpy as np

from .procrustes import generalised_procrustes, similarity_align

N_SIMILARITY = 4


def similarity_basis(mean):
    """The ``(2N, 4)`` orthonormal basis of the similarity transforms of ``mean`` (flattened)."""
    m = np.asarray(mean, dtype=np.float64)
    c = m - m.mean(axis=0)
    n = len(m)
    b = np.zeros((2 * n, 4))
    b[:, 0] = c.reshape(-1)
    b[:, 1] = np.column_stack([-c[:, 1], c[:, 0]]).reshape(-1)
    b[0::2, 2] = 1.0
    b[1::2, 3] = 1.0
    q, _ = np.linalg.qr(b)
    # Keep each direction's sign as constructed, so parameters have a stable meaning.
    q *= np.sign(np.sum(q * b, axis=0))
    return q


@dataclass
class ShapeModel:
    """PCA shape model.

    Attributes
    ----------
    mean : (N, 2) ndarray
        Mean shape, in the frame the model was built in (the AAM's reference frame).
    components : (n, 2N) ndarray
        Orthonormal shape modes, orthogonal to the similarity basis of ``mean``.
    eigenvalues : (n,) ndarray
        Variance of the training shapes along each mode (reference-frame pixels squared).
    """

    mean: np.ndarray
    components: np.ndarray
    eigenvalues: np.ndarray

    def __post_init__(self):
        self.mean = np.asarray(self.mean, dtype=np.float64)
        self.similarity = similarity_basis(self.mean)
        self.basis = np.hstack([self.similarity, np.asarray(self.components, dtype=np.float64).T])

    @property
    def n_points(self):
        """Number of landmarks."""
        return len(self.mean)

    @property
    def n_components(self):
        """Number of PCA shape modes (excluding the similarity)."""
        return len(self.components)

    @property
    def n_parameters(self):
        """Similarity (4) plus shape modes."""
        return self.basis.shape[1]

    def instance(self, params):
        """Shape ``mean + basis @ params`` as ``(N, 2)``; ``params`` may be shorter (rest zero)."""
        p = np.zeros(self.n_parameters)
        p[: len(params)] = params
        return self.mean + (self.basis @ p).reshape(-1, 2)

    def project(self, shape):
        """Parameters (similarity then modes) of the closest model shape to ``shape``."""
        return self.basis.T @ (np.asarray(shape, dtype=np.float64) - self.mean).reshape(-1)

    def mode_instance(self, mode_weights_std):
        """The mean deformed by modes given in standard deviations (for mode explorers)."""
        w = np.zeros(self.n_components)
        w[: len(mode_weights_std)] = mode_weights_std
        w = w * np.sqrt(self.eigenvalues)
        return self.mean + (self.components.T @ w).reshape(-1, 2)

    def truncated(self, n_components):
        """A copy keeping only the first ``n_components`` modes."""
        k = min(int(n_components), self.n_components)
        return ShapeModel(self.mean.copy(), self.components[:k].copy(), self.eigenvalues[:k].copy())


def build_shape_model(shapes, reference_shape, max_components=None, variance=None):
    """Build a :class:`ShapeModel` in the frame of ``reference_shape``.

    Parameters
    ----------
    shapes : sequence of (N, 2) arrays
        Training shapes in any pose and scale.
    reference_shape : (N, 2) array
        Defines the frame (scale, position, orientation) of the model's mean.
    max_components : int, optional
        Keep at most this many modes.
    variance : float, optional
        Or keep the fewest modes explaining this fraction of the variance (0-1].

    Returns
    -------
    ShapeModel
    """
    aligned, mean = generalised_procrustes(shapes)
    mean_ref, _ = similarity_align(mean, reference_shape)
    aligned = np.stack([similarity_align(s, mean_ref)[0] for s in aligned])
    X = (aligned - mean_ref).reshape(len(aligned), -1)
    sim = similarity_basis(mean_ref)
    X = X - (X @ sim) @ sim.T  # residual pose left by alignment is not shape variation
    _, sv, vt = np.linalg.svd(X, full_matrices=False)
    ev = sv ** 2 / max(len(X) - 1, 1)
    keep = ev > ev[0] * 1e-10 if len(ev) and ev[0] > 0 else np.zeros(len(ev), bool)
    vt, ev = vt[keep], ev[keep]
    k = len(ev)
    if variance is not None and k:
        k = int(np.searchsorted(np.cumsum(ev) / ev.sum(), variance) + 1)
    if max_components is not None:
        k = min(k, int(max_components))
    return ShapeModel(mean_ref, vt[:k], ev[:k])
