"""Batch jobs over image collections, in this process or on a Dask cluster (no Qt).

The ``annotate`` command, and ``fit`` / ``evaluate`` / ``animate`` with ``--workers`` or
``--scheduler``, are built here from three parts:

* **tasks** (:func:`fit_image_task`, :func:`evaluate_item_task`, :func:`animate_frame_task`):
  module-level functions a worker runs on one input. A task carries file paths and settings
  (plain data); the worker takes the model shipped to it once (:func:`labeler.cluster.shipped_model`),
  builds its :class:`~animator.face_pipeline.FacePipeline` once per settings
  (:func:`animator.face_pipeline.fit_pipeline` - the one per-frame component, never re-wired
  here) and returns lists, numbers and strings. An input a user can get wrong (unreadable image,
  bad annotation) comes back as ``{"error": message}``, reported for that file alone;
* **the runner** (:func:`labeler.cluster.run_tasks`): a sliding window of tasks, each result
  handed back as it completes;
* **the client's writers**: each result is written atomically (:mod:`aam.atomic`, the project's
  own saves) by the client only, then recorded in a :class:`Journal`, so a re-run skips what is
  done and unchanged (input path, size and modification time, the model's SHA-256 and the
  settings), and a client killed mid-run loses nothing written.

A finished output is written before its journal line: a crash between the two only makes the
next run redo (and rewrite identically) that one input; outputs are named by their input, so
nothing is ever written twice under two names.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
import sys
import time

import numpy as np

from aam.errors import ClusterError, ProjectError, WorkbenchError

from .cluster import open_client, run_tasks, ship_model
from .worker_state import shipped_model

JOURNAL_NAME = ".aam-workbench-journal.jsonl"
REVIEW_DIR = "review"
REVIEW_FILE = "review.json"
COCO_FILE = "annotations.coco.json"
ANNOTATE_FORMATS = ("project", "pts", "json", "coco")

_PIPELINES = {}  # (model digest, settings json) -> FacePipeline, per worker process
_SOLVERS = {}  # (model digest, solver settings json, width, height) -> (solver, head)


# ============================================================================ helpers


def settings_key(settings):
    """A short digest of a JSON-ready settings dict (what the journal compares)."""
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode("utf-8")).hexdigest()[:16]


def input_stamp(path):
    """``[size, mtime_ns]`` of a file (after symlinks), or None when it cannot be read."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return [int(st.st_size), int(st.st_mtime_ns)]


class Journal:
    """What a batch finished, one JSON line per input, appended as results are written.

    A line is ``{"input", "stamp", "model", "settings", "status", ...}``; the last line of an
    input wins. A torn last line (the client killed while writing it) is ignored, and that
    input is simply redone.

    Parameters
    ----------
    path : str
        The journal file (created when missing).
    sync_every : float
        Seconds between fsyncs of the journal (each output file itself is fsynced when written).
    """

    def __init__(self, path, sync_every=1.0):
        self.path = os.fspath(path)
        self._done = {}  # input -> (stamp tuple, model, settings, status) of the latest line
        self.torn = 0
        if os.path.isfile(self.path):
            with open(self.path, encoding="utf-8", errors="replace") as f:
                for line in f:
                    try:
                        e = json.loads(line)
                    except ValueError:
                        self.torn += 1
                        continue
                    if isinstance(e, dict) and isinstance(e.get("input"), str):
                        stamp = tuple(e["stamp"]) if isinstance(e.get("stamp"), list) else None
                        self._done[e["input"]] = (stamp, e.get("model"), e.get("settings"), e.get("status"))
        self._f = open(self.path, "a", encoding="utf-8")
        if self._f.tell() > 0:
            with open(self.path, "rb") as f:
                f.seek(-1, os.SEEK_END)
                torn_tail = f.read(1) != b"\n"
            if torn_tail:  # end the torn line, or the next entry would be glued to it
                self._f.write("\n")
        self._sync_every, self._last_sync = float(sync_every), time.monotonic()

    def finished(self, path, stamp, model, settings):
        """The status (``"ok"``/``"review"``) of an input finished with this stamp, model and settings, else None."""
        e = self._done.get(path)
        if e is None or stamp is None or e[0] != tuple(stamp) or e[1] != model or e[2] != settings:
            return None
        return e[3] if e[3] in ("ok", "review") else None

    def append(self, entry):
        """Record one finished input (a dict with at least ``input``); it reaches the file at :meth:`commit`.

        Call it only after the input's output file was written: a line lost with a killed client
        (not yet committed) makes the next run redo that input and rewrite the same file.
        """
        self._f.write(json.dumps(entry, allow_nan=False) + "\n")

    def commit(self):
        """Hand the lines appended so far to the file system (one write), fsyncing at most every ``sync_every`` s.

        :func:`labeler.cluster.run_tasks` calls it once per task (``after``), so a chunk of
        results costs one write, not one per input.
        """
        self._f.flush()
        now = time.monotonic()
        if now - self._last_sync >= self._sync_every:
            os.fsync(self._f.fileno())
            self._last_sync = now

    def close(self):
        """Flush and fsync the journal."""
        if not self._f.closed:
            self._f.flush()
            os.fsync(self._f.fileno())
            self._f.close()


