"""ARKit channel mapping (left/right checked on the default head), user mapping files, takes, weights CSV."""

import csv
import json

import numpy as np
import pytest

from animator.export import ExportError, Take, TakeRecorder, write_export
from animator.export.channels import (ARKIT_BLENDSHAPES, DEFAULT_CHANNELS, default_channel_map,
                                      load_channel_map)
from animator.export.take import pose_angles, read_weights_csv
from animator.rig.actions import EXPRESSIVE_ACTIONS


def test_default_mapping():
    m = default_channel_map()
    assert set(m.names) == {"jawOpen", "mouthSmileLeft", "mouthSmileRight", "eyeBlinkLeft", "eyeBlinkRight",
                            "browOuterUpLeft", "browOuterUpRight", "browInnerUp"}
    assert all(n in ARKIT_BLENDSHAPES for n in m.names)
    assert list(m.names) == sorted(m.names, key=ARKIT_BLENDSHAPES.index)  # Apple's order

    def one(action, value=1.0):
        b = np.zeros(6)
        b[EXPRESSIVE_ACTIONS.index(action)] = value
        return dict(zip(m.names, m.values(b)))

    assert one("mouth_opened")["jawOpen"] == 1.0
    assert one("smile")["mouthSmileLeft"] == one("smile")["mouthSmileRight"] == 1.0
    assert one("left_eye_closed")["eyeBlinkLeft"] == 1.0 and one("left_eye_closed")["eyeBlinkRight"] == 0.0
    assert one("right_eye_closed")["eyeBlinkRight"] == 1.0 and one("right_eye_closed")["eyeBlinkLeft"] == 0.0
    assert one("left_eyebrow_raised")["browOuterUpLeft"] == 1.0 and one("left_eyebrow_raised")["browInnerUp"] == 0.5
    both = m.values(np.array([0, 0, 0, 0, 1.0, 1.0]))
    assert both[list(m.names).index("browInnerUp")] == 1.0
    assert np.all(m.values(np.full(6, np.nan)) == 0)  # no face: neutral
    assert np.all(m.values(np.full(6, 3.0)) <= 1)    # clamped to ARKit's [0, 1]


def test_left_means_the_subjects_left_on_the_rendered_head(head):
    """left_eye_closed -> eyeBlinkLeft: its vertices lie at head x > 0 and, seen by the renderer's
    camera in front of the face, on the image's right - the subject's own left, as in ARKit."""
    from animator.render.renderer import camera_matrices, project_points

    lo, hi = head.vertices.min(0), head.vertices.max(0)
    cam = camera_matrices((lo + hi) / 2, np.linalg.norm(hi - lo) / 2, 640, 480)
    centre_x = project_points(((lo + hi) / 2)[None], cam)[0, 0]
    for action, channel in (("left_eye_closed", "eyeBlinkLeft"), ("left_eyebrow_raised", "browOuterUpLeft"),
                            ("right_eye_closed", "eyeBlinkRight"), ("right_eyebrow_raised", "browOuterUpRight")):
        moved = np.linalg.norm(head.deltas[EXPRESSIVE_ACTIONS.index(action)], axis=1) > 1e-6
        x_img = project_points(head.vertices[moved], cam)[:, 0].mean()
        on_image_right = x_img > centre_x
        assert on_image_right == action.startswith("left"), action
        assert DEFAULT_CHANNELS[channel] == {action: 1.0}
    # the face looks at the camera (+z): the nose tip is the nearest vertex
    assert head.vertices[:, 2].argmax() in np.flatnonzero(head.parts == 0)


def test_user_mapping_file(tmp_path):
    p = tmp_path / "rig.json"
    p.write_text(json.dumps({"format": "aam-workbench-channels", "version": 1,
                             "rename": {"jawOpen": "JawOpen_rig"}, "scale": {"mouthSmileLeft": 0.5},
                             "drop": ["browInnerUp"]}))
    m = load_channel_map(p)
    assert "JawOpen_rig" in m.names and "jawOpen" not in m.names and "browInnerUp" not in m.names
    v = dict(zip(m.names, m.values(np.array([0.6, 0.8, 0, 0, 0, 0]))))
    assert v["JawOpen_rig"] == pytest.approx(0.6) and v["mouthSmileLeft"] == pytest.approx(0.4)
    full = tmp_path / "full.json"
    full.write_text(json.dumps({"channels": {"Mouth_A": {"mouth_opened": 1.0}, "Blink": {"left_eye_closed": 0.5,
                                                                                       "right_eye_closed": 0.5}},
                                "clamp": False}))
    m2 = load_channel_map(full)
    assert m2.names == ("Mouth_A", "Blink") and m2.clamp is False
    np.testing.assert_allclose(m2.values(np.array([2.0, 0, 1, 1, 0, 0])), [2.0, 1.0])


