"""menpofit's side of ``benchmarks.vs_menpofit``; runs inside the cached menpo venv.

That venv (numpy<2, scipy<1.14, menpo 0.11.1, menpofit 0.7.1, OpenCV for menpo's affine warps)
is built by ``benchmarks.peers.ensure_venv``; our ``aam`` package is not installed there.

    python _menpofit_worker.py --task TASK.json --out RESULT.json [--features no_op,igo]

``TASK.json`` (written by ``vs_menpofit``) lists the training images with their ground truth and the
test images with ground truth, start shape and crop box, all 0-based (x, y) pixels in the image on
disk. The recipe follows ``../shared/benchmarks/README.md``: greyscale images cropped to their
landmarks with a 50 % margin (``crop_to_landmarks_proportion(0.5)``), ``HolisticAAM`` with
reference-shape diagonal 150, scales (0.5, 1.0), shape/appearance components [5, 15]/[50, 150],
fitted with project-out and Wiberg inverse compositional Lucas-Kanade, ``max_iters`` per scale
(``[10, 10]``: what menpofit's ``max_iters=20`` means for two scales).

Every configuration's figures (train_s, fit_ms_median, nme_mean, nme_median, auc_0.08,
failure_rate_0.08) and per-image final shapes are written to ``RESULT.json`` after each
configuration, so a crash keeps what was measured; the last stdout line is a JSON summary.
"""

import argparse
import json
import os
import sys
import time
import warnings

import numpy as np

# benchmarks/common.py is numpy-only and loads aam/metrics.py by file path, so this venv scores
# its fits with the workbench's own metrics (a missed face is a failure)
sys.path.insert(0, os.path.abspath(os.path.join(os.path.dirname(__file__), "..")))
from benchmarks import common  # noqa: E402

warnings.filterwarnings("ignore")

import menpo  # noqa: E402
import menpo.io as mio  # noqa: E402
import menpofit  # noqa: E402
from menpo.feature import igo, no_op  # noqa: E402
from menpo.shape import PointCloud  # noqa: E402
from menpofit.aam import HolisticAAM, LucasKanadeAAMFitter  # noqa: E402
from menpofit.aam.algorithm.lk import (ProjectOutInverseCompositional,  # noqa: E402
                                       WibergInverseCompositional)

FEATURES = {"no_op": no_op, "igo": igo}
FITTERS = {"project_out": ProjectOutInverseCompositional, "wiberg": WibergInverseCompositional}


_LOG = []


def log(msg):
    """Progress to stderr and, with ``--log FILE``, to that file (stderr is captured by the caller)."""
    line = f"[menpofit {time.strftime('%H:%M:%S')}] {msg}"
    print(line, file=sys.stderr, flush=True)
    for path in _LOG:
        with open(path, "a") as f:
            f.write(line + "\n")


