"""The Animate tab: the skin-shaded head, basic-action sliders, and fitting images with a model.

Left: the :class:`animator.ui.head_view.HeadView` (left drag orbits, wheel zooms, right drag moves
the light, ``M`` switches skin / Lambert + Phong). Right: one slider per basic action, the light
direction, the shading switch, **Load .aam…**, **Run on image…** / **Run on folder…**, the
image with the fitted shape over it and a pyqtgraph bar plot of the seven normalised weights.

Sliders
-------
The six expressive sliders are the action weights ``b`` that drive the head
``M' = M0 + sum b_i M_i``. The *Normal* slider shows the normalised neutral weight
(:func:`animator.solve.solver.normalise_weights`: ``max(0, 1 - sum b)`` before normalising);
dragging it rescales the six so that their sum is ``1 - normal`` (all the way up: neutral face).

Fitting runs in a worker thread (:class:`animator.ui.live_dock.PipelineThread` with
:class:`animator.live.pipeline.LivePipeline` around the per-frame
:class:`animator.face_pipeline.FacePipeline`, set up as the ``animate`` command's defaults for
stills, :func:`animator.face_pipeline.animate_settings`: the model's best fitter), one result per
image; the list under the image browses a folder's results. Everything the buttons do is a method
(:meth:`AnimatorTab.load_model`, :meth:`~AnimatorTab.run_on`, :meth:`~AnimatorTab.set_action_weights`...),
so tests and scripts drive the tab without dialogs.
"""

from __future__ import annotations

import os
import threading

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt, Signal, Slot
from PySide6.QtWidgets import (QButtonGroup, QFileDialog, QFormLayout, QGridLayout, QGroupBox, QHBoxLayout,
                               QLabel, QListWidget, QPushButton, QRadioButton, QSlider, QSplitter,
                               QVBoxLayout, QWidget)

from animator.rig.actions import ACTION_LABELS, ACTIONS, EXPRESSIVE_ACTIONS
from animator.ui import gui_gc

#: slider resolution (steps over [0, 1])
STEPS = 100
_SHORT = {"normal": "neutral", "mouth_opened": "mouth", "smile": "smile", "right_eye_closed": "R eye",
          "left_eye_closed": "L eye", "right_eyebrow_raised": "R brow", "left_eyebrow_raised": "L brow"}


