"""PCA appearance model over warped feature vectors.

For up to a few thousand images the exact eigen-decomposition of the Gram matrix is fastest;
beyond that a randomised SVD (Halko et al. 2011) keeps time linear in the number of images.
"""

from dataclasses import dataclass

import numpy as np


@dataclass
class AppearanceModel:
    """Mean and orthonormal modes of appearance vectors (pixels x channels, flattened pixel-major).

    Attributes
    ----------
    mean : (D,) float32
    components : (m, D) float32, orthonormal rows
    eigenvalues : (m,) float64
    """

    mean: np.ndarray
    components: np.ndarray
    eigenvalues: np.ndarray

    @property
    def n_components(self):
        """Number of appearance modes."""
        return len(self.components)

    def project(self, vector):
        """Appearance parameters of a vector."""
        return self.components @ (np.asarray(vector, dtype=np.float32) - self.mean)

    def instance(self, params):
        """Appearance vector ``mean + components.T @ params`` (params may be shorter)."""
        p = np.zeros(self.n_components, dtype=np.float32)
        p[: len(params)] = params
        return self.mean + self.components.T @ p

    def reconstruction_error(self, vector):
        """Squared norm of the part of ``vector`` the model cannot explain."""
        v = np.asarray(vector, dtype=np.float32) - self.mean
        c = self.components @ v
        return float(v @ v - c @ c)


def build_appearance_model(X, n_components=None, variance=None, seed=0):
    """PCA of the rows of ``X`` (images x features).

    Parameters
    ----------
    X : (n, D) float32 array
        One appearance vector per training image. Modified in place (centred) to save memory.
    n_components : int, optional
        Keep at most this many modes.
    variance : float, optional
        Or the fewest modes explaining this fraction of the variance.
    """
    X = np.asarray(X, dtype=np.float32)
    mean = X.mean(axis=0)
    X -= mean
    n = len(X)
    k_max = n - 1 if n > 1 else 0
    if n_components is not None:
        k_max = min(k_max, int(n_components))
    if k_max <= 0:
        return AppearanceModel(mean, np.zeros((0, X.shape[1]), np.float32), np.zeros(0))
    if n <= 3000 or variance is not None:
        G = (X @ X.T).astype(np.float64)
        ev, V = np.linalg.eigh(G)
        order = np.argsort(ev)[::-1]
        ev, V = ev[order], V[:, order]
        keep = ev > max(ev[0], 1e-30) * 1e-9
        ev, V = ev[keep], V[:, keep]
        k = len(ev)
        if variance is not None:
            k = int(np.searchsorted(np.cumsum(ev) / ev.sum(), variance) + 1)
        k = min(k, k_max)
        comps = (V[:, :k].T.astype(np.float32) @ X) / np.sqrt(ev[:k]).astype(np.float32)[:, None]
        eig = ev[:k] / max(n - 1, 1)
    else:
        rng = np.random.default_rng(seed)
        q = min(k_max + 20, n)
        Y = X.T @ rng.standard_normal((n, q)).astype(np.float32)  # (D, q)
        for _ in range(2):
            Y, _ = np.linalg.qr(Y)
            Y = X.T @ (X @ Y)
        Q, _ = np.linalg.qr(Y)
        B = X @ Q  # (n, q)
        _, s, vt = np.linalg.svd(B, full_matrices=False)
        comps = (vt[:k_max] @ Q.T).astype(np.float32)
        eig = (s[:k_max] ** 2) / max(n - 1, 1)
    # Re-orthonormalise in float64 then store float32 (fitters project with these rows).
    qc, _ = np.linalg.qr(comps.astype(np.float64).T)
    qc *= np.sign(np.sum(qc * comps.T, axis=0))
    return AppearanceModel(mean.astype(np.float32), qc.T.astype(np.float32), np.asarray(eig, dtype=np.float64))