def prepare(path, gt_xy, crop=None, proportion=0.5):
    """Load ``path`` as menpo does, attach ``gt_xy`` (our x, y -> menpo's y, x), crop, greyscale."""
    img = mio.import_image(path, landmark_resolver=None)  # the ground truth comes from the task
    img.landmarks["gt"] = PointCloud(np.asarray(gt_xy, dtype=np.float64)[:, ::-1].copy())
    img, tr = img.crop_to_landmarks_proportion(proportion, group="gt", return_transform=True)
    if img.n_channels == 3:
        img = img.as_greyscale(mode="luminosity")
    elif img.n_channels != 1:
        img = img.as_greyscale(mode="average")
    # crop_to_landmarks_proportion is a translation by the crop's top-left corner (y, x)
    offset_xy = tr.apply(np.zeros((1, 2)))[0, ::-1]
    if crop is not None and not np.allclose(offset_xy, crop[:2]):
        raise RuntimeError(f"{path}: menpo crop offset {offset_xy} differs from the task's {crop[:2]}")
    return img, offset_xy


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--features", default="no_op,igo")
    ap.add_argument("--fitters", default="project_out,wiberg")
    ap.add_argument("--log", default=None, help="also append progress lines to this file")
    args = ap.parse_args(argv)
    if args.log:
        _LOG.append(args.log)
    with open(args.task) as f:
        task = json.load(f)
    st = task["settings"]
    feats = [s for s in args.features.split(",") if s]
    fitters = [s for s in args.fitters.split(",") if s]

    result = {"side": "menpofit", "menpo": menpo.__version__, "menpofit": menpofit.__version__,
              "numpy": np.__version__, "machine": common.machine_info(), "settings": st,
              "configs": {}}
    try:
        import threadpoolctl
        result["blas"] = [{k: d.get(k) for k in ("internal_api", "version", "num_threads",
                                                 "architecture")}
                          for d in threadpoolctl.threadpool_info()]
    except Exception:  # informative only
        pass

    def save():
        tmp = args.out + ".tmp"
        with open(tmp, "w") as f:
            json.dump(result, f)
        os.replace(tmp, args.out)

    t0 = time.perf_counter()
    train = []
    for i, item in enumerate(task["train"]):
        img, _ = prepare(item["image"], item["gt"], proportion=st["crop_proportion"])
        train.append(img)
        if (i + 1) % 100 == 0:
            log(f"loaded {i + 1}/{len(task['train'])} training images")
    result["train_load_s"] = time.perf_counter() - t0
    tests, offsets, gts, inits = [], [], [], []
    for item in task["test"]:
        img, off = prepare(item["image"], item["gt"], crop=item["crop"],
                           proportion=st["crop_proportion"])
        tests.append(img)
        offsets.append(off)
        gts.append(np.asarray(item["gt"], dtype=np.float64))
        inits.append(np.asarray(item["init"], dtype=np.float64))
    log(f"loaded {len(train)} training and {len(tests)} test images "
        f"in {time.perf_counter() - t0:.1f} s")

    for feat in feats:
        log(f"training HolisticAAM features={feat}")
        t0 = time.perf_counter()
        aam = HolisticAAM(train, group="gt", holistic_features=FEATURES[feat],
                          diagonal=st["diagonal"], scales=tuple(st["scales"]),
                          max_shape_components=list(st["n_shape"]),
                          max_appearance_components=list(st["n_appearance"]), verbose=False)
        train_s = time.perf_counter() - t0
        log(f"trained features={feat} in {train_s:.1f} s")
        ref = aam.reference_shape.points[:, ::-1]
        if st.get("reference_shape_xy") is not None:
            ref_diff = float(np.max(np.abs(ref - np.asarray(st["reference_shape_xy"]))))
        else:
            ref_diff = None
        for fit_name in fitters:
            fitter = LucasKanadeAAMFitter(aam, lk_algorithm_cls=FITTERS[fit_name],
                                          n_shape=list(st["n_shape"]),
                                          n_appearance=list(st["n_appearance"]))
            # one untimed warm-up fit: first-call costs (imports, caches) are not per-image work
            fitter.fit_from_shape(tests[0].copy(),
                                  PointCloud((inits[0] - offsets[0])[:, ::-1].copy()),
                                  max_iters=list(st["max_iters"]))
            shapes, ms, cpu, iters = [], [], [], []
            for k, (img, off, init) in enumerate(zip(tests, offsets, inits)):
                start = PointCloud((init - off)[:, ::-1].copy())
                c = time.process_time()
                t = time.perf_counter()
                r = fitter.fit_from_shape(img, start, max_iters=list(st["max_iters"]))
                ms.append((time.perf_counter() - t) * 1e3)
                cpu.append((time.process_time() - c) * 1e3)
                shapes.append(r.final_shape.points[:, ::-1] + off)
                iters.append(int(r.n_iters))
            errs = common.errors_of(shapes, gts)
            row = common.summarise(errs, fit_ms=ms, fit_cpu_ms=cpu)
            row.update({"features": feat, "fitter": fit_name, "train_s": train_s,
                        "n_iters_mean": float(np.mean(iters)),
                        "reference_shape_max_diff_px": ref_diff,
                        "errors": errs, "fit_ms": ms, "fit_cpu_ms": cpu,
                        "shapes": [np.round(s, 4).tolist() for s in shapes]})
            result["configs"][f"{feat}/{fit_name}"] = row
            save()
            log(f"{feat}/{fit_name}: cpu_ms_median {row['fit_cpu_ms_median']:.1f} nme_mean {row['nme_mean']:.4f} median {row['nme_median']:.4f} "
                f"auc {row['auc_0.08']:.3f} fail {row['failure_rate_0.08']:.3f} "
                f"fit_ms_median {row['fit_ms_median']:.1f}")
        del aam
    save()
    result["machine_end"] = common.machine_info()
    save()
    summary = {k: {m: v[m] for m in ("train_s", "fit_ms_median", "fit_cpu_ms_median", "nme_mean", "nme_median",
                                     "auc_0.08", "failure_rate_0.08")}
               for k, v in result["configs"].items()}
    print(json.dumps({"out": args.out, "configs": common.rounded(summary)}))


if __name__ == "__main__":
    main()
