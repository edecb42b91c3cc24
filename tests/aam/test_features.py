"""Dense descriptors against slow, loop-by-loop reference implementations on small images."""

import math

import numpy as np
import pytest

from aam import features as F
from aam.errors import ModelError


#: Tolerance of the pooled and normalised descriptors against the atan2 references: the code takes
#: the angle from OpenCV's phase, within 0.01 degrees of atan2, which moves a bin weight by up to
#: 2e-4 of the gradient magnitude. A misplaced bin, cell or anchor moves values by 1e-2 or more.
PHASE_ATOL = 5e-4


def _img(h=13, w=17, seed=0):
    rng = np.random.default_rng(seed)
    g = rng.random((h, w)).astype(np.float32)
    g[4:9, 5:12] += 0.5  # a bright block: strong edges in every direction
    return g


def ref_orientations(g, n_bins, signed):
    """Per-pixel soft-binned orientation histograms, one pixel at a time."""
    h, w = g.shape
    out = np.zeros((h, w, n_bins))
    period = 2 * math.pi if signed else math.pi
    for y in range(h):
        for x in range(w):
            gx = (float(g[y, min(x + 1, w - 1)]) - float(g[y, max(x - 1, 0)])) / 2
            gy = (float(g[min(y + 1, h - 1), x]) - float(g[max(y - 1, 0), x])) / 2
            mag = math.hypot(gx, gy)
            u = (math.atan2(gy, gx) % period) * n_bins / period
            for b in range(n_bins):
                d = abs(u - b)
                d = min(d, n_bins - d)
                out[y, x, b] = mag * max(0.0, 1.0 - d)
    return out


def ref_box(h, cell):
    """OpenCV's box filter (anchor at cell // 2) with the border repeated, one window at a time."""
    H, W, B = h.shape
    a = cell // 2
    out = np.zeros_like(h)
    for y in range(H):
        for x in range(W):
            acc = np.zeros(B)
            for dy in range(cell):
                for dx in range(cell):
                    yy = min(max(y - a + dy, 0), H - 1)
                    xx = min(max(x - a + dx, 0), W - 1)
                    acc += h[yy, xx]
            out[y, x] = acc / cell ** 2
    return out


def ref_normalise(v, eps=F.HIST_EPS):
    v = np.asarray(v, dtype=np.float64)
    return v / np.sqrt(np.sum(v * v, axis=-1, keepdims=True) + eps * eps)


def ref_bilinear(img, x, y):
    H, W = img.shape[:2]
    x0, y0 = math.floor(x), math.floor(y)
    fx, fy = x - x0, y - y0

    def at(yy, xx):
        return img[min(max(yy, 0), H - 1), min(max(xx, 0), W - 1)]

    return ((1 - fx) * (1 - fy) * at(y0, x0) + fx * (1 - fy) * at(y0, x0 + 1)
            + (1 - fx) * fy * at(y0 + 1, x0) + fx * fy * at(y0 + 1, x0 + 1))


@pytest.mark.parametrize("n_bins,signed", [(8, True), (9, False), (4, True)])
def test_orientation_images_match_reference(n_bins, signed):
    g = _img()
    got = F.orientation_images(g, n_bins, signed)
    want = ref_orientations(g, n_bins, signed)
    assert got.shape == want.shape and got.dtype == np.float32
    # OpenCV's phase (the fast path) is within 0.01 degrees of atan2: allow 0.02 degrees, i.e. a bin
    # weight off by at most magnitude * n_bins / period * 0.02 degrees, plus float32 rounding
    gx, gy = F.central_gradient(g)
    mag = np.hypot(gx, gy)[:, :, None]
    period = 2 * math.pi if signed else math.pi
    assert np.all(np.abs(got - want) <= mag * n_bins / period * math.radians(0.02) + 2e-6)
    # soft binning keeps the magnitude: the bins of a pixel sum to its gradient magnitude
    np.testing.assert_allclose(got.sum(axis=2), np.hypot(gx, gy), atol=2e-6)


