"""Following one face through a stream: the detector's region-of-interest search, the full
priority search as fallback, and tracking from a fitted shape (:class:`FaceTracker`).

It sits above both :mod:`aam.detection` (the detector) and :mod:`aam.placement` (which turns a
fitted shape back into the detection box the detector would find), so neither imports the other
through it.
"""

import time
from dataclasses import dataclass

import numpy as np

from aam.detection import as_gray_uint8, wrap_deg
from aam.placement import shape_to_detection


@dataclass
class TrackerStats:
    """What a :class:`FaceTracker` did, for benchmarks and the live pipeline's status line."""

    frames: int = 0
    roi_hits: int = 0
    full_searches: int = 0
    full_search_hits: int = 0
    shape_updates: int = 0
    lost: int = 0
    seconds: float = 0.0

    def to_dict(self):
        return dict(self.__dict__)


class FaceTracker:
    """Follow one face through a stream with the detector's bins and a region of interest.

    Per frame (:meth:`update`): search a de-rolled crop around the previous face at the previous
    roll, then at ±1 bin; stop at the first hit. When that fails (or there is no previous face)
    run the full-frame search in priority order starting from the previous bin, stopping at the
    first bin that finds a face (:attr:`stats` counts these full searches).

    The live pipeline can skip detection: :meth:`update_from_shape` sets the tracked face from
    the last fitted shape, so the next :meth:`update` (after a fitting failure) starts there.

    Parameters
    ----------
    detector : RotationInvariantDetector
    template : aam.templates.Template, optional
        Needed by :meth:`update_from_shape` (default: chosen by point count).
    calibration : dict, optional
        Placement constants (:func:`aam.placement.place_shape`) that :meth:`update_from_shape`
        inverts to turn a shape into a detection box; default: the stored photo calibration.
        Pass the same constants the shapes were placed with, or the box drifts from the one
        the detector would find.
    """

    def __init__(self, detector, template=None, calibration=None):
        self.detector = detector
        self.template = template
        self.calibration = calibration
        self.last = None
        self._prev = None
        self.stats = TrackerStats()

    def reset(self):
        """Forget the tracked face (the next update runs the full search) and zero the counters."""
        self.last = None
        self._prev = None
        self.stats = TrackerStats()

    @property
    def full_searches(self):
        """How many full-frame searches have run since the last :meth:`reset`."""
        return self.stats.full_searches

    def update(self, frame):
        """Find the face in ``frame``; return its :class:`Detection` or ``None`` when none is seen."""
        t0 = time.perf_counter()
        det = self.detector
        gray = as_gray_uint8(frame, det.max_pixels)
        self.stats.frames += 1
        found = None
        if self.last is not None:
            # constant-velocity prediction of the roll (bounded by a bin: a jump is the full search's job)
            v = 0.0
            if self._prev is not None:
                v = float(np.clip(wrap_deg(self.last.roll_deg - self._prev.roll_deg), -det.bin_step_deg,
                                  det.bin_step_deg))
            found = det.detect_in_roi(None, self.last.center, self.last.size, wrap_deg(self.last.roll_deg + v),
                                      gray=gray)
            if found is not None:
                self.stats.roi_hits += 1
        if found is None:
            self.stats.full_searches += 1
            start = None if self.last is None else self.last.roll_deg
            faces = det.detect(gray, start_bin=start, stop_at_first=True)
            if faces:
                if self.last is not None:
                    # prefer the face nearest the one we were following (several people in view)
                    ref = np.asarray(self.last.center)
                    faces.sort(key=lambda d: np.linalg.norm(np.asarray(d.center) - ref) / self.last.size
                               - 0.02 * d.score)
                found = faces[0]
                self.stats.full_search_hits += 1
        if found is None:
            self.stats.lost += 1
        self._prev = self.last if (found is not None and found.source == "roi") else None
        self.last = found
        self.stats.seconds += time.perf_counter() - t0
        return found

    def update_from_shape(self, shape):
        """Track from a fitted shape instead of detecting; returns the derived :class:`Detection`."""
        d = shape_to_detection(shape, self.template, calibration=self.calibration)
        d.bin_deg = self.detector.nearest_bin(d.roll_deg)
        self._prev = self.last if self.last is not None and self.last.source in ("roi", "shape") else None
        self.last = d
        self.stats.shape_updates += 1
        return d
