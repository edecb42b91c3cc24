"""``.aam`` model files: a zip of ``manifest.json`` and ``.npy`` arrays. No pickle, ever.

Layout (format version 2)::

    manifest.json   format name and version, template, features, scales, component counts,
                    provenance, the cascade's settings (or null), and for every array its shape,
                    dtype and SHA-256
    <name>.npy      the arrays (read with ``allow_pickle=False``)

Version 2 adds the learned cascaded fitter (:mod:`aam.fitting.cascade`) and the dense ``hog`` /
``dsift`` features. Its manifest has a ``cascade`` entry, ``null`` or::

    {"descriptor": {"n_bins": 8, "signed": true, "pooling": "triangle", "pad_fraction": 0.12},
     "stages": [{"scale": 0.5, "cell": 7, "grid": 2}, ...]}

with two arrays per stage ``k``: ``cascade{k}_weights`` ``(N * grid^2 * n_bins, 2N)`` float32 and
``cascade{k}_bias`` ``(2N,)`` float64. A *part stage* (one that reads and moves only some landmarks,
:class:`~aam.fitting.cascade.CascadeStage` ``points``) also lists them, ``{"scale": 2.0, "cell": 4,
"grid": 3, "points": [17, 18, ...]}`` (distinct, increasing), and its arrays have ``P = len(points)``
in place of ``N``. Files whose stages have no ``points`` (written before part stages) load as before. Version-1 files (no cascade) still load; a model without a
cascade and with version-1 features can still be written as version 1 for older readers
(``save_aam(..., format_version=1)``).

Loading checks, before anything is used: the zip is intact, members are few, named as expected
and not oversized (zip bombs), the format version is known, every checksum matches, every array
has the dtype and shape the manifest and the template imply, values are finite and indices are in
range. Any failure raises :class:`~aam.errors.AAMFileError` naming the file and the problem.
"""

import hashlib
import io
import json
import os
import zipfile
import zlib

import numpy as np

from . import __version__
from .appearance_model import AppearanceModel
from .atomic import atomic_write_bytes
from .errors import AAMFileError, TemplateError, file_error
from .features import FEATURES
from .fitting import cascade as cascade_mod
from .model import AAM, AAMLevel
from .shape_model import ShapeModel
from .templates import template_from_dict

FORMAT_NAME = "aam-workbench-model"
FORMAT_VERSION = 2
#: Feature names each format version knows.
FEATURES_BY_VERSION = {1: ("igo", "intensity", "gradient"), 2: tuple(FEATURES)}
MAX_CASCADE_STAGES = 10
MAX_MEMBER_BYTES = 1 << 30  # 1 GiB uncompressed per array
MAX_TOTAL_BYTES = 2 << 30
MAX_MANIFEST_BYTES = 4 << 20
MAX_MEMBERS = 96
MAX_RATIO = 200  # uncompressed/compressed; real float arrays compress far less
ALLOWED_DTYPES = {"float32", "float64", "int64", "int32"}


def _npy_bytes(a):
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(a), allow_pickle=False)
    return buf.getvalue()


def model_arrays(model):
    """The named arrays that make up ``model`` (what :func:`save_aam` stores)."""
    arrays = {"reference_shape": model.reference_shape.astype(np.float64),
              "triangles": model.levels[0].triangles.astype(np.int64)}
    for k, lv in enumerate(model.levels):
        arrays[f"level{k}_shape_mean"] = lv.shape_model.mean.astype(np.float64)
        arrays[f"level{k}_shape_components"] = lv.shape_model.components.astype(np.float64)
        arrays[f"level{k}_shape_eigenvalues"] = lv.shape_model.eigenvalues.astype(np.float64)
        arrays[f"level{k}_appearance_mean"] = lv.appearance.mean.astype(np.float32)
        arrays[f"level{k}_appearance_components"] = lv.appearance.components.astype(np.float32)
        arrays[f"level{k}_appearance_eigenvalues"] = lv.appearance.eigenvalues.astype(np.float64)
    if model.cascade is not None:
        for k, st in enumerate(model.cascade.stages):
            arrays[f"cascade{k}_weights"] = np.asarray(st.weights, dtype=np.float32)
            arrays[f"cascade{k}_bias"] = np.asarray(st.bias, dtype=np.float64)
    return arrays


