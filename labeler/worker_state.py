"""What each worker process keeps (no Dask import): the shipped model's bytes and parsed model, thread pinning.

:mod:`labeler.cluster_plugins` fills it on every Dask worker; a run without a cluster fills it in
the client's own process (:func:`labeler.cluster.ship_model`), and the tasks of
:mod:`labeler.batch` read it through :func:`shipped_model`.
"""

import contextlib
import os
import threading

from aam.errors import ClusterError

#: Environment each worker runs with: one BLAS/OpenMP thread (a worker is one task at a time;
#: per-frame fitting is many small products where more threads only contend)
PIN_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
           "VECLIB_MAXIMUM_THREADS": "1", "NUMEXPR_NUM_THREADS": "1"}

_MODEL_BYTES = {}  # sha256 -> bytes of a shipped .aam (this process: a worker, or the client running serially)
_MODELS = {}  # sha256 -> aam.model.AAM parsed from those bytes
_LOCK = threading.Lock()


def pin_threads():
    """Pin this process to one BLAS/OpenMP and one OpenCV thread (what every worker does first)."""
    os.environ.update(PIN_ENV)  # for processes the worker starts; a nanny already spawns it with these
    import cv2

    cv2.setNumThreads(1)
    try:  # a worker started without a nanny has its BLAS pools sized already: shrink them now
        from threadpoolctl import threadpool_limits
    except ModuleNotFoundError as e:
        if e.name != "threadpoolctl":
            raise
        return
    threadpool_limits(limits=1)


@contextlib.contextmanager
def opencv_threads(n):
    """Run the ``with`` block with OpenCV's thread pool at ``n`` threads, then restore its size.

    A serial run (:func:`labeler.cluster.run_tasks` without a cluster) runs its tasks inside
    ``opencv_threads(1)``: the same OpenCV threading as every worker. This is what makes a serial
    run's output bit-identical to a cluster run's: with OpenCV 5.1, ``cv2.warpAffine`` on a float32
    image (``INTER_LINEAR``, as :func:`aam.canvas.extract_canvas` samples the fitting canvas)
    gives, for the same input, a pixel 1 ulp apart with one thread and with two or more, which
    the iterative fit then carries into the 8th significant digit of the landmarks.

    Parameters
    ----------
    n : int
        Threads for the block.

    Yields
    ------
    int
        The thread count the block ran with (``cv2.getNumThreads()``).
    """
    import cv2

    before = cv2.getNumThreads()
    cv2.setNumThreads(int(n))
    try:
        yield cv2.getNumThreads()
    finally:
        cv2.setNumThreads(before)


def register_model_bytes(digest, data):
    """Keep a model's bytes in this process under its digest (a worker plugin, or a serial run)."""
    with _LOCK:
        _MODEL_BYTES[digest] = bytes(data)


def shipped_model(digest):
    """The model with this digest, parsed once per process from its shipped bytes.

    Raises
    ------
    ClusterError
        No model with this digest was shipped to this process.
    """
    model = _MODELS.get(digest)
    if model is not None:
        return model
    from aam.model_io import load_aam_bytes

    with _LOCK:
        model = _MODELS.get(digest)
        if model is None:
            data = _MODEL_BYTES.get(digest)
            if data is None:
                raise ClusterError(f"model {digest[:12]} was not shipped to this worker")
            model = _MODELS[digest] = load_aam_bytes(data, name=f"model {digest[:12]}")
    return model
