"""Jaw landmarks on the visible face outline, as the 300-W / iBUG-68 annotators place them.

The iBUG-68 jaw points 0-16 are not fixed points of the face: annotators put them on the face's
visible outline (its *occluding contour*), so when the head turns, the points on the side turning
away slide round the cheek to the new silhouette, and the points on the side turning towards the
camera move back towards the ear.  A fixed landmark vertex (:attr:`HeadMesh.landmarks`) does
neither: at 25 degrees of yaw it sits well inside the face on the far side.  Detectors and
landmark predictors trained on 300-W (dlib's 68-point predictor among them) learned the outline,
so exact landmarks that are compared with them must follow it too.

The method is the "landmark marching" of Zhu et al. (*High-fidelity pose and expression
normalization for face recognition in the wild*, CVPR 2015), generalised from horizontal lines to
any direction so that it also covers the chin:

1. for each jaw point ``k`` its fixed vertex ``p_k`` and the outward direction ``o_k`` of the
   frontal jaw outline there (perpendicular to the outline through the neighbouring points, in
   the head's x-y plane, pointing away from the nose) define a cutting plane through ``p_k`` that
   contains ``o_k`` and the frontal view axis +z; ``between`` more planes between two neighbours
   (through the chord between their vertices, with the interpolated direction) sample the jaw
   between the landmarks;
2. each plane cuts the skin in a polyline; the part within ``inward`` cm (towards the face
   centre) and ``outward`` cm (towards the ear or under the jaw) of its point, measured along the
   polyline, is a *band* (:func:`jaw_contour_bands`, computed once on the neutral mesh and stored
   as mesh-edge crossings, so it follows the blendshapes);
3. for a view (a projection function), each band's point that lies farthest out along the image
   direction of its ``o`` is where the band turns away from the camera, on the occluding contour:
   these points, in order, trace the visible outline (:func:`contour_landmark_points`);
4. the ends (0 and 16) and the chin (8) take their own bands' outline points; the points between
   are spaced equally along the traced outline in the image, from the end to the chin on each
   side.  That is how the annotators space them: on the 300-W photos of LFPW train and HELEN test,
   consecutive jaw points lie 0.21-0.22 eye distances apart on near-frontal faces, equal to within
   4 % along each side, and on faces turned about 10 degrees each side's gaps are still even
   (the near side's 0.229-0.236, the far side's 0.196-0.207) (``benchmarks.landmark_convention``,
   ``jaw_gaps``); each band's own outline point, used before, left gaps of 0.16-0.27 (where its
   plane sat on the mesh, not the annotators' spacing) and put the near side's point 6 0.1 eye
   distances out of place at 20 degrees of yaw.  For a frontal view the outline is the frontal
   silhouette, where the fixed vertices were chosen.

How long the bands are (defaults for the default head, in cm): the cheeks of the hm08 head are
flat from front to back (about 15 degrees off the view axis over 5 cm), so at 25 degrees of yaw
the far side's outline lies up to 5 cm in front of the frontal silhouette: ``inward`` is 6 cm.
``outward`` is 1 cm: under the jaw it is enough for the chin's outline under +-10 degrees of
pitch.  The upper jaw points (0-2 and 14-16 on the default head) lie at the height of the ear:
there the face's visible outline ends at the ear's root (the 300-W annotators put these points
on the front edge of the ear when it shows, as on LFPW's turned faces), and behind the frontal
silhouette the side of the head runs back to the ear, widening a little; given an ear mask
(``ears``), a band that meets the ear within ``outward_ear`` (5 cm) runs out to its root and
stops there, so the point takes the ear's front edge once the near side turns towards the camera
(and at the ear root in a frontal view where the head is widest there) but never lands on the ear.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aam.errors import MeshError

#: iBUG-68 jaw points (0-based)
JAW_POINTS = tuple(range(17))
#: the chin point, the jaw outline's anchor between its ends
CHIN = 8


@dataclass(frozen=True)
class ContourBands:
    """The skin cross-sections the jaw outline is traced along (see the module docstring).

    Attributes
    ----------
    points : tuple of int
        The landmarks the bands serve (the 17 jaw points, iBUG order).
    positions : (M,) float64
        Where along the jaw each band lies, in increasing order: ``k`` for the band through
        landmark ``k``'s fixed vertex, fractions for the bands between two neighbours.
    edge_a, edge_b : tuple of (M_i,) int64 arrays
        The mesh edges band ``i`` crosses, in order along the band (inner end first).
    t : tuple of (M_i,) float64 arrays
        Where on each edge: ``v[a] + t * (v[b] - v[a])``.
    outward : (M, 3) float64
        The outward direction ``o`` of each band in head coordinates (unit, z = 0).
    """

    points: tuple
    positions: np.ndarray
    edge_a: tuple
    edge_b: tuple
    t: tuple
    outward: np.ndarray

    def band_of(self, k):
        """Index of the band through landmark ``k``'s fixed vertex."""
        i = int(np.argmin(np.abs(self.positions - self.points.index(k))))
        if abs(self.positions[i] - self.points.index(k)) > 1e-9:
            raise MeshError(f"no contour band passes through landmark {k}")
        return i

    def band_points(self, i, vertices):
        """``(M_i, 3)`` positions of band ``i``'s points on ``vertices`` (the neutral or blended mesh)."""
        return _on_edges(vertices, self.edge_a[i], self.edge_b[i], self.t[i])

    def all_band_points(self, vertices):
        """Every band's points at once: ``(points (sum M_i, 3), sizes (M,))``, band after band."""
        points = _on_edges(vertices, np.concatenate(self.edge_a), np.concatenate(self.edge_b), np.concatenate(self.t))
        return points, np.array([len(a) for a in self.edge_a])


