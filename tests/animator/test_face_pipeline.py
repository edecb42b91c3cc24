"""The per-frame component (:class:`animator.face_pipeline.FacePipeline`) and the entry points
that must give the same numbers because they call it: ``aam-workbench animate`` and the Animate
tab's folder run.

Test data: the live pipeline's renders of the default head with a small AAM trained on renders
(:func:`tests.animator.test_live_pipeline.make_live_data`), made once per session.
"""

import csv
import os

import numpy as np
import pytest

from aam.detection import Detection
from aam.errors import ModelError
from animator.face_pipeline import (ANIMATE_SETTINGS, FACE_STAGES, FacePipeline, FaceResult, animate_settings, box_iou,
                                    choose_face)
from tests.animator.test_live_pipeline import H, N_IMAGES, W, live_data_folder

#: the ``animate`` command's settings on an image or folder
STILLS_SETTINGS = animate_settings(continuous=False)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    import json

    from aam.model_io import load_aam
    from aam.imageio import load_image
    from animator.rig.head import default_head

    folder = live_data_folder(tmp_path_factory)
    truth = np.load(os.path.join(folder, "truth.npz"), allow_pickle=False)
    with open(os.path.join(folder, "placement.json"), encoding="utf-8") as fh:
        cal = json.load(fh)
    images = os.path.join(folder, "images")
    return {"folder": folder, "model_path": os.path.join(folder, "model.aam"), "placement": cal,
            "placement_path": os.path.join(folder, "placement.json"),
            "model": load_aam(os.path.join(folder, "model.aam")), "head": default_head(), "images": images,
            "stills": [load_image(os.path.join(images, f"face_{k}.png")) for k in range(N_IMAGES)],
            **{k: truth[k] for k in truth.files}}


def _solver(head):
    from animator.solve.expression_db import ExpressionDatabase
    from animator.solve.solver import WeightSolver
    return WeightSolver(ExpressionDatabase.from_head(head))


def _face(data, **kw):
    kw.setdefault("placement_calibration", data["placement"])
    return FacePipeline(data["model"], **kw)


def _nme(pred, truth):
    return float(np.mean(np.linalg.norm(pred - truth, axis=1)) / np.linalg.norm(truth[45] - truth[36]))


# ------------------------------------------------------------------------------- face choice


def test_choose_face_by_score_size_and_overlap():
    small_sure = Detection(center=(50.0, 50.0), size=40.0, roll_deg=0.0, score=60.0)
    big_weak = Detection(center=(200.0, 80.0), size=120.0, roll_deg=0.0, score=12.0)
    faces = [small_sure, big_weak]
    assert choose_face(faces, "best") is small_sure
    assert choose_face(faces, "largest") is big_weak
    # the annotated face is the small one: overlap picks it whatever the scores say
    assert choose_face(faces, "overlap", face_box=(35, 35, 30, 30)) is small_sure
    assert choose_face(faces, "overlap", face_box=(150, 30, 100, 100)) is big_weak
    assert choose_face(faces, "overlap", face_box=(400, 400, 20, 20)) is None   # none overlaps: a miss
    assert choose_face([], "best") is None
    assert box_iou((0, 0, 10, 10), (0, 0, 10, 10)) == 1.0
    with pytest.raises(ModelError, match="face box"):
        choose_face(faces, "overlap")
    with pytest.raises(ModelError, match="face choice"):
        choose_face(faces, "nearest")


def test_settings_are_checked(data):
    with pytest.raises(ModelError, match="face choice"):
        _face(data, face_choice="nearest")
    with pytest.raises(ModelError, match="fitter"):
        _face(data, fitter="slow")
    with pytest.raises(ModelError, match="start scales"):
        _face(data, start_scales=(1.0, -1.0))
    from animator.solve.solver import PoseAwareSolver
    with pytest.raises(ModelError, match="neutral"):
        _face(data, solver=PoseAwareSolver(data["head"]), calibrate_first=True)


