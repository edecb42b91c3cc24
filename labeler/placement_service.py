"""Semi-automatic placement (no Qt): detect the face, place the initial model, refine with the AAM.

The paper's loop (section 3.2): the initial model (the template's mean shape) is put on the
detected face by a similarity transform from the box and roll; once the project has enough
verified images, the AAM trained so far refines the placement by fitting, and is retrained as
labelling proceeds. Points the user locked stay where they are.

Everything here is plain functions and a small class so the labelling-effort benchmark and the
GUI run exactly the same code.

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

from aam.imageio import to_gray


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

    def should_train(self, n_verified, trained_on):
        """True when a (new) model should be trained.

        Parameters
        ----------
        n_verified : int
            Verified images now.
        trained_on : int
            Verified images the current model was trained on (0 when there is none).
        """
        if n_verified < max(self.min_verified, 2):
            return False
        if trained_on <= 0:
            return True
        return n_verified - trained_on >= max(self.every, 1)


@dataclass
class SimpleDetection:
    """Fallback detection (upright Haar cascade) with the contract fields of ``aam.detection``."""

    center: tuple
    size: float
    roll_deg: float = 0.0
    score: float = 0.0


def _fallback_detect(gray_u8):
    """Upright frontal-face Haar cascade, used only while ``aam.detection`` is unavailable."""
    import cv2

    casc = cv2.CascadeClassifier(cv2.data.haarcascades + "haarcascade_frontalface_default.xml")
    if casc.empty():
        return []
    h, w = gray_u8.shape
    scale = min(1.0, 640.0 / max(h, w))
    small = cv2.resize(gray_u8, None, fx=scale, fy=scale) if scale < 1 else gray_u8
    boxes = casc.detectMultiScale(small, 1.1, 4, minSize=(24, 24))
    out = []
    for (x, y, bw, bh) in boxes:
        out.append(SimpleDetection(((x + bw / 2) / scale, (y + bh / 2) / scale), bw / scale, 0.0, float(bw * bh)))
    out.sort(key=lambda d: -d.size)
    return out


def mean_shape_on_box(template, center, size, roll_deg=0.0, reference_shape=None):
    """Similarity-place a reference shape on a square face box (fallback for ``aam.placement``).

    The reference shape is scaled so its width spans 0.82 of the box and its centre sits 0.09 box
    sides below the box centre (measured on IMM and LFPW: Haar boxes start above the brows), rotated by
    ``roll_deg``.
    """
    ref = np.asarray(reference_shape if reference_shape is not None else template.mean_shape, dtype=np.float64)
    ref = ref - ref.mean(0)
    width = np.ptp(ref[:, 0]) or 1.0
    s = 0.82 * float(size) / width
    t = np.deg2rad(roll_deg)
    # positive roll is counter-clockwise as seen with y down (aam.detection's convention)
    R = np.array([[np.cos(t), np.sin(t)], [-np.sin(t), np.cos(t)]])
    offset = np.array([0.0, 0.09 * float(size)]) @ R.T
    return (ref * s) @ R.T + np.asarray(center, dtype=np.float64) + offset


def centre_placement(template, width, height, reference_shape=None):
    """Mean shape in the middle of the image, a face about half the image across."""
    return mean_shape_on_box(template, (width / 2.0, height / 2.0), 0.5 * min(width, height), 0.0, reference_shape)


def _detector():
    try:
        from aam.detection import RotationInvariantDetector
    except ImportError:
        return None
    return RotationInvariantDetector()


class PlacementService:
    """Place shapes on images the way the workbench does (detector, then the project model).

    Parameters
    ----------
    template : aam.templates.Template
    policy : RetrainPolicy, optional
    fitter : str
        Fitter used to refine with the project model (``'accurate'`` or ``'fast'``).
    max_iters : int
        Fitting iterations.
    detector : object, optional
        Anything with ``detect(image) -> list of detections`` (default:
        ``aam.detection.RotationInvariantDetector()``, or an upright cascade if that is missing).
    """

    def __init__(self, template, policy=None, fitter="accurate", max_iters=20, detector=None):
        self.template = template
        self.policy = policy or RetrainPolicy()
        self.fitter = fitter
        self.max_iters = max_iters
        self.model = None
        self.trained_on = 0
        # placements may run in worker threads; OpenCV cascades and the fitter caches are not
        # meant to be shared by concurrent calls
        self._lock = threading.RLock()
        self._examples = {}
        self._detections = {}
        self.min_examples = 3
        self._det = detector
        self._det_tried = detector is not None
        self.detector_name = None if detector is None else type(detector).__name__

    # -- model -------------------------------------------------------------------------
    def set_model(self, model, trained_on):
        """Use ``model`` (an AAM of this template) to refine placements from now on."""
        if model is not None and getattr(model, "n_points", self.template.n_points) != self.template.n_points:
            raise ValueError(f"model has {model.n_points} points, the project template {self.template.n_points}")
        self.model = model
        self.trained_on = int(trained_on) if model is not None else 0

    def wants_training(self, n_verified):
        """Policy check against the current model."""
        return self.policy.should_train(n_verified, self.trained_on if self.model is not None else 0)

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
        """The largest face of ``image`` (RGB uint8 or gray) or ``None`` (thread-safe)."""
        with self._lock:
            return self._detect(image)

    def _detect(self, image):
        """The largest face of ``image`` (RGB uint8 or gray) or ``None``; uses
        ``aam.detection.RotationInvariantDetector`` when present, an upright cascade otherwise."""
        if not self._det_tried:
            self._det_tried = True
            try:
                self._det = _detector()
            except Exception:  # a broken detector module must not stop labelling
                self._det = None
            self.detector_name = "rotation-invariant" if self._det is not None else "upright Haar (fallback)"
        g = image if image.ndim == 2 else to_gray(image)
        if self._det is not None:
            try:
                # Priority search (upright first, then neighbouring bins) stopping at the first bin
                # with a face: the paper's fast path; the exhaustive sweep is 10-20x slower.
                try:
                    dets = list(self._det.detect(image, stop_at_first=True))
                except TypeError:
                    dets = list(self._det.detect(image))
            except Exception:
                dets = None
            if dets is not None:
                if not dets:
                    return None
                return max(dets, key=lambda d: float(getattr(d, "size", 0)))
        g8 = (np.clip(g, 0, 1) * 255).astype(np.uint8) if g.dtype != np.uint8 else g
        dets = _fallback_detect(g8)
        return dets[0] if dets else None

    def place_on_detection(self, detection, reference_shape=None):
        """Initial model on a detection (``aam.placement.place_shape`` when present)."""
        ref = reference_shape if reference_shape is not None else self.template.mean_shape
        try:
            from aam.placement import place_shape
        except ImportError:
            place_shape = None
        if place_shape is not None:
            try:
                return np.asarray(place_shape(ref, detection, self.template), dtype=np.float64)
            except Exception:
                pass
        return mean_shape_on_box(self.template, detection.center, detection.size,
                                 float(getattr(detection, "roll_deg", 0.0)), ref)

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
                               f"Face found ({self.detector_name}), roll {float(getattr(det, 'roll_deg', 0.0)):.0f} deg: "
                               "mean shape placed.", det)

    def refine(self, image, shape, locked=None):
        """Fit the project model from ``shape``; locked points are restored afterwards.

        With three or more locked points, the start shape is first moved by the similarity that
        best maps its locked points onto where the user put them, so the fit starts nearer.
        """
        model = self.model
        if model is None:
            return np.asarray(shape, dtype=np.float64).copy()
        start = np.asarray(shape, dtype=np.float64).copy()
        lk = np.zeros(len(start), bool) if locked is None else np.asarray(locked, bool)
        with self._lock:
            res = model.fit(image, start, fitter=self.fitter, max_iters=self.max_iters)
        out = np.asarray(res.shape, dtype=np.float64).copy()
        if lk.any():
            if lk.sum() >= 3:
                out = _similarity_to(out, lk, start[lk])
            out[lk] = start[lk]
        return out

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
        exist, else the detector + mean shape; the project model (when trained) then fits from it.
        """
        lk = None if locked is None else np.asarray(locked, bool)
        # once a project model exists its mean shape is a better initial model than the template's
        ref = _normalised(self.model.reference_shape, self.template) if self.model is not None else None
        base = self.initial(image, ref, detection)
        if key is not None:
            self._detections[key] = base.detection
        shape = base.shape
        prior = self.learned_shape(base.detection)
        if prior is not None:
            shape = prior
            base = PlacementResult(prior, "prior", base.message.replace(
                "mean shape placed.", f"placed from {self.n_examples} verified images."), base.detection)
        if lk is not None and lk.any() and current is not None:
            cur = np.asarray(current, dtype=np.float64)
            ok = lk & np.all(np.isfinite(cur), axis=1)
            if ok.sum() >= 2:
                shape = _similarity_to(shape, ok, cur[ok])
            shape = shape.copy()
            shape[ok] = cur[ok]
            lk = ok
        if self.model is None:
            return PlacementResult(shape, base.method, base.message, base.detection)
        try:
            refined = self.refine(image, shape, lk)
        except Exception as e:  # a fitting failure falls back to the detector placement
            return PlacementResult(shape, base.method, f"{base.message} Model refinement failed: {e}", base.detection)
        if not np.all(np.isfinite(refined)):
            return PlacementResult(shape, base.method, f"{base.message} Model refinement diverged.", base.detection)
        return PlacementResult(refined, "model", f"{base.message} Refined by the project model "
                               f"(trained on {self.trained_on} images).", base.detection)