def _descriptor_manifest():
    """The cascade descriptor settings this software computes (stored, and checked on load)."""
    return {"n_bins": cascade_mod.N_BINS, "signed": cascade_mod.SIGNED,
            "pooling": cascade_mod.POOLING, "pad_fraction": cascade_mod.PAD_FRACTION}


def _stage_manifest(st):
    out = {"scale": float(st.scale), "cell": int(st.cell), "grid": int(st.grid)}
    if st.points is not None:
        out["points"] = [int(i) for i in st.points]
    return out


def _cascade_manifest(casc):
    if casc is None:
        return None
    return {"descriptor": _descriptor_manifest(), "stages": [_stage_manifest(st) for st in casc.stages]}


def save_aam(model, path, format_version=FORMAT_VERSION):
    """Write ``model`` to a ``.aam`` file atomically.

    Parameters
    ----------
    model : aam.model.AAM
    path : str or os.PathLike
    format_version : {2, 1}
        1 writes the previous format, for older readers; it cannot hold a cascade or the
        ``hog``/``dsift`` features (:class:`~aam.errors.AAMFileError` says so).
    """
    if format_version not in (1, 2):
        raise _fail(path, f"cannot write model format version {format_version!r}; use 1 or 2")
    if format_version == 1:
        if model.cascade is not None:
            raise _fail(path, "format version 1 cannot store the cascaded fitter; save as version 2")
        if model.features not in FEATURES_BY_VERSION[1]:
            raise _fail(path, f"format version 1 cannot store {model.features!r} features; save as version 2")
    arrays = model_arrays(model)
    blobs = {name: _npy_bytes(a) for name, a in arrays.items()}
    manifest = {
        "format": FORMAT_NAME,
        "format_version": int(format_version),
        "software_version": __version__,
        "template": model.template.to_dict(),
        "features": model.features,
        "diagonal": float(model.diagonal),
        "frame_size": [int(v) for v in model.frame_size],
        "levels": [{"scale": float(lv.scale), "frame_size": [int(v) for v in lv.frame_size],
                    "n_channels": int(lv.n_channels), "n_shape": int(lv.shape_model.n_components),
                    "n_appearance": int(lv.appearance.n_components), "n_pixels": int(lv.warp.n_pixels)}
                   for lv in model.levels],
        "provenance": model.provenance,
        **({"cascade": _cascade_manifest(model.cascade)} if format_version >= 2 else {}),
        "arrays": {name: {"shape": list(arrays[name].shape), "dtype": str(arrays[name].dtype),
                          "sha256": hashlib.sha256(blobs[name]).hexdigest()} for name in arrays},
    }
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=6) as z:
        z.writestr("manifest.json", json.dumps(manifest, indent=1, allow_nan=False))
        for name, blob in blobs.items():
            z.writestr(f"{name}.npy", blob)
    atomic_write_bytes(path, buf.getvalue())


def _fail(path, problem):
    return file_error(AAMFileError, path, problem)


def _read_member(z, info, path, limit):
    if info.file_size > limit:
        raise _fail(path, f"member {info.filename!r} is too large ({info.file_size:,} bytes)")
    if info.compress_size > 0 and info.file_size / info.compress_size > MAX_RATIO and info.file_size > 1 << 20:
        raise _fail(path, f"member {info.filename!r} has a suspicious compression ratio (zip bomb?)")
    with z.open(info) as f:
        data = f.read(limit + 1)
    if len(data) > limit or len(data) != info.file_size:
        raise _fail(path, f"member {info.filename!r} does not have its declared size")
    return data


def read_manifest(path):
    """Read and check only the manifest of a ``.aam`` file (cheap: for file dialogs and listings)."""
    try:
        with _open_zip(path) as z:
            return _manifest(z, path)
    except (zipfile.BadZipFile, zipfile.LargeZipFile, zlib.error, EOFError, OSError) as e:
        raise _fail(path, f"model file is corrupt or truncated ({e})") from None


def _open_zip(path):
    if isinstance(path, _ModelBytes):
        return zipfile.ZipFile(io.BytesIO(path.data), "r")
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise _fail(path, "no such model file")
    try:
        return zipfile.ZipFile(path, "r")
    except zipfile.BadZipFile:
        raise _fail(path, "not a .aam model (not a zip archive, or truncated)") from None
    except OSError as e:
        raise _fail(path, f"cannot read model file ({e.strerror or e})") from None


