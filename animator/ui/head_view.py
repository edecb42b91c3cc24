"""HeadView: the animator's OpenGL widget showing the skin-shaded head.

A ``QOpenGLWidget`` whose ``paintGL`` hands the widget's framebuffer to
:class:`animator.render.renderer.HeadRenderer` through a moderngl context wrapping Qt's.

Controls: left drag orbits the head (yaw / pitch), the wheel zooms, right drag moves the light
(azimuth / elevation), ``M`` toggles skin / Lambert + Phong, ``R`` resets the view.  Everything
is also available as methods, so scripts and tests drive it without a mouse.

Requirements: an OpenGL 3.3 core context.  Call :func:`set_default_gl_format` before the
``QApplication`` exists (Qt otherwise picks a compatibility context, which Mesa caps at 3.0).
Under ``QT_QPA_PLATFORM=offscreen`` Qt has no OpenGL: the widget shows nothing and
``grabFramebuffer()`` returns a null image; use Xvfb with the ``xcb`` platform instead, or
:class:`~animator.render.renderer.HeadRenderer` with its own headless context.

The pre-integrated diffuse table takes a few seconds to bake the first time; unless tables are
passed in, the view loads or bakes it on a worker thread and shows Lambert-like diffuse (a
curvature-free table) until it arrives, so the GUI thread never waits for it.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque

import numpy as np
from PySide6.QtCore import QPointF, Qt, Signal
from PySide6.QtGui import QColor, QPainter, QSurfaceFormat
from PySide6.QtOpenGLWidgets import QOpenGLWidget

from animator.render.skin_luts import DEFAULT_M_MIN, DEFAULT_R_MIN_MM, beckmann_lut, diffuse_lut


def gl_surface_format(samples: int = 4) -> QSurfaceFormat:
    """OpenGL 3.3 core profile, 24-bit depth, 8-bit stencil, ``samples`` MSAA."""
    fmt = QSurfaceFormat()
    fmt.setVersion(3, 3)
    fmt.setProfile(QSurfaceFormat.OpenGLContextProfile.CoreProfile)
    fmt.setDepthBufferSize(24)
    fmt.setStencilBufferSize(8)
    fmt.setSamples(samples)
    return fmt


def set_default_gl_format(samples: int = 4) -> None:
    """Make 3.3 core (:func:`gl_surface_format`) Qt's default; call before creating the QApplication."""
    QSurfaceFormat.setDefaultFormat(gl_surface_format(samples))


def _lambert_table(n: int = 64) -> np.ndarray:
    # curvature-free stand-in for the diffuse LUT while the real one bakes: max(N.L, 0)
    row = np.maximum(np.linspace(-1.0, 1.0, n), 0.0)
    return np.repeat(np.repeat(row[None, :, None], 2, axis=0), 3, axis=2).astype(np.float32)


