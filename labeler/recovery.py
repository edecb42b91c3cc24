"""Recovery journal (no Qt): unsaved edits survive a crash or a kill.

Every edit appends one JSON line ``{"seq", "time", "record", "crc"}`` to ``recovery.jsonl`` in the
project folder and fsyncs it, so the line is on disk before the editor moves on. ``crc`` is the
CRC-32 of the canonical JSON of the other fields: a line torn by a crash mid-write (or damaged
later) fails the check and is skipped, never trusted. Saving the project clears the journal.

A failed append (disk full, folder read-only) truncates the file back to where it was, so no torn
line is left and every earlier entry stays. The journal keeps a small emergency reserve file
(``recovery.reserve``) beside it: when the disk fills up, the reserve is deleted to make room
and the edit is still journalled; it is put back once there is space again.

Entries name a face by its number (``record.face``). Before a face of an image is removed (and the
later faces renumbered, :meth:`labeler.project.Project.remove_face`) the image's edits are saved
and :meth:`RecoveryJournal.forget_image` drops its entries, so no entry is ever applied to a face
that took another's number.

On open, :meth:`RecoveryJournal.pending` returns, per image, the last intact journalled record that
differs from what is saved — what the user would lose without recovery.

Examples
--------
>>> j = RecoveryJournal(project.folder)          # doctest: +SKIP
>>> j.append(record)                              # after each edit
>>> j.pending(project)                            # after a crash: {rel: ImageRecord}
>>> j.restore(project); j.clear()
"""

import errno
import json
import os
import time
import zlib

from aam.atomic import atomic_write_bytes
from aam.errors import ProjectError

from .project import JOURNAL_FILE, ImageRecord
RESERVE_FILE = "recovery.reserve"
RESERVE_BYTES = 128 * 1024
MAX_JOURNAL_BYTES = 512_000_000


class _JournalDamage(Exception):
    """A journal line holds a JSON constant (NaN, Infinity) the journal never writes."""


def _reject_constant(name):
    raise _JournalDamage(name)


def _canon(obj):
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


