"""Eyelash strips that move with the lids.

The default head's lashes are MakeHuman helper strips (two per eye, upper and lower, rooted on the
lid margin next to the eyeball), but its face units (``eyeBlinkLeft`` ...) move only the skin:
without deltas of their own the lashes stayed where the open lid had been, so a closing lid
slid over them and a closed eye showed the upper lashes' roots as a dotted line across the lid,
its closure line bare.

:func:`follow_lids` gives the lash vertices deltas from the skin's. In a blink a lid margin slides
over the eyeball, i.e. it turns about a horizontal axis through the eyeball's centre, so each
lash vertex turns about that axis (the head's x axis) by the angle its nearest lid-margin skin
vertex turns, plus that vertex's sideways (x) movement. The eyeballs are the spheres the eye
shader uses (:func:`animator.rig.eyes.eyeball_spheres`). A turn keeps the lashes' distances from
the eyeball's centre, which is what the lash shader thins and fades them by
(``shaders/skin.frag``, ``MATERIAL_KIND 3``), so a closed eye shows the same strands along its
closure line as an open one above its iris.
"""

from __future__ import annotations

import numpy as np

from animator.rig.eyes import eyeball_spheres

#: Skin vertices closer than this (head units, cm) to an eyeball's surface, in front of its
#: centre, are the lid margins the lashes follow.
MARGIN_BAND = 0.35


def follow_lids(vertices, deltas, parts, part_names, band=MARGIN_BAND):
    """``deltas`` with the lash vertices' deltas made to follow the lids (see the module docstring).

    Parameters
    ----------
    vertices : (V, 3) array
        Neutral mesh, the face towards +z, +y up, the eyes at x > 0 and x < 0.
    deltas : (A, V, 3) array
        Per-action vertex deltas; the lashes' rows are replaced.
    parts : (V,) int array
        Part index per vertex into ``part_names``.
    part_names : sequence of str
        Needs ``"skin"``, ``"eye"`` and ``"eyelash"``; without an ``"eyelash"`` part the deltas are
        returned unchanged.
    band : float
        :data:`MARGIN_BAND`.

    Returns
    -------
    (A, V, 3) float64
    """
    v = np.asarray(vertices, dtype=np.float64)
    out = np.array(deltas, dtype=np.float64, copy=True)
    names = tuple(part_names)
    if "eyelash" not in names:
        return out
    parts = np.asarray(parts)
    lash_all = parts == names.index("eyelash")
    eye_all = parts == names.index("eye")
    skin_all = parts == names.index("skin")
    spheres = eyeball_spheres(v, eye_all)
    if spheres is None:
        return out
    centres, radius = spheres
    for side, centre in zip((v[:, 0] > 0, v[:, 0] < 0), centres):
        lash = np.flatnonzero(lash_all & side)
        if not len(lash):
            continue
        skin = np.flatnonzero(skin_all & side)
        gap = np.linalg.norm(v[skin] - centre, axis=1) - radius
        margin = skin[(gap < band) & (v[skin, 2] > centre[2])]
        if not len(margin):
            continue
        d2 = ((v[lash, None, :] - v[None, margin, :]) ** 2).sum(axis=2)
        near = margin[np.argmin(d2, axis=1)]
        root = v[near] - centre
        angle0 = np.arctan2(root[:, 1], root[:, 2])
        p = v[lash] - centre
        for a in range(out.shape[0]):
            moved = root + out[a, near]
            turn = np.arctan2(moved[:, 1], moved[:, 2]) - angle0
            c, s = np.cos(turn), np.sin(turn)
            out[a, lash, 0] = out[a, near, 0]
            out[a, lash, 1] = p[:, 2] * s + p[:, 1] * c - p[:, 1]
            out[a, lash, 2] = p[:, 2] * c - p[:, 1] * s - p[:, 2]
    return out
