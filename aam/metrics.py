"""Landmark error metrics in the 300-W conventions.

* :func:`nme` - mean point-to-point error divided by the distance between the template's
  normalising points (outer eye corners: iBUG points 37 and 46, 1-based);
* :func:`bbox_nme` - the same divided by the ground truth's bounding-box size (mean of width and
  height, as menpofit's ``bb_avg_edge_length`` error);
* :func:`ced_curve`, :func:`auc`, :func:`failure_rate` - cumulative error distribution, its area up to a
  threshold (normalised to [0, 1]) and the fraction of images whose error exceeds it.
"""

import numpy as np


def _pair(pred, gt):
    p = np.asarray(pred, dtype=np.float64)
    g = np.asarray(gt, dtype=np.float64)
    if p.shape != g.shape or p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"shapes must both be (N, 2), got {p.shape} and {g.shape}")
    return p, g


def point_errors(pred, gt):
    """Per-point Euclidean errors in pixels (NaN where the ground truth is NaN)."""
    p, g = _pair(pred, gt)
    return np.linalg.norm(p - g, axis=1)


def nme(pred, gt, template):
    """Mean point error normalised by the ground truth's normalising distance.

    Parameters
    ----------
    pred, gt : (N, 2) arrays
    template : aam.templates.Template or (int, int)
        Supplies the two normalising points.

    Examples
    --------
    >>> from aam.templates import IBUG68
    >>> gt = IBUG68.mean_shape * 100
    >>> round(nme(gt + [3.0, 4.0], gt, IBUG68), 3)   # 5 px error, 100 px eye distance
    0.05
    """
    i, j = template if isinstance(template, tuple) else template.normalising
    p, g = _pair(pred, gt)
    d = np.linalg.norm(g[i] - g[j])
    if not d > 0:
        raise ValueError("the ground truth's normalising points coincide")
    return float(np.nanmean(np.linalg.norm(p - g, axis=1)) / d)


def bbox_nme(pred, gt):
    """Mean point error normalised by the mean of the ground truth's bounding-box width and height."""
    p, g = _pair(pred, gt)
    wh = np.nanmax(g, axis=0) - np.nanmin(g, axis=0)
    d = wh.mean()
    if not d > 0:
        raise ValueError("the ground truth has an empty bounding box")
    return float(np.nanmean(np.linalg.norm(p - g, axis=1)) / d)


def ced_curve(errors, max_error=0.08, n_bins=161):
    """Cumulative error distribution: ``(thresholds, fraction of images with error <= threshold)``."""
    e = np.sort(np.asarray(errors, dtype=np.float64))
    t = np.linspace(0.0, max_error, n_bins)
    return t, np.searchsorted(e, t, side="right") / max(len(e), 1)


def auc(errors, max_error=0.08, n_bins=1001):
    """Area under the CED curve up to ``max_error``, divided by ``max_error`` (1 = all errors zero)."""
    t, f = ced_curve(errors, max_error, n_bins)
    return float(np.trapezoid(f, t) / max_error) if hasattr(np, "trapezoid") else float(np.trapz(f, t) / max_error)


def failure_rate(errors, threshold=0.08):
    """Fraction of images whose error exceeds ``threshold``."""
    e = np.asarray(errors, dtype=np.float64)
    return float(np.mean(e > threshold)) if len(e) else float("nan")


def summary(errors, threshold=0.08):
    """The usual figures of a set of per-image errors, as a JSON-ready dict."""
    e = np.asarray(errors, dtype=np.float64)
    return {"n": int(len(e)), "nme_mean": float(np.mean(e)), "nme_median": float(np.median(e)),
            f"auc_{threshold:g}": auc(e, threshold), f"failure_rate_{threshold:g}": failure_rate(e, threshold)}
