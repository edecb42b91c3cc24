"""The ``aam-workbench`` command line: train, fit, evaluate, animate, demo, gui.

Every command is a thin layer over functions you can call from Python; errors in user input are
printed as one clear line and exit with status 2, never as a traceback.
"""

import argparse
import json
import os
import sys

# Per-frame fitting is many small matrix-vector products: BLAS threads only add contention there.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from aam.errors import WorkbenchError  # noqa: E402


from animator.face_pipeline import FITTER_CHOICES, FITTER_HELP, fitter_name  # noqa: E402,F401  (--fitter, shared with animate)


def _add_train(sub):
    p = sub.add_parser("train", help="train an AAM from a labelled folder or a labelling project")
    p.add_argument("data", nargs="+", help="folder(s) of images with same-named .pts/.asf files, or labelling "
                                           "project folders; several are pooled (one template)")
    p.add_argument("--out", required=True, help="the .aam file to write")
    p.add_argument("--template", help="template name (ibug68, imm73) or file; default: guessed from the point count")
    p.add_argument("--features", default="igo", choices=["igo", "intensity", "gradient", "hog", "dsift"],
                   help="dense features of the AAM (hog/dsift: 9/8 channels, slower AAM fitting)")
    p.add_argument("--scales", type=float, nargs="+", default=[0.5, 1.0])
    p.add_argument("--n-shape", type=float, nargs="+", default=[5, 15], help="per scale: count, or variance fraction < 1")
    p.add_argument("--n-appearance", type=float, nargs="+", default=[50, 150])
    p.add_argument("--diagonal", type=float, default=150.0, help="reference shape bounding-box diagonal (px)")
    p.add_argument("--mirror", action="store_true", help="also train on mirrored images")
    p.add_argument("--fitter-stages", type=int, default=4, metavar="N",
                   help="also learn a cascaded regression fitter of N stages (0-10; default 4, as the Train tab): "
                        "the model then fits with 'cascade' (fast) and 'cascade+accurate' (best); "
                        "0 for the AAM fitters alone (trains in seconds instead of about a minute for 800 faces)")
    p.add_argument("--fitter-perturbations", type=int, default=None, metavar="K",
                   help="perturbed starts per training image for the cascade (default 8)")
    p.set_defaults(func=cmd_train)


def _counts(values):
    return [int(v) if float(v) >= 1 else float(v) for v in values]


def load_training_data(data, template=None):
    """``(items, template)`` for a labelled folder or a labelling project.

    ``items`` is a list of ``(image_path, shape)`` pairs, shapes already read.
    """
    from aam.dataset import find_labelled_images, guess_template
    from aam.templates import get_template

    if os.path.isfile(os.path.join(data, "project.json")):
        from labeler.project import Project

        project = Project.open(data)
        pairs = project.verified_items()
        return [(str(a), np.asarray(b)) for a, b in pairs], project.template
    items = find_labelled_images(data)
    tmpl = get_template(template) if template else guess_template(items)
    pairs = []
    for it in items:
        pairs.append((it.image_path, it.load_shape(tmpl.n_points)))
    return pairs, tmpl


