"""Keyboard shortcuts: one declarative table drives the QActions, the menus and the help overlay.

Change a key here and it changes everywhere (the idea of landmarker.io's ``keyboard.js``).
A user can override keys through QSettings (``shortcuts/<action id>``, ``;``-separated sequences).
"""

from dataclasses import dataclass

from PySide6.QtCore import Qt
from PySide6.QtGui import QAction, QKeySequence


@dataclass(frozen=True)
class Shortcut:
    """One entry of the table.

    Attributes
    ----------
    id : str
        Action id, the key of the handler mapping passed to :func:`make_actions`.
    keys : tuple of str
        Key sequences in Qt's portable text form (first one shown in menus).
    description : str
        Shown in menus and in the help overlay.
    category : str
        Section of the help overlay.
    context : str
        ``'window'`` (anywhere in the window) or ``'editor'`` (only while the editor has focus,
        so arrow keys still move in lists).
    """

    id: str
    keys: tuple
    description: str
    category: str = "General"
    context: str = "window"


SHORTCUTS = (
    # file
    Shortcut("save", ("Ctrl+S",), "Save all annotations", "File"),
    Shortcut("help", ("F1", "?"), "Show / hide this help", "File"),
    # history
    Shortcut("undo", ("Ctrl+Z",), "Undo", "Edit"),
    Shortcut("redo", ("Ctrl+Shift+Z", "Ctrl+Y"), "Redo", "Edit"),
    # navigation
    Shortcut("next_image", ("PgDown", "D"), "Next image", "Navigate"),
    Shortcut("prev_image", ("PgUp", "A"), "Previous image", "Navigate"),
    Shortcut("next_unverified", ("N",), "Next image that is not verified", "Navigate"),
    Shortcut("verify_next", ("Ctrl+Return", "Ctrl+Enter"), "Mark verified and go to the next unverified image", "Navigate"),
    # labelling
    Shortcut("verify", ("V",), "Mark this image verified", "Label"),
    Shortcut("replace", ("P",), "Re-place the points (detector + project model), keeping locked points", "Label"),
    Shortcut("place_mean", ("Shift+P",), "Place the mean shape (detector only)", "Label"),
    Shortcut("toggle_occluded", ("O",), "Toggle occluded / visible on the selected points", "Label"),
    Shortcut("toggle_lock", ("L",), "Lock / unlock the selected points", "Label"),
    Shortcut("mirror", ("M",), "Mirror the selected points onto the other side of the face", "Label"),
    Shortcut("delete_points", ("Delete", "Backspace"), "Mark the selected points unlabelled", "Label"),
    Shortcut("draw_face", ("B",), "Add a face: drag a box around it (or Alt+drag); Esc cancels", "Label"),
    Shortcut("remove_face", ("Shift+Del",), "Remove the face shown (kept as a backup; the only face is cleared)",
             "Label"),
    # selection
    Shortcut("select_all", ("Ctrl+A",), "Select all points", "Select", "editor"),
    Shortcut("select_group", ("G",), "Extend the selection to whole groups (eye, brow, mouth ...)", "Select"),
    Shortcut("select_none", ("Esc",), "Clear the selection", "Select", "editor"),
    Shortcut("next_point", ("Tab",), "Select the next point", "Select", "editor"),
    # view
    Shortcut("fit", ("F", "Home"), "Fit image to the window", "View"),
    Shortcut("zoom_in", ("+", "="), "Zoom in", "View"),
    Shortcut("zoom_out", ("-",), "Zoom out", "View"),
    Shortcut("reset_levels", ("R",), "Reset contrast and brightness", "View"),
    # nudges (editor only, so the list keeps its arrow keys)
    Shortcut("nudge_left", ("Left",), "Move selected points 1 px left (Shift: 10 px)", "Move", "editor"),
    Shortcut("nudge_right", ("Right",), "Move selected points 1 px right", "Move", "editor"),
    Shortcut("nudge_up", ("Up",), "Move selected points 1 px up", "Move", "editor"),
    Shortcut("nudge_down", ("Down",), "Move selected points 1 px down", "Move", "editor"),
    Shortcut("nudge_left_fast", ("Shift+Left",), "Move selected points 10 px left", "Move", "editor"),
    Shortcut("nudge_right_fast", ("Shift+Right",), "Move selected points 10 px right", "Move", "editor"),
    Shortcut("nudge_up_fast", ("Shift+Up",), "Move selected points 10 px up", "Move", "editor"),
    Shortcut("nudge_down_fast", ("Shift+Down",), "Move selected points 10 px down", "Move", "editor"),
)

