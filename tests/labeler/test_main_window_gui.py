"""The whole window driven like a user: open, drag, undo/redo, save, reopen; autosave; crash recovery;
damaged files; training from the GUI; screenshots of each tab (to /tmp/shots)."""

import os
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest

pytest.importorskip("pytestqt")

from PySide6.QtWidgets import QApplication  # noqa: E402

from labeler.project import Project  # noqa: E402

from .conftest import drag  # noqa: E402

pytestmark = pytest.mark.gui
SHOTS = os.environ.get("AAM_SHOTS", "/tmp/shots")
REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def shot(widget, name):
    os.makedirs(SHOTS, exist_ok=True)
    QApplication.processEvents()
    img = widget.grab()
    assert not img.isNull()
    img.save(os.path.join(SHOTS, name))


def test_open_drag_undo_redo_save_reopen(synth_project, make_window):
    w = make_window(synth_project.folder)
    lt = w.label_tab
    assert lt.current == 0
    doc, stack = lt.current_doc()
    assert doc.status == "auto" and np.isfinite(doc.points).all()  # auto-placed on open
    placed = doc.points
    i = 30
    drag(lt.editor, placed[i], placed[i] + [12, 7])
    moved = doc.points
    assert np.linalg.norm(moved[i] - placed[i] - [12, 7]) < 1.5
    assert np.array_equal(np.delete(moved, i, 0), np.delete(placed, i, 0))
    lt.actions["undo"].trigger()
    np.testing.assert_array_equal(doc.points, placed)
    lt.actions["redo"].trigger()
    np.testing.assert_array_equal(doc.points, moved)
    assert lt.dirty_images() == ["img_00.png"]
    lt.actions["save"].trigger()
    assert lt.dirty_images() == [] and stack.isClean()
    assert not os.path.exists(os.path.join(synth_project.folder, "recovery.jsonl"))
    w.close()

    w2 = make_window(synth_project.folder)
    rec = Project.open(synth_project.folder).record(0)
    np.testing.assert_allclose(rec.points, moved, atol=1e-4)
    w2.label_tab.open_image(0)
    np.testing.assert_allclose(w2.label_tab.current_doc()[0].points, moved, atol=1e-4)
    assert w2.errors == []


def test_verify_next_and_tags(synth_project, make_window):
    w = make_window(synth_project.folder)
    lt = w.label_tab
    lt.tag_combo.setCurrentIndex(3)
    lt._tag_chosen(3)
    lt.actions["verify_next"].trigger()
    assert lt.current == 1
    p = Project.open(synth_project.folder)
    assert p.status(0) == "verified" and p.record(0).action == "smile"
    assert lt.list_panel.model.data(lt.list_panel.model.index(0), lt.list_panel.model.StatusRole) == "verified"
    lt.actions["next_unverified"].trigger()
    assert lt.current == 2
    lt.actions["prev_image"].trigger()
    assert lt.current == 1  # image 1 was auto-placed, not verified


def test_autosave_on_timer_and_on_switch(synth_project, make_window, qtbot):
    w = make_window(synth_project.folder)
    lt = w.label_tab
    doc, stack = lt.current_doc()
    lt.editor.set_selection([5])
    lt.editor.nudge(3, 0)
    target = doc.points
    lt.set_autosave_interval(0.2)
    qtbot.waitUntil(lambda: not lt.dirty_images(), timeout=5000)
    np.testing.assert_allclose(Project.open(synth_project.folder).record(0).points, target, atol=1e-4)
    lt.set_autosave_interval(0)
    lt.editor.nudge(0, 2)
    lt.go(1)  # switching images saves the one left
    np.testing.assert_allclose(Project.open(synth_project.folder).record(0).points[5], target[5] + [0, 2], atol=1e-4)


