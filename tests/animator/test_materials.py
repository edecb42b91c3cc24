"""The realistic look: materials, eyes, brows, shadow map, SH ambient, detail map, surface-map checks.

GL tests need an OpenGL 3.3 context (``gl_ctx``, skips without); tests on the default head need
it cached or downloadable (``head``, skips without).
"""

import numpy as np
import pytest

from aam.errors import TextureMapError
from animator.render.lighting import evaluate_sh, light_view_projection, sh_irradiance, sphere_directions
from animator.render.maps import load_surface_map, load_surface_maps
from animator.render.quality import QUALITY_PRESETS, internal_size, quality_preset


# ----------------------------------------------------------------------------- numpy only

def test_sh_of_a_uniform_sky_is_that_radiance_everywhere():
    # a white Lambertian surface under a uniform environment of radiance L reflects L
    sh = sh_irradiance(lambda d: np.tile([0.5, 0.25, 1.0], (len(d), 1)))
    n = sphere_directions(50)
    np.testing.assert_allclose(evaluate_sh(sh, n), np.tile([0.5, 0.25, 1.0], (50, 1)), rtol=1e-3)


def test_sh_of_a_sky_above_lights_upward_normals_more():
    sh = sh_irradiance(lambda d: np.repeat(np.maximum(d[:, 1:2], 0.0), 3, axis=1))
    up, side, down = evaluate_sh(sh, [[0, 1, 0], [1, 0, 0], [0, -1, 0]])[:, 0]
    # exact irradiance / pi of a cosine sky: 2/3 facing it, 1/4 sideways, 0 facing away (order 2
    # is within a few hundredths of it)
    assert up == pytest.approx(2 / 3, abs=0.03) and side == pytest.approx(0.25, abs=0.05) and down < 0.05


def test_light_view_projection_puts_the_sphere_inside_the_map():
    vp = light_view_projection([0.3, 0.8, 0.5], [1.0, 2.0, 3.0], 2.0)
    pts = np.array([1.0, 2.0, 3.0]) + 2.0 * sphere_directions(200)
    clip = np.c_[pts, np.ones(len(pts))] @ vp.T
    ndc = clip[:, :3] / clip[:, 3:]
    assert np.all(np.abs(ndc) <= 1.0 + 1e-9)
    # the point nearest the light is nearest in depth
    L = np.array([0.3, 0.8, 0.5]) / np.linalg.norm([0.3, 0.8, 0.5])
    assert np.argmin(ndc[:, 2]) == np.argmax(pts @ L)


def test_quality_presets():
    assert {"draft", "high"} <= set(QUALITY_PRESETS)
    assert quality_preset("high").samples == 4 and quality_preset().name == "draft"
    with pytest.raises(ValueError, match="draft"):
        quality_preset("ultra")
    assert internal_size(453, 863, 0.5) == (226, 432)
    with pytest.raises(ValueError):
        internal_size(10, 10, 0.0)


def test_detail_map_tiles_and_is_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("AAM_WORKBENCH_CACHE", str(tmp_path))
    from animator.render.detail_maps import skin_detail_map
    a = skin_detail_map(size=64)
    assert a.shape == (64, 64, 4) and a.dtype == np.uint8
    assert list(tmp_path.rglob("skin-detail-*.npy"))
    np.testing.assert_array_equal(skin_detail_map(size=64), a)
    h = a[..., 3].astype(float)
    # across the wrap-around edge the height changes no more than between neighbouring columns
    inner = np.abs(np.diff(h, axis=1)).mean()
    assert np.abs(h[:, 0] - h[:, -1]).mean() < 2.0 * inner
    # normals lean both ways around the flat (128) value: real relief, not a constant
    assert a[..., 0].std() > 3 and abs(float(a[..., 0].mean()) - 127.5) < 6


def _png(path, arr, mode=None):
    from PIL import Image
    Image.fromarray(arr, mode=mode).save(path)
    return path


