"""benchmarks.common: menpo-style crops and greyscale, 300-W metrics, the shared start shapes."""

import os

import numpy as np
import pytest

from benchmarks import common
from tests.conftest import dataset_path


def face(scale=100.0, shift=(200.0, 150.0)):
    """A 68-point shape whose outer eye corners (36, 45) are ``scale`` apart."""
    rng = np.random.default_rng(1)
    s = rng.uniform(-0.8, 0.8, (68, 2)) * scale
    s[36] = (-scale / 2, 0.0)
    s[45] = (scale / 2, 0.0)
    return s + np.asarray(shift)


def test_crop_box_follows_menpo_rule():
    # landmarks span x 10.2..50.7 (40.5 wide), y 20.5..100.1 (79.6 high): the margin is half the
    # smaller side (20.25); min is floored, max ceiled, then clipped to the image
    shape = np.array([[10.2, 20.5], [50.7, 100.1], [30.0, 60.0]])
    assert common.crop_box(shape, (1000, 1000)) == (0, 0, 71, 121)
    assert common.crop_box(shape + 100, (1000, 1000)) == (89, 100, 171, 221)
    assert common.crop_box(shape + 100, (200, 160)) == (89, 100, 160, 200)


def test_crop_grey_offset_and_luminosity():
    img = np.zeros((300, 400, 3), np.uint8)
    img[..., 0] = 255  # pure red
    shape = face(50.0, (200.0, 150.0))
    grey, off = common.crop_grey(img, shape)
    x0, y0, x1, y1 = common.crop_box(shape, img.shape[:2])
    assert grey.shape == (y1 - y0, x1 - x0)
    np.testing.assert_array_equal(off, [x0, y0])
    np.testing.assert_allclose(grey, 0.299, atol=1e-3)  # menpo's luminosity weight of red
    # equal channels stay as they are: the weights sum to one
    np.testing.assert_allclose(common.to_grey(np.full((4, 4, 3), 0.25)), 0.25, atol=1e-3)
    np.testing.assert_allclose(common.to_grey(np.full((4, 4), 51, np.uint8)), 0.2)


def test_nme_is_outer_eye_normalised():
    gt = face(80.0)
    assert common.nme(gt, gt) == 0.0
    assert common.nme(gt + [8.0, 0.0], gt) == pytest.approx(0.1)
    assert common.nme(gt + [6.0, 8.0], gt) == pytest.approx(10.0 / 80.0)
    with pytest.raises(ValueError):
        common.nme(gt[:10], gt)


def test_auc_and_failure_rate():
    assert common.auc([0.0, 0.0]) == 1.0
    assert common.auc([0.08, 0.2]) == 0.0
    assert common.auc([0.04]) == pytest.approx(0.5)
    errs = np.array([0.01, 0.03, 0.05, 0.07, 0.09, 0.2])
    t, ced = common.ced_curve(errs, 0.08, 8001)
    assert common.auc(errs) == pytest.approx(np.trapezoid(ced, t) / 0.08, abs=1e-3)
    assert common.failure_rate(errs) == pytest.approx(2 / 6)
    # a miss (NaN) is a failure and adds nothing to the area
    assert common.failure_rate([0.01, np.nan]) == 0.5
    assert common.auc([0.04, np.nan]) == pytest.approx(0.25)
    row = common.summarise([0.02, 0.04, np.nan], fit_ms=[1.0, 3.0, np.nan])
    assert row["n_missed"] == 1
    assert row["nme_mean"] == pytest.approx(0.03)
    assert row["failure_rate_0.08"] == pytest.approx(1 / 3)
    assert row["failure_rate_0.08_found"] == 0.0
    assert row["fit_ms_median"] == 2.0


def test_match_to_dataset_keeps_errors_when_images_were_resized():
    gt = face(120.0, (600.0, 500.0))
    init = gt + np.random.default_rng(2).normal(0, 4, gt.shape)
    entry = {"stem": "x", "init": init, "gt": gt, "crop_offset_xy": np.zeros(2)}
    local = 0.5 * gt + [0.3, -0.2]  # the image on disk was halved
    (m,) = common.match_to_dataset([entry], [local], [(600, 600)])
    assert m["rescaled"] == pytest.approx(0.5)
    assert common.nme(m["init"], m["gt"]) == pytest.approx(common.nme(init, gt))
    assert m["crop"] == common.crop_box(local, (600, 600))
    (same,) = common.match_to_dataset([entry], [gt], [(1200, 1200)])
    assert same["rescaled"] == 1.0
    np.testing.assert_array_equal(same["init"], init)
    with pytest.raises(ValueError):
        common.match_to_dataset([entry], [gt[::-1]], [(1200, 1200)])