def _manifest(z, path):
    infos = z.infolist()
    if len(infos) > MAX_MEMBERS:
        raise _fail(path, f"too many members ({len(infos)})")
    if sum(i.file_size for i in infos) > MAX_TOTAL_BYTES:
        raise _fail(path, "model is too large when unpacked (zip bomb?)")
    try:
        info = z.getinfo("manifest.json")
    except KeyError:
        raise _fail(path, "no manifest.json (not a .aam model)") from None
    try:
        m = json.loads(_read_member(z, info, path, MAX_MANIFEST_BYTES).decode("utf-8"),
                       parse_constant=lambda c: (_ for _ in ()).throw(ValueError(f"{c} is not allowed")))
    except (UnicodeDecodeError, ValueError, RecursionError) as e:
        raise _fail(path, f"manifest.json is not valid JSON ({type(e).__name__}: {str(e)[:200]})") from None
    if not isinstance(m, dict) or m.get("format") != FORMAT_NAME:
        raise _fail(path, "manifest does not describe an aam-workbench model")
    v = m.get("format_version")
    if not isinstance(v, int) or isinstance(v, bool):
        raise _fail(path, "manifest has no integer format_version")
    if v > FORMAT_VERSION:
        raise _fail(path, f"model format version {v} is newer than this software reads ({FORMAT_VERSION}); "
                          f"update aam-workbench (made by {m.get('software_version', 'an unknown version')})")
    if v < 1:
        raise _fail(path, f"bad model format version {v}")
    return m


def load_aam(path):
    """Read a ``.aam`` model file.

    Returns
    -------
    aam.model.AAM

    Raises
    ------
    AAMFileError
        Not a model, truncated, tampered with (checksum), inconsistent, or from a future version.
    """
    try:
        return _load(path)
    except AAMFileError:
        raise
    except (zipfile.BadZipFile, zipfile.LargeZipFile, zlib.error, EOFError, OSError) as e:
        raise _fail(path, f"model file is corrupt or truncated ({e})") from None
    except (KeyError, ValueError, IndexError, OverflowError, np.linalg.LinAlgError) as e:
        raise _fail(path, f"model file is inconsistent ({type(e).__name__}: {e})") from None


class _ModelBytes:
    """A ``.aam`` file's content held in memory (:func:`load_aam_bytes`); ``str()`` is the name used in messages."""

    def __init__(self, data, name):
        self.data, self.name = bytes(data), str(name)

    def __str__(self):
        return self.name


def load_aam_bytes(data, name="<model bytes>"):
    """Read a ``.aam`` model from its bytes (e.g. sent once to each worker of a cluster).

    The same checks as :func:`load_aam`; nothing is unpickled.

    Parameters
    ----------
    data : bytes
        The complete content of a ``.aam`` file.
    name : str
        What error messages call it (typically the original file path).

    Returns
    -------
    aam.model.AAM

    Raises
    ------
    AAMFileError
        As :func:`load_aam`.
    """
    return load_aam(_ModelBytes(data, name))