class AnimatorTab(QWidget):
    """The Animate tab (see the module docstring).

    Parameters
    ----------
    settings : QSettings, optional
    parent : QWidget, optional
    head : animator.rig.head.HeadMesh, optional
        Default: :func:`animator.rig.head.default_head` (loaded from its cache at once, converted on
        a worker thread the first time).
    luts : (diffuse, beckmann), optional
        Skin tables for the head view (baked/loaded in the background when omitted).

    Attributes
    ----------
    model : aam.model.AAM or None
    head : HeadMesh or None
    actions : (6,) float64, the action weights on the sliders
    vertices : (V, 3) float64 or None, the mesh last sent to the view
    view_error : str or None, why the head view could not take the mesh (no OpenGL)
    results : list of LiveResult, the last image run's results

    Signals
    -------
    status_message(str)
    error(str, str)
        Title and message of a failure (a bad model file, no face...). Unconnected, the tab shows
        it in a non-modal box itself (unless :attr:`show_error_dialogs` is False).
    model_changed(object)
    weights_changed(object)
        The (6,) action weights changed (slider, fit or live).
    results_ready(object)
        A run on images finished (the list of results).
    """

    status_message = Signal(str)
    error = Signal(str, str)
    model_changed = Signal(object)
    weights_changed = Signal(object)
    results_ready = Signal(object)
    _headLoaded = Signal(object)

    @property
    def pipeline(self):
        """The :class:`~animator.live.pipeline.LivePipeline` *Run on image* / *folder* fit with.

        Built from the expression-database choice when first needed; one assigned here (the
        demo's, with a pose-aware solver) is kept until the model, the head or that choice
        changes. (An assigned pipeline used to be replaced by the default at the next run,
        without a word, since it carried no database key.)
        """
        return self._pipeline

    @pipeline.setter
    def pipeline(self, value):
        self._pipeline = value
        choice = getattr(self, "db_choice", None)
        self._pipeline_db = None if value is None or choice is None else choice.key()

    def __init__(self, settings=None, parent=None, head=None, luts=None):
        super().__init__(parent)
        self.settings = settings
        self.model = None
        self.head = None
        self.pipeline = None
        self.actions = np.zeros(len(EXPRESSIVE_ACTIONS))
        self.vertices = None
        self.results = []
        self.current_result = None
        self.thread = None
        self.errors = []
        self.show_error_dialogs = True
        self._boxes = []
        self._updating = False
        self._live = False
        self.view_error = None
        self._build(luts)
        self._headLoaded.connect(self._install_head)
        if head is not None:
            self._install_head(head)
        else:
            self._load_default_head()

    # ---------------------------------------------------------------- layout

    def _build(self, luts):
        from animator.ui.head_view import HeadView

        outer = QHBoxLayout(self)
        split = QSplitter(Qt.Orientation.Horizontal)
        outer.addWidget(split)
        self.view = self.head_view = HeadView(luts=luts)
        self.view.setMinimumSize(320, 320)
        split.addWidget(self.view)

        side = QWidget()
        sl = QVBoxLayout(side)
        sl.setContentsMargins(4, 0, 4, 0)
        split.addWidget(side)
        split.setStretchFactor(0, 3)
        split.setStretchFactor(1, 2)

        box = QGroupBox("Basic actions")
        grid = QGridLayout(box)
        grid.setVerticalSpacing(2)
        self.sliders, self.value_labels = {}, {}
        for r, a in enumerate(ACTIONS):
            s = QSlider(Qt.Orientation.Horizontal)
            s.setRange(0, STEPS)
            s.setObjectName(f"slider_{a}")
            s.setToolTip(ACTION_LABELS[a] + (" (normalised neutral share; drag to scale the others)"
                                              if a == "normal" else " (action weight b)"))
            lab = QLabel("0.00")
            lab.setMinimumWidth(34)
            grid.addWidget(QLabel(ACTION_LABELS[a]), r, 0)
            grid.addWidget(s, r, 1)
            grid.addWidget(lab, r, 2)
            self.sliders[a], self.value_labels[a] = s, lab
            s.valueChanged.connect(lambda v, a=a: self._slider_moved(a, v))
        self.reset_button = QPushButton("Neutral")
        self.reset_button.setToolTip("All action weights to 0")
        self.reset_button.clicked.connect(lambda: self.set_action_weights(np.zeros(6)))
        grid.addWidget(self.reset_button, len(ACTIONS), 1, 1, 2, Qt.AlignmentFlag.AlignRight)
        sl.addWidget(box)

        look = QGroupBox("Light and shading")
        form = QFormLayout(look)
        self.light_az = QSlider(Qt.Orientation.Horizontal)
        self.light_az.setRange(-180, 180)
        self.light_el = QSlider(Qt.Orientation.Horizontal)
        self.light_el.setRange(-89, 89)
        self.light_az.setValue(int(round(self.view.light_azimuth)))
        self.light_el.setValue(int(round(self.view.light_elevation)))
        self.light_az.valueChanged.connect(self._light_moved)
        self.light_el.valueChanged.connect(self._light_moved)
        form.addRow("Light azimuth", self.light_az)
        form.addRow("Light elevation", self.light_el)
        shade = QWidget()
        hl = QHBoxLayout(shade)
        hl.setContentsMargins(0, 0, 0, 0)
        self.skin_radio = QRadioButton("Pre-integrated skin")
        self.lambert_radio = QRadioButton("Lambert + Phong")
        self.skin_radio.setChecked(True)
        self._shade_group = QButtonGroup(self)
        for b in (self.skin_radio, self.lambert_radio):
            self._shade_group.addButton(b)
            hl.addWidget(b)
        self.skin_radio.toggled.connect(lambda on: self.set_mode("skin" if on else "lambert"))
        form.addRow("Shading", shade)
        from PySide6.QtWidgets import QComboBox
        from animator.render.quality import QUALITY_PRESETS
        self.quality_box = QComboBox()
        self.quality_box.addItems(list(QUALITY_PRESETS))
        self.quality_box.setCurrentText(self.view.quality)
        self.quality_box.setToolTip("draft: half-resolution view, 256 px shadow map (drawn again when the face "
                                    "moves more than a texel); high: full resolution, 4x MSAA, 1024 px shadow "
                                    "map, skin pore detail. A picture left still for a moment is drawn again at high "
                                    "quality whichever is chosen; draft is what moving pictures and live video get")
        self.quality_box.currentTextChanged.connect(self.view.set_quality)
        form.addRow("Quality", self.quality_box)
        maps_row = QWidget()
        ml = QHBoxLayout(maps_row)
        ml.setContentsMargins(0, 0, 0, 0)
        self.maps_button = QPushButton("Head maps…")
        self.maps_button.setToolTip("A folder with the head's albedo.png, normal.png and/or roughness.png "
                                    "(square PNGs of one size, through the mesh UVs)")
        self.maps_button.clicked.connect(self._maps_dialog)
        self.maps_clear = QPushButton("Own")
        self.maps_clear.setToolTip("Back to the head's own materials")
        self.maps_clear.clicked.connect(lambda: self.load_head_maps(None))
        self.maps_label = QLabel("head's own")
        for w in (self.maps_button, self.maps_clear, self.maps_label):
            ml.addWidget(w)
        ml.addStretch(1)
        form.addRow("Maps", maps_row)
        self.view_reset = QPushButton("Reset view")
        self.view_reset.clicked.connect(self.view.reset_view)
        form.addRow("", self.view_reset)
        self.view.viewChanged.connect(self._view_changed)
        sl.addWidget(look)

        fitbox = QGroupBox("Fit a model")
        fl = QVBoxLayout(fitbox)
        row = QHBoxLayout()
        self.load_button = QPushButton("Load .aam…")
        self.image_button = QPushButton("Run on image…")
        self.folder_button = QPushButton("Run on folder…")
        self.load_button.clicked.connect(self._load_dialog)
        self.image_button.clicked.connect(self._image_dialog)
        self.folder_button.clicked.connect(self._folder_dialog)
        for b in (self.load_button, self.image_button, self.folder_button):
            row.addWidget(b)
        fl.addLayout(row)
        from animator.ui.expression_choice import DatabaseChoice  # head rig or the performer's database
        self.db_choice = DatabaseChoice()
        fl.addWidget(self.db_choice)
        self._build_export(fl)
        self.model_label = QLabel("no model loaded")
        self.model_label.setWordWrap(True)
        fl.addWidget(self.model_label)
        self.image_plot = pg.PlotWidget()
        self.image_plot.setMinimumHeight(150)
        vb = self.image_plot.getViewBox()
        vb.invertY(True)
        vb.setAspectLocked(True)
        self.image_plot.hideAxis("left")
        self.image_plot.hideAxis("bottom")
        self.image_item = pg.ImageItem(axisOrder="row-major")
        self.image_plot.addItem(self.image_item)
        self.shape_lines = pg.PlotCurveItem(pen=pg.mkPen((40, 230, 90), width=1.5))
        self.shape_points = pg.ScatterPlotItem(size=4, pen=None, brush=pg.mkBrush(255, 210, 40))
        self.image_plot.addItem(self.shape_lines)
        self.image_plot.addItem(self.shape_points)
        # the other faces of a photo, as dashed boxes: a click on one fits that face instead
        self.face_boxes = pg.PlotCurveItem(pen=pg.mkPen((120, 200, 255), width=1.5, style=Qt.DashLine))
        self.image_plot.addItem(self.face_boxes)
        self.image_plot.scene().sigMouseClicked.connect(self._image_clicked)
        fl.addWidget(self.image_plot, 3)
        self.result_list = QListWidget()
        self.result_list.setMaximumHeight(70)
        self.result_list.currentRowChanged.connect(self.show_result_index)
        fl.addWidget(self.result_list)
        sl.addWidget(fitbox, 1)

        self.bar_plot = pg.PlotWidget()
        self.bar_plot.setMinimumHeight(120)
        self.bar_plot.setYRange(0, 1, padding=0.02)
        self.bar_plot.setXRange(-0.6, len(ACTIONS) - 0.4, padding=0)
        self.bar_plot.setMouseEnabled(x=False, y=False)
        self.bar_plot.getAxis("bottom").setTicks([[(i, _SHORT[a]) for i, a in enumerate(ACTIONS)]])
        self.bar_plot.setLabel("left", "weight")
        self.bars = pg.BarGraphItem(x=np.arange(len(ACTIONS)), height=np.zeros(len(ACTIONS)), width=0.6,
                                    brush=pg.mkBrush(90, 150, 230))
        self.bar_plot.addItem(self.bars)
        sl.addWidget(self.bar_plot)
        self.bar_heights = np.zeros(len(ACTIONS))
        self._refresh_bars()
        self._update_buttons()

    # ---------------------------------------------------------------- head

    def _load_default_head(self):
        from animator.rig.head import default_head, default_head_cache_path
        if os.path.exists(default_head_cache_path()):
            try:
                self._install_head(default_head())
                return
            except Exception as e:  # noqa: BLE001 - a damaged cache is rebuilt below
                self.status_message.emit(f"Cached head unusable ({e}); rebuilding")
        self.status_message.emit("Preparing the default head (first use: download and conversion)…")

        def work():
            try:
                h = default_head()
            except Exception as e:  # noqa: BLE001 - reported in the tab
                h = e
            try:
                self._headLoaded.emit(h)
            except RuntimeError:
                pass  # the tab was deleted meanwhile

        gui_gc.install()  # no collection in that thread: it could deadlock with this one
        threading.Thread(target=work, name="default-head", daemon=True).start()

    @Slot(object)
    def _install_head(self, head):
        if isinstance(head, Exception):
            self._report("No head", f"The default head could not be prepared: {head}")
            return
        from animator.render.materials import head_materials
        from animator.render.renderer import part_colors
        self.head = head
        self.pipeline = None
        colors = part_colors(head.parts, head.part_names) if head.parts is not None else None
        # regional skin, brows, hair, eyes (the realistic look); the colours serve the classic one
        materials = None
        if head.parts is not None:
            from aam.errors import WorkbenchError
            try:
                materials = head_materials(head)
            except (WorkbenchError, OSError) as e:   # region masks unreadable: materials without them
                self.status_message.emit(f"Skin region masks unavailable ({e})")
                materials = head_materials(head, masks={})
        self._view_call(self.view.set_mesh, head.vertices, head.faces, uvs=head.uvs, colors=colors,
                        materials=materials)
        self._apply_actions(self.actions)

    def _view_call(self, fn, *args, **kwargs):
        # the view is a window onto the state, not the state: without usable OpenGL (offscreen
        # platform, broken driver) the sliders, fitting and plots keep working
        try:
            fn(*args, **kwargs)
        except Exception as e:  # noqa: BLE001 - reported once, then the tab goes on without the head view
            if self.view_error is None:
                self.view_error = f"{type(e).__name__}: {e}"
                self.status_message.emit(f"Head view unavailable: {self.view_error}")

    # ---------------------------------------------------------------- weights

    def _slider_moved(self, action, value):
        if self._updating:
            return
        b = self.actions.copy()
        if action == "normal":
            n = value / STEPS
            total = b.sum()
            if total > 1e-9:
                b = b * ((1.0 - n) / total)
            elif n < 1.0:
                pass  # nothing to scale: the neutral share stays at 1
        else:
            b[EXPRESSIVE_ACTIONS.index(action)] = value / STEPS
        self.set_action_weights(b)

    def set_action_weights(self, actions):
        """Set the six action weights (:data:`EXPRESSIVE_ACTIONS` order, or seven with 'normal' first,
        which is ignored): sliders, head and bar plot follow."""
        b = np.asarray(actions, dtype=np.float64).ravel()
        if len(b) == len(ACTIONS):
            b = b[1:]
        if b.shape != (len(EXPRESSIVE_ACTIONS),) or not np.all(np.isfinite(b)):
            raise ValueError(f"expected {len(EXPRESSIVE_ACTIONS)} finite action weights, got {np.shape(actions)}")
        self._apply_actions(np.clip(b, 0.0, 1.0))

    def weights(self):
        """The seven normalised weights (:data:`ACTIONS` order) of the current actions."""
        from animator.solve.solver import normalise_weights
        return normalise_weights(self.actions)

    def _apply_actions(self, b, vertices=None, normals=None, curvature=None):
        self.actions = np.asarray(b, dtype=np.float64).copy()
        w = self.weights()
        self._updating = True
        try:
            for a, s in self.sliders.items():
                v = w[0] if a == "normal" else self.actions[EXPRESSIVE_ACTIONS.index(a)]
                s.setValue(int(round(v * STEPS)))
                self.value_labels[a].setText(f"{v:.2f}")
        finally:
            self._updating = False
        self.bar_heights = w
        self._refresh_bars()
        if self.head is not None:
            self.vertices = self.head.blend(self.actions) if vertices is None else vertices
            self._view_call(self.view.update_vertices, self.vertices, normals, curvature)
        self.weights_changed.emit(self.actions.copy())

    def _refresh_bars(self):
        self.bars.setOpts(height=np.asarray(self.bar_heights, dtype=float))

    # ---------------------------------------------------------------- look

    def _light_moved(self, *_):
        if self._updating:
            return
        self.view.set_light_angles(self.light_az.value(), self.light_el.value())

    def set_light_angles(self, azimuth, elevation):
        """Light direction (degrees): the sliders and the view follow."""
        self.view.set_light_angles(azimuth, elevation)

    def set_mode(self, mode):
        """``"skin"`` or ``"lambert"``."""
        self.view.set_mode(mode)

    def _view_changed(self):
        self._updating = True
        try:
            self.light_az.setValue(int(round(self.view.light_azimuth)))
            self.light_el.setValue(int(round(self.view.light_elevation)))
            self.skin_radio.setChecked(self.view.mode == "skin")
            self.lambert_radio.setChecked(self.view.mode == "lambert")
        finally:
            self._updating = False

    # ---------------------------------------------------------------- model

    def set_model(self, model):
        """Use a trained AAM (from the Train tab or :meth:`load_model`).

        A pipeline assigned to :attr:`pipeline` (e.g. with a pose-aware solver) is dropped, since
        it belongs to the previous model; assign it after this call.
        """
        self.model = model
        self.pipeline = None
        self.model_label.setText(f"model: {model.n_points} points, template {model.template.name}, "
                                 f"scales {', '.join(f'{s:g}' for s in model.scales)}")
        self._update_buttons()
        self.model_changed.emit(model)
        self.status_message.emit(f"Animate: model with {model.n_points} points ready")

    def load_model(self, path):
        """Load a ``.aam`` file; a malformed file is reported (returns False), never raised."""
        from aam.errors import WorkbenchError
        from aam.model_io import load_aam
        try:
            model = load_aam(path)
        except (WorkbenchError, OSError) as e:
            self._report("Cannot load the model", str(e))
            return False
        self.set_model(model)
        self.model_label.setText(f"{os.path.basename(os.fspath(path))}: " + self.model_label.text()[len("model: "):])
        self.db_choice.set_model_path(path)  # its project database lives beside it
        return True

    def _update_buttons(self):
        busy = self.thread is not None
        for b in (self.image_button, self.folder_button):
            b.setEnabled(self.model is not None and not busy)
        self.load_button.setEnabled(not busy)

    def _load_dialog(self):
        p, _ = QFileDialog.getOpenFileName(self, "AAM model", "", "AAM models (*.aam)")
        if p:
            self.load_model(p)

    def _image_dialog(self):
        p, _ = QFileDialog.getOpenFileName(self, "Image", "", "Images (*.png *.jpg *.jpeg *.bmp *.tif *.tiff)")
        if p:
            self.run_on(p)

    def _folder_dialog(self):
        p = QFileDialog.getExistingDirectory(self, "Folder of images")
        if p:
            self.run_on(p)

    # ---------------------------------------------------------------- fitting images

    def _make_pipeline(self):
        from animator.face_pipeline import animate_settings
        from animator.live.pipeline import LivePipeline
        if self.pipeline is not None and self._pipeline_db != self.db_choice.key():
            self.pipeline = None  # the expression database choice or its file changed
        if self.pipeline is None:
            # the settings the ``animate`` command defaults to on stills, so both give the same
            # weights: images and folders are fitted one by one from detections, from several box
            # scales, with the model's best fitter; the solver is the head rig's (None) or the
            # performer's database (ModelError if missing)
            solver = self.db_choice.solver(self.model, self.head)
            self.pipeline = LivePipeline(self.model, head=self.head, solver=solver,
                                         **animate_settings(continuous=False))
        return self.pipeline

    def run_on(self, path):
        """Fit the model to an image or every image of a folder (worker thread); returns whether it started.

        Results arrive one by one (the list fills, the first is shown); :attr:`results_ready`
        fires at the end.
        """
        from aam.errors import WorkbenchError
        from animator.ui.live_dock import PipelineThread
        from animator.live.sources import FolderSource
        if self.thread is not None:
            return False
        if self.model is None:
            self._report("No model", "Load a .aam model (or train one) first.")
            return False
        try:
            src = FolderSource(path)
            pipe = self._make_pipeline()
        except (WorkbenchError, OSError) as e:
            self._report("Cannot run", str(e))
            return False
        self.results = []
        self.result_list.clear()
        self.thread = PipelineThread(pipe, src, coalesce=False, threaded=False)
        self.thread.result.connect(self._add_result)
        self.thread.failed.connect(lambda msg, tb: self._report("Fitting failed", msg))
        self.thread.finished.connect(self._run_finished)
        self._update_buttons()
        self.status_message.emit(f"Fitting {src.description} …")
        self.thread.start()
        return True

    @Slot(object)
    def _add_result(self, res):
        self.results.append(res)
        label = res.name + ("" if res.face_found else f"  (no face: {res.lost_reason})")
        self.result_list.addItem(label)
        if len(self.results) == 1:
            self.result_list.setCurrentRow(0)

    def _run_finished(self):
        t, self.thread = self.thread, None
        if t is not None:
            t.wait(1000)
            skipped = getattr(t.source, "skipped", [])
            n_face = sum(r.face_found for r in self.results)
            msg = f"Fitted {n_face} of {len(self.results)} image(s)"
            if skipped:
                msg += f"; {len(skipped)} unreadable skipped"
            self.status_message.emit(msg)
        self._update_buttons()
        self.results_ready.emit(list(self.results))

    def wait_for_run(self, timeout_ms=30000):
        """Block until the current image run ends (scripts and tests); returns whether it ended."""
        t = self.thread
        return True if t is None else t.wait(timeout_ms)

    def show_result_index(self, k):
        if 0 <= k < len(self.results):
            self.show_result(self.results[k])

    def show_result(self, res):
        """Show a :class:`~animator.live.pipeline.LiveResult`: image, fitted shape, weights, head,
        and the photo's other detected faces (dashed boxes; a click on one fits it instead)."""
        self.current_result = res
        self.image_item.setImage(res.image, autoLevels=False, levels=(0, 255))
        h, w = res.image.shape[:2]
        self.image_plot.getViewBox().setRange(xRange=(0, w), yRange=(0, h), padding=0.0)
        self.set_shape_overlay(res.shape)
        others = self.other_faces(res)
        if others:
            xy = np.concatenate([self._box_outline(f.box) for f in others])
            connect = np.tile(np.r_[np.ones(4, bool), False], len(others))
            self.face_boxes.setData(xy[:, 0], xy[:, 1], connect=connect)
            self.status_message.emit(f"{res.name}: {len(res.faces)} faces; click a dashed box to fit that face instead")
        else:
            self.face_boxes.setData([], [])
        if res.weights is not None:
            self._apply_actions(res.weights.actions, res.vertices, res.normals, res.curvature)

    @staticmethod
    def other_faces(res):
        """The detected faces of ``res`` besides the one it fitted (``res.faces`` minus ``res.detection``)."""
        return [f for f in getattr(res, "faces", ()) if f is not res.detection]

    @staticmethod
    def _box_outline(box):
        x, y, w, h = box
        return np.array([[x, y], [x + w, y], [x + w, y + h], [x, y + h], [x, y]], dtype=float)

    def _image_clicked(self, ev):
        vb = self.image_plot.getViewBox()
        if not vb.sceneBoundingRect().contains(ev.scenePos()):
            return
        p = vb.mapSceneToView(ev.scenePos())
        self.pick_face(p.x(), p.y())

    def pick_face(self, x, y):
        """Fit the current image's detected face whose box holds image point ``(x, y)`` instead of
        the one shown (what a click on a dashed box does); returns whether it refitted.

        The new result replaces the old one in :attr:`results` (and in an export's take).
        """
        res = self.current_result
        if res is None or self.thread is not None or self.pipeline is None or getattr(self, "_live", False):
            return False   # nothing shown, a run going on, or the live dock drives the head
        hit = [f for f in self.other_faces(res)
               if f.box[0] <= x <= f.box[0] + f.box[2] and f.box[1] <= y <= f.box[1] + f.box[3]]
        if not hit:
            return False
        face = min(hit, key=lambda f: f.box[2] * f.box[3])   # the innermost of nested boxes
        new = self.pipeline.process(res.image, continuous=False, face_box=face.box)
        new.index, new.name = res.index, res.name
        # by identity: results are dataclasses holding arrays, so == between two would not do
        k = next((i for i, r in enumerate(self.results) if r is res), None)
        if k is not None:
            self.results[k] = new
            item = self.result_list.item(k)
            if item is not None:
                item.setText(new.name + ("" if new.face_found else f"  (no face: {new.lost_reason})"))
        self.show_result(new)
        self.status_message.emit(f"{res.name}: fitted the face at ({face.center[0]:.0f}, {face.center[1]:.0f})"
                                 + ("" if new.face_found else f", no fit: {new.lost_reason}"))
        return True

    def set_shape_overlay(self, shape):
        """Draw ``shape`` (N, 2) over the image (None clears it)."""
        if shape is None:
            self.shape_points.setData([], [])
            self.shape_lines.setData([], [])
            return
        s = np.asarray(shape, dtype=float)
        self.shape_points.setData(s[:, 0], s[:, 1])
        edges = getattr(self.model.template, "edges", None) if self.model is not None else None
        if edges is not None and len(edges):
            e = np.asarray(edges)
            xy = s[e.ravel()]
            connect = np.tile([1, 0], len(e)).astype(bool)
            self.shape_lines.setData(xy[:, 0], xy[:, 1], connect=connect)
        else:
            self.shape_lines.setData([], [])

    # ---------------------------------------------------------------- live preview hooks

    def begin_live(self):
        """The live dock starts driving this tab."""
        self._live = True
        self._update_buttons()

    def end_live(self):
        self._live = False
        self._update_buttons()

    def show_live_result(self, res):
        """One live frame: weights, head (precomputed normals/curvature) and bars; the image plot
        is left to the dock, which shows the frame itself."""
        if res.weights is not None:
            self._apply_actions(res.weights.actions, res.vertices, res.normals, res.curvature)

    # ---------------------------------------------------------------- export (animator.export)

    def _build_export(self, layout):
        from PySide6.QtGui import QAction
        self.export_button = QPushButton("Export animation…")
        self.export_button.setToolTip("Write the fitted frames (or the current face) as glTF (.glb), "
                                      "Live Link Face CSV or weights CSV")
        self.export_button.clicked.connect(self._export_dialog)
        layout.addWidget(self.export_button, 0, Qt.AlignmentFlag.AlignLeft)
        #: for the window's File menu: *File ▸ Export animation…*
        self.export_action = QAction("Export animation…", self)
        self.export_action.triggered.connect(lambda checked=False: self._export_dialog())

    def current_take(self, fps=30.0):
        """The animation to export: the last image run's results (one frame each, no face = neutral),
        else the current slider pose as a one-frame take."""
        from animator.export import Take
        if self.results:
            return Take.from_results(self.results, fps, name="animate")
        return Take(fps=fps, actions=self.actions[None], name="pose")

    def export_animation(self, path, format=None, arkit_names=False, take=None):
        """Write ``take`` (default :meth:`current_take`) with :func:`animator.export.write_export`;
        problems are reported (returns False), never raised."""
        from aam.errors import WorkbenchError
        from animator.export import export_format_for, write_export
        try:
            fmt = export_format_for(path, format)
            if fmt == "glb" and self.head is None:
                self._report("Cannot export the animation", "The head is not ready yet.")
                return False
            take = take if take is not None else self.current_take()
            write_export(path, take, fmt, head=self.head, arkit_names=arkit_names)
        except (WorkbenchError, OSError) as e:
            self._report("Cannot export the animation", str(e))
            return False
        self.status_message.emit(f"Exported {take.n_frames} frame(s) to {path}")
        return True

    def _export_dialog(self, take=None):
        from animator.export.writer import DIALOG_FILTERS, dialog_choice
        p, flt = QFileDialog.getSaveFileName(self, "Export animation", "", ";;".join(DIALOG_FILTERS))
        if p:
            path, fmt, arkit = dialog_choice(p, flt)
            return self.export_animation(path, fmt, arkit, take=take)
        return False

    # ---------------------------------------------------------------- misc

    def set_project(self, project):
        """The project's expression database (``<project>/model.expressions.json``) becomes the
        "Project database" choice (the model comes from the Train tab)."""
        from animator.solve.project_db import database_path_for_model
        if project is not None:
            self.db_choice.set_database_path(database_path_for_model(os.path.join(project.folder, "model.aam")))

    def load_head_maps(self, folder):
        """Use a custom head's maps from ``folder`` (:func:`animator.render.maps.load_head_maps`); None: the head's own.

        A bad folder or file is reported (its message names the file) and the view keeps what it
        showed; returns whether the maps are in use.
        """
        from aam.errors import TextureMapError
        from animator.render.maps import load_head_maps
        if folder is None:
            self.view.set_surface_maps(None)
            self.maps_label.setText("head's own")
            self.maps_label.setToolTip("")
            return True
        try:
            maps = load_head_maps(folder)
        except TextureMapError as e:
            self._report("Cannot load the head maps", str(e))
            return False
        self.view.set_surface_maps(maps)
        kinds = [k for k in ("albedo", "normal", "roughness") if getattr(maps, k) is not None]
        self.maps_label.setText(os.path.basename(os.path.normpath(folder)))
        self.maps_label.setToolTip(f"{os.fspath(folder)}: {', '.join(kinds)}")
        return True

    def _maps_dialog(self):
        folder = QFileDialog.getExistingDirectory(self, "Folder with albedo.png, normal.png, roughness.png")
        if folder:
            self.load_head_maps(folder)

    def shutdown(self):
        """Stop a running fit (the main window calls this when it closes)."""
        t = self.thread
        if t is not None:
            t.stop()

    def _report(self, title, message):
        from animator.ui.live_dock import warn_unless_handled
        self.errors.append((title, message))
        self.status_message.emit(f"{title}: {message}")
        self.error.emit(title, message)
        warn_unless_handled(self, title, message)