# ------------------------------------------------------------------------------- one frame


def test_still_image_result_has_every_stage(data):
    face = _face(data, solver=_solver(data["head"]), fitter="accurate", max_iters=20, tracking=False)
    res = face.process(data["stills"][0])
    assert isinstance(res, FaceResult) and res.accepted and res.reason == ""
    assert res.detection is not None and res.n_faces >= 1 and not res.tracked
    assert res.initial_shape.shape == (68, 2) and res.shape is res.fitted_shape
    assert _nme(res.shape, data["image_shapes"][0]) < 0.08
    assert _nme(res.shape, data["image_shapes"][0]) < _nme(res.initial_shape, data["image_shapes"][0])
    assert np.isfinite(res.cost) and res.cost > 0
    w = res.weights.weights
    assert w.shape == (7,) and abs(w.sum() - 1) < 1e-9 and np.all(w >= 0)
    assert set(res.timings) == set(FACE_STAGES) and all(v >= 0 for v in res.timings.values())
    assert res.timings["fit"] > 0 and res.timings["detect_track"] > 0
    # the same frame again gives the same numbers: a still image carries nothing over
    again = face.process(data["stills"][0])
    np.testing.assert_array_equal(again.shape, res.shape)
    np.testing.assert_array_equal(again.weights.actions, res.weights.actions)


def test_without_a_solver_there_are_no_weights(data):
    res = _face(data).process(data["stills"][1])
    assert res.accepted and res.weights is None and res.pose is None and res.timings["solve"] < 5


def test_pose_aware_solver_gives_the_head_pose(data):
    from animator.solve.projection import Camera
    from animator.solve.solver import PoseAwareSolver
    solver = PoseAwareSolver(data["head"], camera=Camera(width=W, height=H, focal=float(W)))
    res = _face(data, solver=solver).process(data["stills"][0])
    assert res.accepted and res.pose is not None
    R = res.pose["rotation"]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    assert res.pose["translation"][2] < 0          # the head is in front of the camera (-z)


def test_rejection_reasons(data):
    face = _face(data, solver=_solver(data["head"]))
    blank = np.full((H, W, 3), 90, np.uint8)
    res = face.process(blank)
    assert not res.accepted and res.reason == "no face detected" and res.shape is None and res.weights is None
    assert res.detection is None and res.fitted_shape is None and not np.isfinite(res.cost)
    # a face box where no face is: a miss, named as such
    res = face.process(data["stills"][0], face_box=(0, 0, 10, 10))
    assert not res.accepted and "overlaps" in res.reason
    # a start shape far off the face: the fit runs, the judge says why it is not a face fit
    shape = data["image_shapes"][0]
    tiny = (shape - shape.mean(0)) * 0.02 + shape.mean(0)
    res = face.process(data["stills"][0], start_shape=tiny)
    assert not res.accepted and "too small" in res.reason and res.fitted_shape is not None
    # a flat image under a good shape: no texture
    res = face.process(blank, start_shape=shape)
    assert not res.accepted and "texture" in res.reason
    # the judge's cost check works on sequences only
    good = data["video_shapes"][0]
    for _ in range(6):
        face.cost_history.append(0.01)
    assert "cost" in face.judge(good, 1.0, (H, W))
    assert face.judge(good, 1.0, (H, W), continuous=False) == ""


