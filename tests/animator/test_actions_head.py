"""Basic actions, OBJ/.target files, the head mesh and its blendshapes, landmark vertices, projection."""

import os

import numpy as np
import pytest

from aam.errors import MeshError
from animator.rig.actions import ACTIONS, EXPRESSIVE_ACTIONS, MIRROR, action_index
from animator.rig.head import (HeadMesh, default_head, load_head, load_ict_facekit, load_obj_head, save_head,
                           vertex_normals)
from animator.rig.obj_io import read_obj, read_target, write_obj
from animator.solve.projection import (Camera, Pose, angles_from_rotation, distance_for_face_size, landmarks_2d,
                                 project, rotation_matrix)
from tests.conftest import dataset_path


def tiny_head():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.5]], float)
    f = np.array([[0, 1, 2], [1, 3, 2]])
    d = np.random.default_rng(3).normal(size=(6, 4, 3))
    return HeadMesh(vertices=v, faces=f, deltas=d)


# ------------------------------------------------------------------ actions

def test_actions_order_and_mirror():
    assert ACTIONS[0] == "normal" and len(ACTIONS) == 7 and EXPRESSIVE_ACTIONS == ACTIONS[1:]
    assert ACTIONS.index("right_eye_closed") < ACTIONS.index("left_eye_closed")
    for a, b in MIRROR.items():
        assert MIRROR[b] == a
    assert action_index("smile") == 2
    with pytest.raises(ValueError, match="unknown basic action"):
        action_index("wink")


# ------------------------------------------------------------------ OBJ and .target

def test_obj_round_trip_and_quad_triangulation(tmp_path):
    text = "# quad\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\ng face\nf 1/1 2/2 3/3 4/4\n"
    m = read_obj(text=text)
    assert m.faces.tolist() == [[0, 1, 2], [0, 2, 3]]
    assert m.group_names == ("default", "face") and m.face_groups.tolist() == [1, 1]
    np.testing.assert_array_equal(m.vertex_uvs(), [[0, 0], [1, 0], [1, 1], [0, 1]])
    p = tmp_path / "m.obj"
    write_obj(p, m.vertices, m.faces, uvs=m.vertex_uvs(), normals=vertex_normals(m.vertices, m.faces))
    m2 = read_obj(p)
    np.testing.assert_allclose(m2.vertices, m.vertices)
    assert m2.faces.tolist() == m.faces.tolist()
    np.testing.assert_allclose(m2.normals, [[0, 0, 1]] * 4)


def test_obj_negative_indices():
    m = read_obj(text="v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\n")
    assert m.faces.tolist() == [[0, 1, 2]]


