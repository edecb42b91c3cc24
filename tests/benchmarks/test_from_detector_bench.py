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
