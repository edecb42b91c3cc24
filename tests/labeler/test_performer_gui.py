"""The performer's expression database in the GUI (pytest-qt, offscreen): Train tab, Animate tab, live dock, video projects.

Screenshots go to ``$AAM_SHOTS`` (default ``/tmp/shots``): ``expression_database.png`` (the Train
tab's database view) and ``capture_prompt.png`` (the live dock during a guided capture).
"""

import os

import numpy as np
import pytest

pytest.importorskip("PySide6")
pytest.importorskip("pytestqt")

from aam.placement import shape_to_detection  # noqa: E402
from animator.rig.actions import EXPRESSIVE_ACTIONS  # noqa: E402
from labeler.project import Project  # noqa: E402
from labeler.video_import import import_video, video_info, video_order  # noqa: E402
from tests.labeler.performer_data import performer_sequence, train_model, write_video  # noqa: E402

SHOTS = os.environ.get("AAM_SHOTS", "/tmp/shots")
pytestmark = [pytest.mark.gui]


@pytest.fixture(scope="module")
def performer(tmp_path_factory):
    W, tags, shapes, images = performer_sequence()
    path = write_video(tmp_path_factory.mktemp("video") / "performer.avi", images)
    return {"W": W, "tags": tags, "shapes": shapes, "images": images, "video": str(path),
            "model": train_model(images, shapes)}


@pytest.fixture(scope="module")
def head():
    from animator.rig.head import default_head
    return default_head()


def _project(performer, folder, skip_tag=None):
    proj = import_video(performer["video"], folder)
    for k, i in enumerate(video_order(proj)):
        tag = performer["tags"][k]
        proj.set_points(i, performer["shapes"][k], status="verified", action=None if tag == skip_tag else tag)
    return proj


def _grab(widget, name):
    os.makedirs(SHOTS, exist_ok=True)
    path = os.path.join(SHOTS, name)
    assert widget.grab().save(path)
    return path


def test_tagged_images_train_a_database_the_animate_tab_uses(qtbot, performer, head, tmp_path):
    from animator.ui.animate_tab import AnimatorTab
    from labeler.train_tab import TrainTab

    proj = _project(performer, tmp_path / "p")
    train = TrainTab()
    qtbot.addWidget(train)
    train.resize(1300, 900)
    train.set_project(proj)
    panel = train.expressions
    assert "Smile 6" in panel.info.text() and panel.database is None
    panel.train_button.click()
    db = panel.database
    assert db is not None and db.counts == (6,) * 7
    assert os.path.isfile(os.path.join(proj.folder, "model.expressions.json"))
    assert panel.view.plots[2].titleLabel.text.startswith("Smile (6)")
    train.show()
    qtbot.waitExposed(train)
    _grab(panel, "expression_database.png")
    # the model goes out with its database beside it
    train.set_model(performer["model"])
    out = train.export_model(str(tmp_path / "face.aam"))
    assert out and os.path.isfile(tmp_path / "face.expressions.json")

    tab = AnimatorTab(head=head)
    tab.show_error_dialogs = False
    qtbot.addWidget(tab)
    tab.set_model(performer["model"])
    tab.set_project(proj)
    k = performer["tags"].index("smile")
    smile_img, smile_shape = performer["images"][k], performer["shapes"][k]

    def smile_weight():
        face = tab._make_pipeline().face  # the component the tab's runs use
        return face.process(smile_img, start_shape=smile_shape).weights.actions[EXPRESSIVE_ACTIONS.index("smile")]

    rig = smile_weight()
    tab.db_choice.project_radio.click()
    assert tab.db_choice.choice == "project"
    own = smile_weight()
    assert own > 0.9 > rig + 0.2, (own, rig)   # the performer's smile is a full smile in their own database
    assert tab._make_pipeline().solver.db.counts == db.counts
    tab.db_choice.rig_radio.click()
    assert abs(smile_weight() - rig) < 1e-9


def test_missing_action_is_reported_and_nothing_is_lost(qtbot, performer, tmp_path):
    from labeler.train_tab import TrainTab

    proj = _project(performer, tmp_path / "p")
    train = TrainTab()
    qtbot.addWidget(train)
    train.set_project(proj)
    assert train.expressions.train() is not None
    path = train.expressions.database_path
    before = open(path, "rb").read()
    shown = train.expressions.database
    # untag the left-eyebrow images, then train again
    for i in range(len(proj)):
        rec = proj.record(i)
        if rec.action == "left_eyebrow_raised":
            rec = rec.copy()
            rec.action = None
            proj.save_record(rec)
    snapshot = {i: (proj.record(i).status, proj.record(i).points.copy()) for i in range(len(proj))}
    errors = []
    train.error.connect(lambda t, m: errors.append((t, m)))
    assert train.expressions.train() is None
    assert errors and "Left eyebrow raised (0)" in errors[0][1]
    assert "Left eyebrow raised (0)" in train.info.text() and "Left eyebrow raised (0)" in train.expressions.info.text()
    assert train.expressions.database is shown and open(path, "rb").read() == before
    re = Project.open(proj.folder)
    for i, (st, pts) in snapshot.items():
        assert re.record(i).status == st
        np.testing.assert_allclose(re.record(i).points, pts, atol=1e-4)
    assert train.expressions.train_button.isEnabled()   # the tab keeps working


