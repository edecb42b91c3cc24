"""Removing a face of an image (Project.remove_face): the later faces move down one number, the
removed record is kept as a backup, the only face is cleared; read-only projects and unsaved
journalled edits refuse; a removal interrupted at any step is finished at the next open with no
record lost or duplicated."""

import errno
import json
import os
import shutil

import numpy as np
import pytest

import labeler.project as project_mod
from aam.errors import ProjectError
from aam.imageio import save_image
from aam.templates import IMM73
from labeler.project import (REMOVAL_FILE, Project, ProjectConflictError, ProjectReadOnlyError, ProjectSaveError,
                             record_filename)
from labeler.recovery import RecoveryJournal

from .conftest import synthetic_face
from .test_multi_face import face_shape, group_photo

TAGS = [None, "smile", "mouth_opened"]


@pytest.fixture
def trio(tmp_path):
    """party.png with three faces (1 and 3 verified, 2 auto-placed on nobody in particular), solo.png unlabelled."""
    folder = tmp_path / "group"
    folder.mkdir()
    save_image(str(folder / "party.png"), group_photo())
    save_image(str(folder / "solo.png"), synthetic_face())
    p = Project.create(folder, template=IMM73)
    i = p.index_of("party.png")
    p.add_face(i)
    p.add_face(i)
    for k, st in enumerate(("verified", "auto", "verified")):
        p.set_points(i, face_shape(k), status=st, face=k + 1, action=TAGS[k])
    return p


def annotation_files(p):
    return sorted(n for n in os.listdir(p.annotations_dir) if not n.startswith("_"))


def test_removing_a_middle_face_renumbers_the_later_ones(trio):
    p = trio
    i = p.index_of("party.png")
    assert p.status(i) == "auto"
    backup = p.remove_face(i, 2)
    assert p.n_faces(i) == 2 and p.status(i) == "verified"
    assert [p.record(i, f).action for f in (1, 2)] == [None, "mouth_opened"]
    # the backup is the removed face's record, as it was
    assert backup == p.removed_backups(i)[0] and backup.endswith(".removed")
    kept = json.load(open(backup))
    assert kept["face"] == 2 and kept["status"] == "auto" and kept["action"] == "smile"
    np.testing.assert_allclose(np.array(kept["points"]), face_shape(1), atol=1e-3)
    # no third record left behind; the second holds the old third face under its new number
    assert not os.path.exists(p.record_path(i, 3))
    assert json.load(open(p.record_path(i, 2)))["face"] == 2
    assert not os.path.exists(os.path.join(p.annotations_dir, REMOVAL_FILE))
    q = Project.open(p.folder)
    assert q.n_faces(i) == 2 and q.status(i) == "verified" and q.status(i, 2) == "verified"
    np.testing.assert_allclose(q.record(i, 2).points, face_shape(2), atol=1e-3)
    assert q.face_counts() == {"unlabelled": 1, "auto": 0, "verified": 2}
    assert len(q.verified_items()) == 2
    assert json.load(open(q.manifest_path)).get("faces") == {"party.png": 2}


def test_removing_face_one_gives_face_two_the_single_face_name(trio):
    p = trio
    i = p.index_of("party.png")
    p.remove_face(i, 1)
    p.remove_face(i, 1)
    assert p.n_faces(i) == 1
    d = json.load(open(p.record_path(i, 1)))
    assert "face" not in d and d["action"] == "mouth_opened"  # face 1 records carry no number
    assert os.path.basename(p.record_path(i, 1)) == record_filename("party.png")
    q = Project.open(p.folder)
    assert q.n_faces(i) == 1 and "faces" not in json.load(open(q.manifest_path))
    np.testing.assert_allclose(q.record(i).points, face_shape(2), atol=1e-3)
    assert len(q.removed_backups(i)) == 2  # both removed faces kept, in the order removed
    assert [json.load(open(b))["action"] for b in q.removed_backups(i)] == [None, "smile"]


def test_removing_the_only_face_clears_it(trio):
    p = trio
    i = p.index_of("party.png")
    p.remove_face(i, 3)
    p.remove_face(i, 2)
    backup = p.remove_face(i, 1)
    assert p.n_faces(i) == 1 and p.status(i) == "unlabelled"
    assert not np.isfinite(p.record(i).points).any()
    assert json.load(open(backup))["points"][0] is not None
    q = Project.open(p.folder)
    assert q.status(i) == "unlabelled" and q.counts()["unlabelled"] == 2
    # a face never saved leaves nothing to keep
    assert q.remove_face("solo.png", 1) is None and q.removed_backups("solo.png") == []