class BatchProgress:
    """Counts done/failed/skipped and reports ``progress(done, total, message)`` with the throughput."""

    def __init__(self, total, progress=None):
        self.total, self.progress = int(total), progress
        self.done = self.failed = self.review = self.skipped = 0
        self.t0 = time.perf_counter()

    @property
    def processed(self):
        """Inputs run in this session (not skipped)."""
        return self.done + self.failed

    def rate(self):
        """Inputs processed per second so far."""
        dt = time.perf_counter() - self.t0
        return self.processed / dt if dt > 0 else 0.0

    def tick(self):
        """Report the current counts."""
        if self.progress is None:
            return
        finished = self.done + self.failed + self.skipped
        self.progress(finished, self.total,
                      f"{self.done} done ({self.review} to review), {self.failed} failed, {self.skipped} resumed, "
                      f"{self.total - finished} left, {self.rate():.1f}/s")


def _client_or_none(workers, scheduler):
    """``open_client`` for a cluster, or a context yielding None (run here)."""
    import contextlib

    if workers is None and not scheduler:
        return contextlib.nullcontext(None)
    return open_client(workers=workers, scheduler=scheduler)


def read_model_bytes(path):
    """The bytes of a ``.aam`` file (checked by parsing them once here), and the parsed model.

    Raises
    ------
    AAMFileError
        Missing, unreadable or not a valid model.
    """
    from aam.errors import AAMFileError
    from aam.model_io import load_aam_bytes

    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as e:
        raise AAMFileError(f"{path}: cannot read model file ({e.strerror or e})") from None
    return data, load_aam_bytes(data, name=os.fspath(path))


# ============================================================================ tasks (run on workers)


def _fit_pipeline_for(digest, overrides):
    """This worker's :func:`~animator.face_pipeline.fit_pipeline` for a model and these settings (built once)."""
    key = (digest, json.dumps(overrides, sort_keys=True))
    face = _PIPELINES.get(key)
    if face is None:
        from animator.face_pipeline import fit_pipeline

        kw = dict(overrides)
        if "start_scales" in kw:
            kw["start_scales"] = tuple(kw["start_scales"])
        face = _PIPELINES[key] = fit_pipeline(shipped_model(digest), **kw)
    return face


def fit_image_task(job):
    """Fit one image (the ``fit`` command's chain) and return plain data.

    Parameters
    ----------
    job : dict
        ``{"path", "model": digest, "settings": {"fitter", "max_iters", "face_choice",
        "start_scales", "init": "detect"|"bbox", "bbox": "x,y,w,h" or None}}``; with init
        ``"bbox"`` also ``"start_fn"``: ``start_fn(model, image, bbox) -> (shape, info)``, the
        ``fit`` command's :func:`labeler.cli.bbox_start` (a module-level function, sent by reference).

    Returns
    -------
    dict
        ``{"path", "accepted", "reason", "points" (fitted shape or None), "n_iters",
        "converged", "cost", "init" (detection or box), "size": [w, h]}``, or
        ``{"path", "error": message}`` for an input the user can fix (unreadable image, bad box).
    """
    from aam.imageio import load_image

    s = job["settings"]
    model = shipped_model(job["model"])
    face = _fit_pipeline_for(job["model"], {k: s[k] for k in ("fitter", "max_iters", "face_choice", "start_scales")})
    try:
        image = load_image(job["path"])
        if s.get("init", "detect") == "detect":
            res = face.process(image)
            info = None if res.detection is None else res.detection.to_dict()
        else:
            init, info = job["start_fn"](model, image, s.get("bbox"))
            res = face.process(image, start_shape=init)
    except WorkbenchError as e:
        return {"path": job["path"], "error": str(e)}
    shape = res.fitted_shape
    return {"path": job["path"], "accepted": bool(res.accepted), "reason": res.reason,
            "points": None if shape is None else np.asarray(shape, dtype=np.float64).tolist(),
            "n_iters": int(res.n_iters), "converged": bool(res.converged),
            "cost": float(res.cost), "init": info, "size": [int(image.shape[1]), int(image.shape[0])]}


