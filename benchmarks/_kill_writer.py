"""Kill test for crash-safe saving: SIGKILL a real process that keeps saving, then check every file.

Run as a program it is the *victim*::

    python -m benchmarks._kill_writer FOLDER START [FAMILIES]

It saves version ``START``, ``START + 1``, ... of one file per family into ``FOLDER`` through the
workbench's own writers (``write_pts``, ``write_asf``, ``write_coco``, ``save_template``,
``atomic_write_json``, ``atomic_write_bytes``, ``save_image`` and, once it exists, ``save_aam``),
and after each complete round prints the version number on stdout. With ``--server FOLDER
[FAMILIES]`` it imports once and, for every ``run START`` line on stdin, forks such a saving
process and reports ``pid N``, ``ack V`` lines and ``exit N STATUS`` (faster trials).

Imported, :func:`run_kill_trials` is the *killer* used by ``tests/test_atomic_kill.py`` (a few
dozen trials) and ``benchmarks/robustness.py`` (hundreds): it starts the victim, waits a random
time, sends ``SIGKILL``, and checks that every file still parses with its reader and is byte for
byte (``.aam``: array for array) either the version it held before the round that was cut short
or the version that round was writing.
"""

import os
import random
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

#: Families written by default; "aam" is added when aam.model_io exists.
BASE_FAMILIES = ("pts", "asf", "coco", "template", "manifest", "blob", "image")
#: Written through labeler.project (a record and the index per save) and labeler.recovery (an
#: fsynced journal line per edit); added when those modules exist.
LABELER_FAMILIES = ("project", "journal")
FILE_NAMES = {"pts": "shape.pts", "asf": "shape.asf", "coco": "faces.json", "template": "scheme.json",
              "manifest": "project.json", "blob": "arrays.bin", "image": "face.png", "aam": "model.aam",
              "project": "proj", "journal": os.path.join("proj", "recovery.jsonl")}
# File sizes: a few MB widens the window in which a kill lands mid-write. AAM_KILL_SCALE (read by
# the victim and the checker alike; the killer passes it on) shrinks them for quick CI runs.
BLOB_BYTES = 3_000_000
COCO_FACES = 120
MANIFEST_IMAGES = 3000


def _scaled(n):
    return max(int(n * float(os.environ.get("AAM_KILL_SCALE", "1"))), 1)


def have_model_io():
    """True when ``aam.model_io`` (``save_aam``/``load_aam``) can be imported."""
    try:
        from aam import model_io  # noqa: F401
    except ImportError:
        return False
    return hasattr(model_io, "save_aam") and hasattr(model_io, "load_aam")


def have_labeler():
    """True when ``labeler.project`` and ``labeler.recovery`` can be imported."""
    try:
        from labeler import project, recovery  # noqa: F401
    except ImportError:
        return False
    return True


def default_families():
    """The families to test in this checkout."""
    return BASE_FAMILIES + (("aam",) if have_model_io() else ()) + (LABELER_FAMILIES if have_labeler() else ())


# ------------------------------------------------------------------ labelling project + journal
_LABELER = {}


def ensure_project(folder):
    """Create ``folder/proj``: one image and an iBUG-68 project (once)."""
    from aam.imageio import save_image
    from labeler.project import Project

    proj = os.path.join(folder, "proj")
    if not os.path.exists(os.path.join(proj, "project.json")):
        os.makedirs(os.path.join(proj, "images"), exist_ok=True)
        save_image(os.path.join(proj, "images", "face.png"), np.full((480, 640, 3), 120, np.uint8))
        Project.create(proj, template="ibug68")
    return proj


def _labeler(folder):
    """The victim's open project and journal (kept across rounds, as the editor keeps them)."""
    if folder not in _LABELER:
        from labeler.project import Project
        from labeler.recovery import RecoveryJournal

        proj = ensure_project(folder)
        _LABELER[folder] = (Project.open(proj), RecoveryJournal(proj))
    return _LABELER[folder]


