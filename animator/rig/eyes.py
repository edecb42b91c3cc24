"""Eyeball geometry of a head: one sphere per eye, fitted to its eyeball vertices.

The eye shader places the iris and pupil on these spheres (:mod:`animator.render.materials`) and
the lashes turn about their centres with the lids (:mod:`animator.rig.lashes`).
"""

from __future__ import annotations

import numpy as np


def fit_sphere(points):
    """Least-squares sphere through points: ``(centre (3,), radius)``."""
    p = np.asarray(points, dtype=np.float64)
    A = np.c_[2 * p, np.ones(len(p))]
    b = (p ** 2).sum(axis=1)
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    c = sol[:3]
    return c, float(np.sqrt(max(sol[3] + c @ c, 1e-12)))


def eyeball_spheres(vertices, eye):
    """The two eyeballs' spheres, or None unless both sides (x > 0 and x < 0) have eye vertices.

    Parameters
    ----------
    vertices : (V, 3) array
    eye : (V,) bool
        The eyeball vertices.

    Returns
    -------
    (centres, radius) or None
        ``centres`` (2, 3), the eye at x > 0 first; ``radius`` the mean of the two fits.
    """
    v = np.asarray(vertices, dtype=np.float64)
    eye = np.asarray(eye, dtype=bool)
    sides = [eye & (v[:, 0] > 0), eye & (v[:, 0] < 0)]
    if not all(s.sum() >= 4 for s in sides):
        return None
    fits = [fit_sphere(v[s]) for s in sides]
    return np.array([fits[0][0], fits[1][0]]), float(np.mean([fits[0][1], fits[1][1]]))
