"""Semi-automatic placement (no Qt): detect the face, place the initial model, refine with the AAM.

The paper's loop (section 3.2): the initial model (the template's mean shape) is put on the
detected face by a similarity transform from the box and roll; once the project has enough
verified images, the AAM trained so far refines the placement by fitting, and is retrained as
labelling proceeds. Points the user locked stay where they are.

Everything here is plain functions and a small class so the labelling-effort benchmark and the
GUI run exactly the same code; the refinement is the per-frame component
(:class:`animator.face_pipeline.FacePipeline`) configured as the ``fit`` command.

Examples
--------
>>> svc = PlacementService(template, RetrainPolicy(min_verified=8, every=10))   # doctest: +SKIP
>>> result = svc.place(image)                       # PlacementResult(.shape, .method, .message)
>>> if svc.policy.should_train(n_verified, svc.trained_on):
...     svc.set_model(train_project_model(images, shapes, template), n_verified)
"""

import threading
from dataclasses import dataclass

import numpy as np

from aam.errors import ModelError
from animator.face_pipeline import FIT_SETTINGS, PHOTO_DETECTOR


@dataclass
class PlacementResult:
    """Outcome of a placement.

    Attributes
    ----------
    shape : ndarray
        ``(N, 2)`` placed points.
    method : str
        ``'model'`` (refined by the project AAM), ``'detector'`` (mean shape on the detected face)
        or ``'centre'`` (no face found: mean shape in the middle of the image).
    message : str
        What happened, for the status bar.
    detection : object or None
        The detection used, if any.
    """

    shape: np.ndarray
    method: str
    message: str
    detection: object = None


@dataclass
class RetrainPolicy:
    """When to (re)train the project model.

    Attributes
    ----------
    min_verified : int
        Train the first model once this many images are verified.
    every : int
        Retrain after this many further verified images.
    """

    min_verified: int = 8
    every: int = 10
    #: with seed data (:mod:`labeler.seed_data`), retrain only after this fraction of the seed's
    #: size in new verified images, when that is more than :attr:`every`: each retrain learns from
    #: the whole seed again (about a minute for 800 faces), and ten more faces change little
    seed_fraction: float = 0.1

    def retrain_step(self, n_seed=0):
        """Newly verified images between retrains: :attr:`every`, or more with a large seed."""
        return max(self.every, 1, int(round(self.seed_fraction * n_seed)))

    def should_train(self, n_verified, trained_on, n_seed=0, has_model=None):
        """True when a (new) model should be trained.

        Parameters
        ----------
        n_verified : int
            Verified images now.
        trained_on : int
            Verified images the current model was trained on (0 when there is none).
        n_seed : int
            Seed faces the project model also learns from: with any, the first model is trained
            at once (from the seed alone).
        has_model : bool, optional
            Whether there is a model (default: ``trained_on > 0``; a model trained on the seed
            alone has ``trained_on == 0``).
        """
        has_model = trained_on > 0 if has_model is None else bool(has_model)
        if not has_model:
            return n_seed >= 2 or n_verified >= max(self.min_verified, 2)
        return n_verified - trained_on >= self.retrain_step(n_seed)


def centre_placement(template, width, height, reference_shape=None):
    """Mean shape in the middle of the image, a face about half the image across (no face found)."""
    from aam.detection import Detection
    from aam.placement import place_shape

    ref = template.mean_shape if reference_shape is None else reference_shape
    box = Detection(center=(width / 2.0, height / 2.0), size=0.5 * min(width, height), roll_deg=0.0)
    return place_shape(ref, box, template)


def is_labelled(shape):
    """True when ``shape`` has at least three placed points (enough to say where the face is)."""
    return np.isfinite(np.asarray(shape, dtype=np.float64)).all(axis=1).sum() >= 3


def covers_detection(face_box, det_box, max_iou):
    """True when a labelled face (its points' box) covers a detection: they overlap by at least
    ``max_iou``, or the face's centre lies inside the detection's box."""
    from animator.face_pipeline import box_iou

    cx, cy = face_box[0] + face_box[2] / 2, face_box[1] + face_box[3] / 2
    x, y, w, h = det_box
    return box_iou(det_box, face_box) >= max_iou or (x <= cx <= x + w and y <= cy <= y + h)


