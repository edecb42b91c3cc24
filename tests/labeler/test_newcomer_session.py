"""Issue 17: the newcomer's path, scripted through the real window in its own process on a
1366x768 and a 1920x1080 screen (offscreen platform with a screen config): new project on a
read-only folder of 15 images (iBUG-68), place, drag, undo/redo, verify 14, train, export, animate,
the live dock on a video to its end, quit, reopen; counters asserted at each step; screenshots of
the Label, Train and Animate tabs and the live dock (kept in $AAM_SHOTS, default /tmp/shots)."""

import json
import os
import shutil
import subprocess
import sys

import pytest

pytest.importorskip("pytestqt")
pytestmark = pytest.mark.gui

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(HERE))
SHOTS = os.environ.get("AAM_SHOTS", "/tmp/shots")


def _run(work, w, h, *extra):
    cfg = os.path.join(work, f"screen_{w}x{h}.json")
    with open(cfg, "w") as f:
        json.dump({"screens": [{"name": "s", "x": 0, "y": 0, "width": w, "height": h,
                                "logicalDpi": 96, "logicalBpi": 96, "dpr": 1}]}, f)
    env = dict(os.environ, QT_QPA_PLATFORM=f"offscreen:configfile={cfg}")
    r = subprocess.run([sys.executable, os.path.join(HERE, "_newcomer_session.py"), work, str(w), str(h), *extra],
                       cwd=REPO, env=env, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "QThread: Destroyed" not in r.stderr and "Fatal Python error" not in r.stderr, r.stderr[-3000:]
    return json.load(open(os.path.join(work, f"session_{w}x{h}.json")))


def test_newcomer_session_and_screenshots(tmp_path):
    work = str(tmp_path)
    out = _run(work, 1366, 768)
    s = out["steps"]
    assert s["new"]["images"] == 15 and s["new"]["external"] and s["new"]["errors"] == []
    assert s["new"]["footer"].startswith("0 verified · 1 auto · 14 not labelled")
    assert 10 < s["edit"]["dragged_px"] < 14 and s["edit"]["undo_restores"] and s["edit"]["redo_restores"]
    assert s["verified"]["saved_counts"]["verified"] == 14
    assert s["verified"]["footer"].startswith("14 verified")
    assert s["verified"]["train_info"].startswith("14 verified images")
    assert "(14/15 verified)" in s["verified"]["title"]
    assert s["trained"]["model_points"] == 68 and s["trained"]["trained_on"] + s["trained"]["held_out"] == 14
    assert s["trained"]["animate_has_model"]
    assert s["exported"] == {"pts": 14, "coco": 14, "aam": True}
    live = s["live"]
    n = live["video_frames"]
    assert n >= 30 and live["started"], live
    assert live["errors"] == [], live["errors"]
    assert f"{n} frames read" in live["readout"], live["readout"]
    assert any(m.startswith("Live preview finished: ") for m in live["status"]), live["status"]
    assert live["frames_shown"] > 0 and live["thread_cleared"] and live["start_enabled"], live
    assert s["quit"] == {"lock_released": True, "journal_left": False}
    assert s["reopened"]["saved_counts"]["verified"] == 14 and s["reopened"]["errors"] == []
    assert s["reopened"]["current"] == 14  # the one image left to verify
    # no Qt warning, critical or fatal message (QtWarningMsg 1, QtCriticalMsg 2, QtFatalMsg 3), except the
    # offscreen platform plugin's own note that it cannot propagate size hints to a window system
    bad = [m for k, m in out["messages"] if k in (1, 2, 3) and "does not support propagateSizeHints" not in m]
    assert bad == []
    out2 = _run(work, 1920, 1080, "--shots-only")
    for o, (w, h) in ((out, (1366, 768)), (out2, (1920, 1080))):
        g = o["steps"]["geometry"]
        assert g["screen"] == [w, h] and g["window"][0] <= w and g["window"][1] <= h
        assert g["min_with_dock"][0] <= w and g["min_with_dock"][1] <= h
        os.makedirs(SHOTS, exist_ok=True)
        for name, p in o["shots"].items():
            assert os.path.getsize(p) > 10_000
            shutil.copy(p, SHOTS)
    # the dataset was never written
    assert sorted(os.listdir(os.path.join(work, "dataset"))) == [f"person_{i:02d}.png" for i in range(15)]
