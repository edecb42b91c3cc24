"""Does the head read as a face to a detector trained on photos? ``python -m benchmarks.realism``.

The default head (:func:`animator.rig.head.default_head`) is rendered ``--n`` times at 640x480
with random actions (each of the six on with probability 1/2, weight uniform in [0, 1]), poses
(yaw uniform in +-25 degrees, pitch and roll in +-10), key lights (azimuth +-70, elevation -10 to
50 degrees, intensity 0.9-1.4), face sizes (eyes-to-chin 130-220 px), positions and textured
backgrounds (:func:`benchmarks.live.make_background`, a new seed each), in two looks with the same
parameters:

* ``before``: the classic look (``HeadRenderer.look = "classic"``: one skin colour, the part
  colours of :func:`animator.render.renderer.part_colors`, constant ambient, no shadow, no tone
  curve) -- what the renderer drew before the realistic materials;
* ``after``: the realistic look (:func:`animator.render.materials.head_materials`, shadow map,
  SH ambient, filmic tone curve, the ``--quality`` preset, default ``high``).

Both use 4x MSAA; the head is composited over the background with its exact coverage (two
renders, over black and over white). dlib's HOG frontal face detector (upsampled once) and its
68-point predictor (``shape_predictor_68_face_landmarks.dat`` from face-recognition-models) run
in their own venv (:mod:`benchmarks.peers`, ``_dlib_realism_worker.py``). A face counts as
detected when a detection's centre lies inside the box of the exact landmarks; NME is dlib's
mean point error over the detected faces, normalised by the exact outer-eye-corner distance
(:func:`aam.metrics.nme`).

The exact landmarks follow the 300-W annotation convention dlib was trained on
(:func:`animator.rig.contour_landmarks.contour_landmark_points`): the landmark vertices
projected with the render's camera (:meth:`HeadRenderer.project_points`), except the jaw points
0-16, which lie on the face's visible outline for that pose (on the far side of a turned head
the fixed jaw vertices would sit inside the face), up to the ear's root at the ear's height
(the ``ears`` mask of :func:`animator.render.materials.head_region_masks`), spaced equally along
it from each end to the chin as the annotators space them. ``--fixed-jaw`` scores against the
fixed vertices instead, for comparison.

The key light's distribution (``lights`` in the JSON) is the same for both looks: a directional
light from azimuth +-70 degrees and elevation -10 to 50 degrees of the camera axis, intensity
0.9-1.4 times the renderer's default; the realistic look adds its default SH environment
(:func:`animator.render.lighting.studio_environment`), the classic look its constant ambient.

Prints one JSON line last: ``detect_rate``, ``dlib_nme_mean`` (after), ``detect_rate_before``,
``dlib_nme_mean_before``, medians, 95 % bootstrap intervals of the means (``dlib_nme_mean_ci95``), per-group mean errors (``nme_by_group``: jaw, brows, nose,
eyes, mouth), the same split by scene kind (``nme_by_scene_kind``: scenes without a strongly
opened mouth or closed eye against the others, and by |yaw|, :func:`nme_by_scene_kind`), dlib's systematic offsets and spreads per group in the face's frame for the
realistic look (``offsets_by_group``, :func:`face_frame_offsets`), timings, load average. ``--save-dir`` keeps the renders and dlib's points.
``--factors N`` adds ``by_factor`` (:func:`by_factor`): N renders of the neutral head, of each
action alone and of a 20 degree turn, so the mix's error can be told apart by cause.
``--box-check PHOTOS`` adds ``box_check`` (:func:`box_check`): the realistic renders' NME when
dlib's predictor starts from the box its detector draws on real labelled photos, which tells the
detector's box apart from the predictor's landmarks.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time

import numpy as np

WIDTH, HEIGHT = 640, 480
#: the key light's distribution, the same for both looks (reported in the JSON)
KEY_LIGHT = {"azimuth_deg": (-70.0, 70.0), "elevation_deg": (-10.0, 50.0), "gain": (0.9, 1.4)}


def random_scenes(n, seed=0, max_yaw=25.0):
    """``n`` dicts of render parameters (see the module docstring)."""
    rng = np.random.default_rng(seed)
    scenes = []
    for k in range(n):
        w = rng.uniform(0, 1, 6) * (rng.uniform(size=6) < 0.5)
        az, el = np.radians(rng.uniform(*KEY_LIGHT["azimuth_deg"])), np.radians(rng.uniform(*KEY_LIGHT["elevation_deg"]))
        scenes.append({
            "weights": w, "yaw": rng.uniform(-max_yaw, max_yaw), "pitch": rng.uniform(-10, 10),
            "roll": rng.uniform(-10, 10),
            "light_dir": np.array([np.sin(az) * np.cos(el), np.sin(el), np.cos(az) * np.cos(el)]),
            "light_gain": rng.uniform(*KEY_LIGHT["gain"]), "face_px": rng.uniform(130, 220),
            "dx": rng.uniform(-60, 60), "dy": rng.uniform(-30, 30), "background_seed": 1000 + seed * 7919 + k,
        })
    return scenes


class LookRenderer:
    """One look (``"classic"`` or ``"realistic"``) of the default head, composited over backgrounds."""

    def __init__(self, head, look, quality="high", samples=4, contour_jaw=True):
        from animator.render.materials import head_materials
        from animator.render.materials import head_region_masks
        from animator.render.renderer import HeadRenderer, part_colors
        from animator.rig.contour_landmarks import jaw_contour_bands

        self.head = head
        self.r = HeadRenderer(width=WIDTH, height=HEIGHT, samples=samples)
        self.r.look = look
        self.r.set_quality(quality)
        colors = part_colors(head.parts, head.part_names)
        materials = head_materials(head) if look == "realistic" else None
        self.r.set_mesh(head.vertices, head.faces, uvs=head.uvs, colors=colors, materials=materials)
        self.base_light = np.array(self.r.light_color, dtype=float)
        p = self.r.project_points(head.landmark_points())
        self.px_per_zoom = float(p[8, 1] - p[36:48, 1].mean())
        self.bands = jaw_contour_bands(head, ears=head_region_masks(head).get("ears")) if contour_jaw else None

    def render(self, scene, background):
        """``(image (H, W, 3) uint8, landmarks (68, 2))`` of one scene over ``background``."""
        from animator.render.renderer import over_background, shifted
        r, s = self.r, scene
        r.update_vertices(self.head.blend(s["weights"]))
        r.light_color = self.base_light * s["light_gain"]
        zoom = s["face_px"] / self.px_per_zoom
        kw = dict(yaw=s["yaw"], pitch=s["pitch"], roll=s["roll"], zoom=zoom, light_dir=s["light_dir"])
        colour, coverage = r.render_layer(**kw)
        # move the head (not the background) by (dx, dy); what comes in at the border is background
        # (a roll would wrap a neck cut by the frame's bottom round to its top)
        dx, dy = int(round(s["dx"])), int(round(s["dy"]))
        img = over_background(shifted(colour, dy, dx, 0.0), shifted(coverage, dy, dx, 0.0), background)
        return img, self.landmarks(s) + [dx, dy]

    def landmarks(self, scene):
        """``(68, 2)`` exact landmarks of a scene in the render (before the (dx, dy) shift)."""
        from animator.rig.contour_landmarks import contour_landmark_points
        s = scene
        zoom = s["face_px"] / self.px_per_zoom

        def project(p):
            return self.r.project_points(p, yaw=s["yaw"], pitch=s["pitch"], roll=s["roll"], zoom=zoom)
        if self.bands is None:
            return project(self.head.landmark_points(s["weights"]))
        return project(contour_landmark_points(self.head, project, weights=s["weights"], bands=self.bands))

    def release(self):
        self.r.release()


def run_dlib(items, tmp, timeout=1800, start_boxes=None):
    """dlib HOG + predictor on ``items`` (image path, gt) in the peer venv; the worker's results.

    ``start_boxes`` (one [left, top, right, bottom] per item) also runs the predictor in those
    boxes (each result's ``points_in_start_box``)."""
    from benchmarks.peers import ensure_venv, run_in_venv
    from benchmarks.vs_menpofit import DLIB_REQS, VENV_NAMES

    py = ensure_venv(VENV_NAMES["dlib"], DLIB_REQS)
    task = os.path.join(tmp, "task.json")
    out = os.path.join(tmp, "result.json")
    boxes = [None] * len(items) if start_boxes is None else [list(map(float, b)) for b in start_boxes]
    with open(task, "w") as f:
        json.dump({"images": [{"image": p, "gt": np.asarray(g).tolist(), "start_box": b}
                              for (p, g), b in zip(items, boxes)]}, f)
    worker = os.path.join(os.path.dirname(os.path.abspath(__file__)), "_dlib_realism_worker.py")
    run_in_venv(py, worker, ["--task", task, "--out", out], timeout=timeout)
    with open(out) as f:
        return json.load(f)


#: iBUG-68 point groups (0-based) for the per-group errors
GROUPS = {"jaw": range(0, 17), "brows": range(17, 27), "nose": range(27, 36), "eyes": range(36, 48),
          "mouth": range(48, 68)}


def score(results, truths):
    """``(detect_rate, nme list over detected faces, per-group mean normalised errors)``."""
    from aam.metrics import nme
    errs, groups = [], {g: [] for g in GROUPS}
    for r, g in zip(results, truths):
        if not r["detected"]:
            continue
        p, g = np.asarray(r["points"], dtype=np.float64), np.asarray(g, dtype=np.float64)
        errs.append(nme(p, g))
        d = np.linalg.norm(g[36] - g[45])
        e = np.linalg.norm(p - g, axis=1) / d
        for name, idx in GROUPS.items():
            groups[name].append(float(e[list(idx)].mean()))
    by_group = {k: round(float(np.mean(v)), 4) for k, v in groups.items() if v}
    return sum(r["detected"] for r in results) / max(len(results), 1), errs, by_group


#: the actions whose strong settings (weight above STRONG) take faces past what 300-W's photos
#: show: a mouth opened wider than about 0.3 eye distances (LFPW test has one such photo of 220,
#: where dlib's NME is 0.046 against 0.028 on the others) and closed eyes
STRONG_ACTIONS = ("mouth_opened", "right_eye_closed", "left_eye_closed")
STRONG = 0.5
YAW_BINS = ((0.0, 10.0), (10.0, 18.0), (18.0, 26.0))


def mean_ci95(values, resamples=2000, seed=0):
    """95 % bootstrap interval ``[low, high]`` of the mean of ``values`` (None for fewer than two):
    80 renders leave the mean NME uncertain by 0.002-0.005 either way (the scene seeds' intervals
    on 2026-12-25), which a target near it must be read against."""
    v = np.asarray(values, dtype=np.float64)
    if len(v) < 2:
        return None
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, len(v), size=(resamples, len(v)))].mean(axis=1)
    return [round(float(x), 4) for x in np.percentile(means, [2.5, 97.5])]


