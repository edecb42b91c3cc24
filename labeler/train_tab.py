"""The Train tab: one-click AAM training from the verified images, mode explorers, held-out CED, export.

Training and evaluation run in worker threads (:mod:`labeler.workers`) with a progress bar and a
cancel button. The trained model is offered to the rest of the application through
:attr:`TrainTab.model_trained`.
"""

import os

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QSettings, Qt, Signal
from PySide6.QtWidgets import (QCheckBox, QComboBox, QDoubleSpinBox, QFileDialog, QFormLayout, QGridLayout, QGroupBox,
                               QHBoxLayout, QLabel, QProgressBar, QPushButton, QSlider, QSpinBox, QVBoxLayout, QWidget)

from aam.errors import WorkbenchError
from aam.imageio import load_image
from aam.metrics import auc, ced_curve, errors_of, failure_rate
from aam.training import train_aam

from .seed_data import check_seed_folder, load_seed_items, seed_folders
from .workers import Task, guarded

SCALE_CHOICES = {"0.5, 1.0": (0.5, 1.0), "1.0": (1.0,), "0.25, 0.5, 1.0": (0.25, 0.5, 1.0)}


def split_holdout(items, fraction, seed=0):
    """Split ``items`` into (train, held-out) with a fixed seed; at least 2 stay for training."""
    n = len(items)
    k = int(round(n * float(fraction)))
    k = min(k, max(n - 2, 0))
    order = np.random.default_rng(seed).permutation(n)
    held = set(order[:k].tolist())
    return [it for i, it in enumerate(items) if i not in held], [it for i, it in enumerate(items) if i in held]


def train_from_items(items, template, progress=None, seed=(), **params):
    """Train an AAM from ``[(image_path, shape)]`` (the Train tab's worker-thread function).

    The paths go to :func:`aam.training.train_aam` as they are: it reads one image at a time, so
    memory grows with the appearance vectors, not with the decoded images (as the command
    line's ``train`` does).

    Parameters
    ----------
    items : sequence of (str, (N, 2) ndarray)
        Image file paths and their landmarks.
    template : aam.templates.Template
    progress : callable, optional
        ``progress(done, total, message)``, passed through; it may raise to cancel
        (:class:`labeler.workers.Cancelled`).
    seed : sequence of str
        Seed-data folders (:mod:`labeler.seed_data`) whose faces are trained on too; read here,
        in the worker (a public set has thousands of annotation files).
    **params
        Keyword arguments of :func:`~aam.training.train_aam` (:meth:`TrainTab.params`).

    Returns
    -------
    aam.model.AAM
        Its ``provenance["seed_faces"]`` counts the seed faces per folder (when there were any),
        with ``left_out``: annotations that could not be read.
    """
    paths = [os.fspath(p) for p, _ in items]
    shapes = [s for _, s in items]
    counts = []
    for folder in seed:
        # a file that cannot be read is left out and counted (the Label tab names them when it
        # reads the seed)
        skipped = []
        sp, ss = load_seed_items([folder], template, log=skipped.append)
        paths += sp
        shapes += ss
        counts.append({"path": os.path.abspath(folder), "n": len(sp)} | ({"left_out": len(skipped)} if skipped else {}))
    model = train_aam(paths, shapes, template, progress=progress, **params)
    if counts:
        model.provenance["seed_faces"] = counts
    return model


def nme_errors(preds, gts, template):
    """Outer-eye normalised mean point errors (:func:`aam.metrics.errors_of`); NaN for a missed face (``None``)."""
    return np.array(errors_of(preds, gts, template))