def cmd_train(args):
    """``aam-workbench train``."""
    from aam.model_io import save_aam
    from aam.training import train_aam

    from .progress import TextProgress

    if not 0 <= args.fitter_stages <= 10:
        raise WorkbenchError(f"--fitter-stages must be 0 to 10, got {args.fitter_stages}")
    if args.fitter_perturbations is not None and args.fitter_perturbations < 1:
        raise WorkbenchError(f"--fitter-perturbations must be at least 1, got {args.fitter_perturbations}")
    pairs, tmpl, folders = [], None, []
    for folder in args.data:
        more, t = load_training_data(folder, args.template)
        folders.append({"path": os.path.abspath(folder), "n": len(more)})
        if tmpl is not None and (t.n_points != tmpl.n_points or t.name != tmpl.name):
            raise WorkbenchError(f"{folder}: {t.n_points}-point template {t.name}, the other folders' is "
                                 f"{tmpl.name} ({tmpl.n_points} points)")
        tmpl = tmpl or t
        pairs += more
    if len(pairs) < 2:
        raise WorkbenchError(f"{', '.join(args.data)}: need at least 2 labelled images to train, found {len(pairs)}")
    extra = f", cascade of {args.fitter_stages} stages" if args.fitter_stages else ""
    print(f"training on {len(pairs)} images, template {tmpl.name}, features {args.features}{extra}", file=sys.stderr)
    cascade_kw = {} if args.fitter_perturbations is None else {"cascade_perturbations": args.fitter_perturbations}
    model = train_aam([p for p, _ in pairs], [s for _, s in pairs], tmpl, diagonal=args.diagonal,
                      scales=tuple(args.scales), n_shape=_counts(args.n_shape), n_appearance=_counts(args.n_appearance),
                      features=args.features, augment_mirror=args.mirror, cascade_stages=args.fitter_stages,
                      progress=TextProgress(label="train "), **cascade_kw)
    # where the model learnt from, so an evaluation on one of these folders can say it measures
    # training error (benchmarks.from_detector.trained_on)
    model.provenance["training_folders"] = folders
    save_aam(model, args.out)
    print(f"wrote {args.out} ({model.provenance['train_seconds']:.1f} s; best fitter {model.best_fitter})")
    return 0


def _add_fit(sub):
    from animator.face_pipeline import FIT_SETTINGS

    p = sub.add_parser("fit", help="fit a model to images and write the landmarks")
    p.add_argument("model", help=".aam model file")
    p.add_argument("images", nargs="+")
    p.add_argument("--init", default="detect", choices=["bbox", "detect"],
                   help="start from the face detector (default) or from --bbox (whole image when omitted)")
    p.add_argument("--bbox", help="x,y,width,height of the face, for --init bbox")
    p.add_argument("--fitter", default=FIT_SETTINGS["fitter"], type=fitter_name, metavar="FITTER",
                   help=FITTER_HELP + " (default: %(default)s)")
    p.add_argument("--max-iters", type=int, default=FIT_SETTINGS["max_iters"],
                   help="iterations per scale of the AAM fitters (fast, accurate); "
                        "after a cascade the model's one refinement iteration runs")
    p.add_argument("--face", default=FIT_SETTINGS["face_choice"], choices=["largest", "best"],
                   help="which of several detected faces to fit (largest, or highest detector score)")
    p.add_argument("--start-scales", type=float, nargs="+", default=list(FIT_SETTINGS["start_scales"]),
                   help="fit from the face box scaled by each and keep the lowest cost")
    p.add_argument("--format", default="pts", choices=["pts", "json"])
    p.add_argument("--out", help="output folder (default: next to each image)")
    from .cluster import add_cluster_arguments
    add_cluster_arguments(p)
    p.set_defaults(func=cmd_fit)


def bbox_start(model, image, bbox=None):
    """The model's reference shape in a face box ``"x,y,width,height"`` (the middle 60 % of the
    image when ``bbox`` is None); returns ``(shape, info)``.

    Raises
    ------
    WorkbenchError
        ``bbox`` is not four numbers with a positive width and height.
    """
    from aam.start_shapes import parse_box, shape_in_box

    if bbox is None:
        h, w = image.shape[:2]
        box = (w * 0.2, h * 0.2, w * 0.6, h * 0.6)
    else:
        box = parse_box(bbox, "--bbox")
    return shape_in_box(model.reference_shape, box), {"bbox": list(box)}