def test_tracking_carries_over_in_a_sequence_and_reset_starts_again(data):
    frames = list(data["video_frames"][:6])
    face = _face(data, solver=_solver(data["head"]))
    seq = [face.process(f, continuous=True) for f in frames]
    assert seq[0].detection is not None and not seq[0].tracked
    assert all(r.accepted for r in seq)
    assert all(r.tracked and r.detection is None for r in seq[1:])
    np.testing.assert_array_equal(seq[1].initial_shape, seq[0].shape)   # started from the last shape
    # ... and from the third frame on, moved on by the last two shapes' similarity (constant velocity)
    from aam.procrustes import apply_affine, similarity_matrix
    np.testing.assert_allclose(seq[2].initial_shape,
                               apply_affine(similarity_matrix(seq[0].shape, seq[1].shape), seq[1].shape))
    # the small test AAM follows the renders' open mouths only roughly (mouth NME about 0.17):
    # 0.078 with the template-placed outer lips, 0.085 since they lie on the visible vermilion border
    assert _nme(seq[-1].shape, data["video_shapes"][5]) < 0.095
    # reset(): the next frame is a detection again, and the whole run repeats exactly
    face.reset()
    again = [face.process(f, continuous=True) for f in frames]
    assert again[0].detection is not None and not again[0].tracked
    for a, b in zip(seq, again):
        np.testing.assert_array_equal(a.shape, b.shape)
    # the same frames as stills: every one a detection, no track kept
    stills = [face.process(f) for f in frames]
    assert all(r.detection is not None and not r.tracked for r in stills)
    # tracking off: a video is detected frame by frame too
    off = _face(data, tracking=False)
    assert all(not off.process(f, continuous=True).tracked for f in frames[:3])


def test_a_given_detection_or_start_shape_skips_the_search(data):
    face = _face(data)
    first = face.process(data["stills"][2])
    res = face.process(data["stills"][2], detection=first.detection)
    assert res.n_faces == 0 and res.detection is first.detection
    np.testing.assert_array_equal(res.shape, first.shape)
    res = face.process(data["stills"][2], detection=None)
    assert not res.accepted and res.reason == "no face detected"
    res = face.process(data["stills"][2], start_shape=first.initial_shape)
    assert res.detection is None and res.accepted
    np.testing.assert_array_equal(res.initial_shape, first.initial_shape)


# ------------------------------------------------------------------------------- entry points


def test_animate_command_and_animate_tab_give_the_same_weights(data, tmp_path, qtbot):
    """``aam-workbench animate FOLDER`` and the Animate tab's folder run: one component, one answer."""
    pytest.importorskip("PySide6")
    from labeler.cli import main
    from animator.ui.animate_tab import AnimatorTab

    out = tmp_path / "w.csv"
    assert main(["animate", data["model_path"], data["images"], "--out", str(out)]) == 0
    rows = list(csv.DictReader(open(out, newline="")))
    assert [r["source"] for r in rows] == [f"face_{k}.png" for k in range(N_IMAGES)]   # broken file skipped

    from animator.render.skin_luts import bake_beckmann_lut, bake_diffuse_lut
    luts = bake_diffuse_lut(n_ndotl=64, n_curvature=32, n_samples=129), bake_beckmann_lut(64, 32)
    tab = AnimatorTab(head=data["head"], luts=luts)
    qtbot.addWidget(tab)
    tab.show_error_dialogs = False
    tab.set_model(data["model"])
    with qtbot.waitSignal(tab.results_ready, timeout=120000):
        assert tab.run_on(data["images"])
    results = tab.results
    assert [r.name for r in results] == [r["source"] for r in rows]
    found = 0
    for r, row in zip(results, rows):
        assert (row["face"] == "1") == r.face_found, (r.name, r.reason, row["no_face_reason"])
        if r.face_found:
            found += 1
            from animator.rig.actions import ACTIONS, EXPRESSIVE_ACTIONS
            np.testing.assert_allclose([float(row[a]) for a in ACTIONS], r.weights.weights, rtol=0, atol=1e-9)
            np.testing.assert_allclose([float(row[f"b_{a}"]) for a in EXPRESSIVE_ACTIONS], r.weights.actions,
                                       rtol=0, atol=1e-9)
        else:
            assert row["no_face_reason"] == r.reason
    assert found >= 2
    # and the component itself, configured as the command configures it
    from aam.detection import RotationInvariantDetector
    from animator.live.sources import FolderSource
    face = FacePipeline(data["model"], solver=_solver(data["head"]), detector=RotationInvariantDetector(max_roll_deg=90),
                        **STILLS_SETTINGS)
    src = FolderSource(data["images"])
    direct = [face.process(fr, continuous=src.continuous, dt=1 / 30) for fr in src]
    for a, b in zip(direct, results):
        assert a.accepted == b.accepted
        if a.accepted:
            assert np.abs(a.shape - b.shape).max() < 1e-9
            assert np.abs(a.weights.weights - b.weights.weights).max() < 1e-9