def test_surface_maps_load_and_bad_files_name_themselves(tmp_path):
    rgb = np.full((16, 16, 3), 100, np.uint8)
    flat_normal = np.zeros((16, 16, 3), np.uint8) + [128, 128, 255]
    grey = np.full((16, 16), 77, np.uint8)
    maps = load_surface_maps(albedo=_png(tmp_path / "a.png", rgb), normal=_png(tmp_path / "n.png", flat_normal.astype(np.uint8)),
                             roughness=_png(tmp_path / "r.png", grey))
    assert maps.albedo.shape == (16, 16, 3) and maps.roughness[0, 0] == pytest.approx(77 / 255)
    cases = [
        ("missing.png", None, "albedo", "no such file"),
        ("small.png", np.zeros((2, 2, 3), np.uint8), "albedo", "4-8192"),
        ("wide.png", np.zeros((8, 16, 3), np.uint8), "albedo", "square"),
        ("grey_albedo.png", grey, "albedo", "RGB or RGBA"),
        ("grey_normal.png", grey, "normal", "must be RGB"),
        ("not_tangent.png", rgb, "normal", "tangent-space"),
        ("rgb_rough.png", rgb, "roughness", "single-channel"),
    ]
    for name, arr, kind, words in cases:
        p = tmp_path / name
        if arr is not None:
            _png(p, arr)
        with pytest.raises(TextureMapError, match=words) as e:
            load_surface_map(p, kind)
        assert name in str(e.value)
    jpg = tmp_path / "photo.jpg"
    from PIL import Image
    Image.fromarray(rgb).save(jpg)
    with pytest.raises(TextureMapError, match="must be a PNG"):
        load_surface_map(jpg, "albedo")
    broken = tmp_path / "broken.png"
    broken.write_bytes(open(tmp_path / "a.png", "rb").read()[:60])
    with pytest.raises(TextureMapError, match="broken.png"):
        load_surface_map(broken, "albedo")
    _png(tmp_path / "r32.png", np.full((32, 32), 5, np.uint8))
    with pytest.raises(TextureMapError, match="share a size"):
        load_surface_maps(albedo=tmp_path / "a.png", roughness=tmp_path / "r32.png")


# ----------------------------------------------------------------------------- default head

def test_materials_of_the_default_head(head):
    from animator.render.materials import KIND_EYE, KIND_LASH, head_materials
    m = head_materials(head)
    skin = head.parts == head.part_names.index("skin")
    assert (m.kind[head.parts == head.part_names.index("eye")] == KIND_EYE).all()
    assert (m.kind[head.parts == head.part_names.index("eyelash")] == KIND_LASH).all()
    lm = head.landmark_points()
    v = head.vertices

    def near(p, k=12):
        """The k skin vertices nearest p."""
        d = np.linalg.norm(v - p, axis=1) + 1e9 * ~skin
        out = np.zeros(len(v), bool)
        out[np.argsort(d)[:k]] = True
        return out
    lips = near(lm[[51, 57]].mean(0))
    cheek = near(lm[[2, 31]].mean(0) + [0, 0.5, 3.0])
    brow = near(lm[19] - [0, 0.4, 0], 4)                          # brows lie below their upper-edge landmarks
    forehead = near(lm[19] + [0, 2.5, 0])
    redness = m.albedo[:, 0] / np.maximum(m.albedo[:, 1], 1e-6)
    assert redness[lips].mean() > redness[cheek].mean() + 0.15      # redder lips
    assert m.albedo[brow].mean(axis=1).min() < 0.5 * m.albedo[forehead].mean()  # dark brows
    assert m.eye_centers is not None and m.eye_centers[0, 0] > 0 > m.eye_centers[1, 0]
    assert 0.8 < m.eye_radius < 1.8                                # cm
    ears = skin & (np.abs(v[:, 0]) > 6.5) & (np.abs(v[:, 1] - lm[0, 1]) < 3.5)   # beside the head, eye height
    face = skin & (v[:, 2] > 5.0)
    assert np.percentile(m.params[ears, 0], 90) > 3 * np.percentile(m.params[face, 0], 90)  # ears more translucent
    bald = head_materials(head, hair=None)
    top = skin & (v[:, 1] > v[:, 1].max() - 3)
    assert m.albedo[top].mean() < 0.5 * bald.albedo[top].mean()    # hair on the scalp, or not
    with pytest.raises(ValueError, match="medium"):
        head_materials(head, tone="purple")


