"""The live pipeline in a child process: capture -> track -> fit -> solve -> mesh there, results here.

Why a process: CPython runs one thread's Python code at a time (the GIL). In one process the
renderer (``HeadView`` in the GUI thread, or an offscreen :class:`~animator.render.renderer.HeadRenderer`)
and the fitting threads of :class:`~animator.live.pipeline.LivePipeline` take turns instead of
using both cores. :class:`ProcessPipeline` runs :meth:`LivePipeline.run` (threaded) in a spawned
child with its own interpreter; the calling thread only receives the results and renders them.

Nothing is pickled. The model travels as an ``.aam`` file (:func:`aam.model_io.save_aam`), a head
other than the default one as a head ``.npz`` (:func:`animator.rig.head.save_head`), the source and
the settings as JSON. Each result comes back as a JSON header over a pipe plus its arrays (frame,
shapes, weights, mesh) in one slot of a shared-memory ring; the parent copies them out and
acknowledges, which frees the slot. The child recreates the ring when a bigger frame arrives.

Errors raised in the child (a camera that cannot be opened, an exception in a stage) are raised
again by :meth:`ProcessPipeline.run` in the caller, with the same type for the workbench's own
errors and Python's built-in ones, and the child's traceback as a note.
"""

from __future__ import annotations

import builtins
import json
import os
import queue
import shutil
import struct
import subprocess
import sys
import tempfile
import threading
import time
import traceback

import numpy as np

from aam import errors as aam_errors

from animator.live.pipeline import Demand, LiveResult, RunStats
from animator.live.sources import CameraSource, FolderSource, SourceError, VideoSource, open_source

#: result slots in flight between the child and the parent
RING_SLOTS = 4

_RESULT_ARRAYS = ("image", "fitted_shape", "initial_shape", "vertices", "normals", "curvature")
_HEADER = struct.Struct("<I")  # each message: its length, then that many bytes
MAX_MESSAGE = 1 << 24


def write_message(stream, payload: bytes):
    """Write one length-prefixed message (bytes) to a binary stream and flush it."""
    stream.write(_HEADER.pack(len(payload)) + payload)
    stream.flush()


def _read_exact(stream, n):
    # a raw (unbuffered) pipe returns what has arrived; loop until n bytes or the end
    out = b""
    while len(out) < n:
        chunk = stream.read(n - len(out))
        if not chunk:
            break
        out += chunk
    return out


def read_message(stream):
    """Read one length-prefixed message from a binary stream; None at the end of the stream."""
    head = _read_exact(stream, _HEADER.size)
    if len(head) < _HEADER.size:
        return None
    (n,) = _HEADER.unpack(head)
    if n > MAX_MESSAGE:
        raise OSError(f"live worker message of {n} bytes (at most {MAX_MESSAGE})")
    body = _read_exact(stream, n)
    return body if len(body) == n else None
_WEIGHT_ARRAYS = ("actions", "weights", "raw")


def source_spec(source, loop=False):
    """A JSON-able description of ``source`` from which the child process opens the same source.

    Raises
    ------
    SourceError
        For sources that live in this process's memory (frames from a generator).
    """
    src = open_source(source, loop=loop)
    if isinstance(src, CameraSource):
        return {"camera": src.index, "width": src.width, "height": src.height}
    if isinstance(src, VideoSource):
        return {"video": src.path, "loop": src.loop}
    if isinstance(src, FolderSource):
        return {"folder": list(src.paths), "loop": src.loop, "fps": src.fps}
    raise SourceError(f"{getattr(src, 'description', type(src).__name__)}: frames held in memory cannot be "
                      "read by a worker process; run a LivePipeline in this process instead")


def _open_spec(spec):
    if "camera" in spec:
        return CameraSource(spec["camera"], spec.get("width"), spec.get("height"))
    if "video" in spec:
        return VideoSource(spec["video"], loop=spec.get("loop", False))
    return FolderSource(spec["folder"], loop=spec.get("loop", False), fps=spec.get("fps"))


