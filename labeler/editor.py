"""The landmark editor widget: an image with its points drawn by the template, edited by mouse and keys.

pyqtgraph draws the image (``ImageItem``), the connectivity (one curve per group, in the group's
colour) and the points (``ScatterPlotItem``: circles visible, crosses occluded, squares locked,
selected points larger with a white rim). Every edit becomes a command on the image's
``QUndoStack`` (see :mod:`labeler.undo_commands`); the live drag moves points directly and pushes
one command when the mouse is released.

Mouse: left drag on a point moves it (or the selection it belongs to); left drag elsewhere draws a
rubber band; click selects (Shift adds, Ctrl toggles), double-click selects the point's group;
wheel zooms; right or middle drag pans.

Faces of a group photo: the other labelled faces of the image are drawn as solid boxes and the
detected faces nobody labelled yet as dashed boxes (:meth:`LandmarkEditor.set_faces`). A click on
empty image area inside one of them emits :attr:`LandmarkEditor.face_clicked` or
:attr:`LandmarkEditor.offer_clicked`; a left drag with Alt held, or after
:meth:`LandmarkEditor.start_face_box` (key B), draws a box around a face no detector found and
emits :attr:`LandmarkEditor.face_box_drawn`. Point dragging and the rubber band are unchanged.
"""

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QPointF, QRectF, Qt, Signal
from PySide6.QtGui import QColor
from PySide6.QtWidgets import (QGraphicsRectItem, QHBoxLayout, QLabel, QPushButton, QSizePolicy, QSlider,
                               QTextBrowser, QVBoxLayout, QWidget)

from .shortcuts import help_html
from .undo_commands import (MovePointsCommand, ReplaceShapeCommand, SetLockedCommand, SetVisibilityCommand)

pg.setConfigOptions(imageAxisOrder="row-major", antialias=True)

DEFAULT_COLOR = "#40c4ff"
HIT_RADIUS_PX = 9
#: a drawn face box smaller than this (screen pixels, either side) is taken for a slip, not a face
MIN_FACE_BOX_PX = 12
FACE_COLOR = "#e0e0e0"      # another labelled face of the image
OFFER_COLOR = "#ffd60a"     # a detected face nobody labelled yet
CURRENT_FACE_COLOR = "#40c4ff"


class EditorViewBox(pg.ViewBox):
    """ViewBox whose left button edits points instead of panning."""

    def __init__(self, editor):
        super().__init__(lockAspect=True, invertY=True, enableMenu=False)
        self.editor = editor

    def mouseDragEvent(self, ev, axis=None):  # noqa: N802 (pyqtgraph API)
        if ev.button() == Qt.LeftButton:
            ev.accept()
            self.editor._left_drag(ev)
            return
        if ev.button() in (Qt.RightButton, Qt.MiddleButton):
            ev.accept()
            p1, p2 = self.mapToView(ev.lastPos()), self.mapToView(ev.pos())
            self.translateBy(x=p1.x() - p2.x(), y=p1.y() - p2.y())
            return
        super().mouseDragEvent(ev, axis)

    def mouseClickEvent(self, ev):  # noqa: N802
        if ev.button() == Qt.LeftButton:
            ev.accept()
            self.editor._left_click(ev)
            return
        ev.accept()


