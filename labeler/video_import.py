"""Video into a labelling project (no Qt): frame extraction, frame order, tracking placement, interpolation.

``aam-workbench project import-video VIDEO PROJECT [--every N | --max-frames K]`` and *File ▸
Import video…* call :func:`import_video`: OpenCV reads the video, every ``N``-th frame (or ``K``
frames spread over it) is written as ``frames/frame_000123.png`` (the number is the frame's
index in the video) into a new project folder, and the project remembers where the frames came
from and their order in its manifest's settings (:data:`VIDEO_KEY`, validated by
:func:`video_info`; a project without it is an ordinary project, so older projects and older
readers are unaffected).

In a video project a new frame's placement starts from the previous frame's verified or fitted
(auto-placed) shape: :func:`track_placement` fits the project model from it with the per-frame
component (:meth:`animator.face_pipeline.FacePipeline.process` with ``start_shape``, through
:meth:`labeler.placement_service.PlacementService.refine_result`); when the fit is judged lost
(the component's judge rejects it) the detector places the frame as in any project. Before the
project has a model the previous shape is carried over as it is. :func:`interpolate_frames`
fills the frames between two verified frames linearly (status ``auto``, so they still need a look).
"""

from __future__ import annotations

import math
import os
import sys

import numpy as np

from aam.atomic import atomic_write_bytes
from aam.errors import ProjectError, file_error

#: the manifest settings key of a video project's provenance
VIDEO_KEY = "video"
VIDEO_FORMAT_VERSION = 1
#: folder (inside the project) the frames are written to
FRAMES_DIR = "frames"
#: hard limit on the frames one import writes
MAX_IMPORT_FRAMES = 100_000


class VideoImportError(ProjectError):
    """A video cannot be imported: unreadable file, no frames, bad ``--every`` / ``--max-frames``."""


# ------------------------------------------------------------------ import

def frame_name(index):
    """File name of a video frame: ``frame_000123.png``."""
    return f"frame_{int(index):06d}.png"


def _frame_plan(n_total, every, max_frames):
    """``(step, limit)`` for the options (``n_total`` <= 0: unknown length)."""
    if every is not None and max_frames is not None:
        raise VideoImportError("choose either --every N or --max-frames K, not both")
    if every is not None and (not isinstance(every, int) or every < 1):
        raise VideoImportError(f"--every must be a positive whole number, got {every!r}")
    if max_frames is not None and (not isinstance(max_frames, int) or max_frames < 1):
        raise VideoImportError(f"--max-frames must be a positive whole number, got {max_frames!r}")
    if max_frames is not None:
        step = max(1, math.ceil(n_total / max_frames)) if n_total > 0 else 1
        return step, min(max_frames, MAX_IMPORT_FRAMES)
    return (every or 1), MAX_IMPORT_FRAMES


