"""Saving a labelling project in hostile environments (issue 17), for ``benchmarks.robustness``.

* :func:`full_disk_trials` - a 1 MiB tmpfs (mounted and removed here; skipped with a reason where
  mounting is not permitted), kept nearly full by a filler file whose size changes every attempt,
  so saves fail with ENOSPC at every stage of the atomic write (temp file, data, rename, index).
  After every attempt each annotation on disk must parse and equal the last save that was
  acknowledged; every failed save must be a :class:`labeler.project.ProjectSaveError` (what the
  GUI shows); after space is freed, saving the pending edits must succeed. ``journal_missing``
  counts unsaved edits that were not in the journal at a check: the filler takes back any space
  that is freed (an adversary filling the disk), so once the journal's emergency reserve is used
  up an append can fail too (``journal_failed``; the GUI reports it, the edit is kept in memory).
* :func:`readonly_trials` - the folder turns read-only (a read-only remount of the tmpfs, or
  ``chmod`` where the user is not root) or vanishes (renamed away) between edits.
* :func:`two_instance_trials` - two project instances on one folder: the second cannot take the
  write lock while the first holds it (it opens read-only and cannot save), takes it over once the
  first is gone (closed, or SIGKILLed in a subprocess); unlocked instances (scripts) are stopped by
  the per-record conflict check. Counts acknowledged saves that were overwritten (lost updates).
"""

import contextlib
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap

import numpy as np

from aam.imageio import save_image
from aam.templates import IBUG68

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _images(folder, n=6):
    os.makedirs(folder, exist_ok=True)
    rng = np.random.default_rng(0)
    for i in range(n):
        save_image(os.path.join(folder, f"im_{i}.png"), rng.integers(0, 255, (48, 64, 3), dtype=np.uint8))
    return folder


@contextlib.contextmanager
def small_tmpfs(size="1m"):
    """Mount a size-limited tmpfs on a fresh folder; yields ``(folder, None)`` or ``(None, reason)``."""
    d = tempfile.mkdtemp(prefix="aam-fulldisk-")
    try:
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", d],
                           capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError) as e:
        os.rmdir(d)
        yield None, f"cannot run mount ({e})"
        return
    if r.returncode != 0:
        os.rmdir(d)
        yield None, f"mounting a tmpfs is not permitted here ({(r.stderr or r.stdout).strip()[:200]})"
        return
    try:
        yield d, None
    finally:
        subprocess.run(["mount", "-o", "remount,rw", d], capture_output=True, timeout=30)
        if subprocess.run(["umount", d], capture_output=True, timeout=30).returncode != 0:
            subprocess.run(["umount", "-l", d], capture_output=True, timeout=30)  # a file still open: detach
        with contextlib.suppress(OSError):
            os.rmdir(d)