#: Mouse gestures, shown in the help overlay (not actions).
MOUSE_HELP = (
    ("Left drag on a point", "Move it (or the whole selection when it is selected); with 'Points follow "
                             "drags' on, the points you have not moved yet follow it"),
    ("Ctrl + left drag on a point", "Move it alone (nothing follows)"),
    ("Left drag on empty space", "Rubber-band select (Shift adds, Ctrl toggles)"),
    ("Click a point", "Select it (Shift adds, Ctrl toggles); double-click selects its group"),
    ("Click a face box", "Edit that face (solid box); label a detected face (dashed box)"),
    ("Alt + left drag (or B, then drag)", "Draw a box around a face no detector found: adds it"),
    ("Wheel", "Zoom around the cursor"),
    ("Right / middle drag", "Pan"),
)

BY_ID = {s.id: s for s in SHORTCUTS}


def keys_for(action_id, settings=None):
    """Key sequences of an action, honouring a QSettings override ``shortcuts/<id>``."""
    s = BY_ID[action_id]
    if settings is not None:
        v = settings.value(f"shortcuts/{action_id}")
        if isinstance(v, str) and v.strip():
            return tuple(k.strip() for k in v.split(";") if k.strip())
    return s.keys


def make_actions(parent, handlers, settings=None, editor_widget=None):
    """Create one QAction per table entry that has a handler.

    Parameters
    ----------
    parent : QWidget
        Owner of window-context actions (they are added to it).
    handlers : dict
        ``{action id: callable}``; ids without a handler are skipped.
    settings : QSettings, optional
        Key overrides.
    editor_widget : QWidget, optional
        Owner of ``'editor'`` context actions (active only while it or a child has focus).

    Returns
    -------
    dict
        ``{action id: QAction}``.
    """
    out = {}
    for s in SHORTCUTS:
        fn = handlers.get(s.id)
        if fn is None:
            continue
        owner = editor_widget if (s.context == "editor" and editor_widget is not None) else parent
        act = QAction(s.description, owner)
        act.setObjectName(f"action_{s.id}")
        act.setShortcuts([QKeySequence(k) for k in keys_for(s.id, settings)])
        act.setShortcutContext(Qt.WidgetWithChildrenShortcut if s.context == "editor" else Qt.WindowShortcut)
        act.setToolTip(f"{s.description} ({keys_for(s.id, settings)[0]})")
        act.triggered.connect(lambda checked=False, f=fn: f())
        owner.addAction(act)
        out[s.id] = act
    return out


def help_html(settings=None):
    """The help overlay's content (HTML, two columns of tables), generated from the same table."""
    cats = []
    for s in SHORTCUTS:
        if s.category not in cats:
            cats.append(s.category)

    def section(c):
        rows = [f"<tr><td colspan='2'><b>{c}</b></td></tr>"]
        for s in SHORTCUTS:
            if s.category == c:
                keys = " / ".join(QKeySequence(k).toString(QKeySequence.NativeText) or k for k in keys_for(s.id, settings))
                rows.append(f"<tr><td><code>{_esc(keys)}</code></td><td>{_esc(s.description)}</td></tr>")
        return rows

    sizes = [1 + sum(s.category == c for s in SHORTCUTS) for c in cats]
    half, acc, left = sum(sizes) / 2, 0, []
    for c, n in zip(cats, sizes):
        if acc < half:
            left.append(c)
        acc += n
    col1 = sum((section(c) for c in left), [])
    col2 = sum((section(c) for c in cats if c not in left), [])
    col2.append("<tr><td colspan='2'><b>Mouse</b></td></tr>")
    for g, d in MOUSE_HELP:
        col2.append(f"<tr><td>{_esc(g)}</td><td>{_esc(d)}</td></tr>")
    table = "<table cellspacing='1' cellpadding='2'>{}</table>"
    return ("<h3>Keyboard shortcuts</h3><table><tr><td valign='top'>" + table.format("".join(col1))
            + "</td><td width='24'></td><td valign='top'>" + table.format("".join(col2))
            + "</td></tr></table><p>Press F1, ? or Esc to close.</p>")


def help_text(settings=None):
    """Plain-text version of the help (for the command line and tests)."""
    lines = []
    for s in SHORTCUTS:
        lines.append(f"{' / '.join(keys_for(s.id, settings)):<24} {s.description}")
    return "\n".join(lines)


def _esc(t):
    return t.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
