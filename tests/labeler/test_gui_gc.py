"""Garbage collection stays in the GUI thread once the main window exists or a GUI worker
thread starts (animator.ui.gui_gc)."""

import gc
import threading

import pytest

pytest.importorskip("pytestqt")

from animator.ui import gui_gc  # noqa: E402


class _Node:
    pass


def _cyclic_garbage_then_allocations(freed_in):
    """Leave one cycle whose finaliser records its thread, then allocate past the collector's
    threshold: with automatic collection on, this thread would collect it."""
    class Tracked(_Node):
        def __del__(self):
            freed_in.append(threading.current_thread().name)

    t = Tracked()
    t.me = t  # a cycle: only the collector frees it
    del t
    for _ in range(3 * gc.get_threshold()[0]):
        n = _Node()
        n.me = n


def test_a_worker_thread_never_collects_qt_garbage(qtbot, make_window):
    """Cyclic garbage made in a worker is left for the GUI thread's timer, which frees it."""
    make_window()
    assert gui_gc.installed() and not gc.isenabled()
    freed_in = []
    t = threading.Thread(target=_cyclic_garbage_then_allocations, args=(freed_in,), name="worker")
    t.start()
    t.join()
    assert freed_in == []  # the worker allocated past the threshold but did not collect
    qtbot.waitUntil(lambda: bool(freed_in), timeout=5000)
    assert freed_in == ["MainThread"]


def test_a_task_without_a_window_keeps_collection_in_the_gui_thread(qtbot):
    """A Train or Label tab on its own (no main window) starts workers too: starting one switches
    the collection to the GUI thread (a collection in the worker had frozen the Train tab's test)."""
    from labeler.workers import Task

    gc.enable()  # as in a process without a window
    freed_in = []
    task = Task(lambda progress: _cyclic_garbage_then_allocations(freed_in))
    with qtbot.waitSignal(task.ended, timeout=10000):
        task.start()
    assert not gc.isenabled()
    qtbot.waitUntil(lambda: bool(freed_in), timeout=5000)
    assert freed_in == ["MainThread"]
