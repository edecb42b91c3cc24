"""The Animate tab and the live preview dock, driven through their widgets (pytest-qt).

Everything except the OpenGL pixels works on the offscreen platform. The head view needs a
real window system: under Xvfb (``xcb``) the GL test reads the rendered head back; when this
session runs offscreen (another test folder forces it), one test re-runs this file in an xcb
child process on the same X display, as ``test_gl_view.py`` does. Screenshots go to
``$AAM_SHOTS`` (default ``/tmp/shots``).
"""

import os
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip("PySide6")
pytest.importorskip("pyqtgraph")

from tests.animator.conftest import gl_widgets_possible, x_display_problem  # noqa: E402

_PROBLEM = x_display_problem()
if _PROBLEM and os.environ.get("QT_QPA_PLATFORM", "xcb").startswith("xcb"):
    os.environ["QT_QPA_PLATFORM"] = "offscreen"   # no X display: the widgets still work without GL

from PySide6.QtWidgets import QApplication, QMainWindow  # noqa: E402

from tests.animator.test_live_pipeline import DATA_ENV, live_data_folder  # noqa: E402

pytestmark = [pytest.mark.gui]

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
SHOTS = os.environ.get("AAM_SHOTS", "/tmp/shots")
CHILD_FLAG = "AAM_ANIMATOR_TAB_SUBPROCESS"


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    import json

    from aam.model_io import load_aam
    from animator.rig.head import default_head
    from animator.render.skin_luts import bake_beckmann_lut, bake_diffuse_lut

    folder = live_data_folder(tmp_path_factory)
    with open(os.path.join(folder, "placement.json"), encoding="utf-8") as fh:
        cal = json.load(fh)
    luts = bake_diffuse_lut(n_ndotl=64, n_curvature=32, n_samples=129), bake_beckmann_lut(64, 32)
    return {"folder": folder, "model_path": os.path.join(folder, "model.aam"),
            "model": load_aam(os.path.join(folder, "model.aam")), "head": default_head(), "luts": luts,
            "images": os.path.join(folder, "images"), "video": os.path.join(folder, "clip.avi"),
            "placement": cal}


@pytest.fixture
def tab(qtbot, data):
    from animator.ui.animate_tab import AnimatorTab
    t = AnimatorTab(head=data["head"], luts=data["luts"])
    t.show_error_dialogs = False
    qtbot.addWidget(t)
    t.resize(1100, 700)
    t.show()
    qtbot.waitExposed(t)
    yield t
    t.shutdown()


def _save(widget, name):
    os.makedirs(SHOTS, exist_ok=True)
    path = os.path.join(SHOTS, name)
    assert widget.grab().save(path)
    return path


def _wait_run(qtbot, tab):
    qtbot.waitUntil(lambda: tab.thread is None, timeout=60000)