def free_detections(detections, shapes, max_other_iou=0.3):
    """The detections no labelled face covers (see :func:`covers_detection`): the faces the Label
    tab offers as dashed boxes, one click to label each (the labelling-effort benchmark models
    that click with the same test).

    Parameters
    ----------
    detections : sequence of aam.detection.Detection
    shapes : sequence of (N, 2) arrays
        The image's faces (unlabelled ones, all NaN or fewer than three points, cover nothing).
    max_other_iou : float
        Overlap from which a face covers a detection.

    Returns
    -------
    list of aam.detection.Detection
    """
    from animator.face_pipeline import shape_box

    boxes = [shape_box(s) for s in shapes if is_labelled(s)]
    return [d for d in detections if not any(covers_detection(b, d.box, max_other_iou) for b in boxes)]


def lowest_cost(results):
    """Of several :class:`animator.face_pipeline.FaceResult` of one face, the accepted one with the
    lowest finite cost (the earlier on a tie); the first when none is accepted.

    Parameters
    ----------
    results : sequence of FaceResult
        Non-empty; fits of the same model and fitter on the same image, so their costs compare.

    Returns
    -------
    FaceResult
    """
    best = None
    for r in results:
        if r.accepted and np.isfinite(r.cost) and (best is None or r.cost < best.cost):
            best = r
    if best is None:
        best = next((r for r in results if r.accepted), results[0])
    return best


