"""``aam-workbench demo``: from a fresh machine to an animated head in one command.

Stages (each timed and printed):

1. **materialise** the sample project into the user's cache (:mod:`sample_projects.materialise`;
   rendered once, then reused);
2. **train** an AAM on the verified images (:func:`aam.training.train_aam`) -> ``model.aam``;
3. **fit** the held-out images, one :meth:`animator.face_pipeline.FacePipeline.process` each
   (:func:`face_pipeline`, the same the Animate tab gets): rotation-invariant face detection,
   the model's reference shape placed on the face (placement constants calibrated on the
   training images) at four box scalings, AAM fitting, judging, solving;
4. **solve**: the weights of every accepted fit -> ``weights.csv``: with the
   pose-aware solver on the head rig (default), or with the paper's Eq. 1
   (:class:`animator.solve.solver.WeightSolver`) on an expression database trained from the project's
   tagged images (paper §3.3) or derived from the rig; both are measured against the true
   weights of a rendered sample (the other solver on the same fitted shapes);
5. **render** the default head driven by the solved weights, pre-integrated skin beside
   Lambert + Phong (the paper's Fig. 8) -> ``frames/*.png``; ``fits/*.png`` show each held-out
   image with its fitted landmarks.

Without ``--headless`` and with a display, the workbench window then opens on the sample
project with the trained model in the Animate tab. With no display it says so and stays
headless.
"""

import csv
import io
import os
import sys
import time

import numpy as np

from aam.errors import WorkbenchError
from aam.placement import MULTI_START_SCALES

#: Small enough to train in well under a minute on two cores, good enough to fit 320-px renders.
DEMO_TRAINING = {"diagonal": 130.0, "scales": (0.5, 1.0), "n_shape": (10, 20), "n_appearance": (40, 100),
                 "features": "igo"}
RENDER_SIZE = (480, 400)
HOLDOUT_EVERY = 5  # every 5th rendered image is held out (20 %)


def add_parser(subparsers):
    """Register ``demo`` on an ``argparse`` sub-parsers object (called by :mod:`labeler.cli`)."""
    from .materialise import list_samples

    p = subparsers.add_parser("demo", help="materialise a sample, train, fit, solve and render the head (one command)",
                              description=__doc__.splitlines()[0])
    p.add_argument("--headless", action="store_true", help="do not open the window, only write the files")
    p.add_argument("--out", default=".", help="folder for model.aam, weights.csv, frames/ and fits/ (default: here)")
    p.add_argument("--sample", default="synthetic-head", choices=list_samples())
    p.add_argument("--n-images", type=int, help="rendered images in the synthetic sample (reduced runs; >= 7)")
    p.add_argument("--max-frames", type=int, default=24, help="held-out images to fit, solve and render at most")
    p.add_argument("--solver", choices=("pose-aware", "2d"), default="pose-aware",
                   help="weights that drive the head: pose-aware (head rig, removes head turns; default) or the "
                        "paper's 2-D solver on the expression database")
    p.add_argument("--db", choices=("tagged", "rig"), default="tagged",
                   help="expression database of the 2-D solver: trained from the tagged images (paper 3.3, default) "
                        "or derived from the head rig")
    p.add_argument("--fitter", choices=("fast", "accurate"), default="accurate")
    p.add_argument("--refresh", action="store_true", help="materialise the sample again even if cached")
    p.set_defaults(func=run)
    return p


def display_available():
    """Whether a window can be opened (an X or Wayland display that answers, or not Linux)."""
    if not sys.platform.startswith("linux"):
        return True
    if os.environ.get("QT_QPA_PLATFORM", "") in ("offscreen", "minimal"):
        return False
    if os.environ.get("WAYLAND_DISPLAY"):
        return True
    disp = os.environ.get("DISPLAY", "")
    if not disp:
        return False
    # xcb aborts the process when the display does not answer: probe its socket first
    if disp.startswith(":"):
        num = disp[1:].split(".")[0]
        return os.path.exists(f"/tmp/.X11-unix/X{num}")
    return True  # a remote display (host:0); trust it