def evaluate_item_task(job):
    """Fit one labelled image as :func:`labeler.cli.evaluate` does and return its error.

    Parameters
    ----------
    job : dict
        ``{"index", "image", "annotation", "model": digest, "init": "perturbed"|"detect"|"file",
        "fitter", "start": [init points, file gt points or None], "map_fn" (init "file")}``;
        ``map_fn(init, file_gt, gt)`` maps a start shape onto this image
        (:func:`labeler.cli.map_to_image`, sent by reference).

    Returns
    -------
    dict
        ``{"index", "nme" (NaN for a missed face), "fit_ms" (None for a miss), "miss", "rejected",
        "message"}``, or ``{"index", "error"}`` when the image or its annotation cannot be read.
    """
    import time as _time

    from aam.dataset import LabelledImage
    from aam.imageio import to_gray
    from aam.metrics import nme
    from aam.start_shapes import perturbed_start

    model = shipped_model(job["model"])
    i = int(job["index"])
    try:
        image, gt = LabelledImage(job["image"], job["annotation"]).load(model.n_points)
    except WorkbenchError as e:
        return {"index": i, "error": str(e)}
    name = os.path.basename(job["image"])
    if job["init"] == "detect":
        from animator.face_pipeline import shape_box

        face = _fit_pipeline_for(job["model"], {"fitter": job["fitter"]})
        res = face.process(image, face_box=shape_box(gt))
        if res.fitted_shape is None:
            return {"index": i, "nme": float("nan"), "fit_ms": None, "miss": True, "rejected": False,
                    "message": f"{name} no face: {res.reason}"}
        e = nme(res.fitted_shape, gt, model.template)
        return {"index": i, "nme": float(e), "fit_ms": float(res.timings["fit"]), "miss": False,
                "rejected": not res.accepted, "message": f"{name} nme {e:.3f}"}
    gray = to_gray(image, np.float32)
    if job["init"] == "perturbed":
        s0 = perturbed_start(model.reference_shape, gt, seed=i)
    else:
        init, file_gt = job["start"]
        s0 = job["map_fn"](np.asarray(init, dtype=np.float64),
                          None if file_gt is None else np.asarray(file_gt, dtype=np.float64), gt)
    t = _time.perf_counter()
    r = model.fit(gray, s0, fitter=job["fitter"], record_costs=False)
    ms = (_time.perf_counter() - t) * 1000.0
    e = nme(r.shape, gt, model.template)
    return {"index": i, "nme": float(e), "fit_ms": ms, "miss": False, "rejected": False,
            "message": f"{name} nme {e:.3f}"}


def _solver_for(digest, solver_settings, width, height):
    key = (digest, json.dumps(solver_settings, sort_keys=True),
           (width, height) if solver_settings.get("pose_aware") else None)
    got = _SOLVERS.get(key)
    if got is None:
        from animator.solve.factory import make_solver

        got = _SOLVERS[key] = make_solver(width, height, **solver_settings)
    return got[0]


def animate_frame_task(job):
    """One still image through the ``animate`` command's chain; returns its CSV row (without the frame number).

    Parameters
    ----------
    job : dict
        ``{"path", "model": digest, "settings": {"fitter", "max_iters", "start_scales",
        "face_choice"}, "solver": {"db", "smoothing", "alpha", "pose_aware", "focal",
        "equal_point_weights"}, "dt"}``.

    Returns
    -------
    dict
        ``{"path", "row": [source, face, ...]}``, or ``{"path", "error"}`` (unreadable image:
        skipped, as the in-process command skips it).
    """
    from aam.detection import RotationInvariantDetector
    from aam.imageio import load_image
    from animator.face_pipeline import FacePipeline
    from animator.rig.actions import ACTIONS, EXPRESSIVE_ACTIONS

    try:
        image = load_image(job["path"])
    except WorkbenchError as e:
        return {"path": job["path"], "error": str(e)}
    h, w = image.shape[:2]
    solver = _solver_for(job["model"], job["solver"], w, h)
    s = job["settings"]
    key = (job["model"], json.dumps(s, sort_keys=True), id(solver))
    face = _PIPELINES.get(key)
    if face is None:
        face = _PIPELINES[key] = FacePipeline(shipped_model(job["model"]), solver=solver,
                                              detector=RotationInvariantDetector(max_roll_deg=90),
                                              fitter=s["fitter"], max_iters=s["max_iters"],
                                              start_scales=s["start_scales"], face_choice=s["face_choice"])
    res = face.process(image, continuous=False, dt=job["dt"])
    name = os.path.basename(job["path"])
    if res.weights is None:
        row = [name, 0] + [""] * (len(ACTIONS) + len(EXPRESSIVE_ACTIONS) + 1) + [res.reason]
    else:
        r = res.weights
        row = ([name, 1] + [f"{v:.10f}" for v in r.weights] + [f"{b:.10f}" for b in r.actions]
               + [f"{r.residual:.6g}", ""])
    return {"path": job["path"], "row": row}