class PlacementService:
    """Place shapes on images the way the workbench does (detector, then the project model).

    The refinement is one call of the per-frame component,
    :meth:`animator.face_pipeline.FacePipeline.process`, configured as the ``fit`` command is
    (:data:`animator.face_pipeline.FIT_SETTINGS` by default), so the Label tab places what
    ``aam-workbench fit`` writes.

    Parameters
    ----------
    template : aam.templates.Template
    policy : RetrainPolicy, optional
    fitter : str
        Fitter used to refine with the project model (``'accurate'`` or ``'fast'``).
    max_iters : int
        Fitting iterations per scale.
    detector : aam.detection.RotationInvariantDetector, optional
        Default: one with :data:`animator.face_pipeline.PHOTO_DETECTOR` settings (as the ``fit`` command).
    start_scales : sequence of float
        Box scalings a fit from a detection starts from (the lowest cost is kept).
    face_choice : {"largest", "best"}
        Which of several detected faces to place on.
    prior_and_box_starts : bool
        Once the project prior exists, refine from it *and* from the detection's box-placed
        starts, keeping the lowest fitter cost (:meth:`place`); False: from the prior only.
        Model trained on the first 100 LFPW train faces, placing the first 100 LFPW test
        faces, points dragged (farther than 0.05 x eye distance): 0.3225 from the prior alone,
        0.311 from the box starts alone, 0.310 from both (0.284 / 0.275 / 0.274 on the
        detection of the annotated face), for about four fits a placement instead of one.
    """

    def __init__(self, template, policy=None, fitter=FIT_SETTINGS["fitter"], max_iters=FIT_SETTINGS["max_iters"],
                 detector=None, start_scales=FIT_SETTINGS["start_scales"], face_choice=FIT_SETTINGS["face_choice"],
                 prior_and_box_starts=True):
        from aam.detection import RotationInvariantDetector

        if face_choice not in ("largest", "best"):
            raise ModelError(f"face choice must be 'largest' or 'best', got {face_choice!r}")
        self.template = template
        self.policy = policy or RetrainPolicy()
        self.fitter = fitter
        self.max_iters = max_iters
        self.start_scales = tuple(start_scales)
        self.face_choice = face_choice
        self.prior_and_box_starts = bool(prior_and_box_starts)
        self.model = None
        self.trained_on = 0
        #: seed faces the project model learns from besides the verified ones (:mod:`labeler.seed_data`)
        self.n_seed = 0
        self.face = None
        # placements may run in worker threads; OpenCV cascades and the fitter caches are not
        # meant to be shared by concurrent calls
        self._lock = threading.RLock()
        self._examples = {}
        self._corrections = {}
        # the DragFollow of the current model and corrections, built on demand (model, follow); its
        # own lock, so that a drag never waits for a detection or fit holding _lock in a worker
        self._follow = None
        self._follow_lock = threading.Lock()
        self._detections = {}
        self.min_examples = 3
        self.detector = detector if detector is not None else RotationInvariantDetector(**PHOTO_DETECTOR)
        self.detector_name = "rotation-invariant"

    # -- model -------------------------------------------------------------------------
    def set_model(self, model, trained_on):
        """Use ``model`` (an AAM of this template) to refine placements from now on.

        Raises
        ------
        ModelError
            The model's point count differs from the template's.
        """
        if model is not None and getattr(model, "n_points", self.template.n_points) != self.template.n_points:
            raise ModelError(f"model has {model.n_points} points, the project template {self.template.n_points}")
        with self._lock:
            self.model = model  # drag_follow notices the new model itself
            self.trained_on = int(trained_on) if model is not None else 0
            self.face = None if model is None else self.make_face_pipeline(model)

    def make_face_pipeline(self, model):
        """The :class:`animator.face_pipeline.FacePipeline` this service refines with (no weights)."""
        from animator.face_pipeline import fit_pipeline

        return fit_pipeline(model, detector=self.detector, fitter=self.fitter, max_iters=self.max_iters,
                            start_scales=self.start_scales, face_choice=self.face_choice)

    def wants_training(self, n_verified):
        """Policy check against the current model (and :attr:`n_seed`)."""
        return self.policy.should_train(n_verified, self.trained_on if self.model is not None else 0, self.n_seed,
                                        has_model=self.model is not None)

    # -- project placement prior -----------------------------------------------------------
    def learn(self, detection, shape, key=None):
        """Remember where a verified ``shape`` sits in its face ``detection``'s box.

        The median of these box-frame shapes is the project's own initial model: it absorbs how
        this detector frames this kind of face (and this template's points), which a calibration
        made on another data set cannot. Detections that are not the labelled face (its centre
        outside the box, implausible size) are ignored.

        Returns
        -------
        bool
            Whether the example was kept.
        """
        if detection is None:
            return False
        q = box_frame(shape, detection)
        if not np.all(np.isfinite(q)):
            return False
        c, w = q.mean(0), np.ptp(q[:, 0])
        if np.abs(c).max() > 0.5 or not 0.3 < w < 2.0:
            return False
        with self._lock:
            self._examples[key if key is not None else f"#{len(self._examples)}"] = q
        return True

    def learn_correction(self, placed, verified, key=None):
        """Remember how the user corrected a placement (``placed`` -> ``verified``), so that drags
        on later faces move the other points the way this project's placements tend to be wrong
        (:class:`labeler.drag_follow.DragFollow`). Returns whether it was kept (complete shapes only)."""
        from .drag_follow import DragFollow

        placed = np.asarray(placed, dtype=np.float64)
        if placed.shape != (self.template.n_points, 2):
            return False
        v = DragFollow.correction_vector_for(self.template, placed, verified)
        if v is None:
            return False
        with self._follow_lock:
            self._corrections[key if key is not None else f"#{len(self._corrections)}"] = v
            self._follow = None
        return True

    @property
    def n_corrections(self):
        """Corrections learnt by :meth:`learn_correction`."""
        return len(self._corrections)

    def renumber_faces(self, rel, face, n):
        """Face ``face`` of ``n`` of image ``rel`` was removed: forget what was learnt from it (prior
        example, correction, detection) and move the later faces' entries down a number, as their
        face keys (:attr:`labeler.project.ImageRecord.key`) now are."""
        from .project import renumber_face_keys

        with self._lock, self._follow_lock:
            for d in (self._examples, self._corrections, self._detections):
                renumber_face_keys(d, rel, face, n)
            self._follow = None

    def drag_follow(self):
        """The :class:`labeler.drag_follow.DragFollow` of the project model and the corrections
        learnt so far, or ``None`` while there is no project model."""
        from .drag_follow import DragFollow

        model = self.model
        if model is None:
            return None
        with self._follow_lock:
            if self._follow is None or self._follow[0] is not model:
                corr = np.array(list(self._corrections.values())) if self._corrections else None
                self._follow = (model, DragFollow(model.levels[-1].shape_model, self.template, corr))
            return self._follow[1]

    def learn_key(self, key, shape):
        """:meth:`learn` with the detection cached by :meth:`place` for ``key`` (``False`` if none)."""
        det = self._detections.get(key)
        return self.learn(det, shape, key) if det is not None else False

    def has_example(self, key):
        """True when ``key`` already contributed to the placement prior."""
        return key in self._examples

    @property
    def n_examples(self):
        """Verified shapes the placement prior is made of."""
        return len(self._examples)

    def learned_shape(self, detection):
        """The project prior placed on ``detection`` (``None`` until :attr:`min_examples` exist)."""
        with self._lock:
            ex = list(self._examples.values())
        if len(ex) < self.min_examples or detection is None:
            return None
        return from_box_frame(np.median(np.stack(ex), axis=0), detection)

    # -- detection ---------------------------------------------------------------------
    def detect(self, image):
        """The face of ``image`` (RGB uint8 or gray) that :attr:`face_choice` picks, or ``None`` (thread-safe).

        The detector's priority search (upright first, then neighbouring bins) stops at the
        first bin with a face: the paper's fast path, and what the fitting component does.
        """
        from animator.face_pipeline import choose_face

        with self._lock:
            return choose_face(self.detector.detect(image, stop_at_first=True), self.face_choice)

    def detect_all(self, image):
        """Every face of the first orientation bin with a face (a group photo), thread-safe."""
        with self._lock:
            return list(self.detector.detect(image, stop_at_first=True))

    def place_on_detection(self, detection, reference_shape=None):
        """Initial model on a detection (:func:`aam.placement.place_shape`)."""
        from aam.placement import place_shape

        ref = reference_shape if reference_shape is not None else self.template.mean_shape
        return np.asarray(place_shape(ref, detection, self.template), dtype=np.float64)

    def initial(self, image, reference_shape=None, detection=False):
        """Detector + mean shape (no project model): the baseline placement.

        ``reference_shape`` replaces the template's mean shape (e.g. the project model's mean);
        ``detection`` passes an already computed detection (``None``: no face), skipping the search.
        """
        h, w = image.shape[:2]
        det = self.detect(image) if detection is False else detection
        if det is None:
            return PlacementResult(centre_placement(self.template, w, h, reference_shape), "centre",
                                   "No face found: the mean shape was put in the middle; drag it into place.")
        return PlacementResult(self.place_on_detection(det, reference_shape), "detector",
                               f"Face found ({self.detector_name}), roll {float(det.roll_deg):.0f} deg: "
                               "mean shape placed.", det)

    def refine_result(self, image, start=None, detection=False):
        """The component's answer (a :class:`animator.face_pipeline.FaceResult`) with the project model.

        ``start`` (a shape) is fitted from as it is; otherwise the fit starts from ``detection``
        (``False``: searched here, as the ``fit`` command does).

        Raises
        ------
        ModelError
            There is no project model yet.
        """
        if self.face is None:
            raise ModelError("no project model to refine with yet")
        with self._lock:
            if start is not None:
                return self.face.process(image, start_shape=start)
            if detection is False:
                return self.face.process(image)
            return self.face.process(image, detection=detection)

    def refine(self, image, shape, locked=None):
        """Fit the project model from ``shape``; locked points are restored afterwards.

        With three or more locked points the fitted shape is first moved by the similarity that
        best maps its locked points onto where the user put them. Returns ``shape`` unchanged
        when there is no model or the fit is rejected (see :meth:`place` for the reason).
        """
        start = np.asarray(shape, dtype=np.float64).copy()
        if self.model is None:
            return start
        res = self.refine_result(image, start)
        return restore_locked(res.shape, start, locked) if res.accepted else start

    def place(self, image, current=None, locked=None, detection=False, key=None):
        """Full placement: detector + mean shape, refined by the project model when there is one.

        Parameters
        ----------
        image : ndarray
            RGB uint8 (H, W, 3) or gray.
        current : ndarray, optional
            The shape on screen (locked points are taken from it).
        locked : ndarray of bool, optional
            Points to keep.
        detection : Detection or None, optional
            An already computed detection (``None`` = no face) to skip the face search.
        key : hashable, optional
            Names the image, so :meth:`learn_key` can use this detection once it is verified.

        The start shape is the project prior (:meth:`learned_shape`) once enough verified images
        exist, else the detector + mean shape; the project model (when trained) then fits. With
        no prior and no locked points the fit is the ``fit`` command's (from the detection). With
        a prior, no locked points and a detection (and :attr:`prior_and_box_starts`), the model
        also fits from the ``fit`` command's box-placed starts (:attr:`start_scales`, one call of
        the component from the detection) and the accepted fit of lowest cost is kept
        (:func:`lowest_cost`). A fit the component rejects leaves the start shape, with the
        reason in the message.
        """
        from aam.procrustes import apply_affine, similarity_matrix

        lk = None if locked is None else np.asarray(locked, bool)
        # once a project model exists its mean shape is a better initial model than the template's
        ref = self.model.reference_shape if self.model is not None else None
        base = self.initial(image, ref, detection)
        if key is not None:
            self._detections[key] = base.detection
        shape = base.shape
        own_start = base.detection is None      # no face: the fit starts from the centre placement
        prior = self.learned_shape(base.detection)
        if prior is not None:
            shape, own_start = prior, True
            base = PlacementResult(prior, "prior", base.message.replace(
                "mean shape placed.", f"placed from {self.n_examples} verified images."), base.detection)
        user_points = False
        if lk is not None and lk.any() and current is not None:
            cur = np.asarray(current, dtype=np.float64)
            ok = lk & np.all(np.isfinite(cur), axis=1)
            if ok.sum() >= 2:
                shape = apply_affine(similarity_matrix(shape[ok], cur[ok]), shape)
            shape = shape.copy()
            shape[ok] = cur[ok]
            lk, own_start, user_points = ok, True, bool(ok.any())
        if self.model is None:
            return PlacementResult(shape, base.method, base.message, base.detection)
        fits = [("the project prior" if prior is not None and not user_points else "the start shape",
                 self.refine_result(image, shape if own_start else None, base.detection))]
        if prior is not None and not user_points and base.detection is not None and self.prior_and_box_starts:
            # the fit command's box-placed starts too; the lowest cost wins (see the class docstring)
            fits.append(("the face box", self.refine_result(image, None, base.detection)))
        res = lowest_cost([r for _, r in fits])
        start = next(name for name, r in fits if r is res)
        if not res.accepted:
            return PlacementResult(shape, base.method, f"{base.message} Model refinement rejected: {res.reason}.",
                                   base.detection)
        via = f", from {start}" if len(fits) > 1 else ""
        return PlacementResult(restore_locked(res.shape, shape, lk), "model",
                               f"{base.message} Refined by the project model (trained on {self.trained_on} images"
                               f"{via}).", base.detection)