def test_refusals_name_the_image_and_change_nothing(trio):
    p = trio
    i = p.index_of("party.png")
    before = {n: open(os.path.join(p.annotations_dir, n), "rb").read() for n in annotation_files(p)}
    with pytest.raises(ProjectError, match=r"party\.png: has 3 face\(s\); there is no face 4"):
        p.remove_face(i, 4)
    with pytest.raises(ProjectError, match="no face 0"):
        p.remove_face(i, 0)
    ro = Project.open(p.folder, read_only=True)
    ro.read_only_reason = "open read-only: another window writes it"
    with pytest.raises(ProjectReadOnlyError, match=r"party\.png: face 2 not removed: the project is open read-only: "
                                                   "another window writes it"):
        ro.remove_face(i, 2)
    # a later face changed on disk by another program since it was read here
    q = Project.open(p.folder)
    q.record(i, 3)
    other = Project.open(p.folder)
    other.set_points(i, face_shape(2, jitter=2.0), status="verified", face=3)
    changed = open(other.record_path(i, 3), "rb").read()
    with pytest.raises(ProjectConflictError, match="another program changed"):
        q.remove_face(i, 2)
    before[os.path.basename(other.record_path(i, 3))] = changed
    # a later face that cannot be read cannot be renumbered
    with open(q.record_path(i, 3), "w") as f:
        f.write("{not json")
    r = Project.open(p.folder)
    with pytest.raises(ProjectError, match=r"party\.png: face 2 not removed: the annotation of face 3 cannot be read"):
        r.remove_face(i, 2)
    before[os.path.basename(q.record_path(i, 3))] = b"{not json"
    after = {n: open(os.path.join(p.annotations_dir, n), "rb").read() for n in annotation_files(p)}
    assert after == before and Project.open(p.folder).n_faces(i) == 3


def test_journalled_edits_are_saved_and_dropped_first(trio):
    p = trio
    i = p.index_of("party.png")
    j = RecoveryJournal(p.folder)
    edited = p.record(i, 3).copy()
    edited.points[0] += 5
    j.append(edited)
    solo = p.record("solo.png").copy()
    solo.points[:] = face_shape(0)
    solo.status = "auto"
    j.append(solo)
    with pytest.raises(ProjectError, match=r"party\.png: face 2 not removed: the recovery journal holds edits of "
                                           r"face\(s\) 3"):
        p.remove_face(i, 2, journal=j)
    # without the journal object, a journal that holds anything refuses
    with pytest.raises(ProjectError, match=r"party\.png: face 2 not removed: the recovery journal holds edits"):
        p.remove_face(i, 2)
    # as the Label tab does: save the image's edits, drop its entries, then remove
    p.save_record(edited)
    assert j.forget_image("party.png") == 1
    p.remove_face(i, 2, journal=j)
    j.append(solo)  # the journal goes on after the rewrite
    q = Project.open(p.folder)
    pend = RecoveryJournal(q.folder).pending(q)
    assert sorted(pend) == ["solo.png"]  # the other image's unsaved edit survives; nothing lands on face 2
    np.testing.assert_allclose(q.record(i, 2).points, edited.points, atol=1e-3)


