"""Robustness benchmark (issue 5): fuzz every file family, kill saving processes, watch memory and load time.

Usage::

    python -m benchmarks.robustness                       # the full run (several minutes)
    python -m benchmarks.robustness --fuzz-cases 500 --kill-trials 5 --rss-seconds 5 --open-images 200

What it measures:

* **fuzz** - mutates valid files of every family (``.pts`` with and without header, ``.asf``, COCO
  JSON, templates, images in eight formats, labelling projects and, once ``aam.model_io`` exists,
  ``.aam`` models) with bit flips, truncation, insertion, deletion, splices, numeric edits, JSON
  node edits, re-encodings, image-header size edits (decompression bombs with valid CRCs) and zip
  member tampering, runs the real reader on each and counts outcomes: *handled* (the family's
  documented error), *accepted* (a value that passes the family's sanity checks and can be saved
  again) or *unhandled* (any other exception, a case over the time limit, or an accepted value
  that is invalid or cannot be written back). Seeds are real files from ``../shared/datasets``
  when present, else synthetic ones.
* **kill** - ``SIGKILL`` a real process saving every family at random moments
  (:mod:`benchmarks._kill_writer`); afterwards each file must parse and be the old or new version.
* **rss** - resident memory of the live pipeline over a looping video (``animator.live.pipeline``);
  ``null`` with a reason until that module exists.
* **open** - time to open a project of 5,000 images (``labeler.project.Project.open`` plus the
  status of every image).
* **hostile saves** (issue 17, :mod:`benchmarks._hostile`) - >= 200 save attempts on a 1 MiB tmpfs
  kept nearly full (ENOSPC anywhere in the atomic write; every annotation must stay the last
  acknowledged save, every failure must reach the user as a ``ProjectSaveError``, the journal must
  hold every unsaved edit, saving after space is freed must succeed), saves into a folder turned
  read-only or vanished, and two instances on one project (write lock, read-only second window,
  stale lock of a SIGKILLed writer taken over, per-record conflict check): keys
  ``full_disk_trials``, ``full_disk_lost_or_corrupt``, ``readonly_trials``, ``two_instance_trials``,
  ``two_instance_lost_updates`` (``full_disk`` / ``readonly`` hold ``skipped`` with the reason
  where a tmpfs cannot be mounted).

The last line printed is the JSON summary ``{"fuzz_cases", "unhandled", "kill_trials",
"lost_or_corrupt", "rss_growth_mb", "open_5000_s", ...}``.
"""

import argparse
import io
import json
import os
import random
import re
import shutil
import signal
import struct
import sys
import tempfile
import time
import traceback
import zipfile
import zlib

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DATASETS = os.environ.get("AAM_DATASETS") or os.path.join(os.path.dirname(REPO), "shared", "datasets")

CASE_TIMEOUT_S = 20.0


class CaseTimeout(BaseException):
    """Raised by the alarm when one case runs too long (BaseException so readers cannot swallow it)."""


# =============================================================================== seeds
def _dataset_files(sub, suffix, limit):
    folder = os.path.join(DATASETS, *sub)
    if not os.path.isdir(folder):
        return []
    names = sorted(n for n in os.listdir(folder) if n.lower().endswith(suffix))[:limit]
    out = []
    for n in names:
        with open(os.path.join(folder, n), "rb") as f:
            out.append((n, f.read()))
    return out


def _encode_image(arr, fmt, **kw):
    from PIL import Image

    buf = io.BytesIO()
    (arr if isinstance(arr, Image.Image) else Image.fromarray(arr)).save(buf, format=fmt, **kw)
    return buf.getvalue()


def _synthetic_images():
    from PIL import Image

    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 256, (24, 32, 3), dtype=np.uint8)
    rgb[8:16, 8:24] = (200, 120, 90)
    im = Image.fromarray(rgb)
    exif = Image.Exif()
    exif[0x0112] = 6  # rotated: exercises exif_transpose
    seeds = [("rgb.png", _encode_image(rgb, "PNG")),
             ("rgba.png", _encode_image(im.convert("RGBA"), "PNG")),
             ("gray.png", _encode_image(im.convert("L"), "PNG")),
             ("palette.png", _encode_image(im.convert("P"), "PNG")),
             ("gray16.png", _encode_image(Image.fromarray((rgb[:, :, 0].astype(np.uint16) * 257)), "PNG")),
             ("rgb.jpg", _encode_image(rgb, "JPEG", quality=80)),
             ("exif.jpg", _encode_image(im, "JPEG", exif=exif)),
             ("cmyk.jpg", _encode_image(im.convert("CMYK"), "JPEG")),
             ("progressive.jpg", _encode_image(rgb, "JPEG", progressive=True)),
             ("rgb.bmp", _encode_image(rgb, "BMP")),
             ("rgb.tif", _encode_image(rgb, "TIFF")),
             ("lzw.tif", _encode_image(rgb, "TIFF", compression="tiff_lzw")),
             ("rgb.webp", _encode_image(rgb, "WEBP")),
             ("anim.gif", _encode_image(im.convert("P"), "GIF")),
             ("rgb.ppm", _encode_image(rgb, "PPM"))]
    return seeds


def _coco_seed(shapes_list, names):
    from aam.landmarks import CocoAnnotation, CocoKeypoints, coco_dict

    anns = []
    for k, s in enumerate(shapes_list):
        vis = np.full(len(s), 2, dtype=np.uint8)
        vis[k % len(s)] = 1
        vis[(k + 5) % len(s)] = 0
        s = s.copy()
        s[vis == 0] = np.nan
        anns.append(CocoAnnotation(f"img_{k}.jpg", 640, 480, s, vis, image_id=k + 1))
    return json.dumps(coco_dict(CocoKeypoints(list(names), [[1, 2], [2, 3]], anns))).encode()


