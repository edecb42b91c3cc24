"""Part stages of the cascade: trailing stages that read and move only some landmarks (the eyes and
brows, then the mouth, by default), at a finer canvas scale; stored in the .aam file, strictly
validated on load."""

import dataclasses
import io
import json
import zipfile

import numpy as np
import pytest

from aam.errors import AAMFileError, ModelError
from aam.fitting.cascade import (DEFAULT_PARTS, OTHER_SHAPE_FRACTION, PART_PASSES, CascadedRegression,
                                 CascadeStage, face_band, part_points)
from aam.model_io import load_aam, read_manifest, save_aam
from aam.start_shapes import perturbed_start
from aam.templates import IBUG68
from aam.training import train_aam
from tests.aam import synthetic

SMALL_STAGES = [(0.5, 4, 1), (1.0, 4, 1), (1.0, 3, 1)]
EYES_BROWS = ("right_eye", "left_eye", "right_brow", "left_brow")
PARTS = [(2.0, 3, 2, EYES_BROWS)]


@pytest.fixture(scope="module")
def part_model(tmp_path_factory):
    images, shapes = synthetic.dataset(40, seed=11)
    model = train_aam(images[:32], shapes[:32], IBUG68, diagonal=80, n_shape=(3, 4), n_appearance=(5, 8),
                      cascade_stages=SMALL_STAGES, cascade_perturbations=5, cascade_parts=PARTS)
    path = tmp_path_factory.mktemp("parts") / "parts.aam"
    save_aam(model, path)
    return model, path, images[32:], shapes[32:]


def _group_error(shape, gt, idx):
    return float(np.mean(np.linalg.norm(shape[idx] - gt[idx], axis=1)) / IBUG68.normalising_distance(gt))


def test_part_stage_reduces_eye_and_brow_error_on_held_out_faces(part_model):
    model, _, images, shapes = part_model
    casc = model.cascade
    assert len(casc) == len(SMALL_STAGES) + 1
    last = casc.stages[-1]
    idx = part_points(IBUG68, EYES_BROWS)
    assert (last.scale, last.cell, last.grid) == (2.0, 3, 2) and list(last.points) == idx
    assert last.weights.shape == (len(idx) * 4 * 8, 2 * len(idx))
    assert model.provenance["cascade"]["part_stages"] == 1
    assert model.provenance["cascade"]["other_shapes"] == OTHER_SHAPE_FRACTION == casc.training["other_shape_fraction"]
    others = [i for i in range(68) if i not in idx]
    before, after = [], []
    for i, (img, gt) in enumerate(zip(images, shapes)):
        start = perturbed_start(model.reference_shape, gt, seed=20 + i, noise=0.04)
        without = model.fit(img, start, fitter=f"cascade:{len(SMALL_STAGES)}").shape
        with_part = model.fit(img, start, fitter="cascade").shape
        # the part stage moves its own points only
        assert np.allclose(with_part[others], without[others])
        before.append(_group_error(without, gt, idx))
        after.append(_group_error(with_part, gt, idx))
    assert np.mean(after) < 0.9 * np.mean(before), (before, after)
    # the best fitter runs the whole cascade, part stage included
    assert model.best_fitter == "cascade+accurate"
    r = model.fit(images[0], perturbed_start(model.reference_shape, shapes[0], seed=3, noise=0.04), fitter="best")
    assert r.n_iters >= len(casc)


