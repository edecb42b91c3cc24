"""Appearance PCA of training sets larger than memory: rows on disk, compressed SVD over a Dask array.

:func:`aam.training.train_aam` with ``appearance_pca="dask"`` (or ``"auto"`` when the
appearance matrices would pass :data:`MEMORY_BUDGET_BYTES`) streams each warped appearance
vector into a :class:`DiskRows` file instead of an in-memory matrix; :func:`build_appearance_model_dask`
then reads it back in row blocks as a :mod:`dask.array` and computes

* the mean and the total variance in one pass;
* the leading modes of the centred rows by a randomised SVD with power iterations (Halko et al.
  2011), a few more passes over the blocks, each its own :func:`dask.compute`.

Only a few blocks (:data:`BLOCK_BYTES` each) and the ``(n, q)`` / ``(d, q)`` factors of the
sketch are in memory at a time, so the client's memory stays bounded whatever the number of
images but for those factors (``q`` = modes + :data:`OVERSAMPLE`: 1.4 MB per 1,000 images).
(:func:`dask.array.linalg.svd_compressed` computes the same in one graph, which keeps each block
in memory until its last use: the peak grew by 0.7 of every added MB of rows.) Small sets keep the exact
path (:func:`aam.appearance_model.build_appearance_model`). Dask is the optional ``[cluster]``
extra; without it :class:`~aam.errors.ClusterError` says how to install it.
"""

import os
import tempfile

import numpy as np

from .appearance_model import AppearanceModel
from .errors import ClusterError, ModelError

#: ``"auto"`` uses this path when the appearance matrices of all levels would exceed this many bytes
MEMORY_BUDGET_BYTES = 1_500_000_000
#: Bytes per row block of the Dask array
BLOCK_BYTES = 64 << 20
#: Extra random directions of the sketch, and power iterations
OVERSAMPLE = 20
POWER_ITERATIONS = 2


def dask_available():
    """Whether :mod:`dask.array` can be imported."""
    try:
        import dask.array  # noqa: F401
    except ModuleNotFoundError as e:
        if not (e.name or "").startswith("dask"):
            raise
        return False
    return True


def _require_dask_array():
    try:
        import dask.array as da
    except ModuleNotFoundError as e:
        if not (e.name or "").startswith("dask"):
            raise
        raise ClusterError("appearance_pca='dask' needs Dask: pip install 'aam-workbench[cluster]'") from None
    return da


