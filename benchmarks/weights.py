"""How well do basic-action weights come back from projected landmarks?  ``python -m benchmarks.weights``

For each head (the ICT-FaceKit research head with its exact 68 landmark vertices, when
``../shared/datasets/ict_facekit`` is present, and the default MakeHuman head), with fixed seeds:

* draw known weights of the six expressive actions (each active with probability 1/2, then
  uniform in [0, 1]; 'normal' is what remains), a random head pose (yaw and pitch uniform in
  +-20 degrees, roll in +-30 degrees, a few cm off the optical axis) and a pinhole camera
  (640x480, focal 800 px) at the distance that makes the face ~200 px from eyes to chin;
* project the blended landmark vertices with full perspective, add Gaussian pixel noise with a
  per-frame sigma uniform in [1, 2] px;
* solve with (a) the paper's 2-D solver (:class:`animator.solve.solver.WeightSolver` on the expression
  database derived from the rig, similarity removed jointly with the weights, the jaw contour's
  points weighing 0.3 of the others), (b) the
  weak-perspective pose-aware solver (:class:`animator.solve.solver.PoseAwareSolver` without a camera)
  and (c) the perspective pose-aware solver (the same with the camera's focal length: rigid pose
  and weights by Gauss-Newton on the pixel error);
* report the mean absolute error over the six action weights (``mae_landmarks`` is solver (c)
  averaged over the heads; every solver and head is reported too), the same for frontal faces,
  the noise-free exactness, and solver time per frame: one call per independent frame, one call
  per frame of a smooth video (the pose-aware solver then starts from the previous frame), and
  vectorised over all frames; wall-clock and this process's CPU time (the machine may be shared).

``--images`` adds the through-images part (:func:`images_part`: render the default head with the
skin shader; then the per-frame component, :class:`animator.face_pipeline.FacePipeline`, detects,
places, fits an AAM trained on renders, judges and solves -> ``mae_images``, target 0.12;
``--n-train``/``--n-test`` size it, ``--debug-dir`` writes overlays of the badly fitted frames).

The last line printed is one JSON object.
"""

import argparse
import json
import os
import sys
import time

import numpy as np

from aam.placement import MULTI_START_SCALES
from animator.solve.expression_db import ExpressionDatabase
from animator.rig.head import default_head, load_ict_facekit
from animator.solve.projection import Camera, Pose, distance_for_face_size, project
from animator.solve.solver import PoseAwareSolver, WeightSolver

DATASETS = os.environ.get("AAM_DATASETS") or os.path.abspath(
    os.path.join(os.path.dirname(__file__), "..", "..", "shared", "datasets"))

CAMERA = Camera(width=640, height=480, focal=800.0, perspective=True)
FACE_PX = 200.0


def random_weights(rng, n):
    """``(n, 6)`` weights: each action active with probability 1/2, then uniform in [0, 1]."""
    return rng.uniform(0, 1, (n, 6)) * (rng.uniform(size=(n, 6)) < 0.5)


def random_poses(rng, n, distance, max_yaw=20.0, max_pitch=20.0, max_roll=30.0, offset=3.0):
    """``n`` random :class:`Pose` objects at ``distance`` (head units) from the camera."""
    out = []
    for _ in range(n):
        t = np.array([rng.uniform(-offset, offset), rng.uniform(-offset, offset), -distance])
        out.append(Pose(yaw=rng.uniform(-max_yaw, max_yaw), pitch=rng.uniform(-max_pitch, max_pitch),
                        roll=rng.uniform(-max_roll, max_roll), translation=t))
    return out


