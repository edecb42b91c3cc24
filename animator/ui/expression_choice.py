"""Qt widgets for the performer's expression database: the seven mean shapes, and "project database vs head rig".

:class:`DatabaseView` draws an :class:`~animator.solve.expression_db.ExpressionDatabase` as seven
small pyqtgraph plots (each action's mean shape in colour over the neutral in grey), used by the
Train tab and the live dock's capture review. :class:`DatabaseChoice` is the "Expressions:
head rig / project database" switch of the Animate tab and the live dock; it turns the choice
into a solver (:func:`animator.solve.project_db.choose_database`,
:func:`~animator.solve.project_db.performer_solver`) or a database file for the worker process.
"""

from __future__ import annotations

import os

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Signal
from PySide6.QtWidgets import QButtonGroup, QHBoxLayout, QLabel, QRadioButton, QVBoxLayout, QWidget

from animator.rig.actions import ACTION_LABELS, ACTIONS


def _edge_xy(shape, edges):
    """``(x, y)`` arrays of line pairs for ``PlotCurveItem(connect="pairs")``."""
    e = np.asarray(edges if edges is not None else [], dtype=np.int64).reshape(-1, 2)
    if not len(e):
        return shape[:, 0], shape[:, 1]
    pts = shape[e.ravel()]
    return pts[:, 0], pts[:, 1]


class DatabaseView(QWidget):
    """The seven mean shapes of an expression database (neutral in grey under each action).

    Attributes
    ----------
    database : ExpressionDatabase or None
    plots : list of pyqtgraph.PlotItem
        One per action, :data:`ACTIONS` order.
    """

    def __init__(self, parent=None):
        super().__init__(parent)
        self.database = None
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        self.glw = pg.GraphicsLayoutWidget()
        self.glw.setBackground("#1e1e22")
        self.glw.setMinimumHeight(150)
        lay.addWidget(self.glw)
        self.plots, self._curves, self._ghosts, self._dots = [], [], [], []
        for k, a in enumerate(ACTIONS):
            p = self.glw.addPlot(row=0, col=k)
            p.setAspectLocked(True)
            p.invertY(True)
            p.hideAxis("left")
            p.hideAxis("bottom")
            p.setMouseEnabled(False, False)
            p.setTitle(ACTION_LABELS[a], size="8pt")
            ghost = pg.PlotCurveItem(pen=pg.mkPen((150, 150, 150, 120), width=1), connect="pairs")
            curve = pg.PlotCurveItem(pen=pg.mkPen("#40c4ff" if a != "normal" else "#e0e0e0", width=1.5),
                                     connect="pairs")
            dots = pg.ScatterPlotItem(size=3, pen=None, brush=pg.mkBrush("#ffcc00"))
            for it in (ghost, curve, dots):
                p.addItem(it)
            self.plots.append(p)
            self._ghosts.append(ghost)
            self._curves.append(curve)
            self._dots.append(dots)

    def set_database(self, db, edges=None):
        """Show ``db`` (None clears); ``edges`` are the template's drawing pairs."""
        self.database = db
        for k, a in enumerate(ACTIONS):
            if db is None:
                for it in (self._ghosts[k], self._curves[k]):
                    it.setData([], [])
                self._dots[k].setData([], [])
                self.plots[k].setTitle(ACTION_LABELS[a], size="8pt")
                continue
            m = db.mean_shapes[k]
            self._ghosts[k].setData(*_edge_xy(db.s0, edges))
            self._curves[k].setData(*_edge_xy(m, edges))
            self._dots[k].setData(m[:, 0], m[:, 1])
            n = db.counts[k]
            self.plots[k].setTitle(f"{ACTION_LABELS[a]} ({n})" if n else ACTION_LABELS[a], size="8pt")


class DatabaseChoice(QWidget):
    """Expressions from the "Head rig" or the "Project database" (a file beside the model).

    Signals
    -------
    changed()
        The choice or the database file changed (a pipeline built before is out of date).
    """

    changed = Signal()

    def __init__(self, parent=None):
        super().__init__(parent)
        self.database_path = None
        lay = QHBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        lay.addWidget(QLabel("Expressions"))
        self.rig_radio = QRadioButton("Head rig")
        self.project_radio = QRadioButton("Project database")
        self.rig_radio.setChecked(True)
        self.rig_radio.setToolTip("Solve against the expression database derived from the head's blendshapes")
        self.project_radio.setToolTip("Solve against the performer's own database (trained from tagged images "
                                      "or captured), stored beside the model as *.expressions.json")
        self._group = QButtonGroup(self)
        for b in (self.rig_radio, self.project_radio):
            self._group.addButton(b)
            lay.addWidget(b)
        self.path_label = QLabel("")
        self.path_label.setWordWrap(True)
        lay.addWidget(self.path_label, 1)
        self.project_radio.toggled.connect(lambda _on: self._changed())
        self._update()

    @property
    def choice(self):
        """``"project"`` or ``"rig"``."""
        return "project" if self.project_radio.isChecked() else "rig"

    def set_choice(self, choice):
        """Select ``"project"`` or ``"rig"``."""
        (self.project_radio if choice == "project" else self.rig_radio).setChecked(True)

    def set_database_path(self, path):
        """The project database file this choice means (it may not exist yet)."""
        self.database_path = os.fspath(path) if path is not None else None
        self._changed()

    def set_model_path(self, model_path):
        """Use the database beside ``model_path`` (``face.aam`` -> ``face.expressions.json``)."""
        from animator.solve.project_db import database_path_for_model

        self.set_database_path(database_path_for_model(model_path) if model_path else None)

    def key(self):
        """What a pipeline built for this choice depends on: choice, file and its modification time."""
        if self.choice == "rig":
            return ("rig",)
        p = self.database_path
        try:
            st = os.stat(p) if p else None
        except OSError:
            st = None
        return ("project", p, None if st is None else (st.st_size, st.st_mtime_ns))

    def resolved_path(self):
        """The database file for ``"project"`` (validated), None for ``"rig"``.

        Raises
        ------
        aam.errors.ModelError
            ``"project"`` is chosen but there is no (valid) database file.
        """
        from animator.solve.project_db import choose_database

        if self.choice == "rig":
            return None
        return choose_database("project", db_path=self.database_path, model_path=None)[1] if self.database_path \
            else choose_database("project")[1]

    def solver(self, model=None, head=None, neutral=None, **solver_kwargs):
        """The weight solver of the choice; None for the head rig (the pipeline's default).

        Raises
        ------
        aam.errors.ModelError
            The project database is missing, malformed or does not match the model / head.
        """
        from animator.solve.project_db import choose_database, performer_solver

        if self.choice == "rig":
            if neutral is None:
                return None
            db, path = choose_database("rig", head=head)
        else:
            db, path = choose_database("project", db_path=self.database_path, model=model) if self.database_path \
                else choose_database("project")
        return performer_solver(db, model=model, head=head, neutral=neutral, path=path, **solver_kwargs)

    def _changed(self):
        self._update()
        self.changed.emit()

    def _update(self):
        p = self.database_path
        if p is None:
            txt = "(no project database: train one or capture one)"
        else:
            txt = os.path.basename(p) + ("" if os.path.isfile(p) else " (not there yet)")
        self.path_label.setText(txt if self.choice == "project" else "")
