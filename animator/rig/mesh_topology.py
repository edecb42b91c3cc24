"""Edge topology of triangle meshes: open boundaries, closed parts, capping holes.

The renderer culls back faces only where that cannot change the picture: on parts of the mesh
that are closed surfaces (every edge shared by exactly two triangles), whose inside no camera
outside them can see. The default head's skin is closed except for the cut at the neck, which
:func:`cap_boundary_loops` closes when the head is converted.
"""

from __future__ import annotations

import numpy as np

from aam.errors import MeshError


def _edge_keys(faces, n_vertices):
    """Undirected edge key ``min * V + max`` of each face edge, (3F,) in face order (edges 01, 12, 20)."""
    f = np.asarray(faces, dtype=np.int64)
    a = f.reshape(-1)
    b = f[:, [1, 2, 0]].reshape(-1)
    return np.minimum(a, b) * n_vertices + np.maximum(a, b)


def closed_faces(faces, n_vertices):
    """Which faces belong to a closed part of the mesh.

    A part is a set of faces connected through shared edges; it is closed when each of its
    edges is shared by exactly two of its faces (no boundary, nothing non-manifold). From any
    viewpoint outside a closed part only the front of its faces can be seen.

    Parameters
    ----------
    faces : (F, 3) int array
    n_vertices : int

    Returns
    -------
    (F,) bool
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = np.asarray(faces, dtype=np.int64)
    nf = len(f)
    if nf == 0:
        return np.zeros(0, dtype=bool)
    keys = _edge_keys(f, int(n_vertices))
    uniq, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    face_of_edge = np.repeat(np.arange(nf), 3)
    # faces are joined through the edges they share: a face-edge incidence graph
    graph = coo_matrix((np.ones(3 * nf), (face_of_edge, nf + inverse)), shape=(nf + len(uniq),) * 2)
    n_parts, label = connected_components(graph, directed=False)
    part = label[:nf]
    bad_edge = counts[inverse] != 2
    open_part = np.zeros(n_parts, dtype=bool)
    open_part[part[face_of_edge[bad_edge]]] = True
    return ~open_part[part]


def boundary_loops(faces, n_vertices):
    """The mesh's holes: each loop of boundary edges, in the direction the faces traverse them.

    Returns
    -------
    list of (L,) int arrays
        Vertex ids of each loop; loops through non-manifold vertices are skipped.
    """
    f = np.asarray(faces, dtype=np.int64)
    a = f.reshape(-1)
    b = f[:, [1, 2, 0]].reshape(-1)
    n = int(n_vertices)
    directed = set(zip(a.tolist(), b.tolist()))
    nxt = {}
    for u, v in directed:
        if (v, u) not in directed:
            if u in nxt:       # two boundary edges leave one vertex: not a simple loop
                nxt[u] = -1
            else:
                nxt[u] = v
    loops, seen = [], set()
    for start in sorted(nxt):
        if start in seen or nxt[start] < 0:
            continue
        loop, v = [], start
        while v not in seen and v in nxt and nxt[v] >= 0 and 0 <= v < n:
            seen.add(v)
            loop.append(v)
            v = nxt[v]
        if v == start and len(loop) >= 3:
            loops.append(np.array(loop, dtype=np.int64))
    return loops


def cap_boundary_loops(faces, n_vertices, loops=None):
    """Close holes with triangle fans from each loop's first vertex (no new vertices).

    The fan triangles traverse each boundary edge opposite to the face that owns it, so the
    capped surface stays consistently oriented. Meant for flat, roughly convex cuts such as
    the neck of a head cut out of a body.

    Parameters
    ----------
    faces : (F, 3) int array
    n_vertices : int
    loops : list of int arrays, optional
        Default: every loop :func:`boundary_loops` finds.

    Returns
    -------
    (F + sum(L - 2), 3) int64 array
    """
    f = np.asarray(faces, dtype=np.int64)
    loops = boundary_loops(f, n_vertices) if loops is None else loops
    caps = []
    for loop in loops:
        loop = np.asarray(loop, dtype=np.int64)
        if len(loop) < 3:
            raise MeshError(f"a boundary loop needs at least 3 vertices, got {len(loop)}")
        # the loop runs v0 -> v1 -> ... as its faces traverse it; caps run it backwards
        caps.append(np.column_stack([np.full(len(loop) - 2, loop[0]), loop[2:], loop[1:-1]]))
    return np.concatenate([f] + caps) if caps else f