# ============================================================================ inputs


def iter_image_inputs(images):
    """``(path, relative output name)`` of every image of ``images`` (files, or folders walked in name order).

    A folder's images are named by their path inside the folder (``sub/a.jpg``); a file by its
    base name. Hidden folders are skipped.

    Raises
    ------
    ImageLoadError
        An argument is neither an image file nor a folder.
    """
    from aam.errors import ImageLoadError
    from aam.imageio import is_image_file

    for arg in images:
        arg = os.fspath(arg)
        if os.path.isdir(arg):
            for dirpath, dirnames, filenames in os.walk(arg, followlinks=True):
                dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
                rel_dir = os.path.relpath(dirpath, arg)
                for fn in sorted(filenames):
                    if is_image_file(fn) and not fn.startswith("."):
                        rel = fn if rel_dir == "." else os.path.join(rel_dir, fn)
                        yield os.path.join(dirpath, fn), rel.replace(os.sep, "/")
        elif os.path.isfile(arg) or os.path.islink(arg):
            yield arg, os.path.basename(arg)
        else:
            raise ImageLoadError(f"{arg}: no such image file or folder")


# ============================================================================ annotate


def _iters(v):
    """An iteration count, or None (the fitter's own default)."""
    return None if v is None else int(v)


def _fit_settings(fitter, max_iters, face_choice, start_scales):
    from animator.face_pipeline import FIT_SETTINGS

    return {"fitter": fitter or FIT_SETTINGS["fitter"],
            "max_iters": _iters(max_iters if max_iters is not None else FIT_SETTINGS["max_iters"]),
            "face_choice": face_choice or FIT_SETTINGS["face_choice"],
            "start_scales": [float(x) for x in (start_scales or FIT_SETTINGS["start_scales"])], "init": "detect",
            "bbox": None}


class _DirOutput:
    """``.pts`` / ``.json`` / COCO files in a folder; faces to review under ``review/``."""

    def __init__(self, folder, fmt, template):
        self.folder, self.fmt, self.template = os.path.abspath(folder), fmt, template
        os.makedirs(self.folder, exist_ok=True)

    def names(self, rel):
        stem = os.path.splitext(rel)[0]
        ext = ".pts" if self.fmt == "pts" else ".json"
        return os.path.join(self.folder, stem + ext), os.path.join(self.folder, REVIEW_DIR, stem + ".json")

    def exists(self, rel, status):
        good, review = self.names(rel)
        return os.path.isfile(good if status == "ok" else review)

    def write(self, rel, path, result):
        from aam.atomic import atomic_write_json
        from aam.landmarks import write_pts

        good, review = self.names(rel)
        if result["accepted"]:
            os.makedirs(os.path.dirname(good), exist_ok=True)
            if self.fmt == "pts":
                write_pts(good, np.asarray(result["points"]))
            else:
                atomic_write_json(good, {"image": rel, "template": self.template.name, "points": result["points"],
                                         "size": result["size"], "n_iters": result["n_iters"],
                                         "converged": result["converged"], "final_cost": result["cost"],
                                         "init": result["init"]})
            _remove(review)
            return "ok", good
        os.makedirs(os.path.dirname(review), exist_ok=True)
        pts = result["points"]
        if pts is not None and not np.all(np.isfinite(np.asarray(pts, dtype=np.float64))):
            pts = None
        atomic_write_json(review, {"image": rel, "template": self.template.name, "status": "review",
                                   "reason": result["reason"], "points": pts, "size": result["size"],
                                   "init": result["init"]})
        _remove(good)
        return "review", review

    def finish(self, inputs):
        """COCO: gather the per-image files of accepted faces into one keypoints file."""
        if self.fmt != "coco":
            return None
        from aam.landmarks import CocoAnnotation, CocoKeypoints, coco_skeleton, write_coco

        anns = []
        for _, rel in inputs:
            good, _ = self.names(rel)
            if not os.path.isfile(good):
                continue
            with open(good, encoding="utf-8") as f:
                d = json.load(f)
            pts = np.asarray(d["points"], dtype=np.float64)
            anns.append(CocoAnnotation(rel, int(d["size"][0]), int(d["size"][1]), pts,
                                       np.full(len(pts), 2, np.uint8), image_id=len(anns) + 1))
        out = os.path.join(self.folder, COCO_FILE)
        write_coco(out, CocoKeypoints(list(self.template.point_names), coco_skeleton(self.template), anns, "face"))
        return out