def build_seeds():
    """``{family: [(name, bytes)]}`` of valid files to mutate."""
    from aam.landmarks import format_asf, format_pts, read_pts
    from aam.templates import IBUG68, IMM73

    pts = _dataset_files(("lfpw", "testset"), ".pts", 6)
    bare = _dataset_files(("helen", "testset"), ".pts", 4)
    asf = _dataset_files(("imm_frontal",), ".asf", 6)
    jpgs = _dataset_files(("lfpw", "testset"), ".jpg", 3)
    rng = np.random.default_rng(0)
    ms = np.asarray(IBUG68.mean_shape)
    synth = [ms * 80 + 200 + rng.normal(0, 2, ms.shape) for _ in range(3)]
    if not pts:
        pts = [(f"synth_{i}.pts", format_pts(s).encode()) for i, s in enumerate(synth)]
    if not bare:
        bare = [(f"bare_{i}.pts", ("\n".join(f"{x + 1:.3f} {y + 1:.3f}" for x, y in s) + "\n").encode())
                for i, s in enumerate(synth)]
    if not asf:
        ms73 = np.asarray(IMM73.mean_shape)
        asf = [(f"synth_{i}.asf", format_asf((ms73 * 0.2 + 0.5) * [640, 480], 640, 480, template=IMM73,
                                             host_image=f"{i}.jpg").encode()) for i in range(3)]
    real_shapes = []
    for name, data in pts[:3]:
        p = os.path.join(tempfile.gettempdir(), "aam-robust-seed.pts")
        with open(p, "wb") as f:
            f.write(data)
        real_shapes.append(read_pts(p))
    coco = [("faces.json", _coco_seed(real_shapes or synth, IBUG68.point_names)),
            ("one.json", _coco_seed(synth[:1], IBUG68.point_names))]
    tmpl = [("ibug68.json", json.dumps(IBUG68.to_dict(), indent=1).encode()),
            ("imm73.json", json.dumps(IMM73.to_dict()).encode()),
            ("tiny.json", json.dumps({"name": "tiny", "point_names": 4, "paths": [{"points": [0, 1, 2], "closed": True}],
                                      "groups": {"g": [0, 1]}, "mirror": [[0, 1]], "normalising": [0, 1]}).encode())]
    images = _synthetic_images()
    from PIL import Image

    for name, data in jpgs:  # real photos, shrunk so a case stays fast
        with Image.open(io.BytesIO(data)) as im:
            im = im.convert("RGB")
            im.thumbnail((96, 96))
            images.append((name, _encode_image(im, "JPEG", quality=85)))
    return {"pts": pts, "pts_bare": bare, "asf": asf, "coco": coco, "template": tmpl, "image": images}


# =============================================================================== mutations
NASTY_NUMBERS = ["nan", "NaN", "inf", "-inf", "Infinity", "1e999", "-1e999", "1e-400", "-1", "0", "-0", "1e308",
                 "99999999999999999999", "2147483648", "-2147483649", "1.5", "0x10", "1_0", "\u0663", "", " ",
                 "1e", ".", "-", "+", "00012", "1" * 5000, "9" * 400]
NASTY_JSON = [None, True, False, 0, -1, 1.5, 10**30, -(10**30), 2**63, 1e308, -1e308, "", "x", "1", [], {}, [1],
              [[1, 2]], {"a": 1}, [None], ["1", "2"], [1e308] * 3, list(range(70)), "../../etc/passwd",
              "/etc/passwd", "a/../../b.png", "C:\\windows\\x.png", "a\\..\\..\\b.png", "images//x.png",
              "a\u0000b.png", "link_out/x.png", 9999, "ibug68", "newer", {"format": "x"}]
NUMBER_RE = re.compile(rb"-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?")


def _json_dumps_nasty(obj):
    # A real file spells inf as an overflowing literal; json.dumps would write Infinity.
    return json.dumps(obj).replace("-Infinity", "-1e999").replace("Infinity", "1e999").replace("NaN", "0").encode()


def _json_nodes(obj, prefix=(), out=None, limit=300):
    out = [] if out is None else out
    if len(out) >= limit:
        return out
    out.append(prefix)
    if isinstance(obj, dict):
        for k, v in list(obj.items())[:40]:
            _json_nodes(v, prefix + (k,), out, limit)
    elif isinstance(obj, list):
        for i, v in enumerate(obj[:8]):
            _json_nodes(v, prefix + (i,), out, limit)
    return out


def mutate_json(data, rng):
    """Parse, replace/delete/duplicate one node, serialise (falls back to bytes mutation)."""
    try:
        obj = json.loads(data.decode("utf-8-sig"))
    except (ValueError, RecursionError):
        return mutate_bytes(data, rng)
    nodes = _json_nodes(obj)
    path = rng.choice(nodes)
    op = rng.random()
    value = rng.choice(NASTY_JSON) if rng.random() < 0.7 else _random_json(rng)
    if not path:
        obj = value
    else:
        cur = obj
        for k in path[:-1]:
            cur = cur[k]
        key = path[-1]
        if op < 0.15 and isinstance(cur, (dict, list)):
            del cur[key]
        elif op < 0.25 and isinstance(cur, list):
            cur.insert(key, json.loads(json.dumps(cur[key])))
        elif op < 0.3:
            cur[key] = "[" * rng.randint(1, 3000)  # replaced below by real nesting
            return _json_dumps_nasty(obj).replace(b'"' + b"[" * len(cur[key]) + b'"', b"[" * len(cur[key]) + b"]" * len(cur[key]))
        else:
            cur[key] = value
    return _json_dumps_nasty(obj)


