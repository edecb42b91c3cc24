"""Reading user files with a size limit, so a huge, growing or device file is refused, not slurped.

Every loader of the workbench reads through :func:`read_limited` / :func:`read_limited_text`, so
they all refuse the same things with the same words, in the error family of the caller.
"""

import os

from .errors import file_error


def read_limited(path, limit, cls, what="file"):
    """The bytes of ``path``, or ``cls`` naming the file when it cannot be read or exceeds ``limit``.

    Parameters
    ----------
    path : str or os.PathLike
    limit : int
        Largest accepted size in bytes.
    cls : type
        The :class:`~aam.errors.WorkbenchError` subclass to raise.
    what : str
        How the message names the file ("template", ".pts file" ...).
    """
    path = os.fspath(path)
    try:
        size = os.path.getsize(path)
    except (OSError, ValueError) as e:  # ValueError: a NUL byte in the path
        raise file_error(cls, path, f"cannot read {what} ({getattr(e, 'strerror', None) or e})") from None
    if size > limit:
        raise file_error(cls, path, f"{what} is too large ({size:,} bytes, limit {limit:,})")
    try:
        with open(path, "rb") as f:
            # One byte past the limit: a device or a file still growing has no honest size.
            data = f.read(limit + 1)
    except OSError as e:
        raise file_error(cls, path, f"cannot read {what} ({e.strerror or e})") from None
    if len(data) > limit:
        raise file_error(cls, path, f"{what} is too large (over {limit:,} bytes)")
    return data


def read_limited_text(path, limit, cls, what="file"):
    """Like :func:`read_limited`, decoded as UTF-8 (a byte-order mark is dropped)."""
    data = read_limited(path, limit, cls, what)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise file_error(cls, path, f"{what} is not text (bad UTF-8)") from None
