"""Rotation-invariant detection: bins and priorities, exact mapping back, tracking, bad inputs."""

import math

import cv2
import numpy as np
import pytest

from aam.dataset import LabelledImage
from aam.tracking import FaceTracker
from aam.detection import (Detection, RotationInvariantDetector, _affine, _invert,
                           as_gray_uint8, roll_from_points, rotation_matrix, wrap_deg)
from aam.errors import ImageLoadError, ModelError
from aam.placement import match_detection
from aam.templates import IBUG68
from tests.conftest import dataset_path


def gt_roll(shape):
    return roll_from_points(shape[36:42].mean(0), shape[42:48].mean(0))


@pytest.fixture(scope="module")
def face():
    """A real LFPW test face, scaled to an outer-eye distance of 45 px, cropped to 200x200."""
    folder = dataset_path("lfpw", "testset")
    image, shape = LabelledImage(f"{folder}/image_0001.jpg", f"{folder}/image_0001.pts").load()
    k = 45.0 / np.linalg.norm(shape[36] - shape[45])
    small = cv2.resize(image, None, fx=k, fy=k, interpolation=cv2.INTER_AREA)
    shape = (shape + 0.5) * k - 0.5
    c = shape[17:].mean(0)
    x0, y0 = int(c[0]) - 100, int(c[1]) - 100
    M = np.array([[1.0, 0, -x0], [0, 1.0, -y0]])
    crop = cv2.warpAffine(small, M, (200, 200), borderMode=cv2.BORDER_REPLICATE)
    return crop, shape - [x0, y0]


def rotated(image, shape, roll):
    """Rotate ``image`` so the face rolls by ``roll`` more degrees (CCW as seen), canvas grown."""
    M, size = _affine(1.0, -roll, (image.shape[1], image.shape[0]))
    return cv2.warpAffine(image, M, size, borderMode=cv2.BORDER_REPLICATE), shape @ M[:, :2].T + M[:, 2]


def small_detector(**kw):
    kw.setdefault("bin_step_deg", 30)
    kw.setdefault("min_size", 48)
    kw.setdefault("work_side", 400)
    return RotationInvariantDetector(**kw)


# ------------------------------------------------------------------------------- bins, priorities


def test_priority_order_full_circle():
    det = RotationInvariantDetector(bin_step_deg=30, max_roll_deg=180)
    assert len(det.bins) == 12
    assert det.bins_in_priority_order() == [0, 30, -30, 60, -60, 90, -90, 120, -120, 150, -150, 180]
    # a previous frame's bin goes first, neighbours outward, wrapping around +-180
    assert det.bins_in_priority_order(60)[:5] == [60, 90, 30, 120, 0]
    assert det.bins_in_priority_order(180)[:5] == [180, -150, 150, -120, 120]
    # a start between bins snaps to the nearest one
    assert det.bins_in_priority_order(-50)[0] == -60


def test_priority_order_detection_range():
    det = RotationInvariantDetector(bin_step_deg=15, max_roll_deg=45)
    assert det.bins_in_priority_order() == [0, 15, -15, 30, -30, 45, -45]
    one_sided = RotationInvariantDetector(bin_step_deg=20, max_roll_deg=(30, 100))
    assert one_sided.bins == [40, 60, 80, 100]
    assert one_sided.bins_in_priority_order() == [40, 60, 80, 100]  # nearest to upright first
    assert one_sided.bins_in_priority_order(85) == [80, 100, 60, 40]  # no wrap for a limited range


@pytest.mark.parametrize("kw", [dict(bin_step_deg=0), dict(max_roll_deg=(40, -40)), dict(max_roll_deg=270),
                                dict(cascade="/nonexistent/cascade.xml"), dict(min_size=2)])
def test_bad_configuration(kw):
    with pytest.raises(ModelError):
        RotationInvariantDetector(**kw)


# -------------------------------------------------------------------------------------- geometry


