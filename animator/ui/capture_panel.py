"""The live dock's expression controls: database choice, "Capture my expressions", "Set neutral".

A thin Qt layer over :class:`animator.live.capture.ExpressionCapture`: while a capture runs,
every result the dock shows (its ``result_shown`` signal) is handed to the capture with the
current time, and the big prompt line shows what to do ("3/7 Smile in 2…", "hold it! 2 s").
At the end the database is built (a missing or badly fitted action is reported, nothing is
kept), and shown for review (:class:`~animator.ui.expression_choice.DatabaseView`) with **Save
database…** (beside the model by default) and **Discard**. Saving selects it as the "Project
database" and makes the next run (restarted at once when running) solve against it, with the
captured neutral frames as the neutral calibration. **Set neutral** takes the last accepted
shape as the user's neutral face in one click (the run restarts to apply it, the worker
process reads it from its configuration); **Clear neutral** goes back.
"""

from __future__ import annotations

import os
import time

import numpy as np
from PySide6.QtCore import QTimer
from PySide6.QtWidgets import QFileDialog, QHBoxLayout, QLabel, QPushButton, QVBoxLayout, QWidget

from aam.errors import WorkbenchError
from animator.live.capture import ExpressionCapture
from animator.ui.expression_choice import DatabaseChoice, DatabaseView


