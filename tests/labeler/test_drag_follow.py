"""Points follow a dragged point: the conditional correction, the simulated user, the service."""

import numpy as np
import pytest

from aam.shape_model import build_shape_model
from aam.templates import IMM73
from labeler.drag_follow import DragFollow, drags_to_correct


def _shape_model(template=IMM73, n=40, seed=0):
    """A shape model of the template's mean deformed by a few smooth fields (widen, stretch, tilt)."""
    rng = np.random.default_rng(seed)
    m = template.mean_shape * 100.0
    shapes = []
    for _ in range(n):
        a, b, c = rng.normal(0, 0.08, 3)
        s = m * [1 + a, 1 + b] + c * m[:, ::-1] * [1, 0]
        shapes.append(s + rng.normal(0, 0.5, m.shape))
    return build_shape_model(shapes, m, max_components=6)


def _face(template=IMM73, scale=200.0, at=(300.0, 250.0)):
    return template.mean_shape * scale + at


def test_a_shifted_placement_needs_one_drag():
    """A placement off by a translation: the first drag brings every other point along."""
    truth = _face()
    placed = truth + [9.0, -7.0]  # 0.057 of the eye distance (200 px): every point is off
    thr = 0.05 * IMM73.normalising_distance(truth)
    follow = DragFollow(_shape_model(), IMM73)
    dragged, verified = drags_to_correct(placed, truth, thr)
    assert dragged.all()  # without following every point is dragged
    dragged, verified = drags_to_correct(placed, truth, thr, follow)
    assert dragged.sum() == 1
    err = np.linalg.norm(verified - truth, axis=1)
    assert err.max() <= thr and err.mean() < 0.5 * np.hypot(9.0, 7.0)  # most of the shift followed


def test_fixed_points_land_and_pinned_points_stay():
    truth = _face()
    rng = np.random.default_rng(1)
    placed = truth + rng.normal(0, 4, truth.shape)
    follow = DragFollow(_shape_model(), IMM73)
    fixed = np.zeros(len(truth), bool)
    fixed[[3, 10, 40]] = True
    disp = np.zeros_like(truth)
    disp[10] = [6.0, -2.0]  # 3 and 40 were placed earlier: they must not move
    out = follow.follow(placed, fixed, disp)
    np.testing.assert_allclose(out[[3, 40]], placed[[3, 40]])
    np.testing.assert_allclose(out[10], placed[10] + [6.0, -2.0])
    moved = np.linalg.norm(out - placed, axis=1)
    assert moved[~fixed].max() > 0.5  # the others followed
    # near point 10 they follow more than far from it, and nothing overshoots the drag
    near = np.argsort(np.linalg.norm(truth - truth[10], axis=1))[1:6]
    far = np.argsort(np.linalg.norm(truth - truth[10], axis=1))[-6:]
    assert moved[near].mean() > moved[far].mean()
    assert moved[~fixed].max() <= np.hypot(6.0, 2.0) * 1.05


def test_learned_corrections_move_what_the_project_corrects():
    """Corrections that always lowered the mouth teach a drag of one mouth point to lower the rest."""
    mouth = np.array(IMM73.groups["mouth"]) if "mouth" in IMM73.groups else None
    if mouth is None:
        mouth = np.array([i for g, idx in IMM73.groups.items() if "lip" in g or "mouth" in g for i in idx])
    assert len(mouth) >= 4
    truth = _face()
    d = IMM73.normalising_distance(truth)
    rng = np.random.default_rng(2)
    corrections = []
    for _ in range(30):
        placed = truth + rng.normal(0, 1.0, truth.shape)
        verified = placed.copy()
        verified[mouth, 1] += rng.uniform(4, 12)
        corrections.append(DragFollow.correction_vector_for(IMM73, placed, verified))
    placed = truth.copy()
    placed[mouth, 1] -= 12.0  # the mouth placed too high
    fixed = np.zeros(len(truth), bool)
    fixed[mouth[0]] = True
    disp = np.zeros_like(truth)
    disp[mouth[0]] = [0.0, 12.0]
    plain = DragFollow(_shape_model(), IMM73).follow(placed, fixed, disp)
    learned = DragFollow(_shape_model(), IMM73, corrections).follow(placed, fixed, disp)
    rest = mouth[1:]
    err_plain = np.linalg.norm(plain[rest] - truth[rest], axis=1).mean()
    err_learned = np.linalg.norm(learned[rest] - truth[rest], axis=1).mean()
    assert err_learned < 0.6 * err_plain
    assert err_learned < 0.05 * d
    # and the points off the mouth, which the corrections never moved, move less than without them
    others = np.setdiff1d(np.arange(len(truth)), mouth)
    moved_plain = np.linalg.norm(plain[others] - placed[others], axis=1).mean()
    moved_learned = np.linalg.norm(learned[others] - placed[others], axis=1).mean()
    assert moved_learned < moved_plain


def test_too_few_corrections_are_not_used():
    truth = _face()
    corr = [DragFollow.correction_vector_for(IMM73, truth, truth + 3.0)] * (DragFollow.min_corrections - 1)
    a = DragFollow(_shape_model(), IMM73).covariance(truth)
    b = DragFollow(_shape_model(), IMM73, corr).covariance(truth)
    np.testing.assert_array_equal(a, b)


