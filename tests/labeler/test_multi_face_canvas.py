"""Issue 17: several faces in the Label tab's canvas - every detected face drawn as a box, a click
labels it (placed from that detection, never another person's), Alt+drag (or B, then drag) draws a
box around a face the detector missed, the image list counts faces. Screenshots to /tmp/shots."""

import os

import numpy as np
import pytest

pytest.importorskip("pytestqt")

from PySide6.QtCore import QEvent, Qt  # noqa: E402
from PySide6.QtWidgets import QApplication  # noqa: E402

from aam.detection import Detection  # noqa: E402
from aam.imageio import save_image  # noqa: E402
from aam.templates import IMM73  # noqa: E402
from labeler.project import Project  # noqa: E402

from .conftest import drag, send_mouse  # noqa: E402
from .test_multi_face import group_photo  # noqa: E402

pytestmark = pytest.mark.gui
SHOTS = os.environ.get("AAM_SHOTS", "/tmp/shots")
#: the three synthetic people of group_photo(): centres of their faces (x, y) in the 600 x 240 image
CENTRES = [(100.0, 120.0), (300.0, 120.0), (500.0, 120.0)]


class StubDetector:
    """Finds the synthetic people at ``found`` (indices into CENTRES); the person left out is the
    face 'the detector missed'. Scores rise with the index, so the best face is the last one."""

    def __init__(self, found):
        self.found = list(found)
        self.calls = 0

    def detect(self, image, stop_at_first=True):
        self.calls += 1
        return [Detection(center=CENTRES[k], size=150.0, roll_deg=0.0, neighbours=30, score=10.0 + k)
                for k in self.found]


def shot(widget, name):
    os.makedirs(SHOTS, exist_ok=True)
    QApplication.processEvents()
    img = widget.grab()
    assert not img.isNull()
    img.save(os.path.join(SHOTS, name))


def click(editor, x, y, mods=None):
    vp = editor.view.viewport()
    pos = editor.map_to_viewport(x, y)
    send_mouse(vp, QEvent.MouseButtonPress, pos, mods=mods)
    send_mouse(vp, QEvent.MouseButtonRelease, pos, buttons=Qt.NoButton, mods=mods)
    QApplication.processEvents()


def person_of(shape):
    """Index of the synthetic person whose face the shape's centre lies on (None: nobody's)."""
    c = np.nanmean(np.asarray(shape), axis=0)
    for k, (x, y) in enumerate(CENTRES):
        if abs(c[0] - x) < 75 and abs(c[1] - y) < 75:
            return k
    return None


@pytest.fixture
def party(tmp_path):
    folder = tmp_path / "party"
    folder.mkdir()
    save_image(str(folder / "party.png"), group_photo())
    save_image(str(folder / "zz_solo.png"), group_photo()[:, 200:400])
    return Project.create(folder, template=IMM73)


def open_party(make_window, party, found):
    w = make_window()
    w.label_tab.detector = StubDetector(found)
    w.open_project(party.folder)
    QApplication.processEvents()
    lt = w.label_tab
    lt.open_image(party.index_of("party.png"))
    lt.editor.fit_to_window()
    QApplication.processEvents()
    return w, lt


def test_every_detected_face_is_offered_and_a_click_labels_it(party, make_window):
    w, lt = open_party(make_window, party, found=[0, 1, 2])
    ed = lt.editor
    i = party.index_of("party.png")
    # face 1 was placed on the best detection (person 2); the other two people are offered
    assert person_of(lt.current_doc()[0].points) == 2
    offered = sorted(person_of(np.array([[b[0] + b[2] / 2, b[1] + b[3] / 2]])) for b in ed.offers)
    assert offered == [0, 1]
    shot(w, "multi_face_offers.png")
    # face 1 is only the program's untouched placement: a click inside person 0's dashed box moves
    # it there (the user meant that person), placed from that detection; person 2 is offered now
    click(ed, 100, 60)
    assert lt.project.n_faces(i) == 1 and lt.current_face == 1
    assert person_of(lt.current_doc()[0].points) == 0
    assert lt.current_doc()[0].status == "auto"
    assert sorted(person_of(np.array([[b[0] + b[2] / 2, b[1] + b[3] / 2]])) for b in ed.offers) == [1, 2]
    # face 1 now sits on the face the user chose: a click on person 2 labels person 2 as face 2
    click(ed, 500, 60)
    assert lt.project.n_faces(i) == 2 and lt.current_face == 2
    assert person_of(lt.current_doc()[0].points) == 2
    assert [person_of(np.array([[b[0] + b[2] / 2, b[1] + b[3] / 2]])) for b in ed.offers] == [1]
    assert [n for n, _b in ed.other_faces] == [1]
    click(ed, 300, 60)
    assert lt.project.n_faces(i) == 3 and lt.current_face == 3
    assert person_of(lt.current_doc()[0].points) == 1 and ed.offers == []
    assert "(3 faces, 0 ✔)" in lt.list_panel.model.data(lt.list_panel.model.index(i))
    tip = lt.list_panel.model.data(lt.list_panel.model.index(i), Qt.ToolTipRole)
    assert "face 3: auto-placed (check it)" in tip
    # a click inside another face's solid box switches to it (its own points and undo history)
    (b,) = [b for n, b in ed.other_faces if n == 2]
    assert b[0] < 500 < b[0] + b[2]
    click(ed, b[0] + 4, b[1] + 4)  # the corner of its box: no point there
    assert lt.current_face == 2 and person_of(lt.current_doc()[0].points) == 2
    assert sorted(n for n, _b in ed.other_faces) == [1, 3]
    shot(w, "multi_face_three_labelled.png")
    # each face re-placed stays on its own person (the detection that overlaps it)
    for f, person in ((1, 0), (2, 2), (3, 1)):
        lt.select_face(f)
        lt.replace_points()
        assert person_of(lt.current_doc()[0].points) == person, f
    lt.save_all()
    q = Project.open(party.folder)
    assert q.n_faces(i) == 3
    assert sorted(person_of(q.record(i, f).points) for f in (1, 2, 3)) == [0, 1, 2]


