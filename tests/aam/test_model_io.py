import io
import json
import zipfile

import numpy as np
import pytest

from aam.errors import AAMFileError
from aam.model_io import load_aam, read_manifest, save_aam
from aam.templates import IBUG68
from aam.training import train_aam
from tests.aam import synthetic


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    images, shapes = synthetic.dataset(12, seed=7)
    model = train_aam(images, shapes, IBUG68, diagonal=80, n_shape=(3, 4), n_appearance=(5, 8))
    path = tmp_path_factory.mktemp("m") / "m.aam"
    save_aam(model, path)
    return model, path, images, shapes


def test_round_trip_gives_identical_fits(model_file):
    model, path, images, shapes = model_file
    back = load_aam(path)
    assert back.template == IBUG68 and back.features == model.features and back.scales == model.scales
    start = shapes[0] + 3.0
    a = model.fit(images[0], start, fitter="accurate")
    b = back.fit(images[0], start, fitter="accurate")
    assert np.array_equal(a.shape, b.shape)
    m = read_manifest(path)
    assert m["format_version"] == 1 and m["provenance"]["n_training_images"] == 12
    assert m["levels"][1]["n_appearance"] == 8


def _rewrite(src, dst, edit_manifest=None, edit_member=None, drop=None, add=None):
    with zipfile.ZipFile(src) as z:
        members = {i.filename: z.read(i.filename) for i in z.infolist()}
    if edit_manifest:
        m = json.loads(members["manifest.json"])
        edit_manifest(m)
        members["manifest.json"] = json.dumps(m).encode()
    if edit_member:
        name, fn = edit_member
        members[name] = fn(members[name])
    if drop:
        members.pop(drop)
    if add:
        members.update(add)
    with zipfile.ZipFile(dst, "w") as z:
        for k, v in members.items():
            z.writestr(k, v)


def test_malformed_model_files(model_file, tmp_path):
    _, path, _, _ = model_file
    data = path.read_bytes()
    cases = {
        "truncated": lambda p: p.write_bytes(data[: len(data) // 2]),
        "not a zip": lambda p: p.write_bytes(b"hello"),
        "future": lambda p: _rewrite(path, p, edit_manifest=lambda m: m.update(format_version=99)),
        "checksum": lambda p: _rewrite(path, p, edit_member=("level1_appearance_mean.npy", lambda b: b[:-4] + b"\x00\x00\x80\x7f")),
        "missing": lambda p: _rewrite(path, p, drop="triangles.npy"),
        "extra": lambda p: _rewrite(path, p, add={"evil.pkl": b"cos\nsystem\n"}),
        "shape": lambda p: _rewrite(path, p, edit_manifest=lambda m: m["arrays"]["reference_shape"].update(shape=[3, 2])),
    }
    words = {"truncated": "truncated", "not a zip": "not a zip", "future": "newer than this software",
             "checksum": "checksum", "missing": "missing", "extra": "unexpected", "shape": "shape"}
    for name, make in cases.items():
        p = tmp_path / f"{name.replace(' ', '_')}.aam"
        make(p)
        with pytest.raises(AAMFileError, match=words[name]) as e:
            load_aam(p)
        assert p.name in str(e.value)


def test_pickled_array_is_refused(model_file, tmp_path):
    _, path, _, _ = model_file
    buf = io.BytesIO()
    np.save(buf, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    blob = buf.getvalue()
    import hashlib

    def edit(m):
        m["arrays"]["triangles"].update(sha256=hashlib.sha256(blob).hexdigest(), dtype="object", shape=[1])
    p = tmp_path / "pickle.aam"
    _rewrite(path, p, edit_manifest=edit, edit_member=("triangles.npy", lambda b: blob))
    with pytest.raises(AAMFileError, match="not a plain numeric"):
        load_aam(p)