def _renderer(gl_ctx, head, quality="high", size=(320, 320)):
    from animator.render.materials import head_materials
    from animator.render.renderer import HeadRenderer
    r = HeadRenderer(ctx=gl_ctx, width=size[0], height=size[1], manage_current=True)
    r.set_quality(quality)
    r.set_mesh(head.vertices, head.faces, uvs=head.uvs, materials=head_materials(head))
    return r


def _visible_pixel(r, point, kw):
    """(row, column) of the pixel a mesh point projects to."""
    xy = r.project_points([point], **kw)[0]
    return int(round(xy[1])), int(round(xy[0]))


def test_shadow_map_darkens_under_the_brow_not_the_forehead(gl_ctx, head):
    from animator.render.quality import quality_preset
    r = _renderer(gl_ctx, head)
    lm = head.landmark_points()
    v, skin = head.vertices, head.parts == 0
    # the light from high above the face: the brow ridge shades the upper lid
    kw = dict(zoom=2.0, light_dir=(0.0, 0.9, 0.25))
    r.set_quality(quality_preset("high").with_(shadows=False))
    unshadowed = r.render(background=(0, 0, 0), **kw).astype(float)
    r.set_quality("high")
    shadowed = r.render(background=(0, 0, 0), **kw).astype(float)
    r.release()

    # frontal view: landmark points project onto their own pixels
    r2 = _renderer(gl_ctx, head)
    # just below the upper lid margin: the top of the eye opening, shaded by the brow ridge and lid
    ly, lx = _visible_pixel(r2, 0.75 * lm[37] + 0.25 * lm[41], dict(zoom=2.0))
    fy, fx = _visible_pixel(r2, lm[19] + [0, 2.5, 0], dict(zoom=2.0))     # the forehead above the brow
    r2.release()

    def lum(img, y, x):
        return img[y - 1:y + 2, x - 1:x + 2].mean()
    assert lum(shadowed, ly, lx) < 0.8 * lum(unshadowed, ly, lx)
    assert lum(shadowed, fy, fx) == pytest.approx(lum(unshadowed, fy, fx), rel=0.03)
    assert lum(shadowed, fy, fx) > 60


def test_draft_reuses_the_shadow_map_only_within_its_tolerance(gl_ctx, head):
    """Draft reuses the key light's shadow map while no vertex moved more than a texel, never beyond."""
    from animator.render.quality import quality_preset
    q = quality_preset("draft")
    assert q.shadow_reuse_texels == 1.0 and quality_preset("high").shadow_reuse_texels == 0.0
    r = _renderer(gl_ctx, head, quality="draft", size=(160, 160))
    kw = dict(zoom=2.0, light_dir=(0.0, 0.9, 0.25))
    w = np.zeros(len(head.actions))
    w[list(head.actions).index("right_eyebrow_raised")] = 1.0
    raised = head.blend(w)
    texel = 2.0 * r.frame_radius / q.shadow_size
    moved = np.linalg.norm(raised - head.vertices, axis=1).max()
    assert moved > 3 * texel                              # a raised brow moves well over a texel

    r.render(**kw)
    drawn = r.shadow_maps_drawn
    r.render(**kw)                                        # nothing moved: the same map
    assert r.shadow_maps_drawn == drawn
    r.update_vertices(head.vertices + (0.4 * texel / moved) * (raised - head.vertices))
    r.render(**kw)                                        # under half a texel: still the same map
    assert r.shadow_maps_drawn == drawn
    r.update_vertices(raised)
    img = r.render(**kw).astype(float)                    # the brow is up: drawn again
    assert r.shadow_maps_drawn == drawn + 1
    r.render(light_dir=(0.3, 0.9, 0.25), zoom=2.0)        # another light: drawn again
    assert r.shadow_maps_drawn == drawn + 2
    r.render(**kw)
    r.set_quality(q.with_(shadow_reuse_texels=0.0))
    exact = r.render(**kw).astype(float)                  # drawn for this frame
    assert r.shadow_maps_drawn == drawn + 4
    r.release()
    np.testing.assert_array_equal(img, exact)             # the reused map was this frame's