def nme_by_scene_kind(results, errs, scenes):
    """dlib's mean NME over the detected faces split by what the scene asks of it.

    ``errs`` are the detected faces' NMEs in order (:func:`score`'s).

    ``mild``: no action of :data:`STRONG_ACTIONS` above :data:`STRONG`; ``strong``: the others;
    ``abs_yaw``: by |yaw| bin (degrees). Each entry is ``{"n", "nme_mean"}``: the benchmark's
    figure is their mix, so this tells the look apart from expressions and poses the detector
    was hardly trained on.
    """
    from animator.rig.actions import EXPRESSIVE_ACTIONS

    cols = [list(EXPRESSIVE_ACTIONS).index(a) for a in STRONG_ACTIONS]
    detected = [sc for r, sc in zip(results, scenes) if r["detected"]]
    rows = [(e, bool(np.max(np.asarray(sc["weights"])[cols]) > STRONG), abs(float(sc["yaw"])))
            for e, sc in zip(errs, detected)]

    def cell(sel):
        v = [e for (e, strong, yaw), keep in zip(rows, sel) if keep]
        return {"n": len(v), "nme_mean": round(float(np.mean(v)), 4) if v else None}
    out = {"mild": cell([not st for _, st, _ in rows]), "strong": cell([st for _, st, _ in rows]),
           "abs_yaw": {f"{lo:g}-{hi:g}": cell([lo <= y < hi for _, _, y in rows]) for lo, hi in YAW_BINS}}
    out["mild_abs_yaw_below_18"] = cell([(not st) and y < 18.0 for _, st, y in rows])
    return out


