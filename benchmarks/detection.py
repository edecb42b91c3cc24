"""Rotation-invariant detection: priority search with temporal coherence vs the exhaustive sweep.

    python -m benchmarks.detection --data ../shared/datasets/helen/testset [--frames 150] [--seed 0]

Builds, with a fixed seed, rotating-face sequences from annotated dataset images: the roll drifts
smoothly over ±90° with a few abrupt jumps, the face translates a little and its scale changes
(320x240 frames, a webcam-like face of about a third of the frame height). Ground truth is the
68-point annotation warped with the frame. On the same frames it runs

(a) the exhaustive sweep: every orientation bin on the full frame, merged;
(b) the priority search with temporal coherence (:class:`aam.tracking.FaceTracker`);
(c) a peer: dlib's HOG frontal detector, rotate-and-redetect (bins in priority order, stop at
    the first bin with a face), in its own venv (``benchmarks/_dlib_detect_worker.py``).

A frame counts as detected when a face's centre is within 0.6 outer-eye distances of the mean
of the annotation's 51 inner points (brows, eyes, nose, mouth) and its size is 1-4 eye
distances. The exhaustive sweep is credited when *any* of its faces matches (an upper bound);
the tracker returns one face per frame. Roll error compares the detection's roll with the
annotation's eye line (eye centres). ``placement_nme_median`` places the iBUG-68 mean shape on the
tracker's matched detections (:func:`aam.placement.place_shape`) and measures NME (outer-eye
normalised). Prints one JSON line last.
"""

import argparse
import json
import math
import os
import shutil
import sys
import tempfile
import time

import numpy as np

import cv2

from aam.dataset import find_labelled_images
from aam import metrics
from aam.detection import RotationInvariantDetector, roll_from_points, rotation_matrix, wrap_deg
from aam.tracking import FaceTracker
from aam.placement import match_detection, place_shape
from aam.templates import IBUG68

FRAME_W, FRAME_H = 320, 240


def gt_roll(shape):
    """Roll of an iBUG-68 shape from its eye centres (degrees, CCW as seen positive)."""
    return roll_from_points(shape[36:42].mean(0), shape[42:48].mean(0))


#: shortest sequence: its two abrupt roll jumps fall at least 5 frames from either end
MIN_SEQ_LEN = 12


def check_seq_len(seq_len):
    """``seq_len`` as an int, or an argparse-friendly ValueError naming ``--seq-len``."""
    if int(seq_len) < MIN_SEQ_LEN:
        raise ValueError(f"--seq-len must be at least {MIN_SEQ_LEN} frames (each sequence has two abrupt "
                         f"roll jumps at least 5 frames from its ends), got {seq_len}")
    return int(seq_len)


