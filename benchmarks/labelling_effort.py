"""Labelling effort: how many points a user still has to drag as the project model learns.

Simulates a user labelling a folder of annotated images in file order with the workbench's real
placement code (:class:`labeler.placement_service.PlacementService`): each image is placed
(detector + mean shape; once three images are verified, the project's own placement prior on the
detection; refined by the project model once there is one: the same
:class:`animator.face_pipeline.FacePipeline` as ``aam-workbench fit``, fitted from the prior and
from the ``fit`` command's box-placed starts, the lowest cost kept, see
:meth:`PlacementService.place`); the user then drags points until every point is within
``threshold`` x the template's normalising distance (outer eye corners) of the ground truth; the
image is then verified and the model retrained every ``every`` images, as the app does (:func:`labeler.placement_service.train_project_model`,
whose mode counts grow with the project: :func:`~labeler.placement_service.project_mode_counts`).
The baseline is "detector + mean shape only" on the same detections.

Dragging (:func:`labeler.drag_follow.drags_to_correct`). Once there is a project model the Label
tab's "Points follow drags" is on (its default): while the user drags a point, the points they
have not placed yet follow it by the model's and the project's past corrections
(:class:`labeler.drag_follow.DragFollow`, learnt from each verified face's placement ->
verified shape, :meth:`PlacementService.learn_correction`). The simulated user drags the point
farthest off onto the ground truth, the others follow, and so on until every point is within the
threshold (``--drag-order index``: the first off point in template order instead). Every drag
counts as one dragged point. ``--no-follow`` (and the faces placed before the first model):
every point farther than the threshold is dragged, the others stay where they were placed (the
figures before following existed). The baseline and dlib's figure count every far point, as
without following (dlib's imglab has none).

Seed data (``--seed FOLDER``, repeatable). The simulated project has seed data
(:mod:`labeler.seed_data`, File ▸ Seed data in the app): labelled folders its model also learns
from, e.g. a public set in the same markup. A first model is trained on the seed before the first
image, and each retrain learns from the seed and the verified faces, every
:meth:`~labeler.placement_service.RetrainPolicy.retrain_step` images (10, or 10 % of the seed's
size when larger). The seed must be other data than ``--data`` (refused when it is the same
folder); the JSON names it (``seed``, ``seed_faces``). Without ``--seed`` the project learns from
its own images only, the paper's loop.

Picking the face (``face_picks``). On a photo with one annotated face the service places on the
face it chooses (``"largest"``, as the Label tab). When that is not the annotated face (LFPW:
a bystander, a poster, a false detection larger than the subject) and a detection overlaps the
annotated face (:func:`overlapping_detection`), the Label tab shows that detection as a dashed
box (:func:`labeler.placement_service.free_detections`: the detections no placed face covers);
the simulated user clicks it, and the face is placed again from that detection
(``LabelTab.label_offered_face``, which places it from the clicked detection). Such a click is
counted in ``face_picks`` and its dragged points are those of the second placement; when the
wrong placement covers the annotated face's detection (no dashed box for it), every point is
dragged, as before. In the Label tab the click moves the face shown onto the clicked person
(``LabelTab.label_offered_face``: the face is only the program's untouched placement), as
simulated; a mistaken face can also be removed (*Remove face*). The baseline and dlib's fallback
use the detection the user ends on. ``--no-face-picks`` turns the
click off (every such face dragged, the earlier figures).

What the placement gained for small projects, measured before choosing (model trained on the
first N LFPW train faces with the prior taught from their detections, placing the first 100
LFPW test faces, fraction of points dragged; "annotated face": placed on the detection that
overlaps the annotation, as after a click): at N = 100, 0.3225 from the prior alone (the earlier
placement), 0.310 from the prior and the box-placed starts (0.274 on the annotated face); the
growing mode counts, 0.307 (0.272); the cascade trained from starts perturbed by 0.07 instead
of 0.04 (:data:`labeler.placement_service.PROJECT_CASCADE_NOISE`), 0.298 (0.259; 0.10: 0.294
and 0.256, 0.13: 0.299 and 0.259). This benchmark on IMM frontal chose between them:
``dragged_fraction_31_plus`` 0.1175 with 0.04, 0.1008 with 0.07, 0.1253 with 0.10 (the
placement before these changes, on the same ``aam`` code: 0.1412). Tried and left: 16 and 24
cascade perturbations per face (0.269 and 0.271 on the annotated face against 0.272 at 0.04,
for two and three times the cascade's training time). The cascade's mirrored faces were already
on (:func:`aam.training.train_aam`'s default for templates with mirror pairs). Fitting from the
box-placed starts alone measured about the same as from both (within 0.003 either way on LFPW;
0.108 against 0.112 on IMM frontal persons 7-12 from a model of persons 1-6).

Group photos (300-W style ``name_1.pts``, ``name_2.pts`` beside ``name.jpg``; see
:func:`aam.dataset.find_labelled_images`) are labelled face by face: each annotated face is placed
from the detection that overlaps it (its box holds the face's centre; the largest overlap wins)
and from no other person's, a face no detection overlaps from the centre placement, as the Label
tab does. Each face counts as one labelled item in the ranges below (``faces_labelled``; for
single-face data it equals ``n_images`` and every figure is what it was before faces existed).

    python -m benchmarks.labelling_effort --data ../shared/datasets/imm_frontal
    python -m benchmarks.labelling_effort --data ../shared/datasets/lfpw/trainset --limit 200
    python -m benchmarks.labelling_effort --data ../shared/datasets/lfpw/testset

The peer, in the same run (68-point data; ``--no-dlib`` skips it): pre-annotating every face with
dlib's HOG detector and 68-point predictor (its venv, :func:`benchmarks.from_detector.run_dlib`:
the detection whose box holds the face's centre, largest overlap) and dragging the points
farther than the same threshold: ``dlib_dragged_fraction_31_plus`` over the same faces. dlib does
not learn from the project, so its fraction is the same at every position. A face dlib does not
find starts from the workbench's own detector + mean shape placement of that face (the baseline's),
as a user of such a tool would fall back to placing it (``dlib_faces_found``). dlib's predictor was
trained on iBUG 300-W, LFPW train included, so LFPW test is the fair data for it.

Prints progress to stderr and ONE JSON line last on stdout.
"""