# ============================================================================ child


def _pack(res):
    """``(fields, [(name, array)])`` of a :class:`LiveResult` (arrays go to shared memory)."""
    det = res.detection
    fields = {"index": res.index, "name": res.name, "tracked": bool(res.tracked), "accepted": bool(res.accepted),
              "reason": res.reason, "n_faces": int(res.n_faces), "cost": None if not np.isfinite(res.cost) else float(res.cost), "timings": res.timings,
              "t_capture": res.t_capture, "t_done": res.t_done,
              "detection": None if det is None else {"center": [float(c) for c in det.center], "size": float(det.size),
                                                     "roll_deg": float(det.roll_deg), "neighbours": int(det.neighbours),
                                                     "score": float(det.score), "bin_deg": float(det.bin_deg),
                                                     "source": det.source},
              "residual": None if res.weights is None else float(res.weights.residual)}
    arrays = [(k, getattr(res, k)) for k in _RESULT_ARRAYS if getattr(res, k) is not None]
    if res.weights is not None:
        arrays += [("w_" + k, getattr(res.weights, k)) for k in _WEIGHT_ARRAYS]
    if res.pose is not None:
        arrays += [("pose_" + k, v) for k, v in res.pose.items()]
    return fields, [(k, np.ascontiguousarray(a)) for k, a in arrays]


class _Ring:
    """The child's shared-memory slots; a slot is written only after the parent freed it."""

    def __init__(self, send, n_slots):
        self.send_message, self.n_slots = send, n_slots
        self.shm, self.slot_bytes, self.seq = None, 0, 0
        self.free = threading.Semaphore(n_slots)

    def _grow(self, nbytes, stop):
        from multiprocessing import shared_memory

        for _ in range(self.n_slots):  # every slot of the old ring must be back first
            while not self.free.acquire(timeout=0.05):
                if stop.is_set():
                    return False
        self.close()
        self.slot_bytes = (int(nbytes * 1.25) + 4096) // 8 * 8  # room for a larger frame; slots 8-aligned
        self.shm = shared_memory.SharedMemory(create=True, size=self.n_slots * self.slot_bytes)
        self.send_message(json.dumps({"kind": "ring", "name": self.shm.name, "slots": self.n_slots,
                                         "slot_bytes": self.slot_bytes}).encode())
        self.seq = 0
        for _ in range(self.n_slots):
            self.free.release()
        return True

    def send(self, res, stop, counters):
        fields, arrays = _pack(res)
        nbytes = sum(a.nbytes + 8 for _, a in arrays)  # each array starts 8-byte aligned
        if nbytes > self.slot_bytes and not self._grow(nbytes, stop):
            return
        while not self.free.acquire(timeout=0.05):
            if stop.is_set():
                return
        slot = self.seq % self.n_slots
        self.seq += 1
        base = slot * self.slot_bytes
        layout, off = [], 0
        for name, a in arrays:
            np.frombuffer(self.shm.buf, dtype=a.dtype, count=a.size, offset=base + off)[:] = a.ravel()
            layout.append([name, a.dtype.str, list(a.shape), off])
            off = (off + a.nbytes + 7) // 8 * 8
        self.send_message(json.dumps({"kind": "result", "slot": slot, "fields": fields, "arrays": layout,
                                         **counters()}).encode())

    def close(self):
        if self.shm is not None:
            self.shm.close()
            try:
                self.shm.unlink()
            except FileNotFoundError:
                pass
            self.shm = None


