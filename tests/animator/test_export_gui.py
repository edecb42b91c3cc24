"""Export from the GUI: the Animate tab's *Export animation…* and the live dock's Record / Export
take / Stream VMC, driven through their widgets (pytest-qt; no OpenGL needed)."""

import os
from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("PySide6")

from tests.animator.conftest import x_display_problem  # noqa: E402

if x_display_problem() and os.environ.get("QT_QPA_PLATFORM", "xcb").startswith("xcb"):
    os.environ["QT_QPA_PLATFORM"] = "offscreen"   # no X display: the widgets still work without GL

import pygltflib  # noqa: E402

from animator.export.livelink_csv import read_livelink_csv  # noqa: E402

pytestmark = [pytest.mark.gui]
SHOTS = os.environ.get("AAM_SHOTS", "/tmp/shots")


def _result(b, t):
    from animator.solve.solver import WeightResult, normalise_weights
    w = None if b is None else WeightResult(actions=np.asarray(b, float), weights=normalise_weights(np.asarray(b, float)),
                                            raw=np.asarray(b, float), residual=0.0)
    return SimpleNamespace(weights=w, t_capture=t)


@pytest.fixture(scope="module")
def luts():
    from animator.render.skin_luts import bake_beckmann_lut, bake_diffuse_lut
    return bake_diffuse_lut(n_ndotl=64, n_curvature=32, n_samples=129), bake_beckmann_lut(64, 32)


@pytest.fixture
def tab(qtbot, head, luts):
    from animator.ui.animate_tab import AnimatorTab
    t = AnimatorTab(head=head, luts=luts)
    t.show_error_dialogs = False
    qtbot.addWidget(t)
    t.resize(1000, 700)
    t.show()
    yield t
    t.shutdown()


@pytest.fixture
def panel(qtbot, tab):
    from animator.ui.live_dock import LivePanel
    p = LivePanel(animator_tab=tab)
    p.show_error_dialogs = False
    qtbot.addWidget(p)
    p.resize(520, 560)
    p.show()
    yield p
    p.set_streaming(False)
    p.shutdown()


def test_animate_tab_exports_the_current_face_and_its_results(tab, tmp_path):
    tab.set_action_weights([0.7, 0, 0, 0.4, 0, 0])
    assert tab.export_button.text() == "Export animation…" and tab.export_action.text() == "Export animation…"
    assert tab.export_animation(tmp_path / "pose.glb")
    g = pygltflib.GLTF2().load(str(tmp_path / "pose.glb"))
    assert g.meshes[0].extras["targetNames"][3] == "left_eye_closed"
    tab.results = [_result([0.1 * k, 0, 0, 0, 0, 0], k) for k in range(5)] + [_result(None, 5)]
    assert tab.export_animation(tmp_path / "run.csv")  # .csv: Live Link Face
    header, codes, v = read_livelink_csv(tmp_path / "run.csv")
    np.testing.assert_allclose(v[:, header.index("JawOpen") - 2], [0, 0.1, 0.2, 0.3, 0.4, 0], atol=1e-6)
    assert not tab.export_animation(tmp_path / "x.fbx")
    assert "cannot tell the export format" in tab.errors[-1][1]
    os.makedirs(SHOTS, exist_ok=True)
    assert tab.grab().save(os.path.join(SHOTS, "export_animate_tab.png"))


def test_live_dock_records_exports_and_streams(panel, tab, qtbot, tmp_path):
    from tests.animator.test_export_vmc import Receiver
    rx = Receiver()
    try:
        panel.stream_url.setText(f"osc://127.0.0.1:{rx.port}")
        panel.stream_check.setChecked(True)
        assert panel.streamer is not None and not panel.stream_url.isEnabled()
        assert not panel.export_take_button.isEnabled()
        qtbot.mouseClick(panel.record_button, __import__("PySide6.QtCore").QtCore.Qt.MouseButton.LeftButton)
        assert panel.recorder.recording
        for k in range(40):
            panel.result_shown.emit(_result(None if k == 7 else [k / 40, 0, 0.5, 0, 0, 0], 100.0 + k / 30))
        os.makedirs(SHOTS, exist_ok=True)
        assert panel.grab().save(os.path.join(SHOTS, "export_live_dock_recording.png"))
        panel.record_button.click()
        assert not panel.recorder.recording and panel.last_take.n_frames == 40
        assert panel.export_take_button.isEnabled() and "recorded 40 frames" in panel.record_label.text()
        assert rx.wait_for(40) == 40
        assert panel.export_take(tmp_path / "take.glb")
        g = pygltflib.GLTF2().load(str(tmp_path / "take.glb"))
        times = g.accessors[g.animations[0].samplers[0].input]
        assert times.count == 40 and times.max[0] == pytest.approx(39 / 30, abs=1e-5)
        assert panel.export_take(tmp_path / "take.csv", format="csv", arkit_names=True)
        assert "jawOpen" in (tmp_path / "take.csv").read_text().splitlines()[0]
        assert panel.grab().save(os.path.join(SHOTS, "export_live_dock.png"))
    finally:
        panel.set_streaming(False)
        rx.close()
    assert panel.streamer is None and panel.stream_url.isEnabled()


def test_live_dock_bad_stream_address_is_reported(panel):
    panel.stream_url.setText("osc://127.0.0.1:notaport")
    panel.stream_check.setChecked(True)
    assert panel.streamer is None and not panel.stream_check.isChecked()
    assert panel.errors and "bad port" in panel.errors[-1][1]
    assert not panel.export_take(os.devnull + ".glb")  # nothing recorded yet
    assert "Record a take first" in panel.errors[-1][1]
