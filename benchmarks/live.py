"""Live pipeline speed: ``python -m benchmarks.live``.

A 640x480 test video is generated: the default head (:func:`animator.rig.head.default_head`),
rendered with the skin shader by :class:`animator.render.renderer.HeadRenderer` (headless EGL, Mesa
llvmpipe on this machine), animated with smoothly varying weights of the six expressive actions
and a moving pose (yaw +-15, pitch +-8, roll +-20 degrees, a few pixels of drift), composited
over a textured background and written with ``cv2.VideoWriter`` (MJPG) to a temporary file.
An AAM (:func:`aam.training.train_aam`) is trained on other renders of the same head with their
projected landmark vertices.

The video is then run through the live pipeline (decode -> detect/track -> fast fit -> solve ->
blend + normals + curvature -> GL render of the driven head) four ways:

* ``sequential``: every stage one after the other in one thread (the work one frame costs);
* ``threaded``: :class:`animator.live.pipeline.LivePipeline` with decode, fit+solve and mesh in
  three threads connected by bounded queues, the GL render in the calling thread;
* ``process``: :class:`animator.live.worker.ProcessPipeline`, what the live preview dock uses:
  the same three threads in a worker process, results back through shared memory, the GL
  render in this process (no GIL shared between fitting and drawing);
* ``no_render``: threaded without the render (what detect/fit/solve/mesh sustain).

The render stage draws the driven head the way the live head view does with the ``--quality``
preset (:mod:`animator.render.quality`; default ``draft``: the realistic look with materials and a
shadow map, at the preset's internal size, half of the 640x480 view, i.e. 320x240 -- the view's
painter scales it up, untimed here); ``--look classic`` draws the renderer's old look instead, for
a before/after in the same conditions. The test video itself always uses the classic look.

No frame is dropped (a file source is processed completely); ``fps`` counts frames from the
first frame decoded to the last frame rendered. The reported ``fps`` is the better of
``threaded`` and ``process`` (``fps_from`` names it).

Per-stage medians are wall milliseconds. Everything runs on the CPU; the GL render runs on
whatever ``GL_RENDERER`` reports (llvmpipe here, software rasterising on the same two cores).
``cpu_ms_per_frame`` is the CPU time (every thread, llvmpipe's and the worker process's
included) per frame, and ``fps_bound_2_cores`` = 2000 / that: the most two otherwise idle
cores could give. Other processes share this machine's cores, so the load average before and
after is printed too. The last line is one JSON object.
"""

import argparse
import json
import math
import os
import sys
import tempfile
import threading
import time

# The pipeline runs its own threads; OpenBLAS threads on top of them only spin against each
# other on two cores (measured: 3x the CPU time per fit). Set before numpy loads.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

WIDTH, HEIGHT = 640, 480
#: the key colour the head is rendered over, then replaced by the background image
KEY = (0.0, 1.0, 0.0)


def make_background(width=WIDTH, height=HEIGHT, seed=0):
    """A textured, room-like RGB uint8 background (blurred colour blobs, gradient, fine noise)."""
    import cv2

    rng = np.random.default_rng(seed)
    small = rng.uniform(40, 200, (6, 8, 3)).astype(np.float32)
    img = cv2.resize(small, (width, height), interpolation=cv2.INTER_CUBIC)
    y = np.linspace(0.8, 1.1, height, dtype=np.float32)[:, None, None]
    img = img * y + rng.normal(0, 6, (height, width, 3)).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)


def animated_weights(t):
    """Six smoothly varying action weights in [0, 1] at time ``t`` seconds (different rates)."""
    rates = np.array([0.31, 0.23, 0.41, 0.37, 0.19, 0.27])
    phase = np.array([0.0, 1.3, 2.1, 0.7, 3.1, 4.0])
    return np.clip(1.3 * np.sin(2 * np.pi * rates * t + phase) - 0.3, 0.0, 1.0)


