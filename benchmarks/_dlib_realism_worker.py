"""dlib's HOG detector + 68-point predictor on renders, for ``benchmarks.realism``; runs in its own venv.

    python _dlib_realism_worker.py --task TASK.json --out RESULT.json

``TASK.json``: ``{"images": [{"image": path, "gt": [[x, y] * 68]}, ...]}``. For each image the HOG
detector runs once (``--upsample`` times upsampled); the detection whose centre lies inside the
exact landmarks' box (largest overlap if several) is the face, and the predictor runs in it.
``RESULT.json``: per image ``{"detected": bool, "points": [[x, y] * 68] or null, "box": [left,
top, right, bottom] of that detection or null}`` plus the dlib version. An item with ``"start_box"``
([left, top, right, bottom]) also gets ``"points_in_start_box"``: the predictor run in that box
instead of the detection's. The same helpers as ``_dlib_landmarks_worker.py`` locate the predictor
file.
"""

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _dlib_landmarks_worker import box_of, matching_detection, points, predictor_path  # noqa: E402

import dlib  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--upsample", type=int, default=1)
    args = ap.parse_args(argv)
    with open(args.task) as f:
        task = json.load(f)
    detector = dlib.get_frontal_face_detector()
    predictor = dlib.shape_predictor(predictor_path())
    out = []
    for item in task["images"]:
        img = dlib.load_rgb_image(item["image"])
        r = matching_detection(detector(img, args.upsample), box_of(np.asarray(item["gt"], dtype=np.float64)))
        if r is None:
            row = {"detected": False, "points": None, "box": None}
        else:
            row = {"detected": True, "points": points(predictor(img, r)).tolist(),
                   "box": [r.left(), r.top(), r.right(), r.bottom()]}
        if item.get("start_box") is not None:
            b = [int(round(v)) for v in item["start_box"]]
            row["points_in_start_box"] = points(predictor(img, dlib.rectangle(*b))).tolist()
        out.append(row)
    with open(args.out, "w") as f:
        json.dump({"results": out, "dlib_version": getattr(dlib, "__version__", "?")}, f)
    print(json.dumps({"n": len(out), "detected": int(sum(o["detected"] for o in out))}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
