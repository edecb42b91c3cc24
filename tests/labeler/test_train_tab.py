"""The Train tab trains from image paths: one decoded image at a time, with progress and cancel."""

import os
import weakref

import numpy as np
import pytest

pytest.importorskip("pytestqt")

import aam.training  # noqa: E402
from aam.imageio import save_image  # noqa: E402
from aam.templates import IMM73  # noqa: E402
from labeler.project import Project  # noqa: E402
from labeler.train_tab import TrainTab, train_from_items  # noqa: E402
from labeler.workers import Cancelled  # noqa: E402

from .conftest import synthetic_face, synthetic_shape  # noqa: E402

PARAMS = {"features": "intensity", "scales": (1.0,), "n_shape": (3,), "n_appearance": (4,), "diagonal": 80.0}


@pytest.fixture
def labelled(tmp_path):
    """A project of 8 synthetic images, all verified."""
    folder = tmp_path / "proj"
    folder.mkdir()
    for i in range(8):
        save_image(str(folder / f"img_{i:02d}.png"), synthetic_face(seed=i))
    p = Project.create(folder, template=IMM73)
    for i in range(len(p)):
        rec = p.record(i).copy()
        rec.points[:] = synthetic_shape(IMM73, seed=i)
        rec.status = "verified"
        p.save_record(rec)
    return p


class LoadSpy:
    """Wraps ``aam.training.load_image``: what it was given and how many decoded images were
    still alive each time it was called."""

    def __init__(self, real):
        self.real, self.args, self.alive_at_call, self._refs = real, [], [], []

    def __call__(self, path, *a, **k):
        self.alive_at_call.append(sum(r() is not None for r in self._refs))
        self.args.append(path)
        img = self.real(path, *a, **k)
        self._refs.append(weakref.ref(img))
        return img


@pytest.fixture
def spy(monkeypatch):
    s = LoadSpy(aam.training.load_image)
    monkeypatch.setattr(aam.training, "load_image", s)
    return s


def test_train_from_items_streams_paths(labelled, spy):
    items = labelled.verified_items()
    calls = []
    model = train_from_items(items, labelled.template, progress=lambda d, t, m="": calls.append((d, t, m)), **PARAMS)
    assert model.n_points == 73 and model.provenance["n_training_images"] == 8
    # every image read by train_aam itself, from its path, and only one decoded image alive at a time
    assert spy.args == [p for p, _ in items] and all(isinstance(a, str) for a in spy.args)
    assert max(spy.alive_at_call) <= 1, spy.alive_at_call
    # train_aam's own progress, passed through: 0 .. total, never backwards, one report per image
    done = [d for d, _, _ in calls]
    total = calls[0][1]
    assert done[0] == 0 and done[-1] == total and done == sorted(done)
    assert {t for _, t, _ in calls} == {total}
    assert sum("warping image" in m for _, _, m in calls) == 8


def test_cancel_stops_reading_images(labelled, spy):
    """A cancel (the progress callback raising) stops training at the next report: no more images are read."""
    items = labelled.verified_items()

    def progress(done, total, message=""):
        if "warping image 3/" in message:
            raise Cancelled()

    with pytest.raises(Cancelled):
        train_from_items(items, labelled.template, progress=progress, **PARAMS)
    assert len(spy.args) == 3