class DiskRows:
    """A ``(n, d)`` float32 matrix written row by row to a temporary file (``rows[i] = vector``, in order).

    Parameters
    ----------
    n, d : int
        Rows and columns.
    folder : str, optional
        Where the file goes (default: the system's temporary folder; ``$AAM_WORKBENCH_TMP``
        overrides it). It is deleted by :meth:`close` (and by the garbage collector).
    """

    def __init__(self, n, d, folder=None):
        self.shape = (int(n), int(d))
        self.dtype = np.dtype(np.float32)
        folder = folder or os.environ.get("AAM_WORKBENCH_TMP") or None
        fd, self.path = tempfile.mkstemp(prefix="aam-appearance-", suffix=".f32", dir=folder)
        self._f = os.fdopen(fd, "wb")
        self._next = 0

    def __len__(self):
        return self.shape[0]

    def __setitem__(self, i, vector):
        if i != self._next:
            raise ModelError(f"appearance rows must be written in order (row {i}, expected {self._next})")
        v = np.ascontiguousarray(vector, dtype=np.float32).reshape(-1)
        if v.size != self.shape[1]:
            raise ModelError(f"appearance row {i} has {v.size} values, expected {self.shape[1]}")
        self._f.write(v.tobytes())
        self._next += 1

    def block(self, start, stop):
        """Rows ``start:stop`` read from the file (a fresh array; nothing stays mapped)."""
        self._f.flush()
        d = self.shape[1]
        return np.fromfile(self.path, dtype=np.float32, count=(stop - start) * d,
                           offset=start * d * 4).reshape(stop - start, d)

    def to_dask(self, block_rows=None):
        """The rows as a :mod:`dask.array` of row blocks read lazily from the file."""
        da = _require_dask_array()
        import dask

        if self._next != self.shape[0]:
            raise ModelError(f"only {self._next} of {self.shape[0]} appearance rows were written")
        self._f.flush()
        n, d = self.shape
        step = int(block_rows or max(1, BLOCK_BYTES // (4 * d)))
        blocks = [da.from_delayed(dask.delayed(self.block)(a, min(a + step, n)), shape=(min(a + step, n) - a, d),
                                  dtype=np.float32) for a in range(0, n, step)]
        return da.concatenate(blocks, axis=0)

    def close(self):
        """Delete the file."""
        if not self._f.closed:
            self._f.close()
        try:
            os.remove(self.path)
        except FileNotFoundError:
            pass

    def __del__(self):
        self.close()


def pca_rows(mode, n, dims):
    """The appearance row stores of one training run, one per level (:func:`aam.training.train_aam`'s hook).

    Parameters
    ----------
    mode : {"auto", "exact", "dask"}
        See :func:`aam.training.train_aam` ``appearance_pca``.
    n : int
        Rows (training images, mirrored copies included).
    dims : sequence of int
        Columns of each level.

    Returns
    -------
    list
        In-memory float32 arrays (exact path) or :class:`DiskRows`.

    Raises
    ------
    ModelError
        Unknown ``mode``.
    ClusterError
        ``"dask"`` without Dask installed.
    """
    if mode not in ("auto", "exact", "dask"):
        raise ModelError(f"appearance_pca must be 'auto', 'exact' or 'dask', got {mode!r}")
    if mode == "auto":
        mode = "dask" if 4 * n * sum(dims) > MEMORY_BUDGET_BYTES and dask_available() else "exact"
    if mode == "exact":
        return [np.empty((n, d), dtype=np.float32) for d in dims]
    _require_dask_array()
    return [DiskRows(n, d) for d in dims]


def _pass(X, per_block, how):
    """One pass over the row blocks of ``X``: ``per_block(block, start, stop)`` for each, stacked or summed.

    Each pass is its own :func:`dask.compute` (threads), so a block read from the file is dropped
    once its result is made, and a sum is a tree of pairwise sums (each part dropped once added):
    only a few blocks and parts are in memory whatever the number of rows. (One graph for every
    pass would keep each block until its last use, in the last pass.)

    Parameters
    ----------
    X : dask.array.Array
    per_block : callable
    how : {"stack", "sum"}
        ``"stack"``: the results one under the other (:func:`numpy.vstack`); ``"sum"``: their sum.
    """
    import dask

    starts = np.cumsum((0,) + X.chunks[0])
    parts = [dask.delayed(per_block)(X[a:b], int(a), int(b)) for a, b in zip(starts[:-1], starts[1:])]
    if how == "stack":
        out = dask.delayed(np.vstack)(parts)
    else:
        while len(parts) > 1:
            parts = [dask.delayed(np.add)(parts[i], parts[i + 1]) if i + 1 < len(parts) else parts[i]
                     for i in range(0, len(parts), 2)]
        out = parts[0]
    with dask.config.set(scheduler="threads"):
        return out.compute()


def build_appearance_model_dask(rows, n_components=None, variance=None, seed=0, block_rows=None):
    """PCA of ``rows`` (a :class:`DiskRows` or an in-memory array) with bounded memory.

    A randomised SVD (Halko, Martinsson & Tropp 2011, Algorithm 4.4: a Gaussian sketch,
    :data:`POWER_ITERATIONS` power iterations with re-orthonormalisation, :data:`OVERSAMPLE`
    extra directions) of the centred rows, made of separate passes over the row blocks (the mean
    and total variance, then each product with the rows); between passes only the ``(n, q)``
    and ``(d, q)`` factors stay in memory (``q`` = modes + oversampling), not the rows.

    Parameters
    ----------
    rows : DiskRows or (n, D) array
    n_components : int, optional
        Keep at most this many modes (default: up to ``min(n - 1, 300)``).
    variance : float, optional
        Or the fewest modes explaining this fraction of the total variance (computed exactly in
        the first pass).
    seed : int
        Seed of the random sketch.
    block_rows : int, optional
        Rows per block (default: :data:`BLOCK_BYTES` per block).

    Returns
    -------
    aam.appearance_model.AppearanceModel
        Same layout as :func:`aam.appearance_model.build_appearance_model` (orthonormal float32
        rows, eigenvalues = squared singular values / (n - 1)).
    """
    da = _require_dask_array()

    X = rows.to_dask(block_rows) if isinstance(rows, DiskRows) else da.from_array(
        np.asarray(rows, dtype=np.float32), chunks=(int(block_rows or max(1, BLOCK_BYTES // (4 * rows.shape[1]))), -1))
    n, d = X.shape
    k_max = n - 1 if n > 1 else 0
    if n_components is not None:
        k_max = min(k_max, int(n_components))
    elif variance is None:
        k_max = min(k_max, 300)
    k_max = min(k_max, d)

    def moments(blk, a, b):  # the column sums, then the sum of squares, in one vector
        blk = np.asarray(blk, dtype=np.float64)
        return np.append(blk.sum(axis=0), np.einsum("ij,ij->", blk, blk))

    sums = _pass(X, moments, "sum")
    mean = sums[:d] / max(n, 1)
    sq = sums[d]
    mean32 = mean.astype(np.float32)
    if k_max <= 0:
        return AppearanceModel(mean32, np.zeros((0, d), np.float32), np.zeros(0))
    total = max(float(sq) - n * float(mean @ mean), 0.0)  # sum of squared centred norms
    q = min(k_max if variance is None else min(n - 1, d, 500), n - 1, d)
    width = min(q + OVERSAMPLE, n, d)

    def centred(blk):
        return np.asarray(blk, dtype=np.float64) - mean

    def times(right):  # (X - mean) @ right, (n, width)
        return _pass(X, lambda blk, a, b: centred(blk) @ right, "stack")

    def transposed_times(left):  # (X - mean).T @ left, (d, width)
        return _pass(X, lambda blk, a, b: centred(blk).T @ left[a:b], "sum")

    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(times(rng.standard_normal((d, width))))
    for _ in range(POWER_ITERATIONS):
        Z, _ = np.linalg.qr(transposed_times(Q))
        Q, _ = np.linalg.qr(times(Z))
    B = transposed_times(Q).T  # Q.T @ (X - mean), (width, d)
    _, s, vt = np.linalg.svd(B, full_matrices=False)
    s, vt = s[:q], vt[:q]
    ev = s ** 2
    k = min(q, k_max)
    if variance is not None and total > 0:
        k = min(int(np.searchsorted(np.cumsum(ev) / total, variance) + 1), len(ev))
    comps = np.asarray(vt[:k], dtype=np.float64)
    qc, _ = np.linalg.qr(comps.T)
    qc *= np.sign(np.sum(qc * comps.T, axis=0))
    return AppearanceModel(mean32, qc.T.astype(np.float32), ev[:k] / max(n - 1, 1))
