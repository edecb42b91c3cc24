"""Vertex normals and curvature of meshes, as the skin shader consumes them."""

import numpy as np
import pytest

from aam.errors import MeshError
from animator.rig.curvature import MeshCurvature, face_normals, mean_curvature, mesh_edges, vertex_curvature, vertex_normals
from tests.animator.conftest import uv_sphere


@pytest.mark.parametrize("radius", [0.5, 2.0, 30.0])
def test_sphere_curvature_is_one_over_radius(radius):
    v, f, exact = uv_sphere(radius, n_lat=40, n_lon=80)
    k_exact_normals = vertex_curvature(v, f, normals=exact)
    np.testing.assert_allclose(k_exact_normals, 1 / radius, rtol=1e-9)
    k = vertex_curvature(v, f)                      # with the mesh's own area-weighted normals
    assert np.median(k) == pytest.approx(1 / radius, rel=0.01)
    # away from the poles' sliver triangles it is accurate everywhere
    body = np.abs(v[:, 1]) < 0.8 * radius
    np.testing.assert_allclose(k[body], 1 / radius, rtol=0.03)
    h = mean_curvature(v, f)                        # cotangent Laplacian, signed, convex > 0
    assert np.median(h) == pytest.approx(1 / radius, rel=0.01)
    np.testing.assert_allclose(h[body], 1 / radius, rtol=0.03)


def test_area_weighted_normals_point_outward_on_a_sphere():
    v, f, exact = uv_sphere(3.0)
    n = vertex_normals(v, f)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)
    assert np.einsum("ij,ij->i", n, exact).min() > 0.999
    fn = face_normals(v, f)
    assert np.einsum("ij,ij->i", fn, v[f].mean(axis=1)).min() > 0


def test_normals_weight_faces_by_area():
    # vertex 0 shared by a big face with normal +z and a small one with normal +x
    v = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 1], [0, 1, 0]], float)
    f = np.array([[0, 1, 2], [0, 4, 3]])
    n0 = vertex_normals(v, f)[0]
    expected = np.array([1 * 0.5, 0, 100 * 0.5])
    np.testing.assert_allclose(n0, expected / np.linalg.norm(expected))


def test_deforming_mesh_updates_match_one_off_functions():
    v, f, _ = uv_sphere(1.0, 24, 48)
    est = MeshCurvature(f, len(v))
    rng = np.random.default_rng(0)
    for _ in range(3):
        w = v * (1 + 0.3 * rng.random(3))         # an ellipsoid of random axes each "frame"
        np.testing.assert_allclose(est.normals(w), vertex_normals(w, f), atol=1e-12)
        np.testing.assert_allclose(est.curvature(w), vertex_curvature(w, f), atol=1e-12)
    # an ellipsoid with semi-axes (3, 1, 1) has curvature 3 at its x-tips (a / b^2) and between
    # 1/3 and 1 on its flanks: the tips must come out clearly more curved
    e = v * np.array([3.0, 1.0, 1.0])
    k = est.curvature(e)
    tips = np.abs(e[:, 0]) > 2.9
    flanks = np.abs(e[:, 0]) < 0.1
    assert k[tips].mean() > 2 * k[flanks].mean()


def test_smoothing_and_isolated_vertices():
    v, f, _ = uv_sphere(1.0, 16, 32)
    v = np.vstack([v, [[5.0, 5.0, 5.0]]])           # a vertex in no face
    est = MeshCurvature(f, len(v))
    n = est.normals(v)
    np.testing.assert_allclose(n[-1], [0, 0, 1])
    k = est.curvature(v, n, smooth=2)
    assert np.isfinite(k).all() and k[-1] == 0.0
    # smoothing averages over one-rings: it keeps a sphere's constant curvature
    np.testing.assert_allclose(np.median(k[:-1]), np.median(est.curvature(v, n)), rtol=1e-2)
    assert len(mesh_edges(f)) == 3 * len(f) // 2    # closed surface: every edge in two faces


def test_bad_meshes_raise_mesh_error():
    v, f, _ = uv_sphere(1.0, 8, 16)
    with pytest.raises(MeshError):
        vertex_normals(v[:, :2], f)
    with pytest.raises(MeshError):
        vertex_normals(v, f + len(v))
    with pytest.raises(MeshError):
        MeshCurvature(f, len(v)).curvature(v[:-1])
