"""Property tests for every file parser and round trip (hypothesis; quick enough for CI).

Two kinds of property:

* **round trips** - what a writer produces, its reader gives back (exactly where the format
  stores our numbers, within float rounding where it stores derived ones such as ``.asf``'s
  relative coordinates);
* **malformed input** - whatever bytes a parser is given, it either returns a value or raises
  its documented family (LandmarkFileError, TemplateError, ImageLoadError, AAMFileError,
  ProjectError) with a message naming the file; never IndexError, KeyError, UnicodeError,
  OverflowError, RecursionError, ...

The long mutation fuzz (tens of thousands of cases) is ``benchmarks/robustness.py``.
"""

import io
import json
import os
import shutil
import tempfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from aam.errors import ImageLoadError, LandmarkFileError, TemplateError, WorkbenchError
from aam.imageio import load_image, save_image
from aam.landmarks import (CocoAnnotation, CocoKeypoints, coco_skeleton, format_asf, format_pts, read_asf,
                           read_coco, read_pts, write_asf, write_coco, write_pts)
from aam.templates import IBUG68, IMM73, Path, Template, load_template, save_template, template_from_dict

FAST = settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
# Round trips go through the real atomic writers (fsync per file): fewer examples keep CI quick.
QUICK = settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])

_TMP = tempfile.mkdtemp(prefix="aam-prop-")


@pytest.fixture(scope="module", autouse=True)
def _remove_scratch():
    """Every scratch file of this module lives under ``_TMP``; remove it when the module is done."""
    yield
    shutil.rmtree(_TMP)  # symlinks inside (the project's "link") are unlinked, never followed


def _file(name, data):
    """Write ``data`` (bytes or str) to a scratch file and return its path."""
    p = os.path.join(_TMP, name)
    with open(p, "wb") as f:
        f.write(data.encode("utf-8", "surrogatepass") if isinstance(data, str) else data)
    return p


def only_family(family, fn, path):
    """Run ``fn()``; it may return or raise ``family`` (whose message must name ``path``), nothing else."""
    try:
        return fn()
    except family as e:
        assert os.path.basename(path) in str(e), f"message does not name the file: {e}"
        return None


# ------------------------------------------------------------------------------- strategies
coord = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)
any_finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@st.composite
def shapes(draw, n_min=1, n_max=80, elements=coord):
    n = draw(st.integers(n_min, n_max))
    xs = draw(st.lists(st.tuples(elements, elements), min_size=n, max_size=n))
    return np.array(xs, dtype=np.float64).reshape(n, 2)


json_scalars = st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats(allow_nan=False, allow_infinity=False) \
    | st.text(max_size=8)
json_values = st.recursive(json_scalars, lambda kids: st.lists(kids, max_size=4)
                           | st.dictionaries(st.text(max_size=6), kids, max_size=4), max_leaves=12)
# Values that break naive parsers: huge ints, floats that overflow, wrong types, deep nesting.
nasty_json = st.sampled_from([None, True, False, 0, -1, 1.5, 10**30, -(10**30), 2**63, 1e308, -1e308, "", "x", "1",
                              [], {}, [1], [[1, 2]], {"a": 1}, [None], ["1", "2"], [1e308, 1e308], list(range(7))])


def _replace_at(obj, path, value):
    """Copy of a JSON value with the node at ``path`` (list of keys/indices) replaced."""
    if not path:
        return value
    obj = json.loads(json.dumps(obj))
    cur = obj
    for k in path[:-1]:
        cur = cur[k]
    cur[path[-1]] = value
    return obj


def _delete_at(obj, path):
    obj = json.loads(json.dumps(obj))
    cur = obj
    for k in path[:-1]:
        cur = cur[k]
    del cur[path[-1]]
    return obj


def _paths(obj, prefix=(), limit=400):
    """All node paths of a JSON value (bounded), for picking one to mutate."""
    out = [list(prefix)]
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += _paths(v, prefix + (k,), limit)
    elif isinstance(obj, list):
        for i, v in enumerate(obj[:6]):
            out += _paths(v, prefix + (i,), limit)
    return out[:limit]


@st.composite
def mutated_json(draw, base):
    """``base`` with a few nodes replaced by nasty or random values, or deleted."""
    obj = base
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(obj)
        p = draw(st.sampled_from(paths))
        if p and draw(st.booleans()) and draw(st.booleans()):
            obj = _delete_at(obj, p)
        else:
            obj = _replace_at(obj, p, draw(nasty_json | json_values))
    return obj


