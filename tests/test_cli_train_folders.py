"""``aam-workbench train`` pools several labelled folders; folders of other markups are refused."""

import os

from tests.conftest import dataset_path


def _folder(tmp_path, name, src, stems):
    d = tmp_path / name
    d.mkdir()
    for s in stems:
        for ext in (".jpg", ".asf", ".pts"):
            if os.path.exists(os.path.join(src, s + ext)):
                os.symlink(os.path.join(src, s + ext), d / (s + ext))
    return str(d)


def test_train_pools_folders_and_refuses_mixed_markups(tmp_path, capsys):
    from aam.model_io import load_aam
    from labeler.cli import main

    imm = dataset_path("imm_frontal")
    a = _folder(tmp_path, "a", imm, [f"01_{k:02d}" for k in range(1, 6)])
    b = _folder(tmp_path, "b", imm, [f"02_{k:02d}" for k in range(1, 6)])
    out = str(tmp_path / "m.aam")
    small = ["--scales", "1.0", "--n-shape", "4", "--n-appearance", "8", "--diagonal", "80"]
    assert main(["train", a, b, "--out", out] + small) == 0
    model = load_aam(out)
    assert model.provenance["n_training_images"] == 10  # both folders
    assert model.cascade is not None and len(model.cascade) == 4 and model.best_fitter == "cascade+accurate"  # as the Train tab
    # each folder is recorded, so an evaluation on one of them is known to measure training error
    assert model.provenance["training_folders"] == [{"path": a, "n": 5}, {"path": b, "n": 5}]
    from benchmarks.from_detector import trained_on
    assert trained_on(model, a) is True and trained_on(model, imm) is False
    lfpw = dataset_path("lfpw", "testset")
    c = _folder(tmp_path, "c", lfpw, sorted(f[:-4] for f in os.listdir(lfpw) if f.endswith(".pts"))[:3])
    capsys.readouterr()
    assert main(["train", a, c, "--out", str(tmp_path / "x.aam")] + small) != 0
    err = capsys.readouterr().err
    assert f"{c}: 68-point template ibug68" in err and "imm73" in err
    assert not os.path.exists(tmp_path / "x.aam")
