"""Training and fitting converge: on synthetic faces with exact landmarks, and on real photos."""

import numpy as np
import pytest

from aam.dataset import find_labelled_images
from aam.errors import ModelError
from aam.imageio import to_gray
from aam.metrics import nme
from aam.start_shapes import perturbed_start
from aam.templates import IBUG68
from aam.training import train_aam
from tests.aam import synthetic
from tests.conftest import dataset_path


@pytest.fixture(scope="module")
def synthetic_model():
    images, shapes = synthetic.dataset(46, seed=3)
    model = train_aam(images[:40], shapes[:40], IBUG68, diagonal=100, n_shape=(3, 3), n_appearance=(15, 20))
    return model, images[40:], shapes[40:]


@pytest.mark.parametrize("fitter", ["fast", "accurate"])
def test_fitters_converge_on_synthetic_faces(synthetic_model, fitter):
    model, images, shapes = synthetic_model
    before, after = [], []
    for i, (img, gt) in enumerate(zip(images, shapes)):
        start = perturbed_start(model.reference_shape, gt, seed=i, noise=0.04)
        r = model.fit(img, start, fitter=fitter, max_iters=30)
        before.append(nme(start, gt, IBUG68))
        after.append(nme(r.shape, gt, IBUG68))
        assert len(r.shapes) == len(r.costs) + 1 and r.n_iters == len(r.costs)
        assert r.costs[-1] <= r.costs[0]  # the fitter's own cost went down
    assert np.mean(before) > 0.03
    # Synthetic faces are exactly in the model's span: a converged fit is sub-pixel.
    assert np.sum(np.array(after) < 0.01) >= len(after) - 1, (before, after)
    assert np.mean(after) < 0.5 * np.mean(before)


def test_fit_result_is_in_image_coordinates_for_rolled_faces(synthetic_model):
    model, images, shapes = synthetic_model
    img, gt = images[0], shapes[0]
    # Roll the image by 40 degrees: the canvas normalisation makes the fit rotation-invariant.
    import cv2

    M = cv2.getRotationMatrix2D((120, 120), 40, 1.0)
    rolled = cv2.warpAffine(img, M, (240, 240), borderMode=cv2.BORDER_REPLICATE)
    gt_r = gt @ M[:, :2].T + M[:, 2]
    start = perturbed_start(model.reference_shape, gt_r, seed=5)
    r = model.fit(rolled, start, fitter="accurate")
    assert nme(r.shape, gt_r, IBUG68) < 0.02


def test_bad_fit_inputs(synthetic_model):
    model, images, shapes = synthetic_model
    with pytest.raises(ModelError, match="68 finite"):
        model.fit(images[0], shapes[0][:10])
    with pytest.raises(ModelError, match="unknown fitter"):
        model.fit(images[0], shapes[0], fitter="magic")
    with pytest.raises(ModelError, match="at least 2"):
        train_aam(images[:1], shapes[:1], IBUG68)


def test_fitting_improves_real_photos():
    train = find_labelled_images(dataset_path("lfpw", "trainset"))[:80]
    test = find_labelled_images(dataset_path("lfpw", "testset"))[:8]
    imgs, shapes = zip(*[it.load(68) for it in train])
    model = train_aam([to_gray(i).astype(np.float32) for i in imgs], shapes, IBUG68, n_appearance=(30, 60))
    start_err, fast_err, acc_err = [], [], []
    for i, it in enumerate(test):
        img, gt = it.load(68)
        start = perturbed_start(model.reference_shape, gt, seed=i)
        start_err.append(nme(start, gt, IBUG68))
        fast_err.append(nme(model.fit(img, start, fitter="fast").shape, gt, IBUG68))
        acc_err.append(nme(model.fit(img, start, fitter="accurate").shape, gt, IBUG68))
    assert np.mean(acc_err) < 0.75 * np.mean(start_err)
    assert np.mean(fast_err) < np.mean(start_err)