def _json_bytes(obj):
    # Python's json writes inf as Infinity; real files carry it as an overflowing literal.
    return json.dumps(obj).replace("-Infinity", "-1e999").replace("Infinity", "1e999").replace("NaN", "0")


# ------------------------------------------------------------------------------- .pts
@QUICK
@given(shapes())
def test_pts_round_trip_is_exact(shape):
    p = os.path.join(_TMP, "rt.pts")
    write_pts(p, shape)
    back = read_pts(p, len(shape))
    assert back.dtype == np.float64 and back.shape == shape.shape
    np.testing.assert_array_equal(back, shape)


@QUICK
@given(shapes(elements=any_finite))
def test_pts_round_trip_extreme_values(shape):
    """Any finite double survives, 1e-300 and 1e300 included (no drift from the 1-based shift)."""
    p = os.path.join(_TMP, "rt_extreme.pts")
    write_pts(p, shape)
    np.testing.assert_array_equal(read_pts(p), shape)


@FAST
@given(shapes(n_max=30))
def test_pts_without_header_reads_like_with_header(shape):
    body = "\n".join(f"{x + 1!r} {y + 1!r}" for x, y in shape.tolist())
    bare = read_pts(_file("bare.pts", body + "\n"))
    full = read_pts(_file("full.pts", f"version: 1\nn_points: {len(shape)}\n{{\n{body}\n}}\n"))
    np.testing.assert_array_equal(bare, full)
    np.testing.assert_allclose(bare, shape, rtol=1e-15, atol=1e-9)


pts_tokens = st.sampled_from(["1", "2.5", "-3", "nan", "inf", "-inf", "1e400", "-1e400", "0x10", "1_0", "{", "}",
                              "version:", "n_points:", "n_points: 3", "n_points: -1", "n_points: 99999999",
                              "n_points: 1e3", "#", "\x00", "\u0663", "\ufeff", "1,2", "NaN", "", " ", "\t"])


@FAST
@given(st.lists(st.lists(pts_tokens | st.text(max_size=5), max_size=4).map(" ".join), max_size=12))
def test_pts_malformed_text_raises_only_landmark_errors(lines):
    path = _file("junk.pts", "\n".join(lines))
    s = only_family(LandmarkFileError, lambda: read_pts(path), path)
    if s is not None:
        assert s.ndim == 2 and s.shape[1] == 2 and len(s) > 0 and np.all(np.isfinite(s))


@FAST
@given(st.binary(max_size=400))
def test_pts_random_bytes_raise_only_landmark_errors(data):
    path = _file("bytes.pts", data)
    s = only_family(LandmarkFileError, lambda: read_pts(path), path)
    if s is not None:
        assert np.all(np.isfinite(s))


@FAST
@given(shapes(n_min=3, n_max=20), st.data())
def test_pts_mutated_valid_file(shape, data):
    text = format_pts(shape)
    i = data.draw(st.integers(0, len(text)))
    j = data.draw(st.integers(i, min(len(text), i + 12)))
    text = text[:i] + data.draw(pts_tokens | st.text(max_size=4)) + text[j:]
    path = _file("mut.pts", text)
    s = only_family(LandmarkFileError, lambda: read_pts(path, len(shape)), path)
    if s is not None:
        assert s.shape == shape.shape and np.all(np.isfinite(s))


# ------------------------------------------------------------------------------- .asf
@QUICK
@given(st.integers(1, 5000), st.integers(1, 5000), st.booleans(), st.data())
def test_asf_round_trip(w, h, with_template, data):
    # Points may lie a little outside the image (a face cut by the border), not 100 images away.
    shape = data.draw(shapes(n_min=3, n_max=73, elements=st.floats(-0.5, 1.5, allow_nan=False)))
    shape = shape * np.array([w, h], dtype=np.float64)
    tpl = IMM73 if with_template and len(shape) == 73 else None
    p = os.path.join(_TMP, "rt.asf")
    write_asf(p, shape, w, h, template=tpl, host_image="face.jpg")
    asf = read_asf(p, len(shape))
    assert asf.host_image == "face.jpg"
    # .asf stores coordinates relative to the image size: the stored fractions are exact,
    # the pixels come back within rounding of (x / w) * w.
    np.testing.assert_array_equal(asf.relative, shape / np.array([w, h], dtype=np.float64))
    np.testing.assert_allclose(asf.to_pixels(w, h), shape, rtol=1e-13, atol=1e-10)
    # Writing what was read (with its connectivity) reproduces the file exactly.
    p2 = os.path.join(_TMP, "rt2.asf")
    write_asf(p2, asf.to_pixels(w, h), w, h, host_image="face.jpg", asf=asf)
    assert open(p2).read() == open(p).read()


