"""Start shapes for fitting: a shape put in a box, and the standard perturbed starts for evaluation.

Perturbed starts follow the menpofit/300-W recipe.

The reference shape is aligned to the ground truth by a similarity, then moved by a random
similarity of about ``noise`` (4 %): scale ``1 ± noise/2``, rotation ``± 180 * noise`` degrees
(7.2 degrees at 4 %), translation ``± noise`` of the shape's extent per axis, all about the centre
of its bounding box. Seeded per image, so every fitter starts from the same shapes.
"""

import numpy as np

from .procrustes import apply_affine, similarity_matrix


def perturbed_start(reference_shape, gt_shape, seed, noise=0.04):
    """A perturbed start shape for one image.

    Parameters
    ----------
    reference_shape : (N, 2) array
        The model's mean shape (any frame).
    gt_shape : (N, 2) array
        Ground truth in image pixels.
    seed : int
        E.g. the image's index in sorted order.
    noise : float
        Perturbation size as a fraction (0.04 = the shared benchmark's start shapes).
    """
    rng = np.random.default_rng(int(seed))
    scale = 1.0 + noise * 0.5 * rng.uniform(-1.0, 1.0)
    theta = np.deg2rad(180.0 * noise * rng.uniform(-1.0, 1.0))
    return perturb_aligned(reference_shape, gt_shape, scale, theta, noise * rng.uniform(-1.0, 1.0, size=2))


def perturb_aligned(reference_shape, gt_shape, scale, theta, shift_fraction):
    """The reference shape aligned to ``gt_shape`` by a similarity, then scaled by ``scale``,
    rotated by ``theta`` radians and shifted by ``shift_fraction`` (per axis) of its extent, all
    about the centre of its bounding box: the geometry of every perturbed start (the drawing of
    the three numbers is the caller's recipe)."""
    aligned = apply_affine(similarity_matrix(reference_shape, gt_shape), reference_shape)
    lo, hi = aligned.min(axis=0), aligned.max(axis=0)
    shift = shift_fraction * (hi - lo)
    centre = (lo + hi) / 2.0
    c, s = np.cos(theta), np.sin(theta)
    R = scale * np.array([[c, -s], [s, c]])
    return (aligned - centre) @ R.T + centre + shift


def parse_box(text, option="--bbox"):
    """A face box typed by a user, ``"x,y,width,height"`` in pixels -> four floats.

    Raises
    ------
    aam.errors.WorkbenchError
        Not four finite numbers with a positive width and height (the message names ``option``).
    """
    import math

    from .errors import WorkbenchError
    try:
        box = tuple(float(v) for v in str(text).split(","))
    except ValueError:
        box = ()
    if len(box) != 4 or not all(math.isfinite(v) for v in box) or box[2] <= 0 or box[3] <= 0:
        raise WorkbenchError(f"{option} must be x,y,width,height in pixels with a positive width and height, "
                             f"got {text!r}")
    return box


def shape_in_box(reference_shape, box):
    """The reference shape scaled and moved so its bounding box fills ``box = (x, y, width, height)``.

    Aspect ratio is kept (uniform scale from the box's mean side); the shape is centred in the box.
    """
    ref = np.asarray(reference_shape, dtype=np.float64)
    x, y, w, h = (float(v) for v in box)
    if not (w > 0 and h > 0):
        raise ValueError(f"box must have positive width and height, got {box}")
    lo, hi = ref.min(axis=0), ref.max(axis=0)
    size = hi - lo
    scale = np.sqrt((w * h) / max(size[0] * size[1], 1e-12))
    return (ref - (lo + hi) / 2.0) * scale + [x + w / 2.0, y + h / 2.0]
