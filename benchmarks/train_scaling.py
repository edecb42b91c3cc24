"""Training time and peak memory against the number of training images.

    python -m benchmarks.train_scaling --data ../shared/datasets/lfpw/trainset [--sizes 100 200 400 800]

Each size trains in a fresh subprocess (so peak RSS is that run's own), reading images from disk one
at a time as the CLI does. Prints one JSON line last: per size ``train_s``, ``peak_rss_mb``, and the
``s_per_image`` ratio, whose flatness shows the time is linear in the number of images.
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import time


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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=os.path.join(os.path.dirname(__file__), "..", "..", "shared", "datasets", "lfpw", "trainset"))
    ap.add_argument("--sizes", type=int, nargs="+", default=[100, 200, 400, 800])
    ap.add_argument("--features", default="igo")
    ap.add_argument("--child", type=int, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        print(json.dumps(_one(a.data, a.child, a.features)))
        return 0
    rows = []
    for n in a.sizes:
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
