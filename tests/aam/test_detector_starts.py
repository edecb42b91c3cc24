"""Issue 12: the cascade learns from detector-like starts; photo face choice needs a real overlap."""

from types import SimpleNamespace

import numpy as np
import pytest

from aam.errors import ModelError
from aam.fitting.cascade import DETECTOR_SCALE_SD, training_starts
from aam.procrustes import apply_affine, similarity_matrix
from animator.face_pipeline import MIN_FACE_OVERLAP, PHOTO_DETECTOR, choose_face


def _scale_of(start, gt):
    M = similarity_matrix(gt, start)
    return float(np.hypot(M[0, 0], M[1, 0]))


def test_training_starts_mix_benchmark_and_detector_scales():
    rng = np.random.default_rng(0)
    ref = np.random.default_rng(1).normal(size=(68, 2)) * 30
    gt = ref * 1.3 + 5
    starts = training_starts(ref, gt, rng, 400, detector_fraction=0.5)
    assert starts.shape == (400, 68, 2)
    s_bench = np.log([_scale_of(s, gt) for s in starts[:200]])
    s_det = np.log([_scale_of(s, gt) for s in starts[200:]])
    # the benchmark recipe's scale has a 4 % spread (menpofit's randn), the detector-like one DETECTOR_SCALE_SD
    assert np.std(s_bench) == pytest.approx(0.04, rel=0.2)
    assert np.std(s_det) == pytest.approx(DETECTOR_SCALE_SD, rel=0.2)
    only_bench = training_starts(ref, gt, np.random.default_rng(0), 10, detector_fraction=0.0)
    assert np.std(np.log([_scale_of(s, gt) for s in only_bench])) < 0.06
    with pytest.raises(ModelError):
        training_starts(ref, gt, rng, 4, detector_fraction=1.5)


def test_overlap_choice_needs_min_overlap():
    face_box = (100, 100, 100, 100)
    mouth = SimpleNamespace(box=(140, 170, 20, 20), score=5.0, size=20.0)     # IoU 0.04
    face = SimpleNamespace(box=(90, 80, 120, 120), score=1.0, size=120.0)     # IoU ~0.69
    assert choose_face([mouth, face], "overlap", face_box) is face
    assert choose_face([mouth], "overlap", face_box) is None
    assert choose_face([mouth], "overlap", face_box, min_overlap=0.0) is mouth
    assert 0 < MIN_FACE_OVERLAP < 0.45


def test_photo_detector_settings_build_a_detector():
    from aam.detection import RotationInvariantDetector

    det = RotationInvariantDetector(**PHOTO_DETECTOR)
    assert det.range_deg == (-90.0, 90.0) and det.confirm_neighbours == PHOTO_DETECTOR["confirm_neighbours"]


def _non_rigid(start, shape):
    """How far ``start`` is from ``shape`` once the similarity between them is removed."""
    aligned = apply_affine(similarity_matrix(start, shape), start)
    return float(np.abs(aligned - shape).max())


def test_training_starts_from_other_faces_shapes():
    rng = np.random.default_rng(2)
    ref = np.random.default_rng(1).normal(size=(68, 2)) * 30
    others = np.stack([ref + np.random.default_rng(10 + k).normal(size=(68, 2)) * 3 for k in range(5)])
    gt = others[2] * 1.3 + 5
    starts = training_starts(ref, gt, rng, 400, detector_fraction=0.0, others=others, own=2, other_fraction=0.25)
    # each start is the reference shape or one of the other faces' shapes (never the face's own), placed on the face
    dist = np.array([[_non_rigid(s, c) for c in [ref, *others]] for s in starts])
    which = dist.argmin(axis=1)
    assert np.all(dist.min(axis=1) < 1e-6)
    assert not np.any(which == 3)  # others[2], the face itself
    from_others = np.mean(which > 0)
    assert from_others == pytest.approx(0.25, abs=0.06)
    assert set(which[which > 0]) == {1, 2, 4, 5}
    # placed like the benchmark's starts: the same scale spread about the face
    s_other = np.log([_scale_of(s, gt) for s in starts[which > 0]])
    assert np.std(s_other) == pytest.approx(0.04, rel=0.3)
    with pytest.raises(ModelError, match="other_fraction"):
        training_starts(ref, gt, rng, 4, others=others, own=0, other_fraction=1.5)
    with pytest.raises(ModelError, match="at least one other face"):
        training_starts(ref, gt, rng, 4, others=others[:1], own=0, other_fraction=0.5)
    with pytest.raises(ModelError, match="at least one other face"):
        training_starts(ref, gt, rng, 4, other_fraction=0.5)
