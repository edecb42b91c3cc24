"""The main window's video actions: *File ▸ Import video…* and *Label ▸ Interpolate from verified frames*.

Thin Qt wrappers over :mod:`labeler.video_import`: the import runs in a worker thread
(:class:`labeler.workers.Task`, progress in the status bar) and opens the new project; the
interpolation fills the frames between the verified frames around the current one (frames with
unsaved edits are left alone) and shows the result. Errors go to the window's error display.
"""

from __future__ import annotations

import os

from PySide6.QtWidgets import QFileDialog, QInputDialog

from aam.errors import WorkbenchError

from .video_import import import_video, interpolate_frames, is_video_project, verified_neighbours


def add_video_actions(window, file_menu):
    """Add *Import video…* to ``file_menu`` and *Interpolate from verified frames* after it."""
    window.import_video_action = window._act(file_menu, "Import video ...", lambda: import_video_dialog(window))
    window.interpolate_action = window._act(file_menu, "Interpolate between verified frames",
                                            lambda: interpolate_current(window), "Ctrl+I")


def import_video_dialog(window):
    """Ask for a video, a new project folder and the frame step; import in the background."""
    video, _ = QFileDialog.getOpenFileName(window, "Import video", "",
                                           "Videos (*.mp4 *.avi *.mov *.mkv *.webm *.m4v);;All files (*)")
    if not video:
        return None
    folder = QFileDialog.getExistingDirectory(window, "New project folder (empty)")
    if not folder:
        return None
    every, ok = QInputDialog.getInt(window, "Import video", "Keep every N-th frame:", 1, 1, 1000)
    if not ok:
        return None
    return start_import(window, video, folder, every=every)


def start_import(window, video, folder, every=None, max_frames=None):
    """Import ``video`` into a new project at ``folder`` in a worker thread, then open it; returns the task."""
    from .workers import Task

    def done(project):
        window.show_status(f"Imported {len(project)} frames of {os.path.basename(video)}.")
        window.open_project(project.folder)

    t = Task(import_video, video, folder, every=every, max_frames=max_frames, parent=window)
    t.finished.connect(done)
    t.failed.connect(lambda msg, tb: window.show_error("Cannot import the video", msg))
    t.progress.connect(lambda d, n, m: window.show_status(f"{m} ({d}/{n})"))
    window.show_status(f"Importing {os.path.basename(video)} ...")
    return t.start()


def interpolate_current(window):
    """Fill the frames between the verified frames before and after the current one; returns the indices filled."""
    tab = window.label_tab
    proj = tab.project
    try:
        if proj is None or tab.current is None or not is_video_project(proj):
            raise WorkbenchError("interpolation works in a project imported from a video (File ▸ Import video)")
        tab.save_current()
        a, b = verified_neighbours(proj, tab.current)
        if a is None or b is None or a == b:
            raise WorkbenchError("verify a frame before and a frame after this one first, then interpolate")
        dirty = {proj.index_of(rel) for rel in tab.dirty_images()}
        filled = interpolate_frames(proj, a, b, skip=dirty)
    except WorkbenchError as e:
        window.show_error("Cannot interpolate", str(e))
        return []
    for i in filled:  # the Label tab re-reads these frames from the project
        entry = tab.docs.pop(proj.images[i], None)
        if entry is not None:
            tab.undo_group.removeStack(entry[1])
        tab.list_panel.refresh(i)
    if tab.current in filled:
        tab.open_image(tab.current)
    window.show_status(f"Interpolated {len(filled)} frame(s) between {os.path.basename(proj.images[a])} and "
                       f"{os.path.basename(proj.images[b])}; check them and verify.")
    return filled
