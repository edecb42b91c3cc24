"""Skin rendering speed: LUT bake, per-frame normals + curvature, offscreen GL render at 640x480.

    python -m benchmarks.skin_render [--head default|ict|sphere] [--frames 60] [--out fig8.png]

Renders the head (default: the MakeHuman head from the anny wheel; ``ict``: the ICT-FaceKit face
and neck from ``../shared/datasets``; ``sphere``: a generated 6,000-vertex sphere) through
:class:`animator.render.renderer.HeadRenderer` on a headless context (EGL, else GLX), each frame with
new blendshape weights so normals, curvature and the vertex buffer really change.

Timings are medians over ``--frames`` frames:

* ``deform_ms``: normals + curvature (:class:`animator.rig.curvature.MeshCurvature`) + upload
* ``draw_*_ms``: ``render(readback=False)``: draw until the GPU is done (``ctx.finish()``)
* ``render_readback_ms``: :meth:`HeadRenderer.render` incl. reading the image back to numpy
* ``draw_*_cpu_ms``: CPU time all threads of this process (llvmpipe's rasteriser threads
  included) spent per draw.  On a software renderer it hardly depends on how busy the machine
  is, unlike the wall-clock figures; on an idle machine wall time is about CPU time divided by
  the cores llvmpipe uses.

Prints one JSON line last.  The paper's Fig. 8 comparison (skin | Lambert + Phong) is written
to ``--out``.
"""

import argparse
import json
import os
import platform
import time

import numpy as np


