"""Issue 17: several faces per image - each face its own record; .pts name_1/name_2, COCO one
annotation per face; import both; training uses every verified face; old projects load unchanged."""

import json
import os

import numpy as np
import pytest

from aam.imageio import save_image
from aam.templates import IMM73
from labeler.project import Project, record_filename
from labeler.recovery import RecoveryJournal

from .conftest import synthetic_face


def group_photo(w=600, h=240):
    """Three bright ellipses side by side: a 'group photo' of three faces."""
    img = np.concatenate([synthetic_face(200, h, seed=s) for s in range(3)], axis=1)
    return img[:, :w]


def face_shape(k, jitter=0.0):
    return IMM73.mean_shape * 50 + [100 + 200 * k, 120] + jitter


@pytest.fixture
def group_project(tmp_path):
    folder = tmp_path / "group"
    folder.mkdir()
    save_image(str(folder / "party.png"), group_photo())
    save_image(str(folder / "solo.png"), synthetic_face())
    p = Project.create(folder, template=IMM73)
    i = p.index_of("party.png")
    assert p.add_face(i) == 2 and p.add_face(i) == 3
    for k in range(3):
        p.set_points(i, face_shape(k), status="verified", face=k + 1, action=[None, "smile", "mouth_opened"][k])
    return p


def test_each_face_is_its_own_record(group_project, tmp_path):
    p = group_project
    i = p.index_of("party.png")
    q = Project.open(p.folder)
    assert q.n_faces(i) == 3 and q.n_faces("solo.png") == 1
    assert [q.record(i, f).action for f in (1, 2, 3)] == [None, "smile", "mouth_opened"]
    np.testing.assert_allclose(q.record(i, 3).points, face_shape(2), atol=1e-4)
    assert q.status(i) == "verified" and q.status("solo.png") == "unlabelled"
    assert q.face_counts() == {"unlabelled": 1, "auto": 0, "verified": 3}
    assert len(q.verified_items()) == 3  # training and evaluation use every verified face
    # one face set back to auto: the image is no longer verified, the other faces still are
    q.set_points(i, face_shape(1), status="auto", face=2)
    r = Project.open(p.folder)
    assert r.status(i) == "auto" and r.status(i, 1) == "verified" and len(r.verified_items()) == 2
    assert os.path.basename(r.record_path(i, 1)) == record_filename("party.png")  # face 1: the old name


def test_pts_round_trip_with_300w_names(group_project, tmp_path):
    out = group_project.export_pts(tmp_path / "pts")
    assert sorted(os.path.basename(x) for x in out) == ["party_1.pts", "party_2.pts", "party_3.pts"]
    folder = tmp_path / "again"
    folder.mkdir()
    save_image(str(folder / "party.png"), group_photo())
    q = Project.create(folder, template=IMM73)
    res = q.import_pts(tmp_path / "pts")
    assert res["imported"] == 3 and res["errors"] == []
    assert q.n_faces(0) == 3
    for k in range(3):
        np.testing.assert_allclose(q.record(0, k + 1).points, face_shape(k), atol=1e-3)


def test_coco_one_annotation_per_face_round_trip(group_project, tmp_path):
    from pycocotools.coco import COCO

    path = str(tmp_path / "kp.json")
    assert group_project.export_coco(path, statuses=("verified",)) == 3
    c = COCO(path)
    img_id = [im["id"] for im in c.dataset["images"] if im["file_name"] == "party.png"][0]
    anns = c.loadAnns(c.getAnnIds(imgIds=[img_id]))
    assert len(anns) == 3 and all(a["num_keypoints"] == 73 for a in anns)
    xs = sorted(a["bbox"][0] for a in anns)
    assert xs[0] < 150 < xs[1] < 350 < xs[2]  # three different people
    folder = tmp_path / "c"
    folder.mkdir()
    save_image(str(folder / "party.png"), group_photo())
    q = Project.create(folder, template=IMM73)
    res = q.import_coco(path)
    assert res["imported"] == 3 and q.n_faces(0) == 3
    for k in range(3):
        np.testing.assert_allclose(q.record(0, k + 1).points, face_shape(k), atol=1e-3)