def import_video(video, project_folder, every=None, max_frames=None, template="ibug68", progress=None):
    """Extract frames of ``video`` into a new labelling project that remembers their order.

    Parameters
    ----------
    video : str or os.PathLike
        Any file OpenCV reads (``.mp4``, ``.avi``, ``.mov`` ...).
    project_folder : str or os.PathLike
        A folder without a project (created if needed).
    every : int, optional
        Keep every ``every``-th frame (default 1: all).
    max_frames : int, optional
        Keep at most this many frames, spread evenly over the video.
    template : str or aam.templates.Template
    progress : callable, optional
        ``progress(done, total, message)``.

    Returns
    -------
    labeler.project.Project

    Raises
    ------
    VideoImportError
        The video cannot be opened or has no frames, or the options are invalid.
    ProjectError
        A project already exists there, or the folder cannot be written.
    """
    import cv2

    from labeler.project import PROJECT_FILE, Project, save_error

    video = os.path.abspath(os.fspath(video))
    folder = os.path.abspath(os.fspath(project_folder))
    if not os.path.isfile(video):
        raise file_error(VideoImportError, video, "no such video file")
    if os.path.exists(os.path.join(folder, PROJECT_FILE)):
        raise file_error(ProjectError, folder, "a project already exists here (choose an empty folder)")
    cap = cv2.VideoCapture(video)
    if not cap.isOpened():
        raise file_error(VideoImportError, video, "OpenCV cannot open this video (unknown format or damaged file)")
    say = progress or (lambda d, t, m: None)
    paths, indices = [], []
    try:
        n_total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        step, limit = _frame_plan(n_total, every, max_frames)
        frames_dir = os.path.join(folder, FRAMES_DIR)
        try:
            os.makedirs(frames_dir, exist_ok=True)
        except OSError as e:
            raise save_error(frames_dir, e) from None
        k = 0
        expected = min(limit, math.ceil(n_total / step)) if n_total > 0 else limit
        while len(paths) < limit:
            ok, bgr = cap.read()
            if not ok:
                break
            if k % step == 0:
                ok, buf = cv2.imencode(".png", bgr)
                if not ok:
                    raise file_error(VideoImportError, video, f"frame {k} could not be encoded as PNG")
                p = os.path.join(frames_dir, frame_name(k))
                try:
                    atomic_write_bytes(p, buf.tobytes())
                except OSError as e:
                    raise save_error(p, e) from None
                paths.append(p)
                indices.append(k)
                if len(paths) % 10 == 0:
                    say(len(paths), expected, f"extracting frames from {os.path.basename(video)}")
            k += 1
    finally:
        cap.release()
    if not paths:
        raise file_error(VideoImportError, video, "no frame could be read from this video")
    proj = Project.create(folder, images=paths, template=template, image_root=folder)
    proj.settings[VIDEO_KEY] = {"version": VIDEO_FORMAT_VERSION, "source": video, "fps": fps, "step": step,
                                "images": list(proj.images), "frame_index": indices}
    proj.save_manifest()
    say(len(paths), len(paths), f"imported {len(paths)} frames")
    return proj


# ------------------------------------------------------------------ provenance and order

def video_info(project):
    """The validated video provenance of ``project`` (a dict), or ``None`` for an ordinary project.

    Keys: ``source`` (the video file), ``fps``, ``step``, ``images`` (relative image paths in
    video order), ``frame_index`` (each one's frame number in the video).

    Raises
    ------
    ProjectError
        The manifest's entry is malformed (names ``project.json``).
    """
    d = project.settings.get(VIDEO_KEY)
    if d is None:
        return None
    path = project.manifest_path

    def bad(problem):
        return file_error(ProjectError, path, f"bad video settings: {problem}")

    if not isinstance(d, dict):
        raise bad("'video' must be an object")
    v = d.get("version")
    if not isinstance(v, int) or isinstance(v, bool) or v < 1:
        raise bad(f"bad version {v!r}")
    if v > VIDEO_FORMAT_VERSION:
        raise bad(f"written by a newer workbench (video format {v} > {VIDEO_FORMAT_VERSION})")
    images, idx = d.get("images"), d.get("frame_index")
    if not isinstance(images, list) or not all(isinstance(r, str) for r in images):
        raise bad("'images' must be a list of image paths")
    if not isinstance(idx, list) or len(idx) != len(images) or not all(
            isinstance(i, int) and not isinstance(i, bool) and i >= 0 for i in idx):
        raise bad("'frame_index' must list one non-negative frame number per image")
    if any(b <= a for a, b in zip(idx, idx[1:])):
        raise bad("'frame_index' must increase (the frames' order in the video)")
    if len(set(images)) != len(images):
        raise bad("an image is listed twice")
    missing = [r for r in images if r not in project._pos]
    if missing:
        raise bad(f"{len(missing)} frame(s) are not images of the project (e.g. {missing[0]})")
    fps, step, src = d.get("fps", 0.0), d.get("step", 1), d.get("source", "")
    if not isinstance(fps, (int, float)) or isinstance(fps, bool) or not math.isfinite(fps) or fps < 0:
        raise bad(f"bad fps {fps!r}")
    if not isinstance(step, int) or isinstance(step, bool) or step < 1:
        raise bad(f"bad step {step!r}")
    if not isinstance(src, str):
        raise bad("'source' must be a path")
    return {"version": v, "source": src, "fps": float(fps), "step": step, "images": list(images),
            "frame_index": list(idx)}


def is_video_project(project):
    """True when ``project`` was imported from a video (and its video settings are valid)."""
    return project is not None and video_info(project) is not None


