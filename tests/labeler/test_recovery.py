"""Recovery journal: unsaved edits come back after a crash; torn lines are skipped; save clears."""

import os
import subprocess
import sys
import textwrap

import numpy as np

from labeler.project import Project
from labeler.recovery import RecoveryJournal

from .conftest import synthetic_shape


def _edit(p, i, seed):
    rec = p.record(i).copy()
    rec.points = synthetic_shape(p.template, seed=seed)
    rec.visibility[:] = 2
    rec.status = "verified"
    return rec


def test_pending_restore_clear(synth_project):
    p = synth_project
    j = RecoveryJournal(p.folder)
    a, b = _edit(p, 0, 1), _edit(p, 0, 2)
    j.append(a)
    j.append(b)
    j.append(_edit(p, 1, 3))
    j.close()
    q = Project.open(p.folder)
    pend = RecoveryJournal(q.folder).pending(q)
    assert sorted(pend) == ["img_00.png", "img_01.png"]
    assert pend["img_00.png"].same_content(b)  # the latest edit wins
    restored = RecoveryJournal(q.folder).restore(q)
    assert restored == ["img_00.png", "img_01.png"]
    r = Project.open(p.folder)
    np.testing.assert_allclose(r.record(0).points, b.points, atol=1e-4)
    assert RecoveryJournal(r.folder).pending(r) == {}  # now equal to what is saved
    RecoveryJournal(r.folder).clear()
    assert not os.path.exists(os.path.join(r.folder, "recovery.jsonl"))


def test_torn_and_tampered_lines_skipped(synth_project):
    p = synth_project
    j = RecoveryJournal(p.folder)
    good = _edit(p, 2, 5)
    j.append(good)
    j.append(_edit(p, 3, 6))
    j.close()
    data = open(j.path, "rb").read().splitlines(keepends=True)
    # tamper the second line's coordinates (checksum no longer matches) and add a torn tail
    second = data[1].replace(b'"status":"verified"', b'"status":"auto"')
    open(j.path, "wb").write(data[0] + second + b'{"seq": 3, "rec')
    entries, bad = RecoveryJournal(p.folder).entries(p.template.n_points)
    assert len(entries) == 1 and bad == 2
    j2 = RecoveryJournal(p.folder)
    j2.entries(p.template.n_points)
    j2.append(_edit(p, 1, 7))  # appending after a torn line starts a fresh line
    j2.close()
    entries, bad = RecoveryJournal(p.folder).entries(p.template.n_points)
    assert [e[2].image for e in entries] == ["img_02.png", "img_01.png"] and bad == 2


def test_killed_process_edits_recovered(synth_project):
    """A real process journals edits then dies by SIGKILL without saving: the edits come back."""
    p = synth_project
    script = textwrap.dedent(f"""
        import os, signal, numpy as np
        from labeler.project import Project
        from labeler.recovery import RecoveryJournal
        p = Project.open({p.folder!r})
        j = RecoveryJournal(p.folder)
        rec = p.record(0).copy()
        rec.points = p.template.mean_shape * 80 + [160, 120]
        rec.visibility[:] = 2
        rec.status = "verified"
        j.append(rec)
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    r = subprocess.run([sys.executable, "-c", script], cwd=os.path.dirname(os.path.dirname(os.path.dirname(__file__))))
    assert r.returncode == -9
    q = Project.open(p.folder)
    assert q.status(0) == "unlabelled"
    pend = RecoveryJournal(q.folder).pending(q)
    np.testing.assert_allclose(pend["img_00.png"].points, q.template.mean_shape * 80 + [160, 120], atol=1e-4)
