"""The performer's expression database, video projects with tracking, and the guided capture (no Qt)."""

import json
import os

import numpy as np
import pytest

from aam.errors import ModelError, ProjectError
from animator.face_pipeline import FacePipeline
from animator.live.capture import ExpressionCapture
from animator.live.sources import VideoSource
from animator.rig.actions import ACTIONS, EXPRESSIVE_ACTIONS
from animator.solve.expression_db import ExpressionDatabase
from animator.solve.project_db import (MissingActionsError, choose_database, database_from_tagged,
                                       database_path_for_model, performer_solver, with_neutral)
from animator.solve.solver import WeightSolver
from labeler.expressions import project_database_path, save_project_database, tag_counts, train_project_database
from labeler.placement_service import PlacementService
from labeler.project import Project
from labeler.video_import import (VIDEO_KEY, VideoImportError, import_video, interpolate_frames, previous_shape,
                                  track_placement, verified_neighbours, video_info, video_order)
from tests.labeler.performer_data import performer_sequence, train_model, write_video


@pytest.fixture(scope="module")
def performer(tmp_path_factory):
    """Weights, tags, shapes, images, a video file and a model of the synthetic performer."""
    W, tags, shapes, images = performer_sequence()
    path = write_video(tmp_path_factory.mktemp("video") / "performer.avi", images)
    return {"W": W, "tags": tags, "shapes": shapes, "images": images, "video": str(path),
            "model": train_model(images, shapes)}


@pytest.fixture
def tagged_project(performer, tmp_path):
    proj = import_video(performer["video"], tmp_path / "proj")
    for k, i in enumerate(video_order(proj)):
        if performer["tags"][k] is not None:
            proj.set_points(i, performer["shapes"][k], status="verified", action=performer["tags"][k])
    return proj


# ------------------------------------------------------------------ database


def test_missing_actions_are_named_and_counted():
    shape = np.random.default_rng(0).normal(size=(68, 2))
    with pytest.raises(MissingActionsError) as e:
        database_from_tagged([(shape, "normal"), (shape + 0.1, "smile")])
    assert e.value.missing == ("mouth_opened", "right_eye_closed", "left_eye_closed", "right_eyebrow_raised",
                               "left_eyebrow_raised")
    assert "Mouth opened (0)" in str(e.value) and "Smile" not in str(e.value)
    assert e.value.counts["smile"] == 1
    assert isinstance(e.value, ModelError)


def test_project_database_solves_the_performers_actions(performer, tagged_project, tmp_path):
    db = train_project_database(tagged_project)
    assert db.counts == (6,) * 7 and db.template == "ibug68"
    path = save_project_database(tagged_project, db)
    assert path == os.path.join(tagged_project.folder, "model.expressions.json") == project_database_path(tagged_project)
    assert path == database_path_for_model(os.path.join(tagged_project.folder, "model.aam"))
    back = ExpressionDatabase.load(path)
    np.testing.assert_array_equal(back.mean_shapes, db.mean_shapes)
    solver = performer_solver(back, model=performer["model"])
    # each held action of the performer reads as that action at (about) full weight, the rest ~0
    for a in EXPRESSIVE_ACTIONS:
        k = performer["tags"].index(a)
        b = solver.solve_raw(performer["shapes"][k])
        assert b[EXPRESSIVE_ACTIONS.index(a)] > 0.9, (a, b)
        assert np.delete(b, EXPRESSIVE_ACTIONS.index(a)).max() < 0.1, (a, b)
    # the mixes (never tagged) come back too
    mixed = [k for k, t in enumerate(performer["tags"]) if t is None]
    err = np.abs(solver.solve_raw(performer["shapes"][mixed]) - performer["W"][mixed]).mean()
    assert err < 0.02


def test_missing_tag_leaves_the_project_and_the_old_database(performer, tagged_project):
    db = train_project_database(tagged_project)
    path = save_project_database(tagged_project, db)
    before = open(path, "rb").read()
    # untag every smile: training must fail naming it and change nothing
    smiles = [i for i in range(len(tagged_project)) if tagged_project.record(i).action == "smile"]
    for i in smiles:
        rec = tagged_project.record(i).copy()
        rec.action = None
        tagged_project.save_record(rec)
    snapshot = Project.open(tagged_project.folder)
    records = {i: snapshot.record(i).copy() for i in range(len(snapshot))}
    with pytest.raises(MissingActionsError) as e:
        train_project_database(tagged_project)
    assert e.value.missing == ("smile",) and tagged_project.folder in str(e.value)
    assert open(path, "rb").read() == before
    reopened = Project.open(tagged_project.folder)
    for i, rec in records.items():
        assert reopened.record(i).same_content(rec)
    assert tag_counts(reopened)["smile"] == 0


def test_with_neutral_equals_the_solver_calibration(performer):
    db = database_from_tagged([(s, a) for s, a in zip(performer["shapes"], performer["tags"]) if a])
    own = performer["shapes"][0] * 1.05 + np.random.default_rng(1).normal(0, 0.3, (68, 2))
    s1 = WeightSolver(db)
    s1.calibrate_neutral(own)
    s2 = WeightSolver(with_neutral(db, own))
    Y = performer["shapes"][10:30]
    np.testing.assert_allclose(s1.solve_raw(Y), s2.solve_raw(Y), atol=1e-9)