class _ProjectOutput:
    """An ``auto``-status labelling project (:mod:`labeler.project`); faces to review listed in ``review.json``.

    Images a person verified are never touched; a rejected fit leaves the image's record as it was.
    The project's index is written now and then rather than per record
    (:meth:`~labeler.project.Project.batch_saves`) and each record is forgotten once saved, so a
    10^5-image batch neither slows down quadratically nor grows the client's memory by its records.
    """

    def __init__(self, folder, images, template):
        from labeler.project import PROJECT_FILE, Project

        folder = os.path.abspath(folder)
        if os.path.isfile(os.path.join(folder, PROJECT_FILE)):
            self.project = Project.open(folder)
            if self.project.template.n_points != template.n_points:
                raise ProjectError(f"{folder}: the project's template {self.project.template.name!r} has "
                                   f"{self.project.template.n_points} points, the model {template.n_points}")
        else:
            if len(images) == 1 and os.path.isdir(images[0]):
                src = images[0]
                root = None
            else:
                src = [os.path.abspath(p) for p, _ in iter_image_inputs(images)]
                root = os.path.commonpath([os.path.dirname(p) for p in src]) if src else None
            self.project = Project.create(folder, images=src, template=template, image_root=root)
        self.project.lock_for_writing()
        self.folder = folder
        self._batch = self.project.batch_saves()
        self._batch.__enter__()

    def inputs(self):
        p = self.project
        for i, rel in enumerate(p.images):
            yield p.image_path(i), rel

    def skip_reason(self, rel):
        return "verified by a person" if self.project.status(rel) == "verified" else None

    def exists(self, rel, status):
        return status == "review" or self.project.status(rel) == "auto"

    def write(self, rel, path, result):
        if result["accepted"]:
            self.project.set_points(rel, np.asarray(result["points"], dtype=np.float64), status="auto", placed=True)
            self.project.forget_record(rel)
            return "ok", self.project.record_path(rel)
        return "review", None

    def mark_broken(self, rel, message):
        self.project.set_broken(rel, message)

    def close(self):
        """Write the project's index (the end of its batch of saves) and give the write lock back."""
        if self._batch is not None:
            batch, self._batch = self._batch, None
            batch.__exit__(None, None, None)
        self.project.close()

    def finish(self, journal_path):
        """Write ``review.json`` (latest verdict of every rejected image) and release the lock."""
        from aam.atomic import atomic_write_json

        latest = {}
        with open(journal_path, encoding="utf-8", errors="replace") as f:
            for line in f:
                try:
                    e = json.loads(line)
                except ValueError:
                    continue
                if isinstance(e, dict) and "rel" in e:
                    latest[e["rel"]] = e if e.get("status") == "review" else None
        review = [{"image": rel, "reason": e.get("reason", ""), "points": e.get("points")}
                  for rel, e in sorted(latest.items()) if e is not None and self.project.status(rel) != "verified"]
        out = os.path.join(self.folder, REVIEW_FILE)
        atomic_write_json(out, {"format": "aam-workbench-review", "images": review}, indent=None)
        self.close()
        return out


def _remove(path):
    try:
        os.remove(path)
    except FileNotFoundError:
        pass


