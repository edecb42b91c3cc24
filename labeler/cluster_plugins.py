"""Dask worker plugins of :mod:`labeler.cluster` (imported only where Dask is installed).

:class:`PinThreads` pins each worker to one BLAS and one OpenCV thread; :class:`ModelShipment`
carries a ``.aam`` model's bytes (never a model object) to every worker that joins the cluster.
"""

from distributed import WorkerPlugin

from .worker_state import pin_threads, register_model_bytes


class PinThreads(WorkerPlugin):
    """One BLAS/OpenMP thread and one OpenCV thread in every worker (:func:`labeler.worker_state.pin_threads`)."""

    def setup(self, worker):
        """Pin the worker process's threads."""
        pin_threads()


class ModelShipment(WorkerPlugin):
    """A model's file bytes, registered in each worker under their SHA-256 digest.

    Parameters
    ----------
    digest : str
        :func:`labeler.cluster.model_digest` of ``data``.
    data : bytes
        The ``.aam`` file's content; the worker parses it on its first task
        (:func:`labeler.worker_state.shipped_model`).
    """

    def __init__(self, digest, data):
        self.digest, self.data = str(digest), bytes(data)

    def setup(self, worker):
        """Keep the bytes in the worker process."""
        register_model_bytes(self.digest, self.data)
