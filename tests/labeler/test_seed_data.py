"""Seed data: labelled folders a project also trains on; stored in project.json, checked, read."""

import json

import numpy as np
import pytest

from aam.errors import ProjectError
from aam.imageio import save_image
from aam.landmarks import write_pts
from aam.templates import IBUG68, IMM73
from labeler.project import Project
from labeler.seed_data import load_seed_items, seed_folders, set_seed_folders
from tests.labeler.conftest import synthetic_face, synthetic_shape


def _seed(folder, n, template=IBUG68, bad=()):
    folder.mkdir()
    shapes = []
    for i in range(n):
        save_image(str(folder / f"s{i}.png"), synthetic_face(seed=i))
        s = synthetic_shape(template, seed=i)
        shapes.append(s)
        if i in bad:
            (folder / f"s{i}.pts").write_text("version: 1\nn_points: 3\n{\n1 2\n}\n")
        else:
            write_pts(str(folder / f"s{i}.pts"), s)
    return shapes


def test_seed_folders_are_stored_checked_and_read(tmp_path):
    shapes = _seed(tmp_path / "public", 4, bad=(2,))
    proj_dir = tmp_path / "proj"
    proj_dir.mkdir()
    save_image(str(proj_dir / "a.png"), synthetic_face(seed=9))
    p = Project.create(proj_dir, template=IBUG68)
    inner = proj_dir / "earlier"
    _seed(inner, 2)
    set_seed_folders(p, [tmp_path / "public", inner])
    # outside the project: absolute; inside: relative, so the project can move
    stored = json.loads((proj_dir / "project.json").read_text())["settings"]["seed_data"]
    assert stored == [str(tmp_path / "public"), "earlier"]
    again = Project.open(proj_dir)
    assert seed_folders(again) == [str(tmp_path / "public"), str(inner)]
    logged = []
    paths, got = load_seed_items(seed_folders(again), IBUG68, log=logged.append)
    # the bad file is reported by name and left out; the rest are read in folder then file order
    assert [p.rsplit("/", 1)[-1] for p in paths] == ["s0.png", "s1.png", "s3.png", "s0.png", "s1.png"]
    assert np.allclose(got[2], shapes[3], atol=1e-3)
    assert len(logged) == 1 and "s2.pts" in logged[0]


def test_unusable_seed_folders_change_nothing(tmp_path):
    proj_dir = tmp_path / "proj"
    proj_dir.mkdir()
    save_image(str(proj_dir / "a.png"), synthetic_face())
    p = Project.create(proj_dir, template=IBUG68)
    set_seed_folders(p, [])
    before = (proj_dir / "project.json").read_text()
    with pytest.raises(ProjectError, match="seed data .*missing"):
        set_seed_folders(p, [tmp_path / "missing"])
    _seed(tmp_path / "imm", 2, template=IMM73)
    with pytest.raises(ProjectError, match="do not fit the project's 68-point template"):
        set_seed_folders(p, [tmp_path / "imm"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(ProjectError, match="seed data .*empty"):
        set_seed_folders(p, [tmp_path / "empty"])
    assert (proj_dir / "project.json").read_text() == before and seed_folders(p) == []