class _Stages:
    """Per-stage wall-clock timings, printed as they finish."""

    def __init__(self, stream):
        self.stream = stream
        self.seconds = {}

    def start(self, name):
        self._name, self._t0 = name, time.perf_counter()
        print(f"== {name}", file=self.stream, flush=True)

    def stop(self, note=""):
        dt = time.perf_counter() - self._t0
        self.seconds[self._name] = round(dt, 2)
        print(f"   {self._name}: {dt:.1f} s{(' - ' + note) if note else ''}", file=self.stream, flush=True)


def split_items(project, truth):
    """``(train, held_out)``: lists of ``(image_path, shape or None, record)``.

    A rendered sample holds out every :data:`HOLDOUT_EVERY`-th verified image; a sample with few
    verified images (the photos) trains on all of them and fits its unlabelled images.
    """
    verified, unlabelled = [], []
    for i in range(len(project)):
        rec = project.record(i)
        item = (project.image_path(i), rec.points.copy(), rec)
        if rec.status == "verified" and rec.n_labelled == project.template.n_points:
            verified.append(item)
        elif rec.status == "unlabelled":
            unlabelled.append((item[0], None, rec))
    if truth is not None and len(verified) >= HOLDOUT_EVERY:
        held = [it for k, it in enumerate(verified) if k % HOLDOUT_EVERY == HOLDOUT_EVERY - 1]
        train = [it for k, it in enumerate(verified) if k % HOLDOUT_EVERY != HOLDOUT_EVERY - 1]
        return train, held + unlabelled
    return verified, unlabelled


def make_solvers(train, head, project, truth, db="tagged"):
    """The weight solvers the demo runs: ``({name: solver_for(image_size)}, {name: description})``.

    * ``pose-aware``: :class:`animator.solve.solver.PoseAwareSolver` on the head rig with the sample's
      camera (the renderer's focal length for rendered samples, the image width for photos):
      removes the out-of-plane head pose, so a turned or nodding head does not read as an
      expression;
    * ``2d``: the paper's Eq. 1 (:class:`animator.solve.solver.WeightSolver`) on the expression
      database trained from the tagged training images (``db="tagged"``), or derived from the rig.
    """
    import math

    from animator.solve.projection import Camera
    from animator.solve.solver import PoseAwareSolver, WeightSolver

    edb, db_note = build_expression_db(train, head, db)
    two_d = WeightSolver(edb)
    cache = {}
    if truth is not None and "fov_y" in truth:
        W, H = truth["image_size"]
        focal = (H / 2.0) / math.tan(math.radians(truth["fov_y"]) / 2.0)
        cam_note = f"renderer camera, focal {focal:.0f} px"
    else:
        focal = None
        cam_note = "a camera per photo, focal = image width"

    def pose_aware(size):
        # photos differ in size: each gets its own camera (principal point at its centre)
        w, h = (int(v) for v in size)
        key = (w, h)
        if key not in cache:
            cache[key] = PoseAwareSolver(head, camera=Camera(width=w, height=h, focal=focal or float(w)))
        return cache[key]

    solvers = {"pose-aware": pose_aware, "2d": lambda size: two_d}
    return solvers, {"pose-aware": f"head rig, {cam_note}", "2d": f"expression database {db_note}"}


def _sample_camera(truth):
    """``{"width", "height", "focal"}`` of a rendered sample's camera, or None for photos."""
    import math

    if truth is None or "fov_y" not in truth:
        return None
    W, H = truth["image_size"]
    return {"width": int(W), "height": int(H), "focal": (H / 2.0) / math.tan(math.radians(truth["fov_y"]) / 2.0)}


#: How the demo fits its held-out images, headless and in the Animate tab (:func:`face_pipeline`):
#: independent photos, so no tracking; every orientation bin searched and the largest face
#: taken (false positives on renders are small boxes: a mouth, an eye); four box scalings
DEMO_FACE_SETTINGS = {"max_iters": 30, "start_scales": MULTI_START_SCALES, "face_choice": "largest",
                      "stop_at_first": False, "tracking": False}
DEMO_MAX_ROLL_DEG = 45


def face_pipeline(model, solver, fitter="accurate", placement_calibration=None, detector=None):
    """The :class:`animator.face_pipeline.FacePipeline` the demo fits and solves held-out images with."""
    from aam.detection import RotationInvariantDetector
    from animator.face_pipeline import FacePipeline

    detector = detector or RotationInvariantDetector(max_roll_deg=DEMO_MAX_ROLL_DEG)
    return FacePipeline(model, solver=solver, detector=detector, fitter=fitter,
                        placement_calibration=placement_calibration, **DEMO_FACE_SETTINGS)