def video_order(project):
    """Project image indices in video order (``[]`` for an ordinary project)."""
    info = video_info(project)
    return [] if info is None else [project.index_of(r) for r in info["images"]]


def _video_position(project, index):
    """``(order, k)``: the project indices in video order and ``index``'s place in it (None: not a frame)."""
    order = video_order(project)
    i = project.index_of(index)
    return order, next((k for k, j in enumerate(order) if j == i), None)


def neighbour_frames(project, index):
    """``(previous, next)`` project indices of ``index``'s neighbours in video order (None at the ends)."""
    order, k = _video_position(project, index)
    if k is None:
        return None, None
    return (order[k - 1] if k > 0 else None), (order[k + 1] if k + 1 < len(order) else None)


def _usable(project, i):
    """``(shape, status)`` of image ``i`` when it has a complete verified or auto shape, else None."""
    try:
        rec = project.record(i)
    except ProjectError:
        return None
    if rec.status not in ("verified", "auto") or rec.n_labelled != project.template.n_points:
        return None
    return rec.points.copy(), rec.status


def previous_shape(project, index, max_gap=3):
    """The nearest earlier frame's verified or fitted shape: ``(shape, project index, status)`` or None.

    Looks back at most ``max_gap`` frames in video order (an unlabelled gap longer than that
    starts afresh from the detector).
    """
    order, k = _video_position(project, index)
    if k is None:
        return None
    for j in range(k - 1, max(k - 1 - int(max_gap), -1), -1):
        got = _usable(project, order[j])
        if got is not None:
            return got[0], order[j], got[1]
    return None


# ------------------------------------------------------------------ tracking placement

def track_placement(service, project, image_key, image, current=None, locked=None, max_gap=3):
    """Place a video frame from the previous frame's shape (tracking), the detector as fallback.

    Parameters
    ----------
    service : labeler.placement_service.PlacementService
        Its project model (when trained) fits the frame; its detector is the fallback.
    project : labeler.project.Project
    image_key : int or str
        The frame (index or relative path).
    image : ndarray
        The frame's pixels.
    current, locked : ndarray, optional
        The shape on screen and its locked points (they stay where the user put them).
    max_gap : int
        How far back (frames, video order) a previous shape is looked for.

    Returns
    -------
    labeler.placement_service.PlacementResult
        ``method`` is ``"tracked"`` (fitted from, or before a model copied from, the previous
        frame) or the detector placement's method when there is no previous shape or the fit
        was judged lost (its message says why).
    """
    from labeler.placement_service import PlacementResult, restore_locked

    key = project.images[project.index_of(image_key)]
    prev = previous_shape(project, image_key, max_gap) if is_video_project(project) else None
    if prev is None:
        return service.place(image, current, locked, key=key)
    start, j, status = prev
    lk = None if locked is None else np.asarray(locked, bool)
    if lk is not None and current is not None and lk.any():
        cur = np.asarray(current, dtype=np.float64)
        ok = lk & np.all(np.isfinite(cur), axis=1)
        start = restore_locked(start, cur, ok)
        lk = ok
    what = f"frame {os.path.basename(project.images[j])} ({status})"
    if service.model is None:
        return PlacementResult(start, "tracked", f"Placed from the previous {what}; no project model yet, "
                                                 "so the shape was carried over: drag what moved.")
    res = service.refine_result(image, start)
    if res.accepted:
        shape = res.shape + _model_detail(service, project, j, start)
        return PlacementResult(restore_locked(shape, start, lk), "tracked",
                               f"Tracked from the previous {what} by the project model "
                               f"(trained on {service.trained_on} images).")
    fb = service.place(image, current, locked, key=key)
    return PlacementResult(fb.shape, fb.method, f"Tracking from the previous {what} was lost ({res.reason}); "
                                                + fb.message, fb.detection)


