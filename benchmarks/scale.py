"""Runs past one machine: speed-up, identical outputs, bounded client memory, nothing lost on kills.

    python -m benchmarks.scale                        # the full sizes (hours on 2 cores)
    python -m benchmarks.scale --n 200 --n-big 2000   # a quick check
    python -m benchmarks.scale --parts rss            # only the 100,000-image run

Every figure comes from the ``annotate`` command (:func:`labeler.batch.annotate`, ``--format pts``,
the fast fitter) over collections of symbolic links to the shared LFPW and HELEN photos (cycled
to the size asked), each run in its own client process:

* ``speedup_2_workers``: wall time of the in-process run over ``--n`` images divided by the same
  with ``--workers 2`` (cluster start included); ``identical_outputs``: every output file of the
  two runs byte-identical. Both runs use one BLAS and one OpenCV thread per process (the
  in-process run through :func:`labeler.cluster.run_tasks`, as every worker): with OpenCV's own
  thread pool the in-process run used about 1.0-1.3 cores on this 2-core machine and its
  float32 ``warpAffine`` results differed from a worker's in the last bit. ``*_client_cpu_s``:
  CPU seconds of the client process (with a local cluster, its scheduler lives there too);
* ``client_rss_mb_10k`` / ``client_rss_mb_100k``: the client process's RSS (its own, not its
  workers') when ``--n-mid`` and when ``--n-big`` inputs were handled, in one run annotating
  ``--n-big`` images on 2 workers, with its peak and the throughput (a reading every
  ``--milestone-every`` images also goes to ``rss_<n>.jsonl`` in ``--work`` as it is taken);
* ``worker_kill_lost`` / ``worker_kill_duplicated``: a worker SIGKILLed a third of the way through
  a run of ``--n-kill`` images; outputs missing or different from the undisturbed run, and inputs
  handled more than once (journal lines, stray files);
* ``client_restart_lost`` / ``client_restart_duplicated``: the client process SIGKILLed a third
  of the way, then run again to the end (it resumes from its journal); same counts, and
  ``client_kill_workers_gone_s``: seconds until the killed client's workers had closed (null: still
  running after 30 s, then killed).

* ``project_save_ms_*``: milliseconds per record saving the ``auto`` records of a new project
  of ``--project-sizes`` images one by one, as ``annotate --format project`` does
  (:func:`project_saves`): with the index rewritten at each save (the small size only) and in
  :meth:`~labeler.project.Project.batch_saves`; and the RSS growth over those saves;
* ``train``: :func:`benchmarks.train_scaling.augmented_runs` on ``--train-sizes`` augmented faces
  (the shared LFPW training photos mirrored and turned/scaled/shifted on the fly): per run the
  seconds, peak RSS and LFPW-test NME of the Dask-PCA path, and of the exact path up to
  ``--exact-up-to`` images.

Prints one JSON line last (and the load average, since the machine may be shared).
"""

import argparse
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import time

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
DATASETS = os.environ.get("AAM_DATASETS") or os.path.join(REPO, "..", "shared", "datasets")
SOURCES = ("lfpw/trainset", "lfpw/testset", "helen/testset")
ORPHAN_WAIT_S = 30.0
PARTS = ("speedup", "kill", "rss", "project", "train")


#: What a run copies of the working tree (see :func:`run_from_snapshot`)
CODE_DIRS = ("aam", "animator", "labeler", "benchmarks", "shaders", "sample_projects")


