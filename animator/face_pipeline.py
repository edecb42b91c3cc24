"""The per-frame chain, once: detect or track -> place -> fit -> judge -> solve (no Qt).

:class:`FacePipeline` is configured once (model, weight solver, detector, fitter, start scales,
tracking, judging thresholds, placement calibration, which face to take) and turns one frame
into one :class:`FaceResult`. Every entry point calls it and none re-wires its steps: the
``fit``, ``evaluate --init detect`` and ``animate`` commands, the demo, the live pipeline (its
threads and its worker process, :mod:`animator.live.pipeline`), the Animate tab, the Train tab's
held-out evaluation, the Label tab's placement refinement and the benchmarks. Still images,
folders, video and camera differ only in ``continuous`` (whether the track, the cost history
and the solver's temporal state carry over from the previous frame).

Per frame (:meth:`FacePipeline.process`)
----------------------------------------
1. gray conversion once (OpenCV), shared by the detector and the fitter;
2. *start*: from a given start shape; else, on a continuing sequence, from the previous frame's
   accepted shape (*tracked*); else from a face: a given detection, or the detector's faces
   (region of interest around the tracked face first when a track is kept, then the full
   priority search) of which :attr:`~FacePipeline.face_choice` picks one: ``"best"`` (highest
   detector score), ``"largest"``, or ``"overlap"`` (the largest intersection over union with
   a given ``face_box``; none overlapping is a miss);
3. *place* the model's reference shape on the face box (:func:`aam.placement.place_shape`) at each
   of the start scales and *fit* from each (:func:`aam.placement.fit_from_detection`), keeping
   the lowest cost;
4. *judge*: finite, a plausible eye distance, centre inside the frame, image texture under the
   shape, close to the model's shape space (similarity-aligned distance to the reference shape)
   and, on a continuing sequence, a cost not far above the running median of accepted fits. A
   tracked fit that fails is retried from a fresh detection in the same frame; every
   ``verify_every`` tracked frames, and at once when a tracked fit's cost rises above
   ``recheck_cost_ratio`` times the running median (a track sliding off the face), the detector
   checks the tracked region and a clearly better fit from its face replaces the tracked one;
5. *solve* the basic-action weights of an accepted shape (when a solver is configured), with
   the head pose when the pose-aware solver with a camera gives one.

Every stage is timed (:attr:`FaceResult.timings`, milliseconds: ``detect_track``, ``fit``,
``solve``, plus ``decode`` when the frame came from a :class:`animator.live.sources.Frame`).

Examples
--------
>>> face = FacePipeline(model, solver=None, fitter="accurate", face_choice="largest",  # doctest: +SKIP
...                     tracking=False)
>>> res = face.process(image)                                    # doctest: +SKIP
>>> res.accepted, res.reason, res.shape                          # doctest: +SKIP
"""

from __future__ import annotations

import argparse
import math
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from aam.errors import ModelError
from aam.placement import MULTI_START_SCALES

#: the face choices :class:`FacePipeline` knows
FACE_CHOICES = ("best", "largest", "overlap")

#: Smallest intersection over union between a detection and the given face box for ``"overlap"``
#: to take it as that face. On LFPW test (our detector with relaxed confirmation, 224 images) every
#: detection of the annotated face overlapped its landmark box by 0.45 or more (median 0.58); the
#: two below, 0.05 and 0.10, were false faces (a mouth, a rotated patch) whose fits failed.
MIN_FACE_OVERLAP = 0.3

#: timing keys :meth:`FacePipeline.process` fills, in order
FACE_STAGES = ("detect_track", "fit", "solve")

_SEARCH = object()  # "no detection given: search the frame"

#: what ``--fitter`` accepts (:meth:`aam.model.AAM.fit`; cascade fitters need a model trained with
#: ``--fitter-stages``), besides ``cascade:K`` (the first K stages of the cascade alone)
FITTER_CHOICES = ["best", "quickest", "fast", "accurate", "cascade", "cascade+fast", "cascade+accurate"]

#: ``--fitter``'s help, for every command that fits (each adds its default)
FITTER_HELP = ("best: the most accurate fitter the model has; quickest: its fastest (the cascade when it "
               "has one); also fast, accurate, cascade, cascade+fast, cascade+accurate, and cascade:K (the "
               "first K cascade stages alone, e.g. cascade:3: the fast configuration)")


def fitter_name(text):
    """``--fitter``'s type: a :data:`FITTER_CHOICES` name or ``cascade:K`` (K checked against the model later)."""
    name, sep, k = text.partition(":")
    if text in FITTER_CHOICES or (sep and name == "cascade" and k.isdigit() and int(k) >= 1):
        return text
    raise argparse.ArgumentTypeError(f"unknown fitter {text!r}; use one of {', '.join(FITTER_CHOICES)} or cascade:K")