def annotate(model_path, images, out, fmt="project", *, workers=None, scheduler=None, fitter=None, max_iters=None,
             face_choice=None, start_scales=None, window=None, progress=None, log=None, on_result=None):
    """Pre-annotate a collection: detect, place and fit each image (:func:`~animator.face_pipeline.fit_pipeline`).

    Parameters
    ----------
    model_path : str
        The ``.aam`` model.
    images : sequence of str
        Image files and folders (walked recursively, in name order).
    out : str
        A labelling project folder (``fmt="project"``: created, or an existing one resumed) or an
        output folder (``pts``, ``json``, ``coco``).
    fmt : {"project", "pts", "json", "coco"}
        ``project``: accepted faces become ``auto`` records the GUI opens; ``pts``/``json``: one
        file per accepted face (same relative name as its image); ``coco``: per-image ``.json``
        files and one ``annotations.coco.json``. Faces the fit judgement rejects are never written
        as good: they go to ``review/<name>.json`` (folder formats) or ``review.json`` (project).
    workers, scheduler
        Run on a local Dask cluster of ``workers`` processes, or on the cluster at ``scheduler``;
        neither: in this process.
    fitter, max_iters, face_choice, start_scales
        :data:`~animator.face_pipeline.FIT_SETTINGS` overrides.
    window : int, optional
        Tasks in flight (default: 4 per worker thread).
    progress : callable, optional
        ``progress(done, total, message)``.
    log : file, optional
        Where per-file problems are reported (default stderr).
    on_result : callable, optional
        ``on_result(rel, status)`` after each input is written (``"ok"``, ``"review"``, ``"failed"``).

    Returns
    -------
    dict
        ``inputs``, ``ok``, ``review``, ``failed``, ``skipped``, ``seconds`` (all of it, a cluster's
        start included), ``per_second`` (inputs run over ``seconds``), ``fitting_per_second`` (from
        the first task on), ``out``, ``journal``, ``summary_file``, ``workers``.

    Raises
    ------
    WorkbenchError
        Bad model file, format, project or image argument; :class:`ClusterError` for the cluster.
    """
    if fmt not in ANNOTATE_FORMATS:
        raise WorkbenchError(f"unknown annotate format {fmt!r}; use one of {', '.join(ANNOTATE_FORMATS)}")
    log = log or sys.stderr
    data, model = read_model_bytes(model_path)
    digest = hashlib.sha256(data).hexdigest()
    settings = _fit_settings(fitter, max_iters, face_choice, start_scales)
    skey = settings_key({**settings, "format": fmt})
    images = [os.fspath(p) for p in images]
    if fmt == "project":
        target = _ProjectOutput(out, images, model.template)
        inputs = target.inputs
    else:
        target = _DirOutput(out, fmt, model.template)
        inputs = lambda: iter_image_inputs(images)  # noqa: E731
    total = sum(1 for _ in inputs())
    journal_path = os.path.join(os.path.abspath(out), JOURNAL_NAME)
    journal = Journal(journal_path)
    bar = BatchProgress(total, progress)
    seen = set()

    def jobs():
        for path, rel in inputs():
            if rel in seen:
                print(f"error: {path}: another input also writes {rel!r}; skipped", file=log)
                bar.failed += 1
                continue
            seen.add(rel)
            reason = target.skip_reason(rel) if fmt == "project" else None
            stamp = input_stamp(path)
            status = journal.finished(os.path.abspath(path), stamp, digest, skey)
            if reason or (status is not None and target.exists(rel, status)):
                bar.skipped += 1
                bar.tick()
                continue
            yield (path, rel, stamp), {"path": path, "model": digest, "settings": settings}

    def handle(tag, job, result, error):
        path, rel, stamp = tag
        entry = {"input": os.path.abspath(path), "rel": rel, "stamp": stamp, "model": digest, "settings": skey}
        if error is None and "error" in result:
            error = result["error"]
        if error is not None:
            print(f"error: {error}" if error.startswith(path) else f"error: {path}: {error}", file=log)
            bar.failed += 1
            if fmt == "project":
                target.mark_broken(rel, error)
            journal.append({**entry, "status": "failed", "error": error})
            status = "failed"
        else:
            status, written = target.write(rel, path, result)
            bar.done += 1
            if status == "review":
                bar.review += 1
                entry.update(reason=result["reason"], points=result["points"] if fmt == "project" else None)
            journal.append({**entry, "status": status, "out": written})
        bar.tick()
        if on_result is not None:
            on_result(rel, status)

    t0 = time.perf_counter()
    n_workers = None
    try:
        with _client_or_none(workers, scheduler) as client:
            if client is not None:
                n_workers = len(client.scheduler_info()["workers"])
            ship_model(client, data)
            bar.t0 = time.perf_counter()  # throughput of the fitting, not of the cluster's start
            run_tasks(fit_image_task, jobs(), handle, client=client, window=window, label="annotate",
                      after=journal.commit)
    except BaseException:
        if fmt == "project":
            target.close()  # write the index, give the write lock back; what was saved stays saved
        raise
    finally:
        journal.close()
    extra = target.finish(journal_path) if fmt == "project" else target.finish(inputs())
    seconds = time.perf_counter() - t0
    return {"inputs": total, "ok": bar.done - bar.review, "review": bar.review, "failed": bar.failed,
            "skipped": bar.skipped, "seconds": round(seconds, 3),
            "per_second": round(bar.processed / seconds, 3) if seconds > 0 else None,
            "fitting_per_second": round(bar.rate(), 3),
            "out": os.path.abspath(out), "journal": journal_path, "summary_file": extra, "workers": n_workers}


# ============================================================================ fit on a cluster


