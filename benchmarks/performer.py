"""The performer's own expression database and video labelling with tracking.  ``python -m benchmarks.performer``

A video (640x480 by default, 30 fps, ``--calib-hold`` x 7 + ``--n-mixed`` + ``--n-test`` frames,
728 by default) is rendered headlessly (:class:`animator.render.renderer.HeadRenderer`, EGL) from
a **performer head** whose rig differs from the solving rig: the default MakeHuman head with a
different identity (a smooth 3-D morph: a wider lower face, eyes set further apart, a longer
chin) *and* its own way of making each expression (the full action of the performer is the
rig's blendshape scaled per action, :data:`STYLE`: a wider smile, a smaller mouth opening, a
higher brow raise; the morph applies to the expressions too). Its known weight curves are
the ground truth; its projected landmark vertices are the labels (as in
:mod:`benchmarks.weights`). The video starts the way a performer would record it: each basic
action held for a moment (tagged frames), a few mixed expressions, then free acting.

(a) The video goes into a labelling project through :func:`labeler.video_import.import_video`
(the ``project import-video`` command); its first frames are labelled and tagged through
:meth:`labeler.project.Project.set_points` (what the Label tab saves); the AAM is trained from
the project's verified images by the Train tab's function
(:func:`labeler.train_tab.train_from_items`) and the project database by
:func:`labeler.expressions.train_project_database`. The rest of the video goes through one
tracking :class:`animator.face_pipeline.FacePipeline` (the ``animate`` command's settings with
``--fitter accurate --max-iters 20``, this benchmark's default ``--fitter``: the fast fitter
loses closing eyelids over 600 tracked frames, 0.097 instead of 0.051); the accepted fits are solved with the
project database (:func:`animator.solve.project_db.performer_solver`) and with the default head's
rig database (neutral-calibrated on the performer's tagged neutral frames, so only the
expressions differ). ``mae_project_db`` / ``mae_rig_db``: mean absolute error of the six action
weights. Targets: the project database at least 30 % lower and <= 0.08.

(b) Labelling effort on the first ``--n-effort`` frames, simulated as
:mod:`benchmarks.labelling_effort` does (a point farther than 0.05 x the outer-eye distance from
the truth counts as dragged and is set to the truth; the frame is then verified, the placement
prior learns it, the project model retrains by the Label tab's policy): with tracking
propagation (:func:`labeler.video_import.track_placement`, what the Label tab does in a video
project) vs per-frame detection placement (:meth:`labeler.placement_service.PlacementService.place`,
what it does in an ordinary project). Target: propagation at least 2x lower.

Prints progress to stderr and ONE JSON line last on stdout.
"""

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time

import numpy as np

from animator.rig.actions import ACTIONS, EXPRESSIVE_ACTIONS

#: the performer's full action in units of the rig's blendshape (their own way of doing it)
STYLE = {"mouth_opened": 0.7, "smile": 1.45, "right_eye_closed": 1.0, "left_eye_closed": 1.0,
         "right_eyebrow_raised": 1.7, "left_eyebrow_raised": 1.7}


def _log(msg):
    print(msg, file=sys.stderr, flush=True)


# ------------------------------------------------------------------ the performer

def identity_morph(points, lm_neutral):
    """A smooth 3-D identity change of head-coordinate points (the same map for every expression).

    Below the eyes the face widens (up to +14 % at the jaw), the eyes move apart, the chin
    lengthens (up to +8 % below the mouth); the morph is measured on the neutral landmarks so
    it follows the head's own proportions.
    """
    p = np.array(points, dtype=np.float64, copy=True)
    eye_y = lm_neutral[36:48, 1].mean()
    mouth_y = lm_neutral[48:68, 1].mean()
    chin_y = lm_neutral[8, 1]
    cx = lm_neutral[:, 0].mean()
    h = eye_y - chin_y                                       # y is up
    below = np.clip((eye_y - p[:, 1]) / h, 0.0, 1.5)          # 0 at the eyes, 1 at the chin
    p[:, 0] = cx + (p[:, 0] - cx) * (1.0 + 0.14 * below ** 1.5)
    near_eyes = np.exp(-((p[:, 1] - eye_y) / (0.25 * h)) ** 2)
    p[:, 0] += np.sign(p[:, 0] - cx) * 0.04 * h * near_eyes
    chin = np.clip((mouth_y - p[:, 1]) / (mouth_y - chin_y), 0.0, 1.5)
    p[:, 1] -= 0.08 * (mouth_y - chin_y) * chin ** 2
    return p


