"""The main window: tabs Label | Train | Animate, a dockable live preview, menus, settings.

The Animate tab and the live-preview dock come from :mod:`animator` and are imported lazily; if
that fails the window still works and shows "Animator unavailable: <reason>" in their place.
"""

import importlib
import os

from PySide6.QtCore import QSettings, Qt, Signal
from PySide6.QtGui import QAction, QKeySequence
from PySide6.QtWidgets import (QDockWidget, QFileDialog, QInputDialog, QLabel, QMainWindow, QMessageBox, QTabWidget,
                               QWidget)

from aam.errors import WorkbenchError

from .label_tab import LabelTab
from .project import Project
from .train_tab import TrainTab
from .workers import guarded


def _placeholder(reason):
    lab = QLabel(f"Animator unavailable: {reason}")
    lab.setAlignment(Qt.AlignCenter)
    lab.setWordWrap(True)
    lab.setObjectName("animator_placeholder")
    return lab


def _load_widget(module, class_names, settings, parent):
    """Instantiate the first class of ``class_names`` found in ``module``; ``(widget, None)`` or
    ``(None, reason)``."""
    try:
        mod = importlib.import_module(module)
    except Exception as e:  # noqa: BLE001 - any import problem becomes the placeholder's reason
        return None, f"{module} could not be imported ({type(e).__name__}: {e})"
    cls = next((getattr(mod, n) for n in class_names if hasattr(mod, n)), None)
    if cls is None:
        return None, f"{module} has none of {', '.join(class_names)}"
    for kwargs in ({"settings": settings, "parent": parent}, {"parent": parent}, {}):
        try:
            return cls(**kwargs), None
        except TypeError:
            continue
        except Exception as e:  # noqa: BLE001
            return None, f"{cls.__name__} failed to start ({type(e).__name__}: {e})"
    return None, f"{cls.__name__} could not be constructed"


def offer_model(widget, model):
    """Hand a trained AAM to an animator widget, whatever its method is called."""
    for name in ("set_model", "set_aam", "load_model", "use_model"):
        fn = getattr(widget, name, None)
        if callable(fn):
            fn(model)
            return True
    return False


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
        w, reason = _load_widget("animator.ui.animate_tab", ("AnimatorTab", "AnimateTab"), self.settings, None)
        self.animator_tab = w if w is not None else _placeholder(reason)
        self.animator_reason = reason
        self.tabs.addTab(self.animator_tab, "Animate")
        self.setCentralWidget(self.tabs)

        d, reason = _load_widget("animator.ui.live_dock", ("LiveDock", "LivePreviewDock", "LivePreview"), self.settings, None)
        if isinstance(d, QDockWidget):
            self.live_dock = d
        else:
            self.live_dock = QDockWidget("Live preview", self)
            self.live_dock.setWidget(d if d is not None else _placeholder(reason))
        self.live_dock.setObjectName("live_dock")
        self.live_reason = reason
        self.addDockWidget(Qt.RightDockWidgetArea, self.live_dock)
        self.live_dock.setVisible(self.settings.value("live_dock_visible", "false") in ("true", True))

        for src in (self.label_tab, self.train_tab):
            src.status_message.connect(self.show_status)
            src.error.connect(self.show_error)
        if self.animator_reason is None and hasattr(self.live_dock, "set_animator_tab"):
            try:
                self.live_dock.set_animator_tab(self.animator_tab)
            except Exception as e:  # noqa: BLE001
                self.live_reason = f"could not connect to the Animate tab ({e})"
        for w in (self.animator_tab, self.live_dock.widget()):
            sig = getattr(w, "status_message", None)
            if sig is not None and hasattr(sig, "connect"):
                sig.connect(self.show_status)
            err = getattr(w, "error", None)
            if err is not None and hasattr(err, "connect"):
                err.connect(self.show_error)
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
        for w in (self.animator_tab, self.live_dock.widget()):
            fn = getattr(w, "set_project", None)
            if callable(fn):
                try:
                    fn(proj)
                except Exception as e:  # noqa: BLE001
                    self.show_status(f"Animator could not take the project: {e}")
        self.settings.setValue("last_project", proj.folder)
        self._update_title()
        restored = getattr(self.label_tab, "restored", [])
        if restored:
            self.show_status(f"Recovered unsaved edits of {len(restored)} image(s) from the last session.")

    def _update_title(self):
        if self.project is None:
            self.setWindowTitle("AAM Workbench")
            return
        c = self.project.counts()
        self.setWindowTitle(f"AAM Workbench — {os.path.basename(self.project.folder)} "
                            f"({c['verified']}/{len(self.project)} verified)")

    def _model_trained(self, model):
        self.label_tab.set_project_model(model, len(self.train_tab.trained_items))
        for w in (self.animator_tab, self.live_dock.widget()):
            try:
                offer_model(w, model)
            except Exception as e:  # noqa: BLE001
                self.show_status(f"Animator could not take the model: {e}")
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
        for w in (self.animator_tab, self.live_dock.widget()):
            fn = getattr(w, "shutdown", None) or getattr(w, "stop", None)
            if callable(fn):
                try:
                    fn()
                except Exception:  # noqa: BLE001
                    pass
        super().closeEvent(ev)