def test_animate_command_tracks_a_video(data, tmp_path):
    """A video is one sequence: the command keeps the track (one detection to start) and its
    weights are the component's on the same frames."""
    from labeler.cli import main
    from tests.animator.test_live_pipeline import N_VIDEO

    out = tmp_path / "v.csv"
    video = os.path.join(data["folder"], "clip.avi")
    assert main(["animate", data["model_path"], video, "--out", str(out)]) == 0
    rows = list(csv.DictReader(open(out, newline="")))
    assert len(rows) == N_VIDEO and sum(r["face"] == "1" for r in rows) >= N_VIDEO - 2
    from aam.detection import RotationInvariantDetector
    from animator.live.sources import VideoSource
    face = FacePipeline(data["model"], solver=_solver(data["head"]), detector=RotationInvariantDetector(max_roll_deg=90),
                        **ANIMATE_SETTINGS)
    got = [face.process(fr, continuous=True) for fr in VideoSource(video)]
    assert sum(r.detection is not None for r in got) <= 3 and sum(r.tracked for r in got) >= N_VIDEO - 3
    for r, row in zip(got, rows):
        assert (row["face"] == "1") == r.accepted
        if r.accepted:
            assert abs(float(row["b_mouth_opened"]) - r.weights.actions[0]) < 1e-9


def test_animate_face_box_picks_the_person(data, tmp_path, capsys):
    """``animate --face-box X,Y,W,H`` fits the detected face overlapping the box: on a photo of two
    people each box gives that person's weights; a malformed box is refused."""
    from aam.imageio import save_image
    from labeler.cli import main

    a, b = data["stills"][0], data["stills"][1]
    both = np.concatenate([a, b], axis=1)
    folder = tmp_path / "photo"
    folder.mkdir()
    save_image(str(folder / "two.png"), both)
    from aam.detection import RotationInvariantDetector
    face = FacePipeline(data["model"], solver=_solver(data["head"]), detector=RotationInvariantDetector(max_roll_deg=90),
                        **STILLS_SETTINGS)   # the command's own chain on stills
    found = face.process(both)
    assert len(found.faces) == 2
    rows = {}
    for f in found.faces:
        out = tmp_path / f"w{len(rows)}.csv"
        box = ",".join(f"{v:.1f}" for v in f.box)
        assert main(["animate", data["model_path"], str(folder), "--out", str(out), "--face-box", box]) == 0
        row = next(csv.DictReader(open(out, newline="")))
        assert row["face"] == "1"
        rows[f.center[0] < a.shape[1]] = [float(row[f"b_{k}"]) for k in ("mouth_opened", "smile")]
        # the same face as the component fits from that box
        want = face.process(both, face_box=f.box)
        assert abs(rows[f.center[0] < a.shape[1]][0] - want.weights.actions[0]) < 1e-9
    assert set(rows) == {True, False} and rows[True] != rows[False]
    with pytest.raises(SystemExit):
        main(["animate", data["model_path"], str(folder), "--out", str(tmp_path / "x.csv"), "--face-box", "1,2,0,4"])
    assert "positive width and height" in capsys.readouterr().err


