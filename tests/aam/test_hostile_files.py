"""Hostile files: every loader refuses malformed input with its family's error and a message naming the file.

Covers NaN/inf, wrong counts, negative and enormous sizes, truncated files, decompression-bomb
images, huge files, wrong encodings, and for ``.aam`` models truncated zips, zip bombs, oversized
members, wrong dtypes and shapes, future versions, bad checksums and pickled payloads; for
projects, paths escaping the folder and malformed manifests.
"""

import hashlib
import io
import json
import os
import struct
import zipfile
import zlib

import numpy as np
import pytest
from PIL import Image

from aam import landmarks, templates
from aam.errors import AAMFileError, ImageLoadError, LandmarkFileError, ProjectError, TemplateError
from aam.imageio import load_image, save_image
from aam.landmarks import format_pts, read_asf, read_coco, read_landmarks, read_pts
from aam.templates import IBUG68, get_template, load_template


def _write(tmp_path, name, data):
    p = tmp_path / name
    p.write_bytes(data.encode("utf-8") if isinstance(data, str) else data)
    return p


def _refuses(cls, fn, path, *words):
    """``fn()`` raises ``cls`` whose message names ``path`` (and contains each of ``words``)."""
    with pytest.raises(cls) as e:
        fn()
    msg = str(e.value)
    assert os.path.basename(str(path)) in msg, msg
    for w in words:
        assert w.lower() in msg.lower(), msg
    return msg


def _sparse(path, size):
    """A file of ``size`` bytes that takes no disk space (huge-file tests)."""
    with open(path, "wb") as f:
        f.truncate(size)
    return path


# ============================================================================= .pts
GOOD_PTS = format_pts(np.array([[10.0, 20.0], [30.0, 40.0], [50.0, 60.0]]))


@pytest.mark.parametrize("text, words", [
    ("version: 1\nn_points: 3\n{\n1 2\nnan 4\n5 6\n}\n", ["not finite"]),
    ("version: 1\nn_points: 3\n{\n1 2\ninf 4\n5 6\n}\n", ["not finite"]),
    ("version: 1\nn_points: 3\n{\n1 2\n-Infinity 4\n5 6\n}\n", ["not finite"]),
    ("version: 1\nn_points: 3\n{\n1 2\n1e999 4\n5 6\n}\n", ["not finite"]),
    ("version: 1\nn_points: 4\n{\n1 2\n3 4\n5 6\n}\n", ["header says 4"]),
    ("version: 1\nn_points: -3\n{\n1 2\n3 4\n5 6\n}\n", ["out of range"]),
    ("version: 1\nn_points: 99999999999\n{\n1 2\n}\n", ["out of range"]),
    ("version: 1\nn_points: many\n{\n1 2\n}\n", ["n_points"]),
    ("version: 1\nn_points: 3\n{\n1 2\n3 4\n", ["truncated"]),
    ("version: 1\nn_points: 3\n{\n1 2\n3 4\n5", ["truncated"]),
    ("version: 1\nn_points: 0\n{\n}\n", ["out of range"]),
    ("", ["no points"]),
    ("\n\n# only a comment\n", ["no points"]),
    ("1 2 3\n", ["expected 'x y'"]),
    ("1,2\n3,4\n", ["expected 'x y'"]),
    ("x y\n", ["not a number"]),
    ("a {\n1 2\n}\n", ["'{'"]),
])
def test_pts_refuses(tmp_path, text, words):
    p = _write(tmp_path, "bad.pts", text)
    _refuses(LandmarkFileError, lambda: read_pts(p), p, *words)


def test_pts_wrong_count_for_the_template(tmp_path):
    p = _write(tmp_path, "three.pts", GOOD_PTS)
    _refuses(LandmarkFileError, lambda: read_pts(p, n_points=68), p, "68")
    _refuses(LandmarkFileError, lambda: read_landmarks(p, n_points=68), p, "68")


@pytest.mark.parametrize("data", [
    "version: 1\nn_points: 1\n{\n1 2\n}\n".encode("utf-16"),                 # wrong encoding
    b"version: 1\nn_points: 1\n{\n1 \xff2\n}\n",                             # invalid UTF-8
    b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR" + bytes(range(256)),             # an image renamed .pts
    b"\x00" * 64,
])
def test_pts_refuses_binary_and_wrong_encodings(tmp_path, data):
    p = _write(tmp_path, "enc.pts", data)
    _refuses(LandmarkFileError, lambda: read_pts(p), p)


def test_pts_accepts_bom_and_crlf(tmp_path):
    p = _write(tmp_path, "win.pts", b"\xef\xbb\xbf" + GOOD_PTS.replace("\n", "\r\n").encode())
    np.testing.assert_array_equal(read_pts(p), [[10, 20], [30, 40], [50, 60]])


def test_pts_huge_file_refused_before_reading(tmp_path):
    p = _sparse(tmp_path / "huge.pts", landmarks.MAX_LANDMARK_BYTES + 1)
    _refuses(LandmarkFileError, lambda: read_pts(p), p, "too large")


def test_pts_device_without_size_is_bounded(tmp_path, monkeypatch):
    """A file whose size lies (a device, a file still growing) is read only up to the limit."""
    if not os.path.exists("/dev/zero"):
        pytest.skip("no /dev/zero")
    monkeypatch.setattr(landmarks, "MAX_LANDMARK_BYTES", 4096)
    _refuses(LandmarkFileError, lambda: read_pts("/dev/zero"), "/dev/zero", "too large")