def cmd_fit(args):
    """``aam-workbench fit``: one :meth:`FacePipeline.process <animator.face_pipeline.FacePipeline.process>`
    per image; a fit the component rejects is reported and not written. With ``--workers`` or
    ``--scheduler`` the images are fitted on a Dask cluster (:func:`labeler.batch.fit_on_cluster`)."""
    from .cluster import cluster_requested

    if cluster_requested(args):
        from .batch import fit_on_cluster

        return fit_on_cluster(args, start_fn=bbox_start)
    from aam.atomic import atomic_write_json
    from aam.imageio import load_image
    from aam.landmarks import write_pts
    from aam.model_io import load_aam

    model = load_aam(args.model)
    from animator.face_pipeline import fit_pipeline

    face = fit_pipeline(model, fitter=args.fitter, max_iters=args.max_iters, face_choice=args.face,
                        start_scales=tuple(args.start_scales))
    failures = 0
    for path in args.images:
        try:
            image = load_image(path)
            if args.init == "detect":
                res = face.process(image)
                info = None if res.detection is None else res.detection.to_dict()
            else:
                init, info = bbox_start(model, image, args.bbox)
                res = face.process(image, start_shape=init)
        except WorkbenchError as e:
            msg = str(e)  # batch runs: every line names its file
            print(f"error: {msg if path in msg else f'{path}: {msg}'}", file=sys.stderr)
            failures += 1
            continue
        if not res.accepted:
            print(f"error: {path}: {res.reason}", file=sys.stderr)
            failures += 1
            continue
        folder = args.out or os.path.dirname(os.path.abspath(path))
        os.makedirs(folder, exist_ok=True)
        stem = os.path.splitext(os.path.basename(path))[0]
        if args.format == "pts":
            out = os.path.join(folder, stem + ".pts")
            write_pts(out, res.shape)
        else:
            out = os.path.join(folder, stem + ".json")
            atomic_write_json(out, {"image": os.path.basename(path), "template": model.template.name,
                                    "points": res.shape.tolist(), "n_iters": res.n_iters,
                                    "converged": res.converged, "final_cost": res.cost, "init": info})
        print(out)
    return 1 if failures else 0


def _add_evaluate(sub):
    from animator.face_pipeline import FIT_SETTINGS

    p = sub.add_parser("evaluate", help="fit a model to a labelled folder and report NME, AUC, failures, speed")
    p.add_argument("model")
    p.add_argument("data", help="folder of images with .pts/.asf ground truth")
    p.add_argument("--init", default="perturbed",
                   help="perturbed (default: 4%% similarity noise, seeded by image index), detect (the fit "
                        "command's detector and fit, on the face overlapping the annotation), or a JSON file of "
                        "start shapes")
    p.add_argument("--fitter", default=FIT_SETTINGS["fitter"], type=fitter_name, metavar="FITTER",
                   help=FITTER_HELP + " (default: %(default)s)")
    p.add_argument("--limit", type=int, help="only the first N images")
    p.add_argument("--json", action="store_true", help="print one JSON line")
    from .cluster import add_cluster_arguments
    add_cluster_arguments(p)
    p.set_defaults(func=cmd_evaluate)