def restore_locked(fitted, start, locked):
    """``fitted`` with the ``locked`` points of ``start`` put back (after a similarity onto them
    when three or more are locked); ``fitted`` itself (a copy) when none is."""
    from aam.procrustes import apply_affine, similarity_matrix

    out = np.asarray(fitted, dtype=np.float64).copy()
    lk = np.zeros(len(out), bool) if locked is None else np.asarray(locked, bool)
    if lk.any():
        if lk.sum() >= 3:
            out = apply_affine(similarity_matrix(out[lk], start[lk]), out)
        out[lk] = start[lk]
    return out


def box_frame(shape, detection):
    """``shape`` in the detection's de-rolled box frame (box centre at 0, box side 1)."""
    from aam.detection import rotation_matrix

    R = rotation_matrix(float(detection.roll_deg))
    return ((np.asarray(shape, dtype=np.float64) - np.asarray(detection.center, dtype=np.float64)) @ R) / float(detection.size)


def from_box_frame(q, detection):
    """Inverse of :func:`box_frame`: box-frame points to image pixels for ``detection``."""
    from aam.detection import rotation_matrix

    R = rotation_matrix(float(detection.roll_deg))
    return (np.asarray(q, dtype=np.float64) * float(detection.size)) @ R.T + np.asarray(detection.center, dtype=np.float64)


