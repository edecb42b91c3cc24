"""Where 300-W annotators put the lower-nose, mouth and jaw points, against the default head's landmarks.
``python -m benchmarks.landmark_convention``.

Three of the head's landmark groups follow the annotators' convention rather than a visible
feature: along a closed mouth's lips nothing marks where 49, 50, 58, 59 or the inner corners
60/64 sit, 32-34 sit on the nose's smooth lower outline, and nothing on the jaw's outline marks
points 1-7 and 9-15. :mod:`animator.rig.head_landmarks` places the first two as the annotated
photos do (``MOUTH_SPACING``, the 32-34 layout), :mod:`animator.rig.contour_landmarks` spaces the
jaw points as they do; this benchmark measures those conventions on labelled photos (default:
LFPW train and HELEN test, which no benchmark scores on) and the default head side by side.

Photos used: near-frontal faces (the nose tip 30 within ``--max-turn`` eye distances of the jaw
ends' midpoint, across the eye line); for the mouth, closed ones (inner lips 62-66 less than
``--max-opening`` eye distances apart). Per face, in the face's frame (the outer eye corners 36 to
45 give the right axis; eye distances as units):

* ``mouth_spacing``: each mouth point's position between the corners 48 (0) and 54 (1), each
  mirror pair averaged (49 with 53, 60 with 64 ...);
* ``nose``: 31/35 and 32/34 above 33 (their mean), 31-35 and 32-34 apart;
* ``jaw_gaps``: the 16 distances between consecutive jaw points, the near side's first (the side
  the nose turned away from), for the near-frontal faces and for faces turned ``--turned`` eye
  distances (the nose tip that far from the jaw ends' midpoint; default 0.15-0.3, where the
  photos' mean, 0.22, is the default head's at 10 degrees of yaw), with each side's ``evenness``
  (largest gap over smallest).

Prints one JSON line last: ``photos`` (the means and standard deviations, the face counts),
``head`` (the same measures of :func:`animator.rig.head.default_head`'s neutral landmarks; the
jaw's from :func:`animator.rig.contour_landmarks.contour_landmark_points` seen from the front and
turned as far as the photos' turned faces are on average, by :func:`turn`) and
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


def jaw_gaps(shape):
    """The 16 gaps between consecutive jaw points 0-16 in eye distances, the near side's first.

    The near side is the one the nose tip 30 turned away from (the jaw ends' midpoint as the
    reference); for a face turned the other way the order is reversed, so that turned faces of
    both directions can be averaged."""
    g = np.asarray(shape, dtype=np.float64)
    right, _, d = face_frame(g)
    gaps = np.linalg.norm(np.diff(g[:17], axis=0), axis=1) / d
    return gaps if (g[30] - (g[0] + g[16]) / 2) @ right >= 0 else gaps[::-1]


def _gap_summary(gaps):
    """Mean gaps of a list of :func:`jaw_gaps` rows and each side's evenness."""
    m = np.mean(gaps, axis=0)
    return {"n": len(gaps), "mean": [round(float(x), 4) for x in m],
            "evenness_near": round(float(m[:8].max() / m[:8].min()), 3),
            "evenness_far": round(float(m[8:].max() / m[8:].min()), 3)}


