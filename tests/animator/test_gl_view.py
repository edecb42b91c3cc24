"""HeadView (QOpenGLWidget) under Xvfb: grabs, orbit/zoom/light input, mode switch, fps, LUT bake.

Skips cleanly without an X display (``gl_display`` in conftest): the xcb platform would abort
the process, and the offscreen platform has no OpenGL.
"""

import os
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("PySide6")
pytest.importorskip("moderngl")

from tests.animator.conftest import gl_widgets_possible, x_display_problem  # noqa: E402

# before anything can create the QApplication: xcb without a reachable display aborts the process
_PROBLEM = x_display_problem()
if _PROBLEM and os.environ.get("QT_QPA_PLATFORM", "xcb").startswith("xcb"):
    pytest.skip(_PROBLEM, allow_module_level=True)

from PySide6.QtCore import QEvent, QPoint, QPointF, Qt  # noqa: E402
from PySide6.QtGui import QImage, QMouseEvent, QWheelEvent  # noqa: E402
from PySide6.QtWidgets import QApplication  # noqa: E402

from animator.render.skin_luts import bake_beckmann_lut, bake_diffuse_lut  # noqa: E402
from tests.animator.conftest import uv_sphere  # noqa: E402

pytestmark = [pytest.mark.gui, pytest.mark.gl]

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
SUBPROCESS_FLAG = "AAM_GL_VIEW_SUBPROCESS"


