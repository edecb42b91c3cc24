"""Basic-action weights on real photos: from our fits, from dlib's landmarks, against the annotation's.

    python -m benchmarks.weights_photos --model MODEL.aam --test ../shared/datasets/lfpw/testset

The weights are solved by the solver the ``animate`` command uses by default
(:func:`animator.solve.factory.make_solver` with the command's defaults: the paper's 2-D solver,
:class:`animator.solve.solver.WeightSolver` with its default point weights (the jaw contour at
0.3), on the expression database derived from the default head's rig, no smoothing), one photo at a time (:meth:`~animator.solve.solver.WeightSolver.solve`,
its ``actions``: the six bounded action weights), from three sets of 68 landmarks per test image:

* the human annotation (``.pts``): the reference weights;
* ours: the photo chain from our own detector (``evaluate --init detect``, i.e.
  :func:`benchmarks.from_detector.run_ours`, the model's best fitter), and with ``--init-shapes``
  also from those start shapes (``evaluate --init FILE``: the shared LFPW start shapes);
* the ``animate`` command: its own chain with its defaults (:func:`run_animate`: its detector,
  its fitter for stills, box scalings and face choice), as a user animating photos gets them
  (side ``animate``; it takes the largest face, not the annotated one, and is left out of the
  common images, which stay those of the detector-based sides below); ``--animate-fitter`` and
  ``--animate-face`` give the chain another ``--fitter`` or ``--face``;
* dlib: its HOG detector and 68-point predictor (:func:`benchmarks.from_detector.run_dlib`, its
  venv, the same run);
* with ``--dlib-same-data``: dlib's method trained on the photos our model learnt from (its
  provenance's ``training_folders``; :func:`benchmarks.from_detector.same_data_dlib`: its ERT
  trainer, its detector's boxes, mirrored copies, its default options), then its detector and
  that predictor (side ``dlib_same_data_detect``, scored on the same common images but not
  shaping them). The shipped predictor learnt from about three times as many faces as the shared
  data hold; this side compares the methods on equal data (``ours_vs_dlib_same_data_mae_ratio``).

``mae`` is the mean absolute difference of the six action weights from the annotation's, over
the images where every detector-based side found the face (``n_common``; each side's misses are
counted, and its MAE over all its own found faces is given too); ``mae_per_action`` splits it by
action, ``bias_per_action`` gives its sign, and ``mae_per_action_at_rest`` / ``_active`` split it
by whether the annotation's weight is at rest (``reference_at_rest_fraction`` of all the test
images; most brows are): at rest a side's noise can only read as a positive weight. The landmark
NME of each side on the same images is reported beside it, and ``expression_offsets_mean``: where
its brows, mouth corners and eye corners sit against the annotation's, once aligned to it
(:func:`aam.metrics.expression_offsets`, in eye distances; a brow too high reads as raised, a
mouth too narrow as a weaker smile).
``test_in_training`` says whether ``--test`` is one of the model's training folders (from its
provenance, see :func:`benchmarks.from_detector.trained_on`; null when the model does not record
them): a trained-on test set measures training error. The last stdout line is one JSON object.
"""

import argparse
import json
import os
import sys
import time

import numpy as np

from aam.metrics import EXPRESSION_DISTANCES, expression_offsets
from benchmarks import common