@pytest.mark.parametrize("content, message", [
    ("{not json", "not valid JSON"),
    ("[1, 2]", "must be a JSON object"),
    ('{"chanels": {}}', "unknown key"),
    ('{"format": "other"}', "'format' must be"),
    ('{"version": 9}', "mapping version 9"),
    ('{"channels": {"x": {"frown": 1}}}', "unknown action 'frown'"),
    ('{"channels": {"x": {"smile": "big"}}}', "must be a finite number"),
    ('{"scale": {"nope": 2}}', "unknown channel 'nope'"),
    ('{"rename": {"jawOpen": "eyeBlinkLeft"}}', "both named 'eyeBlinkLeft'"),
    ('{"rename": {"jawOpen": "a,b"}}', "without commas"),
    ('{"drop": ["jawOpen", "mouthSmileLeft", "mouthSmileRight", "eyeBlinkLeft", "eyeBlinkRight", '
     '"browInnerUp", "browOuterUpLeft", "browOuterUpRight"]}', "leaves no channel"),
    ('{"clamp": "yes"}', "'clamp' must be true or false"),
])
def test_bad_mapping_files_name_the_file(tmp_path, content, message):
    p = tmp_path / "bad-map.json"
    p.write_text(content)
    with pytest.raises(ExportError) as e:
        load_channel_map(p)
    assert str(p) in str(e.value) and message in str(e.value)


def test_missing_mapping_file(tmp_path):
    with pytest.raises(ExportError, match="missing.json: cannot read"):
        load_channel_map(tmp_path / "missing.json")


def test_take_and_recorder():
    rec = TakeRecorder(fps=30)
    rec.add(np.ones(6))  # not recording: ignored
    rec.start()
    rec.add(np.full(6, 0.2), t=10.0)
    rec.add(None, t=10.033)
    rec.add(np.full(7, 0.1), t=10.033, pose=(0.1, 0.2, 0.3))  # same time: nudged forward; 7 weights: normal dropped
    t = rec.stop()
    assert t.n_frames == 3 and t.times[0] == 0 and np.all(np.diff(t.times) > 0)
    assert t.face.tolist() == [True, False, True]
    assert np.isnan(t.pose[0]).all() and t.filled_pose()[2].tolist() == [0.1, 0.2, 0.3]
    with pytest.raises(ExportError, match="strictly increasing"):
        Take(fps=30, actions=np.zeros((2, 6)), times=[0, 0])
    with pytest.raises(ExportError, match="fps"):
        Take(fps=0, actions=np.zeros((2, 6)))
    with pytest.raises(ExportError, match="actions must be"):
        Take(fps=30, actions=np.zeros((2, 4)))


def test_pose_angles_invert_the_renderer_rotation():
    from animator.rig.rotation import rotation_matrix
    for ypr in [(0, 0, 0), (30, -20, 10), (-70, 45, -160)]:
        np.testing.assert_allclose(np.degrees(pose_angles(rotation_matrix(*ypr))), ypr, atol=1e-9)


@pytest.mark.parametrize("arkit", [False, True])
def test_weights_csv_export(tmp_path, arkit):
    rng = np.random.default_rng(3)
    a = rng.uniform(0, 1, (20, 6))
    a[4] = np.nan
    t = Take(fps=25, actions=a)
    p = tmp_path / "w.csv"
    assert write_export(p, t, format="csv", arkit_names=arkit) == "csv"
    rows = list(csv.DictReader(open(p, newline="")))
    assert len(rows) == 20 and rows[4]["face"] == "0" and rows[5]["face"] == "1"
    if arkit:
        m = default_channel_map()
        assert list(rows[0])[3:] == list(m.names)
        np.testing.assert_allclose([float(rows[7][n]) for n in m.names], m.values(a[7]), atol=1e-6)
    else:
        back = read_weights_csv(p, fps=25)
        np.testing.assert_allclose(back.actions, a, atol=1e-6, equal_nan=True)
        np.testing.assert_allclose(back.times, t.times, atol=1e-6)
