"""Initial placement (paper §3.2): put a template's (or a model's) mean shape on a detected face.

A detection (:class:`aam.detection.Detection`) gives a square box of side ``size`` centred on
``center``, rolled by ``roll_deg`` (counter-clockwise as seen positive). In the box's own frame
(de-rolled, centred on the box centre, in units of the box side), the shape is placed as

* ``similarity``: ``p = eye_scale * r + eye_offset``
* ``affine``:     ``p = diag(affine_scale) @ r + affine_offset``

where ``r`` is the reference shape normalised so its two normalising points (outer eye corners)
are 1 apart, level, with their midpoint at the origin. The result is then rotated by the roll,
scaled by the box side and moved to the box centre.

Calibration
-----------
The constants live in ``aam/data/placement.json``, one entry per cascade. They were fitted by
:func:`fit_calibration` on the LFPW training set (``python -m aam.placement --data
../shared/datasets/lfpw/trainset --step 4``, i.e. every 4th of the 805 images: 193 of 202
matched): run the detector (default settings, priority search) on each image, keep the detection that
matches the annotation (centre within 0.6 outer-eye distances of the inner points' mean), express
the annotated 68 points in that detection's de-rolled, box-normalised frame, and fit ``eye_scale``
and ``eye_offset`` (and the per-axis ``affine_scale``/``affine_offset``) per image by least
squares from the iBUG-68 template's mean shape; the stored value is the median over images (robust
to the odd bad detection). The detector's own roll is used for de-rolling, so its small errors
are part of what the constants absorb.
"""

import json
import os
from importlib import resources

import numpy as np

from .atomic import atomic_write_json
from .detection import Detection, RotationInvariantDetector, rotation_matrix, roll_from_points
from .errors import ModelError, TemplateError
from .templates import template_for_point_count

#: Used when no calibration is stored for a cascade (rounded values of the alt2 fit).
DEFAULT_CALIBRATION = {"eye_scale": 0.498, "eye_offset": [-0.004, -0.106],
                       "affine_scale": [0.502, 0.495], "affine_offset": [-0.004, -0.106]}

_CACHE = {}


def load_calibration(cascade="haarcascade_frontalface_alt2.xml"):
    """Calibration constants for ``cascade`` (a dict, see the module docstring)."""
    name = os.path.basename(cascade)
    if name not in _CACHE:
        try:
            data = json.loads(resources.files("aam").joinpath("data", "placement.json").read_text())
        except (FileNotFoundError, OSError, ValueError):
            data = {}
        entry = data.get("cascades", {}).get(name)
        _CACHE[name] = dict(entry["constants"]) if entry else dict(DEFAULT_CALIBRATION)
    return dict(_CACHE[name])


def _template(template, n):
    if template is None:
        template = template_for_point_count(n)
        if template is None:
            raise TemplateError(f"no built-in template has {n} points; pass the template")
    return template


def _eye_points(shape, template):
    i, j = template.normalising
    a, b = shape[i], shape[j]
    # the first normalising point is the subject's right (image left) for the built-in templates;
    # order them by the template, not by x, so an upside-down shape keeps its roll
    return a, b


def normalise_reference(reference_shape, template):
    """Reference shape with the normalising points 1 apart, level, midpoint at the origin."""
    r = np.asarray(reference_shape, dtype=np.float64)
    a, b = _eye_points(r, template)
    d = float(np.linalg.norm(b - a))
    if not np.isfinite(d) or d <= 1e-12:
        raise TemplateError("reference shape has coincident normalising points (outer eye corners)")
    roll = roll_from_points(a, b)
    R = rotation_matrix(roll)
    # remove the reference's own roll: rotate by -roll (R is orthonormal, so R.T undoes it)
    return ((r - 0.5 * (a + b)) @ R) / d


def place_shape(reference_shape, detection, template=None, transform="similarity", calibration=None):
    """Put a reference shape (template mean or a model's) on a detection, including its roll.

    Parameters
    ----------
    reference_shape : (N, 2) array_like
        Any similarity copy of the shape to place (e.g. ``template.mean_shape`` or
        ``model.reference_shape``); only its form matters.
    detection : Detection
        Anything with ``center``, ``size`` and ``roll_deg``.
    template : Template, optional
        Names the normalising points; default by point count.
    transform : {"similarity", "affine"}
        ``affine`` scales the box frame's x and y separately (calibrated per axis).
    calibration : dict, optional
        Constants to use instead of the stored ones.

    Returns
    -------
    (N, 2) float64
        The placed shape in image pixels.
    """
    r = np.asarray(reference_shape, dtype=np.float64)
    if r.ndim != 2 or r.shape[1] != 2 or len(r) < 2:
        raise TemplateError(f"reference shape must be (N, 2), got {r.shape}")
    template = _template(template, len(r))
    template.check_shape(r, "reference shape")
    cal = calibration or load_calibration(getattr(detection, "cascade", None) or "haarcascade_frontalface_alt2.xml")
    size = float(detection.size)
    if not (np.isfinite(size) and size > 0):
        raise ModelError(f"detection size must be positive, got {size}")
    rn = normalise_reference(r, template)
    if transform == "similarity":
        p = cal["eye_scale"] * rn + np.asarray(cal["eye_offset"])
    elif transform == "affine":
        p = rn * np.asarray(cal["affine_scale"]) + np.asarray(cal["affine_offset"])
    else:
        raise ModelError(f"transform must be 'similarity' or 'affine', got {transform!r}")
    R = rotation_matrix(float(detection.roll_deg))
    return (p * size) @ R.T + np.asarray(detection.center, dtype=np.float64)


