"""``aam-workbench animate model.aam SOURCE --out weights.csv [--render out.mp4]``.

For every frame of SOURCE (an image, a folder of images, a video file, or a webcam index such as
``0``): detect/track the face, place the model's reference shape on it (or start from the last
fitted shape), fit the AAM, solve the basic-action weights, and write one CSV row per frame.
With ``--render`` the default head, driven by the weights, is rendered with the skin shader into a
video (needs :mod:`animator.render.renderer` and an OpenGL context; imported only then).

The expression database comes from ``--db`` (a file saved by
:meth:`animator.solve.expression_db.ExpressionDatabase.save`) or, by default, from the default head's
rig. ``--pose-aware`` uses :class:`animator.solve.solver.PoseAwareSolver` with a pinhole camera whose
focal length is ``--focal`` (default: the frame width, about a 53 degree webcam).
"""

import csv
import io
import os
import sys
import time

import numpy as np

from animator.rig.actions import ACTIONS, EXPRESSIVE_ACTIONS

MAX_FRAMES_DEFAULT = 100_000


def add_parser(subparsers):
    """Register the ``animate`` sub-command on an ``argparse`` sub-parsers object."""
    p = subparsers.add_parser("animate", help="fit a model to images or video and solve basic-action weights",
                              description=__doc__.splitlines()[0])
    p.add_argument("model", help="trained .aam model (68-point iBUG unless --db says otherwise)")
    p.add_argument("source", help="image, folder of images, video file, or webcam index (0, 1, ...)")
    p.add_argument("--out", required=True, help="CSV file of per-frame weights (written atomically)")
    p.add_argument("--render", help="also render the driven head into this video (.mp4/.avi)")
    p.add_argument("--db", help="expression database (.json/.npz); default: derived from the default head")
    p.add_argument("--fitter", choices=("fast", "accurate"), default="fast")
    p.add_argument("--max-iters", type=int, default=20)
    p.add_argument("--smoothing", choices=("none", "exponential", "one_euro"), default="none")
    p.add_argument("--alpha", type=float, default=0.5, help="exponential smoothing factor")
    p.add_argument("--calibrate-first", action="store_true",
                   help="treat the first frame with a face as the user's neutral face")
    p.add_argument("--pose-aware", action="store_true", help="remove out-of-plane head pose with the head rig")
    p.add_argument("--focal", type=float, help="camera focal length in pixels for --pose-aware")
    p.add_argument("--fps", type=float, default=30.0, help="frame rate of image folders and of --render")
    p.add_argument("--max-frames", type=int, default=MAX_FRAMES_DEFAULT)
    p.set_defaults(func=run)
    return p


def is_sequence(source):
    """Whether consecutive frames of ``source`` show the same face (video, camera) or not (images)."""
    from aam.imageio import is_image_file

    return not (os.path.isdir(source) or (os.path.isfile(source) and is_image_file(source)))


def iter_frames(source, max_frames=MAX_FRAMES_DEFAULT):
    """Yield ``(name, rgb_uint8_frame)`` from an image, an image folder, a video or a webcam index."""
    from aam.errors import ImageLoadError
    from aam.imageio import is_image_file, load_image

    if os.path.isdir(source):
        names = sorted(n for n in os.listdir(source) if is_image_file(n))
        if not names:
            raise ImageLoadError(f"{source}: no images in this folder")
        for n in names[:max_frames]:
            yield n, load_image(os.path.join(source, n))
        return
    if os.path.isfile(source) and is_image_file(source):
        yield os.path.basename(source), load_image(source)
        return
    import cv2

    cap = cv2.VideoCapture(int(source) if source.isdigit() else source)
    if not cap.isOpened():
        raise ImageLoadError(f"{source}: cannot open as image, folder, video or camera")
    try:
        k = 0
        while k < max_frames:
            ok, bgr = cap.read()
            if not ok:
                break
            yield f"frame_{k:06d}", cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            k += 1
    finally:
        cap.release()


