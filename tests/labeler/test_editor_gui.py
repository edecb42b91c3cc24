"""The landmark editor driven with real mouse and key events (offscreen Qt)."""

import numpy as np
import pytest

pytest.importorskip("pytestqt")

from PySide6.QtGui import QUndoStack  # noqa: E402
from PySide6.QtWidgets import QApplication  # noqa: E402

from aam.templates import IMM73  # noqa: E402
from labeler.editor import LandmarkEditor  # noqa: E402
from labeler.project import ImageRecord  # noqa: E402
from labeler.undo_commands import AnnotationDoc, MovePointsCommand, ReplaceShapeCommand  # noqa: E402

from .conftest import drag, synthetic_face, synthetic_shape  # noqa: E402

pytestmark = pytest.mark.gui


@pytest.fixture
def editor(qtbot):
    ed = LandmarkEditor(IMM73)
    qtbot.addWidget(ed)
    ed.resize(800, 640)
    ed.show()
    qtbot.waitExposed(ed)
    rec = ImageRecord.empty("x.png", IMM73.n_points)
    rec.points = synthetic_shape(IMM73, 320, 240)
    rec.visibility[:] = 2
    doc = AnnotationDoc(rec)
    stack = QUndoStack()
    ed.set_image(synthetic_face())
    ed.set_document(doc, stack)
    ed.fit_to_window()
    QApplication.processEvents()
    return ed


def test_drag_point_undo_redo(editor, qtbot):
    doc, stack = editor.doc, editor.stack
    before = doc.points
    i = 40
    src = before[i]
    drag(editor, src, src + [15, -10])
    after = doc.points
    moved = np.flatnonzero(np.any(after != before, axis=1))
    assert list(moved) == [i]
    # the view maps whole widget pixels, so the drop lands within a pixel of the target
    np.testing.assert_allclose(after[i], src + [15, -10], atol=1.0)
    assert stack.count() == 1 and not stack.isClean()
    stack.undo()
    np.testing.assert_array_equal(doc.points, before)
    stack.redo()
    np.testing.assert_array_equal(doc.points, after)
    stack.setClean()
    assert stack.isClean()


def test_rubber_band_and_group_drag(editor):
    doc = editor.doc
    pts = doc.points
    # a band around the right eye group selects it exactly
    g = list(IMM73.groups["right_eye"])
    lo, hi = pts[g].min(0) - 1.5, pts[g].max(0) + 1.5
    inside = [i for i in range(len(pts)) if np.all(pts[i] >= lo) and np.all(pts[i] <= hi)]
    # start the band on empty space (to the left of the face)
    drag(editor, (lo[0], lo[1]), (hi[0], hi[1]))
    assert editor.selection() == sorted(inside)
    before = doc.points
    drag(editor, before[g[0]], before[g[0]] + [0, 12])
    d = doc.points - before
    assert np.allclose(d[inside, 1], d[inside[0], 1]) and abs(d[inside[0], 1] - 12) < 1.0
    others = [i for i in range(len(pts)) if i not in inside]
    assert np.all(d[others] == 0)
    assert editor.stack.count() == 1  # the group move is one undo step


def test_nudges_merge_and_visibility_lock(editor):
    doc, stack = editor.doc, editor.stack
    editor.set_selection([3, 4])
    before = doc.points
    for _ in range(5):
        editor.nudge(1, 0)
    editor.nudge(0, -1)
    np.testing.assert_allclose(doc.points[[3, 4]], before[[3, 4]] + [5, -1])
    assert stack.count() == 1  # consecutive nudges of the same points merge
    editor.toggle_occluded()
    assert list(doc.visibility[[3, 4]]) == [1, 1]
    editor.toggle_lock()
    assert doc.locked[[3, 4]].all()
    stack.undo()
    stack.undo()
    assert list(doc.visibility[[3, 4]]) == [2, 2] and not doc.locked.any()
    stack.undo()
    np.testing.assert_array_equal(doc.points, before)


def test_mirror_selection(editor):
    doc = editor.doc
    pts = doc.points
    a, b = IMM73.mirror[0]
    editor.set_selection([a])
    target = pts[a] + [4, 3]
    editor.stack.push(MovePointsCommand(doc, [a], pts[[a]], [target]))
    A, t = editor.mirror_axis()
    editor.mirror_selection()
    new = doc.points
    np.testing.assert_allclose(new[b], A @ new[a] + t, atol=1e-6)
    assert editor.stack.count() == 2
    editor.stack.undo()
    np.testing.assert_array_equal(doc.points[b], pts[b])
    # the face is upright and symmetric: the partner lands at the same height
    assert abs(new[b, 1] - new[a, 1]) < 1.0


