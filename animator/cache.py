"""Where the animator keeps what it downloads and converts (the default head, baked tables).

This is the one place that decides where the user's cache folder is: the head, the sample
projects, the skin LUTs and the peer benchmarks' virtual environments all live under
:func:`cache_root`. The root is ``$AAM_WORKBENCH_CACHE`` when set, else
``$XDG_CACHE_HOME/aam-workbench``, else ``%LOCALAPPDATA%\\aam-workbench\\cache`` on Windows, else
``~/.cache/aam-workbench``. Nothing here is ever written into the repository.
"""

import os
import sys


def cache_root():
    """The workbench's cache folder (not created).

    Returns
    -------
    str
        Absolute path: ``$AAM_WORKBENCH_CACHE``, else ``$XDG_CACHE_HOME/aam-workbench``, else
        ``%LOCALAPPDATA%\\aam-workbench\\cache`` (Windows), else ``~/.cache/aam-workbench``.
    """
    root = os.environ.get("AAM_WORKBENCH_CACHE")
    if root:
        return os.path.abspath(os.path.expanduser(root))
    if os.environ.get("XDG_CACHE_HOME"):
        return os.path.join(os.path.abspath(os.environ["XDG_CACHE_HOME"]), "aam-workbench")
    if sys.platform == "win32" and os.environ.get("LOCALAPPDATA"):
        return os.path.join(os.environ["LOCALAPPDATA"], "aam-workbench", "cache")
    return os.path.join(os.path.expanduser("~"), ".cache", "aam-workbench")


def user_cache_dir(*parts):
    """A folder under :func:`cache_root`, created if needed.

    Parameters
    ----------
    *parts : str
        Sub-folder names, e.g. ``user_cache_dir("heads")``.

    Returns
    -------
    str
        Absolute path of the (existing) folder.
    """
    d = os.path.join(cache_root(), *parts)
    os.makedirs(d, exist_ok=True)
    return d


def file_sha256(path):
    """Hex SHA-256 of a file's bytes."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def fetch_pinned(requirement, filename, sha256, *, subfolder, env_var, error, binary=True, max_bytes=None,
                 progress=None, timeout=600):
    """Path of one pinned PyPI file in the cache, fetched once with ``pip download --no-deps``.

    Parameters
    ----------
    requirement : str
        E.g. ``"anny==0.6.2"``; with ``--no-deps`` nothing else (torch...) is pulled in.
    filename : str
        The file pip leaves (wheel or source archive).
    sha256 : str
        Its expected hash; anything else is refused, and a damaged cached copy fetched again.
    subfolder : str
        Cache sub-folder to keep it in.
    env_var : str
        Environment variable that may name an already downloaded copy (offline machines).
    error : type
        The :class:`~aam.errors.WorkbenchError` subclass raised when pip fails or the hash differs.
    binary : bool
        Wheel only (``--only-binary``) or source only (``--no-binary``).
    max_bytes : int, optional
        Refuse a larger download.
    progress : callable, optional
        ``progress(done, total, message)``.
    """
    import shutil
    import subprocess
    import sys
    import tempfile

    from aam.errors import file_error

    report = progress or (lambda *a: None)
    folder = user_cache_dir(subfolder)
    dest = os.path.join(folder, filename)
    given = os.environ.get(env_var)
    if given and not os.path.exists(dest) and os.path.isfile(given):
        if file_sha256(given) != sha256:
            raise file_error(error, given, f"not the {requirement} file {filename} (sha256 differs)")
        shutil.copyfile(given, dest + ".part")
        os.replace(dest + ".part", dest)
    if os.path.exists(dest):
        if file_sha256(dest) == sha256:
            return dest
        os.unlink(dest)  # a damaged earlier download: fetch it again
    report(0, 1, f"downloading {requirement} with pip")
    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        cmd = [sys.executable, "-m", "pip", "download", "--no-deps",
               *(["--only-binary=:all:"] if binary else ["--no-binary", ":all:"]),
               "--disable-pip-version-check", "-q", requirement, "-d", tmp]
        try:
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        except (OSError, subprocess.TimeoutExpired) as e:
            raise error(f"cannot download {requirement}: {e}") from None
        got = os.path.join(tmp, filename)
        if r.returncode != 0 or not os.path.exists(got):
            tail = [ln for ln in (r.stderr or r.stdout or "").strip().splitlines() if ln.strip()][-3:]
            raise error(f"cannot download {requirement} (pip exit {r.returncode}; no network?): " + " | ".join(tail))
        if max_bytes is not None and os.path.getsize(got) > max_bytes:
            raise error(f"{filename} is {os.path.getsize(got)} bytes (limit {max_bytes}); refusing it")
        if file_sha256(got) != sha256:
            raise error(f"downloaded {filename} has an unexpected sha256; refusing to use it")
        os.replace(got, dest)
    report(1, 1, f"downloaded {filename}")
    return dest
