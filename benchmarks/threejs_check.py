"""three.js in headless Chromium as a real client of our ``.glb`` (outside the pytest suite).

    .venv/bin/python benchmarks/threejs_check.py [--chromium chromium]

Needs Debian's ``chromium`` and the npm package ``three`` in ``.cache/node/node_modules``
(``npm install --prefix .cache/node three``). It exports the default head with a 5-frame take of
strong expressions, serves ``benchmarks/threejs_check.html``, the file and three.js from a
loopback HTTP server (127.0.0.1, a free port), and runs Chromium headless (SwiftShader WebGL)
with ``--dump-dom``. The page loads the file with three's ``GLTFLoader``, plays its animation
with an ``AnimationMixer`` set to frame k's time, renders a white silhouette with the camera of
our renderer (:func:`animator.render.renderer.camera_matrices`, converted to metres, with the
head turned by ``--yaw`` through the same model matrix) and returns
the masks. Our own silhouette comes from :class:`animator.render.renderer.HeadRenderer` (pixels
that do not change between a black and a white background). Prints one JSON line with the IoU
of each frame; ``ok`` when every IoU >= 0.97 and three's morph influences equal our weights.
"""

import argparse
import base64
import functools
import http.server
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
sys.path.insert(0, ROOT)

W, H = 640, 480
TAKE = np.array([
    [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [1.0, 0.0, 0.0, 0.0, 0.0, 0.0],   # mouth wide open
    [0.3, 1.0, 0.0, 0.0, 0.0, 0.0],   # smile
    [0.6, 0.0, 1.0, 0.0, 1.0, 0.0],   # right eye closed, right brow up
    [0.8, 0.5, 0.0, 1.0, 0.0, 1.0],   # left eye closed, left brow up
])


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass


def our_silhouettes(head, cam_args):
    from animator.render.renderer import HeadRenderer
    r = HeadRenderer(width=W, height=H)
    try:
        r.set_mesh(head.vertices, head.faces, uvs=head.uvs)
        cam = r.camera(**cam_args)
        masks = []
        for b in TAKE:
            r.update_vertices(head.blend(b))
            black = r.render(background=(0, 0, 0), **cam_args).astype(int)
            white = r.render(background=(1, 1, 1), **cam_args).astype(int)
            masks.append(np.abs(black - white).max(axis=2) < 8)
        return masks, cam, r.fov_y
    finally:
        r.release()


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--chromium", default="chromium")
    ap.add_argument("--zoom", type=float, default=1.6, help="> 1: the face fills more of the frame")
    ap.add_argument("--yaw", type=float, default=70.0,
                    help="head turn in degrees (a near-profile view, where the jaw and lips change the outline)")
    ap.add_argument("--keep", help="save the masks as PNGs in this folder")
    a = ap.parse_args()

    from animator.export import Take
    from animator.export.gltf import write_glb
    from animator.rig.head import default_head

    three = os.path.join(ROOT, ".cache", "node", "node_modules", "three")
    if not os.path.isdir(three):
        print(json.dumps({"ok": False, "problems": [f"three.js missing: npm install --prefix {ROOT}/.cache/node three"]}))
        return 2
    head = default_head()
    cam_args = {"zoom": a.zoom, "yaw": a.yaw}
    ours, cam, fov_y = our_silhouettes(head, cam_args)
    s = 0.01  # our head is in centimetres, the .glb in metres
    eye = (cam.eye * s).tolist()
    # near/far of our projection matrix (column-vector OpenGL convention)
    p = cam.proj
    near, far = p[2, 3] / (p[2, 2] - 1), p[2, 3] / (p[2, 2] + 1)
    take = Take(fps=30, actions=TAKE, name="threejs check")
    with tempfile.TemporaryDirectory() as tmp:
        write_glb(os.path.join(tmp, "take.glb"), head, take)
        shutil.copy(os.path.join(ROOT, "benchmarks", "threejs_check.html"), os.path.join(tmp, "index.html"))
        os.symlink(three, os.path.join(tmp, "three"))
        with open(os.path.join(tmp, "config.json"), "w") as f:
            model = cam.model.copy()
            model[:3, 3] *= s
            json.dump({"model": model.T.ravel().tolist(), "width": W, "height": H, "fov_y": fov_y, "near": near * s, "far": far * s, "eye": eye,
                       "times": take.times.tolist(), "frames": list(range(len(TAKE)))}, f)
        handler = functools.partial(_QuietHandler, directory=tmp)
        server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
        threading.Thread(target=server.serve_forever, daemon=True).start()
        url = f"http://127.0.0.1:{server.server_address[1]}/index.html"
        t0 = time.perf_counter()
        try:
            proc = subprocess.run([a.chromium, "--headless=new", "--no-sandbox", "--disable-dev-shm-usage",
                                   "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist",
                                   f"--window-size={W},{H}", "--virtual-time-budget=60000", "--dump-dom", url],
                                  capture_output=True, text=True, timeout=300)
        except FileNotFoundError:
            print(json.dumps({"ok": False, "problems": [f"{a.chromium} not found (apt-get install chromium)"]}))
            return 2
        finally:
            server.shutdown()
            server.server_close()
    seconds = time.perf_counter() - t0
    text = proc.stdout
    i = text.find("RESULT ")
    if i < 0:
        j = text.find("ERROR ")
        print(json.dumps({"ok": False, "problems": ["the page gave no result"],
                          "page": text[j:j + 1500] if j >= 0 else text[-1500:], "stderr": proc.stderr[-1500:]}))
        return 1
    body = text[i + len("RESULT "):text.find("</pre>", i)]
    res = json.loads(body.replace("&quot;", '"').replace("&amp;", "&"))
    ious, control, problems = [], [], []
    for k, enc in enumerate(res["frames"]):
        bits = np.frombuffer(base64.b64decode(enc), dtype=np.uint8)
        theirs = np.unpackbits(bits, bitorder="little")[:W * H].reshape(H, W).astype(bool)
        inter = np.logical_and(theirs, ours[k]).sum()
        union = np.logical_or(theirs, ours[k]).sum()
        ious.append(round(float(inter / union), 4) if union else 0.0)
        # control: the same three.js frame against our *neutral* silhouette (how much the expression moves it)
        control.append(round(float(np.logical_and(theirs, ours[0]).sum() / np.logical_or(theirs, ours[0]).sum()), 4))
        if a.keep:
            from PIL import Image
            os.makedirs(a.keep, exist_ok=True)
            rgb = np.zeros((H, W, 3), np.uint8)
            rgb[..., 0] = ours[k] * 255
            rgb[..., 1] = theirs * 255
            Image.fromarray(rgb).save(os.path.join(a.keep, f"threejs_frame{k}.png"))
    infl = np.array(res["influences"], dtype=float)
    infl_diff = float(np.abs(infl - TAKE).max()) if infl.shape == TAKE.shape else None
    if min(ious) < 0.97:
        problems.append(f"IoU below 0.97: {ious}")
    if infl_diff is None or infl_diff > 1e-4:
        problems.append(f"three's morph influences differ from our weights by {infl_diff}")
    if res["targetNames"] != list(head.actions):
        problems.append(f"target names {res['targetNames']}")
    print(json.dumps({"client": f"three.js r{res['three']} in {a.chromium} headless", "frames": len(ious), "iou": ious,
                      "min_iou": min(ious), "iou_vs_our_neutral": control, "target_names": res["targetNames"], "meshes": res["meshes"],
                      "max_influence_diff": infl_diff, "mask_pixels_ours": [int(m.sum()) for m in ours],
                      "seconds": round(seconds, 1), "problems": problems, "ok": not problems}))
    return 0 if not problems else 1


if __name__ == "__main__":
    sys.exit(main())