class RecoveryJournal:
    """Append-only journal of unsaved image records for one project folder."""

    def __init__(self, folder):
        self.folder = os.path.abspath(os.fspath(folder))
        self.path = os.path.join(self.folder, JOURNAL_FILE)
        self.reserve_path = os.path.join(self.folder, RESERVE_FILE)
        self._seq = 0
        self._f = None
        self.used_reserve = False

    # -- writing ----------------------------------------------------------------------------
    def _file(self):
        if self._f is None or self._f.closed:
            self._f = open(self.path, "ab", buffering=0)
        return self._f

    def ensure_reserve(self):
        """Create the emergency reserve file if it is missing (quietly skipped when there is no space)."""
        if os.path.exists(self.reserve_path):
            return True
        try:
            fd = os.open(self.reserve_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except OSError:
            return False
        try:
            try:
                os.posix_fallocate(fd, 0, RESERVE_BYTES)
            except AttributeError:  # no posix_fallocate (macOS, Windows): write the bytes
                os.write(fd, b"\0" * RESERVE_BYTES)
            os.fsync(fd)
        except OSError:
            os.close(fd)
            os.unlink(self.reserve_path)
            return False
        os.close(fd)
        self.used_reserve = False
        return True

    def append(self, record, sync=True):
        """Journal the current state of one image's record (durable once this returns with ``sync``).

        Raises
        ------
        OSError
            The line could not be written even after freeing the reserve; the journal is as it
            was before the call (no partial line).
        """
        self._seq += 1
        body = {"seq": self._seq, "time": time.time(), "record": record.to_dict()}
        body["crc"] = zlib.crc32(_canon(body).encode("utf-8")) & 0xFFFFFFFF
        line = (_canon(body) + "\n").encode("utf-8")
        f = self._file()
        # A torn previous line (crash mid-append) would glue onto this one; a leading newline
        # keeps the new entry on a line of its own, and empty lines are ignored on read.
        if f.tell() > 0 and not self._ends_with_newline():
            line = b"\n" + line
        try:
            self._write_line(f, line, sync)
        except OSError as e:
            if e.errno not in (errno.ENOSPC, errno.EDQUOT) or not os.path.exists(self.reserve_path):
                raise
            os.unlink(self.reserve_path)  # the disk is full: give the reserve to the journal
            self.used_reserve = True
            self._write_line(f, line, sync)

    def _write_line(self, f, line, sync):
        start = os.fstat(f.fileno()).st_size
        try:
            view = memoryview(line)
            while view:
                n = os.write(f.fileno(), view)
                view = view[n:]
            if sync:
                os.fsync(f.fileno())
        except OSError:
            try:
                os.ftruncate(f.fileno(), start)  # never leave a torn line behind
            except OSError:
                pass
            raise

    def _ends_with_newline(self):
        try:
            with open(self.path, "rb") as r:
                r.seek(-1, os.SEEK_END)
                return r.read(1) == b"\n"
        except OSError:
            return True

    def clear(self):
        """Forget every journalled edit (call after the project is saved)."""
        self.close()
        try:
            os.unlink(self.path)
        except FileNotFoundError:
            pass
        self._seq = 0

    def forget_image(self, image):
        """Drop every journalled edit of one image (all its faces); the other lines stay as they are.

        For an image whose edits are saved and whose faces are about to be renumbered
        (:meth:`labeler.project.Project.remove_face` refuses while the journal names the image).
        The journal is rewritten atomically, so a crash leaves either the old or the new one.

        Parameters
        ----------
        image : str
            The image's project-relative path.

        Returns
        -------
        int
            How many entries were dropped.
        """
        self.close()
        keep, dropped = [], 0
        for raw in self._raw_lines():
            d = self._checked_line(raw)
            rec = d["record"] if d is not None else None
            if isinstance(rec, dict) and rec.get("image") == image:
                dropped += 1
            else:
                keep.append(raw + b"\n")  # damaged lines too: they are skipped on read, as before
        if dropped:
            atomic_write_bytes(self.path, b"".join(keep))
        return dropped

    def close(self):
        """Close the journal file (it stays on disk)."""
        if self._f is not None and not self._f.closed:
            self._f.close()
        self._f = None

    # -- reading ----------------------------------------------------------------------------
    def entries(self, n_points):
        """Intact entries as ``(seq, time, ImageRecord)``, in file order; damaged lines are skipped.

        Returns
        -------
        entries : list
        n_damaged : int
            Lines that failed the checksum or did not parse.
        """
        out, bad = [], 0
        for raw in self._raw_lines():
            entry = self._parse_line(raw, n_points)
            if entry is None:
                bad += 1
            else:
                out.append(entry)
        if out:
            self._seq = max(self._seq, max(s for s, _, _ in out))
        return out, bad

    def _raw_lines(self):
        """The journal's non-empty lines (stripped bytes); none when there is no journal.

        Raises
        ------
        ProjectError
            The file is implausibly large (it is not read).
        """
        if not os.path.isfile(self.path):
            return
        if os.path.getsize(self.path) > MAX_JOURNAL_BYTES:
            raise ProjectError(f"{self.path}: recovery journal is implausibly large; not read")
        with open(self.path, "rb") as f:
            for raw in f:
                raw = raw.strip()
                if raw:
                    yield raw

    @staticmethod
    def _checked_line(raw):
        """One journal line as its object (``seq``, ``time``, ``record``; the checksum taken off and
        verified), or None when it is damaged.

        Damage (a torn write, a flipped bit, a hand edit) is recognised by explicit checks: not
        UTF-8 JSON, not an object with ``crc``/``seq``/``time``/``record``, a ``crc`` that is not an
        integer, or a checksum mismatch. Anything else is a bug and propagates.
        """
        try:
            d = json.loads(raw.decode("utf-8"), parse_constant=_reject_constant)
        except (UnicodeDecodeError, json.JSONDecodeError, RecursionError, _JournalDamage):
            return None
        if not isinstance(d, dict) or not {"crc", "seq", "time", "record"} <= d.keys():
            return None
        crc = d.pop("crc")
        if not isinstance(crc, int) or isinstance(crc, bool):
            return None
        if zlib.crc32(_canon(d).encode("utf-8")) & 0xFFFFFFFF != crc:
            return None
        return d

    def _parse_line(self, raw, n_points):
        """``(seq, time, ImageRecord)`` of one journal line, or None when it is damaged
        (:meth:`_checked_line`, a ``seq`` or ``time`` of the wrong type, or a record
        :meth:`ImageRecord.from_dict` rejects)."""
        d = self._checked_line(raw)
        if d is None:
            return None
        seq, stamp = d["seq"], d["time"]
        if not isinstance(seq, int) or isinstance(seq, bool):
            return None
        if not isinstance(stamp, (int, float)) or isinstance(stamp, bool):
            return None
        try:
            rec = ImageRecord.from_dict(d["record"], n_points, source=self.path)
        except ProjectError:
            return None
        return seq, float(stamp), rec

    def pending(self, project):
        """``{face key: ImageRecord}``: the latest journalled edit of each image face that differs
        from its saved annotation (the key is the relative image path, ``path#2`` for a second
        face; images or faces no longer in the project are dropped)."""
        entries, _ = self.entries(project.template.n_points)
        last = {}
        for _, _, rec in entries:
            last[rec.key] = rec
        out = {}
        for key, rec in last.items():
            if rec.image not in project._pos or rec.face > project.n_faces(rec.image):
                continue
            try:
                saved = project.record(rec.image, rec.face)
            except ProjectError:
                saved = None  # the saved file is damaged: the journal is the best copy we have
            if not rec.same_content(saved):
                out[key] = rec
        return out

    def restore(self, project, save=True):
        """Apply :meth:`pending` to the project (saving each record when ``save``); returns the paths.

        A record whose annotation file on disk is damaged replaces it only in memory unless
        ``save``; the damaged file is kept beside it as ``.corrupt`` before being overwritten.
        """
        from .project import _ck

        pend = self.pending(project)
        for rec in pend.values():
            ck = _ck(rec.image, rec.face)
            if save:
                p = project.record_path(rec.image, rec.face)
                try:
                    project.record(rec.image, rec.face)
                except ProjectError:
                    if os.path.exists(p):
                        os.replace(p, p + ".corrupt")
                    project._records.pop(ck, None)
                    project._seen.pop(ck, None)
                project.save_record(rec, stamp=True)
            else:
                project._records[ck] = rec
        return sorted(pend)