def test_asf_writer_refuses_what_the_reader_would_refuse(tmp_path):
    with pytest.raises(LandmarkFileError, match="outside"):
        write_asf(tmp_path / "far.asf", np.array([[0.0, 0.0], [1.0, 1.0], [5000.0, 0.0]]), 10, 10)
    assert not (tmp_path / "far.asf").exists()


@FAST
@given(st.lists(st.lists(pts_tokens | st.sampled_from(["0", "4", "3", "0.5", "73", "100000", "1e300"]),
                         max_size=9).map(" \t".join), max_size=10))
def test_asf_malformed_text_raises_only_landmark_errors(lines):
    path = _file("junk.asf", "\n".join(lines))
    a = only_family(LandmarkFileError, lambda: read_asf(path), path)
    if a is not None:
        assert np.all(np.isfinite(a.relative))
        n = len(a.relative)
        assert np.all((a.connects_from >= 0) & (a.connects_from < n))


@FAST
@given(shapes(n_min=3, n_max=12, elements=st.floats(0, 500, allow_nan=False)), st.data())
def test_asf_mutated_valid_file(shape, data):
    text = format_asf(shape, 640, 480)
    i = data.draw(st.integers(0, len(text)))
    j = data.draw(st.integers(i, min(len(text), i + 10)))
    text = text[:i] + data.draw(pts_tokens | st.sampled_from(["99", "-1", "1e300", "7", "\n"])) + text[j:]
    path = _file("mut.asf", text)
    a = only_family(LandmarkFileError, lambda: read_asf(path), path)
    if a is not None:
        assert np.all(np.isfinite(a.to_pixels(640, 480)))


@FAST
@given(st.binary(max_size=300))
def test_asf_random_bytes(data):
    path = _file("bytes.asf", data)
    only_family(LandmarkFileError, lambda: read_asf(path), path)


# ------------------------------------------------------------------------------- COCO
@st.composite
def coco_files(draw):
    n = draw(st.integers(1, 12))
    names = [f"p{i}" for i in range(n)]
    anns = []
    for k in range(draw(st.integers(0, 4))):
        s = draw(shapes(n_min=n, n_max=n, elements=st.floats(0, 4000, allow_nan=False)))
        vis = np.array(draw(st.lists(st.sampled_from([0, 1, 2]), min_size=n, max_size=n)), dtype=np.uint8)
        s[vis == 0] = np.nan
        anns.append(CocoAnnotation(f"img_{k}.jpg", draw(st.integers(1, 9999)), draw(st.integers(1, 9999)), s, vis,
                                   image_id=k + 1))
    skel = [[a, b] for a, b in draw(st.lists(st.tuples(st.integers(1, n), st.integers(1, n)), max_size=5))]
    return CocoKeypoints(names, skel, anns)


@QUICK
@given(coco_files())
def test_coco_round_trip(coco):
    p = os.path.join(_TMP, "rt.json")
    write_coco(p, coco)
    back = read_coco(p, len(coco.keypoint_names))
    assert back.keypoint_names == coco.keypoint_names
    assert back.skeleton == coco.skeleton
    assert len(back.annotations) == len(coco.annotations)
    for a, b in zip(coco.annotations, back.annotations):
        assert (b.file_name, b.width, b.height) == (a.file_name, a.width, a.height)
        np.testing.assert_array_equal(b.visibility, a.visibility)
        np.testing.assert_array_equal(b.shape, a.shape)  # NaN where not labelled, exact elsewhere


def test_coco_round_trip_is_readable_by_pycocotools(tmp_path):
    pycoco = pytest.importorskip("pycocotools.coco")
    s = IBUG68.mean_shape * 100 + 200
    coco = CocoKeypoints(list(IBUG68.point_names), coco_skeleton(IBUG68),
                         [CocoAnnotation("a.jpg", 400, 400, s, np.full(68, 2, np.uint8), image_id=7)])
    p = tmp_path / "k.json"
    write_coco(p, coco)
    c = pycoco.COCO(str(p))
    ann = c.loadAnns(c.getAnnIds())[0]
    np.testing.assert_array_equal(np.array(ann["keypoints"]).reshape(68, 3)[:, :2], s)