def _roll_matrix(roll_deg):
    """aam.detection's convention: positive roll is counter-clockwise as seen with y down."""
    t = np.deg2rad(float(roll_deg))
    return np.array([[np.cos(t), np.sin(t)], [-np.sin(t), np.cos(t)]])


def box_frame(shape, detection):
    """``shape`` in the detection's de-rolled box frame (box centre at 0, box side 1)."""
    R = _roll_matrix(getattr(detection, "roll_deg", 0.0))
    return ((np.asarray(shape, dtype=np.float64) - np.asarray(detection.center, dtype=np.float64)) @ R) / float(detection.size)


def from_box_frame(q, detection):
    """Inverse of :func:`box_frame`: box-frame points to image pixels for ``detection``."""
    R = _roll_matrix(getattr(detection, "roll_deg", 0.0))
    return (np.asarray(q, dtype=np.float64) * float(detection.size)) @ R.T + np.asarray(detection.center, dtype=np.float64)


def _normalised(shape, template):
    """``shape`` centred at the origin with outer-eye distance 1 (the template mean-shape frame)."""
    s = np.asarray(shape, dtype=np.float64)
    d = template.normalising_distance(s)
    return (s - s.mean(0)) / (d if d > 0 else 1.0)


def _similarity_to(shape, mask, targets):
    """Move ``shape`` by the similarity mapping ``shape[mask]`` onto ``targets`` (least squares)."""
    src = shape[mask]
    mu_s, mu_t = src.mean(0), targets.mean(0)
    a, b = src - mu_s, targets - mu_t
    den = (a ** 2).sum()
    if den < 1e-12:
        return shape + (mu_t - mu_s)
    c = (a * b).sum() / den
    s = (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]).sum() / den
    M = np.array([[c, -s], [s, c]])
    return (shape - mu_s) @ M.T + mu_t


def train_project_model(images, shapes, template, progress=None, small=True, features="igo"):
    """Train the AAM used to refine placements (small mode counts: few images, fast to fit).

    Raises
    ------
    ImportError
        ``aam.training`` is not available.
    """
    from aam.training import train_aam

    n = len(images)
    if small:
        n_shape = (min(4, max(n - 2, 1)), min(10, max(n - 2, 1)))
        n_app = (min(20, max(n - 1, 1)), min(50, max(n - 1, 1)))
        return train_aam(images, shapes, template, n_shape=n_shape, n_appearance=n_app, features=features,
                         progress=progress)
    return train_aam(images, shapes, template, features=features, progress=progress)