#: stages of the learned cascade in the project model that refines placements (0: AAM only)
PROJECT_CASCADE_STAGES = 4


#: shape and appearance modes (coarse, fine) of a project model trained on many images: the
#: training defaults (:func:`aam.training.train_aam`)
PROJECT_FULL_MODES = ((5, 15), (50, 150))


def project_mode_counts(n_images):
    """Shape and appearance mode counts of a project model trained on ``n_images`` faces.

    The full counts (:data:`PROJECT_FULL_MODES`), each capped by what ``n_images`` samples can
    hold (shape: ``n - 2``, appearance: ``n - 1``), so the counts grow with the project and reach
    the full ones at 152 images. Measured (model on the first N LFPW train faces, placing the
    first 100 LFPW test faces, fraction of points dragged) against the earlier small counts
    ((4, 10) shape, (20, 50) appearance, same caps): 0.417 vs 0.419 at N = 20, 0.391 vs 0.393 at
    30, 0.349 vs 0.358 at 50, 0.307 vs 0.310 at 100; training no slower.

    Parameters
    ----------
    n_images : int

    Returns
    -------
    ((int, int), (int, int))
        ``(n_shape, n_appearance)``, each per pyramid level (coarse, fine).
    """
    n = int(n_images)
    (s0, s1), (a0, a1) = PROJECT_FULL_MODES
    cs, ca = max(n - 2, 1), max(n - 1, 1)
    return (min(s0, cs), min(s1, cs)), (min(a0, ca), min(a1, ca))


