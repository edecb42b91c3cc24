"""Live pipeline: sources, detect/track -> fit -> solve -> mesh on renders with known landmarks.

The test data are renders of the default head (skin shader, headless EGL): an AAM trained on
random renders, an image folder (with one broken file) and a generated video of the animated
head. They are made once per session (:func:`make_live_data`, reused by the GUI tests and by
their xcb child process through ``AAM_LIVE_TEST_DATA``); without OpenGL or the default head the
tests that need them skip.
"""

import os
import threading
import time
import tracemalloc

import numpy as np
import pytest

from aam.errors import ImageLoadError, WorkbenchError
from animator.live.pipeline import LivePipeline
from animator.live.sources import CameraSource, FolderSource, GeneratorSource, SourceError, VideoSource, open_source

W, H = 320, 240
N_TRAIN, N_VIDEO, N_IMAGES = 20, 30, 3
DATA_ENV = "AAM_LIVE_TEST_DATA"


def make_live_data(folder):
    """Write ``model.aam``, ``images/`` (3 renders + a broken file), ``clip.avi`` and ``truth.npz``
    into ``folder`` (skipped when already there); returns ``folder``."""
    marker = os.path.join(folder, "done")
    if os.path.exists(marker):
        return folder
    from aam.imageio import save_image
    from aam.model_io import save_aam
    from aam.templates import IBUG68
    from aam.training import train_aam
    from benchmarks.live import HeadFrames, write_video

    os.makedirs(os.path.join(folder, "images"), exist_ok=True)
    frames = HeadFrames(width=W, height=H, face_px=95.0)
    try:
        imgs, shapes, _ = frames.random(N_TRAIN, seed=3)
        model = train_aam(imgs, shapes, IBUG68, diagonal=80, scales=(0.5, 1.0), n_shape=(5, 10),
                          n_appearance=(12, 25))
        save_aam(model, os.path.join(folder, "model.aam"))
        # where the Haar box sits on a rendered face differs from a photo: calibrate the placement
        # on the training renders, as a project does on its labelled images
        from benchmarks.live import placement_calibration
        from aam.detection import RotationInvariantDetector
        cal = placement_calibration(frames, RotationInvariantDetector(max_roll_deg=45), n=N_TRAIN, seed=3)
        from aam.atomic import atomic_write_json
        atomic_write_json(os.path.join(folder, "placement.json"), cal)
        test_imgs, test_shapes, _ = frames.random(N_IMAGES, seed=11)
        for k, img in enumerate(test_imgs):
            save_image(os.path.join(folder, "images", f"face_{k}.png"), img)
        with open(os.path.join(folder, "images", "zz_broken.png"), "wb") as fh:
            fh.write(b"\x89PNG\r\n\x1a\n not really a png")
        seq = list(frames.sequence(N_VIDEO))
        write_video(os.path.join(folder, "clip.avi"), (img for img, _, _ in seq))
        np.savez(os.path.join(folder, "truth.npz"), image_shapes=np.stack(test_shapes),
                 video_shapes=np.stack([s for _, s, _ in seq]), video_weights=np.stack([w for _, _, w in seq]),
                 video_frames=np.stack([img for img, _, _ in seq]))
    finally:
        frames.release()
    open(marker, "w").close()
    return folder


def live_data_folder(tmp_path_factory):
    """The session's test data folder (from ``AAM_LIVE_TEST_DATA`` when a parent made it), or skip."""
    given = os.environ.get(DATA_ENV)
    if given and os.path.exists(os.path.join(given, "done")):
        return given
    pytest.importorskip("moderngl")
    from aam.errors import MeshError
    from animator.render.renderer import RenderError
    folder = str(tmp_path_factory.mktemp("live_data"))
    try:
        return make_live_data(folder)
    except (RenderError, MeshError) as e:
        pytest.skip(f"cannot render the test head here: {e}")


@pytest.fixture(scope="session")
def live_data(tmp_path_factory):
    from aam.model_io import load_aam
    from animator.rig.head import default_head

    folder = live_data_folder(tmp_path_factory)
    truth = np.load(os.path.join(folder, "truth.npz"), allow_pickle=False)
    import json
    with open(os.path.join(folder, "placement.json"), encoding="utf-8") as fh:
        cal = json.load(fh)
    return {"placement": cal, "folder": folder, "model": load_aam(os.path.join(folder, "model.aam")), "head": default_head(),
            "images": os.path.join(folder, "images"), "video": os.path.join(folder, "clip.avi"),
            **{k: truth[k] for k in truth.files}}


def make_pipeline(data, **kw):
    """A pipeline with the test model, head and render placement calibration."""
    kw.setdefault("head", data["head"])
    return LivePipeline(data["model"], placement_calibration=data["placement"], **kw)


@pytest.fixture
def pipeline(live_data):
    return make_pipeline(live_data)