def evaluate_model(model, items, template, fitter="best", progress=None):
    """Fit ``model`` to held-out ``[(image_path, shape)]`` as ``aam-workbench evaluate --init detect`` does.

    Each image goes through the ``fit`` command's :class:`animator.face_pipeline.FacePipeline`
    (:func:`animator.face_pipeline.fit_pipeline`) with the detected face that overlaps the annotation; a
    face the detector misses counts as a failure (NaN in both arrays, :mod:`aam.metrics`).

    Returns
    -------
    dict
        ``initial`` (the placed start) and ``fitted`` arrays of NME per image, and ``misses``.
    """
    from animator.face_pipeline import fit_pipeline, shape_box

    face = fit_pipeline(model, fitter=fitter)
    inits, fits, gts, misses = [], [], [], 0
    for k, (p, gt) in enumerate(items):
        gt = np.asarray(gt, dtype=np.float64)
        res = face.process(load_image(p), face_box=shape_box(gt))
        misses += res.fitted_shape is None
        inits.append(res.initial_shape)   # None for a missed face: NaN, a failure in the CED
        fits.append(res.fitted_shape)
        gts.append(gt)
        if progress:
            progress(k + 1, len(items), f"fitted {os.path.basename(p)}")
    return {"initial": nme_errors(inits, gts, template), "fitted": nme_errors(fits, gts, template), "misses": misses}


