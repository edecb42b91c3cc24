"""Appearance PCA over a Dask array (aam.appearance_pca_dask): the modes of the exact path, bounded memory."""

import numpy as np
import pytest

from aam.appearance_model import build_appearance_model
from aam.appearance_pca_dask import DiskRows, build_appearance_model_dask, pca_rows
from aam.errors import ModelError
from aam.metrics import nme
from aam.start_shapes import perturbed_start
from aam.templates import IBUG68
from aam.training import train_aam
from tests.aam import synthetic


def low_rank(n=300, d=800, seed=0):
    rng = np.random.default_rng(seed)
    X = (rng.standard_normal((n, 25)) * np.linspace(10, 1, 25)) @ rng.standard_normal((25, d))
    return (X + 0.05 * rng.standard_normal((n, d)) + 3).astype(np.float32)


def test_disk_rows_pca_matches_the_exact_pca():
    X = low_rank()
    rows = DiskRows(*X.shape)
    for i, v in enumerate(X):
        rows[i] = v
    try:
        exact = build_appearance_model(X.copy(), n_components=15)
        for block_rows in (40, 7):  # 8 blocks; 43 (an odd count: the pairwise sums leave one over)
            approx = build_appearance_model_dask(rows, n_components=15, block_rows=block_rows)
            np.testing.assert_allclose(approx.mean, exact.mean, atol=1e-4)
            np.testing.assert_allclose(approx.eigenvalues, exact.eigenvalues, rtol=1e-4)
            # the same modes (up to sign), orthonormal
            np.testing.assert_allclose(np.abs(np.sum(approx.components * exact.components, axis=1)), 1, atol=1e-4)
            np.testing.assert_allclose(approx.components @ approx.components.T, np.eye(15), atol=1e-5)
    finally:
        rows.close()
    small = low_rank(200, 300)
    assert build_appearance_model_dask(small, variance=0.95, block_rows=64).n_components == \
        build_appearance_model(small.copy(), variance=0.95).n_components
    with pytest.raises(ModelError, match="in order"):
        DiskRows(3, 4)[1] = np.zeros(4)
    with pytest.raises(ModelError, match="appearance_pca"):
        pca_rows("svd", 3, [4])


def test_training_on_the_dask_path_fits_as_well_as_the_exact_path():
    images, shapes = synthetic.dataset(18, seed=3)
    kw = dict(diagonal=60, scales=(1.0,), n_shape=(4,), n_appearance=(8,))
    exact = train_aam(images[:14], shapes[:14], IBUG68, appearance_pca="exact", **kw)
    dasky = train_aam(images[:14], shapes[:14], IBUG68, appearance_pca="dask", **kw)
    for a, b in zip(exact.levels, dasky.levels):
        np.testing.assert_allclose(b.appearance.eigenvalues, a.appearance.eigenvalues, rtol=1e-3)
    errs = {}
    for name, model in (("exact", exact), ("dask", dasky)):
        errs[name] = np.mean([nme(model.fit(img, perturbed_start(model.reference_shape, gt, seed=i), fitter="fast").shape,
                                  gt, IBUG68) for i, (img, gt) in enumerate(zip(images[14:], shapes[14:]))])
    assert errs["dask"] <= errs["exact"] * 1.02 + 1e-4
