"""The realistic look's neck shade under the jaw and the hairline down the temples.

Tests on the default head need it cached or downloadable (``head``, skips without); the render
test needs an OpenGL 3.3 context (``gl_ctx``, skips without).
"""

import numpy as np
import pytest


def _nearest(v, p, mask, k=6):
    """Boolean mask of the ``k`` vertices in ``mask`` nearest the point ``p``."""
    d = np.linalg.norm(v - np.asarray(p, dtype=np.float64), axis=1) + 1e9 * ~mask
    out = np.zeros(len(v), bool)
    out[np.argsort(d)[:k]] = True
    return out


def _places(head):
    v, skin = head.vertices, head.parts == head.part_names.index("skin")
    lm = head.landmark_points()
    return v, skin, lm, {
        # the front of the neck, 2.2 cm below the chin and 5 cm behind it
        "neck": _nearest(v, lm[8] + [0.0, -2.2, -5.2], skin, k=4),
        "cheek": _nearest(v, lm[[2, 31]].mean(0) + [0.0, 0.5, 3.0], skin),
        "chin": _nearest(v, lm[8] + [0.0, 1.0, 0.0], skin),          # the chin itself, above its outline
        "nape": _nearest(v, [0.0, -12.0, -8.0], skin),
    }


def test_neck_shade_is_below_the_jaw_line_only(head):
    from animator.render.materials import neck_shade
    v, skin, lm, at = _places(head)
    s = neck_shade(v, lm[:17])
    assert s.shape == (len(v),) and s.min() >= 0.0 and s.max() <= 1.0
    assert s[at["neck"]].min() > 0.9
    assert s[at["cheek"]].max() == 0.0
    assert s[at["chin"]].max() < 0.01                     # the chin above its outline: (almost) none
    assert s[at["nape"]].max() == 0.0                     # the back of the neck is not shaded


def test_materials_darken_the_neck_not_the_face(head):
    from animator.render.materials import DEFAULT_NECK_SHADE, head_materials
    from animator.render.renderer import srgb_to_linear
    v, skin, lm, at = _places(head)
    shaded = srgb_to_linear(head_materials(head, occlusion=False).albedo)
    plain = srgb_to_linear(head_materials(head, occlusion=False, neck=0.0).albedo)
    ratio = shaded[at["neck"]].sum(axis=1) / plain[at["neck"]].sum(axis=1)
    assert ratio == pytest.approx(np.full(len(ratio), 1.0 - DEFAULT_NECK_SHADE), abs=0.03)
    np.testing.assert_allclose(shaded[at["cheek"]], plain[at["cheek"]])
    np.testing.assert_allclose(shaded[at["chin"]], plain[at["chin"]], rtol=0.01)
    with pytest.raises(ValueError, match="neck"):
        head_materials(head, occlusion=False, neck=1.0)


def test_hairline_comes_down_the_temple_in_front_of_the_ear(head):
    from animator.render.materials import hair_amount, head_region_masks
    v, skin, lm, at = _places(head)
    ears = head_region_masks(head).get("ears")
    brow_y, front_z = float(lm[17:27, 1].mean()), float(lm[17:27, 2].mean())
    h = hair_amount(v, brow_y, front_z, ears)
    for side in (-1.0, 1.0):
        # the sideburn: half a centimetre below the brows' height, 7 cm behind them, just in front of the ear's top
        temple = _nearest(v, [side * 7.3, brow_y - 0.5, front_z - 7.0], skin & (v[:, 0] * side > 5.0), k=3)
        assert h[temple].mean() > 0.9
    assert h[at["cheek"]].max() == 0.0
    # the face's outline at the ears (jaw points 0 and 16) stays bare, and so do the ears
    for k in (0, 16):
        assert h[_nearest(v, lm[k], skin, k=3)].max() < 0.05
    if ears is not None:
        assert h[ears > 0.5].max() < 0.05
    # the forehead below the hairline stays bare
    assert h[_nearest(v, lm[[19, 24]].mean(0) + [0.0, 3.0, 0.0], skin)].max() == 0.0


def test_rendered_neck_under_the_chin_is_darker_and_the_cheek_is_not(gl_ctx, head):
    from animator.render.materials import head_materials
    from animator.render.renderer import HeadRenderer, srgb_to_linear
    v, skin, lm, at = _places(head)
    pose = dict(zoom=1.3, pitch=-15.0)                            # chin up: the neck under it shows
    kw = dict(pose, light_dir=(0.3, 0.2, 1.0))                    # a low frontal key: no shadow cast on the neck
    images = []
    r = HeadRenderer(ctx=gl_ctx, width=320, height=320, manage_current=True)
    r.set_quality("high")
    for neck in (0.0, 0.25):
        r.set_mesh(head.vertices, head.faces, uvs=head.uvs, materials=head_materials(head, neck=neck))
        images.append(r.render(background=(0, 0, 0), **kw).astype(float))
    pix = {}
    for name in ("neck", "cheek"):
        p = r.project_points(v[at[name]], **pose)
        pix[name] = np.round(p).astype(int)
    r.release()
    plain, shaded = images

    def lum(img, name):
        """Mean linear luminance-ish value of the pixels the points project to."""
        x, y = pix[name].T
        return srgb_to_linear(img[y, x] / 255.0).mean()
    assert lum(plain, "neck") > 0.1                               # lit, so the shade shows
    # visibly darker (more than 10 % in linear light after the tone curve), yet not in shadow
    assert 0.6 * lum(plain, "neck") < lum(shaded, "neck") < 0.9 * lum(plain, "neck")
    assert lum(shaded, "cheek") == pytest.approx(lum(plain, "cheek"), rel=0.01)
