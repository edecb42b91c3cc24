"""Export speed: a 10-minute take (36,000 frames at 60 fps) in every format (one JSON line).

    .venv/bin/python benchmarks/export_speed.py [--frames 36000] [--fps 60] [--head default|obj]

Writes the take (random weights, a head pose, 1 % of frames without a face) as a Live Link
Face CSV, our weights CSV (action ids and ARKit names) and a ``.glb`` with the default head,
each through :func:`animator.export.write_export` (atomic write included), and reports the
seconds and bytes of each. The claim: each export takes <= 5 s.
"""

import argparse
import json
import os
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.abspath(os.path.join(os.path.dirname(__file__), "..")))

from animator.export import Take, write_export  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=36_000)
    ap.add_argument("--fps", type=float, default=60.0)
    ap.add_argument("--limit-s", type=float, default=5.0)
    a = ap.parse_args()

    from animator.rig.head import default_head
    head = default_head()
    rng = np.random.default_rng(0)
    acts = rng.uniform(0, 1, (a.frames, 6))
    acts[rng.random(a.frames) < 0.01] = np.nan
    pose = rng.uniform(-0.3, 0.3, (a.frames, 3))
    take = Take(fps=a.fps, actions=acts, pose=pose, name="ten minutes")
    out = {"benchmark": "export_speed", "frames": a.frames, "fps": a.fps,
           "minutes": round(a.frames / a.fps / 60, 2), "head_vertices": head.n_vertices, "formats": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for label, name, kw in (("livelink", "take_livelink.csv", {}),
                                ("csv", "take_weights.csv", {"format": "csv"}),
                                ("csv_arkit", "take_weights_arkit.csv", {"format": "csv", "arkit_names": True}),
                                ("glb", "take.glb", {"head": head})):
            path = os.path.join(tmp, name)
            t0 = time.perf_counter()
            write_export(path, take, **kw)
            dt = time.perf_counter() - t0
            out["formats"][label] = {"seconds": round(dt, 3), "bytes": os.path.getsize(path),
                                     "mib": round(os.path.getsize(path) / 2**20, 2)}
    out["max_seconds"] = max(f["seconds"] for f in out["formats"].values())
    out["ok"] = out["max_seconds"] <= a.limit_s
    print(json.dumps(out))


if __name__ == "__main__":
    main()
