"""Landmark error metrics in the 300-W conventions: the one home of NME, AUC, failure rate and CED.

* :func:`nme` - mean point-to-point error divided by the distance between the template's
  normalising points (outer eye corners: iBUG points 37 and 46, 1-based);
* :func:`bbox_nme` - the same divided by the ground truth's bounding-box size (mean of width and
  height, as menpofit's ``bb_avg_edge_length`` error);
* :func:`errors_of` - per-image NME of a list of predictions, ``None`` for a missed face;
* :func:`ced_curve`, :func:`auc`, :func:`failure_rate` - cumulative error distribution, its area up
  to a threshold (normalised to [0, 1]) and the fraction of images whose error exceeds it;
* :func:`summary` - the figures a report or benchmark row shows;
* :func:`expression_offsets` - how far a fit's brow heights, mouth width and eye distance are
  from the ground truth's, once aligned to it (what the basic-action weights read).

**A missed face is a failure, everywhere.** A per-image error that is NaN or infinite (no face
found, a fit that diverged, a prediction with non-finite coordinates) counts as an error above
every threshold: it is in the denominator of the CED, adds nothing to the AUC and counts towards
the failure rate. Nothing is dropped silently: :func:`summary` reports ``n_missed``, and only its
``nme_mean`` / ``nme_median`` (which cannot average an infinity) and the ``*_found`` figures are
over the found faces.

This file imports numpy only and nothing from the package (:func:`expression_offsets` imports
:mod:`aam.procrustes` when called), so the peer benchmarks' virtual environments (numpy 1.x, no
``aam`` installed) load it by path::

    spec = importlib.util.spec_from_file_location("aam_metrics", ".../aam/metrics.py")
"""

import numpy as np

#: 0-based indices of the outer eye corners in iBUG-68 (points 37 and 46, 1-based): the default
#: normalising pair of :func:`nme` for 68-point shapes.
IBUG68_OUTER_EYES = (36, 45)


def _pair(pred, gt):
    p = np.asarray(pred, dtype=np.float64)
    g = np.asarray(gt, dtype=np.float64)
    if p.shape != g.shape or p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"shapes must both be (N, 2), got {p.shape} and {g.shape}")
    return p, g


def _mean_error(p, g):
    """Mean point error over the labelled ground-truth points; NaN when a prediction there is not finite."""
    labelled = np.all(np.isfinite(g), axis=1)
    if not labelled.any():
        raise ValueError("the ground truth has no labelled point")
    e = np.linalg.norm(p[labelled] - g[labelled], axis=1)
    return float(np.mean(e)) if np.all(np.isfinite(e)) else float("nan")


def _normalising_pair(template, n):
    if template is None:
        if n != 68:
            raise ValueError(f"nme needs a template (or a pair of point indices) for {n}-point shapes")
        return IBUG68_OUTER_EYES
    if isinstance(template, (tuple, list)):
        return int(template[0]), int(template[1])
    return template.normalising


def point_errors(pred, gt):
    """Per-point Euclidean errors in pixels (NaN where either point is NaN)."""
    p, g = _pair(pred, gt)
    return np.linalg.norm(p - g, axis=1)


def nme(pred, gt, template=None):
    """Mean point error normalised by the ground truth's normalising distance.

    Parameters
    ----------
    pred, gt : (N, 2) arrays
        Points where the ground truth is NaN (not labelled) are left out.
    template : aam.templates.Template or (int, int), optional
        Supplies the two normalising points; default the iBUG-68 outer eye corners (68-point
        shapes only).

    Returns
    -------
    float
        NaN when the prediction has a non-finite coordinate at a labelled point (a miss).

    Raises
    ------
    ValueError
        Shapes of different sizes, or the ground truth's normalising points coincide.

    Examples
    --------
    >>> gt = np.zeros((68, 2)); gt[:, 0] = np.linspace(0, 150, 68); gt[45, 0] = gt[36, 0] + 100
    >>> round(nme(gt + [3.0, 4.0], gt), 3)   # 5 px error, 100 px eye distance
    0.05
    """
    p, g = _pair(pred, gt)
    i, j = _normalising_pair(template, len(g))
    d = np.linalg.norm(g[i] - g[j])
    if not d > 0:
        raise ValueError("the ground truth's normalising points coincide")
    return float(_mean_error(p, g) / d)


def bbox_nme(pred, gt):
    """Mean point error normalised by the mean of the ground truth's bounding-box width and height."""
    p, g = _pair(pred, gt)
    wh = np.nanmax(g, axis=0) - np.nanmin(g, axis=0)
    d = wh.mean()
    if not d > 0:
        raise ValueError("the ground truth has an empty bounding box")
    return float(_mean_error(p, g) / d)


#: What :func:`expression_offsets` compares, each from template groups: a brow's height above its
#: eye, the mouth's width along the eye line, and the distance of the normalising points (the outer
#: eye corners for iBUG-68).
EXPRESSION_DISTANCES = ("right_brow_height", "left_brow_height", "mouth_width", "normalising_distance")


def _expression_distances(shape, template, across):
    """:data:`EXPRESSION_DISTANCES` of one shape (pixels); ``across`` is the unit vector of the eye
    line, its perpendicular (image y points down) is up."""
    up = np.array([across[1], -across[0]])
    g = template.groups

    def height(brow, eye):
        return float((shape[list(g[brow])].mean(axis=0) - shape[list(g[eye])].mean(axis=0)) @ up)

    i, j = template.normalising
    mouth = shape[list(g["mouth"])] @ across
    return np.array([height("right_brow", "right_eye"), height("left_brow", "left_eye"),
                     float(mouth.max() - mouth.min()), float(np.linalg.norm(shape[i] - shape[j]))])