@pytest.mark.parametrize("text, match", [
    ("v 0 0 x\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "line 1"),
    ("v 0 0\nf 1 1 1\n", "3 finite numbers"),
    ("v 0 0 0\nv 1 0 0\nf 1 2\n", "at least 3 corners"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n", "outside 1..3"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", "start at 1"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no faces"),
    ("f 1 2 3\n", "no vertices"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1/1 2/1 3/1\n", "no 'vt'"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1/a 2 3\n", "bad face corner"),
    ("v 0 0 nan\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "finite"),
])
def test_obj_errors_name_file_and_line(text, match):
    with pytest.raises(MeshError, match=match) as e:
        read_obj(path="bad.obj", text=text)
    assert "bad.obj" in str(e.value)


def test_obj_missing_file(tmp_path):
    with pytest.raises(MeshError, match="cannot read"):
        read_obj(tmp_path / "none.obj")


def test_target_parse_and_errors():
    idx, d = read_target(text="# c\n3 0.1 -.2 0\n0 0 0 1e-3\n", n_vertices=4)
    assert idx.tolist() == [3, 0]
    np.testing.assert_allclose(d, [[0.1, -0.2, 0], [0, 0, 1e-3]])
    for text, match in [("1 0 0\n", "expected 'index dx dy dz'"), ("1 0 x 0\n", "bad number"),
                        ("9 0 0 0\n", "outside"), ("-1 0 0 0\n", "outside"), ("1 0 0 0\n1 1 1 1\n", "more than once"),
                        ("1 inf 0 0\n", "non-finite")]:
        with pytest.raises(MeshError, match=match):
            read_target(path="t.target", text=text, n_vertices=4)


# ------------------------------------------------------------------ head mesh

def test_blend_is_m0_plus_weighted_deltas():
    h = tiny_head()
    b = np.array([0.2, 0.0, 1.0, 0.5, 0.0, 0.7])
    expect = h.vertices + sum(bi * h.deltas[i] for i, bi in enumerate(b))
    np.testing.assert_allclose(h.blend(b), expect, atol=1e-12)
    # a 7-vector carries 'normal' first, which has no delta
    np.testing.assert_allclose(h.blend(np.r_[0.3, b]), expect, atol=1e-12)
    np.testing.assert_array_equal(h.blend(np.zeros(6)), h.vertices)
    with pytest.raises(ValueError, match="expected 6"):
        h.blend([1, 2, 3])


def test_head_validation():
    h = tiny_head()
    with pytest.raises(MeshError, match="outside"):
        HeadMesh(vertices=h.vertices, faces=[[0, 1, 9]], deltas=h.deltas)
    with pytest.raises(MeshError, match="deltas"):
        HeadMesh(vertices=h.vertices, faces=h.faces, deltas=h.deltas[:3])
    with pytest.raises(MeshError, match="landmark"):
        HeadMesh(vertices=h.vertices, faces=h.faces, deltas=h.deltas, landmarks=[0, 4])


def test_vertex_normals_of_a_cube_point_outward():
    v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    hull = __import__("scipy.spatial", fromlist=["ConvexHull"]).ConvexHull(v)
    f = hull.simplices.copy()
    # orient faces outward
    c = v[f].mean(1)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    flip = (n * c).sum(1) < 0
    f[flip] = f[flip][:, ::-1]
    nv = vertex_normals(v, f)
    assert np.all((nv * v).sum(1) > 0.5)
    np.testing.assert_allclose(np.linalg.norm(nv, axis=1), 1)


def test_obj_head_with_action_targets(tmp_path):
    h = tiny_head()
    write_obj(tmp_path / "n.obj", h.vertices, h.faces)
    write_obj(tmp_path / "s.obj", h.vertices + h.deltas[1], h.faces)
    write_obj(tmp_path / "o.obj", h.vertices + h.deltas[0], h.faces)
    oh = load_obj_head(tmp_path / "n.obj", {"smile": tmp_path / "s.obj", "mouth_opened": tmp_path / "o.obj"})
    np.testing.assert_allclose(oh.deltas[1], h.deltas[1], atol=1e-5)
    np.testing.assert_allclose(oh.deltas[0], h.deltas[0], atol=1e-5)
    assert np.all(oh.deltas[2:] == 0)
    write_obj(tmp_path / "bad.obj", h.vertices[:3], [[0, 1, 2]])
    with pytest.raises(MeshError, match="has 3 vertices"):
        load_obj_head(tmp_path / "n.obj", {"smile": tmp_path / "bad.obj"})
    with pytest.raises(MeshError, match="unknown basic action"):
        load_obj_head(tmp_path / "n.obj", {"grin": tmp_path / "s.obj"})


def test_head_file_round_trip_and_errors(tmp_path):
    h = tiny_head()
    h.landmarks = np.array([0, 3])
    p = tmp_path / "h.npz"
    save_head(h, p)
    h2 = load_head(p)
    np.testing.assert_array_equal(h2.vertices, h.vertices)
    np.testing.assert_array_equal(h2.deltas, h.deltas)
    assert h2.landmarks.tolist() == [0, 3]
    p.write_bytes(p.read_bytes()[:100])
    with pytest.raises(MeshError, match="h.npz"):
        load_head(p)


def test_landmarks_between_vertices_follow_the_blended_mesh(tmp_path):
    """A landmark blended from vertices is that blend on the neutral and on every blended mesh,
    survives a save and load, and malformed blends are refused."""
    h = tiny_head()
    support, weights = np.array([[0, 1], [3, 3]]), np.array([[0.75, 0.25], [1.0, 0.0]])
    hb = HeadMesh(vertices=h.vertices, faces=h.faces, deltas=h.deltas, landmarks=[0, 3],
                  landmark_support=support, landmark_weights=weights)
    b = np.array([0.2, 0.0, 1.0, 0.5, 0.0, 0.7])
    m = hb.blend(b)
    np.testing.assert_allclose(hb.landmark_points(b), [0.75 * m[0] + 0.25 * m[1], m[3]], atol=1e-12)
    np.testing.assert_allclose(hb.landmark_deltas()[:, 0], 0.75 * h.deltas[:, 0] + 0.25 * h.deltas[:, 1])
    save_head(hb, tmp_path / "b.npz")
    back = load_head(tmp_path / "b.npz")
    np.testing.assert_allclose(back.landmark_points(b), hb.landmark_points(b), atol=1e-12)
    for kw, match in [(dict(landmark_weights=[[0.5, 0.4], [1.0, 0.0]]), "sum to 1"),
                      (dict(landmark_weights=[[1.2, -0.2], [1.0, 0.0]]), ">= 0"),
                      (dict(landmark_support=[[0, 9], [3, 3]]), "0..3"),
                      (dict(landmark_weights=[[0.25, 0.75], [1.0, 0.0]]), "largest weight"),
                      (dict(landmark_support=[[0, 1]], landmark_weights=[[0.75, 0.25]]), r"\(2, K\)"),
                      (dict(landmark_weights=None), "come together")]:
        args = dict(landmark_support=support, landmark_weights=weights)
        args.update(kw)
        with pytest.raises(MeshError, match=match):
            HeadMesh(vertices=h.vertices, faces=h.faces, deltas=h.deltas, landmarks=[0, 3], **args)


# ------------------------------------------------------------------ the default head

def test_default_head_geometry(head):
    assert 4000 <= head.n_vertices <= 7000
    assert head.deltas.shape == (6, head.n_vertices, 3)
    assert head.uvs.shape == (head.n_vertices, 2)
    n = head.normals()
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1, atol=1e-9)
    # the face looks toward +z: normals at the nose tip point forward
    assert n[head.landmarks[30], 2] > 0.5
    # centimetres: a head is about 15-20 cm wide
    skin = head.vertices[head.parts == 0]
    assert 14 < np.ptp(skin[:, 0]) < 22
    # every action moves something, and nothing moves further than ~5 cm
    m = np.linalg.norm(head.deltas, axis=2).max(axis=1)
    assert np.all(m > 0.3) and np.all(m < 5)


def test_default_head_landmarks_sanity(head):
    p = head.landmark_points()
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    # subject's right (36-41, 17-21) at x < 0, i.e. on the image's left
    assert np.all(x[36:42] < 0) and np.all(x[42:48] > 0) and np.all(x[17:22] < 0) and np.all(x[22:27] > 0)
    # eye corners: outer right < inner right < inner left < outer left
    assert x[36] < x[39] < x[42] < x[45]
    # vertical order: brows above eyes above nose tip above mouth above chin
    assert y[17:27].min() > y[36:48].max()
    assert y[36:48].min() > y[30] > y[48:68].max() > y[8]
    assert np.argmax(z) == 30  # nose tip is the most forward landmark
    assert x[48] < x[62] < x[54] and abs(x[62]) < 0.05 and abs(x[8]) < 0.05
    # jaw runs from the subject's right to left through the chin
    assert np.all(np.diff(x[2:15]) > 0) and x[0] < 0 < x[16]
    assert np.all(np.diff(y[0:9]) < 0) and np.all(np.diff(y[8:17]) > 0)
    # left/right symmetry of the mesh carries over to the landmarks (mirror pairs)
    from aam.templates import IBUG68
    mp = IBUG68.mirror_permutation
    np.testing.assert_allclose(x[mp], -x, atol=1e-9)
    np.testing.assert_allclose(y[mp], y, atol=1e-9)


def test_default_head_lower_nose_and_mouth_points_sit_where_annotators_put_them(head):
    """On the neutral head the mouth points lie along the lips where 300-W annotators space them on
    closed mouths (the inner corners 0.078 of the mouth's width in from the corners; the former
    vertices: 0.026), and 33 at the subnasale, 0.057 eye distances below the alar points 31/35 as
    on the annotated photos (the former vertex: 0.077, on the upper lip)."""
    from animator.rig.head_landmarks import MOUTH_SPACING
    from aam.templates import IBUG68

    p = head.landmark_points()
    a, b = p[48, 0], p[54, 0]
    mirror = IBUG68.mirror_permutation
    for j, f in MOUTH_SPACING.items():
        assert abs((p[j, 0] - a) / (b - a) - f) < 0.005, j
        assert abs((b - p[mirror[j], 0]) / (b - a) - f) < 0.005, mirror[j]
    eye = np.linalg.norm(p[36] - p[45])
    assert abs((p[31, 1] - p[33, 1]) / eye - 0.057) < 0.005
    assert abs((p[32, 1] - p[33, 1]) / eye - 0.028) < 0.005 and abs((p[34, 0] - p[32, 0]) / eye - 0.165) < 0.01
    # 33 is where the columella meets the lip: the nose's underside above it faces down, the lip below forward
    n = head.normals()
    above = [v for v in range(head.n_vertices) if abs(head.vertices[v, 0]) < 1e-6
             and 0.2 < head.vertices[v, 1] - p[33, 1] < 0.5 and head.vertices[v, 2] > p[33, 2] - 0.5]
    assert above and all(n[v, 1] < -0.6 for v in above)
    # a blended landmark moves with the lips: the opened mouth parts the inner lip points
    w = np.zeros(len(head.actions))
    w[list(head.actions).index("mouth_opened")] = 1.0
    q = head.landmark_points(w)
    assert q[62, 1] - q[66, 1] > 0.3 and q[61, 1] - q[67, 1] > 0.3


def test_default_head_actions_move_the_right_landmarks(head):
    P0 = head.landmark_points()
    D = head.landmark_deltas()
    ai = {a: i for i, a in enumerate(head.actions)}
    gap = lambda P, up, lo: (P[up, 1] - P[lo, 1]).mean()
    # right eye closed: its lid gap closes, the left eye does not move
    Pr = P0 + D[ai["right_eye_closed"]]
    assert gap(Pr, [37, 38], [41, 40]) < 0.3 * gap(P0, [37, 38], [41, 40])
    assert np.abs(D[ai["right_eye_closed"], 42:48]).max() < 1e-9
    Pl = P0 + D[ai["left_eye_closed"]]
    assert gap(Pl, [43, 44], [47, 46]) < 0.3 * gap(P0, [43, 44], [47, 46])
    # mouth opened: the inner lips separate by more than a centimetre
    Po = P0 + D[ai["mouth_opened"]]
    assert gap(Po, [62], [66]) - gap(P0, [62], [66]) > 1.0
    # smile: mouth corners go up and outward
    Ds = D[ai["smile"]]
    assert Ds[48, 1] > 0.2 and Ds[54, 1] > 0.2 and Ds[48, 0] < 0 < Ds[54, 0]
    # brow raise: that side's brow goes up more than the other side's
    Db = D[ai["left_eyebrow_raised"]]
    assert Db[22:27, 1].mean() > 0.1 and Db[22:27, 1].mean() > 2 * Db[17:22, 1].mean()


def test_default_head_lashes_close_with_the_lids(head):
    """The face units move only the skin; the lash strips turn with the lid margins about the
    eyeball's centre (:func:`animator.rig.lashes.follow_lids`), so a closed eye keeps its upper
    lashes on the closed lid instead of leaving them where the open lid was."""
    from scipy.spatial import cKDTree

    v = head.vertices
    part = lambda name: head.parts == head.part_names.index(name)
    left = v[:, 0] > 0
    centre = v[part("eye") & left].mean(axis=0)
    radius = np.linalg.norm(v[part("eye") & left] - centre, axis=1).max()
    lash = np.flatnonzero(part("eyelash") & left)
    w = np.zeros(len(head.actions))
    w[list(head.actions).index("left_eye_closed")] = 1.0
    closed = head.blend(w)
    # the upper strip's roots: on the eyeball's surface, above its centre
    dist = np.linalg.norm(v[lash] - centre, axis=1)
    roots = lash[(dist < radius + 0.05) & (v[lash, 1] > centre[1] + 0.2)]
    assert len(roots) >= 5
    # they came down with the lid (its margin points 43, 44 drop 0.5 cm; the lower lid rises 0.3) ...
    assert (v[roots, 1] - closed[roots, 1]).mean() > 0.35
    lid = cKDTree(closed[part("skin")])
    assert lid.query(closed[roots])[0].max() < 0.15               # ... and stay on its margin
    moved = np.linalg.norm(closed[lash] - centre, axis=1)
    assert np.abs(moved - dist).max() < 0.2                       # turned about the eyeball, not pushed into it
    other = part("eyelash") & ~left
    assert np.abs(closed[other] - v[other]).max() < 1e-9          # the other eye's lashes stay


def test_default_head_blinks_close_the_lids_at_weight_one(head):
    """MakeHuman's blink met the lids at 0.78 and crossed them by 0.026 eye distances at 1
    (:func:`animator.rig.head.blinks_meet_at_one`); the scanned ICT head's ends 0.004 apart."""
    from animator.rig.head import LID_PAIRS
    P0 = head.landmark_points()
    eye = np.linalg.norm(P0[36] - P0[45])
    for action, pairs in LID_PAIRS.items():
        w = np.zeros(len(head.actions))
        gaps = []
        for amount in (0.0, 0.5, 1.0):
            w[list(head.actions).index(action)] = amount
            P = head.landmark_points(w)
            gaps.append(np.mean([P[u, 1] - P[b, 1] for u, b in pairs]) / eye)
        assert gaps[0] > 0.08                      # open
        assert abs(gaps[1] - gaps[0] / 2) < 0.005  # half way at 0.5
        assert abs(gaps[2]) < 0.003                # the lids meet, not cross


def test_default_head_closes_its_eyes_where_annotated_closed_eyes_close(head):
    """The closed lids meet near the line of the eye corners, as on the 29 closed eyes annotated
    in the shared LFPW/HELEN photos (0.040 eye widths below it): the lower lid rises as the upper
    one comes down. MakeHuman's blink alone let the upper lid fall onto the hanging lower lid, 0.118
    below that line."""
    P0 = head.landmark_points()
    for action, (outer, inner, upper, lower) in {"right_eye_closed": (36, 39, (37, 38), (41, 40)),
                                                 "left_eye_closed": (45, 42, (43, 44), (47, 46))}.items():
        w = np.zeros(len(head.actions))
        w[list(head.actions).index(action)] = 1.0
        P = head.landmark_points(w)
        width = np.linalg.norm(P[inner, :2] - P[outer, :2])
        corners_y = (P[outer, 1] + P[inner, 1]) / 2
        below = (corners_y - P[list(upper + lower), 1].mean()) / width   # head y points up
        assert 0.02 < below < 0.06, (action, below)
        rise = P[list(lower), 1] - P0[list(lower), 1]
        assert np.all(rise > 0.2) and np.all(rise < 0.4), (action, rise)  # cm: the lower lid comes up


def test_blinks_meet_at_one_scales_only_blinks_that_cross():
    from animator.rig.head import blinks_meet_at_one
    lm = np.arange(68)
    v = np.zeros((68, 3))
    v[[37, 38, 43, 44], 1] = 1.0                     # upper lids 1 above the lower ones
    d = np.zeros((6, 68, 3))
    d[2, [37, 38], 1] = -1.25                        # right: crosses by 0.25
    d[3, [43, 44], 1] = -0.5                         # left: closes half way
    d[0, 8, 1] = -2.0                                # the jaw: left alone
    out = blinks_meet_at_one(v, d, lm)
    np.testing.assert_allclose(out[2], d[2] * 0.8)
    np.testing.assert_allclose(out[3], d[3])
    np.testing.assert_allclose(out[0], d[0])


def test_default_head_is_cached(head):
    from animator.rig.head import default_head_cache_path
    assert os.path.exists(default_head_cache_path())
    h2 = default_head()
    np.testing.assert_array_equal(h2.vertices, head.vertices)
    assert h2.landmarks.tolist() == head.landmarks.tolist()


def test_ict_facekit_left_is_plus_x():
    h = load_ict_facekit(dataset_path("ict_facekit"), with_faces=False)
    D = h.landmark_deltas()
    ai = {a: i for i, a in enumerate(h.actions)}
    assert np.linalg.norm(D[ai["left_eye_closed"], 42:48], axis=1).max() > 0.3
    assert np.linalg.norm(D[ai["left_eye_closed"], 36:42], axis=1).max() < 0.05
    assert np.all(h.landmark_points()[42:48, 0] > 0)


# ------------------------------------------------------------------ projection

def test_rotation_conventions():
    for ang in [(10, -5, 30), (-20, 15, -40), (0, 0, 0)]:
        R = rotation_matrix(*ang)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.isclose(np.linalg.det(R), 1)
        np.testing.assert_allclose(angles_from_rotation(R), ang, atol=1e-9)
    cam = Camera()
    nose = np.array([[0, 0, 10.0]])
    cx, cy = cam.centre
    assert project(nose, Pose(yaw=20), cam)[0, 0] > cx + 1       # yaw > 0: nose to the image right
    assert project(nose, Pose(pitch=20), cam)[0, 1] > cy + 1     # pitch > 0: nose down (y down)
    right = project(np.array([[5.0, 0, 0]]), Pose(roll=30), cam)[0]
    assert right[1] < cy                                          # roll > 0: counter-clockwise on screen


def test_projection_perspective_and_weak():
    cam = Camera(focal=800)
    p = project(np.array([[1.0, 2.0, 0.0]]), Pose(translation=np.array([0, 0, -40.0])), cam)[0]
    np.testing.assert_allclose(p, [cam.centre[0] + 20, cam.centre[1] - 40])
    weak = Camera(focal=800, perspective=False)
    a = project(np.array([[1.0, 0, 5.0]]), Pose(translation=np.array([0, 0, -40.0])), weak)[0]
    np.testing.assert_allclose(a[0], weak.centre[0] + 20)
    with pytest.raises(ValueError, match="behind the camera"):
        project(np.array([[0, 0, 50.0]]), Pose(translation=np.array([0, 0, -40.0])), cam)


def test_landmarks_2d_face_size(head):
    d = distance_for_face_size(head, 200, 800)
    y = landmarks_2d(head, None, Pose(translation=np.array([0, 0, -d])), Camera(focal=800))
    assert abs((y[8, 1] - y[36:48, 1].mean()) - 200) < 6  # perspective: eyes and chin differ in depth
    assert y[36, 0] < y[45, 0]  # subject's right eye on the image's left


def test_cache_dir_honours_environment(tmp_path, monkeypatch):
    from animator.cache import user_cache_dir
    monkeypatch.setenv("AAM_WORKBENCH_CACHE", str(tmp_path / "c"))
    assert user_cache_dir("heads") == str(tmp_path / "c" / "heads") and os.path.isdir(tmp_path / "c" / "heads")
    monkeypatch.delenv("AAM_WORKBENCH_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "x"))
    assert user_cache_dir() == str(tmp_path / "x" / "aam-workbench")


def test_wrong_wheel_is_refused(tmp_path, monkeypatch):
    from animator.rig.head import convert_anny_head, ensure_anny_wheel
    fake = tmp_path / "anny-0.6.2-py3-none-any.whl"
    fake.write_bytes(b"not a wheel")
    monkeypatch.setenv("AAM_WORKBENCH_CACHE", str(tmp_path / "c"))
    monkeypatch.setenv("AAM_WORKBENCH_ANNY_WHEEL", str(fake))
    with pytest.raises(MeshError, match="sha256"):
        ensure_anny_wheel()
    with pytest.raises(MeshError, match="not a readable wheel"):
        convert_anny_head(str(fake))