#: box scalings :func:`fit_from_detection` tries where accuracy matters more than speed: a
#: Haar box often hugs the inner face, and a fit that starts 15-25 % too small settles short
#: (on posed renders, mean weight error 0.126 from one start, 0.051 from these four)
MULTI_START_SCALES = (0.95, 1.1, 1.25, 1.4)


def fit_from_detection(model, image, detection, template=None, calibration=None, box_scales=(1.0,),
                       transform="similarity", **fit_kwargs):
    """Fit ``model`` from its reference shape placed on ``detection``, at one or more box scales.

    Parameters
    ----------
    model : aam.model.AAM
    image : array
        What :meth:`AAM.fit <aam.model.AAM.fit>` accepts.
    detection : Detection
    template, calibration, transform
        As for :func:`place_shape` (``template`` defaults to the model's).
    box_scales : sequence of float
        The box side is multiplied by each in turn; the fit with the lowest final cost (the
        fitter's appearance residual) is kept. ``(1.0,)``: one start; :data:`MULTI_START_SCALES`
        for better accuracy at a few times the cost.
    **fit_kwargs
        ``fitter``, ``max_iters``, ``tol`` of :meth:`AAM.fit`.

    Returns
    -------
    aam.fitting.FitResult
        With ``initial_shape`` the start it came from.
    """
    import dataclasses

    template = template if template is not None else model.template
    scales = [float(s) for s in box_scales]
    if not scales or not all(np.isfinite(s) and s > 0 for s in scales):
        raise ModelError(f"box scales must be positive numbers, got {box_scales!r}")
    fit_kwargs["record_costs"] = fit_kwargs.get("record_costs", True) or len(scales) > 1
    best = None
    for scale in scales:
        if scale == 1.0:
            box = detection
        elif dataclasses.is_dataclass(detection):
            box = dataclasses.replace(detection, size=detection.size * scale)
        else:
            box = Detection(tuple(detection.center), float(detection.size) * scale, float(detection.roll_deg))
        init = place_shape(model.reference_shape, box, template, transform=transform, calibration=calibration)
        fit = model.fit(image, init, **fit_kwargs)
        if best is None or (np.isfinite(fit.final_cost) and not fit.final_cost >= best.final_cost):
            best = fit
    return best


def shape_to_detection(shape, template=None, calibration=None):
    """The detection a shape corresponds to (inverse of the similarity :func:`place_shape`).

    Roll comes from the line through the normalising points (outer eye corners), size and centre
    from their distance and midpoint through the calibration. Used by tracking from the last
    fitted shape.
    """
    s = np.asarray(shape, dtype=np.float64)
    template = _template(template, len(s))
    s = template.check_shape(s, "shape")
    cal = calibration or load_calibration()
    a, b = _eye_points(s, template)
    d = float(np.linalg.norm(b - a))
    if d <= 1e-9:
        raise TemplateError("shape has coincident normalising points (outer eye corners)")
    roll = roll_from_points(a, b)
    size = d / cal["eye_scale"]
    R = rotation_matrix(roll)
    # the eye midpoint sits at eye_offset * size from the box centre, in the face frame
    center = 0.5 * (a + b) - (np.asarray(cal["eye_offset"]) * size) @ R.T
    return Detection(center=(float(center[0]), float(center[1])), size=size, roll_deg=roll,
                     neighbours=0, score=0.0, bin_deg=roll, source="shape")


def match_detection(faces, shape, template, max_dist=0.6):
    """The face among ``faces`` matching an annotated ``shape`` (centre within ``max_dist``
    normalising distances of the mean of the inner points), or ``None``."""
    s = np.asarray(shape, dtype=np.float64)
    d = template.normalising_distance(s)
    inner = s[17:].mean(0) if template.n_points == 68 else s.mean(0)
    best, best_d = None, max_dist * d
    for f in faces:
        dist = float(np.linalg.norm(np.asarray(f.center) - inner))
        if dist < best_d and 1.0 < f.size / d < 4.0:
            best, best_d = f, dist
    return best


