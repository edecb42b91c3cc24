"""The newcomer's path through the real window, run in its own process on a screen of a given size.

``python tests/labeler/_newcomer_session.py WORKDIR WIDTH HEIGHT [--shots-only]`` writes
``WORKDIR/session_WxH.json`` (the counters at each step, the live dock's run on a video made from the
dataset's images, Qt warnings, window and screen sizes) and
screenshots ``label_WxH.png``, ``train_WxH.png``, ``animate_WxH.png``, ``dock_WxH.png``.
The screen size comes from the offscreen platform's config file (set up by the test).
"""

import json
import os
import stat
import sys

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, REPO)

from PySide6.QtCore import QtMsgType, qInstallMessageHandler  # noqa: E402

from aam.imageio import save_image  # noqa: E402
from labeler.app import get_app, make_settings  # noqa: E402
from tests.labeler.conftest import _quick_detector, drag, synthetic_face  # noqa: E402

messages = []


def _handler(kind, ctx, msg):
    messages.append((int(kind.value) if hasattr(kind, "value") else int(kind), msg))


def wait(app, cond, timeout_s):
    import time

    t = time.monotonic()
    while not cond():
        app.processEvents()
        if time.monotonic() - t > timeout_s:
            raise TimeoutError("waited too long")
        time.sleep(0.02)


VIDEO_FRAMES = 36


