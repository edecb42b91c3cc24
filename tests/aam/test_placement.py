"""Initial placement: mean shape on a detection (roll included), its inverse, the calibration."""

import cv2
import numpy as np
import pytest

from aam.dataset import LabelledImage, find_labelled_images
from aam.detection import Detection, RotationInvariantDetector, _affine, wrap_deg
from aam.errors import ImageLoadError, ModelError, TemplateError
from aam.placement import (fit_calibration, load_calibration, normalise_reference,
                           place_shape, shape_to_detection)
from aam.templates import IBUG68, IMM73
from animator.face_pipeline import choose_face
from tests.conftest import dataset_path


def nme(a, b):
    return float(np.mean(np.linalg.norm(a - b, axis=1)) / np.linalg.norm(b[36] - b[45]))


def test_place_shape_geometry():
    cal = load_calibration()
    ref = IBUG68.mean_shape
    det = Detection(center=(100.0, 80.0), size=60.0, roll_deg=0.0)
    s = place_shape(ref, det, IBUG68)
    assert s.shape == (68, 2)
    assert np.linalg.norm(s[36] - s[45]) == pytest.approx(cal["eye_scale"] * 60, rel=1e-9)
    assert np.allclose(0.5 * (s[36] + s[45]), np.array([100, 80]) + 60 * np.asarray(cal["eye_offset"]))
    # rolled +90 (counter-clockwise as seen): the subject's left eye (image right) is now above
    s90 = place_shape(ref, Detection(center=(100.0, 80.0), size=60.0, roll_deg=90.0), IBUG68)
    assert s90[45, 1] < s90[36, 1] and abs(s90[45, 0] - s90[36, 0]) < 1e-9
    # the mouth is on the image's right of the eyes for +90
    assert s90[48:68, 0].mean() > s90[36:48, 0].mean()


def test_reference_pose_does_not_matter():
    """A model's reference shape may be scaled, rotated, translated: only its form counts."""
    det = Detection(center=(50.0, 60.0), size=80.0, roll_deg=-25.0)
    a = place_shape(IBUG68.mean_shape, det, IBUG68)
    t = np.radians(30)
    R = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    b = place_shape(IBUG68.mean_shape @ R.T * 150 + [300, 200], det)  # template from point count
    assert np.allclose(a, b)
    n = normalise_reference(IBUG68.mean_shape @ R.T * 7 + 3, IBUG68)
    assert np.allclose(n[36], [-0.5, 0]) and np.allclose(n[45], [0.5, 0])


@pytest.mark.parametrize("roll", [0.0, 33.0, -120.0, 180.0])
def test_shape_to_detection_inverts_placement(roll):
    det = Detection(center=(210.5, 99.25), size=73.0, roll_deg=roll)
    for tpl in (IBUG68, IMM73):
        back = shape_to_detection(place_shape(tpl.mean_shape, det, tpl), tpl)
        assert np.allclose(back.center, det.center) and back.size == pytest.approx(det.size)
        assert abs(wrap_deg(back.roll_deg - roll)) < 1e-9 and back.source == "shape"


def test_tracker_from_shape_uses_its_calibration():
    """A tracker turns a fitted shape back into the box it was placed from, with the same constants."""
    from aam.tracking import FaceTracker
    cal = dict(load_calibration(), eye_scale=0.62, eye_offset=[0.03, -0.11])
    det = Detection(center=(300.0, 200.0), size=120.0, roll_deg=20.0)
    shape = place_shape(IBUG68.mean_shape, det, IBUG68, calibration=cal)
    tracker = FaceTracker(RotationInvariantDetector(), template=IBUG68, calibration=cal)
    back = tracker.update_from_shape(shape)
    assert np.allclose(back.center, det.center) and back.size == pytest.approx(det.size)
    assert abs(wrap_deg(back.roll_deg - 20.0)) < 1e-9
    # with the photo calibration instead, the box is off by several pixels and percent
    photo = FaceTracker(RotationInvariantDetector(), template=IBUG68).update_from_shape(shape)
    assert np.linalg.norm(np.subtract(photo.center, det.center)) > 5 or abs(photo.size / det.size - 1) > 0.05


def test_affine_and_errors():
    det = Detection(center=(0.0, 0.0), size=100.0, roll_deg=0.0)
    a = place_shape(IBUG68.mean_shape, det, IBUG68, transform="affine")
    cal = load_calibration()
    assert np.linalg.norm(a[36] - a[45]) == pytest.approx(100 * cal["affine_scale"][0], rel=1e-6)
    with pytest.raises(ModelError):
        place_shape(IBUG68.mean_shape, det, IBUG68, transform="projective")
    with pytest.raises(ModelError):
        place_shape(IBUG68.mean_shape, Detection(center=(0, 0), size=0.0, roll_deg=0.0), IBUG68)
    with pytest.raises(TemplateError):
        place_shape(np.zeros((68, 2)), det, IBUG68)  # coincident eye corners
    with pytest.raises(TemplateError):
        place_shape(np.zeros((5, 2)), det)  # no template has 5 points
    with pytest.raises(TemplateError):
        place_shape(IBUG68.mean_shape[:10], det, IBUG68)


def _small(item, eye=45.0):
    image, shape = item.load()
    k = eye / np.linalg.norm(shape[36] - shape[45])
    return cv2.resize(image, None, fx=k, fy=k, interpolation=cv2.INTER_AREA), (shape + 0.5) * k - 0.5


def test_placement_on_rotated_real_faces():
    """Detector + calibrated placement puts the mean shape on real faces at any roll."""
    items = find_labelled_images(dataset_path("lfpw", "testset"))[:4]
    det = RotationInvariantDetector(bin_step_deg=30, min_size=48, work_side=400)
    errors = []
    for it, roll in zip(items, (0.0, 60.0, -100.0, 150.0)):
        image, shape = _small(it)
        M, size = _affine(1.0, -roll, (image.shape[1], image.shape[0]))
        r = cv2.warpAffine(image, M, size, borderMode=cv2.BORDER_REPLICATE)
        s = shape @ M[:, :2].T + M[:, 2]
        # the photo chain's face choice on the priority search's faces, then the calibrated placement
        d = choose_face(det.detect(r, stop_at_first=True), "best")
        placed = place_shape(IBUG68.mean_shape, d, IBUG68)
        errors.append(nme(placed, s))
    # an initial placement from a box only: the median over the 300-W images is about 0.1
    assert np.median(errors) < 0.12 and max(errors) < 0.2, errors


def test_no_face_places_nothing():
    det = RotationInvariantDetector(bin_step_deg=60)
    assert choose_face(det.detect(np.full((120, 160), 90, np.uint8), stop_at_first=True), "best") is None
    with pytest.raises(ImageLoadError):
        det.detect(None)


def test_calibration_refit_matches_stored():
    """Re-run the calibration fit on a few LFPW training images: close to the stored constants."""
    folder = dataset_path("lfpw", "trainset")
    items = find_labelled_images(folder)[::100][:7]
    # faces scaled small keeps it fast; the constants are in units of the box side
    class Small(LabelledImage):
        def load(self, n_points=None):
            return _small(LabelledImage(self.image_path, self.annotation_path), 50.0)

    res = fit_calibration([Small(i.image_path, i.annotation_path) for i in items],
                          RotationInvariantDetector(max_roll_deg=30, min_size=48), IBUG68)
    stored = load_calibration()
    assert res["n_images"] >= 5
    assert res["constants"]["eye_scale"] == pytest.approx(stored["eye_scale"], rel=0.08)
    assert np.allclose(res["constants"]["eye_offset"], stored["eye_offset"], atol=0.04)
