"""Training time and peak memory against the number of training images.

    python -m benchmarks.train_scaling --data ../shared/datasets/lfpw/trainset [--sizes 100 200 400 800]
    python -m benchmarks.train_scaling --augmented --sizes 5000 10000 20000 [--exact-up-to 5000]

Each size trains in a fresh subprocess (so peak RSS is that run's own), reading images from disk one
at a time as the CLI does. Prints one JSON line last: per size ``train_s``, ``peak_rss_mb``, and the
``s_per_image`` ratio, whose flatness shows the time is linear in the number of images.

``--augmented`` trains on more faces than the shared LFPW training set holds: its 805 photos,
each copy mirrored or not and turned/scaled/shifted by a seeded random similarity
(:class:`AugmentedFaces`, made on the fly, so the images are never all in memory and nothing is
written to disk but the Dask path's appearance rows, in the temporary folder). Each size trains
with the appearance PCA over Dask arrays (``appearance_pca="dask"``) and, up to
``--exact-up-to``, with the exact path too; each model is evaluated on the LFPW test set (fast
fitter, the perturbed starts of ``evaluate``). The JSON line adds ``s_per_image_max_over_min``
(and ``cpu_s_per_image_max_over_min``, from CPU seconds) of the Dask runs, their largest
``peak_rss_mb``, and ``nme_dask_over_exact`` (same size) and ``nme_largest_over_exact`` (the
largest Dask run over the largest exact one).
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
DATASETS = os.environ.get("AAM_DATASETS") or os.path.join(REPO, "..", "shared", "datasets")


class AugmentedFaces:
    """``n`` training faces made on the fly from labelled photos: a seeded random similarity
    (turn up to 10 degrees, scale 0.9-1.1, shift up to 5 % of the face) and a mirror every other copy.

    Indexing gives the grey float32 image; :attr:`shapes` holds every landmark set (small).
    """

    def __init__(self, items, n, seed=0):
        import numpy as np

        from aam.templates import IBUG68

        self.items, self.n = items, int(n)
        rng = np.random.default_rng(seed)
        self.params = [(int(rng.integers(len(items))), bool(k % 2), rng.uniform(-10, 10), rng.uniform(0.9, 1.1),
                        rng.uniform(-0.05, 0.05, 2)) for k in range(self.n)]
        self._gt = [it.load_shape(68) for it in items]
        self._size = {}
        self.shapes = []
        for k in range(self.n):
            src, flip, *_ = self.params[k]
            w = self._width(src)
            s = IBUG68.flip_shape(self._gt[src], w) if flip else self._gt[src]
            self.shapes.append(self._transform(k, w, s))

    def _width(self, src):
        if src not in self._size:
            from PIL import Image

            with Image.open(self.items[src].image_path) as im:
                self._size[src] = im.size[0]
        return self._size[src]

    def _matrix(self, k, shape):
        import numpy as np

        _, _, deg, scale, shift = self.params[k]
        c = shape.mean(axis=0)
        a = np.deg2rad(deg)
        R = scale * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        extent = np.ptp(shape, axis=0).max()
        t = c - R @ c + shift * extent
        return np.hstack([R, t[:, None]])

    def _transform(self, k, w, shape):
        M = self._matrix(k, shape)
        return shape @ M[:, :2].T + M[:, 2]

    def __len__(self):
        return self.n

    def __getitem__(self, k):
        import cv2
        import numpy as np

        from aam.imageio import load_image, to_gray
        from aam.templates import IBUG68

        src, flip, *_ = self.params[k]
        gray = to_gray(load_image(self.items[src].image_path), np.float32)
        s = self._gt[src]
        if flip:
            gray = np.ascontiguousarray(gray[:, ::-1])
            s = IBUG68.flip_shape(s, gray.shape[1])
        M = self._matrix(k, s)
        return cv2.warpAffine(gray, M, (gray.shape[1], gray.shape[0]), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_REPLICATE)

    def __iter__(self):
        return (self[k] for k in range(self.n))


def _one(data, n, features):
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from aam.dataset import find_labelled_images
    from aam.templates import IBUG68
    from aam.training import train_aam

    items = find_labelled_images(data)[:n]
    shapes = [it.load_shape(68) for it in items]
    t = time.perf_counter()
    train_aam([it.image_path for it in items], shapes, IBUG68, features=features)
    return {"n_images": len(items), "train_s": round(time.perf_counter() - t, 2),
            "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)}


def _cpu_s():
    """CPU seconds of this process so far (all its threads)."""
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def _one_augmented(n, pca):
    """One training run on ``n`` augmented faces with this appearance PCA; seconds, peak RSS, LFPW-test NME."""
    from aam.dataset import find_labelled_images
    from aam.templates import IBUG68
    from aam.training import train_aam
    from labeler.cli import evaluate

    faces = AugmentedFaces(find_labelled_images(os.path.join(DATASETS, "lfpw", "trainset")), n)
    t, c = time.perf_counter(), _cpu_s()
    model = train_aam(faces, faces.shapes, IBUG68, appearance_pca=pca)
    seconds, cpu = time.perf_counter() - t, _cpu_s() - c
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    ev = evaluate(model, os.path.join(DATASETS, "lfpw", "testset"), "perturbed", "fast")
    # CPU seconds too: on a shared machine the wall time depends on what else runs
    return {"n": n, "pca": pca, "train_s": round(seconds, 1), "s_per_image": round(seconds / n, 5),
            "train_cpu_s": round(cpu, 1), "cpu_s_per_image": round(cpu / n, 5),
            "peak_rss_mb": round(rss, 1), "nme_mean": round(ev["nme_mean"], 5),
            "nme_median": round(ev["nme_median"], 5),
            "appearance_modes": [lv.appearance.n_components for lv in model.levels]}


def augmented_runs(sizes, exact_up_to=5000, log=sys.stderr):
    """Train on each size of augmented faces (Dask PCA; exact too up to ``exact_up_to``), each in a fresh process.

    Returns
    -------
    dict
        ``runs`` (one dict per run, see :func:`_one_augmented`) and the summary figures named in
        the module's docstring.
    """
    from labeler.cluster import PIN_ENV

    runs = []
    for n in sizes:
        for pca in (("exact", "dask") if n <= exact_up_to else ("dask",)):
            out = subprocess.run([sys.executable, "-m", "benchmarks.train_scaling", "--augmented-child", str(n), pca],
                                 cwd=REPO, env=dict(os.environ, **PIN_ENV), check=True, capture_output=True, text=True)
            runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
            print(f"train {n} ({pca}): {runs[-1]}", file=log)
    result = {"runs": runs}
    dask_runs = sorted((r for r in runs if r["pca"] == "dask"), key=lambda r: r["n"])
    exact_runs = sorted((r for r in runs if r["pca"] == "exact"), key=lambda r: r["n"])
    if dask_runs:
        per = [r["s_per_image"] for r in dask_runs]
        cpu = [r["cpu_s_per_image"] for r in dask_runs]
        result.update(s_per_image_max_over_min=round(max(per) / min(per), 3),
                      cpu_s_per_image_max_over_min=round(max(cpu) / min(cpu), 3),
                      peak_rss_mb_max=max(r["peak_rss_mb"] for r in dask_runs))
    pairs = [(d, e) for d in dask_runs for e in exact_runs if e["n"] == d["n"]]
    if pairs:
        d, e = pairs[-1]
        result["nme_dask_over_exact"] = round(d["nme_mean"] / e["nme_mean"], 4)
    if dask_runs and exact_runs:
        result["nme_largest_over_exact"] = round(dask_runs[-1]["nme_mean"] / exact_runs[-1]["nme_mean"], 4)
    return result


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=os.path.join(DATASETS, "lfpw", "trainset"))
    ap.add_argument("--sizes", type=int, nargs="+", default=None,
                    help="training images per run (default 100 200 400 800; --augmented: 5000 10000 20000)")
    ap.add_argument("--features", default="igo")
    ap.add_argument("--augmented", action="store_true",
                    help="augmented LFPW faces, Dask PCA (and exact up to --exact-up-to), with the LFPW-test NME")
    ap.add_argument("--exact-up-to", type=int, default=5000)
    ap.add_argument("--work", default=os.path.join(tempfile.gettempdir(), "aam-train-scaling"),
                    help="--augmented runs from a copy of the code made here")
    ap.add_argument("--child", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--augmented-child", nargs=2, metavar=("N", "PCA"), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        print(json.dumps(_one(a.data, a.child, a.features)))
        return 0
    if a.augmented_child:
        print(json.dumps(_one_augmented(int(a.augmented_child[0]), a.augmented_child[1])))
        return 0
    load_start = os.getloadavg()
    if a.augmented:
        from benchmarks.scale import in_snapshot, remove_snapshot, run_from_snapshot

        if not in_snapshot():  # its runs take tens of minutes: all of them with the code of its start
            work = os.path.abspath(a.work)
            run_from_snapshot(work, (sys.argv[1:] if argv is None else list(argv)) + ["--work", work],
                              module="benchmarks.train_scaling")
        result = augmented_runs(a.sizes or [5000, 10000, 20000], a.exact_up_to)
        remove_snapshot(a.work)
        print(json.dumps({"benchmark": "train_scaling", "augmented": True, **result,
                          "code": os.environ.get("SCALE_CODE_VERSION"),
                          "load_average_start": [round(x, 2) for x in load_start],
                          "load_average_end": [round(x, 2) for x in os.getloadavg()], "nice": os.nice(0)}))
        return 0
    rows = []
    for n in a.sizes or [100, 200, 400, 800]:
        out = subprocess.run([sys.executable, "-m", "benchmarks.train_scaling", "--data", a.data, "--features", a.features,
                              "--child", str(n)], check=True, capture_output=True, text=True)
        r = json.loads(out.stdout.strip().splitlines()[-1])
        r["s_per_image"] = round(r["train_s"] / r["n_images"], 4)
        rows.append(r)
        print(f"{r['n_images']:5d} images: {r['train_s']:7.2f} s, peak {r['peak_rss_mb']:.0f} MB", file=sys.stderr)
    per = [r["s_per_image"] for r in rows]
    print(json.dumps({"benchmark": "train_scaling", "features": a.features, "rows": rows,
                      "s_per_image_max_over_min": round(max(per) / min(per), 2), "load_avg": os.getloadavg()[0]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
