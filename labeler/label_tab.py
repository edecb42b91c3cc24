"""The Label tab: image list, landmark editor and the labelling workflow around them.

Workflow per image: open -> (if unlabelled) detect the face and place the initial model, refined
by the project model once one exists -> the user drags what is wrong -> verify -> next
unverified. Every edit is an undo command on the image's own stack; unsaved edits are journalled
(:mod:`labeler.recovery`) and saved on image switch, on a timer and on close. When enough images
are verified the project model is (re)trained in the background
(:class:`labeler.placement_service.RetrainPolicy`).

Group photos: every face of an image is its own record (face selector, Add face, Remove face). The
image is searched for faces once per session (by its first placement, or in the background when it
opens already labelled); the canvas draws the other faces and the detected faces nobody labelled
yet, and a click on one, or a box drawn with Alt+drag (or B, then drag), labels that person. A face
is always placed from the detection that overlaps it, never another person's (:func:`face_detection`).
When the face shown is only the program's own placement, untouched (:meth:`LabelTab.is_unedited_auto`),
a click on a detected face moves that face there instead of adding one: the automatic placement
had landed on the wrong person. *Remove face* takes a face away (its record is kept as a backup,
:meth:`labeler.project.Project.remove_face`).
"""

import os
import time

import numpy as np
from PySide6.QtCore import QSettings, Qt, QTimer, Signal
from PySide6.QtGui import QUndoGroup, QUndoStack
from PySide6.QtWidgets import (QCheckBox, QComboBox, QFormLayout, QGroupBox, QHBoxLayout, QLabel, QPushButton, QSpinBox,
                               QSplitter, QUndoView, QVBoxLayout, QWidget)

from aam.errors import ImageLoadError, ProjectError, WorkbenchError
from aam.imageio import load_image

from .editor import LandmarkEditor
from .placement_service import PlacementService, RetrainPolicy, free_detections, is_labelled, train_project_model
from .project import ACTION_TAGS, face_status, renumber_face_keys
from .recovery import RecoveryJournal
from .shortcuts import make_actions
from .thumbnails import ThumbnailPanel
from .undo_commands import AnnotationDoc, SetActionCommand, SetStatusCommand
from .workers import Task, guarded

DEFAULT_AUTOSAVE_S = 30


def face_detection(detections, shape, other_shapes, min_iou=0.05, max_other_iou=0.3):
    """The detection a face of a group photo is placed from.

    A face that has points takes the detection overlapping it most (none: ``None``); a new face
    takes the best detection that no other face of the image covers. Never another person's face.
    """
    from animator.face_pipeline import box_iou, choose_face, shape_box

    dets = list(detections)
    shape = np.asarray(shape, dtype=np.float64)
    if is_labelled(shape):
        own = shape_box(shape)
        scored = [(box_iou(d.box, own), d) for d in dets]
        scored = [(o, d) for o, d in scored if o >= min_iou]
        return max(scored, key=lambda od: od[0])[1] if scored else None
    return choose_face(free_detections(dets, other_shapes, max_other_iou), "best")


def box_detection(box):
    """A :class:`aam.detection.Detection` for a box ``(x, y, w, h)`` the user drew around a face.

    The box is taken for a detector's square face box: centre kept, side the geometric mean of
    width and height, no roll.

    Raises
    ------
    ModelError
        The box has no area.
    """
    from aam.detection import Detection
    from aam.errors import ModelError

    x, y, w, h = (float(v) for v in box)
    if not (w > 0 and h > 0):
        raise ModelError(f"a face box needs a width and a height, got {w:g} x {h:g} px")
    return Detection(center=(x + w / 2, y + h / 2), size=float(np.sqrt(w * h)), roll_deg=0.0, source="box")


def own_detection(shape, template):
    """The detection a labelled face's own points correspond to (for a face no detector finds).

    From the outer eye corners when both are placed (:func:`aam.placement.shape_to_detection`),
    else from the box of its points; ``None`` when fewer than three points are placed.
    """
    from aam.placement import shape_to_detection
    from animator.face_pipeline import shape_box

    s = np.asarray(shape, dtype=np.float64)
    if not is_labelled(s):
        return None
    if np.isfinite(s).all():
        return shape_to_detection(s, template)
    return box_detection(shape_box(s))


#: a placement that arrived less than this long ago is not verified by a key press: the user has
#: not seen it yet (the key may have been queued behind the result)
MIN_VIEW_S = 0.4


def _train_from_paths(paths, shapes, template, service=None, keys=None, max_prior=60, progress=None, seed=None):
    """Load the verified images and train the project model
    (:func:`.placement_service.train_project_model`); runs in a worker thread.

    Verified images that have not yet taught the placement prior (imported annotations, images
    verified in an earlier session) are run through the detector too, up to ``max_prior`` of them.
    ``seed`` (image paths and shapes of the project's seed data) is learnt from too.
    """
    images = []
    taught = 0
    for k, p in enumerate(paths):
        img = load_image(p)
        images.append(img)
        if (service is not None and keys is not None and keys[k] is not None and not service.has_example(keys[k])
                and taught < max_prior):
            service.learn(service.detect(img), shapes[k], keys[k])
            taught += 1
        if progress:
            progress(k + 1, 2 * len(paths), f"loading {os.path.basename(p)}")

    def prog(done, total, message=""):
        if progress:
            progress(len(paths) + int(done * len(paths) / max(total, 1)), 2 * len(paths), message)

    return train_project_model(images, shapes, template, progress=prog, seed=seed)


