"""Synthetic faces with exact landmarks, for tests that must not depend on research data.

A face-like texture is drawn once over the iBUG-68 mean shape (template edges as soft lines on
smooth noise); each sample warps it piecewise-affinely onto a randomly deformed, posed shape.
"""

import cv2
import numpy as np

from aam.templates import IBUG68
from aam.warp import PiecewiseAffineWarp


def face_texture(size=200, seed=0):
    """``(texture, shape)``: a grey float32 texture and the 68 landmarks it was drawn over."""
    rng = np.random.default_rng(seed)
    shape = IBUG68.mean_shape * (size * 0.45) + size / 2
    tex = cv2.GaussianBlur(rng.random((size, size)).astype(np.float32), (0, 0), 4) * 0.6 + 0.2
    for a, b in IBUG68.edges:
        cv2.line(tex, tuple(int(v) for v in shape[a]), tuple(int(v) for v in shape[b]), 0.05, 2, cv2.LINE_AA)
    for g, col in (("right_eye", 0.0), ("left_eye", 0.0), ("mouth", 0.15)):
        pts = shape[list(IBUG68.groups[g])].astype(np.int32)
        cv2.fillPoly(tex, [pts], col, cv2.LINE_AA)
    return cv2.GaussianBlur(tex, (0, 0), 1.0), shape


def render(texture, tex_shape, shape, image_size, background=0.5):
    """Warp ``texture`` so that its landmarks ``tex_shape`` land on ``shape`` in a new image."""
    w, h = image_size
    warp = PiecewiseAffineWarp(shape, (w, h))
    out = np.full((h, w), background, dtype=np.float32)
    src = warp.source_points(tex_shape).astype(np.float32)
    vals = cv2.remap(texture, src[:, 0].reshape(1, -1), src[:, 1].reshape(1, -1), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE)
    out[warp.pixels[:, 1], warp.pixels[:, 0]] = vals.ravel()
    return out


def random_shapes(n, seed=1, image_size=(240, 240), modes=3, amount=0.04, roll_deg=10.0):
    """``n`` random shapes: the mean deformed along smooth random directions, scaled, rolled and moved."""
    rng = np.random.default_rng(seed)
    base = IBUG68.mean_shape
    dirs = []
    for _ in range(modes):  # smooth displacement fields: low-frequency waves over the face
        k = rng.normal(0, 2.0, (2, 2))
        ph = rng.uniform(0, 2 * np.pi, 2)
        d = np.sin(base @ k.T + ph)
        dirs.append(d / np.linalg.norm(d) * np.sqrt(68))
    out = []
    w, h = image_size
    for _ in range(n):
        s = base + sum(rng.normal(0, amount) * d for d in dirs)
        ang = np.deg2rad(rng.uniform(-roll_deg, roll_deg))
        R = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
        scale = rng.uniform(0.30, 0.36) * w
        out.append(s @ R.T * scale + [w / 2 + rng.uniform(-8, 8), h / 2 + rng.uniform(-8, 8)])
    return out


def dataset(n, seed=1, image_size=(240, 240)):
    """``(images, shapes)``: ``n`` synthetic grey float32 faces with their exact landmarks."""
    tex, tex_shape = face_texture()
    shapes = random_shapes(n, seed, image_size)
    rng = np.random.default_rng(seed + 100)
    images = [np.clip(render(tex, tex_shape, s, image_size) + rng.normal(0, 0.01, image_size[::-1]), 0, 1).astype(np.float32)
              for s in shapes]
    return images, shapes
