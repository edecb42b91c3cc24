"""dlib's ERT trainer on the photos our model learnt from; runs in the dlib peer venv.

The shipped ``shape_predictor_68_face_landmarks.dat`` learnt from iBUG 300-W with mirrored copies
added, about 3,100 faces (6,200 with mirrors), in boxes from dlib's own HOG detector, with "about
the parameters of the Kazemi paper" (its author, dlib issues 359 and dlib-models 27). This worker
trains the same method the same way on the faces of ``--task``: each photo and its mirror image
(the task carries the mirrored points, relabelled by :meth:`aam.templates.Template.flip_shape`), the box of the HOG
detection (one upsampling) matching the annotated face (:func:`matching_detection`; a face the
detector misses is left out, as it would be at test time), dlib's default training options (which
are Kazemi & Sullivan's: cascade depth 10, 500 trees of depth 4 per level, shrinkage 0.1,
oversampling 20, a feature pool of 400 pixels, 20 split tests), both cores.

    python _dlib_train_worker.py --task TASK.json --out MODEL.dat

``TASK.json``: ``{"train": [{"image", "width", "gt", "gt_mirrored"}...]}``. Prints one JSON
line last: faces used, faces the detector missed, seconds.
"""

import argparse
import json
import os
import sys
import time

import numpy as np

import dlib
from _dlib_landmarks_worker import box_of, log, matching_detection


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--upsample", type=int, default=1)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args(argv)
    with open(args.task) as f:
        task = json.load(f)
    detector = dlib.get_frontal_face_detector()
    t0 = time.perf_counter()
    images, objects, missed = [], [], 0
    for k, item in enumerate(task["train"]):
        img = dlib.load_rgb_image(item["image"])
        if img.shape[1] != item["width"]:
            raise SystemExit(f"{item['image']}: {img.shape[1]} pixels wide here, {item['width']} when mirrored")
        flipped = np.ascontiguousarray(img[:, ::-1])
        for im, g in ((img, item["gt"]), (flipped, item["gt_mirrored"])):
            g = np.asarray(g, dtype=np.float64)
            r = matching_detection(detector(im, args.upsample), box_of(g))
            if r is None:
                missed += 1
                continue
            pts = dlib.points()
            for x, y in g:
                pts.append(dlib.point(int(round(x)), int(round(y))))
            images.append(im)
            objects.append([dlib.full_object_detection(r, pts)])
        if (k + 1) % 100 == 0:
            log(f"boxes of {k + 1} / {len(task['train'])} photos")
    prep_s = time.perf_counter() - t0
    log(f"{len(images)} training faces (with mirrors), {missed} not detected; training")
    opts = dlib.shape_predictor_training_options()  # dlib's defaults are Kazemi & Sullivan's
    opts.num_threads = args.threads
    t0 = time.perf_counter()
    predictor = dlib.train_shape_predictor(images, objects, opts)
    train_s = time.perf_counter() - t0
    tmp = args.out + ".partial"
    predictor.save(tmp)
    os.replace(tmp, args.out)
    print(json.dumps({"out": args.out, "n_faces": len(images), "n_missed": missed,
                      "boxes_s": round(prep_s, 1), "train_s": round(train_s, 1),
                      "options": {"cascade_depth": opts.cascade_depth, "tree_depth": opts.tree_depth,
                                  "num_trees_per_cascade_level": opts.num_trees_per_cascade_level,
                                  "nu": opts.nu, "oversampling_amount": opts.oversampling_amount,
                                  "feature_pool_size": opts.feature_pool_size,
                                  "num_test_splits": opts.num_test_splits}}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