def _random_json(rng, depth=0):
    r = rng.random()
    if depth > 2 or r < 0.5:
        return rng.choice([rng.randint(-10**6, 10**6), rng.uniform(-1e6, 1e6), "".join(rng.choice("ab{}[]0") for _ in range(3)),
                           None, True])
    if r < 0.75:
        return [_random_json(rng, depth + 1) for _ in range(rng.randint(0, 4))]
    return {str(rng.randint(0, 9)): _random_json(rng, depth + 1) for _ in range(rng.randint(0, 3))}


def mutate_numbers(data, rng):
    """Replace one to three numeric tokens with hostile spellings."""
    spans = [m.span() for m in NUMBER_RE.finditer(data)]
    if not spans:
        return mutate_bytes(data, rng)
    out = data
    for a, b in sorted(rng.sample(spans, min(len(spans), rng.randint(1, 3))), reverse=True):
        out = out[:a] + rng.choice(NASTY_NUMBERS).encode("utf-8") + out[b:]
    return out


def mutate_lines(data, rng):
    lines = data.split(b"\n")
    i = rng.randrange(len(lines))
    op = rng.randrange(5)
    if op == 0:
        del lines[i]
    elif op == 1:
        lines.insert(i, lines[rng.randrange(len(lines))])
    elif op == 2:
        lines.insert(i, rng.choice([b"{", b"}", b"n_points: 3", b"version: 2", b"# comment", b"1 2 3", b"x y",
                                    b"n_points: 99999999", b"\x00\x00", b"1e999 1", b"73"]))
    elif op == 3:
        lines = lines[:i]
    else:
        lines[i] = lines[i].replace(b" ", b"\t") if rng.random() < 0.5 else lines[i] + b" 7"
    return b"\n".join(lines)


def mutate_encoding(data, rng):
    op = rng.randrange(5)
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        return mutate_bytes(data, rng)
    if op == 0:
        return text.encode("utf-16")
    if op == 1:
        return "\ufeff".encode() + data
    if op == 2:
        i = rng.randrange(len(data) + 1)
        return data[:i] + rng.choice([b"\xff", b"\xc3", b"\xed\xa0\x80", b"\x00", b"\xe2\x80\xa8"]) + data[i:]
    if op == 3:
        return text.encode("utf-32")
    return data.replace(b"\n", b"\r\n") if rng.random() < 0.5 else data.replace(b"\n", b"\r")


def mutate_bytes(data, rng):
    """Byte-level mutations: bit flips, special bytes, truncation, insertion, deletion, duplication."""
    d = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        if not d:
            d += bytes([rng.randrange(256)])
            continue
        op = rng.randrange(7)
        i = rng.randrange(len(d))
        if op == 0:
            for _ in range(rng.randint(1, 8)):
                j = rng.randrange(len(d))
                d[j] ^= 1 << rng.randrange(8)
        elif op == 1:
            d[i] = rng.choice([0, 0xFF, 0x7F, 0x80, 0x20, 0x0A])
        elif op == 2:
            del d[i:]
        elif op == 3:
            d[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 32)))
        elif op == 4:
            del d[i:i + rng.randint(1, 64)]
        elif op == 5:
            j = rng.randrange(len(d))
            d[i:i] = d[j:j + rng.randint(1, 64)]
        else:
            d[i:i + 4] = struct.pack("<I", rng.choice([0, 0xFFFFFFFF, 0x7FFFFFFF, 0x10000, 1 << 24]))
    return bytes(d)


def mutate_image_header(data, rng):
    """Give the image enormous, zero or negative dimensions with a *valid* header checksum."""
    big = rng.choice([0, 1, 65535, 100_000, 1 << 20, 0x7FFFFFFF, 0xFFFFFFFF])
    other = rng.choice([1, 2, 100_000, 1 << 16])
    if data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR":
        ihdr = bytearray(data[16:29])
        ihdr[0:8] = struct.pack(">II", big, other) if rng.random() < 0.5 else struct.pack(">II", other, big)
        crc = struct.pack(">I", zlib.crc32(b"IHDR" + bytes(ihdr)) & 0xFFFFFFFF)
        return data[:16] + bytes(ihdr) + crc + data[33:]
    if data[:2] == b"BM" and len(data) > 26:
        w, h = (struct.unpack("<i", struct.pack("<I", big))[0], other)
        return data[:18] + struct.pack("<ii", w, h if rng.random() < 0.5 else -h) + data[26:]
    if data[:3] == b"GIF" and len(data) > 10:
        return data[:6] + struct.pack("<HH", big & 0xFFFF, other & 0xFFFF) + data[10:]
    if data[:2] == b"\xff\xd8":
        i = data.find(b"\xff\xc0")
        if i < 0:
            i = data.find(b"\xff\xc2")
        if i > 0:
            return data[:i + 5] + struct.pack(">HH", big & 0xFFFF, other & 0xFFFF) + data[i + 9:]
    return mutate_bytes(data, rng)


