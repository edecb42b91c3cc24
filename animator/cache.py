"""Where the animator keeps what it downloads and converts (the default head, baked tables).

The root is ``$AAM_WORKBENCH_CACHE`` when set, else ``$XDG_CACHE_HOME/aam-workbench``, else
``~/.cache/aam-workbench``. Nothing here is ever written into the repository.
"""

import os


def cache_root():
    """The workbench's cache folder (not created)."""
    root = os.environ.get("AAM_WORKBENCH_CACHE")
    if root:
        return os.path.abspath(os.path.expanduser(root))
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "aam-workbench")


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