def test_interrupted_removal_is_finished_on_reopen_at_every_step(trio, tmp_path, monkeypatch):
    """A crash at each file operation of a removal, in turn: the reopened project holds every record
    once - the three faces as before, or faces 1 and 3 renumbered with face 2 in its backup."""
    src = trio.folder
    i = trio.index_of("party.png")
    saved = Project.open(src)
    orig = {f: saved.record(i, f).copy() for f in (1, 2, 3)}  # as on disk (4 decimals)

    class Crash(BaseException):
        """The process dies here (BaseException: no handler of the workbench catches it)."""

    ops = {"n": 0, "at": None}
    real = {"replace": os.replace, "unlink": os.unlink, "text": project_mod.atomic_write_text,
            "json": project_mod.atomic_write_json}

    def hook(name):
        def call(*a, **k):
            ops["n"] += 1
            if ops["n"] == ops["at"]:
                ops["at"] = None
                raise Crash(f"{name} #{ops['n']}")
            return real[name](*a, **k)
        return call

    def run(at):
        folder = tmp_path / f"run{at}"
        shutil.copytree(src, folder)
        p = Project.open(folder)
        ops.update(n=0, at=at)
        monkeypatch.setattr(os, "replace", hook("replace"))
        monkeypatch.setattr(os, "unlink", hook("unlink"))
        monkeypatch.setattr(project_mod, "atomic_write_text", hook("text"))
        monkeypatch.setattr(project_mod, "atomic_write_json", hook("json"))
        try:
            p.remove_face(i, 2)
            crashed = False
        except Crash:
            crashed = True
        finally:
            monkeypatch.undo()
        return folder, crashed, ops["n"]

    _folder, crashed, total = run(None)
    assert not crashed and total >= 8  # intent, backup, rewrite + unlink, each step noted, manifest, index, intent gone
    outcomes = set()
    for at in range(1, total + 1):
        folder, crashed, _ = run(at)
        assert crashed, at
        # a read-only window leaves a started removal to the writer, files untouched
        started = os.path.exists(os.path.join(folder, "annotations", REMOVAL_FILE))
        ro = Project.open(folder, read_only=True)
        assert (ro.pending_removal is not None) == started == os.path.exists(ro.removal_path), at
        q = Project.open(folder)
        assert q.pending_removal is None and not os.path.exists(q.removal_path), at
        names = annotation_files(q)
        backups = q.removed_backups(i)
        if q.n_faces(i) == 3:
            outcomes.add("before")
            assert backups == [], at
            for f in (1, 2, 3):
                assert q.record(i, f).same_content(orig[f]), (at, f)
        else:
            outcomes.add("after")
            assert q.n_faces(i) == 2 and len(backups) == 1, (at, names)
            assert not os.path.exists(q.record_path(i, 3)), (at, names)
            for f, was in ((1, 1), (2, 3)):
                rec = q.record(i, f)
                np.testing.assert_allclose(rec.points, orig[was].points, atol=1e-3)
                assert (rec.status, rec.action) == (orig[was].status, orig[was].action), (at, f)
            kept = json.load(open(backups[0]))
            assert (kept["face"], kept["action"]) == (2, "smile")
        assert q.status(i) == ("auto" if q.n_faces(i) == 3 else "verified")
        # the finished project goes on as usual
        q.remove_face(i, q.n_faces(i))
        assert Project.open(folder).n_faces(i) == q.n_faces(i)
    assert outcomes == {"before", "after"}


def test_a_failed_write_stops_the_removal_until_it_is_finished(trio, monkeypatch):
    p = trio
    i = p.index_of("party.png")
    real = project_mod.atomic_write_text

    def full(path, text, encoding="utf-8"):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(project_mod, "atomic_write_text", full)
    with pytest.raises(ProjectSaveError, match=r"party\.png: removing face 1 stopped at step 2 of 3: the disk is full.*"
                                               "Nothing is lost"):
        p.remove_face(i, 1)
    monkeypatch.setattr(project_mod, "atomic_write_text", real)
    # until it is finished nothing of this image is saved (it would be overwritten by the next step)
    with pytest.raises(ProjectError, match=r"party\.png: .* not saved: removing face 1 of this image is unfinished"):
        p.set_points(i, face_shape(0), face=1)
    with pytest.raises(ProjectError, match="no face added"):
        p.add_face(i)
    with pytest.raises(ProjectError, match=r"an earlier face removal \(of party\.png\) is unfinished"):
        p.remove_face("solo.png", 1)
    p.set_points("solo.png", face_shape(0), status="auto")  # other images save as usual
    q = Project.open(p.folder)
    assert q.pending_removal is None and q.n_faces(i) == 2
    assert [q.record(i, f).action for f in (1, 2)] == ["smile", "mouth_opened"]
    assert json.load(open(q.removed_backups(i)[0]))["action"] is None
    # the original object can finish it too, once the cause is fixed
    assert p.finish_interrupted_removal() is None and p.n_faces(i) == 2 and p.pending_removal is None


def test_a_malformed_removal_file_is_reported_and_touches_nothing(trio):
    p = trio
    with open(p.removal_path, "w") as f:
        json.dump({"format": "aam-workbench-face-removal", "image": "nope.png", "face": 1, "n": 2, "next": 1}, f)
    before = annotation_files(p)
    with pytest.raises(ProjectError, match="an interrupted face removal cannot be finished: image 'nope.png'"):
        Project.open(p.folder)
    assert annotation_files(p) == before