def animated_pose(t):
    """``(yaw, pitch, roll, dx, dy)`` of the head at time ``t`` seconds."""
    return (15 * math.sin(2 * math.pi * 0.11 * t), 8 * math.sin(2 * math.pi * 0.07 * t + 1.0),
            20 * math.sin(2 * math.pi * 0.05 * t + 0.5), 12 * math.sin(2 * math.pi * 0.09 * t),
            8 * math.sin(2 * math.pi * 0.13 * t + 2.0))


class HeadFrames:
    """Renders of the default head over a background, with their exact 68 landmarks.

    Parameters
    ----------
    head : animator.rig.head.HeadMesh, optional
        Default: :func:`animator.rig.head.default_head`.
    width, height : int
    face_px : float
        Eyes-to-chin height of the face in pixels.
    seed : int
        Background.
    """

    def __init__(self, head=None, width=WIDTH, height=HEIGHT, face_px=170.0, seed=0):
        from animator.rig.head import default_head
        from animator.render.renderer import HeadRenderer, part_colors

        self.head = head if head is not None else default_head()
        self.width, self.height = width, height
        self.renderer = HeadRenderer(width=width, height=height)
        self.renderer.look = "classic"   # the test video keeps the look the AAM benchmarks were built on
        colors = None
        if self.head.parts is not None:
            colors = part_colors(self.head.parts, self.head.part_names)
        self.renderer.set_mesh(self.head.vertices, self.head.faces, uvs=self.head.uvs, colors=colors)
        self.renderer.background = np.array(KEY)
        p = self.renderer.project_points(self.head.landmark_points())
        self.zoom = face_px / float(p[8, 1] - p[36:48, 1].mean())
        self.background = make_background(width, height, seed)

    def render(self, weights, yaw=0.0, pitch=0.0, roll=0.0, dx=0.0, dy=0.0):
        """``(image RGB uint8, landmarks (68, 2))`` of the head with ``weights`` in this pose."""
        r = self.renderer
        r.update_vertices(self.head.blend(weights))
        img = r.render(yaw=yaw, pitch=pitch, roll=roll, zoom=self.zoom)
        pts = r.project_points(self.head.landmark_points(weights), yaw=yaw, pitch=pitch, roll=roll, zoom=self.zoom)
        key = (img[..., 1] > 200) & (img[..., 0] < 60) & (img[..., 2] < 60)  # skin is never pure green
        out = np.where(key[..., None], self.background, img)
        if dx or dy:
            out = np.roll(out, (int(round(dy)), int(round(dx))), axis=(0, 1))
            pts = pts + [round(dx), round(dy)]
        return out, pts

    def sequence(self, n, fps=30.0, t0=0.0):
        """Yield ``(image, landmarks, weights)`` of ``n`` frames of the animated video."""
        for k in range(n):
            t = t0 + k / fps
            w = animated_weights(t)
            img, pts = self.render(w, *animated_pose(t))
            yield img, pts, w

    def random(self, n, seed=1, max_yaw=18.0, max_pitch=10.0, max_roll=25.0):
        """``n`` renders with random weights and poses: lists of images, landmarks, weights."""
        rng = np.random.default_rng(seed)
        imgs, shapes, ws = [], [], []
        for _ in range(n):
            w = rng.uniform(0, 1, 6) * (rng.uniform(size=6) < 0.5)
            img, pts = self.render(w, rng.uniform(-max_yaw, max_yaw), rng.uniform(-max_pitch, max_pitch),
                                   rng.uniform(-max_roll, max_roll), rng.uniform(-15, 15), rng.uniform(-10, 10))
            imgs.append(img)
            shapes.append(pts)
            ws.append(w)
        return imgs, shapes, ws

    def release(self):
        self.renderer.release()


def write_video(path, frames, fps=30.0):
    """Write RGB uint8 frames to ``path`` (MJPG in .avi, mp4v otherwise); returns the frame count."""
    import cv2

    writer = None
    n = 0
    try:
        for img in frames:
            if writer is None:
                fourcc = cv2.VideoWriter_fourcc(*("MJPG" if path.lower().endswith(".avi") else "mp4v"))
                writer = cv2.VideoWriter(path, fourcc, fps, (img.shape[1], img.shape[0]))
                if not writer.isOpened():
                    raise OSError(f"{path}: cannot open a video writer")
            writer.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
            n += 1
    finally:
        if writer is not None:
            writer.release()
    return n