def load_start_shapes(path):
    """Start shapes from a JSON file, keyed by image file stem.

    Two layouts: ``{"images": [{"image": name, "init_procrustes" or "init": pts, "gt": pts}, ...]}``
    (``../shared/benchmarks``' file; ``gt`` optional) or ``{name: pts, ...}``. Points are lists of
    ``[x, y]`` 0-based pixels.

    Returns
    -------
    dict
        ``{stem: (init (N, 2) float64, gt (N, 2) float64 or None)}``.

    Raises
    ------
    aam.errors.LandmarkFileError
        The file cannot be read, is not JSON, or an entry is malformed; the message names the file
        and the entry.
    """
    from aam.errors import LandmarkFileError

    def bad(problem):
        return LandmarkFileError(f"{path}: malformed start shapes ({problem})")

    def points(value, where):
        ok = (isinstance(value, list) and len(value) >= 1
              and all(isinstance(p, list) and len(p) == 2
                      and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in p) for p in value))
        if not ok:
            raise bad(f"{where} must be a list of [x, y] points")
        a = np.asarray(value, dtype=np.float64)
        if not np.all(np.isfinite(a)):
            raise bad(f"{where} has non-finite coordinates")
        return a

    try:
        with open(path, encoding="utf-8") as f:
            d = json.load(f)
    except (OSError, ValueError, RecursionError) as e:
        raise LandmarkFileError(f"{path}: cannot read start shapes ({e})") from None
    out = {}
    if isinstance(d, dict) and "images" in d:
        if not isinstance(d["images"], list):
            raise bad("'images' must be a list")
        for k, e in enumerate(d["images"]):
            if not isinstance(e, dict) or not isinstance(e.get("image"), str):
                raise bad(f"images[{k}] must be an object with an 'image' name")
            key = "init_procrustes" if "init_procrustes" in e else "init"
            if key not in e:
                raise bad(f"{e['image']}: no 'init_procrustes' or 'init' start shape")
            init = points(e[key], f"{e['image']}: {key!r}")
            gt = points(e["gt"], f"{e['image']}: 'gt'") if "gt" in e else None
            if gt is not None and gt.shape != init.shape:
                raise bad(f"{e['image']}: 'gt' has {len(gt)} points, the start shape {len(init)}")
            out[os.path.splitext(e["image"])[0]] = (init, gt)
    elif isinstance(d, dict):
        out = {os.path.splitext(k)[0]: (points(v, repr(k)), None) for k, v in d.items()}
    else:
        raise bad("expected an object")
    return out


def map_to_image(shape, file_gt, gt):
    """Map a start shape given in another resolution of the image onto this one.

    Uses the ground truth stored with the start shapes: each axis' scale is fitted between the two
    ground truths (0-based pixel centres: ``x' + 0.5 = (x + 0.5) * s``). Identity when they agree.
    """
    if file_gt is None or np.allclose(file_gt, gt, atol=1e-6):
        return shape
    s = [np.sum((file_gt[:, k] + 0.5) * (gt[:, k] + 0.5)) / np.sum((file_gt[:, k] + 0.5) ** 2) for k in (0, 1)]
    return (shape + 0.5) * s - 0.5


