"""Malformed project files raise ProjectError naming the file; a bug (TypeError) is never read as a bad file."""

import json
import os

import numpy as np
import pytest

from aam.errors import ProjectError
from labeler.project import PROJECT_FILE, ImageRecord, Project
from labeler.recovery import RecoveryJournal


def good_record(n=5):
    return {"version": 1, "image": "a.png", "points": [[1.0, 2.0]] * n, "status": "auto"}


@pytest.mark.parametrize("change, message", [
    ({"version": "1"}, "format version"),
    ({"version": 99}, "newer version"),
    ({"image": 3}, "'image' must be a string"),
    ({"points": [[1.0, 2.0]] * 4}, "expected 5 points"),
    ({"points": [[1.0, 2.0]] * 4 + [[10 ** 400, 0]]}, "point 4 is not a finite coordinate"),
    ({"points": [[1.0, 2.0]] * 4 + [[True, 0]]}, "point 4 must be"),
    ({"visibility": [2, 2, 2, 2, 3]}, "visibility"),
    ({"status": ["auto"]}, "unknown status"),
    ({"action": {"smile": 1}}, "basic-action tag"),
    ({"locked": 3}, "'locked' must be a list"),
    ({"locked": [7]}, "locked point index 7"),
    ({"size": [640.0, 480]}, "'size'"),
    ({"stamp": {"size": "big"}}, "'stamp'"),
])
def test_malformed_records_name_the_file_and_the_problem(change, message):
    d = dict(good_record(), **change)
    with pytest.raises(ProjectError, match=message) as e:
        ImageRecord.from_dict(d, 5, source="/p/annotations/a.png.json")
    assert str(e.value).startswith("/p/annotations/a.png.json: malformed annotation")
    for missing in ("image", "points"):
        d = good_record()
        del d[missing]
        with pytest.raises(ProjectError, match=f"missing key '{missing}'"):
            ImageRecord.from_dict(d, 5, source="x.json")
    with pytest.raises(ProjectError, match="top level must be an object"):
        ImageRecord.from_dict([1], 5, source="x.json")
    rec = ImageRecord.from_dict(good_record(), 5)
    np.testing.assert_array_equal(rec.points, [[1.0, 2.0]] * 5)


def test_a_type_error_in_our_code_is_not_reported_as_a_bad_file(monkeypatch):
    def broken_init(self, *args, **kwargs):
        raise TypeError("a bug, not a bad file")

    monkeypatch.setattr(ImageRecord, "__init__", broken_init)
    with pytest.raises(TypeError, match="a bug"):
        ImageRecord.from_dict(good_record(), 5, source="x.json")


def _manifest(folder, **change):
    d = json.load(open(folder / PROJECT_FILE))
    d.update(change)
    json.dump(d, open(folder / PROJECT_FILE, "w"))


@pytest.mark.parametrize("change, message", [
    ({"format": "other"}, "not an aam-workbench project manifest"),
    ({"version": True}, "bad format version"),
    ({"template": 5}, "'template' must be an object"),
    ({"template": "no-such-scheme"}, "bad template"),
    ({"images": {"a": 1}}, "'images' must be a list"),
    ({"images": [["img_00.png"]]}, "image paths must be strings"),
    ({"images": ["img_00.png", "img_00.png"]}, "listed twice"),
    ({"settings": []}, "'settings' must be an object"),
])
def test_malformed_manifests_name_the_file(synth_project, change, message):
    folder = synth_project.folder
    from pathlib import Path
    _manifest(Path(folder), **change)
    with pytest.raises(ProjectError, match=message) as e:
        Project.open(folder)
    assert str(e.value).startswith(os.path.join(folder, PROJECT_FILE))


def test_journal_skips_damaged_lines_but_not_bugs(synth_project, monkeypatch):
    p = synth_project
    j = RecoveryJournal(p.folder)
    rec = p.record(0).copy()
    rec.points = np.full((p.template.n_points, 2), 50.0)
    rec.status = "verified"
    j.append(rec)
    j.close()
    with open(j.path, "ab") as f:
        f.write(b'{"crc": NaN, "seq": 1, "time": 0, "record": {}}\n')   # a constant we never write
        f.write(b'[1, 2, 3]\n')                                        # not an object
        f.write(b'{"crc": 1, "seq": 2, "time": 0, "record": {}}\n')    # checksum mismatch
        f.write(b'\xff\xfe garbage\n')                                 # not UTF-8
    entries, damaged = RecoveryJournal(p.folder).entries(p.template.n_points)
    assert len(entries) == 1 and damaged == 4
    np.testing.assert_array_equal(entries[0][2].points, rec.points)

    def bug(*a, **k):
        raise TypeError("a bug in the record parser")

    monkeypatch.setattr(ImageRecord, "from_dict", bug)
    with pytest.raises(TypeError, match="a bug"):
        RecoveryJournal(p.folder).entries(p.template.n_points)


def test_start_shapes_file_is_validated_explicitly(tmp_path):
    from aam.errors import LandmarkFileError
    from labeler.cli import load_start_shapes

    pts = [[float(i), 2.0 * i] for i in range(68)]
    good = tmp_path / "s.json"
    good.write_text(json.dumps({"images": [{"image": "a.png", "init_procrustes": pts, "gt": pts},
                                           {"image": "b.jpg", "init": pts}]}))
    got = load_start_shapes(good)
    assert sorted(got) == ["a", "b"] and got["b"][1] is None
    np.testing.assert_array_equal(got["a"][0], np.array(pts))
    flat = tmp_path / "flat.json"
    flat.write_text(json.dumps({"c.png": pts}))
    assert list(load_start_shapes(flat)) == ["c"]
    for body, message in [
        ([1, 2], "expected an object"),
        ({"images": {"a": 1}}, "'images' must be a list"),
        ({"images": [{"init": pts}]}, r"images\[0\] must be an object with an 'image' name"),
        ({"images": [{"image": "a.png", "gt": pts}]}, "a.png: no 'init_procrustes' or 'init'"),
        ({"images": [{"image": "a.png", "init": [[1, "x"]]}]}, "list of \\[x, y\\] points"),
        ({"images": [{"image": "a.png", "init": pts, "gt": pts[:10]}]}, "'gt' has 10 points"),
        ({"a.png": 5}, "list of \\[x, y\\] points"),
    ]:
        f = tmp_path / "bad.json"
        f.write_text(json.dumps(body))
        with pytest.raises(LandmarkFileError, match=message) as e:
            load_start_shapes(f)
        assert str(e.value).startswith(str(f))
    f.write_text("{not json")
    with pytest.raises(LandmarkFileError, match="cannot read start shapes"):
        load_start_shapes(f)