def performer_head(base):
    """The default head re-rigged as another performer (:func:`identity_morph`, :data:`STYLE`)."""
    lm0 = base.landmark_points()
    v0 = identity_morph(base.vertices, lm0)
    deltas = np.stack([identity_morph(base.vertices + STYLE[a] * base.deltas[k], lm0) - v0
                       for k, a in enumerate(EXPRESSIVE_ACTIONS)])
    return dataclasses.replace(base, vertices=v0, deltas=deltas, name="performer (morphed default head)")


def weight_curves(rng, calib_hold=14, n_mixed=30, n_test=600, fps=30.0):
    """``(B (T, 6), tags (T,) of action id or None, n_labelled)``.

    First each basic action in turn (``calib_hold`` frames: a 3-frame ramp up, a hold at full
    weight - tagged -, a 2-frame ramp down; 'normal' is all zeros, all tagged), then ``n_mixed``
    random mixes (labelled, untagged), then ``n_test`` frames of smooth free acting.
    """
    rows, tags = [], []
    for a in ACTIONS:
        for k in range(calib_hold):
            b = np.zeros(6)
            if a != "normal":
                w = min((k + 1) / 3.0, 1.0, (calib_hold - k) / 3.0)
                b[EXPRESSIVE_ACTIONS.index(a)] = w
                tags.append(a if w >= 1.0 else None)
            else:
                tags.append("normal")
            rows.append(b)
    t = np.arange(n_mixed + n_test) / fps
    om, ph = rng.uniform(0.6, 1.8, 6), rng.uniform(0, 2 * np.pi, 6)
    free = np.clip(1.3 * np.sin(t[:, None] * om + ph) - 0.3, 0.0, 1.0)
    # the two eyes and the two brows rarely move all at once at full strength
    free[:, 2:4] *= 0.9
    rows += list(free)
    tags += [None] * len(free)
    return np.array(rows), tags, len(ACTIONS) * calib_hold + n_mixed


def head_pose(T, still=0, ramp=30, fps=30.0):
    """Small smooth head motion: ``(yaw, pitch, roll)`` degrees per frame.

    The first ``still`` frames (the held actions) face the camera, as a guided capture asks: a
    head turned by a few degrees moves the 2-D landmarks by as much as a closing eyelid, and
    would end up in the expression database as part of the action (measured: database MAE floor
    0.11 instead of 0.03). Over the next ``ramp`` frames the motion fades in.
    """
    t = np.arange(T) / fps
    pose = np.stack([5.0 * np.sin(0.41 * t), 3.0 * np.sin(0.29 * t + 1.0), 6.0 * np.sin(0.23 * t + 2.0)], axis=1)
    fade = np.clip((np.arange(T) - still) / max(ramp, 1), 0.0, 1.0)
    return pose * fade[:, None]