def face_frame(shape):
    """``(right, up, eye_distance)`` of a (68, 2) shape in image coordinates (y down): unit vectors
    along the outer eye corners 36 to 45 and perpendicular to them towards the brows, and that
    corners' distance."""
    g = np.asarray(shape, dtype=np.float64)
    right = g[45] - g[36]
    d = float(np.linalg.norm(right))
    right = right / d
    up = np.array([right[1], -right[0]])
    if (g[27] - g[57]) @ up < 0:
        up = -up
    return right, up, d


def face_frame_offsets(results, truths):
    """dlib's mean offset from the exact landmarks per group, in the face's own frame.

    Each detected face's errors are expressed along its right axis (outer eye corner 36 to 45)
    and up axis (perpendicular, towards the brows), in units of that face's eye distance; the
    per-landmark means over the faces separate a systematic offset (where the head's landmark sits
    against where dlib, trained on 300-W annotations, puts it) from the spread about it.

    Returns
    -------
    dict
        Group -> ``{"mean_offset": mean length of the per-landmark mean offsets, "right", "up":
        the group's mean offset components, "spread": mean per-landmark standard deviation (the
        length of the two axes' deviations), "residual": mean error after removing each
        landmark's mean offset}``; ``"all"`` has the same for the 68 points.
    """
    offs = []
    for r, g in zip(results, truths):
        if not r["detected"]:
            continue
        p, g = np.asarray(r["points"], dtype=np.float64), np.asarray(g, dtype=np.float64)
        right, up, d = face_frame(g)
        e = p - g
        offs.append(np.stack([e @ right, e @ up], axis=1) / d)
    if not offs:
        return {}
    o = np.array(offs)                                 # (faces, 68, 2)
    mean, sd = o.mean(axis=0), o.std(axis=0)
    out = {}
    for name, idx in list(GROUPS.items()) + [("all", range(68))]:
        i = list(idx)
        out[name] = {"mean_offset": round(float(np.linalg.norm(mean[i], axis=1).mean()), 4),
                     "right": round(float(mean[i, 0].mean()), 4), "up": round(float(mean[i, 1].mean()), 4),
                     "spread": round(float(np.linalg.norm(sd[i], axis=1).mean()), 4),
                     "residual": round(float(np.linalg.norm(o[:, i] - mean[i], axis=2).mean()), 4)}
    return out