def fit_on_cluster(args, start_fn=None, log=None):
    """``aam-workbench fit ... --workers N | --scheduler ADDRESS``: the same files as the in-process command.

    Each accepted fit is written where the in-process ``fit`` writes it, with the same content,
    as results arrive; with ``--out`` a journal there lets a re-run skip finished images.

    ``start_fn`` is the start of ``--init bbox`` (:func:`labeler.cli.bbox_start`, which the
    command passes).

    Returns
    -------
    int
        0, or 1 when any image failed (each reported on ``log``).
    """
    from aam.atomic import atomic_write_json
    from aam.landmarks import write_pts

    log = log or sys.stderr
    data, model = read_model_bytes(args.model)
    digest = hashlib.sha256(data).hexdigest()
    settings = {"fitter": args.fitter, "max_iters": _iters(args.max_iters), "face_choice": args.face,
                "start_scales": [float(x) for x in args.start_scales], "init": args.init, "bbox": args.bbox}
    skey = settings_key({**settings, "format": args.format})
    if args.out:
        os.makedirs(args.out, exist_ok=True)
    journal = Journal(os.path.join(args.out, JOURNAL_NAME)) if args.out else None
    failures = 0

    def target(path):
        folder = args.out or os.path.dirname(os.path.abspath(path))
        stem = os.path.splitext(os.path.basename(path))[0]
        return folder, os.path.join(folder, stem + (".pts" if args.format == "pts" else ".json"))

    def jobs():
        for path in args.images:
            stamp = input_stamp(path)
            if journal is not None and journal.finished(os.path.abspath(path), stamp, digest, skey) == "ok" \
                    and os.path.isfile(target(path)[1]):
                continue
            job = {"path": path, "model": digest, "settings": settings}
            if args.init == "bbox":
                if start_fn is None:
                    raise WorkbenchError("fit --init bbox on a cluster needs the command's start function")
                job["start_fn"] = start_fn
            yield (path, stamp), job

    def handle(tag, job, result, error):
        nonlocal failures
        path, stamp = tag
        error = error if error is not None else result.get("error")
        if error is None and not result["accepted"]:
            error = result["reason"]
        if error is not None:
            print(f"error: {error if path in error else f'{path}: {error}'}", file=log)
            failures += 1
            return
        folder, out = target(path)
        os.makedirs(folder, exist_ok=True)
        if args.format == "pts":
            write_pts(out, np.asarray(result["points"], dtype=np.float64))
        else:
            atomic_write_json(out, {"image": os.path.basename(path), "template": model.template.name,
                                    "points": result["points"], "n_iters": result["n_iters"],
                                    "converged": result["converged"], "final_cost": result["cost"],
                                    "init": result["init"]})
        if journal is not None:
            journal.append({"input": os.path.abspath(path), "stamp": stamp, "model": digest, "settings": skey,
                            "status": "ok", "out": out})
        print(out)

    try:
        with _client_or_none(args.workers, args.scheduler) as client:
            ship_model(client, data)
            run_tasks(fit_image_task, jobs(), handle, client=client, label="fit",
                      after=None if journal is None else journal.commit)
    finally:
        if journal is not None:
            journal.close()
    return 1 if failures else 0


# ============================================================================ evaluate on a cluster


def evaluate_on_cluster(model_path, data, init="perturbed", fitter="best", limit=None, progress=None,
                        workers=None, scheduler=None, starts=None, map_fn=None):
    """:func:`labeler.cli.evaluate` with each image fitted on a cluster; returns the same summary dict.

    Images whose file or annotation cannot be read are reported and counted in ``unreadable``
    (the in-process command stops at the first). For ``init`` a start-shape file, ``starts`` is
    that file read by :func:`labeler.cli.load_start_shapes` and ``map_fn``
    :func:`labeler.cli.map_to_image` (the ``evaluate`` command passes both).
    """
    from aam.dataset import find_labelled_images
    from aam.metrics import summary

    blob, model = read_model_bytes(model_path)
    items = find_labelled_images(data)[:limit]
    if init not in ("perturbed", "detect") and (starts is None or map_fn is None):
        raise WorkbenchError(f"--init {init}: give the start shapes read from it and the function mapping them")
    errors, times = {}, {}
    counts = {"misses": 0, "skipped": 0, "rejected": 0, "unreadable": 0}

    def jobs():
        for i, it in enumerate(items):
            job = {"index": i, "image": it.image_path, "annotation": it.annotation_path, "fitter": fitter,
                   "init": init if init in ("perturbed", "detect") else "file"}
            if starts is not None:
                key = os.path.splitext(os.path.basename(it.image_path))[0]
                if key not in starts:
                    counts["skipped"] += 1
                    continue
                s0, gt = starts[key]
                job["start"] = [s0.tolist(), None if gt is None else gt.tolist()]
                job["map_fn"] = map_fn
            yield i, job

    done = 0

    def handle(i, job, result, error):
        nonlocal done
        done += 1
        error = error if error is not None else result.get("error")
        if error is not None:
            counts["unreadable"] += 1
            print(f"error: {error}", file=sys.stderr)
            return
        errors[i] = result["nme"]
        if result["fit_ms"] is not None:
            times[i] = result["fit_ms"]
        counts["misses"] += result["miss"]
        counts["rejected"] += result["rejected"]
        if progress:
            progress(done, len(items), result["message"])

    with _client_or_none(workers, scheduler) as client:
        digest = ship_model(client, blob)

        def tagged():
            for i, job in jobs():
                job["model"] = digest
                yield i, job

        run_tasks(evaluate_item_task, tagged(), handle, client=client, label="evaluate")
    out = summary([errors[i] for i in sorted(errors)])
    tl = [times[i] for i in sorted(times)]
    out.update({"fit_ms_median": float(np.median(tl)) if tl else None, "fitter": fitter, "init": init,
                "images": len(items), "misses": counts["misses"], "skipped": counts["skipped"]})
    if init == "detect":
        out["rejected"] = counts["rejected"]
    if counts["unreadable"]:
        out["unreadable"] = counts["unreadable"]
    return out


