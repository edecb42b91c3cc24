"""The learned cascaded fitter: it reduces the error of held-out faces, synthetic and real."""

import argparse

import numpy as np
import pytest

from aam.dataset import find_labelled_images
from aam.errors import ModelError
from aam.fitting.cascade import NormalEquations, default_stages, perturb_like_benchmark
from aam.imageio import to_gray
from aam.metrics import nme
from aam.start_shapes import perturbed_start
from aam.templates import IBUG68
from aam.training import TrainingCancelled, train_aam
from tests.aam import synthetic
from tests.conftest import dataset_path

#: small stages so the tests train in about a second (grid 1: one cell per landmark)
SMALL_STAGES = [(0.5, 4, 1), (1.0, 4, 1), (1.0, 3, 1)]


@pytest.fixture(scope="module")
def cascade_model():
    images, shapes = synthetic.dataset(34, seed=5)
    model = train_aam(images[:28], shapes[:28], IBUG68, diagonal=80, n_shape=(3, 4), n_appearance=(5, 8),
                      cascade_stages=SMALL_STAGES, cascade_perturbations=5, augment_mirror=True)
    return model, images[28:], shapes[28:]


def test_cascade_reduces_error_on_held_out_synthetic_faces(cascade_model):
    model, images, shapes = cascade_model
    assert model.fitters == ("fast", "accurate", "cascade", "cascade+fast", "cascade+accurate")
    assert model.best_fitter == "cascade+accurate" and model.fast_fitter == "cascade"
    before, after, stage_err = [], [], []
    for i, (img, gt) in enumerate(zip(images, shapes)):
        start = perturbed_start(model.reference_shape, gt, seed=i, noise=0.04)
        r = model.fit(img, start, fitter="cascade")
        before.append(nme(start, gt, IBUG68))
        after.append(nme(r.shape, gt, IBUG68))
        # one recorded shape per stage after the start, the last one with the AAM's residual
        assert len(r.shapes) == len(SMALL_STAGES) + 1 and len(r.costs) == len(r.shapes)
        assert np.isfinite(r.final_cost) and r.n_iters == len(SMALL_STAGES)
        stage_err.append([nme(s, gt, IBUG68) for s in r.shapes])
    assert np.mean(before) > 0.05
    assert np.mean(after) < 0.15 * np.mean(before), (before, after)
    assert max(after) < 0.02
    # every stage helps on average
    assert np.all(np.diff(np.mean(stage_err, axis=0)) < 0)


def test_cascade_then_aam_and_fit_options(cascade_model):
    model, images, shapes = cascade_model
    gt = shapes[0]
    start = perturbed_start(model.reference_shape, gt, seed=3, noise=0.04)
    r = model.fit(images[0], start, fitter="cascade+fast")
    assert nme(r.shape, gt, IBUG68) < 0.3 * nme(start, gt, IBUG68)
    assert r.n_iters >= len(SMALL_STAGES)
    quiet = model.fit(images[0], start, fitter="cascade", record_costs=False)
    assert quiet.costs == [] and np.allclose(quiet.shape, model.fit(images[0], start, fitter="cascade").shape)
    with pytest.raises(ModelError, match="one value per level"):
        model.fit(images[0], start, fitter="cascade+accurate", max_iters=[3])
    # the first stages alone: what cascade.run gives for them, and a worse fit than all stages
    one = model.fit(images[0], start, fitter="cascade", cascade_stages=1)
    assert np.allclose(one.shape, model.cascade.run(images[0], start, n_stages=1))
    assert nme(one.shape, gt, IBUG68) > nme(quiet.shape, gt, IBUG68)
    with pytest.raises(ModelError, match="cascade_stages must be 1 to 3"):
        model.fit(images[0], start, fitter="cascade", cascade_stages=4)
    # the same first stages by name (what --fitter cascade:K and the photo chain take)
    two = model.fit(images[0], start, fitter="cascade:2")
    assert np.allclose(two.shape, model.fit(images[0], start, fitter="cascade", cascade_stages=2).shape)
    assert np.allclose(model.fit(images[0], start, fitter="cascade:3").shape, quiet.shape)  # all of them
    for bad in ("cascade:4", "cascade:0", "cascade:x"):
        with pytest.raises(ModelError, match="first k, 1 <= k <= 3"):
            model.fit(images[0], start, fitter=bad)
    with pytest.raises(ModelError, match="runs 2 cascade stages"):
        model.fit(images[0], start, fitter="cascade:2", cascade_stages=1)
    from animator.face_pipeline import FacePipeline
    from labeler.cli import fitter_name

    assert FacePipeline(model, fitter="cascade:2").fitter == "cascade:2"
    with pytest.raises(ModelError, match="cascade:1 to cascade:3"):
        FacePipeline(model, fitter="cascade+cascade")
    assert fitter_name("cascade:3") == "cascade:3"
    with pytest.raises(argparse.ArgumentTypeError, match="unknown fitter 'cascade:'"):
        fitter_name("cascade:")


