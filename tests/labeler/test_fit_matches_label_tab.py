"""``aam-workbench fit``, ``evaluate --init detect``, the Label tab's placement refinement and the
Train tab's held-out evaluation run one component (:class:`animator.face_pipeline.FacePipeline`)
configured one way, so they give the same shapes.

Real data: a small AAM trained on IMM frontal faces (``../shared/datasets/imm_frontal``; skipped
when absent), fitted to other IMM faces.
"""

import json
import os
import shutil

import numpy as np
import pytest

from tests.conftest import dataset_path


@pytest.fixture(scope="module")
def imm(tmp_path_factory):
    from aam.dataset import find_labelled_images
    from aam.model_io import save_aam
    from aam.templates import IMM73
    from aam.training import train_aam

    items = find_labelled_images(dataset_path("imm_frontal"))
    train, test = items[:14], items[20:23]
    pairs = [it.load(73) for it in train]
    model = train_aam([p[0] for p in pairs], [p[1] for p in pairs], IMM73, diagonal=100, scales=(0.5, 1.0),
                      n_shape=(4, 8), n_appearance=(10, 20))
    folder = tmp_path_factory.mktemp("imm_fit")
    save_aam(model, str(folder / "model.aam"))
    for it in test:
        shutil.copy(it.image_path, folder / os.path.basename(it.image_path))
        stem = os.path.splitext(it.image_path)[0]
        shutil.copy(stem + ".asf", folder / os.path.basename(stem + ".asf"))
    from aam.model_io import load_aam
    return {"folder": folder, "model_path": str(folder / "model.aam"), "model": load_aam(str(folder / "model.aam")),
            "images": [str(folder / os.path.basename(it.image_path)) for it in test],
            "truth": [it.load(73)[1] for it in test], "template": IMM73}


def _nme(p, g, template):
    from aam.metrics import nme
    return nme(p, g, template)


def test_fit_command_and_label_tab_refinement_give_the_same_shapes(imm, tmp_path):
    from aam.imageio import load_image
    from labeler.cli import main
    from labeler.placement_service import PlacementService

    out = tmp_path / "fits"
    assert main(["fit", imm["model_path"], *imm["images"], "--format", "json", "--out", str(out)]) == 0
    svc = PlacementService(imm["template"])
    svc.set_model(imm["model"], trained_on=14)
    for path, gt in zip(imm["images"], imm["truth"]):
        written = json.load(open(out / (os.path.splitext(os.path.basename(path))[0] + ".json")))
        cli_shape = np.asarray(written["points"])
        placed = svc.place(load_image(path))
        assert placed.method == "model", placed.message
        np.testing.assert_allclose(placed.shape, cli_shape, rtol=0, atol=1e-9)
        # the refinement is a real improvement over the detector + mean shape
        base = svc.initial(load_image(path), imm["model"].reference_shape)
        assert _nme(placed.shape, gt, imm["template"]) < _nme(base.shape, gt, imm["template"])
        assert _nme(placed.shape, gt, imm["template"]) < 0.1
        assert written["init"]["size"] > 50 and written["n_iters"] > 0


def test_locked_points_stay_and_a_rejected_fit_leaves_the_start(imm):
    from aam.imageio import load_image
    from labeler.placement_service import PlacementService

    svc = PlacementService(imm["template"])
    svc.set_model(imm["model"], trained_on=14)
    img, gt = load_image(imm["images"][0]), imm["truth"][0]
    locked = np.zeros(73, bool)
    locked[[0, 10, 20, 30]] = True
    current = gt + 0.0
    res = svc.place(img, current=current, locked=locked)
    assert res.method == "model"
    np.testing.assert_array_equal(res.shape[locked], gt[locked])
    # a start the judge rejects (a blank image: no texture under it) keeps the start and says why
    blank = np.full_like(img, 128)
    res = svc.place(blank, current=current, locked=locked)
    assert res.method != "model" and "rejected" in res.message and "texture" in res.message
    np.testing.assert_array_equal(res.shape[locked], gt[locked])


def test_evaluate_detect_takes_the_face_overlapping_the_annotation(imm):
    from labeler.cli import evaluate

    out = evaluate(imm["model"], str(imm["folder"]), init="detect")
    assert out["images"] == 3 and out["misses"] == 0 and out["n"] == 3 and out["n_missed"] == 0
    assert out["nme_median"] < 0.1 and out["rejected"] == 0


def test_train_tab_evaluation_runs_the_same_fit(imm):
    from aam.imageio import load_image
    from animator.face_pipeline import fit_pipeline, shape_box
    from labeler.train_tab import evaluate_model

    items = list(zip(imm["images"], imm["truth"]))
    res = evaluate_model(imm["model"], items, imm["template"])
    assert res["misses"] == 0 and len(res["fitted"]) == 3
    face = fit_pipeline(imm["model"])
    for (path, gt), e_fit, e_init in zip(items, res["fitted"], res["initial"]):
        r = face.process(load_image(path), face_box=shape_box(gt))
        assert e_fit == pytest.approx(_nme(r.fitted_shape, gt, imm["template"]), abs=1e-12)
        assert e_init == pytest.approx(_nme(r.initial_shape, gt, imm["template"]), abs=1e-12)
        assert e_fit < e_init
    # a face the detector misses counts as a failure (NaN error), not as a skipped image
    blank = imm["folder"] / "blank.png"
    from aam.imageio import save_image
    save_image(str(blank), np.full((200, 200, 3), 128, np.uint8))
    res = evaluate_model(imm["model"], items[:1] + [(str(blank), imm["truth"][0])], imm["template"])
    assert res["misses"] == 1 and np.isnan(res["fitted"][1]) and np.isnan(res["initial"][1])
    from aam.metrics import failure_rate
    assert failure_rate(res["fitted"], 0.08) == 0.5