def _child_main(config_json, inbox, outbox):
    """The worker: run the configured pipeline, results to ``outbox``, acknowledgements from ``inbox``."""
    stop = threading.Event()
    lock = threading.Lock()

    def send(payload):
        with lock:
            write_message(outbox, payload)

    ring = _Ring(send, RING_SLOTS)

    cfg_run = json.loads(config_json).get("run", {})
    demand = Demand(cfg_run["demand"]) if cfg_run.get("demand") else None

    def control():
        # acknowledgements free slots, "want" passes on a credit of the parent's Demand;
        # "stop", or the parent going away, ends the run
        try:
            while True:
                msg = read_message(inbox)
                if msg == b"ack":
                    ring.free.release()
                elif msg == b"want":
                    if demand is not None:
                        demand.grant()
                else:
                    break
        except (OSError, ValueError):
            pass
        stop.set()

    threading.Thread(target=control, name="live-control", daemon=True).start()
    try:
        cfg = json.loads(config_json)
        from aam.detection import RotationInvariantDetector
        from aam.model_io import load_aam

        from animator.rig.head import default_head, load_head
        from animator.live.pipeline import LivePipeline

        model = load_aam(cfg["model_path"])
        head = cfg["head"]  # "default", False (no head) or the path of a saved head
        if head == "default":
            head = default_head()
        elif head is not False:
            head = load_head(head)
        from animator.face_pipeline import FacePipeline
        from animator.solve.expression_db import ExpressionDatabase
        from animator.solve.solver import WeightSolver

        # the same per-frame component as in this process: the configured FacePipeline, run by
        # the stage runner that adds the mesh
        if cfg.get("db_path"):  # the performer's own database (a file beside the model), validated on load
            from animator.solve.project_db import performer_solver
            solver = performer_solver(ExpressionDatabase.load(cfg["db_path"]), model=model, path=cfg["db_path"],
                                      **(cfg.get("solver") or {}))
        else:
            solver = WeightSolver(ExpressionDatabase.from_head(head if head else default_head()), **(cfg.get("solver") or {}))
        if cfg.get("neutral") is not None:  # "Set neutral": the user's own neutral face
            solver.calibrate_neutral(np.asarray(cfg["neutral"], dtype=np.float64))
        face_cfg = dict(cfg["pipeline"])
        curvature_smooth = face_cfg.pop("curvature_smooth", 2)
        face = FacePipeline(model, solver=solver, detector=RotationInvariantDetector(**cfg["detector"]), **face_cfg)
        pipe = LivePipeline(head=head, face=face, curvature_smooth=curvature_smooth)
        stats = RunStats()

        def counters():
            return {"frames_in": stats.frames_in, "frames_dropped": stats.frames_dropped, "t_first": stats._t_first}

        cpu0 = time.process_time()
        run_kwargs = {k: v for k, v in cfg["run"].items() if k != "demand"}
        pipe.run(_open_spec(cfg["source"]), on_result=lambda res: ring.send(res, stop, counters), threaded=True,
                 stop_event=stop, stats=stats, demand=demand, **run_kwargs)
        send(json.dumps({"kind": "end", "cpu_s": time.process_time() - cpu0, **counters()}).encode())
    except BaseException as e:  # noqa: BLE001 - everything goes back to the parent, which raises it
        try:
            send(json.dumps({"kind": "error", "type": type(e).__name__, "message": str(e),
                             "traceback": traceback.format_exc()}).encode())
        except (OSError, ValueError):
            pass
    finally:
        # the parent may still be copying the last slots: wait for its acknowledgements, briefly
        deadline, freed = time.monotonic() + 2.0, 0
        while ring.shm is not None and freed < RING_SLOTS and time.monotonic() < deadline:
            freed += ring.free.acquire(timeout=0.05)
        ring.close()


def _worker():
    """``python -m animator.live.worker``: the config, then acknowledgements, on stdin; messages on stdout."""
    # the protocol owns the real stdout; anything a library prints goes to stderr instead
    outbox = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    # stdin read unbuffered: the control thread may still be blocked reading it when the run ends,
    # and a daemon thread inside sys.stdin.buffer's lock at exit is a "Fatal Python error:
    # _enter_buffered_busy" (a raw FileIO has no such lock)
    inbox = os.fdopen(os.dup(0), "rb", buffering=0)
    config = read_message(inbox)
    if config is not None:
        _child_main(config.decode("utf-8"), inbox, outbox)


# ============================================================================ parent


