import json

import numpy as np
import pytest

from aam.errors import LandmarkFileError
from aam.landmarks import (CocoAnnotation, CocoKeypoints, coco_skeleton, format_pts, read_asf, read_coco,
                           read_landmarks, read_pts, write_asf, write_coco, write_pts)
from aam.templates import IBUG68, IMM73
from tests.conftest import dataset_path


def test_pts_round_trip_is_exact(tmp_path):
    rng = np.random.default_rng(0)
    shape = rng.uniform(0, 1000, (68, 2))
    write_pts(tmp_path / "a.pts", shape)
    back = read_pts(tmp_path / "a.pts", 68)
    assert np.array_equal(back, shape)


def test_pts_is_one_based_on_disk(tmp_path):
    write_pts(tmp_path / "a.pts", np.array([[0.0, 0.0], [9.5, 4.25], [1, 2]]))
    text = (tmp_path / "a.pts").read_text()
    assert "1.0 1.0" in text and "10.5 5.25" in text and "n_points: 3" in text


def test_pts_without_header(tmp_path):
    (tmp_path / "h.pts").write_text("11 21\n12.5 22\n13 23\n")
    assert np.allclose(read_pts(tmp_path / "h.pts"), [[10, 20], [11.5, 21], [12, 22]])


def test_real_pts_file_matches_manual_parse():
    p = dataset_path("lfpw", "testset", "image_0001.pts")
    t = open(p).read()
    manual = np.array(t[t.index("{") + 1:t.index("}")].split(), float).reshape(-1, 2) - 1
    assert np.array_equal(read_pts(p, 68), manual)


@pytest.mark.parametrize("text, words", [
    ("version: 1\nn_points: 3\n{\n1 2\n3 4\n}\n", "header says 3"),
    ("version: 1\nn_points: 2\n{\n1 2\n3 4\n", "closing"),
    ("version: 1\nn_points: 2\n{\n1 2\n3 nan\n}\n", "not finite"),
    ("version: 1\nn_points: 2\n{\n1 2\n3 x\n}\n", "not a number"),
    ("version: 1\nn_points: 2\n{\n1 2 3\n3 4\n}\n", "expected 'x y'"),
    ("", "no points"),
])
def test_malformed_pts_raise_clear_errors(tmp_path, text, words):
    (tmp_path / "bad.pts").write_text(text)
    with pytest.raises(LandmarkFileError, match=words) as e:
        read_pts(tmp_path / "bad.pts")
    assert "bad.pts" in str(e.value)


def test_wrong_point_count_is_reported(tmp_path):
    write_pts(tmp_path / "a.pts", np.zeros((5, 2)))
    with pytest.raises(LandmarkFileError, match="has 5 points, the template expects 68"):
        read_pts(tmp_path / "a.pts", 68)


def test_asf_round_trip_is_exact(tmp_path):
    src = dataset_path("imm_frontal", "01_01.asf")
    a = read_asf(src, 73)
    px = a.to_pixels(800, 600)
    write_asf(tmp_path / "b.asf", px, 800, 600, asf=a, host_image=a.host_image)
    b = read_asf(tmp_path / "b.asf")
    assert np.array_equal(a.relative, b.relative)
    assert np.array_equal(a.connects_from, b.connects_from) and np.array_equal(a.connects_to, b.connects_to)
    assert b.host_image == "01_01.jpg"
    # Written from the template alone, paths and connectivity are the IMM ones.
    write_asf(tmp_path / "c.asf", px, 800, 600, template=IMM73)
    c = read_asf(tmp_path / "c.asf")
    assert np.array_equal(c.path_ids, a.path_ids) and np.array_equal(c.types, a.types)
    assert np.array_equal(c.connects_to, a.connects_to)
    assert np.allclose(read_landmarks(tmp_path / "c.asf", 73, (800, 600)), px, atol=1e-9)


def test_asf_truncated(tmp_path):
    src = dataset_path("imm_frontal", "01_01.asf")
    lines = open(src).read().splitlines()
    (tmp_path / "t.asf").write_text("\n".join(lines[:40]))
    with pytest.raises(LandmarkFileError, match="truncated"):
        read_asf(tmp_path / "t.asf")


def test_coco_round_trip_with_visibility(tmp_path):
    rng = np.random.default_rng(1)
    shape = rng.uniform(0, 300, (68, 2))
    vis = rng.integers(0, 3, 68).astype(np.uint8)
    coco = CocoKeypoints(list(IBUG68.point_names), coco_skeleton(IBUG68),
                         [CocoAnnotation("a.jpg", 320, 300, shape, vis, image_id=7)])
    write_coco(tmp_path / "k.json", coco)
    back = read_coco(tmp_path / "k.json", 68)
    a = back.annotations[0]
    assert a.file_name == "a.jpg" and (a.width, a.height) == (320, 300)
    assert np.array_equal(a.visibility, vis)
    labelled = vis > 0
    assert np.array_equal(a.shape[labelled], shape[labelled])
    assert np.all(np.isnan(a.shape[~labelled]))
    assert back.skeleton == coco_skeleton(IBUG68)
    raw = json.loads((tmp_path / "k.json").read_text())
    assert raw["annotations"][0]["num_keypoints"] == int(labelled.sum())


def test_coco_errors(tmp_path):
    p = tmp_path / "c.json"
    p.write_text(json.dumps({"categories": [{"keypoints": ["a", "b"]}], "images": [{"id": 1, "file_name": "x", "width": 5, "height": 5}],
                             "annotations": [{"image_id": 1, "keypoints": [1, 2, 2]}]}))
    with pytest.raises(LandmarkFileError, match="expected 6 keypoint numbers"):
        read_coco(p)
    p.write_text("{not json")
    with pytest.raises(LandmarkFileError, match="not valid JSON"):
        read_coco(p)


def test_format_pts_rejects_nan():
    with pytest.raises(LandmarkFileError):
        format_pts(np.array([[1.0, np.nan]]))