def make_sequences(items, n_frames, seq_len, seed, skipped=None):
    """Yield ``(frame gray uint8, gt shape (68, 2), seq_index)`` for the synthetic sequences.

    Only one face per image is annotated, so source images in which the upright search finds
    another face are skipped (their names are appended to ``skipped``): a tracker following the
    other person would be scored as a miss. ``seq_len`` must be at least :data:`MIN_SEQ_LEN`; a
    last sequence cut shorter than that by ``n_frames`` drifts without the jumps.
    """
    seq_len = check_seq_len(seq_len)
    rng = np.random.default_rng(seed)
    screen = RotationInvariantDetector(max_roll_deg=0, min_size=40)
    n_seq = max(1, int(math.ceil(n_frames / seq_len)))
    picks = rng.choice(len(items), size=min(len(items), 4 * n_seq), replace=False)
    made, k = 0, 0
    for p in picks:
        if made >= n_frames:
            break
        image, shape = items[int(p)].load()
        gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
        eye0 = np.linalg.norm(shape[36] - shape[45])
        if eye0 < 30:  # too small to rescale to the frame's face size without inventing detail
            continue
        others = [f for f in screen.detect(gray) if match_detection([f], shape, IBUG68) is None]
        if others:
            if skipped is not None:
                skipped.append(os.path.basename(items[int(p)].image_path))
            continue
        roll0 = gt_roll(shape)
        c0 = shape[17:].mean(0)
        length = min(seq_len, n_frames - made)
        t = np.arange(length)
        # smooth drift over +-90 with random phase, plus 2 abrupt jumps per sequence
        phase = rng.uniform(0, 2 * np.pi)
        period = rng.uniform(0.7, 1.3) * max(length, 60)
        roll = 75.0 * np.sin(2 * np.pi * t / period + phase)
        for j in (rng.choice(np.arange(5, length - 5), size=2, replace=False) if length >= MIN_SEQ_LEN else ()):
            roll[j:] += rng.choice([-1, 1]) * rng.uniform(30, 50)
        roll = np.where(roll > 90, 180 - roll, np.where(roll < -90, -180 - roll, roll))  # reflect
        eye = rng.uniform(36, 44) * (1 + 0.15 * np.sin(2 * np.pi * t / rng.uniform(30, 60) + rng.uniform(0, 6)))
        cx = FRAME_W / 2 + 25 * np.sin(2 * np.pi * t / rng.uniform(25, 50) + rng.uniform(0, 6))
        cy = FRAME_H / 2 + 15 * np.sin(2 * np.pi * t / rng.uniform(25, 50) + rng.uniform(0, 6))
        # pre-shrink with area averaging so the per-frame warp does not alias
        k0 = float(eye.max() / eye0)
        if k0 < 0.9:
            small = cv2.resize(gray, None, fx=k0, fy=k0, interpolation=cv2.INTER_AREA)
            ks = (small.shape[1] / gray.shape[1] + small.shape[0] / gray.shape[0]) / 2
            base = (shape + 0.5) * ks - 0.5
            cb = (c0 + 0.5) * ks - 0.5
        else:
            small, ks, base, cb = gray, 1.0, shape, c0
        for i in range(length):
            sc = eye[i] / (eye0 * ks)
            R = sc * rotation_matrix(roll[i] - roll0)  # rotate the image so the face ends at roll[i]
            M = np.hstack([R, (np.array([cx[i], cy[i]]) - R @ cb)[:, None]])
            frame = cv2.warpAffine(small, M, (FRAME_W, FRAME_H), flags=cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_REPLICATE)
            yield frame, base @ M[:, :2].T + M[:, 2], k
        made += length
        k += 1


def evaluate(dets, gts):
    hits, rolls = 0, []
    for d, g in zip(dets, gts):
        if d is not None:
            hits += 1
            rolls.append(abs(wrap_deg(d.roll_deg - gt_roll(g))))
    return hits / max(len(gts), 1), (float(np.median(rolls)) if rolls else None)