def log(msg):
    print(f"[weights_photos {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def animate_args(*extra):
    """The ``animate`` command's parsed options: its defaults, then ``extra`` command-line words."""
    from animator.cli_animate import add_parser

    ap = argparse.ArgumentParser()
    add_parser(ap.add_subparsers())
    return ap.parse_args(["animate", "model.aam", "source", "--out", "unused.csv", *extra])


def animate_solver():
    """The ``animate`` command's default weight solver (its own factory, with its defaults)."""
    from animator.cli_animate import solver_from_args

    solver, _ = solver_from_args(animate_args(), 640, 480)  # the size only matters for --pose-aware
    return solver


def run_animate(model, items, fitter=None, face=None):
    """Landmarks of each photo by the ``animate`` command's own chain, with its defaults
    (:func:`animator.cli_animate.face_pipeline_from_args`: its detector, fitter, box scalings
    and face choice, one photo at a time) or the given ``--fitter`` and ``--face``; ``None`` where
    it finds no face or its judge rejects the fit (the command writes no weights for that frame)."""
    from aam.imageio import load_image
    from animator.cli_animate import face_pipeline_from_args

    words = (["--fitter", fitter] if fitter else []) + (["--face", face] if face else [])
    chain = face_pipeline_from_args(animate_args(*words), model, None, continuous=False)
    out = []
    for it in items:
        res = chain.process(load_image(it["image"]), continuous=False)
        shape = res.shape  # the accepted fit: what the command solves weights from
        out.append(None if shape is None else np.asarray(shape, dtype=np.float64))
    return out


def _offsets(shapes, gts, template):
    """``(K, 4)`` :func:`~aam.metrics.expression_offsets` of each shape (NaN rows for None)."""
    missed = np.full(len(EXPRESSION_DISTANCES), np.nan)
    return np.array([missed if s is None else expression_offsets(s, g, template) for s, g in zip(shapes, gts)])


def solve_all(solver, shapes):
    """``(K, 6)`` action weights of each shape (NaN rows for None), one photo at a time."""
    out = np.full((len(shapes), 6), np.nan)
    for k, s in enumerate(shapes):
        if s is None:
            continue
        solver.reset()
        out[k] = solver.solve(np.asarray(s, dtype=np.float64)).actions
    return out


#: A reference weight below this counts as the action at rest (``mae_per_action_at_rest``): there
#: the solver's bound at 0 turns any landmark noise into a positive weight, so a side's error at
#: rest is its noise and bias pointing the action's way, and its error elsewhere (``_active``) how
#: well it follows the action.
AT_REST = 0.02


def _per_action(values, mask, action_names):
    """Column means of ``values`` over the rows of each column's ``mask`` (NaN where none)."""
    out = {}
    for j, a in enumerate(action_names):
        m = mask[:, j]
        out[a] = float(values[m, j].mean()) if m.any() else float("nan")
    return out


def side_figures(w, w_ref, errors, common_mask, action_names, offsets=None):
    """A side's weight error against the annotation's, on the common images (those of them it
    found, for a side outside the common set) and on its own.

    Besides the MAE, per action: the signed mean error (``bias_per_action``: below 0 reads the
    action too weak) and the MAE split by whether the annotation's weight is at rest (below
    :data:`AT_REST`) or active. ``offsets``, ``(K, 4)`` per image (NaN rows where not found), are
    :func:`aam.metrics.expression_offsets`: their mean on the same images is
    ``expression_offsets_mean``.
    """
    found = np.all(np.isfinite(w), axis=1)
    common_mask = common_mask & found
    d = np.abs(w - w_ref)
    e = np.asarray(errors, dtype=np.float64)
    rows = np.broadcast_to(common_mask[:, None], w_ref.shape)
    rest = w_ref < AT_REST
    return {"n_found": int(found.sum()), "n_missed": int((~found).sum()),
            "mae": float(d[common_mask].mean()) if common_mask.any() else float("nan"),
            "mae_median_image": float(np.median(d[common_mask].mean(axis=1))) if common_mask.any() else float("nan"),
            "mae_per_action": {a: float(v) for a, v in zip(action_names, d[common_mask].mean(axis=0))},
            "bias_per_action": _per_action(w - w_ref, rows, action_names),
            "mae_per_action_at_rest": _per_action(d, rows & rest, action_names),
            "mae_per_action_active": _per_action(d, rows & ~rest, action_names),
            "mae_own_found": float(d[found].mean()) if found.any() else float("nan"),
            "nme_mean_common": float(np.mean(e[common_mask])) if common_mask.any() else float("nan"),
            "nme_median_common": float(np.median(e[common_mask])) if common_mask.any() else float("nan"),
            **({} if offsets is None else {"expression_offsets_mean": dict(zip(
                EXPRESSION_DISTANCES, np.asarray(offsets)[common_mask].mean(axis=0).tolist()))})}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True, help=".aam model with 68 iBUG points")
    ap.add_argument("--test", required=True, help="folder of labelled test photos (.pts)")
    ap.add_argument("--init-shapes", help="also fit from these start shapes (e.g. the shared LFPW file)")
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--no-dlib", action="store_true")
    ap.add_argument("--animate-fitter", default=None,
                    help="run the animate command's chain with this --fitter (default: the command's default)")
    ap.add_argument("--animate-face", choices=("best", "largest"), default=None,
                    help="run the animate command's chain with this --face (default: the command's default)")
    ap.add_argument("--dlib-same-data", action="store_true",
                    help="also train dlib's ERT on the model's training folders and score it (cached)")
    ap.add_argument("--blas-threads", type=int, default=1)
    args = ap.parse_args(argv)
    common.pin_blas_threads("benchmarks.weights_photos", args.blas_threads, argv)

    from aam.dataset import find_labelled_images
    from animator.face_pipeline import animate_settings
    from animator.rig.actions import EXPRESSIVE_ACTIONS
    from benchmarks.from_detector import run_dlib, run_ours, same_data_dlib, trained_on
    from labeler.cli import evaluate

    model = common.load_ibug68_model(args.model, "the default rig database has")
    items = [{"image": os.path.abspath(it.image_path), "gt": np.asarray(it.load_shape(68), dtype=np.float64)}
             for it in find_labelled_images(args.test)[:args.limit]]
    gts = [it["gt"] for it in items]
    held = trained_on(model, args.test)
    same_data = None
    if args.dlib_same_data:
        try:
            same_data = same_data_dlib(model, args.model)
        except ValueError as e:
            ap.error(str(e))
    if held:
        log(f"warning: {args.test} is one of the model's training folders: this measures training error")
    solver = animate_solver()
    actions = list(EXPRESSIVE_ACTIONS)
    w_ref = solve_all(solver, gts)
    sides, errors = {}, {}
    row, det = run_ours(model, args.test, "best", args.limit)
    log(f"ours from detector ({row['fitter']}): nme_mean {row['nme_mean']:.4f}, missed {row['n_missed']}")
    sides["ours_detect"] = [None if d["fitted_shape"] is None else np.asarray(d["fitted_shape"]) for d in det]
    errors["ours_detect"] = [d["nme"] for d in det]
    t0 = time.perf_counter()
    stills = animate_settings(False, fitter=args.animate_fitter, face_choice=args.animate_face)  # what animate runs on photos
    stills_fitter = stills["fitter"]
    sides["animate"] = run_animate(model, items, stills_fitter, stills["face_choice"])
    errors["animate"] = common.errors_of(sides["animate"], gts)
    log(f"the animate command's chain ({stills_fitter} fitter): "
        f"{sum(s is None for s in sides['animate'])} missed, {time.perf_counter() - t0:.0f} s")
    if args.init_shapes:
        det2 = []
        evaluate(model, args.test, os.path.abspath(args.init_shapes), "best", args.limit, details=det2)
        by_name = {os.path.abspath(d["image"]): d for d in det2}
        sides["ours_start_shapes"] = [None if it["image"] not in by_name else np.asarray(by_name[it["image"]]["fitted_shape"])
                                      for it in items]
        errors["ours_start_shapes"] = [by_name[it["image"]]["nme"] if it["image"] in by_name else float("nan")
                                       for it in items]
    dlib_runs = ([] if args.no_dlib else [("dlib_detect", None)]) + (
        [] if same_data is None else [("dlib_same_data_detect", same_data[0])])
    for side, predictor in dlib_runs:
        dl = run_dlib(items, 3600, predictor=predictor)["configs"]["hog"]
        sides[side] = [None if s is None else np.asarray(s) for s in dl["shapes"]]
        errors[side] = common.errors_of(sides[side], gts)
    weights = {k: solve_all(solver, v) for k, v in sides.items()}
    detect_sides = [k for k in weights if k.endswith("_detect") and k != "dlib_same_data_detect"]
    common_mask = np.all([np.all(np.isfinite(weights[k]), axis=1) for k in detect_sides], axis=0)
    result = {"benchmark": "weights_photos", "test": os.path.abspath(args.test), "n_test": len(items),
              "model": os.path.abspath(args.model), "fitter": row["fitter"], "animate_fitter": stills_fitter,
              "animate_face_choice": stills["face_choice"],
              "model_n_training_images": model.provenance.get("n_training_images"),
              "model_training_folders": model.provenance.get("training_folders"),
              "test_in_training": held,
              "solver": f"{type(solver).__name__} (animate's default: rig database of the default head)",
              "n_common": int(common_mask.sum()), "actions": actions,
              "reference_weights_mean": {a: float(v) for a, v in zip(actions, w_ref.mean(axis=0))},
              "reference_at_rest_fraction": {a: float(v) for a, v in zip(actions, (w_ref < AT_REST).mean(axis=0))},
              "sides": {k: side_figures(weights[k], w_ref, errors[k], common_mask, actions,
                                        _offsets(sides[k], gts, model.template)) for k in weights},
              "machine": common.machine_info()}
    if "dlib_detect" in weights:
        ours, theirs = result["sides"]["ours_detect"]["mae"], result["sides"]["dlib_detect"]["mae"]
        result["ours_vs_dlib_mae_ratio"] = ours / theirs if theirs > 0 else float("nan")
        result["ours_at_or_below_dlib"] = bool(ours <= theirs)
    if same_data is not None:
        theirs = result["sides"]["dlib_same_data_detect"]["mae"]
        result["dlib_same_data"] = same_data[1]
        result["ours_vs_dlib_same_data_mae_ratio"] = result["sides"]["ours_detect"]["mae"] / theirs
    print(json.dumps(common.rounded(result)))


if __name__ == "__main__":
    main()