def make_frames(head, rng, n, posed=True, noise=(1.0, 2.0)):
    """Known weights, poses and the noisy 2-D landmarks they project to."""
    B = random_weights(rng, n)
    dist = distance_for_face_size(head, FACE_PX, CAMERA.focal)
    poses = random_poses(rng, n, dist) if posed else [Pose(translation=np.array([0, 0, -dist]))] * n
    X0, D = head.landmark_points(), head.landmark_deltas()
    Y = np.empty((n, len(X0), 2))
    for k in range(n):
        Y[k] = project(X0 + np.tensordot(B[k], D, axes=1), poses[k], CAMERA)
    if noise is not None:
        sig = rng.uniform(noise[0], noise[1], n)
        Y += rng.normal(size=Y.shape) * sig[:, None, None]
    return B, poses, Y


def smooth_sequence(head, rng, n, fps=30.0):
    """A noisy synthetic video: weights and head pose drifting smoothly, ``(n, 68, 2)`` landmarks."""
    t = np.arange(n) / fps
    B = np.clip(0.5 + 0.5 * np.sin(t[:, None] * rng.uniform(0.5, 2.5, 6) + rng.uniform(0, 6, 6)), 0, 1)
    dist = distance_for_face_size(head, FACE_PX, CAMERA.focal)
    Y = np.stack([project(head.landmark_points(b), Pose(yaw=15 * np.sin(0.5 * tt), pitch=10 * np.sin(0.3 * tt),
                                                        roll=20 * np.sin(0.2 * tt), translation=np.array([0, 0, -dist])),
                          CAMERA) for b, tt in zip(B, t)])
    return Y + rng.normal(size=Y.shape) * 1.5


def time_per_frame(fn, frames, repeats=3):
    """Milliseconds per call of ``fn(frame)``: ``(wall, cpu)``, medians over ``repeats``.

    ``cpu`` is this process's CPU time (``time.process_time``): on a machine shared with other
    jobs the wall time also counts the waits for a core, the CPU time does not.
    """
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        for y in frames:
            fn(y)
        wall.append((time.perf_counter() - t0) / len(frames) * 1e3)
        cpu.append((time.process_time() - c0) / len(frames) * 1e3)
    return float(np.median(wall)), float(np.median(cpu))


def time_batch(fn, Y, repeats=3):
    """Milliseconds per frame of one vectorised call over all frames: ``(wall, cpu)``."""
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn(Y)
        wall.append((time.perf_counter() - t0) / len(Y) * 1e3)
        cpu.append((time.process_time() - c0) / len(Y) * 1e3)
    return float(np.median(wall)), float(np.median(cpu))


def evaluate_head(name, head, seed, n):
    """All measurements for one head; returns a dict."""
    rng = np.random.default_rng(seed)
    db = ExpressionDatabase.from_head(head)
    s2d = WeightSolver(db)
    sweak = PoseAwareSolver(head)
    spose = PoseAwareSolver(head, camera=CAMERA)

    # exactness: frontal orthographic view, no noise, random similarity -> weights to 1e-9
    B = random_weights(rng, 200)
    Y = np.stack([db.synthesize(b) for b in B])
    a = rng.uniform(50, 300, 200) * np.exp(1j * rng.uniform(-np.pi, np.pi, 200))
    z = (Y[..., 0] + 1j * Y[..., 1]) * a[:, None] + rng.uniform(0, 600, (200, 1))
    exact_err = float(np.abs(s2d.solve_raw(np.stack([z.real, z.imag], -1)) - B).max())

    Bf, _, Yf = make_frames(head, rng, n, posed=False)
    Bp, _, Yp = make_frames(head, rng, n, posed=True)
    Bc, _, Yc = make_frames(head, rng, n, posed=True, noise=None)
    res = {"n_frames": n, "noise_free_frontal_orthographic_max_error_2d": exact_err,
           "noise_free_posed_max_error_pose_aware": float(np.abs(spose.solve_raw(Yc) - Bc).max())}
    for sname, solver in (("2d", s2d), ("weak_pose", sweak), ("pose_aware", spose)):
        res[f"mae_frontal_noisy_{sname}"] = float(np.abs(solver.solve_raw(Yf) - Bf).mean())
        res[f"mae_posed_noise_free_{sname}"] = float(np.abs(solver.solve_raw(Yc) - Bc).mean())
        res[f"mae_posed_noisy_{sname}"] = float(np.abs(solver.solve_raw(Yp) - Bp).mean())
    err = np.abs(spose.solve_raw(Yp) - Bp).mean(axis=0)
    res["mae_posed_noisy_pose_aware_per_action"] = {a: round(float(e), 4) for a, e in zip(head.actions, err)}
    frames = list(Yp[:300])
    for key, (w, c) in (("2d_single", time_per_frame(s2d.solve, frames)),
                        ("2d_batch", time_batch(s2d.solve_raw, Yp)),
                        ("pose_aware_single", time_per_frame(lambda y: (spose.reset(), spose.solve(y)), frames[:100])),
                        ("pose_aware_video", time_per_frame(spose.solve, list(smooth_sequence(head, rng, 200)))),
                        ("pose_aware_batch", time_batch(spose.solve_raw, Yp))):
        res[f"ms_per_frame_{key}"] = w
        res[f"cpu_ms_per_frame_{key}"] = c
    print(name, json.dumps(res), file=sys.stderr)
    return res


