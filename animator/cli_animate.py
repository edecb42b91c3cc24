"""``aam-workbench animate model.aam SOURCE --out weights.csv [--render out.mp4]``.

For every frame of SOURCE (an image, a folder of images, a video file, or a webcam index such as
``0``, read by :func:`animator.live.sources.open_source`): one call of
:meth:`animator.face_pipeline.FacePipeline.process` (detect or track the face, place the model's
reference shape on it at several box scales or start from the last fitted shape, fit the AAM,
judge the fit, solve the basic-action weights), then one CSV row per frame (a frame without an
accepted fit has ``face`` 0 and says why in ``no_face_reason``). The defaults are the Animate
tab's (:data:`animator.face_pipeline.ANIMATE_SETTINGS`), so both give the same weights; the
fitter is the model's best on an image or folder and its quickest on a video or camera, and of
several faces a still's largest is taken, a video's best-scored
(:func:`animator.face_pipeline.animate_settings`).
With ``--render`` the default head, driven by the weights, is rendered with the skin shader into a
video (needs :mod:`animator.render.renderer` and an OpenGL context; imported only then);
``--head-maps DIR`` gives it a custom head's albedo/normal/roughness PNGs
(:func:`animator.render.maps.load_head_maps`; a bad file stops the command before any work, with
a message naming the file).

The expression database comes from ``--db`` (a file saved by
:meth:`animator.solve.expression_db.ExpressionDatabase.save`) or, by default, from the default head's
rig. ``--pose-aware`` uses :class:`animator.solve.solver.PoseAwareSolver` with a pinhole camera whose
focal length is ``--focal`` (default: the frame width, about a 53 degree webcam).
"""

import csv
import io
import sys
import time

from animator.face_pipeline import ANIMATE_SETTINGS, FITTER_HELP, STILLS_SETTINGS, animate_settings, fitter_name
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
    p.add_argument("--quality", default=None, help="--render quality preset: draft or high (animator.render.quality)")
    p.add_argument("--head-maps", metavar="DIR",
                   help="--render the head with its own maps: a folder with albedo.png, normal.png and/or "
                        "roughness.png (square PNGs of one size, through the mesh UVs)")
    p.add_argument("--db", help="expression database (.json/.npz), or 'project' for the performer's database "
                   "beside the model (model.aam -> model.expressions.json); default: derived from the default head")
    p.add_argument("--fitter", type=fitter_name, default=None, metavar="FITTER",
                   help=FITTER_HELP + f" (default: {STILLS_SETTINGS['fitter']} for an image or folder, "
                                      f"{ANIMATE_SETTINGS['fitter']} for a video or camera)")
    p.add_argument("--max-iters", type=int, default=ANIMATE_SETTINGS["max_iters"],
                   help="iterations per scale of the AAM fitters (fast, accurate); "
                        "after a cascade the model's one refinement iteration runs")
    p.add_argument("--start-scales", type=float, nargs="+", default=list(ANIMATE_SETTINGS["start_scales"]),
                   help="a fit from a detection starts from the face box scaled by each and keeps the best")
    p.add_argument("--face", choices=("best", "largest"), default=None,
                   help="which of several detected faces to take: the highest detector score, or the largest "
                        f"(default: {STILLS_SETTINGS['face_choice']} for an image or folder, "
                        f"{ANIMATE_SETTINGS['face_choice']} for a video or camera)")
    p.add_argument("--face-box", type=face_box_arg, metavar="X,Y,W,H",
                   help="take the detected face that overlaps this box (pixels): in every image of a folder; "
                        "in a video or camera until a face is fitted, which the track then follows")
    p.add_argument("--smoothing", choices=("none", "exponential", "one_euro"), default="none")
    p.add_argument("--alpha", type=float, default=0.5, help="exponential smoothing factor")
    p.add_argument("--calibrate-first", action="store_true",
                   help="treat the first frame with a face as the user's neutral face")
    p.add_argument("--pose-aware", action="store_true", help="remove out-of-plane head pose with the head rig")
    p.add_argument("--equal-point-weights", action="store_true",
                   help="2-D solver: weigh every landmark equally (the paper's solve) instead of the jaw contour at 0.3")
    p.add_argument("--focal", type=float, help="camera focal length in pixels for --pose-aware")
    p.add_argument("--fps", type=float, default=30.0, help="frame rate of image folders and of --render")
    p.add_argument("--max-frames", type=int, default=MAX_FRAMES_DEFAULT)
    from animator.export.cli import add_export_arguments
    add_export_arguments(p)  # --export, --export-format, --arkit-names, --channels, --stream
    p.set_defaults(func=run)
    return p


def face_pipeline_from_args(args, model, solver, continuous):
    """The per-frame :class:`~animator.face_pipeline.FacePipeline` of the command's parsed options.

    ``continuous``: whether the source is a video or camera (the source's ``continuous``), which
    picks the default fitter and face choice (:func:`animator.face_pipeline.animate_settings`).
    Public so that what measures "what ``animate`` gives" (``benchmarks.weights_photos``) runs the
    same chain.
    """
    from aam.detection import RotationInvariantDetector
    from animator.face_pipeline import FacePipeline

    s = animate_settings(continuous, fitter=args.fitter, face_choice=args.face)
    return FacePipeline(model, solver=solver, detector=RotationInvariantDetector(max_roll_deg=90),
                        fitter=s["fitter"], max_iters=args.max_iters, start_scales=args.start_scales,
                        face_choice=s["face_choice"], calibrate_first=args.calibrate_first)


