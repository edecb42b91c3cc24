"""Starts from a face box: the box a user types (``parse_box``) and the reference shape put in it."""

import numpy as np
import pytest

from aam.errors import WorkbenchError
from aam.start_shapes import parse_box, shape_in_box


def test_a_typed_box_is_four_numbers_with_a_positive_size():
    assert parse_box("10,20.5,30,40") == (10.0, 20.5, 30.0, 40.0)
    for bad in ("1,2,3", "1,2,x,4", "1,2,0,4", "1,2,3,-4", "nan,2,3,4", ""):
        with pytest.raises(WorkbenchError, match="--face-box must be x,y,width,height"):
            parse_box(bad, "--face-box")


def test_the_reference_shape_fills_the_box():
    ref = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]])
    s = shape_in_box(ref, (10, 20, 20, 10))
    np.testing.assert_allclose(s.min(axis=0), [10, 20])
    np.testing.assert_allclose(s.max(axis=0), [30, 30])