def photo_conventions(shapes, max_turn=0.1, max_opening=0.02, turned=(0.15, 0.3)):
    """Means and standard deviations of :func:`mouth_spacing` and :func:`nose_layout` over the
    near-frontal (closed-mouth, for the mouth) ``shapes``, and :func:`jaw_gaps` over the
    near-frontal and the ``turned`` (a range of :func:`turn`) ones; ValueError when none
    qualifies."""
    frontal = [s for s in shapes if turn(s) <= max_turn]
    side = [s for s in shapes if turned[0] <= turn(s) <= turned[1]]
    closed = [s for s in frontal if opening(s) < max_opening]
    if not closed:
        raise ValueError(f"no near-frontal closed-mouth face among {len(shapes)} shapes")

    def stats(rows):
        keys = rows[0].keys()
        return {k: {"mean": float(np.mean([r[k] for r in rows])), "sd": float(np.std([r[k] for r in rows]))}
                for k in keys}
    return {"n_frontal": len(frontal), "n_closed_mouth": len(closed),
            "mouth_spacing": stats([mouth_spacing(s) for s in closed]),
            "nose": stats([nose_layout(s) for s in frontal]),
            "jaw_gaps": {"frontal": _gap_summary([jaw_gaps(s) for s in frontal]),
                         "turned": dict(_gap_summary([jaw_gaps(s) for s in side]),
                                        turn=round(float(np.mean([turn(s) for s in side])), 3)) if side else None}}


def head_conventions(head, turned=0.2):
    """The same measures on the neutral head's landmarks seen from the front (x, -y); the jaw's
    gaps on its outline (:func:`animator.rig.contour_landmarks.contour_landmark_points`) from the
    front and turned until :func:`turn` reaches ``turned`` (the photos' mean turn)."""
    from animator.render.materials import head_region_masks
    from animator.rig.contour_landmarks import contour_landmark_points, jaw_contour_bands
    from animator.solve.projection import Camera, Pose, project

    p = head.landmark_points()[:, :2] * [1.0, -1.0]
    bands = jaw_contour_bands(head, ears=head_region_masks(head).get("ears"))

    def shape_at(deg):
        pose = Pose(yaw=deg, translation=np.array([0.0, 0.0, -60.0]))

        def view(x):
            return project(x, pose, Camera())
        return view(contour_landmark_points(head, view, bands=bands))
    degs = np.arange(0.0, 30.5, 0.5)
    turns = [turn(shape_at(d)) for d in degs]
    jaw = {}
    for name, deg in (("frontal", 0.0), ("turned", float(np.interp(turned, turns, degs)))):
        shape = shape_at(deg)
        jaw[name] = dict(_gap_summary([jaw_gaps(shape)]), turn=round(turn(shape), 3), yaw_deg=round(deg, 1))
    return {"mouth_spacing": mouth_spacing(p), "nose": nose_layout(p), "jaw_gaps": jaw}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="*", default=list(DEFAULT_FOLDERS),
                    help="folders of labelled photos (image + 68-point .pts); default LFPW train and HELEN test")
    ap.add_argument("--max-turn", type=float, default=0.1)
    ap.add_argument("--max-opening", type=float, default=0.02)
    ap.add_argument("--turned", type=float, nargs=2, default=(0.15, 0.3), metavar=("LOW", "HIGH"),
                    help="the turned faces' range of the nose tip's offset, in eye distances")
    args = ap.parse_args(argv)
    shapes = []
    try:
        for f in args.folders:
            shapes += [g for _, g in labelled_photos(f)]
        photos = photo_conventions(shapes, args.max_turn, args.max_opening, tuple(args.turned))
    except ValueError as e:
        ap.error(str(e))
    from animator.rig.head import default_head

    side = photos["jaw_gaps"]["turned"]
    head = head_conventions(default_head(), turned=side["turn"] if side else float(np.mean(args.turned)))
    diff = {group: {k: round(head[group][k] - photos[group][k]["mean"], 4) for k in head[group]}
            for group in ("mouth_spacing", "nose")}
    diff["jaw_gaps"] = {view: [round(a - b, 4) for a, b in zip(head["jaw_gaps"][view]["mean"], photos["jaw_gaps"][view]["mean"])]
                        for view in ("frontal", "turned") if photos["jaw_gaps"][view]}
    print(json.dumps({"benchmark": "landmark_convention", "folders": [os.path.abspath(f) for f in args.folders],
                      "n_faces": len(shapes), "photos": photos, "head": head, "head_minus_photos": diff,
                      "max_turn": args.max_turn, "max_opening": args.max_opening,
                      "turned": list(args.turned)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
