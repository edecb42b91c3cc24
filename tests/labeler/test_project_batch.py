"""Project.batch_saves and forget_record: many saves without rewriting the index each time, nothing lost."""

import os
import shutil

import numpy as np
import pytest

from labeler.project import INDEX_FILE, Project, ProjectConflictError

from .conftest import synthetic_shape


def _many_images_project(tmp_path, n):
    """A project over ``n`` copies of one small synthetic PNG."""
    from aam.imageio import save_image

    from .conftest import synthetic_face

    src = tmp_path / "src.png"
    save_image(str(src), synthetic_face(64, 48))
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    for k in range(n):
        shutil.copyfile(src, imgs / f"img_{k:04d}.png")
    return Project.create(tmp_path / "proj", images=str(imgs), template="imm73")


def test_a_batch_of_saves_writes_the_index_rarely_and_once_at_its_end(tmp_path, monkeypatch):
    p = _many_images_project(tmp_path, 60)
    writes = []
    real = Project._save_index
    monkeypatch.setattr(Project, "_save_index", lambda self: (writes.append(1), real(self)))
    shape = synthetic_shape(p.template)
    with p.batch_saves(every_s=3600):
        for i in range(50):
            p.set_points(i, shape + i, status="auto")
            p.forget_record(i)
        p.set_broken(55, "cannot decode")
        assert len(writes) <= 1  # not once per save
    assert len(writes) <= 2  # ... and once when the block ends
    q = Project.open(p.folder)
    assert q.counts() == {"unlabelled": 10, "auto": 50, "verified": 0}
    assert q.broken_images() == {p.images[55]: "cannot decode"}
    np.testing.assert_allclose(q.record(7).points, shape + 7, atol=1e-4)
    os.unlink(os.path.join(q.annotations_dir, INDEX_FILE))  # the index is a cache: rebuilt from the records
    assert Project.open(p.folder).counts()["auto"] == 50


def test_a_crash_inside_a_batch_loses_no_saved_record(tmp_path):
    """The folder as a crash inside the block leaves it (index not yet rewritten): every saved record counts."""
    p = _many_images_project(tmp_path, 30)
    shape = synthetic_shape(p.template)
    p.set_points(0, shape, status="verified")  # saved before the batch: in the index
    with p.batch_saves(every_s=3600):
        for i in range(1, 21):
            p.set_points(i, shape - i, status="auto")
        crashed = tmp_path / "crashed"
        shutil.copytree(p.folder, crashed)
    q = Project.open(crashed)
    assert q.status(0) == "verified"
    assert [q.status(i) for i in range(1, 21)] == ["auto"] * 20
    assert q.counts()["unlabelled"] == 9
    np.testing.assert_allclose(q.record(20).points, shape - 20, atol=1e-4)


def test_forget_record_reads_it_again_and_keeps_the_conflict_check(tmp_path):
    p = _many_images_project(tmp_path, 3)
    shape = synthetic_shape(p.template)
    p.set_points(1, shape, status="auto")
    p.forget_record(1)
    assert p.status(1) == "auto"  # from the index, without the record in memory
    np.testing.assert_allclose(p.record(1).points, shape, atol=1e-4)
    # another program rewrites the record after this project read it: saving over it is refused
    path = p.record_path(1)
    with open(path, encoding="utf-8") as f:
        body = f.read()
    with open(path, "w", encoding="utf-8") as f:
        f.write(body.replace('"auto"', '"verified"'))
    with pytest.raises(ProjectConflictError):
        p.set_points(1, shape + 1, status="auto")