#: one expression or pose at a time (``--factors``): the neutral head frontal, each action alone
#: at the weight given (both eyes, both brows), and the neutral head turned 20 degrees either way
FACTORS = {"neutral": ({}, 0.0), "yaw_20": ({}, 20.0), "mouth_opened_0.6": ({"mouth_opened": 0.6}, 0.0),
           "smile_0.8": ({"smile": 0.8}, 0.0),
           "eyes_closed_0.8": ({"right_eye_closed": 0.8, "left_eye_closed": 0.8}, 0.0),
           "brows_raised_0.8": ({"right_eyebrow_raised": 0.8, "left_eyebrow_raised": 0.8}, 0.0)}


def factor_scenes(n, seed, factor):
    """``n`` scenes of one :data:`FACTORS` entry: the lights, sizes, places and backgrounds of
    :func:`random_scenes` (seed ``seed + 100``), no pitch or roll, the factor's weights and yaw
    (alternating sign)."""
    from animator.rig.actions import EXPRESSIVE_ACTIONS

    weights, yaw = FACTORS[factor]
    w = np.zeros(len(EXPRESSIVE_ACTIONS))
    for name, v in weights.items():
        w[EXPRESSIVE_ACTIONS.index(name)] = v
    return [dict(s, weights=w.copy(), yaw=yaw if k % 2 else -yaw, pitch=0.0, roll=0.0)
            for k, s in enumerate(random_scenes(n, seed + 100))]


def by_factor(look, n, seed, folder, tmp):
    """dlib on ``n`` renders of each :data:`FACTORS` entry in ``look`` (a :class:`LookRenderer`):
    per factor ``{"n", "detect_rate", "nme_mean", "box_relation"}`` (:func:`box_relation`)."""
    from PIL import Image

    from benchmarks.live import make_background

    items, names = [], []
    for name in FACTORS:
        for i, s in enumerate(factor_scenes(n, seed, name)):
            img, pts = look.render(s, make_background(WIDTH, HEIGHT, seed=s["background_seed"]))
            path = os.path.join(folder, f"factor_{name}_{i:03d}.png")
            Image.fromarray(img).save(path)
            items.append((path, pts))
            names.append(name)
    res = run_dlib(items, tmp)["results"]
    out = {}
    for name in FACTORS:
        idx = [k for k, v in enumerate(names) if v == name]
        r, g = [res[k] for k in idx], [items[k][1] for k in idx]
        rate, errs, _ = score(r, g)
        rel = box_relation(r, g)
        out[name] = {"n": len(idx), "detect_rate": round(rate, 4),
                     "nme_mean": round(float(np.mean(errs)), 4) if errs else None,
                     "box_relation": None if rel is None else np.round(rel, 4).tolist()}
    return out