def test_iris_differs_from_sclera_in_a_rendered_eye(gl_ctx, head):
    from animator.render.materials import head_materials
    m = head_materials(head, iris="blue")
    r = _renderer(gl_ctx, head)
    r.set_mesh(head.vertices, head.faces, uvs=head.uvs, materials=m)
    kw = dict(zoom=3.0, light_dir=(0.0, 0.3, 1.0))
    img = r.render(background=(0, 0, 0), **kw).astype(int)
    c, rad = m.eye_centers[0], m.eye_radius
    iris_pt = c + rad * np.array([0.0, -0.25, np.sqrt(1 - 0.25 ** 2)])   # below the glint, inside the iris
    ang = np.radians(42)
    sclera_pt = c + rad * np.array([np.sin(ang), 0.0, np.cos(ang)])      # towards the outer corner
    (iy, ix), (sy, sx) = (_visible_pixel(r, p, dict(zoom=kw["zoom"])) for p in (iris_pt, sclera_pt))
    r.release()
    iris, sclera = img[iy - 1:iy + 2, ix - 1:ix + 2].reshape(-1, 3).mean(0), img[sy - 1:sy + 2, sx - 1:sx + 2].reshape(-1, 3).mean(0)
    assert sclera.mean() > iris.mean() + 40                  # white of the eye against the iris
    assert iris[2] > iris[0] + 15                            # a blue iris is blue
    assert abs(sclera[0] - sclera[2]) < 40                   # the sclera is nearly neutral


def test_lashes_line_the_open_lid_and_the_closed_eyes_closure(gl_ctx, head):
    """Upper lash strands show as dark strokes in front of the lid: above an open eye and along a
    closed eye's closure line (the strips turn with the lid, :mod:`animator.rig.lashes`)."""
    from animator.render.materials import LASH_LENGTH_LOWER, LASH_LENGTH_UPPER, head_materials
    m = head_materials(head)
    lash = head.parts == head.part_names.index("eyelash")
    v = head.vertices
    c, rad = m.eye_centers[0], m.eye_radius
    upper = lash & (v[:, 0] > 0) & (m.params[:, 0] == np.float32(LASH_LENGTH_UPPER))
    lower = lash & (v[:, 0] > 0) & (m.params[:, 0] == np.float32(LASH_LENGTH_LOWER))
    assert upper.sum() > 40 and lower.sum() > 40
    assert v[upper, 1].mean() > c[1] > v[lower, 1].mean()
    r = _renderer(gl_ctx, head)
    kw = dict(zoom=3.0, light_dir=(0.0, 0.3, 1.0))
    w = np.zeros(len(head.actions))
    darker = {}
    for closed in (0.0, 1.0):
        w[list(head.actions).index("left_eye_closed")] = closed
        pose = head.blend(w)
        r.update_vertices(pose)
        img = r.render(background=(0, 0, 0), **kw).astype(float).mean(axis=2)
        # strand points a fifth of an eye radius out of the eyeball, and the lid skin 3 px above them
        out = np.linalg.norm(pose - c, axis=1) - rad
        mid = upper & (out > 0.12 * rad) & (out < 0.28 * rad)
        px = np.round(r.project_points(pose[mid], zoom=kw["zoom"])).astype(int)
        strands = np.array([img[y - 1:y + 2, x - 2:x + 3].min() for x, y in px])
        skin = np.array([img[y - 4, x - 2:x + 3].mean() for x, y in px])
        darker[closed] = float(np.median(skin - strands))
    r.release()
    assert darker[0.0] > 60, darker        # open: strokes above the iris
    assert darker[1.0] > 45, darker        # closed: strokes along the closure line (36 with the former 0.22-radius fade)


