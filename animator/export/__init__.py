"""Animation that leaves the workbench: ARKit-named channels, files and live streams.

Nothing here imports Qt; the CLI (``aam-workbench animate --export/--stream``), the Animate tab and
the live dock call these functions.

* :mod:`~animator.export.channels` - our six expressive actions as ARKit blendshape channels
  (subject's own left/right, as ARKit), optionally renamed or scaled by a user JSON file.
* :mod:`~animator.export.take` - a recorded take: frame times, action weights, optional head pose.
* :mod:`~animator.export.livelink_csv` - the Live Link Face CSV (63 columns).
* :mod:`~animator.export.weights_csv` - our own weights CSV, with action or ARKit column names.
* :mod:`~animator.export.gltf` - glTF 2.0 binary: the head, its blendshapes as morph targets and
  one morph-weight animation.
* :mod:`~animator.export.vmc` - the VMC protocol over OSC (UDP), one bundle per frame.
* :func:`write_export` - one entry point that picks the format from the file name.
"""

from animator.export.errors import ExportError  # noqa: F401
from animator.export.take import Take, TakeRecorder  # noqa: F401
from animator.export.writer import EXPORT_FORMATS, export_format_for, write_export  # noqa: F401

__all__ = ["EXPORT_FORMATS", "ExportError", "Take", "TakeRecorder", "export_format_for", "write_export"]