def _eye(shape):
    return float(np.linalg.norm(shape[45] - shape[36]))


def _nme(pred, truth):
    return float(np.mean(np.linalg.norm(pred - truth, axis=1))) / _eye(truth)


# ------------------------------------------------------------------------------- sources


def test_missing_camera_is_a_clear_error():
    with pytest.raises(SourceError, match="camera 63: cannot be opened"):
        CameraSource(63).open()
    with pytest.raises(SourceError):
        CameraSource(-1)
    assert isinstance(open_source("63"), CameraSource)  # opened only when the run starts
    assert issubclass(SourceError, ImageLoadError) and issubclass(SourceError, WorkbenchError)


def test_unreadable_videos_are_clear_errors(tmp_path):
    garbage = tmp_path / "clip.mp4"
    garbage.write_bytes(os.urandom(4096))
    empty = tmp_path / "empty.avi"
    empty.write_bytes(b"")
    with pytest.raises(SourceError, match="clip.mp4"):
        VideoSource(garbage).open()
    with pytest.raises(SourceError, match="empty"):
        VideoSource(empty).open()
    with pytest.raises(SourceError, match="no such file"):
        VideoSource(tmp_path / "missing.avi").open()
    with pytest.raises(SourceError, match="no such file"):
        open_source(str(tmp_path / "missing.avi"))
    (tmp_path / "nothing").mkdir()
    with pytest.raises(SourceError, match="no images"):
        open_source(str(tmp_path / "nothing"))


def test_pipeline_run_reports_source_errors_without_threads_left(live_data, tmp_path):
    bad = tmp_path / "bad.avi"
    bad.write_bytes(b"RIFF\x00\x00\x00\x00AVI garbage")
    pipe = make_pipeline(live_data, head=False, solver=_solver(live_data))
    before = threading.active_count()
    with pytest.raises(SourceError, match="bad.avi"):
        pipe.run(str(bad))
    with pytest.raises(SourceError, match="camera 63"):
        pipe.run(63)
    assert threading.active_count() == before and not pipe.running


def test_generator_and_folder_sources(live_data):
    frames = list(GeneratorSource([np.zeros((4, 5, 3), np.uint8)] * 3))
    assert [f.index for f in frames] == [0, 1, 2] and frames[0].image.shape == (4, 5, 3)
    with pytest.raises(SourceError, match="uint8"):
        list(GeneratorSource([np.zeros((4, 5), np.float64) + 0.5]))
    src = FolderSource(live_data["images"])
    names = [f.name for f in src]
    assert names == [f"face_{k}.png" for k in range(N_IMAGES)]           # the broken file is skipped ...
    assert len(src.skipped) == 1 and src.skipped[0][0].endswith("zz_broken.png")   # ... and listed
    assert not src.continuous and VideoSource(live_data["video"]).continuous


def _solver(data):
    from animator.solve.expression_db import ExpressionDatabase
    from animator.solve.solver import WeightSolver
    return WeightSolver(ExpressionDatabase.from_head(data["head"]))


# ------------------------------------------------------------------------------- pipeline


def test_image_folder_fits_every_face(pipeline, live_data):
    results = []
    stats = pipeline.run(live_data["images"], on_result=results.append)
    assert [r.name for r in results] == [f"face_{k}.png" for k in range(N_IMAGES)]
    assert stats.frames_with_face == N_IMAGES and stats.detections == N_IMAGES  # photos: detect each
    for r, truth in zip(results, live_data["image_shapes"]):
        assert r.face_found and not r.tracked and r.detection is not None
        assert _nme(r.shape, truth) < 0.08, r.name
        w = r.weights.weights
        assert w.shape == (7,) and abs(w.sum() - 1) < 1e-9 and np.all(w >= 0)
        assert np.all((r.weights.actions >= 0) & (r.weights.actions <= 1))
        head = live_data["head"]
        np.testing.assert_allclose(r.vertices, head.blend(r.weights.actions))
        np.testing.assert_allclose(np.linalg.norm(r.normals, axis=1), 1.0, atol=1e-6)
        assert r.curvature.shape == (head.n_vertices,) and np.all(r.curvature >= 0)
        assert set(r.timings) >= {"decode", "detect_track", "fit", "solve", "mesh"}


