"""Qt fixtures for the labeler tests: offscreen platform (set before any Qt import), small projects."""

import os

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

from labeler.app import configure_surface_format  # noqa: E402

configure_surface_format()  # before pytest-qt creates the QApplication, as the app does

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from aam.imageio import save_image  # noqa: E402
from aam.templates import IMM73  # noqa: E402


def synthetic_face(w=320, h=240, seed=0):
    """A synthetic image (smooth gradient and a bright ellipse) - enough to edit and export."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    img = np.zeros((h, w, 3), np.uint8)
    base = 40 + 100 * xx / w + rng.normal(0, 3, (h, w))
    face = ((xx - w / 2) / (0.22 * w)) ** 2 + ((yy - h / 2) / (0.35 * h)) ** 2 < 1
    base[face] += 80
    for c in range(3):
        img[..., c] = np.clip(base + 10 * c, 0, 255)
    return img


def synthetic_shape(template, w=320, h=240, seed=0):
    """The template's mean shape placed on the synthetic face, a little jittered."""
    rng = np.random.default_rng(seed)
    s = template.mean_shape * (0.25 * w) + [w / 2, h / 2]
    return s + rng.normal(0, 0.5, s.shape)


@pytest.fixture
def synth_project(tmp_path):
    """A project of 4 synthetic images with the IMM-73 template (nothing labelled yet)."""
    from labeler.project import Project

    folder = tmp_path / "proj"
    folder.mkdir()
    for i in range(4):
        save_image(str(folder / f"img_{i:02d}.png"), synthetic_face(seed=i))
    return Project.create(folder, template=IMM73)


@pytest.fixture
def imm_project(tmp_path):
    """A project over a copy of 12 IMM frontal images with their .asf files imported as verified."""
    import shutil

    from tests.conftest import dataset_path

    from labeler.project import Project

    src = dataset_path("imm_frontal")
    folder = tmp_path / "imm"
    folder.mkdir()
    names = sorted(n for n in os.listdir(src) if n.endswith(".jpg"))[:12]
    for n in names:
        shutil.copy(os.path.join(src, n), folder / n)
        shutil.copy(os.path.join(src, n[:-4] + ".asf"), folder / (n[:-4] + ".asf"))
    p = Project.create(folder, template=IMM73)
    res = p.import_asf()
    assert res["imported"] == len(names), res
    return p


@pytest.fixture
def settings(tmp_path):
    """Throw-away QSettings (INI file) so tests never touch the user's settings."""
    from labeler.app import make_settings

    return make_settings(tmp_path / "settings.ini")


def _quick_detector():
    """The real rotation-invariant detector limited to +-30 degrees of roll: the synthetic test
    images have no face, and a full sweep of every orientation bin costs seconds per image."""
    try:
        from aam.detection import RotationInvariantDetector
    except ImportError:
        return None
    return RotationInvariantDetector(max_roll_deg=30.0)


@pytest.fixture
def make_window(qtbot, settings):
    """Factory: a shown MainWindow with synchronous placement and no modal boxes."""
    from PySide6.QtWidgets import QApplication

    from labeler.main_window import MainWindow

    made = []

    def make(project=None, auto_train=False):
        w = MainWindow(settings)
        w.show_error_dialogs = False
        w.label_tab.async_placement = False
        w.label_tab.min_view_s = 0.0  # scripted key presses come right after a placement (tests of the guard set it)
        w.label_tab.auto_train = auto_train
        w.label_tab.detector = _quick_detector()
        w.label_tab.set_autosave_interval(0)
        qtbot.addWidget(w)
        if settings.value("geometry") is None:
            w.resize(1300, 820)
        w.show()
        qtbot.waitExposed(w)
        if project is not None:
            w.open_project(project)
        # let pending layouts settle so view-to-widget mappings are final (matters on a loaded machine)
        qtbot.wait(100)
        w.label_tab.editor.fit_to_window()
        QApplication.processEvents()
        made.append(w)
        return w

    yield make
    for w in made:
        for t in (w.label_tab._train_task, w.train_tab._task, w.train_tab._eval_task):
            if t is not None and t.running:
                t.cancel()
                t.wait(30000)


def send_mouse(widget, kind, pos, button=None, buttons=None, mods=None):
    """Deliver a real QMouseEvent (pytest-qt's mouseMove cannot hold a button)."""
    from PySide6.QtCore import QPointF, Qt
    from PySide6.QtGui import QMouseEvent
    from PySide6.QtWidgets import QApplication

    button = Qt.LeftButton if button is None else button
    buttons = Qt.LeftButton if buttons is None else buttons
    mods = Qt.NoModifier if mods is None else mods
    p = QPointF(pos)
    QApplication.sendEvent(widget, QMouseEvent(kind, p, widget.mapToGlobal(p), button, buttons, mods))


def drag(editor, src, dst, steps=6, mods=None):
    """Drag with the left button held from image point ``src`` to image point ``dst`` of an editor."""
    import time

    from PySide6.QtCore import QEvent, QPoint, Qt

    vp = editor.view.viewport()
    a = editor.map_to_viewport(*src)
    b = editor.map_to_viewport(*dst)
    send_mouse(vp, QEvent.MouseButtonPress, a, mods=mods)
    for k in range(1, steps + 1):
        t = k / steps
        time.sleep(0.012)  # pyqtgraph drops mouse moves closer than 1/mouseRateLimit apart
        send_mouse(vp, QEvent.MouseMove, QPoint(round(a.x() + t * (b.x() - a.x())), round(a.y() + t * (b.y() - a.y()))),
                   button=Qt.NoButton, mods=mods)
    time.sleep(0.012)
    send_mouse(vp, QEvent.MouseButtonRelease, b, buttons=Qt.NoButton, mods=mods)