def animate_pipeline(model, head, camera=None, placement_calibration=None):
    """The :class:`animator.live.pipeline.LivePipeline` the demo hands to the Animate tab.

    Around the same :func:`face_pipeline` as the headless run (the accurate fitter): with the
    sample's ``camera`` (rendered samples) the weights come from the pose-aware solver, as in the
    headless demo; otherwise the 2-D solver on the rig.
    """
    from animator.live.pipeline import LivePipeline
    from animator.solve.expression_db import ExpressionDatabase
    from animator.solve.solver import WeightSolver

    if camera is not None:
        from animator.solve.projection import Camera
        from animator.solve.solver import PoseAwareSolver

        solver = PoseAwareSolver(head, camera=Camera(width=camera["width"], height=camera["height"],
                                                     focal=camera["focal"]))
    else:
        solver = WeightSolver(ExpressionDatabase.from_head(head))
    return LivePipeline(head=head, face=face_pipeline(model, solver, "accurate", placement_calibration))


def build_expression_db(train, head, which="tagged"):
    """The expression database: from the tagged training shapes, else from the head rig.

    Returns ``(db, description)``.
    """
    from animator.solve.expression_db import ExpressionDatabase

    if which == "tagged":
        tagged = [(s, rec.action) for _, s, rec in train if rec.action]
        try:
            db = ExpressionDatabase.from_tagged(tagged, template="ibug68",
                                                source=f"{len(tagged)} tagged sample images")
            return db, f"trained from {len(tagged)} tagged images ({dict(zip(_actions(), db.counts))})"
        except WorkbenchError as e:
            reason = str(e)
        db = ExpressionDatabase.from_head(head)
        return db, f"derived from the head rig (tagged images not usable: {reason})"
    return ExpressionDatabase.from_head(head), "derived from the head rig"


def _solve_still(solver, shape):
    """``solver``'s weights of one independent image (its temporal state forgotten first, as the
    face pipeline does for a still image)."""
    solver.reset()
    return solver.solve(shape)


def _actions():
    from animator.rig.actions import ACTIONS

    return ACTIONS


def _draw_fit(image, shape, init=None):
    import cv2

    out = np.ascontiguousarray(image).copy()
    scale = max(1, int(round(max(image.shape[:2]) / 400)))
    if init is not None:
        for x, y in init:
            cv2.circle(out, (int(round(x)), int(round(y))), scale, (255, 80, 80), -1, cv2.LINE_AA)
    from aam.templates import IBUG68

    for a, b in IBUG68.edges:
        pa, pb = shape[a], shape[b]
        cv2.line(out, (int(round(pa[0])), int(round(pa[1]))), (int(round(pb[0])), int(round(pb[1]))),
                 (40, 255, 40), scale, cv2.LINE_AA)
    return out