def test_geometry_conventions():
    # positive roll = counter-clockwise as seen (y down): the face's +x axis points up-right
    assert np.allclose(rotation_matrix(90) @ [1, 0], [0, -1])
    assert roll_from_points((0, 0), (10, -10)) == pytest.approx(45)
    assert wrap_deg(190) == pytest.approx(-170) and wrap_deg(-180) == pytest.approx(180)
    d = Detection(center=(50.0, 40.0), size=20.0, roll_deg=90.0)
    c = d.corners()
    assert np.allclose(c.mean(0), [50, 40])
    assert np.allclose(c[1] - c[0], [0, -20])  # top edge runs upwards for a face rolled +90
    assert d.box == pytest.approx((40.0, 30.0, 20.0, 20.0))
    # the working-image warp is exactly invertible, including the downscale
    M, _ = _affine(0.37, 33.0, (640, 480))
    p = np.array([123.4, 321.0, 1.0])
    q = M @ p
    assert np.allclose(_invert(M) @ np.append(q, 1.0), p[:2])


# ------------------------------------------------------------------------------ real rotated faces


@pytest.mark.parametrize("roll", [0.0, 40.0, -75.0, 135.0])
def test_rotated_real_face_maps_back(face, roll):
    image, shape = face
    r, s = rotated(image, shape, roll)
    faces = small_detector().detect(r, stop_at_first=True)
    f = match_detection(faces, s, IBUG68)
    assert f is not None, f"no face at roll {roll}: {faces}"
    eye = np.linalg.norm(s[36] - s[45])
    assert np.linalg.norm(np.asarray(f.center) - s[17:].mean(0)) < 0.3 * eye
    assert 1.6 < f.size / eye < 2.4
    assert abs(wrap_deg(f.roll_deg - gt_roll(s))) < 8.0
    assert f.bin_deg in small_detector().bins


def test_exact_quarter_turn(face):
    """np.rot90 is an exact rotation: the detection must follow it to the pixel and by 90 degrees."""
    image, _ = face
    det = small_detector(bin_step_deg=15, max_roll_deg=(-30, 120))
    a = det.detect(image, stop_at_first=True)[0]
    b = det.detect(np.rot90(image).copy(), stop_at_first=True)[0]
    w = image.shape[1]
    expected = (a.center[1], w - 1 - a.center[0])  # rot90 maps (x, y) -> (y, W-1-x)
    assert np.linalg.norm(np.subtract(b.center, expected)) < 2.0
    assert abs(b.size - a.size) < 0.06 * a.size
    assert abs(wrap_deg(b.roll_deg - a.roll_deg - 90)) < 3.0


def test_translation_maps_back(face):
    image, _ = face
    det = small_detector(max_roll_deg=0)
    a = det.detect(image)[0]
    canvas = np.full((260, 300, 3), 127, np.uint8)
    canvas[37:237, 61:261] = image
    b = det.detect(canvas)[0]
    assert np.allclose(np.subtract(b.center, a.center), (61, 37), atol=1.5)


def test_detection_range_excludes_rolls(face):
    image, shape = face
    r, s = rotated(image, shape, 90)
    assert match_detection(small_detector(max_roll_deg=30).detect(r), s, IBUG68) is None
    assert match_detection(small_detector(max_roll_deg=(60, 120)).detect(r), s, IBUG68) is not None


def test_exhaustive_agrees_with_priority(face):
    image, shape = face
    r, s = rotated(image, shape, -50)
    det = small_detector(max_roll_deg=90)
    runs0 = det.cascade_runs
    ex = match_detection(det.detect_exhaustive(r), s, IBUG68)
    runs_ex = det.cascade_runs - runs0
    runs0 = det.cascade_runs
    pr = match_detection(det.detect(r, stop_at_first=True), s, IBUG68)
    runs_pr = det.cascade_runs - runs0
    assert ex is not None and pr is not None
    assert abs(wrap_deg(ex.roll_deg - pr.roll_deg)) < 4
    assert runs_pr < runs_ex  # the priority search stops early


# -------------------------------------------------------------------------------------- tracking


def test_tracker_roi_then_lost_then_full_search(face):
    image, shape = face
    det = small_detector()
    tr = FaceTracker(det, IBUG68)
    frames = [rotated(image, shape, a) for a in (20, 26, 31)]
    found = [tr.update(f) for f, _ in frames]
    assert all(match_detection([d], s, IBUG68) is not None for d, (_, s) in zip(found, frames))
    assert tr.full_searches == 1 and tr.stats.roi_hits == 2  # only the first frame searched the whole image
    assert [d.source for d in found] == ["full", "roi", "roi"]
    blank = np.full_like(frames[0][0], 120)
    assert tr.update(blank) is None  # face lost: ROI fails, then the full search runs and fails
    assert tr.full_searches == 2 and tr.stats.lost == 1
    d = tr.update(frames[2][0])
    assert d is not None and d.source == "full" and tr.full_searches == 3
    tr.reset()
    assert tr.last is None and tr.full_searches == 0


