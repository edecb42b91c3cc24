"""Issue 17: projects beside read-only data - the image root lives elsewhere and is never written."""

import hashlib
import json
import os
import shutil

import numpy as np
import pytest

from aam.imageio import save_image
from aam.templates import IMM73
from labeler.project import Project, ProjectError

from .conftest import synthetic_face


def _dataset(folder, n=4):
    os.makedirs(os.path.join(folder, "sub"), exist_ok=True)
    for i in range(n):
        sub = "sub" if i % 2 else ""
        save_image(os.path.join(folder, sub, f"p_{i:02d}.png"), synthetic_face(seed=i))
    return folder


def _snapshot(folder):
    out = {}
    for dp, dn, fn in os.walk(folder):
        for f in fn:
            p = os.path.join(dp, f)
            out[os.path.relpath(p, folder)] = (os.stat(p).st_mtime_ns, hashlib.sha1(open(p, "rb").read()).hexdigest())
        out[os.path.relpath(dp, folder) + "/"] = sorted(dn + fn)
    return out


def test_project_elsewhere_stores_relative_and_absolute_root(tmp_path):
    data = _dataset(str(tmp_path / "data"))
    p = Project.create(tmp_path / "work" / "proj", images=data, template=IMM73)
    assert p.external_images and sorted(p.images) == ["p_00.png", "p_02.png", "sub/p_01.png", "sub/p_03.png"]
    m = json.load(open(p.manifest_path))
    assert m["image_root"] == {"absolute": data, "relative": "../../data"}
    assert p.image_path("sub/p_01.png") == os.path.join(data, "sub", "p_01.png")
    # project and data moved together: the relative path finds the data
    shutil.move(str(tmp_path / "work"), str(tmp_path / "moved" / "work") if os.makedirs(tmp_path / "moved") is None else "")
    shutil.move(data, str(tmp_path / "moved" / "data"))
    q = Project.open(tmp_path / "moved" / "work" / "proj")
    assert not q.root_missing and q.image_path(0) == str(tmp_path / "moved" / "data" / "p_00.png")
    # the project moved alone (deeper): the relative path misses, the absolute one still finds it
    shutil.move(str(tmp_path / "moved" / "data"), data)
    q = Project.open(tmp_path / "moved" / "work" / "proj")
    assert not q.root_missing and q.image_path(0) == os.path.join(data, "p_00.png")


def test_missing_root_is_reported_and_located(tmp_path):
    data = _dataset(str(tmp_path / "data"))
    p = Project.create(tmp_path / "proj", images=data, template=IMM73)
    p.set_points(0, IMM73.mean_shape * 60 + [160, 120])
    shutil.move(data, str(tmp_path / "moved"))
    q = Project.open(tmp_path / "proj")
    assert q.root_missing and q.status(0) == "verified"  # the labels are all still there
    with pytest.raises(ProjectError, match="none of the project's 4 images"):
        q.relocate_images(tmp_path / "proj")
    assert q.relocate_images(tmp_path / "moved") == 4
    r = Project.open(tmp_path / "proj")
    assert not r.root_missing and r.image_path(0) == str(tmp_path / "moved" / "p_00.png")


def test_images_never_followed_outside_the_root(tmp_path):
    data = _dataset(str(tmp_path / "data"))
    secret = tmp_path / "secret"
    secret.mkdir()
    save_image(str(secret / "s.png"), synthetic_face())
    p = Project.create(tmp_path / "proj", images=data, template=IMM73)
    os.symlink(secret, os.path.join(data, "link"))
    m = json.load(open(p.manifest_path))
    m["images"].append("link/s.png")
    json.dump(m, open(p.manifest_path, "w"))
    with pytest.raises(ProjectError, match="resolves outside"):
        Project.open(p.folder)
    m["images"][-1] = "../secret/s.png"
    json.dump(m, open(p.manifest_path, "w"))
    with pytest.raises(ProjectError, match="escapes"):
        Project.open(p.folder)


@pytest.mark.gui
def test_labelling_a_read_only_dataset_never_writes_it(tmp_path, make_window):
    pytest.importorskip("pytestqt")
    data = _dataset(str(tmp_path / "data"))
    os.chmod(os.path.join(data, "sub"), 0o555)
    os.chmod(data, 0o555)
    before = _snapshot(data)
    try:
        w = make_window()
        proj = w.new_project(str(tmp_path / "proj"), data, "imm73")
        assert proj is not None, w.errors
        lt = w.label_tab
        assert lt.current_doc()[0].status == "auto"
        lt.verify_and_next()
        lt.verify_and_next()
        w.project.export_pts(str(tmp_path / "pts"))
        w.project.export_coco(str(tmp_path / "coco.json"))
        w.close()
        assert Project.open(tmp_path / "proj").counts()["verified"] == 2
        assert _snapshot(data) == before  # not a byte, not a file added
        assert w.errors == []
        # the dataset moved: the window says so and offers to locate it
        os.chmod(data, 0o755)
        shutil.move(data, str(tmp_path / "data_moved"))
        w2 = make_window(str(tmp_path / "proj"))
        assert any(t == "Image folder not found" and "Locate image folder" in m for t, m in w2.errors)
        assert w2.locate_images(str(tmp_path / "data_moved")) == 4
        assert w2.label_tab.image is not None
        np.testing.assert_allclose(w2.label_tab.current_doc()[0].points.shape, (73, 2))
    finally:
        for d in (data, str(tmp_path / "data_moved")):
            if os.path.isdir(d):
                os.chmod(d, 0o755)