def _record_points(v):
    """Version ``v`` of image 0's points as the project stores them (4 decimals)."""
    return np.array([[round(x, 4), round(y, 4)] for x, y in _shape(v).tolist()])


# ------------------------------------------------------------------------- version contents
def _shape(v, n=68):
    """A deterministic 68-point shape that differs for every version ``v``."""
    rng = np.random.default_rng(v)
    return rng.uniform(0, 400, size=(n, 2)).round(3) + v * 1e-3


def _coco(v):
    from aam.landmarks import CocoAnnotation, CocoKeypoints, coco_skeleton
    from aam.templates import IBUG68

    anns = []
    for k in range(_scaled(COCO_FACES)):
        s = _shape(v * 1000 + k)
        vis = np.full(68, 2, dtype=np.uint8)
        vis[k % 68] = 1
        anns.append(CocoAnnotation(f"img_{k:05d}.jpg", 640, 480, s, vis, image_id=k + 1))
    return CocoKeypoints(list(IBUG68.point_names), coco_skeleton(IBUG68), anns)


def _template(v):
    from aam.templates import IBUG68, template_from_dict

    d = IBUG68.to_dict()
    d["name"] = f"scheme-v{v}"
    d["mean_shape"] = (np.asarray(d["mean_shape"]) * (1 + (v % 97) * 1e-3)).round(6).tolist()
    return template_from_dict(d)


def _manifest(v):
    return {"format": "aam-workbench-project", "version": 1, "revision": v,
            "images": [{"file": f"images/img_{k:05d}.jpg", "labelled": (k + v) % 3 == 0,
                        "annotation": f"labels/img_{k:05d}.pts"} for k in range(_scaled(MANIFEST_IMAGES))]}


def _image(v):
    rng = np.random.default_rng(v)
    return rng.integers(0, 256, size=(96, 128, 3), dtype=np.uint8)


_AAM_BASE = None
_AAM_BASE_REF = None


def write_version(family, folder, v):
    """Save version ``v`` of ``family`` into ``folder`` with the workbench's writer for it."""
    from aam import atomic, imageio, landmarks, templates

    path = os.path.join(folder, FILE_NAMES[family])
    if family == "pts":
        landmarks.write_pts(path, _shape(v))
    elif family == "asf":
        from aam.templates import IBUG68

        landmarks.write_asf(path, _shape(v), 640, 480, template=IBUG68, host_image="face.jpg")
    elif family == "coco":
        landmarks.write_coco(path, _coco(v))
    elif family == "template":
        templates.save_template(_template(v), path)
    elif family == "manifest":
        atomic.atomic_write_json(path, _manifest(v))
    elif family == "blob":
        atomic.atomic_write_bytes(path, _blob(v))
    elif family == "image":
        imageio.save_image(path, _image(v))
    elif family == "aam":
        from aam.model_io import save_aam

        save_aam(_aam_for_version(folder, v), path)
    elif family == "project":
        project, _ = _labeler(folder)
        project.set_points(0, _record_points(v), status="verified")
    elif family == "journal":
        project, journal = _labeler(folder)
        rec = project.record(0).copy()
        rec.points = _record_points(v)
        rec.visibility = np.full(len(rec.points), 2, np.uint8)
        journal.append(rec)
    else:
        raise ValueError(f"unknown family {family!r}")


def _blob(v):
    return v.to_bytes(8, "little") + np.random.default_rng(v).bytes(_scaled(BLOB_BYTES))


# ----------------------------------------------------------------------------- .aam support
def _aam_for_version(folder, v):
    """The seed model of ``folder`` (``seed.aam``) with its reference shape shifted by ``v`` pixels / 1000."""
    global _AAM_BASE, _AAM_BASE_REF
    from aam.model_io import load_aam

    if _AAM_BASE is None:
        _AAM_BASE = load_aam(os.path.join(folder, "seed.aam"))
        _AAM_BASE_REF = np.array(_AAM_BASE.reference_shape, dtype=np.float64, copy=True)
    _set_reference(_AAM_BASE, _AAM_BASE_REF + v * 1e-3)
    return _AAM_BASE


