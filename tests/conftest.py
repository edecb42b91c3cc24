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
