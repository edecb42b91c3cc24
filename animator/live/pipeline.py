"""Live animation pipeline: frames -> detect/track -> fit -> solve -> blended head mesh.

No Qt here: :class:`animator.ui.live_dock.LiveDock` runs this in a worker thread, scripts and
benchmarks call it directly.

Sources
-------
:func:`open_source` turns what a user typed into a :class:`FrameSource`: a webcam index
(``0`` or ``"0"``, :class:`CameraSource`), a video file (:class:`VideoSource`), a folder of
images or one image (:class:`FolderSource`), or any iterable of RGB frames
(:class:`GeneratorSource`). A camera that cannot be opened or a file that cannot be decoded
raises :class:`SourceError` (an :class:`aam.errors.ImageLoadError`) naming it.

Per frame (:meth:`LivePipeline.process`)
----------------------------------------
1. gray conversion once (OpenCV), shared by the detector and the fitter;
2. *track*: start the fast AAM fitter from the previous frame's fitted shape
   (:meth:`aam.tracking.FaceTracker.update_from_shape` keeps the tracker's region of
   interest there); *detect* only on the first frame or after a loss
   (:meth:`~aam.tracking.FaceTracker.update`: region of interest around the last face, then
   the full priority search) and place the model's reference shape on the box;
3. judge the fit: finite, a plausible eye distance, inside the frame, close to the model's
   shape space (similarity-aligned distance to the reference shape), and a fit cost not far
   above the running median of accepted fits. A tracked fit that fails is retried from a fresh
   detection in the same frame;
4. solve the basic-action weights (:class:`animator.solve.solver.WeightSolver` on the rig-derived
   expression database by default);
5. blend the head ``M0 + sum b_i M_i`` and recompute normals and curvature
   (:class:`animator.rig.curvature.MeshCurvature`), so a renderer uploads them as they are.

Every stage is timed (:attr:`LiveResult.timings`, milliseconds).

Threads and latency (:meth:`LivePipeline.run`)
----------------------------------------------
``threaded=True`` runs decode, detect/fit/solve and mesh in three threads joined by bounded
queues; ``on_result`` runs in the calling thread (give it the render, or a Qt signal emit).
With ``drop_frames=True`` (the default for cameras) a full queue drops its *oldest* frame, so
what is shown is always the newest frame and latency stays at a few frames however slow a
stage is; files and folders default to processing every frame. :meth:`LivePipeline.stop` (or
``stop_event``) ends a run cleanly from any thread; an exception in any stage stops the run and
is re-raised by :meth:`~LivePipeline.run`. Statistics keep a bounded history, so a run of hours
does not grow memory.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from aam.errors import ModelError
from animator.live.sources import Frame, open_source

#: stages timed per frame, in order (``render`` is added by a GL consumer)
STAGES = ("decode", "detect_track", "fit", "solve", "mesh")


# ============================================================================ results


@dataclass
class LiveResult:
    """What the pipeline made of one frame.

    Attributes
    ----------
    index, name : as in :class:`Frame`
    image : (H, W, 3) uint8, the frame
    shape : (N, 2) float64 or None
        The accepted fitted landmarks (None: no face, or the fit was rejected).
    initial_shape : (N, 2) or None
        Where the fitter started.
    detection : aam.detection.Detection or None
        The detection used this frame (None when tracked from the previous shape).
    tracked : bool
        The fit started from the previous frame's shape.
    lost_reason : str
        Why the track was lost or the fit rejected ("" when accepted).
    cost : float
        The fast fitter's final cost.
    weights : animator.solve.solver.WeightResult or None
    vertices, normals : (V, 3) or None; curvature : (V,) or None
        The blended head mesh (None without a face or without a head).
    timings : dict
        Milliseconds per stage (:data:`STAGES`; a renderer may add ``render``).
    t_capture, t_done : float
        ``time.perf_counter()`` at capture and when the result was complete.
    """

    index: int
    name: str
    image: np.ndarray
    shape: np.ndarray = None
    initial_shape: np.ndarray = None
    detection: object = None
    tracked: bool = False
    lost_reason: str = ""
    cost: float = float("nan")
    weights: object = None
    vertices: np.ndarray = None
    normals: np.ndarray = None
    curvature: np.ndarray = None
    timings: dict = field(default_factory=dict)
    t_capture: float = 0.0
    t_done: float = 0.0

    @property
    def face_found(self):
        """Whether a fitted shape was accepted this frame."""
        return self.shape is not None

    @property
    def latency_ms(self):
        """Capture to completion, milliseconds."""
        return (self.t_done - self.t_capture) * 1e3

    @property
    def actions(self):
        """The six action weights (zeros without a face)."""
        return self.weights.actions if self.weights is not None else np.zeros(6)


class RunStats:
    """Counters and bounded timing history of a run (:meth:`LivePipeline.run`).

    Attributes
    ----------
    frames_in, frames_out, frames_dropped, frames_with_face, detections, losses : int
    wall_s : float
        From the first frame read to the last result handled.
    history : int
        How many recent values each timing history keeps.
    """

    def __init__(self, history=5000):
        self.history = int(history)
        self.frames_in = self.frames_out = self.frames_dropped = 0
        self.frames_with_face = self.detections = self.losses = 0
        self.wall_s = 0.0
        self._t_first = None
        self._stage = {}
        self._lat = deque(maxlen=self.history)
        self._lock = threading.Lock()

    def add(self, res):
        """Record one finished result."""
        with self._lock:
            self.frames_out += 1
            self.frames_with_face += res.shape is not None
            self.detections += res.detection is not None
            self.losses += bool(res.lost_reason) and res.tracked
            for k, v in res.timings.items():
                self._stage.setdefault(k, deque(maxlen=self.history)).append(float(v))
            self._lat.append(res.latency_ms)
            if self._t_first is not None:
                self.wall_s = time.perf_counter() - self._t_first

    def stage_ms(self, stage):
        """Recent milliseconds of one stage (array, possibly empty)."""
        with self._lock:
            return np.array(self._stage.get(stage, ()), dtype=np.float64)

    def median_ms(self):
        """``{stage: median ms}`` of every stage seen."""
        with self._lock:
            return {k: float(np.median(v)) for k, v in self._stage.items() if len(v)}

    @property
    def latencies_ms(self):
        with self._lock:
            return list(self._lat)

    @property
    def fps(self):
        """Results per second over the run's wall time."""
        return self.frames_out / self.wall_s if self.wall_s > 0 else 0.0

    def to_dict(self):
        lat = self.latencies_ms
        return {"frames_in": self.frames_in, "frames_out": self.frames_out, "frames_dropped": self.frames_dropped,
                "frames_with_face": self.frames_with_face, "detections": self.detections, "losses": self.losses,
                "wall_s": self.wall_s, "fps": self.fps, "median_ms": self.median_ms(),
                "latency_ms_median": float(np.median(lat)) if lat else None}