def test_choose_database_beside_the_model(performer, tagged_project, tmp_path):
    model_path = str(tmp_path / "face.aam")
    with pytest.raises(ModelError, match="face.expressions.json"):
        choose_database("project", model_path=model_path)
    db = train_project_database(tagged_project)
    db.save(database_path_for_model(model_path))
    got, path = choose_database("project", model_path=model_path, model=performer["model"])
    assert path.endswith("face.expressions.json") and got.counts == db.counts
    with pytest.raises(ModelError, match="unknown expression database choice"):
        choose_database("mine")
    bad = ExpressionDatabase(np.random.default_rng(0).normal(size=(7, 10, 2)) + np.arange(10)[None, :, None])
    bad.save(database_path_for_model(model_path))
    with pytest.raises(ModelError, match="10 points, the model 68"):
        choose_database("project", model_path=model_path, model=performer["model"])


# ------------------------------------------------------------------ video projects


def test_import_video_keeps_the_frame_order_and_reopens(performer, tmp_path):
    from labeler.cli import main

    folder = tmp_path / "vid"
    assert main(["project", "import-video", performer["video"], str(folder), "--every", "3"]) == 0
    proj = Project.open(folder)
    info = video_info(proj)
    n = len(performer["images"])
    assert info["frame_index"] == list(range(0, n, 3)) and info["step"] == 3
    order = video_order(proj)
    assert [proj.images[i] for i in order] == info["images"]
    assert [os.path.basename(proj.images[i]) for i in order] == [f"frame_{k:06d}.png" for k in range(0, n, 3)]
    # --max-frames spreads K frames over the video; both options at once is an error
    p2 = import_video(performer["video"], tmp_path / "vid2", max_frames=5)
    assert len(p2) == 5 and video_info(p2)["frame_index"] == list(range(0, 50, 10))
    with pytest.raises(VideoImportError, match="either"):
        import_video(performer["video"], tmp_path / "vid3", every=2, max_frames=3)
    with pytest.raises(VideoImportError, match="no such video"):
        import_video(tmp_path / "nope.mp4", tmp_path / "vid4")
    with pytest.raises(ProjectError, match="already exists"):
        import_video(performer["video"], folder)


def test_video_settings_are_validated(performer, tmp_path):
    proj = import_video(performer["video"], tmp_path / "v", max_frames=4)
    m = json.load(open(proj.manifest_path))
    m["settings"][VIDEO_KEY]["frame_index"] = [3, 2, 1, 0]
    json.dump(m, open(proj.manifest_path, "w"))
    with pytest.raises(ProjectError, match="project.json: bad video settings: 'frame_index' must increase"):
        video_info(Project.open(proj.folder))
    m["settings"][VIDEO_KEY] = {"version": 99, "images": [], "frame_index": []}
    json.dump(m, open(proj.manifest_path, "w"))
    with pytest.raises(ProjectError, match="newer workbench"):
        video_info(Project.open(proj.folder))
    del m["settings"][VIDEO_KEY]
    json.dump(m, open(proj.manifest_path, "w"))
    assert video_info(Project.open(proj.folder)) is None  # an ordinary project


def test_tracking_placement_follows_the_face(performer, tmp_path):
    proj = import_video(performer["video"], tmp_path / "t")
    order, S = video_order(proj), performer["shapes"]
    from aam.imageio import load_image

    svc = PlacementService(proj.template)
    # no previous shape: the detector's placement (nothing to track from)
    assert previous_shape(proj, order[0]) is None
    proj.set_points(order[0], S[0], status="verified")
    # no model yet: the previous shape is carried over
    res = track_placement(svc, proj, order[1], load_image(proj.image_path(order[1])))
    assert res.method == "tracked" and np.allclose(res.shape, S[0])
    svc.set_model(performer["model"], 10)
    proj.set_points(order[5], S[5], status="verified")     # the last neutral frame
    k = 6                                                   # the mouth opens here
    img = load_image(proj.image_path(order[k]))
    res = track_placement(svc, proj, order[k], img)
    eye = proj.template.normalising_distance(S[k])
    err = np.linalg.norm(res.shape - S[k], axis=1).mean() / eye
    assert res.method == "tracked" and err < 0.03, err
    copy_err = np.linalg.norm(S[5] - S[k], axis=1).mean() / eye
    assert err < 0.5 * copy_err
    # a previous shape far off (the fit is judged lost): the detector places the frame instead
    proj.set_points(order[5], S[5] * 0.2, status="verified")
    res = track_placement(svc, proj, order[k], img)
    assert res.method != "tracked" and "lost" in res.message


