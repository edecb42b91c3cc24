"""Start shapes made with menpo/menpofit the way the shared LFPW file was made; runs in the menpo venv.

    python _menpo_start_shapes_worker.py --task TASK.json --out SHAPES.json

``TASK.json``: ``{"reference_shape_xy": [[x, y], ...], "images": [{"image": name, "seed": int,
"gt": [[x, y], ...]}, ...]}`` (0-based (x, y) pixels in the image on disk). For each image, as
``../shared/benchmarks/lfpw_testset_init_shapes.json``'s ``meta.description`` says: in menpo's
frame of the image cropped to its landmarks with a 50 % margin (``crop_to_landmarks_proportion(0.5)``;
only the crop's offset matters, so it is computed from the landmarks, ``benchmarks.common.crop_box``),
``np.random.seed(seed)``, then ``P = AlignmentSimilarity(ref, gt, rotation=True).apply(ref)`` and
``noisy_shape_from_bounding_box(P, P.bounding_box(), noise_percentage=0.04)`` (menpofit's uniform
noise: scale ``1 + 0.02 (2 randn - 1)``, rotation ``U(-7.2, 7.2)`` degrees, translation
``U(-0.04, 0.04)`` of the range per axis), and the crop offset added back. menpo's points are
(y, x); they are converted at this file's boundary only.

``SHAPES.json`` has the shared file's layout (``meta`` and ``images`` with ``image``, ``seed``,
``crop_offset_xy``, ``init_procrustes``, ``gt``) so ``benchmarks.common.load_init_shapes`` reads it.
The last stdout line is a JSON summary.
"""

import argparse
import json
import os
import sys
import warnings

import numpy as np

sys.path.insert(0, os.path.abspath(os.path.join(os.path.dirname(__file__), "..")))
from benchmarks import common  # noqa: E402

warnings.filterwarnings("ignore")

import menpo  # noqa: E402
import menpofit  # noqa: E402
from menpo.shape import PointCloud  # noqa: E402
from menpo.transform import AlignmentSimilarity  # noqa: E402
from menpofit.fitter import noisy_shape_from_bounding_box  # noqa: E402

NOISE = 0.04


def start_shape(ref_xy, gt_xy, seed, noise=NOISE):
    """One ``init_procrustes`` start, ``(N, 2)`` (x, y), and the crop offset it was made in."""
    gt_xy = np.asarray(gt_xy, dtype=np.float64)
    off = np.array(common.crop_box(gt_xy, (10 ** 9, 10 ** 9))[:2], dtype=np.float64)
    ref = PointCloud(np.asarray(ref_xy, dtype=np.float64)[:, ::-1].copy())
    gt = PointCloud((gt_xy - off)[:, ::-1].copy())
    np.random.seed(int(seed))
    p = AlignmentSimilarity(ref, gt, rotation=True).apply(ref)
    noisy = noisy_shape_from_bounding_box(p, p.bounding_box(), noise_percentage=noise)
    return noisy.points[:, ::-1] + off, off


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", required=True)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    with open(args.task) as f:
        task = json.load(f)
    ref = task["reference_shape_xy"]
    images = []
    for im in task["images"]:
        init, off = start_shape(ref, im["gt"], im["seed"])
        images.append({"image": im["image"], "seed": int(im["seed"]), "crop_offset_xy": off.tolist(),
                       "init_procrustes": init.tolist(), "gt": im["gt"]})
    meta = {"description": ("init_procrustes made by benchmarks/_menpo_start_shapes_worker.py with the recipe of "
                            "../shared/benchmarks/lfpw_testset_init_shapes.json (reference shape aligned to the "
                            "ground truth by AlignmentSimilarity with rotation, then noisy_shape_from_bounding_box "
                            "with noise_percentage 0.04, np.random.seed(index in sorted order) first; menpo's 50 % "
                            "landmark crop frame, offset added back); 0-based (x, y) pixels"),
            "menpo": menpo.__version__, "menpofit": menpofit.__version__, "numpy": np.__version__,
            "reference_shape_xy": ref, "noise_percentage": NOISE}
    tmp = args.out + ".tmp"
    with open(tmp, "w") as f:
        json.dump({"meta": meta, "images": images}, f)
    os.replace(tmp, args.out)
    print(json.dumps({"out": args.out, "n": len(images)}))


if __name__ == "__main__":
    main()
