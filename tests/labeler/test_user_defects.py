"""Issue 17: the defects a new user hit in the first hour, each reproduced through the real window."""

import os
import shutil
import stat

import numpy as np
import pytest

pytest.importorskip("pytestqt")

from PySide6.QtCore import Qt  # noqa: E402
from PySide6.QtWidgets import QApplication  # noqa: E402

from aam.imageio import save_image  # noqa: E402
from aam.templates import IMM73  # noqa: E402
from labeler.project import Project  # noqa: E402

from .conftest import synthetic_face  # noqa: E402

pytestmark = pytest.mark.gui


def _images(folder, n, seed0=0):
    os.makedirs(folder, exist_ok=True)
    for i in range(n):
        save_image(os.path.join(folder, f"face_{i:02d}.png"), synthetic_face(seed=seed0 + i))
    return folder


def _footer(lt):
    return lt.list_panel.counts.text()


def test_train_tab_counts_follow_verification(synth_project, make_window):
    """Defect 1: the Train tab said '0 verified images' while images were verified."""
    w = make_window(synth_project.folder)
    lt, tt = w.label_tab, w.train_tab
    assert tt.info.text().startswith("0 verified images")
    lt.verify_and_next()
    lt.verify_and_next()
    assert tt.info.text().startswith("2 verified images in proj"), tt.info.text()
    w.tabs.setCurrentIndex(1)
    assert tt.info.text().startswith("2 verified images")
    assert "(2/4 verified)" in w.windowTitle()


def test_footer_selection_and_point_info_never_stale(synth_project, make_window, tmp_path):
    """Defect 2: the footer counted auto-placed images as 'not labelled'; the point read-out
    carried over to other images and projects."""
    w = make_window(synth_project.folder)
    lt = w.label_tab
    assert lt.current_doc()[0].status == "auto"  # placed on open, not saved yet
    assert _footer(lt).startswith("0 verified · 1 auto · 3 not labelled"), _footer(lt)
    lt.editor.set_selection([30])
    assert lt.editor.info.text().startswith("#31 ")
    lt.editor.set_selection([1, 2, 3])
    assert lt.editor.info.text() == "3 points selected"
    lt.editor.set_selection([30])
    before = lt.editor.info.text()
    lt.editor.nudge(5, 0)
    assert lt.editor.info.text() != before  # the read-out follows the nudged point
    lt.actions["undo"].trigger()
    assert lt.editor.info.text() == before
    lt.verify_and_next()
    assert _footer(lt).startswith("1 verified · 1 auto · 2 not labelled"), _footer(lt)
    assert lt.editor.info.text() == ""  # image 1: nothing selected, nothing described
    lt.editor.set_selection([4])
    other = Project.create(_images(str(tmp_path / "second"), 5, 10), template=IMM73)
    w.open_project(other.folder)
    assert lt.editor.info.text() == ""
    assert _footer(lt).startswith("0 verified · 1 auto · 4 not labelled · 5 images"), _footer(lt)


def test_project_model_does_not_leak_into_another_project(imm_project, make_window, qtbot, tmp_path):
    """Defect 3: a new 5-image project reported the previous project's 'trained on N verified images'."""
    w = make_window(imm_project.folder)
    lt, tt = w.label_tab, w.train_tab
    old_service = lt.service
    old_service.set_model = lambda model, n: setattr(old_service, "model", model)  # no fitting needed here
    lt._model_ready(object(), 12)  # what the background training reports
    assert lt.model_label.text().startswith("trained on 12 verified images")
    tt.model, tt.trained_items = object(), [("a", None)] * 9
    tt.export_btn.setEnabled(True)
    other = Project.create(_images(str(tmp_path / "five"), 5), template=IMM73)
    w.open_project(other.folder)
    assert lt.model_label.text() == "none yet"
    assert lt.service.model is None
    assert tt.model is None and tt.trained_items == [] and not tt.export_btn.isEnabled()
    assert "Model trained" not in tt.info.text() and tt.info.text().startswith("0 verified images in five")


def test_ctrl_enter_during_placement_does_not_verify(synth_project, make_window, qtbot):
    """Defect 4: Ctrl+Enter while a placement ran verified a placement the user never saw."""
    w = make_window(synth_project.folder)
    lt = w.label_tab
    lt.async_placement = True
    lt.min_view_s = 0.4
    qtbot.wait(450)  # image 0's placement has been on screen a while
    lt.verify_and_next()  # image 0 verified, image 1's placement starts in the background
    assert lt.current == 1
    assert lt.placement_running()
    lt.verify_and_next()  # pressed again at once
    assert lt.current == 1 and Project.open(synth_project.folder).status(1) == "unlabelled"
    assert lt.current_doc()[0].status != "verified"
    qtbot.waitUntil(lambda: not lt.placement_running() and lt.current_doc()[0].status == "auto", timeout=30000)
    lt.verify_and_next()  # the result has only just arrived: still refused
    assert lt.current == 1
    qtbot.wait(450)
    lt.verify_and_next()  # seen: now it verifies
    assert Project.open(synth_project.folder).status(1) == "verified"


def test_evaluation_explains_zero_initial_error(synth_project, make_window):
    """Defect 5: 'median NME 0.0211 fitted vs 0.0000 initial' without a word why."""
    w = make_window(synth_project.folder)
    tt = w.train_tab
    tt._evaluated({"fitted": np.array([0.02, 0.021, 0.03]), "initial": np.zeros(3), "misses": 0})
    assert "0.0000 initial" in tt.ced_label.text()
    assert "held-out labels are the initial placements" in tt.ced_label.text()
    tt._evaluated({"fitted": np.array([0.02, 0.021, 0.03]), "initial": np.array([0.05, 0.06, 0.07]), "misses": 0})
    assert "Note" not in tt.ced_label.text()


