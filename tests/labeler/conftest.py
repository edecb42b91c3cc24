"""Qt fixtures for the labeler tests: offscreen platform (set before any Qt import), small projects."""

import os

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from aam.imageio import save_image  # noqa: E402
from aam.templates import IMM73  # noqa: E402


def synthetic_face(w=320, h=240, seed=0):
    """A synthetic image (smooth gradient and a bright ellipse) - enough to edit and export."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    img = np.zeros((h, w, 3), np.uint8)
    base = 40 + 100 * xx / w + rng.normal(0, 3, (h, w))
    face = ((xx - w / 2) / (0.22 * w)) ** 2 + ((yy - h / 2) / (0.35 * h)) ** 2 < 1
    base[face] += 80
    for c in range(3):
        img[..., c] = np.clip(base + 10 * c, 0, 255)
    return img


def synthetic_shape(template, w=320, h=240, seed=0):
    """The template's mean shape placed on the synthetic face, a little jittered."""
    rng = np.random.default_rng(seed)
    s = template.mean_shape * (0.25 * w) + [w / 2, h / 2]
    return s + rng.normal(0, 0.5, s.shape)


@pytest.fixture
def synth_project(tmp_path):
    """A project of 4 synthetic images with the IMM-73 template (nothing labelled yet)."""
    from labeler.project import Project

    folder = tmp_path / "proj"
    folder.mkdir()
    for i in range(4):
        save_image(str(folder / f"img_{i:02d}.png"), synthetic_face(seed=i))
    return Project.create(folder, template=IMM73)


@pytest.fixture
def imm_project(tmp_path):
    """A project over a copy of 12 IMM frontal images with their .asf files imported as verified."""
    import shutil

    from tests.conftest import dataset_path

    from labeler.project import Project

    src = dataset_path("imm_frontal")
    folder = tmp_path / "imm"
    folder.mkdir()
    names = sorted(n for n in os.listdir(src) if n.endswith(".jpg"))[:12]
    for n in names:
        shutil.copy(os.path.join(src, n), folder / n)
        shutil.copy(os.path.join(src, n[:-4] + ".asf"), folder / (n[:-4] + ".asf"))
    p = Project.create(folder, template=IMM73)
    res = p.import_asf()
    assert res["imported"] == len(names), res
    return p
