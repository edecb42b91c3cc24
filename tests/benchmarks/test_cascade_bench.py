"""benchmarks.cascade --train with several labelled folders: pooled in order, counted per folder,
a test image among them refused, the same face given twice trained on once."""

import shutil

import numpy as np
import pytest

from aam.imageio import save_image
from aam.landmarks import write_pts
from benchmarks.cascade import main, training_items


def _folder(root, name, n, seed):
    """``n`` small labelled 68-point images (distinct pixels) in ``root/name``."""
    rng = np.random.default_rng(seed)
    d = root / name
    d.mkdir()
    for k in range(n):
        save_image(str(d / f"{name}_{k:02d}.png"), rng.integers(0, 255, (40, 40, 3), dtype=np.uint8))
        write_pts(str(d / f"{name}_{k:02d}.pts"), rng.uniform(5, 35, (68, 2)))
    return d


def test_folders_are_pooled_in_order_and_counted(tmp_path):
    a, b = _folder(tmp_path, "a", 3, 0), _folder(tmp_path, "b", 2, 1)
    items, per = training_items([str(a), str(b)])
    assert [it["image"].rsplit("/", 1)[1] for it in items] == ["a_00.png", "a_01.png", "a_02.png",
                                                              "b_00.png", "b_01.png"]
    assert [p["n"] for p in per] == [3, 2]
    assert all(it["gt"].shape == (68, 2) for it in items)
    # --limit-train keeps the first images of the pooled list; the counts stay the folders'
    items, per = training_items([str(a), str(b)], limit=4)
    assert len(items) == 4 and [p["n"] for p in per] == [3, 2]


def test_a_folder_given_twice_is_trained_on_once(tmp_path):
    a = _folder(tmp_path, "a", 3, 0)
    items, per = training_items([str(a), str(a)])
    assert len(items) == 3 and [p["n"] for p in per] == [3, 0]


def test_a_test_image_in_the_training_folders_is_refused(tmp_path):
    a, test = _folder(tmp_path, "a", 3, 0), _folder(tmp_path, "test", 2, 1)
    # a copy under another name is the same image
    shutil.copy(test / "test_01.png", tmp_path / "a" / "copied.png")
    shutil.copy(test / "test_01.pts", tmp_path / "a" / "copied.pts")
    with pytest.raises(SystemExit, match="copied.png: a test image"):
        training_items([str(a)], [str(p) for p in sorted(test.glob("*.png"))])
    # without the copy the folders are disjoint
    (tmp_path / "a" / "copied.png").unlink()
    items, _ = training_items([str(a)], [str(p) for p in sorted(test.glob("*.png"))])
    assert len(items) == 3


def test_train_is_required_without_a_loaded_model(capsys):
    with pytest.raises(SystemExit):
        main(["--test", "unused"])
    assert "--train is required" in capsys.readouterr().err


def test_part_stages_by_group_names_or_point_indices():
    from benchmarks.cascade import parse_parts
    assert parse_parts("none") is None
    assert parse_parts("2,4,3,right_eye+left_eye;2,3,3,48+54") == [(2.0, 4, 3, ("right_eye", "left_eye")),
                                                                   (2.0, 3, 3, (48, 54))]