def test_old_single_face_project_loads_unchanged(synth_project):
    p = synth_project
    p.set_points(0, IMM73.mean_shape * 60 + [160, 120])
    m = json.load(open(p.manifest_path))
    assert "faces" not in m  # nothing new is written for single-face projects
    rec = json.load(open(p.record_path(0)))
    assert "face" not in rec
    idx = json.load(open(os.path.join(p.annotations_dir, "_index.json")))
    assert "faces" not in idx and idx["images"]["img_00.png"]["status"] == "verified"
    q = Project.open(p.folder)
    assert q.n_faces(0) == 1 and q.status(0) == "verified" and len(q.verified_items()) == 1


def test_journal_restores_each_face(group_project):
    p = group_project
    i = p.index_of("party.png")
    j = RecoveryJournal(p.folder)
    a = p.record(i, 2).copy()
    a.points = a.points + 3
    b = p.record(i, 3).copy()
    b.status = "auto"
    j.append(a)
    j.append(b)
    j.close()
    q = Project.open(p.folder)
    assert sorted(RecoveryJournal(p.folder).pending(q)) == ["party.png#2", "party.png#3"]
    RecoveryJournal(p.folder).restore(q)
    r = Project.open(p.folder)
    np.testing.assert_allclose(r.record(i, 2).points, face_shape(1) + 3, atol=1e-4)
    assert r.status(i, 3) == "auto" and r.status(i, 1) == "verified"


def test_placement_takes_the_detection_that_overlaps_the_face():
    from types import SimpleNamespace

    from labeler.label_tab import face_detection

    dets = [SimpleNamespace(box=(50 + 200 * k, 60, 100, 120), score=1.0 + k, size=100.0) for k in range(3)]
    # a face with points takes the detection over it, not the best-scoring one
    assert face_detection(dets, face_shape(0), []) is dets[0]
    assert face_detection(dets, face_shape(1), []) is dets[1]
    # a new face takes the best detection no other face covers
    empty = np.full((73, 2), np.nan)
    assert face_detection(dets, empty, [face_shape(2)]) is dets[1]
    assert face_detection(dets, empty, [face_shape(1), face_shape(2)]) is dets[0]
    assert face_detection(dets, empty, [face_shape(k) for k in range(3)]) is None
    assert face_detection(dets, face_shape(0) + [1000, 0], []) is None  # nothing there: no one else's face


@pytest.mark.gui
def test_faces_in_the_label_tab(group_project, make_window):
    pytest.importorskip("pytestqt")
    p = group_project
    w = make_window(p.folder)
    lt = w.label_tab
    i = p.index_of("party.png")
    lt.open_image(i)
    assert lt.current_face == 1 and lt.face_combo.count() == 3
    assert "(3 faces, 3 ✔)" in lt.list_panel.model.data(lt.list_panel.model.index(i))
    lt.select_face(2)
    doc2, stack2 = lt.current_doc()
    np.testing.assert_allclose(doc2.points, face_shape(1), atol=1e-4)
    lt.editor.set_selection([5])
    lt.editor.nudge(4, 0)
    lt.select_face(3)  # switching faces saves the one left; each face has its own undo history
    assert not stack2.isClean() or Project.open(p.folder).record(i, 2).points[5, 0] == pytest.approx(face_shape(1)[5, 0] + 4, abs=1e-3)
    doc3, stack3 = lt.current_doc()
    assert stack3 is not stack2 and stack3.count() == 0
    n = lt.add_face()
    assert n == 4 and lt.current_face == 4 and Project.open(p.folder).n_faces(i) == 4
    assert lt.current_doc()[0].status == "auto"  # placed (no detection left on these synthetic faces: centre)
    lt.save_all()
    q = Project.open(p.folder)
    assert q.status(i, 4) == "auto" and q.status(i) == "auto" and len(q.verified_items()) == 3
