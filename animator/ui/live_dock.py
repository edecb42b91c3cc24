"""Live preview dock: webcam / video / image folder -> fitted shape, weights and the driven head.

:class:`LiveDock` (a ``QDockWidget``) holds a :class:`LivePanel`: a source chooser (camera
index, video file, image folder), Start / Stop, an fps and latency readout and the current
frame with the fitted shape drawn over it. The work runs in a :class:`PipelineThread` (a
``QThread`` running :meth:`animator.live.pipeline.LivePipeline.run`, by default inside a worker
process: :class:`animator.live.worker.ProcessPipeline`); the GUI thread only
paints the newest result, so a slow GUI never queues frames, and the pipeline fits a frame only
when the GUI is about to want its result (:attr:`LivePanel.fit_on_demand`), so frames the
screen could not show are not fitted on the CPU the drawing needs. The head is drawn by the Animate
tab's shared :class:`animator.ui.head_view.HeadView`, whose sliders and bar plot follow the live
weights: the main window hands the tab to the dock (``LiveDock(animator_tab=tab)`` or
:meth:`LivePanel.set_animator_tab`). The dock knows the tab only through the small
:class:`LiveTarget` interface, so this module does not import the tab's.

A missing camera, an unreadable video or an exception in any stage arrives as the worker's
``failed`` signal: the panel shows the message (status bar, a non-modal box) and stays usable.
"""

from __future__ import annotations

import os
import threading
import time
import traceback
from typing import Protocol

import numpy as np
from PySide6.QtCore import QRect, QThread, QTimer, Qt, Signal, Slot
from PySide6.QtGui import QColor, QImage, QPainter, QPixmap
from PySide6.QtWidgets import (QCheckBox, QComboBox, QDockWidget, QFileDialog, QGridLayout, QHBoxLayout, QLabel, QLineEdit,
                               QMessageBox, QPushButton, QSizePolicy, QSpinBox, QStackedWidget, QVBoxLayout,
                               QWidget)

from animator.live.pipeline import Demand, LivePipeline, RunStats
from animator.live.sources import CameraSource, FolderSource, SourceError, VideoSource
from animator.live.worker import ProcessPipeline, source_spec
from animator.ui import gui_gc

SOURCE_KINDS = ("camera", "video", "folder")


class LiveTarget(Protocol):
    """What the live dock drives: :class:`animator.ui.animate_tab.AnimatorTab` is one.

    Attributes
    ----------
    model : aam.model.AAM or None
        Used when the dock has no model of its own on Start.
    head : animator.rig.head.HeadMesh or None
        The mesh the pipeline blends (None: the pipeline's default head).
    """

    model: object
    head: object

    def begin_live(self) -> None:
        """The dock starts driving the target (it may disable its own runs)."""

    def end_live(self) -> None:
        """The dock stopped."""

    def show_live_result(self, res) -> None:
        """One :class:`~animator.live.pipeline.LiveResult` with weights: show them on the head."""


class PipelineThread(QThread):
    """Runs :meth:`LivePipeline.run` off the GUI thread.

    Parameters
    ----------
    pipeline : LivePipeline
    source : FrameSource or anything :func:`~animator.live.pipeline.open_source` accepts
    coalesce : bool
        Deliver only the newest result when the GUI is still busy with the previous one (live
        preview); False delivers every result (batch runs over a folder).
    fit_on_demand : bool
        With ``coalesce``: the pipeline fits the newest frame when the GUI takes the last result
        (:class:`animator.live.pipeline.Demand` with one credit, given back by :meth:`take`), so
        the next result is fitted while this one is shown and no frame is fitted that the GUI
        could not show.  False fits every frame the pipeline keeps up with and coalesces the
        surplus here.
    run_kwargs : dict
        Passed to :meth:`LivePipeline.run` (``threaded``, ``max_frames``, ``drop_frames``...).

    Attributes
    ----------
    demand : animator.live.pipeline.Demand or None
        The credit the GUI gives back (:meth:`take`, or a result replaced unseen), when fitting on demand.
    results_discarded : int
        Results that arrived while a newer one replaced them before the GUI took them.

    Signals
    -------
    result(object)
        A :class:`~animator.live.pipeline.LiveResult` (queued to the GUI thread).
    failed(str, str)
        A readable message and the traceback; the run has stopped.
    done(object)
        The :class:`~animator.live.pipeline.RunStats` after a normal end or a stop.
    """

    result = Signal(object)
    failed = Signal(str, str)
    done = Signal(object)

    def __init__(self, pipeline, source, coalesce=True, parent=None, fit_on_demand=True, **run_kwargs):
        super().__init__(parent)
        self.pipeline, self.source, self.coalesce = pipeline, source, coalesce
        self.demand = Demand(credits=1) if coalesce and fit_on_demand else None
        if self.demand is not None:
            run_kwargs = {**run_kwargs, "demand": self.demand}
        self.run_kwargs = run_kwargs
        self.results_discarded = 0
        self.stats = RunStats()
        self._lock = threading.Lock()
        self._pending = None
        self._in_flight = False
        self.error = None

    def _deliver(self, res):
        if not self.coalesce:
            self.result.emit(res)
            return
        with self._lock:
            replaced = self._pending is not None
            self._pending = res
            in_flight = self._in_flight
            self._in_flight = True
            if replaced:
                self.results_discarded += 1
        if replaced and self.demand is not None:
            self.demand.grant()       # the replaced result's credit (a fit without one, after a wait)
        if not in_flight:
            self.result.emit(None)    # a wake-up; the receiver calls take()
        # else the GUI picks the newest one up when it is done with the last

    def take(self):
        """The newest undelivered result (GUI thread, after a ``result(None)`` wake-up), or None."""
        with self._lock:
            res, self._pending = self._pending, None
        if res is not None and self.demand is not None:
            self.demand.grant()   # the next frame is fitted while this one is shown
        return res

    def release(self):
        """The GUI finished showing a result: the next one may be announced."""
        with self._lock:
            self._in_flight = False
            again = self._pending is not None
            if again:
                self._in_flight = True
        if again:
            self.result.emit(None)

    def run(self):
        try:
            self.pipeline.run(self.source, on_result=self._deliver, stats=self.stats, **self.run_kwargs)
        except BaseException as e:  # noqa: BLE001 - every failure must reach the GUI as a message
            self.error = e
            from aam.errors import WorkbenchError
            msg = str(e) if isinstance(e, WorkbenchError) else f"{type(e).__name__}: {e}"
            self.failed.emit(msg, traceback.format_exc())
            return
        self.done.emit(self.stats)

    def stop(self, wait_ms=5000):
        """Stop the pipeline and wait for the thread (returns whether it ended)."""
        self.pipeline.stop()
        return self.wait(wait_ms)


