"""The edited annotation of one image and the undoable commands that change it.

Every change a user makes goes through a ``QUndoCommand`` on the image's ``QUndoStack``; the
stack's clean index is the "saved" marker (as landmarker.io's tracker keeps one), so "is there
unsaved work" is ``not stack.isClean()``. Consecutive arrow-key nudges of the same points merge
into one command; "place all" / re-place / mirror are one command each.
"""

import numpy as np
from PySide6.QtCore import QObject, Signal
from PySide6.QtGui import QUndoCommand

NUDGE_ID = 1001


class AnnotationDoc(QObject):
    """The editable state of one image: points, visibility, locks, status, tag.

    Signals
    -------
    changed(object)
        Emitted with the array of point indices that changed (all points for whole-shape edits).
    meta_changed()
        Status or tag changed.
    """

    changed = Signal(object)
    meta_changed = Signal()

    def __init__(self, record, parent=None):
        super().__init__(parent)
        self._rec = record.copy()
        if self._rec.locked is None:
            self._rec.locked = np.zeros(len(self._rec.points), bool)
        # points the user dragged since the last whole-shape placement: they no longer follow
        # other drags (labeler.drag_follow); an editing aid, not saved with the annotation
        self._pinned = np.zeros(len(self._rec.points), bool)

    # -- read ------------------------------------------------------------------------------
    @property
    def image(self):
        """Project-relative image path."""
        return self._rec.image

    @property
    def points(self):
        """``(N, 2)`` current points (a copy)."""
        return self._rec.points.copy()

    @property
    def visibility(self):
        """``(N,)`` current visibility (a copy)."""
        return self._rec.visibility.copy()

    @property
    def locked(self):
        """``(N,)`` bool locks (a copy)."""
        return self._rec.locked.copy()

    @property
    def pinned(self):
        """``(N,)`` bool: points dragged by the user since the last placement (a copy)."""
        return self._pinned.copy()

    @property
    def status(self):
        """``'unlabelled'``, ``'auto'`` or ``'verified'``."""
        return self._rec.status

    @property
    def action(self):
        """Basic-action tag or ``None``."""
        return self._rec.action

    @property
    def n_points(self):
        """Number of points of the template."""
        return len(self._rec.points)

    def record(self):
        """A copy of the state as :class:`labeler.project.ImageRecord`."""
        return self._rec.copy()

    def state(self):
        """Snapshot used by whole-shape commands."""
        return (self._rec.points.copy(), self._rec.visibility.copy(), self._rec.status)

    # -- write (commands call these; the editor calls set_points_live while dragging) -------
    def set_points(self, idx, pts):
        """Set the points at ``idx``; a point that gets coordinates becomes visible if it was unlabelled."""
        idx = np.asarray(idx, dtype=np.int64)
        self._rec.points[idx] = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        fin = np.isfinite(self._rec.points[idx, 0])
        v = self._rec.visibility[idx]
        v[fin & (v == 0)] = 2
        v[~fin] = 0
        self._rec.visibility[idx] = v
        self.changed.emit(idx)

    set_points_live = set_points

    def set_visibility(self, idx, vis):
        """Set visibility values at ``idx``."""
        idx = np.asarray(idx, dtype=np.int64)
        self._rec.visibility[idx] = np.asarray(vis, dtype=np.uint8)
        self.changed.emit(idx)

    def set_locked(self, idx, flags):
        """Set lock flags at ``idx``."""
        idx = np.asarray(idx, dtype=np.int64)
        self._rec.locked[idx] = np.asarray(flags, dtype=bool)
        self.changed.emit(idx)

    @property
    def placed(self):
        """The project model's placement the points were corrected from, or ``None`` (a copy)."""
        return None if self._rec.placed is None else self._rec.placed.copy()

    def set_placed(self, placed):
        """Replace :attr:`placed` (``None``: the points were not placed by a project model)."""
        self._rec.placed = None if placed is None else np.asarray(placed, dtype=np.float64).copy()

    def set_face(self, face):
        """Make this document edit face ``face`` of its image (an earlier face was removed and
        the later ones moved down a number)."""
        self._rec.face = int(face)

    def set_pinned(self, pinned):
        """Replace the :attr:`pinned` mask."""
        self._pinned = np.asarray(pinned, dtype=bool).copy()

    def set_state(self, state):
        """Restore a :meth:`state` snapshot."""
        pts, vis, status = state
        self._rec.points = pts.copy()
        self._rec.visibility = vis.copy()
        meta = status != self._rec.status
        self._rec.status = status
        self.changed.emit(np.arange(self.n_points))
        if meta:
            self.meta_changed.emit()

    def set_status(self, status):
        """Set the status."""
        self._rec.status = status
        self.meta_changed.emit()

    def set_action(self, action):
        """Set the basic-action tag (``None`` to clear)."""
        self._rec.action = action
        self.meta_changed.emit()