def _load(path):
    with _open_zip(path) as z:
        m = _manifest(z, path)
        try:
            template = template_from_dict(m["template"], source=f"{path} (template)")
        except TemplateError as e:
            raise _fail(path, f"bad template: {e}") from None
        version = m["format_version"]
        if not isinstance(m.get("features"), str) or m["features"] not in FEATURES_BY_VERSION[version]:
            raise _fail(path, f"unknown features {m.get('features')!r} for format version {version}")
        feature_channels = FEATURES[m["features"]][1]
        levels_meta = m["levels"]
        if not isinstance(levels_meta, list) or not 1 <= len(levels_meta) <= 8:
            raise _fail(path, "manifest must list 1 to 8 levels")
        specs = m["arrays"]
        if not isinstance(specs, dict):
            raise _fail(path, "manifest 'arrays' must be an object")
        names = {i.filename for i in z.infolist()}
        expected = {"manifest.json"} | {f"{n}.npy" for n in specs}
        if names != expected:
            extra, missing = sorted(names - expected), sorted(expected - names)
            raise _fail(path, f"members do not match the manifest (unexpected {extra[:3]}, missing {missing[:3]})")
        arrays = {}
        for name, spec in specs.items():
            if not isinstance(spec, dict):
                raise _fail(path, f"manifest entry for array {name!r} must be an object")
            info = z.getinfo(f"{name}.npy")
            data = _read_member(z, info, path, MAX_MEMBER_BYTES)
            if hashlib.sha256(data).hexdigest() != spec.get("sha256"):
                raise _fail(path, f"array {name!r} fails its checksum (file damaged or edited)")
            a = _parse_npy(data, name, path)
            if str(a.dtype) not in ALLOWED_DTYPES or str(a.dtype) != spec.get("dtype"):
                raise _fail(path, f"array {name!r} has dtype {a.dtype}, manifest says {spec.get('dtype')}")
            if list(a.shape) != spec.get("shape"):
                raise _fail(path, f"array {name!r} has shape {a.shape}, manifest says {spec.get('shape')}")
            if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
                raise _fail(path, f"array {name!r} contains NaN or infinite values")
            arrays[name] = a
    n = template.n_points
    ref = _need(arrays, "reference_shape", path, (n, 2))
    tri = _need(arrays, "triangles", path, (None, 3))
    if len(tri) == 0 or tri.min() < 0 or tri.max() >= n:
        raise _fail(path, "triangles index points that do not exist")
    frame_size = _size(m["frame_size"], path)
    levels = []
    for k, lm in enumerate(levels_meta):
        if not isinstance(lm, dict):
            raise _fail(path, f"level {k}: manifest entry must be an object")
        if not isinstance(lm.get("scale"), (int, float)) or isinstance(lm["scale"], bool) or not 0 < lm["scale"] <= 4:
            raise _fail(path, f"level {k}: bad scale {lm.get('scale')!r}")
        size = _size(lm["frame_size"], path)
        n_ch = lm["n_channels"]
        if not isinstance(n_ch, int) or n_ch != feature_channels:
            raise _fail(path, f"level {k}: {n_ch!r} channels, but {m['features']} features have {feature_channels}")
        mean = _need(arrays, f"level{k}_shape_mean", path, (n, 2))
        comps = _need(arrays, f"level{k}_shape_components", path, (None, 2 * n))
        ev = _need(arrays, f"level{k}_shape_eigenvalues", path, (len(comps),))
        amean = _need(arrays, f"level{k}_appearance_mean", path, (None,))
        acomps = _need(arrays, f"level{k}_appearance_components", path, (None, len(amean)))
        aev = _need(arrays, f"level{k}_appearance_eigenvalues", path, (len(acomps),))
        if np.any(mean < -1) or np.any(mean[:, 0] > size[0]) or np.any(mean[:, 1] > size[1]):
            raise _fail(path, f"level {k}: mean shape lies outside its frame")
        lv = AAMLevel(float(lm["scale"]), size, ShapeModel(mean, comps, ev), AppearanceModel(amean, acomps, aev), tri, n_ch)
        if lv.warp.n_pixels * n_ch != len(amean):
            raise _fail(path, f"level {k}: appearance has {len(amean)} values, the frame needs {lv.warp.n_pixels * n_ch}")
        levels.append(lv)
    diagonal = m.get("diagonal", 150.0)
    if not isinstance(diagonal, (int, float)) or isinstance(diagonal, bool) or not 8 <= diagonal <= 4096:
        raise _fail(path, f"bad reference diagonal {diagonal!r}")
    casc = _load_cascade(m, arrays, path, ref, frame_size, float(diagonal)) if version >= 2 else None
    used = _expected_array_names(len(levels), 0 if casc is None else len(casc))
    if set(arrays) != used:
        raise _fail(path, f"unexpected arrays {sorted(set(arrays) - used)[:3]}")
    provenance = m.get("provenance") or {}
    if not isinstance(provenance, dict):
        raise _fail(path, "manifest 'provenance' must be an object")
    return AAM(template, m["features"], ref, frame_size, levels, float(diagonal), dict(provenance), casc)


def _expected_array_names(n_levels, n_stages):
    names = {"reference_shape", "triangles"}
    for k in range(n_levels):
        names |= {f"level{k}_{p}" for p in ("shape_mean", "shape_components", "shape_eigenvalues",
                                              "appearance_mean", "appearance_components", "appearance_eigenvalues")}
    for k in range(n_stages):
        names |= {f"cascade{k}_weights", f"cascade{k}_bias"}
    return names