#: size of the perturbed starts the project model's cascade learns from (``cascade_noise`` of
#: :func:`aam.training.train_aam`, whose default 0.04 matches the shared LFPW start shapes). The
#: Label tab's starts come from our detector and the project prior, farther off than that. Model
#: on the first 100 LFPW train faces (4 stages, 8 perturbations a face and its mirror), placing
#: the first 100 LFPW test faces on the detection of the annotated face, fraction of points
#: dragged: 0.272 with 0.04, 0.259 with 0.07, 0.256 with 0.10, 0.259 with 0.13 (16 perturbations
#: at 0.04: 0.269, 24: 0.271, for two and three times the cascade's training time).
#: ``benchmarks.labelling_effort`` on IMM frontal (31+): 0.1175 with 0.04, 0.1008 with 0.07,
#: 0.1253 with 0.10; so 0.07
PROJECT_CASCADE_NOISE = 0.07


def train_project_model(images, shapes, template, progress=None, features="igo",
                        cascade_stages=PROJECT_CASCADE_STAGES, cascade_noise=PROJECT_CASCADE_NOISE, seed=None):
    """Train the AAM used to refine placements, its mode counts growing with the project.

    Parameters
    ----------
    images : sequence of arrays or paths
    shapes : sequence of (N, 2) arrays
    template : aam.templates.Template
    seed : (list of str, list of (N, 2) arrays), optional
        Seed faces (:func:`labeler.seed_data.load_seed_items`: image paths, read one at a time
        while training, and their shapes) learnt from together with ``images``.
    progress : callable(done, total, message), optional
    features : str
    cascade_stages : int
        Stages of the learned cascaded fitter trained with it (0: none). Placement refines with
        the model's best fitter (:data:`animator.face_pipeline.FIT_SETTINGS`), so a model with a
        cascade refines with the cascade, then Wiberg.

    Returns
    -------
    aam.model.AAM

    Notes
    -----
    Mode counts: :func:`project_mode_counts`.
    """
    from aam.training import train_aam

    if seed is not None and len(seed[0]):
        images, shapes = list(images) + list(seed[0]), list(shapes) + list(seed[1])
    n_shape, n_app = project_mode_counts(len(images))
    return train_aam(images, shapes, template, n_shape=n_shape, n_appearance=n_app, features=features,
                     progress=progress, cascade_stages=cascade_stages, cascade_noise=cascade_noise)