def _signal_connected(obj, signature):
    """Whether a signal of ``obj`` has a receiver (the main window shows errors itself then)."""
    meta = obj.metaObject()
    idx = meta.indexOfSignal(signature)
    return idx >= 0 and obj.isSignalConnected(meta.method(idx))


def warn_unless_handled(owner, title, message):
    """Open a non-modal warning on ``owner`` unless something listens to its ``error`` signal.

    ``owner`` keeps the open boxes in ``owner._boxes`` (so they are not garbage-collected) and may
    switch dialogs off with ``owner.show_error_dialogs = False`` (tests, headless runs).
    """
    if not owner.show_error_dialogs or _signal_connected(owner, "error(QString,QString)"):
        return
    box = QMessageBox(QMessageBox.Icon.Warning, title, message, QMessageBox.StandardButton.Ok, owner)
    box.setAttribute(Qt.WidgetAttribute.WA_DeleteOnClose)
    box.finished.connect(lambda _r, b=box: owner._boxes.remove(b) if b in owner._boxes else None)
    owner._boxes.append(box)
    box.open()


def rgb_to_qimage(img):
    """An RGB uint8 ``(H, W, 3)`` array as a QImage (a copy: it outlives the array)."""
    a = np.ascontiguousarray(img, dtype=np.uint8)
    h, w = a.shape[:2]
    return QImage(a.data, w, h, 3 * w, QImage.Format.Format_RGB888).copy()


def draw_shape(img, shape, edges=None, color=(40, 230, 90), radius=2.0):
    """A copy of the RGB uint8 image ``img`` (H, W, 3) with the landmarks and template edges drawn.

    Anti-aliased, with sub-pixel positions, by OpenCV on the array: one call draws all the edges,
    so a 68-point shape costs about a tenth of what the same drawing with ``QPainter`` did
    (every frame of the live preview goes through here).

    Parameters
    ----------
    img : (H, W, 3) uint8 array
    shape : (N, 2) array_like or None
        ``(x, y)`` pixels; None returns a plain copy.
    edges : sequence of (i, j), optional
    color : (r, g, b)
    radius : float
        Of the filled point marks, in pixels.
    """
    import cv2
    out = np.array(img, dtype=np.uint8, copy=True, order="C")
    if shape is None:
        return out
    s = np.asarray(shape, dtype=np.float64)
    ok = np.isfinite(s).all(axis=1)
    fixed = np.zeros(s.shape, dtype=np.int32)
    fixed[ok] = np.round(s[ok] * 16.0).astype(np.int32)      # 4 fractional bits (shift=4)
    thick = max(1, int(round(out.shape[1] / 480.0)))
    col = tuple(int(c) for c in color)
    if edges is not None and len(edges):
        e = np.asarray(edges, dtype=np.intp).reshape(-1, 2)
        e = e[ok[e].all(axis=1)]                    # both ends placed
        if len(e):
            cv2.polylines(out, list(fixed[e]), False, col, thick, cv2.LINE_AA, shift=4)
    r16 = int(round(radius * 16))
    for x, y in fixed[ok].tolist():
        cv2.circle(out, (x, y), r16, col, -1, cv2.LINE_AA, shift=4)
    return out