def test_crash_recovery_after_sigkill(synth_project, make_window, tmp_path):
    """A real GUI process edits, journals and is SIGKILLed before saving; reopening restores the edits."""
    script = textwrap.dedent(f"""
        import os, signal, json
        os.environ["QT_QPA_PLATFORM"] = "offscreen"
        import numpy as np
        from labeler.app import get_app, make_settings
        from labeler.main_window import MainWindow
        app = get_app()
        w = MainWindow(make_settings({str(tmp_path / 'crash.ini')!r}))
        w.show_error_dialogs = False
        w.label_tab.async_placement = False
        w.label_tab.set_autosave_interval(0)
        w.open_project({synth_project.folder!r})
        lt = w.label_tab
        lt.editor.set_selection([7, 8])
        for _ in range(4):
            lt.editor.nudge(2, 1)
        lt.editor.toggle_occluded()
        doc, _ = lt.current_doc()
        json.dump({{"points": doc.points.tolist(), "vis": doc.visibility.tolist()}}, open({str(tmp_path / 'expected.json')!r}, "w"))
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    r = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == -signal.SIGKILL, r.stderr[-2000:]
    import json

    exp = json.load(open(tmp_path / "expected.json"))
    assert Project.open(synth_project.folder).status(0) == "unlabelled"  # nothing was saved
    w = make_window(synth_project.folder)
    assert w.label_tab.restored == ["img_00.png"]
    rec = Project.open(synth_project.folder).record(0)
    np.testing.assert_allclose(rec.points, np.array(exp["points"]), atol=1e-4)
    assert list(rec.visibility) == exp["vis"] and rec.visibility[7] == 1
    assert not os.path.exists(os.path.join(synth_project.folder, "recovery.jsonl"))


def test_corrupt_image_and_annotation(synth_project, make_window):
    p = synth_project
    rec = p.record(1).copy()
    rec.points = p.template.mean_shape * 70 + [160, 120]
    rec.visibility[:] = 2
    rec.status = "verified"
    p.save_record(rec)
    good_ann = open(p.record_path(1), "rb").read()
    with open(p.image_path(2), "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n garbage")
    with open(p.record_path(3), "w") as f:
        f.write('{"image": "img_03.png", "points": [[1, 2], ')
    w = make_window(p.folder)
    lt = w.label_tab
    lt.open_image(2)
    assert lt.editor.banner.isVisible() and "Cannot show this image" in lt.editor.banner.text()
    assert lt.editor.read_only
    assert lt.list_panel.model.errors.get("img_02.png")
    lt.open_image(3)
    assert any("Damaged annotation" in t for t, _ in w.errors)
    assert lt.editor.doc is None and lt.editor.banner.isVisible()
    assert open(p.record_path(3)).read() == '{"image": "img_03.png", "points": [[1, 2], '  # left untouched
    lt.save_all()
    assert open(p.record_path(1), "rb").read() == good_ann  # nothing lost
    lt.open_image(1)
    np.testing.assert_allclose(lt.current_doc()[0].points, rec.points, atol=1e-4)
    lt.open_image(3)
    lt.reset_annotation()
    assert os.path.exists(p.record_path(3) + ".corrupt")
    assert lt.current_doc()[0] is not None and lt.current_doc()[0].status == "auto"
    assert w.isVisible()


def test_missing_image_reported(synth_project, make_window):
    os.unlink(synth_project.image_path(3))
    w = make_window(synth_project.folder)
    assert any("missing" in m for _, m in w.errors)
    w.label_tab.open_image(3)
    assert w.label_tab.editor.read_only


def test_import_export_from_window(synth_project, make_window, tmp_path):
    w = make_window(synth_project.folder)
    lt = w.label_tab
    lt.verify()
    lt.save_all()
    out = synth_project.export_pts(tmp_path / "pts")
    assert len(out) == 1
    from aam.landmarks import read_pts

    np.testing.assert_allclose(read_pts(out[0]), lt.current_doc()[0].points, atol=1e-4)


def test_train_from_gui_gives_loadable_model(imm_project, make_window, qtbot, tmp_path):
    from aam import model_io as io

    w = make_window(imm_project.folder)
    tt = w.train_tab
    w.tabs.setCurrentIndex(1)
    tt.scales.setCurrentText("1.0")
    tt.n_shape.setValue(4)
    tt.n_app.setValue(6)
    tt.diagonal.setValue(90)
    tt.holdout.setValue(0.25)
    with qtbot.waitSignal(tt.model_trained, timeout=240000) as blocker:
        tt.train_btn.click()
    model = blocker.args[0]
    assert model.n_points == 73 and len(tt.trained_items) == 9 and len(tt.heldout_items) == 3
    assert w.label_tab.service.model is model  # offered to placement too
    assert w.animator_tab.model is model and w.live_dock.panel.model is model  # and to the Animate tab and dock
    qtbot.waitUntil(lambda: tt.evaluation is not None, timeout=240000)
    assert len(tt.evaluation["fitted"]) == 3 and np.all(np.isfinite(tt.evaluation["fitted"]))
    tt.shape_slider.setValue(20)
    tt.app_slider.setValue(-15)
    shot(w, "train_tab.png")
    path = tt.export_model(str(tmp_path / "imm.aam"))
    assert path and os.path.isfile(path), w.errors
    loaded = io.load_aam(path)
    assert loaded.n_points == 73
    img, shape = tt.heldout_items[0][0], tt.heldout_items[0][1]
    from aam.imageio import load_image

    res = loaded.fit(load_image(img), shape + 3.0)
    assert np.all(np.isfinite(res.shape))


def test_cancel_training(imm_project, make_window, qtbot):
    w = make_window(imm_project.folder)
    tt = w.train_tab
    tt.holdout.setValue(0.0)
    tt.train_btn.click()
    task = tt._task
    tt.cancel()
    qtbot.waitUntil(lambda: not task.running, timeout=60000)
    assert task.outcome == "cancelled"
    assert tt.model is None and tt.train_btn.isEnabled()
    assert w.isVisible()


def test_screenshots_of_tabs(imm_project, make_window):
    w = make_window(imm_project.folder)
    lt = w.label_tab
    lt.open_image(0)
    lt.editor.select_group("right_eye")
    shot(w, "label_tab.png")
    lt.editor.toggle_help()
    shot(w, "label_help.png")
    lt.editor.toggle_help()
    w.tabs.setCurrentIndex(2)
    shot(w, "animate_tab.png")
    anim = w.animator_tab
    from animator.ui.animate_tab import AnimatorTab
    from animator.ui.live_dock import LiveDock
    # the real widgets, built directly; the window handed the tab to the dock
    assert type(anim) is AnimatorTab and w.tab_widget(2) is anim
    assert type(w.live_dock) is LiveDock and w.live_dock.panel.animator_tab is anim
    w.live_dock.setVisible(True)
    w.tabs.setCurrentIndex(0)
    shot(w, "label_with_live_dock.png")


def test_background_model_refines_placement(imm_project, make_window, qtbot):
    """With enough verified images the project model trains in the background and new placements
    are refined by fitting it; locked points stay where the user put them."""
    from aam.imageio import load_image
    from labeler.train_tab import nme_errors

    p = imm_project
    gts = {}
    for i in (10, 11):
        rec = p.record(i).copy()
        gts[i] = rec.points.copy()
        rec.points[:] = np.nan
        rec.status = "unlabelled"
        p.save_record(rec)
    w = make_window()
    lt = w.label_tab
    lt.min_spin.setValue(8)
    lt.auto_train = True
    with qtbot.waitSignal(lt.project_model_changed, timeout=240000):
        w.open_project(p.folder)
    assert lt.service.model is not None and lt.service.trained_on == 10
    img = load_image(p.image_path(11))
    base = lt.service.initial(img).shape
    lt.open_image(11)
    doc, stack = lt.current_doc()
    assert doc.status == "auto"
    e_model, e_base = nme_errors([doc.points, base], [gts[11], gts[11]], p.template)
    assert e_model < e_base and e_model < 0.06, (e_model, e_base)
    shot(w, "label_autoplaced.png")
    # lock a point somewhere else, re-place: it stays
    lt.editor.set_selection([0])
    lt.editor.nudge(5, 5)
    lt.editor.toggle_lock()
    kept = doc.points[0].copy()
    lt.replace_points()
    np.testing.assert_array_equal(doc.points[0], kept)
    lt.actions["undo"].trigger()  # the re-place is one undo step
    np.testing.assert_array_equal(doc.points[0], kept)


def test_keyboard_shortcuts_drive_editor(synth_project, make_window, qtbot):
    from PySide6.QtCore import Qt

    w = make_window(synth_project.folder)
    lt = w.label_tab
    w.activateWindow()
    lt.editor.view.setFocus()
    qtbot.waitUntil(lambda: lt.editor.view.hasFocus(), timeout=2000)
    doc, stack = lt.current_doc()
    lt.editor.set_selection([12])
    before = doc.points[12].copy()
    qtbot.keyClick(lt.editor.view, Qt.Key_Right)
    qtbot.keyClick(lt.editor.view, Qt.Key_Right)
    qtbot.keyClick(lt.editor.view, Qt.Key_Down, Qt.ShiftModifier)
    np.testing.assert_allclose(doc.points[12], before + [2, 10])
    qtbot.keyClick(lt.editor.view, Qt.Key_O)
    assert doc.visibility[12] == 1
    qtbot.keyClick(lt.editor.view, Qt.Key_Z, Qt.ControlModifier)
    assert doc.visibility[12] == 2
    qtbot.keyClick(lt.editor.view, Qt.Key_F1)
    assert lt.editor.help.isVisible()
    qtbot.keyClick(lt.editor.view, Qt.Key_Escape)
    assert not lt.editor.help.isVisible()
    qtbot.keyClick(lt.editor.view, Qt.Key_S, Qt.ControlModifier)
    assert not lt.dirty_images()
    qtbot.keyClick(lt.editor.view, Qt.Key_D)
    assert lt.current == 1


def test_wheel_zoom(synth_project, make_window):
    from PySide6.QtCore import QPoint, QPointF, Qt
    from PySide6.QtGui import QWheelEvent

    w = make_window(synth_project.folder)
    ed = w.label_tab.editor
    w.label_tab.actions["fit"].trigger()
    QApplication.processEvents()
    r0 = ed.vb.viewRect()
    vp = ed.view.viewport()
    c = QPointF(vp.width() / 2, vp.height() / 2)
    ev = QWheelEvent(c, vp.mapToGlobal(c), QPoint(0, 0), QPoint(0, 240), Qt.NoButton, Qt.NoModifier,
                     Qt.NoScrollPhase, False)
    QApplication.sendEvent(vp, ev)
    r1 = ed.vb.viewRect()
    assert r1.width() < r0.width() * 0.95  # zoomed in
    w.label_tab.actions["fit"].trigger()
    assert abs(ed.vb.viewRect().width() - r0.width()) < 0.05 * r0.width()


def test_settings_persist(synth_project, make_window, settings):
    w = make_window(synth_project.folder)
    w.live_dock.setVisible(True)
    w.label_tab.min_spin.setValue(6)
    w.close()
    settings.sync()
    assert settings.value("last_project") == synth_project.folder
    assert settings.value("geometry") is not None and int(settings.value("placement/min_verified")) == 6
    w2 = make_window()
    assert w2.live_dock.isVisible() and w2.label_tab.min_spin.value() == 6
    assert w2.restoreGeometry(settings.value("geometry"))


def test_undone_edit_is_not_recovered(synth_project, make_window):
    """Edit, save, edit, undo back to the saved state, 'crash': nothing stale comes back."""
    from labeler.recovery import RecoveryJournal

    w = make_window(synth_project.folder)
    lt = w.label_tab
    lt.save_all()
    doc, stack = lt.current_doc()
    saved = doc.points
    lt.editor.set_selection([3])
    lt.editor.nudge(4, 4)
    stack.undo()
    assert stack.isClean()
    p = Project.open(synth_project.folder)
    assert RecoveryJournal(p.folder).pending(p) == {}
    np.testing.assert_allclose(p.record(0).points, saved, atol=1e-4)


def test_file_menu_exports_the_animation(synth_project, make_window):
    """*File ▸ Export animation* is the Animate tab's own action (its last run, or the current pose)."""
    win = make_window(synth_project)
    file_menu = next(a.menu() for a in win.menuBar().actions() if a.text().replace("&", "") == "File")
    actions = {a.text(): a for a in file_menu.actions()}
    assert actions["Export animation…"] is win.animator_tab.export_action


def _imm_seed_folder(tmp_path, n):
    """A folder of the first ``n`` IMM frontal faces with their .asf points (skips without the data)."""
    import shutil

    from tests.conftest import dataset_path

    src = dataset_path("imm_frontal")
    seed = tmp_path / "imm_seed"
    seed.mkdir()
    for name in sorted(f for f in os.listdir(src) if f.endswith(".jpg"))[:n]:
        shutil.copy(os.path.join(src, name), seed / name)
        shutil.copy(os.path.join(src, name[:-4] + ".asf"), seed / (name[:-4] + ".asf"))
    return seed


def test_seed_data_from_the_file_menu_trains_the_project_model(synth_project, make_window, qtbot, tmp_path):
    """File ▸ Seed data: a labelled folder (IMM faces) gives the project a model before any image
    is verified; the Label tab says what it was trained on; an unusable folder is reported and
    changes nothing; clearing goes back to the project's own images."""
    from labeler.seed_data import seed_folders

    seed = _imm_seed_folder(tmp_path, 10)
    w = make_window(synth_project.folder, auto_train=True)
    lt = w.label_tab
    assert lt.service.model is None
    menu = [a.text() for a in w.menuBar().actions()[0].menu().actions()]
    assert "Seed data: add a labelled folder ..." in menu and "Seed data: clear" in menu
    empty = tmp_path / "empty"
    empty.mkdir()
    w.add_seed_folder(str(empty))
    assert any("seed data" in m for _, m in w.errors) and seed_folders(w.project) == []
    w.add_seed_folder(str(seed))
    assert seed_folders(w.project) == [str(seed)] and lt.service.n_seed == 10
    qtbot.waitUntil(lambda: lt.service.model is not None, timeout=240000)
    assert lt.model_label.text().startswith("trained on 0 verified images and 10 seed faces")
    shot(w, "seed_data_trained.png")
    assert Project.open(synth_project.folder).settings["seed_data"] == [str(seed)]
    w.clear_seed_data()
    assert seed_folders(w.project) == [] and lt.service.n_seed == 0
    # nothing verified to learn from: the seed's model goes (also when a training was running)
    qtbot.waitUntil(lambda: lt.service.model is None and lt.model_label.text() == "none yet", timeout=240000)


def test_seed_data_cleared_during_a_training_drops_its_model_when_that_training_ends(
        synth_project, make_window, qtbot, tmp_path, monkeypatch):
    """Seed data cleared while the project model trains on it: the training's model must not stay
    once its thread has ended. (The retrain was asked for on the training's result, while the task
    still counted as running, so it was put off again and never made; a full test run hit it.)"""
    import threading

    from labeler import label_tab as label_tab_module

    seed = _imm_seed_folder(tmp_path, 6)
    gate = threading.Event()
    train = label_tab_module._train_from_paths

    def held_training(*args, **kwargs):  # the real training, started only when the test says so
        gate.wait(60)
        return train(*args, **kwargs)
    monkeypatch.setattr(label_tab_module, "_train_from_paths", held_training)
    w = make_window(synth_project.folder, auto_train=True)
    lt = w.label_tab
    w.add_seed_folder(str(seed))
    assert lt._train_task is not None and lt._train_task.running
    w.clear_seed_data()                          # while the seed's training runs
    gate.set()
    qtbot.waitUntil(lambda: not lt._train_task.running, timeout=120000)
    qtbot.waitUntil(lambda: lt.service.model is None and lt.model_label.text() == "none yet", timeout=10000)


def test_synthetic_faces_seed_a_new_photo_project(make_window, qtbot, tmp_path):
    """File ▸ Seed data: add synthetic faces renders random people in the background (once) and
    seeds the project model with them before any image is labelled; a project with another
    template is told why it cannot use them."""
    from aam.imageio import save_image
    from aam.templates import IBUG68
    from labeler.seed_data import seed_folders

    from .conftest import synthetic_face

    import shutil

    from sample_projects.materialise import sample_folder

    # the user's cache (the window's head and LUTs are there), without this size of the sample,
    # so the rendering runs as on a first use
    shutil.rmtree(sample_folder("synthetic-faces", 8), ignore_errors=True)
    folder = tmp_path / "photos"
    folder.mkdir()
    for i in range(3):
        save_image(str(folder / f"photo_{i}.png"), synthetic_face(seed=i))
    Project.create(folder, template=IBUG68)
    w = make_window(str(folder), auto_train=True)
    lt = w.label_tab
    menu = [a.text() for a in w.menuBar().actions()[0].menu().actions()]
    assert "Seed data: add synthetic faces (rendered here)" in menu
    assert lt.service.model is None
    proc = w.add_synthetic_seed(n_images=8)  # a separate process renders them
    assert proc is not None and "rendering 8 images" in w.statusBar().currentMessage()
    qtbot.waitUntil(lambda: bool(seed_folders(w.project)), timeout=240000)
    assert not w.errors, w.errors
    (seed,) = seed_folders(w.project)
    assert os.path.basename(seed) == "images" and lt.service.n_seed == 8
    qtbot.waitUntil(lambda: lt.service.model is not None, timeout=240000)
    assert lt.model_label.text().startswith("trained on 0 verified images and 8 seed faces")
    shot(w, "seed_synthetic_faces.png")
    # rendered once: a second time they are added at once
    assert w.add_synthetic_seed(n_images=8) is None and seed_folders(w.project) == [seed]
    w.add_synthetic_seed(n_images=3)
    assert any("at least 7" in m for _, m in w.errors) and seed_folders(w.project) == [seed]
    w.errors.clear()
    imm = tmp_path / "imm"
    imm.mkdir()
    save_image(str(imm / "face.png"), synthetic_face(seed=5))
    from aam.templates import IMM73

    Project.create(imm, template=IMM73)
    w.open_project(str(imm))
    w.add_synthetic_seed(n_images=8)
    assert w.project.template.n_points == 73, w.errors
    assert any("68 ibug68 points" in m and "73" in m for _, m in w.errors), w.errors
    assert seed_folders(w.project) == []