def test_a_closed_eye_seen_small_keeps_a_dark_closure_line(gl_ctx, head):
    """With the eye 32 px wide, as in photos a face detector works on, the closed lid's lash line
    stays a dark line: the two rows of strands blend to their mean coverage (one row of thinner
    strands gave 22 grey levels against the lid above it here)."""
    from animator.render.materials import LASH_LENGTH_UPPER, head_materials
    m = head_materials(head)
    v = head.vertices
    lash = head.parts == head.part_names.index("eyelash")
    upper = lash & (v[:, 0] > 0) & (m.params[:, 0] == np.float32(LASH_LENGTH_UPPER))
    c, rad = m.eye_centers[0], m.eye_radius
    r = _renderer(gl_ctx, head)
    w = np.zeros(len(head.actions))
    w[list(head.actions).index("left_eye_closed")] = 1.0
    pose = head.blend(w)
    r.update_vertices(pose)
    zoom = 1.5
    img = r.render(background=(0, 0, 0), zoom=zoom, light_dir=(0.0, 0.3, 1.0)).astype(float).mean(axis=2)
    eye_px = np.linalg.norm(np.diff(r.project_points(head.landmark_points()[[42, 45]], zoom=zoom), axis=0))
    roots = upper & (np.linalg.norm(pose - c, axis=1) - rad < 0.05 * rad)
    px = np.round(r.project_points(pose[roots], zoom=zoom)).astype(int)
    r.release()
    assert 28 < eye_px < 36
    up = int(0.25 * eye_px)
    line = np.array([img[y - 1:y + 3, x].min() for x, y in px])
    lid = np.array([img[y - up - 1:y - up + 2, x].mean() for x, y in px])
    assert np.median(lid - line) > 35, np.median(lid - line)


def test_upper_teeth_show_once_the_lips_part(gl_ctx, head):
    """Just above the upper incisors' edge a frontal render shows the lip while the mouth is
    closed and the teeth (bright, nearly neutral) once it opens a little: MakeHuman's helper teeth
    sat hidden behind the upper lip at every opening (``UPPER_TEETH_SHIFT``)."""
    r = _renderer(gl_ctx, head)
    opened = list(head.actions).index("mouth_opened")
    teeth = head.parts == head.part_names.index("teeth")
    upper = teeth & (np.linalg.norm(head.deltas[opened], axis=1) < 1e-9)   # they do not move with the jaw
    v = head.vertices
    mid = np.flatnonzero(upper & (np.abs(v[:, 0]) < 0.4))
    edge = mid[np.argmin(v[mid, 1])]                    # the middle incisors' edge
    kw = dict(zoom=1.6, light_dir=(0.0, 0.3, 1.0))
    w = np.zeros(len(head.actions))
    seen = {}
    for amount in (0.0, 0.15, 0.3):
        w[opened] = amount
        pose = head.blend(w)
        r.update_vertices(pose)
        img = r.render(background=(0, 0, 0), **kw).astype(float)
        y, x = _visible_pixel(r, pose[edge] + [0.0, 0.1, 0.0], dict(zoom=kw["zoom"]))
        seen[amount] = img[y - 1:y + 2, x - 1:x + 2].reshape(-1, 3).mean(axis=0)
    r.release()
    lip = seen[0.0]
    assert lip[0] > lip[2] + 60, seen                     # closed: the red of the lip
    for amount in (0.15, 0.3):
        c = seen[amount]
        assert c.mean() > 170 and c.max() - c.min() < 40, seen   # parted: the teeth