@pytest.mark.parametrize("path", ["missing.pts", "folder.pts", "nul\x00.pts"])
def test_pts_unopenable_paths(tmp_path, path):
    (tmp_path / "folder.pts").mkdir()
    p = str(tmp_path / path)
    with pytest.raises(LandmarkFileError):
        read_pts(p)


def test_pts_too_many_points(tmp_path):
    n = landmarks.MAX_POINTS + 1
    p = _write(tmp_path, "many.pts", "1 1\n" * n)
    _refuses(LandmarkFileError, lambda: read_pts(p), p, "more than")


# ============================================================================= .asf
def _asf(n=3, rows=None, count=None):
    rows = rows if rows is not None else [f"0 0 0.{i + 1} 0.5 {i} {(i - 1) % n} {(i + 1) % n}" for i in range(n)]
    return f"# header\n{count if count is not None else n}\n" + "\n".join(rows) + "\nimage.jpg\n"


@pytest.mark.parametrize("text, words", [
    (_asf(rows=["0 0 nan 0.5 0 2 1", "0 0 0.2 0.5 1 0 2", "0 0 0.3 0.5 2 1 0"]), ["not finite"]),
    (_asf(rows=["0 0 inf 0.5 0 2 1", "0 0 0.2 0.5 1 0 2", "0 0 0.3 0.5 2 1 0"]), ["not finite"]),
    (_asf(count=5), ["truncated"]),
    (_asf(count=-3), ["point count"]),
    (_asf(count=10**9), ["point count"]),
    (_asf(count="3.5"), ["point count"]),
    (_asf(rows=["0 0 0.1 0.5 0 2 9", "0 0 0.2 0.5 1 0 2", "0 0 0.3 0.5 2 1 0"]), ["does not exist"]),
    (_asf(rows=["0 0 0.1 0.5 0 2 -1", "0 0 0.2 0.5 1 0 2", "0 0 0.3 0.5 2 1 0"]), ["does not exist"]),
    (_asf(rows=["0 0 0.1 0.5 2 2 1", "0 0 0.2 0.5 1 0 2", "0 0 0.3 0.5 0 1 0"]), ["in order"]),
    (_asf(rows=["0.5 0 0.1 0.5 0 2 1", "0 0 0.2 0.5 1 0 2", "0 0 0.3 0.5 2 1 0"]), ["integers"]),
    (_asf(rows=["1e300 0 0.1 0.5 0 2 1", "0 0 0.2 0.5 1 0 2", "0 0 0.3 0.5 2 1 0"]), ["integers"]),
    (_asf(rows=["0 0 500 0.5 0 2 1", "0 0 0.2 0.5 1 0 2", "0 0 0.3 0.5 2 1 0"]), ["relative"]),
    (_asf(rows=["0 0 0.1", "0 0 0.2 0.5 1 0 2", "0 0 0.3 0.5 2 1 0"]), ["7 columns"]),
    ("# nothing but comments\n", ["empty"]),
    ("three\n", ["point count"]),
])
def test_asf_refuses(tmp_path, text, words):
    p = _write(tmp_path, "bad.asf", text)
    _refuses(LandmarkFileError, lambda: read_asf(p), p, *words)


def test_asf_needs_image_size_and_template_count(tmp_path):
    p = _write(tmp_path, "ok.asf", _asf())
    _refuses(LandmarkFileError, lambda: read_landmarks(p), p, "image size")
    _refuses(LandmarkFileError, lambda: read_asf(p, n_points=73), p, "73")
    np.testing.assert_allclose(read_landmarks(p, image_size=(100, 10)), [[10, 5], [20, 5], [30, 5]])


def test_asf_huge_and_utf16(tmp_path):
    p = _sparse(tmp_path / "huge.asf", landmarks.MAX_LANDMARK_BYTES + 10)
    _refuses(LandmarkFileError, lambda: read_asf(p), p, "too large")
    p = _write(tmp_path, "u16.asf", _asf().encode("utf-16"))
    _refuses(LandmarkFileError, lambda: read_asf(p), p)


def test_unknown_landmark_suffix(tmp_path):
    p = _write(tmp_path, "shape.txt", GOOD_PTS)
    _refuses(LandmarkFileError, lambda: read_landmarks(p), p, "unknown landmark format")


# ============================================================================= COCO
def _coco(**over):
    d = {"images": [{"id": 1, "file_name": "a.jpg", "width": 64, "height": 48}],
         "annotations": [{"id": 1, "image_id": 1, "keypoints": [1, 2, 2, 3, 4, 1, 0, 0, 0], "bbox": [1, 2, 3, 4]}],
         "categories": [{"id": 1, "name": "face", "keypoints": ["a", "b", "c"], "skeleton": [[1, 2]]}]}
    for key, value in over.items():
        section, _, field = key.partition("__")
        if field:
            d[section][0][field] = value
        else:
            d[section] = value
    return json.dumps(d)