def mutate_aam(data, rng):
    """Zip-level tampering of a ``.aam`` file (members dropped, replaced, mutated, bombs, bad manifests)."""
    try:
        zin = zipfile.ZipFile(io.BytesIO(data))
        members = [(i, zin.read(i.filename)) for i in zin.infolist()]
    except Exception:  # noqa: BLE001 - an already broken seed: fall back to bytes
        return mutate_bytes(data, rng)
    op = rng.randrange(10)
    names = [i.filename for i, _ in members]
    npys = [k for k, n in enumerate(names) if n.endswith(".npy")]
    man = next((k for k, n in enumerate(names) if n.endswith(".json")), None)
    if op == 0 and members:
        del members[rng.randrange(len(members))]
    elif op == 1 and man is not None:
        members[man] = (members[man][0], mutate_json(members[man][1], rng))
    elif op == 2 and npys:
        k = rng.choice(npys)
        members[k] = (members[k][0], _mutate_npy(members[k][1], rng))
    elif op == 3 and members:
        k = rng.randrange(len(members))
        members[k] = (members[k][0], mutate_bytes(members[k][1], rng))
    elif op == 4 and npys:  # a zip bomb: a member that inflates to tens or hundreds of MB
        k = rng.choice(npys[:2])  # few distinct bombs, so the cache below makes them cheap
        blocks = rng.choice([2, 40, 300])
        key = (data, k, blocks)
        if key not in _BOMBS:  # deflating 300 MB takes a second: build each bomb once
            members[k] = (members[k][0], None)  # marker: written as a bomb below
            if man is not None:  # with a matching checksum, so only the size guards can stop it
                import hashlib

                try:
                    m = json.loads(members[man][1])
                    m["arrays"][members[k][0].filename[:-4]]["sha256"] = hashlib.sha256(b"\0" * (blocks << 20)).hexdigest()
                    members[man] = (members[man][0], json.dumps(m).encode())
                except (ValueError, KeyError, TypeError):
                    pass
            _BOMBS[key] = _write_zip(members, blocks)
        return _BOMBS[key]
    elif op == 5 and members:  # duplicate or path-escaping member name
        i, b = members[rng.randrange(len(members))]
        zi = zipfile.ZipInfo(rng.choice([i.filename, "../" + i.filename, "/abs/" + i.filename]))
        members.append((zi, b))
    elif op == 6 and man is not None:  # a future format version with an otherwise valid manifest
        try:
            m = json.loads(members[man][1])
            for key in ("version", "format_version"):
                if key in m:
                    m[key] = rng.choice([999, 2, -1, "2", None, 1.5])
            members[man] = (members[man][0], json.dumps(m).encode())
        except ValueError:
            pass
    elif op == 7:
        return data[:rng.randrange(max(len(data), 1))]  # truncated zip
    elif op == 8 and npys:  # an object (pickle) array in place of a numeric one
        k = rng.choice(npys)
        buf = io.BytesIO()
        np.save(buf, np.array([{"evil": 1}, None], dtype=object), allow_pickle=True)  # the hostile payload under test
        members[k] = (members[k][0], buf.getvalue())
    else:
        return mutate_bytes(data, rng)
    if man is not None and op in (2, 4, 8) and rng.random() < 0.7:
        # A hostile file carries checksums that match its tampered arrays: re-sign them so the
        # loader's deeper checks (pickle, dtype, shape, finiteness, ranges, sizes) are reached.
        members = _resign(members, man, rng)
    return _write_zip(members, 0)


_BOMBS = {}


def _write_zip(members, bomb_blocks):
    """Zip ``[(ZipInfo, bytes or None)]``; a ``None`` body becomes ``bomb_blocks`` MiB of zeros."""
    import warnings

    out = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # duplicate member names are one of the mutations
        with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as z:
            for info, body in members:
                zi = zipfile.ZipInfo(info.filename, date_time=(2020, 1, 1, 0, 0, 0))
                zi.compress_type = zipfile.ZIP_DEFLATED
                if body is None:
                    with z.open(zi, "w", force_zip64=True) as w:
                        chunk = b"\0" * (1 << 20)
                        for _ in range(bomb_blocks):
                            w.write(chunk)
                else:
                    z.writestr(zi, body)
    return out.getvalue()


def _resign(members, man, rng):
    """Update the manifest's sha256 (and sometimes shape/dtype) of every tampered ``.npy`` member."""
    import hashlib

    try:
        m = json.loads(members[man][1])
        specs = m["arrays"]
    except (ValueError, KeyError, TypeError):
        return members
    if not isinstance(specs, dict):
        return members
    for info, body in members:
        name = info.filename[:-4] if info.filename.endswith(".npy") else None
        if name is None or body is None or not isinstance(specs.get(name), dict):
            continue
        specs[name]["sha256"] = hashlib.sha256(body).hexdigest()
        if rng.random() < 0.5:
            try:
                hdr = np.lib.format.read_array_header_1_0(_skip_magic(body))
                specs[name]["shape"], specs[name]["dtype"] = list(hdr[0]), str(hdr[2])
            except Exception:  # noqa: BLE001 - an unparsable header stays as it is
                pass
    members[man] = (members[man][0], json.dumps(m).encode())
    return members


def _skip_magic(body):
    f = io.BytesIO(body)
    np.lib.format.read_magic(f)
    return f


