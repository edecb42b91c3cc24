"""Our own per-frame weights CSV, with action ids or ARKit channel names as columns.

``names="actions"`` (default)::

    frame,time,face,normal,mouth_opened,...,left_eyebrow_raised,b_mouth_opened,...,b_left_eyebrow_raised

the seven normalised weights (neutral first, summing to 1) and the six action weights ``b`` that
drive the head; :func:`animator.export.take.read_weights_csv` reads it back.

``names="arkit"``::

    frame,time,face,jawOpen,mouthSmileLeft,...,browOuterUpRight[,head_yaw,head_pitch,head_roll]

the channels of a :class:`~animator.export.channels.ChannelMap` (pose in radians when the take
has one). Frames without a face have ``face`` = 0 and empty value cells.
"""

from __future__ import annotations

import numpy as np

from aam.atomic import atomic_write_text
from animator.export.channels import default_channel_map
from animator.export.errors import ExportError
from animator.rig.actions import ACTIONS, EXPRESSIVE_ACTIONS

NAME_STYLES = ("actions", "arkit")


def format_weights_csv(take, names="actions", channel_map=None, decimals=6):
    """CSV text of a take (see the module docstring).

    Parameters
    ----------
    take : animator.export.take.Take
    names : {"actions", "arkit"}
    channel_map : ChannelMap, optional
        For ``names="arkit"``; default :func:`~animator.export.channels.default_channel_map`.
    decimals : int
    """
    from animator.solve.solver import normalise_weights

    if names not in NAME_STYLES:
        raise ExportError(f"weights CSV column names must be one of {', '.join(NAME_STYLES)}, got {names!r}")
    face = take.face
    acts = take.filled_actions()
    if names == "actions":
        header = ["frame", "time", "face"] + list(ACTIONS) + [f"b_{a}" for a in EXPRESSIVE_ACTIONS]
        values = np.concatenate([normalise_weights(acts).reshape(-1, len(ACTIONS)), acts], axis=1)
    else:
        cmap = channel_map or default_channel_map()
        header = ["frame", "time", "face"] + list(cmap.names)
        values = cmap.values(acts).reshape(-1, len(cmap))
        if take.pose is not None:
            header += ["head_yaw", "head_pitch", "head_roll"]
            values = np.concatenate([values, take.filled_pose()], axis=1)
    values = np.round(values, decimals) + 0.0
    num = ",".join([f"%.{decimals}f"] * values.shape[1])
    empty = "," * (values.shape[1] - 1)
    lines = [",".join(header)]
    for k, (t, ok, v) in enumerate(zip(take.times.tolist(), face.tolist(), values.tolist())):
        lines.append(f"{k},{t:.6f},1," + num % tuple(v) if ok else f"{k},{t:.6f},0," + empty)
    return "\n".join(lines) + "\n"


def write_weights_csv(path, take, names="actions", channel_map=None, decimals=6):
    """Write :func:`format_weights_csv` atomically; :class:`ExportError` names the file on failure."""
    text = format_weights_csv(take, names, channel_map, decimals)
    try:
        atomic_write_text(path, text)
    except OSError as e:
        raise ExportError(f"{path}: cannot write the weights CSV ({e.strerror or e})") from None
