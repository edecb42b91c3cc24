"""The Train tab's "Expression database" box: train it from the project's tagged images and show it.

**Train expression database** runs :func:`labeler.expressions.train_project_database` on the
project's verified, tagged images, saves the result beside the project model
(``<project>/model.expressions.json``) and shows the seven mean shapes
(:class:`animator.ui.expression_choice.DatabaseView`). A missing action is reported (the message
names it and how many images each action has); the project, the database shown and the file on
disk are left as they were. *Export .aam* writes the database beside the exported model too
(:meth:`ExpressionDbPanel.save_beside`).
"""

from __future__ import annotations

import os

from PySide6.QtCore import Signal
from PySide6.QtWidgets import QGroupBox, QHBoxLayout, QLabel, QPushButton, QVBoxLayout

from aam.errors import WorkbenchError
from animator.rig.actions import ACTION_LABELS, ACTIONS
from animator.ui.expression_choice import DatabaseView

from .expressions import save_project_database, tag_counts, train_project_database


class ExpressionDbPanel(QGroupBox):
    """Train / show the project's expression database (see the module docstring).

    Parameters
    ----------
    report_error : callable, optional
        ``report_error(title, exc)`` of the owning tab (its status line and error signal);
        default: this box's own label.
    parent : QWidget, optional

    Attributes
    ----------
    database : ExpressionDatabase or None
    database_path : str or None
        Where :attr:`database` was saved.

    Signals
    -------
    database_trained(object, str)
        The new database and its file.
    """

    database_trained = Signal(object, str)

    def __init__(self, report_error=None, parent=None):
        super().__init__("Expression database (basic actions)", parent)
        self.project = None
        self.database = None
        self.database_path = None
        self.last_error = None
        self._report = report_error
        lay = QVBoxLayout(self)
        row = QHBoxLayout()
        self.train_button = QPushButton("Train expression database")
        self.train_button.setToolTip("Mean shape of each basic action from the verified images tagged with it "
                                     "(at least one per action); saved beside the project model")
        self.train_button.clicked.connect(self.train)
        row.addWidget(self.train_button)
        self.info = QLabel("Tag verified images with their basic action in the Label tab, then train.")
        self.info.setWordWrap(True)
        row.addWidget(self.info, 1)
        lay.addLayout(row)
        self.view = DatabaseView()
        lay.addWidget(self.view, 1)

    def set_project(self, project):
        """Show ``project``'s saved database if it has one (a malformed file is reported, not raised)."""
        from animator.solve.expression_db import ExpressionDatabase

        from .expressions import project_database_path

        self.project, self.database, self.database_path = project, None, None
        self.view.set_database(None)
        if project is None:
            self.info.setText("Open a project first.")
            return
        path = project_database_path(project)
        if os.path.isfile(path):
            try:
                self._show(ExpressionDatabase.load(path), path)
            except WorkbenchError as e:
                self.error("Cannot read the expression database", e)
                return
        self.update_info()

    def update_info(self):
        """The per-action counts of tagged, verified images."""
        if self.project is None:
            return
        c = tag_counts(self.project)
        txt = ", ".join(f"{ACTION_LABELS[a]} {c[a]}" for a in ACTIONS)
        state = f"saved in {os.path.basename(self.database_path)}" if self.database_path else "not trained yet"
        self.info.setText(f"Tagged verified images: {txt}. Database {state}.")

    def error(self, title, exc):
        self.last_error = (title, str(exc))
        self.info.setText(f"{title}: {exc}")
        if self._report is not None:
            self._report(title, exc)

    def _show(self, db, path):
        self.database, self.database_path = db, path
        edges = getattr(self.project.template, "edges", None) if self.project is not None else None
        self.view.set_database(db, edges)

    def train(self):
        """Train from the project, save beside the project model and show it; returns the database or None."""
        if self.project is None:
            self.error("No project", "open a labelling project first")
            return None
        try:
            db = train_project_database(self.project)
            path = save_project_database(self.project, db)
        except WorkbenchError as e:  # missing actions, read-only project, full disk: all reported, nothing lost
            self.error("Cannot train the expression database", e)
            return None
        self._show(db, path)
        self.update_info()
        self.database_trained.emit(db, path)
        return db

    def save_beside(self, model_path):
        """Write the database beside an exported model (``x.aam`` -> ``x.expressions.json``); returns the path or None."""
        from animator.solve.project_db import database_path_for_model

        if self.database is None:
            return None
        path = database_path_for_model(model_path)
        self.database.save(path)
        return path