def test_refinement_after_the_cascade_keeps_what_the_shape_model_cannot_hold(cascade_model):
    """The AAM step after the cascade moves the shape within its subspace only; the part of the
    cascade's shape outside it (here: a shape model of 4 modes at the finest level) is carried
    over, turned with the step's similarity, instead of being projected away."""
    from aam.canvas import level_matrix
    from aam.model import keep_detail
    from aam.procrustes import apply_affine

    model, images, shapes = cascade_model
    lv = model.levels[-1]
    lf = lv.fitter("accurate")
    gt = shapes[1]
    # the ground truth in the finest level's canvas frame, and its remainder off the subspace
    M = level_matrix(lv.scale)
    start = apply_affine(M, apply_affine(model.canvas_matrix(gt), gt))
    projected = lf.shape(lf.params(start))
    rest = start - projected
    assert np.abs(rest).max() > 0.05  # 4 modes do not hold the whole face
    # a fitted shape that is the projection turned by 3 degrees, scaled by 1.02 and shifted
    a, k = np.deg2rad(3.0), 1.02
    R = k * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    fitted = projected @ R.T + [1.5, -0.5]
    kept = keep_detail(lf, start)(fitted)
    assert np.allclose(kept, start @ R.T + [1.5, -0.5], atol=1e-9)
    # end to end: the refinement is closer to the truth than the subspace projection of its start
    img = images[1]
    start_img = perturbed_start(model.reference_shape, gt, seed=11, noise=0.04)
    casc = model.fit(img, start_img, fitter="cascade").shape
    both = model.fit(img, start_img, fitter="cascade+accurate").shape
    assert nme(both, gt, IBUG68) < nme(casc, gt, IBUG68) + 0.005


def test_stage_reads_only_the_region_it_needs(cascade_model):
    """Fitting resamples only the part of each stage canvas around the landmarks; same result as the whole canvas."""
    from aam.canvas import extract_canvas
    from aam.fitting.cascade import padded_frame, stage_descriptors
    from aam.procrustes import apply_affine, invert_affine

    from aam.fitting.cascade import CascadedRegression

    model, images, shapes = cascade_model
    # the scale-1 stages: the synthetic faces are the model's size, so no stage area-averages
    full = model.cascade
    casc = CascadedRegression([st for st in full.stages if st.scale == 1.0], full.reference_shape,
                              full.frame_size, full.diagonal)
    gray, gt = images[1], shapes[1]
    s = perturbed_start(model.reference_shape, gt, seed=9, noise=0.04)
    got = casc.run(gray, s)
    for st in casc.stages:  # the plain way: the whole padded canvas at every stage
        _, size = padded_frame(casc.frame_size, casc.diagonal, st.scale)
        M = casc.stage_matrix(s, st.scale)
        x = stage_descriptors(extract_canvas(gray, M, size), apply_affine(M, s), st).reshape(-1)
        d = (x @ st.weights).astype(np.float64) + st.bias
        M1 = casc.stage_matrix(s, 1.0)
        s = apply_affine(invert_affine(M1), apply_affine(M1, s) + d.reshape(-1, 2))
    np.testing.assert_allclose(got, s, atol=1e-3)