class LandmarkEditor(QWidget):
    """Edit the landmarks of one image.

    Signals
    -------
    selection_changed(object)
        Sorted list of selected point indices.
    points_edited(object)
        Indices whose position/visibility/lock changed (live while dragging too).
    status_message(str)
        Text for the status bar.
    face_clicked(int)
        The user clicked inside the box of another face of the image (its face number).
    offer_clicked(int)
        The user clicked inside a detected face nobody labelled yet (index into the ``offers``
        given to :meth:`set_faces`).
    face_box_drawn(object)
        The user drew a box ``(x, y, width, height)`` in image pixels around a new face.
    """

    selection_changed = Signal(object)
    points_edited = Signal(object)
    status_message = Signal(str)
    face_clicked = Signal(int)
    offer_clicked = Signal(int)
    face_box_drawn = Signal(object)

    def __init__(self, template, parent=None):
        super().__init__(parent)
        self.template = template
        self.doc = None
        self.stack = None
        self._image = None
        self._sel = set()
        self._drag = None
        self._contrast = 1.0
        self._brightness = 0.0
        self.nudge_step = 1.0
        self.fast_nudge_step = 10.0
        self.face_number = 1
        self._other_faces = []  # [(face number, (x, y, w, h))]
        self._offers = []       # [(x, y, w, h)]
        self._face_items = []
        #: True while the next left drag draws a face box (:meth:`start_face_box`)
        self.box_mode = False
        #: Callable returning the :class:`labeler.drag_follow.DragFollow` that moves the points
        #: the user has not placed along with a dragged one, or ``None`` (no following). Ctrl
        #: while dragging moves the grabbed points alone.
        self.follow_source = None

        self.view = pg.GraphicsView(self)
        self.view.setFocusPolicy(Qt.StrongFocus)
        self.view.setBackground("#1e1e22")
        self.vb = EditorViewBox(self)
        self.view.setCentralItem(self.vb)
        self.image_item = pg.ImageItem()
        self.vb.addItem(self.image_item)
        self._curves = {}
        self.scatter = pg.ScatterPlotItem(pxMode=True)
        self.scatter.setZValue(10)
        self.vb.addItem(self.scatter)
        self.current_box = QGraphicsRectItem()
        self.current_box.setPen(pg.mkPen(CURRENT_FACE_COLOR, width=1, style=Qt.DotLine))
        self.current_box.setZValue(3)
        self.current_box.setVisible(False)
        self.vb.addItem(self.current_box)
        self.current_label = pg.TextItem("", color=CURRENT_FACE_COLOR, anchor=(0, 1))
        self.current_label.setZValue(3)
        self.current_label.setVisible(False)
        self.vb.addItem(self.current_label)
        self._build_curves()

        self.help = QTextBrowser(self.view)
        self.help.setHtml(help_html())
        self.help.setFocusPolicy(Qt.NoFocus)
        self.help.setStyleSheet("QTextBrowser { background: rgba(20, 20, 28, 235); color: #eee; padding: 8px;"
                                " border: 1px solid #888; border-radius: 6px; font-size: 9pt; }")
        self.help.setVisible(False)
        self.banner = QLabel(self.view)
        self.banner.setWordWrap(True)
        self.banner.setStyleSheet("QLabel { background: rgba(160, 30, 30, 220); color: white; padding: 8px; }")
        self.banner.setVisible(False)

        self.contrast_slider = QSlider(Qt.Horizontal)
        self.contrast_slider.setRange(20, 500)
        self.contrast_slider.setValue(100)
        self.contrast_slider.setToolTip("Contrast")
        self.brightness_slider = QSlider(Qt.Horizontal)
        self.brightness_slider.setRange(-100, 100)
        self.brightness_slider.setValue(0)
        self.brightness_slider.setToolTip("Brightness")
        self.contrast_slider.valueChanged.connect(lambda v: self.set_contrast(v / 100.0))
        self.brightness_slider.valueChanged.connect(lambda v: self.set_brightness(v / 100.0))
        fit = QPushButton("Fit")
        fit.setToolTip("Fit image to window (F)")
        fit.clicked.connect(self.fit_to_window)
        self.info = QLabel("")
        # the point read-out may be cut, the sliders must stay usable when the window is narrow
        self.info.setSizePolicy(QSizePolicy.Ignored, QSizePolicy.Preferred)
        self.contrast_slider.setMinimumWidth(70)
        self.brightness_slider.setMinimumWidth(70)
        bar = QHBoxLayout()
        bar.addWidget(QLabel("Contrast"))
        bar.addWidget(self.contrast_slider, 1)
        bar.addWidget(QLabel("Brightness"))
        bar.addWidget(self.brightness_slider, 1)
        bar.addWidget(fit)
        bar.addWidget(self.info, 2)
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.addWidget(self.view, 1)
        lay.addLayout(bar)

    # ------------------------------------------------------------------ template drawing
    def _group_color(self, g):
        return self.template.group_colors.get(g) or DEFAULT_COLOR

    def _build_curves(self):
        for c in self._curves.values():
            self.vb.removeItem(c)
        self._curves = {}
        groups = self.template.group_of_point
        for a, b in self.template.edges:
            g = groups[a] or groups[b]
            self._curves.setdefault(g, [])
        self._edges_by_group = {g: [] for g in self._curves}
        for a, b in self.template.edges:
            self._edges_by_group[groups[a] or groups[b]].append((a, b))
        for g in list(self._curves):
            c = pg.PlotCurveItem(pen=pg.mkPen(self._group_color(g), width=1.3), connect="pairs")
            c.setZValue(5)
            self.vb.addItem(c)
            self._curves[g] = c
        self._edges_by_group = {g: np.array(e, dtype=np.int64).reshape(-1, 2) for g, e in self._edges_by_group.items()}
        cols = [QColor(self._group_color(g)) for g in groups]
        self._brushes = [pg.mkBrush(c) for c in cols]
        self._hollow = [pg.mkBrush(c.red(), c.green(), c.blue(), 60) for c in cols]
        self._pens = [pg.mkPen(c.darker(180), width=1) for c in cols]
        self._sel_pen = pg.mkPen("w", width=2)

    def set_template(self, template):
        """Switch to another template (clears the document)."""
        self.template = template
        self._build_curves()
        self.set_document(None, None)

    # ------------------------------------------------------------------ content
    def set_image(self, image, message=None):
        """Show an RGB/gray image (``None`` clears); ``message`` shows a red banner (e.g. a load error)."""
        self._image = image
        if image is None:
            self.image_item.clear()
            self.set_faces(1, [], [])
        else:
            self.image_item.setImage(image, autoLevels=False)
            self._apply_levels()
        self.show_banner(message)
        self.fit_to_window()

    def show_banner(self, message):
        """Show (or hide with ``None``) the error banner over the image."""
        if message:
            self.banner.setText(message)
            self.banner.setVisible(True)
            self._place_overlays()
        else:
            self.banner.setVisible(False)

    @property
    def image(self):
        """The image shown, or ``None``."""
        return self._image

    def set_document(self, doc, stack):
        """Edit ``doc`` with undo stack ``stack``; ``None`` makes the editor read-only and empty."""
        if self.doc is not None:
            try:
                self.doc.changed.disconnect(self._doc_changed)
            except (RuntimeError, TypeError):
                pass
        self.doc = doc
        self.stack = stack
        self._drag = None
        self._sel = set()
        self._end_box_mode()
        if doc is not None:
            doc.changed.connect(self._doc_changed)
        self.redraw()
        self.selection_changed.emit([])
        self._report_selection()  # the read-out belongs to the document it describes

    def _doc_changed(self, idx):
        self.redraw()
        self.points_edited.emit(idx)
        if self._drag is None:
            self._report_selection()  # undo/redo/nudge move the selected point: its read-out follows

    def redraw(self):
        """Redraw curves and points from the document."""
        self._draw_current_box()
        if self.doc is None:
            self.scatter.setData([])
            for c in self._curves.values():
                c.setData([], [])
            return
        pts = self.doc.points
        vis = self.doc.visibility
        lock = self.doc.locked
        for g, c in self._curves.items():
            e = self._edges_by_group[g]
            ok = np.all(np.isfinite(pts[e[:, 0]]), axis=1) & np.all(np.isfinite(pts[e[:, 1]]), axis=1)
            e = e[ok]
            if len(e):
                xy = pts[e.reshape(-1)]
                c.setData(xy[:, 0], xy[:, 1])
            else:
                c.setData([], [])
        spots = []
        for i in np.flatnonzero(np.isfinite(pts[:, 0])):
            sel = i in self._sel
            symbol = "s" if lock[i] else ("x" if vis[i] == 1 else "o")
            spots.append({"pos": (pts[i, 0], pts[i, 1]), "data": int(i),
                          "size": (11 if sel else 7) + (2 if symbol == "x" else 0),
                          "symbol": symbol,
                          "brush": self._hollow[i] if vis[i] == 1 else self._brushes[i],
                          "pen": self._sel_pen if sel else (pg.mkPen(self._group_color(self.template.group_of_point[i]), width=2)
                                                           if vis[i] == 1 else self._pens[i])})
        self.scatter.setData(spots=spots)

    # ------------------------------------------------------------------ geometry helpers
    def map_to_viewport(self, x, y):
        """Widget coordinates (in ``self.view.viewport()``) of image point ``(x, y)`` - for tests and overlays."""
        scene = self.vb.mapViewToScene(QPointF(float(x), float(y)))
        return self.view.mapFromScene(scene)

    def point_at(self, view_pos, radius_px=HIT_RADIUS_PX):
        """Index of the labelled point nearest ``view_pos`` (image coordinates) within ``radius_px`` screen pixels."""
        if self.doc is None:
            return None
        pts = self.doc.points
        ok = np.flatnonzero(np.isfinite(pts[:, 0]))
        if not len(ok):
            return None
        px = self.vb.viewPixelSize()
        d = np.hypot((pts[ok, 0] - view_pos.x()) / px[0], (pts[ok, 1] - view_pos.y()) / px[1])
        k = int(np.argmin(d))
        return int(ok[k]) if d[k] <= radius_px else None

    # ------------------------------------------------------------------ faces of a group photo
    def set_faces(self, current, others, offers):
        """Show the faces of the image around the one being edited.

        Parameters
        ----------
        current : int
            Face number of the document shown (its box follows its points).
        others : sequence of (int, (x, y, w, h))
            The image's other labelled faces: number and box in image pixels (solid boxes).
        offers : sequence of (x, y, w, h)
            Detected faces that no face of the image covers yet (dashed boxes).
        """
        for it in self._face_items:
            self.vb.removeItem(it)
        self._face_items = []
        self.face_number = int(current)
        self._other_faces = [(int(n), tuple(float(v) for v in b)) for n, b in others]
        self._offers = [tuple(float(v) for v in b) for b in offers]
        for n, (x, y, w, h) in self._other_faces:
            self._add_box(x, y, w, h, FACE_COLOR, Qt.SolidLine, f"Face {n}: click to edit")
        for x, y, w, h in self._offers:
            self._add_box(x, y, w, h, OFFER_COLOR, Qt.DashLine, "+ click to label this face")
        self._draw_current_box()

    def _add_box(self, x, y, w, h, color, style, text):
        r = QGraphicsRectItem(x, y, w, h)
        r.setPen(pg.mkPen(color, width=2, style=style))
        r.setZValue(2)
        label = pg.TextItem(text, color=color, anchor=(0, 1))
        label.setPos(x, y)
        label.setZValue(2)
        for it in (r, label):
            self.vb.addItem(it)
            self._face_items.append(it)

    def _draw_current_box(self):
        """The dotted box of the face being edited, shown only when the image offers other faces."""
        show = bool(self._other_faces or self._offers) and self.doc is not None
        pts = self.doc.points if self.doc is not None else None
        ok = pts is not None and np.isfinite(pts[:, 0]).sum() >= 2
        if not (show and ok):
            self.current_box.setVisible(False)
            self.current_label.setVisible(False)
            return
        x, y, w, h = self.current_face_box()
        self.current_box.setRect(QRectF(x, y, w, h))
        self.current_label.setText(f"Face {self.face_number} (editing)")
        self.current_label.setPos(x, y)
        self.current_box.setVisible(True)
        self.current_label.setVisible(True)

    def current_face_box(self):
        """Box ``(x, y, w, h)`` around the labelled points of the face shown (10 % margin), or ``None``."""
        if self.doc is None:
            return None
        pts = self.doc.points[np.isfinite(self.doc.points[:, 0])]
        if len(pts) < 2:
            return None
        lo, hi = pts.min(0), pts.max(0)
        pad = 0.1 * float(max(hi - lo))  # as the other faces' boxes: grown a little around the points
        return float(lo[0] - pad), float(lo[1] - pad), float(hi[0] - lo[0] + 2 * pad), float(hi[1] - lo[1] + 2 * pad)

    @property
    def other_faces(self):
        """``[(face number, box)]`` drawn as the image's other faces."""
        return list(self._other_faces)

    @property
    def offers(self):
        """Boxes of the detected faces offered (nobody labelled them yet)."""
        return list(self._offers)

    def face_at(self, view_pos):
        """What face box is under ``view_pos`` (image coordinates).

        Returns ``('face', number)`` for another labelled face, ``('offer', index)`` for a detected
        face, or ``None`` (nothing, or inside the box of the face being edited, which wins where
        boxes overlap). Of nested boxes the smallest wins.
        """
        x, y = view_pos.x(), view_pos.y()

        def inside(b):
            return b[0] <= x <= b[0] + b[2] and b[1] <= y <= b[1] + b[3]

        own = self.current_face_box()
        if own is not None and inside(own):
            return None
        hits = [(b[2] * b[3], "face", n) for n, b in self._other_faces if inside(b)]
        hits += [(b[2] * b[3], "offer", k) for k, b in enumerate(self._offers) if inside(b)]
        if not hits:
            return None
        _area, kind, ref = min(hits)
        return kind, ref

    def start_face_box(self):
        """The next left drag draws a box around a face to add (Esc cancels); toggles."""
        if self.read_only:
            self.status_message.emit("Nothing to edit: a face cannot be added here.")
            return
        self.box_mode = not self.box_mode
        self.view.viewport().setCursor(Qt.CrossCursor if self.box_mode else Qt.ArrowCursor)
        self.view.setFocus()
        self.status_message.emit("Drag a box around the face to add (Esc cancels)." if self.box_mode
                                 else "Face box cancelled.")

    def _end_box_mode(self):
        self.box_mode = False
        self.view.viewport().setCursor(Qt.ArrowCursor)

    # ------------------------------------------------------------------ mouse
    def _left_click(self, ev):
        self.view.setFocus()
        if self.doc is None:
            return
        p = self.vb.mapToView(ev.pos())
        hit = self.point_at(p)
        mods = ev.modifiers()
        if hit is None:
            sel = self.selection()
            if (len(sel) == 1 and not np.isfinite(self.doc.points[sel[0], 0]) and not self.read_only):
                # the one selected point has no position yet: the click places it
                self.stack.push(MovePointsCommand(self.doc, sel, self.doc.points[sel], [[p.x(), p.y()]],
                                                  f"Place point {sel[0] + 1}"))
                self.set_selection([sel[0] + 1] if sel[0] + 1 < self.template.n_points else [])
                return
            target = None if self.box_mode else self.face_at(p)
            if target is not None:
                kind, ref = target
                if kind == "face":
                    self.face_clicked.emit(ref)
                elif not self.read_only:
                    self.offer_clicked.emit(ref)
                return
            if not (mods & (Qt.ShiftModifier | Qt.ControlModifier)):
                self.set_selection([])
            return
        if ev.double():
            self.set_selection(self._sel | set(self._group_members(hit)))
            return
        if mods & Qt.ControlModifier:
            self.set_selection(self._sel ^ {hit})
        elif mods & Qt.ShiftModifier:
            self.set_selection(self._sel | {hit})
        else:
            self.set_selection([hit])

    @property
    def read_only(self):
        """True when there is nothing editable (no document, or it is shown without an undo stack)."""
        return self.doc is None or self.stack is None

    def _left_drag(self, ev):
        if self.read_only:
            return
        if ev.isStart():
            self.view.setFocus()
            p0 = self.vb.mapToView(ev.buttonDownPos())
            hit = self.point_at(p0)
            if self.box_mode or ev.modifiers() & Qt.AltModifier:
                self._drag = {"mode": "face"}
            elif hit is not None:
                if hit not in self._sel:
                    self.set_selection((self._sel | {hit}) if ev.modifiers() & Qt.ShiftModifier else [hit])
                pts = self.doc.points
                idx = np.array(sorted(i for i in self._sel if np.isfinite(pts[i, 0])), dtype=np.int64)
                self._drag = {"mode": "move", "idx": idx, "start": pts[idx].copy(), "origin": np.array([p0.x(), p0.y()]),
                              "follow": None if ev.modifiers() & Qt.ControlModifier else self._follow_plan(pts, idx)}
            else:
                self._drag = {"mode": "band", "mods": ev.modifiers()}
        if self._drag is None:
            return
        if self._drag["mode"] == "move":
            p = self.vb.mapToView(ev.pos())
            delta = np.array([p.x(), p.y()]) - self._drag["origin"]
            idx, old, new = self._drag_targets(self._drag, delta)
            self.doc.set_points_live(idx, new)
            if ev.isFinish():
                d, self._drag = self._drag, None
                if np.any(delta != 0):
                    n = len(d["idx"])
                    text = "Move point" if n == 1 else f"Move {n} points"
                    if len(idx) > n:
                        text += f" ({len(idx) - n} followed)"
                    self.stack.push(MovePointsCommand(self.doc, idx, old, new, text, pin=d["idx"]))
                    self._report_selection()
        elif self._drag["mode"] == "face":
            self.vb.updateScaleBox(ev.buttonDownPos(), ev.pos())
            if ev.isFinish():
                self.vb.rbScaleBox.hide()
                self._drag = None
                self._end_box_mode()
                self._finish_face_box(ev.buttonDownPos(), ev.pos())
        else:
            self.vb.updateScaleBox(ev.buttonDownPos(), ev.pos())
            if ev.isFinish():
                self.vb.rbScaleBox.hide()
                a, b = self.vb.mapToView(ev.buttonDownPos()), self.vb.mapToView(ev.pos())
                rect = QRectF(a, b).normalized()
                pts = self.doc.points
                inside = {int(i) for i in np.flatnonzero(np.isfinite(pts[:, 0]))
                          if rect.contains(QPointF(pts[i, 0], pts[i, 1]))}
                mods = self._drag["mods"]
                self._drag = None
                if mods & Qt.ControlModifier:
                    self.set_selection(self._sel ^ inside)
                elif mods & Qt.ShiftModifier:
                    self.set_selection(self._sel | inside)
                else:
                    self.set_selection(inside)

    def _follow_plan(self, pts, idx):
        """What follows a drag of the points ``idx`` of the shape ``pts``: ``None`` when nothing
        does (no follow source, no model, an incomplete shape), else the free points, their start
        positions and the gain from the dragged points' displacement (pinned and locked points
        stay, see :meth:`labeler.drag_follow.DragFollow.gain`)."""
        follow = self.follow_source() if self.follow_source is not None else None
        if follow is None or not len(idx):
            return None
        fixed = self.doc.pinned | self.doc.locked
        fixed[idx] = True
        free, fixed_idx, K = follow.gain(pts, fixed)
        if not len(free):
            return None
        moving = np.isin(fixed_idx, idx)  # the dragged rows of the displacement; pinned ones stay
        return {"free": free, "free_start": pts[free].copy(), "K": K[:, np.repeat(moving, 2)]}

    def _drag_targets(self, drag, delta):
        """``(indices, old positions, new positions)`` of the points a drag by ``delta`` moves."""
        new = drag["start"] + delta
        plan = drag["follow"]
        if plan is None:
            return drag["idx"], drag["start"], new
        disp = np.tile(delta, len(drag["idx"]))
        followed = plan["free_start"] + (plan["K"] @ disp).reshape(-1, 2)
        return (np.concatenate([drag["idx"], plan["free"]]), np.vstack([drag["start"], plan["free_start"]]),
                np.vstack([new, followed]))

    def _finish_face_box(self, a_scene, b_scene):
        """Emit :attr:`face_box_drawn` for a drag from ``a_scene`` to ``b_scene`` (clipped to the image)."""
        if abs(b_scene.x() - a_scene.x()) < MIN_FACE_BOX_PX or abs(b_scene.y() - a_scene.y()) < MIN_FACE_BOX_PX:
            self.status_message.emit("The box is too small for a face: drag a box around the whole face.")
            return
        r = QRectF(self.vb.mapToView(a_scene), self.vb.mapToView(b_scene)).normalized()
        if self._image is not None:
            h, w = self._image.shape[:2]
            r = r.intersected(QRectF(0, 0, w, h))
        if r.width() < 2 or r.height() < 2:
            self.status_message.emit("The box lies outside the image.")
            return
        self.face_box_drawn.emit((r.x(), r.y(), r.width(), r.height()))

    # ------------------------------------------------------------------ selection
    def selection(self):
        """Sorted list of selected point indices."""
        return sorted(self._sel)

    def set_selection(self, indices):
        """Select exactly these points."""
        n = self.template.n_points
        self._sel = {int(i) for i in indices if 0 <= int(i) < n}
        self.redraw()
        self.selection_changed.emit(self.selection())
        self._report_selection()

    def _report_selection(self):
        if self.doc is None:
            self.info.setText("")
            return
        s = self.selection()
        if len(s) == 1:
            i = s[0]
            x, y = self.doc.points[i]
            g = self.template.group_of_point[i]
            self.info.setText(f"#{i + 1} {self.template.point_names[i]} ({g}) at ({x:.1f}, {y:.1f})")
        elif s:
            self.info.setText(f"{len(s)} points selected")
        else:
            self.info.setText("")

    def _group_members(self, i):
        g = self.template.group_of_point[i]
        if not g:
            return [i]
        return list(self.template.groups[g])

    def select_all(self):
        """Select every labelled point."""
        if self.doc is not None:
            self.set_selection(np.flatnonzero(np.isfinite(self.doc.points[:, 0])))

    def select_none(self):
        """Clear the selection (and close the help overlay, or cancel drawing a face box)."""
        if self.help.isVisible():
            self.help.setVisible(False)
            return
        if self.box_mode:
            self._end_box_mode()
            self.status_message.emit("Face box cancelled.")
            return
        self.set_selection([])

    def select_group(self, name=None):
        """Select the whole group ``name``, or extend the selection to the groups of the selected points."""
        if name is not None:
            self.set_selection(self.template.groups[name])
            return
        out = set(self._sel)
        for i in self._sel:
            out |= set(self._group_members(i))
        self.set_selection(out)

    def select_next_point(self):
        """Select the point after the (last) selected one."""
        n = self.template.n_points
        i = (max(self._sel) + 1) % n if self._sel else 0
        self.set_selection([i])

    # ------------------------------------------------------------------ edits (commands)
    def _editable(self, need_selection=True):
        if self.doc is None or self.stack is None:
            self.status_message.emit("Nothing to edit (no image or the annotation could not be read).")
            return False
        if need_selection and not self._sel:
            self.status_message.emit("Select points first (click, rubber band, or Ctrl+A).")
            return False
        return True

    def nudge(self, dx, dy):
        """Move the selection by ``(dx, dy)`` pixels; consecutive nudges merge into one undo step."""
        if not self._editable():
            return
        pts = self.doc.points
        idx = np.array([i for i in self.selection() if np.isfinite(pts[i, 0])], dtype=np.int64)
        if not len(idx):
            return
        self.stack.push(MovePointsCommand(self.doc, idx, pts[idx], pts[idx] + [dx, dy], "Nudge", merge=True))
        self._report_selection()

    def toggle_occluded(self):
        """Selected points: visible <-> occluded (all become occluded unless all already are)."""
        if not self._editable():
            return
        idx = np.array([i for i in self.selection() if np.isfinite(self.doc.points[i, 0])], dtype=np.int64)
        if not len(idx):
            return
        vis = self.doc.visibility[idx]
        new = 2 if np.all(vis == 1) else 1
        self.stack.push(SetVisibilityCommand(self.doc, idx, new, "Mark visible" if new == 2 else "Mark occluded"))

    def toggle_lock(self):
        """Lock the selected points (unlock when all are locked)."""
        if not self._editable():
            return
        idx = np.array(self.selection(), dtype=np.int64)
        new = not np.all(self.doc.locked[idx])
        self.stack.push(SetLockedCommand(self.doc, idx, new, "Lock points" if new else "Unlock points"))

    def delete_selection(self):
        """Mark the selected points unlabelled."""
        if not self._editable():
            return
        pts = self.doc.points
        pts[self.selection()] = np.nan
        self.stack.push(ReplaceShapeCommand(self.doc, pts, None, None, f"Clear {len(self._sel)} points"))

    def mirror_axis(self):
        """Reflection ``x -> A x + b`` about the face's symmetry axis, estimated from the current shape.

        The shape is compared with its left/right-relabelled mirror image; the best rotation and
        translation between them, composed with the flip, is the reflection about the face's axis
        (so it works on tilted faces too).
        """
        pts = self.doc.points
        perm = self.template.mirror_permutation
        q = pts[perm] * [-1.0, 1.0]
        ok = np.isfinite(pts[:, 0]) & np.isfinite(q[:, 0])
        if ok.sum() < 2:
            raise ValueError("need at least two labelled mirror pairs to find the face's axis")
        P, Q = pts[ok], q[ok]
        mp, mq = P.mean(0), Q.mean(0)
        H = (Q - mq).T @ (P - mp)
        U, _, Vt = np.linalg.svd(H)
        R = Vt.T @ U.T
        if np.linalg.det(R) < 0:
            Vt[-1] *= -1
            R = Vt.T @ U.T
        A = R @ np.diag([-1.0, 1.0])
        return A, mp - R @ mq

    def mirror_selection(self):
        """Copy the selected points, mirrored across the face's axis, onto their left/right partners."""
        if not self._editable():
            return
        try:
            A, b = self.mirror_axis()
        except ValueError as e:
            self.status_message.emit(str(e))
            return
        pts = self.doc.points
        perm = self.template.mirror_permutation
        new = pts.copy()
        moved = []
        for i in self.selection():
            j = int(perm[i])
            if j != i and np.isfinite(pts[i, 0]):
                new[j] = A @ pts[i] + b
                moved.append(j)
        if not moved:
            self.status_message.emit("The selected points have no mirror partners.")
            return
        self.stack.push(ReplaceShapeCommand(self.doc, new, None, None, f"Mirror {len(moved)} points"))
        self.status_message.emit(f"Mirrored {len(moved)} points onto the other side.")

    def place_all(self, shape, status="auto", text="Place all points", by_model=False):
        """Replace every point at once (one undo step); locked points keep their position.

        ``by_model``: the shape is a project model's placement; the annotation remembers it
        (:attr:`~labeler.undo_commands.AnnotationDoc.placed`, with the locked points as shown) so
        its correction can be learnt when the face is verified.
        """
        if not self._editable(need_selection=False):
            return
        new = np.asarray(shape, dtype=np.float64).copy()
        lk = self.doc.locked & np.isfinite(self.doc.points[:, 0])
        new[lk] = self.doc.points[lk]
        # a new placement: none of its points was placed by the user, all follow drags again
        self.stack.push(ReplaceShapeCommand(self.doc, new, None, status, text, pinned=np.zeros(len(new), bool),
                                            placed=new.copy() if by_model else None))

    # ------------------------------------------------------------------ view
    def fit_to_window(self):
        """Show the whole image."""
        if self._image is not None:
            h, w = self._image.shape[:2]
            self.vb.setRange(QRectF(0, 0, w, h), padding=0.02)
        elif self.doc is not None and np.isfinite(self.doc.points).any():
            pts = self.doc.points[np.isfinite(self.doc.points[:, 0])]
            lo, hi = pts.min(0), pts.max(0)
            self.vb.setRange(QRectF(lo[0], lo[1], max(hi[0] - lo[0], 1), max(hi[1] - lo[1], 1)), padding=0.1)

    def zoom(self, factor):
        """Zoom around the view centre (``factor > 1`` zooms in)."""
        self.vb.scaleBy((1.0 / factor, 1.0 / factor))

    def set_contrast(self, c):
        """Display contrast (1 = unchanged); the image data is not modified."""
        self._contrast = max(float(c), 0.05)
        self._apply_levels()

    def set_brightness(self, b):
        """Display brightness in ``[-1, 1]`` (0 = unchanged)."""
        self._brightness = float(np.clip(b, -1, 1))
        self._apply_levels()

    def reset_levels(self):
        """Contrast 1, brightness 0."""
        self.contrast_slider.setValue(100)
        self.brightness_slider.setValue(0)
        self.set_contrast(1.0)
        self.set_brightness(0.0)

    def levels(self):
        """The ``(low, high)`` display levels the sliders give."""
        centre = 127.5 - 127.5 * self._brightness
        half = 127.5 / self._contrast
        return centre - half, centre + half

    def _apply_levels(self):
        if self._image is not None:
            self.image_item.setLevels(self.levels())

    # ------------------------------------------------------------------ overlays
    def toggle_help(self):
        """Show or hide the keyboard help overlay."""
        self.help.setVisible(not self.help.isVisible())
        self._place_overlays()
        if self.help.isVisible():
            self.help.raise_()

    def _place_overlays(self):
        r = self.view.rect()
        mx, my = int(r.width() * 0.04), int(r.height() * 0.04)
        self.help.setGeometry(mx, my, r.width() - 2 * mx, r.height() - 2 * my)
        self.banner.setFixedWidth(max(r.width() - 20, 100))
        self.banner.adjustSize()
        self.banner.move(10, 10)

    def resizeEvent(self, ev):  # noqa: N802
        super().resizeEvent(ev)
        self._place_overlays()
