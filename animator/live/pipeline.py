"""Live animation pipeline: frames -> detect/track -> fit -> solve -> blended head mesh.

No Qt here: :class:`animator.ui.live_dock.LiveDock` runs this in a worker thread, scripts and
benchmarks call it directly.

Frames come from :func:`animator.live.sources.open_source` (camera index, video file, image
folder or file, frames in memory).

Per frame
---------
Stages 1-4 are one call of :meth:`animator.face_pipeline.FacePipeline.process` (detect or track,
place, fit, judge, solve; its tracking state, fit judging and verification live there), with
``continuous`` set by the source (videos and cameras carry the track over, folders do not).
Stage 5 blends the head ``M0 + sum b_i M_i`` and recomputes normals and curvature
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

Fitting only what is shown (``demand``)
---------------------------------------
A consumer slower than the pipeline (a GUI showing 30 results a second of a 60 fps video)
would otherwise get results it never shows, each fitted at full cost on a CPU it shares with
the consumer.  With a :class:`Demand` the detect/fit/solve stage starts a frame only with a
credit, and then takes the *newest* captured frame.  The consumer gives a credit back
(:meth:`Demand.grant`) when it takes a result to show (so the next one is fitted meanwhile) or
discards one.  Capture still reads (and decodes) every frame in real time; the frames the fit
stage skips are counted as dropped.
"""

from __future__ import annotations

import dataclasses
import queue
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from aam.errors import ModelError
from animator.face_pipeline import FaceResult
from animator.live.sources import Frame, open_source

#: stages timed per frame, in order (``render`` is added by a GL consumer)
STAGES = ("decode", "detect_track", "fit", "solve", "mesh")


# ============================================================================ results


@dataclass
class LiveResult(FaceResult):
    """What the live pipeline made of one frame: a :class:`~animator.face_pipeline.FaceResult`
    (detection, start and fitted shapes, cost, accepted and why, weights, pose, timings) plus the
    blended head.

    Attributes
    ----------
    vertices, normals : (V, 3) or None; curvature : (V,) or None
        The blended head mesh (None without an accepted face or without a head).
    t_done : float
        ``time.perf_counter()`` when the result was complete.
    """

    vertices: np.ndarray = None
    normals: np.ndarray = None
    curvature: np.ndarray = None
    t_done: float = 0.0

    @property
    def latency_ms(self):
        """Capture to completion, milliseconds."""
        return (self.t_done - self.t_capture) * 1e3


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