def _model_detail(service, project, j, shape, max_rms=0.15):
    """What the project model does not reproduce of frame ``j``'s ``shape``: ``shape`` minus the
    model's fit to frame ``j`` from ``shape`` itself (zeros when it cannot be measured).

    A project model trained on a few frames reproduces a face's motion but not all of its
    detail (a point the user dragged, the shape of this person's lips): fitting the next frame
    alone loses that detail again. Carried over to the next frame's fit, the detail the user
    already gave stays where it was while the model follows the motion. An offset larger than
    ``max_rms`` eye distances (RMS) is not a detail but a failed fit, and is not used.
    """
    from aam.errors import ImageLoadError
    from aam.imageio import load_image

    zero = np.zeros_like(shape)
    try:
        img = load_image(project.image_path(j))
    except ImageLoadError:
        return zero
    res = service.refine_result(img, shape)
    if not res.accepted:
        return zero
    off = shape - res.shape
    eye = project.template.normalising_distance(shape)
    if not np.all(np.isfinite(off)) or np.sqrt(np.mean(np.sum(off ** 2, axis=1))) > max_rms * eye:
        return zero
    return off


# ------------------------------------------------------------------ interpolation

def verified_neighbours(project, index):
    """``(a, b)``: the nearest verified frames at or before and at or after ``index`` in video order (None if none)."""
    order, k = _video_position(project, index)
    if k is None:
        return None, None
    st = project.statuses()
    a = next((order[j] for j in range(k, -1, -1) if st[order[j]] == "verified"), None)
    b = next((order[j] for j in range(k, len(order)) if st[order[j]] == "verified"), None)
    return a, b


def interpolate_frames(project, a, b, skip=()):
    """Fill the frames between verified frames ``a`` and ``b`` (video order) by linear interpolation.

    Frames already verified, and project indices in ``skip`` (e.g. frames with unsaved edits in
    the Label tab), are left alone; the others get the interpolated points with status
    ``auto`` (the basic-action tag is kept) and are saved.

    Returns
    -------
    list of int
        The project indices that were filled.

    Raises
    ------
    ProjectError
        Not a video project, ``a``/``b`` not verified and complete, or not in order.
    """
    order = video_order(project)
    if not order:
        raise ProjectError(f"{project.folder}: not a video project: interpolation needs frames in video order")
    pos = {i: k for k, i in enumerate(order)}
    a, b = project.index_of(a), project.index_of(b)
    if a not in pos or b not in pos:
        raise ProjectError("both frames must be frames of the video")
    ka, kb = pos[a], pos[b]
    if kb <= ka:
        raise ProjectError(f"{project.images[b]} does not come after {project.images[a]} in the video")
    ends = []
    for i in (a, b):
        got = _usable(project, i)
        if got is None or got[1] != "verified":
            raise ProjectError(f"{project.images[i]}: interpolation needs two verified, fully labelled frames")
        ends.append(got[0])
    info = video_info(project)
    fa, fb = info["frame_index"][ka], info["frame_index"][kb]
    skip = set(skip)
    filled = []
    for k in range(ka + 1, kb):
        i = order[k]
        if i in skip or project.status(i) == "verified":
            continue
        t = (info["frame_index"][k] - fa) / float(fb - fa)
        project.set_points(i, (1.0 - t) * ends[0] + t * ends[1], status="auto")
        filled.append(i)
    return filled


# ------------------------------------------------------------------ command line

def add_parser(subparsers):
    """Register ``aam-workbench project import-video`` on an ``argparse`` sub-parsers object."""
    p = subparsers.add_parser("project", help="labelling project tools (import a video ...)")
    sub = p.add_subparsers(dest="project_command", required=True)
    q = sub.add_parser("import-video", help="extract a video's frames into a new labelling project (frame order kept)")
    q.add_argument("video", help="video file (anything OpenCV reads)")
    q.add_argument("project", help="new project folder")
    g = q.add_mutually_exclusive_group()
    g.add_argument("--every", type=int, help="keep every N-th frame (default: all)")
    g.add_argument("--max-frames", type=int, help="keep at most K frames spread over the video")
    q.add_argument("--template", default="ibug68", help="landmark template name or file (default ibug68)")
    q.set_defaults(func=cmd_import_video)
    return p


def cmd_import_video(args):
    """``project import-video``: returns the exit status (errors are the caller's to print)."""
    def bar(done, total, message):
        print(f"\r[{done}/{total}] {message}", end="", file=sys.stderr, flush=True)

    proj = import_video(args.video, args.project, every=args.every, max_frames=args.max_frames,
                        template=args.template, progress=bar)
    info = video_info(proj)
    print(f"\n{len(proj)} frames (every {info['step']}) of {args.video} -> {proj.folder}", file=sys.stderr)
    return 0