def _load_cascade(m, arrays, path, ref, frame_size, diagonal):
    """The cascade of a version-2 manifest, every setting and array checked (None when absent)."""
    if "cascade" not in m:
        raise _fail(path, "format version 2 manifest has no 'cascade' entry")
    c = m["cascade"]
    if c is None:
        return None
    if not isinstance(c, dict) or not isinstance(c.get("stages"), list) or not isinstance(c.get("descriptor"), dict):
        raise _fail(path, "manifest 'cascade' must be null or an object with 'descriptor' and 'stages'")
    want = _descriptor_manifest()
    if c["descriptor"] != want:
        raise _fail(path, f"cascade descriptor {c['descriptor']!r} is not the one this software computes ({want!r})")
    if not 1 <= len(c["stages"]) <= MAX_CASCADE_STAGES:
        raise _fail(path, f"cascade must have 1 to {MAX_CASCADE_STAGES} stages, has {len(c['stages'])}")
    n = len(ref)
    stages = []
    for k, st in enumerate(c["stages"]):
        if not isinstance(st, dict) or not {"scale", "cell", "grid"} <= set(st) <= {"scale", "cell", "grid", "points"}:
            raise _fail(path, f"cascade stage {k} must have exactly 'scale', 'cell' and 'grid' (and, for a part "
                              f"stage, 'points')")
        scale, cell, grid = st["scale"], st["cell"], st["grid"]
        points = _part_points(st["points"], n, k, path) if "points" in st else None
        if not (isinstance(scale, (int, float)) and not isinstance(scale, bool) and 0 < scale <= 2):
            raise _fail(path, f"cascade stage {k}: bad scale {scale!r}")
        for name, v, hi in (("cell", cell, 32), ("grid", grid, 6)):
            if not (isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= hi):
                raise _fail(path, f"cascade stage {k}: bad {name} {v!r}")
        p = n if points is None else len(points)
        D = cascade_mod.stage_dimension(p, grid)
        W = _need(arrays, f"cascade{k}_weights", path, (D, 2 * p))
        b = _need(arrays, f"cascade{k}_bias", path, (2 * p,))
        if W.dtype != np.float32 or b.dtype != np.float64:
            raise _fail(path, f"cascade stage {k}: weights must be float32 and bias float64, got {W.dtype}/{b.dtype}")
        stages.append(cascade_mod.CascadeStage(float(scale), cell, grid, W, b, points))
    return cascade_mod.CascadedRegression(stages, ref, frame_size, diagonal)


def _part_points(v, n, k, path):
    """A part stage's ``points``: a non-empty list of distinct increasing landmark indices."""
    if not (isinstance(v, list) and 1 <= len(v) <= n
            and all(isinstance(i, int) and not isinstance(i, bool) and 0 <= i < n for i in v)
            and all(a < b for a, b in zip(v, v[1:]))):
        raise _fail(path, f"cascade stage {k}: 'points' must list distinct increasing landmark indices "
                          f"in 0 to {n - 1}")
    return np.asarray(v, dtype=np.int64)


def _parse_npy(data, name, path):
    """Decode one ``.npy`` member, checking its header against its size *before* allocating."""
    from numpy.lib import format as npy

    f = io.BytesIO(data)
    try:
        version = npy.read_magic(f)
        if version == (1, 0):
            shape, fortran, dtype = npy.read_array_header_1_0(f)
        elif version in ((2, 0), (3, 0)):
            shape, fortran, dtype = npy.read_array_header_2_0(f)
        else:
            raise ValueError(f"unsupported .npy version {version}")
    except ValueError as e:
        raise _fail(path, f"array {name!r} is not a plain numeric .npy ({e})") from None
    if dtype.hasobject or str(dtype) not in ALLOWED_DTYPES:
        raise _fail(path, f"array {name!r} is not a plain numeric .npy (dtype {dtype})")
    count = int(np.prod(shape, dtype=object))
    if count * dtype.itemsize != len(data) - f.tell():
        raise _fail(path, f"array {name!r} header claims {shape} but the member holds {len(data) - f.tell()} bytes")
    return np.load(io.BytesIO(data), allow_pickle=False)


def _need(arrays, name, path, shape):
    if name not in arrays:
        raise _fail(path, f"missing array {name!r}")
    a = arrays[name]
    if a.ndim != len(shape) or any(want is not None and got != want for got, want in zip(a.shape, shape)):
        raise _fail(path, f"array {name!r} has shape {a.shape}, expected {tuple('any' if s is None else s for s in shape)}")
    return a


def _size(v, path):
    if not (isinstance(v, list) and len(v) == 2 and all(isinstance(x, int) and 2 <= x <= 4096 for x in v)):
        raise _fail(path, f"bad frame size {v!r}")
    return (v[0], v[1])