class Demand:
    """How many more results a consumer is ready for: the fit stage starts a frame only with a credit.

    Thread-safe.  Each frame the fit stage starts takes one credit (:meth:`take`); the consumer
    gives one back for every result it takes or discards (:meth:`grant`).  A credit lost on the
    way cannot stall the run: after ``max_wait_s`` without one the stage fits the newest frame
    anyway.

    Parameters
    ----------
    credits : int
        Results fitted ahead of the consumer at most; 1 (a consumer that grants when it takes a
        result) fits the next frame while the consumer shows the last.
    max_wait_s : float
        Longest wait for a credit before fitting anyway.

    Attributes
    ----------
    waits : int
        Times :meth:`take` had to wait for a credit (the consumer was the slower side).
    """

    def __init__(self, credits: int = 1, max_wait_s: float = 0.25):
        if int(credits) < 1:
            raise ValueError(f"credits must be at least 1, got {credits!r}")
        self.credits = int(credits)
        self.max_wait_s = float(max_wait_s)
        self._available = int(credits)
        self._cond = threading.Condition()
        self._listeners = []
        self.waits = 0

    def add_listener(self, fn) -> None:
        """Call ``fn()`` after every :meth:`grant` (e.g. to pass the credit on to a worker process)."""
        self._listeners.append(fn)

    def remove_listener(self, fn) -> None:
        """Stop calling ``fn`` (added with :meth:`add_listener`); nothing happens when it is not there."""
        if fn in self._listeners:
            self._listeners.remove(fn)

    def grant(self, n: int = 1) -> None:
        """The consumer is done with ``n`` results (shown or discarded): the stage may start ``n`` more."""
        with self._cond:
            self._available = min(self._available + int(n), self.credits)
            self._cond.notify_all()
        for fn in list(self._listeners):
            fn()

    def take(self, stop=None) -> bool:
        """Wait for a credit and take it; False when ``stop`` (an Event-like object) was set meanwhile.

        Returns True without a credit after :attr:`max_wait_s` (see the class docstring).
        """
        deadline = time.monotonic() + self.max_wait_s
        with self._cond:
            if self._available <= 0:
                self.waits += 1
            while self._available <= 0:
                if stop is not None and stop.is_set():
                    return False
                left = deadline - time.monotonic()
                if left <= 0.0:
                    return True
                self._cond.wait(min(left, 0.05))
            self._available -= 1
            return True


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
    """The stage runner around a :class:`animator.face_pipeline.FacePipeline`: frames ->
    detect/track/fit/judge/solve (the face pipeline) -> blended head mesh, sequentially or in threads.

    Parameters
    ----------
    model : aam.model.AAM, optional
        Needed unless ``face`` is given.
    solver : animator.solve.solver.WeightSolver or PoseAwareSolver, optional
        Default: :class:`~animator.solve.solver.WeightSolver` on
        :meth:`ExpressionDatabase.from_head(head) <animator.solve.expression_db.ExpressionDatabase.from_head>`.
    head : animator.rig.head.HeadMesh, optional
        The head to drive (default :func:`animator.rig.head.default_head`); ``False`` for none
        (weights only, no mesh stage).
    curvature_smooth : int
        One-ring smoothing passes of the per-vertex curvature (the renderer's default is 2).
    face : animator.face_pipeline.FacePipeline, optional
        The per-frame component to run (its model and solver are used); when omitted one is made
        from ``model``, ``solver`` and ``face_kwargs``.
    **face_kwargs
        :class:`~animator.face_pipeline.FacePipeline` settings: ``detector``, ``fitter``
        (default ``"quickest"``: the model's cascade when it has one, else the fast AAM fitter), ``max_iters`` (10), ``tracking`` (True), ``start_scales``,
        ``face_choice``, ``stop_at_first``, ``placement_calibration``, the judging thresholds
        (``max_cost_ratio``, ``max_shape_distance``, ``min_eye_px``, ``min_texture``,
        ``verify_every``), ``calibrate_first``.
    """

    def __init__(self, model=None, solver=None, head=None, curvature_smooth=2, face=None, **face_kwargs):
        from animator.face_pipeline import FacePipeline

        if face is not None:
            if face_kwargs or solver is not None or (model is not None and model is not face.model):
                raise ModelError("pass either a FacePipeline or its settings, not both")
            model, solver = face.model, face.solver
        if model is None:
            raise ModelError("a model (or a FacePipeline) is needed")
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
        self.face = face if face is not None else FacePipeline(model, solver=solver, **face_kwargs)
        self.model = model
        self.template = model.template
        self.curvature_smooth = int(curvature_smooth)
        self._estimator = None
        if self.head is not None:
            from animator.rig.curvature import MeshCurvature
            self._estimator = MeshCurvature(self.head.faces, self.head.n_vertices)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._last_t = None
        self._last_index = None

    # the face pipeline's parts, for callers that configure or inspect them
    solver = property(lambda self: self.face.solver)
    detector = property(lambda self: self.face.detector)
    tracker = property(lambda self: self.face.tracker)
    start_scales = property(lambda self: self.face.start_scales)

    # ---------------------------------------------------------------- state

    def reset(self):
        """Forget the track, the cost history and the smoothing state (a new video)."""
        self.face.reset()
        self._last_t = None
        self._last_index = None

    def forget_track(self):
        """Next frame starts from a detection."""
        self.face.forget_track()

    def stop(self):
        """Ask a running :meth:`run` to finish (thread-safe); it returns soon after."""
        self._stop.set()

    @property
    def running(self):
        return getattr(self, "_running", False)

    # ---------------------------------------------------------------- one frame

    def track_fit_solve(self, frame, continuous=True, dt=None, face_box=None):
        """The face pipeline's stages for one :class:`Frame` (or RGB image); returns a
        :class:`LiveResult` without mesh. ``face_box`` (x, y, width, height): fit the detected
        face overlapping it (:meth:`~animator.face_pipeline.FacePipeline.process`)."""
        if not isinstance(frame, Frame):
            frame = Frame(0, "image", np.asarray(frame), time.perf_counter())
        res = self.face.process(frame, continuous=continuous, dt=dt, face_box=face_box)
        return LiveResult(**{f.name: getattr(res, f.name) for f in dataclasses.fields(FaceResult)})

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

    def process(self, frame, continuous=True, dt=None, face_box=None):
        """All stages for one frame (a :class:`Frame` or an RGB uint8 image); returns a
        :class:`LiveResult`. ``face_box``: see :meth:`track_fit_solve`."""
        return self.update_mesh(self.track_fit_solve(frame, continuous=continuous, dt=dt, face_box=face_box))

    # ---------------------------------------------------------------- streams

    def run(self, source, on_result=None, max_frames=None, threaded=True, drop_frames=None, queue_size=2,
            stop_event=None, stats=None, realtime=False, demand=None):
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
        demand : Demand, optional
            Fit a frame only while the consumer has room for its result, and then the newest
            frame (see the module docstring); threaded runs only (a sequential run fits every
            frame it reads).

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
                                   max(int(queue_size), 1), pace, demand)
        finally:
            self._running = False
            src.close()
        return stats

    def _dt(self, frame, dt_default, live):
        if not live:
            # a file's clock is its frame index: frames skipped in between (dropped, or not
            # fitted for want of demand) count, a loop back to the start does not
            last, self._last_index = self._last_index, frame.index
            gap = frame.index - last if last is not None and not frame.cut else 1
            return dt_default * max(gap, 1)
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

    def _run_threaded(self, src, on_result, max_frames, stop, stats, continuous, dt_default, drop, qsize, pace=None,
                      demand=None):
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

        # with demand at most its credits are in flight, so only capture drops frames
        drop_fitted = drop and demand is None

        def stage(q_in, work, q_out):
            """A worker loop: take from ``q_in``, apply ``work``, pass on; always pass the end marker on."""
            def loop():
                try:
                    while True:
                        item = _get(q_in, stop)
                        if item is _END:
                            break
                        _put(q_out, work(item), stop, drop_fitted, stats)
                finally:
                    _put_end(q_out)
            return loop

        def newest_on_demand():
            """The newest captured frame once the consumer has room (``demand``), the older ones dropped."""
            if not demand.take(stop):
                raise _Stopped
            item = _get(q_frames, stop)
            while item is not _END:
                try:
                    newer = q_frames.get_nowait()
                except queue.Empty:
                    break
                with stats._lock:
                    stats.frames_dropped += 1
                item = newer
            return item

        def fit_one(fr):
            return self.track_fit_solve(fr, continuous=continuous, dt=self._dt(fr, dt_default, src.live))

        def fit_solve():
            if demand is None:
                return stage(q_frames, fit_one, q_mesh)()
            try:
                while True:
                    item = newest_on_demand()
                    if item is _END:
                        break
                    _put(q_mesh, fit_one(item), stop, False, stats)
            finally:
                _put_end(q_mesh)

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
