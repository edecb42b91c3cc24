"""The Label tab's Remove face (button, Label menu, Shift+Delete) and the click on a detected face
that moves an untouched automatic placement there instead of adding a face. Screenshots to
/tmp/shots/remove_face.png (after removing face 2 of 3) and remove_face_cleared.png."""

import json
import os

import numpy as np
import pytest

pytest.importorskip("pytestqt")

from PySide6.QtCore import Qt  # noqa: E402
from PySide6.QtWidgets import QApplication  # noqa: E402

from labeler.project import Project  # noqa: E402
from labeler.recovery import RecoveryJournal  # noqa: E402
from labeler.undo_commands import MovePointsCommand  # noqa: E402

from .conftest import drag  # noqa: E402
from .test_multi_face import face_shape, group_project  # noqa: E402,F401 (fixture)
from .test_multi_face_canvas import StubDetector, click, open_party, party, person_of, shot  # noqa: E402,F401

pytestmark = pytest.mark.gui


def row_text(lt, i):
    return lt.list_panel.model.data(lt.list_panel.model.index(i))


def test_remove_face_button_menu_and_shortcut(group_project, make_window):
    p = group_project
    i = p.index_of("party.png")
    p.set_points(i, face_shape(1) + [40, 0], status="auto", face=2)  # face 2: a placement on nobody
    w = make_window(p.folder)
    lt = w.label_tab
    lt.open_image(i, 2)
    assert lt.live_status(i) == "auto" and "(3 faces, 2 ✔)" in row_text(lt, i)
    # face 3 has an edit that is not saved yet (its undo history must survive, renumbered)
    lt.select_face(3)
    lt.select_face(2)
    doc3, stack3 = lt.docs["party.png#3"]
    before = doc3.points[7].copy()
    stack3.push(MovePointsCommand(doc3, [7], [before], [before + [3, 0]]))
    assert not stack3.isClean()
    # the Label menu holds the action, with its shortcut from the table
    act = lt.actions["remove_face"]
    assert act.shortcut().toString() == "Shift+Del"
    label_menu = next(a.menu() for a in w.menuBar().actions() if a.text() == "&Label")
    assert act in label_menu.actions()
    assert lt.remove_face_btn.text() == "Remove face"
    qtbot_click(lt.remove_face_btn)
    assert lt.project.n_faces(i) == 2 and lt.current_face == 1  # the face before it is shown
    assert lt.live_status(i) == "verified" and lt.project.status(i) == "verified"
    assert "(2 faces, 2 ✔)" in row_text(lt, i)
    assert lt.face_combo.count() == 2 and lt.face_combo.itemText(1).startswith("Face 2 of 2 (verified)")
    assert "Face 2 removed from party.png (kept as annotations/" in w.statusBar().currentMessage()
    lt.editor.fit_to_window()
    shot(w.label_tab, "remove_face.png")
    # face 3 is now face 2: its edit was saved, its history moved with it (undo still works)
    assert lt.docs["party.png#2"] == (doc3, stack3) and "party.png#3" not in lt.docs
    assert doc3.record().face == 2 and stack3.isClean() and stack3.count() == 1
    q = Project.open(p.folder)
    np.testing.assert_allclose(q.record(i, 2).points[7], before + [3, 0], atol=1e-3)
    assert q.record(i, 2).action == "mouth_opened"
    (backup,) = q.removed_backups(i)
    assert json.load(open(backup))["status"] == "auto"
    lt.select_face(2)
    stack3.undo()
    np.testing.assert_allclose(doc3.points[7], before, atol=1e-9)
    # the journal names the edit by its new number: a crash now restores it onto face 2
    entries, _ = RecoveryJournal(p.folder).entries(p.template.n_points)
    assert entries[-1][2].key == "party.png#2"
    lt.save_all()
    np.testing.assert_allclose(Project.open(p.folder).record(i, 2).points[7], before, atol=1e-3)
    # the menu action (Shift+Delete) removes the face shown: face 2, back to face 1
    act.trigger()
    assert lt.project.n_faces(i) == 1 and lt.current_face == 1 and "party.png#2" not in lt.docs
    assert "faces" not in row_text(lt, i)
    # the only face left is cleared, not placed again, and the image is unlabelled
    act.trigger()
    doc, _stack = lt.current_doc()
    assert not np.isfinite(doc.points).any() and doc.status == "unlabelled"
    assert lt.live_status(i) == "unlabelled" and "Face cleared" in w.statusBar().currentMessage()
    assert len(Project.open(p.folder).removed_backups(i)) == 3
    shot(w.label_tab, "remove_face_cleared.png")


def qtbot_click(button):
    from pytestqt.qtbot import QtBot

    QtBot.mouseClick(button, Qt.LeftButton)
    QApplication.processEvents()


def test_remove_face_refused_read_only(group_project, make_window):
    p = group_project
    w = make_window()
    w.open_project(p.folder, read_only=True)
    lt = w.label_tab
    i = p.index_of("party.png")
    lt.open_image(i, 2)
    lt.remove_face()
    assert lt.project.n_faces(i) == 3 and Project.open(p.folder).n_faces(i) == 3
    assert "Face 2 not removed: the project is" in w.statusBar().currentMessage()