class TrainTab(QWidget):
    """Train, inspect, evaluate and export an AAM of the open project.

    Signals
    -------
    model_trained(object)
        A freshly trained AAM.
    status_message(str)
    error(str, str)
    """

    model_trained = Signal(object)
    status_message = Signal(str)
    error = Signal(str, str)

    def __init__(self, settings=None, parent=None):
        super().__init__(parent)
        self.settings = settings if settings is not None else QSettings()
        self.project = None
        self.model = None
        self.trained_items = []
        self.heldout_items = []
        self.evaluation = None
        self.last_error = None
        self._task = None
        self._eval_task = None

        params = QGroupBox("Training")
        pf = QFormLayout(params)
        self.features = QComboBox()
        self.features.addItems(["igo", "intensity", "hog", "dsift"])
        self.scales = QComboBox()
        self.scales.addItems(list(SCALE_CHOICES))
        self.n_shape = QSpinBox()
        self.n_shape.setRange(1, 200)
        self.n_shape.setValue(15)
        self.n_app = QSpinBox()
        self.n_app.setRange(1, 1000)
        self.n_app.setValue(150)
        self.diagonal = QSpinBox()
        self.diagonal.setRange(50, 400)
        self.diagonal.setValue(150)
        self.cascade_stages = QSpinBox()
        self.cascade_stages.setRange(0, 10)
        self.cascade_stages.setValue(4)
        self.cascade_stages.setToolTip("Stages of the learned cascaded fitter trained with the AAM (0: none). "
                                       "Fitting and placement use the cascade then Wiberg when there is one.")
        self.use_seed = QCheckBox("Also learn from the project's seed data")
        self.use_seed.setChecked(True)
        self.use_seed.setToolTip("The faces of File ▸ Seed data join the training (never the held-out "
                                 "evaluation): more faces, a model that fits new photos better.")
        self.holdout = QDoubleSpinBox()
        self.holdout.setRange(0.0, 0.5)
        self.holdout.setSingleStep(0.05)
        self.holdout.setValue(0.2)
        pf.addRow("Features", self.features)
        pf.addRow("Scales", self.scales)
        pf.addRow("Shape modes (finest)", self.n_shape)
        pf.addRow("Appearance modes (finest)", self.n_app)
        pf.addRow("Reference diagonal (px)", self.diagonal)
        pf.addRow("Cascaded fitter stages", self.cascade_stages)
        pf.addRow("Held out for evaluation", self.holdout)
        pf.addRow(self.use_seed)
        self.train_btn = QPushButton("Train from verified images")
        self.train_btn.clicked.connect(self.start_training)
        self.cancel_btn = QPushButton("Cancel")
        self.cancel_btn.setEnabled(False)
        self.cancel_btn.clicked.connect(self.cancel)
        self.export_btn = QPushButton("Export .aam ...")
        self.export_btn.setEnabled(False)
        self.export_btn.clicked.connect(self._export_clicked)
        self.progress = QProgressBar()
        self.progress.setRange(0, 100)
        self.progress.setValue(0)
        self.info = QLabel("Open a project and verify some images, then train.")
        self.info.setWordWrap(True)
        pf.addRow(self.train_btn)
        row = QHBoxLayout()
        row.addWidget(self.cancel_btn)
        row.addWidget(self.export_btn)
        pf.addRow(row)
        pf.addRow(self.progress)
        pf.addRow(self.info)

        # shape modes
        sbox = QGroupBox("Shape modes")
        sl = QVBoxLayout(sbox)
        self.shape_plot = pg.PlotWidget()
        self.shape_plot.setAspectLocked(True)
        self.shape_plot.invertY(True)
        self.shape_plot.hideAxis("bottom")
        self.shape_plot.hideAxis("left")
        self.shape_plot.setBackground("#1e1e22")
        self.shape_curve = pg.PlotCurveItem(pen=pg.mkPen("#40c4ff", width=1.5), connect="pairs")
        self.mean_curve = pg.PlotCurveItem(pen=pg.mkPen((160, 160, 160, 110), width=1), connect="pairs")
        self.shape_scatter = pg.ScatterPlotItem(size=4, brush=pg.mkBrush("#ffcc00"), pen=None)
        for it in (self.mean_curve, self.shape_curve, self.shape_scatter):
            self.shape_plot.addItem(it)
        self.shape_mode = QSpinBox()
        self.shape_mode.setRange(1, 1)
        self.shape_slider = QSlider(Qt.Horizontal)
        self.shape_slider.setRange(-30, 30)
        self.shape_label = QLabel("")
        srow = QHBoxLayout()
        srow.addWidget(QLabel("mode"))
        srow.addWidget(self.shape_mode)
        srow.addWidget(self.shape_slider, 1)
        srow.addWidget(self.shape_label)
        sl.addWidget(self.shape_plot, 1)
        sl.addLayout(srow)
        self.shape_mode.valueChanged.connect(self.update_shape_view)
        self.shape_slider.valueChanged.connect(self.update_shape_view)

        # appearance modes
        abox = QGroupBox("Appearance modes")
        al = QVBoxLayout(abox)
        self.app_view = pg.GraphicsLayoutWidget()
        self.app_view.setBackground("#1e1e22")
        self.app_vb = self.app_view.addViewBox(lockAspect=True, invertY=True, enableMenu=False)
        self.app_image = pg.ImageItem()
        self.app_vb.addItem(self.app_image)
        self.app_mode = QSpinBox()
        self.app_mode.setRange(1, 1)
        self.app_slider = QSlider(Qt.Horizontal)
        self.app_slider.setRange(-30, 30)
        self.app_label = QLabel("")
        arow = QHBoxLayout()
        arow.addWidget(QLabel("mode"))
        arow.addWidget(self.app_mode)
        arow.addWidget(self.app_slider, 1)
        arow.addWidget(self.app_label)
        al.addWidget(self.app_view, 1)
        al.addLayout(arow)
        self.app_mode.valueChanged.connect(self.update_appearance_view)
        self.app_slider.valueChanged.connect(self.update_appearance_view)

        # CED
        cbox = QGroupBox("Held-out evaluation (CED)")
        cl = QVBoxLayout(cbox)
        self.ced_plot = pg.PlotWidget()
        self.ced_plot.setBackground("#1e1e22")
        self.ced_plot.setLabel("bottom", "NME (outer-eye normalised)")
        self.ced_plot.getAxis("bottom").enableAutoSIPrefix(False)
        self.ced_plot.setLabel("left", "fraction of images")
        self.ced_plot.setYRange(0, 1)
        self.ced_plot.setXRange(0, 0.1)
        self.ced_plot.addLegend(offset=(10, 10))
        self.ced_fit = self.ced_plot.plot([], [], pen=pg.mkPen("#30d158", width=2), name="fitted (best fitter)")
        self.ced_init = self.ced_plot.plot([], [], pen=pg.mkPen("#ff9f0a", width=2, style=Qt.DashLine),
                                           name="initial placement")
        self.ced_label = QLabel("")
        self.ced_label.setWordWrap(True)
        # below these the axes and legend overlap: the page scrolls instead (the window's scroll area)
        self.ced_plot.setMinimumHeight(200)
        self.shape_plot.setMinimumHeight(200)
        self.app_view.setMinimumHeight(160)
        cl.addWidget(self.ced_plot, 1)
        cl.addWidget(self.ced_label)

        grid = QGridLayout(self)
        grid.addWidget(params, 0, 0)
        grid.addWidget(sbox, 0, 1)
        grid.addWidget(abox, 1, 1)
        grid.addWidget(cbox, 1, 0)
        from .ui_expressions import ExpressionDbPanel  # the performer's basic-action database (issue 14)
        self.expressions = ExpressionDbPanel(report_error=self.report_error)
        grid.addWidget(self.expressions, 2, 0, 1, 2)
        grid.setColumnStretch(0, 1)
        grid.setColumnStretch(1, 1)

    # ------------------------------------------------------------------ plumbing
    def report_error(self, title, exc):
        """Status message + error signal; never raises."""
        msg = str(exc) if isinstance(exc, (WorkbenchError, str)) else f"{type(exc).__name__}: {exc}"
        self.last_error = (title, msg)
        self.info.setText(f"{title}: {msg}")
        self.status_message.emit(f"{title}: {msg}")
        self.error.emit(title, msg)

    def set_project(self, project):
        """Train from this project's verified images (a model of another project is forgotten)."""
        self.cancel()
        for t in (self._task, self._eval_task):
            if t is not None and t.running:
                t.wait(30000)
        self.project = project
        self.trained_items, self.heldout_items, self.evaluation = [], [], None
        self.ced_fit.setData([], [])
        self.ced_init.setData([], [])
        self.ced_label.setText("")
        self.progress.setValue(0)
        self.set_model(None)
        for c in (self.shape_curve, self.mean_curve):
            c.setData([], [])
        self.shape_scatter.setData([])
        self.app_image.clear()
        self.shape_label.setText("")
        self.app_label.setText("")
        self.expressions.set_project(project)
        self.update_info()

    def shutdown(self, wait_ms=60000):
        """Cancel training / evaluation and wait for the threads (the window is closing)."""
        self.cancel()
        ok = True
        for t in (self._task, self._eval_task):
            if t is not None and t.running:
                ok = t.wait(wait_ms) and ok
        return ok

    def showEvent(self, ev):  # noqa: N802 - Qt API
        self.update_info()
        super().showEvent(ev)

    def update_info(self, counts=None):
        """Refresh the 'how many verified images' line (``counts``: the Label tab's live counts)."""
        if self.project is None:
            self.info.setText("Open a project first.")
            return
        if self._task is not None and self._task.running:
            return  # the progress line is showing
        n = counts["verified"] if counts is not None else len(self.project.verified_indices())
        self.info.setText(f"{n} verified images in {os.path.basename(self.project.folder)}. "
                          + ("Train to build a model." if self.model is None else
                             f"Model trained on {len(self.trained_items)} images."))

    def params(self, n_seed=0):
        """Keyword arguments for :func:`aam.training.train_aam` from the form (``n_seed``: seed
        faces trained on besides the project's images)."""
        scales = SCALE_CHOICES[self.scales.currentText()]
        n_train = max(len(self.trained_items) + int(n_seed), 2)
        ns = self.n_shape.value()
        na = self.n_app.value()
        # coarser levels get fewer modes (half per halving), never more than the data supports
        n_shape = tuple(max(1, min(int(round(ns * s ** 0.5)), n_train - 1)) for s in scales)
        n_app = tuple(max(1, min(int(round(na * s ** 0.5)), n_train - 1)) for s in scales)
        return {"features": self.features.currentText(), "scales": scales, "n_shape": n_shape,
                "n_appearance": n_app, "diagonal": float(self.diagonal.value()),
                "cascade_stages": int(self.cascade_stages.value())}

    # ------------------------------------------------------------------ training
    @guarded("Cannot start training")
    def start_training(self):
        """Train in a worker thread from the project's verified images (minus the held-out part)."""
        if self.project is None:
            raise WorkbenchError("open a project first")
        if self._task is not None and self._task.running:
            return
        items = self.project.verified_items()
        if len(items) < 3:
            raise WorkbenchError(f"need at least 3 verified, fully labelled images to train (have {len(items)})")
        train, held = split_holdout(items, self.holdout.value())
        self.trained_items, self.heldout_items = train, held
        seed = seed_folders(self.project) if self.use_seed.isChecked() else []
        # listed, not read (a ProjectError names a folder that has gone)
        params = self.params(n_seed=sum(len(check_seed_folder(f, self.project.template)) for f in seed))
        self.progress.setValue(0)
        self.train_btn.setEnabled(False)
        self.cancel_btn.setEnabled(True)
        self.info.setText(f"Training on {len(train)} images ({len(held)} held out)"
                          + (f" and the seed data ({len(seed)} folder{'s' * (len(seed) > 1)})" if seed else "") + " ...")
        t = Task(train_from_items, train, self.project.template, parent=self, seed=seed, **params)
        t.progress.connect(self._progress)
        t.finished.connect(self._trained)
        t.failed.connect(lambda m, tb: (self._idle(), self.report_error("Training failed", m)))
        t.cancelled.connect(lambda: (self._idle(), self.info.setText("Training cancelled."),
                                     self.status_message.emit("Training cancelled.")))
        self._task = t.start()

    def cancel(self):
        """Stop training / evaluation at the next progress report."""
        for t in (self._task, self._eval_task):
            if t is not None and t.running:
                t.cancel()

    def _progress(self, done, total, message):
        self.progress.setValue(int(100 * done / max(total, 1)))
        if message:
            self.info.setText(message)

    def _idle(self):
        self.train_btn.setEnabled(True)
        self.cancel_btn.setEnabled(False)

    def _trained(self, model):
        self._idle()
        if self.project is not None:
            # where it learnt from (as `aam-workbench train` records), the held-out images excepted
            model.provenance["training_folders"] = [{"path": os.path.abspath(self.project.folder),
                                                     "n": len(self.trained_items),
                                                     "held_out": len(self.heldout_items)}]
            model.provenance["training_folders"] += model.provenance.get("seed_faces", [])
        n_seed = sum(f["n"] for f in model.provenance.get("seed_faces", []))
        left_out = sum(f.get("left_out", 0) for f in model.provenance.get("seed_faces", []))
        self.set_model(model)
        self.progress.setValue(100)
        self.info.setText(f"Trained on {len(self.trained_items)} images"
                          + (f" and {n_seed} seed faces" if n_seed else "")
                          + (f" ({left_out} unreadable seed annotations left out)" if left_out else "")
                          + (f"; evaluating on {len(self.heldout_items)} held-out images ..." if self.heldout_items else "."))
        self.status_message.emit("Model trained.")
        self.model_trained.emit(model)
        if self.heldout_items:
            self.start_evaluation()

    def set_model(self, model):
        """Show ``model`` in the explorers and enable export."""
        self.model = model
        self.export_btn.setEnabled(model is not None)
        lv = self._finest()
        if lv is not None and hasattr(lv, "shape_model"):
            self.shape_mode.setRange(1, max(lv.shape_model.n_components, 1))
        if lv is not None and hasattr(lv, "appearance"):
            self.app_mode.setRange(1, max(lv.appearance.n_components, 1))
        self.update_shape_view()
        self.update_appearance_view()

    def _finest(self):
        if self.model is None or not getattr(self.model, "levels", None):
            return None
        return self.model.levels[-1]

    # ------------------------------------------------------------------ explorers
    def update_shape_view(self):
        """Draw the mean shape deformed by the chosen mode (slider in standard deviations)."""
        lv = self._finest()
        if lv is None or not hasattr(lv, "shape_model"):
            return
        sm = lv.shape_model
        k = self.shape_mode.value() - 1
        c = self.shape_slider.value() / 10.0
        w = np.zeros(sm.n_components)
        if 0 <= k < sm.n_components:
            w[k] = c
        shape = sm.mode_instance(w) if hasattr(sm, "mode_instance") else sm.mean
        e = self.model.template.edges
        self.mean_curve.setData(sm.mean[e.reshape(-1), 0], sm.mean[e.reshape(-1), 1])
        self.shape_curve.setData(shape[e.reshape(-1), 0], shape[e.reshape(-1), 1])
        self.shape_scatter.setData(shape[:, 0], shape[:, 1])
        ev = getattr(sm, "eigenvalues", None)
        share = ""
        if ev is not None and len(ev) and 0 <= k < len(ev):
            share = f" · {100 * ev[k] / ev.sum():.1f}% of variance"
        self.shape_label.setText(f"{c:+.1f} sd{share}")

    def update_appearance_view(self):
        """Show the mean appearance plus the chosen mode (first feature channel)."""
        lv = self._finest()
        if lv is None or not hasattr(lv, "appearance") or not hasattr(lv, "appearance_image"):
            return
        app = lv.appearance
        k = self.app_mode.value() - 1
        c = self.app_slider.value() / 10.0
        p = np.zeros(app.n_components, dtype=np.float32)
        if 0 <= k < app.n_components:
            p[k] = c * np.sqrt(max(float(app.eigenvalues[k]), 0.0))
        img = np.asarray(lv.appearance_image(app.instance(p)), dtype=np.float64)
        if img.ndim == 3:
            img = img[..., 0] if img.shape[2] != 3 else img
        mask = np.asarray(lv.appearance_image(np.ones_like(app.mean)), dtype=np.float64)
        mask = (mask[..., 0] if mask.ndim == 3 else mask) != 0
        vals = img[mask] if img.ndim == 2 else img[mask].ravel()
        lo, hi = (np.percentile(vals, 1), np.percentile(vals, 99)) if vals.size else (0, 1)
        img = img.copy()
        img[~mask] = lo  # outside the face mask: darkest value, not a misleading mid grey
        self.app_image.setImage(img, levels=(lo, hi if hi > lo else lo + 1))
        self.app_vb.autoRange()
        ev = np.asarray(app.eigenvalues)
        share = f" · {100 * ev[k] / ev.sum():.1f}% of variance" if len(ev) and ev.sum() > 0 and 0 <= k < len(ev) else ""
        self.app_label.setText(f"{c:+.1f} sd{share}")

    # ------------------------------------------------------------------ evaluation
    def start_evaluation(self, items=None):
        """Fit the held-out images in a worker thread and draw the CED."""
        items = self.heldout_items if items is None else items
        if self.model is None or not items:
            return
        t = Task(evaluate_model, self.model, items, self.project.template, parent=self)
        t.progress.connect(self._progress)
        t.finished.connect(self._evaluated)
        t.failed.connect(lambda m, tb: self.report_error("Evaluation failed", m))
        self._eval_task = t.start()

    def _evaluated(self, res):
        self.evaluation = res
        fe, ie = res["fitted"], res["initial"]
        x, y = ced_curve(fe, 0.1, 101)  # misses are never below a threshold
        self.ced_fit.setData(x, y)
        x, y = ced_curve(ie, 0.1, 101)
        self.ced_init.setData(x, y)
        a, f = auc(fe, 0.08), failure_rate(fe, 0.08)  # a missed face counts as a failure
        found = np.isfinite(fe)
        misses = int(res.get("misses", int((~found).sum())))
        if found.any():
            txt = (f"{len(fe)} held-out images: median NME {np.median(fe[found]):.4f} fitted vs "
                   f"{np.nanmedian(ie):.4f} initial")
            if misses:
                txt += f" (over the {int(found.sum())} faces found)"
        else:
            txt = f"{len(fe)} held-out images: no NME"
        txt += f"; AUC@0.08 {a:.3f}, failures (>0.08) {100 * f:.0f}%"
        if misses:
            txt += (f"; the detector found no face overlapping the annotation in {misses} of {len(fe)} "
                    "images (counted as failures)")
        if np.isfinite(ie).any() and np.nanmedian(ie) < 1e-3:
            txt += (". Note: the held-out labels are the initial placements themselves (unedited auto-placements "
                    "were verified), so 'initial' is 0 and the fitted error only measures how far fitting moves "
                    "away from them; drag the points onto the face before verifying for a real evaluation.")
        self.ced_label.setText(txt)
        self.info.setText("Evaluation done. " + txt)
        self.progress.setValue(100)

    # ------------------------------------------------------------------ export
    def _export_clicked(self):
        start = os.path.join(self.project.folder if self.project else os.getcwd(), "model.aam")
        path, _ = QFileDialog.getSaveFileName(self, "Export AAM", start, "AAM model (*.aam)")
        if path:
            self.export_model(path)

    @guarded("Cannot export the model")
    def export_model(self, path):
        """Write the trained model as a ``.aam`` file (``aam.model_io.save_aam``)."""
        if self.model is None:
            raise WorkbenchError("train a model first")
        from aam.model_io import save_aam

        if not path.lower().endswith(".aam"):
            path += ".aam"
        save_aam(self.model, path)
        self.expressions.save_beside(path)  # the expression database travels with the model
        self.status_message.emit(f"Model written to {path}")
        self.info.setText(f"Model written to {path}")
        return path
