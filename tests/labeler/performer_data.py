"""A synthetic performer for the expression-database, capture and video tests (no research data, no GL).

The synthetic face of :mod:`tests.aam.synthetic` is warped onto the iBUG-68 mean shape plus 2-D
expression deltas (:data:`DELTAS`: the mouth opens, the corners widen, eyelids close, brows
rise). :func:`performer_video` writes a short video of the seven basic actions held in turn
(``frames_per_action`` each), then a few mixes, with the exact landmarks and weights.
"""

import cv2
import numpy as np

from aam.templates import IBUG68
from animator.rig.actions import ACTIONS, EXPRESSIVE_ACTIONS
from tests.aam.synthetic import face_texture, render

SIZE = (200, 200)
SCALE = 62.0


def _deltas():
    m = IBUG68.mean_shape
    d = {a: np.zeros_like(m) for a in EXPRESSIVE_ACTIONS}
    d["mouth_opened"][[55, 56, 57, 58, 59, 65, 66, 67], 1] = 0.16
    d["mouth_opened"][[6, 7, 8, 9, 10], 1] = [0.08, 0.12, 0.14, 0.12, 0.08]
    d["smile"][[48, 60], 0], d["smile"][[54, 64], 0] = -0.07, 0.07
    d["smile"][[48, 54, 60, 64], 1] = -0.05
    for up, low in ((37, 41), (38, 40)):
        d["right_eye_closed"][up] = 0.85 * (m[low] - m[up])
    for up, low in ((43, 47), (44, 46)):
        d["left_eye_closed"][up] = 0.85 * (m[low] - m[up])
    d["right_eyebrow_raised"][17:22, 1] = -0.10
    d["left_eyebrow_raised"][22:27, 1] = -0.10
    return np.stack([d[a] for a in EXPRESSIVE_ACTIONS])


#: (6, 68, 2) expression deltas in mean-shape units (image y down)
DELTAS = _deltas()


def shape_for(b, k=0):
    """Landmarks (pixels) of weights ``b`` (6,) at frame ``k`` (a slow drift and roll)."""
    s = IBUG68.mean_shape + np.tensordot(np.asarray(b, float), DELTAS, axes=1)
    a = np.deg2rad(3.0 * np.sin(0.2 * k))
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    return s @ R.T * SCALE + [SIZE[0] / 2 + 2.0 * np.sin(0.15 * k), SIZE[1] / 2 + 1.5 * np.cos(0.1 * k)]


def frame_for(shape, seed=0):
    """An RGB uint8 image of the synthetic face on ``shape``."""
    tex, tex_shape = _TEX
    g = render(tex, tex_shape, shape, SIZE)
    g = np.clip(g + np.random.default_rng(seed).normal(0, 0.01, g.shape), 0, 1)
    return np.repeat((g * 255).astype(np.uint8)[..., None], 3, axis=2)


_TEX = face_texture()


def performer_sequence(frames_per_action=6, n_mixed=8, seed=0):
    """``(weights (T, 6), tags, shapes (T, 68, 2), images)``: the seven actions held in turn, then mixes."""
    rng = np.random.default_rng(seed)
    W, tags = [], []
    for a in ACTIONS:
        for _ in range(frames_per_action):
            b = np.zeros(6)
            if a != "normal":
                b[EXPRESSIVE_ACTIONS.index(a)] = 1.0
            W.append(b)
            tags.append(a)
    for _ in range(n_mixed):
        W.append(rng.uniform(0, 1, 6) * (rng.uniform(size=6) < 0.5))
        tags.append(None)
    W = np.array(W)
    shapes = np.stack([shape_for(b, k) for k, b in enumerate(W)])
    images = [frame_for(s, k) for k, s in enumerate(shapes)]
    return W, tags, shapes, images


def write_video(path, images, fps=10.0):
    """Write RGB frames as an MJPG ``.avi``; returns ``path``."""
    h, w = images[0].shape[:2]
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
    assert wr.isOpened(), "OpenCV cannot write MJPG here"
    for im in images:
        wr.write(cv2.cvtColor(im, cv2.COLOR_RGB2BGR))
    wr.release()
    return path


def train_model(images, shapes):
    """A small two-level AAM of the synthetic performer (a second or two)."""
    from aam.training import train_aam

    return train_aam(list(images), list(shapes), IBUG68, diagonal=110.0, scales=(0.5, 1.0), n_shape=(4, 10),
                     n_appearance=(15, 30))