def _set_reference(model, ref):
    """Put ``ref`` into the model's reference shape in place (works for a property or attribute)."""
    cur = model.reference_shape
    if isinstance(cur, np.ndarray) and cur.flags.writeable:
        cur[...] = ref
    else:
        model.reference_shape = ref


def make_seed_aam(folder):
    """Train a tiny real AAM on synthetic faces and save it as ``folder/seed.aam`` (needs aam.training)."""
    from aam.model_io import save_aam
    from aam.templates import IBUG68
    from aam.training import train_aam

    rng = np.random.default_rng(0)
    images, shapes = [], []
    ms = np.asarray(IBUG68.mean_shape)
    for i in range(6):
        img = np.full((160, 160, 3), 90, dtype=np.uint8)
        s = ms * (60 + rng.uniform(-4, 4)) + 80 + rng.normal(0, 1.0, ms.shape)
        for (x, y) in s.astype(int):
            img[max(y - 1, 0):y + 2, max(x - 1, 0):x + 2] = 200
        img = (img + rng.integers(0, 20, img.shape)).clip(0, 255).astype(np.uint8)
        images.append(img)
        shapes.append(s)
    model = train_aam(images, shapes, IBUG68, diagonal=60, scales=(1.0,), n_shape=(4,), n_appearance=(4,))
    save_aam(model, os.path.join(folder, "seed.aam"))


# -------------------------------------------------------------------------- reading back
def read_back(family, path):
    """Parse ``path`` with the workbench reader of ``family``; raises on anything malformed."""
    from aam import imageio, landmarks, templates

    if family == "pts":
        return landmarks.read_pts(path, 68)
    if family == "asf":
        return landmarks.read_asf(path, 68)
    if family == "coco":
        return landmarks.read_coco(path, 68)
    if family == "template":
        return templates.load_template(path)
    if family == "manifest":
        import json

        with open(path, encoding="utf-8") as f:
            return json.load(f)
    if family == "blob":
        with open(path, "rb") as f:
            return f.read()
    if family == "image":
        return imageio.load_image(path)
    if family == "aam":
        from aam.model_io import load_aam

        return load_aam(path)
    if family == "project":
        from labeler.project import Project

        return Project.open(path).record(0)
    if family == "journal":
        from labeler.recovery import RecoveryJournal

        entries, _ = RecoveryJournal(os.path.dirname(path)).entries(68)
        return entries
    raise ValueError(family)