def train_render_model(frames, n_train=60, seed=1, diagonal=100.0, scales=(0.5, 1.0), n_shape=(6, 12),
                       n_appearance=(30, 60)):
    """An AAM trained on ``n_train`` random renders of :class:`HeadFrames` ``frames``."""
    from aam.templates import IBUG68
    from aam.training import train_aam

    imgs, shapes, _ = frames.random(n_train, seed=seed)
    return train_aam(imgs, shapes, IBUG68, diagonal=diagonal, scales=scales, n_shape=n_shape,
                     n_appearance=n_appearance)


def placement_calibration(frames, detector, n=30, seed=7):
    """Placement constants fitted on renders (where a Haar box sits on a rendered face), or None."""
    from aam.placement import fit_calibration
    from aam.templates import IBUG68

    imgs, shapes, _ = frames.random(n, seed=seed)

    try:
        return fit_calibration(list(zip(imgs, shapes)), detector, IBUG68)["constants"]
    except Exception as e:  # noqa: BLE001 - too few detections: the photo calibration is used
        print(f"placement calibration failed ({e}); using the default", file=sys.stderr)
        return None


def _render_consumer(head, width, height, zoom, quality=None, look="realistic"):
    """A render stage for :meth:`LivePipeline.run`: draws each result's mesh with its own EGL context.

    The context is created in the thread that calls it first (all calls on one renderer must come
    from one thread), i.e. the pipeline's output thread.
    """
    from animator.render.renderer import HeadRenderer, part_colors

    state = {"r": None, "ms": []}

    def consume(res):
        if state["r"] is None:
            from animator.render.materials import head_materials
            from animator.render.quality import internal_size, quality_preset
            q = quality_preset(quality)
            # what a head view of width x height draws with this preset (draft: half size, scaled up)
            rw, rh = internal_size(width, height, q.view_scale)
            r = HeadRenderer(width=rw, height=rh, samples=q.samples)
            r.look = look
            r.set_quality(q)
            state["internal_size"] = [rw, rh]
            colors = part_colors(head.parts, head.part_names) if head.parts is not None else None
            materials = head_materials(head) if head.parts is not None and look == "realistic" else None
            r.set_mesh(head.vertices, head.faces, uvs=head.uvs, colors=colors, materials=materials)
            state["r"] = r
            state["info"] = r.gl_info()
        if res.vertices is None:
            return
        t0 = time.perf_counter()
        state["r"].update_vertices(res.vertices, res.normals, res.curvature)
        state["r"].render(zoom=zoom, readback=False)
        ms = (time.perf_counter() - t0) * 1e3
        res.timings["render"] = ms
        state["ms"].append(ms)

    def close():
        if state["r"] is not None:
            state["r"].release()

    return consume, close, state


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300, help="frames in the generated video")
    ap.add_argument("--train", type=int, default=60, help="renders the AAM is trained on")
    ap.add_argument("--max-iters", type=int, default=8, help="fast-fitter iterations per scale")
    ap.add_argument("--seed", type=int, default=0)
    # a file is processed completely (no frame dropped): four frames of slack between stages let
    # one stage's hiccup (a re-detection, the scheduler) pass without stalling the others
    ap.add_argument("--queue-size", type=int, default=4, help="capacity of each queue between the pipeline's stages")
    ap.add_argument("--render-size", default="640x480", help="size of the head view the driven head is drawn for (the quality preset sets the internal size)")
    ap.add_argument("--quality", default=None,
                    help="render quality preset of the driven head (animator.render.quality; default: draft)")
    ap.add_argument("--look", choices=("realistic", "classic"), default="realistic",
                    help="look of the driven head (classic: the renderer before materials, shadows and SH)")
    ap.add_argument("--calibrate", action="store_true",
                    help="fit the placement constants on renders first (slow: exhaustive detection)")
    args = ap.parse_args(argv)

    from aam.detection import RotationInvariantDetector
    from animator.live.pipeline import LivePipeline
    from animator.live.sources import VideoSource
    from animator.live.worker import ProcessPipeline

    load0 = os.getloadavg()
    t0 = time.perf_counter()
    frames = HeadFrames(seed=args.seed)
    head = frames.head
    gl = frames.renderer.gl_info()
    tmp = tempfile.mkdtemp(prefix="aam-live-")
    video = os.path.join(tmp, "live.avi")
    truth = []

    def gen():
        for img, pts, w in frames.sequence(args.frames):
            truth.append((pts, w))
            yield img

    n_written = write_video(video, gen())
    t_video = time.perf_counter() - t0
    print(f"video: {n_written} frames in {t_video:.1f} s -> {video}", file=sys.stderr)
    t0 = time.perf_counter()
    model = train_render_model(frames, n_train=args.train, seed=args.seed + 1)
    det = RotationInvariantDetector(max_roll_deg=45)
    calibration = placement_calibration(frames, det) if args.calibrate else None
    t_train = time.perf_counter() - t0
    zoom = frames.zoom
    frames.release()
    print(f"model trained in {t_train:.1f} s", file=sys.stderr)

    out = {"benchmark": "live", "width": WIDTH, "height": HEIGHT, "frames": n_written,
           "head_vertices": head.n_vertices, "model_points": model.n_points,
           "model_scales": list(model.scales), "max_iters": args.max_iters, "queue_size": args.queue_size,
           "where": {"decode": "CPU (OpenCV)", "detect_track": "CPU (OpenCV Haar + numpy)",
                     "fit": "CPU (numpy/OpenCV)", "solve": "CPU (numpy)",
                     "mesh": "CPU (numpy/scipy: blend, normals, curvature)",
                     "render": f"GL: {gl.get('GL_RENDERER', '?')} ({gl.get('GL_VERSION', '?')})"},
           "cpu_count": os.cpu_count(), "loadavg_before": [round(x, 2) for x in load0]}

    def make_pipeline():
        return LivePipeline(model, head=head, detector=det, max_iters=args.max_iters, placement_calibration=calibration)

    rw, rh = (int(v) for v in args.render_size.lower().split("x"))
    cpu = {}
    # --- sequential: one thread does everything, frame after frame
    pipe = make_pipeline()
    consume, close, rstate = _render_consumer(head, rw, rh, zoom, args.quality, args.look)
    c0 = time.process_time()
    stats_seq = pipe.run(VideoSource(video), on_result=consume, threaded=False)
    cpu["sequential"] = (time.process_time() - c0) * 1e3 / max(stats_seq.frames_out, 1)
    close()
    # --- threaded: decode | fit+solve | mesh | render
    pipe = make_pipeline()
    consume, close, rstate2 = _render_consumer(head, rw, rh, zoom, args.quality, args.look)
    results = []

    def keep(res):
        consume(res)
        if res.shape is not None:
            results.append((res.index, res.shape, res.weights.actions))

    c0 = time.process_time()
    stats = pipe.run(VideoSource(video), on_result=keep, threaded=True, drop_frames=False, queue_size=args.queue_size)
    cpu["threaded"] = (time.process_time() - c0) * 1e3 / max(stats.frames_out, 1)
    close()
    # --- worker process (decode | fit+solve | mesh threads there), GL render here
    pipe = ProcessPipeline(model, head=None, detector={"max_roll_deg": 45}, max_iters=args.max_iters,
                           placement_calibration=calibration)
    consume, close, rstate3 = _render_consumer(head, rw, rh, zoom, args.quality, args.look)
    c0 = time.process_time()
    stats_proc = pipe.run(video, on_result=consume, drop_frames=False, queue_size=args.queue_size)
    close()
    # this process (receiving, rendering) plus the worker's run (its start-up excluded)
    cpu["process"] = ((time.process_time() - c0) + (pipe.worker_cpu_s or 0.0)) * 1e3 / max(stats_proc.frames_out, 1)
    # --- without the GL render (what the fitting side alone sustains), threaded
    pipe = make_pipeline()
    c0 = time.process_time()
    stats_nr = pipe.run(VideoSource(video), threaded=True, drop_frames=False, queue_size=args.queue_size)
    cpu["no_render"] = (time.process_time() - c0) * 1e3 / max(stats_nr.frames_out, 1)

    errs_px, errs_w, errs_w_true = [], [], []
    solver = make_pipeline().solver
    for k, shape, actions in results:
        pts, w = truth[k]
        errs_px.append(float(np.sqrt(((shape - pts) ** 2).sum(axis=1)).mean()))
        errs_w.append(float(np.abs(actions - w).mean()))
        # the same 2-D solver on the exact landmarks: how much of the weight error is the solver
        # (head pose is not removed by the 2-D solver) rather than fitting
        errs_w_true.append(float(np.abs(solver.solve_raw(pts) - w).mean()))

    def med(s, stage):
        v = s.stage_ms(stage)
        return round(float(np.median(v)), 3) if len(v) else None

    stages = ("decode", "detect_track", "fit", "solve", "mesh", "render")
    out.update({
        "sequential": {"fps": round(stats_seq.fps, 2), **{f"{s}_ms": med(stats_seq, s) for s in stages},
                       "frame_ms": round(1e3 / max(stats_seq.fps, 1e-9), 3)},
        "threaded": {"fps": round(stats.fps, 2), **{f"{s}_ms": med(stats, s) for s in stages},
                     "latency_ms_median": round(float(np.median(stats.latencies_ms)), 3) if stats.latencies_ms else None,
                     "frames_processed": stats.frames_out, "frames_dropped": stats.frames_dropped,
                     "redetections": stats.detections, "frames_with_face": stats.frames_with_face},
        "process": {"fps": round(stats_proc.fps, 2), **{f"{s}_ms": med(stats_proc, s) for s in stages},
                    "latency_ms_median": round(float(np.median(stats_proc.latencies_ms)), 3),
                    "frames_processed": stats_proc.frames_out, "frames_dropped": stats_proc.frames_dropped},
        "no_render": {"fps": round(stats_nr.fps, 2), **{f"{s}_ms": med(stats_nr, s) for s in stages[:-1]}},
        "cpu_ms_per_frame": {k: round(v, 2) for k, v in cpu.items()},
        # process CPU time (all threads, llvmpipe's included) per frame: what the pipeline costs
        # whatever else runs on the machine; with both cores to itself and perfect overlap the
        # threaded pipeline could not exceed 2000 / that many frames per second
        "fps_bound_2_cores": round(2000.0 / max(min(cpu["threaded"], cpu["process"]), 1e-9), 1),
        "render_size": [rw, rh],
        "render_quality": __import__("animator.render.quality", fromlist=["quality_preset"]).quality_preset(args.quality).name,
        "render_look": args.look, "render_internal_size": rstate3.get("internal_size"),
        "fit_error_px_mean": round(float(np.mean(errs_px)), 3) if errs_px else None,
        "weight_mae_vs_video": round(float(np.mean(errs_w)), 4) if errs_w else None,
        "weight_mae_true_landmarks": round(float(np.mean(errs_w_true)), 4) if errs_w_true else None,
        "loadavg_after": [round(x, 2) for x in os.getloadavg()],
    })
    best = max(("threaded", "process"), key=lambda k: out[k]["fps"])
    out["fps_from"] = best
    for s in stages:
        out[f"{s}_ms"] = out[best][f"{s}_ms"]
    out["fps"] = out[best]["fps"]
    out["blas_threads"] = os.environ.get("OPENBLAS_NUM_THREADS")
    out["goal_fps"] = 60
    out["goal_met"] = bool(out["fps"] >= 60)
    try:
        os.unlink(video)
        os.rmdir(tmp)
    except OSError:
        pass
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