def _on_edges(vertices, a, b, t):
    """Points ``v[a] + t * (v[b] - v[a])`` on mesh edges."""
    v = np.asarray(vertices, dtype=np.float64)
    return v[a] + t[:, None] * (v[b] - v[a])


def jaw_outward_directions(jaw_xy, centre_xy):
    """Unit outward normals of a frontal jaw outline.

    Parameters
    ----------
    jaw_xy : (17, 2) array_like
        The jaw points' (x, y) in head coordinates, iBUG order.
    centre_xy : (2,) array_like
        A point inside the face (the nose); normals point away from it.

    Returns
    -------
    (17, 2) float64
        Perpendicular to the outline through each point's neighbours (one-sided at the ends).
    """
    p = np.asarray(jaw_xy, dtype=np.float64)
    c = np.asarray(centre_xy, dtype=np.float64).reshape(2)
    nxt = np.r_[p[1:], p[-1:]]
    prv = np.r_[p[:1], p[:-1]]
    tang = nxt - prv
    normal = np.stack([tang[:, 1], -tang[:, 0]], axis=1)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    flip = np.sum(normal * (p - c), axis=1) < 0
    normal[flip] *= -1.0
    return normal


def _cross_section(vertices, faces, point, normal):
    """Crossings of a plane with the mesh edges: ``(a, b, t, segments)``.

    ``a, b, t`` describe one crossing per distinct crossed edge; ``segments`` (S, 2) joins the two
    crossings of each face the plane cuts.
    """
    s = (vertices - point) @ normal
    pos = s > 0
    f = faces[pos[faces].any(axis=1) & ~pos[faces].all(axis=1)]
    if len(f) == 0:
        return None
    ea = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    eb = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    crossed = pos[ea] != pos[eb]
    lo, hi = np.minimum(ea, eb), np.maximum(ea, eb)
    key = lo * len(vertices) + hi
    uniq, inv = np.unique(key[crossed], return_inverse=True)
    a, b = uniq // len(vertices), uniq % len(vertices)
    t = s[a] / (s[a] - s[b])
    # each cut face has exactly two crossed edges (in the order 01, 12, 20 of `crossed`)
    node = np.full(len(key), -1, dtype=np.int64)
    node[crossed] = inv
    per_face = node.reshape(3, -1).T                   # (F_cut, 3), -1 where not crossed
    seg = np.sort(per_face, axis=1)[:, 1:]             # the two crossed edges' nodes
    return a, b, t, seg


