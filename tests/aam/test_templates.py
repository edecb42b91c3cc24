import json

import numpy as np
import pytest

from aam.errors import TemplateError
from aam.templates import IBUG68, IMM73, get_template, load_template, save_template


@pytest.mark.parametrize("t", [IBUG68, IMM73])
def test_builtin_templates_are_consistent(t):
    perm = t.mirror_permutation
    assert np.array_equal(perm[perm], np.arange(t.n_points))  # mirroring twice is the identity
    ms = t.mean_shape
    # The mean is (nearly) symmetric under the mirror, outer-eye distance 1, centred.
    assert np.abs(ms[perm] * [-1, 1] - ms).max() < 0.03
    assert t.normalising_distance(ms) == pytest.approx(1.0, abs=1e-6)
    assert np.allclose(ms.mean(axis=0), 0, atol=1e-6)
    grouped = sorted(i for g in t.groups.values() for i in g)
    assert grouped == list(range(t.n_points))


def test_ibug_right_eye_is_on_image_left():
    ms = IBUG68.mean_shape
    assert ms[36:42, 0].mean() < ms[42:48, 0].mean()
    assert IBUG68.normalising == (36, 45)
    assert ms[8, 1] > ms[30, 1] > ms[27, 1]  # chin below nose tip below nose bridge (y down)


def test_flip_shape_swaps_sides():
    s = IBUG68.mean_shape * 100 + 150
    f = IBUG68.flip_shape(s, 300)
    assert f[36, 0] < f[45, 0]
    assert np.allclose(IBUG68.flip_shape(f, 300), s)


def test_custom_template_round_trip(tmp_path):
    save_template(IMM73, tmp_path / "t.json")
    assert load_template(tmp_path / "t.json") == IMM73
    assert get_template(str(tmp_path / "t.json")) == IMM73
    (tmp_path / "small.json").write_text(json.dumps({"name": "tri", "point_names": 3, "normalising": [0, 1],
                                                     "paths": [{"points": [0, 1, 2], "closed": True}]}))
    t = load_template(tmp_path / "small.json")
    assert t.n_points == 3 and len(t.edges) == 3


@pytest.mark.parametrize("d, words", [
    ({"name": "x", "point_names": 3, "normalising": [0, 5]}, "normalising"),
    ({"name": "x", "point_names": 3, "normalising": [0, 1], "mirror": [[0, 1], [1, 2]]}, "mirror"),
    ({"name": "x", "point_names": 3}, "missing key"),
    ({"name": "x", "point_names": 3, "normalising": [0, 1], "paths": [{"points": [0, 9]}]}, "outside"),
])
def test_bad_templates(tmp_path, d, words):
    (tmp_path / "bad.json").write_text(json.dumps(d))
    with pytest.raises(TemplateError, match=words):
        load_template(tmp_path / "bad.json")


def test_unknown_template_name():
    with pytest.raises(TemplateError, match="unknown template"):
        get_template("nope")
