"""Shared fixtures: where the research datasets are, and skipping cleanly without them."""

import os

import pytest

DATASETS = os.environ.get("AAM_DATASETS") or os.path.abspath(
    os.path.join(os.path.dirname(__file__), "..", "..", "shared", "datasets"))


def dataset_path(*parts):
    """Path inside ``../shared/datasets``; skips the calling test when it is absent."""
    p = os.path.join(DATASETS, *parts)
    if not os.path.exists(p):
        pytest.skip(f"research dataset not available: {p} (set AAM_DATASETS or put ../shared beside the repo)")
    return p


@pytest.fixture
def datasets():
    """The datasets folder, or skip."""
    return dataset_path()


@pytest.fixture(autouse=True)
def _automatic_garbage_collection_between_tests():
    """A main window, or a GUI component starting a thread, switches automatic collection off for its process (animator.ui.gui_gc: it then
    collects on the GUI thread's timer, which runs only while a test spins the event loop); the
    next test starts with it on again, as a process without a window has it."""
    yield
    import gc
    import sys

    mod = sys.modules.get("animator.ui.gui_gc")
    if mod is not None and mod.installed():
        gc.enable()
