"""Runs on a Dask cluster (labeler.cluster, labeler.batch): the same outputs as in-process, resumable, loss-free.

A small LocalCluster is started by this module (scheduler and two one-thread workers on
loopback) and closed after; one test starts its own through ``--workers 2``.
"""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from aam.errors import ClusterError

import distributed  # noqa: E402,F401  (a test extra: CI installs it; a missing one must fail, not skip)

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))


@pytest.fixture(scope="module", autouse=True)
def one_blas_thread():
    """This process fits with one BLAS thread, as the command line and every worker do (else the
    in-process sums run in another order and shapes differ in the last bits)."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        yield


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """A small model, and a folder of 10 LFPW test photos, a corrupt file and a face-less image."""
    import cv2

    from aam.dataset import find_labelled_images
    from aam.model_io import save_aam
    from aam.templates import IBUG68
    from aam.training import train_aam
    from tests.conftest import dataset_path

    tmp = tmp_path_factory.mktemp("cluster")
    pairs = [it.load() for it in find_labelled_images(dataset_path("lfpw", "trainset"))[:12]]
    model = train_aam([p[0] for p in pairs], [p[1] for p in pairs], IBUG68, diagonal=80, scales=(1.0,),
                      n_shape=(6,), n_appearance=(10,))
    save_aam(model, tmp / "m.aam")
    imgs = tmp / "imgs"
    (imgs / "sub").mkdir(parents=True)
    tests = find_labelled_images(dataset_path("lfpw", "testset"))[:10]
    for k, it in enumerate(tests):
        dst = imgs / ("sub" if k % 3 == 0 else "") / os.path.basename(it.image_path)
        dst.write_bytes(open(it.image_path, "rb").read())
    (imgs / "broken.jpg").write_bytes(b"\xff\xd8 not really a jpeg")
    cv2.imwrite(str(imgs / "noface.png"), np.full((160, 160), 128, np.uint8))
    return {"model": str(tmp / "m.aam"), "images": str(imgs), "tmp": tmp, "labelled": dataset_path("lfpw", "testset")}


@pytest.fixture(scope="module")
def cluster():
    """A LocalCluster of two one-thread worker processes, closed after the module's tests."""
    from distributed import Client, LocalCluster

    c = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    client = Client(c)
    yield c, client
    client.close()
    c.close()


def outputs(folder):
    """``{relative path: bytes}`` of every file under ``folder`` except the journal (the scale benchmark's comparison)."""
    from benchmarks.scale import tree

    return tree(folder)


@pytest.fixture(scope="module")
def serial(data):
    """The in-process annotate run every other run must reproduce."""
    from labeler.batch import annotate

    out = data["tmp"] / "serial"
    summary = annotate(data["model"], [data["images"]], str(out), "pts", fitter="fast")
    return summary, outputs(out)


def journal_lines(folder):
    from labeler.batch import JOURNAL_NAME

    with open(os.path.join(folder, JOURNAL_NAME), encoding="utf-8") as f:
        return [json.loads(line) for line in f]


def test_serial_run_writes_good_faces_and_marks_the_rest(data, serial):
    summary, files = serial
    assert summary["inputs"] == 12 and summary["ok"] + summary["review"] == 11 and summary["failed"] == 1
    assert "review/noface.json" in files
    assert json.loads(files["review/noface.json"])["reason"] == "no face detected"
    assert "noface.pts" not in files and not any(k.startswith("broken") for k in files)
    assert sum(k.endswith(".pts") for k in files) == summary["ok"] >= 8
    assert any(k.startswith("sub/") for k in files)  # a sub-folder's images keep their relative names


def test_local_cluster_identical_to_serial(data, serial, tmp_path):
    """--workers 2: a cluster started and closed by the run; every output byte-identical."""
    from labeler.batch import annotate

    summary = annotate(data["model"], [data["images"]], str(tmp_path), "pts", fitter="fast", workers=2)
    assert summary["workers"] == 2
    assert {k: summary[k] for k in ("ok", "review", "failed")} == {k: serial[0][k] for k in ("ok", "review", "failed")}
    assert outputs(tmp_path) == serial[1]