def test_part_stages_run_twice_in_a_full_fit(part_model):
    """A fit to the end runs the part stages PART_PASSES times, each pass from where the last left
    the points; a fit that stops earlier (``cascade:k``) runs each stage once."""
    model, _, images, shapes = part_model
    casc = model.cascade
    n = len(casc)
    start = perturbed_start(model.reference_shape, shapes[0], seed=5, noise=0.04)
    img = images[0].astype(np.float32)
    seen = []
    full = casc.run(img, start, record=seen.append)
    assert casc.part_passes == PART_PASSES == 2
    assert len(seen) == n + 1  # the main stages, then the eye-and-brow stage twice
    assert np.allclose(full, seen[-1])
    assert np.abs(seen[-1] - seen[-2]).max() > 1e-3  # the second pass moves the points further
    early = []
    casc.run(img, start, n_stages=n - 1, record=early.append)
    assert len(early) == n - 1
    # a fit counts the stages it applied, the second pass included, whether or not it records them
    for record_costs in (False, True):
        assert model.fit(img, start, fitter="cascade", record_costs=record_costs).n_iters == n + 1
        assert model.fit(img, start, fitter=f"cascade:{n - 1}", record_costs=record_costs).n_iters == n - 1
    casc.part_passes = 1
    try:
        assert np.allclose(casc.run(img, start), seen[-2])
        # the same stage once more, from where the first pass left the points; the full fit's second
        # pass reads the first pass's frame and maps (RoiMaps), a fresh pass its own: within 0.05 px
        again = casc.run(img, seen[-2], first=n - 1)
        assert np.abs(again - seen[-1]).max() < 0.05
    finally:
        casc.part_passes = PART_PASSES
    assert len(casc.stages) == n  # the passes leave the model's stage list alone
    casc.part_passes = 0
    try:
        with pytest.raises(ModelError, match="part_passes"):
            casc.run(img, start)
    finally:
        casc.part_passes = PART_PASSES


def test_part_stage_round_trip(part_model):
    model, path, images, shapes = part_model
    back = load_aam(path)
    for a, b in zip(model.cascade.stages, back.cascade.stages):
        assert (a.scale, a.cell, a.grid) == (b.scale, b.cell, b.grid)
        assert (a.points is None and b.points is None) or np.array_equal(a.points, b.points)
        assert np.array_equal(a.weights, b.weights) and np.array_equal(a.bias, b.bias)
    start = shapes[1] + 2.0
    for fitter in ("cascade", "best"):
        assert np.array_equal(model.fit(images[1], start, fitter=fitter).shape,
                              back.fit(images[1], start, fitter=fitter).shape)
    m = read_manifest(path)
    assert m["format_version"] == 2
    assert [("points" in st) for st in m["cascade"]["stages"]] == [False] * len(SMALL_STAGES) + [True]
    assert m["cascade"]["stages"][-1]["points"] == part_points(IBUG68, EYES_BROWS)
    k = len(SMALL_STAGES)
    assert m["arrays"][f"cascade{k}_weights"]["shape"] == [22 * 4 * 8, 44]


def _rewrite(src, dst, edit_manifest=None, array=None):
    """Copy a model file, editing its manifest and/or replacing one array consistently."""
    import hashlib

    with zipfile.ZipFile(src) as z:
        members = {i.filename: z.read(i.filename) for i in z.infolist()}
    m = json.loads(members["manifest.json"])
    if edit_manifest:
        edit_manifest(m)
    if array is not None:
        name, a = array
        buf = io.BytesIO()
        np.save(buf, a, allow_pickle=False)
        members[f"{name}.npy"] = buf.getvalue()
        m["arrays"][name] = {"shape": list(a.shape), "dtype": str(a.dtype),
                             "sha256": hashlib.sha256(buf.getvalue()).hexdigest()}
    members["manifest.json"] = json.dumps(m).encode()
    with zipfile.ZipFile(dst, "w") as z:
        for k, v in members.items():
            z.writestr(k, v)


