"""The cascaded fitter against the AAM fitters on LFPW, from the shared start shapes (issue 12).

    python -m benchmarks.cascade --train ../shared/datasets/lfpw/trainset \\
                                 --test ../shared/datasets/lfpw/testset

``--train`` takes one or more labelled folders (e.g. LFPW train and HELEN test); their images are
pooled in the order given (``train_folders`` in the JSON and the saved model's provenance
``training_folders``: each folder and its image count; with
``--load-model`` no training images are read and ``--train`` may be left out).
A training image that is also a test image (same file) is refused: the test folder must stay
held out. A folder used for training can then no longer be a fair test set for that model.

Same inputs and preprocessing as ``benchmarks.vs_menpofit`` (its ``load_inputs``: greyscale crops
with menpo's 50 % margin, the ``init_procrustes`` start shapes moved into the crop), the same model
size (reference diagonal 150, scales 0.5/1.0, 5/15 shape and 50/150 appearance modes, IGO), and the
same scoring (``benchmarks.common``). One model is trained with a cascade (``--stages`` stages,
``--perturbations`` perturbed starts per image and per mirrored image, ``--mirror`` to give the AAM
the mirrored images too); its rows:

* ``fast`` / ``accurate`` - the AAM's project-out and Wiberg fitters alone, ``[10, 10]`` iterations
  (the rows of ``benchmarks.vs_menpofit``);
* ``cascade`` - the learned cascade alone (``fitter="cascade"``), ``cascade[:3]`` its first three
  stages only (``cascade_stages=3``), and ``cascade_stage_nme_mean`` the mean NME after each stage;
* ``cascade+accurate`` / ``cascade+fast`` - the cascade, then that AAM fitter at the finest level
  (``--refine-iters`` iterations at most).

Timing: only the fit call, per image, after one untimed warm-up, wall-clock (``fit_ms_median``)
and process CPU (``fit_cpu_ms_median``), BLAS/OpenMP threads set to ``--blas-threads`` (1). The
training time excludes image loading; ``peak_rss_mb`` is the process's peak resident memory after
training (images loaded by the benchmark included). ``--upscale F`` enlarges each test crop F times
(bicubic) with its start and annotated shapes: the cost of fitting faces as big as in F times
larger photos (phone photos are 12 megapixels and more); the NME does not change with the scale.
The slow menpofit peer is not run here. The last stdout line is one JSON object.
"""

import argparse
import json
import os
import resource
import sys
import time

import cv2
import numpy as np

from benchmarks import common
from benchmarks.vs_menpofit import load_inputs

SUMMARY_KEYS = ("fit_ms_median", "fit_cpu_ms_median", "nme_mean", "nme_median", "auc_0.08",
                "failure_rate_0.08")


def training_items(folders, test_images=(), limit=None):
    """Training items (``{"image", "gt"}`` dicts, like ``load_inputs``) of several labelled folders.

    Parameters
    ----------
    folders : sequence of str
        Labelled folders (images with same-named ``.pts``), pooled in this order.
    test_images : iterable of str
        Test image paths; a training image that is one of them (the same file, or a copy with the
        same bytes) raises ``SystemExit``.
    limit : int, optional
        Keep the first ``limit`` items of the pooled list.

    Returns
    -------
    items : list of dict
    per_folder : list of dict
        ``{"path", "n"}`` for each folder (before ``limit``).
    """
    from aam.dataset import find_labelled_images

    held_out = {_file_digest(p) for p in test_images}
    items, per_folder, seen = [], [], set()
    for folder in folders:
        n = 0
        for it in find_labelled_images(folder):
            real = os.path.realpath(it.image_path)
            if _file_digest(real) in held_out:
                raise SystemExit(f"{it.image_path}: a test image is in the training folders")
            key = (real, os.path.realpath(it.annotation_path))  # a group photo's faces are distinct
            if key in seen:
                continue  # the same folder (or face) given twice: train on it once
            seen.add(key)
            items.append({"image": os.path.abspath(it.image_path),
                          "gt": np.asarray(it.load_shape(68), dtype=np.float64)})
            n += 1
        per_folder.append({"path": os.path.abspath(folder), "n": n})
    return items[:limit], per_folder