def box_relation(results, truths):
    """Where dlib's detector puts its box on the detected faces, in each face's own terms.

    Returns
    -------
    (3,) float64 or None
        The mean over the faces of (box centre - the landmarks' mean) / outer-eye-corner distance
        (x, y; image y down) and box width / that distance; None without a detected face.
    """
    rel = []
    for r, g in zip(results, truths):
        if not r.get("box"):
            continue
        g = np.asarray(g, dtype=np.float64)
        left, top, right, bottom = r["box"]
        d = np.linalg.norm(g[45] - g[36])
        rel.append([((left + right) / 2 - g[:, 0].mean()) / d, ((top + bottom) / 2 - g[:, 1].mean()) / d,
                    (right - left) / d])
    return np.mean(rel, axis=0) if rel else None


def box_from_relation(truth, relation):
    """The square box [left, top, right, bottom] that a face with these landmarks gets under
    ``relation`` (:func:`box_relation`'s)."""
    g = np.asarray(truth, dtype=np.float64)
    d = np.linalg.norm(g[45] - g[36])
    c = g.mean(axis=0) + np.asarray(relation[:2]) * d
    half = relation[2] * d / 2
    return [c[0] - half, c[1] - half, c[0] + half, c[1] + half]


def labelled_photos(folder):
    """``[(image path, (68, 2) annotation)]`` of a folder of labelled photos; ValueError naming the
    folder when it holds none (checked before any render)."""
    from aam.dataset import find_labelled_images

    found = find_labelled_images(folder) if os.path.isdir(folder) else []
    if not found:
        raise ValueError(f"{folder}: not a folder of labelled photos (image + .pts)")
    return [(os.path.abspath(it.image_path), np.asarray(it.load_shape(68), dtype=np.float64)) for it in found]