def test_sliders_change_the_mesh(tab, data, qtbot):
    head = data["head"]
    np.testing.assert_allclose(tab.vertices, head.vertices)
    tab.sliders["mouth_opened"].setValue(80)
    b = np.array([0.8, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(tab.actions, b)
    np.testing.assert_allclose(tab.vertices, head.blend(b))
    jaw = head.landmarks[8]
    assert tab.vertices[jaw, 1] < head.vertices[jaw, 1] - 0.1     # the chin went down
    assert tab.sliders["normal"].value() == 20                   # normalised neutral share
    np.testing.assert_allclose(tab.bar_heights, [0.2, 0.8, 0, 0, 0, 0, 0])
    tab.sliders["left_eye_closed"].setValue(40)
    np.testing.assert_allclose(tab.bar_heights.sum(), 1.0)
    # the normal slider rescales the six: all the way up is the neutral face
    tab.sliders["normal"].setValue(100)
    np.testing.assert_allclose(tab.actions, 0, atol=1e-12)
    np.testing.assert_allclose(tab.vertices, head.vertices)
    with pytest.raises(ValueError):
        tab.set_action_weights([0.1, 0.2])


def test_light_and_shading_controls_drive_the_view(tab):
    tab.light_az.setValue(60)
    tab.light_el.setValue(-10)
    assert (tab.view.light_azimuth, tab.view.light_elevation) == (60, -10)
    tab.lambert_radio.setChecked(True)
    assert tab.view.mode == "lambert"
    tab.view.set_mode("skin")                    # the key 'M' in the view: the radios follow
    assert tab.skin_radio.isChecked()
    tab.view.set_light_angles(-30, 20)           # right drag in the view: the sliders follow
    assert (tab.light_az.value(), tab.light_el.value()) == (-30, 20)


def test_load_model_and_bad_model(tab, data, tmp_path):
    assert not tab.image_button.isEnabled()
    bad = tmp_path / "broken.aam"
    bad.write_bytes(b"PK\x03\x04 this is not a model")
    assert tab.load_model(str(bad)) is False
    assert tab.errors and "broken.aam" in tab.errors[-1][1] and tab.model is None
    assert tab.load_model(data["model_path"]) is True
    assert tab.model.n_points == 68 and tab.image_button.isEnabled() and tab.folder_button.isEnabled()
    assert "model.aam" in tab.model_label.text()


def test_run_on_image_and_folder_shows_shape_and_weights(tab, data, qtbot):
    tab.set_model(data["model"])
    tab.pipeline = None
    from animator.live.pipeline import LivePipeline
    assigned = LivePipeline(data["model"], head=data["head"], placement_calibration=data["placement"])
    tab.pipeline = assigned
    with qtbot.waitSignal(tab.results_ready, timeout=60000):
        assert tab.run_on(os.path.join(data["images"], "face_0.png"))
    # the assigned pipeline is the one that fitted (the demo hands the tab its pose-aware one;
    # it used to be replaced by the default at the first run)
    assert tab.pipeline is assigned
    assert len(tab.results) == 1
    res = tab.results[0]
    assert res.face_found
    xs, ys = tab.shape_points.getData()
    np.testing.assert_allclose(np.c_[xs, ys], res.shape)
    np.testing.assert_allclose(tab.bar_heights, res.weights.weights)
    np.testing.assert_allclose(tab.actions, res.weights.actions)
    np.testing.assert_allclose(tab.vertices, data["head"].blend(res.weights.actions))
    assert tab.image_item.image.shape == res.image.shape
    with qtbot.waitSignal(tab.results_ready, timeout=60000):
        tab.run_on(data["images"])
    assert [r.name for r in tab.results] == ["face_0.png", "face_1.png", "face_2.png"]
    assert tab.result_list.count() == 3 and tab.image_button.isEnabled()
    tab.result_list.setCurrentRow(2)
    np.testing.assert_allclose(tab.bar_heights, tab.results[2].weights.weights)
    qtbot.wait(100)
    _save(tab, "animator_tab.png")
    # a folder without images is reported, the tab stays usable
    empty = os.path.join(data["folder"], "empty_dir")
    os.makedirs(empty, exist_ok=True)
    assert tab.run_on(empty) is False and "no images" in tab.errors[-1][1]
    assert tab.image_button.isEnabled()


def test_run_on_image_fits_with_the_models_best_fitter(tab, data, qtbot):
    """An image or folder is fitted as ``animate`` fits stills: with the model's best fitter (Wiberg
    for this model without a cascade), not the quickest that videos and the live dock use."""
    tab.set_model(data["model"])
    tab.pipeline = None
    with qtbot.waitSignal(tab.results_ready, timeout=60000):
        assert tab.run_on(os.path.join(data["images"], "face_0.png"))
    assert tab.pipeline.face.fitter == data["model"].best_fitter == "accurate"
    assert tab.results[0].face_found


def test_a_photo_with_two_faces_offers_the_other_one_to_click(tab, data, qtbot, tmp_path):
    """Two people in a photo: the tab fits one, draws the other's box dashed, and a click inside
    that box fits the other face instead (its result replaces the first in the run)."""
    from PySide6.QtCore import QPointF, Qt

    from aam.imageio import load_image, save_image
    from animator.live.pipeline import LivePipeline
    a, b = (load_image(os.path.join(data["images"], f"face_{k}.png")) for k in (0, 1))
    both = np.concatenate([a, b], axis=1)
    path = str(tmp_path / "two_people.png")
    save_image(path, both)
    tab.set_model(data["model"])
    tab.pipeline = LivePipeline(data["model"], head=data["head"], placement_calibration=data["placement"])
    with qtbot.waitSignal(tab.results_ready, timeout=60000):
        assert tab.run_on(path)
    first = tab.results[0]
    assert first.face_found and len(first.faces) == 2
    # in a folder run the picked image need not be the first result
    tab.results.insert(0, tab.results[0].__class__(**{**vars(first), "name": "another.png"}))
    tab.result_list.insertItem(0, "another.png")
    other = tab.other_faces(first)
    assert len(other) == 1
    xs, _ = tab.face_boxes.getData()
    assert len(xs) == 5                                          # one dashed box
    on_left = first.shape[:, 0].mean() < a.shape[1]
    # click the middle of the dashed box, as the user does
    vb = tab.image_plot.getViewBox()
    cx, cy = other[0].center
    view_pt = tab.image_plot.mapFromScene(vb.mapViewToScene(QPointF(cx, cy)))
    qtbot.mouseClick(tab.image_plot.viewport(), Qt.LeftButton, pos=view_pt)
    second = tab.results[1]
    assert tab.results[0].name == "another.png" and tab.result_list.item(1).text() == "two_people.png"
    assert second is not first and second.face_found and second.name == "two_people.png"
    assert (second.shape[:, 0].mean() < a.shape[1]) != on_left   # the other person
    x, y, w, h = other[0].box
    c = second.shape.mean(axis=0)
    assert x < c[0] < x + w and y < c[1] < y + h
    np.testing.assert_allclose(tab.actions, second.weights.actions)
    assert len(tab.other_faces(second)) == 1                     # and the first is offered back
    assert tab.pick_face(-5.0, -5.0) is False                    # a click beside every box does nothing
    tab.begin_live()                                             # nor one while the live dock drives the head
    assert tab.pick_face(*tab.other_faces(second)[0].center) is False
    tab.end_live()
    qtbot.wait(100)
    _save(tab, "animator_tab_two_faces.png")


def test_live_dock_drives_the_tab(tab, data, qtbot):
    from animator.ui.live_dock import LiveDock
    from animator.live.pipeline import LivePipeline
    win = QMainWindow()
    qtbot.addWidget(win)
    dock = LiveDock()
    panel = dock.widget()
    panel.show_error_dialogs = False
    win.addDockWidget(__import__("PySide6.QtCore", fromlist=["Qt"]).Qt.RightDockWidgetArea, dock)
    win.resize(560, 640)
    win.show()
    panel.set_animator_tab(tab)
    # no model yet: reported, nothing starts
    assert panel.start() is False and panel.errors[-1][0] == "No model"
    panel.set_model(data["model"])
    panel.pipeline = LivePipeline(data["model"], head=data["head"], placement_calibration=data["placement"])
    panel.set_source("video", data["video"], loop=True)
    assert panel.start()
    assert not panel.start_button.isEnabled() and panel.stop_button.isEnabled()
    qtbot.waitUntil(lambda: panel.frames_shown >= 5, timeout=30000)
    qtbot.wait(600)                                  # one readout refresh
    assert "fps" in panel.readout.text() and "latency" in panel.readout.text()
    shown = panel.last_result
    assert shown is not None and panel.frame_view.pixmap() is not None and not panel.frame_view.pixmap().isNull()
    _save(win, "animator_live_dock.png")
    panel.stop()
    assert not panel.running and panel.start_button.isEnabled()
    assert tab.actions.shape == (6,) and np.all((tab.actions >= 0) & (tab.actions <= 1))
    # a missing camera: a message, the dock stays usable
    panel.set_source("camera", 63)
    with qtbot.waitSignal(panel.error, timeout=20000):
        panel.start()
    qtbot.waitUntil(lambda: panel.thread is None, timeout=10000)
    assert "camera 63" in panel.errors[-1][1] and panel.start_button.isEnabled()
    # an unreadable video the same way
    bad = os.path.join(data["folder"], "bad.avi")
    with open(bad, "wb") as fh:
        fh.write(b"RIFF\x00\x00 not a video")
    panel.set_source("video", bad)
    with qtbot.waitSignal(panel.error, timeout=20000):
        panel.start()
    qtbot.waitUntil(lambda: panel.thread is None, timeout=10000)
    assert "bad.avi" in panel.errors[-1][1] and panel.start_button.isEnabled()
    # an unexpected exception inside a stage (fault injected into the solver): reported with its
    # type, the worker ends, the dock can start again
    def explode(*a, **k):
        raise RuntimeError("solver exploded")
    panel.pipeline.solver.solve = explode
    panel.set_source("video", data["video"])
    with qtbot.waitSignal(panel.error, timeout=20000):
        assert panel.start()
    qtbot.waitUntil(lambda: panel.thread is None, timeout=10000)
    assert panel.errors[-1][1] == "RuntimeError: solver exploded" and panel.start_button.isEnabled()
    del panel.pipeline.solver.solve
    assert panel.start()
    qtbot.waitUntil(lambda: panel.frames_shown >= 2, timeout=30000)
    dock.shutdown()
    assert not panel.running


def test_live_dock_fits_in_a_worker_process(tab, data, qtbot):
    """By default the dock's pipeline runs in a worker process; results reach the tab the same way."""
    from animator.ui.live_dock import LiveDock
    from animator.live.worker import ProcessPipeline
    dock = LiveDock()
    panel = dock.widget()
    panel.show_error_dialogs = False
    qtbot.addWidget(dock)
    panel.set_animator_tab(tab)
    panel.set_model(data["model"])
    panel.set_source("video", data["video"], loop=True)
    panel.fit_on_demand = True
    assert panel.start()
    assert isinstance(panel.pipeline, ProcessPipeline)
    qtbot.waitUntil(lambda: panel.frames_shown >= 5, timeout=60000)
    res = panel.last_result
    assert res.image.shape[2] == 3 and res.weights is not None and res.vertices is not None
    assert tab.actions.shape == (6,) and np.all((tab.actions >= 0) & (tab.actions <= 1))
    # fitting on demand: the worker fits what the panel shows, nothing is fitted to be
    # replaced unseen
    t = panel.thread
    assert t.demand is not None and t.results_discarded == 0
    assert t.stats.frames_out <= panel.frames_shown + 2
    panel.stop()
    assert not panel.running and panel.start_button.isEnabled()
    # a missing camera, reported by the worker: a message, the dock stays usable
    panel.set_source("camera", 63)
    with qtbot.waitSignal(panel.error, timeout=60000):
        panel.start()
    qtbot.waitUntil(lambda: panel.thread is None, timeout=10000)
    assert "camera 63" in panel.errors[-1][1] and panel.start_button.isEnabled()
    dock.shutdown()


def test_head_view_renders_the_expression(tab, data, qtbot):
    if not gl_widgets_possible():
        pytest.skip("needs OpenGL widgets (xcb under Xvfb); covered by the xcb child test")
    qtbot.waitUntil(lambda: tab.view.renderer is not None, timeout=10000)
    tab.set_action_weights(np.zeros(6))
    qtbot.wait(50)
    neutral = tab.view.grabFramebuffer()
    assert not neutral.isNull()
    tab.sliders["mouth_opened"].setValue(100)
    qtbot.wait(50)
    opened = tab.view.grabFramebuffer()

    def arr(img):
        img = img.convertToFormat(img.Format.Format_RGB888)
        w, h = img.width(), img.height()
        return np.frombuffer(img.constBits(), np.uint8).reshape(h, img.bytesPerLine())[:, :3 * w].reshape(h, w, 3)

    a, b = arr(neutral).astype(int), arr(opened).astype(int)
    bg = a[2, 2]
    face = np.abs(a - bg).sum(axis=2) > 30
    assert face.mean() > 0.05                         # the head covers part of the view
    changed = np.abs(a - b).sum(axis=2) > 40
    assert changed.mean() > 0.002                     # the open mouth changed pixels ...
    ys = np.nonzero(changed)[0]
    assert ys.mean() > np.nonzero(face)[0].mean()    # ... in the lower half of the face
    _save(tab, "animator_tab_gl.png")


def test_gl_parts_in_an_xcb_child_when_this_process_is_offscreen(data):
    if os.environ.get(CHILD_FLAG):
        pytest.skip("already the child process")
    if x_display_problem():
        pytest.skip(x_display_problem())
    if gl_widgets_possible():
        pytest.skip("this process runs the GL test itself")
    env = dict(os.environ, QT_QPA_PLATFORM="xcb", **{CHILD_FLAG: "1", DATA_ENV: data["folder"]})
    cmd = [sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", "-p", "no:xvfb",
           f"{__file__}::test_head_view_renders_the_expression", f"{__file__}::test_live_dock_drives_the_tab"]
    run = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    tail = (run.stdout + run.stderr)[-4000:]
    assert run.returncode == 0, tail
    assert "2 passed" in run.stdout, tail


def test_live_dock_drives_only_the_tab_handed_to_it(data, qtbot):
    """The main window hands the tab to the dock; the dock never searches its window for one."""
    from animator.live.pipeline import LivePipeline
    from animator.ui.animate_tab import AnimatorTab
    from animator.ui.live_dock import LiveDock

    win = QMainWindow()
    qtbot.addWidget(win)
    tab = AnimatorTab(head=data["head"], luts=data["luts"])
    tab.show_error_dialogs = False
    win.setCentralWidget(tab)                      # the tab is in the dock's window ...
    lone = LiveDock(parent=win)                    # ... but not handed to this dock
    win.addDockWidget(__import__("PySide6.QtCore", fromlist=["Qt"]).Qt.RightDockWidgetArea, lone)
    win.show()
    panel = lone.panel
    panel.show_error_dialogs = False
    panel.set_model(data["model"])
    panel.pipeline = LivePipeline(data["model"], head=data["head"], placement_calibration=data["placement"])
    panel.set_source("video", data["video"])
    before = tab.actions.copy()
    assert panel.start(max_frames=4)
    assert tab._live is False                      # begin_live went nowhere
    qtbot.waitUntil(lambda: panel.thread is None, timeout=30000)
    assert panel.animator_tab is None and panel.frames_shown >= 1 and panel.last_result.weights is not None
    np.testing.assert_array_equal(tab.actions, before)

    handed = LiveDock(parent=win, animator_tab=tab)
    assert handed.panel.animator_tab is tab
    handed.panel.show_error_dialogs = False
    # throttle the tab's controls hard, so the last result's sliders are still pending when the
    # run ends: the end of the run must show them (it once left the tab on an older frame)
    handed.panel.CONTROLS_HZ = 0.2
    handed.panel.pipeline = LivePipeline(data["model"], head=data["head"], placement_calibration=data["placement"])
    handed.panel.set_source("video", data["video"])
    tab.set_model(data["model"])
    assert handed.panel.start(max_frames=4)        # no model of its own: it takes the tab's
    assert handed.panel.errors == [] and handed.panel.model is data["model"] and tab._live is True
    qtbot.waitUntil(lambda: handed.panel.thread is None, timeout=30000)
    shown = handed.panel.last_result
    assert shown is not None and shown.weights is not None and tab._live is False
    np.testing.assert_array_equal(tab.actions, shown.weights.actions)
    assert not np.array_equal(tab.actions, before)
    tab.shutdown()


def test_pipeline_thread_gives_a_credit_per_result_taken_or_replaced(qtbot):
    """Fitting on demand: every result the GUI takes, or that a newer one replaces unseen, gives
    the pipeline one credit back (so none is lost and none is fitted ahead of need)."""
    from PySide6.QtCore import Qt
    from animator.ui.live_dock import PipelineThread
    t = PipelineThread(pipeline=None, source=None, fit_on_demand=True)
    d = t.demand
    assert d is not None and d.credits == 1 and d.take()      # the pipeline fits a first frame
    wakeups = []
    t.result.connect(wakeups.append, type=Qt.ConnectionType.DirectConnection)
    t._deliver("a")
    assert wakeups == [None] and d._available == 0
    t._deliver("b")                                    # the GUI had not taken "a": replaced
    assert t.results_discarded == 1 and d._available == 1
    assert d.take()
    assert t.take() == "b" and d._available == 1       # taken: the next frame is fitted meanwhile
    t.release()
    assert t.take() is None and wakeups == [None]
    plain = PipelineThread(pipeline=None, source=None, fit_on_demand=False)
    assert plain.demand is None and "demand" not in plain.run_kwargs
    assert PipelineThread(pipeline=None, source=None, coalesce=False, fit_on_demand=True).demand is None


def test_frame_view_shows_an_array_without_copying_it(qtbot):
    from animator.ui.live_dock import FrameView, draw_shape
    v = FrameView("waiting")
    qtbot.addWidget(v)
    v.resize(200, 200)
    v.show()
    img = np.zeros((50, 100, 3), np.uint8)
    img[:, :50] = (250, 10, 10)
    shape = np.array([[10.0, 10.0], [np.nan, np.nan], [90.0, 40.0]])
    drawn = draw_shape(img, shape, edges=[(0, 1), (0, 2)])
    assert drawn[10, 10, 1] > 200 and drawn[40, 90, 1] > 200           # points drawn, green
    assert not np.array_equal(drawn, img) and img[10, 10, 1] == 10      # on a copy
    v.set_array(drawn)
    assert v.frames_set == 1
    shot = v.grab().toImage()
    assert shot.pixelColor(50, 100).red() > 200 and shot.pixelColor(150, 100).red() < 60
    own = v.image()
    assert own.width() == 100 and own.constBits() is not None
    with pytest.raises(ValueError, match="uint8"):
        v.set_array(np.zeros((5, 5, 3), np.float32))
    with pytest.raises(ValueError, match="C-contiguous"):
        v.set_array(drawn[:, ::2])