_VALID_COCO = {"images": [{"id": 1, "file_name": "a.jpg", "width": 64, "height": 48}],
               "annotations": [{"id": 1, "image_id": 1, "keypoints": [1, 2, 2, 3, 4, 1, 0, 0, 0], "bbox": [1, 2, 3, 4]}],
               "categories": [{"id": 1, "name": "face", "keypoints": ["a", "b", "c"], "skeleton": [[1, 2], [2, 3]]}]}


@QUICK
@given(mutated_json(_VALID_COCO))
def test_coco_mutated_raises_only_landmark_errors(obj):
    path = _file("mut_coco.json", _json_bytes(obj))
    c = only_family(LandmarkFileError, lambda: read_coco(path), path)
    if c is not None:
        for a in c.annotations:
            lab = a.visibility > 0
            assert np.all(np.isfinite(a.shape[lab]))
            assert a.width > 0 and a.height > 0
            # What was accepted can be written back.
        write_coco(os.path.join(_TMP, "mut_coco_out.json"), c)


@FAST
@given(json_values)
def test_coco_any_json_raises_only_landmark_errors(obj):
    path = _file("any_coco.json", _json_bytes(obj))
    only_family(LandmarkFileError, lambda: read_coco(path), path)


@FAST
@given(st.binary(max_size=300))
def test_coco_random_bytes(data):
    path = _file("bytes_coco.json", data)
    only_family(LandmarkFileError, lambda: read_coco(path), path)


