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
Tasks are submitted in a sliding window (at most ``window`` in flight, through
:class:`distributed.as_completed`), so the client holds a bounded number of futures and results
whatever the size of the collection; each result is handed to the caller's ``handle`` as it
completes (the caller writes it atomically and journals it) and then dropped. A task whose
worker died is re-run by Dask on another worker (the scheduler's ``allowed-failures``); one that
killed workers every time (:class:`distributed.KilledWorker`, e.g. an image that crashes a
decoder) is reported as that input's failure and the run goes on. Any other exception raised
inside a task is a bug and stops the run with that exception.

Code that starts a :class:`distributed.LocalCluster` must live in an importable module (the
workers are spawned processes that import it): this one.
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import logging
import os

from aam.errors import ClusterError

from .worker_state import (PIN_ENV, opencv_threads, pin_threads, register_model_bytes,  # noqa: F401 (re-exported)
                           shipped_model)

#: Message batches Dask's connections and scheduler keep for debugging (its default: 1000)
LOW_LEVEL_LOG_LENGTH = 50

#: Tasks between two clearings of Dask's key cache (see :func:`run_tasks`)
KEY_CACHE_EVERY = 5000

#: Tasks in flight per worker thread in the sliding window
WINDOW_PER_THREAD = 4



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
        stack.enter_context(dask.config.set({"distributed.admin.low-level-log-length": LOW_LEVEL_LOG_LENGTH}))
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


def default_window(client):
    """Tasks in flight: :data:`WINDOW_PER_THREAD` per worker thread of the cluster (at least 8)."""
    if client is None:
        return 1
    threads = sum(client.nthreads().values())
    return max(8, WINDOW_PER_THREAD * max(threads, 1))


def run_tasks(func, jobs, handle, client=None, window=None, label="task"):
    """Run ``func(job)`` for every job, in this process or on a cluster; ``handle`` each result as it comes.

    Parameters
    ----------
    func : callable
        A module-level function (importable on the workers) taking one job (plain data) and
        returning plain data.
    jobs : iterable of (tag, job)
        Consumed lazily: only ``window`` jobs are submitted ahead of the results.
    handle : callable
        ``handle(tag, job, result, error)`` on the client, once per job, in completion order:
        ``error`` is None, or a message when the task could not run (its workers died every time).
    client : distributed.Client, optional
        None runs every job here, in order, with OpenCV at one thread as on a worker
        (:func:`~labeler.worker_state.opencv_threads`; restored afterwards), so that the results
        are bit-identical to a cluster run's.
    window : int, optional
        Most tasks in flight (default :func:`default_window`).
    label : str
        Prefix of the tasks' keys (the scheduler's logs and dashboard show them).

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
        return n
    distributed = require_distributed()
    from dask.utils import key_split

    window = int(window or default_window(client))
    it = iter(jobs)
    group = f"{label}-{os.urandom(6).hex()}"  # one task group per run: the scheduler keeps per-group state
    pending = distributed.as_completed()
    meta = {}  # future key -> (tag, job), at most `window` entries

    def submit(count):
        """Submit up to ``count`` more jobs in one message to the scheduler; False when none are left."""
        nonlocal n
        batch = list(itertools.islice(it, count))
        if not batch:
            return False
        futs = client.map(func, [job for _, job in batch], key=[(group, n + j) for j in range(len(batch))],
                          pure=False)
        for fut, (tag, job) in zip(futs, batch):
            meta[fut.key] = (tag, job)
            pending.add(fut)
        n += len(batch)
        return True

    more = submit(window)
    for fut in pending:
        tag, job = meta.pop(fut.key)
        if fut.status == "cancelled":
            raise ClusterError(f"the cluster cancelled the task of {tag} (scheduler restarted or shut down)")
        if fut.status == "error":
            exc = fut.exception()
            if isinstance(exc, distributed.KilledWorker):
                handle(tag, job, None, f"the task killed its worker every time it ran ({exc})")
            else:
                fut.result()  # a bug in the task: raise it here with its remote traceback
        else:
            handle(tag, job, fut.result(), None)
        fut.release()
        del fut
        if more and len(meta) <= window // 2:  # refill half a window at a time: fewer, larger messages
            more = submit(window - len(meta))
            done = n - len(meta)
            if done // KEY_CACHE_EVERY != (done - window) // KEY_CACHE_EVERY:
                # dask.utils.key_split memoises up to 100,000 task keys (a pure speed-up); with a local
                # cluster its scheduler runs in this process, so 10^5 tasks would grow it all run long
                key_split.cache_clear()
    return n
