"""aam.procrustes, the one home of similarity alignment: batches, size normalisations, degenerate shapes."""

import numpy as np
import pytest

from aam.errors import ModelError
from aam.procrustes import (apply_affine, generalised_procrustes, normalise_shape, normalising_matrix,
                            similarity_align, similarity_matrix, similarity_params)
from aam.templates import IBUG68


def _posed(shape, scale, angle_deg, t):
    a = np.radians(angle_deg)
    R = scale * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    return shape @ R.T + t


def test_batched_similarity_equals_one_shape_at_a_time():
    rng = np.random.default_rng(0)
    base = IBUG68.mean_shape
    X = np.stack([_posed(base + rng.normal(0, 0.01, base.shape), rng.uniform(50, 200), rng.uniform(-40, 40),
                         rng.uniform(0, 300, 2)) for _ in range(6)])
    M = similarity_matrix(X, base)
    assert M.shape == (6, 2, 3)
    for k in range(6):
        np.testing.assert_allclose(M[k], similarity_matrix(X[k], base), atol=1e-12)
    aligned, M2 = similarity_align(X, base)
    np.testing.assert_allclose(M2, M)
    np.testing.assert_allclose(aligned, apply_affine(M, X), atol=1e-12)
    assert np.abs(aligned - base).max() < 0.05


def test_similarity_recovers_a_known_pose():
    base = IBUG68.mean_shape * 100
    moved = _posed(base, 1.7, 25.0, [40.0, -12.0])
    s, theta, tx, ty = similarity_params(similarity_matrix(base, moved))
    assert s == pytest.approx(1.7) and np.degrees(theta) == pytest.approx(25.0)
    assert (tx, ty) == pytest.approx((40.0, -12.0))


def test_size_normalisations_and_coincident_points():
    rng = np.random.default_rng(1)
    s = rng.normal(size=(30, 2)) * 40 + 200
    n = normalise_shape(s)
    r = normalise_shape(s, size="rms")
    np.testing.assert_allclose(n.mean(0), 0, atol=1e-12)
    assert np.linalg.norm(n) == pytest.approx(1.0)
    assert np.sqrt(np.mean(np.sum(r ** 2, 1))) == pytest.approx(1.0)
    np.testing.assert_allclose(r, n * np.sqrt(30), atol=1e-12)
    with pytest.raises(ModelError, match="coincide"):
        normalising_matrix(np.ones((5, 2)))
    with pytest.raises(ModelError, match="coincide"):
        generalised_procrustes(np.ones((3, 5, 2)))
    with pytest.raises(ValueError, match="size"):
        normalising_matrix(s, size="unit")


def test_gpa_sizes_are_one_alignment_at_two_scales():
    rng = np.random.default_rng(2)
    base = IBUG68.mean_shape
    shapes = [_posed(base + rng.normal(0, 0.02, base.shape), rng.uniform(50, 200), rng.uniform(-40, 40),
                     rng.uniform(0, 300, 2)) for _ in range(12)]
    a_n, m_n = generalised_procrustes(shapes)
    a_r, m_r = generalised_procrustes(shapes, size="rms")
    k = np.sqrt(len(base))
    np.testing.assert_allclose(m_r, m_n * k, atol=1e-9)
    np.testing.assert_allclose(a_r, a_n * k, atol=1e-9)