#: A tracked fit whose cost exceeds this multiple of the running median is checked by the detector
#: at once (:class:`FacePipeline` ``recheck_cost_ratio``): on ``benchmarks.tracking``'s videos good
#: tracked fits stay under 1.31x (99th percentile), fits that slid off the face reach 1.3-2.7x.
RECHECK_COST_RATIO = 1.3

#: Settings the ``animate`` command and the Animate tab share (the command's defaults): the model's
#: quickest fitter (:attr:`aam.model.AAM.fast_fitter`: its learned cascade when it has one, else
#: the fast AAM fitter with ``max_iters`` iterations) for videos and cameras, where the frame rate
#: counts (:data:`STILLS_SETTINGS` gives stills the best), and each detected face fitted from four
#: box scalings (a Haar box often hugs the inner face; :data:`aam.placement.MULTI_START_SCALES`),
#: which only costs on frames that start from a detection. The cascade costs about twice the fast
#: AAM fitter per fit (6.4 against 3.1 ms on LFPW) and fits photos to NME 0.0335 against 0.0627
#: (``benchmarks.cascade``); the weights ``animate`` solves from photos follow
#: (``benchmarks.weights_photos``, side ``animate``).
ANIMATE_SETTINGS = {"fitter": "quickest", "max_iters": 10, "start_scales": MULTI_START_SCALES, "face_choice": "best"}

#: Which of a photo's faces every photo chain takes (``fit``, ``annotate``, the Label tab's
#: placement, ``animate`` and the Animate tab on stills): the largest. Of the photos where the photo
#: detector found the annotated face, the largest face is another person in 48 of 784 (LFPW train),
#: 21 of 222 (LFPW test) and 1 of 327 (HELEN test), the best-scored face in 63, 19 and 10
#: (2026-12-25). In 61 of the largest face's 70 misses the annotated face is at least three
#: quarters its size: photos of two people, either of whom may be the one annotated (``--face-box``
#: picks one).
PHOTO_FACE_CHOICE = "largest"

#: What still images (an image or a folder) get instead in ``animate`` and the Animate tab.
#:
#: * ``fitter``: the model's best (its cascade then one Wiberg iteration when it has a cascade). A
#:   still has no frame rate to keep, and a model trained on few faces is where the cascade alone
#:   falls short: on the 16 held-out renders of the Animate screenshot's model (64 synthetic faces)
#:   median NME 0.0054 against the quickest's 0.0093; on LFPW test (``benchmarks.weights_photos
#:   --animate-fitter``, the LFPW-train model) weights MAE 0.0690 against 0.0703, NME median 0.0313
#:   against 0.0317, at 116 against 80 ms a photo, detection included (2026-12-25, on the rig
#:   before closing eyes raised the lower lid; since then 0.0650 with the best).
#: * ``face_choice``: :data:`PHOTO_FACE_CHOICE`, the one photo fitting takes (:data:`FIT_SETTINGS`),
#:   so that ``fit`` and ``animate`` take the same person of a photo. Videos and cameras keep
#:   :data:`ANIMATE_SETTINGS`' best-scored face.
STILLS_SETTINGS = {"fitter": "best", "face_choice": PHOTO_FACE_CHOICE}


def animate_settings(continuous, **given):
    """The per-frame chain's keyword arguments of the Animate tab and the ``animate`` command.

    Parameters
    ----------
    continuous : bool
        A video or camera (:data:`ANIMATE_SETTINGS`) or a still (:data:`STILLS_SETTINGS` over those).
    **given
        Settings chosen by the user (e.g. the command's ``fitter``, ``face_choice``); ``None``
        keeps the default.

    Returns
    -------
    dict
    """
    settings = {**ANIMATE_SETTINGS, **({} if continuous else STILLS_SETTINGS)}
    settings.update({k: v for k, v in given.items() if v is not None})
    return settings


#: Box scalings photo fitting starts from (the best fit by residual wins). The detection-to-shape
#: calibration already sets the size, but a start 15 % off in size is where the fits that fail
#: begin. From our detector with the 4-stage cascade model (``benchmarks.from_detector``), one start
#: vs these three: LFPW test NME mean 0.0379 vs 0.0365; HELEN test (330 images, not used to choose
#: them) 0.0442 vs 0.0415 and failures at 0.08 7.6 % vs 5.2 %, for about 2.5x the fit time (about
#: 25 -> 50 ms a face, against 110-140 ms of detection)
PHOTO_START_SCALES = (0.85, 1.0, 1.15)