def run_dlib(frames, bins, timeout):
    """dlib HOG, rotate-and-redetect, in its own venv; returns a result dict (or an error)."""
    from benchmarks.peers import ensure_venv, run_in_venv

    try:
        py = ensure_venv("dlib", ["dlib-bin", "numpy"])
    except Exception as e:  # noqa: BLE001 - report, never crash the benchmark
        return {"error": f"dlib-bin could not be installed: {e}"}
    tmp = tempfile.mkdtemp(prefix="aam-dlib-")
    try:
        np.save(os.path.join(tmp, "frames.npy"), np.stack(frames))
        worker = os.path.join(os.path.dirname(__file__), "_dlib_detect_worker.py")
        return run_in_venv(py, worker, ["--frames", os.path.join(tmp, "frames.npy"),
                                        "--bins=" + ",".join(f"{b:g}" for b in bins)], timeout=timeout)
    except Exception as e:  # noqa: BLE001
        return {"error": f"dlib worker failed: {e}"[:500]}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m benchmarks.detection", description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=os.path.join("..", "shared", "datasets", "helen", "testset"))
    ap.add_argument("--frames", type=int, default=150, help="total frames (default 150)")
    ap.add_argument("--seq-len", type=int, default=30, help=f"frames per sequence (default 30, at least {MIN_SEQ_LEN})")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--bin-step", type=float, default=20.0, help="orientation bin width, degrees (default 20)")
    ap.add_argument("--no-dlib", action="store_true", help="skip the dlib peer row")
    a = ap.parse_args(argv)
    try:
        check_seq_len(a.seq_len)
    except ValueError as e:
        ap.error(str(e))

    items = find_labelled_images(a.data)
    frames, gts, seqs, skipped = [], [], [], []
    for f, g, k in make_sequences(items, a.frames, a.seq_len, a.seed, skipped):
        frames.append(f)
        gts.append(g)
        seqs.append(k)
    det_kw = dict(bin_step_deg=a.bin_step, max_roll_deg=180, min_size=48, work_side=FRAME_W)

    # (a) exhaustive sweep over all bins on the full frame
    ex = RotationInvariantDetector(**det_kw)
    ex_dets, t_ex = [], 0.0
    for f, g in zip(frames, gts):
        t0 = time.perf_counter()
        faces = ex.detect_exhaustive(f)
        t_ex += time.perf_counter() - t0
        ex_dets.append(match_detection(faces, g, IBUG68))
    print(f"exhaustive: {t_ex:.1f} s", file=sys.stderr)

    # (b) priority search with temporal coherence; a new sequence is a new video (reset)
    pr = RotationInvariantDetector(**det_kw)
    tracker = FaceTracker(pr, IBUG68)
    pr_dets, t_pr, last_seq, full = [], 0.0, None, 0
    for f, g, k in zip(frames, gts, seqs):
        if k != last_seq:
            full += tracker.stats.full_searches
            tracker.reset()
            last_seq = k
        t0 = time.perf_counter()
        d = tracker.update(f)
        t_pr += time.perf_counter() - t0
        pr_dets.append(match_detection([d], g, IBUG68) if d is not None else None)
    full += tracker.stats.full_searches
    print(f"priority: {t_pr:.1f} s", file=sys.stderr)

    rec_ex, roll_ex = evaluate(ex_dets, gts)
    rec_pr, roll_pr = evaluate(pr_dets, gts)
    nmes = [metrics.nme(place_shape(IBUG68.mean_shape, d, IBUG68), g, IBUG68) for d, g in zip(pr_dets, gts) if d is not None]
    nmes_aff = [metrics.nme(place_shape(IBUG68.mean_shape, d, IBUG68, transform="affine"), g, IBUG68)
                for d, g in zip(pr_dets, gts) if d is not None]
    n = len(frames)
    by_roll = {}
    absroll = np.array([abs(gt_roll(g)) for g in gts])
    for lo, hi in ((0, 30), (30, 60), (60, 90.01)):
        sel = [i for i in range(n) if lo <= absroll[i] < hi]
        if sel:
            by_roll[f"{lo}-{int(hi)}"] = round(sum(pr_dets[i] is not None for i in sel) / len(sel), 4)
    out = {
        "frames": n,
        "recall_exhaustive": round(rec_ex, 4),
        "recall_priority": round(rec_pr, 4),
        "ms_exhaustive": round(1000 * t_ex / n, 2),
        "ms_priority": round(1000 * t_pr / n, 2),
        "speedup": round(t_ex / max(t_pr, 1e-9), 2),
        "roll_error_deg_median": None if roll_pr is None else round(roll_pr, 2),
        "roll_error_deg_median_exhaustive": None if roll_ex is None else round(roll_ex, 2),
        "placement_nme_median": round(float(np.median(nmes)), 4) if nmes else None,
        "placement_nme_median_affine": round(float(np.median(nmes_aff)), 4) if nmes_aff else None,
        "recall_priority_by_abs_roll": by_roll,
        "full_searches": int(full),
        "sequences": len(set(seqs)),
        "skipped_multi_face_images": len(skipped),
        "bins": len(ex.bins),
        "bin_step_deg": a.bin_step,
        "frame_size": [FRAME_W, FRAME_H],
        "cascade": ex.cascade_name,
        "seed": a.seed,
    }
    if not a.no_dlib:
        bins = pr.bins_in_priority_order(0.0)
        res = run_dlib(frames, bins, timeout=900)
        if "error" not in res:
            dl = [match_detection([_Det(**x)] if x else [], g, IBUG68) for x, g in zip(res["detections"], gts)]
            rec_dl, roll_dl = evaluate(dl, gts)
            res = {"recall": round(rec_dl, 4), "ms": res["ms"], "ms_incl_rotation": res["ms_incl_rotation"],
                   "runs_per_frame": res["runs_per_frame"],
                   "roll_error_deg_median": None if roll_dl is None else round(roll_dl, 2),
                   "method": res["method"], "dlib": res.get("dlib_version")}
        out["peer_dlib_hog"] = res
    print(json.dumps(out))


class _Det:
    """A face reported by the dlib worker (plain JSON) with the fields match_detection reads."""

    def __init__(self, center, size, roll_deg, **_):
        self.center, self.size, self.roll_deg = tuple(center), float(size), float(roll_deg)


if __name__ == "__main__":
    main()