def box_check(photos, ph, items, results, tmp):
    """dlib's predictor on the renders from the box its detector draws on real photos.

    The detector's box on each labelled photo ``ph`` (:func:`labelled_photos` of the folder
    ``photos``), relative to the annotation (:func:`box_relation`), gives the relation a face gets
    on photos; each render's box under that relation (:func:`box_from_relation`) then starts the
    predictor, so its error no longer carries where the detector puts the box on our renders
    (their own relation, from ``results``, is reported beside it).
    """
    from aam.metrics import nme

    res_ph = run_dlib(ph, tmp)["results"]
    rel = box_relation(res_ph, [g for _, g in ph])
    if rel is None:
        raise RuntimeError(f"--box-check: dlib's detector found none of the faces in {photos}")
    boxed = run_dlib(items, tmp, start_boxes=[box_from_relation(g, rel) for _, g in items])["results"]
    errs = [nme(np.asarray(b["points_in_start_box"]), np.asarray(g)) for b, (_, g) in zip(boxed, items)]
    detected = [e for e, r in zip(errs, results) if r["detected"]]
    return {"photos": os.path.abspath(photos), "n_photos": len(ph),
            "n_photos_detected": int(sum(r["detected"] for r in res_ph)),
            "box_relation_photos": np.round(rel, 4).tolist(),
            "box_relation_renders": np.round(box_relation(results, [g for _, g in items]), 4).tolist(),
            "dlib_nme_mean_photo_box": round(float(np.mean(errs)), 4),
            "dlib_nme_mean_photo_box_detected": round(float(np.mean(detected)), 4) if detected else None}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=80, help="renders per look")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quality", default="high", help="preset of the realistic look (draft or high)")
    ap.add_argument("--save-dir", help="keep the renders (PNG) here")
    ap.add_argument("--fixed-jaw", action="store_true",
                    help="score against the fixed jaw vertices instead of the visible outline")
    ap.add_argument("--box-check", metavar="PHOTOS",
                    help="also run dlib's predictor on the realistic renders from the box its detector draws "
                         "on these labelled photos (e.g. ../shared/datasets/lfpw/testset): box_check in the JSON")
    ap.add_argument("--factors", type=int, default=0, metavar="N",
                    help="also render N scenes of each single factor (neutral, one action, a turn) in the realistic "
                         "look: by_factor in the JSON")
    args = ap.parse_args(argv)
    try:
        photos = labelled_photos(args.box_check) if args.box_check else None
    except ValueError as e:
        ap.error(f"--box-check {e}")

    from PIL import Image

    from animator.rig.head import default_head
    from benchmarks.live import make_background

    load0 = os.getloadavg()
    head = default_head()
    scenes = random_scenes(args.n, args.seed)
    tmp = tempfile.mkdtemp(prefix="aam-realism-")
    save = args.save_dir
    if save:
        os.makedirs(save, exist_ok=True)
    contour = not args.fixed_jaw
    looks = {"before": LookRenderer(head, "classic", args.quality, contour_jaw=contour),
             "after": LookRenderer(head, "realistic", args.quality, contour_jaw=contour)}
    items = {k: [] for k in looks}
    render_s = {k: 0.0 for k in looks}
    for i, s in enumerate(scenes):
        bg = make_background(WIDTH, HEIGHT, seed=s["background_seed"])
        for k, lr in looks.items():
            t0 = time.perf_counter()
            img, pts = lr.render(s, bg)
            render_s[k] += time.perf_counter() - t0
            path = os.path.join(save or tmp, f"{k}_{i:03d}.png")
            Image.fromarray(img).save(path)
            items[k].append((path, pts))
    factors = by_factor(looks["after"], args.factors, args.seed, save or tmp, tmp) if args.factors else None
    for lr in looks.values():
        lr.release()
    t0 = time.perf_counter()
    res = {k: run_dlib(items[k], tmp) for k in looks}
    dlib_s = time.perf_counter() - t0
    out = {"benchmark": "realism", "n": args.n, "seed": args.seed, "quality_after": args.quality,
           "size": [WIDTH, HEIGHT], "max_yaw_deg": 25,
           "landmarks": "jaw on the visible outline" if contour else "fixed vertices",
           "key_light": {k: list(v) for k, v in KEY_LIGHT.items()},
           "ambient": {"after": "SH of lighting.studio_environment", "before": "constant (classic look)"}}
    for k, suffix in (("after", ""), ("before", "_before")):
        rate, errs, by_group = score(res[k]["results"], [g for _, g in items[k]])
        out[f"nme_by_group{suffix}"] = by_group
        out[f"nme_by_scene_kind{suffix}"] = nme_by_scene_kind(res[k]["results"], errs, scenes)
        if k == "after":
            out["offsets_by_group"] = face_frame_offsets(res[k]["results"], [g for _, g in items[k]])
        out[f"detect_rate{suffix}"] = round(rate, 4)
        out[f"dlib_nme_mean{suffix}"] = round(float(np.mean(errs)), 4) if errs else None
        out[f"dlib_nme_median{suffix}"] = round(float(np.median(errs)), 4) if errs else None
        out[f"dlib_nme_mean_ci95{suffix}"] = mean_ci95(errs)
        out[f"render_ms{suffix}"] = round(render_s[k] * 1e3 / max(args.n, 1), 1)
    if save:
        with open(os.path.join(save, "dlib_results.json"), "w") as f:
            json.dump({k: {"results": res[k]["results"], "truth": [np.asarray(g).tolist() for _, g in items[k]]}
                       for k in looks}, f)
    if factors is not None:
        out["by_factor"] = factors
    if args.box_check:
        out["box_check"] = box_check(args.box_check, photos, items["after"], res["after"]["results"], tmp)
    out["dlib_version"] = res["after"].get("dlib_version")
    out["dlib_s"] = round(dlib_s, 1)
    out["goal"] = {"detect_rate": 0.98, "dlib_nme_mean": 0.035}
    out["goal_met"] = bool(out["detect_rate"] >= 0.98 and out["dlib_nme_mean"] is not None
                           and out["dlib_nme_mean"] <= 0.035)
    out["loadavg_before"] = [round(x, 2) for x in load0]
    out["loadavg_after"] = [round(x, 2) for x in os.getloadavg()]
    shutil.rmtree(tmp, ignore_errors=True)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
