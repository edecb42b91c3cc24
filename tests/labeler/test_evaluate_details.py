"""``labeler.cli.evaluate(details=...)``: the per-image records benchmarks.from_detector reads agree
with the summary (real IMM faces; skipped when the data is absent)."""

import numpy as np
import pytest

from tests.conftest import dataset_path


@pytest.fixture(scope="module")
def imm(tmp_path_factory):
    import os
    import shutil

    from aam.dataset import find_labelled_images
    from aam.templates import IMM73
    from aam.training import train_aam

    items = find_labelled_images(dataset_path("imm_frontal"))
    pairs = [it.load(73) for it in items[:14]]
    model = train_aam([p[0] for p in pairs], [p[1] for p in pairs], IMM73, diagonal=100, scales=(0.5, 1.0),
                      n_shape=(4, 8), n_appearance=(10, 20))
    folder = tmp_path_factory.mktemp("imm_eval")
    for it in items[20:23]:
        stem = os.path.splitext(it.image_path)[0]
        shutil.copy(it.image_path, folder / os.path.basename(it.image_path))
        shutil.copy(stem + ".asf", folder / os.path.basename(stem + ".asf"))
    return model, str(folder)


@pytest.mark.parametrize("init", ["detect", "perturbed"])
def test_details_match_the_summary(imm, init):
    from aam.metrics import summary
    from labeler.cli import evaluate

    model, folder = imm
    details = []
    out = evaluate(model, folder, init=init, details=details)
    assert len(details) == out["images"] == 3
    s = summary([d["nme"] for d in details])
    assert s["nme_mean"] == pytest.approx(out["nme_mean"], abs=1e-12)
    for d in details:
        assert np.asarray(d["fitted_shape"]).shape == (73, 2) and np.asarray(d["initial_shape"]).shape == (73, 2)
        assert np.isfinite(d["fit_ms"])
        if init == "detect":
            assert d["reason"] == "" and d["detection"]["size"] > 0 and d["n_faces"] >= 1


def test_a_given_pipeline_is_used(imm):
    from animator.face_pipeline import fit_pipeline
    from labeler.cli import evaluate

    model, folder = imm
    a, b = [], []
    evaluate(model, folder, init="detect", details=a)
    evaluate(model, folder, init="detect", details=b, pipeline=fit_pipeline(model, start_scales=(0.9, 1.0, 1.1)))
    assert all(np.asarray(x["fitted_shape"]).shape == np.asarray(y["fitted_shape"]).shape for x, y in zip(a, b))
    assert any(not np.allclose(x["initial_shape"], y["initial_shape"]) for x, y in zip(a, b))