def _mutate_npy(b, rng):
    """Tamper with a ``.npy`` member: header dtype/shape/order, or its data."""
    try:
        arr = np.load(io.BytesIO(b), allow_pickle=False)
    except Exception:  # noqa: BLE001
        return mutate_bytes(b, rng)
    op = rng.randrange(6)
    buf = io.BytesIO()
    if op == 0:
        np.save(buf, arr.astype(rng.choice([np.float32, np.int64, np.complex128, np.uint8, "U3", bool])))
    elif op == 1:
        np.save(buf, arr.reshape(-1) if arr.ndim > 1 else arr.reshape(-1, 1))
    elif op == 2:
        np.save(buf, np.full(arr.shape, rng.choice([np.nan, np.inf, -np.inf, 1e308])))
    elif op == 3:
        np.save(buf, arr[: max(len(arr) // 2, 0)] if arr.ndim else arr)
    elif op == 4:  # header claims a bigger shape than the data holds
        return b.replace(str(arr.shape).encode(), str(tuple(s * 1000 + 7 for s in arr.shape)).encode(), 1)
    else:
        np.save(buf, np.asfortranarray(arr.T))
    return buf.getvalue()


TEXT_OPS = (mutate_bytes, mutate_numbers, mutate_lines, mutate_encoding)
JSON_OPS = (mutate_json, mutate_json, mutate_numbers, mutate_bytes, mutate_encoding)
IMAGE_OPS = (mutate_bytes, mutate_bytes, mutate_bytes, mutate_image_header)


# =============================================================================== readers
def _check(cond, what):
    if not cond:
        raise AssertionError(what)


def _accept_pts(s):
    from aam.landmarks import format_pts

    _check(isinstance(s, np.ndarray) and s.ndim == 2 and s.shape[1] == 2 and len(s) > 0, "bad array")
    _check(np.all(np.isfinite(s)), "non-finite coordinates")
    format_pts(s)


def _accept_asf(a):
    from aam.landmarks import format_asf

    n = len(a.relative)
    _check(n > 0 and np.all(np.isfinite(a.relative)), "non-finite coordinates")
    _check(np.all((a.connects_from >= 0) & (a.connects_from < n) & (a.connects_to >= 0) & (a.connects_to < n)), "bad links")
    format_asf(a.to_pixels(640, 480), 640, 480, asf=a)


def _accept_coco(c):
    from aam.landmarks import coco_dict

    for a in c.annotations:
        _check(a.shape.shape == (len(c.keypoint_names), 2), "wrong point count")
        _check(np.all(np.isfinite(a.shape[a.visibility > 0])), "labelled point not finite")
        _check(a.width > 0 and a.height > 0, "bad image size")
    json.dumps(coco_dict(c), allow_nan=False)


def _accept_template(t):
    from aam.templates import template_from_dict

    _check(t.n_points >= 3, "too few points")
    d = t.to_dict()
    json.dumps(d, allow_nan=False)
    _check(template_from_dict(d) == t, "template does not round-trip")


def _accept_image(img):
    from aam.imageio import MAX_PIXELS

    _check(isinstance(img, np.ndarray) and img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3, "not RGB8")
    _check(img.shape[0] >= 1 and img.shape[1] >= 1 and img.shape[0] * img.shape[1] <= MAX_PIXELS, "bad size")
    _check(img.flags.c_contiguous, "not contiguous")


def _families(have_project, have_aam):
    from aam.errors import AAMFileError, ImageLoadError, LandmarkFileError, ProjectError, TemplateError
    from aam.imageio import load_image
    from aam.landmarks import read_asf, read_coco, read_pts
    from aam.templates import load_template

    fams = {
        "pts": (".pts", LandmarkFileError, read_pts, _accept_pts, TEXT_OPS, 2.0),
        "pts_bare": (".pts", LandmarkFileError, read_pts, _accept_pts, TEXT_OPS, 1.0),
        "asf": (".asf", LandmarkFileError, read_asf, _accept_asf, TEXT_OPS, 1.5),
        "coco": (".json", LandmarkFileError, read_coco, _accept_coco, JSON_OPS, 2.0),
        "template": (".json", TemplateError, load_template, _accept_template, JSON_OPS, 1.5),
        "image": (".img", ImageLoadError, load_image, _accept_image, IMAGE_OPS, 3.0),
    }
    if have_project:
        fams["project"] = (None, ProjectError, None, None, JSON_OPS, 2.0)
    if have_aam:
        from aam.model_io import load_aam

        fams["aam"] = (".aam", AAMFileError, load_aam, _accept_aam, (mutate_aam, mutate_aam, mutate_aam, mutate_bytes), 2.0)
    return fams


def _accept_aam(m):
    ref = np.asarray(m.reference_shape)
    _check(ref.ndim == 2 and ref.shape[1] == 2 and np.all(np.isfinite(ref)), "bad reference shape")
    _check(m.n_points == m.template.n_points == len(ref), "point counts disagree")


# ----------------------------------------------------------------------------- project family
class ProjectSeeds:
    """A small real project (images, manifest, index, records) whose files are mutated one at a time."""

    def __init__(self, root):
        from aam.imageio import save_image
        from labeler.project import Project

        self.root = root
        src = os.path.join(root, "seed")
        os.makedirs(os.path.join(src, "images"), exist_ok=True)
        rng = np.random.default_rng(5)
        for k in range(3):
            save_image(os.path.join(src, "images", f"face_{k}.png"), rng.integers(0, 255, (40, 50, 3), dtype=np.uint8))
        p = Project.create(src, template="ibug68")
        ms = np.asarray(p.template.mean_shape) * 20 + 25
        for k in range(2):
            pts = ms.copy()
            pts[3] = np.nan
            p.set_points(k, pts, status="verified" if k == 0 else "auto", action="smile" if k == 0 else None)
        from labeler.recovery import RecoveryJournal

        journal = RecoveryJournal(src)  # unsaved edits of two images, as after a crash
        for k in range(2):
            rec = p.record(k).copy()
            rec.points = rec.points + 0.5
            journal.append(rec)
        journal.close()
        self.files = {}
        for dirpath, _, files in os.walk(src):
            for f in files:
                full = os.path.join(dirpath, f)
                rel = os.path.relpath(full, src)
                if not rel.startswith("images"):
                    with open(full, "rb") as fh:
                        self.files[rel] = fh.read()
        self.images = os.path.join(src, "images")
        self.work = os.path.join(root, "work")
        os.makedirs(self.work, exist_ok=True)
        os.symlink(tempfile.gettempdir(), os.path.join(self.work, "link_out"))
        shutil.copytree(self.images, os.path.join(self.work, "images"))

    def seeds(self):
        return sorted(self.files.items())

    def run_case(self, target, data):
        """Write the seed project with ``target`` replaced by ``data``, then open and read all of it."""
        from labeler.project import Project

        for rel, body in self.files.items():
            full = os.path.join(self.work, rel)
            os.makedirs(os.path.dirname(full), exist_ok=True)
            with open(full, "wb") as f:
                f.write(data if rel == target else body)
        p = Project.open(self.work)
        for i in range(len(p)):
            p.image_path(i)
            rec = p.record(i)
            _check(rec.points.shape == (p.template.n_points, 2), "record of wrong size")
            _check(not np.any(np.isinf(rec.points)), "infinite coordinates")
            _check(rec.image == p.images[i], "record of another image")
            full = p.image_path(i)
            root = os.path.realpath(p.folder)
            _check(os.path.realpath(full).startswith(root + os.sep), f"path escapes the project: {full}")
        p.counts()
        from labeler.recovery import RecoveryJournal

        for rel, rec in RecoveryJournal(self.work).pending(p).items():
            _check(rec.points.shape == (p.template.n_points, 2), "journalled record of wrong size")
        return p


# =============================================================================== fuzz driver
def fuzz(n_cases, seed=0, progress=None, keep_dir=None, case_timeout_s=CASE_TIMEOUT_S):
    """Mutate valid files of every family ``n_cases`` times and count the readers' outcomes.

    Returns
    -------
    dict
        ``cases``, ``handled``, ``accepted``, ``unhandled``, ``by_family`` (the same counts per
        family), ``unhandled_examples`` (up to 20 descriptions), ``slowest_case_s``, ``seconds``.
    """
    t0 = time.perf_counter()
    rng = random.Random(seed)
    try:
        import labeler.project  # noqa: F401

        have_project = True
    except ImportError:
        have_project = False
    from benchmarks._kill_writer import have_model_io

    have_aam = have_model_io()
    fams = _families(have_project, have_aam)
    seeds = build_seeds()
    work = tempfile.mkdtemp(prefix="aam-fuzz-")
    proj = None
    if have_project:
        proj = ProjectSeeds(os.path.join(work, "project"))
        seeds["project"] = proj.seeds()
    if have_aam:
        seeds["aam"] = _aam_seeds(work)
        if not seeds["aam"]:
            fams.pop("aam")
    names = list(fams)
    weights = [fams[f][5] for f in names]
    stats = {f: {"handled": 0, "accepted": 0, "unhandled": 0, "seconds": 0.0} for f in names}
    examples = []
    slowest = (0.0, None)
    old_handler = signal.signal(signal.SIGALRM, _alarm) if hasattr(signal, "SIGALRM") else None
    import warnings

    warn_ctx = warnings.catch_warnings()
    warn_ctx.__enter__()
    warnings.simplefilter("ignore")  # decoders warn about every corrupt tag; outcomes are what we count
    try:
        for case in range(n_cases):
            fam = rng.choices(names, weights)[0]
            suffix, err, reader, accept, ops, _ = fams[fam]
            seed_name, seed_data = rng.choice(seeds[fam])
            op = rng.choice(ops)
            data = op(seed_data, rng)
            if rng.random() < 0.15:  # stack a second mutation now and then
                data = rng.choice(ops)(data, rng)
            tc = time.perf_counter()
            outcome, detail = _run_one(fam, suffix, err, reader, accept, data, seed_name, work, proj, case_timeout_s)
            dt = time.perf_counter() - tc
            if dt > slowest[0]:
                slowest = (dt, f"{fam}/{seed_name}/{op.__name__}")
            stats[fam][outcome] += 1
            stats[fam]["seconds"] += dt
            if outcome == "unhandled":
                desc = f"{fam} seed={seed_name} op={op.__name__}: {detail}"
                if len(examples) < 20:
                    examples.append(desc)
                if keep_dir:
                    os.makedirs(keep_dir, exist_ok=True)
                    ext = suffix or ".json"
                    with open(os.path.join(keep_dir, f"case{case:06d}_{fam}{ext}"), "wb") as f:
                        f.write(data)
            if progress is not None and (case + 1) % 500 == 0:
                progress(case + 1, n_cases, f"fuzz {case + 1}/{n_cases}")
    finally:
        warn_ctx.__exit__(None, None, None)
        if old_handler is not None:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, old_handler)
        shutil.rmtree(work, ignore_errors=True)
    for st in stats.values():
        st["seconds"] = round(st["seconds"], 1)
    total = {k: sum(s[k] for s in stats.values()) for k in ("handled", "accepted", "unhandled")}
    return {"cases": n_cases, **total, "by_family": stats, "unhandled_examples": examples,
            "slowest_case_s": round(slowest[0], 3), "slowest_case": slowest[1],
            "seconds": round(time.perf_counter() - t0, 1), "families": names}


def _alarm(signum, frame):
    raise CaseTimeout()


def _run_one(fam, suffix, err, reader, accept, data, seed_name, work, proj, timeout_s):
    """(outcome, detail) of one case: 'handled', 'accepted' or 'unhandled'."""
    if hasattr(signal, "SIGALRM"):
        signal.setitimer(signal.ITIMER_REAL, timeout_s)
    try:
        if fam == "project":
            proj.run_case(seed_name, data)
        else:
            path = os.path.join(work, "case" + suffix)
            with open(path, "wb") as f:
                f.write(data)
            accept(reader(path))
        return "accepted", None
    except CaseTimeout:
        return "unhandled", f"took over {timeout_s:.0f} s"
    except AssertionError as e:
        return "unhandled", f"accepted an invalid value: {e}"
    except err as e:
        msg = str(e)
        if fam != "project" and "case" not in msg:
            return "unhandled", f"error message does not name the file: {msg[:120]}"
        return "handled", None
    except Exception as e:  # noqa: BLE001 - this is what we count
        tb = traceback.extract_tb(e.__traceback__)
        where = next((f"{os.path.relpath(fr.filename, REPO)}:{fr.lineno}" for fr in reversed(tb)
                      if fr.filename.startswith(REPO)), "?")
        return "unhandled", f"{type(e).__name__} at {where}: {str(e)[:160]}"
    finally:
        if hasattr(signal, "SIGALRM"):
            signal.setitimer(signal.ITIMER_REAL, 0)


def _aam_seeds(work):
    """A real small ``.aam`` (trained here) to mutate; [] when training is not available."""
    from benchmarks._kill_writer import make_seed_aam

    folder = os.path.join(work, "aam-seed")
    os.makedirs(folder, exist_ok=True)
    try:
        make_seed_aam(folder)
    except Exception as e:  # noqa: BLE001 - reported, the other families still run
        print(f"robustness: cannot make a seed .aam ({type(e).__name__}: {e}); .aam fuzzing skipped", file=sys.stderr)
        return []
    with open(os.path.join(folder, "seed.aam"), "rb") as f:
        return [("seed.aam", f.read())]


# =============================================================================== kill, rss, open
def kill_trials(n, seed=0, progress=None):
    """``n`` SIGKILL trials of :mod:`benchmarks._kill_writer` over every family."""
    from benchmarks._kill_writer import run_kill_trials

    folder = tempfile.mkdtemp(prefix="aam-kill-")
    try:
        return run_kill_trials(n, folder=folder, seed=seed, progress=progress)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def live_rss(seconds, progress=None, warmup_frames=30, train_images=40):
    """RSS (MB) of the live pipeline looping a face video for ``seconds``.

    The pipeline (:class:`animator.live.pipeline.LivePipeline`, threaded, default head and
    solver) runs an AAM trained here on LFPW images (synthetic faces without the datasets) over
    a looping :class:`~animator.live.sources.VideoSource`. The start RSS is taken after
    ``warmup_frames`` results (caches and first allocations are not a leak), the end RSS when
    the run stops.

    Returns
    -------
    (float or None, dict)
        Growth in MB (end - start), and details. A failure of the pipeline is raised, not
        reported as a missing measurement.
    """
    import threading

    from animator.live.pipeline import LivePipeline
    from animator.live.sources import VideoSource

    model = _live_model(train_images)
    pipe = LivePipeline(model)
    video = _looping_video()
    stop = threading.Event()
    frames = [0]
    marks = {}

    def on_result(res):
        frames[0] += 1
        if frames[0] == warmup_frames:
            marks["start"] = (_rss_mb(), time.perf_counter())
            threading.Timer(seconds, stop.set).start()
        if frames[0] % 100 == 0:
            marks.setdefault("samples", []).append(round(_rss_mb(), 1))
            if progress is not None:
                progress(frames[0], None, f"live: {frames[0]} frames, RSS {_rss_mb():.0f} MB")

    before = _rss_mb()
    try:
        pipe.run(VideoSource(video, loop=True), on_result=on_result, stop_event=stop)
    finally:
        stop.set()
    if "start" not in marks:
        return None, {"reason": f"the run ended after {frames[0]} frames, before the warm-up ({warmup_frames})"}
    end = _rss_mb()
    start, t0 = marks["start"]
    dur = time.perf_counter() - t0
    return round(end - start, 1), {"rss_before_mb": round(before, 1), "rss_start_mb": round(start, 1),
                                   "rss_end_mb": round(end, 1), "seconds": round(dur, 1), "frames": frames[0],
                                   "fps": round((frames[0] - warmup_frames) / max(dur, 1e-9), 1),
                                   "rss_samples_mb": marks.get("samples", [])[-20:]}


def _live_model(n_images=40):
    """An AAM for the live run: trained on ``n_images`` LFPW images, or on synthetic faces without them."""
    from aam.training import train_aam

    folder = os.path.join(DATASETS, "lfpw", "trainset")
    if os.path.isdir(folder):
        from aam.dataset import find_labelled_images, load_labelled

        items = find_labelled_images(folder)[:n_images]
        images, shapes = load_labelled(items, n_points=68)
        from aam.templates import IBUG68

        return train_aam(images, shapes, IBUG68, diagonal=100, scales=(0.5, 1.0), n_shape=(5, 10),
                         n_appearance=(20, 40))
    from benchmarks._kill_writer import make_seed_aam
    from aam.model_io import load_aam

    d = tempfile.mkdtemp(prefix="aam-live-model-")
    make_seed_aam(d)
    return load_aam(os.path.join(d, "seed.aam"))


def _rss_mb():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _looping_video():
    """A short real face video made from dataset images (or synthetic frames) as an .avi."""
    import cv2

    path = os.path.join(tempfile.gettempdir(), "aam-robust-loop.avi")
    if os.path.exists(path):
        return path
    from aam.imageio import load_image

    jpgs = _dataset_files(("lfpw", "testset"), ".jpg", 20)
    frames = []
    for name, data in jpgs:
        p = os.path.join(tempfile.gettempdir(), "aam-robust-frame.jpg")
        with open(p, "wb") as f:
            f.write(data)
        frames.append(cv2.resize(load_image(p)[:, :, ::-1], (320, 240)))
    if not frames:
        rng = np.random.default_rng(0)
        frames = [rng.integers(0, 255, (240, 320, 3), dtype=np.uint8) for _ in range(20)]
    w = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), 15, (320, 240))
    for f in frames:
        for _ in range(3):
            w.write(f)
    w.release()
    return path


