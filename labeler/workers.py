"""Background work for the GUI: run a function in a QThread with progress, cancel and error signals.

The function receives a ``progress(done, total, message)`` callback (the workbench convention);
calling it after :meth:`Task.cancel` raises :class:`Cancelled` inside the worker, so any long
function that reports progress is cancellable without knowing about Qt. Reports reach the GUI
as the ``progress`` signal at most every :data:`PROGRESS_INTERVAL_S` (the first and the final
one always), so a function reporting per item does not keep the GUI thread busy. Exceptions
never escape the thread: they arrive as the ``failed`` signal with a readable message.

Examples
--------
>>> task = run_task(train_aam, images, shapes, template)        # doctest: +SKIP
>>> task.progress.connect(bar.update); task.finished.connect(use_model); task.failed.connect(show_error)
"""

import threading
import time
import traceback

from PySide6.QtCore import QObject, QThread, Signal, Slot

from animator.ui import gui_gc


class Cancelled(Exception):
    """Raised inside a worker's progress callback after the task was cancelled."""


#: at most one progress signal per this many seconds reaches the GUI (the first and the last
#: report always do); every report still checks for a cancel
PROGRESS_INTERVAL_S = 0.05


class _Worker(QObject):
    progress = Signal(int, int, str)
    done = Signal(object)
    failed = Signal(str, str)
    cancelled = Signal()

    def __init__(self, fn, args, kwargs, cancel_event, min_interval=PROGRESS_INTERVAL_S):
        super().__init__()
        self.fn, self.args, self.kwargs = fn, args, kwargs
        self.cancel_event = cancel_event
        self.min_interval = float(min_interval)
        self._last_emit = None

    def _progress(self, done, total, message=""):
        if self.cancel_event.is_set():
            raise Cancelled()
        # a report per image of a large training would keep the GUI thread busy repainting the bar
        # and take the GIL from the worker; the GUI needs a few updates a second
        now = time.monotonic()
        if self._last_emit is None or done >= total or now - self._last_emit >= self.min_interval:
            self._last_emit = now
            self.progress.emit(int(done), int(total), str(message))

    @Slot()
    def run(self):
        try:
            kw = dict(self.kwargs)
            kw["progress"] = self._progress
            result = self.fn(*self.args, **kw)
        except Cancelled:
            self.cancelled.emit()
        except BaseException as e:  # noqa: BLE001 - everything must reach the GUI as a message
            if self.cancel_event.is_set():
                self.cancelled.emit()
            else:
                self.failed.emit(f"{type(e).__name__}: {e}", traceback.format_exc())
        else:
            if self.cancel_event.is_set():
                self.cancelled.emit()
            else:
                self.done.emit(result)
        finally:
            # end the thread's event loop from here: a GUI thread blocked in Task.wait() (shutdown)
            # cannot run the queued slot that would quit it
            self.thread().quit()


class Task(QObject):
    """A function running in its own thread.

    Signals
    -------
    progress(int, int, str)
        ``done, total, message`` from the function's progress callback.
    finished(object)
        The return value.
    failed(str, str)
        Error message and traceback.
    cancelled()
        The task stopped after :meth:`cancel`.
    ended()
        Emitted last, whatever the outcome (the thread is finishing).
    """

    progress = Signal(int, int, str)
    finished = Signal(object)
    failed = Signal(str, str)
    cancelled = Signal()
    ended = Signal()

    _live = set()  # keeps running tasks alive until their thread ends

    def __init__(self, fn, *args, parent=None, **kwargs):
        super().__init__(parent)
        self._cancel = threading.Event()
        self.thread = QThread()
        self.worker = _Worker(fn, args, kwargs, self._cancel)
        self.worker.moveToThread(self.thread)
        self.thread.started.connect(self.worker.run)
        self.worker.progress.connect(self.progress)
        self.worker.done.connect(self._on_done)
        self.worker.failed.connect(self._on_failed)
        self.worker.cancelled.connect(self._on_cancelled)
        self.thread.finished.connect(self._on_thread_finished)
        self.running = False
        self.outcome = None

    def start(self):
        """Start the thread; returns ``self``."""
        gui_gc.install()  # a collection in the worker could destroy Qt objects and deadlock
        Task._live.add(self)
        self.running = True
        self.thread.start()
        return self

    def cancel(self):
        """Ask the function to stop at its next progress report."""
        self._cancel.set()

    @property
    def is_cancelled(self):
        """True once :meth:`cancel` was called."""
        return self._cancel.is_set()

    def wait(self, ms=None):
        """Block until the thread ends (tests and shutdown only); True when it ended."""
        ok = self.thread.wait() if ms is None else self.thread.wait(ms)
        if ok:
            self.running = False
        return ok

    def _end(self, outcome):
        self.outcome = outcome
        self.thread.quit()

    def _on_done(self, result):
        self._end("finished")
        self.finished.emit(result)

    def _on_failed(self, msg, tb):
        self._end("failed")
        self.failed.emit(msg, tb)

    def _on_cancelled(self):
        self._end("cancelled")
        self.cancelled.emit()

    def _on_thread_finished(self):
        self.running = False
        self.ended.emit()
        Task._live.discard(self)


def run_task(fn, *args, parent=None, **kwargs):
    """Create and start a :class:`Task` running ``fn(*args, progress=..., **kwargs)``."""
    return Task(fn, *args, parent=parent, **kwargs).start()


def guarded(title):
    """Decorate a widget method so an exception becomes ``self.report_error(title, exc)``, never a crash.

    Qt slots that raise abort the application under PySide6's default hook; every slot that
    touches files or models goes through this.
    """
    import functools

    def deco(fn):
        @functools.wraps(fn)
        def wrapper(self, *args, **kwargs):
            try:
                return fn(self, *args, **kwargs)
            except Exception as e:  # noqa: BLE001
                self.report_error(title, e)
                return None
        return wrapper
    return deco
