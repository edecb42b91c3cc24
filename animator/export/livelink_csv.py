"""Live Link Face CSV: the layout of the files Epic's Live Link Face app records.

63 columns, in this order (:data:`LIVELINK_COLUMNS`): ``Timecode``, ``BlendShapeCount`` (always
61, the number of value columns that follow), the 52 ARKit blendshapes in UpperCamelCase in
Apple's order, then ``HeadYaw, HeadPitch, HeadRoll`` and the six eye rotations. One row per frame.

* ``Timecode`` is ``HH:MM:SS:FF.mmm``: hours, minutes, seconds, the frame number within the second
  at the timecode rate (the take's fps rounded to a whole number), then the thousandths of a frame.
  It counts from the take's ``start_seconds`` (time of day; 0 by default) and wraps at 24 h.
* Blendshape values are the take's channels (:mod:`animator.export.channels`) in [0, 1]; columns
  the mapping does not drive are 0. A frame without a face writes 0 everywhere (neutral).
* ``HeadYaw/HeadPitch/HeadRoll`` are the take's head pose in radians (pose-aware solver) or 0;
  the eye rotations are always 0 (we do not track gaze).
"""

from __future__ import annotations

import csv
import io
import math

import numpy as np

from aam.atomic import atomic_write_text
from animator.export.channels import ARKIT_BLENDSHAPES, default_channel_map, upper_camel
from animator.export.errors import ExportError

#: The 52 blendshape columns as Live Link Face spells them.
LIVELINK_BLENDSHAPES = tuple(upper_camel(n) for n in ARKIT_BLENDSHAPES)
#: Head and eye rotation columns after the blendshapes.
LIVELINK_ROTATIONS = ("HeadYaw", "HeadPitch", "HeadRoll", "LeftEyeYaw", "LeftEyePitch", "LeftEyeRoll",
                      "RightEyeYaw", "RightEyePitch", "RightEyeRoll")
#: The full header, 63 columns.
LIVELINK_COLUMNS = ("Timecode", "BlendShapeCount") + LIVELINK_BLENDSHAPES + LIVELINK_ROTATIONS
BLENDSHAPE_COUNT = len(LIVELINK_BLENDSHAPES) + len(LIVELINK_ROTATIONS)  # 61
assert len(LIVELINK_COLUMNS) == 63 and BLENDSHAPE_COUNT == 61


def timecode_rate(fps):
    """Whole-number timecode rate for a frame rate (29.97 -> 30; at least 1)."""
    return max(1, int(round(fps)))


def format_timecodes(seconds, fps):
    """``HH:MM:SS:FF.mmm`` strings for times in seconds (see the module docstring).

    Examples
    --------
    >>> format_timecodes([0.0, 1 / 30, 3661.5, 0.05], 30)
    ['00:00:00:00.000', '00:00:00:01.000', '01:01:01:15.000', '00:00:00:01.500']
    """
    rate = timecode_rate(fps)
    t = np.asarray(seconds, dtype=np.float64)
    # thousandths of a frame, as one integer, so carries (999.6 -> next frame) are exact
    milli = np.floor(t * rate * 1000.0 + 0.5).astype(np.int64)
    frames, frac = np.divmod(milli, 1000)
    secs, ff = np.divmod(frames, rate)
    mins, ss = np.divmod(secs, 60)
    hours, mm = np.divmod(mins, 60)
    hh = hours % 24
    return [f"{a:02d}:{b:02d}:{c:02d}:{d:02d}.{e:03d}" for a, b, c, d, e in
            zip(hh.tolist(), mm.tolist(), ss.tolist(), ff.tolist(), frac.tolist())]


def _columns_of(channel_map):
    """Index into :data:`LIVELINK_BLENDSHAPES` for each channel of the map."""
    index = []
    for n in channel_map.names:
        u = upper_camel(n)
        if u not in LIVELINK_BLENDSHAPES:
            src = f" (mapping file {channel_map.source})" if channel_map.source else ""
            raise ExportError(f"channel {n!r}{src} is not an ARKit blendshape; a Live Link Face CSV has only the 52 "
                              f"ARKit columns ({', '.join(ARKIT_BLENDSHAPES[:3])}, ...)")
        index.append(LIVELINK_BLENDSHAPES.index(u))
    return index


