"""Helpers shared by the peer benchmarks: start shapes, menpo-style crops, error metrics.

This module needs numpy only (and runs under numpy 1.x too), because the peer workers
(``_menpofit_worker.py``, ``_dlib_landmarks_worker.py``) import it by path from inside their own
virtual environments, where our ``aam`` package is not installed. Its metrics are ``aam/metrics.py``
itself, loaded by file path (:func:`load_metrics`), so every side of a benchmark scores its shapes
with the very code the workbench uses.

Conventions: shapes are ``(N, 2)`` float64 arrays of 0-based ``(x, y)`` pixels; the error of a
68-point shape is the mean point-to-point distance divided by the outer-eye-corner distance of
the ground truth (300-W convention: iBUG points 37 and 46, 1-based).
"""

import hashlib
import importlib.util
import json
import os
import platform
import sys

import numpy as np

#: BLAS/OpenMP thread-count variables a timed benchmark pins (:func:`pin_blas_threads`)
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def pin_blas_threads(module, threads, argv=None):
    """Run benchmark ``module`` again with :data:`THREAD_VARS` set to ``threads``, unless they are.

    numpy reads these when it loads, so a process started without them restarts itself (the
    environment is passed on to any peer venv it runs). ``threads <= 0`` leaves the environment
    as it is. Returns only when nothing needs to change.

    Parameters
    ----------
    module : str
        The benchmark's module name (``"benchmarks.cascade"``), run with ``python -m``.
    threads : int
    argv : list of str, optional
        The benchmark's arguments (default: this process's ``sys.argv[1:]``).
    """
    if threads <= 0:
        return
    want = str(threads)
    if any(os.environ.get(k) != want for k in THREAD_VARS):
        env = dict(os.environ, **{k: want for k in THREAD_VARS})
        argv = sys.argv[1:] if argv is None else list(argv)
        os.execve(sys.executable, [sys.executable, "-m", module, *argv], env)


#: The shared start shapes for the LFPW test set (see ../shared/benchmarks/README.md).
DEFAULT_INIT_SHAPES = os.path.abspath(os.path.join(
    os.path.dirname(__file__), "..", "..", "shared", "benchmarks", "lfpw_testset_init_shapes.json"))

#: menpo's greyscale "luminosity" weights: first row of the inverse YIQ matrix (as menpo computes them).
LUMINOSITY = np.linalg.inv(np.array([[1.0, 0.956, 0.621],
                                     [1.0, -0.272, -0.647],
                                     [1.0, -1.106, 1.703]]))[0, :]


# ----------------------------------------------------------------------------------------------
# start shapes
# ----------------------------------------------------------------------------------------------

def load_init_shapes(path=None, key="init_procrustes"):
    """Read the shared start shapes of the LFPW test set.

    Parameters
    ----------
    path : str, optional
        The JSON file; defaults to ``../shared/benchmarks/lfpw_testset_init_shapes.json``.
    key : str
        Which start variant (``init_procrustes`` is the standard one for comparing fitters).

    Returns
    -------
    list of dict
        One entry per test image, in the file's (sorted by name) order, with ``stem`` (file name
        without extension: the JSON says ``.png`` where the dataset has ``.jpg``), ``seed``,
        ``init`` and ``gt`` as ``(68, 2)`` float64 0-based (x, y) arrays in the original image,
        and ``crop_offset_xy`` (the top-left corner of menpo's 50 % crop, in that image).
    """
    path = path or DEFAULT_INIT_SHAPES
    with open(path) as f:
        data = json.load(f)
    out = []
    for im in data["images"]:
        if key not in im:
            raise KeyError(f"{path}: image {im.get('image')!r} has no start shape {key!r}")
        init = np.asarray(im[key], dtype=np.float64)
        gt = np.asarray(im["gt"], dtype=np.float64)
        if init.shape != (68, 2) or gt.shape != (68, 2):
            raise ValueError(f"{path}: image {im.get('image')!r}: expected 68 (x, y) points")
        out.append({"stem": os.path.splitext(im["image"])[0], "seed": im.get("seed"),
                    "init": init, "gt": gt,
                    "crop_offset_xy": np.asarray(im["crop_offset_xy"], dtype=np.float64)})
    return out