def open_project_time(n_images=5000, n_labelled=200, progress=None):
    """Seconds to open a project of ``n_images`` images (manifest + index) and list every status.

    The images are hard links of one small JPEG (the project must not decode them to open).
    Returns ``(seconds or None, details)``.
    """
    try:
        from labeler.project import Project
    except ImportError as e:
        return None, {"reason": f"labeler.project not available ({e})"}
    from aam.imageio import save_image

    root = tempfile.mkdtemp(prefix="aam-open-")
    try:
        img_dir = os.path.join(root, "images")
        os.makedirs(img_dir)
        first = os.path.join(img_dir, "face_00000.jpg")
        save_image(first, np.random.default_rng(0).integers(0, 255, (120, 160, 3), dtype=np.uint8))
        for k in range(1, n_images):
            dst = os.path.join(img_dir, f"face_{k:05d}.jpg")
            try:
                os.link(first, dst)
            except OSError:
                shutil.copy(first, dst)
        t = time.perf_counter()
        p = Project.create(root, template="ibug68")
        create_s = time.perf_counter() - t
        ms = np.asarray(p.template.mean_shape) * 40 + 80
        t = time.perf_counter()
        for k in range(0, n_images, max(n_images // max(n_labelled, 1), 1))[:n_labelled]:
            p.set_points(k, ms + k * 1e-3, status="verified")
        label_s = time.perf_counter() - t
        del p
        times = []
        for _ in range(3):
            t = time.perf_counter()
            q = Project.open(root)
            counts = q.counts()
            times.append(time.perf_counter() - t)
        t = time.perf_counter()
        q.record(n_images // 2)
        q.next_index(0, 1, unverified_only=True)
        first_record_s = time.perf_counter() - t
        return round(max(times), 3), {"open_s_runs": [round(x, 3) for x in times], "create_s": round(create_s, 2),
                                      "save_record_s": round(label_s / max(n_labelled, 1), 4),
                                      "first_record_s": round(first_record_s, 4), "images": len(q),
                                      "counts": counts}
    finally:
        shutil.rmtree(root, ignore_errors=True)


# =============================================================================== main
def run(fuzz_cases=12000, kill_trials_n=200, rss_seconds=600, open_images=5000, seed=0, keep_dir=None, verbose=True,
        full_disk_n=240, readonly_n=40, two_instance_n=40):
    """Run every part and return the summary dict (see the module docstring)."""
    from benchmarks import _hostile
    def say(done, total, msg):
        if verbose:
            print(f"  {msg}", file=sys.stderr, flush=True)

    out = {}
    fz = fuzz(fuzz_cases, seed=seed, progress=say, keep_dir=keep_dir) if fuzz_cases else None
    kl = kill_trials(kill_trials_n, seed=seed, progress=say if kill_trials_n >= 50 else None) if kill_trials_n else None
    rss, rss_info = live_rss(rss_seconds) if rss_seconds else (None, {"reason": "skipped (--rss-seconds 0)"})
    op, op_info = open_project_time(open_images) if open_images else (None, {"reason": "skipped (--open-images 0)"})
    fd = _hostile.full_disk_trials(full_disk_n, seed=seed) if full_disk_n else {"trials": 0, "lost_or_corrupt": 0, "skipped": "--full-disk-trials 0"}
    ro = _hostile.readonly_trials(readonly_n, seed=seed) if readonly_n else {"trials": 0, "lost_or_corrupt": 0, "skipped": "--readonly-trials 0"}
    ti = _hostile.two_instance_trials(two_instance_n, seed=seed) if two_instance_n else {"trials": 0, "lost_updates": 0, "skipped": "--two-instance-trials 0"}
    out.update({
        "fuzz_cases": fz["cases"] if fz else 0,
        "unhandled": fz["unhandled"] if fz else 0,
        "kill_trials": kl["trials"] if kl else 0,
        "lost_or_corrupt": kl["lost_or_corrupt"] if kl else 0,
        "rss_growth_mb": rss,
        "open_5000_s": op,
        "open_images": open_images,
        "fuzz_handled": fz["handled"] if fz else 0,
        "fuzz_accepted": fz["accepted"] if fz else 0,
        "fuzz_by_family": fz["by_family"] if fz else {},
        "fuzz_unhandled_examples": fz["unhandled_examples"] if fz else [],
        "fuzz_slowest_case_s": fz["slowest_case_s"] if fz else None,
        "fuzz_seconds": fz["seconds"] if fz else 0,
        "kill_families": kl["families"] if kl else [],
        "kill_versions_written": kl["versions_written"] if kl else 0,
        "kill_torn_rounds": kl["torn_rounds"] if kl else 0,
        "kill_stale_temp_files": kl["stale_temp_files"] if kl else 0,
        "kill_problems": kl["problems"][:10] if kl else [],
        "full_disk_trials": fd["trials"],
        "full_disk_lost_or_corrupt": fd["lost_or_corrupt"],
        "readonly_trials": ro["trials"],
        "readonly_lost_or_corrupt": ro["lost_or_corrupt"],
        "two_instance_trials": ti["trials"],
        "two_instance_lost_updates": ti["lost_updates"],
        "full_disk": fd,
        "readonly": ro,
        "two_instance": ti,
        "rss": rss_info,
        "open": op_info,
    })
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--fuzz-cases", type=int, default=12000)
    ap.add_argument("--kill-trials", type=int, default=200)
    ap.add_argument("--rss-seconds", type=float, default=600)
    ap.add_argument("--open-images", type=int, default=5000)
    ap.add_argument("--full-disk-trials", type=int, default=240, help="save attempts on a 1 MiB tmpfs (needs mount)")
    ap.add_argument("--readonly-trials", type=int, default=40, help="saves into a folder turned read-only / vanished")
    ap.add_argument("--two-instance-trials", type=int, default=40, help="two project instances on one folder")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--keep-failures", metavar="DIR", help="save every unhandled fuzz input here")
    ap.add_argument("--mem-limit-gb", type=float, default=6.0,
                    help="address-space limit, so a memory bomb fails as MemoryError instead of exhausting the machine (0: none)")
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)
    if a.mem_limit_gb > 0:
        try:
            import resource

            lim = int(a.mem_limit_gb * 2**30)
            resource.setrlimit(resource.RLIMIT_AS, (lim, lim))
        except (ImportError, ValueError, OSError):
            pass
    out = run(a.fuzz_cases, a.kill_trials, a.rss_seconds, a.open_images, a.seed, a.keep_failures, not a.quiet,
              a.full_disk_trials, a.readonly_trials, a.two_instance_trials)
    print(json.dumps(out))
    bad = (out["unhandled"] or out["lost_or_corrupt"] or out["full_disk_lost_or_corrupt"]
           or out["readonly_lost_or_corrupt"] or out["two_instance_lost_updates"]
           or out["full_disk"].get("unreported") or out["readonly"].get("unreported"))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
