"""Real faces tracked through video as the live dock tracks them, per fitter. ``python -m benchmarks.tracking --model M``.

The live dock runs one :class:`animator.face_pipeline.FacePipeline` per video with its defaults
(detect, then track from the last accepted shape, judge each fit, re-detect when the track is
lost; a tracked fit starts from the last shape moved on by the last two shapes' similarity, and
a cascade fitter from the model's reference shape placed there). This benchmark runs that chain,
one fitter at a time (``--fitters``, default ``fast,quickest,best``: the fast AAM fitter the dock
uses, the model's quickest fitter, its cascade when it has one, and its best), on the synthetic
videos of ``benchmarks.detection``
(:func:`benchmarks.detection.make_sequences`: annotated photos, by default HELEN test, warped into
320x240 frames whose face drifts in roll over +-90 degrees with two abrupt jumps per sequence,
eye distance 36-44 px, moving and changing size; a new sequence is a new video).

Per fitter: ``nme_median`` and ``failure_rate_0.08`` over all frames (a frame without an
accepted shape counts as a failure), ``nme_mean_accepted`` over the accepted ones,
``failure_rate_0.08_by_sequence`` (sequences differ widely), ``accepted_fraction``, ``tracked_fraction`` (frames fitted from the previous frame's shape) and
``frame_ms_median`` (the whole per-frame chain, detection included when it runs).
``--recheck-cost-ratio 0`` turns off the check a rising cost triggers (the chain before it). BLAS threads
are set to ``--blas-threads`` (1). The last stdout line is one JSON object.
"""

import argparse
import json
import os
import sys
import time

import numpy as np

from benchmarks import common


def log(msg):
    print(f"[tracking {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def track(model, frames, fitter, **settings):
    """Run the live chain with ``fitter`` over ``frames`` (``(gray, gt, seq)``); one row of figures.

    ``settings`` go to :class:`~animator.face_pipeline.FacePipeline` (e.g. ``recheck_cost_ratio``)."""
    from animator.face_pipeline import FacePipeline

    errs, seqs, ms, accepted, tracked = [], [], [], 0, 0
    face, last = None, None
    for frame, gt, k in frames:
        seqs.append(k)
        if k != last:  # a new video
            face, last = FacePipeline(model, solver=None, fitter=fitter, **settings), k
        t0 = time.perf_counter()
        res = face.process(frame, continuous=True)
        ms.append((time.perf_counter() - t0) * 1e3)
        if res.shape is None:
            errs.append(np.inf)
            continue
        accepted += 1
        tracked += bool(res.tracked)
        errs.append(common.nme(np.asarray(res.shape), gt))
    e, seqs = np.asarray(errs), np.asarray(seqs)
    ok = np.isfinite(e)
    return {"fitter": face.fitter, "n_frames": len(e), "nme_median": float(np.median(e)),
            "nme_mean_accepted": float(e[ok].mean()) if ok.any() else float("nan"),
            "failure_rate_0.08": float(np.mean(e > 0.08)),
            "failure_rate_0.08_by_sequence": [float(np.mean(e[seqs == k] > 0.08)) for k in np.unique(seqs)],
            "accepted_fraction": accepted / len(e),
            "tracked_fraction": tracked / len(e), "frame_ms_median": float(np.median(ms))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True, help=".aam model with 68 iBUG points (e.g. trained on LFPW train)")
    ap.add_argument("--data", default=os.path.join("..", "shared", "datasets", "helen", "testset"))
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--seq-len", type=int, default=60, help="frames per video (at least 12)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--fitters", default="fast,quickest,best")
    ap.add_argument("--recheck-cost-ratio", type=float, default=None,
                    help="FacePipeline's recheck_cost_ratio (default its own; 0: no cost-triggered check)")
    ap.add_argument("--blas-threads", type=int, default=1)
    args = ap.parse_args(argv)
    common.pin_blas_threads("benchmarks.tracking", args.blas_threads, argv)

    from aam.dataset import find_labelled_images
    from animator.face_pipeline import RECHECK_COST_RATIO
    from benchmarks.detection import check_seq_len, make_sequences

    try:
        check_seq_len(args.seq_len)
    except ValueError as e:
        ap.error(str(e))
    model = common.load_ibug68_model(args.model, "the sequences are scored on")
    skipped = []
    frames = list(make_sequences(find_labelled_images(args.data), args.frames, args.seq_len, args.seed, skipped))
    log(f"{len(frames)} frames in {len(set(k for _, _, k in frames))} sequences")
    settings = {} if args.recheck_cost_ratio is None else {"recheck_cost_ratio": args.recheck_cost_ratio}
    rows = {}
    for name in (f for f in args.fitters.split(",") if f):
        rows[name] = track(model, frames, name, **settings)
        r = rows[name]
        log(f"{name} ({r['fitter']}): nme_median {r['nme_median']:.4f} fail {r['failure_rate_0.08']:.3f} "
            f"accepted {r['accepted_fraction']:.3f} frame_ms {r['frame_ms_median']:.1f}")
    out = {"benchmark": "tracking", "model": os.path.abspath(args.model), "data": os.path.abspath(args.data),
           "frames": len(frames), "seq_len": args.seq_len, "seed": args.seed,
           "recheck_cost_ratio": RECHECK_COST_RATIO if args.recheck_cost_ratio is None else args.recheck_cost_ratio,
           "skipped_sources": len(skipped), "rows": rows, "machine": common.machine_info()}
    print(json.dumps(common.rounded(out)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