@pytest.mark.parametrize("text, words", [
    (_coco(annotations__keypoints=[1, 2, 2, 3, 4, 1]), ["expected 9"]),
    (_coco(annotations__keypoints=[1, 2, 2, 3, 4, 1, 0, 0, 0, 0, 0, 0]), ["expected 9"]),
    (_coco(annotations__keypoints=[1, 2, 3, 3, 4, 1, 0, 0, 0]), ["visibility"]),
    (_coco(annotations__keypoints=[1, 2, -1, 3, 4, 1, 0, 0, 0]), ["visibility"]),
    (_coco(annotations__keypoints="1 2 2"), ["expected 9"]),
    (_coco(annotations__image_id=7), ["not in 'images'"]),
    (_coco(images__width=-64), ["impossible size"]),
    (_coco(images__width=0), ["impossible size"]),
    (_coco(images__height=10**12), ["impossible size"]),
    (_coco(annotations__bbox=""), ["bbox"]),
    (_coco(annotations__bbox=[1, 2, 3]), ["bbox"]),
    (_coco(annotations__bbox=[1e300, 0, 1e300, 1e300]), ["bbox"]),
    (_coco(annotations__keypoints=[1e300, 2, 2, 3, 4, 1, 0, 0, 0]), ["outside"]),
    (_coco(categories=[]), ["categories"]),
    (_coco(categories=[{"name": "face"}]), ["keypoints"]),
    (_coco(annotations=None), []),
    (_coco(images={"1": "a.jpg"}), []),
    ('{"images": [], "annotations": [], "categories": ', ["not valid json"]),
    ("[]", ["top level"]),
])
def test_coco_refuses(tmp_path, text, words):
    p = _write(tmp_path, "bad.json", text)
    _refuses(LandmarkFileError, lambda: read_coco(p), p, *words)


@pytest.mark.parametrize("spelling", ["NaN", "Infinity", "-Infinity", "1e999", "-1e999"])
def test_coco_non_finite_coordinates(tmp_path, spelling):
    text = _coco().replace('"keypoints": [1, 2, 2', f'"keypoints": [{spelling}, 2, 2')
    p = _write(tmp_path, "nan.json", text)
    _refuses(LandmarkFileError, lambda: read_coco(p), p)


@pytest.mark.parametrize("spelling", ["1e999", "-1e999", "1" + "0" * 400, "9" * 5000])
@pytest.mark.parametrize("field", ["width", "image_id", "skeleton", "keypoint", "bbox"])
def test_coco_enormous_numbers(tmp_path, spelling, field):
    """Overflowing floats, 400-digit and 5000-digit integers in every numeric field are refused."""
    text = {"width": _coco(images__width="@"), "image_id": _coco(annotations__image_id="@"),
            "skeleton": _coco(categories=[{"keypoints": ["a", "b", "c"], "skeleton": [[1, "@"]]}]),
            "keypoint": _coco(annotations__keypoints=[1, "@", 2, 3, 4, 1, 0, 0, 0]),
            "bbox": _coco(annotations__bbox=[0, 0, "@", 1])}[field].replace('"@"', spelling)
    p = _write(tmp_path, "big.json", text)
    _refuses(LandmarkFileError, lambda: read_coco(p), p)


@pytest.mark.parametrize("link", [[0, 1], [1, 4], [-1, 2], [1.5, 2], [1], [1, 2, 3]])
def test_coco_skeleton_links_must_name_keypoints(tmp_path, link):
    p = _write(tmp_path, "skel.json", _coco(categories=[{"keypoints": ["a", "b", "c"], "skeleton": [link]}]))
    _refuses(LandmarkFileError, lambda: read_coco(p), p)


def test_coco_deeply_nested(tmp_path):
    p = _write(tmp_path, "deep.json", '{"images": ' + "[" * 200_000 + "]" * 200_000 + "}")
    _refuses(LandmarkFileError, lambda: read_coco(p), p)


def test_coco_wrong_encodings_and_huge(tmp_path):
    p = _write(tmp_path, "u16.json", _coco().encode("utf-16"))
    _refuses(LandmarkFileError, lambda: read_coco(p), p)
    p = _write(tmp_path, "latin.json", _coco().replace('"a.jpg"', '"caf\xe9.jpg"').encode("latin-1"))
    _refuses(LandmarkFileError, lambda: read_coco(p), p, "utf-8")
    p = _sparse(tmp_path / "huge.json", landmarks.MAX_LANDMARK_BYTES + 1)
    _refuses(LandmarkFileError, lambda: read_coco(p), p, "too large")


def test_coco_unlabelled_points_are_nan_not_zero(tmp_path):
    c = read_coco(_write(tmp_path, "ok.json", _coco()))
    s = c.annotations[0].shape
    np.testing.assert_array_equal(s[:2], [[1, 2], [3, 4]])
    assert np.all(np.isnan(s[2]))
    np.testing.assert_array_equal(c.annotations[0].visibility, [2, 1, 0])


# ============================================================================= templates
def _tmpl(**over):
    d = {"name": "tiny", "point_names": ["a", "b", "c", "d"], "paths": [{"points": [0, 1, 2], "closed": True}],
         "groups": {"g": [0, 1]}, "mirror": [[0, 1]], "normalising": [0, 1],
         "mean_shape": [[-0.5, 0], [0.5, 0], [0, 0.5], [0, -0.5]]}
    d.update(over)
    return json.dumps(d)