#: Settings of landmark fitting on photos: the ``fit`` command's defaults, ``evaluate --init
#: detect``, the Label tab's placement refinement and the Train tab's held-out evaluation (these
#: two choose the face overlapping the annotation instead, where there is one): the model's best
#: fitter (its learned cascade then Wiberg when it has a cascade, else Wiberg) with its default
#: iterations, the largest face (:data:`PHOTO_FACE_CHOICE`), :data:`PHOTO_START_SCALES`, no tracking
FIT_SETTINGS = {"fitter": "best", "max_iters": None, "start_scales": PHOTO_START_SCALES, "face_choice": PHOTO_FACE_CHOICE,
                "tracking": False}

#: The detector of photo fitting (:func:`fit_pipeline`'s default, :class:`aam.detection.RotationInvariantDetector`
#: arguments): rolls within +-90 degrees (a photo's face is rarely upside down, and on LFPW test the
#: only detections beyond were false: one at -162 degrees on an upright face, its fit 1.28 NME) and
#: confirmation by 4 refinement windows instead of 8 (finds 2 more of the 224 LFPW test faces and
#: no false one that the face choice takes). From our detector on LFPW test (the cascade model,
#: ``benchmarks.from_detector``): NME mean 0.0462 and 4.9 % failures with the full circle and 8,
#: 0.0379 and 3.6 % with these (and :data:`MIN_FACE_OVERLAP`).
PHOTO_DETECTOR = {"max_roll_deg": 90.0, "confirm_neighbours": 4}


# ============================================================================ face choice


def box_iou(a, b):
    """Intersection over union of two axis-aligned boxes ``(x, y, width, height)``.

    Examples
    --------
    >>> box_iou((0, 0, 10, 10), (5, 0, 10, 10))
    0.3333333333333333
    >>> box_iou((0, 0, 1, 1), (2, 2, 1, 1))
    0.0
    """
    ax, ay, aw, ah = (float(v) for v in a)
    bx, by, bw, bh = (float(v) for v in b)
    iw = max(0.0, min(ax + aw, bx + bw) - max(ax, bx))
    ih = max(0.0, min(ay + ah, by + bh) - max(ay, by))
    inter = iw * ih
    union = aw * ah + bw * bh - inter
    return inter / union if union > 0 else 0.0


def shape_box(shape):
    """Axis-aligned bounding box ``(x, y, width, height)`` of an ``(N, 2)`` shape (NaN rows ignored)."""
    s = np.asarray(shape, dtype=np.float64)
    lo, hi = np.nanmin(s, axis=0), np.nanmax(s, axis=0)
    return (float(lo[0]), float(lo[1]), float(hi[0] - lo[0]), float(hi[1] - lo[1]))


def choose_face(faces, choice="best", face_box=None, min_overlap=MIN_FACE_OVERLAP):
    """The face ``choice`` picks among ``faces`` (detections), or ``None``.

    Parameters
    ----------
    faces : sequence of aam.detection.Detection
    choice : {"best", "largest", "overlap"}
        ``"best"``: the highest score (ties: the larger); ``"largest"``: the largest box (ties:
        the higher score); ``"overlap"``: the largest intersection over union of the face's
        axis-aligned box with ``face_box`` (none overlapping by at least ``min_overlap``:
        ``None``, a miss).
    face_box : (x, y, width, height), optional
        Needed by ``"overlap"`` (e.g. :func:`shape_box` of an annotated face).
    min_overlap : float
        ``"overlap"``'s smallest intersection over union (:data:`MIN_FACE_OVERLAP`); a detection
        that barely touches the box is another face or a false one, not this face.

    Raises
    ------
    ModelError
        Unknown ``choice``, or ``"overlap"`` without ``face_box``.
    """
    if choice not in FACE_CHOICES:
        raise ModelError(f"unknown face choice {choice!r}; use one of {', '.join(FACE_CHOICES)}")
    faces = list(faces)
    if choice == "overlap":
        if face_box is None:
            raise ModelError("face choice 'overlap' needs a face box (x, y, width, height)")
        scored = [(box_iou(f.box, face_box), f) for f in faces]
        scored = [(o, f) for o, f in scored if o > 0 and o >= min_overlap]
        return max(scored, key=lambda of: (of[0], of[1].score))[1] if scored else None
    if not faces:
        return None
    if choice == "largest":
        return max(faces, key=lambda f: (float(f.size), float(f.score)))
    return max(faces, key=lambda f: (float(f.score), float(f.size)))


# ============================================================================ result


