"""Issue 17 (6): the live dock's weights at narrow widths - each name with its own value, names
never running together ("neutralmouth") and no line cut off; screenshots to /tmp/shots."""

import os
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("pytestqt")

from tests.animator.conftest import x_display_problem  # noqa: E402

if x_display_problem() and os.environ.get("QT_QPA_PLATFORM", "xcb").startswith("xcb"):
    os.environ["QT_QPA_PLATFORM"] = "offscreen"   # no X display: these widgets need no GL

from PySide6.QtCore import QRect  # noqa: E402
from PySide6.QtWidgets import QApplication  # noqa: E402

from animator.rig.actions import ACTION_LABELS, ACTIONS  # noqa: E402

SHOTS = os.environ.get("AAM_SHOTS", "/tmp/shots")
WEIGHTS = np.array([0.12, 0.61, 0.0, 0.05, 0.05, 0.07, 0.31])[: len(ACTIONS)]


def _result(weights=WEIGHTS, lost=None):
    return SimpleNamespace(weights=None if weights is None else SimpleNamespace(weights=weights), lost_reason=lost)


def _check_layout(grid):
    """Every name and value inside the grid, no two overlapping, each value right of its name."""
    QApplication.processEvents()
    inside = QRect(0, 0, grid.width(), grid.height())
    rects = []
    for a, b in zip(grid.name_labels, grid.value_labels):
        ra, rb = a.geometry(), b.geometry()
        assert inside.contains(ra) and inside.contains(rb), (a.text(), ra, rb, inside)
        # the text fits its cell (a name that would not is elided, never cut mid-letter)
        assert a.fontMetrics().horizontalAdvance(a.text()) <= ra.width(), a.text()
        assert b.fontMetrics().horizontalAdvance(b.text()) <= rb.width(), b.text()
        assert ra.height() >= a.fontMetrics().height() and rb.height() >= b.fontMetrics().height()
        assert ra.right() < rb.left() and ra.top() == rb.top()
        rects += [ra, rb]
    for k, r in enumerate(rects):
        assert not any(r.intersects(o) for o in rects[k + 1:]), r


def _shot(widget, name):
    os.makedirs(SHOTS, exist_ok=True)
    QApplication.processEvents()
    img = widget.grab()
    assert not img.isNull()
    img.save(os.path.join(SHOTS, name))


@pytest.fixture
def panel(qtbot):
    from animator.ui.live_dock import LivePanel

    p = LivePanel()
    p.show_error_dialogs = False
    qtbot.addWidget(p)
    p.show()
    qtbot.waitExposed(p)
    return p


def test_weights_at_the_narrowest_dock(panel, qtbot):
    panel.resize(panel.minimumSizeHint().width(), 700)  # as narrow as the dock can be forced
    panel._show_controls(_result())
    g = panel.weights_grid
    _check_layout(g)
    # every name whole, each with its own value, the largest highlighted
    assert [a.text() for a in g.name_labels] == [ACTION_LABELS[a] for a in ACTIONS]
    assert [b.text() for b in g.value_labels] == [f"{w:.2f}" for w in WEIGHTS]
    assert g.top == int(np.argmax(WEIGHTS)) and "Mouth opened 0.61" in g.text()
    _shot(panel, "dock_weights_narrow.png")
    # wide: more pairs side by side, fewer rows, still every name whole
    panel.resize(900, 700)
    QApplication.processEvents()
    assert g.columns > 2 and g.height() < 4 * g.fontMetrics().height()
    _check_layout(g)
    _shot(panel, "dock_weights_wide.png")


@pytest.mark.parametrize("width", [120, 170, 240])
def test_weights_grid_squeezed(qtbot, width):
    """Squeezed below one full pair (a narrower dock in a future layout): names elided with the full
    name in the tooltip, one pair per row, every row shown."""
    from animator.ui.live_dock import WeightsGrid

    names = [ACTION_LABELS[a] for a in ACTIONS]
    g = WeightsGrid(names)
    qtbot.addWidget(g)
    g.resize(width, 10)
    g.show()
    qtbot.waitExposed(g)
    g.set_weights(WEIGHTS)
    QApplication.processEvents()
    assert g.columns == 1
    assert g.height() >= len(names) * g.fontMetrics().height()
    _check_layout(g)
    for a, n in zip(g.name_labels, names):
        assert a.toolTip() == n
        assert a.text() == n or (a.text().endswith("…") and n.startswith(a.text()[:-1]))
    if width == 120:
        assert any(a.text() != n for a, n in zip(g.name_labels, names))
        _shot(g, "dock_weights_squeezed_120.png")


def test_no_face_says_why_and_clears_the_values(panel):
    panel._show_controls(_result())
    panel._show_controls(_result(weights=None, lost="face lost"))
    g = panel.weights_grid
    assert panel.weights_label.isVisible() and panel.weights_label.text() == "no face: face lost"
    assert all(b.text() == "–" for b in g.value_labels) and g.top == -1
    panel._show_controls(_result())
    assert not panel.weights_label.isVisible() and g.value_labels[1].text() == "0.61"
