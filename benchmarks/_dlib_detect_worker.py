"""dlib HOG frontal face detector, rotate-and-redetect (runs inside the dlib peer venv).

    python _dlib_detect_worker.py --frames frames.npy --bins 0,20,-20,...

Reads gray uint8 frames ``(N, H, W)``; for each frame tries the bins in the given order, rotating
the frame (on a canvas grown to hold it) so a face rolled by the bin angle becomes upright, runs
``dlib.get_frontal_face_detector()`` (upsampled once: its window is 80 px) and stops at the first
bin with a face. Boxes are mapped back to frame coordinates; the roll reported is the bin angle
(counter-clockwise as seen positive). Prints one JSON line. Needs only numpy and dlib (no cv2).
"""

import argparse
import json
import math
import time

import numpy as np

import dlib


def rotate(img, angle_deg):
    """Rotate ``img`` clockwise by ``angle_deg`` (undo a CCW roll) about its centre, canvas grown
    to fit; returns ``(rotated, A, t)`` with ``x_rot = A @ x + t``. Bilinear, numpy only."""
    h, w = img.shape
    a = math.radians(angle_deg)
    c, s = math.cos(a), math.sin(a)
    A = np.array([[c, -s], [s, c]])  # inverse of the CCW-as-seen rotation in y-down coordinates
    wn = int(math.ceil(w * abs(c) + h * abs(s)))
    hn = int(math.ceil(w * abs(s) + h * abs(c)))
    cs = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    cn = np.array([(wn - 1) / 2.0, (hn - 1) / 2.0])
    t = cn - A @ cs
    Ainv = A.T
    yy, xx = np.mgrid[0:hn, 0:wn].astype(np.float64)
    sx = Ainv[0, 0] * (xx - t[0]) + Ainv[0, 1] * (yy - t[1])
    sy = Ainv[1, 0] * (xx - t[0]) + Ainv[1, 1] * (yy - t[1])
    sx = np.clip(sx, 0, w - 1)
    sy = np.clip(sy, 0, h - 1)  # replicate border
    x0 = np.floor(sx).astype(int)
    y0 = np.floor(sy).astype(int)
    x1 = np.minimum(x0 + 1, w - 1)
    y1 = np.minimum(y0 + 1, h - 1)
    fx, fy = sx - x0, sy - y0
    im = img.astype(np.float32)
    out = (im[y0, x0] * (1 - fx) * (1 - fy) + im[y0, x1] * fx * (1 - fy)
           + im[y1, x0] * (1 - fx) * fy + im[y1, x1] * fx * fy)
    return np.ascontiguousarray(np.clip(out + 0.5, 0, 255).astype(np.uint8)), A, t


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", required=True)
    ap.add_argument("--bins", required=True)
    ap.add_argument("--upsample", type=int, default=1)
    a = ap.parse_args()
    frames = np.load(a.frames, allow_pickle=False)
    bins = [float(b) for b in a.bins.split(",")]
    det = dlib.get_frontal_face_detector()
    out, t_total, t_det, runs = [], 0.0, 0.0, 0
    for f in frames:
        t0 = time.perf_counter()
        found = None
        for b in bins:
            img, A, t = (f, np.eye(2), np.zeros(2)) if b == 0 else rotate(f, b)
            t1 = time.perf_counter()
            rects, scores, _ = det.run(img, a.upsample, 0.0)
            t_det += time.perf_counter() - t1
            runs += 1
            if len(rects):
                k = int(np.argmax(scores))
                r = rects[k]
                c = np.array([(r.left() + r.right()) / 2.0, (r.top() + r.bottom()) / 2.0])
                c0 = A.T @ (c - t)
                found = {"center": [float(c0[0]), float(c0[1])], "size": float(r.width()),
                         "roll_deg": b, "score": float(scores[k])}
                break
        t_total += time.perf_counter() - t0
        out.append(found)
    n = max(len(frames), 1)
    # "ms" counts dlib's detector only; the numpy rotation here is slower than OpenCV's warpAffine
    print(json.dumps({"detections": out, "ms": round(1000 * t_det / n, 2),
                      "ms_incl_rotation": round(1000 * t_total / n, 2),
                      "runs_per_frame": round(runs / n, 2),
                      "method": f"dlib HOG frontal, rotate-and-redetect over {len(bins)} bins in priority "
                                f"order, stop at first hit, upsample={a.upsample}",
                      "dlib_version": getattr(dlib, "__version__", "?")}))


if __name__ == "__main__":
    main()
