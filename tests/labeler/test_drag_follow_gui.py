"""'Points follow drags' in the Label tab: the project model moves the unplaced points with a
drag, verifying teaches the correction, and the checkbox turns it off (and is remembered)."""

import numpy as np
import pytest

pytest.importorskip("pytestqt")

from aam.templates import IMM73  # noqa: E402

from .conftest import drag  # noqa: E402

pytestmark = pytest.mark.gui


def test_label_tab_follow_and_corrections(imm_project, make_window, settings, tmp_path):
    from labeler.placement_service import train_project_model

    imgs = [str(imm_project.image_path(i)) for i in range(8)]
    shapes = [imm_project.record(i).points for i in range(8)]
    model = train_project_model(imgs, shapes, IMM73, cascade_stages=0)
    w = make_window(imm_project.folder)
    tab = w.label_tab
    assert tab.follow_check.isChecked()  # on by default
    assert tab.drag_follow() is None  # no project model yet
    tab.set_project_model(model, 8)
    assert tab.drag_follow() is not None
    tab.open_image(10)
    tab.auto_place()
    doc = tab.current_doc()[0]
    placed = doc.points
    j = IMM73.groups["jaw"][3]
    drag(tab.editor, placed[j], placed[j] + [10, 6])
    after = doc.points
    np.testing.assert_allclose(after[j], placed[j] + [10, 6], atol=1.0)
    followed = np.flatnonzero(np.linalg.norm(after - placed, axis=1) > 0.5)
    assert len(followed) > 10  # the jaw's neighbours and more came along
    w.grab().save(str(tmp_path / "label_tab_follow.png"))
    assert tab.verify()
    assert tab.service.n_corrections == 1  # the placement -> verified correction was learnt
    np.testing.assert_allclose(tab.project.record(10).placed, placed, atol=1e-3)  # saved with the face
    # off: a drag moves the point alone, and the choice is remembered
    tab.follow_check.setChecked(False)
    assert tab.drag_follow() is None
    assert str(settings.value("placement/follow")).lower() == "false"
    tab.open_image(11)
    tab.auto_place()
    doc = tab.current_doc()[0]
    cur = doc.points
    drag(tab.editor, cur[j], cur[j] + [8, 4])
    assert list(np.flatnonzero(np.any(doc.points != cur, axis=1))) == [j]
    # undoing a placement restores the earlier one (the correction must come from what was shown)
    stack = tab.current_doc()[1]
    shown = doc.placed
    tab.auto_place()
    stack.undo()
    np.testing.assert_allclose(doc.placed, shown)
    # a later session learns the saved correction when it opens the project
    w.close()
    w2 = make_window(imm_project.folder)
    assert w2.label_tab.service.n_corrections == 1
