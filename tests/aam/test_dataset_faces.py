"""Labelled folders with group photos: one item per annotated face (300-W ``name_1.pts`` ...)."""

import numpy as np
import pytest

from aam.dataset import find_labelled_images
from aam.errors import ModelError
from aam.imageio import save_image
from aam.landmarks import write_pts
from aam.templates import IBUG68


def _face(x):
    return IBUG68.mean_shape * 40 + [x, 60]


def test_group_photo_gives_one_item_per_face(tmp_path):
    img = np.zeros((120, 320, 3), np.uint8)
    save_image(str(tmp_path / "party.png"), img)
    for k in range(3):
        write_pts(str(tmp_path / f"party_{k + 1}.pts"), _face(50 + 100 * k))
    write_pts(str(tmp_path / "party_5.pts"), _face(0))  # after a gap: not a face of party
    save_image(str(tmp_path / "solo.png"), img)
    write_pts(str(tmp_path / "solo.pts"), _face(160))
    # HELEN style: each face is its own image file; x_1.pts is x_1.jpg's, not a face of x
    for k in (1, 2):
        save_image(str(tmp_path / f"x_{k}.png"), img)
        write_pts(str(tmp_path / f"x_{k}.pts"), _face(160))
    save_image(str(tmp_path / "x.png"), img)
    items = find_labelled_images(tmp_path)
    got = [(it.image_path.rsplit("/", 1)[1], it.annotation_path.rsplit("/", 1)[1], it.face, it.n_faces) for it in items]
    assert got == [("party.png", "party_1.pts", 1, 3), ("party.png", "party_2.pts", 2, 3),
                   ("party.png", "party_3.pts", 3, 3), ("solo.png", "solo.pts", 1, 1),
                   ("x_1.png", "x_1.pts", 1, 1), ("x_2.png", "x_2.pts", 1, 1)]
    np.testing.assert_allclose(items[2].load_shape(), _face(250), atol=1e-3)


def test_no_annotation_still_an_error(tmp_path):
    save_image(str(tmp_path / "a.png"), np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(ModelError, match="no image with a same-named"):
        find_labelled_images(tmp_path)