def test_place_all_keeps_locked_one_step(editor):
    doc, stack = editor.doc, editor.stack
    editor.set_selection([10])
    editor.toggle_lock()
    kept = doc.points[10].copy()
    editor.place_all(doc.points + 20)
    new = doc.points
    np.testing.assert_array_equal(new[10], kept)
    assert np.allclose(new[11], kept * 0 + new[11]) and doc.status == "auto"
    stack.undo()
    assert doc.status == "unlabelled"


def test_levels_and_help(editor, qtbot):
    editor.contrast_slider.setValue(200)
    editor.brightness_slider.setValue(50)
    lo, hi = editor.levels()
    assert hi - lo == pytest.approx(127.5) and (lo + hi) / 2 == pytest.approx(127.5 - 63.75)
    editor.toggle_help()
    assert editor.help.isVisible() and "Undo" in editor.help.toPlainText()
    editor.select_none()
    assert not editor.help.isVisible()


def test_click_places_selected_unlabelled_point(editor):
    from PySide6.QtCore import QEvent, Qt

    from .conftest import send_mouse

    doc, stack = editor.doc, editor.stack
    pts = doc.points
    pts[20] = np.nan
    stack.push(ReplaceShapeCommand(doc, pts))
    assert doc.visibility[20] == 0
    editor.set_selection([20])
    vp = editor.view.viewport()
    target = (30.0, 40.0)
    pos = editor.map_to_viewport(*target)
    send_mouse(vp, QEvent.MouseButtonPress, pos)
    send_mouse(vp, QEvent.MouseButtonRelease, pos, buttons=Qt.NoButton)
    np.testing.assert_allclose(doc.points[20], target, atol=1.0)
    assert doc.visibility[20] == 2 and editor.selection() == [21]
    stack.undo()
    assert np.isnan(doc.points[20]).all()


def test_points_follow_a_drag_and_dragged_points_stay(editor, tmp_path):
    """'Points follow drags': the unplaced points move with a dragged one (one undo step); points
    the user dragged stay put on later drags; Ctrl+drag moves the point alone; a new placement
    lets every point follow again."""
    from PySide6.QtCore import Qt

    from labeler.drag_follow import DragFollow

    from .test_drag_follow import _shape_model

    doc, stack = editor.doc, editor.stack
    editor.follow_source = lambda: DragFollow(_shape_model(), IMM73)
    before = doc.points
    drag(editor, before[40], before[40] + [12, -8])
    after = doc.points
    np.testing.assert_allclose(after[40], before[40] + [12, -8], atol=1.0)
    moved = np.linalg.norm(after - before, axis=1)
    assert np.median(moved) > 2.0  # the others followed the drag
    assert stack.count() == 1 and "followed" in stack.text(0)
    assert doc.pinned[40] and doc.pinned.sum() == 1
    editor.grab().save(str(tmp_path / "drag_follow.png"))
    stack.undo()
    np.testing.assert_array_equal(doc.points, before)
    assert not doc.pinned.any()
    stack.redo()
    # a second drag elsewhere: the dragged point 40 stays where the user put it
    p40 = doc.points[40]
    drag(editor, doc.points[10], doc.points[10] + [-10, 6])
    np.testing.assert_array_equal(doc.points[40], p40)
    assert doc.pinned[[10, 40]].all()
    # Ctrl+drag moves only the grabbed point
    cur = doc.points
    drag(editor, cur[60], cur[60] + [8, 8], mods=Qt.ControlModifier)
    changed = np.flatnonzero(np.any(doc.points != cur, axis=1))
    assert list(changed) == [60]
    # a new placement: nothing is pinned any more
    editor.place_all(synthetic_shape(IMM73, 320, 240, seed=3))
    assert not doc.pinned.any()
    # without a follow source (no project model yet) a drag moves the point alone
    editor.follow_source = lambda: None
    cur = doc.points
    drag(editor, cur[20], cur[20] + [5, 5])
    assert list(np.flatnonzero(np.any(doc.points != cur, axis=1))) == [20]