def _make_solver(args, width, height):
    from animator.solve.expression_db import ExpressionDatabase
    from animator.solve.solver import PoseAwareSolver, WeightSolver

    smoothing = None if args.smoothing == "none" else args.smoothing
    head = None
    if args.pose_aware or args.render or not args.db:
        from animator.rig.head import default_head
        head = default_head(progress=lambda d, t, m: print(f"[head {d}/{t}] {m}", file=sys.stderr))
    if args.pose_aware:
        from animator.solve.projection import Camera
        cam = Camera(width=width, height=height, focal=args.focal or float(width))
        return PoseAwareSolver(head, camera=cam, smoothing=smoothing, alpha=args.alpha), head
    db = ExpressionDatabase.load(args.db) if args.db else ExpressionDatabase.from_head(head)
    return WeightSolver(db, smoothing=smoothing, alpha=args.alpha), head


class _VideoOut:
    """The driven head rendered into a video, created on the first frame."""

    def __init__(self, path, head, fps):
        from animator.render import renderer as R  # GL needed only here

        self.path, self.head, self.fps = path, head, fps
        self.r = R.HeadRenderer(width=640, height=480)
        self.r.set_mesh(head.vertices, head.faces, uvs=head.uvs)
        self.writer = None

    def add(self, actions):
        import cv2

        v = self.head.blend(actions)
        self.r.update_vertices(v)
        img = self.r.render()
        if self.writer is None:
            fourcc = cv2.VideoWriter_fourcc(*("mp4v" if self.path.lower().endswith(".mp4") else "MJPG"))
            self.writer = cv2.VideoWriter(self.path, fourcc, self.fps, (img.shape[1], img.shape[0]))
            if not self.writer.isOpened():
                raise OSError(f"{self.path}: cannot open a video writer")
        self.writer.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))

    def close(self):
        if self.writer is not None:
            self.writer.release()
        self.r.release()


def run(args):
    """Run the ``animate`` command; returns the process exit status."""
    from aam.atomic import atomic_write_text
    from aam.detection import RotationInvariantDetector
    from aam.tracking import FaceTracker
    from aam.errors import WorkbenchError
    from aam.model_io import load_aam
    from aam.placement import place_shape

    try:
        model = load_aam(args.model)
    except WorkbenchError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    tracker = FaceTracker(RotationInvariantDetector(max_roll_deg=90), template=model.template)
    solver = head = video = None
    rows = []
    prev = None
    calibrated = False
    track = is_sequence(args.source)  # a folder of photos: every image is a new face
    t_start = time.perf_counter()
    try:
        for k, (name, frame) in enumerate(iter_frames(args.source, args.max_frames)):
            if solver is None:
                solver, head = _make_solver(args, frame.shape[1], frame.shape[0])
                n_expected = solver.n_points if hasattr(solver, "n_points") else solver.db.n_points
                if n_expected != model.n_points:
                    print(f"error: the model has {model.n_points} points, the expression database {n_expected}",
                          file=sys.stderr)
                    return 2
                if args.render:
                    video = _VideoOut(args.render, head, args.fps)
            init = prev
            if init is None:
                det = tracker.update(frame)
                if det is not None:
                    init = place_shape(model.reference_shape, det, model.template)
            if init is None:
                rows.append([k, name, 0] + [""] * (len(ACTIONS) + len(EXPRESSIVE_ACTIONS) + 1))
                if video is not None:
                    video.add(np.zeros(len(EXPRESSIVE_ACTIONS)))
                continue
            fit = model.fit(frame, init, fitter=args.fitter, max_iters=args.max_iters, record_costs=False)
            shape = fit.shape
            if args.calibrate_first and not calibrated and hasattr(solver, "calibrate_neutral"):
                solver.calibrate_neutral(shape)
                calibrated = True
            res = solver.solve(shape, dt=1.0 / args.fps)
            prev = shape if (track and np.all(np.isfinite(shape))) else None
            if prev is not None:
                tracker.update_from_shape(prev)
            elif not track:
                tracker.reset()
            rows.append([k, name, 1] + [f"{w:.6f}" for w in res.weights] + [f"{b:.6f}" for b in res.actions]
                        + [f"{res.residual:.6g}"])
            if video is not None:
                video.add(res.actions)
    except WorkbenchError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    finally:
        if video is not None:
            video.close()
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["frame", "source", "face"] + list(ACTIONS) + [f"b_{a}" for a in EXPRESSIVE_ACTIONS] + ["residual"])
    w.writerows(rows)
    atomic_write_text(args.out, buf.getvalue())
    n_face = sum(1 for r in rows if r[2] == 1)
    print(f"{len(rows)} frames, face in {n_face}, {time.perf_counter() - t_start:.1f} s -> {args.out}", file=sys.stderr)
    return 0