class HeadView(QOpenGLWidget):
    """Interactive view of a (deforming) head mesh with pre-integrated skin shading.

    Parameters
    ----------
    parent : QWidget, optional
    luts : (diffuse, beckmann), optional
        Tables as :func:`animator.render.skin_luts.diffuse_lut` / ``beckmann_lut`` return them; loaded
        from the cache or baked on a worker thread when omitted.
    lut_size : (n_ndotl, n_curvature)
        Size of the diffuse table to load/bake when ``luts`` is omitted.

    Signals
    -------
    fpsChanged(float)
        Frames painted per second over the last second, at most twice a second.
    viewChanged()
        Yaw, pitch, zoom, light or mode changed.
    lutsReady()
        The baked skin tables are in use.
    """

    fpsChanged = Signal(float)
    viewChanged = Signal()
    lutsReady = Signal()
    _lutsBaked = Signal(object)

    def __init__(self, parent=None, luts=None, lut_size=(256, 256)):
        super().__init__(parent)
        self.setFocusPolicy(Qt.FocusPolicy.StrongFocus)
        self.setMinimumSize(160, 120)
        self.renderer = None
        self.gl_error = None
        self._ctx = None
        self._mesh = None                 # (vertices, faces, normals, curvature, uvs) until GL is up
        self._pending_vertices = None
        self._luts = luts
        self._luts_final = luts is not None
        self._options = {}
        self._options_texture = None
        self.yaw, self.pitch, self.roll, self.zoom = 0.0, 0.0, 0.0, 1.0
        self.mode = "skin"
        self.light_azimuth, self.light_elevation = -40.0, 25.0
        self._drag_button = None
        self._drag_pos = None
        self._frame_times = deque()
        self._last_fps_emit = 0.0
        self.fps = 0.0
        self.last_frame_ms = float("nan")
        self.last_camera = None
        self._lutsBaked.connect(self._install_luts)
        if luts is None:
            n_ndotl, n_curv = lut_size
            threading.Thread(target=self._bake_luts, args=(int(n_ndotl), int(n_curv)),
                             name="skin-lut-bake", daemon=True).start()

    # ---------------------------------------------------------------- tables

    def _bake_luts(self, n_ndotl, n_curv):
        try:
            tables = (diffuse_lut(n_ndotl=n_ndotl, n_curvature=n_curv), beckmann_lut())
        except Exception as exc:  # noqa: BLE001 - reported in the widget instead of a dead thread
            tables = exc
        try:
            self._lutsBaked.emit(tables)   # queued to the GUI thread
        except RuntimeError:
            pass                           # the widget was deleted meanwhile

    def _install_luts(self, tables):
        if isinstance(tables, Exception):
            self.gl_error = f"skin tables failed: {tables}"
            self.update()
            return
        self._luts = tables
        self._luts_final = True
        if self.renderer is not None:
            self.makeCurrent()
            self.renderer.set_luts(*tables, r_min_mm=DEFAULT_R_MIN_MM, m_min=DEFAULT_M_MIN)
            self.doneCurrent()
        self.lutsReady.emit()
        self.update()

    @property
    def luts_ready(self) -> bool:
        """True once the real (baked) skin tables are in use or waiting for the GL context."""
        return self._luts_final

    # ---------------------------------------------------------------- GL

    def initializeGL(self):
        import moderngl
        from animator.render.renderer import HeadRenderer
        try:
            self._ctx = moderngl.create_context()
            diffuse, beckmann = self._luts if self._luts is not None else (_lambert_table(), beckmann_lut())
            self.renderer = HeadRenderer(ctx=self._ctx, width=max(self.width(), 1), height=max(self.height(), 1),
                                         diffuse=diffuse, beckmann=beckmann)
        except Exception as exc:  # noqa: BLE001 - no GL 3.3 must show a message, not kill the app
            self.renderer = None
            self.gl_error = f"OpenGL 3.3 unavailable: {exc}"
            return
        for name, value in self._options.items():
            setattr(self.renderer, name, value)
        if self._options_texture is not None:
            self.renderer.set_albedo_texture(self._options_texture)
        if self._mesh is not None:
            self.renderer.set_mesh(*self._mesh)
            self._mesh = None
        if self._pending_vertices is not None:
            self.renderer.update_vertices(*self._pending_vertices)
            self._pending_vertices = None

    def paintGL(self):
        t0 = time.perf_counter()
        if self.renderer is None or self.renderer.n_vertices == 0:
            self._paint_message(self.gl_error or "no head loaded")
            return
        ratio = self.devicePixelRatioF()
        w, h = max(int(self.width() * ratio), 1), max(int(self.height() * ratio), 1)
        fbo = self._ctx.detect_framebuffer(self.defaultFramebufferObject())
        self.last_camera = self.renderer.render_to(fbo, (0, 0, w, h), mode=self.mode, yaw=self.yaw,
                                                   pitch=self.pitch, roll=self.roll, zoom=self.zoom,
                                                   light_dir=self.light_direction())
        self.last_frame_ms = (time.perf_counter() - t0) * 1e3
        self._count_frame()

    def _paint_message(self, text):
        painter = QPainter(self)
        painter.fillRect(self.rect(), QColor(30, 30, 36))
        painter.setPen(QColor(220, 220, 220))
        painter.drawText(self.rect(), Qt.AlignmentFlag.AlignCenter | Qt.TextFlag.TextWordWrap, text)
        painter.end()

    def _count_frame(self):
        now = time.perf_counter()
        self._frame_times.append(now)
        while self._frame_times and now - self._frame_times[0] > 1.0:
            self._frame_times.popleft()
        span = now - self._frame_times[0]
        self.fps = (len(self._frame_times) - 1) / span if span > 0 else 0.0
        if now - self._last_fps_emit > 0.5:
            self._last_fps_emit = now
            self.fpsChanged.emit(self.fps)

    # ---------------------------------------------------------------- mesh slots

    def set_mesh(self, vertices, faces, normals=None, curvature=None, uvs=None, colors=None):
        """Show a new mesh (any topology); the camera frames its bounding box.

        Arguments as for :meth:`animator.render.renderer.HeadRenderer.set_mesh`.
        """
        args = (np.asarray(vertices, dtype=np.float64), np.asarray(faces), normals, curvature, uvs, colors)
        if self.renderer is None:
            self._mesh = args
            self._pending_vertices = None
        else:
            self.makeCurrent()
            self.renderer.set_mesh(*args)
            self.doneCurrent()
        self.update()

    def update_vertices(self, vertices, normals=None, curvature=None):
        """Move the vertices of the current mesh (blendshapes); normals/curvature recomputed when omitted."""
        if self.renderer is None:
            if self._mesh is None:
                raise RuntimeError("update_vertices before set_mesh")
            self._pending_vertices = (np.asarray(vertices, dtype=np.float64), normals, curvature)
        else:
            self.makeCurrent()
            self.renderer.update_vertices(vertices, normals, curvature)
            self.doneCurrent()
        self.update()

    #: HeadRenderer attributes :meth:`set_renderer_option` may set
    RENDERER_OPTIONS = ("albedo", "light_color", "ambient", "roughness", "specular", "phong_specular",
                        "phong_shininess", "curvature_scale", "curvature_source", "curvature_smooth",
                        "mm_per_unit", "exposure", "background", "fov_y", "cull_back_faces")

    def set_renderer_option(self, name: str, value):
        """Set a :class:`~animator.render.renderer.HeadRenderer` look attribute (see :attr:`RENDERER_OPTIONS`)."""
        if name not in self.RENDERER_OPTIONS:
            raise AttributeError(f"not a renderer option: {name!r} (one of {', '.join(self.RENDERER_OPTIONS)})")
        self._options[name] = value
        if self.renderer is not None:
            setattr(self.renderer, name, value)
        self.update()

    def set_albedo_texture(self, image=None):
        """Albedo image (H, W, 3) uint8 sRGB through the mesh UVs; None goes back to the uniform albedo."""
        self._options_texture = image
        if self.renderer is not None:
            self.makeCurrent()
            self.renderer.set_albedo_texture(image)
            self.doneCurrent()
        self.update()

    # ---------------------------------------------------------------- view state

    def set_mode(self, mode: str):
        """``"skin"`` (pre-integrated) or ``"lambert"`` (Lambert + Phong)."""
        if mode not in ("skin", "lambert"):
            raise ValueError(f"mode must be 'skin' or 'lambert', got {mode!r}")
        self.mode = mode
        self.viewChanged.emit()
        self.update()

    def set_view(self, yaw=None, pitch=None, roll=None, zoom=None):
        """Set any of yaw/pitch/roll (degrees, the head's rotation) and zoom (> 0)."""
        if yaw is not None:
            self.yaw = float(yaw) % 360.0
            if self.yaw > 180:
                self.yaw -= 360.0
        if pitch is not None:
            self.pitch = float(np.clip(pitch, -89.0, 89.0))
        if roll is not None:
            self.roll = float(roll)
        if zoom is not None:
            self.zoom = float(np.clip(zoom, 0.2, 20.0))
        self.viewChanged.emit()
        self.update()

    def reset_view(self):
        self.set_view(0.0, 0.0, 0.0, 1.0)

    def set_light_angles(self, azimuth: float, elevation: float):
        """Light direction as azimuth (degrees, 0 = from the camera, + = from the right) and elevation."""
        self.light_azimuth = float(azimuth)
        self.light_elevation = float(np.clip(elevation, -89.0, 89.0))
        self.viewChanged.emit()
        self.update()

    def set_light_direction(self, direction):
        """Light direction as a world vector towards the light (x right, y up, z to the viewer)."""
        d = np.asarray(direction, dtype=np.float64)
        d = d / np.linalg.norm(d)
        self.set_light_angles(math.degrees(math.atan2(d[0], d[2])), math.degrees(math.asin(np.clip(d[1], -1, 1))))

    def light_direction(self) -> np.ndarray:
        """Unit world vector towards the light."""
        az, el = math.radians(self.light_azimuth), math.radians(self.light_elevation)
        return np.array([math.sin(az) * math.cos(el), math.sin(el), math.cos(az) * math.cos(el)])

    # ---------------------------------------------------------------- input

    def mousePressEvent(self, event):
        if event.button() in (Qt.MouseButton.LeftButton, Qt.MouseButton.RightButton):
            self._drag_button = event.button()
            self._drag_pos = QPointF(event.position())
            event.accept()
        else:
            super().mousePressEvent(event)

    def mouseMoveEvent(self, event):
        if self._drag_button is None or self._drag_pos is None:
            return super().mouseMoveEvent(event)
        pos = QPointF(event.position())
        dx, dy = pos.x() - self._drag_pos.x(), pos.y() - self._drag_pos.y()
        self._drag_pos = pos
        if self._drag_button == Qt.MouseButton.LeftButton:
            # dragging right turns the face to the right, dragging down tips it down
            self.set_view(yaw=self.yaw + 0.4 * dx, pitch=self.pitch + 0.4 * dy)
        else:
            self.set_light_angles(self.light_azimuth + 0.4 * dx, self.light_elevation - 0.4 * dy)
        event.accept()

    def mouseReleaseEvent(self, event):
        if event.button() == self._drag_button:
            self._drag_button = None
            self._drag_pos = None
            event.accept()
        else:
            super().mouseReleaseEvent(event)

    def wheelEvent(self, event):
        steps = event.angleDelta().y() / 120.0
        self.set_view(zoom=self.zoom * (1.1 ** steps))
        event.accept()

    def keyPressEvent(self, event):
        if event.key() == Qt.Key.Key_M:
            self.set_mode("lambert" if self.mode == "skin" else "skin")
        elif event.key() == Qt.Key.Key_R:
            self.reset_view()
        else:
            super().keyPressEvent(event)
