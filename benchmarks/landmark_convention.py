"""Where 300-W annotators put the lower-nose and mouth points, against the default head's landmarks.
``python -m benchmarks.landmark_convention``.

Two of the head's landmark groups follow the annotators' convention rather than a visible
feature: along a closed mouth's lips nothing marks where 49, 50, 58, 59 or the inner corners
60/64 sit, and 32-34 sit on the nose's smooth lower outline. :mod:`animator.rig.head_landmarks`
places them as the annotated photos do (``MOUTH_SPACING``, the 32-34 layout); this benchmark
measures those conventions on labelled photos (default: LFPW train and HELEN test, which no
benchmark scores on) and the neutral default head side by side.

Photos used: near-frontal faces (the nose tip 30 within ``--max-turn`` eye distances of the jaw
ends' midpoint, across the eye line); for the mouth, closed ones (inner lips 62-66 less than
``--max-opening`` eye distances apart). Per face, in the face's frame (the outer eye corners 36 to
45 give the right axis; eye distances as units):

* ``mouth_spacing``: each mouth point's position between the corners 48 (0) and 54 (1), each
  mirror pair averaged (49 with 53, 60 with 64 ...);
* ``nose``: 31/35 and 32/34 above 33 (their mean), 31-35 and 32-34 apart.

Prints one JSON line last: ``photos`` (the means and standard deviations, the face counts),
``head`` (the same measures of :func:`animator.rig.head.default_head`'s neutral landmarks) and
``head_minus_photos``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from benchmarks.realism import face_frame, labelled_photos

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_FOLDERS = (os.path.join(HERE, "..", "..", "shared", "datasets", "lfpw", "trainset"),
                   os.path.join(HERE, "..", "..", "shared", "datasets", "helen", "testset"))
#: mirror pairs of the mouth points measured (the subject's right first)
MOUTH_PAIRS = ((49, 53), (50, 52), (59, 55), (58, 56), (60, 64), (61, 63), (67, 65))


def turn(shape):
    """How far the nose tip sits from the jaw ends' midpoint across the face, in eye distances."""
    g = np.asarray(shape, dtype=np.float64)
    right, _, d = face_frame(g)
    return abs(float((g[30] - (g[0] + g[16]) / 2) @ right)) / d


def opening(shape):
    """The inner lips' gap (62 to 66) in eye distances."""
    g = np.asarray(shape, dtype=np.float64)
    _, up, d = face_frame(g)
    return float((g[62] - g[66]) @ up) / d


def mouth_spacing(shape):
    """Each point of :data:`MOUTH_PAIRS` between the corners 48 (0) and 54 (1), pairs averaged."""
    g = np.asarray(shape, dtype=np.float64)
    right, _, _ = face_frame(g)
    a, b = g[48] @ right, g[54] @ right
    f = (g @ right - a) / (b - a)
    return {str(i): float((f[i] + 1.0 - f[j]) / 2) for i, j in MOUTH_PAIRS}


def nose_layout(shape):
    """31/35 and 32/34 above 33 and their spreads, in eye distances."""
    g = np.asarray(shape, dtype=np.float64)
    right, up, d = face_frame(g)
    h = g @ up / d
    x = g @ right / d
    return {"31_35_above_33": float((h[31] + h[35]) / 2 - h[33]), "32_34_above_33": float((h[32] + h[34]) / 2 - h[33]),
            "31_35_apart": float(x[35] - x[31]), "32_34_apart": float(x[34] - x[32])}


def photo_conventions(shapes, max_turn=0.1, max_opening=0.02):
    """Means and standard deviations of :func:`mouth_spacing` and :func:`nose_layout` over the
    near-frontal (closed-mouth, for the mouth) ``shapes``; ValueError when none qualifies."""
    frontal = [s for s in shapes if turn(s) <= max_turn]
    closed = [s for s in frontal if opening(s) < max_opening]
    if not closed:
        raise ValueError(f"no near-frontal closed-mouth face among {len(shapes)} shapes")

    def stats(rows):
        keys = rows[0].keys()
        return {k: {"mean": float(np.mean([r[k] for r in rows])), "sd": float(np.std([r[k] for r in rows]))}
                for k in keys}
    return {"n_frontal": len(frontal), "n_closed_mouth": len(closed),
            "mouth_spacing": stats([mouth_spacing(s) for s in closed]),
            "nose": stats([nose_layout(s) for s in frontal])}


def head_conventions(head):
    """The same measures on the neutral head's landmarks seen from the front (x, -y)."""
    p = head.landmark_points()[:, :2] * [1.0, -1.0]
    return {"mouth_spacing": mouth_spacing(p), "nose": nose_layout(p)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="*", default=list(DEFAULT_FOLDERS),
                    help="folders of labelled photos (image + 68-point .pts); default LFPW train and HELEN test")
    ap.add_argument("--max-turn", type=float, default=0.1)
    ap.add_argument("--max-opening", type=float, default=0.02)
    args = ap.parse_args(argv)
    shapes = []
    try:
        for f in args.folders:
            shapes += [g for _, g in labelled_photos(f)]
        photos = photo_conventions(shapes, args.max_turn, args.max_opening)
    except ValueError as e:
        ap.error(str(e))
    from animator.rig.head import default_head

    head = head_conventions(default_head())
    diff = {group: {k: round(head[group][k] - photos[group][k]["mean"], 4) for k in head[group]}
            for group in ("mouth_spacing", "nose")}
    print(json.dumps({"benchmark": "landmark_convention", "folders": [os.path.abspath(f) for f in args.folders],
                      "n_faces": len(shapes), "photos": photos, "head": head, "head_minus_photos": diff,
                      "max_turn": args.max_turn, "max_opening": args.max_opening}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