def run_pipeline(sample="synthetic-head", out=".", n_images=None, max_frames=24, db="tagged", fitter="accurate",
                 solver_name="pose-aware", refresh=False, stream=None, progress_factory=None):
    """Run the whole demo without a window; returns a summary dict (also written as ``summary.json``).

    Parameters
    ----------
    sample : str
        Sample name (:func:`sample_projects.materialise.list_samples`).
    out : str
        Output folder (created).
    n_images : int, optional
        Rendered images of the synthetic sample (reduced runs).
    max_frames : int
        Held-out images to fit, solve and render at most.
    db : {"tagged", "rig"}
        Expression database of the 2-D solver.
    solver_name : {"pose-aware", "2d"}
        Which solver's weights go into ``weights.csv`` and drive the head (both are measured).
    fitter : {"fast", "accurate"}
    refresh : bool
        Materialise the sample again.
    stream : file, optional
        Where stage messages go (default stdout).
    progress_factory : callable, optional
        ``progress_factory(label) -> progress(done, total, message)``; default a text bar on stderr.

    Returns
    -------
    dict
        Paths (``model``, ``weights_csv``, ``frames``, ``fits``, ``project``), ``timings_s`` per
        stage, and measurements (``fit_nme_median``, ``weights_mae`` on rendered samples,
        ``detected``...).
    """
    from aam.atomic import atomic_write_json, atomic_write_text
    from aam.imageio import load_image, save_image
    from aam.model_io import load_aam, save_aam
    from aam.training import train_aam

    from .materialise import materialise

    stream = stream or sys.stdout
    if progress_factory is None:
        from labeler.progress import TextProgress

        def progress_factory(label):
            return TextProgress(label=label)

    out = os.path.abspath(out)
    frames_dir, fits_dir = os.path.join(out, "frames"), os.path.join(out, "fits")
    os.makedirs(frames_dir, exist_ok=True)
    os.makedirs(fits_dir, exist_ok=True)
    import re

    # frames of an earlier run into the same folder would mix with this run's: remove ours only
    for folder, pattern in ((frames_dir, r"frame_\d{3}_.*\.png"), (fits_dir, r"\d{3}_.*\.png")):
        for name in os.listdir(folder):
            if re.fullmatch(pattern, name):
                os.unlink(os.path.join(folder, name))
    st = _Stages(stream)
    t_all = time.perf_counter()

    st.start("materialise")
    s = materialise(sample, n_images=n_images, progress=progress_factory("sample "), refresh=refresh)
    project = s.project()
    c = project.counts()
    st.stop(f"{'built' if s.created else 'cached'}: {c['verified']} verified, {c['unlabelled']} unlabelled images "
            f"in {s.folder}")

    st.start("train")
    train, held = split_items(project, s.truth)
    if len(train) < 2:
        raise WorkbenchError(f"sample {sample}: need at least 2 verified images to train, found {len(train)}")
    held = held[:max_frames]
    params = dict(DEMO_TRAINING)
    model = train_aam([p for p, _, _ in train], [sh for _, sh, _ in train], project.template,
                      augment_mirror=True, progress=progress_factory("train  "), **params)
    model_path = os.path.join(out, "model.aam")
    save_aam(model, model_path)
    model = load_aam(model_path)  # what the user gets is what we fit with
    st.stop(f"{len(train)} images (+ mirrored) -> {model_path}")

    st.start("fit")
    from aam.detection import RotationInvariantDetector
    from aam.metrics import nme
    from aam.placement import fit_calibration
    from animator.rig.actions import ACTIONS, EXPRESSIVE_ACTIONS
    from animator.rig.head import default_head

    detector = RotationInvariantDetector(max_roll_deg=DEMO_MAX_ROLL_DEG)
    calibration, cal_note = None, "photo calibration"
    if s.truth is not None:
        # a Haar box sits differently on a rendered face than on a photographed one: calibrate
        # the placement on training renders, whose landmarks are known
        try:
            calibration = fit_calibration([(p, sh) for p, sh, _ in train], detector, project.template,
                                          max_images=12)["constants"]
            cal_note = "placement calibrated on training renders"
        except WorkbenchError as e:
            cal_note = f"placement calibration failed ({e}); photo calibration used"
    head = default_head(progress=progress_factory("head   "))
    solvers, notes = make_solvers(train, head, project, s.truth, db)
    pipelines = {}  # photos differ in size, and the pose-aware solver's camera with them

    def pipeline_for(size):
        if size not in pipelines:
            pipelines[size] = face_pipeline(model, solvers[solver_name](size), fitter, calibration, detector)
        return pipelines[size]

    fits = []
    prog = progress_factory("fit    ")
    for k, (path, gt, rec) in enumerate(held):
        image = load_image(path)
        size = (image.shape[1], image.shape[0])
        res = pipeline_for(size).process(image)   # detect, place, fit, judge, solve: one call
        entry = {"image": os.path.relpath(path, project.folder).replace(os.sep, "/"), "path": path,
                 "face": res.accepted, "detected": res.detection is not None, "gt": gt, "size": size,
                 "reason": res.reason}
        if res.accepted:
            entry.update(shape=res.shape, init=res.initial_shape, n_iters=res.n_iters, weights=res.weights)
            if gt is not None:
                entry["nme"] = float(nme(res.shape, gt, project.template))
            stem = os.path.splitext(os.path.basename(path))[0]
            save_image(os.path.join(fits_dir, f"{k:03d}_{stem}.png"), _draw_fit(image, res.shape, res.initial_shape))
        fits.append(entry)
        prog(k + 1, len(held), os.path.basename(path))
    n_face = sum(e["face"] for e in fits)
    n_detected = sum(e["detected"] for e in fits)
    errs = [e["nme"] for e in fits if "nme" in e]
    st.stop(f"{n_detected}/{len(fits)} faces detected, {n_face} fitted and accepted ({cal_note})"
            + (f", NME median {np.median(errs):.3f}" if errs else ""))

    st.start("solve")
    truth_images = (s.truth or {}).get("images", {})
    rows, abs_err = [], {k: [] for k in solvers}
    for k, e in enumerate(fits):
        true_b = truth_images.get(e["image"], {}).get("weights")
        row = {"frame": k, "image": e["image"], "face": int(e["face"]), "fit_nme": e.get("nme")}
        if e["face"]:
            res = e["weights"]                     # the pipeline's solver: these drive the head
            e["actions"] = res.actions
            row.update(zip(ACTIONS, res.weights.tolist()))
            row.update({f"b_{a}": v for a, v in zip(EXPRESSIVE_ACTIONS, res.actions.tolist())})
            row["residual"] = res.residual
            if true_b is not None:
                for name, solver_for in solvers.items():
                    # the other solver on the same fitted shape, for comparison (a lone image each)
                    other = res if name == solver_name else _solve_still(solver_for(e["size"]), e["shape"])
                    abs_err[name].append(np.abs(other.actions - np.asarray(true_b)))
        if true_b is not None:
            row.update({f"true_b_{a}": v for a, v in zip(EXPRESSIVE_ACTIONS, true_b)})
        rows.append(row)
    cols = (["frame", "image", "face"] + list(ACTIONS) + [f"b_{a}" for a in EXPRESSIVE_ACTIONS]
            + ["residual", "fit_nme"] + ([f"true_b_{a}" for a in EXPRESSIVE_ACTIONS] if truth_images else []))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n", restval="")
    w.writeheader()
    for row in rows:
        w.writerow({k: (f"{v:.6f}" if isinstance(v, float) else v) for k, v in row.items() if v is not None})
    csv_path = os.path.join(out, "weights.csv")
    atomic_write_text(csv_path, buf.getvalue())
    mae_by = {k: float(np.mean(v)) for k, v in abs_err.items() if v}
    mae = mae_by.get(solver_name)
    st.stop(f"{solver_name} solver ({notes[solver_name]}); {len(rows)} rows -> {csv_path}"
            + ("; weights MAE vs truth " + ", ".join(f"{k} {v:.3f}" for k, v in mae_by.items()) if mae_by else ""))

    st.start("render")
    from animator.render.lighting import low_key_environment, sh_irradiance
    from animator.render.materials import head_materials
    from animator.render.renderer import HeadRenderer, RenderError, part_colors

    frame_paths = []
    try:
        r = HeadRenderer(width=RENDER_SIZE[0], height=RENDER_SIZE[1], progress=progress_factory("luts   "))
    except RenderError as e:  # no OpenGL here: the model and weights are still useful
        st.stop(f"skipped: no OpenGL context ({e})")
        r = None
    if r is not None:
        try:
            colors = part_colors(head.parts, head.part_names) if head.parts is not None else None
            # the realistic look (skin regions, brows, hair, irises, lashes), as the Animate tab
            # shows the head; its skin term is what the pair compares
            materials = head_materials(head) if head.parts is not None else None
            r.set_mesh(head.vertices, head.faces, uvs=head.uvs, colors=colors, materials=materials)
            # the Fig. 8 pair under a low-key environment: the everyday one's fill hides most of
            # the skin's scattering into the shadow side
            r.ambient_sh = sh_irradiance(low_key_environment())
            p = r.project_points(head.landmark_points())
            zoom = 0.37 * RENDER_SIZE[1] / float(p[8, 1] - p[36:48, 1].mean())
            prog = progress_factory("render ")
            for k, e in enumerate(fits):
                if "actions" not in e:
                    continue
                r.update_vertices(head.blend(e["actions"]))
                img = r.render_side_by_side(zoom=zoom)
                stem = os.path.splitext(os.path.basename(e["path"]))[0]
                fp = os.path.join(frames_dir, f"frame_{k:03d}_{stem}.png")
                save_image(fp, img)
                frame_paths.append(fp)
                prog(k + 1, len(fits), os.path.basename(fp))
        finally:
            r.release()
        st.stop(f"{len(frame_paths)} frames (pre-integrated skin | Lambert + Phong) -> {frames_dir}")

    summary = {
        "sample": sample, "project": s.folder, "model": model_path, "weights_csv": csv_path,
        "frames": frames_dir, "fits": fits_dir, "n_frames": len(frame_paths), "n_train": len(train),
        "n_held_out": len(fits), "detected": n_detected, "fitted": n_face, "held_out_images": [e["path"] for e in fits],
        "fit_nme_median": float(np.median(errs)) if errs else None,
        "solver": solver_name, "weights_mae": mae, "weights_mae_by_solver": mae_by, "solvers": notes,
        "timings_s": dict(st.seconds, total=round(time.perf_counter() - t_all, 2)),
        "training": {k: (list(v) if isinstance(v, tuple) else v) for k, v in params.items()},
        "placement_calibration": calibration,
        "camera": _sample_camera(s.truth),
    }
    atomic_write_json(os.path.join(out, "summary.json"), summary)
    print("\nwrote", file=stream)
    for label, key in (("model", "model"), ("weights", "weights_csv"), ("frames", "frames"), ("fits", "fits")):
        print(f"  {label:8s} {summary[key]}", file=stream)
    print(f"  {'project':8s} {s.folder}", file=stream)
    print("timings: " + ", ".join(f"{k} {v:.1f} s" for k, v in summary["timings_s"].items()), file=stream)
    return summary