def test_worker_kill_loses_and_duplicates_nothing(data, serial, cluster, tmp_path):
    """SIGKILL a worker mid-run: Dask re-runs its task elsewhere; each image written once, as in-process."""
    from labeler.batch import annotate

    c, client = cluster
    pids = list(client.run(os.getpid).values())
    seen = []

    def on_result(rel, status):
        seen.append(rel)
        if len(seen) == 2:
            os.kill(pids[0], signal.SIGKILL)

    summary = annotate(data["model"], [data["images"]], str(tmp_path), "pts", fitter="fast",
                       scheduler=c.scheduler_address, window=2, on_result=on_result)
    assert len(seen) == len(set(seen)) == 12  # every input handled exactly once
    assert outputs(tmp_path) == serial[1]
    lines = journal_lines(tmp_path)
    assert len(lines) == len({e["input"] for e in lines}) == 12
    assert summary["failed"] == 1
    client.wait_for_workers(2, timeout=60)  # the nanny brought the worker back


def test_resume_after_client_kill_and_changes(data, serial, tmp_path):
    """Kill the client mid-run, re-run: finished outputs are kept, the rest done; a changed input is redone."""
    from labeler.batch import JOURNAL_NAME, annotate

    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "labeler.cli", "annotate", data["model"], data["images"],
                             "--out", str(out), "--format", "pts", "--fitter", "fast"], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        if (out / JOURNAL_NAME).exists() and len(journal_lines(out)) >= 3:
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done_before = {e["rel"] for e in journal_lines(out)}
    with open(out / JOURNAL_NAME, "a", encoding="utf-8") as f:
        f.write('{"input": "torn')  # the kill may tear the last line: it must not matter
    seen = []
    summary = annotate(data["model"], [data["images"]], str(out), "pts", fitter="fast",
                       on_result=lambda rel, status: seen.append(rel))
    assert not (set(seen) & (done_before - {"broken.jpg"}))  # nothing finished was done again
    assert summary["skipped"] == len(done_before - {"broken.jpg"})
    assert outputs(out) == serial[1]

    # a changed input (new modification time) and a deleted output are redone, nothing else
    changed = next(k for k in serial[1] if k.endswith(".pts") and "/" not in k)
    img = os.path.join(data["images"], changed[:-4] + ".jpg")
    st = os.stat(img)
    os.utime(img, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))
    deleted = next(k for k in serial[1] if k.startswith("sub/"))
    os.remove(out / deleted)
    seen.clear()
    annotate(data["model"], [data["images"]], str(out), "pts", fitter="fast", on_result=lambda r, s: seen.append(r))
    assert sorted(seen) == sorted({changed[:-4] + ".jpg", deleted[:-4] + ".jpg", "broken.jpg"})
    assert outputs(out) == serial[1]


