"""Jaw landmarks on the visible face outline (animator.rig.contour_landmarks)."""

import numpy as np
import pytest

from aam.errors import MeshError
from animator.rig.contour_landmarks import (JAW_POINTS, contour_landmark_points, jaw_contour_bands,
                                            jaw_outward_directions)
from animator.rig.head import HeadMesh, vertex_normals
from animator.solve.projection import Camera, Pose, project, to_camera


@pytest.fixture(scope="module")
def bands(head):
    return jaw_contour_bands(head)


def view(yaw=0.0, pitch=0.0):
    pose, cam = Pose(yaw=yaw, pitch=pitch, translation=np.array([0.0, 0.0, -60.0])), Camera()
    return pose, cam, (lambda p: project(p, pose, cam))


def facing(head, points, pose):
    """|cos| between the surface normal at each point (nearest vertex) and the ray to the camera."""
    n = vertex_normals(head.vertices, head.faces)
    idx = np.argmin(np.linalg.norm(head.vertices[None] - points[:, None], axis=2), axis=1)
    nc = n[idx] @ pose.rotation.T
    ray = -to_camera(points, pose)
    return np.abs(np.sum(nc * ray, axis=1)) / np.linalg.norm(ray, axis=1)


def test_outward_directions_point_away_from_the_face():
    t = np.linspace(-np.pi / 2, np.pi / 2, 17) - np.pi / 2       # a half circle below the centre
    jaw = np.c_[np.cos(t), np.sin(t)] * 5.0
    out = jaw_outward_directions(jaw, (0.0, 0.0))
    np.testing.assert_allclose(out[1:-1], jaw[1:-1] / 5.0, atol=0.02)
    assert np.all(np.sum(out * jaw / 5.0, axis=1) > 0.99)       # the ends use one neighbour


def test_frontal_view_keeps_the_frontal_silhouette(head, bands):
    pose, cam, proj = view()
    fixed = proj(head.landmark_points())
    moved = proj(contour_landmark_points(head, proj, bands=bands))
    d_eye = np.linalg.norm(fixed[36] - fixed[45])
    # the fixed jaw vertices were picked on the frontal silhouette: marching hardly moves them
    assert np.linalg.norm(moved[:17] - fixed[:17], axis=1).max() < 0.06 * d_eye
    np.testing.assert_array_equal(moved[17:], fixed[17:])


@pytest.mark.parametrize("yaw", [25.0, -25.0])
def test_far_side_jaw_points_slide_onto_the_occluding_contour(head, bands, yaw):
    pose, cam, proj = view(yaw=yaw)
    fixed3 = head.landmark_points()
    moved3 = contour_landmark_points(head, proj, bands=bands)
    # yaw > 0 turns the nose to the image right: the subject's left (points 9-16, x > 0) turns away
    far = [10, 11, 12, 13] if yaw > 0 else [3, 4, 5, 6]
    before, after = facing(head, fixed3[far], pose), facing(head, moved3[far], pose)
    assert np.all(after < before)
    assert np.all(after < 0.15)          # grazing view: on the outline
    assert np.all(before > 0.3)          # the fixed vertices face the camera, inside the face
    # in the image the far side's outline lies outside the fixed points
    xy_fixed, xy_moved = proj(fixed3), proj(moved3)
    outward = np.sign(yaw)                 # the far side is on the image right for yaw > 0
    assert np.all((xy_moved[far, 0] - xy_fixed[far, 0]) * outward > 0)


def test_bands_follow_the_blendshapes(head, bands):
    pose, cam, proj = view()
    w = np.zeros(len(head.actions))
    w[list(head.actions).index("mouth_opened")] = 1.0
    neutral = proj(contour_landmark_points(head, proj, bands=bands))
    opened = proj(contour_landmark_points(head, proj, weights=w, bands=bands))
    fixed_open = proj(head.landmark_points(w))
    chin_band = proj(bands.band_points(bands.band_of(8), head.blend(w)))
    # the open jaw moves the chin's outline down; the fixed chin vertex (under the chin) slides back
    # under the jaw and drops less, so the outline point is the lower one
    assert opened[8, 1] - neutral[8, 1] > 10
    assert opened[8, 1] > fixed_open[8, 1] + 5
    assert opened[8, 1] == pytest.approx(chin_band[:, 1].max())