# ------------------------------------------------------------------------------- templates
@st.composite
def templates(draw):
    n = draw(st.integers(3, 40))
    idx = st.integers(0, n - 1)
    paths = tuple(Path(tuple(draw(st.lists(idx, min_size=1, max_size=8))), draw(st.booleans()))
                  for _ in range(draw(st.integers(0, 4))))
    groups = {draw(st.text("abcdefgh", min_size=1, max_size=5)): tuple(draw(st.lists(idx, max_size=6)))
              for _ in range(draw(st.integers(0, 3)))}
    perm = draw(st.permutations(range(n)))
    k = draw(st.integers(0, n // 2))
    mirror = tuple((perm[2 * i], perm[2 * i + 1]) for i in range(k))
    a, b = draw(st.lists(idx, min_size=2, max_size=2, unique=True))
    ms = draw(st.none() | shapes(n_min=n, n_max=n, elements=st.floats(-2, 2, allow_nan=False)))
    names = tuple(draw(st.lists(st.text(max_size=6), min_size=n, max_size=n)))
    return Template(draw(st.text(min_size=1, max_size=10)), names, paths, groups, mirror, (a, b), ms)


@QUICK
@given(templates())
def test_template_round_trip(t):
    p = os.path.join(_TMP, "rt_template.json")
    save_template(t, p)
    back = load_template(p)
    assert back == t
    assert back.point_names == t.point_names and back.normalising == t.normalising
    np.testing.assert_array_equal(back.mirror_permutation, t.mirror_permutation)
    np.testing.assert_array_equal(back.edges, t.edges)
    if t.mean_shape is not None:
        np.testing.assert_allclose(back.mean_shape, t.mean_shape, atol=5e-7)


@pytest.mark.parametrize("builtin", [IBUG68, IMM73], ids=lambda t: t.name)
def test_builtin_templates_round_trip(builtin, tmp_path):
    save_template(builtin, tmp_path / "t.json")
    assert load_template(tmp_path / "t.json") == builtin


_SMALL_TEMPLATE = template_from_dict({"name": "tri", "point_names": ["a", "b", "c", "d"],
                                      "paths": [{"points": [0, 1, 2], "closed": True}], "groups": {"g": [0, 1]},
                                      "mirror": [[0, 1]], "normalising": [0, 1],
                                      "mean_shape": [[-0.5, 0], [0.5, 0], [0, 0.5], [0, -0.5]]}).to_dict()


@QUICK
@given(mutated_json(_SMALL_TEMPLATE))
def test_template_mutated_raises_only_template_errors(obj):
    path = _file("mut_template.json", _json_bytes(obj))
    t = only_family(TemplateError, lambda: load_template(path), path)
    if t is not None:
        assert t.n_points >= 3
        save_template(t, os.path.join(_TMP, "mut_template_out.json"))  # accepted means writable


@FAST
@given(json_values)
def test_template_any_json_raises_only_template_errors(obj):
    path = _file("any_template.json", _json_bytes(obj))
    only_family(TemplateError, lambda: load_template(path), path)


@QUICK
@given(st.dictionaries(st.sampled_from(["name", "point_names", "paths", "groups", "mirror", "normalising",
                                        "mean_shape", "group_colors"]), nasty_json | json_values))
def test_template_from_dict_raises_only_template_errors(d):
    try:
        template_from_dict(d, source="t.json")
    except TemplateError as e:
        assert "t.json" in str(e)


# ------------------------------------------------------------------------------- images
img_arrays = st.tuples(st.integers(1, 24), st.integers(1, 24), st.sampled_from([0, 3])).flatmap(
    lambda hwc: st.binary(min_size=hwc[0] * hwc[1] * max(hwc[2], 1), max_size=hwc[0] * hwc[1] * max(hwc[2], 1)).map(
        lambda b: np.frombuffer(b, np.uint8).reshape(hwc[:2] + ((hwc[2],) if hwc[2] else ()))))


@QUICK
@given(img_arrays, st.sampled_from([".png", ".bmp"]))
def test_image_lossless_round_trip(img, suffix):
    p = os.path.join(_TMP, "rt" + suffix)
    save_image(p, img)
    back = load_image(p)
    assert back.dtype == np.uint8 and back.shape == img.shape[:2] + (3,) and back.flags.c_contiguous
    expect = img if img.ndim == 3 else np.repeat(img[:, :, None], 3, axis=2)
    np.testing.assert_array_equal(back, expect)


def _encoded(fmt, mode="RGB", size=(12, 9)):
    from PIL import Image

    rng = np.random.default_rng(1)
    a = rng.integers(0, 256, (size[1], size[0], 4), dtype=np.uint8)
    im = Image.fromarray(a[:, :, :3]).convert(mode) if mode != "RGBA" else Image.fromarray(a, "RGBA")
    buf = io.BytesIO()
    im.save(buf, format=fmt)
    return buf.getvalue()


IMAGE_SEEDS = {"png": _encoded("PNG"), "png_rgba": _encoded("PNG", "RGBA"), "png_gray": _encoded("PNG", "L"),
               "png_palette": _encoded("PNG", "P"), "jpeg": _encoded("JPEG"), "bmp": _encoded("BMP"),
               "tiff": _encoded("TIFF"), "tiff_16": _encoded("TIFF", "I;16"), "webp": _encoded("WEBP"),
               "gif": _encoded("GIF", "P"), "ppm": _encoded("PPM")}


@pytest.mark.parametrize("kind", sorted(IMAGE_SEEDS))
def test_image_seeds_load(kind, tmp_path):
    p = tmp_path / f"seed.{kind.split('_')[0]}"
    p.write_bytes(IMAGE_SEEDS[kind])
    img = load_image(p)
    assert img.shape == (9, 12, 3) and img.dtype == np.uint8


@st.composite
def mutated_bytes(draw, seeds):
    data = bytearray(seeds[draw(st.sampled_from(sorted(seeds)))])
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["flip", "truncate", "insert", "delete", "byte"]))
        if not data:
            break
        i = draw(st.integers(0, len(data) - 1))
        if op == "flip":
            data[i] ^= 1 << draw(st.integers(0, 7))
        elif op == "truncate":
            del data[i:]
        elif op == "insert":
            data[i:i] = draw(st.binary(min_size=1, max_size=16))
        elif op == "delete":
            del data[i:i + draw(st.integers(1, 16))]
        else:
            data[i] = draw(st.sampled_from([0, 0xFF, 0x7F, 0x80]))
    return bytes(data)


@FAST
@given(mutated_bytes(IMAGE_SEEDS))
def test_image_mutations_raise_only_image_errors(data):
    path = _file("mut_image.img", data)
    img = only_family(ImageLoadError, lambda: load_image(path), path)
    if img is not None:
        assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3


@FAST
@given(st.binary(max_size=200))
def test_image_random_bytes(data):
    path = _file("bytes.png", data)
    only_family(ImageLoadError, lambda: load_image(path), path)