def images_part(head, seed=0, n_train=600, n_test=200, n_calib=30, n_shape=(6, 12, 15),
                n_appearance=(30, 60, 100), scales=(0.25, 0.5, 1.0), diagonal=240,
                start_scales=MULTI_START_SCALES, fitter="accurate", max_iters=30,
                augment_mirror=False, colors=True, face_px=FACE_PX, progress=None,
                debug_dir=None, debug_nme=0.2, arrays_path=None):
    """Weights through images: render, then detect, place, fit, judge and solve each test render
    with one :class:`animator.face_pipeline.FacePipeline` call.

    The head is rendered by :class:`animator.render.renderer.HeadRenderer` (skin shader, 640x480) as the
    product draws it (per-part albedo from :func:`animator.render.renderer.part_colors`: white eyes, dark
    lashes, teeth, tongue; without them closed eyes and an open mouth hardly show) with random
    weights and poses (as above). An AAM (:func:`aam.training.train_aam`; ``diagonal``,
    ``scales``, ``n_shape``, ``n_appearance``, ``augment_mirror`` are its arguments) is trained on
    ``n_train`` renders with their projected landmark vertices as ground truth; on ``n_test`` new
    renders (drawn after the training ones from the same generator, so never the same frames)
    the face pipeline (pose-aware solver with the renderer's focal length; every orientation
    bin of :class:`aam.detection.RotationInvariantDetector` searched, the largest face taken,
    placement constants calibrated on ``n_calib`` training renders, the box side scaled by each
    of ``start_scales``, ``fitter`` with ``max_iters`` per level, the lowest-cost start kept,
    the fit judged) turns each image into weights. Nothing about the test frame but its image
    is used.

    Why several box scales: on these renders the placed shape is most often too small (the
    cascade's box hugs the inner face; with yaw and pitch up to 20 degrees the face spreads
    beyond it), and a fit that starts 15-25 % too small settles with the mouth closed. Measured
    (seed 0, 400 training renders, 100 test frames): one start 0.126, scales (1, 1.15, 1.3) 0.076;
    with the defaults (600 renders, 200 test frames) scales (1, 1.15, 1.3) give 0.058 (seed 1:
    0.072), (0.95, 1.1, 1.25, 1.4) 0.051 (seed 1: 0.070).

    Returns a dict with ``mae_images`` (pose-aware weights of the frames whose fit the pipeline
    accepted; a false detection counts as a detection), ``mae_images_all_fits`` (the same solver
    on every detected frame's fit, rejected ones included: the figure before fits were judged),
    ``mae_images_per_action``, ``mae_images_2d``, ``mae_images_misses_as_neutral`` (frames
    without an accepted fit scored as all-zero weights), ``detection_rate``, ``rejected``, the fit
    error ``fit_nme_median``/``fit_nme_mean`` (outer-eye normalised, accepted fits) and
    ``fit_px_error_per_group`` (mean pixel error of jaw, brows, nose, eyes, mouth),
    ``mae_images_true_landmarks`` (the same solver on the renders' exact landmarks: the solver's
    own floor), and timings; or ``{"mae_images": None, "reason": ...}`` when rendering or
    training is not available. ``debug_dir`` receives an overlay (green: box, blue: truth,
    yellow: start, red: fit) of every frame fitted worse than ``debug_nme``; ``arrays_path``
    an ``.npz`` of the fitted and true shapes and weights, for offline solver experiments.
    """
    import math

    from aam.detection import RotationInvariantDetector
    from aam.errors import WorkbenchError
    from aam.metrics import nme
    from aam.placement import fit_calibration
    from aam.templates import IBUG68
    from aam.training import train_aam
    from animator.face_pipeline import FacePipeline
    from animator.render.renderer import HeadRenderer, RenderError, part_colors

    say = progress or (lambda d, t, m: None)
    try:
        r = HeadRenderer(width=640, height=480)
    except RenderError as e:  # no OpenGL context on this machine
        return {"mae_images": None, "reason": f"cannot render: {e}"}
    try:
        cols = part_colors(head.parts, head.part_names) if colors and head.parts is not None else None
        r.set_mesh(head.vertices, head.faces, uvs=head.uvs, colors=cols)
        p = r.project_points(head.landmark_points())
        zoom = face_px / float(p[8, 1] - p[36:48, 1].mean())
        rng = np.random.default_rng(seed + 100)
        t_render = []

        def sample(n, what):
            B = random_weights(rng, n)
            imgs, shapes = [], []
            for k in range(n):
                yaw, pitch, roll = rng.uniform(-20, 20), rng.uniform(-20, 20), rng.uniform(-30, 30)
                t0 = time.perf_counter()
                r.update_vertices(head.blend(B[k]))
                imgs.append(r.render(yaw=yaw, pitch=pitch, roll=roll, zoom=zoom))
                t_render.append(time.perf_counter() - t0)
                shapes.append(r.project_points(head.landmark_points(B[k]), yaw=yaw, pitch=pitch, roll=roll, zoom=zoom))
                if k % 20 == 0:
                    say(k, n, f"rendering {what}")
            return B, imgs, np.stack(shapes)

        _, tr_imgs, tr_shapes = sample(n_train, "training images")
        B, te_imgs, te_shapes = sample(n_test, "test images")
        focal = (r.height / 2.0) / math.tan(math.radians(r.fov_y) / 2.0)
    finally:
        r.release()
    say(0, 1, "training the AAM on renders")
    t0 = time.perf_counter()
    model = train_aam(tr_imgs, list(tr_shapes), IBUG68, diagonal=diagonal, scales=scales, n_shape=n_shape,
                      n_appearance=n_appearance, augment_mirror=augment_mirror)
    t_train = time.perf_counter() - t0
    cam = Camera(width=640, height=480, focal=focal, perspective=True)
    spose = PoseAwareSolver(head, camera=cam)
    s2d = WeightSolver(ExpressionDatabase.from_head(head))
    # the faces are ~face_px from eyes to chin (a face box of ~1.3x that): searching boxes from
    # 0.6x face_px up skips the small false positives the cascade finds on a rendered mouth or eye
    det = RotationInvariantDetector(max_roll_deg=45, min_size=0.6 * face_px)
    # where the detector's box sits on a rendered face differs from a photographed one: calibrate
    # the placement constants on some training renders (their landmarks are known)
    say(0, 1, "calibrating the placement on training renders")
    try:
        calibration = fit_calibration(list(zip(tr_imgs, tr_shapes)), det, IBUG68, max_images=n_calib)["constants"]
    except WorkbenchError as e:  # too few detections: the photo calibration
        print(f"placement calibration failed ({e}); using the default", file=sys.stderr)
        calibration = None
    # false positives on renders are small boxes (mouth, an eye): every bin searched, the largest face
    face = FacePipeline(model, solver=spose, detector=det, fitter=fitter, max_iters=max_iters,
                        start_scales=start_scales, face_choice="largest", stop_at_first=False, tracking=False,
                        placement_calibration=calibration)
    fitted, inits, detected, accepted, weights, errs, t_fit, t_det = [], [], [], [], [], [], [], []
    for k, img in enumerate(te_imgs):
        res = face.process(img)
        t_det.append(res.timings["detect_track"] / 1e3)
        if res.fitted_shape is None:
            continue
        t_fit.append(res.timings["fit"] / 1e3)
        e = nme(res.fitted_shape, te_shapes[k], IBUG68)
        if debug_dir and e > debug_nme:
            import cv2
            os.makedirs(debug_dir, exist_ok=True)
            vis = img.copy()
            cv2.polylines(vis, [np.round(res.detection.corners()).astype(np.int32)], True, (0, 255, 0), 1)
            for pts, col in ((te_shapes[k], (0, 0, 255)), (res.initial_shape, (255, 255, 0)),
                             (res.fitted_shape, (255, 0, 0))):
                for q in pts:
                    cv2.circle(vis, (int(round(q[0])), int(round(q[1]))), 2, col, -1)
            cv2.imwrite(os.path.join(debug_dir, f"fail_{k:03d}.png"), cv2.cvtColor(vis, cv2.COLOR_RGB2BGR))
        fitted.append(res.fitted_shape)
        inits.append(res.initial_shape)
        detected.append(k)
        if res.accepted:
            accepted.append(k)
            weights.append(res.weights.actions)
            errs.append(e)
        if k % 10 == 0:
            say(k, n_test, "detect + fit")
    out = {"n_train_renders": n_train, "n_test_renders": n_test, "detection_rate": len(detected) / n_test,
           "rejected": len(detected) - len(accepted),
           "render_ms_median": 1e3 * float(np.median(t_render)), "aam_train_s": t_train,
           "detect_ms_median": 1e3 * float(np.median(t_det)),
           "mae_images_true_landmarks": float(np.abs(spose.solve_raw(te_shapes) - B).mean())}
    if not accepted:
        out.update(mae_images=None, reason="no face detected and fitted in the renders")
        return out
    F_all = np.stack(fitted)
    if arrays_path:
        np.savez(arrays_path, fitted=F_all, initial=np.stack(inits), truth=te_shapes, weights=B,
                 keep=np.array(detected), accepted=np.array(accepted), focal=focal)
    acc = set(accepted)
    F = np.stack([f for f, k in zip(fitted, detected) if k in acc])
    Wt = np.stack(weights)
    groups = {"jaw": slice(0, 17), "brows": slice(17, 27), "nose": slice(27, 36), "eyes": slice(36, 48),
              "mouth": slice(48, 68)}
    d = np.linalg.norm(F - te_shapes[accepted], axis=2)
    out["fit_px_error_per_group"] = {g: round(float(d[:, sl].mean()), 3) for g, sl in groups.items()}
    err = np.abs(Wt - B[accepted])
    out.update({
        "mae_images": float(err.mean()),
        "mae_images_all_fits": float(np.abs(spose.solve_raw(F_all) - B[detected]).mean()),
        # a frame without an accepted fit counted as a neutral answer (all six weights 0)
        "mae_images_misses_as_neutral": float(np.concatenate(
            [err.ravel(), np.abs(B[[k for k in range(n_test) if k not in acc]]).ravel()]).mean()),
        "mae_images_2d": float(np.abs(s2d.solve_raw(F) - B[accepted]).mean()),
        "mae_images_per_action": {a: round(float(e), 4) for a, e in zip(head.actions, err.mean(axis=0))},
        "fit_nme_median": float(np.median(errs)), "fit_nme_mean": float(np.mean(errs)),
        "fit_ms_median": 1e3 * float(np.median(t_fit)),
        "fit_nme_per_frame": [round(float(e), 4) for e in errs],
        "placement_calibrated": calibration is not None,
    })
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1000, help="random frames per head and condition")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--images", action="store_true", help="also run the through-images part")
    ap.add_argument("--n-train", type=int, default=600, help="training renders of the images part")
    ap.add_argument("--n-test", type=int, default=200, help="test renders of the images part")
    ap.add_argument("--debug-dir", default=None, help="images part: write overlays of badly fitted frames here")
    args = ap.parse_args(argv)

    heads = {}
    ict = os.path.join(DATASETS, "ict_facekit")
    if os.path.exists(os.path.join(ict, "ict_blendshapes.npz")):
        heads["ict_facekit"] = load_ict_facekit(ict, with_faces=False)
    heads["default_head"] = default_head(progress=lambda d, t, m: print(f"[{d}/{t}] {m}", file=sys.stderr))

    load_before = os.getloadavg()[0]
    per_head = {name: evaluate_head(name, h, args.seed + k, args.frames) for k, (name, h) in enumerate(heads.items())}
    out = {
        "benchmark": "weights",
        "camera": {"width": CAMERA.width, "height": CAMERA.height, "focal_px": CAMERA.focal, "perspective": True},
        "face_eye_to_chin_px": FACE_PX,
        "pose_range_deg": {"yaw": 20, "pitch": 20, "roll": 30},
        "noise_px": [1.0, 2.0],
        "mae_landmarks": float(np.mean([r["mae_posed_noisy_pose_aware"] for r in per_head.values()])),
        "mae_landmarks_2d_solver": float(np.mean([r["mae_posed_noisy_2d"] for r in per_head.values()])),
        "mae_landmarks_weak_pose_solver": float(np.mean([r["mae_posed_noisy_weak_pose"] for r in per_head.values()])),
        "mae_landmarks_frontal_2d_solver": float(np.mean([r["mae_frontal_noisy_2d"] for r in per_head.values()])),
        "solver_ms_per_frame": float(np.mean([r["ms_per_frame_2d_single"] for r in per_head.values()])),
        "pose_aware_solver_ms_per_frame": float(np.mean([r["ms_per_frame_pose_aware_single"] for r in per_head.values()])),
        "solver_cpu_ms_per_frame": float(np.mean([r["cpu_ms_per_frame_2d_single"] for r in per_head.values()])),
        "solver_cpu_ms_per_frame_batch": float(np.mean([r["cpu_ms_per_frame_2d_batch"] for r in per_head.values()])),
        "pose_aware_solver_cpu_ms_per_frame": float(np.mean([r["cpu_ms_per_frame_pose_aware_single"] for r in per_head.values()])),
        "pose_aware_solver_cpu_ms_per_frame_batch": float(np.mean([r["cpu_ms_per_frame_pose_aware_batch"] for r in per_head.values()])),
        "pose_aware_solver_cpu_ms_per_frame_video": float(np.mean([r["cpu_ms_per_frame_pose_aware_video"] for r in per_head.values()])),
        "target_mae": 0.05,
        # timings share the CPU with whatever else runs; the load average says how much
        "cpu_count": os.cpu_count(),
        "load_average_1min": [round(load_before, 2), round(os.getloadavg()[0], 2)],
        "heads": per_head,
    }
    out["mae_landmarks_per_head"] = {k: r["mae_posed_noisy_pose_aware"] for k, r in per_head.items()}
    if args.images:
        img = images_part(heads["default_head"], args.seed, n_train=args.n_train, n_test=args.n_test,
                          debug_dir=args.debug_dir, progress=lambda d, t, m: print(f"[images {d}/{t}] {m}", file=sys.stderr))
        out["images"] = img
        out["mae_images"] = img.get("mae_images")
        out["target_mae_images"] = 0.12
    print(json.dumps(out))


if __name__ == "__main__":
    main()