def code_version(repo=REPO):
    """``git describe``-like name of the code in ``repo``: the commit, ``+dirty`` when files differ from it."""
    try:
        head = subprocess.run(["git", "-C", repo, "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", repo, "status", "--porcelain", "--untracked-files=no", "--", *CODE_DIRS],
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None
    return head + ("+dirty" if dirty else "")


def run_from_snapshot(work, argv, module="benchmarks.scale"):
    """Run this benchmark again from a copy of the code, so every run of it uses the same code.

    Its runs take tens of minutes, one process after the other, in a working tree other people
    commit to; a child that imported a file changed since the previous child started would compare
    two versions of the code (a detector change between the in-process and the 2-worker run made
    66 of 2,000 outputs differ). The copy goes to ``work/code-<pid>`` (removed at the end of the
    run); the datasets stay where they are (``$AAM_DATASETS``). Does not return.
    """
    code = os.path.join(work, f"code-{os.getpid()}")  # one per run: two runs may share a work folder
    shutil.rmtree(code, ignore_errors=True)
    for d in CODE_DIRS:
        if os.path.isdir(os.path.join(REPO, d)):
            shutil.copytree(os.path.join(REPO, d), os.path.join(code, d),
                            ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    env = dict(os.environ, SCALE_CODE=code, SCALE_CODE_VERSION=code_version() or "unknown",
               AAM_DATASETS=os.path.abspath(DATASETS))
    os.chdir(code)
    os.execve(sys.executable, [sys.executable, "-m", module, *argv], env)


def in_snapshot():
    """Whether this process runs from the copy :func:`run_from_snapshot` made."""
    return os.environ.get("SCALE_CODE") == REPO


def remove_snapshot(work):
    """Remove this run's copy of the code (the folder it runs from), if it is one in ``work``."""
    if in_snapshot() and os.path.basename(REPO).startswith("code-") and os.path.dirname(REPO) == os.path.abspath(work):
        shutil.rmtree(REPO, ignore_errors=True)


def source_images():
    """The shared LFPW and HELEN photos, in a fixed order."""
    from aam.imageio import is_image_file

    out = []
    for s in SOURCES:
        d = os.path.join(DATASETS, s)
        if os.path.isdir(d):
            out += [os.path.join(d, f) for f in sorted(os.listdir(d)) if is_image_file(f)]
    if not out:
        raise SystemExit(f"no images under {DATASETS} ({', '.join(SOURCES)})")
    return out


def make_collection(folder, n, sources):
    """``folder`` with ``n`` symbolic links ``img_0000000.<ext>`` cycling through ``sources`` (kept when present)."""
    marker = os.path.join(folder, ".complete")
    if os.path.isfile(marker) and open(marker).read() == str(n):
        return folder
    shutil.rmtree(folder, ignore_errors=True)
    os.makedirs(folder)
    for k in range(n):
        src = sources[k % len(sources)]
        os.symlink(os.path.abspath(src), os.path.join(folder, f"img_{k:07d}{os.path.splitext(src)[1]}"))
    with open(marker, "w") as f:
        f.write(str(n))
    return folder


def ensure_model(path, n_train):
    """Train the benchmark's model (default CLI settings, ``n_train`` LFPW training images) unless it exists."""
    if os.path.isfile(path):
        return path
    from aam.dataset import find_labelled_images
    from aam.model_io import save_aam
    from aam.templates import IBUG68
    from aam.training import train_aam

    items = find_labelled_images(os.path.join(DATASETS, "lfpw", "trainset"))[:n_train]
    model = train_aam([it.image_path for it in items], [it.load_shape(68) for it in items], IBUG68)
    save_aam(model, path)
    return path


def rss_mb():
    """This process's resident memory now (``VmRSS``), in MB."""
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS:")) / 1024


def child(images, out, workers, scheduler=None, milestones=(), log=None):
    """One client process: annotate, then print the summary with this process's RSS.

    With ``milestones`` (input counts), the client's RSS, CPU seconds and the images per second so
    far are taken when that many inputs were handled (``rss_at``), and each is also appended to
    ``log`` as one JSON line at once (a run stopped before its end still tells how far it got).
    """
    from labeler.batch import annotate

    marks, handled = sorted(int(m) for m in milestones), [0]
    rss_at, t0 = {}, time.perf_counter()

    def on_result(rel, status):
        handled[0] += 1
        if marks and handled[0] == marks[0]:
            ru = resource.getrusage(resource.RUSAGE_SELF)
            rss_at[str(marks.pop(0))] = m = {
                "rss_mb": round(rss_mb(), 1), "peak_rss_mb": round(ru.ru_maxrss / 1024, 1),
                "client_cpu_s": round(ru.ru_utime + ru.ru_stime, 1),
                "per_second": round(handled[0] / (time.perf_counter() - t0), 3), "load": os.getloadavg()[0]}
            if log:
                with open(log, "a") as f:
                    f.write(json.dumps({"handled": handled[0], **m}) + "\n")

    summary = annotate(os.environ["SCALE_MODEL"], [images], out, "pts", fitter="fast", workers=workers,
                       scheduler=scheduler, on_result=on_result if milestones else None)
    ru = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)  # a local cluster's workers, ended and waited for
    summary.update(peak_rss_mb=round(ru.ru_maxrss / 1024, 1), rss_end_mb=round(rss_mb(), 1),
                   client_cpu_s=round(ru.ru_utime + ru.ru_stime, 1),  # with a local cluster: client + scheduler
                   workers_cpu_s=round(kids.ru_utime + kids.ru_stime, 1), rss_at=rss_at)
    print(json.dumps(summary))


def run_child(model, images, out, workers, kill_after=None, timeout=None, milestones=(), log=None):
    """Run :func:`child` in a new process group; with ``kill_after`` (journal lines) SIGKILL it then.

    Returns the child's summary (None when killed) and, when killed, the seconds until every process
    it started had ended (None: some were still running after :data:`ORPHAN_WAIT_S` and were killed).
    """
    from labeler.batch import JOURNAL_NAME

    cmd = [sys.executable, "-m", "benchmarks.scale", "--child", images, out, str(workers or 0)]
    if milestones:
        cmd += ["--milestones", *map(str, milestones)] + (["--milestone-log", log] if log else [])
    from labeler.cluster import PIN_ENV

    # one BLAS thread in the client too, as the command line sets it and as every worker has it:
    # with more, sums run in another order and the in-process shapes differ in the last bits
    env = dict(os.environ, SCALE_MODEL=model, **PIN_ENV)
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            start_new_session=True)
    if kill_after is None:
        stdout, _ = proc.communicate(timeout=timeout)
        if proc.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} exited {proc.returncode}")
        return json.loads(stdout.strip().splitlines()[-1]), False
    journal = os.path.join(out, JOURNAL_NAME)
    while proc.poll() is None:
        if os.path.isfile(journal) and _count_lines(journal) >= kill_after:
            break
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    # its workers lose the scheduler (it lived in the killed client) and should close by themselves
    t_kill = time.monotonic()
    while time.monotonic() - t_kill < ORPHAN_WAIT_S:
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            return None, round(time.monotonic() - t_kill, 1)
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)  # the group this run started: workers that did not close
    return None, None


