"""Labelling projects on disk (no Qt): a folder of images, a template and one annotation file per image.

Layout::

    project_folder/
        project.json            format version, template (embedded), image list (relative paths)
        annotations/
            _index.json         cache of status/tag/file stamp per image (fast open, rebuilt if lost)
            <name>.<hash>.json  one record per image: points, visibility, status, tag, locks, stamp
            <name>.<hash>.faceN.json            face N of a group photo (N >= 2)
            <record name>.<time>.removed        a removed face's record, kept (Project.remove_face)
            _removing.json      only while a face is being removed (finished at the next open after a crash)
        recovery.jsonl          unsaved edits journal (see :mod:`labeler.recovery`)
        .aam-workbench.lock     who writes the project now (one writer at a time, see :class:`ProjectLock`)
        *.jpg ...               the images (anywhere inside the image root, never outside)

The image root is the project folder itself, or a folder elsewhere (``image_root`` in
``project.json``, stored relative to the project when possible and absolute as a fallback) so a
project can live beside a read-only dataset. Image files are never written. A root that is
missing or moved is reported (:attr:`Project.root_missing`) and can be pointed at its new place
with :meth:`Project.relocate_images`.

Saving never damages what is on disk: a full disk, a folder that turned read-only or vanished
raise :class:`ProjectSaveError` naming the file and the cause, the previous version stays, and
saving again after the cause is fixed succeeds. A record changed on disk by another program
since this one read it is not overwritten (:class:`ProjectConflictError`).

Opening reads ``project.json`` and the index only; records are read when first asked for and
images are never decoded, so a project of thousands of images opens quickly. Every write is
atomic (:mod:`aam.atomic`): a crash leaves either the old or the new file.

Examples
--------
>>> p = Project.create("/tmp/faces", template="imm73")            # doctest: +SKIP
>>> rec = p.record(0); rec.points[:] = shape; rec.status = "verified"
>>> p.save_record(rec)                                              # doctest: +SKIP
>>> p.verified_items()                                              # doctest: +SKIP
[('/tmp/faces/01_01.jpg', array(...))]
"""

import contextlib
import errno
import hashlib
import json
import math
import os
import socket
import time
from dataclasses import dataclass, field

import numpy as np

from aam.atomic import atomic_write_json, atomic_write_text
from aam.errors import ImageLoadError, LandmarkFileError, ProjectError, TemplateError, file_error
from aam.imageio import is_image_file
from aam.safe_read import read_limited_text
from aam.templates import Template, get_template, template_from_dict
from animator.rig.actions import ACTIONS

PROJECT_FILE = "project.json"
ANNOTATIONS_DIR = "annotations"
INDEX_FILE = "_index.json"
FORMAT_NAME = "aam-workbench-project"
FORMAT_VERSION = 1
#: the recovery journal of unsaved edits in a project folder (:mod:`labeler.recovery`)
JOURNAL_FILE = "recovery.jsonl"
MAX_MANIFEST_BYTES = 64_000_000
MAX_RECORD_BYTES = 4_000_000
MAX_IMAGES = 1_000_000

#: Inside :meth:`Project.batch_saves`: seconds between two index writes (at least), and the most of
#: the time spent writing the index (each write is proportional to the project's size)
INDEX_BATCH_SECONDS = 2.0
INDEX_BATCH_SHARE = 0.05
#: most faces one image may hold (a crowd photo); each face is its own record
MAX_FACES = 256

LOCK_FILE = ".aam-workbench.lock"
#: in ``annotations/``: the face removal in progress (see :meth:`Project.remove_face`)
REMOVAL_FILE = "_removing.json"
REMOVAL_FORMAT = "aam-workbench-face-removal"
#: a removed face's record is kept in ``annotations/`` under its own name plus a time and this suffix
REMOVED_SUFFIX = ".removed"

STATUSES = ("unlabelled", "auto", "verified")
#: Basic-action ids of the animator's expression database (paper section 3.1).
ACTION_TAGS = ACTIONS


class ProjectSaveError(ProjectError):
    """A project file could not be written (disk full, read-only or vanished folder, ...).

    The previous version of the file is intact; the caller keeps the edits (in memory and in the
    recovery journal) and can save again once the cause is fixed.
    """


class ProjectReadOnlyError(ProjectError):
    """The project was opened read-only (another window writes it, or its folder is not writable)."""


class ProjectLockedError(ProjectError):
    """Another workbench window (or process) holds the project's write lock.

    Attributes
    ----------
    holder : dict
        ``pid``, ``host`` and ``since`` of the holder, as far as known.
    """

    def __init__(self, message, holder=None):
        super().__init__(message)
        self.holder = dict(holder or {})


class ProjectConflictError(ProjectError):
    """A record changed on disk (another program wrote it) since this project read it."""


_WRITE_CAUSES = {
    errno.ENOSPC: "the disk is full",
    errno.EDQUOT: "the disk quota is exceeded",
    errno.EROFS: "the folder is on a read-only file system",
    errno.EACCES: "no permission to write there (the folder is read-only)",
    errno.EPERM: "the operation is not permitted (the folder is read-only or protected)",
    errno.ENOENT: "the folder no longer exists (moved, deleted or an unplugged drive)",
    errno.EIO: "an input/output error (failing disk or lost network share)",
}


def save_error(path, exc):
    """A :class:`ProjectSaveError` for an ``OSError`` raised while writing ``path``."""
    cause = _WRITE_CAUSES.get(exc.errno, exc.strerror or str(exc))
    return ProjectSaveError(f"{path}: cannot save: {cause} [{errno.errorcode.get(exc.errno, exc.errno)}]. "
                            "The previous version on disk is intact and your edits are kept; "
                            "fix the cause and save again.")


def _pid_alive(pid):
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # it exists, it belongs to someone else
    return True


class ProjectLock:
    """The write lock of one project folder: at most one writer, a clear message for the others.

    An advisory ``flock`` on ``.aam-workbench.lock`` (held for as long as the project is open; the
    kernel drops it when the process dies, so a crashed window never blocks the next one). The
    file also records who holds it (pid, host, time) for the message. Where ``flock`` is not
    available (some network shares) the recorded pid decides: a holder process that no longer
    runs on this host is a stale lock and is taken over.
    """

    def __init__(self, folder):
        self.folder = os.path.abspath(os.fspath(folder))
        self.path = os.path.join(self.folder, LOCK_FILE)
        self._fd = None
        self.took_over_from = None

    @property
    def held(self):
        """True while this object holds the lock."""
        return self._fd is not None

    def holder(self):
        """``{'pid', 'host', 'since'}`` recorded in the lock file, or ``None``."""
        try:
            with open(self.path, "rb") as f:
                raw = f.read(4096)
        except OSError:
            return None
        try:
            d = json.loads(raw.decode("utf-8")) if raw.strip() else None
        except (UnicodeDecodeError, json.JSONDecodeError):
            return None
        return d if isinstance(d, dict) else None

    @staticmethod
    def describe(h):
        """Who holds a lock, in words."""
        if not h:
            return "another workbench window"
        since = time.strftime("%Y-%m-%d %H:%M", time.localtime(h["since"])) if isinstance(h.get("since"), (int, float)) else "?"
        return f"process {h.get('pid')} on {h.get('host')} (since {since})"

    def acquire(self, take_over=False):
        """Take the lock.

        Parameters
        ----------
        take_over : bool
            Where only the recorded pid can tell (no ``flock``), take a lock recorded by another
            host (the user confirmed that session is gone).

        Raises
        ------
        ProjectLockedError
            Another live window or process holds it.
        ProjectReadOnlyError
            The folder is not writable (the project can only be opened read-only).
        """
        if self._fd is not None:
            return self.took_over_from
        try:
            # read-only descriptor: flock does not need write access, and a file held open for
            # writing would stop the system from remounting the disk read-only
            fd = os.open(self.path, os.O_RDONLY | os.O_CREAT, 0o644)
        except OSError as e:
            raise ProjectReadOnlyError(f"{self.folder}: the project folder is not writable "
                                       f"({_WRITE_CAUSES.get(e.errno, e.strerror)}); open it read-only") from None
        try:
            import fcntl
        except ImportError:
            fcntl = None
        flocked = False
        if fcntl is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                flocked = True
            except BlockingIOError:
                h = self.holder()
                os.close(fd)
                raise ProjectLockedError(
                    f"{self.folder}: this project is open for writing in {self.describe(h)}. "
                    "Open it read-only, or close the other window first.", h) from None
            except OSError as e:
                if e.errno not in (errno.ENOLCK, errno.EOPNOTSUPP, errno.EINVAL):
                    os.close(fd)
                    raise save_error(self.path, e) from None
        prev = self.holder()
        if not flocked and prev and prev.get("token") != id(self):
            same_host = prev.get("host") == socket.gethostname()
            if (same_host and _pid_alive(prev.get("pid"))) or (not same_host and not take_over):
                os.close(fd)
                raise ProjectLockedError(
                    f"{self.folder}: this project is open for writing in {self.describe(prev)}. Open it read-only"
                    + ("" if same_host else ", or take the lock over if that session is gone") + ".", prev)
        self.took_over_from = prev if prev else None
        info = {"pid": os.getpid(), "host": socket.gethostname(), "since": time.time(), "token": id(self)}
        self._note(json.dumps(info).encode())
        self._fd = fd
        return self.took_over_from

    def _note(self, data):
        try:
            w = os.open(self.path, os.O_WRONLY | os.O_TRUNC)
        except OSError:
            return  # the lock itself is held; only the note for other windows is missing
        try:
            os.write(w, data)
        except OSError:
            pass  # disk full: an empty note, the lock still holds
        finally:
            os.close(w)

    def release(self):
        """Give the lock back (the file stays: unlinking it would let two writers lock two inodes)."""
        if self._fd is None:
            return
        self._note(b"")
        os.close(self._fd)  # closing drops the flock
        self._fd = None