def fit_calibration(items, detector=None, template=None, progress=None, max_images=None, step=1):
    """Fit the placement constants from annotated images (see the module docstring).

    Parameters
    ----------
    items : list
        :class:`aam.dataset.LabelledImage` objects (anything with ``.load() -> (image, shape)``), or
        ``(image, shape)`` pairs where the image is an array or a file path.
    detector : RotationInvariantDetector, optional
    template : Template, optional
        Default by point count of the first annotation.
    progress : callable, optional
        ``progress(done, total, message)``.

    Returns
    -------
    dict
        ``{"constants": {...}, "n_images": used, "n_tried": tried, "spread": {...}}``.
    """
    detector = detector or RotationInvariantDetector()
    items = list(items)[::max(1, int(step))]
    items = items[:max_images] if max_images else items
    per = []
    for k, it in enumerate(items):
        image, shape = it.load() if hasattr(it, "load") else it
        if not hasattr(image, "shape"):
            from .imageio import load_image

            image = load_image(image)
        tpl = _template(template, len(shape))
        ref = normalise_reference(tpl.mean_shape, tpl)
        faces = detector.detect(image, stop_at_first=True)
        f = match_detection(faces, shape, tpl)
        if f is not None:
            R = rotation_matrix(f.roll_deg)
            g = ((shape - np.asarray(f.center)) @ R) / f.size  # annotation in the box frame
            rc = ref - ref.mean(0)
            gc = g - g.mean(0)
            k_sim = float(np.sum(rc * gc) / np.sum(rc * rc))
            t_sim = g.mean(0) - k_sim * ref.mean(0)
            k_aff = np.sum(rc * gc, axis=0) / np.sum(rc * rc, axis=0)
            t_aff = g.mean(0) - k_aff * ref.mean(0)
            per.append(np.concatenate([[k_sim], t_sim, k_aff, t_aff]))
        if progress is not None:
            progress(k + 1, len(items), f"calibrating placement: {len(per)} faces matched")
    if len(per) < 3:
        raise ModelError(f"only {len(per)} of {len(items)} images gave a matching detection; cannot calibrate")
    P = np.array(per)
    med = np.median(P, axis=0)
    mad = np.median(np.abs(P - med), axis=0)
    r6 = lambda v: float(round(float(v), 6))  # noqa: E731
    return {"constants": {"eye_scale": r6(med[0]), "eye_offset": [r6(med[1]), r6(med[2])],
                          "affine_scale": [r6(med[3]), r6(med[4])], "affine_offset": [r6(med[5]), r6(med[6])]},
            "n_images": int(len(P)), "n_tried": int(len(items)),
            "spread_mad": {"eye_scale": r6(mad[0]), "eye_offset": [r6(mad[1]), r6(mad[2])]}}


def main(argv=None):
    """Refit the calibration and write ``aam/data/placement.json`` (or ``--out``)."""
    import argparse
    import sys

    from .dataset import find_labelled_images

    ap = argparse.ArgumentParser(prog="python -m aam.placement", description=main.__doc__)
    ap.add_argument("--data", required=True, help="annotated image folder (LFPW trainset)")
    ap.add_argument("--max-images", type=int, default=None)
    ap.add_argument("--step", type=int, default=1, help="use every STEP-th image")
    ap.add_argument("--cascade", default="haarcascade_frontalface_alt2.xml")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "data", "placement.json"))
    a = ap.parse_args(argv)
    det = RotationInvariantDetector(cascade=a.cascade)

    def bar(done, total, msg):
        if done % 20 == 0 or done == total:
            print(f"{done}/{total} {msg}", file=sys.stderr)

    res = fit_calibration(find_labelled_images(a.data), det, progress=bar, max_images=a.max_images, step=a.step)
    try:
        with open(a.out) as f:
            data = json.load(f)
    except (FileNotFoundError, ValueError):
        data = {}
    data.setdefault("format", "aam-workbench placement calibration 1")
    data["how"] = ("fit_calibration(): detector on LFPW trainset images, matched detection, annotation in the "
                   "de-rolled box frame (units of box side), per-image least squares from the template mean "
                   "shape normalised by its outer-eye corners, median over images")
    data.setdefault("cascades", {})[os.path.basename(a.cascade)] = {
        **res, "data": os.path.basename(os.path.normpath(a.data)),
        "detector": {"bin_step_deg": det.bin_step_deg, "min_size": det.min_size, "work_side": det.work_side}}
    atomic_write_json(a.out, data)
    print(json.dumps(res))


if __name__ == "__main__":
    main()
