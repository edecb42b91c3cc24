"""Regenerate aam/data/ibug68.json and imm73.json (developer tool, needs ../shared/datasets).

The only data-derived part is each template's ``mean_shape``: the average of the training shapes
after normalising each (centre at the origin, outer-eye line horizontal, outer-eye distance 1).
"""

import glob
import json
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))  # benchmarks/
DATA = os.path.join(HERE, "..", "..", "shared", "datasets")


def read_pts(p):
    t = open(p).read()
    if "{" in t:
        t = t[t.index("{") + 1:t.index("}")]
    return np.array(t.split(), float).reshape(-1, 2) - 1


def read_asf(p):
    rows = [l.split() for l in open(p) if l.strip() and not l.startswith("#")]
    n = int(rows[0][0])
    a = np.array(rows[1:1 + n], float)
    return a[:, 2:4] * [800, 600]


def normalise(s, a, b):
    d = s[b] - s[a]
    ang = np.arctan2(d[1], d[0])
    c, si = np.cos(-ang), np.sin(-ang)
    r = np.array([[c, -si], [si, c]])
    s = (s - (s[a] + s[b]) / 2) @ r.T / np.hypot(*d)
    return s - s.mean(0)


def mean_shape(shapes, a, b):
    return np.mean([normalise(s, a, b) for s in shapes], axis=0)


def mirror_pairs(ms, exclude=()):
    flipped = ms * [-1, 1]
    pairs, used = [], set()
    for i in range(len(ms)):
        j = int(np.argmin(np.linalg.norm(flipped - ms[i], axis=1)))
        if i < j and i not in used and j not in used and abs(ms[i, 0]) > 0.02:
            pairs.append([i, j])
            used.update((i, j))
    return pairs


def ibug68():
    shapes = [read_pts(p) for p in sorted(glob.glob(os.path.join(DATA, "lfpw/trainset/*.pts")))]
    ms = mean_shape(shapes, 36, 45)
    r = range
    paths = [(r(0, 17), 0), (r(17, 22), 0), (r(22, 27), 0), (r(27, 31), 0), (r(31, 36), 0),
             (r(36, 42), 1), (r(42, 48), 1), (r(48, 60), 1), (r(60, 68), 1)]
    groups = {"jaw": r(0, 17), "right_brow": r(17, 22), "left_brow": r(22, 27), "nose": r(27, 36),
              "right_eye": r(36, 42), "left_eye": r(42, 48), "mouth": r(48, 68)}
    names = ([f"jaw_{i}" for i in r(17)] + [f"right_brow_{i}" for i in r(5)] + [f"left_brow_{i}" for i in r(5)]
             + [f"nose_bridge_{i}" for i in r(4)] + [f"nose_lower_{i}" for i in r(5)]
             + [f"right_eye_{i}" for i in r(6)] + [f"left_eye_{i}" for i in r(6)]
             + [f"outer_lip_{i}" for i in r(12)] + [f"inner_lip_{i}" for i in r(8)])
    # Standard 300-W flip: jaw, brows, nose, eyes and lips mirror around the midline.
    m = {}
    for i in r(8):
        m[i] = 16 - i
    for i in r(5):
        m[17 + i] = 26 - i
    m[31], m[32] = 35, 34
    m.update({36: 45, 37: 44, 38: 43, 39: 42, 40: 47, 41: 46})
    m.update({48: 54, 49: 53, 50: 52, 59: 55, 58: 56, 60: 64, 61: 63, 67: 65})
    return {"name": "ibug68", "point_names": names,
            "paths": [{"points": list(p), "closed": bool(c)} for p, c in paths],
            "groups": {k: list(v) for k, v in groups.items()},
            "mirror": [[a, b] for a, b in sorted(m.items())], "normalising": [36, 45],
            "group_colors": COLORS, "mean_shape": np.round(ms, 6).tolist()}


COLORS = {"jaw": "#f5c542", "right_brow": "#e8743b", "left_brow": "#e8743b", "nose": "#5ac8fa",
          "right_eye": "#34c759", "left_eye": "#34c759", "mouth": "#ff3b6b",
          "right_pupil": "#af52de", "left_pupil": "#af52de"}


def imm73():
    shapes = [read_asf(p) for p in sorted(glob.glob(os.path.join(DATA, "imm_frontal/*.asf")))]
    # outer eye corners: the right eye's (path 2, points 16-23) leftmost, the left eye's rightmost
    s0 = np.mean(shapes, axis=0)
    a = 16 + int(np.argmin(s0[16:24, 0]))
    b = 24 + int(np.argmax(s0[24:32, 0]))
    ms = mean_shape(shapes, a, b)
    r = range
    spec = [("right_brow", r(0, 8), 1), ("left_brow", r(8, 16), 1), ("right_eye", r(16, 24), 1),
            ("left_eye", r(24, 32), 1), ("right_pupil", r(32, 33), 0), ("left_pupil", r(33, 34), 0),
            ("nose", r(34, 45), 0), ("nose_tip", r(45, 46), 0), ("outer_lips", r(46, 56), 1),
            ("upper_inner_lip", r(56, 59), 0), ("lower_inner_lip", r(59, 62), 0), ("jaw", r(62, 73), 0)]
    names = [f"{g}_{k}" for g, pts, _ in spec for k in r(len(pts))]
    groups = {"right_brow": r(0, 8), "left_brow": r(8, 16), "right_eye": r(16, 24), "left_eye": r(24, 32),
              "right_pupil": [32], "left_pupil": [33], "nose": r(34, 46), "mouth": r(46, 62), "jaw": r(62, 73)}
    return {"name": "imm73", "point_names": names,
            "paths": [{"points": list(p), "closed": bool(c)} for _, p, c in spec],
            "groups": {k: list(v) for k, v in groups.items()},
            "mirror": mirror_pairs(ms), "normalising": [a, b],
            "group_colors": COLORS, "mean_shape": np.round(ms, 6).tolist()}


if __name__ == "__main__":
    out = os.path.join(HERE, "..", "aam", "data")
    for fn, build in (("ibug68.json", ibug68), ("imm73.json", imm73)):
        with open(os.path.join(out, fn), "w") as f:
            json.dump(build(), f, indent=0)
        print("wrote", fn, file=sys.stderr)