def evaluate(model, data, init="perturbed", fitter="best", limit=None, progress=None, details=None,
             pipeline=None):
    """Fit ``model`` to every labelled image of ``data``; return a JSON-ready summary dict.

    ``init="detect"`` runs the ``fit`` command's :class:`~animator.face_pipeline.FacePipeline`
    (:func:`animator.face_pipeline.fit_pipeline`) with the detected face that overlaps the annotation most (none: a
    miss, counted in ``misses`` and scored as a failure); ``"perturbed"`` and start-shape files fit from those shapes.

    Parameters
    ----------
    model : aam.model.AAM
    data : str
        Folder of labelled images.
    init : str
        ``"perturbed"``, ``"detect"`` or the path of a start-shape JSON file.
    fitter : str
        A fitter name of the model, ``"best"`` or ``"quickest"``.
    limit : int, optional
        Only the first ``limit`` images.
    progress : callable, optional
        ``progress(done, total, message)``.
    details : list, optional
        When given, one dict per image is appended: ``image`` (path), ``nme`` (NaN for a miss),
        ``fit_ms``, ``initial_shape`` and ``fitted_shape`` (lists of [x, y], None for a miss) and,
        with ``init="detect"``, ``reason`` (why there is no accepted fit, "" when accepted),
        ``n_faces``, ``detect_ms`` and ``detection`` (the chosen face's ``to_dict()``, None for a miss): what a
        benchmark needs to find out why an image fails.
    pipeline : animator.face_pipeline.FacePipeline, optional
        With ``init="detect"``: this chain instead of :func:`~animator.face_pipeline.fit_pipeline`'s
        (a benchmark comparing settings; the command always uses the default).
    """
    import time

    from aam.dataset import find_labelled_images
    from aam.imageio import to_gray
    from aam.metrics import nme, summary
    from aam.start_shapes import perturbed_start

    items = find_labelled_images(data)[:limit]
    starts = load_start_shapes(init) if init not in ("perturbed", "detect") else None
    errors, times, misses, skipped, rejected = [], [], 0, 0, 0
    from animator.face_pipeline import fit_pipeline

    face = None
    if init == "detect":
        face = pipeline if pipeline is not None else fit_pipeline(model, fitter=fitter)
    for i, it in enumerate(items):
        image, gt = it.load(model.n_points)
        if init == "detect":
            # the detection overlapping the annotated face (none: a miss), then the fit command's chain
            from animator.face_pipeline import shape_box

            res = face.process(image, face_box=shape_box(gt))
            if details is not None:
                details.append({"image": it.image_path, "reason": res.reason, "n_faces": res.n_faces,
                                "detection": None if res.detection is None else res.detection.to_dict(),
                                "initial_shape": _listed(res.initial_shape), "fitted_shape": _listed(res.fitted_shape),
                                "fit_ms": res.timings["fit"] if res.fitted_shape is not None else float("nan"),
                                "detect_ms": res.timings["detect_track"]})
            if res.fitted_shape is None:
                misses += 1
                errors.append(float("nan"))  # a missed face is a failure (aam.metrics)
                if details is not None:
                    details[-1]["nme"] = float("nan")
                if progress:
                    progress(i + 1, len(items), f"{os.path.basename(it.image_path)} no face: {res.reason}")
                continue
            rejected += not res.accepted
            times.append(res.timings["fit"])
            errors.append(nme(res.fitted_shape, gt, model.template))
            if details is not None:
                details[-1]["nme"] = errors[-1]
        else:
            gray = to_gray(image, np.float32)
            if init == "perturbed":
                s0 = perturbed_start(model.reference_shape, gt, seed=i)
            else:
                key = os.path.splitext(os.path.basename(it.image_path))[0]
                if key not in starts:
                    skipped += 1
                    continue
                s0 = map_to_image(*starts[key], gt)
            t = time.perf_counter()
            r = model.fit(gray, s0, fitter=fitter, record_costs=False)
            times.append((time.perf_counter() - t) * 1000.0)
            errors.append(nme(r.shape, gt, model.template))
            if details is not None:
                details.append({"image": it.image_path, "nme": errors[-1], "fit_ms": times[-1],
                                "initial_shape": _listed(s0), "fitted_shape": _listed(r.shape)})
        if progress:
            progress(i + 1, len(items), f"{os.path.basename(it.image_path)} nme {errors[-1]:.3f}")
    out = summary(errors)
    out.update({"fit_ms_median": float(np.median(times)) if times else None, "fitter": model.resolve_fitter(fitter),
                "init": init,
                "images": len(items), "misses": misses, "skipped": skipped})
    if init == "detect":
        out["rejected"] = rejected  # fits the component's judge rejected (scored as fitted)
    return out


def _listed(shape):
    """An ``(N, 2)`` shape as a list of [x, y] (None stays None), for JSON."""
    return None if shape is None else np.asarray(shape, dtype=np.float64).tolist()


def cmd_evaluate(args):
    """``aam-workbench evaluate``."""
    from aam.model_io import load_aam

    from .progress import TextProgress

    from .cluster import cluster_requested

    if cluster_requested(args):
        from .batch import evaluate_on_cluster

        starts = load_start_shapes(args.init) if args.init not in ("perturbed", "detect") else None
        out = evaluate_on_cluster(args.model, args.data, args.init, args.fitter, args.limit,
                                  None if args.json else TextProgress(label="fit "), args.workers, args.scheduler,
                                  starts=starts, map_fn=map_to_image)
    else:
        model = load_aam(args.model)
        out = evaluate(model, args.data, args.init, args.fitter, args.limit,
                       None if args.json else TextProgress(label="fit "))
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:>20}: {v}")
    return 0


