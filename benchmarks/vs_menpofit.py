"""Our AAM against menpofit's HolisticAAM (and dlib's 68-point predictor) on LFPW.

    python -m benchmarks.vs_menpofit --train ../shared/datasets/lfpw/trainset \\
                                     --test ../shared/datasets/lfpw/testset

Both AAMs are trained on the same images with the same model size (reference-shape diagonal 150,
scales (0.5, 1.0), shape components (5, 15), appearance components (50, 150), the same iteration
budget: menpofit's ``max_iters=20`` means 10 iterations at each of the two scales, so both sides get
``[10, 10]``) and both fit the test images from the same start shapes
(``../shared/benchmarks/lfpw_testset_init_shapes.json``, key ``init_procrustes``). Both get the
same preprocessing, the one the reference figures were measured with: greyscale (menpo's
luminosity weights) and cropped to the annotated landmarks with a 50 % margin (menpo's
``crop_to_landmarks_proportion(0.5)``); the start shapes are moved into the crop and the fitted
shapes back. Every side is scored by the same code (``benchmarks.common``). The start-shape file
was made from the original LFPW images; 8 of the 224 test images here were stored downscaled (to
1000 px), so their start shapes are moved by the scale that maps the file's ground truth onto the
local one (``common.match_to_dataset``; errors are unchanged), counted as ``n_test_rescaled``.

menpofit (numpy<2, scipy<1.14, menpo 0.11.1, menpofit 0.7.1) and dlib live in their own cached
venvs (``benchmarks.peers``), never in ours. Training menpofit takes several minutes per feature
type, so peer results are cached in ``<cache>/peers/results/<hash>.json`` (``animator.cache``), keyed by
the settings, the inputs, the worker's source, the venv requirements and the CPU model;
``--refresh-peers`` measures them again. The output says whether the peer figures came from the
cache and when they were measured.

Timing: only the fit call is timed (after one untimed warm-up), per image, as wall-clock
milliseconds (``fit_ms_median``) and as process CPU milliseconds (``fit_cpu_ms_median``); training
time excludes image loading. The sides run one after another, never at once, with the same
environment: BLAS/OpenMP threads set to ``--blas-threads`` (1 by default, for every side; on a
2-core machine shared with other work, threaded BLAS mostly measures the contention) and
``OPENBLAS_CORETYPE`` / ``OPENBLAS_L2_SIZE`` left as they are -- except that a peer whose old
OpenBLAS does not recognise the CPU gets the kernel its venv's newer OpenBLAS detects
(``peer_blas_env``). The output records the environment and the load averages. Cached peer
figures were timed in an earlier run: for a speed claim, use ``--refresh-peers`` on a quiet
machine, or read the ``*_cpu`` ratios, which other load disturbs much less.

The last stdout line is one JSON object: per side and configuration ``train_s``,
``fit_ms_median``, ``nme_mean``, ``nme_median``, ``auc_0.08``, ``failure_rate_0.08``; the start
shapes' own figures; dlib's rows; and the ratios ``fast_speedup`` (menpofit project-out ms / our
fast ms, same features), ``fast_nme_ratio`` (our fast / menpofit project-out, mean NME),
``accurate_speedup`` (menpofit's most accurate configuration ms / our accurate ms) and
``accurate_nme_ratio`` (ours / theirs, mean NME). The top-level ratios use ``--primary-features``
(IGO by default); ``ratios`` has them for every feature type. If our AAM core cannot be imported
the peers are still reported.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from animator.cache import file_sha256, user_cache_dir
from benchmarks import common
from benchmarks.peers import ensure_venv, run_in_venv

HERE = os.path.dirname(os.path.abspath(__file__))
MENPOFIT_WORKER = os.path.join(HERE, "_menpofit_worker.py")
DLIB_WORKER = os.path.join(HERE, "_dlib_landmarks_worker.py")

#: menpo 0.11.1 / menpofit 0.7.1 need numpy<2 and scipy<1.14 (checked on Python 3.11: numpy 1.26.4,
#: scipy 1.13.1). OpenCV (last numpy-1 compatible release line) gives menpo its fast affine warps
#: instead of the scipy fallback it warns about, so menpofit is timed at its best.
MENPOFIT_REQS = ["numpy<2", "scipy<1.14", "menpo==0.11.1", "menpofit==0.7.1",
                 "opencv-python-headless<4.12"]
DLIB_REQS = ["dlib-bin==20.0.1.post1", "face-recognition-models==0.3.0", "numpy"]

VENV_NAMES = {"menpofit": "menpofit-holistic-aam", "dlib": "dlib-68-landmarks"}

#: our feature names -> menpo's
FEATURES = {"intensity": "no_op", "igo": "igo"}
SUMMARY_KEYS = ("train_s", "fit_ms_median", "fit_cpu_ms_median", "nme_mean", "nme_median",
                "auc_0.08", "failure_rate_0.08")


def log(msg):
    print(f"[vs_menpofit {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------------------------
# inputs
# ----------------------------------------------------------------------------------------------

def load_inputs(train_dir, test_dir, init_path, init_key, limit_train=None, limit_test=None):
    """Training items, and test items matched to the shared start shapes, as plain dicts."""
    from PIL import Image

    from aam.dataset import find_labelled_images

    train = []
    for it in find_labelled_images(train_dir)[:limit_train]:
        train.append({"image": os.path.abspath(it.image_path),
                      "gt": np.asarray(it.load_shape(68), dtype=np.float64)})
    by_stem = {os.path.splitext(os.path.basename(it.image_path))[0]: it
               for it in find_labelled_images(test_dir)}
    entries = common.load_init_shapes(init_path, init_key)
    missing = [e["stem"] for e in entries if e["stem"] not in by_stem]
    if missing:
        raise SystemExit(f"{test_dir}: no image for {len(missing)} start shapes, e.g. {missing[:3]}")
    entries = entries[:limit_test]
    gts, sizes = [], []
    for e in entries:
        it = by_stem[e["stem"]]
        gts.append(np.asarray(it.load_shape(68), dtype=np.float64))
        with Image.open(it.image_path) as im:
            sizes.append((im.size[1], im.size[0]))
    test = common.match_to_dataset(entries, gts, sizes)
    for e, g in zip(test, gts):
        e["image"] = os.path.abspath(by_stem[e["stem"]].image_path)
    return train, test


START_SHAPES_WORKER = os.path.join(HERE, "_menpo_start_shapes_worker.py")


def make_start_shapes(test_dir, reference_shape_xy, refresh=False, timeout=1800):
    """The ``init_procrustes`` start shapes of ``test_dir``, made like the shared LFPW file.

    The labelled images of ``test_dir`` (sorted by name, seeded by their index) get the recipe of
    ``../shared/benchmarks/lfpw_testset_init_shapes.json`` from menpo itself, in the menpofit venv
    (``_menpo_start_shapes_worker.py``; run on the LFPW test ground truth it reproduces that file's
    ``init_procrustes`` exactly), with ``reference_shape_xy`` (the LFPW file's reference shape: the
    menpofit reference shape of the LFPW training shapes, which both sides train on). The file is
    written to the user cache (``<cache>/benchmarks/start_shapes``, :func:`animator.cache.user_cache_dir`),
    never to the repository, keyed by the images' names and ground truth, the reference shape, the
    worker's source and the venv's requirements; later runs reuse it.

    Returns
    -------
    str
        Path of the JSON file (the shared file's layout, read by :func:`common.load_init_shapes`).
    """
    from aam.dataset import find_labelled_images

    items = find_labelled_images(test_dir)
    if not items:
        raise SystemExit(f"{test_dir}: no labelled images")
    task = {"reference_shape_xy": reference_shape_xy,
            "images": [{"image": os.path.basename(it.image_path), "seed": k,
                        "gt": np.asarray(it.load_shape(68), dtype=np.float64).tolist()}
                       for k, it in enumerate(items)]}
    key = common.settings_hash({"task": common.settings_hash(task), "reqs": MENPOFIT_REQS,
                                "worker_sha": file_sha256(START_SHAPES_WORKER)})
    name = os.path.basename(os.path.normpath(test_dir))
    parent = os.path.basename(os.path.dirname(os.path.normpath(test_dir)))
    out = os.path.join(user_cache_dir("benchmarks", "start_shapes"), f"{parent}_{name}-{key}.json")
    if os.path.exists(out) and not refresh:
        log(f"start shapes: using {out}")
        return out
    py = ensure_venv(VENV_NAMES["menpofit"], MENPOFIT_REQS)
    with tempfile.TemporaryDirectory() as tmp:
        tp = os.path.join(tmp, "task.json")
        with open(tp, "w") as f:
            json.dump(task, f)
        log(f"start shapes: making {len(items)} with menpo ({out})")
        run_in_venv(py, START_SHAPES_WORKER, ["--task", tp, "--out", out], timeout=timeout)
    return out


def settings_for(args):
    with open(args.init_shapes) as f:
        meta = json.load(f)["meta"]
    return {"diagonal": 150, "scales": [0.5, 1.0], "n_shape": [5, 15], "n_appearance": [50, 150],
            # menpofit's max_iters=20 (the reference figures) is split over the scales: [10, 10]
            "max_iters": [10, 10], "crop_proportion": 0.5, "init_key": args.init_key,
            "reference_shape_xy": meta.get("reference_shape_xy")}


def task_json(settings, train, test):
    return {"settings": settings,
            "train": [{"image": t["image"], "gt": t["gt"].tolist()} for t in train],
            "test": [{"image": t["image"], "stem": t["stem"], "gt": t["gt"].tolist(),
                      "init": t["init"].tolist(), "crop": list(t["crop"])} for t in test]}


# ----------------------------------------------------------------------------------------------
# peers (cached)
# ----------------------------------------------------------------------------------------------

_BLAS_PROBE = r"""
import json, os, sys
import numpy as np
import scipy.linalg  # loads scipy's own (newer) OpenBLAS too, whose CPU detection we compare
import threadpoolctl
info = threadpoolctl.threadpool_info()
rng = np.random.default_rng(0)
a, b = rng.random((300, 150)), rng.random((150, 150))
err = float(abs(a @ b - np.einsum("ij,jk->ik", a, b)).max())
print(json.dumps({"numpy": [d.get("architecture") for d in info if "numpy" in d.get("filepath", "")],
                  "all": [d.get("architecture") for d in info], "matmul_err": err}))
"""


def peer_blas_env(py, enabled=True):
    """Environment fix for a peer venv whose old OpenBLAS does not know this CPU.

    numpy 1.26's OpenBLAS (0.3.23) falls back to its generic ``Prescott`` kernel on this machine's
    CPU, where scipy's newer OpenBLAS in the same venv (and our numpy 2) pick the proper kernel;
    that would make menpofit's linear algebra several times slower than it is for a user with a
    recognised CPU. So when the user has not set ``OPENBLAS_CORETYPE`` and numpy reports
    ``Prescott`` while another OpenBLAS in the process names a real kernel, the peer runs with
    ``OPENBLAS_CORETYPE`` set to that kernel -- after checking that a matrix product is still exact.
    Our side needs no such help and keeps the environment as it is.

    Returns ``(extra_env, note)``.
    """
    if not enabled or os.environ.get("OPENBLAS_CORETYPE"):
        return {}, "environment as given"

    def probe(env):
        e = dict(os.environ, **env)
        e.pop("PYTHONPATH", None)
        out = subprocess.run([py, "-c", _BLAS_PROBE], capture_output=True, text=True, env=e,
                             timeout=120)
        if out.returncode != 0:
            return None
        return json.loads(out.stdout.strip().splitlines()[-1])

    p = probe({})
    if not p or p["numpy"] != ["Prescott"]:
        return {}, f"environment as given (numpy OpenBLAS kernel {p and p['numpy']})"
    better = [a for a in p["all"] if a and a != "Prescott"]
    if not better:
        return {}, "environment as given (no OpenBLAS in the venv recognises this CPU)"
    env = {"OPENBLAS_CORETYPE": better[0]}
    q = probe(env)
    if not q or q["numpy"] != [better[0]] or not q["matmul_err"] < 1e-9:
        return {}, f"environment as given (OPENBLAS_CORETYPE={better[0]} failed its check)"
    return env, (f"OPENBLAS_CORETYPE={better[0]} set for this peer only: its numpy's OpenBLAS fell "
                 f"back to the generic Prescott kernel on this CPU")


def peer_cache_path(name, reqs, worker, task, extra_args, fix_blas=True):
    """Where a peer's results for exactly these inputs are cached.

    The key covers the settings, the images (by file name, so another checkout of the same data
    hits the same entry) with their ground truth and start shapes, the worker's source, the venv
    requirements, the CPU model, core count and BLAS-related environment variables.
    """
    inputs = {"settings": task["settings"],
              "train": [(os.path.basename(t["image"]), t["gt"]) for t in task["train"]],
              "test": [(os.path.basename(t["image"]), t["gt"], t["init"], t["crop"])
                       for t in task["test"]]}
    key = common.settings_hash({
        "peer": name, "reqs": reqs, "worker_sha": file_sha256(worker),
        "inputs": common.settings_hash(inputs), "args": extra_args, "fix_blas": fix_blas,
        "cpu": common.machine_info()["cpu"], "n_cpus": os.cpu_count(),
        "env": {k: os.environ.get(k) for k in ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE",
                                               "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")}})
    return os.path.join(user_cache_dir("peers", "results"), f"{name}-{key}.json")


def run_peer(name, reqs, worker, task, extra_args, refresh, timeout, fix_blas=True):
    """Run a worker in its venv, or reuse its cached result for exactly these inputs."""
    out = peer_cache_path(name, reqs, worker, task, extra_args, fix_blas)
    if os.path.exists(out) and not refresh:
        with open(out) as f:
            res = json.load(f)
        res["cached"] = True
        log(f"{name}: using cached results {out} (measured {res.get('measured_at')})")
        return res
    # venv names of our own: another benchmark asking ensure_venv for "dlib" with other
    # requirements would rebuild a shared one under our feet
    py = ensure_venv(VENV_NAMES[name], reqs)
    extra_env, blas_note = peer_blas_env(py, fix_blas)
    log(f"{name}: BLAS: {blas_note}")
    with tempfile.TemporaryDirectory() as tmp:
        task_path = os.path.join(tmp, "task.json")
        with open(task_path, "w") as f:
            json.dump(task, f)
        part = out + ".partial"
        logf = out + ".log"
        if os.path.exists(logf):
            os.remove(logf)  # the worker appends; keep only this run's progress
        log(f"{name}: running {os.path.basename(worker)} (progress in {logf})")
        t0 = time.perf_counter()
        saved = {k: os.environ.get(k) for k in extra_env}
        os.environ.update(extra_env)  # run_in_venv passes os.environ on
        try:
            run_in_venv(py, worker, ["--task", task_path, "--out", part, *extra_args]
                        + (["--log", logf] if name == "menpofit" else []), timeout=timeout)
        except subprocess.CalledProcessError as exc:
            raise RuntimeError(f"{name} worker failed (exit {exc.returncode}):\n"
                               f"{(exc.stderr or '')[-3000:]}") from None
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        wall = time.perf_counter() - t0
    with open(part) as f:
        res = json.load(f)
    res["measured_at"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    res["worker_wall_s"] = wall
    res["blas_note"] = blas_note
    with open(part, "w") as f:
        json.dump(res, f)
    os.replace(part, out)
    res["cached"] = False
    return res


def rescore(configs, gts):
    """Score every configuration's shapes here, with this version of ``benchmarks.common``."""
    rows = {}
    for name, c in configs.items():
        shapes = [None if s is None else np.asarray(s) for s in c["shapes"]]
        row = common.summarise(common.errors_of(shapes, gts), fit_ms=c.get("fit_ms"),
                               fit_cpu_ms=c.get("fit_cpu_ms"))
        for k in ("train_s", "n_iters_mean", "detect_ms_median", "detect_cpu_ms_median","reference_shape_max_diff_px",
                  "box_relation", "n_calibration"):
            if k in c:
                row[k] = c[k]
        rows[name] = row
    return rows


# ----------------------------------------------------------------------------------------------
# ours
# ----------------------------------------------------------------------------------------------

def run_ours(settings, train, test, features, progress=True, cascade_stages=0, cascade_features=None):
    """Train and fit our AAM on exactly the inputs the peers get; raises ImportError if absent.

    With ``cascade_stages`` the model of ``cascade_features`` (default: the last of ``features``)
    also learns a cascade (:mod:`aam.fitting.cascade`) and gets the rows ``cascade`` (the learned
    cascade alone, our fast configuration) and ``cascade+accurate`` (the model's best fitter:
    the cascade then Wiberg, with the model's default refinement iterations).

    Returns ``(rows, meta)``: figures per ``features/fitter`` and the load average around the run.
    """
    from aam.imageio import load_image
    from aam.templates import IBUG68
    from aam.training import train_aam

    t0 = time.perf_counter()
    prop = settings["crop_proportion"]
    greys, shapes = [], []
    for t in train:
        g, off = common.crop_grey(load_image(t["image"]), t["gt"], prop)
        greys.append(g)
        shapes.append(t["gt"] - off)
    tests = []
    for t in test:
        g, off = common.crop_grey(load_image(t["image"]), t["gt"], prop)
        if not np.allclose(off, t["crop_offset_xy"]):
            raise RuntimeError(f"{t['stem']}: crop offset {off} differs from {t['crop_offset_xy']}")
        tests.append((g, off))
    log(f"ours: loaded {len(greys)} training and {len(tests)} test images in "
        f"{time.perf_counter() - t0:.1f} s")
    gts = [t["gt"] for t in test]
    rows = {}
    meta = {"loadavg_before": common.machine_info()["loadavg"]}
    cascade_features = cascade_features or features[-1]
    for feat in features:
        stages = cascade_stages if feat == cascade_features else 0
        t0 = time.perf_counter()
        model = train_aam(greys, shapes, IBUG68, diagonal=settings["diagonal"],
                          scales=tuple(settings["scales"]), n_shape=tuple(settings["n_shape"]),
                          n_appearance=tuple(settings["n_appearance"]), features=feat,
                          cascade_stages=stages)
        train_s = time.perf_counter() - t0
        log(f"ours: trained features={feat} in {train_s:.1f} s (cascade stages {stages})")
        fitters = ("fast", "accurate") + (("cascade", "cascade+accurate") if stages else ())
        for fitter in fitters:
            # the AAM fitters get the peers' iteration budget; after the cascade, the model's default
            kw = ({"max_iters": list(settings["max_iters"])} if fitter in ("fast", "accurate")
                  else {"record_costs": False})  # as benchmarks.cascade times them
            g0, off0 = tests[0]
            model.fit(g0, test[0]["init"] - off0, fitter=fitter, **kw)  # untimed warm-up
            out, ms, cpu, iters = [], [], [], []
            for (g, off), t in zip(tests, test):
                init = t["init"] - off
                c1 = time.process_time()
                t1 = time.perf_counter()
                r = model.fit(g, init, fitter=fitter, **kw)
                ms.append((time.perf_counter() - t1) * 1e3)
                cpu.append((time.process_time() - c1) * 1e3)
                out.append(np.asarray(r.shape, dtype=np.float64) + off)
                iters.append(getattr(r, "n_iters", np.nan))
            row = common.summarise(common.errors_of(out, gts), fit_ms=ms, fit_cpu_ms=cpu)
            row["train_s"] = train_s
            row["n_iters_mean"] = float(np.nanmean(np.asarray(iters, dtype=np.float64)))
            rows[f"{feat}/{fitter}"] = row
            log(f"ours {feat}/{fitter}: nme_mean {row['nme_mean']:.4f} "
                f"fit_ms_median {row['fit_ms_median']:.2f}")
    meta["loadavg_after"] = common.machine_info()["loadavg"]
    return rows, meta


# ----------------------------------------------------------------------------------------------
# ratios and output
# ----------------------------------------------------------------------------------------------

def ratios(ours, menpofit_rows, features):
    """The issue's ratios per feature type, and against menpofit's most accurate configuration."""
    per = {}
    for feat in features:
        po = menpofit_rows.get(f"{feat}/project_out")
        fast = ours.get(f"{feat}/fast")
        if po and fast:
            per[feat] = {"fast_speedup": po["fit_ms_median"] / fast["fit_ms_median"],
                         "fast_speedup_cpu": po["fit_cpu_ms_median"] / fast["fit_cpu_ms_median"],
                         "fast_nme_ratio": fast["nme_mean"] / po["nme_mean"]}
    best = None
    if menpofit_rows:
        best = min(menpofit_rows, key=lambda k: menpofit_rows[k]["nme_mean"])
    acc = {k: v for k, v in ours.items() if k.endswith("/accurate")}
    ours_best = min(acc, key=lambda k: acc[k]["nme_mean"]) if acc else None
    top = {"menpofit_most_accurate": best, "ours_most_accurate": ours_best}
    if best:
        # the learned cascade's rows against menpofit's most accurate configuration
        for name in ("cascade", "cascade+accurate"):
            row = next((v for k, v in ours.items() if k.endswith("/" + name)), None)
            if row:
                key = "best" if name == "cascade+accurate" else "cascade"
                top[f"{key}_nme_ratio_vs_menpofit_best"] = row["nme_mean"] / menpofit_rows[best]["nme_mean"]
                top[f"{key}_better_than_menpofit_best"] = bool(row["nme_mean"] < menpofit_rows[best]["nme_mean"])
    if best and ours_best:
        top["accurate_speedup"] = (menpofit_rows[best]["fit_ms_median"]
                                   / acc[ours_best]["fit_ms_median"])
        top["accurate_speedup_cpu"] = (menpofit_rows[best]["fit_cpu_ms_median"]
                                       / acc[ours_best]["fit_cpu_ms_median"])
        top["accurate_nme_ratio"] = acc[ours_best]["nme_mean"] / menpofit_rows[best]["nme_mean"]
    return per, top


def brief(rows, keys=SUMMARY_KEYS + ("n_iters_mean",)):
    return {name: {k: r[k] for k in keys if k in r} for name, r in rows.items()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train", required=True, help="folder of training images with .pts")
    ap.add_argument("--test", required=True, help="folder of the LFPW test images with .pts")
    ap.add_argument("--init-shapes", default=common.DEFAULT_INIT_SHAPES,
                    help="start-shape JSON (default: the shared LFPW file); with --make-init-shapes, the file "
                         "whose reference shape the new start shapes use")
    ap.add_argument("--make-init-shapes", action="store_true",
                    help="make the --test set's start shapes with the LFPW file's recipe (menpo, in the menpofit "
                         "venv) into the user cache, and use them (e.g. for HELEN)")
    ap.add_argument("--cascade-stages", type=int, default=4,
                    help="also train a cascade of N stages for the --primary-features model and add its "
                         "rows cascade and cascade+accurate (0: none)")
    ap.add_argument("--init-key", default="init_procrustes")
    ap.add_argument("--features", default="intensity,igo")
    ap.add_argument("--primary-features", default="igo",
                    help="feature type of the top-level fast_speedup / fast_nme_ratio")
    ap.add_argument("--refresh-peers", action="store_true", help="measure the peers again")
    ap.add_argument("--no-peers", action="store_true", help="only our side (and start shapes)")
    ap.add_argument("--no-dlib", action="store_true")
    ap.add_argument("--no-ours", action="store_true")
    ap.add_argument("--limit-train", type=int, default=None, help="first N training images")
    ap.add_argument("--limit-test", type=int, default=None, help="first N test images")
    ap.add_argument("--peer-timeout", type=float, default=3 * 3600)
    ap.add_argument("--blas-threads", type=int, default=1,
                    help="BLAS/OpenMP threads for every side alike (0: leave the environment as is)")
    ap.add_argument("--peer-blas-as-is", action="store_true",
                    help="do not set OPENBLAS_CORETYPE for a peer whose OpenBLAS misdetects the CPU")
    args = ap.parse_args(argv)
    common.pin_blas_threads("benchmarks.vs_menpofit", args.blas_threads, argv)
    features = [f for f in args.features.split(",") if f]
    for f in features:
        if f not in FEATURES:
            ap.error(f"unknown features {f!r} (choose from {', '.join(FEATURES)})")

    if args.make_init_shapes:
        with open(args.init_shapes) as f:
            ref_xy = json.load(f)["meta"]["reference_shape_xy"]
        args.init_shapes = make_start_shapes(args.test, ref_xy, args.refresh_peers)
    settings = settings_for(args)
    train, test = load_inputs(args.train, args.test, args.init_shapes, args.init_key,
                              args.limit_train, args.limit_test)
    gts = [t["gt"] for t in test]
    task = task_json(settings, train, test)
    result = {"benchmark": "vs_menpofit", "test": os.path.abspath(args.test),
              "init_shapes": os.path.abspath(args.init_shapes), "n_train": len(train), "n_test": len(test),
              "init_key": args.init_key, "machine": common.machine_info(),
              "settings": {k: v for k, v in settings.items() if k != "reference_shape_xy"},
              "n_test_rescaled": sum(1 for t in test if t["rescaled"] != 1.0)}
    start = common.summarise(common.errors_of([t["init"] for t in test], gts))
    result["start"] = {k: start[k] for k in SUMMARY_KEYS if k in start}

    menpofit_rows = {}
    if not args.no_peers:
        mf = run_peer("menpofit", MENPOFIT_REQS, MENPOFIT_WORKER, task,
                      ["--features", ",".join(FEATURES[f] for f in features)],
                      args.refresh_peers, args.peer_timeout, not args.peer_blas_as_is)
        inv = {v: k for k, v in FEATURES.items()}
        configs = {f"{inv[k.split('/')[0]]}/{k.split('/')[1]}": v for k, v in mf["configs"].items()}
        menpofit_rows = rescore(configs, gts)
        result["menpofit"] = brief(menpofit_rows)
        result["menpofit_meta"] = {"cached": mf["cached"], "measured_at": mf.get("measured_at"),
                                   "loadavg": mf.get("machine", {}).get("loadavg"),
                                   "menpo": mf.get("menpo"), "menpofit": mf.get("menpofit"),
                                   "numpy": mf.get("numpy"), "blas": mf.get("blas"),
                                   "blas_note": mf.get("blas_note"),
                                   "env": mf.get("machine", {}).get("env")}
        if not args.no_dlib:
            dl = run_peer("dlib", DLIB_REQS, DLIB_WORKER, task, [], args.refresh_peers,
                          args.peer_timeout, fix_blas=False)
            dlib_rows = rescore(dl["configs"], gts)
            result["dlib"] = brief(dlib_rows, ("fit_ms_median", "fit_cpu_ms_median",
                                               "detect_ms_median", "detect_cpu_ms_median",
                                               "nme_mean",
                                               "nme_median", "auc_0.08", "failure_rate_0.08",
                                               "n_missed", "auc_0.08_found",
                                               "failure_rate_0.08_found"))
            result["dlib_meta"] = {"cached": dl["cached"], "measured_at": dl.get("measured_at"),
                                   "dlib": dl.get("dlib")}

    ours = {}
    if not args.no_ours:
        try:
            ours, ours_meta = run_ours(settings, train, test, features, cascade_stages=args.cascade_stages,
                                       cascade_features=args.primary_features)
            result["ours"] = brief(ours)
            result["ours_meta"] = ours_meta
        except ImportError as exc:
            log(f"ours: AAM core not importable ({exc}); reporting the peers only")
            result["ours"] = {"error": f"ImportError: {exc}"}
    result["ours_numpy"] = np.__version__
    try:
        import threadpoolctl
        result["ours_blas"] = [{k: d.get(k) for k in ("internal_api", "version", "num_threads",
                                                      "architecture")}
                               for d in threadpoolctl.threadpool_info()]
    except ImportError:  # not one of our dependencies; the build information says which BLAS
        try:
            blas = np.show_config(mode="dicts")["Build Dependencies"]["blas"]
            result["ours_blas"] = {k: blas.get(k) for k in ("name", "version")}
        except (KeyError, TypeError):  # a numpy without this build information
            result["ours_blas"] = None

    per, top = ratios(ours, menpofit_rows, features)
    result["ratios"] = per
    prim = per.get(args.primary_features, {})
    result["fast_speedup"] = prim.get("fast_speedup")
    result["fast_speedup_cpu"] = prim.get("fast_speedup_cpu")
    result["fast_nme_ratio"] = prim.get("fast_nme_ratio")
    result.update(top)
    print(json.dumps(common.rounded(result)))


if __name__ == "__main__":
    main()
