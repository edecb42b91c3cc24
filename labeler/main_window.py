"""The main window: tabs Label | Train | Animate, a dockable live preview, menus, settings.

The Animate tab (:class:`animator.ui.animate_tab.AnimatorTab`) and the live-preview dock
(:class:`animator.ui.live_dock.LiveDock`) are built here like the other tabs; the window hands
the tab to the dock, and hands a model trained in the Train tab to the Label tab, the Animate tab
and the dock.
"""

import json
import os
import sys

from PySide6.QtCore import QEvent, QProcess, QSettings, QSize, Qt, QTimer, Signal
from PySide6.QtGui import QAction, QGuiApplication, QKeySequence
from PySide6.QtWidgets import QFileDialog, QFrame, QInputDialog, QMainWindow, QMessageBox, QScrollArea, QTabWidget

from aam.errors import WorkbenchError
from animator.ui import gui_gc
from animator.ui.animate_tab import AnimatorTab
from animator.ui.live_dock import LiveDock

from .label_tab import LabelTab
from .project import PROJECT_FILE, Project, ProjectLockedError, ProjectReadOnlyError, _writable_folder
from .seed_data import seed_folders, set_seed_folders
from .train_tab import TrainTab
from .workers import guarded

MAX_RECENT = 8


class FitScrollArea(QScrollArea):
    """A scroll area that gives its widget the whole viewport and scrolls only below the widget's
    minimum size (a plain resizable QScrollArea scrolls a page with word-wrapped labels at its
    preferred height, even on a screen where the page fits)."""

    def __init__(self, widget, parent=None):
        super().__init__(parent)
        self.setWidgetResizable(False)
        self.setWidget(widget)
        self.setFrameShape(QFrame.NoFrame)
        self.setMinimumSize(320, 240)
        widget.installEventFilter(self)

    def _fit(self):
        w = self.widget()
        if w is None:
            return
        need = w.minimumSizeHint().expandedTo(w.minimumSize())
        vp = self.maximumViewportSize()  # the viewport without scroll bars
        size = QSize(max(vp.width(), need.width()), max(vp.height(), need.height()))
        # a scroll bar in one direction takes room from the other
        if size.width() > vp.width():
            size.setHeight(max(vp.height() - self.horizontalScrollBar().sizeHint().height(), need.height()))
        if size.height() > vp.height():
            size.setWidth(max(vp.width() - self.verticalScrollBar().sizeHint().width(), need.width()))
        if w.size() != size:
            w.resize(size)

    def resizeEvent(self, ev):  # noqa: N802 - Qt API
        super().resizeEvent(ev)
        self._fit()

    def eventFilter(self, obj, ev):  # noqa: N802 - Qt API
        if obj is self.widget() and ev.type() == QEvent.LayoutRequest:
            QTimer.singleShot(0, self._fit)
        return super().eventFilter(obj, ev)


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
        self._synthetic_proc = None  # the rendering of File ▸ Seed data: add synthetic faces

        # before any tab starts a worker thread: a collection there could destroy Qt objects and
        # deadlock with this thread (animator.ui.gui_gc)
        gui_gc.install()
        self.tabs = QTabWidget()
        self.label_tab = LabelTab(self.settings)
        self.label_tab.recovery_policy = "ask"
        self.label_tab.ask_restore = self._ask_restore
        self.train_tab = TrainTab(self.settings)
        self.animator_tab = AnimatorTab(settings=self.settings)
        # each tab scrolls when the screen is smaller than its minimum size, so the window always
        # fits the screen (with the live dock too) and nothing is squeezed until it clips
        for tab, name in ((self.label_tab, "Label"), (self.train_tab, "Train"), (self.animator_tab, "Animate")):
            self.tabs.addTab(self._scrolled(tab), name)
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
        self.label_tab.counts_changed.connect(self._counts_changed)
        #: what to do when another window holds the project: "ask" (a dialog), "read_only" or "refuse"
        self.locked_policy = "ask"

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
        self.fit_to_screen()
        # showing the live dock must not push the window past the screen (and hiding it gives the width back)
        self.live_dock.visibilityChanged.connect(lambda _v: QTimer.singleShot(0, self.fit_to_screen))

    @staticmethod
    def _scrolled(widget):
        return FitScrollArea(widget)

    def tab_widget(self, index):
        """The tab widget itself (Label, Train or Animate), not the scroll area around it."""
        return self.tabs.widget(index).widget()

    # ------------------------------------------------------------------ geometry
    def available_geometry(self):
        """The available geometry of the screen the window is on (or the primary screen)."""
        scr = self.screen() if self.windowHandle() is not None else None
        scr = scr or QGuiApplication.primaryScreen()
        return scr.availableGeometry() if scr is not None else None

    def fit_to_screen(self):
        """Shrink (and move) the window so it fits the screen it is on; returns the new size."""
        avail = self.available_geometry()
        if avail is None or self.isMaximized() or self.isFullScreen():
            return self.size()
        frame_extra_w = max(self.frameGeometry().width() - self.width(), 0)
        frame_extra_h = max(self.frameGeometry().height() - self.height(), 0)
        w = min(self.width(), avail.width() - frame_extra_w)
        h = min(self.height(), avail.height() - frame_extra_h)
        if (w, h) != (self.width(), self.height()):
            self.resize(w, h)
        g = self.frameGeometry()
        x = min(max(g.x(), avail.x()), avail.right() - g.width() + 1)
        y = min(max(g.y(), avail.y()), avail.bottom() - g.height() + 1)
        if (x, y) != (g.x(), g.y()):
            self.move(x, y)
        return self.size()

    def _counts_changed(self, counts):
        self.train_tab.update_info(counts)
        self._update_title(counts)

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
        self.recent_menu = f.addMenu("Recent projects")
        self._update_recent_menu()
        self._act(f, "Locate image folder ...", self._locate_images_dialog)
        self._act(f, "Seed data: add a labelled folder ...", self._seed_folder_dialog)
        self._act(f, "Seed data: add synthetic faces (rendered here)", self.add_synthetic_seed)
        self._act(f, "Seed data: clear", self.clear_seed_data)
        f.addAction(self.label_tab.actions["save"])
        f.addSeparator()
        self._act(f, "Import .pts / .asf files ...", lambda: self._import_dialog("landmarks"))
        self._act(f, "Import COCO keypoints ...", lambda: self._import_dialog("coco"))
        from .ui_video import add_video_actions  # Import video ..., Interpolate between verified frames
        add_video_actions(self, f)
        self._act(f, "Export .pts ...", lambda: self._export_dialog("pts"))
        self._act(f, "Export .asf ...", lambda: self._export_dialog("asf"))
        self._act(f, "Export COCO keypoints ...", lambda: self._export_dialog("coco"))
        f.addAction(self.animator_tab.export_action)  # the Animate tab's last run, as glTF / Live Link Face / CSV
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
        lab.addSeparator()
        lab.addAction(self.label_tab.actions["remove_face"])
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
    def open_project(self, path, read_only=False):
        """Open a project folder (or its ``project.json``) for writing.

        When another window holds the project (:class:`labeler.project.ProjectLockedError`) it
        opens read-only after asking (:attr:`locked_policy`); a folder that cannot be written
        opens read-only with a message. A lock left by a crashed window is taken over.
        """
        proj = Project.open(path, read_only=read_only)
        if not read_only:
            try:
                stale = proj.lock_for_writing()
            except ProjectLockedError as e:
                if not self._accept_read_only(str(e)):
                    raise
                proj = Project.open(path, read_only=True)
                proj.read_only_reason = "open read-only: another window writes it"
                self.show_status(str(e))
            except ProjectReadOnlyError as e:
                proj = Project.open(path, read_only=True)
                proj.read_only_reason = "open read-only: its folder is not writable"
                self.show_error("Project opened read-only", str(e))
            else:
                if stale:
                    self.show_status(f"Took over the lock left by {proj.lock.describe(stale)} "
                                     "(that session ended without closing the project).")
        try:
            self._set_project(proj)
        except WorkbenchError:
            proj.close()
            raise
        return proj

    def _accept_read_only(self, message):
        if self.locked_policy == "read_only":
            return True
        if self.locked_policy == "refuse" or not self.show_error_dialogs:
            return False
        r = QMessageBox.question(self, "Project in use", message + "\n\nOpen it read-only?",
                                 QMessageBox.Yes | QMessageBox.No, QMessageBox.Yes)
        return r == QMessageBox.Yes

    @guarded("Cannot create the project")
    def new_project(self, folder, images=None, template="ibug68"):
        """Create a project in ``folder`` over the images in ``images`` (a folder, possibly read-only
        and elsewhere; default ``folder`` itself) and open it."""
        proj = Project.create(folder, images, template)
        proj.lock_for_writing()
        for kind in ("asf", "pts"):
            res = proj.import_landmark_files(suffixes=(f".{kind}",))
            if res["imported"]:
                self.show_status(f"Imported {res['imported']} existing .{kind} annotations.")
        try:
            self._set_project(proj)
        except WorkbenchError:
            proj.close()
            raise
        return proj

    def _set_project(self, proj):
        old = self.project
        if old is not None and not self.label_tab.close_project():
            raise WorkbenchError("the current project could not be saved; fix that first")
        if old is not None and old is not proj:
            old.close()
        self.project = proj
        self.label_tab.set_project(proj)
        self.train_tab.set_project(proj)
        self.animator_tab.set_project(proj)
        self.settings.setValue("last_project", proj.folder)
        self.add_recent(proj.folder)
        self._update_title()
        restored = self.label_tab.restored
        if restored:
            self.show_status(f"Recovered unsaved edits of {len(restored)} image(s) from the last session.")

    def _update_title(self, counts=None):
        if self.project is None:
            self.setWindowTitle("AAM Workbench")
            return
        c = counts if counts is not None else self.label_tab.live_counts()
        ro = " [read-only]" if self.project.read_only else ""
        self.setWindowTitle(f"AAM Workbench — {os.path.basename(self.project.folder)}{ro} "
                            f"({c['verified']}/{len(self.project)} verified)")

    # ------------------------------------------------------------------ recent projects, image folder
    def recent_projects(self):
        """Recently opened project folders, newest first (only those that still exist)."""
        v = self.settings.value("recent_projects") or []
        if isinstance(v, str):
            v = [v]
        return [p for p in v if isinstance(p, str) and os.path.isfile(os.path.join(p, PROJECT_FILE))]

    def add_recent(self, folder):
        """Put ``folder`` first in File ▸ Recent projects."""
        v = [p for p in self.recent_projects() if os.path.abspath(p) != os.path.abspath(folder)]
        self.settings.setValue("recent_projects", [folder] + v[:MAX_RECENT - 1])
        self._update_recent_menu()

    def _update_recent_menu(self):
        self.recent_menu.clear()
        items = self.recent_projects()
        for p in items:
            a = self.recent_menu.addAction(f"{os.path.basename(p)}  —  {p}")
            a.triggered.connect(lambda checked=False, path=p: self.open_project(path))
        self.recent_menu.setEnabled(bool(items))

    @guarded("Cannot use that image folder")
    def locate_images(self, folder):
        """Point the open project at its moved image folder; returns how many images were found."""
        if self.project is None:
            raise WorkbenchError("open a project first")
        n = self.project.relocate_images(folder)
        self.label_tab.close_project()
        self.label_tab.set_project(self.project)
        self.show_status(f"Image folder set to {folder}: {n} of {len(self.project)} images found.")
        return n

    def _locate_images_dialog(self):
        if self.project is None:
            return
        folder = QFileDialog.getExistingDirectory(self, "Where is the image folder now?",
                                                  os.path.dirname(self.project.image_root))
        if folder:
            self.locate_images(folder)

    @guarded("Cannot use the seed data")
    def add_seed_folder(self, folder):
        """Add a labelled folder (images + ``.pts``/``.asf``) to the project's seed data
        (:mod:`labeler.seed_data`); the project model retrains with it at once."""
        if self.project is None:
            raise WorkbenchError("open a project first")
        folders = seed_folders(self.project)
        full = os.path.abspath(folder)
        if full not in folders:
            folders.append(full)
        set_seed_folders(self.project, folders)  # ProjectError naming an unusable folder
        self.label_tab.seed_data_changed()
        self.show_status(f"Seed data: {len(folders)} folder(s); the project model is retrained with them.")

    @guarded("Cannot make the synthetic faces")
    def add_synthetic_seed(self, n_images=None):
        """Render the synthetic-faces sample (400 images of 50 random people with exact 68 iBUG
        points, :mod:`sample_projects.materialise`; once, then cached) and add its images to the
        project's seed data: a first model for a project of real photos that has nothing
        labelled yet.

        The rendering runs as ``aam-workbench sample synthetic-faces`` in its own process (its
        progress lines reach the status bar): it opens its own OpenGL context and runs a minute
        of Python, neither of which should share this process with the window's.

        Parameters
        ----------
        n_images : int, optional
            Images to render (the sample's 400 by default).

        Returns
        -------
        PySide6.QtCore.QProcess or None
            The rendering process (None when the sample was already rendered and is added at once).
        """
        from sample_projects.materialise import is_materialised, load_manifest, sample_folder, sample_images

        if self.project is None:
            raise WorkbenchError("open a project first")
        sample = load_manifest("synthetic-faces")
        if self.project.template.n_points != 68:
            raise WorkbenchError(f"the synthetic faces carry the 68 {sample['template']} points; this project's "
                                 f"template has {self.project.template.n_points}")
        if is_materialised("synthetic-faces", n_images):
            self.add_seed_folder(sample_images(sample_folder("synthetic-faces", n_images)))
            return None
        if self._synthetic_proc is not None and self._synthetic_proc.state() != QProcess.NotRunning:
            self.show_status("Synthetic faces: already rendering ...")
            return self._synthetic_proc
        proc = QProcess(self)
        proc.setProgram(sys.executable)
        proc.setArguments(["-m", "labeler.cli", "sample", "synthetic-faces"]
                          + (["--n-images", str(int(n_images))] if n_images else []))
        project = self.project
        err, pending = [], [""]

        def read_progress():
            # whole lines only: a report may arrive split over two reads
            text = pending[0] + bytes(proc.readAllStandardError()).decode("utf-8", "replace")
            *lines, pending[0] = text.split("\n")
            if proc.state() == QProcess.NotRunning and pending[0]:
                lines, pending[0] = lines + [pending[0]], ""
            for line in lines:
                parts = line.split(" ", 3)
                if parts[0] == "progress" and len(parts) >= 3 and parts[1].isdigit() and parts[2].isdigit():
                    pct = 100 * int(parts[1]) // max(int(parts[2]), 1)
                    self.show_status(f"Synthetic faces: {parts[3] if len(parts) > 3 else ''} ({pct}%)")
                elif line.strip():
                    err.append(line)

        def finished(code, _status):
            read_progress()
            out = bytes(proc.readAllStandardOutput()).decode("utf-8", "replace").strip().splitlines()
            if code != 0 or not out:
                self.show_error("Cannot make the synthetic faces",
                                "\n".join(err[-8:]) or f"the rendering process ended with status {code}")
                return
            try:
                folder = json.loads(out[-1])["images"]
            except (ValueError, KeyError, TypeError):
                self.show_error("Cannot make the synthetic faces", f"unexpected answer from the rendering process: {out[-1][:200]}")
                return
            self._synthetic_seed_ready(folder, project)

        proc.readyReadStandardError.connect(read_progress)
        proc.finished.connect(finished)
        proc.errorOccurred.connect(lambda e: self.show_error("Cannot make the synthetic faces",
                                                             f"cannot start {sys.executable} ({e})")
                                   if e == QProcess.FailedToStart else None)
        proc.start()
        self._synthetic_proc = proc
        n = n_images or sample["source"][0]["n_images"]
        self.show_status(f"Synthetic faces: rendering {n} images of random people (about a minute for 400, once) ...")
        return proc

    def _synthetic_seed_ready(self, folder, project):
        if self.project is not project:  # another project was opened while the faces rendered
            self.show_status(f"Synthetic faces rendered in {folder}; add them with File ▸ Seed data.")
            return
        self.add_seed_folder(folder)

    @guarded("Cannot clear the seed data")
    def clear_seed_data(self):
        """The project model learns from the project's own verified images only again."""
        if self.project is None:
            raise WorkbenchError("open a project first")
        set_seed_folders(self.project, [])
        self.label_tab.seed_data_changed()
        self.show_status("Seed data cleared: the project model learns from this project's images only.")

    def _seed_folder_dialog(self):
        if self.project is None:
            return
        folder = QFileDialog.getExistingDirectory(self, "Labelled folder to seed the project model with",
                                                  os.path.dirname(self.project.folder))
        if folder:
            self.add_seed_folder(folder)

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
        images = QFileDialog.getExistingDirectory(self, "Folder with the images")
        if not images:
            return
        folder = images
        if not _writable_folder(images) or os.path.isfile(os.path.join(images, PROJECT_FILE)):
            # a read-only dataset: the project (annotations, journal) goes elsewhere, the images stay
            folder = QFileDialog.getExistingDirectory(
                self, "The image folder is read-only: choose a folder for the project (the images are not copied)",
                os.path.expanduser("~"))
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
        self.new_project(folder, images, name)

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
            r = (QMessageBox.Yes if not self.show_error_dialogs else
                 QMessageBox.question(self, "Unsaved work", "Some annotations could not be saved (see the message). "
                                      "They are kept in the recovery journal. Quit anyway?"))
            if r != QMessageBox.Yes:
                ev.ignore()
                return
        # background work stops before its widgets go (a running QThread destroyed aborts Qt)
        self.train_tab.shutdown()
        if self._synthetic_proc is not None and self._synthetic_proc.state() != QProcess.NotRunning:
            self._synthetic_proc.kill()  # its unfinished sample stays a .partial folder, never used
            self._synthetic_proc.waitForFinished(5000)
        self.label_tab.close_project()
        if self.project is not None:
            self.project.close()
        self.settings.setValue("geometry", self.saveGeometry())
        self.settings.setValue("window_state", self.saveState())
        self.settings.setValue("live_dock_visible", self.live_dock.isVisible())
        self.animator_tab.shutdown()
        self.live_dock.shutdown()
        super().closeEvent(ev)