class MovePointsCommand(QUndoCommand):
    """Move some points from ``old`` to ``new`` positions.

    ``merge=True`` marks an arrow-key nudge: consecutive nudges of the same points merge into one
    undo step. ``pin`` (indices) are the points the user dragged (the others of ``idx`` followed
    them): they become :attr:`AnnotationDoc.pinned`, and undo restores the earlier pins.
    """

    def __init__(self, doc, idx, old, new, text="Move point", merge=False, pin=None):
        super().__init__(text)
        self.doc = doc
        self.idx = np.asarray(idx, dtype=np.int64).copy()
        self.old = np.asarray(old, dtype=np.float64).reshape(-1, 2).copy()
        self.new = np.asarray(new, dtype=np.float64).reshape(-1, 2).copy()
        self.old_vis = doc.visibility[self.idx]
        self.merge = merge
        self.old_pinned = doc.pinned
        self.new_pinned = self.old_pinned.copy()
        if pin is not None:
            self.new_pinned[np.asarray(pin, dtype=np.int64)] = True

    def id(self):  # noqa: A003 (Qt API name)
        return NUDGE_ID if self.merge else -1

    def mergeWith(self, other):  # noqa: N802
        if not (isinstance(other, MovePointsCommand) and other.merge and np.array_equal(other.idx, self.idx)):
            return False
        self.new = other.new.copy()
        return True

    def redo(self):
        self.doc.set_pinned(self.new_pinned)
        self.doc.set_points(self.idx, self.new)

    def undo(self):
        self.doc.set_pinned(self.old_pinned)
        self.doc.set_points(self.idx, self.old)
        self.doc.set_visibility(self.idx, self.old_vis)


class SetVisibilityCommand(QUndoCommand):
    """Change visibility (2 visible, 1 occluded) of some points."""

    def __init__(self, doc, idx, new, text="Toggle occluded"):
        super().__init__(text)
        self.doc = doc
        self.idx = np.asarray(idx, dtype=np.int64).copy()
        self.old = doc.visibility[self.idx]
        self.new = np.broadcast_to(np.asarray(new, dtype=np.uint8), self.idx.shape).copy()

    def redo(self):
        self.doc.set_visibility(self.idx, self.new)

    def undo(self):
        self.doc.set_visibility(self.idx, self.old)


class SetLockedCommand(QUndoCommand):
    """Lock or unlock some points."""

    def __init__(self, doc, idx, flags, text="Lock points"):
        super().__init__(text)
        self.doc = doc
        self.idx = np.asarray(idx, dtype=np.int64).copy()
        self.old = doc.locked[self.idx]
        self.new = np.broadcast_to(np.asarray(flags, dtype=bool), self.idx.shape).copy()

    def redo(self):
        self.doc.set_locked(self.idx, self.new)

    def undo(self):
        self.doc.set_locked(self.idx, self.old)


class ReplaceShapeCommand(QUndoCommand):
    """Replace the whole shape at once (place all, re-place, mirror, clear) - one undo step.

    ``pinned`` replaces :attr:`AnnotationDoc.pinned` (``None`` keeps it; a new placement passes
    no pins: its points all follow drags again). ``placed`` is a new placement's
    :attr:`AnnotationDoc.placed` (``False``, the default, keeps it; ``None`` clears it).
    """

    def __init__(self, doc, new_points, new_visibility=None, new_status=None, text="Place all points",
                 pinned=None, placed=False):
        super().__init__(text)
        self.doc = doc
        self.old = doc.state()
        self.old_pinned = doc.pinned
        self.new_pinned = self.old_pinned if pinned is None else np.asarray(pinned, dtype=bool).copy()
        self.old_placed = doc.placed
        self.new_placed = self.old_placed if placed is False else placed
        pts = np.asarray(new_points, dtype=np.float64).copy()
        if new_visibility is None:
            vis = self.old[1].copy()
            vis[np.isfinite(pts[:, 0]) & (vis == 0)] = 2
        else:
            vis = np.asarray(new_visibility, dtype=np.uint8).copy()
        vis[~np.isfinite(pts[:, 0])] = 0
        self.new = (pts, vis, new_status or self.old[2])

    def redo(self):
        self.doc.set_pinned(self.new_pinned)
        self.doc.set_placed(self.new_placed)
        self.doc.set_state(self.new)

    def undo(self):
        self.doc.set_pinned(self.old_pinned)
        self.doc.set_placed(self.old_placed)
        self.doc.set_state(self.old)


class SetStatusCommand(QUndoCommand):
    """Change the image status (e.g. mark verified)."""

    def __init__(self, doc, status, text=None):
        super().__init__(text or f"Mark {status}")
        self.doc = doc
        self.old = doc.status
        self.new = status

    def redo(self):
        self.doc.set_status(self.new)

    def undo(self):
        self.doc.set_status(self.old)


class SetActionCommand(QUndoCommand):
    """Change the basic-action tag."""

    def __init__(self, doc, action, text="Set expression tag"):
        super().__init__(text)
        self.doc = doc
        self.old = doc.action
        self.new = action

    def redo(self):
        self.doc.set_action(self.new)

    def undo(self):
        self.doc.set_action(self.old)
