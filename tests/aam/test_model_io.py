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
    assert m["format_version"] == 2 and m["cascade"] is None and m["provenance"]["n_training_images"] == 12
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


# ----------------------------------------------------------------------------------------------
# format version 2: the cascaded fitter; version-1 files
# ----------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def cascade_file(tmp_path_factory):
    images, shapes = synthetic.dataset(12, seed=8)
    model = train_aam(images, shapes, IBUG68, diagonal=80, n_shape=(3, 4), n_appearance=(5, 8),
                      cascade_stages=[(0.5, 4, 1), (1.0, 3, 2)], cascade_perturbations=3)
    path = tmp_path_factory.mktemp("c") / "c.aam"
    save_aam(model, path)
    return model, path, images, shapes


def test_cascade_round_trip_gives_identical_fits(cascade_file):
    model, path, images, shapes = cascade_file
    back = load_aam(path)
    assert back.best_fitter == "cascade+accurate" and len(back.cascade) == 2
    for a, b in zip(model.cascade.stages, back.cascade.stages):
        assert (a.scale, a.cell, a.grid) == (b.scale, b.cell, b.grid)
        assert np.array_equal(a.weights, b.weights) and np.array_equal(a.bias, b.bias)
    start = shapes[1] + 2.5
    for fitter in ("cascade", "cascade+accurate"):
        assert np.array_equal(model.fit(images[1], start, fitter=fitter).shape,
                              back.fit(images[1], start, fitter=fitter).shape)
    m = read_manifest(path)
    assert m["format_version"] == 2
    assert m["cascade"]["stages"] == [{"scale": 0.5, "cell": 4, "grid": 1}, {"scale": 1.0, "cell": 3, "grid": 2}]
    assert m["arrays"]["cascade1_weights"] == {**m["arrays"]["cascade1_weights"], "shape": [68 * 4 * 8, 136], "dtype": "float32"}


def test_version_1_files_still_load(model_file, cascade_file, tmp_path):
    model, _, images, shapes = model_file
    p = tmp_path / "v1.aam"
    save_aam(model, p, format_version=1)
    m = read_manifest(p)
    assert m["format_version"] == 1 and "cascade" not in m
    back = load_aam(p)
    assert back.cascade is None and back.best_fitter == "accurate"
    start = shapes[2] + 3.0
    assert np.array_equal(model.fit(images[2], start, fitter="accurate").shape,
                          back.fit(images[2], start, fitter="accurate").shape)
    # version 1 cannot hold what version 2 added
    with pytest.raises(AAMFileError, match="cannot store the cascaded fitter"):
        save_aam(cascade_file[0], tmp_path / "no.aam", format_version=1)
    with pytest.raises(AAMFileError, match="version 3"):
        save_aam(model, tmp_path / "no.aam", format_version=3)
    # a version-1 manifest naming a version-2 feature is refused
    q = tmp_path / "v1hog.aam"
    _rewrite(p, q, edit_manifest=lambda m: m.update(features="hog"))
    with pytest.raises(AAMFileError, match="unknown features 'hog' for format version 1"):
        load_aam(q)


def _with_array(name, array):
    """Edits that replace one array consistently (member, shape, dtype and checksum)."""
    import hashlib

    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    blob = buf.getvalue()

    def edit(m):
        m["arrays"][name] = {"shape": list(array.shape), "dtype": str(array.dtype),
                             "sha256": hashlib.sha256(blob).hexdigest()}
    return {"edit_manifest": edit, "edit_member": (f"{name}.npy", lambda b: blob)}


def test_malformed_version_2_files(cascade_file, tmp_path):
    _, path, _, _ = cascade_file

    def stage_edit(**kw):
        return lambda m: m["cascade"]["stages"][1].update(**kw)

    def drop_cascade_arrays(m):
        m["cascade"]["stages"].pop()

    cases = {
        "no cascade entry": ({"edit_manifest": lambda m: m.pop("cascade")}, "no 'cascade' entry"),
        "cascade not an object": ({"edit_manifest": lambda m: m.update(cascade=[1, 2])}, "must be null or an object"),
        "other descriptor": ({"edit_manifest": lambda m: m["cascade"]["descriptor"].update(n_bins=9)}, "not the one this software"),
        "grid mismatch": ({"edit_manifest": stage_edit(grid=3)}, "cascade1_weights"),
        "bad grid": ({"edit_manifest": stage_edit(grid=0)}, "bad grid"),
        "bad cell": ({"edit_manifest": stage_edit(cell=2.5)}, "bad cell"),
        "bad scale": ({"edit_manifest": stage_edit(scale=-1)}, "bad scale"),
        "extra key": ({"edit_manifest": stage_edit(shift=1)}, "exactly 'scale'"),
        "no stages": ({"edit_manifest": lambda m: m["cascade"].update(stages=[])}, "1 to 10 stages"),
        "stage without arrays": ({"edit_manifest": lambda m: m["cascade"]["stages"].append({"scale": 1.0, "cell": 3, "grid": 1})},
                                 "missing array 'cascade2_weights'"),
        "arrays without stage": ({"edit_manifest": drop_cascade_arrays}, "unexpected arrays"),
        "weights shape": (_with_array("cascade0_weights", np.zeros((68 * 8, 100), np.float32)), "cascade0_weights"),
        "weights dtype": (_with_array("cascade0_weights", np.zeros((68 * 8, 136), np.float64)), "float32"),
        "bias NaN": (_with_array("cascade0_bias", np.full(136, np.nan)), "NaN"),
        "too many channels": ({"edit_manifest": lambda m: m["levels"][0].update(n_channels=8)}, "channels"),
    }
    for name, (edits, word) in cases.items():
        p = tmp_path / f"{name.replace(' ', '_')}.aam"
        _rewrite(path, p, **edits)
        with pytest.raises(AAMFileError, match=word) as e:
            load_aam(p)
        assert p.name in str(e.value), name