def _no_constants(c):
    raise ValueError(f"{c} is not allowed")


def _read_json(path, limit, cls=ProjectError):
    text = read_limited_text(path, limit, cls, "file")
    try:
        return json.loads(text, parse_constant=_no_constants)
    except (json.JSONDecodeError, ValueError, RecursionError) as e:
        raise file_error(cls, path, f"not valid JSON ({type(e).__name__}: {str(e)[:200]})") from None


def quick_hash(path, chunk=65536):
    """A cheap content fingerprint: SHA-1 of the size and the first and last ``chunk`` bytes."""
    h = hashlib.sha1()
    size = os.path.getsize(path)
    h.update(str(size).encode())
    with open(path, "rb") as f:
        h.update(f.read(chunk))
        if size > chunk:
            f.seek(max(size - chunk, chunk))
            h.update(f.read(chunk))
    return h.hexdigest()[:16]


def file_stamp(path):
    """``{'size', 'mtime', 'hash'}`` of a file, used to notice images changed on disk."""
    st = os.stat(path)
    return {"size": int(st.st_size), "mtime": float(st.st_mtime), "hash": quick_hash(path)}


def image_size(path):
    """``(width, height)`` from the image header, without decoding the pixels."""
    import struct

    from PIL import Image, UnidentifiedImageError  # Pillow reads only the header here

    try:
        with Image.open(path) as im:
            w, h = im.size
            try:
                orient = im.getexif().get(0x0112, 1)
            except (OSError, ValueError, SyntaxError, struct.error):
                orient = 1  # Pillow cannot parse the EXIF block: no orientation to apply
    except FileNotFoundError:
        raise file_error(ImageLoadError, path, "no such image file") from None
    except UnidentifiedImageError:
        raise file_error(ImageLoadError, path, "not an image, or an unsupported image format") from None
    except (Image.DecompressionBombError, OSError, ValueError, SyntaxError, MemoryError) as e:
        # the errors Pillow raises for unreadable headers, as aam.imageio.load_image handles them
        raise file_error(ImageLoadError, path, f"cannot read the image header ({e})") from None
    # EXIF orientations 5-8 swap the axes; load_image applies them, so the size must too.
    return (h, w) if orient in (5, 6, 7, 8) else (w, h)


def check_relative_path(folder, rel, what="image"):
    """Validate a project-relative path and return its absolute form.

    Raises
    ------
    ProjectError
        Absolute paths, ``..`` components, empty names, NUL bytes, or a path that resolves
        (through symbolic links) outside the project folder.
    """
    if not isinstance(rel, str) or not rel or "\x00" in rel:
        raise ProjectError(f"{folder}: bad {what} path {rel!r}")
    norm = rel.replace("\\", "/")
    if norm.startswith("/") or os.path.isabs(rel) or (len(norm) > 1 and norm[1] == ":"):
        raise ProjectError(f"{folder}: {what} path {rel!r} is absolute; project paths must be relative")
    parts = norm.split("/")
    if any(p in ("..",) for p in parts):
        raise ProjectError(f"{folder}: {what} path {rel!r} escapes the project folder ('..')")
    if any(p == "" for p in parts):
        raise ProjectError(f"{folder}: {what} path {rel!r} has an empty component")
    root = os.path.realpath(folder)
    full = os.path.join(root, *parts)
    real = os.path.realpath(full)
    if real != root and not real.startswith(root + os.sep):
        raise ProjectError(f"{folder}: {what} path {rel!r} resolves outside the project folder (symbolic link?)")
    return full


def _rel_of(folder, path):
    root = os.path.realpath(folder)
    real = os.path.realpath(path)
    if not real.startswith(root + os.sep):
        raise ProjectError(f"{path}: the image is not inside the project's image folder {folder}")
    return os.path.relpath(real, root).replace(os.sep, "/")


def _writable_folder(folder):
    """True when files can be created in ``folder`` (tries it: permission bits lie to root and on shares)."""
    try:
        fd, p = __import__("tempfile").mkstemp(prefix=".aam-write-test.", dir=folder)
    except OSError:
        return False
    os.close(fd)
    os.unlink(p)
    return True


def _fsync_dir(folder):
    """Make renames and unlinks in ``folder`` durable (where the platform lets a folder be opened)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some file systems cannot fsync a folder; the rename itself is still atomic
    finally:
        os.close(fd)


def record_filename(rel, face=1):
    """Annotation file name of an image's face: readable stem plus a hash of the relative path (no
    clashes); face 1 keeps the single-face name, so old projects load unchanged."""
    stem = "".join(c if (c.isalnum() or c in "-_.") else "_" for c in rel.replace("/", "__"))[-80:]
    extra = "" if face == 1 else f".face{int(face)}"
    return f"{stem}.{hashlib.sha1(rel.encode('utf-8')).hexdigest()[:10]}{extra}.json"


def _ck(rel, face):
    """Cache key of a face: the path for face 1 (as before faces existed), ``(path, face)`` after."""
    return rel if face == 1 else (rel, int(face))


def renumber_face_keys(d, rel, face, n):
    """Renumber a dict keyed by face key (``rel``, ``rel#2`` ...) after face ``face`` of ``n`` of
    image ``rel`` was removed: its entry is popped (and returned, ``None`` when absent), the later
    faces' entries move down one number; other keys are left alone."""
    def key(f):
        return rel if f == 1 else f"{rel}#{f}"

    gone = d.pop(key(face), None)
    for f in range(face + 1, n + 1):
        if key(f) in d:
            d[key(f - 1)] = d.pop(key(f))
    return gone


def face_status(statuses):
    """The status of an image from its faces' statuses: verified when every face is."""
    statuses = list(statuses)
    if all(s == "verified" for s in statuses):
        return "verified"
    return "auto" if any(s != "unlabelled" for s in statuses) else "unlabelled"


# --------------------------------------------------------------------------------------- records
@dataclass
class ImageRecord:
    """Annotation of one image.

    Attributes
    ----------
    image : str
        Path relative to the project folder, ``/``-separated.
    points : ndarray
        ``(N, 2)`` float64 0-based pixels; NaN rows are unlabelled points.
    visibility : ndarray
        ``(N,)`` uint8, COCO convention: 0 not labelled, 1 occluded, 2 visible.
    status : str
        ``'unlabelled'``, ``'auto'`` (placed by the program, not checked) or ``'verified'``.
    action : str or None
        Basic-action tag (one of :data:`ACTION_TAGS`) for the expression database.
    locked : ndarray
        ``(N,)`` bool; locked points stay where the user put them when the model re-places.
    size : tuple or None
        ``(width, height)`` of the image when it was annotated.
    stamp : dict or None
        :func:`file_stamp` of the image when it was annotated.
    face : int
        Which face of the image (1-based; an image may show several people).
    placed : ndarray or None
        ``(N, 2)``: the project model's placement these points were corrected from (kept so the
        correction, placed -> verified, teaches "points follow drags" in later sessions too;
        :mod:`labeler.drag_follow`). ``None`` when the points were not placed by a project model.
    """

    image: str
    points: np.ndarray
    visibility: np.ndarray
    status: str = "unlabelled"
    action: str = None
    locked: np.ndarray = None
    size: tuple = None
    stamp: dict = None
    extra: dict = field(default_factory=dict)
    face: int = 1
    placed: np.ndarray = None

    @classmethod
    def empty(cls, image, n_points, face=1):
        """A record with every point unlabelled."""
        return cls(image, np.full((n_points, 2), np.nan), np.zeros(n_points, np.uint8), "unlabelled", None,
                   np.zeros(n_points, bool), face=int(face))

    @property
    def key(self):
        """``image`` for face 1, ``image#face`` after: names the face in messages and the journal."""
        return self.image if self.face == 1 else f"{self.image}#{self.face}"

    def copy(self):
        """Deep copy (arrays copied)."""
        return ImageRecord(self.image, self.points.copy(), self.visibility.copy(), self.status, self.action,
                           self.locked.copy(), self.size, dict(self.stamp) if self.stamp else None, dict(self.extra),
                           self.face, None if self.placed is None else self.placed.copy())

    @property
    def n_labelled(self):
        """Number of points with coordinates."""
        return int(np.sum(np.all(np.isfinite(self.points), axis=1)))

    def to_dict(self):
        """JSON-ready form (NaN points written as ``null``)."""
        pts = [None if not (math.isfinite(x) and math.isfinite(y)) else [round(x, 4), round(y, 4)]
               for x, y in np.asarray(self.points, dtype=np.float64).tolist()]
        d = {"format": "aam-workbench-annotation", "version": FORMAT_VERSION, "image": self.image,
             "points": pts, "visibility": [int(v) for v in self.visibility], "status": self.status,
             "action": self.action, "locked": [int(i) for i in np.flatnonzero(self.locked)],
             "size": list(self.size) if self.size else None, "stamp": self.stamp}
        if self.face != 1:
            d["face"] = int(self.face)
        if self.placed is not None:
            d["placed"] = [[round(x, 3), round(y, 3)] for x, y in np.asarray(self.placed, dtype=np.float64).tolist()]
        return d

    def same_content(self, other):
        """True when points, visibility, status, tag and locks are equal (NaN equals NaN)."""
        return (other is not None and self.image == other.image and self.face == other.face
                and self.status == other.status
                and self.action == other.action
                and np.array_equal(np.round(self.points, 4), np.round(other.points, 4), equal_nan=True)
                and np.array_equal(self.visibility, other.visibility) and np.array_equal(self.locked, other.locked))

    @classmethod
    def from_dict(cls, d, n_points, source=None):
        """Validate and build a record.

        Every check is explicit; nothing is inferred from an exception, so a bug in this code
        surfaces as itself and never as a "malformed annotation".

        Raises
        ------
        ProjectError
            Naming ``source`` and what is wrong with the record.
        """
        def bad(problem):
            return file_error(ProjectError, source, f"malformed annotation ({problem})")

        def is_int(v):
            return isinstance(v, int) and not isinstance(v, bool)

        if not isinstance(d, dict):
            raise bad("top level must be an object")
        ver = d.get("version", 1)
        if not is_int(ver) or ver < 1:
            raise bad(f"bad format version {ver!r}")
        if ver > FORMAT_VERSION:
            raise bad(f"written by a newer version of the workbench (format {ver} > {FORMAT_VERSION})")
        for key in ("image", "points"):
            if key not in d:
                raise bad(f"missing key {key!r}")
        image = d["image"]
        if not isinstance(image, str):
            raise bad("'image' must be a string")
        raw = d["points"]
        if not isinstance(raw, list) or len(raw) != n_points:
            raise bad(f"expected {n_points} points, got {len(raw) if isinstance(raw, list) else type(raw).__name__}")
        pts = np.full((n_points, 2), np.nan)
        for i, p in enumerate(raw):
            if p is None:
                continue
            if not isinstance(p, list) or len(p) != 2 or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in p):
                raise bad(f"point {i} must be [x, y] or null")
            # abs(v) < 1e7 is False for NaN and inf, and compares huge integers without overflow
            if not all(abs(v) < 1e7 for v in p):
                raise bad(f"point {i} is not a finite coordinate")
            pts[i] = p
        vis_raw = d.get("visibility")
        if vis_raw is None:
            vis = np.where(np.isfinite(pts[:, 0]), 2, 0).astype(np.uint8)
        else:
            if not isinstance(vis_raw, list) or len(vis_raw) != n_points or not all(is_int(v) and v in (0, 1, 2) for v in vis_raw):
                raise bad("'visibility' must list 0, 1 or 2 for every point")
            vis = np.array(vis_raw, dtype=np.uint8)
        vis[~np.isfinite(pts[:, 0])] = 0
        status = d.get("status", "unlabelled")
        if not isinstance(status, str) or status not in STATUSES:
            raise bad(f"unknown status {status!r}")
        action = d.get("action")
        if action is not None and (not isinstance(action, str) or action not in ACTION_TAGS):
            raise bad(f"unknown basic-action tag {action!r}")
        locked_raw = d.get("locked") or []
        if not isinstance(locked_raw, list):
            raise bad("'locked' must be a list of point indices")
        locked = np.zeros(n_points, bool)
        for i in locked_raw:
            if not is_int(i) or not 0 <= i < n_points:
                raise bad(f"locked point index {i!r} out of range")
            locked[i] = True
        size = d.get("size")
        if size is not None:
            if not (isinstance(size, list) and len(size) == 2 and all(is_int(v) and 0 < v <= 1_000_000 for v in size)):
                raise bad("'size' must be [width, height]")
            size = tuple(size)
        stamp = d.get("stamp")
        if stamp is not None and not (isinstance(stamp, dict) and is_int(stamp.get("size"))):
            raise bad("'stamp' is malformed")
        face = d.get("face", 1)
        if not is_int(face) or not 1 <= face <= MAX_FACES:
            raise bad(f"face number {face!r} must be 1..{MAX_FACES}")
        placed = d.get("placed")
        if placed is not None:
            if not (isinstance(placed, list) and len(placed) == n_points
                    and all(isinstance(p, list) and len(p) == 2
                            and all(isinstance(v, (int, float)) and not isinstance(v, bool) and abs(v) < 1e7 for v in p)
                            for p in placed)):
                raise bad(f"'placed' must list {n_points} finite [x, y] points")
            placed = np.array(placed, dtype=np.float64)
        return cls(image, pts, vis, status, action, locked, size, stamp, face=face, placed=placed)