def _remove_orphaned_ring(name, wait_s=1.0):
    """Make sure a dead worker's ring goes: its resource tracker normally removes it, else here."""
    from multiprocessing import resource_tracker, shared_memory

    deadline = time.monotonic() + wait_s
    while True:
        try:
            shm = shared_memory.SharedMemory(name=name)  # registers it with this process's tracker
        except FileNotFoundError:
            return
        if time.monotonic() > deadline:
            shm.close()
            shm.unlink()                                  # ... and this unregisters it again
            return
        resource_tracker.unregister(shm._name, "shared_memory")
        shm.close()
        time.sleep(0.05)


def _rebuild_error(msg):
    """The child's exception as an exception of the same type where it is one of ours or a builtin."""
    name, text = msg.get("type", "RuntimeError"), msg.get("message", "")
    cls = getattr(aam_errors, name, None) or (SourceError if name == "SourceError" else None)
    if cls is None:
        cls = getattr(builtins, name, None)
    if not (isinstance(cls, type) and issubclass(cls, Exception)):
        cls, text = RuntimeError, f"{name}: {text}"
    try:
        err = cls(text)
    except Exception:  # noqa: BLE001 - an exception type with another constructor
        err = RuntimeError(f"{name}: {text}")
    if msg.get("traceback"):
        err.add_note("in the live worker process:\n" + msg["traceback"])
    return err


