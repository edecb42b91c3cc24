"""Our six expressive basic actions as ARKit-named blendshape channels.

Left/right convention
---------------------
ARKit names sides after the **subject's own** left and right (``eyeBlinkLeft`` closes the
subject's left eye, which a camera in front sees on the image's right). So do our action ids
(:mod:`animator.rig.actions`), so the mapping keeps the side: ``left_eye_closed`` ->
``eyeBlinkLeft``. Checked on the rendered default head: ``left_eye_closed`` moves the vertices at
head x > 0, the subject's left, which the renderer shows on the image's right.

Default mapping (:data:`DEFAULT_CHANNELS`)::

    jawOpen           = mouth_opened
    mouthSmileLeft    = smile
    mouthSmileRight   = smile
    eyeBlinkLeft      = left_eye_closed
    eyeBlinkRight     = right_eye_closed
    browOuterUpLeft   = left_eyebrow_raised
    browOuterUpRight  = right_eyebrow_raised
    browInnerUp       = 0.5 left_eyebrow_raised + 0.5 right_eyebrow_raised

This is the split of ARKit face units the default head's actions are built from
(:data:`animator.rig.actions.ANNY_TARGETS`), so a rig with ARKit shapes driven by these channels
makes the face our head makes. The head's own corrections to MakeHuman's units
(:data:`~animator.rig.actions.ANNY_CORRECTIVES`: its closing eyes also raise the lower lid with
``eyeSquint``) are left out: a receiver's ``eyeBlink`` closes its own eye. 'normal' has
no channel (it is what is left when every channel is 0); it stays in our own weights CSV.

User mapping file
-----------------
A JSON object (all keys optional)::

    {
      "format": "aam-workbench-channels", "version": 1,
      "channels": {"jawOpen": {"mouth_opened": 1.0}, ...},   # replaces the default table
      "rename":   {"browInnerUp": "BrowsUp"},                 # channel -> new name
      "scale":    {"jawOpen": 0.8},                           # channel -> factor
      "drop":     ["browInnerUp"],                            # channels to leave out
      "clamp":    true                                        # clip values to [0, 1]
    }

``channels`` is applied first, then ``drop``, ``scale`` and ``rename`` (``drop`` and ``scale``
use the names before renaming). Every problem raises :class:`~animator.export.errors.ExportError`
naming the file and the key.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass

import numpy as np

from animator.export.errors import ExportError
from animator.rig.actions import ANNY_TARGETS, EXPRESSIVE_ACTIONS

#: The 52 ARKit blendshape names in Apple's order (the order of Live Link Face's CSV columns).
ARKIT_BLENDSHAPES = (
    "eyeBlinkLeft", "eyeLookDownLeft", "eyeLookInLeft", "eyeLookOutLeft", "eyeLookUpLeft", "eyeSquintLeft",
    "eyeWideLeft", "eyeBlinkRight", "eyeLookDownRight", "eyeLookInRight", "eyeLookOutRight", "eyeLookUpRight",
    "eyeSquintRight", "eyeWideRight", "jawForward", "jawRight", "jawLeft", "jawOpen", "mouthClose", "mouthFunnel",
    "mouthPucker", "mouthRight", "mouthLeft", "mouthSmileLeft", "mouthSmileRight", "mouthFrownLeft",
    "mouthFrownRight", "mouthDimpleLeft", "mouthDimpleRight", "mouthStretchLeft", "mouthStretchRight",
    "mouthRollLower", "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper", "mouthPressLeft", "mouthPressRight",
    "mouthLowerDownLeft", "mouthLowerDownRight", "mouthUpperUpLeft", "mouthUpperUpRight", "browDownLeft",
    "browDownRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight", "cheekPuff", "cheekSquintLeft",
    "cheekSquintRight", "noseSneerLeft", "noseSneerRight", "tongueOut",
)
assert len(ARKIT_BLENDSHAPES) == 52

#: Default channel table: ARKit name -> {action id: share}, built from the default rig's recipe.
DEFAULT_CHANNELS = {}
for _action in EXPRESSIVE_ACTIONS:
    for _name, _share in ANNY_TARGETS[_action]:
        DEFAULT_CHANNELS.setdefault(_name, {})[_action] = float(_share)
# Apple's order, so every writer lists the channels the same way
DEFAULT_CHANNELS = {n: DEFAULT_CHANNELS[n] for n in ARKIT_BLENDSHAPES if n in DEFAULT_CHANNELS}

MAPPING_FORMAT = "aam-workbench-channels"
MAPPING_VERSION = 1
MAX_MAPPING_BYTES = 1_000_000


def upper_camel(name):
    """``jawOpen`` -> ``JawOpen`` (the spelling of Live Link Face files)."""
    return name[:1].upper() + name[1:]


@dataclass(frozen=True)
class ChannelMap:
    """A linear map from the six action weights ``b`` to named channel values.

    Attributes
    ----------
    names : tuple of str
        Channel names, in output order.
    matrix : (C, 6) float64
        ``values = matrix @ b`` (then clipped to [0, 1] when ``clamp``).
    clamp : bool
    source : str or None
        The mapping file it came from (None: the built-in table).
    """

    names: tuple
    matrix: np.ndarray
    clamp: bool = True
    source: str | None = None

    def __post_init__(self):
        m = np.asarray(self.matrix, dtype=np.float64)
        if m.shape != (len(self.names), len(EXPRESSIVE_ACTIONS)):
            raise ExportError(f"channel map: matrix must be ({len(self.names)}, {len(EXPRESSIVE_ACTIONS)}), got {m.shape}")
        m.setflags(write=False)
        object.__setattr__(self, "matrix", m)
        object.__setattr__(self, "names", tuple(self.names))

    def __len__(self):
        return len(self.names)

    def values(self, actions):
        """Channel values of one frame ``(6,)`` or many ``(N, 6)`` action-weight rows.

        Non-finite weights (a frame without a face) give 0.
        """
        b = np.asarray(actions, dtype=np.float64)
        b = np.where(np.isfinite(b), b, 0.0)
        v = b @ self.matrix.T
        return np.clip(v, 0.0, 1.0) if self.clamp else v

    def as_dict(self):
        """``{channel: {action: share}}`` (zero shares left out), the ``channels`` JSON form."""
        return {n: {a: float(s) for a, s in zip(EXPRESSIVE_ACTIONS, row) if s != 0.0}
                for n, row in zip(self.names, self.matrix)}


def _matrix(table):
    names = list(table)
    m = np.zeros((len(names), len(EXPRESSIVE_ACTIONS)))
    for i, n in enumerate(names):
        for a, s in table[n].items():
            m[i, EXPRESSIVE_ACTIONS.index(a)] = s
    return names, m


def default_channel_map():
    """The built-in ARKit mapping (:data:`DEFAULT_CHANNELS`)."""
    names, m = _matrix(DEFAULT_CHANNELS)
    return ChannelMap(names, m)


def _number(path, where, x):
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        raise ExportError(f"{path}: {where} must be a finite number, got {x!r}")
    return float(x)


def _name(path, where, x):
    if not isinstance(x, str) or not x.strip() or any(c in x for c in "\x00\n\r,\""):
        raise ExportError(f"{path}: {where} must be a non-empty channel name without commas, quotes or line breaks, "
                          f"got {x!r}")
    return x


def channel_map_from_dict(data, path="<mapping>"):
    """Build a :class:`ChannelMap` from the parsed JSON of a mapping file (see the module docstring).

    Parameters
    ----------
    data : dict
    path : str
        Named in error messages.

    Raises
    ------
    ExportError
        Unknown keys or actions, bad numbers or names, duplicate channel names.
    """
    if not isinstance(data, dict):
        raise ExportError(f"{path}: a channel mapping must be a JSON object, got {type(data).__name__}")
    known = {"format", "version", "channels", "rename", "scale", "drop", "clamp", "comment"}
    extra = sorted(set(data) - known)
    if extra:
        raise ExportError(f"{path}: unknown key(s) {', '.join(map(repr, extra))}; expected some of {', '.join(sorted(known))}")
    if "format" in data and data["format"] != MAPPING_FORMAT:
        raise ExportError(f"{path}: 'format' must be {MAPPING_FORMAT!r}, got {data['format']!r}")
    if "version" in data and data["version"] != MAPPING_VERSION:
        raise ExportError(f"{path}: mapping version {data['version']!r} (this program reads {MAPPING_VERSION})")

    table = {n: dict(s) for n, s in DEFAULT_CHANNELS.items()}
    if "channels" in data:
        ch = data["channels"]
        if not isinstance(ch, dict) or not ch:
            raise ExportError(f"{path}: 'channels' must be a non-empty object {{channel: {{action: share}}}}")
        table = {}
        for n, shares in ch.items():
            _name(path, "a key of 'channels'", n)
            if not isinstance(shares, dict):
                raise ExportError(f"{path}: channels[{n!r}] must be an object {{action: share}}, got {shares!r}")
            row = {}
            for a, s in shares.items():
                if a not in EXPRESSIVE_ACTIONS:
                    raise ExportError(f"{path}: channels[{n!r}] names unknown action {a!r}; expected one of "
                                      f"{', '.join(EXPRESSIVE_ACTIONS)} ('normal' has no channel)")
                row[a] = _number(path, f"channels[{n!r}][{a!r}]", s)
            table[n] = row
    drop = data.get("drop", [])
    if not isinstance(drop, list):
        raise ExportError(f"{path}: 'drop' must be a list of channel names")
    for n in drop:
        if n not in table:
            raise ExportError(f"{path}: 'drop' names unknown channel {n!r}; channels are {', '.join(table)}")
        del table[n]
    scale = data.get("scale", {})
    if not isinstance(scale, dict):
        raise ExportError(f"{path}: 'scale' must be an object {{channel: factor}}")
    for n, f in scale.items():
        if n not in table:
            raise ExportError(f"{path}: 'scale' names unknown channel {n!r}; channels are {', '.join(table)}")
        f = _number(path, f"scale[{n!r}]", f)
        table[n] = {a: s * f for a, s in table[n].items()}
    rename = data.get("rename", {})
    if not isinstance(rename, dict):
        raise ExportError(f"{path}: 'rename' must be an object {{channel: new name}}")
    for n in rename:
        if n not in table:
            raise ExportError(f"{path}: 'rename' names unknown channel {n!r}; channels are {', '.join(table)}")
    renamed = {}
    for n, row in table.items():
        new = _name(path, f"rename[{n!r}]", rename[n]) if n in rename else n
        if new in renamed:
            raise ExportError(f"{path}: two channels are both named {new!r}")
        renamed[new] = row
    if not renamed:
        raise ExportError(f"{path}: the mapping leaves no channel")
    clamp = data.get("clamp", True)
    if not isinstance(clamp, bool):
        raise ExportError(f"{path}: 'clamp' must be true or false, got {clamp!r}")
    names, m = _matrix(renamed)
    return ChannelMap(names, m, clamp=clamp, source=os.fspath(path))


def load_channel_map(path):
    """Read a user mapping file (JSON, see the module docstring); ``None`` gives the default map.

    Raises
    ------
    ExportError
        Missing, unreadable, too large, not JSON, or an invalid mapping; the message names ``path``.
    """
    if path is None:
        return default_channel_map()
    path = os.fspath(path)
    try:
        size = os.path.getsize(path)
        if size > MAX_MAPPING_BYTES:
            raise ExportError(f"{path}: {size} bytes is too large for a channel mapping (limit {MAX_MAPPING_BYTES})")
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except OSError as e:
        raise ExportError(f"{path}: cannot read the channel mapping ({e.strerror or e})") from None
    except UnicodeDecodeError:
        raise ExportError(f"{path}: the channel mapping is not UTF-8 text") from None
    try:
        data = json.loads(text)
    except ValueError as e:
        raise ExportError(f"{path}: not valid JSON ({e})") from None
    return channel_map_from_dict(data, path)
