"""benchmarks.from_detector / weights_photos tell whether the test folder was a training folder."""

from types import SimpleNamespace

from benchmarks.from_detector import trained_on


def test_trained_on_reads_the_models_training_folders(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    (tmp_path / "link").symlink_to(b)
    model = SimpleNamespace(provenance={"training_folders": [{"path": str(a), "n": 3}, {"path": str(b), "n": 2}]})
    assert trained_on(model, str(b)) is True
    assert trained_on(model, str(tmp_path / "link")) is True  # the same folder by another path
    assert trained_on(model, str(tmp_path)) is False
    # a model that does not record its folders (aam-workbench train): unknown
    assert trained_on(SimpleNamespace(provenance={"n_training_images": 5}), str(a)) is None


def test_retrained_dlib_learns_once_per_set_of_photos_with_their_mirrors(tmp_path, monkeypatch):
    """dlib's same-data model is trained once per photos-and-points, from mirrored points too."""
    import json

    import numpy as np
    from PIL import Image

    from aam.landmarks import write_pts
    from aam.templates import IBUG68
    from benchmarks import from_detector, peers

    monkeypatch.delenv("AAM_WORKBENCH_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    data = tmp_path / "photos"
    data.mkdir()
    shape = np.asarray(IBUG68.mean_shape, dtype=np.float64) + 20  # inside the photos
    for k in range(2):
        Image.new("RGB", (120 + 10 * k, 110)).save(data / f"face_{k}.png")
        write_pts(str(data / f"face_{k}.pts"), shape + k)
    runs = []

    def trainer(py, script, args, timeout=None):  # dlib's side: the task it is given
        task = json.load(open(args[args.index("--task") + 1]))
        runs.append(task)
        open(args[args.index("--out") + 1], "wb").write(b"model")
        return {"n_faces": 2 * len(task["train"]), "n_missed": 0}

    monkeypatch.setattr(peers, "ensure_venv", lambda name, reqs: "python")
    monkeypatch.setattr(peers, "run_in_venv", trainer)
    model, report = from_detector.retrained_dlib([str(data)])
    assert open(model, "rb").read() == b"model" and report["n_photos"] == 2
    assert model.startswith(str(tmp_path / "cache"))
    item = runs[0]["train"][1]
    assert item["width"] == 130
    mirrored = np.asarray(item["gt_mirrored"])
    # the subject's right outer eye corner (36) is where the left one (45) lands in the flipped photo
    assert np.allclose(mirrored[36], [129 - (shape[45, 0] + 1), shape[45, 1] + 1], atol=1e-3)  # .pts rounding
    assert np.allclose(IBUG68.flip_shape(mirrored, 130), np.asarray(item["gt"]))
    assert from_detector.retrained_dlib([str(data)])[0] == model and len(runs) == 1  # cached
    write_pts(str(data / "face_1.pts"), shape + 2)  # other points: another model
    assert from_detector.retrained_dlib([str(data)])[0] != model and len(runs) == 2


def test_same_data_dlib_needs_the_models_training_folders():
    import pytest

    from benchmarks.from_detector import same_data_dlib

    with pytest.raises(ValueError, match="old.aam does not record its training folders"):
        same_data_dlib(SimpleNamespace(provenance={"n_training_images": 5}), "old.aam")
