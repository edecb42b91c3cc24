"""Closed parts, holes and caps (:mod:`animator.rig.mesh_topology`), and the renderer's culling of closed parts."""

from collections import Counter

import numpy as np
import pytest

from animator.rig.mesh_topology import boundary_loops, cap_boundary_loops, closed_faces
from tests.animator.conftest import uv_sphere


def _directed_edges(faces):
    f = np.asarray(faces)
    return Counter(zip(f.reshape(-1).tolist(), f[:, [1, 2, 0]].reshape(-1).tolist()))


def test_closed_sphere_and_open_bowl():
    v, f, _ = uv_sphere(1.0, 12, 24)
    assert closed_faces(f, len(v)).all()
    assert boundary_loops(f, len(v)) == []
    # a second sphere with its top cap removed is open: its faces are flagged, the first sphere's are not
    v2, f2, _ = uv_sphere(1.0, 12, 24, center=(3.0, 0.0, 0.0))
    f2 = f2[(f2 != 0).all(axis=1)] + len(v)
    faces = np.concatenate([f, f2])
    closed = closed_faces(faces, len(v) + len(v2))
    assert closed[:len(f)].all() and not closed[len(f):].any()
    loops = boundary_loops(faces, len(v) + len(v2))
    assert [len(loop) for loop in loops] == [24]
    assert set(loops[0].tolist()) == set(range(len(v) + 1, len(v) + 25))


def test_cap_closes_the_hole_with_consistent_orientation():
    v, f, _ = uv_sphere(1.0, 12, 24)
    opened = f[(f != 0).all(axis=1)]            # remove the 24 triangles round the top pole
    capped = cap_boundary_loops(opened, len(v))
    assert len(capped) == len(opened) + 22
    assert closed_faces(capped, len(v)).all()
    edges = _directed_edges(capped)
    # consistently oriented closed surface: every directed edge once, and its reverse once
    assert all(n == 1 and edges[(b, a)] == 1 for (a, b), n in edges.items())
    # the cap faces outwards (+y, where the removed pole was)
    cap = capped[len(opened):]
    n = np.cross(v[cap[:, 1]] - v[cap[:, 0]], v[cap[:, 2]] - v[cap[:, 0]])
    assert (n[:, 1] > 0).all()


def test_non_manifold_edge_is_not_closed():
    # two tetrahedra sharing one edge: that edge has four faces
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0, -1, 0], [0, 0, -1]], dtype=float)
    tet1 = [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]
    tet2 = [[0, 1, 4], [0, 5, 1], [0, 4, 5], [1, 5, 4]]
    f = np.array(tet1 + tet2)
    assert closed_faces(np.array(tet1), 6).all()
    assert not closed_faces(f, 6).any()


@pytest.mark.gl
def test_auto_culling_draws_what_no_culling_draws(gl_ctx):
    """A closed sphere in front of an open bowl seen from inside: 'auto' culls only the sphere."""
    from animator.render.renderer import HeadRenderer
    vs, fs, _ = uv_sphere(0.4, 16, 32, center=(-0.6, 0.0, 0.5))
    vb, fb, _ = uv_sphere(1.0, 16, 32, center=(0.6, 0.0, 0.0))
    fb = fb[vb[fb].mean(axis=1)[:, 2] < 0.0]    # the back half: the camera looks into the bowl
    v = np.concatenate([vs, vb])
    f = np.concatenate([fs, fb + len(vs)])
    r = HeadRenderer(ctx=gl_ctx, width=160, height=120, manage_current=True)
    try:
        r.set_mesh(v, f)
        images = {}
        for mode in ("auto", False, True):
            r.cull_back_faces = mode
            images[mode] = r.render(background=(0.0, 0.0, 0.0)).astype(int)
        assert np.abs(images["auto"] - images[False]).max() <= 2
        # culling everything loses the inside of the bowl: a large region turns background
        lost = (images[False].sum(axis=2) > 30) & (images[True].sum(axis=2) <= 3)
        assert lost.sum() > 1000
        r.cull_back_faces = "sometimes"
        with pytest.raises(ValueError, match="cull_back_faces"):
            r.render()
    finally:
        r.release()