def _seg_dist(P, A):
    """Distance of 2-D points ``P`` (M, 2) to the polyline through ``A`` (K, 2)."""
    d = np.full(len(P), np.inf)
    for a, b in zip(A[:-1], A[1:]):
        ab = b - a
        t = np.clip(((P - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
        d = np.minimum(d, np.linalg.norm(P - (a + t[:, None] * ab), axis=1))
    return d


def performer_colors(head):
    """Per-vertex albedo of the performer: skin, eyes, lashes (:func:`part_colors`), dark eyebrows, red lips.

    A real performer has eyebrows and lips that stand out from the skin; an untextured render
    shows a raised brow only as a faint change of shading, which no tracker sees.
    """
    from animator.render.renderer import part_colors

    col = part_colors(head.parts, head.part_names).copy()
    lm = head.landmark_points()
    eye = float(np.linalg.norm(lm[36] - lm[45]))
    skin = np.asarray(head.parts) == list(head.part_names).index("skin")
    front = head.vertices[:, 2] > lm[:, 2].min() - 0.15 * eye
    P = head.vertices[:, :2]
    brow = np.minimum(_seg_dist(P, lm[17:22, :2]), _seg_dist(P, lm[22:27, :2])) < 0.06 * eye
    lips = _seg_dist(P, np.vstack([lm[48:60, :2], lm[48:49, :2]])) < 0.035 * eye
    col[skin & front & brow] = (0.22, 0.14, 0.10)
    col[skin & front & lips] = (0.62, 0.30, 0.30)
    return col


def render_video(head, B, poses, path, width=640, height=480, face_px=170.0, fps=30.0):
    """Render the head driven by ``B`` into ``path`` (MJPG ``.avi``); returns the ``(T, 68, 2)`` true landmarks."""
    import cv2

    from animator.render.renderer import HeadRenderer

    r = HeadRenderer(width=width, height=height)
    writer = None
    try:
        r.set_mesh(head.vertices, head.faces, uvs=head.uvs, colors=performer_colors(head))
        p = r.project_points(head.landmark_points())
        zoom = face_px / float(p[8, 1] - p[36:48, 1].mean())
        writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), fps, (width, height))
        if not writer.isOpened():
            raise OSError(f"{path}: OpenCV cannot write an MJPG video here")
        truth = []
        for k, (b, (yaw, pitch, roll)) in enumerate(zip(B, poses)):
            r.update_vertices(head.blend(b))
            img = r.render(yaw=yaw, pitch=pitch, roll=roll, zoom=zoom)
            writer.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
            truth.append(r.project_points(head.landmark_points(b), yaw=yaw, pitch=pitch, roll=roll, zoom=zoom))
            if k % 100 == 0:
                _log(f"[render {k}/{len(B)}]")
        return np.stack(truth)
    finally:
        if writer is not None:
            writer.release()
        r.release()


# ------------------------------------------------------------------ (a) weights

def part_a(video, truth, B, tags, n_labelled, work, train_params, rig_head, fit_settings=None):
    """Project database vs rig database on the frames after the labelled ones (see the module docstring)."""
    from aam.imageio import load_image
    from animator.face_pipeline import ANIMATE_SETTINGS, FacePipeline
    from animator.solve.expression_db import ExpressionDatabase
    from animator.solve.project_db import performer_solver
    from animator.solve.solver import WeightSolver
    from labeler.expressions import save_project_database, train_project_database
    from labeler.train_tab import train_from_items
    from labeler.video_import import import_video, video_order

    t0 = time.perf_counter()
    proj = import_video(video, tempfile.mkdtemp(prefix="project_a_", dir=work))
    order = video_order(proj)
    t_import = time.perf_counter() - t0
    for k in range(n_labelled):  # what the Label tab saves: verified points and the basic-action tag
        proj.set_points(order[k], truth[k], status="verified", action=tags[k])
    t0 = time.perf_counter()
    model = train_from_items(proj.verified_items(), proj.template, **train_params)
    t_train = time.perf_counter() - t0
    db = train_project_database(proj)
    db_path = save_project_database(proj, db)
    ExpressionDatabase.load(db_path)  # what the Animate tab and the live dock read back
    solver = performer_solver(db, model=model, head=rig_head)
    rig = WeightSolver(ExpressionDatabase.from_head(rig_head))
    neutral = np.stack([truth[k] for k in range(n_labelled) if tags[k] == "normal"])
    rig.calibrate_neutral(neutral)  # the fair baseline: the rig database with the performer's own neutral

    face = FacePipeline(model, solver=solver, tracking=True,
                        **{**ANIMATE_SETTINGS, "face_choice": "largest", **(fit_settings or {})})
    shapes, keep, n_tracked = [], [], 0
    t0 = time.perf_counter()
    for k in range(n_labelled, len(order)):
        img = load_image(proj.image_path(order[k]))
        # the track goes on from the last labelled frame, as a video keeps going
        res = face.process(img, continuous=True, start_shape=truth[k - 1] if k == n_labelled else None)
        n_tracked += res.tracked
        if res.accepted:
            shapes.append(res.fitted_shape)
            keep.append(k)
    t_fit = time.perf_counter() - t0
    n_test = len(order) - n_labelled
    out = {"n_labelled_frames": n_labelled, "n_tagged_frames": int(sum(t is not None for t in tags[:n_labelled])),
           "n_test_frames": n_test, "accepted_fraction": len(keep) / n_test, "tracked_fraction": n_tracked / n_test,
           "import_s": round(t_import, 1), "train_s": round(t_train, 1),
           "fit_ms_per_frame": round(1e3 * t_fit / n_test, 1), "database_file": os.path.basename(db_path),
           "database_counts": dict(zip(ACTIONS, db.counts))}
    if not keep:
        out.update(mae_project_db=None, mae_rig_db=None, reason="no accepted fit")
        return out
    F, Bt = np.stack(shapes), B[keep]
    e_proj = np.abs(solver.solve_raw(F) - Bt)
    e_rig = np.abs(rig.solve_raw(F) - Bt)
    T = truth[n_labelled:]
    rig_uncal = WeightSolver(ExpressionDatabase.from_head(rig_head))
    out.update({
        "mae_project_db": float(e_proj.mean()), "mae_rig_db": float(e_rig.mean()),
        "mae_rig_db_uncalibrated": float(np.abs(rig_uncal.solve_raw(F) - Bt).mean()),
        "mae_project_db_per_action": {a: round(float(e), 4) for a, e in zip(EXPRESSIVE_ACTIONS, e_proj.mean(0))},
        "mae_rig_db_per_action": {a: round(float(e), 4) for a, e in zip(EXPRESSIVE_ACTIONS, e_rig.mean(0))},
        # the solvers' own floor: the same databases on the exact landmarks of the test frames
        "mae_project_db_true_landmarks": float(np.abs(solver.solve_raw(T) - B[n_labelled:]).mean()),
        "mae_rig_db_true_landmarks": float(np.abs(rig.solve_raw(T) - B[n_labelled:]).mean()),
        # a missed frame scored as a neutral answer
        "mae_project_db_misses_as_neutral": float((e_proj.sum() + np.abs(np.delete(B[n_labelled:], np.array(keep) - n_labelled, 0)).sum())
                                                  / (n_test * 6)),
    })
    return out


# ------------------------------------------------------------------ (b) labelling effort

def part_b(video, truth, n_effort, work, mode, every=20, min_verified=8, threshold=0.05):
    """Simulated labelling of the first ``n_effort`` frames; ``mode`` is ``"tracking"`` or ``"detection"``."""
    from aam.imageio import load_image
    from labeler.placement_service import PlacementService, RetrainPolicy, train_project_model
    from labeler.video_import import import_video, track_placement, video_order

    proj = import_video(video, os.path.join(work, f"project_b_{mode}"), max_frames=None)
    order = video_order(proj)[:n_effort]
    tpl = proj.template
    svc = PlacementService(tpl, RetrainPolicy(min_verified, every))
    images, shapes, frac, methods = [], [], [], {}
    retrains, t0 = 0, time.perf_counter()
    for k, i in enumerate(order):
        img = load_image(proj.image_path(i))
        rel = proj.images[i]
        if mode == "tracking":
            res = track_placement(svc, proj, i, img)
        else:
            res = svc.place(img, key=rel)
        gt = truth[k]
        d = tpl.normalising_distance(gt)
        dragged = np.linalg.norm(res.shape - gt, axis=1) > threshold * d
        verified = res.shape.copy()
        verified[dragged] = gt[dragged]
        proj.set_points(i, verified, status="verified")   # what Verify saves
        svc.learn_key(rel, verified)                        # what Verify teaches the placement prior
        frac.append(float(dragged.mean()))
        methods[res.method] = methods.get(res.method, 0) + 1
        images.append(img)
        shapes.append(verified)
        if svc.wants_training(len(shapes)):
            svc.set_model(train_project_model(images, shapes, tpl), len(shapes))
            retrains += 1
        if k % 25 == 0:
            _log(f"[effort {mode} {k}/{len(order)}] dragged {np.mean(frac):.3f} methods {methods}")
    return {"dragged_fraction": float(np.mean(frac)), "dragged_fraction_after_first_model":
            float(np.mean(frac[min_verified:])) if len(frac) > min_verified else None,
            "methods": methods, "retrains": retrains, "seconds": round(time.perf_counter() - t0, 1)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--calib-hold", type=int, default=14, help="frames per basic action at the start")
    ap.add_argument("--n-mixed", type=int, default=30, help="labelled mixed-expression frames after them")
    ap.add_argument("--n-test", type=int, default=600, help="free-acting frames solved")
    ap.add_argument("--n-effort", type=int, default=120, help="frames of the labelling-effort simulation")
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--work", default=None, help="keep the video and projects here (default: a temporary folder)")
    ap.add_argument("--fitter", choices=("fast", "accurate"), default="accurate",
                    help="fitter of part (a) (``animate --fitter``); measured on the defaults: fast 0.097, "
                         "accurate 0.051 with the project database (the fast fitter loses closing eyelids)")
    ap.add_argument("--max-iters", type=int, default=20)
    ap.add_argument("--skip-effort", action="store_true")
    a = ap.parse_args(argv)

    from animator.rig.head import default_head

    t_start = time.perf_counter()
    base = default_head(progress=lambda d, t, m: _log(f"[head {d}/{t}] {m}"))
    perf = performer_head(base)
    rng = np.random.default_rng(a.seed)
    B, tags, n_labelled = weight_curves(rng, a.calib_hold, a.n_mixed, a.n_test)
    poses = head_pose(len(B), still=len(ACTIONS) * a.calib_hold, ramp=a.n_mixed)
    tmp = None
    if a.work is None:
        tmp = tempfile.TemporaryDirectory(prefix="aam-performer-")
        work = tmp.name
    else:
        work = a.work
        os.makedirs(work, exist_ok=True)
    try:
        video = os.path.join(work, "performer.avi")
        t0 = time.perf_counter()
        truth = render_video(perf, B, poses, video, a.width, a.height)
        t_render = time.perf_counter() - t0
        _log(f"rendered {len(B)} frames in {t_render:.1f} s")
        train_params = {"features": "igo", "scales": (0.5, 1.0), "n_shape": (6, 14), "n_appearance": (40, 90),
                        "diagonal": 150.0}
        fit_settings = {"fitter": a.fitter, "max_iters": a.max_iters}
        ra = part_a(video, truth, B, tags, n_labelled, work, train_params, base, fit_settings)
        _log("part a: " + json.dumps(ra))
        out = {"benchmark": "performer", "n_frames": len(B), "frame_size": [a.width, a.height],
               "performer": {"rig": "default head, identity morph + own expression style", "style": STYLE},
               "solving_rig": base.name, "render_s": round(t_render, 1), "fit_settings": fit_settings,
               "train_params": {k: list(v) if isinstance(v, tuple) else v for k, v in train_params.items()}}
        out.update({k: v for k, v in ra.items()})
        if ra.get("mae_project_db") is not None:
            out["project_db_reduction"] = 1.0 - ra["mae_project_db"] / ra["mae_rig_db"]
            out["target_met_weights"] = bool(out["project_db_reduction"] >= 0.30 and ra["mae_project_db"] <= 0.08)
        if not a.skip_effort:
            n_eff = min(a.n_effort, len(B))
            rt = part_b(video, truth, n_eff, work, "tracking")
            _log("part b tracking: " + json.dumps(rt))
            rd = part_b(video, truth, n_eff, work, "detection")
            _log("part b detection: " + json.dumps(rd))
            out.update({"n_effort_frames": n_eff, "dragged_fraction_tracking": rt["dragged_fraction"],
                        "dragged_fraction_detection": rd["dragged_fraction"],
                        "effort_tracking": rt, "effort_detection": rd})
            out["effort_ratio"] = rd["dragged_fraction"] / max(rt["dragged_fraction"], 1e-9)
            out["target_met_effort"] = bool(out["effort_ratio"] >= 2.0)
        out["wall_s"] = round(time.perf_counter() - t_start, 1)
        out["cpu_count"] = os.cpu_count()
        out["load_average_1min"] = round(os.getloadavg()[0], 2)
    finally:
        if tmp is not None:
            tmp.cleanup()
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