def test_interpolate_between_verified_frames(performer, tmp_path):
    proj = import_video(performer["video"], tmp_path / "i", every=2)
    order, S = video_order(proj), performer["shapes"]
    a, b = order[1], order[5]
    proj.set_points(a, S[2], status="verified")
    proj.set_points(b, S[10], status="verified", action="mouth_opened")
    proj.set_points(order[3], S[6], status="verified")  # a verified frame in between stays
    assert verified_neighbours(proj, order[2]) == (a, order[3])
    filled = interpolate_frames(proj, a, b)
    assert filled == [order[2], order[4]]
    np.testing.assert_allclose(proj.record(order[2]).points, 0.75 * S[2] + 0.25 * S[10], atol=1e-4)
    assert proj.record(order[2]).status == "auto"
    np.testing.assert_allclose(proj.record(order[3]).points, S[6], atol=1e-4)
    with pytest.raises(ProjectError, match="does not come after"):
        interpolate_frames(proj, b, a)
    with pytest.raises(ProjectError, match="two verified"):
        interpolate_frames(proj, a, order[6])


# ------------------------------------------------------------------ guided capture


def test_guided_capture_on_a_video_builds_the_database(performer):
    """Each action is prompted for 0.6 s; at 10 fps that is the video's six frames per action."""
    fps = 10.0
    cap = ExpressionCapture(hold_s=0.6, countdown_s=0.0, min_frames=3)
    model = performer["model"]
    face = FacePipeline(model, solver=None, tracking=True)
    src = VideoSource(performer["video"])
    src.open()
    cap.start(t=0.0)
    prompts = []
    try:
        k = 0
        while True:
            fr = src.read()
            if fr is None or k >= 6 * 7:
                break
            # a frame of the hold of 'smile' goes blank: its fit is rejected and not kept
            img = fr.image if k != 14 else np.full_like(fr.image, 128)
            res = face.process(img, continuous=True, start_shape=performer["shapes"][0] if k == 0 else None)
            prompts.append(cap.prompt(t=(k + 0.5) / fps).action)
            cap.add(res, t=(k + 0.5) / fps)
            k += 1
    finally:
        src.close()
    assert prompts[::6] == list(ACTIONS)
    assert cap.rejected["smile"] >= 1 and cap.counts()["smile"] == 5
    db = cap.database(template="ibug68")
    assert db.counts == (6, 6, 5, 6, 6, 6, 6)
    solver = performer_solver(db, model=model, neutral=cap.neutral_shapes())
    for a in EXPRESSIVE_ACTIONS:
        b = solver.solve_raw(performer["shapes"][performer["tags"].index(a)])
        assert b[EXPRESSIVE_ACTIONS.index(a)] > 0.85, (a, b)
    assert cap.prompt(t=100.0).phase == "done"


def test_capture_with_a_missing_action_says_which():
    cap = ExpressionCapture(actions=("normal", "smile"), hold_s=1.0, countdown_s=1.0, min_frames=2)
    cap.start(t=0.0)
    assert cap.prompt(t=0.5).phase == "countdown" and "Normal in 1" in cap.prompt(t=0.5).text

    class R:
        accepted, fitted_shape, reason = False, None, "no face detected"

    cap.add(R(), t=1.5)
    with pytest.raises(MissingActionsError) as e:
        cap.database()
    assert "Normal (0)" in str(e.value) and "no face detected" in str(e.value)
    with pytest.raises(ModelError):
        ExpressionCapture(actions=("grin",))


def test_the_live_worker_process_solves_with_the_project_database(performer, tagged_project, tmp_path):
    """The worker process takes the database by path (and the neutral) and reports a bad file by name."""
    from animator.live.worker import ProcessPipeline

    db = train_project_database(tagged_project)
    path = save_project_database(tagged_project, db)
    k = performer["tags"].index("smile")
    # (the Haar cascade finds no synthetic face: this checks the configuration path, not the weights,
    # which tests/labeler/test_performer_gui.py checks through the same solver in-process)
    video = write_video(tmp_path / "smile.avi", [performer["images"][k]] * 4)
    pipe = ProcessPipeline(performer["model"], head=False, db_path=path, neutral=performer["shapes"][0],
                           tracking=True, max_shape_distance=1.0)
    got = []
    pipe.run(str(video), on_result=got.append)
    assert len(got) == 4
    bad = tmp_path / "bad.expressions.json"
    bad.write_text('{"format": "aam-workbench-expression-db", "version": 7}')
    with pytest.raises(ModelError, match="bad.expressions.json"):
        ProcessPipeline(performer["model"], head=False, db_path=str(bad)).run(str(video))


def test_animate_command_takes_the_project_database(performer, tagged_project, tmp_path, capsys):
    from aam.model_io import save_aam
    from labeler.cli import main

    model_path = str(tmp_path / "face.aam")
    save_aam(performer["model"], model_path)
    out = str(tmp_path / "w.csv")
    # none beside the model yet: a clear error naming the file, exit status 2
    assert main(["animate", model_path, performer["video"], "--out", out, "--db", "project", "--max-frames", "2"]) == 2
    assert "face.expressions.json: no expression database here" in capsys.readouterr().err
    train_project_database(tagged_project).save(database_path_for_model(model_path))
    assert main(["animate", model_path, performer["video"], "--out", out, "--db", "project", "--max-frames", "2"]) == 0
    assert os.path.isfile(out)
