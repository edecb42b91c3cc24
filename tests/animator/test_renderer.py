"""Offscreen renders of the head renderer, read back and checked pixel by pixel.

Needs an OpenGL 3.3 context (EGL or Xvfb); skips without one (``gl_ctx`` in conftest).
"""

import numpy as np
import pytest

from aam.errors import MeshError
from animator.render.renderer import HeadRenderer, camera_matrices, linear_to_srgb, project_points, srgb_to_linear
from animator.render.skin_luts import bake_beckmann_lut, bake_diffuse_lut
from tests.animator.conftest import uv_sphere

pytestmark = pytest.mark.gl

W, H = 200, 160
BG = (0.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def luts():
    return bake_diffuse_lut(n_ndotl=96, n_curvature=48, n_samples=129), bake_beckmann_lut(64, 32)


@pytest.fixture
def renderer(gl_ctx, luts):
    r = HeadRenderer(ctx=gl_ctx, width=W, height=H, diffuse=luts[0], beckmann=luts[1], manage_current=True)
    r.look = "classic"   # the shading terms checked exactly here: no SH ambient, tone curve or shadows
    yield r
    r.release()


def sphere_normals_per_pixel(cam, radius=1.0):
    """Exact sphere normal seen at each pixel centre (ray cast with the renderer's camera), NaN off it."""
    inv = np.linalg.inv(cam.proj @ cam.view)
    ys, xs = np.mgrid[0:cam.height, 0:cam.width]
    ndc = np.stack([(xs + 0.5) / cam.width * 2 - 1, 1 - (ys + 0.5) / cam.height * 2], -1).reshape(-1, 2)
    far = np.c_[ndc, np.ones(len(ndc)), np.ones(len(ndc))] @ inv.T
    far = far[:, :3] / far[:, 3:]
    d = far - cam.eye
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    b = d @ cam.eye
    disc = b * b - (cam.eye @ cam.eye - radius ** 2)
    t = -b - np.sqrt(np.where(disc > 0, disc, np.nan))
    p = cam.eye + t[:, None] * d
    return (p / radius).reshape(cam.height, cam.width, 3)


def test_srgb_round_trip():
    x = np.linspace(0, 1, 101)
    np.testing.assert_allclose(linear_to_srgb(srgb_to_linear(x)), x, atol=1e-12)


def test_skin_bleeds_red_at_the_terminator_and_matches_lambert_on_the_lit_side(renderer, tmp_path):
    v, f, n = uv_sphere(1.0, 64, 128)
    renderer.set_mesh(v, f, normals=n)
    renderer.mm_per_unit = 8.0          # an 8 mm sphere: a nostril or a lip, where skin shows
    renderer.curvature_scale = 1.0      # physical scattering
    renderer.specular = renderer.phong_specular = 0.0   # compare the diffuse terms only
    renderer.ambient = np.zeros(3)
    renderer.albedo = np.ones(3)        # white albedo: any tint comes from the shading itself
    light = np.array([1.0, 0.0, 0.3])
    skin = renderer.render("skin", light_dir=light, background=BG).astype(float)
    lambert = renderer.render("lambert", light_dir=light, background=BG).astype(float)
    from PIL import Image
    Image.fromarray(np.concatenate([skin, lambert], 1).astype(np.uint8)).save(tmp_path / "terminator.png")

    ndotl = sphere_normals_per_pixel(renderer.camera()) @ (light / np.linalg.norm(light))
    on_sphere = np.isfinite(ndotl)
    # the renderer draws the sphere where the ray cast says it is (edges aside)
    lit_pixels = skin.sum(-1) > 0
    assert (lit_pixels & ~on_sphere).sum() < 0.02 * on_sphere.sum()

    band = on_sphere & (ndotl > -0.25) & (ndotl < 0.05)
    lit = on_sphere & (ndotl > 0.5)
    assert band.sum() > 200 and lit.sum() > 1000
    eps = 1.0
    redness_skin = ((skin[..., 0] + eps) / (skin[..., 1] + eps))[band].mean()
    redness_lambert = ((lambert[..., 0] + eps) / (lambert[..., 1] + eps))[band].mean()
    assert redness_lambert == pytest.approx(1.0, abs=0.02)       # white light, white albedo: grey
    assert redness_skin > 1.5                                    # red light leaks into the shadow
    assert skin[band, 0].mean() > lambert[band, 0].mean() + 10   # and really is brighter red
    # past the terminator Lambert is black, skin is red > green > blue
    past = on_sphere & (ndotl > -0.2) & (ndotl < -0.05)
    assert lambert[past].max() <= 1
    r, g, b = skin[past].mean(axis=0)
    assert r > g > b and r > 15
    # the lit side looks the same in both
    assert np.abs(skin[lit] - lambert[lit]).mean() < 4.0


def test_camera_and_project_points_match_the_pixels(renderer):
    big, fb, _ = uv_sphere(1.0, 24, 48)
    small, fs, _ = uv_sphere(0.35, 12, 24, center=(0.9, 0.8, 0.5))
    v = np.vstack([big, small])
    f = np.vstack([fb, fs + len(big)])
    renderer.set_mesh(v, f)
    import cv2
    for pose in ({}, {"yaw": 35, "pitch": -20, "roll": 30}, {"yaw": -60, "zoom": 1.4}):
        img = renderer.render(background=BG, **pose)
        mask = img.sum(-1) > 0
        xy = renderer.project_points(v, **pose)
        drawn = np.zeros((H, W), np.uint8)
        # rasterise the projected triangles: x, y pixel centres at integers -> fillPoly's grid
        # (one call per triangle: fillPoly's scanline rule would cancel overlapping triangles)
        for tri in np.round(xy[f] * 16).astype(np.int32):
            cv2.fillConvexPoly(drawn, tri, 1, lineType=cv2.LINE_8, shift=4)
        drawn = drawn.astype(bool)
        iou = (mask & drawn).sum() / (mask | drawn).sum()
        assert iou > 0.97, (pose, iou)
    # the framing centre projects to the image centre, whatever the pose
    c = renderer.project_points(renderer.frame_center[None], yaw=20, roll=10)
    np.testing.assert_allclose(c[0], [(W - 1) / 2, (H - 1) / 2], atol=1e-9)
    # the pure helper agrees with the method, and depth is in [0, 1]
    cam = camera_matrices(renderer.frame_center, renderer.frame_radius, W, H, yaw=20)
    xy2, depth = project_points(v, cam, return_depth=True)
    np.testing.assert_allclose(xy2, renderer.project_points(v, yaw=20))
    assert depth.min() > 0 and depth.max() < 1


def test_update_vertices_moves_the_picture_not_the_camera(renderer):
    v, f, _ = uv_sphere(1.0, 24, 48)
    renderer.set_mesh(v, f)
    before = renderer.render(background=BG).sum(-1) > 0
    center = renderer.frame_center
    normals, curvature = renderer.update_vertices(v * np.array([1.5, 1.0, 1.0]))
    after = renderer.render(background=BG).sum(-1) > 0
    np.testing.assert_array_equal(renderer.frame_center, center)
    cols_before = np.flatnonzero(before.any(0))
    cols_after = np.flatnonzero(after.any(0))
    assert cols_after.size > 1.3 * cols_before.size          # 1.5x wider on screen
    assert normals.shape == v.shape and curvature.shape == (len(v),)
    # stretched along x: curvature at the x tips (1.5 / 1^2) is above the sphere's 1
    assert curvature[np.argmax(v[:, 0])] > 1.2


def test_side_by_side_modes_texture_and_per_pixel_curvature(renderer):
    v, f, n = uv_sphere(1.0, 32, 64)
    # uvs: u along longitude so a half-red, half-blue texture splits the sphere
    uv = np.c_[(np.arctan2(-v[:, 2], v[:, 0]) / (2 * np.pi)) % 1.0, 0.5 - np.arcsin(np.clip(v[:, 1], -1, 1)) / np.pi]
    renderer.set_mesh(v, f, normals=n, uvs=uv)
    sbs = renderer.render_side_by_side(label=False, light_dir=(0.3, 0.4, 1.0), background=BG)
    assert sbs.shape == (H, 2 * W, 3) and sbs.dtype == np.uint8
    np.testing.assert_array_equal(sbs[:, :W], renderer.render("skin", light_dir=(0.3, 0.4, 1.0), background=BG))
    assert np.abs(sbs[:, :W].astype(int) - sbs[:, W:]).max() > 10   # the two shadings differ
    labelled = renderer.render_side_by_side(light_dir=(0.3, 0.4, 1.0), background=BG)
    assert (labelled != sbs).any()

    tex = np.zeros((8, 16, 3), np.uint8)
    tex[:, :, 2] = 255                       # pure blue albedo
    renderer.set_albedo_texture(tex)
    img = renderer.render(light_dir=(0, 0, 1), background=BG).astype(int)
    centre = img[H // 2 - 5:H // 2 + 5, W // 2 - 5:W // 2 + 5].reshape(-1, 3).mean(0)
    assert centre[2] > 100 and centre[2] > 3 * centre[0]
    renderer.set_albedo_texture(None)

    renderer.curvature_source = "pixel"
    px = renderer.render(background=BG)
    assert (px.sum(-1) > 0).sum() > 0.3 * W * H * 0.5
    with pytest.raises(ValueError):
        renderer.render(mode="toon")


def test_culling_timing_path_and_gl_info(renderer):
    v, f, n = uv_sphere(1.0, 24, 48)
    renderer.set_mesh(v, f, normals=n)
    both = renderer.render(background=BG)
    renderer.cull_back_faces = True                      # a closed sphere looks the same culled
    culled = renderer.render(background=BG)
    assert np.abs(both.astype(int) - culled).max() <= 1
    assert renderer.render(readback=False) is None
    info = renderer.gl_info()
    assert info["GL_VERSION"] and info["GL_RENDERER"]


def test_errors_before_and_with_bad_meshes(renderer):
    with pytest.raises(MeshError):
        renderer.render()
    with pytest.raises(MeshError):
        renderer.update_vertices(np.zeros((3, 3)))
    v, f, _ = uv_sphere(1.0, 8, 16)
    with pytest.raises(MeshError):
        renderer.set_mesh(v, f + 1000)
    renderer.set_mesh(v, f)
    with pytest.raises(MeshError):
        renderer.update_vertices(v[:-1])


def test_per_vertex_colours_replace_the_uniform_albedo(renderer):
    from animator.render.renderer import part_colors
    v, f, n = uv_sphere(1.0, 24, 48)
    parts = (v[:, 0] > 0).astype(int)                   # right half "eye", left half "skin"
    colors = part_colors(parts, ("skin", "eye"), table={"eye": (0.0, 0.0, 1.0)})
    np.testing.assert_allclose(colors[parts == 1], [[0.0, 0.0, 1.0]] * int(parts.sum()))
    renderer.set_mesh(v, f, normals=n, colors=colors)
    img = renderer.render(light_dir=(0, 0, 1), background=BG).astype(int)
    right = img[H // 2, W // 2 + 30]
    left = img[H // 2, W // 2 - 30]
    assert right[2] > 100 and right[0] < 30               # blue where the colours say so
    assert left[0] > left[2]                              # skin tone elsewhere
    with pytest.raises(MeshError):
        renderer.set_mesh(v, f, colors=colors[:-1])