def _add_annotate(sub):
    from animator.face_pipeline import FIT_SETTINGS

    from .batch import ANNOTATE_FORMATS

    p = sub.add_parser("annotate", help="pre-annotate a collection of images (detect, place, fit) into a "
                                        "labelling project or landmark files; resumable, optionally on a Dask cluster")
    p.add_argument("model", help=".aam model file")
    p.add_argument("images", nargs="+", help="image files and folders (walked recursively)")
    p.add_argument("--out", required=True, help="labelling project folder (created or resumed), or output folder")
    p.add_argument("--format", default="project", choices=ANNOTATE_FORMATS,
                   help="project: 'auto' records the GUI opens (default); pts/json: one file per face; "
                        "coco: per-image .json and one annotations.coco.json. Rejected fits go to review")
    p.add_argument("--fitter", default=FIT_SETTINGS["fitter"], type=fitter_name, metavar="FITTER",
                   help=FITTER_HELP + " (default: %(default)s)")
    p.add_argument("--max-iters", type=int, default=FIT_SETTINGS["max_iters"],
                   help="iterations per scale of the AAM fitters (fast, accurate); "
                        "after a cascade the model's one refinement iteration runs")
    p.add_argument("--face", default=FIT_SETTINGS["face_choice"], choices=["largest", "best"])
    p.add_argument("--start-scales", type=float, nargs="+", default=list(FIT_SETTINGS["start_scales"]))
    p.add_argument("--window", type=int, help="tasks in flight on a cluster, each of as many images as take about "
                                               "a second (default: 4 per worker thread)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON line")
    from .cluster import add_cluster_arguments
    add_cluster_arguments(p)
    p.set_defaults(func=cmd_annotate)


def cmd_annotate(args):
    """``aam-workbench annotate``: :func:`labeler.batch.annotate`; exit status 1 when any image failed."""
    from .batch import annotate
    from .cluster import cluster_requested
    from .progress import TextProgress

    cluster_requested(args)  # both options, or a bad count: fail before any work
    out = annotate(args.model, args.images, args.out, args.format, workers=args.workers, scheduler=args.scheduler,
                   fitter=args.fitter, max_iters=args.max_iters, face_choice=args.face,
                   start_scales=args.start_scales, window=args.window, progress=TextProgress(label="annotate "))
    if args.json:
        print(json.dumps(out))
    else:
        print(f"{out['ok']} annotated, {out['review']} to review, {out['failed']} failed, {out['skipped']} already "
              f"done, {out['per_second']} images/s -> {out['out']}")
    return 1 if out["failed"] else 0


def _add_gui(sub):
    p = sub.add_parser("gui", help="open the workbench window")
    p.add_argument("project", nargs="?", help="labelling project folder to open")
    p.set_defaults(func=cmd_gui)


def cmd_gui(args):
    """``aam-workbench gui``."""
    from labeler.app import run_gui

    return run_gui(args.project)


def build_parser():
    """The argument parser with every subcommand."""
    parser = argparse.ArgumentParser(prog="aam-workbench", description="Label faces, train Active Appearance Models, "
                                     "fit them and drive a skin-shaded 3-D head.")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_train(sub)
    _add_fit(sub)
    _add_evaluate(sub)
    _add_annotate(sub)
    _add_gui(sub)
    for module in ("animator.cli_animate", "sample_projects.demo", "sample_projects.materialise", "labeler.video_import"):
        try:
            mod = __import__(module, fromlist=["add_parser"])
        except ModuleNotFoundError as e:  # an optional part not installed; a bug inside it must still show
            if e.name != module:
                raise
            continue
        p = mod.add_parser(sub)
        if module == "animator.cli_animate":
            _add_cluster_to_animate(p)
    return parser


def _add_cluster_to_animate(p):
    """``animate --workers N | --scheduler ADDRESS`` (the option lives here: animator never imports labeler)."""
    from .cluster import add_cluster_arguments

    add_cluster_arguments(p)
    run = p.get_default("func")

    def run_animate(args):
        from .cluster import cluster_requested

        if cluster_requested(args):
            from .batch import animate_on_cluster

            return animate_on_cluster(args)
        return run(args)

    p.set_defaults(func=run_animate)


def main(argv=None):
    """Entry point of the ``aam-workbench`` console script."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args) or 0
    except WorkbenchError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