def _write_video(path, data, n=VIDEO_FRAMES, size=(320, 240)):
    """An MJPG .avi of ``n`` frames made from the dataset's images (each shown a few frames)."""
    import cv2

    names = sorted(f for f in os.listdir(data) if f.endswith(".png"))
    vw = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), 30.0, size)
    assert vw.isOpened(), "cv2 cannot write MJPG"
    for i in range(n):
        img = cv2.imread(os.path.join(data, names[(i // 3) % len(names)]))
        vw.write(cv2.resize(img, size))
    vw.release()
    cap = cv2.VideoCapture(path)
    count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    cap.release()
    return count


def _live_run(app, w, work, data):
    """The live dock on a video, played once to its end (the newcomer's step after Animate)."""
    path = os.path.join(work, "clip.avi")
    written = _write_video(path, data)
    panel = w.live_dock.panel
    panel.show_error_dialogs = False
    status = []
    panel.status_message.connect(status.append)
    w.live_dock.setVisible(True)
    app.processEvents()
    panel.set_source("video", path, loop=False)
    started = bool(panel.start())
    if started:
        wait(app, lambda: not panel.running, 300)
    for _ in range(10):  # the done/finished signals queued behind the thread's end
        app.processEvents()
    t = panel.thread
    return {"video_frames": written, "started": started, "readout": panel.readout.text(),
            "status": status, "errors": [list(e) for e in panel.errors], "frames_shown": panel.frames_shown,
            "thread_cleared": t is None, "start_enabled": panel.start_button.isEnabled()}


def main(work, width, height, shots_only=False):
    qInstallMessageHandler(_handler)
    app = get_app()
    from labeler.main_window import MainWindow
    from labeler.project import Project

    data = os.path.join(work, "dataset")
    proj_dir = os.path.join(work, "project")
    steps = {}
    tag = f"{width}x{height}"

    def window():
        w = MainWindow(make_settings(os.path.join(work, "settings.ini")))
        w.show_error_dialogs = False
        lt = w.label_tab
        lt.async_placement = False
        lt.min_view_s = 0.0
        lt.detector = _quick_detector()
        lt.set_autosave_interval(0)
        w.show()
        app.processEvents()
        return w

    if not shots_only:
        os.makedirs(data, exist_ok=True)
        for i in range(15):
            save_image(os.path.join(data, f"person_{i:02d}.png"), synthetic_face(320, 240, seed=i))
        os.chmod(data, stat.S_IRUSR | stat.S_IXUSR)  # a read-only dataset
        w = window()
        # iBUG-68, as the HELEN photos: the live dock's default solver (the default head's rig
        # database) expects 68 points and refuses any other model
        w.new_project(proj_dir, data, "ibug68")
        lt, tt = w.label_tab, w.train_tab
        steps["new"] = {"images": len(w.project), "footer": lt.list_panel.counts.text(), "errors": list(w.errors),
                        "external": w.project.external_images}
        doc, stack = lt.current_doc()
        placed = doc.points
        lt.editor.fit_to_window()
        app.processEvents()
        drag(lt.editor, placed[30], placed[30] + [10, 6])
        moved = lt.current_doc()[0].points
        lt.actions["undo"].trigger()
        undone = lt.current_doc()[0].points
        lt.actions["redo"].trigger()
        steps["edit"] = {"dragged_px": float(np.linalg.norm(moved[30] - placed[30])),
                         "undo_restores": bool(np.allclose(undone, placed)),
                         "redo_restores": bool(np.allclose(lt.current_doc()[0].points, moved)),
                         "dirty": lt.dirty_images()}
        for _ in range(14):
            lt.actions["verify_next"].trigger()
        steps["verified"] = {"footer": lt.list_panel.counts.text(), "train_info": tt.info.text(),
                             "title": w.windowTitle(), "saved_counts": Project.open(proj_dir).counts()}
        w.tabs.setCurrentIndex(1)
        tt.scales.setCurrentText("1.0")
        tt.n_shape.setValue(4)
        tt.n_app.setValue(6)
        tt.diagonal.setValue(90)
        tt.holdout.setValue(0.2)
        tt.train_btn.click()
        wait(app, lambda: tt.model is not None or (tt._task is not None and not tt._task.running and tt.model is None), 300)
        wait(app, lambda: tt.evaluation is not None or not tt.heldout_items, 300)
        steps["trained"] = {"model_points": tt.model.n_points if tt.model else None,
                            "trained_on": len(tt.trained_items), "held_out": len(tt.heldout_items),
                            "animate_has_model": w.animator_tab.model is tt.model, "ced": tt.ced_label.text()}
        pts = w.project.export_pts(os.path.join(work, "export_pts"))
        n_coco = w.project.export_coco(os.path.join(work, "export.json"), statuses=("verified",))
        aam = tt.export_model(os.path.join(work, "model.aam"))
        steps["exported"] = {"pts": len(pts), "coco": n_coco, "aam": bool(aam and os.path.isfile(aam))}
        w.tabs.setCurrentIndex(2)
        app.processEvents()
        steps["live"] = _live_run(app, w, work, data)
        w.close()
        app.processEvents()
        steps["quit"] = {"lock_released": not w.project.lock.held, "journal_left": os.path.exists(os.path.join(proj_dir, "recovery.jsonl"))}

    w = window()
    w.resize(width, height)
    w.open_project(proj_dir)
    lt = w.label_tab
    steps["reopened"] = {"footer": lt.list_panel.counts.text(), "current": lt.current,
                         "saved_counts": w.project.counts(), "errors": list(w.errors)}
    if not w.train_tab.model:
        from aam.model_io import load_aam

        model = load_aam(os.path.join(work, "model.aam"))
        w.train_tab.set_model(model)
        w.animator_tab.set_model(model)
        w.live_dock.set_model(model)
    w.showMaximized()
    app.processEvents()
    shots = {}
    for k, name in ((0, "label"), (1, "train"), (2, "animate")):
        w.tabs.setCurrentIndex(k)
        for _ in range(5):
            app.processEvents()
        p = os.path.join(work, f"{name}_{tag}.png")
        w.grab().save(p)
        shots[name] = p
    w.tabs.setCurrentIndex(0)
    w.live_dock.setVisible(True)
    for _ in range(5):
        app.processEvents()
    p = os.path.join(work, f"dock_{tag}.png")
    w.grab().save(p)
    shots["dock"] = p
    scr = w.available_geometry()
    steps["geometry"] = {"window": [w.frameGeometry().width(), w.frameGeometry().height()],
                         "screen": [scr.width(), scr.height()], "min_with_dock": [w.minimumSizeHint().width(),
                                                                                   w.minimumSizeHint().height()]}
    w.close()
    app.processEvents()
    out = {"steps": steps, "shots": shots, "messages": messages}
    with open(os.path.join(work, f"session_{tag}.json"), "w") as f:
        json.dump(out, f, indent=1, default=str)
    os.chmod(data, 0o755)
    return 0


if __name__ == "__main__":
    a = sys.argv[1:]
    sys.exit(main(a[0], int(a[1]), int(a[2]), "--shots-only" in a))
