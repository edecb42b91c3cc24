"""Runs past one machine: the Dask client, the model shipped once to each worker, and the task runner (no Qt).

``fit``, ``evaluate``, ``animate`` and ``annotate`` take ``--workers N`` (a local Dask cluster of
N worker processes, one thread each, BLAS and OpenCV pinned to one thread) or ``--scheduler
tcp://HOST:PORT`` (an existing cluster: SSH, Kubernetes, dask-jobqueue). Without either the
same tasks run in this process, one after the other, and Dask is not imported at all.

What travels
------------
* The ``.aam`` model travels once, as its bytes, in a worker plugin (:class:`ModelShipment`
  via :func:`ship_model`): the scheduler keeps it and hands it to every worker that joins,
  including one a nanny restarted after a crash. Each worker parses it once
  (:func:`aam.model_io.load_aam_bytes`, no pickle) on its first task and keeps it
  (:func:`shipped_model`).
* A task carries file paths and a few settings; it returns plain data (lists, numbers,
  strings), never a model object.

The runner (:func:`run_tasks`)
------------------------------
On a cluster one Dask task runs a *chunk* of jobs (:func:`run_chunk`): every task costs the
client (which, with a local cluster, is also the scheduler) a submit, the scheduler's
transitions and the gathering of its result, about 20 ms of CPU on this 2-core machine, as much
as a tenth of an image's detection and fit; a chunk shares that among its jobs. The chunk size
follows the measured throughput (:class:`ChunkSizer`: about :data:`TASK_SECONDS` of work per
task; one job per task until the first results came back). Chunks are submitted in a sliding
window (at most ``window`` tasks in flight, through :class:`distributed.as_completed`), so the
client holds a bounded number of futures and results whatever the size of the collection; each
job's result is handed to the caller's ``handle`` as its chunk completes (the caller writes it
atomically and journals it), then ``after`` is called once for the chunk (e.g. one journal flush)
and the results are dropped. A chunk whose worker died is re-run by Dask on another worker (the
scheduler's ``allowed-failures``); one that killed workers every time
(:class:`distributed.KilledWorker`, e.g. an image that crashes a decoder) is split into one task
per job, and a single job that kills its workers every time is reported as that input's failure
while the run goes on. Any other exception raised inside a task is a bug and stops the run with
that exception.

Code that starts a :class:`distributed.LocalCluster` must live in an importable module (the
workers are spawned processes that import it): this one.
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import logging
import math
import os
import time

from aam.errors import ClusterError

from .worker_state import (PIN_ENV, opencv_threads, pin_threads, register_model_bytes,  # noqa: F401 (re-exported)
                           shipped_model)

#: Message batches Dask's connections and scheduler keep for debugging (its default: 1000)
LOW_LEVEL_LOG_LENGTH = 50

#: Dask settings of a run (the client, and the local cluster's scheduler, nannies and workers, which
#: inherit them): Dask's periodic bookkeeping is slowed down. With its defaults an idle 2-worker local
#: cluster cost this machine 130-150 ms of CPU per second (the client process, which holds the
#: scheduler and the nannies, 50-60; each worker 40), 7 % of its two cores taken from the
#: workers' fitting; with these 20 (11 and 4-5). Each setting only feeds diagnostics or balances
#: work that the sliding window already balances:
#:
#: * ``admin.tick.interval`` (20 ms): the event-loop lag probe behind "event loop unresponsive" warnings;
#: * ``admin.system-monitor.interval`` (500 ms): psutil samples for the dashboard's graphs;
#: * ``admin.system-monitor.gil.enabled``: the GIL-contention sampler;
#: * ``worker.profile.enabled``: each worker's statistical profiler (a stack sample every 10 ms);
#: * ``worker.memory.monitor-interval`` (100 ms): how often a nanny checks its worker's memory
#:   limit (still once a second);
#: * ``scheduler.work-stealing``: moves queued tasks between workers every 100 ms; the runner keeps
#:   only a small window of tasks in flight, which the scheduler hands to whichever worker is free.
QUIET_DASK = {"distributed.admin.tick.interval": "1s",
              "distributed.admin.system-monitor.interval": "5s",
              "distributed.admin.system-monitor.gil.enabled": False,
              "distributed.worker.profile.enabled": False,
              "distributed.worker.memory.monitor-interval": "1s",
              "distributed.scheduler.work-stealing": False}

#: Tasks between two clearings of Dask's key cache (see :func:`run_tasks`)
KEY_CACHE_EVERY = 5000

#: Tasks in flight per worker thread in the sliding window
WINDOW_PER_THREAD = 4

#: Seconds of work one cluster task aims at (:class:`ChunkSizer`)
TASK_SECONDS = 1.0

#: Most jobs in one cluster task
MAX_CHUNK = 64



# ============================================================================ Dask itself


def require_distributed():
    """Import :mod:`distributed` (Dask's scheduler), or explain how to install it.

    Returns
    -------
    module
        :mod:`distributed`.

    Raises
    ------
    ClusterError
        Dask is not installed.
    """
    try:
        import distributed
    except ModuleNotFoundError as e:
        if e.name not in ("distributed", "dask") and not (e.name or "").startswith(("dask.", "distributed.")):
            raise
        raise ClusterError("--workers and --scheduler need Dask, which is not installed: "
                           "pip install 'aam-workbench[cluster]' (installs dask[distributed])") from None
    return distributed


def add_cluster_arguments(parser):
    """Add ``--workers N`` and ``--scheduler ADDRESS`` to an :mod:`argparse` (sub-)parser."""
    g = parser.add_argument_group("cluster (optional; needs aam-workbench[cluster])")
    g.add_argument("--workers", type=int, metavar="N",
                   help="run on a local Dask cluster of N worker processes (one thread each)")
    g.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="run on an existing Dask cluster, through its scheduler at this address")
    return g


def cluster_requested(args):
    """Whether ``args`` (parsed with :func:`add_cluster_arguments`) asks for a cluster.

    Raises
    ------
    ClusterError
        Both options, or a worker count below 1.
    """
    workers, scheduler = getattr(args, "workers", None), getattr(args, "scheduler", None)
    if workers is not None and scheduler:
        raise ClusterError("give --workers (a local cluster) or --scheduler (an existing one), not both")
    if workers is not None and workers < 1:
        raise ClusterError(f"--workers must be at least 1, got {workers}")
    return workers is not None or bool(scheduler)


@contextlib.contextmanager
def open_client(workers=None, scheduler=None, timeout=30):
    """A Dask client on a new local cluster (``workers``) or an existing one (``scheduler``).

    The local cluster's workers are separate processes with one thread each, started with
    :data:`PIN_ENV` and pinned by :func:`pin_threads` (on an existing cluster too); the cluster
    is closed when the ``with`` block ends, an existing one is left running.

    Parameters
    ----------
    workers : int, optional
        Worker processes of a local cluster.
    scheduler : str, optional
        Address of an existing scheduler (``tcp://host:8786``).
    timeout : float
        Seconds to wait for the scheduler.

    Yields
    ------
    distributed.Client

    Raises
    ------
    ClusterError
        Dask is missing, neither or both settings are given, or the scheduler cannot be reached.
    """
    distributed = require_distributed()
    from .cluster_plugins import PinThreads

    if (workers is None) == (not scheduler):
        raise ClusterError("open_client needs either a worker count or a scheduler address")
    import dask

    cluster = None
    with contextlib.ExitStack() as stack:
        # Dask keeps the last `low-level-log-length` message batches of each connection for its
        # developers (1000 by default); the scheduler of a local cluster lives in this process, so at
        # 10^5 tasks those logs would be most of the client's memory
        stack.enter_context(dask.config.set({"distributed.admin.low-level-log-length": LOW_LEVEL_LOG_LENGTH,
                                             **QUIET_DASK}))
        if scheduler:
            try:
                client = distributed.Client(scheduler, timeout=timeout)
            except (OSError, TimeoutError, ValueError) as e:
                raise ClusterError(f"--scheduler {scheduler}: cannot connect to a Dask scheduler ({e})") from None
        else:
            if workers < 1:
                raise ClusterError(f"--workers must be at least 1, got {workers}")
            cluster = distributed.LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True,
                                               dashboard_address=None, env=dict(PIN_ENV),
                                               silence_logs=logging.ERROR)
            stack.callback(cluster.close)
            client = distributed.Client(cluster)
        stack.callback(client.close)
        client.register_plugin(PinThreads(), name="aam-workbench-pin-threads")
        yield client


# ============================================================================ the model, once per worker


def model_digest(data):
    """SHA-256 (hex) of a model file's bytes: the key a shipped model is known by."""
    return hashlib.sha256(data).hexdigest()


def ship_model(client, data):
    """Send a model's bytes once: to every worker of ``client`` (None: this process); returns its digest.

    On a cluster the bytes travel in a :class:`~labeler.cluster_plugins.ModelShipment` worker
    plugin, so workers that join later (or come back after a crash) get them too.
    """
    digest = model_digest(data)
    if client is None:
        register_model_bytes(digest, data)
    else:
        from .cluster_plugins import ModelShipment

        client.register_plugin(ModelShipment(digest, data), name=f"aam-workbench-model-{digest[:16]}")
    return digest


# ============================================================================ the runner


class ChunkSizer:
    """Jobs per cluster task, from the throughput measured so far: about ``seconds`` of work per task.

    Parameters
    ----------
    seconds : float
        Work per task to aim at (:data:`TASK_SECONDS`).
    most : int
        Upper bound (:data:`MAX_CHUNK`).
    fixed : int, optional
        Always this many jobs per task instead.
    """

    def __init__(self, seconds=TASK_SECONDS, most=MAX_CHUNK, fixed=None):
        if fixed is not None and int(fixed) < 1:
            raise ClusterError(f"jobs per task must be at least 1, got {fixed}")
        self.seconds, self.most, self.fixed = float(seconds), int(most), fixed
        self.jobs = 0
        self.busy_s = 0.0

    def measured(self, n_jobs, seconds):
        """Record that a task of ``n_jobs`` jobs ran ``seconds`` on its worker."""
        self.jobs += int(n_jobs)
        self.busy_s += float(seconds)

    def size(self):
        """Jobs for the next task: one until something was measured, then ``seconds`` over the mean job time."""
        if self.fixed is not None:
            return int(self.fixed)
        if self.jobs == 0:
            return 1
        per_job = self.busy_s / self.jobs
        if per_job <= 0:
            return self.most
        return max(1, min(self.most, int(math.floor(self.seconds / per_job + 0.5))))


def run_chunk(func, jobs):
    """A cluster task: ``func(job)`` for each job of a chunk, in order.

    Returns
    -------
    tuple
        ``(results, seconds)``: the list of results and the seconds the chunk took on this worker
        (what :class:`ChunkSizer` sizes the next chunks from).
    """
    t = time.perf_counter()
    out = [func(job) for job in jobs]
    return out, time.perf_counter() - t


def default_window(client):
    """Tasks in flight: :data:`WINDOW_PER_THREAD` per worker thread of the cluster (at least 8)."""
    if client is None:
        return 1
    threads = sum(client.nthreads().values())
    return max(8, WINDOW_PER_THREAD * max(threads, 1))


def run_tasks(func, jobs, handle, client=None, window=None, label="task", chunk=None, after=None):
    """Run ``func(job)`` for every job, in this process or on a cluster; ``handle`` each result as it comes.

    Parameters
    ----------
    func : callable
        A module-level function (importable on the workers) taking one job (plain data) and
        returning plain data.
    jobs : iterable of (tag, job)
        Consumed lazily: only ``window`` tasks are submitted ahead of the results.
    handle : callable
        ``handle(tag, job, result, error)`` on the client, once per job, in completion order
        (the jobs of one chunk in their order): ``error`` is None, or a message when the job
        could not run (its workers died every time).
    client : distributed.Client, optional
        None runs every job here, in order, with OpenCV at one thread as on a worker
        (:func:`~labeler.worker_state.opencv_threads`; restored afterwards), so that the results
        are bit-identical to a cluster run's.
    window : int, optional
        Most tasks in flight (default :func:`default_window`).
    label : str
        Prefix of the tasks' keys (the scheduler's logs and dashboard show them).
    chunk : int, optional
        Jobs per cluster task; default: sized from the throughput (:class:`ChunkSizer`).
    after : callable, optional
        Called with no argument after the results of each task (each job, in this process) were
        handled: e.g. to flush a journal once per chunk.

    Returns
    -------
    int
        Jobs run.
    """
    n = 0
    if client is None:
        with opencv_threads(1):
            for tag, job in jobs:
                handle(tag, job, func(job), None)
                n += 1
                if after is not None:
                    after()
        return n
    distributed = require_distributed()
    from dask.utils import key_split

    window = int(window or default_window(client))
    sizer = ChunkSizer(fixed=chunk)
    it = iter(jobs)
    singles = []  # (tag, job) of a chunk that killed its workers, to run one per task
    group = f"{label}-{os.urandom(6).hex()}"  # one task group per run: the scheduler keeps per-group state
    pending = distributed.as_completed()
    meta = {}  # future key -> [(tag, job), ...], at most `window` entries
    tasks = 0

    def take(count):
        if singles:
            return [singles.pop()]
        return list(itertools.islice(it, count))

    def submit(count):
        """Submit up to ``count`` more tasks in one message to the scheduler; False when no job is left."""
        nonlocal n, tasks
        chunks = []
        for _ in range(count):
            c = take(sizer.size())
            if not c:
                break
            chunks.append(c)
        if not chunks:
            return False
        futs = client.map(run_chunk, [func] * len(chunks), [[job for _, job in c] for c in chunks],
                          key=[(group, tasks + j) for j in range(len(chunks))], pure=False)
        for fut, c in zip(futs, chunks):
            meta[fut.key] = c
            pending.add(fut)
        tasks += len(chunks)
        n += sum(len(c) for c in chunks)
        return True

    more = submit(window)
    done_tasks = 0
    for fut in pending:
        batch = meta.pop(fut.key)
        if fut.status == "cancelled":
            raise ClusterError(f"the cluster cancelled the task of {batch[0][0]} (scheduler restarted or shut down)")
        if fut.status == "error":
            exc = fut.exception()
            if not isinstance(exc, distributed.KilledWorker):
                fut.result()  # a bug in the task: raise it here with its remote traceback
            if len(batch) > 1:  # one of its jobs may be the culprit: run each alone
                singles.extend(reversed(batch))
                n -= len(batch)
                more = True
            else:
                tag, job = batch[0]
                handle(tag, job, None, f"the task killed its worker every time it ran ({exc})")
        else:
            results, seconds = fut.result()
            sizer.measured(len(batch), seconds)
            for (tag, job), result in zip(batch, results):
                handle(tag, job, result, None)
            del results
        if after is not None:
            after()
        fut.release()
        del fut
        done_tasks += 1
        if more and len(meta) <= window // 2:  # refill half a window at a time: fewer, larger messages
            more = submit(window - len(meta))
        if done_tasks % KEY_CACHE_EVERY == 0:
            # dask.utils.key_split memoises up to 100,000 task keys (a pure speed-up); with a local
            # cluster its scheduler runs in this process, so 10^5 tasks would grow it all run long
            key_split.cache_clear()
    return n