def expression_offsets(pred, gt, template):
    """Signed offsets of a fit's brow heights, mouth width and eye distance from the ground truth's.

    What the basic-action weights read from the landmarks, beyond the NME: a brow placed higher
    than the annotation reads as raised, a narrower mouth as a weaker smile. The fit is first
    aligned to the ground truth by a similarity over all its points, as a weight solve removes one,
    so an offset is where a feature sits against the rest of the face.

    Parameters
    ----------
    pred, gt : (N, 2) arrays
    template : aam.templates.Template
        With the groups ``right_brow``, ``left_brow``, ``right_eye``, ``left_eye`` and ``mouth``.

    Returns
    -------
    (4,) ndarray
        For each of :data:`EXPRESSION_DISTANCES`, the aligned fit's minus the ground truth's (both
        along the ground truth's eye line and its perpendicular), divided by the ground truth's
        normalising distance; positive: brow higher, mouth wider, eyes further apart.

    Notes
    -----
    Uses :mod:`aam.procrustes` (imported here, so the rest of this file still loads by path
    with numpy alone).
    """
    from aam.procrustes import apply_affine, similarity_matrix

    p, g = _pair(pred, gt)
    needed = ("right_brow", "left_brow", "right_eye", "left_eye", "mouth")
    missing = [k for k in needed if k not in template.groups]
    if missing:
        raise ValueError(f"template {template.name!r} has no group {', '.join(missing)}")
    i, j = template.normalising
    d = float(np.linalg.norm(g[j] - g[i]))
    if not d > 0:
        raise ValueError("the ground truth's normalising points coincide")
    across = (g[j] - g[i]) / d
    aligned = apply_affine(similarity_matrix(p, g), p)
    return (_expression_distances(aligned, template, across) - _expression_distances(g, template, across)) / d


def errors_of(preds, gts, template=None):
    """Per-image :func:`nme` of predicted shapes; a ``None`` prediction (a missed face) gives NaN."""
    return [float("nan") if p is None else nme(p, g, template) for p, g in zip(preds, gts)]


def _errors(errors):
    """1-D float64 errors with every miss (NaN, +-inf) as +inf, i.e. above every threshold."""
    e = np.asarray(errors, dtype=np.float64).ravel()
    return np.where(np.isfinite(e), e, np.inf)


def ced_curve(errors, max_error=0.08, n_bins=161):
    """Cumulative error distribution.

    Returns
    -------
    thresholds : (n_bins,) ndarray
        Evenly spaced on ``[0, max_error]``.
    fraction : (n_bins,) ndarray
        Fraction of *all* images (misses included, never below a threshold) with error <= threshold.
    """
    e = np.sort(_errors(errors))
    t = np.linspace(0.0, max_error, n_bins)
    return t, np.searchsorted(e, t, side="right") / max(len(e), 1)


def auc(errors, max_error=0.08):
    """Area under the CED curve on ``[0, max_error]``, divided by ``max_error`` (1 = all errors zero).

    The exact integral of the CED step curve, ``mean(max(0, 1 - e / max_error))``; a miss adds 0.
    NaN for no images.
    """
    e = _errors(errors)
    if e.size == 0:
        return float("nan")
    return float(np.mean(np.clip(1.0 - e / max_error, 0.0, 1.0)))


def failure_rate(errors, threshold=0.08):
    """Fraction of images whose error exceeds ``threshold`` (a miss is a failure); NaN for no images."""
    e = _errors(errors)
    return float(np.mean(e > threshold)) if e.size else float("nan")


def summary(errors, threshold=0.08, *, fit_ms=None, fit_cpu_ms=None):
    """The usual figures of a set of per-image errors, as a JSON-ready dict.

    Parameters
    ----------
    errors : sequence of float
        Per-image errors; NaN or inf for a missed face.
    threshold : float
        For the AUC and the failure rate.
    fit_ms, fit_cpu_ms : sequence of float, optional
        Per-image wall-clock and process-CPU milliseconds; their median and mean are added
        (over the finite entries).

    Returns
    -------
    dict
        ``n``, ``n_missed``, ``nme_mean`` and ``nme_median`` (over the found faces),
        ``auc_<threshold>`` and ``failure_rate_<threshold>`` (misses count as failures); when
        faces were missed, also ``auc_<threshold>_found`` and ``failure_rate_<threshold>_found``
        over the found ones only (how dlib's reference figures are usually quoted).
    """
    raw = np.asarray(errors, dtype=np.float64).ravel()
    found = raw[np.isfinite(raw)]
    row = {
        "n": int(raw.size),
        "n_missed": int(raw.size - found.size),
        "nme_mean": float(np.mean(found)) if found.size else float("nan"),
        "nme_median": float(np.median(found)) if found.size else float("nan"),
        f"auc_{threshold:g}": auc(raw, threshold),
        f"failure_rate_{threshold:g}": failure_rate(raw, threshold),
    }
    if found.size != raw.size:
        row[f"auc_{threshold:g}_found"] = auc(found, threshold)
        row[f"failure_rate_{threshold:g}_found"] = failure_rate(found, threshold)
    for name, vals in (("fit_ms", fit_ms), ("fit_cpu_ms", fit_cpu_ms)):
        if vals is not None:
            ms = np.asarray(vals, dtype=np.float64).ravel()
            ms = ms[np.isfinite(ms)]
            row[f"{name}_median"] = float(np.median(ms)) if ms.size else float("nan")
            row[f"{name}_mean"] = float(np.mean(ms)) if ms.size else float("nan")
    return row