def test_click_moves_an_untouched_automatic_placement(party, make_window):
    w, lt = open_party(make_window, party, found=[0, 1, 2])
    ed = lt.editor
    i = party.index_of("party.png")
    doc, stack = lt.current_doc()
    assert person_of(doc.points) == 2 and doc.status == "auto" and lt.is_unedited_auto()
    n_steps = stack.count()
    # the automatic placement was on the wrong person: a click on the right one moves face 1 there
    click(ed, 100, 60)
    assert lt.project.n_faces(i) == 1 and lt.current_face == 1
    assert person_of(doc.points) == 0 and doc.status == "auto"
    assert stack.count() == n_steps + 1 and stack.text(stack.index() - 1) == "Place on the face clicked"
    assert "moved to the face you clicked" in w.statusBar().currentMessage()
    assert sorted(person_of(np.array([[b[0] + b[2] / 2, b[1] + b[3] / 2]])) for b in ed.offers) == [1, 2]
    # one undo step brings the first placement back
    stack.undo()
    assert person_of(doc.points) == 2
    stack.redo()
    assert person_of(doc.points) == 0
    # the user chose this person: the next click adds a face rather than moving this one again
    assert not lt.is_unedited_auto()
    click(ed, 500, 60)
    assert lt.project.n_faces(i) == 2 and lt.current_face == 2 and person_of(lt.current_doc()[0].points) == 2
    lt.save_all()
    q = Project.open(party.folder)
    assert [person_of(q.record(i, f).points) for f in (1, 2)] == [0, 2]


def test_click_adds_a_face_when_the_face_shown_was_edited_or_verified(party, make_window):
    w, lt = open_party(make_window, party, found=[0, 1, 2])
    ed = lt.editor
    i = party.index_of("party.png")
    doc, _stack = lt.current_doc()
    p = doc.points[10].copy()
    drag(ed, tuple(p), (p[0] + 5, p[1] + 3))  # an edit of the user's
    assert not lt.is_unedited_auto()
    click(ed, 100, 60)
    assert lt.project.n_faces(i) == 2 and lt.current_face == 2
    assert person_of(lt.current_doc()[0].points) == 0
    d1 = lt.docs["party.png"][0]
    assert person_of(d1.points) == 2
    np.testing.assert_allclose(d1.points[10], p + [5, 3], atol=1.5)  # kept
    # a verified face is never moved either
    lt.select_face(1)
    assert lt.verify()
    click(ed, 300, 60)
    assert lt.project.n_faces(i) == 3 and lt.current_face == 3 and person_of(lt.current_doc()[0].points) == 1
    assert lt.docs["party.png"][0].status == "verified" and person_of(lt.docs["party.png"][0].points) == 2


def test_a_saved_untouched_model_placement_is_moved_too(party, make_window):
    """Opened from disk (nothing done this session): an auto face whose points are exactly the
    model's placement they came from is untouched; one with other points may hold earlier edits."""
    i = party.index_of("party.png")
    shape = face_shape(2)
    party.set_points(i, shape, status="auto", placed=True)
    w, lt = open_party(make_window, party, found=[0, 1, 2])
    assert lt.is_unedited_auto()
    click(lt.editor, 100, 60)
    assert lt.project.n_faces(i) == 1 and person_of(lt.current_doc()[0].points) == 0
    lt.save_all()
    w.close()  # saves and gives the project's lock back
    party2 = Project.open(party.folder)
    party2.set_points(i, shape + 2.0, status="auto")  # points of unknown origin (no placement kept)
    w2, lt2 = open_party(make_window, party2, found=[0, 1, 2])
    assert not lt2.is_unedited_auto()
    click(lt2.editor, 100, 60)
    assert lt2.project.n_faces(i) == 2


def test_a_removal_stopped_by_a_full_disk_is_finished_by_remove_face(group_project, make_window, monkeypatch):
    import errno

    import labeler.project as project_mod

    p = group_project
    i = p.index_of("party.png")
    w = make_window(p.folder)
    lt = w.label_tab
    lt.open_image(i, 1)
    real = project_mod.atomic_write_text

    def full(path, text, encoding="utf-8"):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(project_mod, "atomic_write_text", full)
    assert lt.remove_face() is None
    title, msg = w.errors[-1]
    assert title == "Cannot remove face 1 of party.png" and "the disk is full" in msg and "Press Remove face again" in msg
    assert lt.editor.stack is None and "stopped part way" in lt.editor.banner.text()
    monkeypatch.setattr(project_mod, "atomic_write_text", real)
    backup = lt.remove_face()  # the disk has room again: the same action finishes it
    assert backup is not None and json.load(open(backup)).get("face") is None
    assert lt.project.n_faces(i) == 2 and lt.current_face == 1 and lt.editor.stack is not None
    assert [lt.project.record(i, f).action for f in (1, 2)] == ["smile", "mouth_opened"]
    assert lt.current_doc()[0].action == "smile"
    assert Project.open(p.folder).n_faces(i) == 2
