"""Fitting from our own face detector, beside dlib's HOG detector + 68-point ERT (issue 12).

    python -m benchmarks.from_detector --model MODEL.aam --test ../shared/datasets/lfpw/testset

The protocol of ``aam-workbench evaluate MODEL DATA --init detect``, run through that very function
(:func:`labeler.cli.evaluate`): every labelled image of ``--test`` (sorted by name) goes through the
photo chain (:func:`animator.face_pipeline.fit_pipeline`: our rotation-invariant detector, the
detected face that overlaps the annotated face's box most, placement of the model's reference shape
on it, the model's fitter), in colour as the command reads it, uncropped. A test image where no
detected face overlaps the annotation is a miss and counts as a failure (:mod:`aam.metrics`).

dlib (its cached venv, :mod:`benchmarks.peers`; ``_dlib_landmarks_worker.py --rows hog``) runs on
the same images in the same run: its HOG frontal detector (one upsampling), the detection whose
centre lies in the annotated box (largest IoU among several; none: a miss), then the 68-point
predictor (trained on iBUG 300-W, LFPW train included). Both sides are scored by the same code
(``benchmarks.common``, i.e. :mod:`aam.metrics`: NME by the outer-eye-corner distance; ``nme_mean``
and ``nme_median`` over the found faces, AUC and failure rate with misses as failures).

With ``--dlib-same-data`` a row ``dlib_same_data`` adds dlib's method trained on the photos our
model learnt from (:func:`retrained_dlib`), the same protocol, so the two methods compare on equal
data beside the shipped predictor, which learnt from about three times as many faces.

Each side also gets a breakdown of where its error comes from (``breakdown``): misses, fits worse
than 0.08 and their share of the mean, and the mean without them; ``worst`` lists our worst images
with the detector's box size in eye distances and the judge's reason, for looking at overlays.

``test_in_training`` says whether ``--test`` is one of the model's training folders (its
provenance ``training_folders``, written by ``benchmarks.cascade --save-model``,
``aam-workbench train`` and the Train tab; null when the model does not record them); when it is, the figures are training error and a warning is logged.

Timing: per image, the pipeline's own stage timings (``fit_ms_median``: placement and fit;
``detect_ms_median``: detection and face choice) for ours; dlib's predictor and detector calls for
dlib. BLAS/OpenMP threads are set to ``--blas-threads`` (1) for every side. The last stdout line is
one JSON object.
"""

import argparse
import json
import os
import sys
import tempfile
import time

import numpy as np

from benchmarks import common

HERE = os.path.dirname(os.path.abspath(__file__))
DLIB_WORKER = os.path.join(HERE, "_dlib_landmarks_worker.py")
DLIB_TRAIN_WORKER = os.path.join(HERE, "_dlib_train_worker.py")
ROW_KEYS = ("n", "n_missed", "nme_mean", "nme_median", "auc_0.08", "failure_rate_0.08", "auc_0.08_found",
            "failure_rate_0.08_found", "fit_ms_median", "detect_ms_median")