import argparse
import json
import os
import sys
import time

import numpy as np

from animator.face_pipeline import FIT_SETTINGS
from labeler.placement_service import PROJECT_CASCADE_STAGES

RANGES = (("1-10", 1, 10), ("11-30", 11, 30), ("31-100", 31, 100), ("101+", 101, None))


def _range_means(values):
    out = {}
    v = np.asarray(values, dtype=np.float64)
    for name, a, b in RANGES:
        sl = v[a - 1:b]
        out[name] = None if sl.size == 0 else round(float(sl.mean()), 4)
    return out


def overlapping_detection(detections, shape):
    """The detection of an annotated face of a group photo: of the detections whose box holds the
    centre of the face's box, the one overlapping it most; ``None`` when none does (the face was
    not detected: never another person's detection).

    Parameters
    ----------
    detections : sequence of aam.detection.Detection
    shape : (N, 2) array
        The face's annotation.
    """
    from animator.face_pipeline import box_iou, shape_box

    fb = shape_box(shape)
    cx, cy = fb[0] + fb[2] / 2, fb[1] + fb[3] / 2
    own = [d for d in detections if d.box[0] <= cx <= d.box[0] + d.box[2] and d.box[1] <= cy <= d.box[1] + d.box[3]]
    return max(own, key=lambda d: box_iou(d.box, fb)) if own else None