def test_fit_and_evaluate_commands_on_a_cluster_match_in_process(data, cluster, tmp_path, capsys):
    from labeler.cli import build_parser, evaluate, main
    from aam.model_io import load_aam
    from labeler.batch import evaluate_on_cluster

    c, _ = cluster
    imgs = sorted(os.path.join(data["images"], f) for f in os.listdir(data["images"]) if f.endswith(".jpg"))
    base = ["fit", data["model"], *imgs, "--format", "json", "--fitter", "fast"]
    assert main(base + ["--out", str(tmp_path / "a")]) == 1  # broken.jpg fails, the others are written
    assert main(base + ["--out", str(tmp_path / "b"), "--scheduler", c.scheduler_address]) == 1
    assert "broken.jpg" in capsys.readouterr().err
    a, b = outputs(tmp_path / "a"), outputs(tmp_path / "b")
    assert a == b and len(a) >= 6

    photos = [p for p in imgs if "broken" not in p][:4]
    box = ["fit", data["model"], *photos, "--init", "bbox", "--fitter", "fast"]  # the middle of each image
    assert main(box + ["--out", str(tmp_path / "c")]) == main(box + ["--out", str(tmp_path / "d"),
                                                                     "--scheduler", c.scheduler_address])
    assert outputs(tmp_path / "c") == outputs(tmp_path / "d") and len(outputs(tmp_path / "c")) >= 1

    serial = evaluate(load_aam(data["model"]), data["labelled"], "perturbed", "fast", limit=6)
    dist = evaluate_on_cluster(data["model"], data["labelled"], "perturbed", "fast", limit=6,
                               scheduler=c.scheduler_address)
    serial.pop("fit_ms_median"), dist.pop("fit_ms_median")
    assert dist == serial

    # a start-shape file, through the command (which reads it and passes its mapping)
    starts = tmp_path / "starts.json"
    from aam.dataset import find_labelled_images
    items = find_labelled_images(data["labelled"])[:5]
    rng = np.random.default_rng(0)
    starts.write_text(json.dumps({"images": [
        {"image": os.path.basename(it.image_path), "init": (it.load_shape(68) + rng.normal(0, 2, (68, 2))).tolist()}
        for it in items]}))
    for extra in ([], ["--scheduler", c.scheduler_address]):
        assert main(["evaluate", data["model"], data["labelled"], "--init", str(starts), "--fitter", "fast",
                     "--limit", "6", "--json"] + extra) == 0
    one, two = [json.loads(line) for line in capsys.readouterr().out.strip().splitlines()[-2:]]
    one.pop("fit_ms_median"), two.pop("fit_ms_median")
    assert one == two and one["skipped"] == 1 and one["n"] == 5

    with pytest.raises(ClusterError, match="not both"):
        args = build_parser().parse_args(base + ["--workers", "2", "--scheduler", c.scheduler_address])
        args.func(args)


def test_project_output_is_an_auto_project_and_keeps_verified_work(data, tmp_path):
    from labeler.batch import annotate
    from labeler.project import Project

    proj = tmp_path / "proj"
    annotate(data["model"], [data["images"]], str(proj), "project", fitter="fast")
    p = Project.open(proj)
    counts = p.counts()
    assert counts["auto"] >= 8 and counts["verified"] == 0
    review = json.load(open(proj / "review.json"))["images"]
    assert [r["image"] for r in review if r["image"] == "noface.png"] == ["noface.png"]
    assert "broken.jpg" in p.broken_images()
    first = next(i for i, s in enumerate(p.statuses()) if s == "auto")
    mine = p.record(first).points + 3.0
    p.set_points(first, mine, status="verified")
    summary = annotate(data["model"], [data["images"]], str(proj), "project", fitter="fast")
    assert summary["ok"] == 0 and summary["skipped"] == 11
    np.testing.assert_allclose(Project.open(proj).record(first).points, mine, atol=1e-4)


def test_missing_dask_is_a_clear_error(monkeypatch):
    from labeler.cluster import require_distributed

    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(ClusterError, match=r"aam-workbench\[cluster\]"):
        require_distributed()


def test_animate_on_a_cluster_writes_the_in_process_csv(data, cluster, tmp_path):
    from labeler.cli import main

    c, _ = cluster
    folder = tmp_path / "frames"
    folder.mkdir()
    for fn in sorted(os.listdir(data["images"]))[:5]:  # four photos and broken.jpg (skipped by both)
        p = os.path.join(data["images"], fn)
        if os.path.isfile(p):
            (folder / fn).write_bytes(open(p, "rb").read())
    base = ["animate", data["model"], str(folder)]
    assert main(base + ["--out", str(tmp_path / "a.csv")]) == 0
    assert main(base + ["--out", str(tmp_path / "b.csv"), "--scheduler", c.scheduler_address]) == 0
    a = (tmp_path / "a.csv").read_text()
    assert a == (tmp_path / "b.csv").read_text() and a.count("\n") >= 4
    # the performer's database beside the model ("--db project"): the workers get its file from the
    # client (they hold the model's bytes, not its path) and solve as the in-process run does
    from animator.rig.head import default_head
    from animator.solve.expression_db import ExpressionDatabase
    from animator.solve.project_db import database_path_for_model

    model = tmp_path / "performer.aam"
    model.write_bytes(open(data["model"], "rb").read())
    m = ExpressionDatabase.from_head(default_head()).mean_shapes.copy()
    m[1:] = m[0] + 0.5 * (m[1:] - m[0])  # a performer whose actions move half as far as the rig's
    ExpressionDatabase(m, source="test performer", template="ibug68").save(database_path_for_model(str(model)))
    own = ["animate", str(model), str(folder), "--db", "project"]
    assert main(own + ["--out", str(tmp_path / "p.csv")]) == 0
    assert main(own + ["--out", str(tmp_path / "q.csv"), "--scheduler", c.scheduler_address]) == 0
    p = (tmp_path / "p.csv").read_text()
    assert p == (tmp_path / "q.csv").read_text() and p != a
    video = tmp_path / "clip.avi"
    video.write_bytes(b"not a video, but not an image either")
    assert main(["animate", data["model"], str(video), "--out", str(tmp_path / "c.csv"),
                 "--scheduler", c.scheduler_address]) == 2  # a video's frames depend on each other
    assert not (tmp_path / "c.csv").exists()


