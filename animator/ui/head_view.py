"""HeadView: the animator's widget showing the skin-shaded head.

A plain (raster) ``QWidget`` that draws the head with its own headless
:class:`animator.render.renderer.HeadRenderer` (EGL, no display needed; else GLX), reads the
image back and paints it, scaled to the widget, with ``QPainter``.  Not a ``QOpenGLWidget`` on
purpose: one of those makes Qt compose the *whole* top-level window through OpenGL on every
repaint of any widget in it (measured here, Mesa llvmpipe under Xvfb, 1500x950 window: 18 ms
of CPU per repaint against 0.5 ms for a raster window), which capped the live preview at about
10 updates a second.  The head is drawn at the quality preset's internal resolution
(:mod:`animator.render.quality`: ``draft`` renders half size and lets the painter scale it up).
A picture left unchanged for :attr:`HeadView.STILL_MS` is drawn once more at the view's *still
quality* (by default the ``high`` preset: full size, 4x MSAA, the finer shadow map and the skin
detail), so a head the user has stopped moving shows no half-resolution steps; the next change
goes back to the fast preset.  A live stream keeps changing, so it never waits for the still frame.

The view is *pipelined* by default while its picture keeps changing (changes less than
:attr:`HeadView.STREAM_INTERVAL_S` apart: live results, a slider drag): a paint shows the frame
the renderer finished since the previous paint and starts drawing the newest state
(:meth:`HeadRenderer.submit`), so the software rasteriser's threads draw while the GUI thread
paints the rest of the window and handles the next result; a follow-up paint shows the last
frame once the stream stops.  The head on screen is then one paint behind the newest vertices
(about 30 ms at 30 paints a second).  A change on its own (a click, loading maps, a screenshot
after a pause) is drawn and waited for in the paint that follows it, as with
``pipelined=False``.

Controls: left drag orbits the head (yaw / pitch), the wheel zooms, right drag moves the light
(azimuth / elevation), ``M`` toggles skin / Lambert + Phong, ``R`` resets the view.  Everything
is also available as methods, so scripts and tests drive it without a mouse;
:meth:`HeadView.grabFramebuffer` returns what the widget shows (as ``QOpenGLWidget``'s did).

Requirements: an OpenGL 3.3 core context from EGL or GLX (:func:`~animator.render.renderer.create_headless_context`);
without one the widget shows the reason (:attr:`HeadView.gl_error`) instead of the head.
:func:`set_default_gl_format` is kept for the other OpenGL widgets an application may have.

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
from PySide6.QtCore import QPointF, QRect, Qt, QTimer, Signal
from PySide6.QtGui import QColor, QImage, QPainter, QSurfaceFormat
from PySide6.QtWidgets import QWidget

from animator.render.skin_luts import DEFAULT_M_MIN, DEFAULT_R_MIN_MM, beckmann_lut, diffuse_lut
from animator.ui import gui_gc


def gl_surface_format(samples: int = 0) -> QSurfaceFormat:
    """OpenGL 3.3 core profile, 24-bit depth, 8-bit stencil, ``samples`` MSAA.

    The default is no MSAA: the default format is also the format of a top-level window Qt
    composes ``QOpenGLWidget`` s into, and a multisampled 1500x950 window costs llvmpipe more
    per frame than a head.  :class:`HeadView` anti-aliases its own image (its quality
    preset's ``samples``).
    """
    fmt = QSurfaceFormat()
    fmt.setVersion(3, 3)
    fmt.setProfile(QSurfaceFormat.OpenGLContextProfile.CoreProfile)
    fmt.setDepthBufferSize(24)
    fmt.setStencilBufferSize(8)
    fmt.setSamples(samples)
    return fmt


def set_default_gl_format(samples: int = 0) -> None:
    """Make 3.3 core (:func:`gl_surface_format`) Qt's default; call before creating the QApplication."""
    QSurfaceFormat.setDefaultFormat(gl_surface_format(samples))


def _lambert_table(n: int = 64) -> np.ndarray:
    # curvature-free stand-in for the diffuse LUT while the real one bakes: max(N.L, 0)
    row = np.maximum(np.linspace(-1.0, 1.0, n), 0.0)
    return np.repeat(np.repeat(row[None, :, None], 2, axis=0), 3, axis=2).astype(np.float32)


class HeadView(QWidget):
    """Interactive view of a (deforming) head mesh with pre-integrated skin shading.

    Parameters
    ----------
    parent : QWidget, optional
    luts : (diffuse, beckmann), optional
        Tables as :func:`animator.render.skin_luts.diffuse_lut` / ``beckmann_lut`` return them; loaded
        from the cache or baked on a worker thread when omitted.
    lut_size : (n_ndotl, n_curvature)
        Size of the diffuse table to load/bake when ``luts`` is omitted.
    quality : str or animator.render.quality.Quality, optional
        Preset (:data:`animator.render.quality.QUALITY_PRESETS`; default ``"draft"``): the
        internal resolution and MSAA the head is drawn with before it is scaled to the widget.
    pipelined : bool
        Show each frame one paint late and draw the next meanwhile (see the module docstring).
    still_quality : "auto", str, Quality or None
        Preset a picture left unchanged for :attr:`STILL_MS` is drawn again with (see
        :meth:`set_still_quality`); ``"auto"``: ``high`` unless ``quality`` already is it.

    Attributes
    ----------
    frames_painted : int
        Paint events that drew the head.
    live_frames_painted : int
        Of those, the ones that drew vertices (:meth:`update_vertices`) not drawn before: how
        many head updates reached the screen.

    Signals
    -------
    fpsChanged(float)
        Frames painted per second over the last second, at most twice a second.
    frameTimed(float)
        Milliseconds the last paint took (render, read back, draw into the widget).
    viewChanged()
        Yaw, pitch, zoom, light or mode changed.
    lutsReady()
        The baked skin tables are in use.
    """

    #: a submitted frame is shown by a follow-up paint this many ms later, unless a change came first
    FOLLOW_UP_MS = 20
    #: changes closer together than this (s) are a stream (live results, a slider drag), which the
    #: pipelined view draws one paint late; a change on its own is drawn in the paint that follows it
    STREAM_INTERVAL_S = 0.1
    #: a picture unchanged for this many ms is drawn again at the still quality
    STILL_MS = 300

    fpsChanged = Signal(float)
    frameTimed = Signal(float)
    viewChanged = Signal()
    lutsReady = Signal()
    _lutsBaked = Signal(object)

    def __init__(self, parent=None, luts=None, lut_size=(256, 256), quality=None, pipelined=True,
                 still_quality="auto"):
        from animator.render.quality import quality_preset
        super().__init__(parent)
        self.setFocusPolicy(Qt.FocusPolicy.StrongFocus)
        self.setMinimumSize(160, 120)
        self.setAttribute(Qt.WidgetAttribute.WA_OpaquePaintEvent)
        self.renderer = None
        self.gl_error = None
        self._mesh = None                 # (vertices, faces, normals, curvature, uvs) until GL is up
        self._pending_vertices = None
        self._luts = luts
        self._luts_final = luts is not None
        self._options = {}
        self._options_texture = None
        self._options_maps = None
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
        #: paintGL calls that drew the head, and those that drew vertices not drawn before
        self.frames_painted = 0
        self.live_frames_painted = 0
        self._vertex_generation = 0
        self._painted_generation = 0
        self._quality = quality_preset(quality)
        self._still_setting = still_quality
        self._still = None         # the still quality in force (None: no still frame)
        self._settled = False      # the current picture is drawn at the still quality
        # one timer, restarted by every change: it fires once the picture has been still for STILL_MS
        self._still_timer = QTimer(self)
        self._still_timer.setSingleShot(True)
        self._still_timer.setInterval(self.STILL_MS)
        self._still_timer.timeout.connect(self._settle)
        self._resolve_still()
        self.pipelined = bool(pipelined)
        self._state = 0            # bumped by every change that alters the picture
        self._image = None         # (image, state key, vertex generation, camera) shown by paints
        self._inflight = None      # (state key, vertex generation, camera) of a submitted frame
        self._last_change = -1e9   # perf_counter of the last change, and the time since the one before
        self._change_interval = 1e9
        # shows a submitted frame when no newer change comes within FOLLOW_UP_MS (one timer,
        # restarted by every submit, so a stream of results does not queue extra paints)
        self._follow_up = QTimer(self)
        self._follow_up.setSingleShot(True)
        self._follow_up.setInterval(self.FOLLOW_UP_MS)
        self._follow_up.timeout.connect(self.update)
        self._lutsBaked.connect(self._install_luts)
        if luts is None:
            n_ndotl, n_curv = lut_size
            gui_gc.install()  # no collection in the bake thread: it could deadlock with this one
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
            self._changed()
            return
        self._luts = tables
        self._luts_final = True
        if self.renderer is not None:
            self.renderer.set_luts(*tables, r_min_mm=DEFAULT_R_MIN_MM, m_min=DEFAULT_M_MIN)
        self.lutsReady.emit()
        self._changed()

    @property
    def luts_ready(self) -> bool:
        """True once the real (baked) skin tables are in use or waiting for the GL context."""
        return self._luts_final

    # ---------------------------------------------------------------- GL

    def _ensure_renderer(self) -> bool:
        """Create the headless renderer on first use; False (and :attr:`gl_error`) when impossible."""
        if self.renderer is not None:
            return True
        if self.gl_error is not None:
            return False
        from animator.render.renderer import HeadRenderer
        try:
            diffuse, beckmann = self._luts if self._luts is not None else (_lambert_table(), beckmann_lut())
            self.renderer = HeadRenderer(width=max(self.width(), 1), height=max(self.height(), 1),
                                         diffuse=diffuse, beckmann=beckmann)
        except Exception as exc:  # noqa: BLE001 - no GL 3.3 must show a message, not kill the app
            self.renderer = None
            self.gl_error = f"OpenGL 3.3 unavailable: {exc}"
            return False
        for name, value in self._options.items():
            setattr(self.renderer, name, value)
        self.renderer.set_quality(self._active_quality())
        if self._options_maps is not None:
            self.renderer.set_surface_maps(self._options_maps)
        elif self._options_texture is not None:
            self.renderer.set_albedo_texture(self._options_texture)
        if self._mesh is not None:
            args, materials = self._mesh
            self.renderer.set_mesh(*args, materials=materials)
            self._mesh = None
        if self._pending_vertices is not None:
            self.renderer.update_vertices(*self._pending_vertices)
            self._pending_vertices = None
        return True

    def _pixel_size(self):
        ratio = self.devicePixelRatioF()
        return max(int(round(self.width() * ratio)), 1), max(int(round(self.height() * ratio)), 1)

    def _changed(self):
        """The picture changed (view, light, mesh, options): draw it again at the next paint."""
        now = time.perf_counter()
        self._change_interval = now - self._last_change
        self._last_change = now
        self._state += 1
        if self._settled:          # back to the fast preset until the picture is still again
            self._settled = False
            if self.renderer is not None:
                self.renderer.set_quality(self._quality)
        if self._still is not None:
            self._still_timer.start()
        self.update()

    def _active_quality(self):
        """The preset the picture is drawn with now: the still quality once settled, else the view's."""
        return self._still if self._settled else self._quality

    def _settle(self):
        """The picture has been still for :attr:`STILL_MS`: draw it again at the still quality."""
        if self._still is None or self._settled or self.renderer is None:
            return
        self._settled = True
        self.renderer.set_quality(self._still)
        self._change_interval = 1e9    # the stream (if any) is over: the next paint draws and waits
        self.update()

    def _resolve_still(self):
        from animator.render.quality import quality_preset
        s = self._still_setting
        if s == "auto":
            s = None if self._quality.name == "high" else "high"
        self._still = None if s is None else quality_preset(s)
        if self._still == self._quality:
            self._still = None
        if self._still is None:
            self._still_timer.stop()
            if self._settled:
                self._settled = False
                if self.renderer is not None:
                    self.renderer.set_quality(self._quality)

    @property
    def settled(self) -> bool:
        """Whether the picture is drawn at the still quality (unchanged for :attr:`STILL_MS`)."""
        return self._settled

    @property
    def still_quality(self):
        """Name of the preset a still picture is drawn with, or None."""
        return None if self._still is None else self._still.name

    def set_still_quality(self, quality):
        """Preset for a picture left unchanged for :attr:`STILL_MS`: a name, a Quality, ``"auto"``
        (``high`` unless the view's preset is it) or None (always the view's preset)."""
        if quality not in ("auto", None):
            from animator.render.quality import quality_preset
            quality = quality_preset(quality)   # an unknown name fails here, not at the timer
        self._still_setting = quality
        self._resolve_still()
        self._changed()

    def _render_key(self):
        return self._state, self.render_size(), self.mode, self._active_quality().name

    def _view_args(self):
        return dict(mode=self.mode, yaw=self.yaw, pitch=self.pitch, roll=self.roll, zoom=self.zoom,
                    light_dir=self.light_direction())

    def _at_internal_size(self, draw):
        """Run ``draw()`` with the renderer at the internal size, then leave it at the widget's pixels.

        The renderer's size and camera are left at the widget's pixels: points projected with
        it (renderer.project_points, last_camera) land on the picture as shown.
        """
        r = self.renderer
        r.width, r.height = self.render_size()
        r.samples = self._active_quality().samples
        try:
            return draw()
        finally:
            r.width, r.height = self._pixel_size()

    def render_image(self) -> np.ndarray:
        """Render the current view at the internal size: (h, w, 3) uint8 RGB (row 0 at the top)."""
        self._inflight = None          # its framebuffer is drawn over here
        img = self._at_internal_size(lambda: self.renderer.render(**self._view_args()))
        self.last_camera = self.renderer.camera(self.yaw, self.pitch, self.roll, self.zoom)
        return img

    def _frame_to_show(self):
        """``(image, vertex generation)`` for this paint (see the module docstring)."""
        key = self._render_key()
        streaming = self._change_interval < self.STREAM_INTERVAL_S
        if not self.pipelined or not streaming:
            self._image = (self.render_image(), key, self._vertex_generation, self.last_camera)
            return self._image[0], self._image[2]
        if self._inflight is not None:
            img = self.renderer.fetch()
            if img is not None:
                self._image = (img,) + self._inflight
                self.last_camera = self._inflight[2]
            self._inflight = None
        shown = self._image
        if shown is None or shown[1][1] != key[1]:
            # nothing drawn at this size yet: draw this frame now
            self._image = (self.render_image(), key, self._vertex_generation, self.last_camera)
        elif shown[1] != key:
            self._at_internal_size(lambda: self.renderer.submit(**self._view_args()))
            self._inflight = (key, self._vertex_generation,
                              self.renderer.camera(self.yaw, self.pitch, self.roll, self.zoom))
            self._follow_up.start()
        return self._image[0], self._image[2]

    def resizeEvent(self, event):  # noqa: N802 - Qt API
        # a resize is a change: while the user drags the window's edge the head is drawn at the
        # fast preset, and the still frame comes once the size stays put
        super().resizeEvent(event)
        if self._still is not None:
            self._changed()

    def paintEvent(self, event):  # noqa: N802 - Qt API
        t0 = time.perf_counter()
        if not self._ensure_renderer() or self.renderer.n_vertices == 0:
            self._paint_message(self.gl_error or "no head loaded")
            return
        img, generation = self._frame_to_show()
        h, w = img.shape[:2]
        qimg = QImage(img.data, w, h, 3 * w, QImage.Format.Format_RGB888)
        painter = QPainter(self)
        if self._active_quality().view_scale < 1.0:
            painter.setRenderHint(QPainter.RenderHint.SmoothPixmapTransform)
        painter.drawImage(QRect(0, 0, self.width(), self.height()), qimg)
        painter.end()
        del qimg  # it borrowed img's buffer
        self.last_frame_ms = (time.perf_counter() - t0) * 1e3
        self.frames_painted += 1
        if self._painted_generation != generation:
            self._painted_generation = generation
            self.live_frames_painted += 1
        self.frameTimed.emit(self.last_frame_ms)
        self._count_frame()

    def grabFramebuffer(self) -> QImage:  # noqa: N802 - the QOpenGLWidget name, kept for callers
        """What the widget shows, at its pixel size, as an RGB888 QImage (a null image without OpenGL)."""
        if not self._ensure_renderer() or self.renderer.n_vertices == 0:
            return QImage()
        img = self.render_image()
        h, w = img.shape[:2]
        qimg = QImage(img.data, w, h, 3 * w, QImage.Format.Format_RGB888).copy()
        pw, ph = self._pixel_size()
        if (w, h) != (pw, ph):
            qimg = qimg.scaled(pw, ph, Qt.AspectRatioMode.IgnoreAspectRatio,
                               Qt.TransformationMode.SmoothTransformation)
        return qimg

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

    def set_mesh(self, vertices, faces, normals=None, curvature=None, uvs=None, colors=None, materials=None):
        """Show a new mesh (any topology); the camera frames its bounding box.

        Arguments as for :meth:`animator.render.renderer.HeadRenderer.set_mesh` (``materials``:
        :func:`animator.render.materials.head_materials` of the head, for the realistic look).
        """
        args = (np.asarray(vertices, dtype=np.float64), np.asarray(faces), normals, curvature, uvs, colors)
        if self.renderer is None:
            self._mesh = (args, materials)
            self._pending_vertices = None
        else:
            self.renderer.set_mesh(*args, materials=materials)
        self._vertex_generation += 1
        self._changed()

    def update_vertices(self, vertices, normals=None, curvature=None):
        """Move the vertices of the current mesh (blendshapes); normals/curvature recomputed when omitted."""
        if self.renderer is None:
            if self._mesh is None:
                raise RuntimeError("update_vertices before set_mesh")
            self._pending_vertices = (np.asarray(vertices, dtype=np.float64), normals, curvature)
        else:
            self.renderer.update_vertices(vertices, normals, curvature)
        self._vertex_generation += 1
        self._changed()

    #: HeadRenderer attributes :meth:`set_renderer_option` may set
    RENDERER_OPTIONS = ("albedo", "light_color", "ambient", "roughness", "specular", "phong_specular",
                        "phong_shininess", "curvature_scale", "curvature_source", "curvature_smooth",
                        "mm_per_unit", "exposure", "background", "fov_y", "cull_back_faces", "look",
                        "exposure_realistic", "ambient_sh", "detail_strength")

    def set_renderer_option(self, name: str, value):
        """Set a :class:`~animator.render.renderer.HeadRenderer` look attribute (see :attr:`RENDERER_OPTIONS`)."""
        if name not in self.RENDERER_OPTIONS:
            raise AttributeError(f"not a renderer option: {name!r} (one of {', '.join(self.RENDERER_OPTIONS)})")
        self._options[name] = value
        if self.renderer is not None:
            setattr(self.renderer, name, value)
        self._changed()

    def set_albedo_texture(self, image=None):
        """Albedo image (H, W, 3) uint8 sRGB through the mesh UVs; None goes back to the uniform albedo."""
        self._options_texture = image
        if self.renderer is not None:
            self.renderer.set_albedo_texture(image)
        self._changed()

    def set_surface_maps(self, maps=None):
        """A custom head's maps (:class:`animator.render.maps.SurfaceMaps`: albedo, normal, roughness
        through the mesh UVs); None goes back to the head's own materials."""
        self._options_maps = maps
        self._options_texture = None
        if self.renderer is not None:
            self.renderer.set_surface_maps(maps)
        self._changed()

    @property
    def surface_maps(self):
        """The :class:`~animator.render.maps.SurfaceMaps` in use (None: the head's own materials)."""
        return self._options_maps

    # ---------------------------------------------------------------- view state

    def set_mode(self, mode: str):
        """``"skin"`` (pre-integrated) or ``"lambert"`` (Lambert + Phong)."""
        if mode not in ("skin", "lambert"):
            raise ValueError(f"mode must be 'skin' or 'lambert', got {mode!r}")
        self.mode = mode
        self.viewChanged.emit()
        self._changed()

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
        self._changed()

    @property
    def quality(self) -> str:
        """Name of the quality preset in use."""
        return self._quality.name

    def set_quality(self, quality):
        """Use a quality preset (name or :class:`~animator.render.quality.Quality`); see :mod:`animator.render.quality`."""
        from animator.render.quality import quality_preset
        self._quality = quality_preset(quality)
        self._settled = False
        self._resolve_still()
        if self.renderer is not None:
            self.renderer.set_quality(self._quality)
        self.viewChanged.emit()
        self._changed()

    def render_size(self):
        """``(width, height)`` in pixels of the image the head is drawn into before scaling."""
        from animator.render.quality import internal_size
        return internal_size(*self._pixel_size(), self._active_quality().view_scale)

    def reset_view(self):
        self.set_view(0.0, 0.0, 0.0, 1.0)

    def set_light_angles(self, azimuth: float, elevation: float):
        """Light direction as azimuth (degrees, 0 = from the camera, + = from the right) and elevation."""
        self.light_azimuth = float(azimuth)
        self.light_elevation = float(np.clip(elevation, -89.0, 89.0))
        self.viewChanged.emit()
        self._changed()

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