def _count_lines(path):
    with open(path, "rb") as f:
        return f.read().count(b"\n")


def tree(folder):
    """``{relative path: bytes}`` of the outputs under ``folder`` (journal excluded)."""
    out = {}
    for root, _, files in os.walk(folder):
        for fn in files:
            if fn.startswith(".aam-workbench-journal"):
                continue
            p = os.path.join(root, fn)
            with open(p, "rb") as f:
                out[os.path.relpath(p, folder)] = f.read()
    return out


def lost_and_duplicated(out, reference, n_inputs):
    """Outputs of ``reference`` missing or different in ``out``; inputs handled more than once, plus stray files."""
    from labeler.batch import JOURNAL_NAME

    got = tree(out)
    lost = sum(1 for k, v in reference.items() if got.get(k) != v)
    stray = sum(1 for k in got if k not in reference)
    finished = {}
    with open(os.path.join(out, JOURNAL_NAME), encoding="utf-8", errors="replace") as f:
        for line in f:
            try:
                e = json.loads(line)
            except ValueError:
                continue
            if e.get("status") in ("ok", "review"):
                finished[e["input"]] = finished.get(e["input"], 0) + 1
    # an input redone after a kill (its output written, its journal line not yet) is rewritten in place:
    # that is not a duplicate output; two finished lines for one input in one undisturbed stretch would be
    dup = sum(n - 1 for n in finished.values() if n > 1)
    return lost, dup + stray, len(finished)