class CaptureControls(QWidget):
    """Expression database choice, guided capture and neutral calibration of a :class:`LivePanel`.

    Parameters
    ----------
    panel : animator.ui.live_dock.LivePanel
        Whose results feed the capture and whose runs use the choice.
    hold_s, countdown_s : float
        Seconds each action is recorded / counted down (attributes too, with ``min_frames``:
        the kept frames each action needs).

    Attributes
    ----------
    capture : ExpressionCapture or None
        The capture in progress or just finished.
    captured : ExpressionDatabase or None
        The database of the last finished capture (under review until saved or discarded).
    neutral : (N, 2) ndarray or None
        The user's neutral face the next run calibrates with.
    clock : callable
        Time source of the capture (tests replace it).
    """

    def __init__(self, panel, hold_s=3.0, countdown_s=2.0, parent=None):
        super().__init__(parent)
        self.panel = panel
        self.hold_s, self.countdown_s = float(hold_s), float(countdown_s)
        self.min_frames = 5
        self.capture = None
        self.captured = None
        self.neutral = None
        self.clock = time.monotonic
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        self.choice = DatabaseChoice()
        self.choice.changed.connect(self._invalidate)
        lay.addWidget(self.choice)
        row = QHBoxLayout()
        self.capture_button = QPushButton("Capture my expressions")
        self.capture_button.setToolTip("Prompts each basic action in turn (a countdown, then a few seconds "
                                       "each), keeps the well fitted frames and builds your expression database")
        self.capture_button.clicked.connect(self.start_capture)
        self.neutral_button = QPushButton("Set neutral")
        self.neutral_button.setToolTip("Use the face shown now as your neutral face")
        self.neutral_button.clicked.connect(self.set_neutral)
        self.clear_neutral_button = QPushButton("Clear neutral")
        self.clear_neutral_button.clicked.connect(self.clear_neutral)
        for b in (self.capture_button, self.neutral_button, self.clear_neutral_button):
            row.addWidget(b)
        lay.addLayout(row)
        self.prompt_label = QLabel("")
        self.prompt_label.setWordWrap(True)
        self.prompt_label.setStyleSheet("font-size: 15pt; font-weight: bold; color: #ffcc00;")
        lay.addWidget(self.prompt_label)
        self.review = QWidget()
        rl = QVBoxLayout(self.review)
        rl.setContentsMargins(0, 0, 0, 0)
        self.review_view = DatabaseView()
        rl.addWidget(self.review_view)
        rrow = QHBoxLayout()
        self.save_button = QPushButton("Save database…")
        self.save_button.clicked.connect(self._save_dialog)
        self.discard_button = QPushButton("Discard")
        self.discard_button.clicked.connect(self.discard_capture)
        rrow.addWidget(self.save_button)
        rrow.addWidget(self.discard_button)
        rl.addLayout(rrow)
        self.review.setVisible(False)
        lay.addWidget(self.review)
        self._tick = QTimer(self)
        self._tick.setInterval(200)
        self._tick.timeout.connect(self._refresh_prompt)
        panel.result_shown.connect(self.on_result)

    # ---------------------------------------------------------------- pipeline options

    def _invalidate(self):
        self.panel.pipeline = None

    def pipeline_options(self):
        """``{"db_path", "neutral"}`` for :class:`animator.live.worker.ProcessPipeline`.

        Raises
        ------
        aam.errors.ModelError
            "Project database" is chosen but there is no valid database file.
        """
        self._adopt_tab_database()
        return {"db_path": self.choice.resolved_path(), "neutral": self.neutral}

    def solver(self, model, head):
        """The solver of an in-process :class:`~animator.live.pipeline.LivePipeline` (None: the head rig's)."""
        self._adopt_tab_database()
        return self.choice.solver(model, head, neutral=self.neutral)

    def _adopt_tab_database(self):
        """Without a database file of its own, use the Animate tab's (the open project's)."""
        tab_choice = getattr(self.panel.animator_tab, "db_choice", None)
        if self.choice.database_path is None and tab_choice is not None and tab_choice.database_path:
            self.choice.blockSignals(True)
            self.choice.set_database_path(tab_choice.database_path)
            self.choice.blockSignals(False)

    def _restart(self):
        """Make the next run use the current choice and neutral (restart a running preview)."""
        self.panel.pipeline = None
        if self.panel.running:
            self.panel.stop()
            self.panel.start()

    # ---------------------------------------------------------------- neutral

    def set_neutral(self):
        """Take the last accepted shape as the neutral face; returns whether there was one."""
        res = self.panel.last_result
        shape = getattr(res, "shape", None) if res is not None else None
        if shape is None:
            self.panel._report("No face to take", "Start the preview and look at the camera with a relaxed "
                                                  "face, then press Set neutral.")
            return False
        self.neutral = np.asarray(shape, dtype=np.float64).copy()
        self.prompt_label.setText("Neutral face set: your relaxed face now reads as neutral.")
        self._restart()
        return True

    def clear_neutral(self):
        """Forget the neutral calibration."""
        self.neutral = None
        self.prompt_label.setText("Neutral calibration cleared.")
        self._restart()

    # ---------------------------------------------------------------- capture

    def start_capture(self):
        """Start prompting (starting the preview first if it is not running); returns whether it started."""
        if not self.panel.running and not self.panel.start():
            return False  # the panel reported why (no model, no source ...)
        self.capture = ExpressionCapture(hold_s=self.hold_s, countdown_s=self.countdown_s,
                                         min_frames=self.min_frames, clock=self.clock)
        self.capture.start()
        self.captured = None
        self.review.setVisible(False)
        self.capture_button.setEnabled(False)
        self._refresh_prompt()
        self._tick.start()
        return True

    def on_result(self, res):
        """A result the dock showed: feed the running capture."""
        cap = self.capture
        if cap is None or self.captured is not None or not cap.started:
            return
        cap.add(res)
        self._refresh_prompt()

    def prompt_text(self):
        return self.prompt_label.text()

    def _refresh_prompt(self):
        cap = self.capture
        if cap is None or self.captured is not None:
            self._tick.stop()
            return
        p = cap.prompt()
        self.prompt_label.setText(p.text)
        if p.phase == "done":
            self._tick.stop()
            self.finish_capture()

    def finish_capture(self):
        """Build the database from the capture and show it for review; returns it or None (reported)."""
        cap = self.capture
        self.capture_button.setEnabled(True)
        if cap is None:
            return None
        model = self.panel.model
        try:
            db = cap.database(template=getattr(getattr(model, "template", None), "name", None))
        except WorkbenchError as e:
            self.capture = None
            self.prompt_label.setText("Capture incomplete: nothing was kept.")
            self.panel._report("Capture incomplete", str(e))
            return None
        self.captured = db
        self.review_view.set_database(db, getattr(getattr(model, "template", None), "edges", None))
        self.review.setVisible(True)
        self.prompt_label.setText(f"{cap.prompt().text}")
        return db

    def default_save_path(self):
        """Beside the model file when it has one, else the current project database path."""
        from animator.solve.project_db import database_path_for_model

        if self.panel.model_path:
            return database_path_for_model(self.panel.model_path)
        return self.choice.database_path

    def _save_dialog(self):
        start = self.default_save_path() or os.path.join(os.getcwd(), "model.expressions.json")
        p, _ = QFileDialog.getSaveFileName(self, "Save expression database", start,
                                           "Expression database (*.expressions.json *.json)")
        if p:
            self.save_capture(p)

    def save_capture(self, path):
        """Save the captured database to ``path``, select it and use it with its neutral frames; returns success."""
        if self.captured is None:
            return False
        try:
            self.captured.save(path)
        except OSError as e:
            self.panel._report("Cannot save the expression database", f"{path}: {e.strerror or e}")
            return False
        neutral = self.capture.neutral_shapes() if self.capture is not None else None
        self.neutral = None if neutral is None else neutral.mean(axis=0)
        self.choice.set_database_path(path)
        self.choice.set_choice("project")
        self.review.setVisible(False)
        self.prompt_label.setText(f"Saved {os.path.basename(path)}: the preview now solves with your expressions.")
        self.captured = None
        self._restart()
        return True

    def discard_capture(self):
        """Drop the captured database."""
        self.captured = None
        self.capture = None
        self.review.setVisible(False)
        self.prompt_label.setText("Capture discarded.")
