"""The live pipeline in a worker process: the same results as in-process, errors and stops come back."""

import os
import threading

import numpy as np
import pytest

from animator.live.sources import GeneratorSource, SourceError, VideoSource
from animator.live.worker import ProcessPipeline, source_spec
from tests.animator.test_live_pipeline import N_VIDEO, live_data, make_pipeline  # noqa: F401 - fixture


def make_process_pipeline(data, **kw):
    return ProcessPipeline(data["model"], model_path=os.path.join(data["folder"], "model.aam"),
                           detector={"max_roll_deg": 90}, placement_calibration=data["placement"], **kw)


def test_source_specs_and_in_memory_frames_refused(tmp_path, live_data):
    assert source_spec(3) == {"camera": 3, "width": None, "height": None}
    assert source_spec(live_data["video"], loop=True) == {"video": live_data["video"], "loop": True}
    spec = source_spec(live_data["images"])
    assert len(spec["folder"]) == 4 and spec["loop"] is False
    with pytest.raises(SourceError, match="no such file"):
        source_spec(str(tmp_path / "nothing.avi"))
    with pytest.raises(SourceError, match="worker process"):
        source_spec(GeneratorSource([np.zeros((8, 8, 3), np.uint8)]))


def test_worker_gives_the_in_process_results(live_data, monkeypatch):
    from threadpoolctl import threadpool_limits

    # one BLAS thread on both sides, as the command line runs it: multi-threaded BLAS is not
    # bit-reproducible, and a fit's iteration count can turn on its last bits (frame 0 of the
    # current video differed by 0.6 px between a threaded run here and the worker)
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "1")
    here = []
    with threadpool_limits(1):
        make_pipeline(live_data).run(VideoSource(live_data["video"]), on_result=here.append, threaded=True)
    there = []
    stats = make_process_pipeline(live_data).run(live_data["video"], on_result=there.append)
    assert stats.frames_out == stats.frames_in == N_VIDEO and stats.frames_dropped == 0
    assert [r.index for r in there] == list(range(N_VIDEO))
    # the same frames in the same order; with single-threaded BLAS the first fits agree to
    # rounding, and tracking carries rounding on from frame to frame, so after frame 0 only the
    # accuracy is compared
    assert len(here) == len(there)
    for a, b in zip(here, there):
        np.testing.assert_array_equal(a.image, b.image)
        assert a.face_found and b.face_found
        assert b.normals.shape == b.vertices.shape and b.curvature.shape == (len(b.vertices),)
    # the first fit starts from the same detection: the same numbers up to rounding
    np.testing.assert_allclose(here[0].shape, there[0].shape, atol=1e-3)
    truth = live_data["video_shapes"]

    def nme(results):
        return float(np.median([np.linalg.norm(r.shape - truth[r.index], axis=1).mean()
                                / np.linalg.norm(truth[r.index][45] - truth[r.index][36]) for r in results]))

    assert nme(there) < 0.06 and abs(nme(there) - nme(here)) < 0.02
    assert there[0].detection is not None and there[0].detection.size > 20
    assert stats.fps > 0 and all(r.latency_ms > 0 for r in there)
    assert set(stats.median_ms()) >= {"decode", "detect_track", "fit", "solve", "mesh"}


def test_folder_of_different_sizes_grows_the_ring(live_data, tmp_path):
    """A bigger image than the first makes the worker build a bigger shared-memory ring."""
    import cv2
    from aam.imageio import load_image, save_image
    first = load_image(os.path.join(live_data["images"], "face_0.png"))
    save_image(str(tmp_path / "a_small.png"), first)
    save_image(str(tmp_path / "b_big.png"), cv2.resize(first, None, fx=2.0, fy=2.0))
    got = []
    stats = make_process_pipeline(live_data).run(str(tmp_path), on_result=got.append)
    assert [r.image.shape for r in got] == [first.shape, (2 * first.shape[0], 2 * first.shape[1], 3)]
    assert stats.frames_with_face == 2


def test_errors_in_the_worker_come_back_typed(live_data, tmp_path):
    bad = tmp_path / "bad.avi"
    bad.write_bytes(b"RIFF\x00\x00 not a video")
    with pytest.raises(SourceError, match="bad.avi") as info:
        make_process_pipeline(live_data).run(str(bad))
    assert "live worker process" in "".join(getattr(info.value, "__notes__", []))
    with pytest.raises(SourceError, match="camera 61"):
        make_process_pipeline(live_data).run(61)
    # a setting the worker rejects: the worker's own error type and message
    with pytest.raises(Exception, match="unknown fitter"):
        make_process_pipeline(live_data, fitter="sloppy").run(live_data["video"])


def test_stop_from_another_thread(live_data):
    pipe = make_process_pipeline(live_data)
    got = []

    def on_result(res):
        got.append(res)
        if len(got) == 3:
            threading.Thread(target=pipe.stop).start()

    stats = pipe.run(VideoSource(live_data["video"], loop=True), on_result=on_result)
    assert 3 <= len(got) < 200 and not pipe.running
    assert stats.frames_out == len(got)


def test_a_killed_worker_is_reported_and_cleaned_up(live_data):
    import signal
    from multiprocessing import shared_memory
    pipe = make_process_pipeline(live_data)
    got = []

    def on_result(res):
        got.append(res)
        if len(got) == 3:
            os.kill(pipe.process.pid, signal.SIGKILL)

    with pytest.raises(RuntimeError, match="ended unexpectedly"):
        pipe.run(VideoSource(live_data["video"], loop=True), on_result=on_result)
    assert not pipe.running and pipe.process is None
    with pytest.raises(FileNotFoundError):       # its shared memory did not outlive it
        shared_memory.SharedMemory(name=pipe.ring_name)


def test_worker_fits_on_demand(live_data):
    """Credits granted here reach the worker: it fits about one frame per consumer step, the
    newest one, instead of every frame of the real-time clip."""
    import time

    from animator.live.pipeline import Demand
    demand = Demand(credits=1)
    seen = []

    def consumer(res):
        seen.append(res.index)
        time.sleep(0.1)
        demand.grant()

    stats = make_process_pipeline(live_data).run(live_data["video"], on_result=consumer, realtime=True,
                                                 drop_frames=True, demand=demand)
    assert stats.frames_in == N_VIDEO and 4 <= stats.frames_out <= N_VIDEO // 2
    assert len(seen) == stats.frames_out and seen == sorted(seen) and max(np.diff(seen)) >= 2
    assert demand._listeners == []                  # the run let go of its relay to the worker