def test_classic_look_is_the_old_renderer(gl_ctx, head):
    """The 'before' of benchmarks.realism: no materials, shadows, SH or tone curve in the program."""
    from animator.render.renderer import HeadRenderer, part_colors
    r = HeadRenderer(ctx=gl_ctx, width=64, height=64, manage_current=True)
    r.look = "classic"
    r.set_mesh(head.vertices, head.faces, colors=part_colors(head.parts, head.part_names))
    feats = dict(r._features("skin"))
    assert feats["MATERIALS"] == feats["SHADOWS"] == feats["SH_AMBIENT"] == feats["TONEMAP"] == 0
    img = r.render()
    assert img.mean() > 5
    r.release()


def test_ambient_occlusion_open_on_a_sphere_low_in_cavities(gl_ctx, head):
    from animator.render.occlusion import vertex_occlusion
    from tests.animator.conftest import uv_sphere
    v, f, n = uv_sphere(1.0, 24, 48)
    with gl_ctx:
        ao_sphere = vertex_occlusion(v, f, n, n_directions=32, size=128, ctx=gl_ctx, cache=False)
        ao = vertex_occlusion(head.vertices, head.faces, head.normals(), n_directions=32, size=128, ctx=gl_ctx,
                              cache=False)
    assert ao_sphere.min() > 0.95                         # nothing hides a convex surface
    lm, v = head.landmark_points(), head.vertices

    def at(p, k=5):
        return ao[np.argsort(np.linalg.norm(v - p, axis=1))[:k]].mean()
    assert at(lm[19] + [0, 2.5, 0.5]) > 0.9               # the forehead sees the whole sky
    assert at(lm[39]) < 0.7                               # the inner eye corner does not
    assert ao[head.parts == head.part_names.index("teeth")].mean() < 0.3   # teeth behind closed lips


def test_the_cut_neck_fades_into_the_background(gl_ctx, head):
    """As a layer (rendered over black and over white, ``render_layer``), the realistic look's
    coverage falls smoothly to 0 over the lowest tenth of the head (the cut neck) and stays 1 on
    the face; neck_fade 0 keeps the cut. Over a background the layer shows it through the fade."""
    from animator.render.renderer import over_background
    r = _renderer(gl_ctx, head, size=(240, 320))
    kw = dict(yaw=10.0)

    def coverage():
        return r.render_layer(**kw)[1][..., 0].astype(float)
    colour, cov = r.render_layer(**kw)
    green = np.zeros(colour.shape, np.uint8)
    green[..., 1] = 255
    shown = over_background(colour, cov, green)
    faded = coverage()
    r.neck_fade = 0.0
    assert dict(r._features("skin"))["NECK_FADE"] == 0
    hard = coverage()
    lm = head.landmark_points()
    y_chin, x_chin = _visible_pixel(r, lm[8], kw)
    y_nose, x_nose = _visible_pixel(r, lm[30], kw)
    r.neck_fade = 1.5
    with pytest.raises(ValueError, match="neck_fade"):
        r.render(**kw)
    r.release()
    rows = np.nonzero((hard > 0.5).any(axis=1))[0]
    bottom = rows.max()                                  # the lowest row of the hard cut
    assert hard[bottom - 2, :].max() > 0.99              # a hard cut: fully covered to the edge
    assert faded[bottom - 2, :].max() < 0.2              # faded: almost gone there
    # the fade is gradual (no new hard edge): along the neck's centre column it climbs in steps
    col = faded[y_chin + 5:bottom + 1, x_chin]
    assert np.all(np.diff(col) < 0.25) and col[0] > 0.95
    assert faded[y_nose, x_nose] == pytest.approx(1.0, abs=0.01)   # the face is untouched
    np.testing.assert_array_equal(shown[y_nose, x_nose], np.round(colour[y_nose, x_nose]).astype(np.uint8))
    assert tuple(shown[0, 0]) == (0, 255, 0)                       # the background where the head is not
    mid = (faded > 0.3) & (faded < 0.7)                            # the fade mixes the two
    assert mid.any() and (shown[mid][:, 1] < 250).all() and (shown[mid][:, 0] > 5).all()
    with pytest.raises(ValueError, match="render_layer"):
        r.render_layer(background=(0, 0, 0))
    assert faded[y_chin, x_chin] == pytest.approx(1.0, abs=0.01)