def load_ibug68_model(path, why):
    """The ``.aam`` model at ``path``; a benchmark that needs iBUG-68 points exits naming ``why``."""
    from aam.model_io import load_aam

    model = load_aam(path)
    if model.n_points != 68:
        raise SystemExit(f"{path}: {why} 68 iBUG points, the model has {model.n_points}")
    return model


def scale_translation_fit(src, dst):
    """Least-squares ``dst ~ s * src + t`` (isotropic scale, no rotation); returns ``(s, t)``."""
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    a = src - src.mean(axis=0)
    b = dst - dst.mean(axis=0)
    s = float(np.sum(a * b) / np.sum(a * a))
    return s, dst.mean(axis=0) - s * src.mean(axis=0)


def match_to_dataset(entries, local_gts, image_sizes, proportion=0.5, tol=1e-3):
    """Carry the start shapes into the frame of the images actually on disk.

    The shared JSON was made from the original LFPW images; in ``../shared/datasets`` a few test
    images (8 of 224) were downscaled to 1000 px with their ``.pts``. Where the JSON's ground truth
    differs from the local one, the start shape is moved by the scale + translation that maps the
    JSON ground truth onto the local one (the residual is a few hundredths of a pixel, the ``.pts``
    rounding), so its error relative to the ground truth, and hence every metric, is unchanged.
    The menpo crop is recomputed from the local ground truth.

    Returns
    -------
    list of dict
        Copies of ``entries`` with ``init``, ``gt`` (the local one), ``crop`` = (x0, y0, x1, y1),
        ``crop_offset_xy`` and ``rescaled`` (the scale applied, 1.0 when none was needed).
    """
    out = []
    for e, gt, hw in zip(entries, local_gts, image_sizes):
        gt = np.asarray(gt, dtype=np.float64)
        e = dict(e)
        if np.max(np.abs(gt - e["gt"])) > tol:
            s, t = scale_translation_fit(e["gt"], gt)
            resid = np.max(np.abs(s * e["gt"] + t - gt))
            if resid > 0.5:
                raise ValueError(f"{e['stem']}: start-shape ground truth does not match the local "
                                 f"annotation by a scale and shift (residual {resid:.2f} px)")
            e["init"] = s * e["init"] + t
            e["rescaled"] = s
        else:
            e["rescaled"] = 1.0
        e["gt"] = gt
        e["crop"] = crop_box(gt, hw, proportion)
        e["crop_offset_xy"] = np.array(e["crop"][:2], dtype=np.float64)
        out.append(e)
    return out