def test_malformed_part_stages_raise_aam_file_error(part_model, tmp_path):
    _, path, _, _ = part_model
    k = len(SMALL_STAGES)
    idx = part_points(IBUG68, EYES_BROWS)

    def points(v):
        return lambda m: m["cascade"]["stages"][k].update(points=v)

    cases = {
        "points not a list": (points(5), "'points' must list"),
        "points empty": (points([]), "'points' must list"),
        "points out of range": (points(idx[:-1] + [68]), "'points' must list"),
        "points negative": (points([-1] + idx[1:]), "'points' must list"),
        "points repeated": (points(idx[:-1] + [idx[-2]]), "'points' must list"),
        "points unsorted": (points(idx[::-1]), "'points' must list"),
        "points not integers": (points([float(i) for i in idx]), "'points' must list"),
        "points booleans": (points([True] * len(idx)), "'points' must list"),
        "fewer points than the weights": (points(idx[:-1]), f"cascade{k}_weights"),
        "points on a full stage": (lambda m: m["cascade"]["stages"][0].update(points=idx), "cascade0_weights"),
        "points dropped": (lambda m: m["cascade"]["stages"][k].pop("points"), f"cascade{k}_weights"),
        "unknown stage key": (lambda m: m["cascade"]["stages"][k].update(groups=["jaw"]), "exactly 'scale'"),
    }
    for name, edit in cases.items():
        p = tmp_path / f"{name.replace(' ', '_')}.aam"
        _rewrite(path, p, edit_manifest=edit[0])
        with pytest.raises(AAMFileError, match=edit[1]) as e:
            load_aam(p)
        assert p.name in str(e.value), name
    bad_arrays = {
        "weights for all points": (f"cascade{k}_weights", np.zeros((68 * 4 * 8, 136), np.float32), f"cascade{k}_weights"),
        "bias length": (f"cascade{k}_bias", np.zeros(136), f"cascade{k}_bias"),
        "weights NaN": (f"cascade{k}_weights", np.full((22 * 4 * 8, 44), np.nan, np.float32), "NaN"),
    }
    for name, (arr, a, word) in bad_arrays.items():
        p = tmp_path / f"{name.replace(' ', '_')}.aam"
        _rewrite(path, p, array=(arr, a))
        with pytest.raises(AAMFileError, match=word):
            load_aam(p)


def test_version_2_files_without_part_stages_still_load(part_model, tmp_path):
    """A v2 file written before part stages (no 'points' anywhere) loads and fits as before."""
    model, path, images, shapes = part_model
    k = len(SMALL_STAGES)

    def drop_part(m):
        m["cascade"]["stages"].pop()
        m["arrays"].pop(f"cascade{k}_weights")
        m["arrays"].pop(f"cascade{k}_bias")

    p = tmp_path / "old.aam"
    with zipfile.ZipFile(path) as z:
        members = {i.filename: z.read(i.filename) for i in z.infolist()}
    m = json.loads(members["manifest.json"])
    drop_part(m)
    members["manifest.json"] = json.dumps(m).encode()
    members.pop(f"cascade{k}_weights.npy")
    members.pop(f"cascade{k}_bias.npy")
    with zipfile.ZipFile(p, "w") as z:
        for name, v in members.items():
            z.writestr(name, v)
    old = load_aam(p)
    assert len(old.cascade) == k and all(st.points is None for st in old.cascade.stages)
    start = perturbed_start(model.reference_shape, shapes[0], seed=1, noise=0.04)
    assert np.allclose(old.fit(images[0], start, fitter="cascade").shape,
                       model.fit(images[0], start, fitter=f"cascade:{k}").shape)


