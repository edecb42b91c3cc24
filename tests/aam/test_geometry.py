"""Procrustes, shape model and piecewise-affine warp against their definitions."""

import numpy as np
import pytest

from aam.procrustes import (apply_affine, compose_affine, generalised_procrustes, invert_affine, similarity_matrix,
                            similarity_params)
from aam.shape_model import build_shape_model, similarity_basis
from aam.templates import IBUG68
from aam.warp import PiecewiseAffineWarp


def _sim(scale, deg, tx, ty):
    a = np.deg2rad(deg)
    return np.array([[scale * np.cos(a), -scale * np.sin(a), tx], [scale * np.sin(a), scale * np.cos(a), ty]])


def test_similarity_recovers_known_transform():
    src = IBUG68.mean_shape * 50
    M = _sim(1.7, 23.0, 10.0, -4.0)
    est = similarity_matrix(src, apply_affine(M, src))
    assert np.allclose(est, M, atol=1e-10)
    s, ang, tx, ty = similarity_params(est)
    assert s == pytest.approx(1.7) and np.rad2deg(ang) == pytest.approx(23.0)
    assert np.allclose(compose_affine(invert_affine(M), M), [[1, 0, 0], [0, 1, 0]], atol=1e-12)


def test_gpa_invariants():
    rng = np.random.default_rng(0)
    base = IBUG68.mean_shape
    shapes = [apply_affine(_sim(rng.uniform(50, 200), rng.uniform(-40, 40), *rng.uniform(0, 300, 2)),
                           base + rng.normal(0, 0.02, base.shape)) for _ in range(30)]
    aligned, mean = generalised_procrustes(shapes)
    assert np.allclose(mean.mean(axis=0), 0, atol=1e-9)
    assert np.linalg.norm(mean) == pytest.approx(1.0)
    # Aligned shapes no longer carry the pose: all are close to the mean.
    assert max(np.linalg.norm(a - mean) for a in aligned) < 0.2
    # Re-posing the inputs does not change the aligned result.
    moved = [apply_affine(_sim(3.0, 70.0, -50, 20), s) for s in shapes]
    aligned2, mean2 = generalised_procrustes(moved)
    M = similarity_matrix(mean2, mean)
    assert np.allclose(apply_affine(M, mean2), mean, atol=1e-8)


def test_shape_model_basis_is_orthonormal_and_projects_exactly():
    rng = np.random.default_rng(1)
    base = IBUG68.mean_shape * 60 + 80
    shapes = [base + rng.normal(0, 2, base.shape) for _ in range(40)]
    sm = build_shape_model(shapes, base, max_components=10)
    B = sm.basis
    assert np.allclose(B.T @ B, np.eye(B.shape[1]), atol=1e-10)
    p = rng.normal(0, 3, sm.n_parameters)
    assert np.allclose(sm.project(sm.instance(p)), p, atol=1e-9)
    # Any similarity of the mean lies (to first order, exactly for a-b-t) in the similarity span.
    moved = apply_affine(_sim(1.1, 5.0, 3.0, -2.0), sm.mean)
    resid = (moved - sm.mean).reshape(-1)
    S = similarity_basis(sm.mean)
    assert np.linalg.norm(resid - S @ (S.T @ resid)) < 1e-8 * np.linalg.norm(resid)
    assert np.all(np.diff(sm.eigenvalues) <= 1e-12)


def test_warp_matches_brute_force_reference():
    rng = np.random.default_rng(2)
    ref = IBUG68.mean_shape * 40 + 60
    warp = PiecewiseAffineWarp(ref, (120, 120))
    target = apply_affine(_sim(1.3, 12.0, 20.0, 15.0), ref) + rng.normal(0, 1.0, ref.shape)
    image = rng.random((220, 220)).astype(np.float32)
    got = warp.warp(image, target)[:, 0]
    # Brute force: for each frame pixel, find its triangle by barycentric test, map with that
    # triangle's affine transform, sample bilinearly by hand.
    checked = 0
    for k in rng.choice(warp.n_pixels, 300, replace=False):
        x, y = warp.pixels[k]
        for tri in warp.triangles:
            a, b, c = ref[tri]
            T = np.array([[b[0] - a[0], c[0] - a[0]], [b[1] - a[1], c[1] - a[1]]])
            l1, l2 = np.linalg.solve(T, [x - a[0], y - a[1]])
            if l1 >= -1e-9 and l2 >= -1e-9 and l1 + l2 <= 1 + 1e-9:
                ta, tb, tc = target[tri]
                sx, sy = ta + l1 * (tb - ta) + l2 * (tc - ta)
                x0, y0 = int(np.floor(sx)), int(np.floor(sy))
                fx, fy = sx - x0, sy - y0
                v = (image[y0, x0] * (1 - fx) * (1 - fy) + image[y0, x0 + 1] * fx * (1 - fy)
                     + image[y0 + 1, x0] * (1 - fx) * fy + image[y0 + 1, x0 + 1] * fx * fy)
                assert got[k] == pytest.approx(v, abs=2e-3)  # cv2.remap uses 5-bit sub-pixel weights
                checked += 1
                break
    assert checked == 300


def test_warp_identity_and_composition():
    ref = IBUG68.mean_shape * 40 + 60
    warp = PiecewiseAffineWarp(ref, (120, 120))
    assert np.allclose(warp.source_points(ref), warp.pixels)
    M = _sim(0.8, -20.0, 5.0, 7.0)
    # For a global similarity every triangle's affine map is that similarity.
    assert np.allclose(warp.compose(apply_affine(M, ref), ref + 1.5), apply_affine(M, ref + 1.5), atol=1e-9)


def test_masked_gradient_of_a_ramp_is_exact():
    ref = IBUG68.mean_shape * 40 + 60
    warp = PiecewiseAffineWarp(ref, (120, 120))
    v = 2.0 * warp.pixels[:, 0] - 3.0 * warp.pixels[:, 1]
    gx, gy = warp.gradient(v)
    assert np.allclose(gx, 2.0) and np.allclose(gy, -3.0)


def test_delaunay_drops_slivers_but_covers_every_point():
    """A chin point just inside the line of its neighbours makes a sliver: left out, no point orphaned."""
    from aam.warp import PiecewiseAffineWarp, delaunay_triangles

    def aspects(pts, tri):
        p = pts[tri]
        cross = (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 1, 1] - p[:, 0, 1]) * (p[:, 2, 0] - p[:, 0, 0])
        longest2 = np.max([np.sum((p[:, a] - p[:, b]) ** 2, axis=1) for a, b in ((0, 1), (1, 2), (2, 0))], axis=0)
        return cross / longest2

    pts = IBUG68.mean_shape.copy()
    pts[8] = (pts[7] + pts[9]) / 2 - [0.0, 0.001]           # y down: just above the 7-9 line
    every = delaunay_triangles(pts, min_aspect=0.0)
    assert aspects(pts, every).min() < 0.005                # Delaunay makes the sliver 7-8-9
    tri = delaunay_triangles(pts)
    assert len(tri) == len(every) - 1
    assert (aspects(pts, tri) > 0.02).all()                 # counter-clockwise, no sliver
    assert set(tri.ravel()) == set(range(68))               # every point still in a triangle
    # the warp built on it still maps the reference shape onto itself
    ref = (pts - pts.min(axis=0)) * 80 + 5
    warp = PiecewiseAffineWarp(ref, (int(ref[:, 0].max()) + 6, int(ref[:, 1].max()) + 6), triangles=tri)
    np.testing.assert_allclose(warp.matrix @ ref, warp.pixels, atol=1e-9)