class Expected:
    """Reference bytes of each (family, version), made by the same writers in a scratch folder."""

    def __init__(self, seed_folder=None):
        self._cache = {}
        self._scratch = tempfile.mkdtemp(prefix="aam-kill-expected-")
        if seed_folder is not None and os.path.exists(os.path.join(seed_folder, "seed.aam")):
            import shutil

            shutil.copy(os.path.join(seed_folder, "seed.aam"), self._scratch)

    def close(self):
        """Remove the scratch folder (each run made one; left behind they piled up in /tmp)."""
        import shutil

        shutil.rmtree(self._scratch, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def bytes(self, family, v):
        key = (family, v)
        if key not in self._cache:
            write_version(family, self._scratch, v)
            with open(os.path.join(self._scratch, FILE_NAMES[family]), "rb") as f:
                self._cache[key] = f.read()
            if len(self._cache) > 64:
                self._cache.pop(next(iter(self._cache)))
        return self._cache[key]

    def matches(self, family, path, v):
        """True when the file at ``path`` is version ``v`` of ``family``."""
        if family == "aam":
            return _same_aam(read_back("aam", path), _aam_for_version(self._scratch, v))
        if family == "project":
            return bool(np.array_equal(read_back("project", path).points, _record_points(v)))
        if family == "journal":  # the newest intact line is version v (a torn tail is skipped)
            entries = read_back("journal", path)
            return bool(entries) and bool(np.array_equal(entries[-1][2].points, _record_points(v)))
        with open(path, "rb") as f:
            return f.read() == self.bytes(family, v)


def _same_aam(a, b):
    """Two models are the same version when every array attribute they share is equal."""
    ra, rb = np.asarray(a.reference_shape), np.asarray(b.reference_shape)
    return ra.shape == rb.shape and bool(np.array_equal(ra, rb))


# ---------------------------------------------------------------------------- the killer
def _spawn(folder, start, families):
    env = dict(os.environ)
    env["PYTHONPATH"] = REPO + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.Popen([sys.executable, "-m", "benchmarks._kill_writer", folder, str(start), ",".join(families)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=REPO, env=env)


def verify_folder(folder, families, expected, held, acked, start):
    """Check each family's file after a kill.

    A file must parse with its reader and be version ``acked`` or ``acked + 1`` (the round the
    kill cut short); when no round was acknowledged it must be the version it ``held`` before
    or ``start``.

    Returns
    -------
    (dict, list)
        The version found per family, and a description of each file that failed.
    """
    found, problems = {}, []
    for fam in families:
        path = os.path.join(folder, FILE_NAMES[fam])
        candidates = (acked, acked + 1) if acked is not None else (held[fam], start)
        try:
            read_back(fam, path)
            v = next((c for c in candidates if expected.matches(fam, path, c)), None)
        except Exception as e:  # noqa: BLE001 - any failure to read back is data loss
            problems.append(f"{fam}: does not parse: {type(e).__name__}: {e}")
            continue
        if v is None:
            problems.append(f"{fam}: is neither version {candidates[0]} nor {candidates[1]}")
            continue
        found[fam] = v
    return found, problems


def run_kill_trials(n_trials, folder=None, seed=0, families=None, max_delay_s=None, progress=None, fresh=False):
    """SIGKILL a saving process ``n_trials`` times and check every file after each kill.

    Parameters
    ----------
    n_trials : int
        Number of kills.
    folder : str, optional
        Where the files live (a fresh temporary folder by default).
    seed : int
        Seeds the random kill moments.
    families : sequence of str, optional
        Default :func:`default_families`.
    max_delay_s : float, optional
        Cap on the random delay; by default each kill lands uniformly within 1.2 times the
        measured length of a saving round, after 0 to 2 complete rounds.
    progress : callable, optional
        ``progress(done, total, message)``.
    fresh : bool
        Start a new interpreter for every trial. By default one server process imports
        everything once and ``fork``s a new saving process per trial (same writers, same
        kill, several times faster on a busy machine).

    Returns
    -------
    dict
        ``trials``, ``lost_or_corrupt`` (files that did not parse or were neither version),
        ``problems`` (their descriptions), ``versions_written`` (complete rounds over all trials),
        ``torn_rounds`` (kills that left files at different versions, i.e. landed mid-round),
        ``stale_temp_files`` (temp files a kill left behind; removed after counting),
        ``families``, ``mode``.
    """
    families = tuple(families or default_families())
    folder = folder or tempfile.mkdtemp(prefix="aam-kill-")
    os.makedirs(folder, exist_ok=True)
    if "aam" in families and not os.path.exists(os.path.join(folder, "seed.aam")):
        make_seed_aam(folder)
    if set(LABELER_FAMILIES) & set(families):
        ensure_project(folder)
    expected = Expected(folder)
    rng = random.Random(seed)
    round_s = [0.2]  # running estimate of one saving round, so kills spread over a round on any machine
    for fam in families:  # version 0 of everything, written by us, before the first kill
        write_version(fam, folder, 0)
    held = {fam: 0 for fam in families}
    start = 1
    out = {"trials": 0, "lost_or_corrupt": 0, "problems": [], "versions_written": 0, "torn_rounds": 0,
           "stale_temp_files": 0, "families": list(families), "mode": "fresh" if fresh else "fork"}
    server = None if fresh else _Server(folder, families)
    try:
        for t in range(n_trials):
            victim = _FreshVictim(folder, start, families) if fresh else server.victim(start)
            try:
                acks, failure = victim.kill_at_random(rng, round_s, max_delay_s)
            finally:
                victim.close()
            if failure:
                out["problems"].append(f"trial {t}: {failure}")
                out["lost_or_corrupt"] += 1
            acked = acks[-1] if acks else None
            out["versions_written"] += len(acks)
            found, problems = verify_folder(folder, families, expected, held, acked, start)
            out["lost_or_corrupt"] += len(problems)
            out["problems"] += [f"trial {t}: {p}" for p in problems]
            held.update(found)
            if len(set(found.values())) > 1:
                out["torn_rounds"] += 1
            for dirpath, _, names in os.walk(folder):
                for name in names:
                    if name.endswith(".tmp"):
                        out["stale_temp_files"] += 1
                        os.unlink(os.path.join(dirpath, name))
            start = (acked + 2) if acked is not None else start + 1
            out["trials"] += 1
            if progress is not None:
                progress(t + 1, n_trials, f"kill {t + 1}/{n_trials}: {out['lost_or_corrupt']} lost or corrupt")
    finally:
        expected.close()
        if server is not None:
            server.close()
    return out


def _kill_schedule(rng, round_s, max_delay_s, wait_ack):
    """Let 0-2 rounds complete (``wait_ack()`` blocks for one), then sleep into the next one."""
    t0 = time.perf_counter()
    n = rng.randint(0, 2)
    for _ in range(n):
        if not wait_ack():
            return
    if n:
        round_s[0] = 0.7 * round_s[0] + 0.3 * (time.perf_counter() - t0) / n
    cap = 1.2 * round_s[0]
    time.sleep(rng.uniform(0, min(max_delay_s, cap) if max_delay_s else cap))


class _FreshVictim:
    """A new interpreter running :func:`main` (imports included in its start-up)."""

    def __init__(self, folder, start, families):
        self.proc = _spawn(folder, start, families)
        self.lines = []

    def kill_at_random(self, rng, round_s, max_delay_s):
        proc = self.proc
        line = proc.stdout.readline()
        if line.strip() != b"ready":
            err = proc.stderr.read().decode(errors="replace")
            raise RuntimeError(f"kill writer did not start: {line!r} {err[-2000:]}")

        def wait_ack():
            ln = proc.stdout.readline()
            self.lines.append(ln)
            return ln.endswith(b"\n")

        try:
            _kill_schedule(rng, round_s, max_delay_s, wait_ack)
            proc.send_signal(signal.SIGKILL)
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.wait()
        failure = None
        if proc.returncode != -signal.SIGKILL:
            failure = (f"writer exited with {proc.returncode} before the kill: "
                       f"{proc.stderr.read().decode(errors='replace')[-1500:]}")
        rest = (b"".join(self.lines) + proc.stdout.read()).decode(errors="replace").split("\n")
        # Only newline-terminated lines are complete acknowledgements.
        return [int(x) for x in rest[:-1] if x.strip().isdigit()], failure

    def close(self):
        self.proc.stdout.close()
        self.proc.stderr.close()


class _Server:
    """One interpreter that imports once and forks a saving child per trial (``--server`` mode)."""

    def __init__(self, folder, families):
        env = dict(os.environ)
        env["PYTHONPATH"] = REPO + os.pathsep + env.get("PYTHONPATH", "")
        self.proc = subprocess.Popen([sys.executable, "-m", "benchmarks._kill_writer", "--server", folder,
                                      ",".join(families)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, cwd=REPO, env=env)
        line = self.proc.stdout.readline()
        if line.strip() != b"ready-server":
            self.proc.kill()
            raise RuntimeError(f"kill server did not start: {line!r} {self.proc.stderr.read().decode(errors='replace')[-2000:]}")

    def victim(self, start):
        self.proc.stdin.write(f"run {start}\n".encode())
        self.proc.stdin.flush()
        return _ForkedVictim(self.proc)

    def close(self):
        try:
            self.proc.stdin.close()
        except OSError:
            pass
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.proc.stdout.close()
        self.proc.stderr.close()


class _ForkedVictim:
    """The forked child of :class:`_Server`: lines ``pid N``, ``ack V``..., then ``exit N STATUS``."""

    def __init__(self, proc):
        self.proc = proc
        self.pid = None
        self.acks = []
        self.status = None

    def _event(self):
        ln = self.proc.stdout.readline()
        if not ln:
            raise RuntimeError(f"kill server died: {self.proc.stderr.read().decode(errors='replace')[-2000:]}")
        kind, *rest = ln.decode().split()
        if kind == "pid":
            self.pid = int(rest[0])
        elif kind == "ack":
            self.acks.append(int(rest[0]))
        elif kind == "exit":
            self.status = int(rest[1])
        return kind

    def kill_at_random(self, rng, round_s, max_delay_s):
        while self.pid is None or "ready" not in getattr(self, "_seen", ()):
            kind = self._event()
            self._seen = getattr(self, "_seen", set()) | {kind}
            if kind == "exit":
                return self.acks, f"writer exited with status {self.status} before the kill"

        def wait_ack():
            n = len(self.acks)
            while len(self.acks) == n:
                if self._event() == "exit":
                    return False
            return True

        _kill_schedule(rng, round_s, max_delay_s, wait_ack)
        if self.status is None:
            try:
                os.kill(self.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        while self.status is None:
            self._event()
        failure = None
        if not (os.WIFSIGNALED(self.status) and os.WTERMSIG(self.status) == signal.SIGKILL):
            failure = f"writer exited with status {self.status} before the kill"
        return self.acks, failure

    def close(self):
        pass


# ---------------------------------------------------------------------------- the victim
def _write_forever(folder, families, start, say):
    v = start
    parent = os.getppid()
    while v < start + 100_000 and os.getppid() == parent:  # stop if the killer itself died
        for fam in families:
            write_version(fam, folder, v)
        say(v)
        v += 1


def _server(folder, families):
    """Fork a saving child for every ``run START`` line on stdin; report its pid, acks and exit status."""
    if "aam" in families:
        _aam_for_version(folder, 0)
    from aam import atomic, imageio, landmarks, templates  # noqa: F401

    def emit(text):
        os.write(1, (text + "\n").encode())  # unbuffered: a fork must not duplicate pending output

    emit("ready-server")
    for line in sys.stdin:
        if not line.startswith("run "):
            continue
        start = int(line.split()[1])
        pid = os.fork()
        if pid == 0:  # the victim
            try:
                emit("ready")
                _write_forever(folder, families, start, lambda v: emit(f"ack {v}"))
            finally:
                os._exit(3)
        emit(f"pid {pid}")
        _, status = os.waitpid(pid, 0)
        emit(f"exit {pid} {status}")


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--server":
        families = argv[2].split(",") if len(argv) > 2 and argv[2] else list(default_families())
        _server(argv[1], families)
        return
    folder, start = argv[0], int(argv[1])
    families = argv[2].split(",") if len(argv) > 2 and argv[2] else list(default_families())
    if "aam" in families:
        _aam_for_version(folder, start)  # load the seed before announcing readiness
    # Warm the writers' imports so the kill window covers saving, not importing.
    from aam import atomic, imageio, landmarks, templates  # noqa: F401

    print("ready", flush=True)
    _write_forever(folder, families, start, lambda v: print(v, flush=True))


if __name__ == "__main__":
    main()
