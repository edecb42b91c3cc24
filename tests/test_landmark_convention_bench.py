"""benchmarks.landmark_convention: the mouth spacing and nose layout of a face are read in the
face's own frame (rotation, scale and mirror image do not change them), and only near-frontal
closed mouths enter the mouth's figures."""

import numpy as np
import pytest

from benchmarks.landmark_convention import jaw_gaps, mouth_spacing, nose_layout, opening, photo_conventions, turn


def _face(angle_deg=0.0, scale=100.0, mirror=False):
    from aam.templates import IBUG68
    g = np.asarray(IBUG68.mean_shape, dtype=np.float64).copy()
    if mirror:
        g = (g * [-1.0, 1.0])[IBUG68.mirror_permutation]
    a = np.radians(angle_deg)
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    return (g * scale) @ rot.T + [320.0, 240.0]


def _closed(face):
    """``face`` with its inner lips together."""
    inner_upper, inner_lower = [61, 62, 63], [67, 66, 65]
    face[inner_upper] = face[inner_lower] = (face[inner_upper] + face[inner_lower]) / 2
    return face


def test_the_conventions_are_read_in_the_face_frame():
    base = _face()
    for other in (_face(25, 180), _face(-10, 60, mirror=True)):
        for f in (mouth_spacing, nose_layout):
            a, b = f(base), f(other)
            assert a.keys() == b.keys()
            np.testing.assert_allclose([a[k] for k in a], [b[k] for k in a], atol=1e-9)
    s = mouth_spacing(base)
    assert 0 < s["60"] < s["49"] < s["50"] < 0.5          # corner, then along the lip to the middle
    n = nose_layout(base)
    assert n["31_35_above_33"] > n["32_34_above_33"] > 0 and n["31_35_apart"] > n["32_34_apart"] > 0


def test_only_near_frontal_closed_mouths_enter_the_mouth_figures():
    closed = _closed(_face())
    turned = closed.copy()
    turned[27:36, 0] += 0.5 * np.linalg.norm(closed[45] - closed[36])   # the nose far off the jaw's middle
    opened = closed.copy()
    opened[65:68] += [0.0, 30.0]                                       # image y down: the lower inner lip drops
    opened[66] += [0.0, 30.0]
    assert turn(turned) > 0.1 and opening(opened) > 0.02 and turn(closed) < 0.1
    c = photo_conventions([closed, turned, opened])
    assert c["n_frontal"] == 2 and c["n_closed_mouth"] == 1
    assert c["mouth_spacing"]["60"]["mean"] == pytest.approx(mouth_spacing(closed)["60"])
    with pytest.raises(ValueError, match="closed-mouth"):
        photo_conventions([turned, opened])


def test_a_folder_without_labelled_photos_is_refused_by_name(tmp_path, capsys):
    from benchmarks.landmark_convention import main

    with pytest.raises(SystemExit):
        main([str(tmp_path / "missing")])
    err = capsys.readouterr().err
    assert "missing: not a folder of labelled photos" in err and "--box-check" not in err


def test_jaw_gaps_put_the_near_side_first():
    from aam.templates import IBUG68

    face = _closed(_face())
    d = np.linalg.norm(face[45] - face[36])
    face[27:36, 0] += 0.15 * d            # the nose to the image right: the near side is 0-7
    face[:8] = face[8] + (face[:8] - face[8]) * [1.3, 1.0]     # seen wider than the far side
    gaps = jaw_gaps(face)
    assert gaps[:8].mean() > 1.05 * gaps[8:].mean()
    mirrored = (face * [-1.0, 1.0])[IBUG68.mirror_permutation]  # the same face turned the other way
    np.testing.assert_allclose(jaw_gaps(mirrored), gaps, atol=1e-9)
    assert 0.15 <= turn(face) <= 0.3
    c = photo_conventions([_closed(_face()), face], max_turn=0.1, turned=(0.15, 0.3))
    assert c["jaw_gaps"]["frontal"]["n"] == 1 and c["jaw_gaps"]["turned"]["n"] == 1
    np.testing.assert_allclose(c["jaw_gaps"]["turned"]["mean"], gaps, atol=1e-4)