def open_gui(project_folder, model_path, run_on=None, camera=None, placement_calibration=None):
    """Open the workbench on ``project_folder`` with ``model_path`` loaded, showing the Animate tab.

    ``run_on`` (an image or folder) is fitted in the Animate tab at once, so the head moves with
    a real result; ``camera`` and ``placement_calibration`` (from :func:`run_pipeline`'s summary)
    make the tab solve as the headless demo does (:func:`animate_pipeline`). Returns the
    application's exit code.
    """
    from aam.model_io import load_aam
    from labeler.app import get_app, install_excepthook, make_settings
    from labeler.main_window import MainWindow, offer_model

    app = get_app()
    settings = make_settings()
    win = MainWindow(settings)
    install_excepthook(win)
    win.show()
    win.open_project(project_folder)
    model = load_aam(model_path)
    # the Train tab shows the model's modes, the Label tab places with it, the Animate tab fits with it
    win.train_tab.set_model(model)
    win.label_tab.set_project_model(model, len(win.project.verified_indices()) if win.project else 0)
    if not offer_model(win.animator_tab, model):
        win.show_status(f"Model {model_path} loaded in the Train and Label tabs "
                        f"(the Animate tab is not available: {win.animator_reason})")
    win.tabs.setCurrentWidget(win.animator_tab)
    tab = win.animator_tab
    if getattr(tab, "model", None) is model and getattr(tab, "head", None) is not None and hasattr(tab, "pipeline"):
        try:
            # AnimatorTab builds its pipeline lazily only when none is set: give it the demo's
            tab.pipeline = animate_pipeline(model, tab.head, camera, placement_calibration)
        except WorkbenchError as e:
            win.show_status(f"Animate tab keeps its default pipeline: {e}")
    if run_on and hasattr(tab, "run_on"):
        tab.run_on(run_on)
    return app.exec()


def run(args):
    """The ``demo`` command; returns the exit status."""
    headless = args.headless
    if not headless and not display_available():
        print("no display found: running the demo headless (writes the files, opens no window)", file=sys.stderr)
        headless = True
    summary = run_pipeline(args.sample, args.out, n_images=args.n_images, max_frames=args.max_frames, db=args.db,
                           fitter=args.fitter, solver_name=args.solver, refresh=args.refresh)
    if headless:
        return 0
    print("opening the workbench on the sample project (Animate tab) ...", file=sys.stderr)
    first = next((f for f in summary.get("held_out_images", [])), None)
    return open_gui(summary["project"], summary["model"], run_on=first, camera=summary.get("camera"),
                    placement_calibration=summary.get("placement_calibration"))