def test_train_tab_trains_from_paths(labelled, spy, qtbot, settings, tmp_path):
    tab = TrainTab(settings)
    qtbot.addWidget(tab)
    tab.resize(1000, 700)
    tab.show()
    tab.set_project(labelled)
    tab.holdout.setValue(0.0)
    tab.features.setCurrentText("intensity")
    tab.scales.setCurrentText("1.0")
    tab.n_shape.setValue(3)
    tab.n_app.setValue(4)
    tab.diagonal.setValue(80)
    seen = []
    tab.progress.valueChanged.connect(seen.append)
    with qtbot.waitSignal(tab.model_trained, timeout=120000) as blocker:
        tab.train_btn.click()
        assert not tab.train_btn.isEnabled() and tab.cancel_btn.isEnabled()
    model = blocker.args[0]
    assert model is tab.model and model.provenance["n_training_images"] == 8 == len(tab.trained_items)
    assert model.provenance["training_folders"] == [{"path": os.path.abspath(labelled.folder), "n": 8, "held_out": 0}]
    assert spy.args == [p for p, _ in tab.trained_items] and max(spy.alive_at_call) <= 1
    assert tab.progress.value() == 100 and seen == sorted(seen) and seen[-1] == 100
    assert tab.train_btn.isEnabled() and not tab.cancel_btn.isEnabled() and tab.export_btn.isEnabled()
    assert "Trained on 8 images" in tab.info.text()
    np.testing.assert_array_equal(model.levels[-1].shape_model.mean.shape, (73, 2))
    tab.grab().save(str(tmp_path / "train_tab_trained.png"))


def _small_tab(settings, qtbot, project, holdout=0.0, n_shape=3):
    """A Train tab on ``project`` with a one-scale, few-mode form (quick to train)."""
    tab = TrainTab(settings)
    qtbot.addWidget(tab)
    tab.set_project(project)
    tab.holdout.setValue(holdout)
    tab.scales.setCurrentText("1.0")
    tab.n_shape.setValue(n_shape)
    tab.n_app.setValue(4)
    return tab


def test_train_tab_cancel(labelled, qtbot, settings):
    tab = _small_tab(settings, qtbot, labelled)
    tab.train_btn.click()
    task = tab._task
    tab.cancel()
    qtbot.waitUntil(lambda: not task.running, timeout=60000)
    assert task.outcome == "cancelled" and tab.model is None
    assert tab.info.text() == "Training cancelled." and tab.train_btn.isEnabled()


def test_train_tab_learns_from_the_seed_data_too(labelled, qtbot, settings, tmp_path):
    """With seed data (File ▸ Seed data) the Train tab trains on it besides the verified images,
    never holding seed faces out, and says so in the model's provenance; unticked, it does not."""
    from aam.landmarks import write_pts
    from labeler.seed_data import set_seed_folders

    seed = tmp_path / "seed"
    seed.mkdir()
    for i in range(6):
        save_image(str(seed / f"s_{i}.png"), synthetic_face(seed=100 + i))
        write_pts(str(seed / f"s_{i}.pts"), synthetic_shape(IMM73, seed=100 + i))
    save_image(str(seed / "s_9.png"), synthetic_face(seed=109))
    (seed / "s_9.pts").write_text("version: 1\nn_points: 73\n{\n1 2\n}\n")  # truncated: left out, counted
    set_seed_folders(labelled, [str(seed)])
    tab = _small_tab(settings, qtbot, labelled, holdout=0.25, n_shape=12)
    tab.cascade_stages.setValue(0)
    assert tab.use_seed.isChecked()
    with qtbot.waitSignal(tab.model_trained, timeout=120000) as blocker:
        tab.train_btn.click()
        assert "and the seed data (1 folder)" in tab.info.text()
    model = blocker.args[0]
    assert len(tab.trained_items) == 6 and len(tab.heldout_items) == 2
    assert model.provenance["n_training_images"] == 12
    assert model.provenance["seed_faces"] == [{"path": str(seed), "n": 6, "left_out": 1}]
    assert model.provenance["training_folders"][1] == {"path": str(seed), "n": 6, "left_out": 1}
    # the shape modes are capped by every face trained on, not by the project's 6 alone
    assert model.levels[-1].shape_model.n_components > 5
    assert "Trained on 6 images and 6 seed faces (1 unreadable seed annotations left out)" in tab.info.text()
    qtbot.waitUntil(lambda: tab._eval_task is None or not tab._eval_task.running, timeout=120000)
    tab.use_seed.setChecked(False)
    with qtbot.waitSignal(tab.model_trained, timeout=120000) as blocker:
        tab.train_btn.click()
    assert blocker.args[0].provenance["n_training_images"] == 6 and "seed_faces" not in blocker.args[0].provenance
    qtbot.waitUntil(lambda: tab._eval_task is None or not tab._eval_task.running, timeout=120000)