def _set_free(filler, folder, target_free):
    """Grow or shrink ``filler`` so about ``target_free`` bytes stay free on ``folder``'s file system."""
    st = os.statvfs(folder)
    free = st.f_bavail * st.f_frsize
    cur = os.path.getsize(filler) if os.path.exists(filler) else 0
    want = max(cur + free - target_free, 0)
    fd = os.open(filler, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        if want < cur:
            os.ftruncate(fd, want)
        elif want > cur:
            try:
                os.posix_fallocate(fd, cur, want - cur)
            except OSError:
                pass  # as full as it gets
    finally:
        os.close(fd)


def _random_record(project, k, rng):
    rec = project.record(k).copy()
    rec.points = IBUG68.mean_shape * rng.uniform(15, 25) + rng.uniform(20, 40, 2) + rng.normal(0, 0.5, (68, 2))
    rec.visibility = np.full(68, 2, np.uint8)
    rec.status = rng.choice(["auto", "verified"])
    return rec


def _disk_state(project_folder, n, expected, problems, tag):
    """Check every record on disk parses and equals the last acknowledged save; returns the bad count."""
    from labeler.project import Project, ProjectError

    bad = 0
    try:
        q = Project.open(project_folder)
    except ProjectError as e:
        problems.append(f"{tag}: project does not open: {e}")
        return n
    for k in range(n):
        try:
            rec = q.record(k)
        except ProjectError as e:
            bad += 1
            problems.append(f"{tag}: record {k} corrupt: {e}")
            continue
        exp = expected.get(k)
        if exp is not None and not rec.same_content(exp):
            bad += 1
            problems.append(f"{tag}: record {k} is not the last acknowledged save")
        if q.status(k) != rec.status:
            bad += 1
            problems.append(f"{tag}: index says {q.status(k)} for record {k} ({rec.status})")
    return bad


def full_disk_trials(n=240, seed=0):
    """ENOSPC at random points of saving on a 1 MiB tmpfs (see the module docstring)."""
    from labeler.project import Project, ProjectSaveError
    from labeler.recovery import RecoveryJournal

    rng = np.random.default_rng(seed)
    out = {"trials": 0, "lost_or_corrupt": 0, "failed_saves": 0, "unreported": 0, "saved": 0,
           "journal_missing": 0, "journal_failed": 0, "resaved_after_freeing": 0, "problems": []}
    data = tempfile.mkdtemp(prefix="aam-fulldisk-images-")
    try:
        with small_tmpfs() as (mnt, reason):
            if mnt is None:
                return {**out, "skipped": reason}
            _images(data)
            folder = os.path.join(mnt, "proj")
            p = Project.create(folder, images=data, template=IBUG68)
            p.lock_for_writing()
            journal = RecoveryJournal(folder)
            journal.ensure_reserve()
            filler = os.path.join(mnt, "filler")
            acked, pending = {}, {}
            for t in range(n):
                _set_free(filler, mnt, int(rng.integers(0, 14)) * 1024)
                k = int(rng.integers(0, len(p)))
                rec = _random_record(p, k, rng)
                try:
                    journal.append(rec)
                except OSError:
                    out["journal_failed"] += 1
                try:
                    p.save_record(rec, stamp=False)
                except ProjectSaveError as e:
                    out["failed_saves"] += 1
                    if "disk is full" not in str(e):
                        out["unreported"] += 1
                        out["problems"].append(f"trial {t}: unclear message {e}")
                    pending[k] = rec
                except OSError as e:  # a raw OSError would reach the user as a traceback
                    out["unreported"] += 1
                    out["problems"].append(f"trial {t}: raw {type(e).__name__}: {e}")
                    pending[k] = rec
                else:
                    out["saved"] += 1
                    acked[k] = rec
                    pending.pop(k, None)
                    journal.ensure_reserve()  # as the Label tab does after each save
                out["trials"] += 1
                out["lost_or_corrupt"] += _disk_state(folder, len(p), acked, out["problems"], f"trial {t}")
                if pending:
                    entries, damaged = journal.entries(68)
                    last = {}
                    for _, _, r in entries:
                        last[r.image] = r
                    # every edit that is not saved must be in the journal (its last intact entry)
                    out["journal_missing"] += sum(1 for k2, r in pending.items()
                                                  if last.get(p.images[k2]) is None or not last[p.images[k2]].same_content(r))
                    if damaged:
                        out["lost_or_corrupt"] += damaged
                        out["problems"].append(f"trial {t}: {damaged} torn journal line(s)")
                if t % 20 == 19 or t == n - 1:  # the user frees space and saves again
                    _set_free(filler, mnt, 400 * 1024)
                    for k2, r in list(pending.items()):
                        try:
                            p.save_record(r, stamp=False)
                        except ProjectSaveError as e:
                            out["lost_or_corrupt"] += 1
                            out["problems"].append(f"trial {t}: save after freeing space failed: {e}")
                        else:
                            acked[k2] = r
                            del pending[k2]
                            out["resaved_after_freeing"] += 1
                    if not pending:
                        journal.clear()
                        journal.ensure_reserve()
            out["lost_or_corrupt"] += _disk_state(folder, len(p), acked, out["problems"], "end")
            out["lost_or_corrupt"] += len(pending)
            journal.close()
            p.close()
    finally:
        shutil.rmtree(data, ignore_errors=True)
    out["problems"] = out["problems"][:10]
    return out


def readonly_trials(n=40, seed=0):
    """The project folder turns read-only or vanishes between edits (see the module docstring)."""
    from labeler.project import Project, ProjectSaveError

    rng = np.random.default_rng(seed)
    out = {"trials": 0, "lost_or_corrupt": 0, "unreported": 0, "readonly": 0, "vanished": 0, "problems": []}
    data = tempfile.mkdtemp(prefix="aam-ro-images-")
    _images(data)
    try:
        with small_tmpfs("4m") as (mnt, reason):
            base = mnt
            if mnt is None:
                if os.geteuid() == 0:
                    return {**out, "skipped": f"{reason}; and chmod cannot make a folder read-only for root"}
                base = tempfile.mkdtemp(prefix="aam-ro-")
            folder = os.path.join(base, "proj")
            p = Project.create(folder, images=data, template=IBUG68)
            p.lock_for_writing()
            acked = {}
            for t in range(n):
                k = int(rng.integers(0, len(p)))
                rec = _random_record(p, k, rng)
                vanish = t % 2 == 1
                if vanish:
                    os.rename(folder, folder + ".away")
                elif mnt is not None:
                    subprocess.run(["mount", "-o", "remount,ro", mnt], check=True, capture_output=True, timeout=30)
                else:
                    for d in (folder, p.annotations_dir):
                        os.chmod(d, 0o555)
                try:
                    p.save_record(rec, stamp=False)
                except ProjectSaveError as e:
                    words = "no longer exists" if vanish else "read-only"
                    if words not in str(e):
                        out["unreported"] += 1
                        out["problems"].append(f"trial {t}: unclear message {e}")
                except OSError as e:
                    out["unreported"] += 1
                    out["problems"].append(f"trial {t}: raw {type(e).__name__}: {e}")
                else:
                    out["lost_or_corrupt"] += 1
                    out["problems"].append(f"trial {t}: a save into a {'vanished' if vanish else 'read-only'} folder 'succeeded'")
                finally:
                    if vanish:
                        os.rename(folder + ".away", folder)
                    elif mnt is not None:
                        subprocess.run(["mount", "-o", "remount,rw", mnt], check=True, capture_output=True, timeout=30)
                    else:
                        for d in (folder, p.annotations_dir):
                            os.chmod(d, 0o755)
                out["vanished" if vanish else "readonly"] += 1
                out["lost_or_corrupt"] += _disk_state(folder, len(p), acked, out["problems"], f"trial {t} (while blocked)")
                try:
                    p.save_record(rec, stamp=False)  # the folder is back: saving again succeeds
                    acked[k] = rec
                except ProjectSaveError as e:
                    out["lost_or_corrupt"] += 1
                    out["problems"].append(f"trial {t}: save after the folder came back failed: {e}")
                out["trials"] += 1
            out["lost_or_corrupt"] += _disk_state(folder, len(p), acked, out["problems"], "end")
            p.close()
            if mnt is None:
                shutil.rmtree(base, ignore_errors=True)
    finally:
        shutil.rmtree(data, ignore_errors=True)
    out["problems"] = out["problems"][:10]
    return out


_HOLDER = textwrap.dedent("""
    import json, sys, time
    import numpy as np
    from aam.templates import IBUG68
    from labeler.project import Project
    p = Project.open(sys.argv[1])
    p.lock_for_writing()
    rng = np.random.default_rng(int(sys.argv[2]))
    print("locked", flush=True)
    for j in range(int(sys.argv[3])):
        rec = p.record(j % len(p)).copy()
        rec.points = IBUG68.mean_shape * 20 + 30 + rng.normal(0, 1, (68, 2))
        rec.visibility[:] = 2
        rec.status = "verified"
        p.save_record(rec, stamp=False)
        print("acked", j % len(p), json.dumps(rec.to_dict()), flush=True)
    print("done", flush=True)
    if sys.argv[4] == "hang":
        time.sleep(600)
""")


def two_instance_trials(n=40, seed=0, kill_every=4):
    """Two instances on one project (see the module docstring)."""
    from labeler.project import (ImageRecord, Project, ProjectConflictError, ProjectLockedError,
                                 ProjectReadOnlyError)

    rng = np.random.default_rng(seed)
    prng = random.Random(seed)
    out = {"trials": 0, "lost_updates": 0, "second_writer_refused": 0, "read_only_saves_refused": 0,
           "stale_locks_taken_over": 0, "conflicts_refused": 0, "problems": []}
    root = tempfile.mkdtemp(prefix="aam-two-")
    try:
        data = _images(os.path.join(root, "data"))
        folder = os.path.join(root, "proj")
        Project.create(folder, images=data, template=IBUG68)
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(x for x in (REPO, os.environ.get("PYTHONPATH")) if x))
        for t in range(n):
            out["trials"] += 1
            acked = {}
            if t % kill_every == 0:
                # the first writer is another process; it is SIGKILLed while holding the lock
                proc = subprocess.Popen([sys.executable, "-c", _HOLDER, folder, str(t), str(prng.randint(1, 6)), "hang"],
                                        stdout=subprocess.PIPE, text=True, cwd=REPO, env=env)
                lines = []
                for line in proc.stdout:
                    lines.append(line)
                    if line.startswith("done"):
                        break
                b = Project.open(folder)
                try:
                    b.lock_for_writing()
                    out["problems"].append(f"trial {t}: took the lock of a live process")
                    out["lost_updates"] += 1
                    b.close()
                except ProjectLockedError:
                    out["second_writer_refused"] += 1
                proc.send_signal(signal.SIGKILL)
                proc.wait(30)
                for line in lines:
                    if line.startswith("acked"):
                        _, k, body = line.split(" ", 2)
                        import json
                        acked[int(k)] = ImageRecord.from_dict(json.loads(body), 68)
                b = Project.open(folder)
                if b.lock_for_writing() is not None:
                    out["stale_locks_taken_over"] += 1
            else:
                a = Project.open(folder)
                a.lock_for_writing()
                b = Project.open(folder)
                try:
                    b.lock_for_writing()
                    out["problems"].append(f"trial {t}: two writers")
                    out["lost_updates"] += 1
                except ProjectLockedError:
                    out["second_writer_refused"] += 1
                ro = Project.open(folder, read_only=True)
                for _ in range(int(rng.integers(1, 5))):
                    k = int(rng.integers(0, len(a)))
                    rec = _random_record(a, k, rng)
                    a.save_record(rec, stamp=False)
                    acked[k] = rec
                    try:
                        ro.save_record(_random_record(ro, k, rng), stamp=False)
                        out["problems"].append(f"trial {t}: a read-only instance saved")
                        out["lost_updates"] += 1
                    except ProjectReadOnlyError:
                        out["read_only_saves_refused"] += 1
                a.close()
                b.lock_for_writing()  # the first window closed: now it may write
            # b writes some records; what a acknowledged on the others must still be there
            for k in rng.choice(len(b), size=int(rng.integers(0, 3)), replace=False):
                rec = _random_record(b, int(k), rng)
                b.save_record(rec, stamp=False)
                acked[int(k)] = rec
            b.close()
            # unlocked instances (scripts): the second save of a record both read is refused
            s1, s2 = Project.open(folder), Project.open(folder)
            k = int(rng.integers(0, len(s1)))
            r1, r2 = _random_record(s1, k, rng), _random_record(s2, k, rng)
            s1.save_record(r1, stamp=False)
            acked[k] = r1
            try:
                s2.save_record(r2, stamp=False)
                out["lost_updates"] += 1
                out["problems"].append(f"trial {t}: a stale instance overwrote record {k}")
                acked[k] = r2
            except ProjectConflictError:
                out["conflicts_refused"] += 1
            q = Project.open(folder)
            for k, rec in acked.items():
                if not q.record(k).same_content(rec):
                    out["lost_updates"] += 1
                    out["problems"].append(f"trial {t}: acknowledged save of record {k} lost")
    finally:
        shutil.rmtree(root, ignore_errors=True)
    out["problems"] = out["problems"][:10]
    return out
