"""One entry point for every animation file: :func:`write_export` picks the format.

Format rule (the CLI's ``--export FILE [--export-format F]``, the GUI's *Export animation*):

* ``format`` given: ``livelink`` (Live Link Face CSV), ``glb`` (glTF 2.0 binary with the head),
  ``csv`` (our weights CSV; ``arkit_names=True`` uses the ARKit channel names as columns);
* otherwise by the file's extension: ``.glb`` -> ``glb``, ``.csv`` -> ``livelink``; any other
  extension is refused (name the format).
"""

from __future__ import annotations

import os

from animator.export.errors import ExportError

#: format id -> what it is
EXPORT_FORMATS = {
    "livelink": "Live Link Face CSV (63 columns, ARKit names)",
    "glb": "glTF 2.0 binary: head, morph targets, weights animation",
    "csv": "aam-workbench weights CSV (action ids, or ARKit names with arkit_names)",
}
_BY_EXTENSION = {".glb": "glb", ".csv": "livelink"}

#: file-dialog filter -> (format, arkit_names, extension), for the GUI's *Export animation*
DIALOG_FILTERS = {
    "glTF binary: head + morph-target animation (*.glb)": ("glb", False, ".glb"),
    "Live Link Face CSV (*.csv)": ("livelink", False, ".csv"),
    "Weights CSV, action ids (*.csv)": ("csv", False, ".csv"),
    "Weights CSV, ARKit names (*.csv)": ("csv", True, ".csv"),
}


def dialog_choice(path, selected_filter):
    """``(path, format, arkit_names)`` for a save dialog's answer; the filter's extension is
    appended when the name has none."""
    fmt, arkit, ext = DIALOG_FILTERS.get(selected_filter, (None, False, ""))
    p = os.fspath(path)
    if fmt is not None and not os.path.splitext(p)[1]:
        p += ext
    return p, fmt, arkit


def export_format_for(path, format=None):
    """The format id :func:`write_export` uses for ``path`` (see the module docstring).

    Raises
    ------
    ExportError
        Unknown format, or an extension that names none.
    """
    if format is not None:
        if format not in EXPORT_FORMATS:
            raise ExportError(f"unknown export format {format!r}; expected one of {', '.join(EXPORT_FORMATS)}")
        return format
    ext = os.path.splitext(os.fspath(path))[1].lower()
    if ext in _BY_EXTENSION:
        return _BY_EXTENSION[ext]
    hint = " (only binary glTF is written: use .glb)" if ext == ".gltf" else ""
    raise ExportError(f"{path}: cannot tell the export format from the extension {ext or '(none)'!r}{hint}; "
                      f"use .glb or .csv, or name the format ({', '.join(EXPORT_FORMATS)})")


def write_export(path, take, format=None, head=None, channel_map=None, arkit_names=False):
    """Write a take to ``path`` in the chosen format, atomically.

    Parameters
    ----------
    path : str or os.PathLike
    take : animator.export.take.Take
    format : str, optional
        One of :data:`EXPORT_FORMATS`; default from the extension.
    head : animator.rig.head.HeadMesh, optional
        The head for ``glb`` (default: :func:`animator.rig.head.default_head`).
    channel_map : animator.export.channels.ChannelMap, optional
        For ``livelink`` and ARKit-named ``csv``.
    arkit_names : bool
        ``csv`` only: channel names instead of action ids.

    Returns
    -------
    str
        The format id written.

    Raises
    ------
    ExportError
        Bad format or file name, unmappable channels, or the file cannot be written.
    """
    fmt = export_format_for(path, format)
    folder = os.path.dirname(os.path.abspath(os.fspath(path)))
    if not os.path.isdir(folder):
        raise ExportError(f"{path}: the folder {folder} does not exist")
    if fmt == "livelink":
        from animator.export.livelink_csv import write_livelink_csv
        write_livelink_csv(path, take, channel_map)
    elif fmt == "csv":
        from animator.export.weights_csv import write_weights_csv
        write_weights_csv(path, take, names="arkit" if arkit_names else "actions", channel_map=channel_map)
    else:
        from animator.export.gltf import write_glb
        if head is None:
            from animator.rig.head import default_head
            head = default_head()
        write_glb(path, head, take)
    return fmt