def test_drag_a_box_around_a_missed_face(party, make_window):
    w, lt = open_party(make_window, party, found=[0, 2])  # the detector misses person 1
    ed = lt.editor
    i = party.index_of("party.png")
    assert person_of(lt.current_doc()[0].points) == 2
    assert lt.verify()  # a checked face stays: the click on person 0 adds a face
    click(ed, 100, 60)
    assert lt.current_face == 2 and person_of(lt.current_doc()[0].points) == 0
    assert ed.offers == []
    # a plain drag on empty area is still a rubber band: nothing added
    drag(ed, (230, 20), (370, 220))
    assert lt.project.n_faces(i) == 2 and ed.selection() == []
    # B, then Esc: no box mode; the next drag is a rubber band again
    ed.view.setFocus()
    lt.actions["draw_face"].trigger()
    assert ed.box_mode
    ed.select_none()
    assert not ed.box_mode
    # B, then drag around the missed person: face 3 is added there (and the mode ends)
    lt.actions["draw_face"].trigger()
    drag(ed, (240, 30), (360, 210))
    assert not ed.box_mode
    assert lt.project.n_faces(i) == 3 and lt.current_face == 3
    doc3 = lt.current_doc()[0]
    assert person_of(doc3.points) == 1 and doc3.status == "auto"
    c = np.nanmean(doc3.points, axis=0)
    assert abs(c[0] - 300) < 20 and abs(c[1] - 120) < 40
    # re-placing it (no detection overlaps it) keeps it on person 1, not on a detected neighbour
    lt.replace_points()
    assert person_of(lt.current_doc()[0].points) == 1
    # moving a point of face 3 by dragging still moves the point (no new face)
    p = doc3.points[10].copy()
    drag(ed, tuple(p), (p[0] + 6, p[1] + 4))
    np.testing.assert_allclose(doc3.points[10], p + [6, 4], atol=1.5)
    assert lt.project.n_faces(i) == 3
    # Alt+drag is the same gesture without the mode; a box a few pixels wide is a slip, not a face
    a, b = ed.map_to_viewport(20, 20), ed.map_to_viewport(21, 21)
    step = 8.0 / max(b.x() - a.x(), 1e-6)  # image pixels for 8 screen pixels
    drag(ed, (20, 20), (20 + step, 20 + step), mods=Qt.AltModifier)
    assert lt.project.n_faces(i) == 3 and "too small" in w.statusBar().currentMessage()
    shot(w, "multi_face_drawn_box.png")
    lt.save_all()
    q = Project.open(party.folder)
    assert sorted(person_of(q.record(i, f).points) for f in (1, 2, 3)) == [0, 1, 2]


def test_click_on_empty_face_places_it_and_help_lists_the_box_shortcut(party, make_window):
    w, lt = open_party(make_window, party, found=[0, 1, 2])
    ed = lt.editor
    i = party.index_of("party.png")
    # a face with no points yet is placed on the person clicked instead of adding another face
    lt.editor.select_all()
    lt.editor.delete_selection()
    assert not np.isfinite(lt.current_doc()[0].points).any()
    click(ed, 300, 60)
    assert lt.project.n_faces(i) == 1 and person_of(lt.current_doc()[0].points) == 1
    # Alt+drag around a person adds a face there without entering the mode
    drag(ed, (40, 30), (160, 210), mods=Qt.AltModifier)
    assert lt.project.n_faces(i) == 2 and lt.current_face == 2 and person_of(lt.current_doc()[0].points) == 0
    # F1 lists the shortcut and the mouse gesture
    from labeler.shortcuts import help_html, help_text

    assert "Alt" in help_html() and "drag a box" in help_text()
    ed.toggle_help()
    assert "Alt + left drag" in ed.help.toPlainText()
    shot(w, "multi_face_help.png")
    ed.toggle_help()


def test_boxes_arrive_from_the_background_placement(party, make_window, qtbot):
    """As the app runs it: placement and detection in worker threads; boxes appear when they end."""
    w = make_window()
    lt = w.label_tab
    lt.async_placement = True
    lt.detector = StubDetector([0, 1, 2])
    w.open_project(party.folder)
    i = party.index_of("party.png")
    lt.open_image(i)
    ed = lt.editor
    qtbot.waitUntil(lambda: len(ed.offers) == 2 and not lt.placement_running(), timeout=20000)
    assert person_of(lt.current_doc()[0].points) == 2
    detector_calls = lt.service.detector.calls
    ed.fit_to_window()
    QApplication.processEvents()
    assert lt.verify()  # a checked face stays: the click on person 0 adds a face
    click(ed, 100, 60)
    qtbot.waitUntil(lambda: lt.current_face == 2 and np.isfinite(lt.current_doc()[0].points).all(), timeout=20000)
    assert person_of(lt.current_doc()[0].points) == 0
    qtbot.waitUntil(lambda: len(ed.offers) == 1, timeout=5000)
    # the image was searched once: its detections are kept for every face of it
    assert lt.service.detector.calls == detector_calls
    # another image and back: no new search either
    lt.open_image(party.index_of("zz_solo.png"))
    qtbot.waitUntil(lambda: not lt.placement_running(), timeout=20000)
    lt.open_image(i, 2)
    QApplication.processEvents()
    assert lt.service.detector.calls == detector_calls + 1 and len(ed.offers) == 1
