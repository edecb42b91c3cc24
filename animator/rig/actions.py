"""The seven basic actions of the paper (§3.1) and their canonical order.

``normal`` is the neutral face (mesh ``M0``, mean shape ``s0``); the six others carry a blendshape
delta ``M_i`` and a 2-D shape delta ``s_i``. "Right" and "left" always mean the **subject's** side,
as in iBUG-68 where points 36-41 are the subject's right eye, which appears on the image's left.
"""

ACTIONS = (
    "normal",
    "mouth_opened",
    "smile",
    "right_eye_closed",
    "left_eye_closed",
    "right_eyebrow_raised",
    "left_eyebrow_raised",
)
"""All seven action ids, neutral first."""

EXPRESSIVE_ACTIONS = ACTIONS[1:]
"""The six actions with a delta, in the order of every weight vector ``b`` in the animator."""

ACTION_LABELS = {
    "normal": "Normal",
    "mouth_opened": "Mouth opened",
    "smile": "Smile",
    "right_eye_closed": "Right eye closed",
    "left_eye_closed": "Left eye closed",
    "right_eyebrow_raised": "Right eyebrow raised",
    "left_eyebrow_raised": "Left eyebrow raised",
}
"""Human-readable names for menus, plots and CSV headers."""

# The mirror image of each action (subject's left <-> right); used when flipping tagged images.
MIRROR = {
    "normal": "normal",
    "mouth_opened": "mouth_opened",
    "smile": "smile",
    "right_eye_closed": "left_eye_closed",
    "left_eye_closed": "right_eye_closed",
    "right_eyebrow_raised": "left_eyebrow_raised",
    "left_eyebrow_raised": "right_eyebrow_raised",
}

# ARKit-named face units that make up each action, with their share. MakeHuman/anny names use
# ``Left``/``Right`` suffixes, ICT-FaceKit ``_L``/``_R``; both mean the subject's side.
ANNY_TARGETS = {
    "mouth_opened": (("jawOpen", 1.0),),
    "smile": (("mouthSmileLeft", 1.0), ("mouthSmileRight", 1.0)),
    "right_eye_closed": (("eyeBlinkRight", 1.0),),
    "left_eye_closed": (("eyeBlinkLeft", 1.0),),
    # browInnerUp is one symmetric unit; each side's raise takes half of it, so raising both
    # brows gives the full inner raise.
    "right_eyebrow_raised": (("browOuterUpRight", 1.0), ("browInnerUp", 0.5)),
    "left_eyebrow_raised": (("browOuterUpLeft", 1.0), ("browInnerUp", 0.5)),
}

# What the MakeHuman head adds to those face units so that its action looks as a face does; the
# ARKit channels an export drives (animator.export.channels) stay the face units above, since a
# receiver's own eyeBlink closes its own eye. A closing eye raises the lower lid too: MakeHuman's
# eyeBlink alone drops the upper lid onto the lower one where it hangs, so the closed lids met
# 0.118 eye widths (corner to corner) below the line of the eye corners, in a downward arc; on the
# 29 closed eyes annotated in the shared LFPW/HELEN photos they meet 0.040 below it (the scanned
# ICT-FaceKit head: 0.065). With eyeSquint at 2 the lower lid rises 0.3 cm and the lids meet 0.045
# below it (at 1: 0.074); the blink's scaling (animator.rig.head.blinks_meet_at_one) still closes
# them at weight 1.
ANNY_CORRECTIVES = {
    "right_eye_closed": (("eyeSquintRight", 2.0),),
    "left_eye_closed": (("eyeSquintLeft", 2.0),),
}

ICT_TARGETS = {
    "mouth_opened": (("jawOpen", 1.0),),
    "smile": (("mouthSmile_L", 1.0), ("mouthSmile_R", 1.0)),
    "right_eye_closed": (("eyeBlink_R", 1.0),),
    "left_eye_closed": (("eyeBlink_L", 1.0),),
    "right_eyebrow_raised": (("browOuterUp_R", 1.0), ("browInnerUp_R", 1.0)),
    "left_eyebrow_raised": (("browOuterUp_L", 1.0), ("browInnerUp_L", 1.0)),
}


def action_index(name):
    """Index of ``name`` in :data:`ACTIONS`; raises ``ValueError`` naming the valid ids."""
    try:
        return ACTIONS.index(name)
    except ValueError:
        raise ValueError(f"unknown basic action {name!r}; expected one of {', '.join(ACTIONS)}") from None