def solver_from_args(args, width, height):
    """The solver and head of the command's parsed options (:func:`animator.solve.factory.make_solver`).

    Public so that what measures "what ``animate`` gives" (``benchmarks.weights_photos``) maps the
    same options the same way.

    Returns
    -------
    (solver, head or None)
    """
    from animator.solve.factory import make_solver

    return make_solver(width, height, db=args.db, model_path=args.model, smoothing=args.smoothing, alpha=args.alpha,
                       pose_aware=args.pose_aware, focal=args.focal, need_head=bool(args.render),
                       equal_point_weights=args.equal_point_weights)


class _VideoOut:
    """The driven head rendered into a video, created on the first frame."""

    def __init__(self, path, head, fps, quality=None, maps=None):
        from animator.render import renderer as R  # GL needed only here
        from animator.render.materials import head_materials
        from animator.render.quality import quality_preset

        self.path, self.head, self.fps = path, head, fps
        q = quality_preset(quality)
        self.r = R.HeadRenderer(width=640, height=480, samples=q.samples)
        self.r.set_quality(q)
        materials = head_materials(head) if head.parts is not None else None
        self.r.set_mesh(head.vertices, head.faces, uvs=head.uvs, materials=materials)
        if maps is not None:
            self.r.set_surface_maps(maps)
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


def face_box_arg(text):
    """``--face-box`` ``"X,Y,W,H"`` -> ``(x, y, w, h)`` floats (:func:`aam.start_shapes.parse_box`)."""
    import argparse

    from aam.errors import WorkbenchError
    from aam.start_shapes import parse_box
    try:
        return parse_box(text, "--face-box")
    except WorkbenchError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def run(args):
    """Run the ``animate`` command; returns the process exit status.

    Frames come from :func:`animator.live.sources.open_source`; each goes through one
    :class:`animator.face_pipeline.FacePipeline` (configured from the arguments as the Animate
    tab configures its own, :data:`animator.face_pipeline.ANIMATE_SETTINGS`), with the track
    carried over only for videos and cameras.
    """
    from aam.atomic import atomic_write_text
    from aam.errors import WorkbenchError
    from aam.model_io import load_aam

    from animator.export.cli import AnimateExport
    from animator.live.sources import open_source

    try:
        export = AnimateExport.from_args(args)  # bad --export/--stream/--channels fail before any work
        maps = None
        if getattr(args, "head_maps", None):
            if not args.render:
                print("error: --head-maps is for --render (the rendered head's maps)", file=sys.stderr)
                return 2
            from animator.render.maps import load_head_maps
            maps = load_head_maps(args.head_maps)   # a bad map fails before any work, naming its file
        model = load_aam(args.model)
        src = open_source(args.source)
        src.open()
    except WorkbenchError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    face = video = None
    picked = False
    rows = []
    t_start = time.perf_counter()
    dt = 1.0 / (src.fps or args.fps)
    try:
        while len(rows) < args.max_frames:
            frame = src.read()
            if frame is None:
                break
            if face is None:
                h, w = frame.image.shape[:2]
                solver, head = solver_from_args(args, w, h)
                face = face_pipeline_from_args(args, model, solver, src.continuous)
                if args.render:
                    video = _VideoOut(args.render, head, args.fps, args.quality, maps)
            # --face-box picks the face of each still; in a video the face of the frames until one
            # is accepted, which the track then follows
            box = args.face_box if (not src.continuous or not picked) else None
            res = face.process(frame, continuous=src.continuous, dt=dt, face_box=box)
            picked = picked or res.accepted
            export.add(frame, res, solver, head)
            if res.weights is None:
                rows.append([frame.index, frame.name, 0] + [""] * (len(ACTIONS) + len(EXPRESSIVE_ACTIONS) + 1)
                            + [res.reason])
            else:
                r = res.weights
                # ten decimals: the file reproduces the weights to 1e-10 (the Animate tab shows the same)
                rows.append([frame.index, frame.name, 1] + [f"{v:.10f}" for v in r.weights]
                            + [f"{b:.10f}" for b in r.actions] + [f"{r.residual:.6g}", ""])
            if video is not None:
                video.add(res.actions)
    except WorkbenchError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    finally:
        src.close()
        if video is not None:
            video.close()
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["frame", "source", "face"] + list(ACTIONS) + [f"b_{a}" for a in EXPRESSIVE_ACTIONS]
               + ["residual", "no_face_reason"])
    w.writerows(rows)
    atomic_write_text(args.out, buf.getvalue())
    if export.finish(fps=src.fps or args.fps):
        return 2
    n_face = sum(1 for r in rows if r[2] == 1)
    skipped = getattr(src, "skipped", [])
    print(f"{len(rows)} frames, face in {n_face}" + (f", {len(skipped)} unreadable images skipped" if skipped else "")
          + f", {time.perf_counter() - t_start:.1f} s -> {args.out}", file=sys.stderr)
    return 0
