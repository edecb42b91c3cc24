"""dlib's 68-point predictor as a reference row of ``benchmarks.vs_menpofit``; runs in its own venv.

That venv (``dlib-bin``, ``face-recognition-models``, numpy) is built by
``benchmarks.peers.ensure_venv``; ``face_recognition_models`` carries
``shape_predictor_68_face_landmarks.dat`` (the ERT model trained on iBUG 300-W). Its
``__init__`` imports ``pkg_resources``, which new setuptools no longer has, so the file is located
through ``importlib.util.find_spec(...).submodule_search_locations`` without importing it.

    python _dlib_landmarks_worker.py --task TASK.json --out RESULT.json [--calib 200] [--rows hog,start_box]
                                     [--predictor MODEL.dat]

``--predictor`` replaces the shipped model by another ERT model of 68 points (e.g. one trained by
``_dlib_train_worker.py`` on the same photos as ours, :func:`benchmarks.from_detector.retrained_dlib`).

Two rows (``--rows`` picks; ``hog`` alone needs no training images and no ``init`` start shapes),
both on the full (uncropped) RGB test image:

``hog``
    dlib's HOG face detector (one upsampling), then the predictor in the detection that matches
    the annotated face (its centre inside the ground-truth box; the largest overlap if several).
    A test image with no such detection is a miss.
``start_box``
    the predictor in a box derived from the shared start shape: the start shape's bounding box
    mapped to a detector-like box by the mean box relation measured on ``--calib`` training images
    (detector box vs. ground-truth box). Every image gets a fit, so there are no misses.
"""

import argparse
import importlib.util
import json
import os
import sys
import time

import numpy as np

# benchmarks/common.py is numpy-only and loads aam/metrics.py by file path, so this venv scores
# its fits with the workbench's own metrics (a missed face is a failure)
sys.path.insert(0, os.path.abspath(os.path.join(os.path.dirname(__file__), "..")))
from benchmarks import common  # noqa: E402

import dlib  # noqa: E402


def predictor_path():
    """Path of ``shape_predictor_68_face_landmarks.dat`` inside ``face_recognition_models``."""
    spec = importlib.util.find_spec("face_recognition_models")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError("face_recognition_models is not installed in this venv")
    for loc in spec.submodule_search_locations:
        p = os.path.join(loc, "models", "shape_predictor_68_face_landmarks.dat")
        if os.path.exists(p):
            return p
    raise RuntimeError("shape_predictor_68_face_landmarks.dat not found in face_recognition_models")