def _signed_arc(dist, pred, start, q):
    """Arc length from ``start`` along the cross-section, negative on the branch towards the viewer.

    The polyline leaves the fixed (frontal-silhouette) vertex in two directions: one round the
    front of the face (towards +z, the inner side) and one backwards (the outer side).  Each node
    belongs to the branch of the first node on its path from ``start``.
    """
    reached = np.isfinite(dist)
    first = np.full(len(dist), -1, dtype=np.int64)
    for i in np.flatnonzero(reached):
        j = i
        while j != start and pred[j] != start and pred[j] >= 0:
            j = pred[j]
        first[i] = j if i != start else start
    arc = np.full(len(dist), np.inf)
    arc[start] = 0.0
    branches = [b for b in np.unique(first[reached]) if b != start]
    for b in branches:
        members = first == b
        # the branch that goes towards the viewer (its points' mean z above the start's) is inside
        inner = q[members, 2].mean() > q[start, 2]
        arc[members] = -dist[members] if inner else dist[members]
    return arc


def jaw_contour_bands(head, inward=6.0, outward=1.0, ears=None, outward_ear=5.0, between=3):
    """The bands that trace the jaw's outline, through each jaw landmark and between them (see the
    module docstring).

    Parameters
    ----------
    head : HeadMesh
        With 68 landmark vertices; only its skin faces are cut when it has parts.
    inward, outward : float
        Arc length of the band towards the face centre and away from it, from the fixed vertex
        (head units: cm for the default head; see the module docstring for the defaults).
    ears : (V,) array_like, optional
        An ear mask in [0, 1] per vertex (for the default head the ``ears`` region of
        :func:`animator.render.materials.anny_region_masks`).  A band whose outer part meets the
        ear (mask 0.5) within ``outward_ear`` runs out to the ear's root instead of ``outward``:
        the face's outline there ends at the ear, where the annotators put the upper jaw points.
    outward_ear : float
        How far out a band may look for the ear.
    between : int
        Bands between two neighbouring jaw points (through points on the chord between their fixed
        vertices, with the interpolated outward direction), so that the traced outline follows the
        jaw's curve between the landmarks (3: one band every 0.4-0.7 cm on the default head).

    Returns
    -------
    ContourBands

    Raises
    ------
    MeshError
        When the head has no 68 landmarks or a plane misses the skin near a landmark.
    ValueError
        When ``between`` is not a whole number of at least 0.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    if head.landmarks is None or len(head.landmarks) != 68:
        raise MeshError(f"head {head.name!r} needs 68 landmark vertices for contour landmarks")
    if int(between) != between or between < 0:
        raise ValueError(f"between must be a whole number of bands, at least 0, got {between!r}")
    v = head.vertices
    faces = head.faces
    if ears is not None:
        ears = np.asarray(ears, dtype=np.float64).reshape(-1)
        if ears.shape != (len(v),):
            raise MeshError(f"ears must be ({len(v)},), got shape {ears.shape}")
    if head.parts is not None and "skin" in tuple(head.part_names):
        skin = np.asarray(head.parts) == tuple(head.part_names).index("skin")
        faces = faces[skin[faces].all(axis=1)]
    lm = head.landmarks_of(v)
    nose = lm[27:36].mean(axis=0)
    jaw = lm[list(JAW_POINTS)]
    out2 = jaw_outward_directions(jaw[:, :2], nose[:2])
    positions = np.linspace(0.0, len(JAW_POINTS) - 1, (len(JAW_POINTS) - 1) * (between + 1) + 1)
    O, A, B, T = [], [], [], []
    for pos in positions:
        j = min(int(pos), len(JAW_POINTS) - 2)
        f = pos - j
        p = (1.0 - f) * jaw[j] + f * jaw[j + 1]
        o = (1.0 - f) * out2[j] + f * out2[j + 1]
        o /= np.linalg.norm(o)
        where = f"landmark {JAW_POINTS[j]}" if f == 0 else f"the jaw between landmarks {JAW_POINTS[j]} and {JAW_POINTS[j + 1]}"
        plane_n = np.array([-o[1], o[0], 0.0])
        cut = _cross_section(v, faces, p, plane_n)
        if cut is None:
            raise MeshError(f"head {head.name!r}: no skin crosses the contour plane of {where}")
        a, b, t, seg = cut
        q = _on_edges(v, a, b, t)
        n = len(a)
        w = np.linalg.norm(q[seg[:, 0]] - q[seg[:, 1]], axis=1) + 1e-9
        graph = coo_matrix((w, (seg[:, 0], seg[:, 1])), shape=(n, n)).tocsr()
        start = int(np.argmin(np.linalg.norm(q - p, axis=1)))
        if np.linalg.norm(q[start] - p) > 1.0:
            raise MeshError(f"head {head.name!r}: the skin cross-section misses {where}")
        reach = max(inward, outward, outward_ear if ears is not None else 0.0)
        dist, pred = dijkstra(graph, directed=False, indices=start, limit=reach + 1e-6,
                              return_predecessors=True)
        arc = _signed_arc(dist, pred, start, q)
        out_to = outward
        if ears is not None:
            on_ear = (ears[a] * (1.0 - t) + ears[b] * t >= 0.5) & np.isfinite(arc) & (arc > 0) & (arc <= outward_ear)
            if on_ear.any():
                out_to = float(arc[on_ear].min()) - 1e-9         # up to the ear's root, not onto the ear
        keep = np.isfinite(arc) & (arc <= out_to) & (arc >= -inward)
        order = np.flatnonzero(keep)[np.argsort(arc[keep])]
        O.append(np.r_[o, 0.0])
        A.append(a[order])
        B.append(b[order])
        T.append(t[order])
    return ContourBands(points=JAW_POINTS, positions=positions, edge_a=tuple(A), edge_b=tuple(B), t=tuple(T),
                        outward=np.array(O))


def contour_landmark_points(head, project, weights=None, bands=None, vertices=None):
    """The 68 landmarks for one view, with the jaw points on the visible outline.

    Parameters
    ----------
    head : HeadMesh
    project : callable
        ``project(points3d (N, 3)) -> (N, 2)`` pixel positions in the view (for the renderer:
        ``lambda p: renderer.project_points(p, yaw=..., pitch=..., roll=..., zoom=...)``).
    weights : (6,) array_like, optional
        Action weights (the blended mesh); ignored when ``vertices`` is given.
    bands : ContourBands, optional
        From :func:`jaw_contour_bands` (computed here when omitted; pass it when calling per frame).
    vertices : (V, 3) array_like, optional
        The posed mesh, when it is not ``head.blend(weights)``.

    Returns
    -------
    (68, 3) float64
        Mesh points: the fixed landmark vertices, except the jaw points, which lie on the visible
        outline, equally spaced from each end to the chin (project them with the same
        ``project``).

    Examples
    --------
    >>> pts3d = contour_landmark_points(head, lambda p: r.project_points(p, yaw=20))  # doctest: +SKIP
    >>> xy = r.project_points(pts3d, yaw=20)                                           # doctest: +SKIP
    """
    if bands is None:
        bands = jaw_contour_bands(head)
    if vertices is not None:
        v = np.asarray(vertices, dtype=np.float64)
    else:
        v = head.vertices if weights is None else head.blend(weights)
    if v.shape != head.vertices.shape:
        raise MeshError(f"vertices must be {head.vertices.shape}, got {v.shape}")
    out = head.landmarks_of(v)
    # trace the outline: each band's point farthest out in the image (all bands projected at once)
    q, sizes = bands.all_band_points(v)
    starts = np.r_[0, np.cumsum(sizes)[:-1]]
    base = q[starts + sizes // 2]                                   # one point on each band
    ends = np.asarray(project(np.concatenate([base, base + 0.5 * bands.outward])), dtype=np.float64)
    u = ends[len(base):] - ends[:len(base)]
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-12)
    reach = np.sum(np.asarray(project(q), dtype=np.float64) * np.repeat(u, sizes, axis=0), axis=1)
    outline = q[[s0 + int(np.argmax(reach[s0:s0 + n])) for s0, n in zip(starts, sizes)]]
    # the ends and the chin are where the outline puts them; the points between are equally
    # spaced along the outline in the image, as the annotators space them
    xy = np.asarray(project(outline), dtype=np.float64)
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))]
    pts = list(bands.points)
    anchors = [pts[0], CHIN, pts[-1]]
    for lo, hi in zip(anchors[:-1], anchors[1:]):
        a0, a1 = arc[bands.band_of(lo)], arc[bands.band_of(hi)]
        for k in pts[pts.index(lo):pts.index(hi) + 1]:
            s_k = a0 + (a1 - a0) * (k - lo) / (hi - lo)
            out[k] = np.array([np.interp(s_k, arc, outline[:, c]) for c in range(3)])
    return out