def _file_digest(path):
    import hashlib

    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def log(msg):
    print(f"[cascade {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def fit_rows(model, tests, test, fitters, max_iters):
    """Score each fitter over the test images: ``{name: row}`` and per-stage cascade errors.

    A name ``cascade[:k]`` runs only the first ``k`` stages of the cascade. Timed fits record no
    costs (the cascade alone would otherwise add the AAM residual of its result); the per-stage
    errors come from a separate, untimed pass.
    """
    gts = [t["gt"] for t in test]
    rows = {}
    for name in fitters:
        fitter, kw = _fitter_kwargs(name, max_iters)
        g0, off0 = tests[0]
        model.fit(g0, test[0]["init"] - off0, fitter=fitter, **kw)  # untimed warm-up
        out, ms, cpu = [], [], []
        for (g, off), t in zip(tests, test):
            c1 = time.process_time()
            t1 = time.perf_counter()
            r = model.fit(g, t["init"] - off, fitter=fitter, record_costs=False, **kw)
            ms.append((time.perf_counter() - t1) * 1e3)
            cpu.append((time.process_time() - c1) * 1e3)
            out.append(np.asarray(r.shape) + off)
        row = common.summarise(common.errors_of(out, gts), fit_ms=ms, fit_cpu_ms=cpu)
        rows[name] = {k: row[k] for k in SUMMARY_KEYS}
        log(f"{name}: nme_mean {row['nme_mean']:.4f} median {row['nme_median']:.4f} "
            f"fail {row['failure_rate_0.08']:.3f} fit_ms_median {row['fit_ms_median']:.2f}")
    stage_errors = None
    if model.cascade is not None:
        per = []
        for (g, off), t in zip(tests, test):
            r = model.fit(g, t["init"] - off, fitter="cascade", record_costs=True)
            per.append([common.nme(np.asarray(s) + off, t["gt"]) for s in r.shapes])
        stage_errors = [float(v) for v in np.mean(per, axis=0)]
    return rows, stage_errors


def _fitter_kwargs(name, max_iters):
    """``(fitter, fit keyword arguments)`` for a benchmark row name."""
    kw = {"max_iters": max_iters[name]} if max_iters.get(name) is not None else {}
    if name.startswith("cascade[:"):
        kw["cascade_stages"] = int(name[len("cascade[:"):-1])
        return "cascade", kw
    return name, kw


def descriptor_costs(model, gray, shape, repeats=50):
    """Milliseconds of the descriptors a fit computes, on one test face (median of ``repeats``).

    ``features_ms``: each dense feature of :mod:`aam.features` on the model's finest canvas (what
    an AAM of those features pays per fit and level); ``cascade_stage_ms``: each cascade stage's
    pooled maps and landmark descriptors on its canvas (the whole padded canvas; fitting reads
    only the landmarks' region).
    """
    from aam.canvas import extract_canvas, level_matrix
    from aam.features import FEATURES
    from aam.fitting.cascade import padded_frame, stage_descriptors
    from aam.procrustes import apply_affine, compose_affine

    def med(fn):
        fn()
        ts = []
        for _ in range(repeats):
            t = time.perf_counter()
            fn()
            ts.append((time.perf_counter() - t) * 1e3)
        return float(np.median(ts))

    fine = max(model.levels, key=lambda lv: lv.scale)
    M = compose_affine(level_matrix(fine.scale), model.canvas_matrix(shape))
    raw = extract_canvas(gray, M, fine.frame_size)
    out = {"canvas_size": list(fine.frame_size),
           "features_ms": {name: med(lambda f=fn: f(raw)) for name, (fn, _) in FEATURES.items()}}
    if model.cascade is not None:
        casc = model.cascade
        stage_ms = []
        for st in casc.stages:
            _, size = padded_frame(casc.frame_size, casc.diagonal, st.scale)
            Ms = casc.stage_matrix(shape, st.scale)
            c = extract_canvas(gray, Ms, size)
            pts = apply_affine(Ms, shape if st.points is None else shape[st.points])
            stage_ms.append(med(lambda c=c, pts=pts, st=st: stage_descriptors(c, pts, st)))
        out["cascade_stage_ms"] = stage_ms
    return out


def parse_stages(text):
    """``"4"`` (a count) or ``"0.5,7,2;1,6,2"`` (scale,cell,grid per stage)."""
    if ";" not in text and "," not in text:
        return int(text)
    return [(float(a), int(b), int(c)) for a, b, c in (s.split(",") for s in text.split(";") if s)]


def parse_parts(text):
    """``"none"`` or ``"2,4,3,right_eye+left_eye;..."`` (scale,cell,grid,groups per part stage);
    a stage's groups may instead be point indices (``"2,3,3,48+54+60+64"``)."""
    if text.strip().lower() in ("none", ""):
        return None
    out = []
    for item in (s for s in text.split(";") if s):
        a, b, c, groups = item.split(",")
        names = [g for g in groups.split("+") if g]
        if all(g.isdigit() for g in names):
            names = [int(g) for g in names]
        out.append((float(a), int(b), int(c), tuple(names)))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train", nargs="+", metavar="FOLDER",
                    help="one or more folders of training images with .pts (pooled)")
    ap.add_argument("--test", required=True, help="folder of the LFPW test images with .pts")
    ap.add_argument("--init-shapes", default=common.DEFAULT_INIT_SHAPES)
    ap.add_argument("--init-key", default="init_procrustes")
    ap.add_argument("--features", default="igo")
    ap.add_argument("--diagonal", type=float, default=150.0,
                    help="reference-frame bounding-box diagonal at scale 1, pixels (the model's resolution)")
    ap.add_argument("--stages", default="4", help="stage count, or scale,cell,grid;... per stage")
    ap.add_argument("--parts", default=None,
                    help="part stages after the cascade: 'none', or scale,cell,grid,group+group;... "
                         "(default: train_aam's)")
    ap.add_argument("--part-ridge", type=float, default=None, help="ridge of the part stages (default: train_aam's, 1.0)")
    ap.add_argument("--perturbations", type=int, default=8)
    ap.add_argument("--ridge", type=float, default=None)
    ap.add_argument("--noise", type=float, default=None,
                    help="size of the cascade's perturbed training starts (default: train_aam's, 0.04)")
    ap.add_argument("--other-shapes", type=float, default=None,
                    help="fraction of the cascade's training starts from other training faces' shapes "
                         "(default: train_aam's, 0.25)")
    ap.add_argument("--mirror", action="store_true", help="train on the mirrored images too")
    ap.add_argument("--no-cascade-mirror", action="store_true",
                    help="train the cascade without the mirrored faces (by default it uses them, "
                         "the AAM only with --mirror)")
    ap.add_argument("--exact-stages", type=int, default=None,
                    help="first cascade stages trained on canvases aligned to each perturbed start "
                         "(default: the model's, the coarse stages)")
    ap.add_argument("--refine-iters", default=None,
                    help="AAM iterations after the cascade: N (finest level) or one per level, "
                         "coarse to fine, e.g. 3,2 (default: the model's)")
    ap.add_argument("--fitters", default="fast,accurate,cascade[:3],cascade,cascade+fast,cascade+accurate",
                    help="rows to measure; cascade[:k] runs the first k cascade stages only")
    ap.add_argument("--limit-train", type=int, default=None)
    ap.add_argument("--limit-test", type=int, default=None)
    ap.add_argument("--save-model", help="also write the trained model here (.aam)")
    ap.add_argument("--load-model", help="fit with this .aam instead of training one (no training figures)")
    ap.add_argument("--blas-threads", type=int, default=1)
    ap.add_argument("--upscale", type=float, default=1.0,
                    help="fit the test crops enlarged this many times, with their shapes (what faces "
                         "in that much larger photos cost; NME does not depend on the scale)")
    args = ap.parse_args(argv)
    if not args.train and not args.load_model:
        ap.error("--train is required unless --load-model is given")
    common.pin_blas_threads("benchmarks.cascade", args.blas_threads, argv)

    from aam.dataset import find_labelled_images
    from aam.imageio import load_image

    _, test = load_inputs(args.test, args.test, args.init_shapes, args.init_key, 0, args.limit_test)
    train, per_folder = [], []
    if not args.load_model:  # a loaded model needs no training images
        held_out = [it.image_path for it in find_labelled_images(args.test)]
        train, per_folder = training_items(args.train, held_out, args.limit_train)
    t0 = time.perf_counter()
    greys, shapes = [], []
    for t in train:
        g, off = common.crop_grey(load_image(t["image"]), t["gt"], 0.5)
        greys.append(g.astype(np.float32))
        shapes.append(t["gt"] - off)
    tests = []
    for t in test:
        g, off = common.crop_grey(load_image(t["image"]), t["gt"], 0.5)
        if args.upscale != 1.0:  # as from a photo upscale times larger (pixel centres kept)
            g = cv2.resize(g, None, fx=args.upscale, fy=args.upscale, interpolation=cv2.INTER_CUBIC)
            t["init"], t["gt"] = [(s + 0.5) * args.upscale - 0.5 for s in (t["init"], t["gt"])]
            off = off * args.upscale
        tests.append((g.astype(np.float32), off))
    log(f"loaded {len(greys)} training and {len(tests)} test images in {time.perf_counter() - t0:.1f} s")
    result = {"benchmark": "cascade", "n_train": len(train), "n_test": len(test), "init_key": args.init_key,
              "upscale": args.upscale,
              "train_folders": per_folder, "test": os.path.abspath(args.test),
              "machine": common.machine_info()}
    start = common.summarise(common.errors_of([t["init"] for t in test], [t["gt"] for t in test]))
    result["start"] = {k: start[k] for k in SUMMARY_KEYS if k in start}

    if args.load_model:
        from aam.model_io import load_aam

        model = load_aam(args.load_model)
        result["training"] = {"loaded": os.path.abspath(args.load_model), "provenance": model.provenance}
    else:
        model = _train(args, greys, shapes, result)
    fitters = [f for f in args.fitters.split(",") if f]
    max_iters = {"fast": [10, 10], "accurate": [10, 10]}
    if args.refine_iters is not None:
        it = [int(v) for v in args.refine_iters.split(",")] if "," in args.refine_iters else int(args.refine_iters)
        max_iters.update({"cascade+fast": it, "cascade+accurate": it})
    result["loadavg_before"] = common.machine_info()["loadavg"]
    if model.cascade is None:
        fitters = [f for f in fitters if not f.startswith("cascade")]
    rows, stage_errors = fit_rows(model, tests, test, fitters, max_iters)
    result["descriptor_costs"] = descriptor_costs(model, tests[0][0], test[0]["init"] - tests[0][1])
    result["loadavg_after"] = common.machine_info()["loadavg"]
    result["rows"] = rows
    result["cascade_stage_nme_mean"] = stage_errors
    result["best_fitter"] = model.best_fitter
    result["part_passes"] = model.cascade.part_passes if model.cascade is not None else None
    print(json.dumps(common.rounded(result)))


