"""A recorded take: frame times, per-frame action weights and (optionally) the head pose.

A :class:`Take` is what every exporter writes. It comes from the ``animate`` command's frame
loop, from the Animate tab's results, from the live dock's recorder (:class:`TakeRecorder`) or
from one of our weights CSV files (:func:`read_weights_csv`).

Head pose
---------
``pose`` holds ``(yaw, pitch, roll)`` in **radians** per frame, in the renderer's convention
(:mod:`animator.rig.rotation`): the head rotation is ``R = Rz(roll) Rx(pitch) Ry(yaw)``;
positive yaw turns the face towards the camera's +x (image right, the subject's left), positive
pitch tips it down, positive roll turns it counter-clockwise on screen. :func:`pose_angles`
converts a rotation matrix (e.g. the pose-aware solver's) into these angles. Frames without a
pose hold NaN; writers put 0 there.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass

import numpy as np

from animator.export.errors import ExportError
from animator.rig.actions import EXPRESSIVE_ACTIONS

N_ACTIONS = len(EXPRESSIVE_ACTIONS)


def pose_angles(R):
    """``(yaw, pitch, roll)`` in radians of a rotation ``R = Rz(roll) Rx(pitch) Ry(yaw)``
    (:func:`animator.rig.rotation.angles_from_rotation`, in radians).

    Parameters
    ----------
    R : (3, 3) array_like
        Head-to-camera rotation (e.g. from :class:`animator.solve.solver.PoseAwareSolver`).

    Examples
    --------
    >>> from animator.rig.rotation import rotation_matrix
    >>> np.round(np.degrees(pose_angles(rotation_matrix(20, -10, 5))), 6)
    array([ 20., -10.,   5.])
    """
    from animator.rig.rotation import angles_from_rotation  # the one home of the convention
    return np.radians(angles_from_rotation(np.asarray(R, dtype=np.float64).reshape(3, 3)))


def solver_head_pose(solver):
    """The last frame's ``(yaw, pitch, roll)`` (radians) of a pose-aware solver, or None.

    :class:`animator.solve.solver.PoseAwareSolver` with a pinhole camera keeps the last solved
    ``(R, t, b)``; other solvers have no pose.
    """
    last = solver.last_pose  # only PoseAwareSolver with a camera solves a pose
    if last is None:
        return None
    return pose_angles(last[0])


@dataclass
class Take:
    """A sequence of solved frames.

    Attributes
    ----------
    fps : float
        Frame rate the take is played back at (glTF key times, Live Link timecode).
    actions : (N, 6) float64
        Action weights ``b`` (:data:`EXPRESSIVE_ACTIONS` order); NaN rows: no face that frame.
    times : (N,) float64
        Seconds from the start of the take, increasing; default ``arange(N) / fps``.
    pose : (N, 3) float64 or None
        ``(yaw, pitch, roll)`` radians (see the module docstring); NaN where unknown.
    start_seconds : float
        Time of day of the first frame (for the Live Link timecode); 0 = 00:00:00:00.
    name : str
    """

    fps: float
    actions: np.ndarray
    times: np.ndarray = None
    pose: np.ndarray = None
    start_seconds: float = 0.0
    name: str = "take"

    def __post_init__(self):
        if not (isinstance(self.fps, (int, float)) and math.isfinite(self.fps) and 0 < self.fps <= 1000):
            raise ExportError(f"take {self.name!r}: fps must be in (0, 1000], got {self.fps!r}")
        self.fps = float(self.fps)
        a = np.asarray(self.actions, dtype=np.float64)
        if a.ndim == 1 and a.size == 0:
            a = a.reshape(0, N_ACTIONS)
        if a.ndim != 2 or a.shape[1] not in (N_ACTIONS, N_ACTIONS + 1):
            raise ExportError(f"take {self.name!r}: actions must be (N, {N_ACTIONS}), got {a.shape}")
        if a.shape[1] == N_ACTIONS + 1:  # seven weights with 'normal' first: the neutral carries no delta
            a = a[:, 1:]
        self.actions = np.ascontiguousarray(a)
        n = len(a)
        if self.times is None:
            self.times = np.arange(n, dtype=np.float64) / self.fps
        else:
            t = np.asarray(self.times, dtype=np.float64).ravel()
            if t.shape != (n,):
                raise ExportError(f"take {self.name!r}: {len(t)} frame times for {n} frames")
            if n and (not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0)):
                raise ExportError(f"take {self.name!r}: frame times must be finite and strictly increasing")
            self.times = t
        if self.pose is not None:
            p = np.asarray(self.pose, dtype=np.float64)
            if p.shape != (n, 3):
                raise ExportError(f"take {self.name!r}: pose must be ({n}, 3) yaw/pitch/roll, got {p.shape}")
            self.pose = p

    @property
    def n_frames(self):
        """Number of frames ``N``."""
        return len(self.actions)

    @property
    def duration(self):
        """Seconds from the first frame to the end of the last (``N / fps`` for an even take)."""
        return float(self.times[-1] + 1.0 / self.fps) if self.n_frames else 0.0

    @property
    def face(self):
        """``(N,)`` bool: the frame had a solved face (finite weights)."""
        return np.all(np.isfinite(self.actions), axis=1)

    def filled_actions(self):
        """Actions with no-face frames set to 0 (neutral), for writers that need a number."""
        return np.where(np.isfinite(self.actions), self.actions, 0.0)

    def filled_pose(self):
        """``(N, 3)`` pose with unknown entries (or no pose at all) as 0."""
        if self.pose is None:
            return np.zeros((self.n_frames, 3))
        return np.where(np.isfinite(self.pose), self.pose, 0.0)

    @classmethod
    def from_results(cls, results, fps, name="take"):
        """A take from :class:`animator.live.pipeline.LiveResult` objects (one frame each).

        Results without weights (no face) become NaN rows.
        """
        rows = []
        for r in results:
            w = getattr(r, "weights", None)
            rows.append(np.asarray(w.actions, dtype=np.float64) if w is not None else np.full(N_ACTIONS, np.nan))
        return cls(fps=fps, actions=np.array(rows).reshape(-1, N_ACTIONS), name=name)


class TakeRecorder:
    """Collects frames while recording (the live dock's Record button, the CLI's frame loop).

    Examples
    --------
    >>> rec = TakeRecorder(fps=30)
    >>> rec.start()
    >>> rec.add(np.zeros(6), t=0.0)
    >>> rec.add(np.full(6, 0.5), t=0.04)
    >>> take = rec.stop()
    >>> take.n_frames, take.times.tolist()
    (2, [0.0, 0.04])
    """

    def __init__(self, fps=30.0, name="take"):
        self.fps = float(fps)
        self.name = name
        self.recording = False
        self._rows, self._times, self._pose = [], [], []
        self._t0 = None
        self._any_pose = False

    def start(self):
        """Forget what was recorded and start a new take."""
        self._rows, self._times, self._pose = [], [], []
        self._t0 = None
        self._any_pose = False
        self.recording = True

    @property
    def n_frames(self):
        return len(self._rows)

    def add(self, actions, t=None, pose=None):
        """Record one frame (ignored unless recording).

        Parameters
        ----------
        actions : (6,) array_like or None
            Action weights, or None for a frame without a face.
        t : float, optional
            Capture time in seconds (any origin; the first frame becomes 0). Default: the
            frame's index / fps. Frames whose time does not increase are given the previous time
            plus 1 / (1000 fps), so the take stays strictly increasing.
        pose : (3,) array_like, optional
            ``(yaw, pitch, roll)`` radians.
        """
        if not self.recording:
            return
        b = np.full(N_ACTIONS, np.nan) if actions is None else np.asarray(actions, dtype=np.float64).ravel()
        if len(b) == N_ACTIONS + 1:
            b = b[1:]
        if len(b) != N_ACTIONS:
            raise ValueError(f"expected {N_ACTIONS} action weights, got {len(b)}")
        if t is None:
            t = len(self._rows) / self.fps
        else:
            if self._t0 is None:
                self._t0 = float(t)
            t = float(t) - self._t0
        if self._times and t <= self._times[-1]:
            t = self._times[-1] + 1.0 / (1000.0 * self.fps)
        self._rows.append(b)
        self._times.append(t)
        if pose is not None:
            self._any_pose = True
            self._pose.append(np.asarray(pose, dtype=np.float64).reshape(3))
        else:
            self._pose.append(np.full(3, np.nan))

    def stop(self):
        """Stop recording; returns the :class:`Take` (possibly empty)."""
        self.recording = False
        return self.take()

    def take(self):
        """The frames recorded so far as a :class:`Take`."""
        acts = np.array(self._rows).reshape(-1, N_ACTIONS)
        pose = np.array(self._pose).reshape(-1, 3) if self._any_pose else None
        return Take(fps=self.fps, actions=acts, times=np.array(self._times, dtype=np.float64), pose=pose,
                    name=self.name)


def read_weights_csv(path, fps=30.0):
    """A :class:`Take` from the ``animate`` command's weights CSV (``--out``).

    The ``b_<action>`` columns are the action weights; rows with ``face`` = 0 become NaN.
    A ``time`` column (our ARKit-named CSV has one) gives the frame times; otherwise
    ``frame / fps``.

    Raises
    ------
    ExportError
        Unreadable file, missing columns or bad numbers (named with the line).
    """
    try:
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.reader(f)
            header = next(reader, None)
            if header is None:
                raise ExportError(f"{path}: empty file, expected a weights CSV header")
            cols = [f"b_{a}" for a in EXPRESSIVE_ACTIONS]
            missing = [c for c in cols + ["face"] if c not in header]
            if missing:
                raise ExportError(f"{path}: not a weights CSV (missing column(s) {', '.join(missing)})")
            ix = [header.index(c) for c in cols]
            iface = header.index("face")
            itime = header.index("time") if "time" in header else None
            rows, times = [], []
            for line, r in enumerate(reader, start=2):
                try:
                    if r[iface].strip() in ("1", "True", "true"):
                        rows.append([float(r[i]) for i in ix])
                    else:
                        rows.append([math.nan] * N_ACTIONS)
                    if itime is not None:
                        times.append(float(r[itime]))
                except (IndexError, ValueError):
                    raise ExportError(f"{path}: line {line}: bad or missing number") from None
    except OSError as e:
        raise ExportError(f"{path}: cannot read ({e.strerror or e})") from None
    return Take(fps=fps, actions=np.array(rows).reshape(-1, N_ACTIONS), times=times if itime is not None else None,
                name=str(path))