@dataclass
class FaceResult:
    """What :meth:`FacePipeline.process` made of one frame.

    Attributes
    ----------
    index : int
        Position of the frame in its sequence (0 for a lone image).
    name : str
        File name, ``frame_000123`` or ``"image"``.
    image : (H, W, 3) or (H, W) ndarray
        The frame as given.
    detection : aam.detection.Detection or None
        The face the fit started from (None when it started from the previous frame's shape or
        from a given start shape, or when no face was found).
    n_faces : int
        Faces the detector returned this frame (0 when it did not run).
    faces : tuple of aam.detection.Detection
        Those faces (empty when the detector did not run): the one fitted is :attr:`detection`;
        a user may pick another (``process(..., face_box=face.box)``, the Animate tab's click).
    tracked : bool
        The fit started from the previous frame's accepted shape.
    initial_shape : (N, 2) float64 or None
        Where the kept fit started.
    fitted_shape : (N, 2) float64 or None
        What the fitter converged to (also when the judge rejected it).
    cost : float
        The fitter's final cost (NaN without a fit).
    n_iters : int
        Iterations of the kept fit, all levels (0 without a fit).
    converged : bool
        The kept fit met the convergence test at its last level.
    accepted : bool
        The judge accepted the fit; :attr:`shape` is then the fitted shape.
    reason : str
        Why there is no accepted shape ("" when accepted): no face, or the judge's reason.
    weights : animator.solve.solver.WeightResult or None
        The basic-action weights of an accepted shape (None without a solver).
    pose : dict or None
        ``{"rotation": (3, 3), "translation": (3,)}`` of the head, from the pose-aware solver with
        a camera; None otherwise.
    timings : dict
        Milliseconds per stage (:data:`FACE_STAGES`, and ``decode`` for a source's frames).
    t_capture : float
        ``time.perf_counter()`` when the frame was captured (or handed in).
    """

    index: int = 0
    name: str = "image"
    image: np.ndarray = None
    detection: object = None
    n_faces: int = 0
    faces: tuple = ()
    tracked: bool = False
    initial_shape: np.ndarray = None
    fitted_shape: np.ndarray = None
    cost: float = float("nan")
    n_iters: int = 0
    converged: bool = False
    accepted: bool = False
    reason: str = ""
    weights: object = None
    pose: dict = None
    timings: dict = field(default_factory=dict)
    t_capture: float = 0.0

    @property
    def shape(self):
        """The accepted fitted landmarks, or None (no face, or the fit was rejected)."""
        return self.fitted_shape if self.accepted else None

    @property
    def face_found(self):
        """Whether a fitted shape was accepted this frame."""
        return self.accepted

    @property
    def lost_reason(self):
        """:attr:`reason` under the live pipeline's older name."""
        return self.reason

    @property
    def actions(self):
        """The six action weights (zeros without accepted weights)."""
        return self.weights.actions if self.weights is not None else np.zeros(6)


# ============================================================================ the component