# ============================================================================ animate on a cluster


def animate_on_cluster(args, log=None):
    """``aam-workbench animate ... --workers N | --scheduler ADDRESS`` for images and folders.

    Each image is one task (still images share nothing, so the rows are those of the in-process
    command); the CSV is written once, in frame order.

    Raises
    ------
    ClusterError
        A video or camera (frames depend on the previous one), or an option that needs the frames
        in order in one process (``--render``, ``--export``, ``--stream``, ``--calibrate-first``).
    """
    from aam.atomic import atomic_write_text
    from animator.face_pipeline import animate_settings
    from animator.live.sources import FolderSource, open_source
    from animator.rig.actions import ACTIONS, EXPRESSIVE_ACTIONS
    from animator.solve.project_db import database_path_for_model

    log = log or sys.stderr
    for opt, on in (("--render", args.render), ("--export", getattr(args, "export", None)),
                    ("--stream", getattr(args, "stream", None)), ("--calibrate-first", args.calibrate_first)):
        if on:
            raise ClusterError(f"{opt} needs every frame in order in one process; run without --workers/--scheduler")
    src = open_source(args.source)
    if not isinstance(src, FolderSource):
        raise ClusterError(f"{args.source}: --workers/--scheduler run images and folders; a video's or a camera's "
                           "frames depend on the previous one (run it without them)")
    paths = src.paths[: args.max_frames]
    data, _ = read_model_bytes(args.model)
    # stills only: the command's fitter and face choice for them (the model's best fitter and the
    # largest face unless --fitter / --face name others)
    stills = animate_settings(False, fitter=args.fitter, face_choice=args.face)
    settings = {"fitter": stills["fitter"], "max_iters": _iters(args.max_iters),
                "face_choice": stills["face_choice"], "start_scales": [float(x) for x in args.start_scales]}
    # the workers have the model's bytes, not its path: the performer's database is named here
    db = database_path_for_model(args.model) if args.db == "project" else args.db
    solver = {"db": db, "smoothing": args.smoothing, "alpha": args.alpha, "pose_aware": args.pose_aware,
              "focal": args.focal, "equal_point_weights": args.equal_point_weights}
    rows, skipped = {}, []
    t0 = time.perf_counter()

    def handle(pos, job, result, error):
        error = error if error is not None else result.get("error")
        if error is not None:
            skipped.append((job["path"], error))
            return
        rows[pos] = result["row"]

    with _client_or_none(args.workers, args.scheduler) as client:
        digest = ship_model(client, data)
        jobs = ((k, {"path": p, "model": digest, "settings": settings, "solver": solver, "dt": 1.0 / args.fps})
                for k, p in enumerate(paths))
        run_tasks(animate_frame_task, jobs, handle, client=client, label="animate")
    if not rows:
        raise ClusterError(f"{args.source}: none of the {len(paths)} images can be read")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["frame", "source", "face"] + list(ACTIONS) + [f"b_{a}" for a in EXPRESSIVE_ACTIONS]
               + ["residual", "no_face_reason"])
    w.writerows([index] + rows[pos] for index, pos in enumerate(sorted(rows)))
    atomic_write_text(args.out, buf.getvalue())
    n_face = sum(1 for r in rows.values() if r[1] == 1)
    print(f"{len(rows)} frames, face in {n_face}" + (f", {len(skipped)} unreadable images skipped" if skipped else "")
          + f", {time.perf_counter() - t0:.1f} s -> {args.out}", file=log)
    return 0