def _opencv_thread_count(job):
    import cv2

    return cv2.getNumThreads()


def test_serial_tasks_run_with_one_opencv_thread_like_a_worker():
    """OpenCV 5.1's float32 warpAffine is 1 ulp apart between 1 and 2 threads: serial tasks run at 1, as workers do."""
    import cv2

    from labeler.cluster import run_tasks

    before = cv2.getNumThreads()
    cv2.setNumThreads(2)
    try:
        got = []
        run_tasks(_opencv_thread_count, [(0, None), (1, None)], lambda tag, job, result, error: got.append(result))
        assert got == [1, 1]
        assert cv2.getNumThreads() == 2  # restored for the rest of the process
    finally:
        cv2.setNumThreads(before)


def test_chunk_sizer_aims_at_a_second_of_work_per_task():
    from labeler.cluster import ChunkSizer

    sizer = ChunkSizer(seconds=1.0, most=64)
    assert sizer.size() == 1  # nothing measured yet: one job per task
    sizer.measured(4, 1.0)  # 0.25 s per job
    assert sizer.size() == 4
    sizer.measured(4, 0.0)  # faster jobs since: the mean over everything measured (0.125 s)
    assert sizer.size() == 8
    sizer.measured(1000, 0.001)
    assert sizer.size() == 64  # never more than `most`
    slow = ChunkSizer(seconds=1.0)
    slow.measured(1, 30.0)
    assert slow.size() == 1  # never fewer than one
    assert ChunkSizer(fixed=5).size() == 5
    with pytest.raises(ClusterError, match="at least 1"):
        ChunkSizer(fixed=0)


def _square_or_die(job):
    if job == 4:
        os._exit(1)  # what a decoder crash does to its worker process
    return job * job


def test_chunks_run_each_job_once_and_a_chunk_that_kills_its_worker_is_split():
    """Three jobs per task; the task holding the job that kills every worker it runs on is re-run
    one job per task: its other jobs succeed, that one alone is reported, and the run goes on."""
    import dask
    from distributed import Client, LocalCluster

    from labeler.cluster import run_tasks

    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):  # the first death is final
        c = LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None)
    try:
        with Client(c) as client:
            got, errors, commits = {}, {}, []

            def handle(tag, job, result, error):
                assert tag not in got and tag not in errors  # never handled twice
                if error is None:
                    got[tag] = result
                else:
                    errors[tag] = error

            # one task in flight: no other task shares the dying worker (with allowed-failures 0 it
            # would be reported too), and a result is gathered before the next task starts
            n = run_tasks(_square_or_die, [(k, k) for k in range(8)], handle, client=client, chunk=3, window=1,
                          after=lambda: commits.append(1))
    finally:
        c.close()
    assert n == 8
    assert got == {k: k * k for k in range(8) if k != 4}
    assert list(errors) == [4] and "killed its worker" in errors[4]
    assert len(commits) < 8  # once per task, not once per job
