"""aam.metrics, the one home of NME / AUC / failure rate / CED: a missed face is a failure everywhere."""

import os
import subprocess
import sys

import numpy as np
import pytest

from aam import metrics
from aam.templates import IBUG68, IMM73


def eyes_apart(d=100.0):
    gt = IBUG68.mean_shape * 100 + 300
    gt[36], gt[45] = (250.0, 300.0), (250.0 + d, 300.0)
    return gt


def test_nme_normalises_by_the_outer_eyes_and_skips_unlabelled_points():
    gt = eyes_apart(100.0)
    assert metrics.nme(gt + [3.0, 4.0], gt) == pytest.approx(0.05)
    assert metrics.nme(gt + [3.0, 4.0], gt, IBUG68) == pytest.approx(0.05)
    assert metrics.nme(gt + [3.0, 4.0], gt, (36, 45)) == pytest.approx(0.05)
    pred = gt.copy()
    pred[:10] += [6.0, 8.0]
    partial = gt.copy()
    partial[:10] = np.nan                      # not labelled: left out
    assert metrics.nme(pred, partial) == 0.0
    with pytest.raises(ValueError, match="template"):
        metrics.nme(IMM73.mean_shape, IMM73.mean_shape)   # 73 points: no default pair
    with pytest.raises(ValueError, match="coincide"):
        metrics.nme(gt, np.zeros((68, 2)))


def test_a_prediction_with_non_finite_points_is_a_miss_not_a_smaller_error():
    gt = eyes_apart()
    pred = gt + [10.0, 0.0]
    pred[5] = np.nan                           # a diverged fit
    e = metrics.nme(pred, gt)
    assert np.isnan(e)
    errs = metrics.errors_of([gt + [1.0, 0.0], pred, None], [gt, gt, gt])
    assert errs[0] == pytest.approx(0.01) and np.isnan(errs[1]) and np.isnan(errs[2])
    assert metrics.failure_rate(errs, 0.08) == pytest.approx(2 / 3)


@pytest.mark.parametrize("miss", [np.nan, np.inf, -np.inf])
def test_missed_faces_count_as_failures_in_every_figure(miss):
    errs = [0.02, 0.04, miss, miss]
    assert metrics.failure_rate(errs, 0.08) == 0.5
    assert metrics.auc(errs, 0.08) == pytest.approx((0.75 + 0.5) / 4)
    t, f = metrics.ced_curve(errs, 0.08, 9)
    assert f[-1] == 0.5 and f.max() == 0.5           # a miss is never below a threshold
    row = metrics.summary(errs)
    assert row["n"] == 4 and row["n_missed"] == 2
    assert row["nme_mean"] == pytest.approx(0.03)
    assert row["failure_rate_0.08"] == 0.5 and row["failure_rate_0.08_found"] == 0.0
    assert row["auc_0.08_found"] == pytest.approx(0.625)


def test_auc_is_the_exact_area_under_the_ced():
    errs = np.array([0.01, 0.03, 0.05, 0.07, 0.09, 0.2])
    t, f = metrics.ced_curve(errs, 0.08, 80001)
    assert metrics.auc(errs) == pytest.approx(np.sum((f[1:] + f[:-1]) / 2 * np.diff(t)) / 0.08, abs=1e-4)
    assert metrics.auc([0.0]) == 1.0 and metrics.auc([0.08, 1.0]) == 0.0
    assert np.isnan(metrics.auc([])) and np.isnan(metrics.failure_rate([]))
    with pytest.raises(TypeError):
        metrics.summary(errs, 0.08, [1.0] * 6)  # fit times are keyword-only


def test_loads_standalone_by_path_with_numpy_only():
    """The peer venvs load this file by path, without the package: it must need numpy only."""
    code = (
        "import importlib.util, sys\n"
        f"spec = importlib.util.spec_from_file_location('m', {metrics.__file__!r})\n"
        "m = importlib.util.module_from_spec(spec); spec.loader.exec_module(m)\n"
        "assert 'aam' not in sys.modules, 'loading aam/metrics.py imported the aam package'\n"
        "bad = sorted(k for k in sys.modules if k.split('.')[0] in ('scipy', 'cv2', 'skimage', 'PySide6'))\n"
        "assert not bad, bad\n"
        "print(m.failure_rate([0.01, float('nan')]))\n")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    out = subprocess.run([sys.executable, "-I", "-c", code], capture_output=True, text=True, env=env, cwd="/")
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "0.5"


def test_expression_offsets_read_the_features_against_the_rest_of_the_face():
    """Brow heights, mouth width and eye distance of a fit against the annotation's, once the fit is
    aligned to it: a raised brow or a wider mouth shows, a fit that is only moved, turned or
    scaled shows nothing."""
    gt = IBUG68.mean_shape * 100 + 300
    d = np.linalg.norm(gt[45] - gt[36])
    np.testing.assert_allclose(metrics.expression_offsets(gt, gt, IBUG68), 0.0, atol=1e-12)
    c, s = np.cos(0.3), np.sin(0.3)
    moved = (gt - 300) @ (1.2 * np.array([[c, -s], [s, c]])).T + [410.0, 270.0]
    np.testing.assert_allclose(metrics.expression_offsets(moved, gt, IBUG68), 0.0, atol=1e-9)
    up = gt.copy()
    up[list(IBUG68.groups["right_brow"])] -= [0.0, 3.0]  # 3 px up (image y points down)
    off = metrics.expression_offsets(up, gt, IBUG68)
    assert off[0] == pytest.approx(3.0 / d, rel=0.05) and abs(off[1]) < 0.1 * off[0]
    wide = gt.copy()
    wide[48] -= [2.0, 0.0]  # the mouth's corners 2 px further out each
    wide[54] += [2.0, 0.0]
    off = metrics.expression_offsets(wide, gt, IBUG68)
    assert off[2] == pytest.approx(4.0 / d, rel=0.05) and abs(off[0]) < 0.1 * off[2]
    import dataclasses

    with pytest.raises(ValueError, match="no group"):
        metrics.expression_offsets(gt, gt, dataclasses.replace(IBUG68, groups={}))