def test_maps_cut_with_room_serve_points_that_moved_into_it():
    """A repeated part stage's second pass samples its first pass's maps (RoiMaps): cut with
    REPEAT_ROOM pixels to spare, they give the same descriptors as maps cut afresh for points that
    moved up to that much, and say so; points that moved further are not covered."""
    from aam.fitting.cascade import REPEAT_ROOM, roi_descriptors, roi_maps

    images, shapes = synthetic.dataset(1, seed=4)
    gray = images[0].astype(np.float32)
    M = np.array([[1.0, 0.0, 12.0], [0.0, 1.0, 8.0]])  # no zoom: no area-averaging step
    size = (gray.shape[1] + 24, gray.shape[0] + 16)
    pts = shapes[0][36:48] + M[:, 2]  # the eyes, in canvas pixels
    maps = roi_maps(gray, M, pts, 4, 3, size, REPEAT_ROOM)
    moved = pts + np.random.default_rng(0).uniform(-1, 1, pts.shape) * (REPEAT_ROOM - 0.5)
    assert maps.covers(moved)
    np.testing.assert_allclose(maps.descriptors(moved), roi_descriptors(gray, M, moved, 4, 3, size), atol=1e-5)
    tight = roi_maps(gray, M, pts, 4, 3, size)  # cut without room: its own points only
    assert tight.covers(pts) and not tight.covers(pts + [1.5, 0.0])
    assert not maps.covers(pts + [REPEAT_ROOM + 1.5, 0.0])


def test_models_without_cascade_refuse_cascade_fitters():
    images, shapes = synthetic.dataset(6, seed=2)
    model = train_aam(images, shapes, IBUG68, diagonal=80, n_shape=(2, 3), n_appearance=(3, 4))
    assert model.cascade is None and model.best_fitter == "accurate" and model.fast_fitter == "fast"
    with pytest.raises(ModelError, match="cascade_stages"):
        model.fit(images[0], shapes[0], fitter="cascade")


def test_training_reports_progress_and_can_be_cancelled():
    images, shapes = synthetic.dataset(6, seed=4)
    seen = []

    def progress(done, total, msg):
        seen.append((done, total, msg))

    train_aam(images, shapes, IBUG68, diagonal=80, n_shape=(2, 3), n_appearance=(3, 4),
              cascade_stages=[(0.5, 4, 1)], cascade_perturbations=2, progress=progress)
    assert seen[-1][0] == seen[-1][1] and any("cascade stage 1/1" in m for _, _, m in seen)
    assert all(d <= t for d, t, _ in seen) and [d for d, _, _ in seen] == sorted(d for d, _, _ in seen)

    def cancel(done, total, msg):
        if msg.startswith("cascade"):
            raise TrainingCancelled()

    with pytest.raises(TrainingCancelled):
        train_aam(images, shapes, IBUG68, diagonal=80, n_shape=(2, 3), n_appearance=(3, 4),
                  cascade_stages=[(0.5, 4, 1)], cascade_perturbations=2, progress=cancel)
    with pytest.raises(ModelError, match="cascade_stages"):
        train_aam(images, shapes, IBUG68, cascade_stages=[(0.5, 4)])
    with pytest.raises(ModelError, match="bad cascade stage"):
        train_aam(images, shapes, IBUG68, diagonal=80, n_shape=(2, 3), n_appearance=(3, 4),
                  cascade_stages=[(0.5, 0, 1)])


