"""Guided capture of the performer's expressions (no Qt): prompt each basic action, keep good fits.

:class:`ExpressionCapture` is a small state machine fed with the per-frame component's results
(:class:`animator.face_pipeline.FaceResult`, e.g. the live dock's, or a video run through a
:class:`~animator.face_pipeline.FacePipeline`) and their times. For each of the seven basic
actions in turn it first counts down (``countdown_s``: "get ready"), then records for
``hold_s`` seconds: every frame whose fit the component accepted is kept for that action, a
rejected one (``FaceResult.accepted`` False: no face, a lost or implausible fit) is counted and
dropped. At the end :meth:`ExpressionCapture.database` builds the performer's
:class:`~animator.solve.expression_db.ExpressionDatabase` from the kept shapes
(:func:`animator.solve.project_db.database_from_tagged`; too few kept frames of an action raise
:class:`~animator.solve.project_db.MissingActionsError` naming it) and
:meth:`~ExpressionCapture.neutral_shapes` gives the neutral calibration (the 'normal' frames).

The live dock only shows :meth:`ExpressionCapture.prompt` and forwards results; a test drives the
same class from a video file with times taken from frame numbers.

Examples
--------
>>> cap = ExpressionCapture(hold_s=2.0, countdown_s=1.0)          # doctest: +SKIP
>>> cap.start(t=0.0)
>>> for k, frame in enumerate(frames):                              # doctest: +SKIP
...     cap.add(face.process(frame, continuous=True), t=k / fps)
>>> db = cap.database(template="ibug68")                            # doctest: +SKIP
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from aam.errors import ModelError
from animator.rig.actions import ACTION_LABELS, ACTIONS

#: what the performer is asked to do for each action
INSTRUCTIONS = {
    "normal": "Relax: a neutral face, looking at the camera",
    "mouth_opened": "Open your mouth wide",
    "smile": "Smile broadly",
    "right_eye_closed": "Close your RIGHT eye (the one on the image's left)",
    "left_eye_closed": "Close your LEFT eye (the one on the image's right)",
    "right_eyebrow_raised": "Raise your RIGHT eyebrow",
    "left_eyebrow_raised": "Raise your LEFT eyebrow",
}


@dataclass
class CapturePrompt:
    """What to show the performer now.

    Attributes
    ----------
    action : str or None
        The action being captured (None before the start and after the end).
    phase : str
        ``"idle"``, ``"countdown"`` (get ready), ``"hold"`` (frames are kept) or ``"done"``.
    seconds_left : float
        Until the phase ends.
    step, n_steps : int
        1-based position of the action and how many there are.
    kept, rejected : int
        Frames kept / rejected for this action so far.
    text : str
        One line for the screen.
    """

    action: str = None
    phase: str = "idle"
    seconds_left: float = 0.0
    step: int = 0
    n_steps: int = 0
    kept: int = 0
    rejected: int = 0
    text: str = ""


class ExpressionCapture:
    """Prompts every basic action in turn and keeps the accepted fits of each (module docstring).

    Parameters
    ----------
    actions : sequence of str
        The actions to capture, in order (default all seven, 'normal' first).
    hold_s : float
        Seconds each action is recorded.
    countdown_s : float
        Seconds of "get ready" before each action (frames are not kept).
    min_frames : int
        Kept frames each action needs for :meth:`database`.
    clock : callable
        Time source when :meth:`add` / :meth:`prompt` get no ``t`` (default ``time.monotonic``).

    Raises
    ------
    ModelError
        Unknown actions, no actions, or non-positive durations.
    """

    def __init__(self, actions=ACTIONS, hold_s=3.0, countdown_s=2.0, min_frames=5, clock=time.monotonic):
        self.actions = tuple(actions)
        if not self.actions or any(a not in ACTIONS for a in self.actions):
            raise ModelError(f"capture actions must be some of {', '.join(ACTIONS)}, got {actions!r}")
        if not (hold_s > 0 and countdown_s >= 0):
            raise ModelError(f"capture durations must be positive (hold {hold_s!r} s, countdown {countdown_s!r} s)")
        if int(min_frames) < 1:
            raise ModelError(f"min_frames must be at least 1, got {min_frames!r}")
        self.hold_s, self.countdown_s, self.min_frames = float(hold_s), float(countdown_s), int(min_frames)
        self.clock = clock
        self.reset()

    # ---------------------------------------------------------------- state

    def reset(self):
        """Forget everything captured (idle again)."""
        self.t0 = None
        self.shapes = {a: [] for a in self.actions}
        self.rejected = {a: 0 for a in self.actions}
        self.reasons = {a: [] for a in self.actions}

    def start(self, t=None):
        """Start the sequence now (or at time ``t``, seconds); previous captures are dropped."""
        self.reset()
        self.t0 = float(self.clock() if t is None else t)

    @property
    def duration_s(self):
        """Total length of the sequence."""
        return len(self.actions) * (self.countdown_s + self.hold_s)

    @property
    def started(self):
        return self.t0 is not None

    def _where(self, t):
        """``(step index or None, phase, seconds left)`` at time ``t``."""
        if self.t0 is None:
            return None, "idle", 0.0
        dt = t - self.t0
        per = self.countdown_s + self.hold_s
        k = int(dt // per) if dt >= 0 else 0
        if dt >= self.duration_s:
            return None, "done", 0.0
        r = dt - k * per
        if r < self.countdown_s:
            return k, "countdown", self.countdown_s - r
        return k, "hold", per - r

    def done(self, t=None):
        """Whether the sequence is over."""
        return self._where(float(self.clock() if t is None else t))[1] == "done"

    def prompt(self, t=None):
        """The :class:`CapturePrompt` at time ``t`` (default now)."""
        t = float(self.clock() if t is None else t)
        k, phase, left = self._where(t)
        n = len(self.actions)
        if phase == "idle":
            return CapturePrompt(n_steps=n, text="Press 'Capture my expressions' to start.")
        if phase == "done":
            kept = sum(len(v) for v in self.shapes.values())
            rej = sum(self.rejected.values())
            return CapturePrompt(phase="done", step=n, n_steps=n, kept=kept, rejected=rej,
                                 text=f"Done: {kept} frames kept, {rej} rejected. Review and save the database.")
        a = self.actions[k]
        secs = int(np.ceil(left - 1e-9))
        if phase == "countdown":
            text = f"{k + 1}/{n} {ACTION_LABELS[a]} in {secs}… {INSTRUCTIONS[a]}"
        else:
            text = f"{k + 1}/{n} {ACTION_LABELS[a]}: hold it! {secs} s ({len(self.shapes[a])} frames kept)"
        return CapturePrompt(a, phase, float(left), k + 1, n, len(self.shapes[a]), self.rejected[a], text)

    # ---------------------------------------------------------------- frames

    def add(self, result, t=None):
        """Feed one frame's :class:`~animator.face_pipeline.FaceResult`; returns whether it was kept.

        Only frames in an action's hold phase count: an accepted fit is kept for that action, a
        rejected one is counted (with its reason) and dropped.
        """
        t = float(self.clock() if t is None else t)
        k, phase, _ = self._where(t)
        if phase != "hold":
            return False
        a = self.actions[k]
        if not getattr(result, "accepted", False) or result.fitted_shape is None:
            self.rejected[a] += 1
            if len(self.reasons[a]) < 20:
                self.reasons[a].append(getattr(result, "reason", "") or "no fit")
            return False
        self.shapes[a].append(np.asarray(result.fitted_shape, dtype=np.float64).copy())
        return True

    def counts(self):
        """``{action: kept frames}``."""
        return {a: len(v) for a, v in self.shapes.items()}

    # ---------------------------------------------------------------- results

    def tagged(self):
        """``[(shape, action)]`` of every kept frame."""
        return [(s, a) for a in self.actions for s in self.shapes[a]]

    def neutral_shapes(self):
        """``(K, N, 2)`` kept 'normal' frames (the neutral calibration), or None when there are none."""
        s = self.shapes.get("normal") or []
        return np.stack(s) if s else None

    def database(self, template=None):
        """The performer's :class:`~animator.solve.expression_db.ExpressionDatabase` from the kept frames.

        Raises
        ------
        animator.solve.project_db.MissingActionsError
            An action has fewer than :attr:`min_frames` kept frames (or was not captured); the
            message names each and, where frames were rejected, why.
        """
        from animator.solve.project_db import MissingActionsError, database_from_tagged

        try:
            return database_from_tagged(self.tagged(), template=template, min_per_action=self.min_frames,
                                        source=f"guided capture: {sum(self.counts().values())} frames")
        except MissingActionsError as e:
            why = [f"{ACTION_LABELS[a]}: {self.rejected[a]} rejected ({self.reasons[a][0]})"
                   for a in e.missing if self.rejected.get(a)]
            raise MissingActionsError(f"{e}" + (". " + "; ".join(why) if why else "")
                                      + ". Capture again, facing the camera in good light.",
                                      e.missing, e.counts) from None