def test_headview_in_an_xcb_subprocess_when_this_process_cannot():
    """Other test folders may force QT_QPA_PLATFORM=offscreen for the whole session (no OpenGL).

    Then the in-process tests below skip, and this one runs them in a child pytest on the xcb
    platform with the same X display, so the GL widget is still checked in a full-suite run.
    """
    if os.environ.get(SUBPROCESS_FLAG):
        pytest.skip("already the child process")
    if x_display_problem():
        pytest.skip(x_display_problem())
    if gl_widgets_possible():
        pytest.skip("this process runs the HeadView tests itself")
    env = dict(os.environ, QT_QPA_PLATFORM="xcb", **{SUBPROCESS_FLAG: "1"})
    cmd = [sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", "-p", "no:xvfb", __file__]
    run = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    tail = (run.stdout + run.stderr)[-4000:]
    assert run.returncode == 0, tail
    import ast
    import re
    with open(__file__, encoding="utf-8") as f:
        tests = [n.name for n in ast.parse(f.read()).body
                 if isinstance(n, ast.FunctionDef) and n.name.startswith("test_")]
    expected = len(tests) - 1                    # all but this one, which skips in the child
    passed = re.search(r"(\d+) passed", run.stdout)
    skipped = re.search(r"(\d+) skipped", run.stdout)
    # parametrized tests pass once per case, so at least one pass per other test function
    assert passed and int(passed.group(1)) >= expected, tail
    assert skipped and int(skipped.group(1)) == 1, tail   # only "already the child process"

W, H = 320, 240


@pytest.fixture(scope="module")
def luts():
    return bake_diffuse_lut(n_ndotl=64, n_curvature=32, n_samples=129), bake_beckmann_lut(64, 32)


@pytest.fixture
def view(gl_display, qtbot, luts):
    from animator.ui.head_view import HeadView
    v = HeadView(luts=luts)
    v.resize(W, H)
    qtbot.addWidget(v)
    v.set_renderer_option("background", (0.0, 0.0, 0.0))
    v.show()
    qtbot.waitExposed(v)
    return v


def grab(view):
    """The widget's framebuffer as (H, W, 3) uint8."""
    img = view.grabFramebuffer()
    assert not img.isNull(), "grabFramebuffer returned a null image (no OpenGL?)"
    img = img.convertToFormat(QImage.Format.Format_RGB888)
    w, h = img.width(), img.height()
    buf = np.frombuffer(img.constBits(), np.uint8, count=img.sizeInBytes()).reshape(h, img.bytesPerLine())
    return buf[:, : w * 3].reshape(h, w, 3).copy()


def mouse(view, kind, pos, button, buttons):
    p = QPointF(*pos)
    ev = QMouseEvent(kind, p, view.mapToGlobal(p), button, buttons, Qt.KeyboardModifier.NoModifier)
    QApplication.sendEvent(view, ev)


def drag(view, button, start, end, steps=5):
    mouse(view, QEvent.Type.MouseButtonPress, start, button, button)
    for k in range(1, steps + 1):
        t = k / steps
        pos = (start[0] + t * (end[0] - start[0]), start[1] + t * (end[1] - start[1]))
        mouse(view, QEvent.Type.MouseMove, pos, Qt.MouseButton.NoButton, button)
    mouse(view, QEvent.Type.MouseButtonRelease, end, button, Qt.MouseButton.NoButton)


def test_grab_shows_the_lit_mesh_and_modes_differ(view, tmp_path):
    v, f, _ = uv_sphere(1.0, 32, 64)
    view.set_mesh(v, f)
    view.set_renderer_option("mm_per_unit", 8.0)            # an 8 mm sphere scatters visibly
    view.set_renderer_option("look", "classic")             # the bare shading terms (no tone curve, SH, shadows)
    view.set_light_direction((1.0, 0.0, 0.3))
    skin = grab(view)
    assert view.renderer is not None and view.gl_error is None
    assert skin.shape[:2] == (H * view.devicePixelRatio(), W * view.devicePixelRatio())
    covered = skin.sum(-1) > 0
    assert 0.15 < covered.mean() < 0.8                       # the sphere fills part of the view
    assert skin[H // 2, W // 2 + 40].mean() > 100            # the side facing the light is bright
    view.set_mode("lambert")
    lambert = grab(view)
    # skin shading bleeds red into the shadow side: more red over green than Lambert + Phong
    red_skin = (skin[..., 0].astype(int) - skin[..., 1])[covered].mean()
    red_lambert = (lambert[..., 0].astype(int) - lambert[..., 1])[covered].mean()
    assert red_skin > red_lambert + 3
    from PIL import Image
    Image.fromarray(np.concatenate([skin, lambert], 1)).save(tmp_path / "headview_modes.png")


def test_orbit_zoom_and_light_from_mouse(view):
    big, fb, _ = uv_sphere(1.0, 24, 48)
    small, fs, _ = uv_sphere(0.3, 8, 16, center=(0.0, 0.0, 1.1))   # a "nose" facing the camera
    view.set_mesh(np.vstack([big, small]), np.vstack([fb, fs + len(big)]))
    before = grab(view)
    drag(view, Qt.MouseButton.LeftButton, (100, 120), (175, 120))
    assert view.yaw == pytest.approx(0.4 * 75)
    turned = grab(view)
    assert np.abs(turned.astype(int) - before).sum(-1).astype(bool).mean() > 0.01
    # the nose moved right on screen: the bright centroid's x grows with yaw
    cam = view.last_camera
    nose = view.renderer.project_points([[0.0, 0.0, 1.4]], yaw=view.yaw)
    assert nose[0, 0] > W / 2 + 10 and cam is not None

    area = (grab(view).sum(-1) > 0).mean()
    QApplication.sendEvent(view, QWheelEvent(QPointF(160, 120), view.mapToGlobal(QPointF(160, 120)), QPoint(0, 0),
                                             QPoint(0, 240), Qt.MouseButton.NoButton, Qt.KeyboardModifier.NoModifier,
                                             Qt.ScrollPhase.NoScrollPhase, False))
    assert view.zoom == pytest.approx(1.21)
    assert (grab(view).sum(-1) > 0).mean() > 1.3 * area

    az, el = view.light_azimuth, view.light_elevation
    drag(view, Qt.MouseButton.RightButton, (160, 120), (110, 80))
    assert view.light_azimuth == pytest.approx(az - 20) and view.light_elevation == pytest.approx(el + 16)
    d = view.light_direction()
    assert d == pytest.approx(d / np.linalg.norm(d))


def test_update_vertices_fps_and_pending_mesh(gl_display, qtbot, luts):
    from animator.ui.head_view import HeadView
    view = HeadView(luts=luts)
    view.resize(W, H)
    qtbot.addWidget(view)
    view.set_renderer_option("background", (0.0, 0.0, 0.0))
    v, f, _ = uv_sphere(1.0, 24, 48)
    view.set_mesh(v, f)                                      # before GL exists: kept until initializeGL
    view.update_vertices(v * np.array([0.6, 1.0, 1.0]))
    view.show()
    qtbot.waitExposed(view)
    narrow = (grab(view).sum(-1) > 0).any(0).sum()
    view.update_vertices(v)
    wide = (grab(view).sum(-1) > 0).any(0).sum()
    assert wide > 1.4 * narrow
    with qtbot.waitSignal(view.fpsChanged, timeout=5000):
        for _ in range(30):
            view.repaint()
            qtbot.wait(20)
    assert view.fps > 0 and view.last_frame_ms > 0
    with pytest.raises(AttributeError):
        view.set_renderer_option("program", None)


def test_luts_bake_in_the_background(gl_display, qtbot, tmp_path, monkeypatch):
    monkeypatch.setenv("AAM_WORKBENCH_CACHE", str(tmp_path))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    from animator.ui.head_view import HeadView
    view = HeadView(lut_size=(16, 8))
    qtbot.addWidget(view)
    view.resize(W, H)
    v, f, _ = uv_sphere(1.0, 16, 32)
    view.set_mesh(v, f)
    view.show()
    qtbot.waitExposed(view)
    qtbot.waitUntil(lambda: view.luts_ready, timeout=20000)
    assert view.renderer._lut_sizes[0] == (16, 8)
    assert list(tmp_path.rglob("diffuse-*.npy"))
    assert not np.asarray(grab(view)).sum() == 0


def test_ict_head_screenshot(view, tmp_path):
    from tests.animator.conftest import read_obj_triangles
    from tests.conftest import dataset_path
    verts, faces = read_obj_triangles(dataset_path("ict_facekit", "generic_neutral_mesh.obj"), max_vertex=11248)
    view.resize(480, 480)
    view.set_renderer_option("mm_per_unit", 10.0)           # ICT-FaceKit is in centimetres
    view.set_mesh(verts, faces)
    view.set_view(yaw=-25, zoom=1.3)
    view.set_light_direction((1.0, 0.25, 0.45))
    img = grab(view)
    head = img.sum(-1) > 0
    assert head.mean() > 0.2
    from PIL import Image
    Image.fromarray(img).save(tmp_path / "headview_ict.png")


def test_headless_renderer_and_headview_in_one_thread(view, luts):
    """A standalone EGL renderer must not leave its context current (glvnd: one API per thread)."""
    from animator.render.renderer import HeadRenderer
    v, f, _ = uv_sphere(1.0, 16, 32)
    offscreen = HeadRenderer(width=64, height=48, diffuse=luts[0], beckmann=luts[1])
    offscreen.set_mesh(v, f)
    first = offscreen.render(background=(0, 0, 0))
    view.set_mesh(v, f)
    shown = grab(view)                                   # Qt's GLX context still works
    assert (shown.sum(-1) > 0).mean() > 0.1
    np.testing.assert_array_equal(offscreen.render(background=(0, 0, 0)), first)
    offscreen.release()


def shown(view):
    """What the widget's paint draws (QWidget.grab runs paintEvent), as (H, W, 3) uint8."""
    img = view.grab().toImage().convertToFormat(QImage.Format.Format_RGB888)
    w, h = img.width(), img.height()
    buf = np.frombuffer(img.constBits(), np.uint8, count=img.sizeInBytes()).reshape(h, img.bytesPerLine())
    return buf[:, : w * 3].reshape(h, w, 3).copy()


@pytest.mark.parametrize("pipelined", [True, False])
def test_pipelined_view_shows_a_stream_one_paint_late(gl_display, qtbot, luts, pipelined):
    from animator.ui.head_view import HeadView
    view = HeadView(luts=luts, pipelined=pipelined)
    view.resize(W, H)
    qtbot.addWidget(view)
    view.set_renderer_option("background", (0.0, 0.0, 0.0))
    v, f, _ = uv_sphere(1.0, 24, 48)
    view.set_mesh(v * np.array([0.5, 1.0, 1.0]), f)
    view.show()
    qtbot.waitExposed(view)

    def width():
        return (shown(view).sum(-1) > 0).any(0).sum()
    qtbot.wait(int(1500 * view.STREAM_INTERVAL_S))
    narrow = width()
    view.update_vertices(v * np.array([0.6, 1.0, 1.0]))     # on its own: drawn in the next paint
    alone = width()
    assert alone > narrow
    painted = view.live_frames_painted
    view.update_vertices(v)                                  # right after it: a stream
    first = width()                                          # the paint right after the change
    qtbot.wait(5 * view.FOLLOW_UP_MS)                        # the follow-up paint, if one is due
    settled = width()
    assert settled > 1.4 * narrow                            # in the end the newest vertices are shown
    if pipelined:
        assert first == alone        # one paint late: the frame drawn before the change
    else:
        assert first == settled      # drawn and waited for in the paint
    assert view.live_frames_painted > painted
    # the grab is what the widget shows (up to the two smooth scalings' rounding)
    assert np.abs(grab(view).astype(int) - shown(view)).mean() < 1.0


def test_a_still_picture_is_redrawn_at_the_still_quality(gl_display, qtbot, luts, tmp_path):
    """Draft while the picture changes; once it has been still for STILL_MS, full size with MSAA:
    the silhouette is then close to a supersampled reference where the draft's half-size steps are not."""
    import cv2

    from animator.ui.head_view import HeadView
    view = HeadView(luts=luts)                       # the default preset: draft, still quality "high"
    view.resize(W, H)
    qtbot.addWidget(view)
    view.set_renderer_option("background", (0.0, 0.0, 0.0))
    view.set_renderer_option("look", "classic")      # plain shading: the edges are what differs
    v, f, _ = uv_sphere(1.0, 32, 64)
    view.set_mesh(v * np.array([0.6, 1.0, 1.0]), f)
    view.show()
    qtbot.waitExposed(view)
    assert view.quality == "draft" and view.still_quality == "high"
    px = (int(W * view.devicePixelRatio()), int(H * view.devicePixelRatio()))
    view.set_view(roll=20.0)                         # a slanted outline shows the steps
    assert not view.settled and view.render_size() == (px[0] // 2, px[1] // 2)
    draft = shown(view)
    qtbot.waitUntil(lambda: view.settled, timeout=5000)
    assert view.render_size() == px
    still = shown(view)
    assert np.abs(grab(view).astype(int) - still).mean() < 1.0  # screenshots take what the widget shows

    # the reference: the same view at twice the size with 4x MSAA, area-averaged down
    r = view.renderer
    size = (r.width, r.height, r.samples)
    r.width, r.height, r.samples = 2 * px[0], 2 * px[1], 4
    try:
        ref = r.render(mode=view.mode, yaw=view.yaw, pitch=view.pitch, roll=view.roll, zoom=view.zoom,
                       light_dir=view.light_direction())
    finally:
        r.width, r.height, r.samples = size
    ref = cv2.resize(ref, px, interpolation=cv2.INTER_AREA).astype(int)
    edge = cv2.dilate((cv2.Canny((ref.sum(-1) > 30).astype(np.uint8) * 255, 50, 150) > 0).astype(np.uint8),
                      np.ones((3, 3), np.uint8)) > 0
    err_still = np.abs(still.astype(int) - ref)[edge].mean()
    err_draft = np.abs(draft.astype(int) - ref)[edge].mean()
    assert err_still < 0.5 * err_draft, (err_still, err_draft)
    from PIL import Image
    Image.fromarray(np.concatenate([draft, still], 1)).save(tmp_path / "draft_then_still.png")

    view.update_vertices(v)                          # any change goes back to the fast preset
    assert not view.settled and view.render_size() == (px[0] // 2, px[1] // 2)
    qtbot.waitUntil(lambda: view.settled, timeout=5000)
    view.resize(W + 40, H)                           # so does a resize (dragging the window's edge)
    assert not view.settled
    qtbot.waitUntil(lambda: view.settled, timeout=5000)
    assert view.render_size()[0] == int((W + 40) * view.devicePixelRatio())
    view.set_still_quality(None)                     # no still frame: it stays draft
    qtbot.wait(2 * view.STILL_MS)
    assert not view.settled and view.still_quality is None
    with pytest.raises(ValueError, match="nonsense"):
        view.set_still_quality("nonsense")