@dataclass
class ImageCheck:
    """Result of :meth:`Project.check_images`: images gone missing or changed since they were annotated."""

    missing: list
    changed: list

    @property
    def ok(self):
        """True when nothing is missing or changed."""
        return not self.missing and not self.changed

    def report(self):
        """A short text for a message box."""
        if self.ok:
            return "All images are present and unchanged."
        lines = []
        if self.missing:
            lines.append(f"{len(self.missing)} image(s) missing: " + ", ".join(self.missing[:10])
                         + (" ..." if len(self.missing) > 10 else ""))
        if self.changed:
            lines.append(f"{len(self.changed)} image(s) changed on disk since they were annotated "
                         "(check their landmarks): " + ", ".join(self.changed[:10])
                         + (" ..." if len(self.changed) > 10 else ""))
        return "\n".join(lines)


# --------------------------------------------------------------------------------------- project
class Project:
    """A labelling project folder. Use :meth:`create` or :meth:`open`, not the constructor."""

    def __init__(self, folder, template, images, index=None, settings=None, image_root=None, read_only=False):
        self.folder = os.path.abspath(os.fspath(folder))
        self.image_root = os.path.abspath(os.fspath(image_root)) if image_root is not None else self.folder
        self.template = template
        self.images = list(images)
        self._pos = {rel: i for i, rel in enumerate(self.images)}
        self._records = {}
        self._seen = {}  # rel -> (size, mtime_ns) of the record file as this project last read/wrote it
        self._index = dict(index or {})
        self._broken = {}
        self.settings = dict(settings or {})
        self.load_errors = {}
        self.read_only = bool(read_only)
        self.read_only_reason = "opened read-only" if read_only else None
        self.lock = ProjectLock(self.folder)
        self._index_dirty = False
        self._index_batch = None  # inside batch_saves: [seconds between index writes, time of the last, its cost]
        self.faces = {}  # rel -> number of faces, for images with more than one
        #: the face removal under way or interrupted (the content of ``annotations/_removing.json``)
        self.pending_removal = None

    # -- the image root and writing ---------------------------------------------------------
    @property
    def external_images(self):
        """True when the images live outside the project folder (e.g. a read-only dataset)."""
        return os.path.realpath(self.image_root) != os.path.realpath(self.folder)

    @property
    def root_missing(self):
        """True when the image root folder does not exist (moved, renamed, unplugged drive)."""
        return not os.path.isdir(self.image_root)

    def _root_entry(self):
        if not self.external_images:
            return None
        entry = {"absolute": self.image_root}
        try:
            entry["relative"] = os.path.relpath(self.image_root, self.folder).replace(os.sep, "/")
        except ValueError:  # another drive on Windows: only the absolute path exists
            pass
        return entry

    def relocate_images(self, new_root):
        """Point the project at its image folder's new place ("locate folder"); returns how many images are there.

        Raises
        ------
        ProjectError
            ``new_root`` is not a folder or holds none of the project's images.
        """
        new_root = os.path.abspath(os.fspath(new_root))
        if not os.path.isdir(new_root):
            raise ProjectError(f"{new_root}: not a folder")
        found = sum(os.path.isfile(check_relative_path(new_root, rel)) for rel in self.images)
        if self.images and found == 0:
            raise ProjectError(f"{new_root}: none of the project's {len(self.images)} images is in this folder "
                               f"(looked for e.g. {self.images[0]})")
        self.image_root = new_root
        self.save_manifest()
        return found

    def lock_for_writing(self, take_over=False):
        """Take the project's write lock (the GUI does at open); returns the stale holder taken over, or None.

        Raises
        ------
        ProjectLockedError, ProjectReadOnlyError
            See :meth:`ProjectLock.acquire`; :meth:`open` with ``read_only=True`` opens it anyway.
        """
        if self.read_only:
            raise ProjectReadOnlyError(f"{self.folder}: {self.read_only_reason}")
        took = self.lock.acquire(take_over=take_over)
        if self.pending_removal is not None:  # left at open because another writer held the lock then
            try:
                self.finish_interrupted_removal()
            except ProjectSaveError:
                pass  # still pending: that image stays unsaved until it is finished (Project.remove_face)
        return took

    def close(self):
        """Release the write lock (the project object stays readable)."""
        self.lock.release()

    def _check_writable(self, path):
        if self.read_only:
            raise ProjectReadOnlyError(f"{path}: not saved: the project is {self.read_only_reason}")

    def _write_json(self, path, obj, indent=1):
        self._check_writable(path)
        try:
            os.makedirs(os.path.dirname(path), exist_ok=True)
            atomic_write_json(path, obj, indent=indent)
        except OSError as e:
            raise save_error(path, e) from None

    # -- construction ---------------------------------------------------------------------
    @classmethod
    def create(cls, folder, images=None, template="ibug68", overwrite=False, image_root=None):
        """Create a project in ``folder``.

        Parameters
        ----------
        folder : str or os.PathLike
            Project folder (created if needed; must be writable).
        images : str, os.PathLike, list or None
            A folder to scan (recursively) for images - it becomes the image root, and may lie
            outside ``folder`` (a read-only dataset) -, a list of image paths (absolute or
            relative to the image root), or ``None`` to scan ``folder`` itself.
        template : Template or str
            A template or a built-in name / template file path.
        overwrite : bool
            Replace an existing ``project.json``.
        image_root : str or os.PathLike, optional
            The folder image paths are relative to (default: the scanned folder, or ``folder``).

        Raises
        ------
        ProjectError
            Images outside the image root, no images, existing project, unwritable folder.
        """
        folder = os.path.abspath(os.fspath(folder))
        if os.path.exists(os.path.join(folder, PROJECT_FILE)) and not overwrite:
            raise ProjectError(f"{folder}: a project already exists here (open it instead)")
        if not isinstance(template, Template):
            template = get_template(template)
        if images is None:
            images = folder
        if image_root is not None:
            root = os.path.abspath(os.fspath(image_root))
        elif isinstance(images, (str, os.PathLike)):
            root = os.path.abspath(os.fspath(images))
        else:
            root = folder
        if isinstance(images, (str, os.PathLike)):
            scan = os.path.abspath(os.fspath(images))
            if not os.path.isdir(scan):
                raise ProjectError(f"{scan}: not a folder")
            found = []
            for dirpath, dirnames, filenames in os.walk(scan):
                dirnames[:] = sorted(d for d in dirnames if not d.startswith(".") and d != ANNOTATIONS_DIR
                                     and os.path.realpath(os.path.join(dirpath, d)) != os.path.realpath(folder))
                found += [os.path.join(dirpath, f) for f in sorted(filenames) if is_image_file(f)]
            paths = found
        else:
            paths = [p if os.path.isabs(p) else os.path.join(root, p) for p in map(os.fspath, images)]
        if os.path.realpath(root) != os.path.realpath(folder):
            rr, rf = os.path.realpath(root), os.path.realpath(folder)
            if rf.startswith(rr + os.sep):
                # the project inside its own image folder: keep the old layout (paths from the project)
                # only when every image is inside the project folder too
                if all(os.path.realpath(p).startswith(rf + os.sep) for p in paths):
                    root = folder
        rels = []
        seen = set()
        for p in paths:
            rel = _rel_of(root, p)
            check_relative_path(root, rel)
            if rel not in seen:
                seen.add(rel)
                rels.append(rel)
        if not rels:
            raise ProjectError(f"{root}: no images found")
        try:
            os.makedirs(folder, exist_ok=True)
        except OSError as e:
            raise file_error(ProjectError, folder, f"cannot create the project folder ({_WRITE_CAUSES.get(e.errno, e.strerror)})") from None
        if not _writable_folder(folder):
            hint = (" The images can stay where they are: create the project in a writable folder and "
                    "choose this one as its image folder." if os.path.realpath(root) == os.path.realpath(folder) else "")
            raise file_error(ProjectError, folder, "cannot create the project here: the folder is not writable "
                             "(read-only dataset, share or disk)." + hint)
        proj = cls(folder, template, rels, image_root=root)
        proj.save_manifest()
        proj._save_index()
        return proj

    @classmethod
    def open(cls, folder, read_only=False):
        """Open an existing project (reads the manifest and the index only).

        ``read_only`` opens it for looking only (every save raises :class:`ProjectReadOnlyError`).
        Opening takes no lock; a window calls :meth:`lock_for_writing`.

        Raises
        ------
        ProjectError
            Missing or malformed manifest, future format, paths escaping the folder.
        """
        folder = os.path.abspath(os.fspath(folder))
        if os.path.isfile(folder) and os.path.basename(folder) == PROJECT_FILE:
            folder = os.path.dirname(folder)
        path = os.path.join(folder, PROJECT_FILE)
        if not os.path.isfile(path):
            raise file_error(ProjectError, folder, "not a labelling project (no project.json)")
        d = _read_json(path, MAX_MANIFEST_BYTES)

        def bad(problem):
            return file_error(ProjectError, path, problem)

        if not isinstance(d, dict) or d.get("format") != FORMAT_NAME:
            raise bad("not an aam-workbench project manifest")
        ver = d.get("version")
        if not isinstance(ver, int) or isinstance(ver, bool) or ver < 1:
            raise bad(f"bad format version {ver!r}")
        if ver > FORMAT_VERSION:
            raise bad(f"written by a newer version of the workbench (format {ver} > {FORMAT_VERSION})")
        t = d.get("template")
        try:
            if isinstance(t, dict):
                template = template_from_dict(t, source=path)
            elif isinstance(t, str):
                template = get_template(t)
            else:
                raise bad("'template' must be an object or a built-in name")
        except TemplateError as e:
            raise bad(f"bad template ({e})") from None
        if "images" not in d:
            raise bad("missing key 'images'")
        images = d["images"]
        if not isinstance(images, list) or len(images) > MAX_IMAGES:
            raise bad("'images' must be a list")
        for rel in images:
            if not isinstance(rel, str):
                raise bad(f"bad image path {rel!r}: image paths must be strings")
        if len(set(images)) != len(images):
            raise bad("an image is listed twice")
        settings = d.get("settings", {})
        if not isinstance(settings, dict):
            raise bad("'settings' must be an object")
        root = folder
        entry = d.get("image_root")
        if entry is not None:
            if not isinstance(entry, dict) or not all(isinstance(entry.get(k), str) and entry.get(k)
                                                      for k in entry if k in ("relative", "absolute")):
                raise bad("'image_root' must be an object with 'relative' and/or 'absolute' paths")
            cands = []
            if entry.get("relative"):
                cands.append(os.path.normpath(os.path.join(folder, entry["relative"])))
            if entry.get("absolute") and os.path.isabs(entry["absolute"]):
                cands.append(os.path.normpath(entry["absolute"]))
            if not cands:
                raise bad("'image_root' names no usable path")
            root = next((c for c in cands if os.path.isdir(c)), cands[0])
        for rel in images:
            check_relative_path(root, rel)
        faces = d.get("faces", {})
        if not isinstance(faces, dict):
            raise bad("'faces' must be an object {image: number of faces}")
        known = set(images)
        for rel, n in faces.items():
            if rel not in known or not isinstance(n, int) or isinstance(n, bool) or not 1 <= n <= MAX_FACES:
                raise bad(f"bad face count {n!r} for {rel!r} (1..{MAX_FACES} faces of a listed image)")
        proj = cls(folder, template, images, settings=settings, image_root=root, read_only=read_only)
        proj.faces = {rel: n for rel, n in faces.items() if n > 1}
        proj._load_index()
        proj._resume_removal()
        return proj

    # -- paths ---------------------------------------------------------------------------
    @property
    def annotations_dir(self):
        """Folder holding one annotation file per image."""
        return os.path.join(self.folder, ANNOTATIONS_DIR)

    @property
    def manifest_path(self):
        """Path of ``project.json``."""
        return os.path.join(self.folder, PROJECT_FILE)

    def __len__(self):
        return len(self.images)

    def index_of(self, image):
        """Position of an image given by index, relative path or absolute path."""
        if isinstance(image, (int, np.integer)):
            if not 0 <= int(image) < len(self.images):
                raise IndexError(f"image index {image} out of range (0..{len(self.images) - 1})")
            return int(image)
        rel = os.fspath(image)
        if os.path.isabs(rel):
            rel = _rel_of(self.image_root, rel)
        rel = rel.replace("\\", "/")
        if rel not in self._pos:
            raise ProjectError(f"{image}: not an image of this project")
        return self._pos[rel]

    def image_path(self, image):
        """Absolute path of an image (index or relative path), inside the image root."""
        return check_relative_path(self.image_root, self.images[self.index_of(image)])

    def record_path(self, image, face=1):
        """Path of the annotation file of an image's face."""
        return os.path.join(self.annotations_dir, record_filename(self.images[self.index_of(image)], face))

    # -- manifest & index ----------------------------------------------------------------
    def save_manifest(self):
        """Write ``project.json`` atomically."""
        d = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "template_name": self.template.name,
             "template": self.template.to_dict(), "images": self.images, "settings": self.settings}
        root = self._root_entry()
        if root is not None:
            d["image_root"] = root
        if self.faces:
            d["faces"] = {rel: n for rel, n in self.faces.items() if n > 1}
        self._write_json(self.manifest_path, d)

    # -- faces ----------------------------------------------------------------------------
    def n_faces(self, image):
        """How many faces image ``image`` holds (1 unless faces were added)."""
        return self.faces.get(self.images[self.index_of(image)], 1)

    def add_face(self, image, save=True):
        """Give an image one more face (its own record, status, tag); returns its number (2, 3, ...)."""
        rel = self.images[self.index_of(image)]
        n = self.faces.get(rel, 1) + 1
        if n > MAX_FACES:
            raise ProjectError(f"{rel}: at most {MAX_FACES} faces per image")
        self._check_writable(self.manifest_path)
        self._check_not_removing(rel, "no face added")
        self.faces[rel] = n
        if save:
            try:
                self.save_manifest()
            except ProjectError:
                self.faces[rel] = n - 1
                raise
        return n

    def face_list(self):
        """``[(image index, face)]`` of every face in the project, in order."""
        return [(i, f) for i, rel in enumerate(self.images) for f in range(1, self.faces.get(rel, 1) + 1)]

    def _face_of(self, image, face):
        i = self.index_of(image)
        face = int(face)
        if not 1 <= face <= self.n_faces(i):
            raise ProjectError(f"{self.images[i]}: has {self.n_faces(i)} face(s), not face {face}")
        return i, face

    # -- removing a face ------------------------------------------------------------------
    @property
    def removal_path(self):
        """Path of ``annotations/_removing.json``: the face removal under way (or interrupted)."""
        return os.path.join(self.annotations_dir, REMOVAL_FILE)

    def removed_backups(self, image):
        """Paths of the kept records of this image's removed faces, oldest first (to the second;
        backups made within one second of each other are ordered by name).

        Each is an ordinary annotation record (JSON, see :meth:`ImageRecord.to_dict`) still naming
        the face number it had; nothing in the workbench reads them again.
        """
        rel = self.images[self.index_of(image)]
        prefix = record_filename(rel, 1)[:-len(".json")]
        try:
            names = os.listdir(self.annotations_dir)
        except FileNotFoundError:
            return []

        def when(name):  # "<record>.json.<YYYYmmdd-HHMMSS>[-k].removed"
            stamp = name[:-len(REMOVED_SUFFIX)].rsplit(".", 1)[-1]
            k = stamp[16:]
            return stamp[:15], int(k) if k.isdigit() else 1, name

        own = sorted((n for n in names if n.startswith(prefix) and n.endswith(REMOVED_SUFFIX)), key=when)
        return [os.path.join(self.annotations_dir, n) for n in own]

    def _backup_path(self, rel, face):
        base = record_filename(rel, face) + time.strftime(".%Y%m%d-%H%M%S")
        for k in range(1, 10_000):
            name = base + ("" if k == 1 else f"-{k}") + REMOVED_SUFFIX
            path = os.path.join(self.annotations_dir, name)
            if not os.path.exists(path):
                return path
        raise ProjectError(f"{rel}: too many removed-face backups named {base}*{REMOVED_SUFFIX}")

    def _check_not_removing(self, rel, what):
        op = self.pending_removal
        if op is not None and op.get("image") == rel:
            raise ProjectError(f"{rel}: {what}: removing face {op.get('face')} of this image is unfinished "
                               f"({self.removal_path}); reopen the project to finish it")

    def _journalled_faces(self, rel, journal):
        """Faces of image ``rel`` that the recovery journal holds edits of (the journal names faces
        by number, so they must be saved and dropped from it before the numbers change).

        Without ``journal`` (the :class:`labeler.recovery.RecoveryJournal` of this folder, which
        this module cannot import: the journal reads records with it) a journal file that holds
        anything counts as holding edits of every face: they may be this image's."""
        if journal is None:
            path = os.path.join(self.folder, JOURNAL_FILE)
            return list(range(1, self.n_faces(rel) + 1)) if os.path.exists(path) and os.path.getsize(path) else []
        entries, _damaged = journal.entries(self.template.n_points)
        return sorted({rec.face for _seq, _t, rec in entries if rec.image == rel})

    def remove_face(self, image, face, journal=None):
        """Remove one face of an image; the faces after it move down one number.

        Nothing is deleted: the removed face's record file is renamed to a backup in
        ``annotations/`` (``<record name>.<date-time>.removed``, see :meth:`removed_backups`). The
        records of the later faces are rewritten under the number below (their ``face`` field
        changes, each write atomic), then ``project.json``'s face count and the index are updated.

        Removing the only face of an image clears it: its record goes to the backup the same way
        and the image is unlabelled again (what "remove this face" means to someone whose only
        face was placed on the wrong thing; it can then be labelled afresh).

        Crash safety: before anything is renamed the removal is written to
        ``annotations/_removing.json`` (:attr:`removal_path`), and after each step the step
        reached. A crash or power cut at any point leaves either the old state or a removal that
        the next :meth:`open` (or :meth:`lock_for_writing`) finishes from where it stopped, so no
        record is lost or duplicated. Until then the image's records are not saved.

        Parameters
        ----------
        image : int or str
            Index or path of the image.
        face : int
            The face to remove (1-based).
        journal : labeler.recovery.RecoveryJournal, optional
            The project's recovery journal; without it, a journal file that is not empty refuses
            the removal (its entries could be this image's).

        Returns
        -------
        str or None
            Path of the backup of the removed face's record, ``None`` when that face had never
            been saved (nothing to keep).

        Raises
        ------
        ProjectReadOnlyError
            The project is read-only (the message gives its reason).
        ProjectConflictError
            A record of a face concerned changed on disk since this project read it.
        ProjectError
            No such face; the recovery journal holds edits of this image (save them and drop them
            from the journal first, :meth:`labeler.recovery.RecoveryJournal.forget_image`; the
            Label tab does); a later face's record cannot be read; an earlier removal is
            unfinished. Nothing has changed on disk then.
        ProjectSaveError
            Writing failed part way (disk full, ...): nothing is lost; once the cause is fixed the
            removal is finished by :meth:`finish_interrupted_removal` or when the project is
            opened again. Until then this image's records are not saved and no other face is removed.
        """
        i = self.index_of(image)
        rel = self.images[i]
        n = self.n_faces(i)
        if isinstance(face, bool) or not isinstance(face, (int, np.integer)) or not 1 <= int(face) <= n:
            raise ProjectError(f"{rel}: has {n} face(s); there is no face {face!r} to remove")
        face = int(face)
        what = f"face {face} not removed"
        if self.read_only:
            raise ProjectReadOnlyError(f"{rel}: {what}: the project is {self.read_only_reason}")
        if self.pending_removal is not None or os.path.exists(self.removal_path):
            other = (self.pending_removal or {}).get("image", "an image")
            raise ProjectError(f"{rel}: {what}: an earlier face removal (of {other}) is unfinished "
                               f"({self.removal_path}); reopen the project to finish it")
        faces = self._journalled_faces(rel, journal)
        if faces:
            raise ProjectError(f"{rel}: {what}: the recovery journal holds edits of face(s) "
                               f"{', '.join(map(str, faces))} of this image; save them and drop them from the "
                               "journal first (face numbers are about to change)")
        for f in range(face, n + 1):
            p = self.record_path(i, f)
            if not os.path.exists(p):
                continue
            if f > face:  # its face number is rewritten: it must be a record this version reads
                try:
                    self.record(i, f)
                except ProjectError as e:
                    raise ProjectError(f"{rel}: {what}: the annotation of face {f} cannot be read, so it cannot "
                                       f"be renumbered ({e}); reset it first") from None
            key = _ck(rel, f)
            if key in self._seen and self._content_sig(p) != self._seen[key]:
                raise ProjectConflictError(f"{p}: {what}: another program changed this annotation since it was "
                                           "opened here (two windows on one project?); reopen the project")
        backup = self._backup_path(rel, face) if os.path.exists(self.record_path(i, face)) else None
        op = {"format": REMOVAL_FORMAT, "version": FORMAT_VERSION, "image": rel, "face": face, "n": n,
              "backup": None if backup is None else os.path.basename(backup), "next": face, "time": time.time()}
        self._write_json(self.removal_path, op)  # from here on a crash is finished at the next open
        self.pending_removal = op
        self._run_removal(op)
        return backup

    def finish_interrupted_removal(self):
        """Finish a face removal that a crash (or a failed write) interrupted; returns its description
        (``image``, ``face``, ...) or ``None`` when there was none.

        :meth:`open` calls this when ``annotations/_removing.json`` exists, unless the project is
        read-only or another writer holds its lock (then :meth:`lock_for_writing` does).

        Raises
        ------
        ProjectError
            The removal file is malformed (the annotation files are left as they are).
        ProjectSaveError
            A write failed again.
        """
        op = self._read_removal()
        if op is None:
            if self.pending_removal is not None:  # another writer finished it meanwhile: take its face count
                rel = self.pending_removal["image"]
                d = _read_json(self.manifest_path, MAX_MANIFEST_BYTES)
                n = (d.get("faces") or {}).get(rel, 1) if isinstance(d, dict) else 1
                self._set_face_count(rel, n if isinstance(n, int) and 1 <= n <= MAX_FACES else 1)
                self._drop_face_caches(rel, 1, MAX_FACES)
                self.pending_removal = None
            return None
        self._check_writable(self.removal_path)
        self.pending_removal = op
        self._run_removal(op)
        return op

    def _read_removal(self):
        """The validated content of :attr:`removal_path`, or ``None`` when there is no removal under way."""
        p = self.removal_path
        if not os.path.isfile(p):
            return None
        op = _read_json(p, MAX_RECORD_BYTES)

        def bad(problem):
            return file_error(ProjectError, p, f"an interrupted face removal cannot be finished: {problem}. The "
                              "annotation files are as it left them; move this file away to open the project as it is")

        def is_int(v):
            return isinstance(v, int) and not isinstance(v, bool)

        if not isinstance(op, dict) or op.get("format") != REMOVAL_FORMAT:
            raise bad("not a face-removal file")
        rel, face, n, nxt, backup = (op.get(k) for k in ("image", "face", "n", "next", "backup"))
        if not isinstance(rel, str) or rel not in self._pos:
            raise bad(f"image {rel!r} is not in the project")
        if not (is_int(face) and is_int(n) and is_int(nxt) and 1 <= face <= n <= MAX_FACES and face <= nxt <= n + 1):
            raise bad(f"bad face numbers (face {face!r} of {n!r}, step {nxt!r})")
        if backup is not None and not (isinstance(backup, str) and backup.endswith(REMOVED_SUFFIX)
                                       and os.path.basename(backup) == backup and not backup.startswith(".")):
            raise bad(f"bad backup name {backup!r}")
        count = self.faces.get(rel, 1)
        if count not in (n, max(n - 1, 1)):
            raise bad(f"{rel} has {count} face(s) in {PROJECT_FILE}, the removal started with {n}")
        return op

    def _resume_removal(self):
        """At open: finish an interrupted removal when this project may write
        (see :meth:`finish_interrupted_removal`)."""
        op = self._read_removal()
        if op is None:
            return
        self.pending_removal = op
        if self.read_only or self.lock.held:
            return
        probe = ProjectLock(self.folder)
        try:
            probe.acquire()
        except ProjectError:  # locked: that writer may be removing the face right now; or not writable
            return
        try:
            self.finish_interrupted_removal()
        except ProjectSaveError:
            pass  # a write failed again (disk full ...): still pending, finished later; the project opens
        finally:
            probe.release()

    def _run_removal(self, op):
        """Do the steps of a removal from ``op['next']`` on (each idempotent), then the face count,
        the caches and the index; removes :attr:`removal_path` last."""
        rel, face, n = op["image"], op["face"], op["n"]
        i = self._pos[rel]
        bodies = {}
        step = op["next"]
        try:
            while step <= n:
                if step == face:
                    self._removal_backup(i, face, op["backup"])
                else:
                    bodies[step - 1] = self._removal_shift(i, step)
                step += 1
                op = dict(op, next=step)
                self._write_json(self.removal_path, op)
                self.pending_removal = op
        except OSError as e:
            cause = _WRITE_CAUSES.get(e.errno, e.strerror or str(e))
            raise ProjectSaveError(f"{rel}: removing face {face} stopped at step {step} of {n}: {cause}. Nothing is "
                                   f"lost: the removal is recorded in {self.removal_path} and finishes when the "
                                   "project is opened again (fix the cause first).") from None
        self._set_face_count(rel, max(n - 1, 1))
        self.save_manifest()
        self._renumber_caches(rel, face, n, bodies)
        self._save_index_soon()
        try:
            os.unlink(self.removal_path)
        except FileNotFoundError:
            pass
        except OSError as e:
            raise save_error(self.removal_path, e) from None
        _fsync_dir(self.annotations_dir)
        self.pending_removal = None

    def _set_face_count(self, rel, n):
        if n > 1:
            self.faces[rel] = n
        else:
            self.faces.pop(rel, None)

    def _removal_backup(self, i, face, backup):
        """Step 1 of a removal: the removed face's record becomes its backup (nothing when it was never saved)."""
        if backup is None:
            return
        dst = os.path.join(self.annotations_dir, backup)
        if os.path.exists(dst):
            return  # done before an interruption
        try:
            os.replace(self.record_path(i, face), dst)
        except FileNotFoundError:
            return  # neither file: there was nothing to keep
        _fsync_dir(self.annotations_dir)

    def _removal_shift(self, i, j):
        """A later step of a removal: face ``j``'s record becomes face ``j - 1``'s (its ``face`` field
        rewritten, then the old file removed); returns the new file's text (``None``: no record, or
        an unreadable one moved down as it is)."""
        src, dst = self.record_path(i, j), self.record_path(i, j - 1)
        try:
            with open(src, "rb") as f:
                raw = f.read(MAX_RECORD_BYTES + 1)
        except FileNotFoundError:
            return None  # never saved, or moved down before an interruption (the step was not recorded yet)
        d = None
        if len(raw) <= MAX_RECORD_BYTES:
            try:
                d = json.loads(raw.decode("utf-8"), parse_constant=_no_constants)
            except (UnicodeDecodeError, json.JSONDecodeError, ValueError, RecursionError):
                d = None
        if not isinstance(d, dict):
            # damaged since the check in remove_face: moved down as it is (the Label tab reports it), never lost
            os.replace(src, dst)
            _fsync_dir(self.annotations_dir)
            return None
        if j - 1 == 1:
            d.pop("face", None)  # face 1 records carry no face number (as before faces existed)
        else:
            d["face"] = j - 1
        body = json.dumps(d, indent=None, allow_nan=False) + "\n"
        atomic_write_text(dst, body)
        os.unlink(src)  # a crash before this leaves both: the step is redone (the same text written again)
        _fsync_dir(self.annotations_dir)
        return body

    def _drop_face_caches(self, rel, first, last):
        for f in range(first, last + 1):
            for cache in (self._records, self._seen, self._index):
                cache.pop(_ck(rel, f), None)

    def _renumber_caches(self, rel, face, n, bodies):
        """The in-memory records, file signatures and index entries after face ``face`` of ``n`` went."""
        old = {f: (self._records.get(_ck(rel, f)), self._index.get(_ck(rel, f))) for f in range(face + 1, n + 1)}
        self._drop_face_caches(rel, face, n)
        for f, (rec, entry) in old.items():
            key, body = _ck(rel, f - 1), bodies.get(f - 1)
            path = self.record_path(self._pos[rel], f - 1)
            if rec is not None and (body is not None or not os.path.exists(path)):
                rec.face = f - 1
                self._records[key] = rec
                self._seen[key] = None if body is None else hashlib.sha1(body.encode("utf-8")).hexdigest()
            if entry is not None and body is not None:
                self._index[key] = {"status": entry["status"], "action": entry.get("action"),
                                    "file": self._file_sig(path)}

    @staticmethod
    def _content_sig(path):
        """SHA-1 of a record file's bytes, ``None`` when it does not exist."""
        try:
            with open(path, "rb") as f:
                return hashlib.sha1(f.read(MAX_RECORD_BYTES + 1)).hexdigest()
        except FileNotFoundError:
            return None

    @staticmethod
    def _file_sig(path):
        try:
            st = os.stat(path)
        except OSError:
            return None
        return [int(st.st_size), int(st.st_mtime_ns)]

    def _load_index(self):
        p = os.path.join(self.annotations_dir, INDEX_FILE)
        self._index = {}
        self._broken = {}
        if not os.path.isfile(p):
            return
        try:
            d = _read_json(p, MAX_MANIFEST_BYTES)
        except ProjectError:
            # The index is a cache; a damaged one is ignored and rebuilt from the records on demand.
            return
        def take(rel, face, e):
            if not (rel in self._pos and isinstance(e, dict) and e.get("status") in STATUSES):
                return
            if face > self.faces.get(rel, 1):
                return
            sig = e.get("file")
            if sig is not None and sig != self._file_sig(self.record_path(self._pos[rel], face)):
                return  # the record was written after this entry (another writer, failed index save)
            entry = {"status": e["status"], "action": e.get("action") if e.get("action") in ACTION_TAGS else None}
            if sig is not None:
                entry["file"] = sig
            self._index[_ck(rel, face)] = entry

        if isinstance(d, dict) and isinstance(d.get("images"), dict):
            for rel, e in d["images"].items():
                take(rel, 1, e)
        if isinstance(d, dict) and isinstance(d.get("faces"), dict):
            for rel, per in d["faces"].items():
                if isinstance(per, dict):
                    for f, e in per.items():
                        if isinstance(f, str) and f.isdigit() and 2 <= int(f) <= MAX_FACES:
                            take(rel, int(f), e)
        if isinstance(d, dict) and isinstance(d.get("broken"), dict):
            self._broken = {rel: m for rel, m in d["broken"].items() if rel in self._pos and isinstance(m, str)}

    def _save_index_soon(self):
        """Write the index now, or (inside :meth:`batch_saves`) when its next write is due; a failed write
        leaves it for the next save (the index is a cache, see :meth:`_load_index`)."""
        b = self._index_batch
        if b is not None and time.monotonic() - b[1] < max(b[0], b[2] / INDEX_BATCH_SHARE):
            self._index_dirty = True
            return
        try:
            t = time.monotonic()
            self._save_index()
            if b is not None:
                b[1], b[2] = time.monotonic(), time.monotonic() - t
        except ProjectSaveError:
            self._index_dirty = True

    @contextlib.contextmanager
    def batch_saves(self, every_s=INDEX_BATCH_SECONDS):
        """A block of many saves (a batch pre-annotating 10^5 images): the index is written now and then, not per save.

        Every :meth:`save_record` and :meth:`set_broken` rewrites the whole index (a cache of every
        image's status), which makes a batch of *n* saves cost O(*n* squared). Inside the block
        the index is written at most every ``every_s`` seconds and at most
        :data:`INDEX_BATCH_SHARE` of the time, and once more when the block ends. Records are
        still written atomically one by one, so a crash inside the block loses no record: the
        index is checked against each record file at open (:meth:`_load_index`) and a stale or
        missing entry is read from the record; only "cannot show this image" markers set since the
        last index write are lost (a batch re-runs those images and sets them again).

        Parameters
        ----------
        every_s : float
            Least seconds between two index writes.
        """
        if self._index_batch is not None:  # nested: the outer block decides
            yield self
            return
        self._index_batch = [float(every_s), time.monotonic(), 0.0]
        try:
            yield self
        finally:
            self._index_batch = None
            if self._index_dirty and not self.read_only:
                self._save_index_soon()

    def _save_index(self):
        images = {k: e for k, e in self._index.items() if isinstance(k, str)}
        faces = {}
        for k, e in self._index.items():
            if not isinstance(k, str):
                faces.setdefault(k[0], {})[str(k[1])] = e
        d = {"format": "aam-workbench-index", "version": FORMAT_VERSION, "images": images, "broken": self._broken}
        if faces:
            d["faces"] = faces
        self._write_json(os.path.join(self.annotations_dir, INDEX_FILE), d, indent=None)
        self._index_dirty = False

    # -- images that cannot be shown ------------------------------------------------------
    def broken(self, image):
        """The saved "cannot show this image" message of an image, or ``None``."""
        return self._broken.get(self.images[self.index_of(image)])

    def broken_images(self):
        """``{relative path: message}`` of images marked unreadable."""
        return dict(self._broken)

    def set_broken(self, image, message):
        """Mark an image unreadable (``message``) or readable again (``None``); saved in the index.

        The marker is saved with the next index write when the project cannot be written now.
        """
        rel = self.images[self.index_of(image)]
        if (self._broken.get(rel) or None) == (message or None):
            return False
        if message:
            self._broken[rel] = str(message)[:500]
        else:
            self._broken.pop(rel, None)
        if self.read_only:
            return True
        self._save_index_soon()
        return True

    def status(self, image, face=None):
        """Status of an image (``face=None``: of all its faces, see :func:`face_status`) or of one
        face, from the index (no annotation file read when the index knows it)."""
        i = self.index_of(image)
        rel = self.images[i]
        if face is None:
            n = self.faces.get(rel, 1)
            if n > 1:
                return face_status(self.status(i, f) for f in range(1, n + 1))
            face = 1
        key = _ck(rel, face)
        if key in self._records:
            return self._records[key].status
        e = self._index.get(key)
        if e is not None:
            return e["status"]
        if not os.path.exists(self.record_path(i, face)):
            return "unlabelled"
        try:
            return self.record(i, face).status
        except ProjectError:
            return "unlabelled"

    def face_counts(self):
        """``{status: count}`` over every face of the project."""
        out = {s: 0 for s in STATUSES}
        for i, f in self.face_list():
            out[self.status(i, f)] += 1
        return out

    def statuses(self):
        """List of every image's status, in project order."""
        return [self.status(i) for i in range(len(self.images))]

    def counts(self):
        """``{status: count}`` over the project."""
        out = {s: 0 for s in STATUSES}
        for s in self.statuses():
            out[s] += 1
        return out

    # -- records -------------------------------------------------------------------------
    def record(self, image, face=1):
        """The annotation of an image's face (read from disk on first use, then cached).

        Raises
        ------
        ProjectError
            The annotation file is malformed; the file is left untouched so nothing is lost.
        """
        i, face = self._face_of(image, face)
        rel = self.images[i]
        key = _ck(rel, face)
        if key in self._records:
            return self._records[key]
        p = self.record_path(i, face)
        if os.path.exists(p):
            sig = self._content_sig(p)
            d = _read_json(p, MAX_RECORD_BYTES)
            rec = ImageRecord.from_dict(d, self.template.n_points, source=p)
            if rec.image != rel or rec.face != face:
                raise file_error(ProjectError, p, f"belongs to image {rec.key!r}, not {_ck(rel, face)!r}")
            self._seen[key] = sig
        else:
            rec = ImageRecord.empty(rel, self.template.n_points, face)
            self._seen[key] = None
        self._records[key] = rec
        return rec

    def save_record(self, record, stamp=True):
        """Validate and atomically write an image's annotation (and update the index).

        Parameters
        ----------
        record : ImageRecord
            Its ``image`` names the image.
        stamp : bool
            Refresh the image size and file stamp (so later changes on disk are noticed).
        """
        i, face = self._face_of(record.image, getattr(record, "face", 1))
        rel = self.images[i]
        key = _ck(rel, face)
        n = self.template.n_points
        pts = np.asarray(record.points, dtype=np.float64)
        if pts.shape != (n, 2):
            raise ProjectError(f"{rel}: expected {n} points, got array of shape {pts.shape}")
        if np.any(np.isinf(pts)):
            raise ProjectError(f"{rel}: infinite coordinates")
        if record.status not in STATUSES:
            raise ProjectError(f"{rel}: unknown status {record.status!r}")
        if record.action is not None and record.action not in ACTION_TAGS:
            raise ProjectError(f"{rel}: unknown basic-action tag {record.action!r}")
        rec = record.copy()
        rec.points = pts.copy()
        if rec.locked is None:
            rec.locked = np.zeros(n, bool)
        rec.visibility = np.asarray(rec.visibility, dtype=np.uint8).copy()
        rec.visibility[~np.isfinite(pts[:, 0])] = 0
        if stamp:
            path = self.image_path(i)
            if os.path.isfile(path):
                try:
                    rec.stamp = file_stamp(path)
                    rec.size = image_size(path)
                except (OSError, ImageLoadError):
                    pass
        rp = self.record_path(i, face)
        self._check_writable(rp)
        self._check_not_removing(rel, f"{rp} not saved")
        if not os.path.isdir(self.folder):
            raise save_error(rp, OSError(errno.ENOENT, "no such folder"))
        try:
            current = self._content_sig(rp)
        except OSError as e:
            raise save_error(rp, e) from None
        if key in self._seen and current != self._seen[key]:
            raise ProjectConflictError(
                f"{rp}: not saved: another program changed this annotation since it was opened here "
                "(two windows on one project?). Your version is kept; reopen the project to see both.")
        body = json.dumps(rec.to_dict(), indent=None, allow_nan=False) + "\n"
        self._check_writable(rp)
        try:
            os.makedirs(self.annotations_dir, exist_ok=True)
            atomic_write_text(rp, body)
        except OSError as e:
            raise save_error(rp, e) from None
        self._seen[key] = hashlib.sha1(body.encode("utf-8")).hexdigest()
        self._records[key] = rec
        self._index[key] = {"status": rec.status, "action": rec.action, "file": self._file_sig(rp)}
        # the record is saved; should the index write fail, the index is a cache whose stale entry no
        # longer matches the record file (see _load_index), so nothing is wrong on disk
        self._save_index_soon()
        return rec

    save_image_record = save_record

    def set_points(self, image, points, visibility=None, status="verified", action=None, save=True, face=1,
                   placed=False):
        """Convenience: set an image face's points (NaN rows unlabelled) and status, then save.

        ``placed=True`` marks the points as a model's placement (:attr:`ImageRecord.placed`, whose
        correction the user's verification teaches); otherwise any earlier placement is dropped
        (these points replace it).
        """
        i = self.index_of(image)
        rec = self.record(i, face).copy()
        pts = np.asarray(points, dtype=np.float64)
        if pts.shape != (self.template.n_points, 2):
            raise ProjectError(f"{self.images[i]}: expected {self.template.n_points} points, got {pts.shape}")
        rec.points = pts.copy()
        rec.placed = pts.copy() if placed is True and np.all(np.isfinite(pts)) else None
        if visibility is None:
            visibility = np.where(np.isfinite(rec.points[:, 0]), 2, 0)
        rec.visibility = np.asarray(visibility, dtype=np.uint8)
        rec.status = status
        if action is not None:
            rec.action = action
        return self.save_record(rec) if save else rec

    def forget_record(self, image, face=1):
        """Drop an image face's record from memory; the next :meth:`record` reads it from disk again.

        A batch that saves 10^5 records forgets each once saved, so its memory stays flat (the
        status stays known from the index). Unsaved changes to the cached record are dropped too.
        """
        rel = self.images[self.index_of(image)]
        self._records.pop(_ck(rel, face), None)
        self._seen.pop(_ck(rel, face), None)

    def reload_record(self, image, face=1):
        """Forget the cached record and read it again from disk."""
        self.forget_record(image, face)
        return self.record(image, face)

    # -- queries -------------------------------------------------------------------------
    def verified_indices(self):
        """Indices of verified images."""
        return [i for i, s in enumerate(self.statuses()) if s == "verified"]

    def verified_faces(self):
        """``[(image index, face)]`` of every verified face."""
        return [(i, f) for i, f in self.face_list() if self.status(i, f) == "verified"]

    def _readable_verified(self):
        """``(image index, record)`` of every verified face whose record can be read (the others
        are left out here; the Label tab reports them when they are opened)."""
        for i, f in self.verified_faces():
            try:
                yield i, self.record(i, f)
            except ProjectError:
                continue

    def verified_items(self, include_incomplete=False):
        """``[(image_path, shape)]`` of every verified face with every point labelled, for training
        (an image with several verified faces appears once per face).

        Occluded points (visibility 1) keep their position: AAM training needs every point.
        """
        return [(self.image_path(i), rec.points.copy()) for i, rec in self._readable_verified()
                if include_incomplete or rec.n_labelled == self.template.n_points]

    def verified_corrections(self):
        """``[(face key, placed, verified points)]`` of the verified faces that were placed by a
        project model (:attr:`ImageRecord.placed`) and have every point: the corrections
        "points follow drags" learns from."""
        return [(rec.key, rec.placed.copy(), rec.points.copy()) for _i, rec in self._readable_verified()
                if rec.placed is not None and rec.n_labelled == self.template.n_points]

    def tagged_items(self):
        """``[(image_path, shape, action)]`` of verified faces carrying a basic-action tag."""
        out = []
        for i, f in self.verified_faces():
            rec = self.record(i, f)
            if rec.action is not None and rec.n_labelled == self.template.n_points:
                out.append((self.image_path(i), rec.points.copy(), rec.action))
        return out

    def next_index(self, current, step=1, unverified_only=False):
        """Next (``step=1``) or previous (``-1``) image index, optionally skipping verified ones; wraps.

        Returns ``None`` when no image qualifies.
        """
        n = len(self.images)
        if n == 0:
            return None
        statuses = self.statuses() if unverified_only else None
        i = current
        for _ in range(n):
            i = (i + step) % n
            if not unverified_only or statuses[i] != "verified":
                return i
        return None

    def check_images(self):
        """Which images are missing, and which changed on disk since their annotation was saved.

        Uses the cheap file stamp (size and modification time first, the quick hash only when the
        time differs) so a large project checks quickly.
        """
        missing, changed = [], []
        for i, rel in enumerate(self.images):
            path = check_relative_path(self.image_root, rel)
            if not os.path.isfile(path):
                missing.append(rel)
                continue
            if rel not in self._records and not os.path.exists(self.record_path(i)):
                continue
            try:
                rec = self.record(i)
            except ProjectError:
                continue
            if not rec.stamp:
                continue
            st = os.stat(path)
            if st.st_size != rec.stamp.get("size"):
                changed.append(rel)
            elif abs(st.st_mtime - float(rec.stamp.get("mtime", 0))) > 1e-3 and quick_hash(path) != rec.stamp.get("hash"):
                changed.append(rel)
        return ImageCheck(missing, changed)

    def image_changed(self, image):
        """True when this image's file differs from the one its annotation was made on."""
        i = self.index_of(image)
        path = self.image_path(i)
        rec = self.record(i)
        if not rec.stamp or not os.path.isfile(path):
            return False
        st = os.stat(path)
        if st.st_size != rec.stamp.get("size"):
            return True
        return abs(st.st_mtime - float(rec.stamp.get("mtime", 0))) > 1e-3 and quick_hash(path) != rec.stamp.get("hash")

    def add_images(self, paths):
        """Add images (inside the folder) to the project; returns how many were new."""
        added = 0
        for p in paths:
            p = os.fspath(p)
            rel = _rel_of(self.image_root, p if os.path.isabs(p) else os.path.join(self.image_root, p))
            check_relative_path(self.image_root, rel)
            if rel not in self._pos:
                self._pos[rel] = len(self.images)
                self.images.append(rel)
                added += 1
        if added:
            self.save_manifest()
        return added

    def _size_of(self, i):
        rec = self.record(i)
        if rec.size:
            return rec.size
        return image_size(self.image_path(i))

    # -- import ----------------------------------------------------------------------------
    def _import_shape(self, i, shape, visibility, status, overwrite, face=1):
        while self.n_faces(i) < face:
            self.add_face(i)
        rec = self.record(i, face)
        if rec.status == "verified" and not overwrite:
            return False
        new = rec.copy()
        s = np.asarray(shape, dtype=np.float64)
        if s.shape != (self.template.n_points, 2):
            raise LandmarkFileError(f"{self.images[i]}: imported shape has {len(s)} points, "
                                    f"template {self.template.name!r} has {self.template.n_points}")
        new.points = s.copy()
        new.visibility = (np.where(np.isfinite(s[:, 0]), 2, 0) if visibility is None
                          else np.asarray(visibility, dtype=np.uint8))
        new.status = status
        self.save_record(new)
        return True

    def import_landmark_files(self, folder=None, status="verified", overwrite=False, suffixes=(".pts", ".asf")):
        """Import same-stem ``.pts``/``.asf`` files (in ``folder`` or beside each image).

        An image with several faces has one file per face, ``name_1.pts``, ``name_2.pts``, ...
        (the 300-W convention); ``name.pts`` is its only face.

        Returns
        -------
        dict
            ``{'imported': n, 'skipped': n, 'errors': [(file, message)]}``; a bad file is reported,
            never fatal.
        """
        from aam.landmarks import read_asf, read_pts

        out = {"imported": 0, "skipped": 0, "errors": []}
        for i, rel in enumerate(self.images):
            img = self.image_path(i)
            stem = os.path.splitext(os.path.basename(rel))[0]
            base = os.fspath(folder) if folder is not None else os.path.dirname(img)
            found = []
            for face in range(1, MAX_FACES + 1):
                ann = next((c for c in (os.path.join(base, f"{stem}_{face}{s}") for s in suffixes) if os.path.isfile(c)), None)
                if ann is None:
                    break
                found.append((face, ann))
            if not found:
                ann = next((c for c in (os.path.join(base, stem + s) for s in suffixes) if os.path.isfile(c)), None)
                found = [(1, ann)] if ann is not None else []
            for face, ann in found:
                try:
                    if ann.lower().endswith(".asf"):
                        shape = read_asf(ann, self.template.n_points).to_pixels(*self._size_of(i))
                    else:
                        shape = read_pts(ann, self.template.n_points)
                    if self._import_shape(i, shape, None, status, overwrite, face):
                        out["imported"] += 1
                    else:
                        out["skipped"] += 1
                except (LandmarkFileError, ImageLoadError, ProjectError) as e:
                    out["errors"].append((ann, str(e)))
        return out

    def import_pts(self, folder=None, status="verified", overwrite=False):
        """Import iBUG ``.pts`` files (see :meth:`import_landmark_files`)."""
        return self.import_landmark_files(folder, status, overwrite, suffixes=(".pts",))

    def import_asf(self, folder=None, status="verified", overwrite=False):
        """Import ``.asf`` files (see :meth:`import_landmark_files`)."""
        return self.import_landmark_files(folder, status, overwrite, suffixes=(".asf",))

    def import_coco(self, path, status="verified", overwrite=False):
        """Import a COCO keypoints file; annotations are matched to images by file name.

        Matching tries the relative path first, then the base name. Several annotations of one
        image are its faces 1, 2, ... in file order.
        """
        from aam.landmarks import read_coco

        coco = read_coco(path, self.template.n_points)
        by_base = {}
        for rel in self.images:
            by_base.setdefault(os.path.basename(rel), rel)
        out = {"imported": 0, "skipped": 0, "errors": []}
        seen = {}
        for a in coco.annotations:
            fn = a.file_name.replace("\\", "/")
            rel = fn if fn in self._pos else by_base.get(os.path.basename(fn))
            if rel is None:
                out["errors"].append((a.file_name, "no such image in the project"))
                continue
            seen[rel] = face = seen.get(rel, 0) + 1
            try:
                if self._import_shape(self._pos[rel], a.shape, a.visibility, status, overwrite, face):
                    out["imported"] += 1
                else:
                    out["skipped"] += 1
            except (LandmarkFileError, ProjectError) as e:
                out["errors"].append((a.file_name, str(e)))
        return out

    # -- export ----------------------------------------------------------------------------
    def _export_faces(self, statuses):
        return [(i, f) for i, f in self.face_list() if self.status(i, f) in statuses]

    def _export_indices(self, statuses):
        return sorted({i for i, _ in self._export_faces(statuses)})

    def _export_each(self, folder, statuses, suffix, write):
        """Call ``write(path, index, record)`` for every fully labelled face; returns the paths.

        An image with several faces gives ``name_1.pts``, ``name_2.pts`` ... (300-W), one face ``name.pts``.
        """
        os.makedirs(folder, exist_ok=True)
        out = []
        for i, f in self._export_faces(statuses):
            rec = self.record(i, f)
            if rec.n_labelled != self.template.n_points:
                continue
            stem = os.path.splitext(os.path.basename(self.images[i]))[0]
            if self.n_faces(i) > 1:
                stem += f"_{f}"
            p = os.path.join(folder, stem + suffix)
            write(p, i, rec)
            out.append(p)
        return out

    def export_pts(self, folder, statuses=("verified",)):
        """Write one ``.pts`` per fully labelled image (same stem) into ``folder``; returns the paths."""
        from aam.landmarks import write_pts

        return self._export_each(folder, statuses, ".pts", lambda p, i, rec: write_pts(p, rec.points))

    def export_asf(self, folder, statuses=("verified",)):
        """Write one ``.asf`` per fully labelled image into ``folder`` (paths from the template)."""
        from aam.landmarks import write_asf

        def write(p, i, rec):
            w, h = self._size_of(i)
            write_asf(p, rec.points, w, h, template=self.template, host_image=os.path.basename(self.images[i]))

        return self._export_each(folder, statuses, ".asf", write)

    def coco(self, statuses=("verified", "auto")):
        """The project as :class:`aam.landmarks.CocoKeypoints` (names and skeleton from the template);
        one annotation per face, the faces of an image share its ``image_id``."""
        from aam.landmarks import CocoAnnotation, CocoKeypoints, coco_skeleton

        anns = []
        for i, f in self._export_faces(statuses):
            rec = self.record(i, f)
            w, h = self._size_of(i)
            vis = rec.visibility.copy()
            vis[~np.isfinite(rec.points[:, 0])] = 0
            anns.append(CocoAnnotation(self.images[i], int(w), int(h), rec.points.copy(), vis, image_id=i + 1))
        return CocoKeypoints(list(self.template.point_names), coco_skeleton(self.template), anns, "face")

    def export_coco(self, path, statuses=("verified", "auto")):
        """Write a COCO keypoints JSON file; returns the number of annotations."""
        from aam.landmarks import write_coco

        c = self.coco(statuses)
        write_coco(path, c)
        return len(c.annotations)