def test_several_start_scales_keep_the_lowest_cost_fit(live_data):
    """fit_from_detection tries each box scale and keeps the best; a box 30 % too small recovers."""
    import dataclasses

    from aam.imageio import load_image, to_gray
    from aam.placement import MULTI_START_SCALES, fit_from_detection
    from animator.live.sources import FolderSource
    model, cal = live_data["model"], live_data["placement"]
    pipe = make_pipeline(live_data)
    img = load_image(os.path.join(live_data["images"], "face_0.png"))
    truth = live_data["image_shapes"][0]
    det = pipe.detector.detect(img)[0]
    small = dataclasses.replace(det, size=det.size * 0.7)
    gray = to_gray(img)
    kw = dict(calibration=cal, fitter="fast", max_iters=10)
    single = {s: fit_from_detection(model, gray, small, box_scales=(s,), **kw) for s in (1.0,) + MULTI_START_SCALES}
    best = fit_from_detection(model, gray, small, box_scales=(1.0,) + MULTI_START_SCALES, **kw)
    assert best.final_cost == min(f.final_cost for f in single.values())
    assert _nme(best.shape, truth) <= _nme(single[1.0].shape, truth)
    assert _nme(best.shape, truth) < 0.08
    # the pipeline's option: every image of a folder is a detection, fitted from each scale
    multi = make_pipeline(live_data, start_scales=MULTI_START_SCALES)
    got = []
    multi.run(FolderSource(live_data["images"]), on_result=got.append)
    assert all(r.face_found and _nme(r.shape, t) < 0.08 for r, t in zip(got, live_data["image_shapes"]))
    with pytest.raises(WorkbenchError, match="start scales"):
        make_pipeline(live_data, start_scales=(0.0,))


def test_video_is_tracked_and_threads_match_sequential(live_data):
    model, head, video = live_data["model"], live_data["head"], live_data["video"]
    truth = live_data["video_shapes"]
    seq, thr = [], []
    s1 = make_pipeline(live_data).run(VideoSource(video), on_result=seq.append, threaded=False)
    s2 = make_pipeline(live_data).run(VideoSource(video), on_result=thr.append, threaded=True)
    assert s1.frames_out == s2.frames_out == N_VIDEO and s2.frames_dropped == 0
    assert [r.index for r in thr] == list(range(N_VIDEO))
    for a, b in zip(seq, thr):   # same frames, same order, same state: the same numbers
        assert (a.shape is None) == (b.shape is None)
        if a.shape is not None:
            np.testing.assert_allclose(a.shape, b.shape, atol=1e-9)
            np.testing.assert_allclose(a.weights.actions, b.weights.actions, atol=1e-9)
    tracked = [r for r in thr if r.tracked and r.face_found]
    assert len(tracked) >= N_VIDEO - 3           # detection only to start (and on a rare loss)
    assert s2.detections <= 3
    errs = [_nme(r.shape, truth[r.index]) for r in thr if r.face_found]
    assert len(errs) >= N_VIDEO - 2 and np.median(errs) < 0.06
    assert s2.fps > 0 and all(r.latency_ms > 0 for r in thr)


def test_lost_face_is_redetected(live_data):
    frames = list(live_data["video_frames"][:12])
    blank = np.full_like(frames[0], 90)
    stream = frames[:6] + [blank, blank] + frames[6:]
    res = []
    make_pipeline(live_data, head=False, solver=_solver(live_data)).run(GeneratorSource(stream),
                                                                               on_result=res.append)
    assert all(r.face_found for r in res[:6])
    for r in res[6:8]:
        assert not r.face_found and r.lost_reason and r.weights is None and r.vertices is None
    assert res[8].face_found and res[8].detection is not None and not res[8].tracked  # found again
    assert all(r.face_found for r in res[8:])
    assert _nme(res[-1].shape, live_data["video_shapes"][11]) < 0.08


def test_judge_rejects_garbage_shapes(pipeline, live_data):
    face = pipeline.face            # the judging lives in the per-frame component
    good = live_data["video_shapes"][0]
    assert face.judge(good, 0.1, (H, W)) == ""
    assert "non-finite" in face.judge(good * np.nan, 0.1, (H, W))
    assert "small" in face.judge((good - good.mean(0)) * 0.01 + good.mean(0), 0.1, (H, W))
    assert "left the frame" in face.judge(good + [2 * W, 0], 0.1, (H, W))
    scrambled = good[np.random.default_rng(0).permutation(len(good))]
    assert "not a face" in face.judge(scrambled, 0.1, (H, W))
    for _ in range(10):
        face.cost_history.append(0.05)
    assert "cost" in face.judge(good, 1.0, (H, W))
    assert face.judge(good, 1.0, (H, W), continuous=False) == ""   # a lone image has no cost history


def test_stop_from_another_thread_and_drop_policy(live_data):
    pipe = make_pipeline(live_data)
    seen = []

    def slow_consumer(res):   # a GUI that paints slowly: the queues must drop, not grow
        seen.append(res.index)
        time.sleep(0.03)
        if len(seen) == 25:
            threading.Thread(target=pipe.stop).start()

    t0 = time.perf_counter()
    stats = pipe.run(VideoSource(live_data["video"], loop=True), on_result=slow_consumer, drop_frames=True,
                     queue_size=1)
    assert time.perf_counter() - t0 < 30 and not pipe.running
    assert 25 <= stats.frames_out <= 30
    assert stats.frames_dropped > 0 and stats.frames_in > stats.frames_out   # newest frames shown
    assert seen == sorted(seen)
    assert threading.active_count() < 10