class ProcessPipeline:
    """:class:`~animator.live.pipeline.LivePipeline` run in a worker process (see the module docstring).

    Parameters
    ----------
    model : aam.model.AAM
    head : animator.rig.head.HeadMesh, optional
        The head to drive; default :func:`animator.rig.head.default_head`; ``False`` for none.
    model_path : str, optional
        An ``.aam`` file holding ``model`` (saves writing a temporary copy).
    detector : dict, optional
        Keyword arguments of :class:`aam.detection.RotationInvariantDetector` (default: rolls up
        to +-90 degrees, as :class:`LivePipeline`).
    solver : dict, optional
        Keyword arguments of :class:`animator.solve.solver.WeightSolver` (smoothing, gains, clamp ...);
        default: LivePipeline's default solver.
    db_path : str, optional
        An expression database file (the performer's, :mod:`animator.solve.project_db`) the
        worker loads and solves against; default: the head rig's database.
    neutral : (N, 2) array, optional
        The user's neutral face (:meth:`~animator.solve.solver.WeightSolver.calibrate_neutral`).
    **pipeline_kwargs
        JSON-able settings of the worker's :class:`animator.face_pipeline.FacePipeline`
        (``fitter``, ``max_iters``, ``start_scales``, ``face_choice``, ``placement_calibration``,
        the judging thresholds ...) and ``curvature_smooth`` of its :class:`LivePipeline`.
    """

    def __init__(self, model, head=None, model_path=None, detector=None, solver=None, db_path=None, neutral=None,
                 **pipeline_kwargs):
        self.model, self.head, self.model_path = model, head, model_path
        self.db_path = os.fspath(db_path) if db_path is not None else None
        self.neutral = None if neutral is None else np.asarray(neutral, dtype=np.float64).tolist()
        self.detector_kwargs = dict(detector or {"max_roll_deg": 90})
        self.solver_kwargs = solver
        self.pipeline_kwargs = pipeline_kwargs
        json.dumps([self.detector_kwargs, solver, pipeline_kwargs])  # fail here, not in the child
        self._stop = threading.Event()
        self._running = False
        self._send_lock = threading.Lock()
        self._stop_sent_to = None
        #: CPU seconds the worker spent in its last complete run (all its threads; start-up excluded)
        self.worker_cpu_s = None
        #: the worker (``subprocess.Popen``) while :meth:`run` runs, else None
        self.process = None
        #: name of the worker's current shared-memory ring (None before the first result)
        self.ring_name = None

    def stop(self):
        """Ask a running :meth:`run` to finish (thread-safe); it returns soon after."""
        self._stop.set()

    @property
    def running(self):
        return self._running

    def _files(self, tmp):
        from aam.model_io import save_aam

        from animator.rig.head import save_head
        model_path = self.model_path
        if model_path is None:
            model_path = os.path.join(tmp, "model.aam")
            save_aam(self.model, model_path)
        head = self.head
        if head is None:
            head = "default"
        elif head is not False:
            path = os.path.join(tmp, "head.npz")
            save_head(head, path)
            head = path
        return model_path, head

    def run(self, source, on_result=None, max_frames=None, threaded=True, drop_frames=None, queue_size=2,
            stop_event=None, stats=None, realtime=False, loop=False, start_timeout=120.0, demand=None):
        """Run ``source`` through the pipeline in a worker process; the same contract as
        :meth:`LivePipeline.run <animator.live.pipeline.LivePipeline.run>`.

        ``threaded`` is accepted for compatibility (the worker always runs threaded);
        ``start_timeout`` bounds the wait for the worker's first message (imports, model, head).
        ``demand`` (a :class:`~animator.live.pipeline.Demand`) paces the worker's fitting to the
        consumer: the worker holds a Demand with as many credits, and each :meth:`Demand.grant
        <animator.live.pipeline.Demand.grant>` here passes one credit on to it.

        Returns
        -------
        RunStats
            Filled here, from the results received (and the worker's frame counters).
        """
        from multiprocessing import resource_tracker, shared_memory

        spec = source_spec(source, loop=loop)
        stats = stats if stats is not None else RunStats()
        self._stop.clear()
        self._running = True
        tmp = tempfile.mkdtemp(prefix="aam-live-")
        shm, proc, stop_sent, slot_bytes, want = None, None, False, 0, None
        inbox = queue.Queue()
        try:
            model_path, head = self._files(tmp)
            cfg = {"model_path": model_path, "head": head, "detector": self.detector_kwargs,
                   "solver": self.solver_kwargs, "pipeline": self.pipeline_kwargs, "source": spec,
                   "db_path": self.db_path, "neutral": self.neutral,
                   "run": {"max_frames": max_frames, "drop_frames": drop_frames, "queue_size": queue_size,
                           "realtime": realtime, "demand": None if demand is None else demand.credits}}
            # a fresh interpreter (not multiprocessing: nothing is pickled, no __main__ re-import);
            # it inherits this environment, OPENBLAS_NUM_THREADS included (the command line sets
            # it to 1), so it computes what a LivePipeline here would
            env = dict(os.environ)
            root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # where `animator` is
            env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
            proc = subprocess.Popen([sys.executable, "-m", "animator.live.worker"], stdin=subprocess.PIPE,
                                    stdout=subprocess.PIPE, env=env)
            self.process = proc
            write_message(proc.stdin, json.dumps(cfg).encode())
            if demand is not None:
                def want(proc=proc):
                    self._send(proc, b"want")
                demand.add_listener(want)

            def reader():
                try:
                    while True:
                        msg = read_message(proc.stdout)
                        inbox.put(msg)
                        if msg is None:
                            return
                except (OSError, ValueError) as e:
                    inbox.put(e)

            threading.Thread(target=reader, name="live-reader", daemon=True).start()
            started = time.monotonic()
            got_any = False
            while True:
                if not stop_sent and (self._stop.is_set() or (stop_event is not None and stop_event.is_set())):
                    stop_sent = True
                    self._send(proc, b"stop")
                try:
                    raw = inbox.get(timeout=0.05)
                except queue.Empty:
                    if not got_any and time.monotonic() - started > start_timeout:
                        raise RuntimeError(f"the live worker process did not start within {start_timeout:.0f} s") from None
                    continue
                if raw is None or isinstance(raw, Exception):
                    proc.wait(5.0)
                    raise RuntimeError(f"the live worker process ended unexpectedly (exit code {proc.returncode})")
                got_any = True
                msg = json.loads(raw)
                kind = msg["kind"]
                if kind == "ring":
                    if shm is not None:
                        shm.close()
                    # the worker owns and unlinks the ring: attaching must not make this process's
                    # resource tracker unlink it (again) or warn about it at exit
                    shm = shared_memory.SharedMemory(name=msg["name"])
                    self.ring_name = msg["name"]
                    resource_tracker.unregister(shm._name, "shared_memory")
                    slot_bytes = msg["slot_bytes"]
                elif kind == "result":
                    res = self._result(msg, shm, slot_bytes)
                    self._send(proc, b"ack")
                    self._count(stats, msg)
                    if stop_sent:
                        continue  # results after a stop are not shown
                    if on_result is not None:
                        on_result(res)
                    res.t_done = time.perf_counter()
                    stats.add(res)
                elif kind == "end":
                    self._count(stats, msg)
                    self.worker_cpu_s = msg.get("cpu_s")
                    break
                elif kind == "error":
                    raise _rebuild_error(msg)
        finally:
            self._running = False
            self.process = None
            if want is not None:
                demand.remove_listener(want)
            if proc is not None:
                try:
                    proc.stdin.close()  # the worker's control thread sees the end and stops
                except OSError:
                    pass
                try:
                    proc.wait(5.0)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(2.0)
                proc.stdout.close()
            if shm is not None:
                shm.close()
                if proc is not None and proc.returncode != 0:
                    _remove_orphaned_ring(self.ring_name)
            shutil.rmtree(tmp, ignore_errors=True)
        return stats

    def _send(self, proc, payload):
        """One message to the worker; from the run's thread and (``want``) the consumer's, so locked.

        No credit is sent after ``stop`` or once the worker's input is closed: a late one is moot.
        """
        with self._send_lock:
            if payload == b"want":
                if self._stop_sent_to is proc:
                    return
                try:
                    write_message(proc.stdin, payload)
                except (OSError, ValueError):
                    pass          # the worker is gone or going: the run loop reports why
                return
            if payload == b"stop":
                self._stop_sent_to = proc
            write_message(proc.stdin, payload)

    @staticmethod
    def _count(stats, msg):
        with stats._lock:
            stats.frames_in = msg.get("frames_in", stats.frames_in)
            stats.frames_dropped = msg.get("frames_dropped", stats.frames_dropped)
            if stats._t_first is None and msg.get("t_first") is not None:
                # perf_counter is CLOCK_MONOTONIC, one clock for every process on the machine
                stats._t_first = msg["t_first"]

    @staticmethod
    def _result(msg, shm, slot_bytes):
        from aam.detection import Detection

        from animator.solve.solver import WeightResult
        f = msg["fields"]
        base = msg["slot"] * slot_bytes
        arrays = {}
        for name, dtype, shape, off in msg["arrays"]:
            dt = np.dtype(dtype)
            count = int(np.prod(shape, dtype=np.int64))
            arrays[name] = np.frombuffer(shm.buf, dtype=dt, count=count, offset=base + off).reshape(shape).copy()
        res = LiveResult(f["index"], f["name"], arrays.get("image"), tracked=f["tracked"], accepted=f["accepted"],
                         reason=f["reason"], n_faces=f["n_faces"], cost=float("nan") if f["cost"] is None else f["cost"],
                         timings=f["timings"], t_capture=f["t_capture"], t_done=f["t_done"])
        for k in _RESULT_ARRAYS[1:]:
            setattr(res, k, arrays.get(k))
        if f["detection"] is not None:
            d = f["detection"]
            res.detection = Detection(center=tuple(d["center"]), size=d["size"], roll_deg=d["roll_deg"],
                                      neighbours=d["neighbours"], score=d["score"], bin_deg=d["bin_deg"],
                                      source=d["source"])
        if "w_actions" in arrays:
            res.weights = WeightResult(arrays["w_actions"], arrays["w_weights"], arrays["w_raw"], f["residual"])
        if "pose_rotation" in arrays:
            res.pose = {k[len("pose_"):]: v for k, v in arrays.items() if k.startswith("pose_")}
        return res


if __name__ == "__main__":
    _worker()