class FacePipeline:
    """Detect/track -> place -> fit -> judge -> solve for one frame at a time (see the module docstring).

    Parameters
    ----------
    model : aam.model.AAM
    solver : animator.solve.solver.WeightSolver or PoseAwareSolver, optional
        Solves the weights of accepted shapes; None: no weights (fitting and labelling).
    detector : aam.detection.RotationInvariantDetector, optional
        Default: rolls up to +-90 degrees.
    fitter : str
        One of the model's :attr:`~aam.model.AAM.fitters`, or ``"best"`` (the most accurate the
        model has: the cascade then Wiberg when it carries a cascade) or ``"quickest"`` (the
        default: the cascade when the model has one, else the fast AAM fitter; what the live dock
        runs). Tracking rolling HELEN faces (``benchmarks.tracking``), the cascade fails on 1.7 % of
        the frames at 5–8 ms a frame, the fast AAM fitter on 31 % at 2–4 ms.
    max_iters : int or None
        Iterations per scale of the AAM fitters (``fast``, ``accurate``; None: the model's default,
        20). A fitter that starts with the cascade (``cascade+accurate`` ...) keeps the model's own
        refinement after it (one iteration, :data:`aam.model.REFINE_MAX_ITERS`): more drift from
        the cascade's result (LFPW test 0.0324 with one, 0.0326 with two; ``animate``'s 10 took its
        weights MAE from 0.065 to 0.071).
    start_scales : sequence of float
        A fit from a detection starts from the box scaled by each of these and keeps the lowest
        cost (:func:`aam.placement.fit_from_detection`); tracked frames start from the last
        shape. ``(1.0,)`` for speed, :data:`aam.placement.MULTI_START_SCALES` for unrelated photos.
    tracking : bool
        On a continuing sequence, start from the previous accepted shape and search the region
        around the last face first.
    face_choice : {"best", "largest", "overlap"}
        Which of several detected faces a fresh detection takes (:func:`choose_face`); a
        ``face_box`` given to :meth:`process` always chooses by overlap.
    stop_at_first : bool
        The detector's priority search stops at the first orientation bin with a face (the fast
        mode); False searches every bin and merges (slower, finds more faces per image).
    placement_calibration : dict, optional
        Constants for :func:`aam.placement.place_shape` (where the detector's box sits on a
        face); default: the stored photo calibration.
    transform : {"similarity", "affine"}
        How the reference shape is put on a box (:func:`aam.placement.place_shape`).
    max_cost_ratio : float
        On a continuing sequence, reject a fit whose cost exceeds this multiple of the running
        median of accepted fits (expressions far from the training set raise the cost a few
        times; a lost face more).
    max_shape_distance : float
        Reject a shape whose similarity-aligned RMS distance to the model's reference shape, in
        eye distances, exceeds this (not a face any more).
    min_eye_px : float
        Reject shapes whose outer eye corners are closer than this (pixels).
    min_texture : float
        Reject a fit over an image region whose grey levels (0-255) vary less than this
        (standard deviation): a blank or covered camera.
    verify_every : int
        While tracking, every this many frames the detector looks for a face in the tracked
        region; two misses in a row end the track, and a hit is fitted too and replaces the
        tracked fit when its cost is clearly lower. 0 turns it off.
    recheck_cost_ratio : float
        While tracking, a tracked fit whose cost exceeds this multiple of the running median
        triggers the same check at once (at most every ``recheck_gap`` frames): a track that
        slides off a turning face keeps a shape the judge still accepts (its cost rises 1.3-2.7
        times, where ``max_cost_ratio`` would need 5), and waiting for ``verify_every`` leaves
        it off for up to a second. The tracked fit stays when the detector's fit is no better,
        so an expression that raises the cost costs a detection, not the face. 0 turns it off.
    recheck_gap : int
        Frames between two cost-triggered checks while the cost stays high.
    calibrate_first : bool
        The first accepted shape after :meth:`reset` is the user's neutral face
        (``solver.calibrate_neutral``; the 2-D :class:`~animator.solve.solver.WeightSolver`).

    Raises
    ------
    ModelError
        An unknown fitter, face choice or transform, start scales that are not positive, or a
        solver whose point count differs from the model's.
    """

    def __init__(self, model, solver=None, detector=None, fitter="quickest", max_iters=10, start_scales=(1.0,),
                 tracking=True, face_choice="best", stop_at_first=True, placement_calibration=None,
                 transform="similarity", max_cost_ratio=5.0, max_shape_distance=0.35, min_eye_px=8.0,
                 min_texture=2.0, verify_every=30, recheck_cost_ratio=RECHECK_COST_RATIO, recheck_gap=3,
                 calibrate_first=False):
        from aam.detection import RotationInvariantDetector
        from aam.tracking import FaceTracker

        model.check_fitter(fitter)  # ModelError naming the model's fitters
        if face_choice not in FACE_CHOICES:
            raise ModelError(f"unknown face choice {face_choice!r}; use one of {', '.join(FACE_CHOICES)}")
        if transform not in ("similarity", "affine"):
            raise ModelError(f"transform must be 'similarity' or 'affine', got {transform!r}")
        self.start_scales = tuple(float(x) for x in start_scales)
        if not self.start_scales or not all(math.isfinite(x) and x > 0 for x in self.start_scales):
            raise ModelError(f"start scales must be positive numbers, got {start_scales!r}")
        if solver is not None:
            n = getattr(solver, "n_points", None) or solver.db.n_points
            if n != model.n_points:
                raise ModelError(f"the model has {model.n_points} points but the weight solver expects {n}")
        if calibrate_first and not hasattr(solver, "calibrate_neutral"):
            raise ModelError("calibrate_first needs a solver with a neutral calibration (the 2-D WeightSolver)")
        self.model = model
        self.template = model.template
        self.solver = solver
        self.detector = detector if detector is not None else RotationInvariantDetector(max_roll_deg=90)
        self.tracker = FaceTracker(self.detector, template=self.template, calibration=placement_calibration)
        self.fitter, self.tracking = model.resolve_fitter(fitter), bool(tracking)
        # after a cascade the model's one refinement iteration runs whatever the AAM fitters' cap
        self.max_iters = None if (max_iters is None or str(self.fitter).startswith("cascade")) else int(max_iters)
        self.face_choice, self.stop_at_first, self.transform = face_choice, bool(stop_at_first), transform
        self.placement_calibration = placement_calibration
        self.max_cost_ratio = float(max_cost_ratio)
        self.max_shape_distance = float(max_shape_distance)
        self.min_eye_px = float(min_eye_px)
        self.min_texture = float(min_texture)
        self.verify_every = int(verify_every)
        self.recheck_cost_ratio = float(recheck_cost_ratio)
        self.recheck_gap = max(int(recheck_gap), 1)
        self.calibrate_first = bool(calibrate_first)
        ref = np.asarray(model.reference_shape, dtype=np.float64)
        self._ref_c = ref - ref.mean(axis=0)
        self._ref_eye = self.template.normalising_distance(ref)
        self.reset()

    # ---------------------------------------------------------------- state

    def reset(self):
        """Start a new sequence: forget the track, the cost history, the solver's temporal state
        (and its neutral calibration when :attr:`calibrate_first`)."""
        self._prev = None
        self._prev2 = None   # the accepted shape before _prev, while both belong to the track
        self._costs = deque(maxlen=60)
        self._since_verify = 0
        self._misses = 0
        self.tracker.reset()
        if self.solver is not None:
            self.solver.reset()
            if self.calibrate_first:
                self.solver.clear_calibration()
        self._calibrate_pending = self.calibrate_first

    def forget_track(self):
        """The next frame starts from a detection (the solver and the cost history are kept)."""
        self._prev = self._prev2 = None
        self.tracker.reset()

    def _track_start(self):
        """The start of a tracked fit: the last accepted shape moved on by the similarity between
        the two last ones (constant velocity), or the last shape itself after a single one; for a
        cascade fitter, the model's reference shape placed there by a similarity.

        A face that keeps turning (a head tilting a few degrees a frame) otherwise starts each fit
        as far behind as it moved since the previous frame.
        """
        from aam.procrustes import apply_affine, similarity_matrix
        start = self._prev if self._prev2 is None else \
            apply_affine(similarity_matrix(self._prev2, self._prev), self._prev)
        if self.fitter.startswith("cascade"):
            # the cascade learnt from the model's reference shape placed on a face, not from a
            # face's own shape: place the reference where the tracked shape is
            ref = self.model.reference_shape
            return apply_affine(similarity_matrix(ref, start), ref)
        return start

    @property
    def cost_history(self):
        """Costs of the recent accepted fits of the current sequence (a deque; oldest first)."""
        return self._costs

    # ---------------------------------------------------------------- judging

    def shape_distance(self, shape):
        """Similarity-aligned RMS distance of ``shape`` to the model's reference shape, in eye distances."""
        from aam.procrustes import similarity_align

        s = np.asarray(shape, dtype=np.float64)
        if np.sum((s - s.mean(axis=0)) ** 2) <= 1e-12:
            return float("inf")
        aligned, _ = similarity_align(s, self._ref_c)
        return float(np.sqrt(np.mean(np.sum((aligned - self._ref_c) ** 2, axis=1)))) / self._ref_eye

    def cost_rose(self, cost):
        """Whether a fit's ``cost`` exceeds :attr:`recheck_cost_ratio` times the running median of
        the sequence's accepted fits (at least five of them; False when the check is off)."""
        if self.recheck_cost_ratio <= 0 or not math.isfinite(cost) or len(self._costs) < 5:
            return False
        ref = float(np.median(self._costs))
        return ref > 0 and cost > self.recheck_cost_ratio * ref

    def judge(self, shape, cost, image_shape, gray=None, continuous=True):
        """Why ``shape`` is not an acceptable face fit ("" when it is).

        Parameters
        ----------
        shape : (N, 2) array or None
        cost : float
            The fitter's final cost (NaN: not checked).
        image_shape : tuple
            ``(height, width, ...)`` of the frame.
        gray : (H, W) uint8, optional
            The frame, for the texture check.
        continuous : bool
            Part of a sequence: the cost is compared with the sequence's accepted fits.
        """
        if shape is None or not np.all(np.isfinite(shape)):
            return "fit diverged (non-finite shape)"
        eye = self.template.normalising_distance(shape)
        h, w = image_shape[:2]
        if eye < self.min_eye_px:
            return f"face too small (eye distance {eye:.1f} px)"
        if eye > 2.0 * max(h, w):
            return f"face too large (eye distance {eye:.0f} px)"
        c = shape.mean(axis=0)
        if not (0 <= c[0] < w and 0 <= c[1] < h):
            return "face centre left the frame"
        if gray is not None and self.min_texture > 0:
            x0, y0 = np.clip(np.floor(shape.min(axis=0)).astype(int), 0, [w - 1, h - 1])
            x1, y1 = np.clip(np.ceil(shape.max(axis=0)).astype(int) + 1, 1, [w, h])
            patch = gray[y0:y1:2, x0:x1:2]
            if patch.size and float(patch.std()) < self.min_texture:
                return f"no image texture under the shape (grey std {float(patch.std()):.1f})"
        d = self.shape_distance(shape)
        if d > self.max_shape_distance:
            return f"not a face shape (distance {d:.2f} to the model's mean)"
        if continuous and math.isfinite(cost) and len(self._costs) >= 5:
            ref = float(np.median(self._costs))
            if ref > 0 and cost > self.max_cost_ratio * ref:
                return f"fit cost {cost:.3g} over {self.max_cost_ratio:g}x the recent median {ref:.3g}"
        return ""

    # ---------------------------------------------------------------- steps

    def _fit(self, grayf, init, image_shape, gray, continuous):
        """Fit from a shape or a detection; returns ``(fit, cost, reason)`` (an
        :class:`aam.fitting.base.FitResult`, its final cost, the judge's verdict)."""
        from aam.placement import fit_from_detection

        if isinstance(init, np.ndarray):
            fit = self.model.fit(grayf, init, fitter=self.fitter, max_iters=self.max_iters, record_costs=True)
        else:
            fit = fit_from_detection(self.model, grayf, init, self.template, calibration=self.placement_calibration,
                                     box_scales=self.start_scales, transform=self.transform, fitter=self.fitter,
                                     max_iters=self.max_iters)
        cost = float(fit.costs[-1]) if fit.costs else float("nan")
        return fit, cost, self.judge(fit.shape, cost, image_shape, gray, continuous)

    def _verify(self, gray, grayf, image_shape, fit, cost):
        """Check of a tracked fit, every :attr:`verify_every` frames or when its cost rose
        (:attr:`recheck_cost_ratio`): ``(fit, cost, reason, detection)``, the tracked fit or a
        better one from a fresh detection; ``reason`` is non-empty when the track is given up."""
        self._since_verify += 1
        due = bool(self.verify_every) and self._since_verify >= self.verify_every
        suspect = self._since_verify >= self.recheck_gap and self.cost_rose(cost)
        if not (due or suspect) or self.tracker.last is None:
            return fit, cost, "", None
        self._since_verify = 0
        last = self.tracker.last
        found = self.detector.detect_in_roi(None, last.center, last.size, last.roll_deg, gray=gray)
        if found is None:
            self._misses += 1
            reason = "the detector no longer finds a face where the track is" if self._misses >= 2 else ""
            return fit, cost, reason, None
        self._misses = 0
        f2, c2, r2 = self._fit(grayf, found, image_shape, gray, True)
        if not r2 and math.isfinite(c2) and (not math.isfinite(cost) or c2 < 0.8 * cost):
            return f2, c2, "", found
        return fit, cost, "", None

    def _find_face(self, gray, face_box):
        """``(detection or None, faces seen)``: the tracker's region first when a track is kept,
        else a full search and :attr:`face_choice` (overlap with ``face_box`` when given)."""
        if face_box is None and self.tracker.last is not None:
            det = self.tracker.update(gray)
            return det, () if det is None else (det,)
        faces = self.detector.detect(gray, stop_at_first=self.stop_at_first)
        det = choose_face(faces, "overlap" if face_box is not None else self.face_choice, face_box)
        self.tracker.last = det
        return det, tuple(faces)

    # ---------------------------------------------------------------- one frame

    def process(self, frame, continuous=False, dt=None, detection=_SEARCH, start_shape=None, face_box=None):
        """All stages for one frame; returns a :class:`FaceResult`.

        Parameters
        ----------
        frame : ndarray or animator.live.sources.Frame
            RGB uint8 ``(H, W, 3)``, gray uint8 ``(H, W)`` or gray float in [0, 1]; or a source's frame.
        continuous : bool
            This frame follows the previous one of the same sequence (video, camera): the track
            (with :attr:`tracking`), the cost history and the solver's smoothing carry over.
            False (a still image): the frame is processed on its own.
        dt : float, optional
            Seconds since the previous frame (the solver's temporal filter).
        detection : aam.detection.Detection or None, optional
            Use this face instead of searching (None: there is no face).
        start_shape : (N, 2) array, optional
            Fit from this shape instead of a face (the Label tab's prior or locked points).
        face_box : (x, y, width, height), optional
            Take the detected face that overlaps this box most (:func:`choose_face` ``"overlap"``);
            none overlapping is a miss.

        Returns
        -------
        FaceResult

        Raises
        ------
        ImageLoadError
            The frame is not a usable image array.
        """
        from aam.detection import as_gray_uint8

        index, name, img, t_cap, cut = 0, "image", frame, time.perf_counter(), False
        decode_ms = None
        if hasattr(frame, "image") and hasattr(frame, "t_capture"):
            index, name, img, t_cap = frame.index, frame.name, frame.image, frame.t_capture
            decode_ms, cut = frame.decode_ms, bool(getattr(frame, "cut", False))
        img = np.asarray(img)
        res = FaceResult(index=index, name=name, image=img, t_capture=t_cap)
        if decode_ms is not None:
            res.timings["decode"] = decode_ms
        if not continuous or cut:
            # a new sequence or a lone image: nothing of the previous frame carries over
            if self.solver is not None:
                self.solver.reset()
            self._costs.clear()
        if not (continuous and self.tracking) or cut or start_shape is not None or face_box is not None \
                or detection is not _SEARCH:
            self.forget_track()
        t0 = time.perf_counter()
        gray = as_gray_uint8(img)
        grayf = gray.astype(np.float32)
        grayf *= np.float32(1.0 / 255.0)
        t_det = t_fit = 0.0
        fit, cost, reason = None, float("nan"), ""
        if start_shape is not None:
            init = np.asarray(start_shape, dtype=np.float64)
            self.template.check_shape(init, "start shape")
            t1 = time.perf_counter()
            t_det += t1 - t0
            fit, cost, reason = self._fit(grayf, init, img.shape, gray, continuous)
            t_fit += time.perf_counter() - t1
        else:
            if self._prev is not None:
                res.tracked = True
                t1 = time.perf_counter()
                t_det += t1 - t0
                fit, cost, reason = self._fit(grayf, self._track_start(), img.shape, gray, continuous)
                t_fit += time.perf_counter() - t1
                t0 = time.perf_counter()
                if not reason:
                    fit, cost, reason, det = self._verify(gray, grayf, img.shape, fit, cost)
                    if det is not None:
                        res.detection, res.tracked = det, False
            if fit is None or reason:
                lost = reason
                if detection is _SEARCH:
                    det, res.faces = self._find_face(gray, face_box)
                    res.n_faces = len(res.faces)
                else:
                    det = detection
                t1 = time.perf_counter()
                t_det += t1 - t0
                res.detection, res.tracked = det, False
                if det is None:
                    fit, cost = None, float("nan")
                    reason = lost or ("no face overlaps the given box" if face_box is not None else "no face detected")
                else:
                    fit, cost, reason = self._fit(grayf, det, img.shape, gray, continuous)
                    t_fit += time.perf_counter() - t1
                    self._since_verify = self._misses = 0
                    if reason and lost:
                        reason = f"{lost}; after re-detection: {reason}"
            else:
                t_det += time.perf_counter() - t0
        res.timings["detect_track"] = t_det * 1e3
        res.timings["fit"] = t_fit * 1e3
        res.cost = cost
        if fit is not None:
            res.fitted_shape, res.initial_shape = fit.shape, fit.initial_shape
            res.n_iters, res.converged = int(fit.n_iters), bool(fit.converged)
        t0 = time.perf_counter()
        shape = res.fitted_shape
        if fit is not None and not reason:
            res.accepted = True
            if continuous:
                self._costs.append(cost)
            keep = continuous and self.tracking
            # the velocity only spans two fits of one track (not a re-detection's jump)
            self._prev2 = self._prev if (keep and res.tracked) else None
            self._prev = shape if keep else None
            self.tracker.update_from_shape(shape)
            if self.solver is not None:
                if self._calibrate_pending:
                    self.solver.calibrate_neutral(shape)
                    self._calibrate_pending = False
                res.weights = self.solver.solve(shape, dt=dt)
                res.pose = self._pose()
        else:
            res.reason = reason
            self._prev = self._prev2 = None
        res.timings["solve"] = (time.perf_counter() - t0) * 1e3
        return res

    def _pose(self):
        """The head pose of the last solve (pose-aware solver with a camera), else None."""
        last = self.solver.last_pose  # only PoseAwareSolver with a camera solves a pose
        if last is None:
            return None
        return {"rotation": last[0], "translation": last[1]}


def fit_pipeline(model, detector=None, **overrides):
    """The landmark-fitting :class:`FacePipeline` of photos: :data:`FIT_SETTINGS`, no weights.

    The ``fit`` and ``evaluate`` commands, the Train tab's held-out evaluation and the Label
    tab's placement refinement (:class:`labeler.placement_service.PlacementService`) all build
    their chain here, so the same settings give the same shapes everywhere.

    Parameters
    ----------
    model : aam.model.AAM
    detector : aam.detection.RotationInvariantDetector, optional
        Default: a new detector with the :data:`PHOTO_DETECTOR` settings.
    **overrides
        Any :class:`FacePipeline` setting, replacing the :data:`FIT_SETTINGS` value.

    Returns
    -------
    FacePipeline
    """
    from aam.detection import RotationInvariantDetector

    settings = {**FIT_SETTINGS, **overrides}
    if detector is None:
        detector = RotationInvariantDetector(**PHOTO_DETECTOR)
    return FacePipeline(model, solver=None, detector=detector, **settings)