def test_tracker_from_fitted_shape_skips_detection(face):
    image, shape = face
    r, s = rotated(image, shape, -35)
    tr = FaceTracker(small_detector(), IBUG68)
    d0 = tr.update_from_shape(s)
    assert abs(wrap_deg(d0.roll_deg - gt_roll(s))) < 3 and d0.source == "shape"
    d = tr.update(r)
    assert d is not None and d.source == "roi" and tr.full_searches == 0
    assert match_detection([d], s, IBUG68) is not None


# ------------------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("bad", [None, np.zeros((0, 0), np.uint8), np.zeros((5, 0, 3), np.uint8),
                                 np.zeros((10, 10), bool), np.zeros((10, 10), np.int16),
                                 np.zeros((2, 10, 10, 3), np.uint8), np.zeros((10, 10, 5), np.uint8),
                                 np.full((10, 10), np.nan), "not an image", [[1, 2], [3]]])
def test_bad_input_raises_image_error(bad):
    with pytest.raises(ImageLoadError):
        RotationInvariantDetector().detect(bad)


def test_huge_image_refused_before_reading_pixels():
    huge = np.broadcast_to(np.zeros((1, 1), np.uint8), (20000, 20000))  # a view: no memory used
    with pytest.raises(ImageLoadError, match="limit"):
        RotationInvariantDetector().detect(huge)
    with pytest.raises(ImageLoadError):
        FaceTracker(RotationInvariantDetector()).update(huge)


def test_tiny_or_blank_images_give_no_face():
    det = RotationInvariantDetector(bin_step_deg=45)
    assert det.detect(np.zeros((1, 1), np.uint8)) == []
    assert det.detect(np.zeros((1, 1, 3), np.uint8)) == []
    assert det.detect(np.zeros((30, 300), np.uint8)) == []  # thinner than the smallest face
    assert det.detect(np.full((3000, 4000), 200, np.uint8)) == []  # large: downscaled, not slow
    assert det.detect_exhaustive(np.zeros((1, 1), np.uint8)) == []


def test_gray_float_and_rgba_inputs(face):
    image, shape = face
    det = small_detector(max_roll_deg=0)
    rgb = det.detect(image)[0]
    gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    for variant in (gray, gray[:, :, None], gray.astype(np.float64) / 255.0,
                    np.dstack([image, np.full(gray.shape, 255, np.uint8)])):
        d = det.detect(variant)
        assert d and np.linalg.norm(np.subtract(d[0].center, rgb.center)) < 1.5
    assert as_gray_uint8(gray.astype(np.float32) / 255.0).dtype == np.uint8
    assert math.isfinite(rgb.score) and rgb.neighbours > 0


def test_fast_mode_settles_on_a_weakly_seen_face_after_its_neighbour_bins():
    """A real photo whose face the upright bin sees only weakly (score below "sure"): the fast
    mode ends after the bins beside it instead of searching all 13 photo bins, with the face
    the exhaustive search finds."""
    from animator.face_pipeline import PHOTO_DETECTOR

    folder = dataset_path("lfpw", "testset")
    gray = as_gray_uint8(LabelledImage(f"{folder}/image_0109.jpg", f"{folder}/image_0109.pts").load()[0])
    det = RotationInvariantDetector(**PHOTO_DETECTOR)
    fast = det.detect(gray, stop_at_first=True)
    fast_runs, det.full_frame_runs = det.full_frame_runs, 0
    full = det.detect(gray)
    assert len(det.bins) == 13
    assert det.settle_neighbours <= fast[0].score < det.strong_neighbours
    assert np.hypot(*np.subtract(fast[0].center, full[0].center)) < 0.05 * full[0].size
    assert abs(fast[0].roll_deg - full[0].roll_deg) < 5.0
    # upright and its two neighbours, against every bin
    assert (fast_runs, det.full_frame_runs) == (3, 13)