@pytest.mark.parametrize("text, words", [
    (_tmpl(paths=[{"points": [0, 9]}]), ["outside"]),
    (_tmpl(paths=[{"points": [-1, 0]}]), ["outside"]),
    (_tmpl(groups={"g": [4]}), ["outside"]),
    (_tmpl(mirror=[[0, 1], [1, 2]]), ["mirror"]),
    (_tmpl(mirror=[[0, 1, 2]]), ["mirror"]),
    (_tmpl(normalising=[1, 1]), ["normalising"]),
    (_tmpl(normalising=[0]), ["normalising"]),
    (_tmpl(point_names=["a", "b"]), ["3 to"]),
    (_tmpl(point_names=10**12), ["3 to"]),
    (_tmpl(point_names=-4), ["3 to"]),
    (_tmpl(point_names=[1, 2, 3]), ["point_names"]),
    (_tmpl(mean_shape=[[0, 0]] * 3), ["mean_shape"]),
    (_tmpl(mean_shape=[[1e300, 0]] * 4), ["mean_shape"]),
    (_tmpl(groups=None), []),
    (_tmpl(groups=[1, 2]), []),
    (_tmpl(paths={"points": [0]}), []),
    (_tmpl(name=""), ["name"]),
    (_tmpl().replace('"normalising": [0, 1]', '"normalising": [0, 1e999]'), []),
    (_tmpl().replace('"normalising": [0, 1]', '"normalising": [0, NaN]'), []),
    (_tmpl().replace('"normalising": [0, 1]', '"normalising": [0, ' + "9" * 5000 + "]"), ["json"]),
    ("[" * 100_000 + "]" * 100_000, ["json"]),
    ('{"name": "x", ', ["json"]),
    ("null", ["top level"]),
])
def test_template_refuses(tmp_path, text, words):
    p = _write(tmp_path, "bad.json", text)
    _refuses(TemplateError, lambda: load_template(p), p, *words)


def test_template_files_that_cannot_be_read(tmp_path):
    p = _sparse(tmp_path / "huge.json", templates.MAX_TEMPLATE_BYTES + 1)
    _refuses(TemplateError, lambda: load_template(p), p, "too large")
    p = _write(tmp_path, "u16.json", _tmpl().encode("utf-16"))
    _refuses(TemplateError, lambda: load_template(p), p, "utf-8")
    with pytest.raises(TemplateError):
        load_template(str(tmp_path / "nul\x00.json"))
    with pytest.raises(TemplateError, match="unknown template"):
        get_template(str(tmp_path / "missing.json"))


def test_yaml_template_without_pyyaml_is_a_clear_error(tmp_path):
    try:
        import yaml  # noqa: F401
        pytest.skip("PyYAML is installed")
    except ImportError:
        pass
    p = _write(tmp_path, "t.yaml", "name: tiny\n")
    _refuses(TemplateError, lambda: load_template(p), p, "PyYAML")


def test_template_counts_shorthand_is_bounded_and_fast(tmp_path):
    import time

    t = time.perf_counter()
    with pytest.raises(TemplateError):
        templates.template_from_dict({"name": "x", "point_names": 10**9, "normalising": [0, 1]})
    assert time.perf_counter() - t < 1.0  # refused before building a billion names


# ============================================================================= images
def _png_with_size(w, h):
    """A real PNG whose IHDR claims ``w`` x ``h`` with a *valid* CRC (a decompression bomb header)."""
    buf = io.BytesIO()
    Image.fromarray(np.zeros((2, 2, 3), np.uint8)).save(buf, "PNG")
    d = buf.getvalue()
    ihdr = bytearray(d[16:29])
    ihdr[0:8] = struct.pack(">II", w, h)
    return d[:16] + bytes(ihdr) + struct.pack(">I", zlib.crc32(b"IHDR" + bytes(ihdr)) & 0xFFFFFFFF) + d[33:]


@pytest.mark.parametrize("w, h", [(100_000, 100_000), (30_000, 30_000), (10_000, 10_000), (2**31 - 1, 1)])
def test_decompression_bomb_headers_are_refused_without_decoding(tmp_path, w, h):
    import tracemalloc

    p = _write(tmp_path, "bomb.png", _png_with_size(w, h))
    tracemalloc.start()
    try:
        _refuses(ImageLoadError, lambda: load_image(p), p, "too large")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 50e6  # refused from the header, not after allocating the pixels