def project_saves(folder, n, batch):
    """Milliseconds per record saving ``n`` ``auto`` records one by one into a new ``n``-image project.

    As ``annotate --format project`` does: :meth:`~labeler.project.Project.set_points`, then
    :meth:`~labeler.project.Project.forget_record`, inside :meth:`~labeler.project.Project.batch_saves`
    when ``batch`` (else each save rewrites the index, as the GUI's saves do). The images are hard
    links to one small PNG (the project never decodes them here). Returns ``(ms per record, RSS
    growth in MB over the saves)``.
    """
    import contextlib

    import numpy as np

    from aam.imageio import save_image
    from labeler.project import Project

    shutil.rmtree(folder, ignore_errors=True)
    imgs = os.path.join(folder, "imgs")
    os.makedirs(imgs)
    src = os.path.join(folder, "src.png")
    save_image(src, np.full((48, 64), 128, np.uint8))
    for k in range(n):
        os.link(src, os.path.join(imgs, f"img_{k:07d}.png"))
    p = Project.create(os.path.join(folder, "proj"), images=imgs, template="ibug68")
    shape = np.column_stack([np.linspace(5, 55, 68), np.linspace(5, 40, 68)])
    rss0 = rss_mb()
    t = time.perf_counter()
    with p.batch_saves() if batch else contextlib.nullcontext():
        for i in range(n):
            p.set_points(i, shape, status="auto")
            p.forget_record(i)
    ms = (time.perf_counter() - t) * 1000 / n
    grown = rss_mb() - rss0
    counts = Project.open(p.folder).counts()
    if counts["auto"] != n:
        raise RuntimeError(f"{p.folder}: {counts['auto']} of {n} records saved")
    shutil.rmtree(folder, ignore_errors=True)
    return round(ms, 3), round(grown, 1)