def log(msg):
    print(f"[dlib {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def box_of(shape):
    """(left, top, right, bottom) of a (N, 2) x, y shape."""
    lo, hi = shape.min(axis=0), shape.max(axis=0)
    return np.array([lo[0], lo[1], hi[0], hi[1]], dtype=np.float64)


def rect_arr(r):
    return np.array([r.left(), r.top(), r.right(), r.bottom()], dtype=np.float64)


def iou(a, b):
    w = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    h = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = w * h
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


def matching_detection(dets, gt_box):
    """The detection whose centre lies in the ground-truth box (largest IoU), or None."""
    best, best_iou = None, -1.0
    for r in dets:
        a = rect_arr(r)
        cx, cy = (a[0] + a[2]) / 2, (a[1] + a[3]) / 2
        if not (gt_box[0] <= cx <= gt_box[2] and gt_box[1] <= cy <= gt_box[3]):
            continue
        v = iou(a, gt_box)
        if v > best_iou:
            best, best_iou = r, v
    return best


def relation(det_box, shape_box):
    """Detector box relative to a shape box: (centre offset / shape size, log size ratio)."""
    sw, sh = shape_box[2] - shape_box[0], shape_box[3] - shape_box[1]
    dw, dh = det_box[2] - det_box[0], det_box[3] - det_box[1]
    return np.array([((det_box[0] + det_box[2]) - (shape_box[0] + shape_box[2])) / 2 / sw,
                     ((det_box[1] + det_box[3]) - (shape_box[1] + shape_box[3])) / 2 / sh,
                     np.log(dw / sw), np.log(dh / sh)])


def apply_relation(rel, shape_box):
    sw, sh = shape_box[2] - shape_box[0], shape_box[3] - shape_box[1]
    cx = (shape_box[0] + shape_box[2]) / 2 + rel[0] * sw
    cy = (shape_box[1] + shape_box[3]) / 2 + rel[1] * sh
    w, h = sw * np.exp(rel[2]), sh * np.exp(rel[3])
    return dlib.rectangle(int(round(cx - w / 2)), int(round(cy - h / 2)),
                          int(round(cx + w / 2)), int(round(cy + h / 2)))


def points(shape):
    return np.array([[p.x, p.y] for p in shape.parts()], dtype=np.float64)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--calib", type=int, default=200,
                    help="training images used to relate detector boxes to landmark boxes")
    ap.add_argument("--upsample", type=int, default=1)
    ap.add_argument("--rows", default="hog,start_box", help="which rows to measure (hog, start_box)")
    ap.add_argument("--predictor", default=None, help="an ERT model file instead of the shipped 68-point one")
    args = ap.parse_args(argv)
    want = {r for r in args.rows.split(",") if r}
    if not want or want - {"hog", "start_box"}:
        ap.error(f"--rows must name hog and/or start_box, got {args.rows!r}")
    with open(args.task) as f:
        task = json.load(f)
    machine = common.machine_info()
    detector = dlib.get_frontal_face_detector()
    model_path = args.predictor or predictor_path()
    predictor = dlib.shape_predictor(model_path)

    # detector box vs. annotated box on training images, for the start-shape row
    rels = []
    for item in task["train"][:args.calib] if "start_box" in want else []:
        img = dlib.load_rgb_image(item["image"])
        gt_box = box_of(np.asarray(item["gt"]))
        r = matching_detection(detector(img, args.upsample), gt_box)
        if r is not None:
            rels.append(relation(rect_arr(r), gt_box))
    rel = np.median(np.array(rels), axis=0) if rels else np.zeros(4)
    log(f"box relation from {len(rels)} of {min(args.calib, len(task['train']))} training images: "
        f"{np.round(rel, 3).tolist()}")

    gts, hog_shapes, hog_ms, det_ms, box_shapes, box_ms = [], [], [], [], [], []
    hog_cpu, box_cpu, det_cpu = [], [], []
    img0 = dlib.load_rgb_image(task["test"][0]["image"])  # untimed warm-up of both
    detector(img0, args.upsample)
    predictor(img0, dlib.rectangle(0, 0, min(img0.shape[1], 100) - 1, min(img0.shape[0], 100) - 1))
    for item in task["test"]:
        img = dlib.load_rgb_image(item["image"])
        gt = np.asarray(item["gt"], dtype=np.float64)
        gts.append(gt)
        c, t = time.process_time(), time.perf_counter()
        dets = detector(img, args.upsample)
        det_ms.append((time.perf_counter() - t) * 1e3)
        det_cpu.append((time.process_time() - c) * 1e3)
        r = matching_detection(dets, box_of(gt))
        if r is None:
            hog_shapes.append(None)
            hog_ms.append(float("nan"))
            hog_cpu.append(float("nan"))
        else:
            c, t = time.process_time(), time.perf_counter()
            s = predictor(img, r)
            hog_ms.append((time.perf_counter() - t) * 1e3)
            hog_cpu.append((time.process_time() - c) * 1e3)
            hog_shapes.append(points(s))
        if "start_box" in want:
            r = apply_relation(rel, box_of(np.asarray(item["init"], dtype=np.float64)))
            c, t = time.process_time(), time.perf_counter()
            s = predictor(img, r)
            box_ms.append((time.perf_counter() - t) * 1e3)
            box_cpu.append((time.process_time() - c) * 1e3)
            box_shapes.append(points(s))

    rows = {}
    errs = common.errors_of(hog_shapes, gts)
    rows["hog"] = dict(common.summarise(errs, fit_ms=hog_ms, fit_cpu_ms=hog_cpu),
                       detect_ms_median=float(np.median(det_ms)),
                       detect_cpu_ms_median=float(np.median(det_cpu)),
                       errors=errs, fit_ms=hog_ms, fit_cpu_ms=hog_cpu, detect_ms=det_ms,
                       shapes=[None if s is None else s.tolist() for s in hog_shapes])
    errs = common.errors_of(box_shapes, gts)
    if "start_box" in want:
        rows["start_box"] = dict(common.summarise(errs, fit_ms=box_ms, fit_cpu_ms=box_cpu), errors=errs,
                                 fit_ms=box_ms, fit_cpu_ms=box_cpu,
                                 box_relation=rel.tolist(), n_calibration=len(rels),
                                 shapes=[s.tolist() for s in box_shapes])
    result = {"side": "dlib", "dlib": dlib.__version__, "machine": machine,
              "machine_end": common.machine_info(),
              "predictor": os.path.basename(model_path), "upsample": args.upsample,
              "configs": rows}
    tmp = args.out + ".tmp"
    with open(tmp, "w") as f:
        json.dump(result, f)
    os.replace(tmp, args.out)
    summary = {k: {m: v.get(m) for m in ("fit_ms_median", "fit_cpu_ms_median", "detect_ms_median",
                                         "nme_mean",
                                         "nme_median", "auc_0.08", "failure_rate_0.08", "n_missed")}
               for k, v in rows.items()}
    print(json.dumps({"out": args.out, "configs": common.rounded(summary)}))


if __name__ == "__main__":
    main()