def test_live_dock_keeps_the_window_on_the_screen(synth_project, make_window, qtbot):
    """Defect 6: with the live dock open the window grew past the screen and stayed wide after hiding it."""
    w = make_window(synth_project.folder)
    avail = w.available_geometry()
    w.resize(avail.width(), min(860, avail.height()))
    w.live_dock.setVisible(True)
    qtbot.wait(50)
    QApplication.processEvents()
    assert w.frameGeometry().width() <= avail.width()
    assert w.minimumSizeHint().width() <= 1366, w.minimumSizeHint()
    w.live_dock.setVisible(False)
    qtbot.wait(50)
    assert w.frameGeometry().width() <= avail.width()


def test_read_only_image_folder_gets_a_clear_message(tmp_path):
    """Defect 9: a raw 'PermissionError: ... annotations' for a read-only image folder."""
    from labeler.project import ProjectError

    ro = _images(str(tmp_path / "dataset"), 3)
    os.chmod(ro, stat.S_IRUSR | stat.S_IXUSR)
    try:
        if os.access(ro, os.W_OK) and os.geteuid() == 0:
            # root ignores permission bits: make the folder look read-only the way a mount would
            import labeler.project as P
            orig = P._writable_folder
            P._writable_folder = lambda f: os.path.realpath(f) != os.path.realpath(ro) and orig(f)
        try:
            with pytest.raises(ProjectError, match="not writable.*create the project in a writable folder"):
                Project.create(ro, template=IMM73)
        finally:
            if os.geteuid() == 0:
                P._writable_folder = orig
        p = Project.create(tmp_path / "elsewhere", images=ro, template=IMM73)
        assert p.external_images and len(p) == 3
    finally:
        os.chmod(ro, 0o755)


def test_broken_image_marker_survives_reopening(synth_project, make_window):
    """Defect 10: broken-image markers were grey again after reopening."""
    p = synth_project
    with open(p.image_path(2), "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n garbage")
    w = make_window(p.folder)
    lt = w.label_tab
    lt.open_image(2)
    assert "img_02.png" in lt.list_panel.model.errors
    w.close()
    assert Project.open(p.folder).broken(2)
    w2 = make_window(p.folder)
    m = w2.label_tab.list_panel.model
    assert "img_02.png" in m.errors
    assert m.data(m.index(2), Qt.ForegroundRole) is not None  # red without visiting it again
    save_image(p.image_path(2), synthetic_face(seed=2))  # fixed on disk
    w2.label_tab.open_image(2)
    assert "img_02.png" not in m.errors and Project.open(p.folder).broken(2) is None


def test_recent_projects_menu(synth_project, make_window, tmp_path):
    w = make_window(synth_project.folder)
    other = Project.create(_images(str(tmp_path / "b"), 2), template=IMM73)
    w.open_project(other.folder)
    assert w.recent_projects()[:2] == [other.folder, synth_project.folder]
    acts = w.recent_menu.actions()
    assert len(acts) == 2 and synth_project.folder in acts[1].text()
    acts[1].trigger()
    assert w.project.folder == synth_project.folder
    shutil.rmtree(other.folder)
    assert w.recent_projects() == [synth_project.folder]


def test_quit_during_training_cancels_cleanly(imm_project, make_window, qtbot):
    """'Quit during background training aborts with QThread destroyed'."""
    w = make_window(imm_project.folder)
    tt = w.train_tab
    tt.holdout.setValue(0.0)
    tt.train_btn.click()
    task = tt._task
    assert task.running
    w.close()
    assert not task.running and not task.thread.isRunning()
    QApplication.processEvents()
    assert task.outcome == "cancelled"
    assert not w.project.lock.held


def test_live_readout_explains_skipped_frames(make_window):
    """Defect 8: 'face 148/148' for a 180-frame video, with no word about the 32 skipped frames."""
    from types import SimpleNamespace

    from animator.live.pipeline import RunStats

    w = make_window()
    panel = w.live_dock.panel
    s = RunStats()
    s.frames_in, s.frames_out, s.frames_dropped, s.frames_with_face = 180, 148, 32, 148
    panel.thread = SimpleNamespace(stats=s)
    panel.frames_shown = 148
    try:
        panel._update_readout()
    finally:
        panel.thread = None
    text = panel.readout.text()
    assert "180 frames read, 148 fitted, 148 shown" in text
    assert "32 skipped to keep up (by design" in text
    assert "face found in 148 of the 148 fitted" in text
    assert "skipped" in panel.readout.toolTip()


def test_evaluation_says_when_the_detector_missed_the_faces(synth_project, make_window):
    """'median NME nan fitted vs nan initial' when no held-out face was found: the text says why."""
    w = make_window(synth_project.folder)
    tt = w.train_tab
    nan = float("nan")
    tt._evaluated({"fitted": np.array([nan, nan, nan]), "initial": np.array([nan, nan, nan]), "misses": 3})
    text = tt.ced_label.text()
    assert "nan" not in text
    assert "no face overlapping the annotation in 3 of 3 images" in text and "failures (>0.08) 100%" in text
    tt._evaluated({"fitted": np.array([0.02, nan, 0.04]), "initial": np.array([0.06, nan, 0.08]), "misses": 1})
    text = tt.ced_label.text()
    assert "median NME 0.0300 fitted vs 0.0700 initial (over the 2 faces found)" in text
    assert "in 1 of 3 images" in text