def test_exception_in_a_stage_stops_the_run(live_data):
    pipe = make_pipeline(live_data, head=False, solver=_solver(live_data))

    def boom(res):
        if res.index == 3:
            raise RuntimeError("consumer failed")

    before = threading.active_count()
    with pytest.raises(RuntimeError, match="consumer failed"):
        pipe.run(VideoSource(live_data["video"], loop=True), on_result=boom)

    def bad_frames():
        yield live_data["video_frames"][0]
        yield np.zeros((10, 10), np.float32)   # not uint8 RGB: the capture thread raises
    with pytest.raises(SourceError, match="frame 1"):
        pipe.run(GeneratorSource(bad_frames))
    time.sleep(0.2)
    assert threading.active_count() == before


def test_memory_does_not_grow_over_hundreds_of_frames(live_data):
    frames = live_data["video_frames"]
    pipe = make_pipeline(live_data)
    marks = []

    def on_result(res):
        if res.index in (40, 199):
            marks.append(tracemalloc.get_traced_memory()[0])

    tracemalloc.start()
    try:
        stats = pipe.run(GeneratorSource(frames[k % len(frames)] for k in range(200)), on_result=on_result)
    finally:
        tracemalloc.stop()
    assert stats.frames_out == 200 and stats.frames_with_face >= 190
    growth_mb = (marks[1] - marks[0]) / 2 ** 20
    assert growth_mb < 2.0, f"traced memory grew {growth_mb:.1f} MB between frames 40 and 199"


# ------------------------------------------------------------------------------- fitting on demand


def test_demand_credits_wait_grant_and_stop():
    from animator.live.pipeline import Demand
    with pytest.raises(ValueError, match="at least 1"):
        Demand(0)
    d = Demand(credits=1, max_wait_s=5.0)
    assert d.take() is True                      # the first credit is there
    granted = []
    d.add_listener(lambda: granted.append(1))
    threading.Timer(0.1, d.grant).start()
    t0 = time.perf_counter()
    assert d.take() is True                      # waits for the grant
    assert 0.05 < time.perf_counter() - t0 < 2.0 and d.waits == 1 and granted == [1]
    d.grant(5)                                    # never more than `credits` ahead
    assert d.take() and d._available == 0
    stop = threading.Event()
    threading.Timer(0.1, stop.set).start()
    assert d.take(stop) is False                  # a stop ends the wait
    quick = Demand(credits=1, max_wait_s=0.05)
    quick.take()
    t0 = time.perf_counter()
    assert quick.take() is True and time.perf_counter() - t0 < 1.0   # a lost credit cannot stall a run


def test_frames_are_fitted_on_demand_newest_first(live_data):
    """A consumer that takes a result only every 100 ms gets results fitted from the newest
    frame when it asks; the frames in between are read (and counted as dropped), not fitted."""
    from animator.live.pipeline import Demand
    pipe = make_pipeline(live_data)
    demand = Demand(credits=1, max_wait_s=5.0)
    seen = []

    def consumer(res):
        seen.append(res)
        time.sleep(0.1)      # the GUI shows it ...
        demand.grant()       # ... and is ready for the next

    # the clip plays in real time (30 fps): about 3 frames per consumer step
    stats = pipe.run(VideoSource(live_data["video"]), on_result=consumer, realtime=True, drop_frames=True,
                     demand=demand)
    idx = [r.index for r in seen]
    assert stats.frames_in == N_VIDEO
    assert 4 <= stats.frames_out <= N_VIDEO // 2 and len(seen) == stats.frames_out
    assert stats.frames_out + stats.frames_dropped >= N_VIDEO - 2      # the rest were read, not fitted
    assert idx == sorted(idx) and max(np.diff(idx)) >= 2               # frames skipped in between
    assert demand.waits >= len(seen) - 2                               # the consumer set the pace
    # tracking follows the face across the skipped frames
    truth = live_data["video_shapes"]
    assert all(r.face_found for r in seen)
    assert float(np.median([_nme(r.shape, truth[r.index]) for r in seen])) < 0.06


def test_file_time_step_counts_skipped_frames(pipeline):
    from animator.live.sources import Frame
    img = np.zeros((4, 4, 3), np.uint8)
    pipeline.reset()
    dts = [pipeline._dt(Frame(i, "f", img, 0.0, cut=(i == 0 and k == 1)), 0.01, False)
           for k, i in ((0, 0), (0, 1), (0, 4), (0, 5), (1, 0))]
    np.testing.assert_allclose(dts, [0.01, 0.01, 0.03, 0.01, 0.01])   # a loop back (cut) is one step
