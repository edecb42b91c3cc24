"""benchmarks.realism: face-frame offsets (a systematic shift is told apart from the spread), the
detector box's relation to a face carried from one face to another, and moving a render without
wrapping it round."""

import numpy as np

from animator.render.renderer import shifted
from benchmarks.realism import (FACTORS, box_from_relation, box_relation, face_frame_offsets, factor_scenes,
                                labelled_photos, mean_ci95, random_scenes)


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


def test_a_box_relation_measured_on_faces_places_the_same_box_on_another_face():
    """The box check's relation is in the face's own terms (eye distance, landmarks' mean): faces of
    other sizes and places get the box that relation says, and undetected faces do not count."""
    faces = [_face(0, 100, np.array([300.0, 200.0])), _face(0, 160, np.array([120.0, 400.0]))]
    results = []
    for g in faces:
        d = np.linalg.norm(g[45] - g[36])
        c = g.mean(axis=0) + np.array([0.0, -0.1]) * d          # 0.1 eye distances above the mean
        results.append({"detected": True, "box": [c[0] - 0.9 * d, c[1] - 0.9 * d, c[0] + 0.9 * d, c[1] + 0.9 * d]})
    results.append({"detected": False, "box": None})
    rel = box_relation(results, faces + [faces[0]])
    np.testing.assert_allclose(rel, [0.0, -0.1, 1.8], atol=1e-9)
    other = _face(0, 60, np.array([500.0, 90.0]))
    d = np.linalg.norm(other[45] - other[36])
    box = box_from_relation(other, rel)
    np.testing.assert_allclose([(box[0] + box[2]) / 2, (box[1] + box[3]) / 2], other.mean(axis=0) + [0, -0.1 * d])
    assert abs((box[2] - box[0]) - 1.8 * d) < 1e-9 and abs((box[3] - box[1]) - 1.8 * d) < 1e-9
    assert box_relation([{"detected": False, "box": None}], faces[:1]) is None


def test_box_check_refuses_a_folder_without_labelled_photos_before_rendering(tmp_path):
    import pytest

    for folder in (tmp_path / "missing", tmp_path):
        with pytest.raises(ValueError, match="labelled photos|annotation"):
            labelled_photos(str(folder))


def test_factor_scenes_hold_one_cause_each_and_keep_the_mixes_lights_and_backgrounds():
    """``--factors``: each scene set changes only its factor (the action weights or the turn, no
    pitch or roll) and keeps what the random scenes give (lights, sizes, backgrounds)."""
    from animator.rig.actions import EXPRESSIVE_ACTIONS

    base = random_scenes(4, 107)
    neutral = factor_scenes(4, 7, "neutral")
    assert all(not s["weights"].any() and s["yaw"] == 0 and s["pitch"] == 0 and s["roll"] == 0 for s in neutral)
    assert [s["background_seed"] for s in neutral] == [s["background_seed"] for s in base]
    np.testing.assert_allclose([s["light_dir"] for s in neutral], [s["light_dir"] for s in base])
    assert [s["yaw"] for s in factor_scenes(4, 7, "yaw_20")] == [-20.0, 20.0, -20.0, 20.0]
    eyes = factor_scenes(2, 7, "eyes_closed_0.8")[0]["weights"]
    want = np.zeros(len(EXPRESSIVE_ACTIONS))
    want[[EXPRESSIVE_ACTIONS.index("right_eye_closed"), EXPRESSIVE_ACTIONS.index("left_eye_closed")]] = 0.8
    np.testing.assert_allclose(eyes, want)
    assert set(FACTORS) >= {"neutral", "yaw_20", "eyes_closed_0.8"}


def test_moving_a_render_brings_in_the_fill_instead_of_wrapping_the_far_border_round():
    a = np.arange(20, dtype=np.float32).reshape(4, 5)
    up_left = shifted(a, -1, -2, -1.0)            # a neck cut by the bottom must not reappear on top
    np.testing.assert_array_equal(up_left[:3, :3], a[1:, 2:])
    assert (up_left[3] == -1).all() and (up_left[:, 3:] == -1).all()
    down_right = shifted(a[..., None], 2, 1, 9.0)[..., 0]
    np.testing.assert_array_equal(down_right[2:, 1:], a[:2, :4])
    assert (down_right[:2] == 9).all() and (down_right[:, 0] == 9).all()
    np.testing.assert_array_equal(shifted(a, 0, 0, 0.0), a)


def test_the_mean_s_interval_holds_the_mean_and_narrows_with_more_renders():
    rng = np.random.default_rng(1)
    few, many = rng.gamma(4.0, 0.009, 80), rng.gamma(4.0, 0.009, 800)
    lo, hi = mean_ci95(few)
    assert lo < few.mean() < hi and hi - lo > 0.002
    lo2, hi2 = mean_ci95(many)
    assert lo2 < many.mean() < hi2 and (hi2 - lo2) < 0.5 * (hi - lo)
    assert mean_ci95(few) == [lo, hi]                      # the same interval on a re-run
    assert mean_ci95([0.03]) is None
