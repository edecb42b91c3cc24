"""Issue 17: hostile environments through the real window - a full disk, two windows on one project,
a stale lock left by a killed window."""

import os
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest

pytest.importorskip("pytestqt")

from aam.imageio import save_image  # noqa: E402
from aam.templates import IMM73  # noqa: E402
from benchmarks._hostile import _set_free, small_tmpfs  # noqa: E402
from labeler.project import Project  # noqa: E402

from .conftest import synthetic_face  # noqa: E402

pytestmark = pytest.mark.gui
REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _data(folder, n=3):
    os.makedirs(folder, exist_ok=True)
    for i in range(n):
        save_image(os.path.join(folder, f"f_{i}.png"), synthetic_face(seed=i))
    return folder


def test_full_disk_keeps_the_edits_and_saves_after_space_is_freed(tmp_path, make_window):
    with small_tmpfs("1m") as (mnt, reason):
        if mnt is None:
            pytest.skip(reason)
        data = _data(str(tmp_path / "data"))
        folder = os.path.join(mnt, "proj")
        Project.create(folder, images=data, template=IMM73)
        w = make_window(folder)
        lt = w.label_tab
        lt.save_all()
        saved = open(Project.open(folder).record_path(0), "rb").read()
        assert os.path.exists(os.path.join(folder, "recovery.reserve"))
        filler = os.path.join(mnt, "filler")
        _set_free(filler, mnt, 0)
        lt.editor.set_selection([10])
        lt.editor.nudge(4, 0)
        edited = lt.current_doc()[0].points
        assert lt.journal.used_reserve is False and not os.path.exists(lt.journal.reserve_path)  # the journal took it
        _set_free(filler, mnt, 0)  # whatever filled the disk takes the freed reserve too
        assert not lt.save_all()
        title, msg = w.errors[-1]
        assert title == "Cannot save f_0.png" and "disk is full" in msg and "previous version on disk is intact" in msg
        assert lt.dirty_images() == ["f_0.png"]  # the edit is kept
        assert open(Project.open(folder).record_path(0), "rb").read() == saved  # the old version is intact
        entries, damaged = lt.journal.entries(73)
        assert damaged == 0 and np.allclose(entries[-1][2].points, edited)  # journalled (from the reserve)
        os.unlink(filler)  # the user frees space
        assert lt.save_all()
        np.testing.assert_allclose(Project.open(folder).record(0).points, edited, atol=1e-4)
        assert lt.dirty_images() == [] and not os.path.exists(lt.journal.path)
        w.close()


def test_two_windows_on_one_project(synth_project, make_window):
    w1 = make_window(synth_project.folder)
    assert w1.project.lock.held
    w2 = make_window()
    w2.locked_policy = "refuse"
    w2.open_project(synth_project.folder)
    assert w2.project is None
    title, msg = w2.errors[-1]
    assert title == "Cannot open the project" and "open for writing in process" in msg and "read-only" in msg
    w2.locked_policy = "read_only"
    w2.open_project(synth_project.folder)
    assert w2.project.read_only and "[read-only]" in w2.windowTitle()
    lt2 = w2.label_tab
    assert lt2.editor.read_only and "Read-only" in lt2.editor.banner.text()
    assert not lt2.verify() and Project.open(synth_project.folder).status(0) == "unlabelled"
    assert not os.path.exists(os.path.join(synth_project.folder, "recovery.jsonl")) or lt2.journal is not None
    # the writer goes on writing
    w1.label_tab.verify_and_next()
    assert Project.open(synth_project.folder).status(0) == "verified"
    w1.close()
    assert not w1.project.lock.held
    w2.locked_policy = "refuse"
    w2.open_project(synth_project.folder)  # the other window is gone: now it may write
    assert not w2.project.read_only and w2.project.lock.held


def test_stale_lock_of_a_killed_window_is_taken_over(synth_project, make_window):
    script = textwrap.dedent(f"""
        import os, signal
        from labeler.project import Project
        p = Project.open({synth_project.folder!r})
        p.lock_for_writing()
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    r = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, timeout=120)
    assert r.returncode == -signal.SIGKILL
    assert Project.open(synth_project.folder).lock.holder()["pid"] > 0  # its note is still there
    w = make_window(synth_project.folder)
    assert w.project is not None and not w.project.read_only and w.project.lock.held
    assert w.project.lock.took_over_from is not None