def test_a_band_count_that_is_not_whole_is_refused(head):
    with pytest.raises(ValueError, match="between"):
        jaw_contour_bands(head, between=1.5)


def test_a_head_without_landmarks_is_refused():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    h = HeadMesh(vertices=v, faces=np.array([[0, 1, 2]]), deltas=np.zeros((6, 3, 3)))
    with pytest.raises(MeshError, match="68 landmark"):
        jaw_contour_bands(h)


def test_band_covers_each_jaw_point(head, bands):
    assert bands.points == JAW_POINTS
    assert all(len(a) >= 5 for a in bands.edge_a)
    # three bands between neighbours, in order along the jaw; each landmark's own band through its vertex
    assert len(bands.positions) == 16 * 4 + 1 and np.all(np.diff(bands.positions) > 0)
    fixed = head.landmark_points()
    for k in JAW_POINTS:
        band = bands.band_points(bands.band_of(k), head.vertices)
        assert np.linalg.norm(band - fixed[k], axis=1).min() < 0.3


@pytest.mark.parametrize("yaw", [0.0, 20.0, -20.0])
def test_jaw_points_are_spaced_equally_from_each_end_to_the_chin(head, bands, yaw):
    pose, cam, proj = view(yaw=yaw)
    moved = proj(contour_landmark_points(head, proj, bands=bands))
    gaps = np.linalg.norm(np.diff(moved[:17], axis=0), axis=1)
    # as on annotated photos: equal gaps along each side (the traced outline between two points is
    # a little longer than their chord, where the jaw bends)
    for side in (gaps[:8], gaps[8:]):
        assert side.max() / side.min() < 1.06
    # the near side is the longer one in a turned view
    if yaw:
        near, far = (gaps[:8], gaps[8:]) if yaw > 0 else (gaps[8:], gaps[:8])
        assert near.mean() > 1.1 * far.mean()
    # the ends and the chin stay on their own bands' outline points
    for k in (0, 8, 16):
        band = proj(bands.band_points(bands.band_of(k), head.vertices))
        out = proj(np.stack([head.landmark_points()[k], head.landmark_points()[k] + 0.5 * bands.outward[bands.band_of(k)]]))
        u = (out[1] - out[0]) / np.linalg.norm(out[1] - out[0])
        assert moved[k] @ u == pytest.approx((band @ u).max(), abs=0.05)


@pytest.mark.parametrize("yaw", [20.0, -20.0])
def test_near_side_upper_jaw_points_reach_the_ear_root_not_the_ear(head, bands, yaw):
    from animator.render.materials import head_region_masks
    ears = head_region_masks(head)["ears"]
    ear_bands = jaw_contour_bands(head, ears=ears)
    pose, cam, proj = view(yaw=yaw)
    plain = proj(contour_landmark_points(head, proj, bands=bands))
    moved3 = contour_landmark_points(head, proj, bands=ear_bands)
    moved = proj(moved3)
    # yaw > 0 turns the nose to the image right: the subject's right (points 0-2, image left) is near
    near = [0, 2] if yaw > 0 else [16, 14]
    outward = -np.sign(yaw)
    d_eye = np.linalg.norm(plain[36] - plain[45])
    assert np.all((moved[near, 0] - plain[near, 0]) * outward > 0.03 * d_eye)   # out to the ear's front edge
    a, b, t = (np.concatenate(x) for x in (ear_bands.edge_a, ear_bands.edge_b, ear_bands.t))
    on_bands, _ = ear_bands.all_band_points(head.vertices)
    for k in near:                                                              # but not onto the ear
        i = np.argmin(np.linalg.norm(on_bands - moved3[k], axis=1))
        assert ears[a[i]] * (1 - t[i]) + ears[b[i]] * t[i] < 0.5
    # the far side and the frontal view do not change
    far = [10, 11, 12, 13] if yaw > 0 else [3, 4, 5, 6]
    np.testing.assert_allclose(moved[far], plain[far], atol=1e-9)
    pose0, cam0, proj0 = view()
    np.testing.assert_allclose(proj0(contour_landmark_points(head, proj0, bands=ear_bands))[:17],
                               proj0(contour_landmark_points(head, proj0, bands=bands))[:17], atol=0.03 * d_eye)
