"""Area reduction of big faces (aam.canvas.area_reduced): as one INTER_AREA step, where it maps."""

import cv2
import numpy as np
import pytest

from aam.canvas import area_reduced, extract_canvas
from aam.procrustes import apply_affine


def _blobs(h, w, centres, sigma):
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    img = np.zeros((h, w), np.float32)
    for cx, cy in centres:
        img += np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * sigma ** 2))
    return img


@pytest.mark.parametrize("zoom", [0.6, 0.3, 0.137, 0.05])
def test_reduction_matches_one_area_step_and_maps_pixel_centres(zoom):
    img = _blobs(1400, 1500, [(400.0, 500.0), (1100.3, 900.7)], sigma=40.0)
    x0, y0, x1, y1 = 37, 21, 1493, 1391
    small, R = area_reduced(img, x0, y0, x1, y1, zoom)
    # the crop area the matrix says was used (a two-step reduction trims it to a multiple of its factor)
    w_used, h_used = int(round(small.shape[1] / R[0, 0])), int(round(small.shape[0] / R[1, 1]))
    assert 0 <= (x1 - x0) - w_used < 10 and 0 <= (y1 - y0) - h_used < 10
    one = cv2.resize(img[y0:y0 + h_used, x0:x0 + w_used], small.shape[::-1], interpolation=cv2.INTER_AREA)
    # the same picture as one step to within 1.5 % of its range (big reductions go in two steps,
    # a little blurrier: 1.2 % at zoom 0.05, where a blob is only 2 output pixels wide)
    assert np.abs(small - one).max() < 0.015 * img.max()
    # each blob lands where the matrix says (intensity centroid around it, in the small image)
    for c in [(400.0, 500.0), (1100.3, 900.7)]:
        p = apply_affine(R, np.array([c]))[0]
        r = int(np.ceil(3 * 40 * zoom)) + 1
        ys, xs = np.mgrid[int(p[1]) - r:int(p[1]) + r + 1, int(p[0]) - r:int(p[0]) + r + 1]
        wgt = small[ys, xs]
        centroid = np.array([(wgt * xs).sum(), (wgt * ys).sum()]) / wgt.sum()
        assert np.linalg.norm(centroid - p) < 0.1


def test_a_big_face_canvas_is_the_same_through_the_two_step_reduction():
    """extract_canvas of a face 7x bigger than its canvas: the blob sits where the matrix puts it."""
    img = _blobs(2100, 2000, [(1000.0, 1050.0)], sigma=60.0)
    s = 1 / 7.3
    M = np.array([[s, 0.0, 80 - s * 1000.0], [0.0, s, 70 - s * 1050.0]])  # blob centre -> (80, 70)
    canvas = extract_canvas(img, M, (160, 140))
    y, x = np.mgrid[0:140, 0:160]
    centroid = np.array([(canvas * x).sum(), (canvas * y).sum()]) / canvas.sum()
    np.testing.assert_allclose(centroid, [80.0, 70.0], atol=0.05)
    assert canvas.max() == pytest.approx(1.0, abs=0.02)
