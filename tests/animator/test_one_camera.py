"""One rotation convention and one camera: the renderer draws a posed head where
:func:`animator.solve.projection.project` says it is, for the same yaw / pitch / roll.

The numpy checks run everywhere; the pixel checks need an OpenGL 3.3 context (``gl_ctx`` skips
without one).
"""

import math

import numpy as np
import pytest

from animator.render.renderer import HeadRenderer, camera_matrices, project_points
from animator.rig.rotation import angles_from_rotation, axis_angle_matrix, rotation_matrix
from animator.solve.projection import Camera, Pose, project
from tests.animator.conftest import uv_sphere

W, H = 240, 200
FOV = 30.0
NOSE = np.array([0.0, 0.0, 1.05])          # a small sphere in front of the face (+z)


def independent_pose_and_camera(cam, center, yaw=0.0, pitch=0.0, roll=0.0):
    """The renderer's camera rebuilt from first principles: a pinhole with the field of view's focal
    length, the head turned about ``center`` and seen from ``cam.eye``."""
    R = rotation_matrix(yaw, pitch, roll)
    pinhole = Camera(width=W, height=H, focal=0.5 * H / math.tan(math.radians(FOV) / 2))
    return Pose(yaw=yaw, pitch=pitch, roll=roll, translation=center - R @ center - cam.eye), pinhole


@pytest.mark.parametrize("pose", [{"yaw": 25.0}, {"pitch": 20.0}, {"yaw": -30, "pitch": -15, "roll": 20}])
def test_renderer_camera_equals_projection_project(pose):
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(68, 3)) * [0.6, 0.8, 0.3] + [0, 0, 0.7]
    center = np.array([0.1, -0.2, 0.05])
    cam = camera_matrices(center, 1.3, W, H, fov_y=FOV, **pose)
    gpu_path = project_points(pts, cam)                   # clip = proj @ view @ model @ p
    p, pinhole = independent_pose_and_camera(cam, center, **pose)
    np.testing.assert_allclose(gpu_path, project(pts, p, pinhole), atol=1e-9)
    np.testing.assert_allclose(gpu_path, project(pts, cam.pose, cam.pinhole), atol=1e-9)
    np.testing.assert_allclose(cam.pose.rotation, rotation_matrix(**pose), atol=1e-15)


def test_the_same_sign_means_the_same_thing():
    nose = NOSE[None]
    centre = np.zeros(3)
    base = project_points(nose, camera_matrices(centre, 1.2, W, H))[0]
    right = project_points(nose, camera_matrices(centre, 1.2, W, H, yaw=20))[0]
    down = project_points(nose, camera_matrices(centre, 1.2, W, H, pitch=20))[0]
    assert right[0] > base[0] + 10 and abs(right[1] - base[1]) < 1     # yaw > 0: nose to the image right
    assert down[1] > base[1] + 10 and abs(down[0] - base[0]) < 1e-9     # pitch > 0: nose down
    cam = Camera(W, H, focal=500)
    at = Pose(translation=np.array([0, 0, -10.0]))
    f0 = project(nose, at, cam)[0]
    assert project(nose, Pose(yaw=20, translation=at.translation), cam)[0, 0] > f0[0] + 10
    assert project(nose, Pose(pitch=20, translation=at.translation), cam)[0, 1] > f0[1] + 10
    # roll > 0: counter-clockwise on screen, so a point to the right of the centre moves up
    side = np.array([[0.5, 0.0, 0.0]])
    assert project(side, Pose(roll=30, translation=at.translation), cam)[0, 1] < cam.centre[1] - 10


def test_rotation_helpers_agree():
    for ang in [(10, -5, 30), (-20, 15, -40), (0, 0, 0), (80, 60, -170)]:
        R = rotation_matrix(*ang)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(angles_from_rotation(R), ang, atol=1e-9)
    # one axis at a time, the Euler matrices are axis-angle rotations about +y, +x, +z
    np.testing.assert_allclose(rotation_matrix(yaw=33), axis_angle_matrix([0, math.radians(33), 0]), atol=1e-15)
    np.testing.assert_allclose(rotation_matrix(pitch=33), axis_angle_matrix([math.radians(33), 0, 0]), atol=1e-15)
    np.testing.assert_allclose(rotation_matrix(roll=33), axis_angle_matrix([0, 0, math.radians(33)]), atol=1e-15)
    batch = axis_angle_matrix(np.array([[0.1, 0.2, 0.3], [0.0, 0.0, 0.0]]))
    assert batch.shape == (2, 3, 3)
    np.testing.assert_allclose(batch[1], np.eye(3))


@pytest.mark.gl
@pytest.mark.parametrize("pose", [{"yaw": 25.0}, {"pitch": 20.0}])
def test_rendered_nose_is_where_project_puts_it(gl_ctx, pose):
    head, fh, nh = uv_sphere(1.0, 32, 64)
    nose, fn, nn = uv_sphere(0.15, 16, 32, center=tuple(NOSE))
    v = np.vstack([head, nose])
    f = np.vstack([fh, fn + len(head)])
    n = np.vstack([nh, nn])
    colors = np.vstack([np.tile([0.2, 0.2, 0.2], (len(head), 1)), np.tile([1.0, 0.0, 0.0], (len(nose), 1))])
    r = HeadRenderer(ctx=gl_ctx, width=W, height=H, manage_current=True)
    try:
        r.fov_y = FOV
        r.set_mesh(v, f, normals=n, colors=colors)
        r.specular = r.phong_specular = 0.0
        img = r.render("lambert", light_dir=np.array([0.0, 0.0, 1.0]), background=(0.0, 0.0, 0.0), **pose)
        cam = r.camera(**pose)
        center = r.frame_center
    finally:
        r.release()
    red = (img[..., 0].astype(int) > 40) & (img[..., 0].astype(int) > 3 * img[..., 1].astype(int) + 10)
    assert red.sum() > 30, "the nose sphere is not visible"
    ys, xs = np.nonzero(red)
    drawn = np.array([xs.mean(), ys.mean()])
    p, pinhole = independent_pose_and_camera(cam, center, **pose)
    expected = project(NOSE[None], p, pinhole)[0]
    assert np.abs(drawn - expected).max() < 1.5, (pose, drawn, expected)
    frontal = project(NOSE[None], independent_pose_and_camera(cam, center)[0], pinhole)[0]
    if "yaw" in pose:
        assert drawn[0] > frontal[0] + 10         # yaw > 0: drawn to the image right
    else:
        assert drawn[1] > frontal[1] + 10         # pitch > 0: drawn lower in the image
