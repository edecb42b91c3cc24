"""Crash-safe file writes: a reader sees either the old file or the new one, never a mix.

Write to a temporary file in the same folder, flush, fsync, then ``os.replace`` over the target and
fsync the folder, so the rename itself survives a power cut.
"""

import json
import os
import stat
import tempfile


def atomic_write_bytes(path, data):
    """Write ``data`` to ``path`` atomically.

    Parameters
    ----------
    path : str or os.PathLike
        Destination file; its folder must exist.
    data : bytes
        The complete new content.
    """
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    # The temp name adds ~14 characters; cut the stem so a 255-character target name still works.
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path)[:200] + ".", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "wb") as f:
            # mkstemp creates the file 0600; without this every save would make the user's file
            # private (unreadable to the rest of a shared labelling group).
            _copy_mode(f.fileno(), path)
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    _fsync_folder(folder)


def atomic_write_text(path, text, encoding="utf-8"):
    """Write ``text`` to ``path`` atomically (see :func:`atomic_write_bytes`)."""
    atomic_write_bytes(path, text.encode(encoding))


def atomic_write_json(path, obj, indent=1):
    """Serialise ``obj`` as JSON (NaN/inf rejected) and write it atomically."""
    atomic_write_text(path, json.dumps(obj, indent=indent, allow_nan=False) + "\n")


def _copy_mode(fd, path):
    """Give the temp file the mode of the file it replaces, or the umask default for a new one."""
    try:
        mode = stat.S_IMODE(os.stat(path).st_mode)
    except OSError:
        mode = 0o666 & ~_UMASK
    try:
        os.fchmod(fd, mode)
    except (OSError, AttributeError):  # no fchmod on Windows; the file keeps its default mode
        pass


def _read_umask():
    try:  # Linux reports it without changing it (no race with other threads creating files)
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_UMASK = _read_umask()


def _fsync_folder(folder):
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # not every platform lets us open a folder
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
