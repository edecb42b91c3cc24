"""Worker tasks: progress reaches the GUI a few times a second, cancel is checked at every report."""

import threading

import pytest

pytest.importorskip("pytestqt")

from labeler.workers import Cancelled, Task, _Worker  # noqa: E402


def _worker(interval):
    w = _Worker(None, (), {}, threading.Event(), min_interval=interval)
    got = []
    w.progress.connect(lambda d, t, m: got.append((d, t, m)))
    return w, got


def test_progress_is_throttled_but_first_and_last_arrive():
    w, got = _worker(3600.0)
    for k in range(500):
        w._progress(k, 500, f"item {k}")
    w._progress(500, 500, "done")
    assert got == [(0, 500, "item 0"), (500, 500, "done")]


def test_progress_unthrottled_delivers_every_report():
    w, got = _worker(0.0)
    for k in range(1, 51):
        w._progress(k, 50, "x")
    assert [d for d, _, _ in got] == list(range(1, 51))


def test_cancel_is_checked_at_every_report_even_when_throttled():
    w, got = _worker(3600.0)
    w._progress(0, 10)
    w.cancel_event.set()
    with pytest.raises(Cancelled):
        w._progress(1, 10)   # would not have been emitted anyway
    assert got == [(0, 10, "")]


def test_task_reports_result_progress_and_failure(qtbot):
    def work(n, progress=None):
        for k in range(n + 1):
            progress(k, n, f"{k}")
        return n * 2

    t = Task(work, 20)
    seen = []
    t.progress.connect(lambda d, tot, m: seen.append(d))
    with qtbot.waitSignal(t.finished, timeout=10000) as b:
        t.start()
    assert b.args == [40] and seen[0] == 0 and seen[-1] == 20
    qtbot.waitUntil(lambda: not t.running, timeout=5000)
    assert t.outcome == "finished"

    def broken(progress=None):
        raise ValueError("bad input file x.pts")

    t2 = Task(broken)
    with qtbot.waitSignal(t2.failed, timeout=10000) as b:
        t2.start()
    assert b.args[0] == "ValueError: bad input file x.pts" and "Traceback" in b.args[1]
    qtbot.waitUntil(lambda: not t2.running, timeout=5000)