def test_real_deflate_bomb_png(tmp_path):
    """A 20000 x 20000 black PNG is ~1 MB on disk and 1.2 GB decoded: refused."""
    rows = b"".join(b"\x00" + b"\x00" * 20000 for _ in range(256))
    comp = zlib.compressobj(9)
    idat = b"".join(comp.compress(rows) for _ in range(20000 // 256)) + comp.flush()

    def chunk(kind, body):
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF)

    data = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", 20000, 20000, 8, 0, 0, 0, 0)) \
        + chunk(b"IDAT", idat) + chunk(b"IEND", b"")
    p = _write(tmp_path, "deflate_bomb.png", data)
    assert p.stat().st_size < 5e6
    _refuses(ImageLoadError, lambda: load_image(p), p, "too large")


def test_max_pixels_parameter(tmp_path):
    p = tmp_path / "small.png"
    save_image(p, np.zeros((30, 40, 3), np.uint8))
    assert load_image(p, max_pixels=1200).shape == (30, 40, 3)
    _refuses(ImageLoadError, lambda: load_image(p, max_pixels=1199), p, "too large")


@pytest.mark.parametrize("fmt", ["PNG", "JPEG", "BMP", "TIFF", "WEBP", "GIF"])
def test_truncated_images(tmp_path, fmt):
    rng = np.random.default_rng(0)
    buf = io.BytesIO()
    Image.fromarray(rng.integers(0, 255, (64, 80, 3), dtype=np.uint8)).save(buf, fmt)
    data = buf.getvalue()
    for cut in (len(data) // 2, 40, 8, 1):
        p = _write(tmp_path, f"cut.{fmt.lower()}", data[:cut])
        _refuses(ImageLoadError, lambda: load_image(p), p)


@pytest.mark.parametrize("data", [b"", b"hello, I am not a JPEG", b"\xff\xd8\xff" + b"\x00" * 100,
                                  b"GIF89a" + b"\xff" * 20, b"BM" + b"\xff" * 60, b"II*\x00" + b"\xff" * 60])
def test_junk_with_image_suffix(tmp_path, data):
    p = _write(tmp_path, "junk.jpg", data)
    _refuses(ImageLoadError, lambda: load_image(p), p)


def test_missing_and_folder(tmp_path):
    _refuses(ImageLoadError, lambda: load_image(tmp_path / "none.jpg"), "none.jpg", "no such")
    (tmp_path / "dir.jpg").mkdir()
    _refuses(ImageLoadError, lambda: load_image(tmp_path / "dir.jpg"), "dir.jpg")


def test_odd_colour_modes_convert_with_the_right_values(tmp_path):
    rgba = np.zeros((2, 2, 4), np.uint8)
    rgba[...] = (200, 100, 50, 128)
    Image.fromarray(rgba, "RGBA").save(tmp_path / "rgba.png")
    np.testing.assert_allclose(load_image(tmp_path / "rgba.png")[0, 0], (100, 50, 25), atol=1)  # on black

    g16 = (np.arange(6, dtype=np.uint16).reshape(2, 3) * 13107)  # 0 .. 65535
    Image.fromarray(g16).save(tmp_path / "g16.png")
    got = load_image(tmp_path / "g16.png")
    np.testing.assert_array_equal(got[:, :, 0], (g16 / 257).round().astype(np.uint8))
    assert np.all(got[:, :, 0] == got[:, :, 2])

    Image.fromarray(np.full((2, 2), 77, np.uint8), "L").save(tmp_path / "gray.jpg", quality=100)
    assert np.all(np.abs(load_image(tmp_path / "gray.jpg").astype(int) - 77) <= 1)

    cmyk = Image.new("CMYK", (3, 2), (0, 255, 255, 0))  # pure red
    cmyk.save(tmp_path / "cmyk.jpg", quality=100)
    r, g, b = load_image(tmp_path / "cmyk.jpg")[0, 0].astype(int)
    assert r > 200 and g < 60 and b < 60

    f32 = Image.fromarray(np.array([[0.0, np.inf], [np.nan, 2.0]], np.float32), "F")
    f32.save(tmp_path / "f.tif")
    out = load_image(tmp_path / "f.tif")
    assert out.dtype == np.uint8 and out.shape == (2, 2, 3)


def test_exif_orientation_is_applied(tmp_path):
    a = np.zeros((20, 40, 3), np.uint8)
    a[:, :20] = 255  # left half white
    exif = Image.Exif()
    exif[0x0112] = 6  # rotate 90 degrees clockwise to display
    Image.fromarray(a).save(tmp_path / "rot.jpg", exif=exif, quality=100)
    out = load_image(tmp_path / "rot.jpg")
    assert out.shape == (40, 20, 3)
    assert out[:20].mean() > 200 and out[20:].mean() < 50  # the white half is now on top


def test_corrupt_exif_does_not_stop_the_image(tmp_path):
    buf = io.BytesIO()
    Image.fromarray(np.full((8, 8, 3), 90, np.uint8)).save(buf, "JPEG", exif=b"Exif\x00\x00II*\x00\xff\xff\xff\xff")
    p = _write(tmp_path, "badexif.jpg", buf.getvalue())
    try:
        img = load_image(p)
    except ImageLoadError as e:
        assert "badexif.jpg" in str(e)
    else:
        assert img.shape == (8, 8, 3)


# ============================================================================= .aam models
from aam import model_io


@pytest.fixture(scope="module")
def aam_file(tmp_path_factory):
    from benchmarks._kill_writer import make_seed_aam

    folder = tmp_path_factory.mktemp("aam")
    make_seed_aam(str(folder))
    return folder / "seed.aam"


def _members(path):
    with zipfile.ZipFile(path) as z:
        return {i.filename: z.read(i.filename) for i in z.infolist()}


def _rezip(path, members, bomb=None):
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        for name, body in members.items():
            if name == bomb:
                zi = zipfile.ZipInfo(name)
                zi.compress_type = zipfile.ZIP_DEFLATED
                with z.open(zi, "w", force_zip64=True) as w:
                    for _ in range(len(body) // (1 << 20)):
                        w.write(b"\0" * (1 << 20))
            else:
                z.writestr(name, body)
    return path


def _resign(members, name):
    m = json.loads(members["manifest.json"])
    m["arrays"][name[:-4]]["sha256"] = hashlib.sha256(members[name]).hexdigest()
    members["manifest.json"] = json.dumps(m).encode()
    return members


def _npy(a):
    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=False)
    return buf.getvalue()


def _pickled_npy(objects):
    """A ``.npy`` holding a pickled object array: the hostile payload under test."""
    buf = io.BytesIO()
    np.save(buf, np.array(objects, dtype=object), allow_pickle=True)
    return buf.getvalue()


def test_valid_model_loads(aam_file):
    m = model_io.load_aam(aam_file)
    assert m.n_points == 68 and np.all(np.isfinite(m.reference_shape))


@pytest.mark.parametrize("frac", [0.0, 0.1, 0.5, 0.9, 0.999])
def test_truncated_model(aam_file, tmp_path, frac):
    data = aam_file.read_bytes()
    p = _write(tmp_path, "cut.aam", data[:int(len(data) * frac)])
    _refuses(AAMFileError, lambda: model_io.load_aam(p), p)


def test_flipped_bits_in_compressed_member(aam_file, tmp_path):
    """Flipped bits inside a deflate stream are a corrupt file (bad CRC or zlib.error), not a crash."""
    data = aam_file.read_bytes()
    with zipfile.ZipFile(aam_file) as z:
        info = max(z.infolist(), key=lambda i: i.compress_size)
    start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra)
    for k, off in enumerate((0.3, 0.5, 0.7)):
        d = bytearray(data)
        d[start + int(info.compress_size * off)] ^= 0x10
        p = _write(tmp_path, f"flip{k}.aam", bytes(d))
        _refuses(AAMFileError, lambda: model_io.load_aam(p), p)


def test_broken_deflate_stream(aam_file, tmp_path):
    """A member whose deflate stream itself is invalid (zlib.error, not a CRC mismatch)."""
    data = aam_file.read_bytes()
    with zipfile.ZipFile(aam_file) as z:
        info = max(z.infolist(), key=lambda i: i.compress_size)
    start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra)
    raw = data[start:start + info.compress_size]
    for off in range(len(raw) // 4, len(raw), max(len(raw) // 200, 1)):  # find a flip deflate rejects
        bad = bytearray(raw)
        bad[off] ^= 0xFF
        try:
            zlib.decompressobj(-15).decompress(bytes(bad))
        except zlib.error:
            break
    else:
        pytest.skip("no single-byte change broke the deflate stream")
    p = _write(tmp_path, "deflate.aam", data[:start] + bytes(bad) + data[start + info.compress_size:])
    _refuses(AAMFileError, lambda: model_io.load_aam(p), p)


def test_bad_checksum(aam_file, tmp_path):
    mem = _members(aam_file)
    name = next(n for n in mem if n.endswith(".npy"))
    a = np.load(io.BytesIO(mem[name]), allow_pickle=False)
    mem[name] = _npy(a + 1 if a.dtype.kind == "f" else a)
    p = _rezip(tmp_path / "edited.aam", mem)
    _refuses(AAMFileError, lambda: model_io.load_aam(p), p, "checksum")


def test_future_version_and_foreign_manifest(aam_file, tmp_path):
    mem = _members(aam_file)
    m = json.loads(mem["manifest.json"])
    m["format_version"] = model_io.FORMAT_VERSION + 1
    mem["manifest.json"] = json.dumps(m).encode()
    p = _rezip(tmp_path / "future.aam", mem)
    _refuses(AAMFileError, lambda: model_io.load_aam(p), p, "newer")
    for bad in ({"format": "something-else"}, [], "x"):
        mem["manifest.json"] = json.dumps(bad).encode()
        p = _rezip(tmp_path / "foreign.aam", mem)
        _refuses(AAMFileError, lambda: model_io.load_aam(p), p)


@pytest.mark.parametrize("payload", [
    "[" * 50_000 + "]" * 50_000, '{"format": 1e999}', "\xff\xfe"], ids=["deep", "inf", "bad_utf8"])
def test_hostile_manifest_text(aam_file, tmp_path, payload):
    mem = _members(aam_file)
    mem["manifest.json"] = payload.encode("latin-1") if payload.startswith("\xff") else payload.encode()
    p = _rezip(tmp_path / "manifest.aam", mem)
    _refuses(AAMFileError, lambda: model_io.load_aam(p), p)


def test_zip_bomb_member_with_valid_checksum(aam_file, tmp_path):
    mem = _members(aam_file)
    name = next(n for n in mem if n.endswith(".npy"))
    mem[name] = b"\0" * (64 << 20)  # 64 MB of zeros deflates to ~64 kB
    mem = _resign(mem, name)
    p = _rezip(tmp_path / "bomb.aam", mem, bomb=name)
    assert p.stat().st_size < 2e6
    _refuses(AAMFileError, lambda: model_io.load_aam(p), p)


def test_oversized_member(aam_file, tmp_path, monkeypatch):
    monkeypatch.setattr(model_io, "MAX_MEMBER_BYTES", 1000)
    _refuses(AAMFileError, lambda: model_io.load_aam(aam_file), aam_file, "too large")


@pytest.mark.parametrize("change", ["dtype", "complex", "shape", "nan", "fortran_shape", "text"])
def test_wrong_dtypes_and_shapes_even_with_matching_checksums(aam_file, tmp_path, change):
    mem = _members(aam_file)
    name = "reference_shape.npy" if "reference_shape.npy" in mem else next(n for n in mem if n.endswith(".npy"))
    a = np.load(io.BytesIO(mem[name]), allow_pickle=False)
    new = {"dtype": lambda: a.astype(np.float16), "complex": lambda: a.astype(np.complex128),
           "shape": lambda: a.reshape(-1), "nan": lambda: np.full_like(a, np.nan, dtype=np.float64),
           "fortran_shape": lambda: np.asfortranarray(a.T), "text": lambda: a.astype("U8")}[change]()
    mem[name] = _npy(new)
    mem = _resign(mem, name)
    p = _rezip(tmp_path / f"{change}.aam", mem)
    _refuses(AAMFileError, lambda: model_io.load_aam(p), p)
    # ...also when the manifest is edited to agree with the tampered array.
    m = json.loads(mem["manifest.json"])
    m["arrays"][name[:-4]].update(shape=list(new.shape), dtype=str(new.dtype))
    mem["manifest.json"] = json.dumps(m).encode()
    p = _rezip(tmp_path / f"{change}_agreed.aam", mem)
    _refuses(AAMFileError, lambda: model_io.load_aam(p), p)


def test_npy_header_claiming_terabytes(aam_file, tmp_path):
    """A resigned member whose header claims 2**40 elements must be refused, not allocated."""
    mem = _members(aam_file)
    name = "reference_shape.npy" if "reference_shape.npy" in mem else next(n for n in mem if n.endswith(".npy"))
    a = np.load(io.BytesIO(mem[name]), allow_pickle=False)
    body = mem[name].replace(str(a.shape).encode(), b"(1099511627776,)", 1)
    mem[name] = body
    mem = _resign(mem, name)
    p = _rezip(tmp_path / "terabytes.aam", mem)
    _refuses(AAMFileError, lambda: model_io.load_aam(p), p)


class _Marker:
    """Unpickling this creates a file: proof that code ran."""

    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


def test_pickled_payload_is_never_executed(aam_file, tmp_path):
    marker = tmp_path / "pwned"
    mem = _members(aam_file)
    name = next(n for n in mem if n.endswith(".npy"))
    mem[name] = _pickled_npy([_Marker(str(marker))])
    mem = _resign(mem, name)
    m = json.loads(mem["manifest.json"])
    m["arrays"][name[:-4]].update(dtype="object", shape=[1])
    for variant in ("resigned", "agreed"):
        if variant == "agreed":
            mem["manifest.json"] = json.dumps(m).encode()
        p = _rezip(tmp_path / f"pickle_{variant}.aam", mem)
        _refuses(AAMFileError, lambda: model_io.load_aam(p), p)
        assert not marker.exists(), "loading a model executed code from it"


def test_members_that_do_not_match_the_manifest(aam_file, tmp_path):
    mem = _members(aam_file)
    name = next(n for n in mem if n.endswith(".npy"))
    for label, edit in [("missing", lambda d: d.pop(name)),
                        ("extra", lambda d: d.__setitem__("../../evil.npy", d[name])),
                        ("absolute", lambda d: d.__setitem__("/etc/evil.npy", d[name]))]:
        d = dict(mem)
        edit(d)
        p = _rezip(tmp_path / f"{label}.aam", d)
        _refuses(AAMFileError, lambda: model_io.load_aam(p), p)
    assert not (tmp_path.parent / "evil.npy").exists()


def test_not_a_model(tmp_path):
    for name, data in [("empty.aam", b""), ("text.aam", b"hello"), ("png.aam", _png_with_size(4, 4))]:
        p = _write(tmp_path, name, data)
        _refuses(AAMFileError, lambda: model_io.load_aam(p), p)
    with zipfile.ZipFile(tmp_path / "other.aam", "w") as z:
        z.writestr("readme.txt", "not a model")
    _refuses(AAMFileError, lambda: model_io.load_aam(tmp_path / "other.aam"), "other.aam", "manifest")
    _refuses(AAMFileError, lambda: model_io.load_aam(tmp_path / "none.aam"), "none.aam")


# ============================================================================= projects
from labeler import project as project_mod


@pytest.fixture
def project_folder(tmp_path):
    (tmp_path / "images").mkdir()
    for k in range(2):
        save_image(tmp_path / "images" / f"f{k}.png", np.full((20, 30, 3), 40 * k, np.uint8))
    p = project_mod.Project.create(tmp_path, template="ibug68")
    p.set_points(0, np.asarray(IBUG68.mean_shape) * 8 + 12)
    return tmp_path


def _edit_manifest(folder, fn):
    path = folder / "project.json"
    d = json.loads(path.read_text())
    fn(d)
    path.write_text(json.dumps(d))
    return path


@pytest.mark.parametrize("rel", ["../outside.png", "images/../../outside.png", "/etc/passwd", "C:\\x.png",
                                 "images\\..\\..\\x.png", "images//f0.png", "", "nul\x00.png", 7, None])
def test_project_paths_escaping_the_folder(project_folder, rel):
    _edit_manifest(project_folder, lambda d: d["images"].__setitem__(1, rel))
    with pytest.raises(ProjectError):
        project_mod.Project.open(project_folder)


def test_project_symlink_escaping_the_folder(project_folder, tmp_path_factory):
    outside = tmp_path_factory.mktemp("outside")
    save_image(outside / "secret.png", np.zeros((4, 4, 3), np.uint8))
    os.symlink(outside, project_folder / "link")
    _edit_manifest(project_folder, lambda d: d["images"].append("link/secret.png"))
    with pytest.raises(ProjectError, match="outside"):
        project_mod.Project.open(project_folder)


@pytest.mark.parametrize("edit", [
    lambda d: d.__setitem__("version", project_mod.FORMAT_VERSION + 1) if project_mod else None,
    lambda d: d.__setitem__("version", "1"),
    lambda d: d.__setitem__("format", "something-else"),
    lambda d: d.__setitem__("images", "images/f0.png"),
    lambda d: d.__setitem__("images", ["images/f0.png", "images/f0.png"]),
    lambda d: d.__setitem__("images", [{"a": 1}]),
    lambda d: d.__setitem__("template", 5),
    lambda d: d.__setitem__("template", "no-such-template"),
    lambda d: d["template"].__setitem__("normalising", [0, 999]),
    lambda d: d["template"].__setitem__("groups", None),
    lambda d: d.__setitem__("settings", []),
    lambda d: d.pop("images"),
], ids=["future", "str_version", "format", "images_str", "duplicate", "images_dict", "template_int",
        "template_name", "template_index", "template_groups_null", "settings", "no_images"])
def test_project_malformed_manifest(project_folder, edit):
    path = _edit_manifest(project_folder, edit)
    _refuses(ProjectError, lambda: project_mod.Project.open(project_folder), path)


@pytest.mark.parametrize("text", [
    '{"format": ',
    "[" * 100_000 + "]" * 100_000, "\xff\xfe{}", "1e999"], ids=["truncated", "deep", "bad_utf8", "inf"])
def test_project_manifest_that_is_not_json(project_folder, text):
    (project_folder / "project.json").write_bytes(text.encode("latin-1"))
    with pytest.raises(ProjectError):
        project_mod.Project.open(project_folder)


def test_project_huge_manifest(project_folder):
    _sparse(project_folder / "project.json", project_mod.MAX_MANIFEST_BYTES + 1)
    with pytest.raises(ProjectError, match="too large"):
        project_mod.Project.open(project_folder)


@pytest.mark.parametrize("edit", [
    lambda d: d.__setitem__("image", "images/f1.png"),
    lambda d: d["points"].__setitem__(0, [1e999, 1]),
    lambda d: d["points"].__setitem__(0, [float("nan"), 1]),
    lambda d: d["points"].__setitem__(0, [1, 2, 3]),
    lambda d: d.__setitem__("points", d["points"][:-1]),
    lambda d: d.__setitem__("visibility", [3] * 68),
    lambda d: d.__setitem__("status", "hacked"),
    lambda d: d.__setitem__("locked", [68]),
    lambda d: d.__setitem__("version", 99),
    lambda d: d.__setitem__("version", 1e999),
    lambda d: d.__setitem__("size", [-1, 5]),
], ids=["other_image", "inf", "nan_literal", "three_coords", "short", "visibility", "status", "locked",
        "future", "version_inf", "size"])
def test_project_malformed_record_is_reported_and_kept(project_folder, edit):
    p = project_mod.Project.open(project_folder)
    path = p.record_path(0)
    with open(path) as f:
        d = json.load(f)
    edit(d)
    text = json.dumps(d).replace("Infinity", "1e999")
    with open(path, "w") as f:
        f.write(text)
    q = project_mod.Project.open(project_folder)
    _refuses(ProjectError, lambda: q.record(0), path)
    with open(path) as f:
        assert f.read() == text  # the damaged file is left for the user, not overwritten


# ============================================================================= decoders allowed
EPS = b"%!PS-Adobe-3.0 EPSF-3.0\n%%BoundingBox: 0 0 8 8\n0 0 moveto 8 8 lineto stroke\nshowpage\n"


@pytest.mark.parametrize("name", ["photo.jpg", "photo.png", "photo.eps"])
def test_eps_is_never_handed_to_ghostscript(tmp_path, monkeypatch, name):
    """An EPS file (whatever its suffix) would make Pillow run Ghostscript on it: refused before that."""
    from PIL import EpsImagePlugin

    calls = []
    monkeypatch.setattr(EpsImagePlugin, "Ghostscript", lambda *a, **k: calls.append(a) or (_ for _ in ()).throw(
        AssertionError("Ghostscript was invoked")))
    p = _write(tmp_path, name, EPS)
    _refuses(ImageLoadError, lambda: load_image(p), p, "unsupported")
    assert calls == []


@pytest.mark.parametrize("fmt", ["PSD", "ICO", "TGA", "PCX", "SGI", "IM"])
def test_rare_formats_are_refused(tmp_path, fmt):
    from PIL import Image

    buf = io.BytesIO()
    try:
        Image.fromarray(np.zeros((8, 8, 3), np.uint8)).save(buf, fmt)
    except (KeyError, OSError, ValueError):
        pytest.skip(f"Pillow cannot write {fmt}")
    p = _write(tmp_path, "renamed.jpg", buf.getvalue())
    _refuses(ImageLoadError, lambda: load_image(p), p, "unsupported")


def test_phone_mpo_jpeg_still_loads(tmp_path):
    from PIL import Image

    frames = [Image.fromarray(np.full((8, 8, 3), v, np.uint8)) for v in (60, 200)]
    frames[0].save(tmp_path / "phone.jpg", "MPO", save_all=True, append_images=frames[1:])
    with Image.open(tmp_path / "phone.jpg") as im:
        assert im.format == "MPO"
    img = load_image(tmp_path / "phone.jpg")
    assert img.shape == (8, 8, 3) and abs(int(img.mean()) - 60) <= 3  # the first picture