def test_animate_takes_every_fitter_name_and_defaults_to_the_best_on_stills_and_the_quickest_on_video(data):
    """``animate --fitter`` accepts what ``fit`` accepts. Its default is the model's best fitter on
    an image or folder (a still keeps no frame rate; on the Animate screenshot's model of 64
    synthetic faces the cascade alone fits held-out renders at median NME 0.0093, cascade + Wiberg
    at 0.0054) and its quickest on a video or camera: the learned cascade when the model has one,
    the fast AAM fitter otherwise. A named fitter is taken on every source."""
    import argparse

    from aam.templates import IBUG68
    from aam.training import train_aam
    from animator.cli_animate import add_parser, face_pipeline_from_args
    from tests.aam import synthetic

    ap = argparse.ArgumentParser()
    add_parser(ap.add_subparsers())
    base = ["animate", "m.aam", "src", "--out", "w.csv"]
    args = ap.parse_args(base)
    for name in ("best", "cascade:3", "cascade+accurate", "fast"):
        assert ap.parse_args(base + ["--fitter", name]).fitter == name
    with pytest.raises(SystemExit):
        ap.parse_args(base + ["--fitter", "sift"])
    model = data["model"]  # no cascade
    assert face_pipeline_from_args(args, model, None, continuous=True).fitter == "fast"
    assert face_pipeline_from_args(args, model, None, continuous=False).fitter == "accurate"
    images, shapes = synthetic.dataset(6, seed=3)
    with_cascade = train_aam(images, shapes, IBUG68, diagonal=80, n_shape=(3, 4), n_appearance=(5, 8),
                             cascade_stages=1, cascade_perturbations=2)
    assert face_pipeline_from_args(args, with_cascade, None, continuous=True).fitter == "cascade"
    assert face_pipeline_from_args(args, with_cascade, None, continuous=False).fitter == "cascade+accurate"
    named = ap.parse_args(base + ["--fitter", "cascade"])
    assert face_pipeline_from_args(named, with_cascade, None, continuous=False).fitter == "cascade"
    assert FacePipeline(with_cascade, fitter=ANIMATE_SETTINGS["fitter"]).fitter == "cascade"


def test_animate_takes_a_stills_largest_face_and_a_videos_best_scored_one(data):
    """Of several faces, ``animate`` and the Animate tab take a still's largest, as ``fit`` does, so
    both commands take the same person of a photo (on 1,333 annotated photos the largest face was
    another person 70 times, the best-scored 92), and a video's or camera's best-scored face.
    ``--face`` chooses for every source."""
    import argparse

    from animator.cli_animate import add_parser, face_pipeline_from_args
    from animator.face_pipeline import FIT_SETTINGS

    ap = argparse.ArgumentParser()
    add_parser(ap.add_subparsers())
    base = ["animate", "m.aam", "src", "--out", "w.csv"]
    args = ap.parse_args(base)
    assert face_pipeline_from_args(args, data["model"], None, continuous=False).face_choice == "largest"
    assert face_pipeline_from_args(args, data["model"], None, continuous=True).face_choice == "best"
    assert STILLS_SETTINGS["face_choice"] == FIT_SETTINGS["face_choice"]
    for choice in ("best", "largest"):
        named = ap.parse_args(base + ["--face", choice])
        for continuous in (False, True):
            assert face_pipeline_from_args(named, data["model"], None, continuous=continuous).face_choice == choice