def test_bad_inputs():
    from aam.templates import IBUG68

    with pytest.raises(ValueError, match="73 points"):
        DragFollow(_shape_model(), IBUG68)
    with pytest.raises(ValueError, match="order"):
        drags_to_correct(_face(), _face(), 1.0, DragFollow(_shape_model(), IMM73), order="random")
    # incomplete shapes: no correction, and nothing follows (the similarity needs every point)
    holey = _face()
    holey[5] = np.nan
    assert DragFollow.correction_vector_for(IMM73, holey, _face()) is None
    free, fixed_idx, K = DragFollow(_shape_model(), IMM73).gain(holey, np.arange(73) == 3)
    assert len(free) == 0 and K.shape == (0, 2)


def test_follow_reduces_dragging_on_real_faces():
    """IMM: a project model of persons 1-6 placing persons 7-12 from our detector; the simulated
    user drags the worst point first. Following must save a good share of the drags."""
    from aam.dataset import find_labelled_images
    from animator.face_pipeline import choose_face
    from labeler.placement_service import PlacementService, train_project_model
    from tests.conftest import dataset_path

    items = find_labelled_images(dataset_path("imm_frontal"))
    train = [it for it in items if int(it.image_path.split("/")[-1][:2]) <= 6][::3]
    test = [it for it in items if int(it.image_path.split("/")[-1][:2]) > 6][::6]
    imgs, shapes = zip(*(it.load(IMM73.n_points) for it in train))
    svc = PlacementService(IMM73)
    svc.set_model(train_project_model(imgs, shapes, IMM73, cascade_stages=0), len(shapes))
    assert svc.drag_follow() is not None
    plain, followed = [], []
    for k, it in enumerate(test):
        img, gt = it.load(IMM73.n_points)
        res = svc.place(img, detection=choose_face(svc.detect_all(img), svc.face_choice))
        thr = 0.05 * IMM73.normalising_distance(gt)
        plain.append(drags_to_correct(res.shape, gt, thr)[0].mean())
        dragged, verified = drags_to_correct(res.shape, gt, thr, svc.drag_follow())
        followed.append(dragged.mean())
        assert np.linalg.norm(verified - gt, axis=1).max() <= thr + 1e-9
        assert svc.learn_correction(res.shape, verified, key=f"face{k}")
    assert svc.n_corrections == len(test)
    # there is dragging to save (about 15 % of the points: 0.149 or 0.151 depending on the BLAS threads)
    assert np.mean(plain) > 0.10
    assert np.mean(followed) < 0.75 * np.mean(plain)


def test_service_without_model_has_no_follow():
    from labeler.placement_service import PlacementService

    svc = PlacementService(IMM73)
    assert svc.drag_follow() is None
    assert not svc.learn_correction(np.zeros((5, 2)), np.zeros((5, 2)))  # wrong point count
    assert svc.learn_correction(_face(), _face() + 1.0)
    assert svc.n_corrections == 1


def test_placement_is_kept_with_the_annotation(synth_project):
    """The model's placement a face was corrected from survives saving and loading (so later
    sessions learn its correction); a malformed one is refused with the file named."""
    import json

    from aam.errors import ProjectError
    from labeler.project import ImageRecord, Project

    p = synth_project
    shape = _face(scale=60.0, at=(160.0, 120.0))
    p.set_points(0, shape, status="auto", placed=True)
    verified = shape + 2.0
    p.set_points(1, verified, status="verified")
    rec = p.record(0).copy()
    rec.points = verified
    rec.status = "verified"
    p.save_record(rec)
    again = Project.open(p.folder)
    np.testing.assert_allclose(again.record(0).placed, shape, atol=1e-3)
    assert again.record(1).placed is None  # typed in, never placed by a model
    (key, placed, points), = again.verified_corrections()
    assert key == again.images[0]
    np.testing.assert_allclose(points - placed, 2.0, atol=2e-3)
    # new points replace the placement unless they are one
    again.set_points(0, shape, status="auto")
    assert again.record(0).placed is None
    d = rec.to_dict()
    d["placed"] = [[1.0, 2.0]] * 5
    with pytest.raises(ProjectError, match=r"x\.json.*'placed' must list 73"):
        ImageRecord.from_dict(d, IMM73.n_points, source="x.json")
    d["placed"] = [[1.0, float("nan")]] * 73
    with pytest.raises(ProjectError, match="'placed'"):
        ImageRecord.from_dict(json.loads(json.dumps(d)), IMM73.n_points, source="x.json")


def test_a_drag_does_not_wait_for_a_running_placement():
    """Detections and fits hold the service's lock in a worker thread for hundreds of ms; the
    editor asks for the follow at every drag start, in the GUI thread, and must not wait for them."""
    import threading

    from aam.dataset import find_labelled_images
    from labeler.placement_service import PlacementService, train_project_model
    from tests.conftest import dataset_path

    items = find_labelled_images(dataset_path("imm_frontal"))[:8]
    imgs, shapes = zip(*(it.load(IMM73.n_points) for it in items))
    svc = PlacementService(IMM73)
    svc.set_model(train_project_model(imgs, shapes, IMM73, cascade_stages=0), len(shapes))
    got = []
    with svc._lock:  # as a placement running in a worker thread holds it
        t = threading.Thread(target=lambda: got.append(svc.drag_follow()))
        t.start()
        t.join(timeout=10)
        assert not t.is_alive() and isinstance(got[0], DragFollow)
    assert svc.drag_follow() is got[0]  # cached until the model or the corrections change
    svc.learn_correction(_face(), _face() + 1.0)
    assert svc.drag_follow() is not got[0]
