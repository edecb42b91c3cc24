"""Garbage collection stays in the GUI thread once the main window exists (labeler.gui_gc)."""

import gc
import threading

import pytest

pytest.importorskip("pytestqt")

from labeler import gui_gc  # noqa: E402


def test_a_worker_thread_never_collects_qt_garbage(qtbot, make_window):
    """Cyclic garbage made in a worker is left for the GUI thread's timer, which frees it."""
    make_window()
    assert gui_gc.installed() and not gc.isenabled()

    class Node:
        pass

    freed_in = []

    class Tracked(Node):
        def __del__(self):
            freed_in.append(threading.current_thread().name)

    def work():
        t = Tracked()
        t.me = t  # a cycle: only the collector frees it
        del t
        for _ in range(3 * gc.get_threshold()[0]):  # enough allocations to trigger a collection
            n = Node()
            n.me = n

    t = threading.Thread(target=work, name="worker")
    t.start()
    t.join()
    assert freed_in == []  # the worker allocated past the threshold but did not collect
    qtbot.waitUntil(lambda: bool(freed_in), timeout=5000)
    assert freed_in == ["MainThread"]
