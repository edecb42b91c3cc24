"""``aam-workbench animate ... --export FILE --stream osc://...`` end to end, and the format rule."""

import argparse

import numpy as np
import pygltflib
import pytest

from animator.export import ExportError, export_format_for
from animator.export.livelink_csv import read_livelink_csv


def parser():
    from animator import cli_animate
    ap = argparse.ArgumentParser()
    cli_animate.add_parser(ap.add_subparsers())
    return ap


def test_format_rule():
    assert export_format_for("a.glb") == "glb"
    assert export_format_for("A.CSV") == "livelink"
    assert export_format_for("a.csv", "csv") == "csv"
    assert export_format_for("a.anything", "livelink") == "livelink"
    with pytest.raises(ExportError, match="cannot tell the export format"):
        export_format_for("take.fbx")
    with pytest.raises(ExportError, match="unknown export format"):
        export_format_for("a.csv", "fbx")


def test_bad_options_fail_before_any_work(tmp_path, capsys):
    ap = parser()
    for extra, message in ((["--stream", "udp://127.0.0.1:39539"], "scheme must be osc://"),
                           (["--export", str(tmp_path / "x.fbx")], "cannot tell the export format"),
                           (["--channels", str(tmp_path / "none.json")], "cannot read the channel mapping")):
        args = ap.parse_args(["animate", str(tmp_path / "missing.aam"), str(tmp_path), "--out", str(tmp_path / "w.csv")]
                             + extra)
        assert args.func(args) == 2
        assert message in capsys.readouterr().err
        assert not (tmp_path / "w.csv").exists()


@pytest.fixture(scope="module")
def model_and_images(tmp_path_factory):
    import shutil

    from tests.conftest import dataset_path
    from aam.dataset import find_labelled_images
    from aam.model_io import save_aam
    from aam.templates import IBUG68
    from aam.training import train_aam

    tmp = tmp_path_factory.mktemp("cli")
    train = find_labelled_images(dataset_path("lfpw", "trainset"))[:12]
    pairs = [it.load() for it in train]
    model = train_aam([p[0] for p in pairs], [p[1] for p in pairs], IBUG68, diagonal=80, scales=(1.0,),
                      n_shape=(6,), n_appearance=(10,))
    save_aam(model, tmp / "m.aam")
    (tmp / "imgs").mkdir()
    for it in find_labelled_images(dataset_path("lfpw", "testset"))[:3]:
        shutil.copy(it.image_path, tmp / "imgs")
    return tmp / "m.aam", tmp / "imgs"


def test_animate_exports_glb_livelink_and_streams(model_and_images, head, tmp_path):
    """``head``: the default head the command drives (skips only where it cannot be fetched)."""
    from tests.animator.test_export_vmc import Receiver
    from animator.export.take import read_weights_csv
    from animator.export.channels import default_channel_map

    model, imgs = model_and_images
    ap = parser()
    rx = Receiver()
    try:
        args = ap.parse_args(["animate", str(model), str(imgs), "--out", str(tmp_path / "w.csv"), "--fps", "24",
                              "--export", str(tmp_path / "take.csv"), "--stream", f"osc://127.0.0.1:{rx.port}",
                              "--pose-aware"])
        rc = args.func(args)
        assert rc == 0
        assert rx.wait_for(3) == 3
    finally:
        rx.close()
    ours = read_weights_csv(tmp_path / "w.csv", fps=24)
    assert ours.n_frames == 3 and ours.face.all()
    cmap = default_channel_map()
    for k, f in enumerate(rx.frames):  # what went out on the wire is what the CSV says
        np.testing.assert_allclose([f["values"][n] for n in cmap.names], cmap.values(ours.actions[k]), atol=1e-6)
    header, codes, values = read_livelink_csv(tmp_path / "take.csv")
    assert codes == ["00:00:00:00.000", "00:00:00:01.000", "00:00:00:02.000"]
    jaw = header.index("JawOpen") - 2
    np.testing.assert_allclose(values[:, jaw], ours.actions[:, 0], atol=2e-6)
    pose = values[:, header.index("HeadYaw") - 2:header.index("HeadRoll") - 1]
    assert pose.shape == (3, 3) and np.all(np.abs(pose) < np.pi) and np.any(pose != 0)  # from the pose-aware solver

    args = ap.parse_args(["animate", str(model), str(imgs), "--out", str(tmp_path / "w2.csv"), "--fps", "24",
                          "--export", str(tmp_path / "take.glb")])
    assert args.func(args) == 0
    g = pygltflib.GLTF2().load(str(tmp_path / "take.glb"))
    assert g.meshes[0].extras["targetNames"][0] == "mouth_opened"
    (anim,) = g.animations
    assert g.accessors[anim.samplers[0].input].count == 3
    assert g.accessors[anim.samplers[0].input].max == [pytest.approx(2 / 24)]