def test_normal_equations_match_a_direct_ridge_solve():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(700, 12)) + 3.0
    W_true = rng.normal(size=(12, 3))
    Y = X @ W_true + 0.5 + 0.01 * rng.normal(size=(700, 3))
    ne = NormalEquations(12, 3, block=64)  # many partial blocks
    for k in range(0, 700, 37):
        ne.add(X[k:k + 37], Y[k:k + 37])
    W, b = ne.solve(ridge=1e-6)
    Xc = X - X.mean(axis=0)
    lam = 1e-6 * np.trace(Xc.T @ Xc) / 12
    W_direct = np.linalg.solve(Xc.T @ Xc + lam * np.eye(12), Xc.T @ (Y - Y.mean(axis=0)))
    np.testing.assert_allclose(W, W_direct, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(X @ W + b, Y, atol=0.05)


def test_training_perturbations_look_like_the_shared_start_shapes():
    """4 % noise: scale spread 4 % about 0.98, rotation within 7.2 degrees (the benchmark's recipe)."""
    ref = IBUG68.mean_shape * 100
    rng = np.random.default_rng(1)
    scales, angles = [], []
    for _ in range(400):
        s = perturb_like_benchmark(ref, ref, rng, 0.04)
        c = s - s.mean(axis=0)
        r = ref - ref.mean(axis=0)
        scales.append(np.sqrt(np.sum(c * c) / np.sum(r * r)))
        angles.append(np.degrees(np.arctan2(np.sum(r[:, 0] * c[:, 1] - r[:, 1] * c[:, 0]), np.sum(r * c))))
    assert np.mean(scales) == pytest.approx(0.98, abs=0.006) and np.std(scales) == pytest.approx(0.04, abs=0.006)
    assert max(np.abs(angles)) <= 7.2 + 1e-6 and np.std(angles) > 3.5
    assert [s[0] for s in default_stages(4)] == [0.5, 0.5, 1.0, 1.0] and default_stages(0) == []


def test_cascade_improves_real_photos():
    train = find_labelled_images(dataset_path("lfpw", "trainset"))[:120]
    test = find_labelled_images(dataset_path("lfpw", "testset"))[:10]
    imgs, shapes = zip(*[it.load(68) for it in train])
    model = train_aam([to_gray(i).astype(np.float32) for i in imgs], shapes, IBUG68, n_appearance=(20, 40),
                      cascade_stages=[(0.5, 7, 2), (1.0, 6, 2)], cascade_perturbations=4, augment_mirror=True)
    start_err, casc_err = [], []
    for i, it in enumerate(test):
        img, gt = it.load(68)
        start = perturbed_start(model.reference_shape, gt, seed=i)
        start_err.append(nme(start, gt, IBUG68))
        casc_err.append(nme(model.fit(img, start, fitter="cascade").shape, gt, IBUG68))
    assert np.mean(casc_err) < 0.7 * np.mean(start_err), (start_err, casc_err)


def test_photo_fitting_and_placement_use_the_best_fitter(cascade_model):
    """``fit``, the Label tab's placement refinement and the Train tab's evaluation build their
    chain from FIT_SETTINGS, whose 'best' is the cascade then Wiberg on a model that has one."""
    from animator.face_pipeline import FIT_SETTINGS, fit_pipeline
    from labeler.placement_service import PlacementService

    model, images, shapes = cascade_model
    assert FIT_SETTINGS["fitter"] == "best"
    assert model.resolve_fitter("best") == "cascade+accurate" and model.resolve_fitter("quickest") == "cascade"
    face = fit_pipeline(model)
    assert face.fitter == "cascade+accurate"
    svc = PlacementService(IBUG68)
    svc.set_model(model, 28)
    assert svc.face.fitter == "cascade+accurate"
    gt = shapes[1]
    start = perturbed_start(model.reference_shape, gt, seed=11, noise=0.04)
    best = model.fit(images[1], start, fitter="best")
    assert np.array_equal(best.shape, model.fit(images[1], start, fitter="cascade+accurate").shape)
    assert nme(best.shape, gt, IBUG68) < 0.5 * nme(start, gt, IBUG68)
    with pytest.raises(ModelError, match="unknown fitter"):
        fit_pipeline(model, fitter="wiberg")
