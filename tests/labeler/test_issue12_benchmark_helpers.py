"""Small pure helpers of the issue-12 benchmarks (from_detector, weights_photos)."""

import numpy as np
import pytest


def test_breakdown_counts_misses_and_failures():
    from benchmarks.from_detector import breakdown

    b = breakdown([0.02, 0.04, float("nan"), 0.5])
    assert b["n_missed"] == 1 and b["n_failed_found"] == 1
    assert b["failed_share_of_mean"] == pytest.approx(0.5 / 3)
    assert b["nme_mean_without_failed"] == pytest.approx(0.03)


def test_side_figures_use_the_common_images():
    from benchmarks.weights_photos import side_figures

    ref = np.zeros((3, 6))
    w = np.array([[0.1] * 6, [np.nan] * 6, [0.3] * 6])
    mask = np.array([True, False, False])
    f = side_figures(w, ref, [0.02, float("nan"), 0.04], mask, [f"a{k}" for k in range(6)])
    assert f["n_found"] == 2 and f["n_missed"] == 1
    assert f["mae"] == pytest.approx(0.1) and f["mae_own_found"] == pytest.approx(0.2)
    assert f["nme_mean_common"] == pytest.approx(0.02)


def test_side_figures_split_the_error_at_rest_from_the_active_one():
    from benchmarks.weights_photos import side_figures

    names = [f"a{k}" for k in range(6)]
    ref = np.zeros((4, 6))
    ref[2:, 0] = 0.5  # action 0 active on the last two images, at rest on the first two
    w = ref.copy()
    w[:2, 0] = 0.1  # noise read as a weight where the annotation is at rest
    w[2:, 0] = [0.3, 0.4]  # too weak where it is active
    f = side_figures(w, ref, [0.03] * 4, np.ones(4, dtype=bool), names)
    assert f["mae_per_action_at_rest"]["a0"] == pytest.approx(0.1)
    assert f["mae_per_action_active"]["a0"] == pytest.approx(0.15)
    assert f["bias_per_action"]["a0"] == pytest.approx((0.1 + 0.1 - 0.2 - 0.1) / 4)
    assert f["mae_per_action"]["a0"] == pytest.approx((0.1 + 0.1 + 0.2 + 0.1) / 4)
    assert np.isnan(f["mae_per_action_active"]["a1"])  # never active: no figure, not a zero
    assert f["mae_per_action_at_rest"]["a1"] == 0.0


def test_side_figures_average_the_expression_offsets_on_the_common_images():
    from aam.metrics import EXPRESSION_DISTANCES
    from benchmarks.weights_photos import side_figures

    ref = np.zeros((3, 6))
    w = np.array([[0.1] * 6, [np.nan] * 6, [0.3] * 6])
    offsets = np.array([[0.01, 0.02, -0.03, 0.0], [np.nan] * 4, [0.03, 0.0, -0.01, 0.02]])
    f = side_figures(w, ref, [0.02, float("nan"), 0.04], np.array([True, False, True]),
                     [f"a{k}" for k in range(6)], offsets)
    got = f["expression_offsets_mean"]
    assert list(got) == list(EXPRESSION_DISTANCES)
    np.testing.assert_allclose([got[k] for k in EXPRESSION_DISTANCES], [0.02, 0.01, -0.02, 0.01])
    plain = side_figures(w, ref, [0.02] * 3, np.ones(3, bool), [f"a{k}" for k in range(6)])
    assert "expression_offsets_mean" not in plain
