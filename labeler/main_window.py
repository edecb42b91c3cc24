"""The main window: tabs Label | Train | Animate, a dockable live preview, menus, settings.

The Animate tab (:class:`animator.ui.animate_tab.AnimatorTab`) and the live-preview dock
(:class:`animator.ui.live_dock.LiveDock`) are built here like the other tabs; the window hands
the tab to the dock, and hands a model trained in the Train tab to the Label tab, the Animate tab
and the dock.
"""

import os

from PySide6.QtCore import QSettings, Qt, Signal
from PySide6.QtGui import QAction, QKeySequence
from PySide6.QtWidgets import QFileDialog, QInputDialog, QMainWindow, QMessageBox, QTabWidget

from aam.errors import WorkbenchError
from animator.ui.animate_tab import AnimatorTab
from animator.ui.live_dock import LiveDock

from .label_tab import LabelTab
from .project import Project
from .train_tab import TrainTab
from .workers import guarded


def offer_model(widget, model):
    """Give ``model`` to ``widget.set_model`` and return True.

    Only :func:`sample_projects.demo.open_gui` still calls this; new code calls
    ``window.animator_tab.set_model(model)`` directly.
    """
    widget.set_model(model)
    return True


class MainWindow(QMainWindow):
    """The workbench window.

    Signals
    -------
    model_trained(object)
        A model trained in the Train tab (also given to the Animate tab and the label tab).
    """

    model_trained = Signal(object)

    def __init__(self, settings=None, parent=None):
        super().__init__(parent)
        self.settings = settings if settings is not None else QSettings()
        self.setWindowTitle("AAM Workbench")
        self.project = None
        self.errors = []
        self.show_error_dialogs = True
        self._boxes = []

        self.tabs = QTabWidget()
        self.label_tab = LabelTab(self.settings)
        self.label_tab.recovery_policy = "ask"
        self.label_tab.ask_restore = self._ask_restore
        self.train_tab = TrainTab(self.settings)
        self.tabs.addTab(self.label_tab, "Label")
        self.tabs.addTab(self.train_tab, "Train")
        self.animator_tab = AnimatorTab(settings=self.settings)
        self.tabs.addTab(self.animator_tab, "Animate")
        self.setCentralWidget(self.tabs)

        # the tab is handed to the dock: the live weights drive its head, sliders and bars
        self.live_dock = LiveDock(settings=self.settings, parent=self, animator_tab=self.animator_tab)
        self.addDockWidget(Qt.RightDockWidgetArea, self.live_dock)
        self.live_dock.setVisible(self.settings.value("live_dock_visible", "false") in ("true", True))

        for src in (self.label_tab, self.train_tab, self.animator_tab, self.live_dock.panel):
            src.status_message.connect(self.show_status)
            src.error.connect(self.show_error)
        self.train_tab.model_trained.connect(self._model_trained)
        self.label_tab.image_changed.connect(lambda i: self._update_title())

        self._build_menus()
        self.statusBar().showMessage("Ready. File ▸ Open project (Ctrl+O) or New project (Ctrl+N).")
        geo = self.settings.value("geometry")
        if geo is not None:
            self.restoreGeometry(geo)
        else:
            self.resize(1400, 860)
        st = self.settings.value("window_state")
        if st is not None:
            self.restoreState(st)

    # ------------------------------------------------------------------ menus
    def _act(self, menu, text, fn, key=None):
        a = QAction(text, self)
        if key:
            a.setShortcut(QKeySequence(key))
        a.triggered.connect(lambda checked=False: fn())
        menu.addAction(a)
        return a

    def _build_menus(self):
        mb = self.menuBar()
        f = mb.addMenu("&File")
        self._act(f, "New project ...", self._new_project_dialog, "Ctrl+N")
        self._act(f, "Open project ...", self._open_project_dialog, "Ctrl+O")
        f.addAction(self.label_tab.actions["save"])
        f.addSeparator()
        self._act(f, "Import .pts / .asf files ...", lambda: self._import_dialog("landmarks"))
        self._act(f, "Import COCO keypoints ...", lambda: self._import_dialog("coco"))
        self._act(f, "Export .pts ...", lambda: self._export_dialog("pts"))
        self._act(f, "Export .asf ...", lambda: self._export_dialog("asf"))
        self._act(f, "Export COCO keypoints ...", lambda: self._export_dialog("coco"))
        f.addSeparator()
        self._act(f, "Check images on disk", self.check_images)
        self._act(f, "Reset damaged annotation", self.label_tab.reset_annotation)
        f.addSeparator()
        self._act(f, "Quit", self.close, "Ctrl+Q")
        e = mb.addMenu("&Edit")
        e.addAction(self.label_tab.actions["undo"])
        e.addAction(self.label_tab.actions["redo"])
        e.addSeparator()
        for k in ("select_all", "select_group", "toggle_occluded", "toggle_lock", "mirror", "delete_points"):
            e.addAction(self.label_tab.actions[k])
        lab = mb.addMenu("&Label")
        for k in ("verify", "verify_next", "replace", "place_mean", "next_image", "prev_image", "next_unverified"):
            lab.addAction(self.label_tab.actions[k])
        v = mb.addMenu("&View")
        for k in ("fit", "zoom_in", "zoom_out", "reset_levels"):
            v.addAction(self.label_tab.actions[k])
        v.addAction(self.live_dock.toggleViewAction())
        v.addSeparator()
        self._act(v, "Autosave interval ...", self._autosave_dialog)
        h = mb.addMenu("&Help")
        h.addAction(self.label_tab.actions["help"])

    # ------------------------------------------------------------------ messages
    def show_status(self, text):
        """Status bar message."""
        self.statusBar().showMessage(text, 15000)

    def show_error(self, title, message):
        """Record the error and show it in a non-blocking message box."""
        self.errors.append((title, message))
        self.statusBar().showMessage(f"{title}: {message}", 30000)
        if self.show_error_dialogs:
            box = QMessageBox(QMessageBox.Warning, title, message, QMessageBox.Ok, self)
            box.setAttribute(Qt.WA_DeleteOnClose)
            box.finished.connect(lambda _r, b=box: self._boxes.remove(b) if b in self._boxes else None)
            self._boxes.append(box)
            box.open()

    def report_error(self, title, exc):
        """Slot guard target (see :func:`labeler.workers.guarded`)."""
        self.show_error(title, str(exc) if isinstance(exc, WorkbenchError) else f"{type(exc).__name__}: {exc}")

    def _ask_restore(self, images):
        """Offer to restore journalled edits found after a crash (restores without asking in tests)."""
        if not self.show_error_dialogs:
            return True
        r = QMessageBox.question(self, "Recover unsaved work",
                                 f"The last session ended without saving edits of {len(images)} image(s):\n"
                                 + "\n".join(images[:10]) + ("\n..." if len(images) > 10 else "")
                                 + "\n\nRestore them?", QMessageBox.Yes | QMessageBox.No, QMessageBox.Yes)
        return r == QMessageBox.Yes

    # ------------------------------------------------------------------ project
    @guarded("Cannot open the project")
    def open_project(self, path):
        """Open a project folder (or its ``project.json``)."""
        proj = Project.open(path)
        self._set_project(proj)
        return proj

    @guarded("Cannot create the project")
    def new_project(self, folder, images=None, template="ibug68"):
        """Create a project over the images in ``folder`` and open it."""
        proj = Project.create(folder, images, template)
        for kind in ("asf", "pts"):
            res = proj.import_landmark_files(suffixes=(f".{kind}",))
            if res["imported"]:
                self.show_status(f"Imported {res['imported']} existing .{kind} annotations.")
        self._set_project(proj)
        return proj

    def _set_project(self, proj):
        if self.project is not None and not self.label_tab.close_project():
            raise WorkbenchError("the current project could not be saved; fix that first")
        self.project = proj
        self.label_tab.set_project(proj)
        self.train_tab.set_project(proj)
        self.animator_tab.set_project(proj)
        self.settings.setValue("last_project", proj.folder)
        self._update_title()
        restored = self.label_tab.restored
        if restored:
            self.show_status(f"Recovered unsaved edits of {len(restored)} image(s) from the last session.")

    def _update_title(self):
        if self.project is None:
            self.setWindowTitle("AAM Workbench")
            return
        c = self.project.counts()
        self.setWindowTitle(f"AAM Workbench — {os.path.basename(self.project.folder)} "
                            f"({c['verified']}/{len(self.project)} verified)")

    @guarded("Cannot use the trained model")
    def _model_trained(self, model):
        """The Train tab trained ``model``: the Label tab places with it, the Animate tab and the
        live dock fit with it."""
        self.label_tab.set_project_model(model, len(self.train_tab.trained_items))
        self.animator_tab.set_model(model)
        self.live_dock.set_model(model)
        self.model_trained.emit(model)

    @guarded("Cannot check the images")
    def check_images(self):
        """Report images missing or changed on disk."""
        if self.project is None:
            return None
        rep = self.project.check_images()
        if rep.ok:
            self.show_status(rep.report())
        else:
            self.show_error("Images changed or missing", rep.report())
        return rep

    # ------------------------------------------------------------------ dialogs
    def _new_project_dialog(self):
        folder = QFileDialog.getExistingDirectory(self, "Folder with the images (the project is created in it)")
        if not folder:
            return
        from aam.templates import BUILTIN_TEMPLATES

        names = list(BUILTIN_TEMPLATES) + ["custom template file ..."]
        name, ok = QInputDialog.getItem(self, "Template", "Landmark template", names, 0, False)
        if not ok:
            return
        if name.startswith("custom"):
            name, _ = QFileDialog.getOpenFileName(self, "Template file", folder, "Template (*.json *.yaml *.yml)")
            if not name:
                return
        self.new_project(folder, None, name)

    def _open_project_dialog(self):
        start = self.settings.value("last_project", os.getcwd())
        folder = QFileDialog.getExistingDirectory(self, "Project folder", start)
        if folder:
            self.open_project(folder)

    @guarded("Import failed")
    def _import_dialog(self, kind):
        if self.project is None:
            raise WorkbenchError("open a project first")
        if not self.label_tab.save_all():
            raise WorkbenchError("could not save the current edits; nothing imported")
        if kind == "coco":
            path, _ = QFileDialog.getOpenFileName(self, "COCO keypoints", self.project.folder, "JSON (*.json)")
            if not path:
                return
            res = self.project.import_coco(path)
        else:
            folder = QFileDialog.getExistingDirectory(self, "Folder with .pts / .asf files", self.project.folder)
            if not folder:
                return
            res = self.project.import_landmark_files(folder)
        self._after_import(res)

    def _after_import(self, res):
        # edits were saved before the import; reload so the editor shows the imported points
        self.label_tab.close_project()
        self.label_tab.set_project(self.project)
        msg = f"Imported {res['imported']}, skipped {res['skipped']} already verified."
        if res["errors"]:
            self.show_error("Some files could not be imported",
                            msg + "\n" + "\n".join(f"{f}: {m}" for f, m in res["errors"][:20]))
        else:
            self.show_status(msg)

    @guarded("Export failed")
    def _export_dialog(self, kind):
        if self.project is None:
            raise WorkbenchError("open a project first")
        if not self.label_tab.save_all():
            raise WorkbenchError("could not save the current edits; nothing exported")
        if kind == "coco":
            path, _ = QFileDialog.getSaveFileName(self, "COCO keypoints", os.path.join(self.project.folder, "keypoints.json"),
                                                  "JSON (*.json)")
            if path:
                n = self.project.export_coco(path)
                self.show_status(f"Wrote {n} annotations to {path}")
            return
        folder = QFileDialog.getExistingDirectory(self, f"Folder for the .{kind} files")
        if folder:
            out = self.project.export_pts(folder) if kind == "pts" else self.project.export_asf(folder)
            self.show_status(f"Wrote {len(out)} .{kind} files to {folder}")

    def _autosave_dialog(self):
        cur = int(self.settings.value("autosave_s", 30))
        v, ok = QInputDialog.getInt(self, "Autosave", "Autosave every (seconds, 0 = only on image switch)", cur, 0, 3600)
        if ok:
            self.settings.setValue("autosave_s", v)
            self.label_tab.set_autosave_interval(v)

    # ------------------------------------------------------------------ closing
    def closeEvent(self, ev):  # noqa: N802
        if not self.label_tab.save_all():
            r = QMessageBox.question(self, "Unsaved work", "Some annotations could not be saved (see the message). "
                                     "They are kept in the recovery journal. Quit anyway?")
            if r != QMessageBox.Yes:
                ev.ignore()
                return
        self.label_tab.close_project()
        self.settings.setValue("geometry", self.saveGeometry())
        self.settings.setValue("window_state", self.saveState())
        self.settings.setValue("live_dock_visible", self.live_dock.isVisible())
        self.animator_tab.shutdown()
        self.live_dock.shutdown()
        super().closeEvent(ev)
