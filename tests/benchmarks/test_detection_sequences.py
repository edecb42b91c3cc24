"""The rolling-face videos of benchmarks.detection (also benchmarks.tracking's): length limits."""

import numpy as np
import pytest

from benchmarks.detection import MIN_SEQ_LEN, main, make_sequences
from tests.conftest import dataset_path


def test_too_short_sequences_are_a_clear_error(capsys):
    with pytest.raises(ValueError, match="--seq-len must be at least 12 frames"):
        next(make_sequences([], 30, MIN_SEQ_LEN - 2, 0))
    with pytest.raises(SystemExit):
        main(["--seq-len", "10", "--no-dlib"])
    assert "--seq-len must be at least 12 frames" in capsys.readouterr().err


def test_a_short_last_sequence_drifts_without_jumps():
    from aam.dataset import find_labelled_images

    items = find_labelled_images(dataset_path("helen", "testset"))
    frames = list(make_sequences(items, 2 * MIN_SEQ_LEN + 3, MIN_SEQ_LEN, 0))
    seqs = np.array([k for _, _, k in frames])
    assert len(frames) == 2 * MIN_SEQ_LEN + 3
    assert np.bincount(seqs).tolist() == [MIN_SEQ_LEN, MIN_SEQ_LEN, 3]
    for f, g, _ in frames:
        assert f.shape == (240, 320) and f.dtype == np.uint8 and g.shape == (68, 2)