def _kill_runs(a, model, sources, n_kill, reference, fresh, result):
    """The worker-kill and client-kill runs (see the module's docstring); their counts go into ``result``."""
    # the reference of the kill runs: the first n_kill images of the serial run (same names)
    kcoll = make_collection(os.path.join(a.work, f"links_{n_kill}"), n_kill, sources)
    kref = None
    if reference is not None and n_kill <= a.n:
        kref = {k: v for k, v in reference.items() if int(os.path.basename(k)[4:11]) < n_kill}
    if kref is None:
        run_child(model, kcoll, fresh("out_kill_ref"), 0)
        kref = tree(os.path.join(a.work, "out_kill_ref"))

    # a worker SIGKILLed a third of the way (this process is the client: it knows the worker pids)
    import dask
    from distributed import Client, LocalCluster

    from labeler.batch import annotate
    from labeler.cluster import PIN_ENV, QUIET_DASK

    with dask.config.set(QUIET_DASK):  # the settings of the command's own local cluster
        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                               env=PIN_ENV)
    client = Client(cluster)
    pids = list(client.run(os.getpid).values())
    seen = []

    def on_result(rel, status):
        seen.append(rel)
        if len(seen) == n_kill // 3:
            os.kill(pids[0], signal.SIGKILL)

    out = fresh("out_worker_kill")
    annotate(model, [kcoll], out, "pts", fitter="fast", scheduler=cluster.scheduler_address, on_result=on_result)
    client.close()
    cluster.close()
    lost, dup, _ = lost_and_duplicated(out, kref, n_kill)
    result.update(worker_kill_lost=lost, worker_kill_duplicated=dup + (len(seen) - len(set(seen))))
    print(f"worker kill: lost {lost}, duplicated {result['worker_kill_duplicated']}", file=sys.stderr)

    # the client SIGKILLed a third of the way, then run again
    out = fresh("out_client_kill")
    _, workers_gone_s = run_child(model, kcoll, out, 2, kill_after=n_kill // 3)
    resumed, _ = run_child(model, kcoll, out, 2)
    lost, dup, _ = lost_and_duplicated(out, kref, n_kill)
    result.update(client_restart_lost=lost, client_restart_duplicated=dup, client_restart_resumed=resumed["skipped"],
                  client_kill_workers_gone_s=workers_gone_s)
    print(f"client restart: lost {lost}, duplicated {dup}, {resumed['skipped']} resumed", file=sys.stderr)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000, help="images of the speed-up run")
    ap.add_argument("--n-mid", type=int, default=10_000, help="the RSS run's first reading, after this many images")
    ap.add_argument("--n-big", type=int, default=100_000, help="images of the RSS run (its second reading at the end)")
    ap.add_argument("--n-kill", type=int, default=None, help="images of the kill runs (default: --n)")
    ap.add_argument("--model", help=".aam model (default: trained on --train-images LFPW images, cached in --work)")
    ap.add_argument("--train-images", type=int, default=400)
    ap.add_argument("--work", default="/tmp/aam-scale-bench", help="collections and outputs go here")
    ap.add_argument("--train-sizes", type=int, nargs="*", default=[5000, 20000],
                    help="training runs on this many augmented faces (none: leave training out)")
    ap.add_argument("--exact-up-to", type=int, default=5000, help="also train the exact path up to this size")
    ap.add_argument("--parts", nargs="+", choices=PARTS, default=list(PARTS),
                    help="what to measure (default: all): speedup, kill (worker and client kills), rss, project, train")
    ap.add_argument("--project-sizes", type=int, nargs=2, default=[2000, 20000], metavar=("SMALL", "BIG"),
                    help="the project part's two project sizes (records saved one by one, as annotate does)")
    ap.add_argument("--milestone-every", type=int, default=10_000,
                    help="the RSS run also logs the client's RSS every this many images")
    ap.add_argument("--child", nargs=3, metavar=("IMAGES", "OUT", "WORKERS"), help=argparse.SUPPRESS)
    ap.add_argument("--milestones", type=int, nargs="*", default=(), help=argparse.SUPPRESS)
    ap.add_argument("--milestone-log", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        child(a.child[0], a.child[1], int(a.child[2]) or None, milestones=a.milestones, log=a.milestone_log)
        return 0
    os.makedirs(a.work, exist_ok=True)
    if not in_snapshot():
        again = (sys.argv[1:] if argv is None else list(argv)) + ["--work", os.path.abspath(a.work)]
        run_from_snapshot(os.path.abspath(a.work), again + (["--model", os.path.abspath(a.model)] if a.model else []))
    load_start = os.getloadavg()
    model = os.path.abspath(a.model or ensure_model(os.path.join(a.work, f"model_{a.train_images}.aam"),
                                                    a.train_images))
    sources = source_images()
    n_kill = a.n_kill or a.n
    result = {"benchmark": "scale", "n": a.n, "n_mid": a.n_mid, "n_big": a.n_big, "n_kill": n_kill,
              "model": model, "cpus": os.cpu_count(), "code": os.environ.get("SCALE_CODE_VERSION")}

    def fresh(name):
        p = os.path.join(a.work, name)
        shutil.rmtree(p, ignore_errors=True)
        return p

    reference = None
    if "speedup" in a.parts:
        coll = make_collection(os.path.join(a.work, f"links_{a.n}"), a.n, sources)
        serial, _ = run_child(model, coll, fresh("out_serial"), 0)
        two, _ = run_child(model, coll, fresh("out_2w"), 2)
        reference = tree(os.path.join(a.work, "out_serial"))
        result.update(serial_s=serial["seconds"], two_workers_s=two["seconds"],
                      speedup_2_workers=round(serial["seconds"] / two["seconds"], 3),
                      speedup_2_workers_fitting=round(two["fitting_per_second"] / serial["fitting_per_second"], 3),
                      identical_outputs=tree(os.path.join(a.work, "out_2w")) == reference,
                      outputs=len(reference), serial_per_s=serial["per_second"], two_workers_per_s=two["per_second"],
                      serial_client_cpu_s=serial["client_cpu_s"], two_workers_client_cpu_s=two["client_cpu_s"],
                      two_workers_workers_cpu_s=two["workers_cpu_s"],
                      # what two cores of its own would give: the serial run's CPU over half of everything
                      # the 2-worker run used (client, scheduler and workers); the wall-clock ratio also
                      # depends on what else the machine runs (see the load averages)
                      speedup_2_workers_cpu_bound=round(
                          2 * serial["client_cpu_s"] / (two["client_cpu_s"] + two["workers_cpu_s"]), 3),
                      load_average_after_speedup=[round(x, 2) for x in os.getloadavg()])
        print(f"speed-up {result['speedup_2_workers']} ({serial['seconds']} s -> {two['seconds']} s), identical "
              f"{result['identical_outputs']}", file=sys.stderr)

    if "kill" in a.parts:
        _kill_runs(a, model, sources, n_kill, reference, fresh, result)

    if "rss" in a.parts:
        # one run of --n-big images; the client's RSS is read when --n-mid and when --n-big inputs were handled
        n = a.n_big
        c = make_collection(os.path.join(a.work, f"links_{n}"), n, sources)
        marks = sorted({a.n_mid, n, *range(a.milestone_every, n + 1, a.milestone_every)})
        log = os.path.join(a.work, f"rss_{n}.jsonl")
        if os.path.exists(log):
            os.remove(log)
        s, _ = run_child(model, c, fresh(f"out_rss_{n}"), 2, milestones=marks, log=log)
        at = s["rss_at"]
        result.update(client_rss_mb_10k=at[str(a.n_mid)]["rss_mb"], client_rss_mb_100k=at[str(n)]["rss_mb"],
                      client_rss_growth_mb=round(at[str(n)]["rss_mb"] - at[str(a.n_mid)]["rss_mb"], 1),
                      client_peak_rss_mb_100k=s["peak_rss_mb"], per_second_100k=s["per_second"],
                      fitting_per_second_100k=s["fitting_per_second"], seconds_100k=s["seconds"],
                      annotated_100k=s["ok"] + s["review"], failed_100k=s["failed"],
                      client_cpu_s_100k=s["client_cpu_s"], rss_milestones=log)
        print(f"{n} images: client RSS {result['client_rss_mb_10k']} MB at {a.n_mid}, "
              f"{result['client_rss_mb_100k']} MB at {n}, {s['per_second']} images/s", file=sys.stderr)
    if "project" in a.parts:
        small, big = a.project_sizes
        for n, batch in ((small, False), (small, True), (big, True)):
            ms, grown = project_saves(os.path.join(a.work, "project_saves"), n, batch)
            key = f"project_save_ms_{n}" + ("_batched" if batch else "_index_each_save")
            result[key], result[key.replace("_save_ms_", "_save_rss_growth_mb_")] = ms, grown
            print(f"project of {n}: {ms} ms per record ({'batched' if batch else 'index at each save'}), "
                  f"RSS +{grown} MB", file=sys.stderr)

    if "train" in a.parts and a.train_sizes:
        from benchmarks.train_scaling import augmented_runs

        result["train"] = augmented_runs(a.train_sizes, a.exact_up_to)
    result["load_average_start"] = [round(x, 2) for x in load_start]
    result["nice"] = os.nice(0)
    result["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
    remove_snapshot(a.work)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
