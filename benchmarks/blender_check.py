"""Blender as a real client of our ``.glb``: shape keys and their animation (outside the pytest suite).

Run from the repository with our venv::

    .venv/bin/python benchmarks/blender_check.py [--frames 300] [--fps 30] [--head default|obj]

It exports the default head with a take of random weights (some frames without a face) to a
temporary ``.glb``, then runs ``blender -b --python benchmarks/blender_check.py -- --inside
FILE.glb WEIGHTS.json``. Inside Blender (Debian's ``blender``, 3.4 on Python 3.11) the script
sets ``numpy.bool = bool`` (Blender 3.4's glTF importer still uses it; numpy >= 1.24 removed it),
imports the file with ``bpy.ops.import_scene.gltf`` and checks:

* the imported mesh has six shape keys (besides ``Basis``) named with our action ids;
* the shape keys have an action with one F-curve per key, one keyframe per frame of the take,
  at frame ``t * scene fps`` (the importer puts time 0 on frame 0); and the keyframe values equal our weights
  (max abs difference <= 1e-4) at every frame.

Prints one JSON line (``"ok": true`` when everything holds); exit status 0 only then.
"""

import json
import os
import subprocess
import sys
import tempfile
import time

MARK = "BLENDER_CHECK_RESULT "


def inside_blender(glb, weights_json):
    import numpy
    if not hasattr(numpy, "bool"):
        numpy.bool = bool  # Blender 3.4's glTF importer uses numpy.bool (removed in numpy 1.24)
    import bpy

    with open(weights_json) as f:
        ref = json.load(f)
    names, times, weights = ref["names"], ref["times"], ref["weights"]
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=glb)
    fps = bpy.context.scene.render.fps / bpy.context.scene.render.fps_base
    meshes = [o for o in bpy.data.objects if o.type == "MESH"]
    out = {"blender": bpy.app.version_string, "meshes": len(meshes), "scene_fps": fps}
    problems = []
    if len(meshes) != 1:
        problems.append(f"expected one mesh object, got {len(meshes)}")
    obj = meshes[0]
    out["vertices"] = len(obj.data.vertices)
    keys = obj.data.shape_keys
    kb = [k.name for k in keys.key_blocks] if keys else []
    out["shape_keys"] = [k for k in kb if k != "Basis"]
    if out["shape_keys"] != names:
        problems.append(f"shape keys {out['shape_keys']} != {names}")
    ad = keys.animation_data if keys else None
    action = ad.action if ad else None
    if action is None:
        problems.append("no action on the shape keys")
        max_diff = None
    else:
        out["action"] = action.name
        max_diff, max_frame_err, n_keys = 0.0, 0.0, []
        for j, n in enumerate(names):
            fc = action.fcurves.find(f'key_blocks["{n}"].value')
            if fc is None:
                problems.append(f"no F-curve for {n}")
                continue
            pts = fc.keyframe_points
            n_keys.append(len(pts))
            if len(pts) != len(times):
                problems.append(f"{n}: {len(pts)} keyframes for {len(times)} frames")
                continue
            for k, p in enumerate(pts):
                max_diff = max(max_diff, abs(p.co[1] - weights[k][j]))
                max_frame_err = max(max_frame_err, abs(p.co[0] - times[k] * fps))
                # the evaluated curve at the keyframe must give the same value
                max_diff = max(max_diff, abs(fc.evaluate(p.co[0]) - weights[k][j]))
        out["keyframes_per_curve"] = sorted(set(n_keys))
        out["max_abs_weight_diff"] = max_diff
        out["max_frame_position_error"] = max_frame_err
        if max_diff is not None and max_diff > 1e-4:
            problems.append(f"weights differ by up to {max_diff:g} (limit 1e-4)")
        if max_frame_err > 1e-3:
            problems.append(f"keyframe times off by up to {max_frame_err:g} frames")
    out["frames"] = len(times)
    out["problems"] = problems
    out["ok"] = not problems
    print(MARK + json.dumps(out), flush=True)


def main():
    import argparse

    import numpy as np

    sys.path.insert(0, os.path.abspath(os.path.join(os.path.dirname(__file__), "..")))
    from animator.export.gltf import write_glb
    from animator.export.take import Take

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--head", choices=("default", "obj"), default="default")
    ap.add_argument("--blender", default="blender")
    ap.add_argument("--keep", help="also copy the .glb here")
    a = ap.parse_args()

    if a.head == "default":
        from animator.rig.head import default_head
        head = default_head()
    else:
        from tests.animator.test_export_gltf import small_obj_head
        head = small_obj_head(tempfile.mkdtemp())
    rng = np.random.default_rng(7)
    acts = rng.uniform(0.0, 1.0, (a.frames, 6))
    acts[::17] = np.nan  # frames without a face: keyed as the neutral face (0)
    take = Take(fps=a.fps, actions=acts, name="blender check")
    with tempfile.TemporaryDirectory() as tmp:
        glb = os.path.join(a.keep or tmp, "blender_check.glb") if a.keep else os.path.join(tmp, "take.glb")
        write_glb(glb, head, take)
        ref = os.path.join(tmp, "weights.json")
        with open(ref, "w") as f:
            json.dump({"names": list(head.actions), "times": take.times.tolist(),
                       "weights": take.filled_actions().astype(np.float32).astype(float).tolist()}, f)
        t0 = time.perf_counter()
        try:
            p = subprocess.run([a.blender, "-b", "--factory-startup", "--python", os.path.abspath(__file__), "--",
                                "--inside", glb, ref], capture_output=True, text=True, timeout=600)
        except FileNotFoundError:
            print(json.dumps({"ok": False, "problems": [f"{a.blender} not found (apt-get install blender python3-numpy)"]}))
            return 2
        line = next((ln for ln in p.stdout.splitlines() if ln.startswith(MARK)), None)
        if line is None:
            print(json.dumps({"ok": False, "problems": ["Blender printed no result"], "returncode": p.returncode,
                              "stdout_tail": p.stdout[-2000:], "stderr_tail": p.stderr[-2000:]}))
            return 1
        res = json.loads(line[len(MARK):])
        res["head"] = a.head
        res["glb_bytes"] = os.path.getsize(glb)
        res["blender_seconds"] = round(time.perf_counter() - t0, 1)
        print(json.dumps(res))
        return 0 if res["ok"] else 1


if __name__ == "__main__":
    if "--inside" in sys.argv:
        i = sys.argv.index("--inside")
        inside_blender(sys.argv[i + 1], sys.argv[i + 2])
    else:
        sys.exit(main())