def _train(args, greys, shapes, result):
    from aam.templates import IBUG68
    from aam.training import train_aam

    stages = parse_stages(args.stages)
    kw = {} if args.ridge is None else {"cascade_ridge": args.ridge}
    if args.parts is not None:
        kw["cascade_parts"] = parse_parts(args.parts)
    if args.part_ridge is not None:
        kw["cascade_part_ridge"] = args.part_ridge
    if args.noise is not None:
        kw["cascade_noise"] = args.noise
    if args.other_shapes is not None:
        kw["cascade_other_shapes"] = args.other_shapes
    t0 = time.perf_counter()
    c0 = time.process_time()
    model = train_aam(greys, shapes, IBUG68, diagonal=args.diagonal, scales=(0.5, 1.0), n_shape=(5, 15),
                      n_appearance=(50, 150), features=args.features, augment_mirror=args.mirror,
                      cascade_stages=stages, cascade_perturbations=args.perturbations,
                      cascade_mirror=False if args.no_cascade_mirror else None,
                      cascade_exact_stages=args.exact_stages, **kw)
    train_s = time.perf_counter() - t0
    train_cpu_s = time.process_time() - c0
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    casc = model.provenance.get("cascade") or {}
    log(f"trained in {train_s:.1f} s (cascade {casc.get('train_seconds', 0):.1f} s), peak RSS {peak_mb:.0f} MB")
    # which folders the model learnt from, so that a later benchmark can tell a held-out test set
    model.provenance["training_folders"] = result.get("train_folders", [])
    if args.save_model:
        from aam.model_io import save_aam

        save_aam(model, args.save_model)
    result["training"] = {"train_s": train_s, "train_cpu_s": train_cpu_s,
                          "cascade_train_s": casc.get("train_seconds"),
                          "peak_rss_mb": peak_mb, "features": args.features, "mirror": args.mirror,
                          "cascade_mirror": casc.get("mirror"),
                          "exact_stages": casc.get("exact_stages"),
                          "perturbations": args.perturbations,
                          "stages": [[st.scale, st.cell, st.grid] + ([] if st.points is None else [len(st.points)])
                                     for st in model.cascade.stages]
                          if model.cascade is not None else [],
                          "ridge": casc.get("ridge"),
                          "noise": casc.get("noise"),
                          # the start recipe (detector-like scale spread), recorded by train_cascade
                          "cascade_starts": getattr(model.cascade, "training", None)}
    return model


if __name__ == "__main__":
    main()