@pytest.mark.parametrize("cell", [1, 3, 4])
def test_box_and_triangle_pooling_match_reference(cell):
    g = _img(11, 14, seed=2)
    o = ref_orientations(g, 8, True)
    np.testing.assert_allclose(F.pooled_orientations(g, 8, cell, True, "box"), ref_box(o, cell), atol=PHASE_ATOL)
    np.testing.assert_allclose(F.pooled_orientations(g, 8, cell, True, "triangle"),
                               ref_box(ref_box(o, cell), cell), atol=PHASE_ATOL)


def test_hog_and_dsift_match_reference():
    g = _img(12, 15, seed=3)
    hog = F.hog(g, cell=4)
    want = ref_normalise(ref_box(ref_orientations(g, 9, False), 4))
    assert hog.shape == (12, 15, 9)
    np.testing.assert_allclose(hog, want, atol=PHASE_ATOL)
    ds = F.dsift(g, cell=4)
    want = ref_normalise(ref_box(ref_box(ref_orientations(g, 8, True), 4), 4))
    assert ds.shape == (12, 15, 8)
    np.testing.assert_allclose(ds, want, atol=PHASE_ATOL)
    # unit length where there are edges, near zero where the image is flat
    flat = F.dsift(np.full((10, 10), 0.3, np.float32))
    assert np.abs(flat).max() == 0.0
    assert np.linalg.norm(ds[6, 8]) == pytest.approx(1.0, abs=0.05)


def test_feature_registry_and_channel_counts():
    g = _img(20, 24)
    for name in ("intensity", "igo", "gradient", "hog", "dsift"):
        fn, n_ch = F.feature_function(name)
        assert fn(g).shape == (20, 24, n_ch)
    with pytest.raises(ModelError, match="unknown feature 'sift'"):
        F.feature_function("sift")
    with pytest.raises(ModelError, match="pooling"):
        F.pooled_orientations(g, pooling="max")


@pytest.mark.parametrize("cell,grid,pooling", [(4, 2, "box"), (3, 3, "box"), (4, 2, "triangle")])
def test_landmark_descriptors_match_reference(cell, grid, pooling):
    g = _img(24, 26, seed=4)
    o = ref_orientations(g, 8, True)
    pooled = ref_box(o, cell) if pooling == "box" else ref_box(ref_box(o, cell), cell)
    shift = F.pooling_anchor_shift(cell, pooling)
    # points on a 1/4-pixel grid: OpenCV's remap interpolates with 1/32-pixel weights, exact there
    pts = np.array([[[8.25, 9.5], [13.0, 12.75], [2.5, 20.0]], [[16.75, 6.0], [10.0, 10.0], [25.0, 1.0]]])
    got = F.landmark_descriptors(F.pooled_groups(g, 8, cell, True, pooling), pts, grid, cell,
                                 anchor_shift=shift)
    assert got.shape == (2, 3, grid * grid * 8)
    for i in range(2):
        for j in range(3):
            px, py = pts[i, j]
            cells = []
            for r in range(grid):
                for c in range(grid):
                    x = px + (c - (grid - 1) / 2) * cell + shift
                    y = py + (r - (grid - 1) / 2) * cell + shift
                    cells.append(ref_bilinear(pooled, x, y))
            np.testing.assert_allclose(got[i, j], ref_normalise(np.concatenate(cells)), atol=PHASE_ATOL)
    # the same from the stacked (H, W, B) map as from its channel groups
    same = F.landmark_descriptors(F.pooled_orientations(g, 8, cell, True, pooling), pts, grid, cell,
                                  anchor_shift=shift)
    np.testing.assert_allclose(same, got, atol=1e-7)


def test_box_cell_is_centred_on_the_point():
    """With the anchor shift, a cell's histogram is that of the cell x cell pixels centred on the point."""
    g = _img(20, 20, seed=5)
    o = ref_orientations(g, 8, True)
    cell = 4
    point = np.array([[9.5, 7.5]])  # pixels 8..11 in x, 6..9 in y are the 4x4 around it
    got = F.landmark_descriptors(F.pooled_groups(g, 8, cell, True, "box"), point, 1, cell,
                                 anchor_shift=F.pooling_anchor_shift(cell, "box"))
    want = ref_normalise(o[6:10, 8:12].mean(axis=(0, 1)))
    np.testing.assert_allclose(got[0], want, atol=PHASE_ATOL)