class LabelTab(QWidget):
    """Label images of a :class:`labeler.project.Project`.

    Signals
    -------
    status_message(str)
        For the status bar.
    error(str, str)
        Title and message of something that went wrong (the main window shows a message box).
    project_model_changed(object)
        The background-trained project model (an AAM) used for placement.
    image_changed(int)
        The image now shown.
    counts_changed(dict)
        ``{status: n}`` over the project as the user sees it (unsaved edits included).
    """

    status_message = Signal(str)
    error = Signal(str, str)
    project_model_changed = Signal(object)
    image_changed = Signal(int)
    counts_changed = Signal(dict)

    def __init__(self, settings=None, parent=None):
        super().__init__(parent)
        self.settings = settings if settings is not None else QSettings()
        self.project = None
        self.journal = None
        self.service = None
        self.current = None
        self.current_face = 1
        self.image = None
        self.docs = {}  # face key (image path, "path#2" for a second face) -> (AnnotationDoc, QUndoStack)
        self.async_placement = True
        self.auto_train = True
        self.recovery_policy = "restore"  # "restore", "discard" or "ask" (calls ask_restore(list of images))
        self.ask_restore = None
        self.last_error = None
        self.restored = []
        self.detector = None  # None: the default rotation-invariant detector
        self._place_task = None
        self._det_task = None
        self._train_task = None
        self._dets = {}        # image path -> every face detected in it (this session)
        self._offer_dets = []  # detections offered on the image shown (no face covers them)
        self._face_seed = {}   # face key -> the detection a face just added is placed from
        # face key -> the undo command of the placement the program chose the face for (no click, no box)
        self._own_placement = {}
        self._seed = ([], [])  # the project's seed data: image paths and shapes (labeler.seed_data)
        self._retrain_after = False  # the seed changed while a training ran: train again after it
        self._train_disabled = None
        self._placed_at = None  # (image index, time.monotonic()) of the last placement applied
        self._journal_failing = False
        self.min_view_s = MIN_VIEW_S
        self.undo_group = QUndoGroup(self)

        from aam.templates import IBUG68

        self.list_panel = ThumbnailPanel()
        self.list_panel.model.status_fn = self.live_status
        self.list_panel.model.face_status_fn = self.live_face_status
        self.list_panel.counts_fn = self.live_counts
        self.editor = LandmarkEditor(IBUG68)
        self.list_panel.image_activated.connect(self.open_image)
        self.editor.status_message.connect(self.status_message)
        self.editor.points_edited.connect(lambda idx: None)
        self.editor.face_clicked.connect(self.select_face)
        self.editor.offer_clicked.connect(self.label_offered_face)
        self.editor.face_box_drawn.connect(self.add_face_in_box)

        side = QWidget()
        sl = QVBoxLayout(side)
        self.name_label = QLabel("No project")
        self.name_label.setWordWrap(True)
        self.status_label = QLabel("")
        self.status_label.setWordWrap(True)
        nav = QHBoxLayout()
        self.prev_btn = QPushButton("◀ Prev")
        self.next_btn = QPushButton("Next ▶")
        self.next_unv_btn = QPushButton("Next unverified")
        for b in (self.prev_btn, self.next_btn, self.next_unv_btn):
            nav.addWidget(b)
        self.prev_btn.clicked.connect(lambda: self.go(-1))
        self.next_btn.clicked.connect(lambda: self.go(1))
        self.next_unv_btn.clicked.connect(lambda: self.go(1, unverified=True))
        self.verify_btn = QPushButton("✔ Verify && next (Ctrl+Enter)")
        self.verify_btn.clicked.connect(self.verify_and_next)
        self.replace_btn = QPushButton("Re-place (P)")
        self.replace_btn.clicked.connect(self.replace_points)
        self.mean_btn = QPushButton("Mean shape (Shift+P)")
        self.mean_btn.clicked.connect(lambda: self.replace_points(use_model=False))
        edit_row = QHBoxLayout()
        for text, fn in (("Occluded (O)", self.editor.toggle_occluded), ("Lock (L)", self.editor.toggle_lock),
                         ("Mirror (M)", self.editor.mirror_selection)):
            b = QPushButton(text)
            b.clicked.connect(lambda checked=False, f=fn: f())
            edit_row.addWidget(b)
        self.tag_combo = QComboBox()
        self.tag_combo.addItem("(no expression tag)", None)
        for t in ACTION_TAGS:
            self.tag_combo.addItem(t.replace("_", " "), t)
        self.tag_combo.activated.connect(self._tag_chosen)
        self.face_combo = QComboBox()
        self.face_combo.setToolTip("Each face of a group photo is its own record: points, status, tag, undo history")
        self.face_combo.activated.connect(lambda k: self.select_face(self.face_combo.itemData(k)))
        self.add_face_btn = QPushButton("Add face")
        self.add_face_btn.setToolTip("Label one more person in this photo (placed on a detected face no other face covers)")
        self.add_face_btn.clicked.connect(self.add_face)
        self.remove_face_btn = QPushButton("Remove face")
        self.remove_face_btn.setToolTip("Remove the face shown (Shift+Delete); its record is kept as a backup in "
                                        "annotations/. The only face of a photo is cleared instead")
        self.remove_face_btn.clicked.connect(self.remove_face)
        self.group_combo = QComboBox()
        self.group_combo.activated.connect(self._group_chosen)

        model_box = QGroupBox("Project model (placement)")
        ml = QFormLayout(model_box)
        self.model_label = QLabel("none yet")
        self.model_label.setWordWrap(True)
        self.min_spin = QSpinBox()
        self.min_spin.setRange(2, 1000)
        self.min_spin.setValue(int(self.settings.value("placement/min_verified", 8)))
        self.every_spin = QSpinBox()
        self.every_spin.setRange(1, 1000)
        self.every_spin.setValue(int(self.settings.value("placement/every", 10)))
        self.min_spin.valueChanged.connect(self._policy_changed)
        self.every_spin.valueChanged.connect(self._policy_changed)
        self.follow_check = QCheckBox("Points follow drags")
        self.follow_check.setToolTip(
            "While you drag a point, the points you have not moved yet follow it the way the project "
            "model and your earlier corrections say they are off (Ctrl+drag moves the point alone)")
        self.follow_check.setChecked(str(self.settings.value("placement/follow", "true")).lower() == "true")
        self.follow_check.toggled.connect(lambda on: self.settings.setValue("placement/follow", bool(on)))
        ml.addRow(self.model_label)
        ml.addRow("Train after verified", self.min_spin)
        ml.addRow("Retrain every", self.every_spin)
        ml.addRow(self.follow_check)

        sl.addWidget(self.name_label)
        face_row = QHBoxLayout()
        face_row.addWidget(self.face_combo, 1)
        face_row.addWidget(self.add_face_btn)
        face_row.addWidget(self.remove_face_btn)
        sl.addLayout(face_row)
        sl.addWidget(self.status_label)
        sl.addLayout(nav)
        sl.addWidget(self.verify_btn)
        sl.addWidget(self.replace_btn)
        sl.addWidget(self.mean_btn)
        sl.addLayout(edit_row)
        sl.addWidget(QLabel("Select group"))
        sl.addWidget(self.group_combo)
        sl.addWidget(QLabel("Expression (basic action)"))
        sl.addWidget(self.tag_combo)
        sl.addWidget(model_box)
        sl.addWidget(QLabel("History"))
        self.undo_view = QUndoView(self.undo_group)
        sl.addWidget(self.undo_view, 1)

        split = QSplitter(Qt.Horizontal)
        split.addWidget(self.list_panel)
        split.addWidget(self.editor)
        split.addWidget(side)
        split.setStretchFactor(0, 0)
        split.setStretchFactor(1, 1)
        split.setStretchFactor(2, 0)
        split.setSizes([200, 800, 260])
        lay = QVBoxLayout(self)
        lay.setContentsMargins(2, 2, 2, 2)
        lay.addWidget(split)

        self.actions = make_actions(self, self._handlers(), self.settings, editor_widget=self.editor)
        self.editor.follow_source = self.drag_follow

        self.autosave_timer = QTimer(self)
        self.autosave_timer.timeout.connect(self.autosave)
        self.set_autosave_interval(int(self.settings.value("autosave_s", DEFAULT_AUTOSAVE_S)))
        self._update_side()

    # ------------------------------------------------------------------ plumbing
    def _handlers(self):
        e = self.editor
        s, f = e.nudge_step, e.fast_nudge_step
        return {
            "save": self.save_all, "undo": self.undo_group.undo, "redo": self.undo_group.redo,
            "next_image": lambda: self.go(1), "prev_image": lambda: self.go(-1),
            "next_unverified": lambda: self.go(1, unverified=True), "verify_next": self.verify_and_next,
            "verify": self.verify, "replace": self.replace_points, "place_mean": lambda: self.replace_points(use_model=False),
            "toggle_occluded": e.toggle_occluded, "toggle_lock": e.toggle_lock, "mirror": e.mirror_selection,
            "delete_points": e.delete_selection, "select_all": e.select_all, "select_group": e.select_group,
            "select_none": e.select_none, "next_point": e.select_next_point, "fit": e.fit_to_window,
            "zoom_in": lambda: e.zoom(1.25), "zoom_out": lambda: e.zoom(0.8), "reset_levels": e.reset_levels,
            "help": e.toggle_help, "draw_face": e.start_face_box, "remove_face": self.remove_face,
            "nudge_left": lambda: e.nudge(-s, 0), "nudge_right": lambda: e.nudge(s, 0),
            "nudge_up": lambda: e.nudge(0, -s), "nudge_down": lambda: e.nudge(0, s),
            "nudge_left_fast": lambda: e.nudge(-f, 0), "nudge_right_fast": lambda: e.nudge(f, 0),
            "nudge_up_fast": lambda: e.nudge(0, -f), "nudge_down_fast": lambda: e.nudge(0, f),
        }

    def report_error(self, title, exc):
        """Show an error (status bar + the main window's message box); never raises."""
        msg = str(exc) if isinstance(exc, WorkbenchError) else f"{type(exc).__name__}: {exc}"
        self.last_error = (title, msg)
        self.status_message.emit(f"{title}: {msg}")
        self.error.emit(title, msg)

    def set_autosave_interval(self, seconds):
        """Autosave every ``seconds`` (0 turns the timer off; saving on image switch stays)."""
        self.autosave_timer.stop()
        if seconds > 0:
            self.autosave_timer.start(int(seconds * 1000))

    def _policy_changed(self):
        self.settings.setValue("placement/min_verified", self.min_spin.value())
        self.settings.setValue("placement/every", self.every_spin.value())
        if self.service is not None:
            self.service.policy = RetrainPolicy(self.min_spin.value(), self.every_spin.value())

    # ------------------------------------------------------------------ project
    @guarded("Cannot open the project")
    def set_project(self, project):
        """Show ``project``: restore journalled edits (per :attr:`recovery_policy`), open the first
        image that is not verified."""
        if self.project is not None:
            self.close_project()
        self.project = project
        self.model_label.setText("none yet")  # a model of the previous project is not this one's
        self._dets, self._offer_dets, self._face_seed, self._own_placement = {}, [], {}, {}
        self._placed_at = None
        self._journal_failing = False
        self.journal = RecoveryJournal(project.folder)
        self.service = PlacementService(project.template, RetrainPolicy(self.min_spin.value(), self.every_spin.value()),
                                        detector=self.detector)
        self._load_seed()
        # corrections of earlier sessions (placement -> verified) teach "points follow drags" now
        for key, placed, points in project.verified_corrections():
            self.service.learn_correction(placed, points, key)
        self.editor.set_template(project.template)
        self.group_combo.clear()
        self.group_combo.addItem("(choose a group)", None)
        for g in project.template.groups:
            self.group_combo.addItem(g.replace("_", " "), g)
        self.list_panel.set_project(project)
        restored = []
        if project.read_only:
            pending = {}  # the writer of this project owns its journal
        else:
            self.journal.ensure_reserve()
        try:
            pending = {} if project.read_only else self.journal.pending(project)
        except ProjectError as e:
            pending = {}
            self.report_error("Recovery journal unreadable", e)
        if pending:
            restore = self.recovery_policy == "restore"
            if self.recovery_policy == "ask" and callable(self.ask_restore):
                restore = bool(self.ask_restore(sorted(pending)))
            if restore:
                restored = self.journal.restore(project)
                self.journal.clear()
            else:
                # declined edits are kept aside, never silently destroyed
                aside = self.journal.path + time.strftime(".declined-%Y%m%d-%H%M%S")
                self.journal.close()
                os.replace(self.journal.path, aside)
                self.status_message.emit(f"Unsaved edits from the last session were not restored (kept in {aside}).")
        if restored:
            self.status_message.emit(f"Recovered unsaved edits of {len(restored)} image(s) from the last session: "
                                     + ", ".join(restored[:5]))
        if project.root_missing:
            self.report_error("Image folder not found",
                              f"{project.image_root}: the project's image folder is missing (moved, renamed or "
                              "an unplugged drive). Use File ▸ Locate image folder to point the project at it.")
        elif len(project) <= 2000:
            rep = project.check_images()
            if not rep.ok:
                self.report_error("Some images changed or are missing", rep.report())
        self.restored = restored
        c = project.counts()
        self.status_message.emit(f"Opened {os.path.basename(project.folder)}: {len(project)} images, "
                                 f"{c['verified']} verified, {c['auto']} auto-placed.")
        first = project.next_index(-1, 1, unverified_only=True)
        self.open_image(first if first is not None else 0)
        self.maybe_train()

    def close_project(self):
        """Save everything and forget the project."""
        if self.project is None:
            return True
        ok = self.save_all()
        for t in (self._place_task, self._det_task, self._train_task):
            if t is not None and t.running:
                t.cancel()
                t.wait(5000)
        self._retrain_after = False  # a seed change of this project, not of the next one
        for doc, stack in self.docs.values():
            self.undo_group.removeStack(stack)
            stack.blockSignals(True)
            stack.deleteLater()
        self.docs = {}
        if self.journal:
            self.journal.close()
        self.project = None
        self.current = None
        self.editor.set_document(None, None)
        self.editor.set_image(None)
        self.list_panel.set_project(None)
        self.model_label.setText("none yet")
        self._update_side()
        return ok

    # ------------------------------------------------------------------ images
    def face_key(self, i, face=1):
        """The key of image ``i``'s face in :attr:`docs` and the journal (``path`` or ``path#face``)."""
        rel = self.project.images[i]
        return rel if face == 1 else f"{rel}#{face}"

    def _doc_for(self, i, face=None):
        face = self.current_face if face is None else face
        rel = self.face_key(i, face)
        if rel not in self.docs:
            rec = self.project.record(i, face)  # may raise ProjectError (corrupt annotation)
            doc = AnnotationDoc(rec, self)
            stack = QUndoStack(self)
            stack.setUndoLimit(0)  # unlimited
            # by the document, not its key: removing a face renumbers the faces after it
            stack.indexChanged.connect(lambda _ix, d=doc: self._edited(self.doc_key(d)))
            stack.cleanChanged.connect(lambda _c: self._update_side())
            doc.meta_changed.connect(self._update_side)
            self.undo_group.addStack(stack)
            self.docs[rel] = (doc, stack)
        return self.docs[rel]

    def doc_key(self, doc):
        """The face key of an open document (it changes when an earlier face of its image is removed)."""
        face = doc.record().face
        return doc.image if face == 1 else f"{doc.image}#{face}"

    def _edited(self, rel):
        if rel not in self.docs:
            return  # a stack of a closed project (or of a removed face)
        doc, stack = self.docs[rel]
        # journal every state, clean ones too: after "edit, undo back to saved" the last entry
        # must be the saved state, or a crash would bring back the undone edit
        if self.journal is not None and not self.project.read_only:
            try:
                self.journal.append(doc.record())
            except OSError as e:
                if not self._journal_failing:  # once, not a message box per drag
                    self.report_error("Cannot write the recovery journal",
                                      f"{self.journal.path}: {e.strerror or e}. Your edits are kept in memory; "
                                      "free space or fix the folder and save (Ctrl+S).")
                self._journal_failing = True
            else:
                self._journal_failing = False
                if self.journal.used_reserve:
                    self.journal.used_reserve = False
                    self.status_message.emit("The disk is full: the recovery journal used its reserve. "
                                             "Free some space and save (Ctrl+S).")
        if self.current is not None and rel == self.face_key(self.current, self.current_face):
            self._refresh_faces()  # the face edited may now cover (or leave) a detected face
        self._update_side()

    @guarded("Cannot open the image")
    def open_image(self, i, face=1, place=True):
        """Show image ``i`` and its face ``face`` (saving the previous one if it changed).

        An unlabelled face is placed automatically unless ``place`` is False (a face the user has
        just cleared with :meth:`remove_face`: placing it again would bring back what they removed).
        """
        if self.project is None or i is None:
            return
        face = min(max(int(face), 1), self.project.n_faces(int(i)))
        if self.current is not None and (self.current != i or self.current_face != face):
            self.save_current()
        self.current = int(i)
        self.current_face = face
        self.list_panel.set_current(self.current)
        rel = self.project.images[self.current]
        banner = []
        try:
            self.image = load_image(self.project.image_path(self.current))
            self.list_panel.model.set_error(self.current, None)
            self.project.set_broken(self.current, None)
        except ImageLoadError as e:
            self.image = None
            banner.append(f"Cannot show this image: {e}")
            self.list_panel.model.set_error(self.current, str(e))
            self.project.set_broken(self.current, str(e))  # kept with the project: still red after reopening
            self.status_message.emit(str(e))
        try:
            doc, stack = self._doc_for(self.current)
        except ProjectError as e:
            self.editor.set_image(self.image)
            self.editor.set_document(None, None)
            msg = (f"The annotation of {rel} could not be read and was left untouched on disk: {e}. "
                   "Use 'Reset annotation' to move it aside and start again.")
            self.editor.show_banner(msg)
            self.list_panel.model.set_error(self.current, str(e))
            self.report_error("Damaged annotation", msg)
            self._update_side()
            self.image_changed.emit(self.current)
            return
        try:
            if self.project.image_changed(self.current):
                banner.append("This image changed on disk since it was annotated: check the points.")
        except OSError:
            pass
        if self.project.read_only:
            banner.append(f"Read-only: {self.project.read_only_reason}.")
        op = self.project.pending_removal
        unfinished = op is not None and op.get("image") == rel
        if unfinished and not self.project.read_only:
            banner.append(f"Removing face {op.get('face')} of this image stopped part way: press Remove face to "
                          "finish it (nothing is lost); until then it cannot be edited.")
        self.editor.set_image(self.image, " ".join(banner) or None)
        self.undo_group.setActiveStack(stack)
        editable = self.image is not None and not self.project.read_only and not unfinished
        self.editor.set_document(doc, stack if editable else None)
        self._refresh_faces()
        self._update_side()
        self.image_changed.emit(self.current)
        if place and editable and doc.status == "unlabelled" and not np.isfinite(doc.points).any():
            self.auto_place()  # detects every face on the way (the boxes follow the placement)
        else:
            self.ensure_detections()

    def go(self, step, unverified=False):
        """Move to the next/previous (unverified) image."""
        if self.project is None:
            return
        j = self.project.next_index(self.current if self.current is not None else -1, step, unverified_only=unverified)
        if j is None:
            self.status_message.emit("Every image is verified.")
            return
        self.open_image(j)

    def current_doc(self):
        """``(doc, stack)`` of the image face shown, or ``(None, None)``."""
        if self.project is None or self.current is None:
            return None, None
        return self.docs.get(self.face_key(self.current, self.current_face), (None, None))

    def select_face(self, face):
        """Show another face of the current image (its own points, status, tag and undo history)."""
        if self.project is not None and self.current is not None:
            self.open_image(self.current, face)

    @guarded("Cannot add a face")
    def add_face(self, detection=None):
        """Add a face to the current image and place it.

        Parameters
        ----------
        detection : aam.detection.Detection, optional
            The face to place it on (a detected face the user clicked, or a box they drew);
            default: the best detected face no other face of the image covers.

        Returns
        -------
        int or None
            The new face's number.
        """
        if self.project is None or self.current is None:
            return None
        self.save_current()
        n = self.project.add_face(self.current)
        if detection is not None:
            self._face_seed[self.face_key(self.current, n)] = detection
        self.open_image(self.current, n)
        self.status_message.emit(f"Face {n} added to {self.project.images[self.current]}.")
        return n

    def place_face_on(self, detection, replace_auto=False):
        """Label the person at ``detection``: the face shown when it has no points yet, else a new face.

        Parameters
        ----------
        detection : aam.detection.Detection
            The face the user pointed at.
        replace_auto : bool
            Also place the face shown there (instead of adding a face) when it is only the
            program's own placement, untouched (:meth:`is_unedited_auto`): that placement landed
            on the wrong person. One undo step brings it back.

        Returns
        -------
        int or None
            The face number placed, or ``None`` (nothing editable).
        """
        doc, stack = self.current_doc()
        if doc is None or stack is None or self.project.read_only:
            self.status_message.emit("Nothing to edit here: no face can be added.")
            return None
        key = self.face_key(self.current, self.current_face)
        if not is_labelled(doc.points):
            self._face_seed[key] = detection
            self.auto_place()
            return self.current_face
        if replace_auto and self.is_unedited_auto(doc, stack):
            self._face_seed[key] = detection
            self.auto_place(text="Place on the face clicked")
            self.status_message.emit(f"Face {self.current_face} moved to the face you clicked (its automatic "
                                     "placement was on someone else; Ctrl+Z puts it back).")
            return self.current_face
        return self.add_face(detection)

    def is_unedited_auto(self, doc=None, stack=None):
        """True when the face shown (or ``doc``/``stack``) is only an automatic placement nobody touched.

        That is: status ``auto``, and either the last step of its undo history is a placement the
        program made on a face it chose itself (not one the user clicked or drew) with no edit
        after it, or (nothing done to it this session) its saved points are exactly the project
        model's placement they came from (:attr:`labeler.project.ImageRecord.placed`). A face with
        any edit, lock, tag or verification of the user's is never one.
        """
        if doc is None:
            doc, stack = self.current_doc()
        if doc is None or stack is None or doc.status != "auto":
            return False
        ix = stack.index()
        if ix == 0:  # as loaded: only a model placement saved unchanged is known to be untouched
            placed = doc.placed
            return placed is not None and np.allclose(doc.points, placed, atol=1e-3)
        ref = self._own_placement.get(self.doc_key(doc))
        return ref is not None and stack.command(ix - 1) is ref

    def label_offered_face(self, k):
        """Editor slot: the user clicked the ``k``-th detected face offered on the image.

        The face shown moves there when it is only an untouched automatic placement
        (:meth:`is_unedited_auto`); otherwise the clicked person becomes a new face.
        """
        if 0 <= k < len(self._offer_dets):
            return self.place_face_on(self._offer_dets[k], replace_auto=True)
        return None

    def remove_face(self):
        """Remove the face shown (its record is kept as a backup; the faces after it move down one
        number), then show the face before it. The only face of an image is cleared instead and
        left unplaced (click a dashed box or draw one to label the right person).

        The image's unsaved edits are saved first: the removed face's go with it into the backup
        (:meth:`labeler.project.Project.remove_face`), the other faces keep theirs and their undo
        histories (renumbered with them). Problems are reported, never raised; nothing changes then.

        Returns
        -------
        str or None
            The backup's path (``None``: nothing was saved of that face, or nothing was removed).
        """
        if self.project is None or self.current is None:
            return None
        i, face = self.current, self.current_face
        rel = self.project.images[i]
        if self.project.read_only:
            self.status_message.emit(f"Face {face} not removed: the project is {self.project.read_only_reason}.")
            return None
        if self.project.pending_removal is not None:  # an earlier removal stopped part way: finish it first
            return self._finish_removal(self.project.pending_removal)
        n = self.project.n_faces(i)
        if self._place_task is not None and self._place_task.running:
            self._place_task.cancel()  # a placement still computing for the face shown goes with it
        try:
            # 1. save this image's edits: the journal names faces by number, so none may stay only there
            for f in range(1, n + 1):
                doc, stack = self.docs.get(self.face_key(i, f), (None, None))
                if doc is not None and not stack.isClean():
                    self._save(doc, stack)
            # 2. every edit of the image is saved: its journal entries would now point at wrong faces
            if self.journal is not None:
                self.journal.forget_image(rel)
            # 3. the records (crash-safe in the project)
            backup = self.project.remove_face(i, face, journal=self.journal)
        except (WorkbenchError, OSError) as e:
            started = self.project.pending_removal is not None
            if started:
                e = ProjectError(f"{e} Press Remove face again to finish it once the cause is fixed; until then "
                                 "this image cannot be edited.")
            self.report_error(f"Cannot remove face {face} of {rel}", e)
            if started:
                self.open_image(i, face)  # shown read-only: its records are part way through renumbering
            self._update_side()
            return None
        self._removed(i, face, n, backup)
        return backup

    def _finish_removal(self, op):
        """Finish a removal that stopped part way (:meth:`labeler.project.Project.finish_interrupted_removal`),
        then bring the documents in line; returns the backup's path (or ``None``)."""
        rel, face, n = op["image"], op["face"], op["n"]
        try:
            self.project.finish_interrupted_removal()
        except (WorkbenchError, OSError) as e:
            self.report_error(f"Cannot finish removing face {face} of {rel}", e)
            return None
        backup = os.path.join(self.project.annotations_dir, op["backup"]) if op.get("backup") else None
        self._removed(self.project.index_of(rel), face, n, backup)
        return backup

    def _removed(self, i, face, n, backup):
        """Face ``face`` of ``n`` of image ``i`` is removed on disk: reconcile the documents and show
        the face before it (the image shown stays shown)."""
        rel = self.project.images[i]
        self._drop_removed_face(rel, face, n)
        kept = f" (kept as annotations/{os.path.basename(backup)})" if backup else ""
        if self.current != i:
            self.list_panel.refresh(i)
            self._update_side()
        elif n == 1:
            self.current_face = 1
            self.open_image(i, 1, place=False)
        else:
            self.current_face = max(face - 1, 1)
            self.open_image(i, self.current_face)
        if n == 1:
            self.status_message.emit(f"Face cleared on {rel}{kept}: click a dashed box or draw one (B) to label "
                                     "the right person.")
        else:
            later = f"; faces {face + 1}-{n} are now {face}-{n - 1}" if face < n else ""
            self.status_message.emit(f"Face {face} removed from {rel}{kept}{later}.")

    def _drop_removed_face(self, rel, face, n):
        """After face ``face`` of ``n`` of ``rel`` was removed: its document and undo history go, the
        later faces' documents (with their histories) and per-face state move down one number."""
        gone = renumber_face_keys(self.docs, rel, face, n)
        if gone is not None:
            doc, stack = gone
            self.undo_group.removeStack(stack)
            stack.blockSignals(True)
            stack.deleteLater()
            doc.deleteLater()
        for f in range(face, n):
            entry = self.docs.get(rel if f == 1 else f"{rel}#{f}")
            if entry is not None:
                # the same document object (its undo commands refer to it) now edits face f
                entry[0].set_face(f)
        for d in (self._face_seed, self._own_placement):
            renumber_face_keys(d, rel, face, n)
        if self.service is not None:
            self.service.renumber_faces(rel, face, n)

    @guarded("Cannot add the face")
    def add_face_in_box(self, box):
        """Editor slot: the user drew ``box`` ``(x, y, w, h)`` around a face (no detector found it)."""
        return self.place_face_on(box_detection(box))

    # ------------------------------------------------------------------ faces on the canvas
    def _detect_fn(self, image, progress=None):
        return self.service.detect_all(image)

    def detections(self, i):
        """The faces detected in image ``i`` so far this session (``[]`` until detection ran)."""
        return list(self._dets.get(self.project.images[i], []))

    def ensure_detections(self):
        """Detect every face of the image shown once (in a worker thread unless
        :attr:`async_placement` is off); the dashed boxes appear when it is done."""
        if self.project is None or self.current is None or self.image is None or self.service is None:
            return
        rel = self.project.images[self.current]
        if rel in self._dets:
            return
        if not self.async_placement:
            try:
                self._dets[rel] = self._detect_fn(self.image)
            except (WorkbenchError, OSError, ValueError) as e:
                self.report_error("Face detection failed", e)
                return
            self._refresh_faces()
            return
        if self._det_task is not None and self._det_task.running:
            self._det_task.cancel()
        t = Task(self._detect_fn, self.image, parent=self)

        def done(dets, rel=rel):
            self._dets[rel] = dets
            if self.current is not None and self.project.images[self.current] == rel:
                self._refresh_faces()

        t.finished.connect(done)
        t.failed.connect(lambda m, tb: self.status_message.emit(f"Face detection failed: {m}"))
        self._det_task = t.start()

    def _refresh_faces(self):
        """Draw the image's other faces and the detected faces nobody labelled yet on the canvas."""
        from animator.face_pipeline import shape_box

        doc, stack = self.current_doc()
        if self.project is None or self.current is None or doc is None:
            self._offer_dets = []
            self.editor.set_faces(1, [], [])
            return
        i = self.current
        shapes, others = [], []
        for f in range(1, self.project.n_faces(i) + 1):
            pts = doc.points if f == self.current_face else self._face_points(i, f)
            shapes.append(pts)
            if f != self.current_face and is_labelled(pts):
                x, y, bw, bh = shape_box(pts)
                pad = 0.1 * max(bw, bh)  # the points' box grown a little: the person, not only the landmarks
                others.append((f, (x - pad, y - pad, bw + 2 * pad, bh + 2 * pad)))
        editable = stack is not None and self.editor.stack is not None and not self.project.read_only
        dets = self._dets.get(self.project.images[i], [])
        self._offer_dets = free_detections(dets, shapes) if editable else []
        self.editor.set_faces(self.current_face, others, [d.box for d in self._offer_dets])

    @guarded("Cannot reset the annotation")
    def reset_annotation(self):
        """Move a damaged annotation file aside (``.corrupt``) and start the image afresh."""
        i = self.current
        p = self.project.record_path(i)
        if os.path.exists(p):
            os.replace(p, p + ".corrupt")
        self.project._records.pop(self.project.images[i], None)
        self.project._seen.pop(self.project.images[i], None)
        self.list_panel.model.set_error(i, None)
        self.status_message.emit(f"Moved the damaged annotation to {os.path.basename(p)}.corrupt")
        self.open_image(i)

    # ------------------------------------------------------------------ placement
    def _place_fn(self, image, current, locked, use_model, key=None, progress=None, others=None, rel=None,
                  seed=None):
        """Placement of one face (runs in a worker thread).

        ``seed`` is the detection the user chose for it (a clicked face or a drawn box). Without
        one, a single-face image takes the service's own choice of face, as before faces existed;
        a face of a group photo takes the detection that overlaps it (a new face: one no other face
        covers), and a labelled face no detector finds is placed from its own points: never on
        another person's face. Every face detected is kept for the canvas (``rel``).
        """
        from animator.face_pipeline import choose_face

        if seed is None and others is None and use_model:
            from .video_import import is_video_project, track_placement
            if key is not None and is_video_project(self.project):  # from the previous frame's shape
                return track_placement(self.service, self.project, key, image, current, locked)
        if seed is not None:
            det = seed
        else:
            dets = self._dets.get(rel) if rel is not None else None
            if dets is None:
                dets = self.service.detect_all(image)
                if rel is not None:
                    self._dets[rel] = dets
            if others is None:
                det = choose_face(dets, self.service.face_choice)  # what service.detect picks
            else:
                det = face_detection(dets, current, others)
                if det is None:
                    det = own_detection(current, self.project.template)
        if use_model:
            return self.service.place(image, current, locked, detection=det, key=key)
        return self.service.initial(image, detection=det)

    def auto_place(self, use_model=True, text="Auto-place"):
        """Place the initial model on the current image (in a worker thread unless
        :attr:`async_placement` is off)."""
        doc, stack = self.current_doc()
        if doc is None or self.image is None:
            return
        i, image = self.current, self.image
        cur, lk = doc.points, doc.locked
        key = doc.record().key
        rel = self.project.images[i]
        seed = self._face_seed.pop(self.face_key(i, self.current_face), None)
        others = None
        if self.project.n_faces(i) > 1:
            # the placement of a face is the detection that overlaps it, never another person's
            others = [self._face_points(i, f) for f in range(1, self.project.n_faces(i) + 1) if f != self.current_face]

        def apply(res):
            d, s = self.current_doc()
            if self.current != i or d is not doc:
                return  # the user moved on; the placement is stale
            before = s.index()
            self.editor.place_all(res.shape, status="auto", text=text, by_model=res.method == "model")
            if s.index() != before:
                if seed is None:  # the program chose the face: a click may move it (is_unedited_auto)
                    self._own_placement[self.doc_key(d)] = s.command(s.index() - 1)
                else:  # on the face the user pointed at
                    self._own_placement.pop(self.doc_key(d), None)
            self._placed_at = (i, time.monotonic())
            self._refresh_faces()
            self.status_message.emit(res.message)

        if not self.async_placement:
            try:
                apply(self._place_fn(image, cur, lk, use_model, key, others=others, rel=rel, seed=seed))
            except (WorkbenchError, OSError, ValueError) as e:
                self.report_error("Placement failed", e)
            return
        if self._place_task is not None and self._place_task.running:
            self._place_task.cancel()
        self.status_message.emit("Placing the initial model ...")
        t = Task(self._place_fn, image, cur, lk, use_model, key, parent=self, others=others, rel=rel, seed=seed)
        t.finished.connect(apply)
        t.failed.connect(lambda m, tb: self.report_error("Placement failed", m))
        self._place_task = t.start()

    def _face_points(self, i, face):
        entry = self.docs.get(self.face_key(i, face))
        if entry is not None:
            return entry[0].points
        try:
            return self.project.record(i, face).points.copy()
        except ProjectError:
            return np.full((self.project.template.n_points, 2), np.nan)

    def replace_points(self, use_model=True):
        """Re-place on demand (locked points stay)."""
        self.auto_place(use_model, "Re-place" if use_model else "Place mean shape")

    # ------------------------------------------------------------------ status / tag
    def verify(self):
        """Mark the current image verified (one undo step) and save it."""
        doc, stack = self.current_doc()
        if doc is None or stack is None:
            self.status_message.emit("Nothing to verify.")
            return False
        if self.project.read_only:
            self.status_message.emit(f"Not verified: the project is {self.project.read_only_reason}.")
            return False
        if self.placement_running():
            self.status_message.emit("The placement is still running: look at it when it arrives, then verify.")
            return False
        if (self._placed_at is not None and self._placed_at[0] == self.current
                and time.monotonic() - self._placed_at[1] < self.min_view_s):
            self.status_message.emit("The placement has just arrived: check it, then verify.")
            return False
        n_missing = self.project.template.n_points - int(np.isfinite(doc.points[:, 0]).sum())
        if n_missing:
            self.status_message.emit(f"{n_missing} points are not placed yet; place them before verifying.")
            return False
        if doc.status != "verified":
            stack.push(SetStatusCommand(doc, "verified"))
        self.save_current()
        key = doc.record().key
        self.service.learn_key(key, doc.points)  # teaches the project's placement prior
        if doc.placed is not None:  # how this placement was corrected teaches the drags to follow
            self.service.learn_correction(doc.placed, doc.points, key)
        self.maybe_train()
        return True

    def drag_follow(self):
        """What moves the points the user has not placed along with a dragged one (the editor's
        :attr:`~labeler.editor.LandmarkEditor.follow_source`): the project model's
        :class:`~labeler.drag_follow.DragFollow`, or ``None`` when "Points follow drags" is off or
        there is no project model yet."""
        if self.service is None or not self.follow_check.isChecked():
            return None
        return self.service.drag_follow()

    def placement_running(self):
        """True while a placement for the image shown is being computed."""
        return self._place_task is not None and self._place_task.running and not self._place_task.is_cancelled

    def verify_and_next(self):
        """Verify, then go to the next image that is not verified."""
        if self.verify():
            self.go(1, unverified=True)

    def _tag_chosen(self, k):
        doc, stack = self.current_doc()
        if doc is not None and stack is not None:
            tag = self.tag_combo.itemData(k)
            if tag != doc.action:
                stack.push(SetActionCommand(doc, tag))

    def _group_chosen(self, k):
        g = self.group_combo.itemData(k)
        if g is not None:
            self.editor.select_group(g)
            self.editor.view.setFocus()

    def live_face_status(self, i, face):
        """Status of one face of image ``i`` as the user sees it (the edited document's when open)."""
        entry = self.docs.get(self.face_key(i, face))
        return entry[0].status if entry is not None else self.project.status(i, face)

    def live_status(self, i):
        """Status of image ``i`` as the user sees it: the edited documents' when they are open."""
        return face_status(self.live_face_status(i, f) for f in range(1, self.project.n_faces(i) + 1))

    def live_counts(self):
        """``{status: n}`` images over the project including unsaved edits (the footer, the Train tab)."""
        if self.project is None:
            return {"unlabelled": 0, "auto": 0, "verified": 0}
        c = self.project.counts()
        for i in {self.project.index_of(doc.image) for doc, _stack in self.docs.values()}:
            saved, live = self.project.status(i), self.live_status(i)
            if live != saved:
                c[saved] -= 1
                c[live] += 1
        return c

    def _update_side(self):
        if self.project is None:
            self.name_label.setText("No project open. File ▸ New project or Open project.")
            self.status_label.setText("")
            self.list_panel.update_counts()
            self.counts_changed.emit(self.live_counts())
            return
        doc, stack = self.current_doc()
        rel = self.project.images[self.current] if self.current is not None else ""
        nf = self.project.n_faces(self.current) if self.current is not None else 1
        self.name_label.setText(f"<b>{rel}</b> ({(self.current or 0) + 1} / {len(self.project)})")
        self.face_combo.blockSignals(True)
        self.face_combo.clear()
        for f in range(1, nf + 1):
            st = self.live_face_status(self.current, f) if self.current is not None else "unlabelled"
            self.face_combo.addItem(f"Face {f} of {nf} ({st})", f)
        self.face_combo.setCurrentIndex(max(self.current_face - 1, 0))
        self.face_combo.blockSignals(False)
        if doc is None:
            self.status_label.setText("annotation unreadable" if rel else "")
        else:
            dirty = "" if stack.isClean() else " · unsaved changes"
            n = int(np.isfinite(doc.points[:, 0]).sum())
            self.status_label.setText(f"status: <b>{doc.status}</b> · {n}/{doc.n_points} points{dirty}")
            k = self.tag_combo.findData(doc.action) if doc.action else 0
            self.tag_combo.setCurrentIndex(max(k, 0))
            if self.current is not None:
                self.list_panel.refresh(self.current)
        self.list_panel.update_counts()
        self.counts_changed.emit(self.live_counts())

    # ------------------------------------------------------------------ saving
    def dirty_images(self):
        """Relative paths of images with unsaved changes."""
        return [rel for rel, (d, s) in self.docs.items() if not s.isClean()]

    @guarded("Cannot save")
    def save_current(self):
        """Save the current image if it changed."""
        doc, stack = self.current_doc()
        if doc is not None and not stack.isClean():
            self._save(doc, stack)

    def _save(self, doc, stack):
        self.project.save_record(doc.record())
        stack.setClean()
        if self.journal is not None:
            self.journal.ensure_reserve()  # space is back: put the emergency reserve back too
        i = self.project.index_of(doc.image)
        self.list_panel.refresh(i)

    def save_all(self):
        """Save every changed image; the journal is cleared when all saved. Returns True on success."""
        if self.project is None:
            return True
        if self.project.read_only:
            return not self.dirty_images()
        ok = True
        for rel in self.dirty_images():
            doc, stack = self.docs[rel]
            try:
                self._save(doc, stack)
            except (OSError, WorkbenchError) as e:
                ok = False
                self.report_error(f"Cannot save {rel}", e)
        if ok and self.journal is not None and not self.project.read_only:
            self.journal.clear()
            self.journal.ensure_reserve()
            self.status_message.emit("Saved.")
        self._update_side()
        return ok

    def autosave(self):
        """Timer slot: save if anything changed."""
        if self.project is not None and self.dirty_images():
            self.save_all()

    # ------------------------------------------------------------------ project model
    def maybe_train(self, force=False):
        """Start background training of the project model when the retrain policy says so."""
        if self.project is None or (not self.auto_train and not force):
            return False
        if self._train_task is not None and self._train_task.running:
            return False
        n = len(self.project.verified_indices())
        if not force and not self.service.wants_training(n):
            return False
        items = self.project.verified_items()
        seed = self._seed
        if len(items) + len(seed[0]) < 2:
            return False
        try:
            import aam.training  # noqa: F401
        except ImportError as e:
            if self._train_disabled is None:
                self._train_disabled = str(e)
                self.status_message.emit(f"Project model unavailable ({e}); placement uses the detector only.")
            return False
        paths = [p for p, _ in items]
        shapes = [s for _, s in items]
        # a photo with several faces teaches no prior here: its one detection is not every face's
        keys = [self.project.images[self.project.index_of(p)] for p in paths]
        keys = [k if self.project.n_faces(k) == 1 else None for k in keys]
        what = f"{len(items)} images" + (f" + {len(seed[0])} seed faces" if seed[0] else "")
        t = Task(_train_from_paths, paths, shapes, self.project.template, self.service, keys, seed=seed, parent=self)
        t.progress.connect(lambda d, tot, m: self.model_label.setText(f"training on {what} ... {100 * d // max(tot, 1)}%"))
        t.finished.connect(lambda model, n=len(items): self._model_ready(model, n))
        t.failed.connect(lambda m, tb: (self.model_label.setText("training failed"), self.report_error("Project model training failed", m)))
        t.ended.connect(self._training_ended)
        self._train_task = t.start()
        self.model_label.setText(f"training on {what} ...")
        return True

    def _training_ended(self):
        """The training's thread is over, whatever its outcome: a seed change made while it ran is
        acted on now. (Not on ``finished``: the task still counts as running until its thread has
        ended, and a retrain asked for in between was put off again and then never made.)"""
        if self._retrain_after:
            self._retrain_after = False
            self.seed_data_changed()

    def _model_ready(self, model, n):
        self.service.set_model(model, n)
        seed = f" and {len(self._seed[0])} seed faces" if self._seed[0] else ""
        self.model_label.setText(f"trained on {n} verified images{seed}; placements are refined by fitting it")
        self.status_message.emit(f"Project model trained on {n} images{seed}: new placements use it.")
        self.project_model_changed.emit(model)

    def _load_seed(self):
        """Read the project's seed data (:mod:`labeler.seed_data`); a problem is shown and the project
        model then learns from the verified images only."""
        from .seed_data import load_seed_items, seed_folders

        self._seed = ([], [])
        folders = seed_folders(self.project)
        if folders:
            skipped = []
            try:
                self._seed = load_seed_items(folders, self.project.template, log=skipped.append)
            except ProjectError as e:
                self.report_error("Seed data unusable", e)
            if skipped:
                self.report_error("Some seed annotations were left out", "\n".join(skipped[:20]))
        self.service.n_seed = len(self._seed[0])

    def seed_data_changed(self):
        """The project's seed folders changed: read them again and retrain the project model now."""
        if self.project is None:
            return False
        self._load_seed()
        if self._train_task is not None and self._train_task.running:
            self._retrain_after = True  # the running training has the old seed; train again when it ends
            return False
        if not self._seed[0] and len(self.project.verified_items()) < 2:
            # the model came from the seed alone: without it there is nothing to learn from yet
            self.service.set_model(None, 0)
            self.model_label.setText("none yet")
            return False
        return self.maybe_train(force=True)

    def set_project_model(self, model, trained_on):
        """Use an externally trained model (e.g. from the Train tab) for placement."""
        if self.service is not None and model is not None and model.n_points == self.project.template.n_points:
            self.service.set_model(model, trained_on)
            self.model_label.setText(f"from the Train tab ({trained_on} images)")