def test_shared_start_shapes_reproduce_the_readme_figures():
    if not os.path.exists(common.DEFAULT_INIT_SHAPES):
        pytest.skip(f"shared start shapes not available: {common.DEFAULT_INIT_SHAPES}")
    dataset_path("lfpw", "testset")
    entries = common.load_init_shapes()
    assert len(entries) == 224
    assert entries[0]["stem"] == "image_0001"
    row = common.summarise(common.errors_of([e["init"] for e in entries],
                                            [e["gt"] for e in entries]))
    # ../shared/benchmarks/README.md: start shapes 0.102 / 0.096 / AUC 0.035 / failures 0.78
    assert row["nme_mean"] == pytest.approx(0.102, abs=5e-4)
    assert row["nme_median"] == pytest.approx(0.096, abs=5e-4)
    assert row["auc_0.08"] == pytest.approx(0.035, abs=5e-4)
    assert row["failure_rate_0.08"] == pytest.approx(0.78, abs=5e-3)


def test_scores_with_aam_metrics_itself():
    from aam import metrics
    from aam.templates import IBUG68

    # the very same code, loaded from aam/metrics.py by path (as the peer venvs do)
    for name in ("nme", "auc", "failure_rate", "ced_curve", "errors_of"):
        assert getattr(common, name).__code__.co_filename == metrics.__file__
    assert common.summarise.__code__.co_filename == metrics.__file__
    gt = face(90.0)
    pred = gt + np.random.default_rng(3).normal(0, 3, gt.shape)
    assert metrics.nme(pred, gt, IBUG68) == common.nme(pred, gt)
    errs = np.array([0.01, 0.03, 0.05, 0.07, 0.09, 0.2, np.nan])
    assert metrics.failure_rate(errs, 0.08) == common.failure_rate(errs) == pytest.approx(3 / 7)
    assert metrics.auc(errs, 0.08) == common.auc(errs)
    assert metrics.summary(errs) == common.summarise(errs)


def test_vs_menpofit_ratios_follow_the_issue_definitions():
    from benchmarks.vs_menpofit import ratios

    def row(ms, nme, cpu=None):
        return {"fit_ms_median": ms, "fit_cpu_ms_median": cpu or ms, "nme_mean": nme}

    theirs = {"igo/project_out": row(36.0, 0.078), "igo/wiberg": row(180.0, 0.050),
              "intensity/project_out": row(26.0, 0.160), "intensity/wiberg": row(100.0, 0.059)}
    ours = {"igo/fast": row(4.0, 0.070), "igo/accurate": row(30.0, 0.045),
            "intensity/fast": row(2.0, 0.090), "intensity/accurate": row(20.0, 0.055)}
    per, top = ratios(ours, theirs, ["intensity", "igo"])
    assert per["igo"]["fast_speedup"] == pytest.approx(9.0)
    assert per["igo"]["fast_nme_ratio"] == pytest.approx(0.070 / 0.078)
    assert per["intensity"]["fast_speedup"] == pytest.approx(13.0)
    # accurate: menpofit's most accurate configuration against our most accurate one
    assert top["menpofit_most_accurate"] == "igo/wiberg"
    assert top["ours_most_accurate"] == "igo/accurate"
    assert top["accurate_speedup"] == pytest.approx(6.0)
    assert top["accurate_nme_ratio"] == pytest.approx(0.9)
    # without our side (core not importable) only the peers' best is named
    per, top = ratios({}, theirs, ["igo"])
    assert per == {} and "accurate_speedup" not in top


def test_peer_cache_key_ignores_where_the_data_lives(tmp_path, monkeypatch):
    from benchmarks import vs_menpofit

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    task = {"settings": {"diagonal": 150},
            "train": [{"image": "/a/trainset/image_0001.jpg", "gt": [[1.0, 2.0]]}],
            "test": [{"image": "/a/testset/image_0001.jpg", "gt": [[1.0, 2.0]],
                      "init": [[1.5, 2.5]], "crop": [0, 0, 5, 5]}]}
    moved = {**task, "train": [{**task["train"][0], "image": "/b/trainset/image_0001.jpg"}],
             "test": [{**task["test"][0], "image": "/b/testset/image_0001.jpg"}]}
    worker = vs_menpofit.MENPOFIT_WORKER
    a = vs_menpofit.peer_cache_path("menpofit", ["x"], worker, task, [])
    assert a == vs_menpofit.peer_cache_path("menpofit", ["x"], worker, moved, [])
    assert a.startswith(str(tmp_path))
    changed = {**task, "settings": {"diagonal": 100}}
    assert a != vs_menpofit.peer_cache_path("menpofit", ["x"], worker, changed, [])
    assert a != vs_menpofit.peer_cache_path("menpofit", ["y"], worker, task, [])
