"""Fixtures for the animator tests: test meshes, a headless GL context, a Qt display guard.

GL tests skip (never crash) when no OpenGL is available:

* ``gl_ctx`` -- a moderngl standalone context (EGL first, which needs no display; the default
  GLX backend when a display is there).  Skips when neither can be created.
* ``gl_display`` -- for Qt OpenGL widgets (test modules should also skip at import time with
  :func:`x_display_problem`, since pytest creates the session QApplication before function
  fixtures run).  ``QOpenGLWidget`` needs a real window system:
  the ``offscreen`` platform has no OpenGL (``grabFramebuffer()`` returns a null image) and the
  ``xcb`` platform aborts the whole process when there is no X display.  So it skips unless
  ``DISPLAY`` is set (pytest-xvfb sets it when Xvfb is installed) and the QApplication, if one
  already exists, runs on ``xcb``.
"""

import os

import numpy as np
import pytest

try:  # the default GL format must be set before any QApplication exists (pytest-qt makes it lazily)
    from animator.ui.head_view import set_default_gl_format
    set_default_gl_format()
except ImportError:  # no PySide6: the GL widget tests skip on their own
    pass


def uv_sphere(radius=1.0, n_lat=48, n_lon=96, center=(0.0, 0.0, 0.0)):
    """A closed UV sphere: (vertices (V,3), faces (F,3) counter-clockwise from outside, exact normals)."""
    lat = np.linspace(0.0, np.pi, n_lat + 1)[1:-1]           # exclude the poles
    lon = np.linspace(0.0, 2.0 * np.pi, n_lon, endpoint=False)
    th, ph = np.meshgrid(lat, lon, indexing="ij")
    ring = np.stack([np.sin(th) * np.cos(ph), np.cos(th), -np.sin(th) * np.sin(ph)], axis=-1).reshape(-1, 3)
    normals = np.concatenate([[[0.0, 1.0, 0.0]], ring, [[0.0, -1.0, 0.0]]])
    top, bottom = 0, len(normals) - 1

    def idx(i, j):
        return 1 + i * n_lon + (j % n_lon)

    faces = []
    for j in range(n_lon):
        faces.append((top, idx(0, j), idx(0, j + 1)))
        faces.append((bottom, idx(n_lat - 2, j + 1), idx(n_lat - 2, j)))
    for i in range(n_lat - 2):
        for j in range(n_lon):
            a, b, c, d = idx(i, j), idx(i, j + 1), idx(i + 1, j), idx(i + 1, j + 1)
            faces.append((a, c, b))
            faces.append((b, c, d))
    faces = np.asarray(faces, dtype=np.int64)
    # orient counter-clockwise seen from outside
    v = normals * radius
    fn = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
    flip = np.einsum("ij,ij->i", fn, v[faces].mean(axis=1)) < 0
    faces[flip] = faces[flip][:, ::-1]
    return v + np.asarray(center, dtype=np.float64), faces, normals


@pytest.fixture(scope="session")
def sphere():
    """A unit UV sphere (about 4,500 vertices)."""
    return uv_sphere(1.0)


def read_obj_triangles(path, max_vertex=None):
    """Tiny OBJ reader for tests: vertices and fan-triangulated faces (optionally only faces below max_vertex)."""
    verts, faces = [], []
    with open(path, encoding="utf-8", errors="replace") as fh:
        for line in fh:
            if line.startswith("v "):
                verts.append([float(t) for t in line.split()[1:4]])
            elif line.startswith("f "):
                ids = [int(t.split("/")[0]) - 1 for t in line.split()[1:]]
                for k in range(1, len(ids) - 1):
                    faces.append((ids[0], ids[k], ids[k + 1]))
    v = np.asarray(verts, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if max_vertex is not None:
        f = f[(f < max_vertex).all(axis=1)]
        used = np.unique(f)
        remap = np.full(len(v), -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        v, f = v[used], remap[f]
    return v, f


@pytest.fixture(scope="session")
def ict_head():
    """The ICT-FaceKit neutral face + head/neck (vertices < 11248, cm units), or skip."""
    from tests.conftest import dataset_path
    path = dataset_path("ict_facekit", "generic_neutral_mesh.obj")
    return read_obj_triangles(path, max_vertex=11248)


@pytest.fixture(scope="session")
def gl_ctx():
    """A headless moderngl context (EGL, else GLX), shared by the session, or skip.

    It is left *not current* (``create_headless_context(detach=True)``): with libglvnd one
    thread holds one current context across EGL and GLX, and a current EGL context would break
    the Qt widget tests that run later in the same process.  Renderers built on it must use
    ``manage_current=True``.
    """
    pytest.importorskip("moderngl")
    from animator.render.renderer import RenderError, create_headless_context
    try:
        ctx = create_headless_context(detach=True)
    except RenderError as exc:
        pytest.skip(str(exc))
    yield ctx
    ctx.release()


def x_display_problem():
    """Why no X display can be used (a string), or None when ``$DISPLAY`` accepts a connection.

    Checked with Xlib itself, because Qt's xcb platform aborts the whole process when it
    cannot connect -- a test must find out before any QApplication is created.
    """
    display = os.environ.get("DISPLAY")
    if not display:
        return "no X display (install Xvfb + pytest-xvfb); xcb would abort the process"
    import ctypes
    import ctypes.util
    try:
        xlib = ctypes.CDLL(ctypes.util.find_library("X11") or "libX11.so.6")
    except OSError:
        return "libX11 not found"
    xlib.XOpenDisplay.restype = ctypes.c_void_p
    xlib.XOpenDisplay.argtypes = [ctypes.c_char_p]
    xlib.XCloseDisplay.argtypes = [ctypes.c_void_p]
    handle = xlib.XOpenDisplay(display.encode())
    if not handle:
        return f"cannot connect to X display {display!r}"
    xlib.XCloseDisplay(handle)
    return None


@pytest.fixture
def gl_display():
    """Guard for Qt OpenGL widgets: skip unless an X display is usable (see module docstring)."""
    problem = x_display_problem()
    if problem:
        pytest.skip(problem)
    platform = os.environ.get("QT_QPA_PLATFORM", "")
    from PySide6.QtWidgets import QApplication
    app = QApplication.instance()
    if app is not None:
        if app.platformName() != "xcb":
            pytest.skip(f"QApplication runs on {app.platformName()!r}, which has no OpenGL widgets")
    elif platform and not platform.startswith("xcb"):
        pytest.skip(f"QT_QPA_PLATFORM={platform!r} has no OpenGL widgets; xcb under Xvfb is needed")
    return os.environ["DISPLAY"]


def gl_widgets_possible():
    """Whether this process can host a QOpenGLWidget (xcb platform on a reachable display)."""
    if x_display_problem():
        return False
    from PySide6.QtWidgets import QApplication

    app = QApplication.instance()
    if app is not None:
        return app.platformName() == "xcb"
    return os.environ.get("QT_QPA_PLATFORM", "xcb").startswith("xcb")


@pytest.fixture(scope="session")
def head():
    """The default head; the download is cached in the user's cache folder after the first run."""
    from aam.errors import MeshError
    from animator.rig.head import default_head

    try:
        return default_head()
    except MeshError as e:  # no network and no cached copy
        pytest.skip(f"default head unavailable: {e}")
