"""Live Link Face CSV: the documented 63-column header and values that round-trip through csv."""

import csv

import numpy as np
import pytest

from animator.export import ExportError, Take, write_export
from animator.export.channels import channel_map_from_dict, default_channel_map
from animator.export.livelink_csv import (LIVELINK_COLUMNS, format_timecodes, read_livelink_csv,
                                          write_livelink_csv)

# copied from ../shared/DESIGN.md ("Exchange formats and tools"), the app's own header
DOCUMENTED_HEADER = (
    "Timecode,BlendShapeCount,EyeBlinkLeft,EyeLookDownLeft,EyeLookInLeft,EyeLookOutLeft,EyeLookUpLeft,"
    "EyeSquintLeft,EyeWideLeft,EyeBlinkRight,EyeLookDownRight,EyeLookInRight,EyeLookOutRight,EyeLookUpRight,"
    "EyeSquintRight,EyeWideRight,JawForward,JawRight,JawLeft,JawOpen,MouthClose,MouthFunnel,MouthPucker,MouthRight,"
    "MouthLeft,MouthSmileLeft,MouthSmileRight,MouthFrownLeft,MouthFrownRight,MouthDimpleLeft,MouthDimpleRight,"
    "MouthStretchLeft,MouthStretchRight,MouthRollLower,MouthRollUpper,MouthShrugLower,MouthShrugUpper,MouthPressLeft,"
    "MouthPressRight,MouthLowerDownLeft,MouthLowerDownRight,MouthUpperUpLeft,MouthUpperUpRight,BrowDownLeft,"
    "BrowDownRight,BrowInnerUp,BrowOuterUpLeft,BrowOuterUpRight,CheekPuff,CheekSquintLeft,CheekSquintRight,"
    "NoseSneerLeft,NoseSneerRight,TongueOut,HeadYaw,HeadPitch,HeadRoll,LeftEyeYaw,LeftEyePitch,LeftEyeRoll,"
    "RightEyeYaw,RightEyePitch,RightEyeRoll").split(",")


def take(n=120, pose=False, fps=30.0):
    rng = np.random.default_rng(1)
    a = rng.uniform(0, 1, (n, 6))
    a[min(3, n - 1)] = np.nan
    p = rng.uniform(-0.5, 0.5, (n, 3)) if pose else None
    return Take(fps=fps, actions=a, pose=p)


def test_header_is_the_documented_63_columns():
    assert list(LIVELINK_COLUMNS) == DOCUMENTED_HEADER and len(DOCUMENTED_HEADER) == 63


@pytest.mark.parametrize("with_pose", [False, True])
def test_values_round_trip_through_the_csv_module(tmp_path, with_pose):
    t = take(pose=with_pose)
    path = tmp_path / "llf.csv"
    assert write_export(path, t) == "livelink"  # .csv -> Live Link Face by default
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == DOCUMENTED_HEADER
    assert len(rows) == 1 + t.n_frames and all(len(r) == 63 for r in rows)
    assert all(r[1] == "61" for r in rows[1:])
    col = {n: i for i, n in enumerate(rows[0])}
    ch = default_channel_map().values(t.filled_actions())
    for j, name in enumerate(default_channel_map().names):
        got = np.array([float(r[col[name[0].upper() + name[1:]]]) for r in rows[1:]])
        np.testing.assert_allclose(got, ch[:, j], atol=5e-7)
    # undriven blendshapes and the eyes are 0
    for name in ("CheekPuff", "TongueOut", "EyeLookUpLeft", "LeftEyeYaw", "RightEyeRoll"):
        assert all(float(r[col[name]]) == 0.0 for r in rows[1:])
    head = np.array([[float(r[col[c]]) for c in ("HeadYaw", "HeadPitch", "HeadRoll")] for r in rows[1:]])
    np.testing.assert_allclose(head, t.filled_pose(), atol=5e-7)
    # a frame without a face is the neutral face
    assert all(float(x) == 0.0 for x in rows[1 + 3][2:2 + 52])
    h, codes, values = read_livelink_csv(path)
    assert codes[0] == "00:00:00:00.000" and codes[31] == "00:00:01:01.000"
    assert values.shape == (t.n_frames, 61)


def test_timecodes():
    assert format_timecodes([0, 1 / 60, 59.99, 86400 + 2], 60) == [
        "00:00:00:00.000", "00:00:00:01.000", "00:00:59:59.400", "00:00:02:00.000"]
    assert format_timecodes([1 / 30 * 0.9996], 30) == ["00:00:00:01.000"]  # 999.6 thousandths carry over
    t = Take(fps=30, actions=np.zeros((2, 6)), start_seconds=17 * 3600 + 42 * 60 + 41 + 20.466 / 30)
    assert read_codes(t)[0] == "17:42:41:20.466"


def read_codes(t):
    from animator.export.livelink_csv import format_livelink_csv
    return [ln.split(",")[0] for ln in format_livelink_csv(t).splitlines()[1:]]


def test_renamed_channel_that_is_not_arkit_is_refused(tmp_path):
    cmap = channel_map_from_dict({"rename": {"jawOpen": "MouthOpenBig"}}, "my-rig.json")
    with pytest.raises(ExportError, match=r"MouthOpenBig.*my-rig\.json.*52 ARKit"):
        write_livelink_csv(tmp_path / "x.csv", take(3), cmap)
    assert not (tmp_path / "x.csv").exists()


def test_scaled_channel(tmp_path):
    cmap = channel_map_from_dict({"scale": {"jawOpen": 0.5}})
    t = Take(fps=30, actions=np.array([[0.8, 0, 0, 0, 0, 0]]))
    write_livelink_csv(tmp_path / "s.csv", t, cmap)
    _, _, v = read_livelink_csv(tmp_path / "s.csv")
    assert v[0, LIVELINK_COLUMNS.index("JawOpen") - 2] == pytest.approx(0.4)