def format_livelink_csv(take, channel_map=None, decimals=6):
    """The Live Link Face CSV text of a :class:`~animator.export.take.Take`.

    Parameters
    ----------
    take : Take
    channel_map : ChannelMap, optional
        Default: :func:`~animator.export.channels.default_channel_map`. Every channel must be an
        ARKit name.
    decimals : int
        Digits after the point of the values.

    Raises
    ------
    ExportError
        A channel that is not one of the 52 ARKit blendshapes.
    """
    cmap = channel_map or default_channel_map()
    cols = _columns_of(cmap)
    # one %-template per row: the driven columns get a number, the rest a constant "0"
    slots = ["0"] * BLENDSHAPE_COUNT
    for c in cols:
        slots[c] = f"%.{decimals}f"
    has_pose = take.pose is not None
    if has_pose:
        for k in range(3):
            slots[len(LIVELINK_BLENDSHAPES) + k] = f"%.{decimals}f"
    template = "%s," + str(BLENDSHAPE_COUNT) + "," + ",".join(slots) + "\n"
    values = cmap.values(take.filled_actions())               # (N, C)
    order = np.argsort(cols, kind="stable")                  # template slots go in column order
    values = values[:, order]
    if has_pose:
        values = np.concatenate([values, take.filled_pose()], axis=1)
    values = np.round(values, decimals) + 0.0                # no "-0.000000"
    codes = format_timecodes(take.start_seconds + take.times, take.fps)
    rows = [template % ((tc,) + tuple(v)) for tc, v in zip(codes, values.tolist())]
    return ",".join(LIVELINK_COLUMNS) + "\n" + "".join(rows)


def write_livelink_csv(path, take, channel_map=None, decimals=6):
    """Write a Live Link Face CSV atomically (see :func:`format_livelink_csv`).

    Raises
    ------
    ExportError
        Unmappable channel, or the file cannot be written (the message names it).
    """
    text = format_livelink_csv(take, channel_map, decimals)
    try:
        atomic_write_text(path, text)
    except OSError as e:
        raise ExportError(f"{path}: cannot write the Live Link Face CSV ({e.strerror or e})") from None


def read_livelink_csv(path):
    """Read a Live Link Face CSV (ours or the app's).

    Returns
    -------
    header : list of str
    timecodes : list of str
    values : (N, 61) float64
        The value columns after ``BlendShapeCount``, in file order.

    Raises
    ------
    ExportError
        Unreadable file, a header that is not the 63 Live Link Face columns, bad numbers.
    """
    try:
        with open(path, newline="", encoding="utf-8") as f:
            text = f.read()
    except OSError as e:
        raise ExportError(f"{path}: cannot read ({e.strerror or e})") from None
    reader = csv.reader(io.StringIO(text))
    header = next(reader, None)
    if header is None or tuple(header) != LIVELINK_COLUMNS:
        raise ExportError(f"{path}: the header is not the 63 Live Link Face columns")
    codes, rows = [], []
    for line, r in enumerate(reader, start=2):
        if len(r) != len(LIVELINK_COLUMNS):
            raise ExportError(f"{path}: line {line} has {len(r)} fields, expected {len(LIVELINK_COLUMNS)}")
        try:
            if int(r[1]) != BLENDSHAPE_COUNT:
                raise ExportError(f"{path}: line {line}: BlendShapeCount {r[1]}, expected {BLENDSHAPE_COUNT}")
            v = [float(x) for x in r[2:]]
        except ValueError:
            raise ExportError(f"{path}: line {line}: bad number") from None
        if not all(math.isfinite(x) for x in v):
            raise ExportError(f"{path}: line {line}: non-finite value")
        codes.append(r[0])
        rows.append(v)
    return header, codes, np.array(rows, dtype=np.float64).reshape(-1, BLENDSHAPE_COUNT)