def simulate(items, template, every=10, min_verified=8, threshold=0.05, seconds_per_point=1.5, fitter="best",
             max_iters=None, log=None, cascade_stages=PROJECT_CASCADE_STAGES, baseline_out=None, picks=True,
             seed=None, follow=True, drag_order="worst"):
    """Run the simulation over ``items`` (``aam.dataset.LabelledImage``, one per annotated face) and
    return the summary dict.

    ``baseline_out``, a list, receives per face ``(baseline placement, ground truth)``: the
    detector + mean shape start and the annotation in image pixels (for :func:`dlib_effort`).

    ``seed`` (image paths and shapes, :func:`labeler.seed_data.load_seed_items`) is the project's
    seed data, as the Label tab uses it: a first model is trained on it before the first image,
    every retrain learns from it too, and retrains come every
    :meth:`~labeler.placement_service.RetrainPolicy.retrain_step` images.

    A single-face image is placed on the face the service picks (what :meth:`PlacementService.detect`
    returns, chosen from :meth:`PlacementService.detect_all`), then, with ``picks`` and when that
    is not the annotated face, on the offered detection of the annotated face (a click, counted in
    ``face_picks``; see the module docstring); each face of a group photo (``item.n_faces > 1``)
    on :func:`overlapping_detection` among every face detected in the image (run once per image).
    """
    from animator.face_pipeline import choose_face
    from labeler.drag_follow import drags_to_correct
    from labeler.placement_service import PlacementService, RetrainPolicy, free_detections, train_project_model

    svc = PlacementService(template, RetrainPolicy(min_verified, every), fitter=fitter, max_iters=max_iters)
    seed = seed if seed is not None and len(seed[0]) else None
    svc.n_seed = len(seed[0]) if seed else 0
    images, shapes = [], []
    base_shapes = baseline_out if baseline_out is not None else []
    frac, base_frac, methods, found = [], [], [], []
    retrains, train_s, place_s, face_picks = 0, 0.0, 0.0, 0
    group = {"path": None, "image": None, "detections": None}  # the group photo being labelled
    t0 = time.perf_counter()

    def retrain():
        nonlocal retrains, train_s
        tt = time.perf_counter()
        model = train_project_model(images, shapes, template, cascade_stages=cascade_stages, seed=seed)
        svc.set_model(model, len(shapes))
        train_s += time.perf_counter() - tt
        retrains += 1
        if log:
            extra = f" + {svc.n_seed} seed faces" if seed else ""
            log(f"    retrained on {len(shapes)} faces{extra} in {time.perf_counter() - tt:.1f} s")

    if svc.wants_training(0):  # seed data: a model before the first image, as the Label tab trains one
        retrain()
    for k, it in enumerate(items):
        n_faces = getattr(it, "n_faces", 1)
        if n_faces > 1 and group["path"] == it.image_path:
            img, gt = group["image"], it.load_shape(template.n_points, group["image"].shape[1],
                                                   group["image"].shape[0])
        else:
            img, gt = it.load(template.n_points)
        tp = time.perf_counter()
        use_model = svc.model is not None or svc.n_examples > 0
        picked = False
        if n_faces > 1:
            if group["path"] != it.image_path:
                group.update(path=it.image_path, image=img, detections=svc.detect_all(img))
            det = overlapping_detection(group["detections"], gt)
            res = svc.place(img, detection=det) if use_model else None
        else:
            dets = svc.detect_all(img)
            det = choose_face(dets, svc.face_choice)  # what svc.detect picks (the Label tab's own choice)
            res = svc.place(img, detection=det) if use_model else None
            own = overlapping_detection(dets, gt) if picks else None
            if own is not None and own is not det:
                # placed on another face than the annotated one: the Label tab offers the faces no
                # placed face covers as dashed boxes, and the user clicks the annotated one
                shown = res.shape if res is not None else svc.initial(img, detection=det).shape
                if any(d is own for d in free_detections(dets, [shown])):
                    det, picked = own, True
                    res = svc.place(img, detection=det) if use_model else None
        base = svc.initial(img, detection=det).shape
        base_shapes.append((base, gt))
        place_s += time.perf_counter() - tp
        placed = res.shape if res is not None else base
        face_picks += picked
        d = template.normalising_distance(gt)
        # the Label tab's "points follow drags" is on while there is a project model
        follower = svc.drag_follow() if follow and res is not None else None
        dragged, verified = drags_to_correct(placed, gt, threshold * d, follower, drag_order)
        b_dragged = np.linalg.norm(base - gt, axis=1) > threshold * d
        images.append(img)
        shapes.append(verified)
        svc.learn(det, verified)  # the verified image joins the project's placement prior, as in the app
        if res is not None and res.method == "model":
            svc.learn_correction(placed, verified)  # as the Label tab does when the face is verified
        frac.append(dragged.mean())
        base_frac.append(b_dragged.mean())
        methods.append(res.method if res is not None else ("detector" if det is not None else "centre"))
        found.append(det is not None)
        if log:
            face = f" face {it.face}/{n_faces}" if n_faces > 1 else ""
            face += " (face picked)" if picked else ""
            log(f"[{k + 1}/{len(items)}] {os.path.basename(it.image_path)}{face} {methods[-1]:8s} dragged "
                f"{dragged.mean():.3f} (baseline {b_dragged.mean():.3f})")
        if svc.wants_training(len(shapes)):
            retrain()
    frac, base_frac = np.array(frac), np.array(base_frac)
    n = template.n_points
    return {
        "n_images": len({it.image_path for it in items}),
        "faces_labelled": len(items),
        "group_photos": len({it.image_path for it in items if getattr(it, "n_faces", 1) > 1}),
        "template": template.name,
        "threshold_x_normalising_distance": threshold,
        "retrain_every": svc.policy.retrain_step(svc.n_seed),
        "seed_faces": svc.n_seed,
        "min_verified": min_verified,
        "fitter": fitter,
        "follow": bool(follow),
        "drag_order": drag_order,
        "detector": svc.detector_name,
        "faces_found": round(float(np.mean(found)), 4) if found else 0.0,
        "face_picks": face_picks,
        "dragged_fraction": _range_means(frac),
        "baseline_dragged_fraction": _range_means(base_frac),
        "dragged_fraction_31_plus": round(float(frac[30:].mean()), 4) if len(frac) > 30 else None,
        "baseline_dragged_fraction_31_plus": round(float(base_frac[30:].mean()), 4) if len(base_frac) > 30 else None,
        "drag_seconds_per_image": _range_means(frac * n * seconds_per_point),
        "baseline_drag_seconds_per_image": _range_means(base_frac * n * seconds_per_point),
        "seconds_per_dragged_point": seconds_per_point,
        "retrains": retrains,
        "train_seconds": round(train_s, 1),
        "place_seconds_per_image": round(place_s / max(len(items), 1), 3),
        "wall_seconds": round(time.perf_counter() - t0, 1),
    }