class _FaceFinder:
    """Stands in for the Haar detector on the synthetic face (which it was never trained on):
    the face is where the first frame's landmarks put it."""

    def __init__(self, shape):
        self.det = shape_to_detection(shape)

    def detect(self, image, start_bin=None, stop_at_first=False, bins=None):
        return [self.det]

    def detect_in_roi(self, image, center, size, roll_deg, angles=None, gray=None):
        return self.det

    def nearest_bin(self, roll):
        return 0.0


def test_guided_capture_in_the_dock_builds_and_saves_a_database(qtbot, performer, tmp_path):
    from animator.live.pipeline import LivePipeline
    from animator.live.sources import VideoSource
    from animator.ui.live_dock import LiveDock

    dock = LiveDock()
    qtbot.addWidget(dock)
    dock.resize(520, 760)
    panel = dock.panel
    panel.show_error_dialogs = False
    panel.use_worker_process = False
    panel.set_model(performer["model"])
    panel.pipeline = LivePipeline(performer["model"], head=False, solver=_rig_free_solver(performer),
                                  detector=_FaceFinder(performer["shapes"][0]), tracking=True)
    panel.set_source("video", performer["video"])
    ctl = panel.expressions
    fps = 10.0
    ctl.hold_s, ctl.countdown_s, ctl.min_frames = 0.6, 0.0, 3
    # the capture's time is the video's (frame number / fps): deterministic on a busy machine
    ctl.clock = lambda: 0.0 if panel.last_result is None else (panel.last_result.index + 0.5) / fps
    prompts = []
    panel.result_shown.connect(lambda r: prompts.append(ctl.prompt_label.text()))
    assert ctl.start_capture()          # starts the preview too
    dock.show()
    qtbot.waitUntil(lambda: len(prompts) >= 15, timeout=20000)
    shot = _grab(dock, "capture_prompt.png")
    qtbot.waitUntil(lambda: ctl.captured is not None or not panel.running, timeout=30000)
    qtbot.waitUntil(lambda: not panel.running, timeout=30000)
    assert any("Smile: hold it!" in p for p in prompts), prompts[:20]
    db = ctl.captured
    assert db is not None, panel.errors
    assert min(db.counts) >= 3 and ctl.review.isVisibleTo(dock)
    # review shows the seven means; saving selects it and makes the next run use it
    assert ctl.review_view.database is db
    out = str(tmp_path / "me.expressions.json")
    assert ctl.save_capture(out)
    assert ctl.choice.choice == "project" and ctl.choice.database_path == out and ctl.neutral is not None
    opts = ctl.pipeline_options()
    assert opts["db_path"] == out and np.asarray(opts["neutral"]).shape == (68, 2)
    solver = ctl.solver(performer["model"], None)
    k = performer["tags"].index("mouth_opened")
    assert solver.solve_raw(performer["shapes"][k])[EXPRESSIVE_ACTIONS.index("mouth_opened")] > 0.8
    assert os.path.isfile(shot)
    if panel.running:
        panel.stop()


def _rig_free_solver(performer):
    """A solver on the synthetic performer's own database (the default head's 68 points are unrelated)."""
    from animator.solve.project_db import database_from_tagged, performer_solver
    db = database_from_tagged([(s, a) for s, a in zip(performer["shapes"], performer["tags"]) if a])
    return performer_solver(db, model=performer["model"])


def test_set_neutral_without_a_face_is_reported(qtbot, performer):
    from animator.ui.live_dock import LiveDock

    dock = LiveDock()
    qtbot.addWidget(dock)
    panel = dock.panel
    panel.show_error_dialogs = False
    assert not panel.expressions.set_neutral()
    assert panel.errors[-1][0] == "No face to take"
    panel.expressions.choice.set_choice("project")
    panel.expressions.choice.set_database_path(None)
    panel.set_model(performer["model"])
    panel.set_source("video", performer["video"])
    assert not panel.start()            # no project database: reported, nothing started
    assert "expression database" in panel.errors[-1][1]


def test_video_project_reopens_in_order_and_tracks_in_the_label_tab(make_window, performer, tmp_path):
    proj = import_video(performer["video"], tmp_path / "v", every=2)
    order = video_order(proj)
    proj.set_points(order[0], performer["shapes"][0], status="verified")
    proj.close()
    win = make_window(str(tmp_path / "v"))
    assert win.import_video_action.text().startswith("Import video")
    tab = win.label_tab
    re = tab.project
    info = video_info(re)
    assert [os.path.basename(re.images[i]) for i in video_order(re)] == \
        [f"frame_{k:06d}.png" for k in range(0, len(performer["images"]), 2)] == \
        [os.path.basename(p) for p in info["images"]]
    # the first unverified frame was placed from the verified frame before it (no model yet: carried over)
    assert tab.current == order[1]
    doc, _ = tab.current_doc()
    np.testing.assert_allclose(doc.points, performer["shapes"][0], atol=1e-3)  # stored to 4 decimals
    # interpolation between two verified frames (frames 0 and 6; frames 2 and 4 between)
    re.set_points(order[3], performer["shapes"][6], status="verified")
    tab.docs.pop(re.images[order[3]], None)
    tab.open_image(order[2])
    from labeler.ui_video import interpolate_current
    filled = interpolate_current(win)
    assert filled == [order[1], order[2]]
    S = performer["shapes"]
    np.testing.assert_allclose(re.record(order[2]).points, S[0] / 3 + 2 * S[6] / 3, atol=1e-3)
    doc, _ = tab.current_doc()
    np.testing.assert_allclose(doc.points, S[0] / 3 + 2 * S[6] / 3, atol=1e-3)   # the tab shows it
    assert re.record(order[2]).status == "auto"
    win.close()
