"""The Label tab's placement refines from the project prior and from the detection's box-placed
starts and keeps the lower cost (:meth:`labeler.placement_service.PlacementService.place`); the
project model's mode counts grow with the project; the offered faces (dashed boxes) are the
detections no placed face covers. A stub component stands in for the fitter (no training)."""

from types import SimpleNamespace

import numpy as np

from aam.detection import Detection
from aam.templates import IMM73
from labeler.placement_service import (PlacementService, free_detections, lowest_cost, project_mode_counts)


class StubFace:
    """Records the calls of :meth:`FacePipeline.process` and answers with fixed costs: a fit from a
    start shape costs ``shape_cost``, one from a detection ``box_cost``."""

    def __init__(self, shape_cost, box_cost, accept=True):
        self.shape_cost, self.box_cost, self.accept = shape_cost, box_cost, accept
        self.calls = []

    def process(self, image, start_shape=None, detection=None):
        if start_shape is not None:
            self.calls.append("shape")
            fitted, cost = np.asarray(start_shape, dtype=np.float64) + 1.0, self.shape_cost
        else:
            self.calls.append("box")
            fitted, cost = np.full((IMM73.n_points, 2), 7.0), self.box_cost
        return SimpleNamespace(accepted=self.accept, cost=cost, fitted_shape=fitted,
                               shape=fitted if self.accept else None, reason="" if self.accept else "stub says no")


def _service(shape_cost, box_cost, accept=True, **kw):
    svc = PlacementService(IMM73, **kw)
    det = Detection(center=(100.0, 100.0), size=80.0, roll_deg=0.0)
    for k in range(3):  # the placement prior: three verified faces on their detections
        assert svc.learn(det, svc.place_on_detection(det) + k, key=f"img{k}")
    svc.model = SimpleNamespace(reference_shape=IMM73.mean_shape, n_points=IMM73.n_points)
    svc.face, svc.trained_on = StubFace(shape_cost, box_cost, accept), 3
    return svc, det


def test_lower_cost_of_prior_and_box_starts_wins():
    image = np.zeros((200, 200), np.uint8)
    svc, det = _service(shape_cost=2.0, box_cost=1.0)
    res = svc.place(image, detection=det)
    assert svc.face.calls == ["shape", "box"]
    assert res.method == "model" and np.allclose(res.shape, 7.0) and "from the face box" in res.message
    svc, det = _service(shape_cost=0.5, box_cost=1.0)
    res = svc.place(image, detection=det)
    prior = svc.learned_shape(det)
    assert np.allclose(res.shape, prior + 1.0) and "from the project prior" in res.message


def test_locked_points_or_the_switch_fit_from_the_start_only():
    image = np.zeros((200, 200), np.uint8)
    svc, det = _service(shape_cost=2.0, box_cost=1.0)
    locked = np.zeros(IMM73.n_points, bool)
    locked[:3] = True
    current = svc.learned_shape(det) + 3.0
    res = svc.place(image, current=current, locked=locked, detection=det)
    assert svc.face.calls == ["shape"]
    np.testing.assert_allclose(res.shape[:3], current[:3])
    svc, det = _service(shape_cost=2.0, box_cost=1.0, prior_and_box_starts=False)
    svc.place(image, detection=det)
    assert svc.face.calls == ["shape"]


def test_no_accepted_fit_leaves_the_prior():
    image = np.zeros((200, 200), np.uint8)
    svc, det = _service(shape_cost=2.0, box_cost=1.0, accept=False)
    res = svc.place(image, detection=det)
    assert res.method == "prior" and "rejected: stub says no" in res.message
    np.testing.assert_allclose(res.shape, svc.learned_shape(det))


def test_lowest_cost_prefers_accepted_finite_fits():
    a = SimpleNamespace(accepted=True, cost=3.0)
    b = SimpleNamespace(accepted=False, cost=1.0)
    c = SimpleNamespace(accepted=True, cost=float("nan"))
    d = SimpleNamespace(accepted=True, cost=2.0)
    assert lowest_cost([a, b, c, d]) is d
    assert lowest_cost([b, c]) is c
    assert lowest_cost([b]) is b
    assert lowest_cost([a, SimpleNamespace(accepted=True, cost=3.0)]) is a  # a tie keeps the earlier


def test_mode_counts_grow_to_the_full_counts():
    small = project_mode_counts(10)
    assert small[0][1] <= 8 and small[1][1] <= 9
    counts = [project_mode_counts(n) for n in (10, 20, 50, 100, 200, 805)]
    for (s0, a0), (s1, a1) in zip(counts, counts[1:]):
        assert s1[0] >= s0[0] and s1[1] >= s0[1] and a1[0] >= a0[0] and a1[1] >= a0[1]
    assert project_mode_counts(805) == ((5, 15), (50, 150))


def test_offered_faces_are_the_ones_no_placed_face_covers():
    dets = [SimpleNamespace(box=(200.0 * k, 0.0, 150.0, 150.0)) for k in range(3)]
    square = np.array([[40.0, 40.0], [110.0, 40.0], [110.0, 110.0], [40.0, 110.0]])
    assert free_detections(dets, [square]) == dets[1:]
    assert free_detections(dets, [square, square + [400, 0]]) == [dets[1]]
    assert free_detections(dets, [np.full((4, 2), np.nan)]) == dets  # an unplaced face covers nothing