class FrameView(QWidget):
    """Shows the newest frame, scaled to fit without smoothing, or a message before the first one.

    Cheaper than a ``QLabel`` with a pixmap per frame: no pixmap conversion or pre-scaled copy,
    and no layout pass (a label asks its layout again on every ``setPixmap``); the frame is
    drawn scaled by the painter straight into the backing store.

    Parameters
    ----------
    text : str
        Shown until the first frame arrives.

    Attributes
    ----------
    frames_set, frames_painted : int
        Images given with :meth:`set_image`, and paint events that drew an image not drawn before.
    """

    def __init__(self, text="", parent=None):
        super().__init__(parent)
        self._text = text
        self._image = None
        self._array = None
        self.frames_set = 0
        self.frames_painted = 0
        self._painted = 0
        self.setAttribute(Qt.WidgetAttribute.WA_OpaquePaintEvent)

    def set_image(self, qimage):
        """Show ``qimage`` (a QImage) from the next paint on."""
        self._image = qimage
        self._array = None
        self.frames_set += 1
        self.update()

    def set_array(self, rgb):
        """Show an RGB uint8 ``(H, W, 3)`` C-contiguous array from the next paint on, without a copy.

        The view keeps the array and draws from its memory, so the caller must not write to it
        afterwards (give it a fresh array per frame, as :func:`draw_shape` returns).
        """
        a = np.asarray(rgb)
        if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3 or not a.flags.c_contiguous:
            raise ValueError(f"set_array needs a C-contiguous (H, W, 3) uint8 array, got {a.dtype} {a.shape}")
        h, w = a.shape[:2]
        self.set_image(QImage(a.data, w, h, 3 * w, QImage.Format.Format_RGB888))
        self._array = a           # the QImage borrows its memory

    def image(self):
        """The QImage shown (None before the first); a copy of its own when it views an array."""
        if self._image is not None and self._array is not None:
            return self._image.copy()
        return self._image

    def pixmap(self):
        """The shown frame as a QPixmap (an empty one before the first frame)."""
        return QPixmap() if self._image is None else QPixmap.fromImage(self._image)

    def paintEvent(self, ev):  # noqa: N802 - Qt API
        p = QPainter(self)
        img = self._image
        if img is None:
            p.fillRect(self.rect(), QColor(30, 30, 36))
            p.setPen(QColor(187, 187, 187))
            p.drawText(self.rect(), Qt.AlignmentFlag.AlignCenter | Qt.TextFlag.TextWordWrap, self._text)
        else:
            w, h = self.width(), self.height()
            s = min(w / max(img.width(), 1), h / max(img.height(), 1))
            tw, th = max(int(img.width() * s), 1), max(int(img.height() * s), 1)
            target = QRect((w - tw) // 2, (h - th) // 2, tw, th)
            # only the bars beside the frame are filled: the frame covers the rest
            for bar in (QRect(0, 0, w, target.top()), QRect(0, target.bottom() + 1, w, h - target.bottom() - 1),
                        QRect(0, target.top(), target.left(), th),
                        QRect(target.right() + 1, target.top(), w - target.right() - 1, th)):
                if bar.width() > 0 and bar.height() > 0:
                    p.fillRect(bar, QColor(30, 30, 36))
            p.drawImage(target, img)  # no SmoothPixmapTransform: nearest
            if self._painted != self.frames_set:
                self._painted = self.frames_set
                self.frames_painted += 1
        p.end()


class WeightsGrid(QWidget):
    """The live weights as name / value pairs in a grid that reflows with the panel's width.

    As many pairs side by side as fit (at least one); each pair its own cells, so names never run
    into each other or into the next value, and the grid's height follows its rows (no line is
    cut off). A name too long for one column at a very narrow width is elided, its full text in
    the tooltip. The grid never widens the dock (its width is ignored in the dock's layout).

    Parameters
    ----------
    names : sequence of str
        The weights' display names, in the order :meth:`set_weights` receives values.
    """

    #: horizontal gap between a value and the next pair, and between a name and its value (pixels)
    PAIR_GAP = 14
    NAME_GAP = 6

    def __init__(self, names, parent=None):
        super().__init__(parent)
        self.full_names = [str(n) for n in names]
        self._grid = QGridLayout(self)
        self._grid.setContentsMargins(0, 0, 0, 0)
        self._grid.setHorizontalSpacing(0)
        self._grid.setVerticalSpacing(2)
        fm = self.fontMetrics()
        self._value_w = fm.horizontalAdvance("0.00") + 4
        self._name_w = max(fm.horizontalAdvance(n) for n in self.full_names) + self.NAME_GAP
        self._top = -1
        self.name_labels, self.value_labels = [], []
        for n in self.full_names:
            a = QLabel(n)
            a.setToolTip(n)
            a.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Fixed)
            b = QLabel("–")
            b.setFixedWidth(self._value_w)
            b.setAlignment(Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter)
            b.setSizePolicy(QSizePolicy.Policy.Fixed, QSizePolicy.Policy.Fixed)
            self.name_labels.append(a)
            self.value_labels.append(b)
        self.columns = 0
        self.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Fixed)
        self._reflow(1)

    def pair_width(self):
        """Width of one name / value pair with the full name, gap to the next pair included."""
        return self._name_w + self._value_w + self.PAIR_GAP

    def columns_for(self, width):
        """How many pairs side by side fit in ``width`` pixels (at least one)."""
        return int(max(1, min(len(self.full_names), (int(width) + self.PAIR_GAP) // self.pair_width())))

    def _reflow(self, cols):
        if cols != self.columns:
            for w in self.name_labels + self.value_labels:
                self._grid.removeWidget(w)
            for c in range(self._grid.columnCount()):
                self._grid.setColumnStretch(c, 0)
                self._grid.setColumnMinimumWidth(c, 0)
            for k, (a, b) in enumerate(zip(self.name_labels, self.value_labels)):
                r, c = divmod(k, cols)
                self._grid.addWidget(a, r, 3 * c)
                self._grid.addWidget(b, r, 3 * c + 1)
            for c in range(cols):
                self._grid.setColumnStretch(3 * c, 1)
                self._grid.setColumnMinimumWidth(3 * c + 2, self.PAIR_GAP if c < cols - 1 else 0)
            self.columns = cols
            rows = -(-len(self.full_names) // cols)
            h = self.fontMetrics().height() + 2
            self.setFixedHeight(rows * h + (rows - 1) * self._grid.verticalSpacing())
        self._elide()

    def _elide(self):
        cols = max(self.columns, 1)
        room = max((self.width() - (cols - 1) * self.PAIR_GAP) // cols - self._value_w, 8)  # one name's cell
        fm = self.fontMetrics()
        for a, n in zip(self.name_labels, self.full_names):
            a.setText(n if fm.horizontalAdvance(n) + self.NAME_GAP <= room
                      else fm.elidedText(n, Qt.TextElideMode.ElideRight, room - self.NAME_GAP))

    def resizeEvent(self, ev):  # noqa: N802 - Qt API
        super().resizeEvent(ev)
        self._reflow(self.columns_for(ev.size().width()))

    #: colour of the largest weight's name and value (a colour, not bold: the same width)
    TOP_STYLE = "color: #0a84ff;"

    def set_weights(self, values):
        """Show one value per name (two decimals); the largest is highlighted."""
        v = [float(x) for x in values]
        for b, x in zip(self.value_labels, v):
            b.setText(f"{x:.2f}")
        self._highlight(int(np.argmax(v)) if v else -1)

    @property
    def top(self):
        """Index of the highlighted (largest) weight, -1 for none."""
        return self._top

    def _highlight(self, top):
        if top == self._top:
            return
        for k in (self._top, top):
            if 0 <= k < len(self.value_labels):
                style = self.TOP_STYLE if k == top else ""
                self.value_labels[k].setStyleSheet(style)
                self.name_labels[k].setStyleSheet(style)
        self._top = top

    def clear(self):
        """Show no values (``–``)."""
        for b in self.value_labels:
            b.setText("–")
        self._highlight(-1)

    def text(self):
        """``"Name value  Name value ..."`` as shown (full names), e.g. for a status line or a test."""
        return "  ".join(f"{n} {b.text()}" for n, b in zip(self.full_names, self.value_labels))


class LivePanel(QWidget):
    """The live preview controls and frame view (the content of :class:`LiveDock`).

    Parameters
    ----------
    settings : QSettings, optional
        Remembers the last source.
    parent : QWidget, optional
    animator_tab : LiveTarget, optional
        Whose head view, sliders and bar plot follow the live weights (the Animate tab; the main
        window passes it). Without one the dock shows the frame, the shape and the weights only.

    Attributes
    ----------
    use_worker_process : bool
        Detect/track/fit/solve in a worker process (:class:`~animator.live.worker.ProcessPipeline`,
        the default), so that they and the head drawn in this GUI thread use both cores instead
        of taking turns for the GIL; False keeps them in a thread of this process.
    pipeline : LivePipeline or ProcessPipeline or None
        Made on the first Start (assign one to choose its settings).
    fit_on_demand : bool
        Fit a frame only when the panel has room to show its result (:class:`PipelineThread`'s
        ``fit_on_demand``; the default): a pipeline faster than the screen leaves its spare CPU
        to drawing instead of fitting frames nobody sees.  Takes effect at the next Start.

    Signals
    -------
    status_message(str)
    error(str, str)
        Title and message of a failure. Unconnected, the panel shows it in a non-modal box
        itself (unless :attr:`show_error_dialogs` is False); a connected receiver (the main
        window) shows it instead.
    result_shown(object)
        A :class:`~animator.live.pipeline.LiveResult` was displayed.
    running_changed(bool)
    """

    status_message = Signal(str)
    error = Signal(str, str)
    result_shown = Signal(object)
    running_changed = Signal(bool)

    def __init__(self, settings=None, parent=None, animator_tab=None):
        super().__init__(parent)
        self.settings = settings
        self.model = None
        self.model_path = None
        self.animator_tab = animator_tab
        self.thread = None
        self.pipeline = None
        self.use_worker_process = True
        self.fit_on_demand = True
        self.show_error_dialogs = True
        self.errors = []
        self.last_result = None
        self.frames_shown = 0
        self._boxes = []
        self._tab = None  # the target of the current run (set on Start, cleared at its end)
        self.last_show_ms = float("nan")
        self.last_show_breakdown = {}
        self._controls_at = -1e9
        self._controls_pending = None
        self._build()
        self._controls_timer = QTimer(self)
        self._controls_timer.setSingleShot(True)
        self._controls_timer.timeout.connect(self._flush_controls)
        self._timer = QTimer(self)
        self._timer.setInterval(500)
        self._timer.timeout.connect(self._update_readout)

    # ---------------------------------------------------------------- layout

    def _build(self):
        lay = QVBoxLayout(self)
        row = QHBoxLayout()
        self.kind = QComboBox()
        self.kind.addItems(["Camera", "Video file", "Image folder"])
        row.addWidget(QLabel("Source"))
        row.addWidget(self.kind)
        self.stack = QStackedWidget()
        self.camera_index = QSpinBox()
        self.camera_index.setRange(0, 63)
        self.camera_index.setPrefix("index ")
        self.stack.addWidget(self.camera_index)
        path_box = QWidget()
        pl = QHBoxLayout(path_box)
        pl.setContentsMargins(0, 0, 0, 0)
        self.path = QLineEdit()
        self.path.setPlaceholderText("video file or image folder")
        self.browse = QPushButton("…")
        self.browse.setToolTip("Choose the file or folder")
        self.browse.clicked.connect(self._browse)
        pl.addWidget(self.path, 1)
        pl.addWidget(self.browse)
        self.stack.addWidget(path_box)
        row.addWidget(self.stack, 1)
        self.kind.currentIndexChanged.connect(lambda i: self.stack.setCurrentIndex(0 if i == 0 else 1))
        lay.addLayout(row)

        row2 = QHBoxLayout()
        self.loop = QCheckBox("Loop")
        self.loop.setToolTip("Start the video or folder again at its end")
        self.load_button = QPushButton("Load .aam…")
        self.load_button.clicked.connect(self._load_dialog)
        self.start_button = QPushButton("Start")
        self.stop_button = QPushButton("Stop")
        self.stop_button.setEnabled(False)
        self.start_button.clicked.connect(lambda: self.start())
        self.stop_button.clicked.connect(lambda: self.stop())
        for w in (self.loop, self.load_button, self.start_button, self.stop_button):
            row2.addWidget(w)
        lay.addLayout(row2)
        self._build_recording(lay)
        from animator.ui.capture_panel import CaptureControls  # expression database, capture, neutral
        self.expressions = CaptureControls(self)
        lay.addWidget(self.expressions)

        self.readout = QLabel("stopped")
        self.readout.setWordWrap(True)  # the explained counts wrap instead of widening the dock
        self.readout.setTextInteractionFlags(Qt.TextInteractionFlag.TextSelectableByMouse)
        lay.addWidget(self.readout)
        self.model_label = QLabel("no model: load a .aam or train one")
        self.model_label.setWordWrap(True)
        lay.addWidget(self.model_label)
        self.frame_view = FrameView("the camera or video frame appears here")
        self.frame_view.setMinimumSize(240, 180)
        # Ignored: the image is scaled to the view, it must not push the dock wider
        self.frame_view.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Ignored)
        lay.addWidget(self.frame_view, 1)
        from animator.rig.actions import ACTION_LABELS, ACTIONS
        self.weights_grid = WeightsGrid([ACTION_LABELS[a] for a in ACTIONS])
        lay.addWidget(self.weights_grid)
        self.weights_label = QLabel("")  # why there are no weights (no face), else hidden
        self.weights_label.setWordWrap(True)
        self.weights_label.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Preferred)
        self.weights_label.setVisible(False)
        lay.addWidget(self.weights_label)
        if self.settings is not None:
            try:
                self.kind.setCurrentIndex(int(self.settings.value("live/kind", 0)))
                self.path.setText(str(self.settings.value("live/path", "") or ""))
                self.camera_index.setValue(int(self.settings.value("live/camera", 0)))
            except (TypeError, ValueError):
                pass

    def _browse(self):
        if self.kind.currentIndex() == 2:
            p = QFileDialog.getExistingDirectory(self, "Folder of images")
        else:
            p, _ = QFileDialog.getOpenFileName(self, "Video file", "", "Videos (*.mp4 *.avi *.mov *.mkv *.webm);;All (*)")
        if p:
            self.path.setText(p)

    def _load_dialog(self):
        p, _ = QFileDialog.getOpenFileName(self, "AAM model", "", "AAM models (*.aam)")
        if p:
            self.load_model(p)

    # ---------------------------------------------------------------- model

    def set_model(self, model):
        """Use this trained AAM (e.g. handed over from the Train tab)."""
        self.model = model
        self.model_path = None
        self.pipeline = None
        self.model_label.setText(f"model: {model.n_points} points, scales {', '.join(f'{s:g}' for s in model.scales)}")
        self.status_message.emit(f"Live preview: model with {model.n_points} points ready")

    def load_model(self, path):
        """Load a ``.aam`` file; a bad file is reported (returns False), never raised."""
        from aam.errors import WorkbenchError
        from aam.model_io import load_aam
        try:
            self.set_model(load_aam(path))
        except (WorkbenchError, OSError) as e:
            self._report("Cannot load the model", str(e))
            return False
        self.model_path = os.fspath(path)  # the worker process reads the model from here
        self.expressions.choice.set_model_path(path)  # and its project database beside it
        return True

    def set_animator_tab(self, tab):
        """Drive this :class:`LiveTarget` (the Animate tab) with the live weights; None: no target.

        Parameters
        ----------
        tab : LiveTarget or None
        """
        if self.running:
            raise RuntimeError("stop the live preview before changing the tab it drives")
        self.animator_tab = tab

    # ---------------------------------------------------------------- run

    def source_spec(self):
        """The chosen source as a :class:`~animator.live.pipeline.FrameSource` (not opened yet)."""
        k = self.kind.currentIndex()
        if k == 0:
            return CameraSource(self.camera_index.value())
        path = self.path.text().strip()
        if not path:
            raise SourceError("choose a video file or an image folder first")
        return FolderSource(path, loop=self.loop.isChecked()) if k == 2 else VideoSource(path, loop=self.loop.isChecked())

    @property
    def running(self):
        return self.thread is not None and self.thread.isRunning()

    def set_source(self, kind, value, loop=False):
        """Choose the source from a script: ``kind`` in :data:`SOURCE_KINDS`, value an index or a path."""
        self.kind.setCurrentIndex(SOURCE_KINDS.index(kind))
        if kind == "camera":
            self.camera_index.setValue(int(value))
        else:
            self.path.setText(os.fspath(value))
        self.loop.setChecked(bool(loop))

    def start(self, source=None, **run_kwargs):
        """Start the preview on ``source`` (default: the chooser's); returns whether it started.

        Problems known before the worker starts (no model, empty path) are reported at once; a
        camera or file that cannot be opened is reported by the worker's ``failed`` signal.
        """
        from aam.errors import WorkbenchError
        if self.running:
            return False
        tab = self.animator_tab
        if self.model is None and tab is not None and tab.model is not None:
            self.set_model(tab.model)
        if self.model is None:
            self._report("No model", "Load a .aam model (or train one in the Train tab) before starting the preview.")
            return False
        try:
            src = source if source is not None else self.source_spec()
            if self.pipeline is None:
                self.pipeline = self._make_pipeline(src, tab)
        except (WorkbenchError, OSError) as e:
            self._report("Cannot start the preview", str(e))
            return False
        except Exception as e:  # noqa: BLE001 - e.g. the default head cannot be built offline
            self._report("Cannot start the preview", f"{type(e).__name__}: {e}")
            return False
        if self.settings is not None:
            self.settings.setValue("live/kind", self.kind.currentIndex())
            self.settings.setValue("live/path", self.path.text())
            self.settings.setValue("live/camera", self.camera_index.value())
        self._tab = tab
        if tab is not None:
            tab.begin_live()
        self.frames_shown = 0
        # a preview plays files at their own speed and always shows the newest frame
        kw = {"realtime": True, "drop_frames": True, **run_kwargs}
        self.thread = PipelineThread(self.pipeline, src, coalesce=True, fit_on_demand=self.fit_on_demand, **kw)
        self.thread.result.connect(self._on_result)
        self.thread.failed.connect(self._on_failed)
        self.thread.done.connect(self._on_done)
        self.thread.finished.connect(self._on_finished)
        self.start_button.setEnabled(False)
        self.stop_button.setEnabled(True)
        self.readout.setText(f"starting {getattr(src, 'description', src)} …")
        gui_gc.install()  # no collection in the pipeline's threads: it could deadlock with this one
        self.thread.start()
        self._timer.start()
        self.running_changed.emit(True)
        return True

    def _make_pipeline(self, src, tab):
        """A :class:`~animator.live.worker.ProcessPipeline` (fitting in a worker process, so that
        drawing the head here does not hold it up), or an in-thread
        :class:`~animator.live.pipeline.LivePipeline` for sources a worker cannot open."""
        head = tab.head if tab is not None else None
        opts = self.expressions.pipeline_options()  # database file and neutral (ModelError if missing)
        if self.use_worker_process:
            try:
                source_spec(src)
                return ProcessPipeline(self.model, head=head, model_path=self.model_path, **opts)
            except SourceError:
                pass
        return LivePipeline(self.model, head=head, solver=self.expressions.solver(self.model, head))

    def stop(self):
        """Stop the preview (waits for the worker, at most a few seconds)."""
        t = self.thread
        if t is None:
            return
        t.stop()
        self._on_finished()

    def shutdown(self):
        """Stop everything (the main window calls this when it closes)."""
        self.stop()

    # ---------------------------------------------------------------- results

    @Slot(object)
    def _on_result(self, res):
        t = self.thread
        if res is None and t is not None:
            res = t.take()
        try:
            if res is not None:
                self.show_result(res)
        finally:
            if t is not None:
                t.release()

    #: at most this many updates a second of the Animate tab's sliders, bar plot and the weights text
    #: during a live run (the head and the frame follow every result)
    CONTROLS_HZ = 10.0

    def show_result(self, res):
        """Paint one :class:`~animator.live.pipeline.LiveResult`: frame + shape, head, weights.

        The frame and the head follow every result; the Animate tab's sliders, labels and bar
        plot and the weights text (dozens of widgets to lay out and repaint) at most
        :attr:`CONTROLS_HZ` times a second, the newest result always last (a timer catches up
        the one a throttled call skipped).
        """
        t0 = time.perf_counter()
        edges = getattr(self.model.template, "edges", None) if self.model is not None else None
        self.frame_view.set_array(draw_shape(res.image, res.shape, edges))  # a fresh array: no copy
        t1 = time.perf_counter()
        tab = getattr(self, "_tab", None)
        # a target with a head view (the Animate tab) gets the head every frame, the rest throttled
        view = getattr(tab, "head_view", None) if tab is not None else None
        if view is None or time.monotonic() - self._controls_at >= 1.0 / self.CONTROLS_HZ:
            self._show_controls(res)
        else:
            if res.weights is not None and res.vertices is not None:
                view.update_vertices(res.vertices, res.normals, res.curvature)
            self._controls_pending = res
            if not self._controls_timer.isActive():
                self._controls_timer.start(max(int(1e3 / self.CONTROLS_HZ), 1))
        t2 = time.perf_counter()
        self.last_result = res
        self.frames_shown += 1
        self.last_show_ms = (t2 - t0) * 1e3
        self.last_show_breakdown = {"frame_ms": (t1 - t0) * 1e3, "head_and_controls_ms": (t2 - t1) * 1e3}
        self.result_shown.emit(res)

    def _show_controls(self, res):
        """Weights text and the Animate tab (sliders, bars and head) for ``res``."""
        self._controls_at = time.monotonic()
        self._controls_pending = None
        tab = getattr(self, "_tab", None)
        if res.weights is not None:
            self.weights_grid.set_weights(res.weights.weights)
            if self.weights_label.isVisible():
                self.weights_label.setVisible(False)
            if tab is not None and hasattr(tab, "show_live_result"):
                tab.show_live_result(res)
        elif res.lost_reason:
            self.weights_grid.clear()
            self.weights_label.setText(f"no face: {res.lost_reason}")
            self.weights_label.setVisible(True)

    def _flush_controls(self):
        res = self._controls_pending
        if res is not None:
            self._show_controls(res)

    def _update_readout(self):
        t = self.thread
        if t is None:
            return
        s = t.stats
        med = s.median_ms()
        lat = s.latencies_ms[-30:]
        parts = [f"{s.fps:.1f} fps", f"latency {np.median(lat):.0f} ms" if lat else "latency –"]
        for k in ("detect_track", "fit", "mesh"):
            if k in med:
                parts.append(f"{k.replace('_', '/')} {med[k]:.1f} ms")
        parts.append(f"{s.frames_in} frames read, {s.frames_out} fitted, {self.frames_shown} shown")
        if s.frames_dropped:
            parts.append(f"{s.frames_dropped} skipped to keep up (by design: fitting is slower than the source plays)")
        parts.append(f"face found in {s.frames_with_face} of the {s.frames_out} fitted")
        self.readout.setText(" · ".join(parts))
        self.readout.setToolTip("fps: frames fitted per second. When fitting is slower than the camera or video "
                                "plays, the newest frame is fitted and older ones are skipped, so the preview "
                                "stays in real time; 'face found' counts the fitted frames only.")

    def _on_failed(self, message, tb):
        self._report("Live preview stopped", message)

    def _on_done(self, stats):
        self._update_readout()
        self.status_message.emit(f"Live preview finished: {stats.frames_out} frames, {stats.fps:.1f} fps")

    def _on_finished(self):
        self._timer.stop()
        if self.thread is not None and not self.thread.isRunning():
            self._update_readout()
            self.thread = None
        self.start_button.setEnabled(True)
        self.stop_button.setEnabled(False)
        # the last result's sliders and weights may still wait for the throttle's timer: show them
        # now, while the tab is still ours (after a run ends the tab must show its last frame)
        self._controls_timer.stop()
        self._flush_controls()
        tab, self._tab = self._tab, None
        if tab is not None:
            tab.end_live()
        self.running_changed.emit(False)

    def _report(self, title, message):
        self.errors.append((title, message))
        self.readout.setText(f"{title}: {message}")
        self.status_message.emit(f"{title}: {message}")
        self.error.emit(title, message)
        warn_unless_handled(self, title, message)

    # ---------------------------------------------------------------- record, export, stream (animator.export)

    def _build_recording(self, layout):
        """Record / Export take… / Stream VMC: each shown frame is recorded while Record is down
        and sent over VMC (OSC/UDP) while streaming is on."""
        from animator.export import TakeRecorder
        from animator.export.vmc import DEFAULT_PORT
        self.recorder = TakeRecorder(fps=30.0, name="live")
        self.last_take = None
        self.streamer = None
        row = QHBoxLayout()
        self.record_button = QPushButton("Record")
        self.record_button.setCheckable(True)
        self.record_button.setToolTip("Record the shown frames' weights (press again to stop)")
        self.record_button.toggled.connect(self.set_recording)
        self.export_take_button = QPushButton("Export take…")
        self.export_take_button.setToolTip("Write the last recording as glTF (.glb), Live Link Face CSV or weights CSV")
        self.export_take_button.setEnabled(False)
        self.export_take_button.clicked.connect(lambda: self._export_take_dialog())
        self.stream_check = QCheckBox("Stream VMC to")
        self.stream_check.setToolTip("Send every frame over the VMC protocol (VSeeFace, Warudo, VMagicMirror)")
        self.stream_url = QLineEdit(f"osc://127.0.0.1:{DEFAULT_PORT}")
        self.stream_check.toggled.connect(self.set_streaming)
        for w in (self.record_button, self.export_take_button, self.stream_check):
            row.addWidget(w)
        row.addWidget(self.stream_url, 1)
        layout.addLayout(row)
        self.record_label = QLabel("")
        self.record_label.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Preferred)
        layout.addWidget(self.record_label)
        self.result_shown.connect(self._record_and_stream)

    def set_recording(self, on):
        """Start (True) or stop (False) recording; a stopped recording becomes :attr:`last_take`."""
        if self.record_button.isChecked() != bool(on):
            self.record_button.setChecked(bool(on))  # re-enters through toggled
            return
        if on:
            self.recorder.start()
            self.record_label.setText("recording…")
        elif self.recorder.recording:
            self.last_take = self.recorder.stop()
            self.export_take_button.setEnabled(self.last_take.n_frames > 0)
            msg = f"recorded {self.last_take.n_frames} frames ({self.last_take.duration:.1f} s)"
            self.record_label.setText(msg)
            self.status_message.emit(f"Live preview: {msg}")

    def set_streaming(self, on):
        """Start or stop the VMC stream to the address in the box; a bad address is reported."""
        from animator.export import ExportError
        from animator.export.vmc import VmcStreamer
        if self.stream_check.isChecked() != bool(on):
            self.stream_check.setChecked(bool(on))
            return
        if self.streamer is not None:
            self.streamer.close()
            self.streamer = None
        if on:
            try:
                self.streamer = VmcStreamer(self.stream_url.text().strip(), on_error=self._stream_problem)
            except ExportError as e:
                self.stream_check.setChecked(False)
                self._report("Cannot stream", str(e))
                return
            self.record_label.setText(f"streaming to {self.streamer.url}")
        self.stream_url.setEnabled(not on)

    def _stream_problem(self, message):
        # once per new problem (e.g. nothing listening yet): say so, keep the preview running
        self.record_label.setText(message)
        self.status_message.emit(f"VMC stream: {message}")

    def _record_and_stream(self, res):
        w = getattr(res, "weights", None)
        actions = None if w is None else w.actions
        if self.recorder.recording:
            self.recorder.add(actions, t=getattr(res, "t_capture", None))
            if self.recorder.n_frames % 15 == 0:
                self.record_label.setText(f"recording… {self.recorder.n_frames} frames")
        if self.streamer is not None:
            self.streamer.send(actions)

    def export_take(self, path, format=None, arkit_names=False):
        """Write :attr:`last_take` (see :func:`animator.export.write_export`); returns whether it was written."""
        from aam.errors import WorkbenchError
        from animator.export import write_export
        if self.last_take is None or not self.last_take.n_frames:
            self._report("Nothing to export", "Record a take first (Record, then Record again to stop).")
            return False
        tab = getattr(self, "animator_tab", None)  # its head goes into a .glb
        if tab is not None and hasattr(tab, "export_animation"):
            return tab.export_animation(path, format, arkit_names, take=self.last_take)
        try:
            write_export(path, self.last_take, format, arkit_names=arkit_names)
        except (WorkbenchError, OSError) as e:
            self._report("Cannot export the take", str(e))
            return False
        return True

    def _export_take_dialog(self):
        from animator.export.writer import DIALOG_FILTERS, dialog_choice
        p, flt = QFileDialog.getSaveFileName(self, "Export take", "", ";;".join(DIALOG_FILTERS))
        if p:
            path, fmt, arkit = dialog_choice(p, flt)
            return self.export_take(path, fmt, arkit)
        return False


class LiveDock(QDockWidget):
    """Dock widget holding a :class:`LivePanel` (``dock.widget()`` / ``dock.panel``).

    Parameters
    ----------
    settings : QSettings, optional
    parent : QWidget, optional
    animator_tab : LiveTarget, optional
        The tab the live weights drive (see :class:`LivePanel`).

    The main window calls :meth:`set_model` and :meth:`shutdown`; they forward to the panel.
    """

    def __init__(self, settings=None, parent=None, animator_tab=None):
        super().__init__("Live preview", parent)
        self.setObjectName("live_dock")
        self.panel = LivePanel(settings=settings, parent=self, animator_tab=animator_tab)
        self.setWidget(self.panel)
        self.status_message = self.panel.status_message

    def set_model(self, model):
        """:meth:`LivePanel.set_model`."""
        self.panel.set_model(model)

    def set_animator_tab(self, tab):
        """:meth:`LivePanel.set_animator_tab`."""
        self.panel.set_animator_tab(tab)

    def shutdown(self):
        """:meth:`LivePanel.shutdown`."""
        self.panel.shutdown()

    def closeEvent(self, ev):  # noqa: N802 - closing the dock stops the camera
        self.panel.stop()
        super().closeEvent(ev)