def dlib_effort(items, template, baseline, threshold=0.05, timeout=3600):
    """Dragged fractions when dlib pre-annotates every face (see the module docstring).

    Parameters
    ----------
    items : list of aam.dataset.LabelledImage
        The simulated faces, in order.
    template : aam.templates.Template
        A 68-point iBUG template.
    baseline : list of ((N, 2), (N, 2))
        Per face, the workbench's detector + mean shape placement and the ground truth, as
        :func:`simulate` used them (the fallback for a face dlib misses; the ground truth).
    threshold : float

    Returns
    -------
    dict
        ``dlib_dragged_fraction`` per range, ``dlib_dragged_fraction_31_plus``, ``dlib_faces_found``.
    """
    from benchmarks.from_detector import run_dlib

    tasks = [{"image": os.path.abspath(it.image_path), "gt": np.asarray(gt, dtype=np.float64)}
             for it, (_, gt) in zip(items, baseline)]
    shapes = run_dlib(tasks, timeout)["configs"]["hog"]["shapes"]
    frac, found = [], []
    for s, (base, gt) in zip(shapes, baseline):
        placed = base if s is None else np.asarray(s, dtype=np.float64)
        d = template.normalising_distance(gt)
        frac.append(float(np.mean(np.linalg.norm(placed - gt, axis=1) > threshold * d)))
        found.append(s is not None)
    frac = np.array(frac)
    return {"dlib_dragged_fraction": _range_means(frac),
            "dlib_dragged_fraction_31_plus": round(float(frac[30:].mean()), 4) if len(frac) > 30 else None,
            "dlib_dragged_fraction_all": round(float(frac.mean()), 4) if len(frac) else None,
            "dlib_faces_found": round(float(np.mean(found)), 4) if found else 0.0}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True, help="folder of images with same-stem .pts/.asf annotations "
                    "(a group photo: name_1.pts, name_2.pts ...)")
    ap.add_argument("--template", default=None, help="template name or file (default: guessed from the point count)")
    ap.add_argument("--limit", type=int, default=None, help="use only the first N annotated faces (file order)")
    ap.add_argument("--every", type=int, default=10, help="retrain after this many newly verified images")
    ap.add_argument("--min-verified", type=int, default=8, help="first model after this many verified images")
    ap.add_argument("--threshold", type=float, default=0.05, help="drag threshold x normalising distance")
    ap.add_argument("--seconds-per-point", type=float, default=1.5)
    ap.add_argument("--fitter", default=FIT_SETTINGS["fitter"],
                    help="fitter of the placement refinement (default: the app's, the model's best)")
    ap.add_argument("--cascade-stages", type=int, default=PROJECT_CASCADE_STAGES,
                    help="cascade stages of each project model (default: the app's; 0: AAM only)")
    ap.add_argument("--quiet", action="store_true")
    ap.add_argument("--no-dlib", action="store_true", help="skip the dlib pre-annotation peer")
    ap.add_argument("--no-face-picks", action="store_true",
                    help="never click an offered face: a placement on another face is dragged point by point")
    ap.add_argument("--no-follow", action="store_true",
                    help="points do not follow a dragged point: every point off by more than the threshold "
                         "is dragged (the Label tab with 'Points follow drags' off)")
    ap.add_argument("--drag-order", choices=("worst", "index"), default="worst",
                    help="with following, which point the simulated user drags next: the farthest off "
                         "(default) or the first in template order")
    ap.add_argument("--seed", action="append", default=[], metavar="FOLDER",
                    help="seed data of the simulated project (a labelled folder; repeatable), as File > Seed data; "
                         "'synthetic-faces' renders (once) and uses that sample's images, as File > Seed data: "
                         "add synthetic faces")
    a = ap.parse_args(argv)

    from aam.dataset import find_labelled_images, guess_template
    from aam.templates import get_template

    items = find_labelled_images(a.data)
    if a.limit:
        items = items[: a.limit]
    template = get_template(a.template) if a.template else guess_template(items)
    log = None if a.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    baseline = []
    seed = None
    if a.seed:
        from labeler.seed_data import load_seed_items
        from sample_projects.materialise import materialise

        a.seed = [materialise(f).images if f == "synthetic-faces" else f for f in a.seed]

        seed = load_seed_items(a.seed, template, log=log)
        data = os.path.realpath(a.data)
        if any(os.path.realpath(f) == data for f in a.seed):
            raise SystemExit("error: --seed must not be the --data folder (the simulated user labels it)")
    out = simulate(items, template, a.every, a.min_verified, a.threshold, a.seconds_per_point, a.fitter, log=log,
                   cascade_stages=a.cascade_stages, baseline_out=baseline, picks=not a.no_face_picks, seed=seed,
                   follow=not a.no_follow, drag_order=a.drag_order)
    out["data"] = os.path.abspath(a.data)
    out["seed"] = [os.path.abspath(f) for f in a.seed]
    out["fitter"], out["cascade_stages"] = a.fitter, a.cascade_stages
    if not a.no_dlib:
        if template.n_points == 68:
            out.update(dlib_effort(items, template, baseline, a.threshold))
        else:
            out["dlib_dragged_fraction_31_plus"] = None
            out["dlib_note"] = f"dlib's predictor has 68 iBUG points, this data {template.n_points}"
    try:
        out["loadavg"] = [round(v, 2) for v in os.getloadavg()]
    except OSError:
        out["loadavg"] = None
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