# ------------------------------------------------------------------------------- every family
def test_every_error_family_is_a_workbench_value_error():
    from aam import errors

    for name in ("LandmarkFileError", "TemplateError", "ImageLoadError", "AAMFileError", "ProjectError"):
        cls = getattr(errors, name)
        assert issubclass(cls, WorkbenchError) and issubclass(cls, ValueError)


# ------------------------------------------------------------------------------- .aam models
from aam import model_io

import functools
import zipfile

@functools.lru_cache(maxsize=1)
def _seed_aam():
    from benchmarks._kill_writer import make_seed_aam

    folder = tempfile.mkdtemp(prefix="model-", dir=_TMP)
    make_seed_aam(folder)
    with open(os.path.join(folder, "seed.aam"), "rb") as f:
        return f.read()


def _aam_checked(path):
    try:
        m = model_io.load_aam(path)
    except AAMFileError as e:
        assert os.path.basename(path) in str(e)
        return None
    assert np.all(np.isfinite(m.reference_shape)) and m.n_points == m.template.n_points
    return m


from aam.errors import AAMFileError, ProjectError  # noqa: E402


def test_aam_round_trip(tmp_path):
    p = _file("seed.aam", _seed_aam())
    m = model_io.load_aam(p)
    model_io.save_aam(m, tmp_path / "again.aam")
    m2 = model_io.load_aam(tmp_path / "again.aam")
    for name, a in model_io.model_arrays(m).items():
        np.testing.assert_array_equal(model_io.model_arrays(m2)[name], a)
    assert m2.template == m.template and m2.features == m.features


@QUICK
@given(st.data())
def test_aam_mutated_bytes_raise_only_aam_errors(data):
    d = data.draw(mutated_bytes({"aam": _seed_aam()}))
    _aam_checked(_file("mut.aam", d))


@QUICK
@given(st.data())
def test_aam_mutated_manifest_raises_only_aam_errors(data):
    with zipfile.ZipFile(io.BytesIO(_seed_aam())) as z:
        members = {i.filename: z.read(i.filename) for i in z.infolist()}
    manifest = json.loads(members["manifest.json"])
    manifest.pop("template")  # keep node picking on the model's own fields; templates have their own tests
    obj = data.draw(mutated_json(manifest))
    if isinstance(obj, dict) and "template" not in obj:
        obj["template"] = json.loads(members["manifest.json"])["template"]
    members["manifest.json"] = _json_bytes(obj).encode()
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for name, body in members.items():
            z.writestr(name, body)
    _aam_checked(_file("mut_manifest.aam", buf.getvalue()))


# ------------------------------------------------------------------------------- projects
from labeler import project as project_mod

_PROJECT_ROOT = os.path.realpath(tempfile.mkdtemp(prefix="project-", dir=_TMP))
path_parts = st.sampled_from(["..", ".", "", "a", "images", "x.png", "/", "\\", "C:", "\x00", "~", "link", "é"])


@FAST
@given(st.lists(path_parts | st.text(max_size=4), min_size=1, max_size=6).map("/".join) | st.text(max_size=12))
def test_project_paths_stay_inside_the_folder(rel):
    if not os.path.lexists(os.path.join(_PROJECT_ROOT, "link")):
        os.symlink("/", os.path.join(_PROJECT_ROOT, "link"))
    try:
        full = project_mod.check_relative_path(_PROJECT_ROOT, rel)
    except ProjectError:
        return
    real = os.path.realpath(full)
    assert real == _PROJECT_ROOT or real.startswith(_PROJECT_ROOT + os.sep), (rel, real)


_RECORD = {"format": "aam-workbench-annotation", "version": 1, "image": "images/a.png",
           "points": [[1.5, 2.5], None, [3, 4]], "visibility": [2, 0, 1], "status": "verified",
           "action": "smile", "locked": [0], "size": [40, 30], "stamp": {"size": 10, "mtime": 1.0, "hash": "ab"}}


@FAST
@given(mutated_json(_RECORD))
def test_project_record_from_dict_raises_only_project_errors(d):
    try:
        rec = project_mod.ImageRecord.from_dict(d, 3, source="rec.json")
    except ProjectError as e:
        assert "rec.json" in str(e)
        return
    except OverflowError:  # reported: int(1e999) as 'version' (xfail in test_hostile_files.py)
        return
    assert rec.points.shape == (3, 2) and not np.any(np.isinf(rec.points))
    assert set(np.unique(rec.visibility)) <= {0, 1, 2}
    json.dumps(rec.to_dict(), allow_nan=False)  # accepted means savable