def log(msg):
    print(f"[from_detector {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def breakdown(errors, threshold=0.08):
    """Where a side's error comes from.

    Parameters
    ----------
    errors : sequence of float
        Per-image NME, NaN for a miss.
    threshold : float

    Returns
    -------
    dict
        ``n_missed``, ``n_failed_found`` (found faces above ``threshold``), ``failed_share_of_mean``
        (the part of the found faces' mean NME those contribute) and ``nme_mean_without_failed``.
    """
    e = np.asarray(errors, dtype=np.float64)
    found = e[np.isfinite(e)]
    bad = found > threshold
    return {"n_missed": int(np.sum(~np.isfinite(e))), "n_failed_found": int(bad.sum()),
            "failed_share_of_mean": float(found[bad].sum() / len(found)) if len(found) else float("nan"),
            "nme_mean_without_failed": float(found[~bad].mean()) if (~bad).any() else float("nan")}


def trained_on(model, test_dir):
    """Whether ``test_dir`` is one of the folders the model was trained on.

    ``True`` / ``False`` from the model's provenance ``training_folders`` (written by
    ``benchmarks.cascade --save-model``, ``aam-workbench train`` and the Train tab), ``None`` when
    the model does not record them (earlier releases' files); a ``True`` test set measures
    training error, not accuracy.
    """
    folders = model.provenance.get("training_folders")
    if not folders:
        return None
    test = os.path.realpath(test_dir)
    return any(os.path.realpath(f["path"]) == test for f in folders)


def run_ours(model, test_dir, fitter, limit, start_scales=None, detector_settings=None):
    """``evaluate --init detect`` with ``fitter``; returns ``(row, details)`` (per-image dicts).

    ``start_scales`` (a tuple) replaces the photo chain's :data:`~animator.face_pipeline.FIT_SETTINGS`
    start scales, ``detector_settings`` (a dict of :class:`aam.detection.RotationInvariantDetector`
    arguments) some of its detector's :data:`~animator.face_pipeline.PHOTO_DETECTOR` settings, to
    compare settings; with neither the command's chain runs exactly.
    """
    from aam.detection import RotationInvariantDetector
    from animator.face_pipeline import PHOTO_DETECTOR, fit_pipeline
    from labeler.cli import evaluate

    details = []
    pipe = None
    if start_scales is not None or detector_settings:
        kw = {} if start_scales is None else {"start_scales": start_scales}
        det = RotationInvariantDetector(**{**PHOTO_DETECTOR, **detector_settings}) if detector_settings else None
        pipe = fit_pipeline(model, detector=det, fitter=fitter, **kw)
    t0 = time.perf_counter()
    out = evaluate(model, test_dir, "detect", fitter, limit, details=details, pipeline=pipe)
    wall = time.perf_counter() - t0
    errs = [d["nme"] for d in details]
    row = common.summarise(errs, fit_ms=[d["fit_ms"] for d in details if np.isfinite(d["fit_ms"])])
    row["detect_ms_median"] = float(np.median([d["detect_ms"] for d in details]))
    row["fitter"] = out["fitter"]
    row["rejected"] = out["rejected"]
    row["wall_s"] = wall
    # the command's own summary must agree with the benchmark's scoring of the same fits
    for k in ("nme_mean", "failure_rate_0.08", "n_missed"):
        a, b = out[k], row[k]
        if not (a == b or (np.isfinite(a) and abs(a - b) < 1e-9)):
            raise RuntimeError(f"evaluate's {k} {a} differs from the benchmark's {b}")
    return row, details


def run_dlib(items, timeout, predictor=None):
    """dlib's HOG detector + ERT on ``items`` (dicts with ``image`` and ``gt``), in its venv.

    ``predictor``: an ERT model file instead of the shipped one (:func:`retrained_dlib`).
    """
    from benchmarks.peers import ensure_venv, run_in_venv
    from benchmarks.vs_menpofit import DLIB_REQS, VENV_NAMES

    py = ensure_venv(VENV_NAMES["dlib"], DLIB_REQS)
    with tempfile.TemporaryDirectory() as tmp:
        task = {"train": [], "test": [{"image": it["image"], "gt": it["gt"].tolist()} for it in items]}
        tp, op = os.path.join(tmp, "task.json"), os.path.join(tmp, "out.json")
        with open(tp, "w") as f:
            json.dump(task, f)
        run_in_venv(py, DLIB_WORKER, ["--task", tp, "--out", op, "--rows", "hog"]
                    + (["--predictor", predictor] if predictor else []), timeout=timeout)
        with open(op) as f:
            return json.load(f)


def retrained_dlib(folders, timeout=7200):
    """dlib's ERT trained on the labelled photos of ``folders`` (``_dlib_train_worker.py``).

    The shipped predictor learnt from about three times as many faces as the shared data hold; a
    model of the same method trained the same way (its detector's boxes, mirrored copies, its
    default = Kazemi's options) on the photos our model learnt from compares the methods on equal
    data. Trained once (about 8 minutes for LFPW train's 805 photos on two cores) and cached
    under the peers' cache by the photos, their points, the worker and dlib's version.

    Returns
    -------
    (str, dict)
        The model file and the training report (faces used, missed, seconds).
    """
    from PIL import Image

    from aam.dataset import find_labelled_images
    from aam.templates import IBUG68
    from animator.cache import file_sha256, user_cache_dir
    from benchmarks.peers import ensure_venv, run_in_venv
    from benchmarks.vs_menpofit import DLIB_REQS, VENV_NAMES

    train = []
    for folder in folders:
        for it in find_labelled_images(folder):
            gt = np.round(np.asarray(it.load_shape(68), dtype=np.float64), 3)
            with Image.open(it.image_path) as im:
                width = im.size[0]
            train.append({"image": os.path.abspath(it.image_path), "width": width, "gt": gt.tolist(),
                          "gt_mirrored": IBUG68.flip_shape(gt, width).tolist()})
    if not train:
        raise ValueError(f"no labelled images in {', '.join(folders)}")
    task = {"train": train}
    # keyed like the other peers' caches (benchmarks.vs_menpofit.peer_cache_path): photos by name
    # and points, so another checkout of the same data finds the model
    key = common.settings_hash({
        "peer": "dlib-retrained", "reqs": DLIB_REQS,
        "worker_sha": [file_sha256(DLIB_TRAIN_WORKER), file_sha256(DLIB_WORKER)],
        "inputs": common.settings_hash([(os.path.basename(t["image"]), t["gt"]) for t in train])})
    folder = user_cache_dir("peers", "dlib-retrained")
    model, report_path = (os.path.join(folder, f"{key}{ext}") for ext in (".dat", ".json"))
    if os.path.exists(model) and os.path.exists(report_path):
        with open(report_path) as f:
            return model, json.load(f)
    py = ensure_venv(VENV_NAMES["dlib"], DLIB_REQS)
    log(f"training dlib's ERT on {len(train)} photos of {', '.join(folders)} (cached afterwards)")
    with tempfile.TemporaryDirectory() as tmp:
        tp = os.path.join(tmp, "task.json")
        with open(tp, "w") as f:
            json.dump(task, f)
        report = run_in_venv(py, DLIB_TRAIN_WORKER, ["--task", tp, "--out", model], timeout=timeout)
    report["folders"] = [os.path.abspath(f) for f in folders]
    report["n_photos"] = len(train)
    with open(report_path + ".partial", "w") as f:
        json.dump(report, f)
    os.replace(report_path + ".partial", report_path)
    return model, report


def same_data_dlib(model, model_path):
    """:func:`retrained_dlib` on the folders ``model`` learnt from (its provenance).

    Raises
    ------
    ValueError
        The model does not record its training folders (naming ``model_path``).
    """
    folders = model.provenance.get("training_folders")
    if not folders:
        raise ValueError(f"--dlib-same-data: {model_path} does not record its training folders")
    predictor, report = retrained_dlib([f["path"] for f in folders])
    learnt = sum(int(f.get("n", 0)) for f in folders)
    if report["n_photos"] != learnt:
        log(f"warning: the model learnt from {learnt} faces of those folders, dlib from all {report['n_photos']}")
    return predictor, report


def worst_images(details, gts, template, n=12):
    """Our ``n`` worst images: name, NME, box size in eye distances, roll, reason."""
    order = np.argsort([-(d["nme"] if np.isfinite(d["nme"]) else 1e9) for d in details])
    out = []
    for i in order[:n]:
        d = details[i]
        eye = template.normalising_distance(gts[i])
        det = d["detection"]
        out.append({"image": os.path.basename(d["image"]), "nme": d["nme"],
                    "box_per_eye": None if det is None else det["size"] / eye,
                    "roll_deg": None if det is None else det["roll_deg"],
                    "n_faces": d["n_faces"], "reason": d["reason"]})
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True, help=".aam model (e.g. from benchmarks.cascade --save-model)")
    ap.add_argument("--test", required=True, help="folder of labelled test images (.pts)")
    ap.add_argument("--fitters", default="best,cascade", help="our fitters to run (comma-separated)")
    ap.add_argument("--limit", type=int, default=None, help="first N test images")
    ap.add_argument("--start-scales", help="box scales to start from, e.g. 0.85,1 (default: the fit command's)")
    ap.add_argument("--confirm-neighbours", type=int, default=None,
                    help="the detector's confirm_neighbours (default: the photo chain's, PHOTO_DETECTOR)")
    ap.add_argument("--max-roll", type=float, default=None,
                    help="the detector's max_roll_deg (default: the photo chain's, PHOTO_DETECTOR)")
    ap.add_argument("--no-dlib", action="store_true")
    ap.add_argument("--dlib-same-data", action="store_true",
                    help="also train dlib's ERT on the model's training folders (cached) and score it: "
                         "row dlib_same_data")
    ap.add_argument("--details-out", help="write every side's per-image results here (JSON)")
    ap.add_argument("--peer-timeout", type=float, default=3600)
    ap.add_argument("--blas-threads", type=int, default=1)
    args = ap.parse_args(argv)
    common.pin_blas_threads("benchmarks.from_detector", args.blas_threads, argv)

    from aam.dataset import find_labelled_images
    from aam.model_io import load_aam

    model = load_aam(args.model)
    items = [{"image": os.path.abspath(it.image_path), "gt": np.asarray(it.load_shape(model.n_points), dtype=np.float64)}
             for it in find_labelled_images(args.test)[:args.limit]]
    gts = [it["gt"] for it in items]
    result = {"benchmark": "from_detector", "test": os.path.abspath(args.test), "n_test": len(items),
              "model": os.path.abspath(args.model), "model_fitters": list(model.fitters),
              "model_provenance": {k: model.provenance.get(k)
                                   for k in ("cascade", "features", "n_training_images", "training_folders")
                                   if k in model.provenance},
              "test_in_training": trained_on(model, args.test),
              "machine": common.machine_info(), "ours": {}, "breakdown": {}}
    if result["test_in_training"]:
        log(f"warning: {args.test} is one of the model's training folders: this measures training error")
    per_image = {}
    start_scales = None if not args.start_scales else tuple(float(v) for v in args.start_scales.split(","))
    if start_scales is not None:
        result["start_scales"] = list(start_scales)
    det_settings = {} if args.confirm_neighbours is None else {"confirm_neighbours": args.confirm_neighbours}
    if args.max_roll is not None:
        det_settings["max_roll_deg"] = args.max_roll
    if det_settings:
        result["detector_settings"] = det_settings
    for fitter in [f for f in args.fitters.split(",") if f]:
        row, details = run_ours(model, args.test, fitter, args.limit, start_scales, det_settings)
        name = f"ours/{fitter}"
        result["ours"][name] = {k: row[k] for k in ROW_KEYS + ("fitter", "rejected", "wall_s") if k in row}
        result["breakdown"][name] = breakdown([d["nme"] for d in details])
        per_image[name] = details
        log(f"{name} ({row['fitter']}): nme_mean {row['nme_mean']:.4f} median {row['nme_median']:.4f} "
            f"fail {row['failure_rate_0.08']:.3f} missed {row['n_missed']}")
        if fitter == "best":
            result["worst"] = worst_images(details, gts, model.template)
    result["loadavg_after_ours"] = common.machine_info()["loadavg"]
    dlib_runs = [] if args.no_dlib else [("dlib", None)]
    if args.dlib_same_data:
        try:
            predictor, report = same_data_dlib(model, args.model)
        except ValueError as e:
            ap.error(str(e))
        result["dlib_same_data_training"] = report
        dlib_runs.append(("dlib_same_data", predictor))
    for side, predictor in dlib_runs:
        dl = run_dlib(items, args.peer_timeout, predictor=predictor)
        hog = dl["configs"]["hog"]
        shapes = [None if s is None else np.asarray(s) for s in hog["shapes"]]
        errs = common.errors_of(shapes, gts)
        row = common.summarise(errs, fit_ms=[v for v in hog["fit_ms"] if v == v], fit_cpu_ms=None)
        row["detect_ms_median"] = hog["detect_ms_median"]
        result[side] = {k: row[k] for k in ROW_KEYS if k in row}
        result["breakdown"][side] = breakdown(errs)
        result[f"{side}_meta"] = {"dlib": dl.get("dlib"), "predictor": dl.get("predictor"),
                                  "loadavg": dl.get("machine", {}).get("loadavg")}
        per_image[side] = [{"image": it["image"], "nme": e, "fitted_shape": None if s is None else s.tolist()}
                           for it, e, s in zip(items, errs, shapes)]
        log(f"{side}: nme_mean {row['nme_mean']:.4f} fail {row['failure_rate_0.08']:.3f} missed {row['n_missed']}")
    best = result["ours"].get("ours/best")
    if best:
        result["targets"] = {"nme_mean_le_0.040": bool(best["nme_mean"] <= 0.040),
                             "failure_rate_le_0.05": bool(best["failure_rate_0.08"] <= 0.05)}
    result["loadavg_after"] = common.machine_info()["loadavg"]
    if args.details_out:
        with open(args.details_out, "w") as f:
            json.dump({"gt": [g.tolist() for g in gts], "sides": per_image}, f)
    print(json.dumps(common.rounded(result)))


if __name__ == "__main__":
    main()