def test_a_turning_face_is_tracked_with_its_velocity_and_the_cascade_starts_from_its_reference(data):
    """A face rolling 4 degrees a frame: the tracked start is turned on by the last turn, so the
    fits keep up; a cascade fitter starts from the model's reference shape placed there."""
    import cv2

    from aam.procrustes import apply_affine, similarity_matrix, similarity_params
    from aam.templates import IBUG68
    from aam.training import train_aam

    still = data["stills"][0]
    face = _face(data)
    first = face.process(still)
    assert first.accepted
    c = first.shape.mean(axis=0)
    frames, truths = [], []
    for k in range(6):
        M = cv2.getRotationMatrix2D((float(c[0]), float(c[1])), 4.0 * k, 1.0)
        frames.append(cv2.warpAffine(still, M, still.shape[1::-1], borderMode=cv2.BORDER_REPLICATE))
        truths.append(first.shape @ M[:, :2].T + M[:, 2])   # the still's fit, turned with the frame
    seq = [face.process(f, continuous=True) for f in frames]
    assert all(r.accepted for r in seq) and all(r.tracked for r in seq[1:])
    for k in range(2, 6):   # each start is already turned by about the last frame's 4 degrees
        turn = np.degrees(similarity_params(similarity_matrix(seq[k - 1].shape, seq[k].initial_shape))[1])
        assert abs(abs(turn) - 4.0) < 1.5, (k, turn)
    assert max(_nme(r.shape, t) for r, t in zip(seq, truths)) < 0.05
    # a cascade model: the tracked start is its reference shape, placed by a similarity
    imgs = [data["stills"][k] for k in range(len(data["stills"]))]
    shapes = [face.process(im).shape for im in imgs]
    keep = [i for i, sh in enumerate(shapes) if sh is not None]
    casc = train_aam([imgs[i] for i in keep], [shapes[i] for i in keep], IBUG68, diagonal=80, n_shape=(3, 4),
                     n_appearance=(5, 8), cascade_stages=1, cascade_perturbations=2)
    cface = FacePipeline(casc, fitter="quickest", placement_calibration=data["placement"])
    # the AAM fitters' iteration cap does not reach the refinement after a cascade (one iteration,
    # the model's own): ten Wiberg iterations drifted from the cascade's result
    assert FacePipeline(casc, fitter="cascade+accurate", max_iters=10).max_iters is None
    assert FacePipeline(casc, fitter="best", max_iters=10).max_iters is None
    assert FacePipeline(casc, fitter="fast", max_iters=10).max_iters == 10
    got = [cface.process(f, continuous=True) for f in frames[:3]]
    assert got[1].tracked and got[2].tracked
    ref = casc.reference_shape
    placed = apply_affine(similarity_matrix(ref, got[2].initial_shape), ref)
    np.testing.assert_allclose(got[2].initial_shape, placed, atol=1e-6)


def test_a_track_whose_cost_rises_is_checked_by_the_detector_at_once(data):
    """A face that turns 25 degrees between two frames: the tracked fit lags it, yet the judge
    accepts it (cost about 2.7x the running median, under ``max_cost_ratio``). (At 30 degrees,
    midway between the region search's bins, the detector no longer confirms this still since
    its lashes are drawn denser; over the 80 renders of ``benchmarks.realism`` it confirms 59
    such turns against 57 before.) The cost-triggered
    check finds the face again in the same frame; without it the lagging fit is what the user
    gets until the periodic check, ``verify_every`` frames later."""
    import cv2

    still = data["stills"][0]
    got = {}
    for ratio in (0.0, 1.3):
        face = _face(data, recheck_cost_ratio=ratio)
        first = face.process(still, continuous=True)
        for _ in range(6):   # a steady face: tracked, never checked
            r = face.process(still, continuous=True)
            assert r.accepted and r.tracked and r.detection is None
        c = first.shape.mean(axis=0)
        M = cv2.getRotationMatrix2D((float(c[0]), float(c[1])), 25.0, 1.0)
        turned = cv2.warpAffine(still, M, still.shape[1::-1], borderMode=cv2.BORDER_REPLICATE)
        res = face.process(turned, continuous=True)
        got[ratio] = (res, _nme(res.shape, first.shape @ M[:, :2].T + M[:, 2]),
                      res.cost / float(np.median(list(face.cost_history)[:-1])))
    lagging, err, rise = got[0.0]
    assert lagging.accepted and lagging.tracked and err > 0.02 and 1.3 < rise < 5.0
    found, err, _ = got[1.3]
    assert found.accepted and not found.tracked and found.detection is not None
    assert err < 0.01