def settings_hash(settings):
    """A short, stable hash of a JSON-able settings dict (key order does not matter)."""
    blob = json.dumps(settings, sort_keys=True, separators=(",", ":")).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def machine_info():
    """What a timing depends on: CPU model, core count, BLAS-related environment variables."""
    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    env = {k: os.environ.get(k) for k in ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE", "OMP_NUM_THREADS",
                                            "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    try:
        load = [round(v, 2) for v in os.getloadavg()]
    except OSError:
        load = None
    # the load average tells whether other work shared the CPUs while a side was timed
    return {"cpu": cpu, "n_cpus": os.cpu_count(), "python": platform.python_version(), "env": env,
            "loadavg": load}


# ----------------------------------------------------------------------------------------------
# the preprocessing menpofit gets (and ours gets the same)
# ----------------------------------------------------------------------------------------------

def crop_box(shape, image_hw, proportion=0.5):
    """menpo's ``crop_to_landmarks_proportion(proportion)`` box, as integer pixel bounds.

    menpo pads the landmarks' bounding box by ``proportion`` times the *smaller* side of that box,
    floors the minimum, ceils the maximum and clips both to the image.

    Parameters
    ----------
    shape : (N, 2) array of 0-based (x, y)
    image_hw : (int, int)
        Image height and width.
    proportion : float

    Returns
    -------
    (x0, y0, x1, y1) : tuple of int
        The crop is ``image[y0:y1, x0:x1]``; ``(x0, y0)`` is the offset to subtract from shapes.
    """
    shape = np.asarray(shape, dtype=np.float64)
    lo, hi = shape.min(axis=0), shape.max(axis=0)
    border = proportion * np.min(hi - lo)
    lo = np.floor(lo - border)
    hi = np.ceil(hi + border)
    h, w = int(image_hw[0]), int(image_hw[1])
    size = np.array([w, h], dtype=np.float64)
    lo = np.clip(lo, 0, size)
    hi = np.clip(hi, 0, size)
    return int(lo[0]), int(lo[1]), int(hi[0]), int(hi[1])


def to_grey(image):
    """Float64 [0, 1] greyscale the way menpo makes it (``as_greyscale(mode='luminosity')``).

    ``image`` is (H, W) or (H, W, 1|3|4) uint8 or float in [0, 1]; alpha is dropped.
    """
    img = np.asarray(image)
    if img.dtype == np.uint8:
        img = img.astype(np.float64) / 255.0
    else:
        img = img.astype(np.float64)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 3:
        img = img[:, :, :3] @ LUMINOSITY
    if img.ndim != 2:
        raise ValueError(f"expected an (H, W) or (H, W, C) image, got shape {img.shape}")
    return img


def crop_grey(image, shape, proportion=0.5):
    """Greyscale crop around ``shape`` with menpo's margin rule.

    Returns
    -------
    grey : (h, w) float64 array in [0, 1]
    offset_xy : (2,) float64 array
        Subtract from shapes in the original image to get shapes in the crop; add to go back.
    """
    x0, y0, x1, y1 = crop_box(shape, np.shape(image)[:2], proportion)
    grey = to_grey(np.asarray(image)[y0:y1, x0:x1])
    return np.ascontiguousarray(grey), np.array([x0, y0], dtype=np.float64)


# ----------------------------------------------------------------------------------------------
# metrics (300-W conventions): aam/metrics.py, loaded by path
# ----------------------------------------------------------------------------------------------

#: ``aam/metrics.py`` next to this folder: numpy-only, so it loads by path in the peers' venvs too.
METRICS_PATH = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "aam", "metrics.py")


def load_metrics(path=METRICS_PATH):
    """The workbench's metrics module (``aam/metrics.py``), loaded from its file.

    Loading by path (``importlib.util.spec_from_file_location``) instead of ``import aam.metrics``
    works in the peer venvs, where the ``aam`` package and its dependencies are not installed, and
    gives every side of a benchmark the very same scoring code. The module is cached in
    ``sys.modules`` under ``_aam_workbench_metrics``.

    Raises
    ------
    FileNotFoundError
        ``path`` does not exist (a broken checkout).
    """
    name = "_aam_workbench_metrics"
    mod = sys.modules.get(name)
    if mod is not None and os.path.samefile(mod.__file__, path):
        return mod
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: the workbench's metrics module is missing")
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    sys.modules[name] = mod
    return mod


metrics = load_metrics()
#: see :mod:`aam.metrics`: a missed face (NaN error) is a failure in every figure
nme = metrics.nme
auc = metrics.auc
failure_rate = metrics.failure_rate
ced_curve = metrics.ced_curve
errors_of = metrics.errors_of
#: 0-based indices of the outer eye corners in iBUG-68 (points 37 and 46, 1-based).
IBUG68_OUTER_EYES = metrics.IBUG68_OUTER_EYES
#: :func:`aam.metrics.summary` (per-image errors, optionally ``fit_ms`` and ``fit_cpu_ms``)
summarise = metrics.summary


def rounded(obj, digits=4):
    """Round floats in a nested JSON-able structure, for the printed summary line."""
    if isinstance(obj, float):
        return round(obj, digits) if np.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: rounded(v, digits) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [rounded(v, digits) for v in obj]
    return obj
