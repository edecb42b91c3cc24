"""Python's cyclic garbage collector runs in the GUI thread only, once the window exists or a GUI
component starts a thread of its own (each such start calls :func:`install`).

The collector runs in whichever thread happens to allocate when a generation fills up. When a
worker thread (training, the skin-LUT bake, the head conversion, a placement) triggers it and the
garbage holds Qt objects (widgets of a closed dialog or window, pyqtgraph items in reference
cycles), the worker destroys them: ``QObject::~QObject`` takes Qt's connection lock and then
waits for the GIL (a PySide override lookup), while the GUI thread, holding the GIL, waits for
that lock to delete its own objects. Both wait forever: the window freezes. Seen in the test
suite as a window that hung while being built, with the LUT-bake thread inside ``gc_collect_main``
(``py-spy dump --native``).

:func:`install` turns automatic collection off and collects on a timer in the GUI thread instead
(the pattern of ``pyqtgraph.util.garbage_collector``), by the interpreter's own thresholds.
Reference counting still frees everything not in a cycle at once, in any thread.
"""

import gc

from PySide6.QtCore import QCoreApplication, QTimer

#: how often the GUI thread looks at the collector's counts (ms)
INTERVAL_MS = 500

_timer = None


def _collect():
    t0, t1, t2 = gc.get_threshold()
    c0, c1, c2 = gc.get_count()
    if c0 > t0:
        gen = 2 if (c1 > t1 and c2 > t2) else 1 if c1 > t1 else 0
        gc.collect(gen)


def install():
    """Collect garbage only in the GUI thread from now on (idempotent; needs a QApplication).

    Returns
    -------
    QTimer
        The timer that collects (a child of the application).
    """
    global _timer
    app = QCoreApplication.instance()
    if app is None:
        raise RuntimeError("gui_gc.install() needs a QApplication")
    if _timer is None:
        _timer = QTimer(app)
        _timer.setInterval(INTERVAL_MS)
        _timer.timeout.connect(_collect)
        _timer.start()
    gc.disable()
    return _timer


def installed():
    """Whether :func:`install` has run in this process."""
    return _timer is not None