def _load_mesh(kind):
    if kind == "default":
        from animator.rig.head import default_head
        head = default_head()
        mm = {"cm": 10.0, "mm": 1.0, "m": 1000.0, "dm": 100.0}.get(head.units, None)
        from animator.render.renderer import part_colors
        colors = part_colors(head.parts, head.part_names) if head.parts is not None else None
        return head.vertices, head.faces, head.uvs, colors, head.blend, mm, "anny 0.6.2 MakeHuman head"
    if kind == "ict":
        path = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", "..", "shared", "datasets",
                                            "ict_facekit", "generic_neutral_mesh.obj"))
        from animator.rig.obj_io import read_obj
        obj = read_obj(path)
        keep = (obj.faces < 11248).all(axis=1)       # face + head and neck (see the dataset's NOTES.md)
        faces = obj.faces[keep]
        used = np.unique(faces)
        remap = np.full(len(obj.vertices), -1)
        remap[used] = np.arange(len(used))
        v = obj.vertices[used]
        rng = np.random.default_rng(0)
        bulge = rng.normal(size=(1, len(v), 3)) * 0.02

        def blend(w):
            return v + float(np.sum(w)) * bulge[0]
        return v, remap[faces], None, None, blend, 10.0, "ICT-FaceKit face + neck"
    # a generated sphere of about 6,000 vertices, radius 10 cm
    n_lat, n_lon = 56, 110
    lat = np.linspace(0, np.pi, n_lat + 1)[1:-1]
    lon = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    th, ph = np.meshgrid(lat, lon, indexing="ij")
    ring = np.stack([np.sin(th) * np.cos(ph), np.cos(th), -np.sin(th) * np.sin(ph)], -1).reshape(-1, 3)
    v = np.concatenate([[[0, 1, 0]], ring, [[0, -1, 0]]]) * 10.0
    idx = lambda i, j: 1 + i * n_lon + (j % n_lon)  # noqa: E731
    f = [(0, idx(0, j + 1), idx(0, j)) for j in range(n_lon)]
    f += [(len(v) - 1, idx(n_lat - 2, j), idx(n_lat - 2, j + 1)) for j in range(n_lon)]
    for i in range(n_lat - 2):
        for j in range(n_lon):
            f += [(idx(i, j), idx(i, j + 1), idx(i + 1, j)), (idx(i, j + 1), idx(i + 1, j + 1), idx(i + 1, j))]
    f = np.asarray(f)

    def blend(w):
        return v * (1.0 + 0.1 * float(w[0]) * np.array([1.0, 0.0, 0.0]))
    return v, f, None, None, blend, 10.0, "sphere"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--head", choices=("default", "ict", "sphere"), default="default")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--out", default=os.path.join(os.environ.get("TMPDIR", "/tmp"), "aam_skin_fig8.png"))
    ap.add_argument("--no-bake", action="store_true", help="skip timing an uncached LUT bake")
    args = ap.parse_args(argv)

    from animator.rig.curvature import MeshCurvature
    from animator.render.renderer import HeadRenderer
    from animator.render.skin_luts import bake_diffuse_lut, beckmann_lut, diffuse_lut

    bake_s = None
    if not args.no_bake:
        t = time.perf_counter()
        bake_diffuse_lut()
        bake_s = time.perf_counter() - t

    verts, faces, uvs, colors, blend, mm_per_unit, name = _load_mesh(args.head)
    r = HeadRenderer(width=args.width, height=args.height, samples=0,
                     diffuse=diffuse_lut(), beckmann=beckmann_lut())
    r.set_mesh(verts, faces, uvs=uvs, colors=colors)
    r.mm_per_unit = mm_per_unit
    ctx = r.ctx
    info = r.gl_info()
    est = MeshCurvature(faces, len(verts))
    rng = np.random.default_rng(1)

    deform, draw_skin, draw_lambert, full, curv_only = [], [], [], [], []
    cpu_skin, cpu_lambert = [], []   # CPU seconds of all our threads (llvmpipe's too): load-independent
    for i in range(args.frames):
        w = rng.uniform(0, 1, 6)
        v = blend(w)
        t0 = time.perf_counter()
        r.update_vertices(v)
        deform.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        n = est.normals(v)
        est.curvature(v, n, smooth=r.curvature_smooth)
        curv_only.append(time.perf_counter() - t0)
        for mode, acc, cpu in (("skin", draw_skin, cpu_skin), ("lambert", draw_lambert, cpu_lambert)):
            t0, c0 = time.perf_counter(), time.process_time()
            r.render(mode=mode, yaw=20 * np.sin(i / 10), readback=False)   # draw + ctx.finish()
            acc.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        t0 = time.perf_counter()
        r.render(yaw=20 * np.sin(i / 10))
        full.append(time.perf_counter() - t0)

    # the Fig. 8 comparison, anti-aliased, side light so the terminator crosses the face
    fig = HeadRenderer(ctx=ctx, width=args.width, height=args.height, samples=4,
                       diffuse=diffuse_lut(), beckmann=beckmann_lut(), manage_current=True)
    fig.set_mesh(verts, faces, uvs=uvs, colors=colors)
    fig.mm_per_unit = mm_per_unit
    img = fig.render_side_by_side(light_dir=(1.0, 0.25, 0.45), yaw=-20, zoom=1.2)
    from aam.imageio import save_image
    save_image(args.out, img)

    ms = lambda xs: round(float(np.median(xs)) * 1e3, 3)  # noqa: E731
    result = {
        "benchmark": "skin_render",
        "mesh": name,
        "vertices": int(len(verts)),
        "faces": int(len(faces)),
        "size": [args.width, args.height],
        "gl_renderer": info["GL_RENDERER"],
        "gl_version": info["GL_VERSION"],
        "frames": args.frames,
        "lut_bake_s": None if bake_s is None else round(bake_s, 3),
        "normals_curvature_ms": ms(curv_only),
        "deform_upload_ms": ms(deform),
        "draw_skin_ms": ms(draw_skin),
        "draw_lambert_ms": ms(draw_lambert),
        "draw_skin_cpu_ms": ms(cpu_skin),
        "draw_lambert_cpu_ms": ms(cpu_lambert),
        "render_readback_ms": ms(full),
        "fig8_png": args.out,
        "cpu_count": os.cpu_count(),
        "loadavg_1min": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None,
        "machine": platform.machine(),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
