"""A custom head's maps from a folder: the loader, ``animate --head-maps`` and the Animate tab's control."""

import argparse
import os

import numpy as np
import pytest
from PIL import Image

from aam.errors import TextureMapError
from animator.render.maps import MAP_FILES, load_head_maps


def checker(size=64, a=(200, 40, 40), b=(40, 40, 200), cells=8):
    y, x = np.mgrid[:size, :size] // (size // cells)
    img = np.where(((x + y) % 2 == 0)[..., None], np.array(a, np.uint8), np.array(b, np.uint8))
    return img.astype(np.uint8)


def maps_folder(tmp_path, **files):
    folder = tmp_path / "maps"
    folder.mkdir(exist_ok=True)
    for kind, img in files.items():
        Image.fromarray(img).save(folder / MAP_FILES[kind])
    return folder


def test_load_head_maps_reads_the_files_present(tmp_path):
    folder = maps_folder(tmp_path, albedo=checker(), roughness=np.full((64, 64), 128, np.uint8))
    maps = load_head_maps(folder)
    assert maps.albedo.shape == (64, 64, 3) and maps.normal is None
    assert maps.roughness == pytest.approx(np.full((64, 64), 128 / 255.0))


def test_load_head_maps_errors_name_the_folder_or_file(tmp_path):
    with pytest.raises(TextureMapError, match="not a folder"):
        load_head_maps(tmp_path / "nowhere")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(TextureMapError, match=r"empty.*none of albedo.png, normal.png, roughness.png"):
        load_head_maps(empty)
    folder = maps_folder(tmp_path, albedo=checker()[:, :48])               # not square
    with pytest.raises(TextureMapError, match=r"albedo.png.*must be square"):
        load_head_maps(folder)
    folder = maps_folder(tmp_path, albedo=checker(), normal=checker(32))     # sizes differ (and not a normal map)
    with pytest.raises(TextureMapError, match="normal.png"):
        load_head_maps(folder)


def parser():
    from animator import cli_animate
    ap = argparse.ArgumentParser()
    cli_animate.add_parser(ap.add_subparsers())
    return ap


def test_animate_head_maps_fail_before_any_work(tmp_path, capsys):
    bad = maps_folder(tmp_path, albedo=checker()[:, :48])
    out = tmp_path / "w.csv"
    base = ["animate", str(tmp_path / "missing.aam"), str(tmp_path), "--out", str(out)]
    args = parser().parse_args(base + ["--render", str(tmp_path / "h.avi"), "--head-maps", str(bad)])
    assert args.func(args) == 2
    err = capsys.readouterr().err
    assert "albedo.png" in err and "square" in err
    args = parser().parse_args(base + ["--head-maps", str(bad)])
    assert args.func(args) == 2
    assert "--head-maps is for --render" in capsys.readouterr().err
    assert not out.exists()


@pytest.fixture
def tab(qtbot, gl_ctx, head):
    from animator.render.skin_luts import bake_beckmann_lut, bake_diffuse_lut
    from animator.ui.animate_tab import AnimatorTab
    luts = bake_diffuse_lut(n_ndotl=64, n_curvature=32, n_samples=129), bake_beckmann_lut(64, 32)
    t = AnimatorTab(head=head, luts=luts)
    t.show_error_dialogs = False
    qtbot.addWidget(t)
    t.resize(1100, 700)
    t.show()
    qtbot.waitExposed(t)
    qtbot.waitUntil(lambda: t.head is not None and t.view.renderer is not None and t.view.renderer.n_vertices > 0,
                    timeout=30000)
    yield t
    t.shutdown()


def view_image(view):
    img = view.grabFramebuffer()
    assert not img.isNull()
    from PySide6.QtGui import QImage
    img = img.convertToFormat(QImage.Format.Format_RGB888)
    w, h = img.width(), img.height()
    buf = np.frombuffer(img.constBits(), np.uint8, count=img.sizeInBytes()).reshape(h, img.bytesPerLine())
    return buf[:, : w * 3].reshape(h, w, 3).astype(int)


def test_animate_tab_loads_head_maps_and_reports_bad_ones(tab, tmp_path):
    own = view_image(tab.view)
    bad = maps_folder(tmp_path, albedo=checker()[:, :48])
    assert not tab.load_head_maps(bad)
    title, message = tab.errors[-1]
    assert "albedo.png" in message and "square" in message
    assert tab.view.surface_maps is None                       # the view keeps what it showed
    np.testing.assert_array_equal(view_image(tab.view), own)

    good = tmp_path / "good"
    good.mkdir()
    Image.fromarray(checker(256)).save(good / "albedo.png")
    assert tab.load_head_maps(good)
    assert tab.view.surface_maps is not None and tab.maps_label.text() == "good"
    assert tab.maps_label.toolTip().endswith("good: albedo")
    mapped = view_image(tab.view)
    skin = own.sum(-1) > 300                                 # the lit face, not the dark background
    assert skin.mean() > 0.05
    # the checker's red and blue squares show on the face: far more blue than the skin's own
    blue_minus_red = (mapped[..., 2] - mapped[..., 0])[skin]
    assert np.percentile(blue_minus_red, 90) > np.percentile((own[..., 2] - own[..., 0])[skin], 90) + 40
    shots = os.environ.get("AAM_SHOTS")
    if shots:
        os.makedirs(shots, exist_ok=True)
        tab.grab().save(os.path.join(shots, "animate_head_maps.png"))
    assert tab.load_head_maps(None)                          # back to the head's own materials
    np.testing.assert_array_equal(view_image(tab.view), own)
