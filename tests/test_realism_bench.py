"""benchmarks.realism: face-frame offsets (a systematic shift is told apart from the spread) and
moving a render without wrapping it round."""

import numpy as np

from animator.render.renderer import shifted
from benchmarks.realism import face_frame_offsets


def _face(angle_deg, scale, shift):
    from aam.templates import IBUG68
    g = np.asarray(IBUG68.mean_shape, dtype=np.float64) * scale
    a = np.radians(angle_deg)
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    return g @ rot.T + shift


def test_a_constant_upward_offset_in_the_face_frame_is_systematic_not_spread():
    results, truths = [], []
    for k, (angle, scale) in enumerate([(0, 100), (20, 150), (-15, 80)]):
        g = _face(angle, scale, np.array([300.0, 200.0]) + k)
        right = (g[45] - g[36]) / np.linalg.norm(g[45] - g[36])
        up = np.array([right[1], -right[0]])             # image y points down: up is towards the brows
        if (g[27] - g[57]) @ up < 0:
            up = -up
        d = np.linalg.norm(g[45] - g[36])
        p = g + 0.05 * d * up                            # dlib 5 % of the eye distance above, every point
        results.append({"detected": True, "points": p.tolist()})
        truths.append(g)
    results.append({"detected": False, "points": None})
    truths.append(truths[0])
    out = face_frame_offsets(results, truths)
    for group in ("jaw", "brows", "nose", "eyes", "mouth", "all"):
        assert abs(out[group]["up"] - 0.05) < 1e-9 and abs(out[group]["right"]) < 1e-9
        assert abs(out[group]["mean_offset"] - 0.05) < 1e-9
        assert out[group]["spread"] < 1e-9 and out[group]["residual"] < 1e-9
    assert face_frame_offsets([{"detected": False, "points": None}], truths[:1]) == {}


def test_moving_a_render_brings_in_the_fill_instead_of_wrapping_the_far_border_round():
    a = np.arange(20, dtype=np.float32).reshape(4, 5)
    up_left = shifted(a, -1, -2, -1.0)            # a neck cut by the bottom must not reappear on top
    np.testing.assert_array_equal(up_left[:3, :3], a[1:, 2:])
    assert (up_left[3] == -1).all() and (up_left[:, 3:] == -1).all()
    down_right = shifted(a[..., None], 2, 1, 9.0)[..., 0]
    np.testing.assert_array_equal(down_right[2:, 1:], a[:2, :4])
    assert (down_right[:2] == 9).all() and (down_right[:, 0] == 9).all()
    np.testing.assert_array_equal(shifted(a, 0, 0, 0.0), a)