# ============================================================================ pipeline


class _Stopped(Exception):
    pass


def _put(q, item, stop, drop, stats=None):
    """Put ``item`` on bounded queue ``q``; when full either drop the oldest item or wait (until stop)."""
    while True:
        if stop.is_set():
            raise _Stopped
        try:
            q.put(item, timeout=0.05)
            return
        except queue.Full:
            if drop:
                try:
                    q.get_nowait()
                    if stats is not None:
                        with stats._lock:
                            stats.frames_dropped += 1
                except queue.Empty:
                    pass


def _get(q, stop):
    while True:
        if stop.is_set():
            raise _Stopped
        try:
            return q.get(timeout=0.05)
        except queue.Empty:
            continue


_END = object()


class LivePipeline:
    """Detect/track -> fit -> solve -> blended head, frame by frame.

    Parameters
    ----------
    model : aam.model.AAM
    solver : animator.solve.solver.WeightSolver or PoseAwareSolver, optional
        Default: :class:`~animator.solve.solver.WeightSolver` on
        :meth:`ExpressionDatabase.from_head(head) <animator.solve.expression_db.ExpressionDatabase.from_head>`.
    head : animator.rig.head.HeadMesh, optional
        The head to drive (default :func:`animator.rig.head.default_head`); ``False`` for none
        (weights only, no mesh stage).
    detector : aam.detection.RotationInvariantDetector, optional
        Default: rolls up to +-90 degrees.
    fitter : {"fast", "accurate"}
    max_iters : int
        Fitter iterations per scale.
    tracking : bool
        Start from the previous fitted shape on continuous sources.
    placement_calibration : dict, optional
        Constants for :func:`aam.placement.place_shape` (where the detector's box sits on a face).
    max_cost_ratio : float
        Reject a fit whose cost exceeds this multiple of the running median of accepted fits
        (expressions far from the training set raise the cost a few times; a lost face more).
    max_shape_distance : float
        Reject a shape whose similarity-aligned RMS distance to the model's reference shape,
        in eye distances, exceeds this (not a face any more).
    min_eye_px : float
        Reject shapes whose outer eye corners are closer than this (pixels).
    min_texture : float
        Reject a fit over an image region whose grey levels (0-255) vary less than this
        (standard deviation): a blank or covered camera. The fit cost alone cannot tell, since
        gradient-orientation features of a flat image are zero and leave a moderate residual.
    verify_every : int
        While tracking, every this many frames the detector looks for a face in the tracked
        region (one region search, a few ms). Two misses in a row end the track (a fit clinging
        to a background without a face). A hit is fitted too, from the placement on that box,
        and replaces the tracked fit when its cost is clearly lower (a track that converged to
        a wrong, face-like minimum after a fast motion). 0 turns it off.
    curvature_smooth : int
        One-ring smoothing passes of the per-vertex curvature (the renderer's default is 2).
    start_scales : sequence of float
        A fit from a detection starts from the box scaled by each of these and keeps the lowest
        cost (:func:`aam.placement.fit_from_detection`); tracked frames start from the last
        shape. ``(1.0,)`` (default) for speed; :data:`aam.placement.MULTI_START_SCALES` for
        unrelated photos, where every frame is a detection and accuracy matters more.
    """

    def __init__(self, model, solver=None, head=None, detector=None, fitter="fast", max_iters=10, tracking=True,
                 placement_calibration=None, max_cost_ratio=5.0, max_shape_distance=0.35, min_eye_px=8.0,
                 min_texture=2.0, verify_every=30, curvature_smooth=2, start_scales=(1.0,)):
        from aam.detection import RotationInvariantDetector
        from aam.tracking import FaceTracker

        if fitter not in ("fast", "accurate"):
            raise ModelError(f"unknown fitter {fitter!r}; use 'fast' or 'accurate'")
        self.model = model
        self.template = model.template
        if head is None and (solver is None or head is not False):
            from animator.rig.head import default_head
            head = default_head()
        self.head = head if head is not False else None
        if solver is None:
            if self.head is None:
                raise ModelError("a solver or a head (to derive the expression database from) is needed")
            from animator.solve.expression_db import ExpressionDatabase
            from animator.solve.solver import WeightSolver
            solver = WeightSolver(ExpressionDatabase.from_head(self.head))
        n = getattr(solver, "n_points", None) or solver.db.n_points
        if n != model.n_points:
            raise ModelError(f"the model has {model.n_points} points but the weight solver expects {n}")
        self.solver = solver
        self.detector = detector if detector is not None else RotationInvariantDetector(max_roll_deg=90)
        self.tracker = FaceTracker(self.detector, template=self.template, calibration=placement_calibration)
        self.fitter, self.max_iters, self.tracking = fitter, int(max_iters), bool(tracking)
        self.placement_calibration = placement_calibration
        self.max_cost_ratio = float(max_cost_ratio)
        self.max_shape_distance = float(max_shape_distance)
        self.min_eye_px = float(min_eye_px)
        self.curvature_smooth = int(curvature_smooth)
        self.min_texture = float(min_texture)
        self.verify_every = int(verify_every)
        self.start_scales = tuple(float(x) for x in start_scales)
        if not self.start_scales or not all(math.isfinite(x) and x > 0 for x in self.start_scales):
            raise ModelError(f"start scales must be positive numbers, got {start_scales!r}")
        self._estimator = None
        if self.head is not None:
            from animator.rig.curvature import MeshCurvature
            self._estimator = MeshCurvature(self.head.faces, self.head.n_vertices)
        ref = np.asarray(model.reference_shape, dtype=np.float64)
        self._ref_c = ref - ref.mean(axis=0)
        self._ref_eye = self.template.normalising_distance(ref)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.reset()

    # ---------------------------------------------------------------- state

    def reset(self):
        """Forget the track, the cost history and the smoothing state (a new video)."""
        self._prev = None
        self._costs = deque(maxlen=60)
        self._since_verify = 0
        self._misses = 0
        self.tracker.reset()
        self.solver.reset()
        self._last_t = None

    def forget_track(self):
        """Next frame starts from a detection (a folder of unrelated photos does this per image)."""
        self._prev = None
        self.tracker.last = None

    def stop(self):
        """Ask a running :meth:`run` to finish (thread-safe); it returns soon after."""
        self._stop.set()

    @property
    def running(self):
        return getattr(self, "_running", False)

    # ---------------------------------------------------------------- one frame

    def _shape_distance(self, shape):
        """Similarity-aligned RMS distance of ``shape`` to the reference shape, in eye distances."""
        y = shape - shape.mean(axis=0)
        a = np.sum(y * self._ref_c)
        b = np.sum(y[:, 0] * self._ref_c[:, 1] - y[:, 1] * self._ref_c[:, 0])
        yy = np.sum(y * y)
        if yy <= 1e-12:
            return float("inf")
        # best similarity taking y onto the reference: scale*rotation = (a + ib) / |y|^2
        s, t = a / yy, b / yy
        aligned = np.column_stack([s * y[:, 0] - t * y[:, 1], t * y[:, 0] + s * y[:, 1]])
        return float(np.sqrt(np.mean(np.sum((aligned - self._ref_c) ** 2, axis=1)))) / self._ref_eye

    def judge(self, shape, cost, image_shape, gray=None):
        """Why ``shape`` is not an acceptable face fit ("" when it is).

        Parameters
        ----------
        shape : (N, 2) array
        cost : float
            The fitter's final cost (NaN: not checked).
        image_shape : tuple
            ``(height, width, ...)`` of the frame.
        gray : (H, W) uint8, optional
            The frame, for the texture check.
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
        d = self._shape_distance(shape)
        if d > self.max_shape_distance:
            return f"not a face shape (distance {d:.2f} to the model's mean)"
        if math.isfinite(cost) and len(self._costs) >= 5:
            ref = float(np.median(self._costs))
            if ref > 0 and cost > self.max_cost_ratio * ref:
                return f"fit cost {cost:.3g} over {self.max_cost_ratio:g}x the recent median {ref:.3g}"
        return ""

    def _fit(self, grayf, init, image_shape, gray=None):
        """Fit from a shape, or from a detection (at each of :attr:`start_scales`); returns
        ``(shape, cost, reason, initial_shape)``."""
        from aam.placement import fit_from_detection

        if isinstance(init, np.ndarray):
            fit = self.model.fit(grayf, init, fitter=self.fitter, max_iters=self.max_iters, record_costs=True)
        else:
            fit = fit_from_detection(self.model, grayf, init, self.template, calibration=self.placement_calibration,
                                     box_scales=self.start_scales, fitter=self.fitter, max_iters=self.max_iters)
        cost = float(fit.costs[-1]) if fit.costs else float("nan")
        return fit.shape, cost, self.judge(fit.shape, cost, image_shape, gray), fit.initial_shape

    def _verify(self, gray, grayf, image_shape, shape, cost):
        """Periodic check of a tracked fit against the detector.

        Returns ``(shape, cost, reason, detection)``: the tracked fit, or a better one from a
        fresh detection; ``reason`` is non-empty when the track is to be given up.
        """
        if not self.verify_every:
            return shape, cost, "", None
        self._since_verify += 1
        if self._since_verify < self.verify_every or self.tracker.last is None:
            return shape, cost, "", None
        self._since_verify = 0
        last = self.tracker.last
        found = self.detector.detect_in_roi(None, last.center, last.size, last.roll_deg, gray=gray)
        if found is None:
            self._misses += 1
            reason = "the detector no longer finds a face where the track is" if self._misses >= 2 else ""
            return shape, cost, reason, None
        self._misses = 0
        s2, c2, r2, _ = self._fit(grayf, found, image_shape, gray)
        if not r2 and math.isfinite(c2) and (not math.isfinite(cost) or c2 < 0.8 * cost):
            return s2, c2, "", found
        return shape, cost, "", None

    def _detect(self, gray):
        return self.tracker.update(gray)

    def track_fit_solve(self, frame, continuous=True, dt=None):
        """Stages 1-4 for one :class:`Frame` (or RGB image); returns a :class:`LiveResult` without mesh."""
        from aam.detection import as_gray_uint8

        if not isinstance(frame, Frame):
            frame = Frame(0, "image", np.asarray(frame), time.perf_counter())
        img = frame.image
        res = LiveResult(frame.index, frame.name, img, t_capture=frame.t_capture)
        res.timings["decode"] = frame.decode_ms
        t0 = time.perf_counter()
        gray = as_gray_uint8(img)
        grayf = gray.astype(np.float32)
        grayf *= np.float32(1.0 / 255.0)
        if not (continuous and self.tracking) or frame.cut:
            self.forget_track()
        t_det = t_fit = 0.0
        shape, reason, cost = None, "", float("nan")
        if self._prev is not None:
            res.tracked = True
            res.initial_shape = self._prev
            t1 = time.perf_counter()
            t_det += t1 - t0
            shape, cost, reason, _ = self._fit(grayf, self._prev, img.shape, gray)
            t_fit += time.perf_counter() - t1
            t0 = time.perf_counter()
            if not reason:
                shape, cost, reason, det = self._verify(gray, grayf, img.shape, shape, cost)
                if det is not None:
                    res.detection, res.tracked = det, False
        if shape is None or reason:
            lost = reason
            det = self._detect(gray)
            t1 = time.perf_counter()
            t_det += t1 - t0
            res.detection = det
            if det is None:
                shape, reason = None, lost or "no face detected"
            else:
                shape, cost, reason, res.initial_shape = self._fit(grayf, det, img.shape, gray)
                t_fit += time.perf_counter() - t1
                self._since_verify = self._misses = 0
                if reason and lost:
                    reason = f"{lost}; after re-detection: {reason}"
        else:
            t_det += time.perf_counter() - t0
        res.timings["detect_track"] = t_det * 1e3
        res.timings["fit"] = t_fit * 1e3
        res.cost = cost
        t0 = time.perf_counter()
        if shape is not None and not reason:
            res.shape = shape
            self._costs.append(cost)
            self._prev = shape if (continuous and self.tracking) else None
            self.tracker.update_from_shape(shape)
            res.weights = self.solver.solve(shape, dt=dt)
        else:
            res.lost_reason = reason
            self._prev = None
        res.timings["solve"] = (time.perf_counter() - t0) * 1e3
        return res

    def update_mesh(self, res):
        """Stage 5: fill ``res.vertices``, ``normals``, ``curvature`` from its weights (in place)."""
        t0 = time.perf_counter()
        if self.head is not None and res.weights is not None:
            v = self.head.blend(res.weights.actions)
            n = self._estimator.normals(v)
            res.vertices, res.normals = v, n
            res.curvature = self._estimator.curvature(v, n, smooth=self.curvature_smooth)
        res.timings["mesh"] = (time.perf_counter() - t0) * 1e3
        res.t_done = time.perf_counter()
        return res

    def process(self, frame, continuous=True, dt=None):
        """All stages for one frame (a :class:`Frame` or an RGB uint8 image); returns a :class:`LiveResult`."""
        return self.update_mesh(self.track_fit_solve(frame, continuous=continuous, dt=dt))

    # ---------------------------------------------------------------- streams

    def run(self, source, on_result=None, max_frames=None, threaded=True, drop_frames=None, queue_size=2,
            stop_event=None, stats=None, realtime=False):
        """Run ``source`` through the pipeline until it ends, ``max_frames``, or :meth:`stop`.

        Parameters
        ----------
        source : anything :func:`open_source` accepts
        on_result : callable(LiveResult), optional
            Called in the calling thread for every result, in order (render or hand to a GUI here).
        max_frames : int, optional
        threaded : bool
            Decode, detect/fit/solve and mesh in separate threads (see the module docstring).
        drop_frames : bool, optional
            Drop the oldest queued frame when a stage falls behind. Default: True for live
            sources (cameras), False for files.
        queue_size : int
            Capacity of each queue between stages.
        stop_event : threading.Event, optional
            Another way to stop the run (besides :meth:`stop`).
        stats : RunStats, optional
            Filled as the run goes (a GUI reads it while it runs); a new one by default.
        realtime : bool
            Read files no faster than their frame rate (``source.fps``, else 30 per second), as a
            camera delivers them: a preview plays a video at its speed instead of as fast as the
            stages allow. Cameras are paced by themselves.

        Returns
        -------
        RunStats

        Raises
        ------
        SourceError
            The source cannot be opened.
        Exception
            Whatever a stage or ``on_result`` raised (the run is stopped first).
        """
        src = open_source(source)
        stats = stats if stats is not None else RunStats()
        drop = src.live if drop_frames is None else bool(drop_frames)
        continuous = src.continuous
        self._stop.clear()
        external = stop_event

        class _Stop:
            def is_set(_self):
                return self._stop.is_set() or (external is not None and external.is_set())

            def set(_self):
                self._stop.set()

        stop = _Stop()
        self.reset()
        self._running = True
        try:
            src.open()
            dt_default = 1.0 / (src.fps or 30.0)
            pace = dt_default if (realtime and not src.live) else None
            stats._t_first = time.perf_counter()
            if not threaded:
                self._run_sequential(src, on_result, max_frames, stop, stats, continuous, dt_default, pace)
            else:
                self._run_threaded(src, on_result, max_frames, stop, stats, continuous, dt_default, drop,
                                   max(int(queue_size), 1), pace)
        finally:
            self._running = False
            src.close()
        return stats

    def _dt(self, frame, dt_default, live):
        if not live:
            return dt_default
        t = frame.t_capture
        dt = dt_default if self._last_t is None else max(t - self._last_t, 1e-3)
        self._last_t = t
        return dt

    def _finish(self, res, on_result, stats):
        if on_result is not None:
            on_result(res)
        res.t_done = time.perf_counter()
        stats.add(res)

    @staticmethod
    def _pacer(pace, stop):
        """A function sleeping until the next frame is due (no-op without ``pace`` seconds)."""
        if not pace:
            return lambda: None
        due = [time.perf_counter()]

        def wait():
            due[0] += pace
            now = time.perf_counter()
            if due[0] < now - pace:      # fell behind by more than a frame: do not try to catch up
                due[0] = now
            while not stop.is_set() and time.perf_counter() < due[0]:
                time.sleep(min(0.01, max(due[0] - time.perf_counter(), 0.0)))
        return wait

    @staticmethod
    def _read_frames(src, max_frames, stats, wait, stop=None):
        """Frames of ``src`` until it ends, ``max_frames`` or ``stop``, paced by ``wait``; counts them."""
        while (stop is None or not stop.is_set()) and (max_frames is None or stats.frames_in < max_frames):
            if stats.frames_in:
                wait()
            fr = src.read()
            if fr is None:
                return
            stats.frames_in += 1
            yield fr

    def _run_sequential(self, src, on_result, max_frames, stop, stats, continuous, dt_default, pace=None):
        for fr in self._read_frames(src, max_frames, stats, self._pacer(pace, stop), stop):
            res = self.process(fr, continuous=continuous, dt=self._dt(fr, dt_default, src.live))
            self._finish(res, on_result, stats)

    def _run_threaded(self, src, on_result, max_frames, stop, stats, continuous, dt_default, drop, qsize, pace=None):
        q_frames, q_mesh, q_out = (queue.Queue(maxsize=qsize) for _ in range(3))
        errors = []

        def guard(fn):
            def body():
                try:
                    fn()
                except _Stopped:
                    pass
                except BaseException as e:  # noqa: BLE001 - re-raised by run() in the caller's thread
                    errors.append(e)
                    stop.set()
            return body

        wait = self._pacer(pace, stop)

        def capture():
            try:
                # no stop check here: _put raises _Stopped, and the end marker still goes out
                for fr in self._read_frames(src, max_frames, stats, wait):
                    _put(q_frames, fr, stop, drop, stats)
            finally:
                _put_end(q_frames)

        def stage(q_in, work, q_out):
            """A worker loop: take from ``q_in``, apply ``work``, pass on; always pass the end marker on."""
            def loop():
                try:
                    while True:
                        item = _get(q_in, stop)
                        if item is _END:
                            break
                        _put(q_out, work(item), stop, drop, stats)
                finally:
                    _put_end(q_out)
            return loop

        fit_solve = stage(q_frames, lambda fr: self.track_fit_solve(
            fr, continuous=continuous, dt=self._dt(fr, dt_default, src.live)), q_mesh)
        fit_solve.__name__ = "fit_solve"
        mesh = stage(q_mesh, self.update_mesh, q_out)
        mesh.__name__ = "mesh"

        def _put_end(q):
            # the end marker must get through even when the queue is full and the run is stopping
            while True:
                try:
                    q.put(_END, timeout=0.05)
                    return
                except queue.Full:
                    if stop.is_set():
                        try:
                            q.get_nowait()
                        except queue.Empty:
                            pass

        threads = [threading.Thread(target=guard(f), name=f"live-{f.__name__}", daemon=True)
                   for f in (capture, fit_solve, mesh)]
        for t in threads:
            t.start()
        try:
            while True:
                try:
                    res = q_out.get(timeout=0.05)
                except queue.Empty:
                    if stop.is_set() and not any(t.is_alive() for t in threads):
                        break
                    continue
                if res is _END:
                    break
                if stop.is_set():
                    continue  # drain: results after a stop are not shown
                self._finish(res, on_result, stats)
        except BaseException:
            stop.set()
            raise
        finally:
            stop.set() if errors else None
            for t in threads:
                t.join(timeout=5.0)
        if errors:
            raise errors[0]
