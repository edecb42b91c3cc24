"""The ``animate`` command's ``--export``, ``--stream`` and related options.

:func:`add_export_arguments` adds the options to the sub-command's parser;
:class:`AnimateExport` is what the frame loop calls: :meth:`~AnimateExport.from_args` before the
loop (a bad address, format, file name or mapping file fails at once, before any fitting),
:meth:`~AnimateExport.add` once per frame (records the frame and streams it), and
:meth:`~AnimateExport.finish` after the loop (writes the export file).

Format rule for ``--export FILE``: ``--export-format`` when given (``livelink``, ``glb``, ``csv``),
else by extension: ``.glb`` = glTF binary with the head, ``.csv`` = Live Link Face CSV. Our own
weights CSV with ARKit column names: ``--export-format csv --arkit-names``.
"""

from __future__ import annotations

import sys

import numpy as np

from animator.export.errors import ExportError
from animator.export.writer import EXPORT_FORMATS, export_format_for, write_export


def add_export_arguments(parser):
    """Add ``--export``, ``--export-format``, ``--arkit-names``, ``--channels`` and ``--stream``."""
    g = parser.add_argument_group("export and streaming")
    g.add_argument("--export", metavar="FILE",
                   help="also write the animation: .glb (glTF head + morph-target animation) or .csv (Live Link Face); "
                        "see --export-format")
    g.add_argument("--export-format", choices=tuple(EXPORT_FORMATS),
                   help="format of --export instead of the extension's: livelink, glb, or csv (our weights CSV)")
    g.add_argument("--arkit-names", action="store_true",
                   help="with --export-format csv: ARKit channel names as columns instead of action ids")
    g.add_argument("--channels", metavar="MAPPING.json",
                   help="channel mapping file (rename/scale the ARKit channels) for --export and --stream")
    g.add_argument("--stream", metavar="osc://HOST:PORT",
                   help="stream each frame over the VMC protocol (OSC/UDP; port 39539 when omitted)")
    return g


class AnimateExport:
    """Records a take for ``--export`` and streams frames for ``--stream`` (see the module docstring).

    Parameters
    ----------
    export : str or None
    export_format : str or None
    arkit_names : bool
    channels : str or None
        Mapping file path.
    stream : str or None
        ``osc://HOST:PORT``.
    log : file, optional
        Where messages go (default stderr).
    """

    def __init__(self, export=None, export_format=None, arkit_names=False, channels=None, stream=None, log=None):
        from animator.export.channels import load_channel_map

        self.log = log or sys.stderr
        self.path = export
        self.channel_map = load_channel_map(channels)
        self.format = export_format_for(export, export_format) if export else None
        if self.format == "livelink":
            from animator.export.livelink_csv import _columns_of
            _columns_of(self.channel_map)  # every channel must be an ARKit column: fail before fitting
        self.arkit_names = bool(arkit_names)
        self.streamer = None
        if stream:
            from animator.export.vmc import VmcStreamer
            self.streamer = VmcStreamer(stream, self.channel_map, on_error=self._stream_error)
        self.indices, self.rows, self.poses = [], [], []
        self.head = None

    @classmethod
    def from_args(cls, args):
        """From the parsed ``animate`` arguments; raises :class:`ExportError` for bad options."""
        return cls(export=getattr(args, "export", None), export_format=getattr(args, "export_format", None),
                   arkit_names=getattr(args, "arkit_names", False), channels=getattr(args, "channels", None),
                   stream=getattr(args, "stream", None))

    @property
    def active(self):
        """Whether anything is exported or streamed."""
        return self.path is not None or self.streamer is not None

    def _stream_error(self, message):
        print(f"warning: {message}", file=self.log)

    def add(self, frame, res, solver=None, head=None):
        """One frame: ``frame`` (its ``index``), the pipeline result ``res`` (its ``weights``, None
        without a face), the solver (for the head pose of a pose-aware solver) and the head."""
        if not self.active:
            return
        if head is not None:
            self.head = head
        w = getattr(res, "weights", None)
        actions = np.asarray(w.actions, dtype=np.float64) if w is not None else None
        if self.streamer is not None:
            self.streamer.send(actions)
        if self.path is not None:
            from animator.export.take import solver_head_pose
            self.indices.append(int(getattr(frame, "index", len(self.indices))))
            self.rows.append(actions if actions is not None else np.full(6, np.nan))
            pose = solver_head_pose(solver) if (w is not None and solver is not None) else None
            self.poses.append(pose if pose is not None else np.full(3, np.nan))

    def take(self, fps):
        """The recorded frames as a :class:`~animator.export.take.Take` (times = frame index / fps)."""
        from animator.export.take import Take

        idx = np.asarray(self.indices, dtype=np.float64)
        pose = np.array(self.poses).reshape(-1, 3)
        return Take(fps=fps, actions=np.array(self.rows).reshape(-1, 6), times=(idx - idx[0]) / fps if len(idx) else None,
                    pose=pose if np.isfinite(pose).any() else None, name="animate")

    def finish(self, fps):
        """Close the stream and write the export file; returns the exit status (0, or 2 on an error)."""
        status = 0
        if self.streamer is not None:
            print(self.streamer.status(), file=self.log)
            self.streamer.close()
        if self.path is not None:
            try:
                fmt = write_export(self.path, self.take(fps), self.format, head=self.head,
                                   channel_map=self.channel_map, arkit_names=self.arkit_names)
            except ExportError as e:
                print(f"error: {e}", file=self.log)
                return 2
            print(f"{len(self.rows)} frames exported ({EXPORT_FORMATS[fmt]}) -> {self.path}", file=self.log)
        return status