def test_part_stage_options_are_checked(monkeypatch):
    import aam.training

    images, shapes = synthetic.dataset(6, seed=3)
    kw = dict(diagonal=80, n_shape=(3, 4), n_appearance=(5, 8), cascade_perturbations=2)
    with pytest.raises(ModelError, match="no landmark group 'ears'"):
        train_aam(images, shapes, IBUG68, cascade_stages=[(1.0, 4, 1)], cascade_parts=[(1.0, 4, 1, ("ears",))], **kw)
    with pytest.raises(ModelError, match="distinct, increasing"):
        train_aam(images, shapes, IBUG68, cascade_stages=[(1.0, 4, 1)], cascade_parts=[(1.0, 4, 1, (3, 3))], **kw)
    with pytest.raises(ModelError, match="cascade_other_shapes must be in"):
        train_aam(images, shapes, IBUG68, cascade_stages=1, cascade_other_shapes=1.5, **kw)
    with pytest.raises(ModelError, match="bad cascade stage"):
        train_aam(images, shapes, IBUG68, cascade_stages=[(1.0, 4, 1)], cascade_parts=[(3.0, 4, 1, ("jaw",))], **kw)
    # an explicit stage list gets no default part stage; a stage count does
    m = train_aam(images, shapes, IBUG68, cascade_stages=[(1.0, 4, 1)], **kw)
    assert len(m.cascade) == 1 and m.provenance["cascade"]["part_stages"] == 0
    m = train_aam(images, shapes, IBUG68, cascade_stages=1, **kw)
    assert len(m.cascade) == 1  # too few faces for the default part stages
    monkeypatch.setattr(aam.training, "DEFAULT_PARTS_MIN_FACES", 6)
    m = train_aam(images, shapes, IBUG68, cascade_stages=1, **kw)
    assert len(m.cascade) == 1 + len(DEFAULT_PARTS) and m.cascade.stages[-1].points is not None
    assert m.provenance["cascade"]["part_stages"] == len(DEFAULT_PARTS)
    # the default part stages: the eyes and brows, then the mouth, then the jaw
    eyes_brows = sorted(i for g in ("right_eye", "left_eye", "right_brow", "left_brow") for i in IBUG68.groups[g])
    assert [list(st.points) for st in m.cascade.stages[1:]] == [eyes_brows, sorted(IBUG68.groups["mouth"]),
                                                                sorted(IBUG68.groups["jaw"])]
    assert [st.scale for st in m.cascade.stages[1:]] == [2.0, 2.0, 1.0]
    # a template without brow groups keeps the default stages it has the groups for: the mouth's and the jaw's
    no_brows = dataclasses.replace(IBUG68, name="no-brows", group_colors={},
                                   groups={g: v for g, v in IBUG68.groups.items() if "brow" not in g})
    m = train_aam(images, shapes, no_brows, cascade_stages=1, **kw)
    assert [list(st.points) for st in m.cascade.stages[1:]] == [sorted(IBUG68.groups["mouth"]),
                                                                sorted(IBUG68.groups["jaw"])]
    m = train_aam(images, shapes, IBUG68, cascade_stages=1, cascade_parts=None, **kw)
    assert len(m.cascade) == 1
    # a stage whose points do not fit its weights is refused when the cascade is built
    st = CascadeStage(1.0, 4, 1, np.zeros((3 * 8, 6), np.float32), np.zeros(6), points=[1, 2, 2])
    with pytest.raises(ModelError, match="distinct, increasing"):
        CascadedRegression([st], m.reference_shape, m.frame_size, m.diagonal)
    st = CascadeStage(1.0, 4, 1, np.zeros((3 * 8, 6), np.float32), np.zeros(6), points=[1, 2, 3, 4])
    with pytest.raises(ModelError, match="do not fit 4 points"):
        CascadedRegression([st], m.reference_shape, m.frame_size, m.diagonal)


def test_face_band_is_the_padded_canvas_at_the_finer_scale():
    """The band's pixels are those of the whole padded canvas at that scale, cut to the rows around the points."""
    from aam.canvas import extract_canvas, level_matrix
    from aam.fitting.cascade import _translate, padded_frame
    from aam.procrustes import apply_affine, compose_affine, similarity_matrix

    images, shapes = synthetic.dataset(2, seed=4)
    m = train_aam(images, shapes, IBUG68, diagonal=80, n_shape=(3, 4), n_appearance=(5, 8))
    idx = part_points(IBUG68, EYES_BROWS)
    band, A = face_band(images[0], shapes[0], m.reference_shape, m.frame_size, m.diagonal, 2.0, idx)
    pad, size = padded_frame(m.frame_size, m.diagonal, 2.0)
    M = compose_affine(level_matrix(2.0), compose_affine(_translate(pad, pad), similarity_matrix(shapes[0], m.reference_shape)))
    whole = extract_canvas(images[0], M, size)
    top = int(round(0.5 * 2.0 - 0.5 - A[1, 2]))  # A = translate(0, -top) o level_matrix(2)
    assert band.shape[1] == whole.shape[1] and band.shape[0] < whole.shape[0]
    assert np.allclose(band[:min(len(band), len(whole) - top)], whole[top:top + len(band)], atol=1e-5)
    # the eyes and brows of the ground truth lie inside it
    M1 = compose_affine(_translate(pad, pad), similarity_matrix(shapes[0], m.reference_shape))
    y = apply_affine(A, apply_affine(M1, shapes[0])[idx])[:, 1]
    assert y.min() > 0 and y.max() < band.shape[0] - 1
