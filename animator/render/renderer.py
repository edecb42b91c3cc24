"""OpenGL renderer of the head: pre-integrated skin or Lambert + Phong, offscreen or in a widget.

:class:`HeadRenderer` draws one triangle mesh whose vertices may change every frame (blendshapes)
with ``shaders/skin.vert`` + ``shaders/skin.frag``.  It works with

* its own headless context (``ctx=None``): EGL, which needs no display, else the default
  standalone backend (GLX, needs an X display such as Xvfb).  :meth:`HeadRenderer.render`
  returns an ``(H, W, 3)`` uint8 RGB image, row 0 at the top.
* a context someone else owns, e.g. ``moderngl.create_context()`` inside
  ``QOpenGLWidget.initializeGL``; :meth:`HeadRenderer.render_to` then draws into a given
  framebuffer (``ctx.detect_framebuffer(widget.defaultFramebufferObject())``).  The owner
  makes the context current (Qt does before ``paintGL``; call ``makeCurrent()`` otherwise).

Its own headless context is current only while a method runs (``with ctx:``) and Qt's current
context, if any, is released first: with libglvnd a thread holds one current context across EGL
and GLX, so a headless renderer and a ``HeadView`` can live in the same (GUI) thread.  All calls
on one renderer must come from one thread.

Each vertex carries position, normal and curvature (rewritten by
:meth:`~HeadRenderer.update_vertices` every frame) and a static UV and optional albedo colour
(:func:`part_colors` gives eyes, lashes and teeth their own).

Camera and pose
---------------
The camera looks down -z (world axes: x right, y up, z towards the viewer) at the centre of
the mesh's bounding box, taken when :meth:`~HeadRenderer.set_mesh` is called (so expressions do
not move the camera), from the distance at which the box's bounding sphere just fits the
vertical and horizontal field of view; ``zoom`` divides that distance.  ``yaw``, ``pitch`` and
``roll`` (degrees) turn the *head* about that centre with
:func:`animator.rig.rotation.rotation_matrix` (``R = Rz(roll) Rx(pitch) Ry(yaw)``, the one
convention shared with :mod:`animator.solve.projection`): positive yaw turns the face (+z)
towards +x (image right), positive pitch tips it down (towards -y) and positive roll turns it
counter-clockwise on screen.  The light direction is given in world space (towards the light),
so it stays fixed on screen while the head turns.  The projection matrix is that of a pinhole
:class:`animator.solve.projection.Camera` (focal length ``(height / 2) / tan(fov_y / 2)``
pixels, :func:`gl_projection`); :class:`CameraMatrices` carries that camera and the head's
:class:`~animator.solve.projection.Pose` in it, so ``projection.project(p, cam.pose, cam.pinhole)``
gives the rendered pixels too.  :func:`camera_matrices` and :func:`project_points` compute the
same matrices in numpy, so 2-D landmark positions match the rendered pixels: pixel ``(x, y)``
has its centre at integer coordinates, origin top-left (the project's shape convention).

Curvature
---------
Per-vertex curvature ``1/r`` (1 / mesh units, :mod:`animator.rig.curvature`) is mapped to the
diffuse LUT's row by ``v = curvature / mm_per_unit * r_min_mm * curvature_scale``.
``mm_per_unit=None`` guesses the unit from the bounding box (a head with neck is about 400 mm
across its diagonal); ``curvature_scale`` is an artistic multiplier (1 = physical, default 2).
"""

from __future__ import annotations

import functools
import math
import os
import sys
from dataclasses import dataclass

import numpy as np

from aam.errors import MeshError, WorkbenchError
from animator.rig.curvature import MeshCurvature
from animator.rig.mesh_topology import closed_faces
from animator.rig.rotation import rotation_matrix
from animator.solve.projection import Camera, Pose
from animator.render.skin_luts import DEFAULT_M_MIN, DEFAULT_R_MIN_MM, beckmann_lut, diffuse_lut

#: diagonal of a typical head-with-neck bounding box in mm, for guessing mesh units.
HEAD_DIAGONAL_MM = 400.0
#: linear RGB albedo of the default skin (sRGB about (224, 172, 150)).
DEFAULT_ALBEDO_SRGB = (224 / 255, 172 / 255, 150 / 255)


#: sRGB albedo of the non-skin parts of a head (animator.rig.head part names).
PART_ALBEDO_SRGB = {
    "eye": (0.88, 0.87, 0.84),
    "eyelash": (0.10, 0.08, 0.07),
    "teeth": (0.92, 0.90, 0.82),
    "tongue": (0.78, 0.40, 0.40),
}


def shifted(a, dy, dx, fill):
    """``a`` (H, W, ...) moved by whole pixels, ``dy`` rows and ``dx`` columns; the uncovered border
    is ``fill`` (moving a render layer: a roll would wrap a neck cut by the frame's bottom round
    to its top)."""
    h, w = a.shape[:2]
    dy, dx = int(dy), int(dx)
    out = np.empty_like(a)
    out[...] = fill
    ys, yd = (slice(0, h - dy), slice(dy, h)) if dy >= 0 else (slice(-dy, h), slice(0, h + dy))
    xs, xd = (slice(0, w - dx), slice(dx, w)) if dx >= 0 else (slice(-dx, w), slice(0, w + dx))
    out[yd, xd] = a[ys, xs]
    return out


def over_background(colour, coverage, background):
    """A :meth:`HeadRenderer.render_layer` layer over ``background`` (H, W, 3): uint8 RGB."""
    out = np.asarray(colour, dtype=np.float32) + (1.0 - np.asarray(coverage, dtype=np.float32)) \
        * np.asarray(background, dtype=np.float32)
    return np.clip(out, 0, 255).round().astype(np.uint8)


def part_colors(parts, part_names, skin=DEFAULT_ALBEDO_SRGB, table=None):
    """Per-vertex sRGB albedo from part labels: skin colour, white eyes, dark lashes ...

    Parameters
    ----------
    parts : (V,) int array
        Index into ``part_names`` per vertex (``HeadMesh.parts``).
    part_names : sequence of str
    skin : (3,) sRGB
        Colour of "skin" and of any part not in ``table``.
    table : dict, optional
        Part name -> sRGB colour; defaults to :data:`PART_ALBEDO_SRGB`.

    Returns
    -------
    numpy.ndarray, (V, 3) float64 in [0, 1]
    """
    table = PART_ALBEDO_SRGB if table is None else table
    palette = np.array([table.get(name, skin) for name in part_names], dtype=np.float64)
    return palette[np.asarray(parts, dtype=np.int64)]


class RenderError(WorkbenchError):
    """OpenGL is unavailable or a render failed."""


def srgb_to_linear(c):
    """Exact sRGB decoding of values in [0, 1]."""
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(c):
    """Exact sRGB encoding of linear values (clipped to [0, 1])."""
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)


def detach_current_context() -> None:
    """Make no EGL/GLX context current on this thread (what a fresh standalone context leaves).

    With libglvnd a thread may have only one current context across EGL and GLX: a standalone
    EGL context left current makes every later ``QOpenGLWidget`` in that thread fail with
    "Failed to make context current".  Best effort; silently does nothing where the libraries
    are missing.
    """
    import ctypes
    import ctypes.util
    for lib_name, get_display, make_current in (("EGL", "eglGetCurrentDisplay", "eglMakeCurrent"),
                                                ("GL", "glXGetCurrentDisplay", "glXMakeCurrent")):
        try:
            lib = ctypes.CDLL(ctypes.util.find_library(lib_name) or f"lib{lib_name}.so.1")
            getter = getattr(lib, get_display)
            getter.restype = ctypes.c_void_p
            display = getter()
            if not display:
                continue
            fn = getattr(lib, make_current)
            if lib_name == "EGL":
                fn.argtypes = [ctypes.c_void_p] * 4
                fn(display, None, None, None)
            else:
                fn.argtypes = [ctypes.c_void_p, ctypes.c_ulong, ctypes.c_void_p]
                fn(display, 0, None)
        except (OSError, AttributeError):
            continue


_GL_FUNCTIONS = {}


def _gl_function(name):
    """A no-argument GL entry point (``glFinish``, ``glFlush``) through ctypes, or None without a GL library."""
    import ctypes
    if name not in _GL_FUNCTIONS:
        fn = None
        for lib in ("libOpenGL.so.0", "libGL.so.1"):  # libglvnd dispatches to EGL and GLX contexts alike
            try:
                fn = getattr(ctypes.CDLL(lib), name)
                fn.restype, fn.argtypes = None, []
                break
            except (OSError, AttributeError):
                continue
        _GL_FUNCTIONS[name] = fn
    return _GL_FUNCTIONS[name]


def gl_finish_releasing_gil(ctx) -> None:
    """``glFinish`` on the current context, letting other Python threads run while it waits.

    moderngl's ``ctx.finish()`` keeps the GIL while a software rasteriser (llvmpipe) draws,
    which stops every other Python thread (decoding, fitting) for the whole frame. A ctypes
    call releases the GIL. Falls back to ``ctx.finish()`` without a GL library to call.
    """
    fn = _gl_function("glFinish")
    if fn is None:
        ctx.finish()
    else:
        fn()


def gl_flush(ctx) -> None:
    """``glFlush``: hand the queued drawing to the GPU (llvmpipe's threads) without waiting for it.

    Without a GL library to call it does nothing: the drawing then starts at the next read.
    """
    fn = _gl_function("glFlush")
    if fn is not None:
        fn()


def create_headless_context(require: int = 330, detach: bool = True):
    """A standalone moderngl context: EGL (no display needed), else the default backend.

    Parameters
    ----------
    require : int
        Minimum OpenGL version (330 = 3.3 core).
    detach : bool
        Leave no context current afterwards (:func:`detach_current_context`); use the context
        inside ``with ctx:`` blocks then, as :class:`HeadRenderer` does.  This keeps Qt's own
        OpenGL contexts working in the same thread.

    Returns
    -------
    moderngl.Context

    Raises
    ------
    RenderError
        When neither backend gives an OpenGL ``require`` (3.3 core by default) context.
    """
    import moderngl
    errors = []
    for kwargs in ({"backend": "egl"}, {}):
        if not kwargs and not os.environ.get("DISPLAY") and os.name != "nt":
            errors.append("default backend: no DISPLAY")
            continue
        try:
            ctx = moderngl.create_standalone_context(require=require, **kwargs)
        except Exception as exc:  # noqa: BLE001 - backends fail with assorted exception types
            errors.append(f"{kwargs.get('backend', 'default')} backend: {exc}")
            continue
        if detach:
            detach_current_context()
        return ctx
    raise RenderError("cannot create a headless OpenGL context (" + "; ".join(errors) + ")")


def _release_qt_context() -> None:
    """``doneCurrent()`` on Qt's current OpenGL context, if Qt is loaded and has one current.

    A thread cannot have a GLX context (Qt's, on xcb) and an EGL context current together;
    while Qt's stays current, ``eglMakeCurrent`` fails and our GL calls would land in Qt's
    context.  Qt makes its context current again before it paints.  Qt is never imported here.
    """
    gui = sys.modules.get("PySide6.QtGui")
    if gui is None:
        return
    current = gui.QOpenGLContext.currentContext()
    if current is not None:
        current.doneCurrent()


def _gl(method):
    """Run a HeadRenderer method with its context current when the renderer manages that."""
    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        if not self._manage_current or self._gl_depth:
            return method(self, *args, **kwargs)
        # `with ctx` makes it current and restores what was current before; it keeps one saved
        # state, so nested calls (render_side_by_side -> render) must not enter again
        self._gl_depth += 1
        try:
            _release_qt_context()
            with self.ctx:
                return method(self, *args, **kwargs)
        finally:
            self._gl_depth -= 1
    return wrapper


# --------------------------------------------------------------------------- camera (numpy)

def gl_projection(camera: Camera, near: float, far: float) -> np.ndarray:
    """OpenGL projection matrix (column-vector convention, 4x4) of a pinhole :class:`Camera`.

    The matrix maps camera coordinates (looking down -z) to clip space so that, after the
    viewport transform of a ``camera.width`` x ``camera.height`` image, a point lands on exactly
    the pixel :func:`animator.solve.projection.project` gives it (pixel centres at integers, y
    down, principal point ``camera.centre``).

    Parameters
    ----------
    camera : animator.solve.projection.Camera
        Must be a perspective camera.
    near, far : float
        Depth range (positive distances in front of the camera).
    """
    if not camera.perspective:
        raise ValueError("the renderer draws with a perspective camera (Camera.perspective=True)")
    if not (0 < near < far):
        raise ValueError(f"need 0 < near < far, got near={near}, far={far}")
    w, h, f = float(camera.width), float(camera.height), float(camera.focal)
    cx, cy = camera.centre
    # x_px = (ndc_x + 1) w / 2 - 1/2 = cx + f x / d  and  y_px = (1 - ndc_y) h / 2 - 1/2 = cy - f y / d
    off_x = 2.0 * (cx + 0.5) / w - 1.0
    off_y = 1.0 - 2.0 * (cy + 0.5) / h
    return np.array([[2.0 * f / w, 0, -off_x, 0],
                     [0, 2.0 * f / h, -off_y, 0],
                     [0, 0, (far + near) / (near - far), 2 * far * near / (near - far)],
                     [0, 0, -1, 0]])


@dataclass
class CameraMatrices:
    """Matrices for one frame (column vectors: ``clip = proj @ view @ model @ p``)."""

    model: np.ndarray
    view: np.ndarray
    proj: np.ndarray
    eye: np.ndarray
    width: int
    height: int
    #: the same camera as a pinhole (:class:`animator.solve.projection.Camera`, focal in pixels)
    pinhole: Camera = None
    #: the head's pose in that camera's coordinates (``view @ model`` as yaw/pitch/roll + translation)
    pose: Pose = None

    @property
    def mvp(self) -> np.ndarray:
        return self.proj @ self.view @ self.model


def camera_matrices(center, radius: float, width: int, height: int, yaw: float = 0.0,
                    pitch: float = 0.0, roll: float = 0.0, zoom: float = 1.0,
                    fov_y: float = 30.0) -> CameraMatrices:
    """Model, view and projection matrices that frame a bounding sphere.

    Parameters
    ----------
    center : (3,) array_like
        Centre of the mesh's bounding box; the head turns about it.
    radius : float
        Half the bounding box diagonal.
    width, height : int
        Viewport size in pixels.
    yaw, pitch, roll : float
        Head rotation in degrees (see the module docstring).
    zoom : float
        > 1 moves the camera closer.
    fov_y : float
        Vertical field of view in degrees.

    Returns
    -------
    CameraMatrices
    """
    if width <= 0 or height <= 0 or radius <= 0 or zoom <= 0:
        raise ValueError("camera needs positive width, height, radius and zoom")
    c = np.asarray(center, dtype=np.float64).reshape(3)
    aspect = width / height
    half_y = math.radians(fov_y) / 2.0
    half_x = math.atan(math.tan(half_y) * aspect)
    distance = radius / math.sin(min(half_x, half_y)) / zoom
    model = np.eye(4)
    rot = rotation_matrix(yaw, pitch, roll)
    model[:3, :3] = rot
    model[:3, 3] = c - rot @ c
    eye = c + np.array([0.0, 0.0, distance])
    view = np.eye(4)
    view[:3, 3] = -eye
    near = max(distance - 1.5 * radius, distance * 0.01)
    far = distance + 1.5 * radius
    pinhole = Camera(width=int(width), height=int(height), focal=0.5 * height / math.tan(half_y))
    # camera coordinates of a mesh point p: view @ model @ p = rot @ p + (c - rot @ c - eye)
    pose = Pose(yaw=float(yaw), pitch=float(pitch), roll=float(roll), translation=c - rot @ c - eye)
    return CameraMatrices(model, view, gl_projection(pinhole, near, far), eye, int(width), int(height),
                          pinhole, pose)


def project_points(points3d, camera: CameraMatrices, return_depth: bool = False):
    """Pixel coordinates of 3-D mesh points as the GPU draws them.

    Parameters
    ----------
    points3d : (N, 3) array_like
        Points in mesh coordinates.
    camera : CameraMatrices
    return_depth : bool
        Also return the window depth in [0, 1] (what the depth buffer holds).

    Returns
    -------
    numpy.ndarray (N, 2) float64
        ``(x, y)`` pixels, 0-based, origin top-left, pixel centres at integers.
    numpy.ndarray (N,), only with ``return_depth``
    """
    p = np.asarray(points3d, dtype=np.float64).reshape(-1, 3)
    clip = np.c_[p, np.ones(len(p))] @ camera.mvp.T
    ndc = clip[:, :3] / clip[:, 3:4]
    x = (ndc[:, 0] + 1.0) * 0.5 * camera.width - 0.5
    y = (1.0 - ndc[:, 1]) * 0.5 * camera.height - 0.5
    xy = np.stack([x, y], axis=1)
    if return_depth:
        return xy, (ndc[:, 2] + 1.0) * 0.5
    return xy


def _gl_matrix(m: np.ndarray) -> bytes:
    # GLSL mat4 uniforms are column-major
    return np.ascontiguousarray(m.T, dtype="f4").tobytes()


# --------------------------------------------------------------------------- renderer

class HeadRenderer:
    """Draw a deforming head mesh with the skin shader or Lambert + Phong.

    Parameters
    ----------
    ctx : moderngl.Context, optional
        A context to draw with (e.g. a QOpenGLWidget's); a headless one is created when omitted.
    width, height : int
        Size of the offscreen image :meth:`render` returns.
    samples : int
        Multisample anti-aliasing of the offscreen image (0 = none).
    diffuse : (n_curv, n_ndotl, 3) float array, optional
        Pre-integrated diffuse LUT; :func:`animator.render.skin_luts.diffuse_lut` (cached) when omitted.
    beckmann : (n_m, n_ndoth) float array, optional
        Encoded Beckmann LUT; :func:`animator.render.skin_luts.beckmann_lut` when omitted.
    r_min_mm, m_min : float
        The parameters the given LUTs were baked with.
    progress : callable(done, total, message), optional
        Reports LUT baking on the first run.
    manage_current : bool, optional
        Make ``ctx`` current around every call (``with ctx:``) and leave it not current in
        between.  Default: True for the renderer's own headless context, False for a given one
        (a QOpenGLWidget's context is made current by Qt).  Pass True with a context from
        :func:`create_headless_context`.

    Attributes
    ----------
    mode : {"skin", "lambert"}
    light_dir : (3,) world direction towards the light (normalised on use)
    light_color, ambient : (3,) linear RGB
    albedo : (3,) sRGB albedo in [0, 1] (multiplies the texture when one is set)
    roughness : float, Beckmann m of the skin specular (GPU Gems: 0.3)
    specular : float, rho_s of the skin specular (GPU Gems: 0.18; default 0.4 so the sheen
        shows under the default light of 1.2)
    phong_specular, phong_shininess : Lambert + Phong mode's specular
    curvature_scale : float, multiplier on curvature.  1 is physical; the default 2 is a look
        choice: smoothed per-vertex curvature underestimates lips, nostrils and eyelids, and
        at 1 the scattering on a whole head is barely visible
    curvature_source : {"vertex", "pixel"}
    mm_per_unit : float or None, mesh unit in mm (None: guessed from the bounding box)
    exposure : float
    background : (3,) sRGB in [0, 1]
    curvature_smooth : int, one-ring smoothing passes of computed curvature
    cull_back_faces : {"auto", True, False}, skip triangles facing away. "auto" (default)
        skips them on the closed parts of the mesh only (:func:`animator.rig.mesh_topology.closed_faces`:
        their backs cannot be seen from outside) and draws open parts (lashes, teeth, a neck
        cut) from both sides, so the picture is the same as False and llvmpipe draws the
        default head about a third faster; True culls everything (open parts show holes)
    shadow_maps_drawn : int, how many times the key light's shadow map was drawn (the quality
        preset's ``shadow_reuse_texels`` lets a frame reuse the last one)
    """

    def __init__(self, ctx=None, width: int = 640, height: int = 480, samples: int = 0,
                 diffuse=None, beckmann=None, r_min_mm: float = DEFAULT_R_MIN_MM,
                 m_min: float = DEFAULT_M_MIN, progress=None, manage_current=None):
        self._owns_ctx = ctx is None
        self.ctx = create_headless_context() if ctx is None else ctx
        # a standalone context is made current only while the renderer works (see
        # detach_current_context); a widget's context is Qt's business
        self._manage_current = self._owns_ctx if manage_current is None else bool(manage_current)
        self._gl_depth = 0
        self._init_gl(width, height, samples, diffuse, beckmann, r_min_mm, m_min, progress)

    @_gl
    def _init_gl(self, width, height, samples, diffuse, beckmann, r_min_mm, m_min, progress):
        import moderngl
        from shaders import load_shader

        self.width, self.height, self.samples = int(width), int(height), int(samples)
        if diffuse is None:
            diffuse = diffuse_lut(r_min_mm=r_min_mm, progress=progress)
        if beckmann is None:
            beckmann = beckmann_lut(m_min=m_min, progress=progress)

        self._sources = (load_shader("skin.vert"), load_shader("skin.frag"))
        self._programs = {}  # feature set -> program (see _program)
        self._vaos = {}      # feature set -> vertex array of the current mesh
        self._use_texture = False
        self._use_vertex_color = False
        self.curvature_source = "vertex"
        self._diffuse_tex = self._beckmann_tex = None
        self.set_luts(diffuse, beckmann, r_min_mm, m_min)
        self._albedo_tex = self.ctx.texture((1, 1), 3, bytes([255, 255, 255]))
        self._shadow_sources = (load_shader("shadow.vert"), load_shader("shadow.frag"))
        self._shadow_prog = None
        self._shadow_vao = None
        self._shadow_tex = self._shadow_fbo = None
        self._detail_tex = None
        self._normal_tex = self._rough_tex = None
        self._materials = None
        self._light_vp = None
        self._shadow_state = None  # (size, light direction, world vertices) the shadow map was drawn with
        self._world_vertices_src = None
        self.shadow_maps_drawn = 0
        self._groups = ()        # (kind, first face, count, culled) per draw, see set_mesh
        self.look = "realistic"
        self.ambient_sh = None   # (9, 3) SH coefficients; None: animator.render.lighting.studio_environment
        self.shadow_bias_texels = 1.0
        self.shadow_normal_offset_texels = 2.5
        self.detail_scale = 1.6      # tiles per mesh unit (1 cm for the default head)
        self.detail_strength = 0.5
        # the realistic look fades the lowest part of the mesh (a bust's cut neck) into the
        # background over this fraction of the mesh's rest height; 0 keeps the hard cut
        self.neck_fade = 0.1
        self._rest_y = (0.0, 1.0)   # lowest and highest rest height of the mesh (set_mesh)

        self.mode = "skin"
        self.light_dir = np.array([-0.6, 0.45, 0.65])
        self.light_color = np.array([1.25, 1.2, 1.15])
        self.ambient = np.array([0.08, 0.08, 0.09])
        self.albedo = np.array(DEFAULT_ALBEDO_SRGB)
        self.roughness = 0.3
        self.specular = 0.4
        self.phong_specular = 0.25
        self.phong_shininess = 30.0
        self.curvature_scale = 2.0
        self.mm_per_unit = None
        self.exposure = 1.0   # the realistic look's filmic curve uses exposure_realistic instead
        self.exposure_realistic = 1.0
        self.background = np.array([0.12, 0.12, 0.14])
        self.fov_y = 30.0
        self.curvature_smooth = 2
        self.cull_back_faces = "auto"

        self._vbo = self._uvbo = self._ibo = None
        self._vertices_now = None
        self._submitted = None   # (framebuffer, width, height) of a frame submit() started
        self._n_closed = 0   # the index buffer holds the closed parts' faces first (see set_mesh)
        self._n_faces = 0
        self._n_vertices = 0
        self._estimator = None
        self._center = np.zeros(3)
        self._radius = 1.0
        self._fbo = self._resolve_fbo = None
        self._fbo_key = None
        self.last_camera = None
        self.set_quality(None)
        self._program(self._features("skin"))  # fail here, not at the first frame, when the shaders do not compile

    @_gl
    def set_luts(self, diffuse=None, beckmann=None, r_min_mm: float | None = None, m_min: float | None = None):
        """Replace the diffuse and/or Beckmann table (e.g. once a background bake finishes).

        Parameters
        ----------
        diffuse : (rows, cols, 3) float array, optional
            Pre-integrated diffuse LUT (:func:`animator.render.skin_luts.diffuse_lut` layout).
        beckmann : (rows, cols) float array, optional
            Encoded Beckmann LUT (:func:`animator.render.skin_luts.beckmann_lut` layout).
        r_min_mm, m_min : float, optional
            The parameters the new tables were baked with (unchanged when omitted).
        """
        import moderngl
        if r_min_mm is not None:
            self.r_min_mm = float(r_min_mm)
        if m_min is not None:
            self.m_min = float(m_min)
        sizes = list(getattr(self, "_lut_sizes", [None, None]))
        for k, (table, comps) in enumerate(((diffuse, 3), (beckmann, 1))):
            if table is None:
                continue
            arr = np.ascontiguousarray(table, dtype="f4")
            if (comps == 3 and (arr.ndim != 3 or arr.shape[2] != 3)) or (comps == 1 and arr.ndim != 2) \
                    or min(arr.shape[:2]) < 2 or not np.isfinite(arr).all():
                raise ValueError("diffuse LUT must be (rows, cols, 3), Beckmann LUT (rows, cols), both >= 2x2 finite")
            if arr.min() >= 0.0 and arr.max() <= 1.0:
                # 16-bit normalised integers: 1.5e-5 steps, and llvmpipe filters them faster than floats
                data = np.round(arr.astype(np.float64) * 65535.0).astype("<u2")
                tex = self.ctx.texture((arr.shape[1], arr.shape[0]), comps, data.tobytes(), dtype="nu2")
            else:
                tex = self.ctx.texture((arr.shape[1], arr.shape[0]), comps, arr.tobytes(), dtype="f4")
            tex.filter = (moderngl.LINEAR, moderngl.LINEAR)
            tex.repeat_x = tex.repeat_y = False
            attr = "_diffuse_tex" if comps == 3 else "_beckmann_tex"
            if getattr(self, attr) is not None:
                getattr(self, attr).release()
            setattr(self, attr, tex)
            sizes[k] = (arr.shape[1], arr.shape[0])
        self._lut_sizes = tuple(sizes)

    # ---------------------------------------------------------------- mesh

    @property
    def n_vertices(self) -> int:
        return self._n_vertices

    @property
    def frame_center(self) -> np.ndarray:
        """Centre the camera looks at and the head turns about (bounding box centre at set_mesh)."""
        return self._center.copy()

    @property
    def frame_radius(self) -> float:
        """Half the bounding box diagonal at set_mesh."""
        return self._radius

    @_gl
    def set_mesh(self, vertices, faces, normals=None, curvature=None, uvs=None, colors=None,
                 reframe: bool = True, materials=None):
        """Upload a new mesh (any topology).

        Parameters
        ----------
        vertices : (V, 3) array_like
        faces : (F, 3) int array_like, counter-clockwise seen from outside
        normals : (V, 3) array_like, optional
            Area-weighted normals are computed when omitted.
        curvature : (V,) array_like, optional
            1 / mesh units; computed (:class:`animator.rig.curvature.MeshCurvature`) when omitted.
        uvs : (V, 2) array_like, optional
            Texture coordinates for an albedo texture.
        colors : (V, 3) array_like, optional
            Per-vertex sRGB albedo in [0, 1] (e.g. :func:`part_colors` for eyes and teeth);
            replaces :attr:`albedo` when given.
        reframe : bool
            Re-centre the camera on this mesh's bounding box.
        materials : animator.render.materials.HeadMaterials, optional
            Per-vertex materials (regional skin, brows, hair, eyes, mouth parts); their albedo
            replaces ``colors``.  Used by the ``"realistic"`` :attr:`look`; the Lambert + Phong
            mode shades the skin with Lambert + Phong and the eyes and parts as the skin mode does.
        """
        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
            raise MeshError(f"vertices must be a non-empty (V, 3) array, got shape {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0 or not np.issubdtype(f.dtype, np.integer):
            raise MeshError(f"faces must be a non-empty (F, 3) integer array, got shape {f.shape}")
        if f.min() < 0 or f.max() >= len(v):
            raise MeshError(f"face indices must lie in [0, {len(v) - 1}]")
        if uvs is None:
            uv = np.zeros((len(v), 2), dtype="f4")
        else:
            uv = np.asarray(uvs, dtype="f4")
            if uv.shape != (len(v), 2):
                raise MeshError(f"uvs must be ({len(v)}, 2), got shape {uv.shape}")
        self._estimator = MeshCurvature(f, len(v))
        self._n_vertices = len(v)
        self._release_mesh()
        if materials is not None:
            if materials.n_vertices != len(v):
                raise MeshError(f"materials are for {materials.n_vertices} vertices, the mesh has {len(v)}")
            colors = materials.albedo
        self._materials = materials
        self._use_vertex_color = colors is not None
        if colors is None:
            col = np.ones((len(v), 3), dtype="f4")
        else:
            col = np.asarray(colors, dtype=np.float64)
            if col.shape != (len(v), 3):
                raise MeshError(f"colors must be ({len(v)}, 3), got shape {col.shape}")
            col = srgb_to_linear(np.clip(col, 0.0, 1.0)).astype("f4")
        if materials is None:
            mat = np.tile(np.array([0.0, 1.0, 1.0, 0.0], dtype="f4"), (len(v), 1))
            kind = np.zeros(len(f), dtype=np.int64)
        else:
            mat = materials.params.astype("f4")
            kind = materials.kind.astype(np.int64)[f[:, 0]]
        self._vbo = self.ctx.buffer(reserve=len(v) * 7 * 4, dynamic=True)
        # uv, colour and material never change with the expression: one static buffer, 9 floats a vertex
        self._uvbo = self.ctx.buffer(np.ascontiguousarray(np.c_[uv, col, mat], dtype="f4").tobytes())
        # faces grouped by material kind (one program each); in each, closed parts first, so that
        # they can be drawn with back faces culled and the open rest without; then nearest
        # triangles first (the camera looks down -z): the depth test rejects most hidden
        # fragments before they are shaded (llvmpipe: ~30 % faster)
        closed = closed_faces(f, len(v))
        order = np.lexsort((-v[f].mean(axis=1)[:, 2], ~closed, kind))
        self._n_closed, self._n_faces = int(closed.sum()), len(f)
        groups, first = [], 0
        for k in np.unique(kind):
            for c in (True, False):
                count = int(((kind == k) & (closed == c)).sum())
                if count:
                    groups.append((int(k), first, count, c))
                    first += count
        self._groups = tuple(groups)
        self._ibo = self.ctx.buffer(np.ascontiguousarray(f[order], dtype="u4").tobytes())
        self._rest_y = (float(v[:, 1].min()), float(v[:, 1].max()))
        if reframe:
            lo, hi = v.min(axis=0), v.max(axis=0)
            self._center = (lo + hi) / 2.0
            self._radius = max(float(np.linalg.norm(hi - lo)) / 2.0, 1e-9)
        self._shadow_state = None
        self.update_vertices(v, normals, curvature)

    @_gl
    def update_vertices(self, vertices, normals=None, curvature=None):
        """Replace the vertex positions (same topology), e.g. after blending shapes.

        Normals and curvature are recomputed when not given; the camera does not move.

        Returns
        -------
        (normals, curvature) : the arrays uploaded, (V, 3) and (V,)
        """
        if self._vbo is None:
            raise MeshError("update_vertices before set_mesh")
        v = np.asarray(vertices, dtype=np.float64)
        if v.shape != (self._n_vertices, 3):
            raise MeshError(f"vertices must be ({self._n_vertices}, 3), got shape {v.shape}")
        n = self._estimator.normals(v) if normals is None else np.asarray(normals, dtype=np.float64)
        if n.shape != v.shape:
            raise MeshError(f"normals must be ({self._n_vertices}, 3), got shape {n.shape}")
        if curvature is None:
            k = self._estimator.curvature(v, n, smooth=self.curvature_smooth)
        else:
            k = np.asarray(curvature, dtype=np.float64).reshape(-1)
            if k.shape != (self._n_vertices,):
                raise MeshError(f"curvature must be ({self._n_vertices},), got shape {k.shape}")
        self._vertices_now = v
        data = np.empty((self._n_vertices, 7), dtype="f4")
        data[:, :3] = v
        data[:, 3:6] = n
        data[:, 6] = k
        self._vbo.write(data)  # the buffer itself, no bytes copy
        return n, k

    @_gl
    def set_albedo_texture(self, image=None):
        """Use an RGB uint8 image (row 0 at the top, sRGB) as albedo through the mesh UVs; None removes it."""
        import moderngl
        if image is None:
            self._use_texture = False
            return
        img = np.asarray(image)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise ValueError(f"albedo texture must be (H, W, 3) uint8, got {img.shape} {img.dtype}")
        self._albedo_tex.release()
        # GL textures start at the bottom row (v = 0), images at the top
        self._albedo_tex = self.ctx.texture((img.shape[1], img.shape[0]), 3,
                                            np.ascontiguousarray(img[::-1]).tobytes(), alignment=1)
        self._albedo_tex.build_mipmaps()
        self._albedo_tex.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
        self._use_texture = True

    @_gl
    def set_surface_maps(self, maps=None):
        """Use a custom head's maps (:func:`animator.render.maps.load_surface_maps`) through its UVs; None removes them.

        The albedo replaces :meth:`set_albedo_texture`'s image; the tangent-space normal map
        and the roughness map are used by the realistic look.
        """
        import moderngl
        for attr in ("_normal_tex", "_rough_tex"):
            if getattr(self, attr) is not None:
                getattr(self, attr).release()
                setattr(self, attr, None)
        if maps is None:
            self.set_albedo_texture(None)
            return
        self.set_albedo_texture(maps.albedo)
        for attr, img, comps in (("_normal_tex", maps.normal, 3), ("_rough_tex", maps.roughness, 1)):
            if img is None:
                continue
            a = np.asarray(img)
            data = np.ascontiguousarray(a[::-1]) if comps == 3 else \
                np.ascontiguousarray(np.round(np.clip(a[::-1], 0, 1) * 65535).astype("<u2"))
            tex = self.ctx.texture((a.shape[1], a.shape[0]), comps, data.tobytes(), alignment=1,
                                   dtype="f1" if comps == 3 else "nu2")
            tex.build_mipmaps()
            tex.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
            setattr(self, attr, tex)

    # ---------------------------------------------------------------- camera

    def camera(self, yaw: float = 0.0, pitch: float = 0.0, roll: float = 0.0, zoom: float = 1.0,
               width: int | None = None, height: int | None = None) -> CameraMatrices:
        """The camera :meth:`render` uses for these parameters (see :func:`camera_matrices`)."""
        return camera_matrices(self._center, self._radius, width or self.width, height or self.height,
                               yaw, pitch, roll, zoom, self.fov_y)

    def project_points(self, points3d, yaw: float = 0.0, pitch: float = 0.0, roll: float = 0.0,
                       zoom: float = 1.0, return_depth: bool = False):
        """Pixel positions of mesh points in the image :meth:`render` makes with the same pose."""
        return project_points(points3d, self.camera(yaw, pitch, roll, zoom), return_depth)

    def _mm_per_unit(self) -> float:
        if self.mm_per_unit:
            return float(self.mm_per_unit)
        return HEAD_DIAGONAL_MM / (2.0 * self._radius)

    # ---------------------------------------------------------------- drawing

    def _features(self, mode: str, kind: int = 0) -> tuple:
        if mode not in ("skin", "lambert"):
            raise ValueError(f"mode must be 'skin' or 'lambert', got {mode!r}")
        if self.look not in ("realistic", "classic"):
            raise ValueError(f"look must be 'realistic' or 'classic', got {self.look!r}")
        real = self.look == "realistic"
        materials = int(real and self._materials is not None)
        q = self.quality
        return (("SKIN_MODE", int(mode == "skin")), ("USE_TEXTURE", int(self._use_texture)),
                ("USE_VERTEX_COLOR", int(self._use_vertex_color)),
                ("PIXEL_CURVATURE", int(mode == "skin" and self.curvature_source == "pixel")),
                ("MATERIALS", materials), ("MATERIAL_KIND", int(kind) if materials else 0),
                ("SHADOWS", int(real and q.shadows)), ("SHADOW_TAPS", int(q.shadow_taps)), ("SH_AMBIENT", int(real)), ("TONEMAP", int(real)),
                ("DETAIL", int(real and q.detail and mode == "skin" and kind == 0)),
                ("USE_NORMAL_MAP", int(real and self._normal_tex is not None)),
                ("USE_ROUGHNESS_MAP", int(real and self._rough_tex is not None)),
                ("NECK_FADE", int(real and float(self.neck_fade) > 0.0)))

    def _program(self, key: tuple):
        """The program for a feature set (:meth:`_features`), compiled on first use."""
        import moderngl
        prog = self._programs.get(key)
        if prog is None:
            vert, frag = self._sources
            head, _, body = frag.partition("\n")  # the #version line must stay first
            defines = "".join(f"#define {name} {value}\n" for name, value in key)
            try:
                prog = self.ctx.program(vertex_shader=vert, fragment_shader=f"{head}\n{defines}{body}")
            except moderngl.Error as exc:
                raise RenderError(f"skin shader failed to compile ({dict(key)}): {exc}") from exc
            self._programs[key] = prog
        return prog

    def _vertex_array(self, mode: str, kind: int = 0):
        """The program for ``mode`` and material ``kind`` and the current mesh bound to it (one vertex array per program)."""
        key = self._features(mode, kind)
        prog = self._program(key)
        vao = self._vaos.get(key)
        if vao is None:
            vao = self.ctx.vertex_array(
                prog,
                [(self._vbo, "3f 3f 1f", "in_position", "in_normal", "in_curvature"),
                 (self._uvbo, "2f 3f 4f", "in_uv", "in_color", "in_material")],
                index_buffer=self._ibo, index_element_size=4, skip_errors=True)
            self._vaos[key] = vao
        return prog, vao

    def _frame_uniforms(self, cam: CameraMatrices, light_dir, background=None):
        """This frame's uniform values and texture units, the same for every draw of the frame.

        ``background`` is the colour the frame was cleared to (what the faded neck blends into).

        Returns ``(values, textures)``: ``values`` maps a uniform name to ``bytes`` (written
        raw: matrices, arrays) or a number/tuple (``uniform.value``); ``textures`` maps a
        texture unit to the texture to bind there.
        """
        f4 = np.float32
        values = {"u_model": _gl_matrix(cam.model), "u_view": _gl_matrix(cam.view), "u_proj": _gl_matrix(cam.proj)}
        ld = np.asarray(self.light_dir if light_dir is None else light_dir, dtype=np.float64)
        ld = ld / max(np.linalg.norm(ld), 1e-12)
        real = self.look == "realistic"
        values.update({
            "u_camera": tuple(cam.eye), "u_light_dir": tuple(ld),
            "u_light_color": tuple(np.asarray(self.light_color, dtype=float)),
            "u_ambient": tuple(np.asarray(self.ambient, dtype=float)),
            "u_albedo": tuple(srgb_to_linear(self.albedo)),
            "u_diffuse_lut_size": self._lut_sizes[0], "u_beckmann_lut_size": self._lut_sizes[1],
            "u_curvature_scale": self.r_min_mm * self.curvature_scale / self._mm_per_unit(),
            "u_roughness": float(np.clip(self.roughness, self.m_min, 1.0)), "u_m_min": self.m_min,
            "u_specular": float(self.specular), "u_phong_specular": float(self.phong_specular),
            "u_phong_shininess": float(self.phong_shininess),
            "u_exposure": float(self.exposure_realistic if real else self.exposure),
            "u_diffuse_lut": 0, "u_beckmann_lut": 1, "u_albedo_tex": 2})
        textures = {0: self._diffuse_tex, 1: self._beckmann_tex, 2: self._albedo_tex}
        if not real:
            return values, textures
        values["u_model_rot"] = np.ascontiguousarray(cam.model[:3, :3].T, dtype=f4).tobytes()
        values.update(self._fade_uniforms(background))
        values["u_sh"] = np.ascontiguousarray(self._sh_coefficients(), dtype=f4).tobytes()
        if self._light_vp is not None:
            size = self._shadow_tex.size[0]
            values.update({
                "u_light_vp": _gl_matrix(self._light_vp), "u_shadow_texel": (1.0 / size, 1.0 / size),
                # depth range of the light's box is 3 radii; bias a few texels' worth of depth
                "u_shadow_bias": float(self.shadow_bias_texels * (2.0 / size) / 3.0),
                "u_shadow_normal_offset": float(self.shadow_normal_offset_texels * 2.0 * self._radius / size),
                "u_shadow_map": 3})
            # a depth-compare sampler for the PCF taps, plain texels for the one-tap path
            cmp = "<=" if self.quality.shadow_taps >= 4 else ""
            if self._shadow_tex.compare_func != cmp:
                self._shadow_tex.compare_func = cmp
            textures[3] = self._shadow_tex
        m = self._materials
        if m is not None and m.eye_centers is not None:
            values.update({
                "u_eye_center": np.ascontiguousarray(m.eye_centers, dtype=f4).tobytes(),
                "u_eye_radius": float(m.eye_radius), "u_iris_color": tuple(srgb_to_linear(m.iris_color)),
                "u_iris_size": float(m.iris_size), "u_pupil_size": float(m.pupil_size)})
        values.update({"u_detail": 4, "u_detail_scale": float(self.detail_scale),
                       "u_detail_strength": float(self.detail_strength)})
        if self._normal_tex is not None:
            values["u_normal_map"] = 5
            textures[5] = self._normal_tex
        if self._rough_tex is not None:
            values["u_roughness_map"] = 6
            textures[6] = self._rough_tex
        return values, textures

    def _fade_uniforms(self, background=None):
        """``u_fade_y`` (rest heights where the neck is gone and where its fade starts) and ``u_background``.

        The fragment is mixed towards the background colour *after* tone mapping and sRGB
        encoding, so rendering over black and over white recovers the fade as coverage
        (:meth:`render_layer`, which :mod:`benchmarks.realism` and the synthetic sample use).
        """
        fade = float(self.neck_fade)
        if not 0.0 <= fade <= 1.0:
            raise ValueError(f"neck_fade must be in [0, 1], got {fade!r}")
        lo, hi = self._rest_y   # with fade 0 the program has no fade and ignores these
        bg = np.asarray(self.background if background is None else background, dtype=float)
        return {"u_fade_y": (lo, lo + fade * max(hi - lo, 1e-9)), "u_background": tuple(float(c) for c in bg[:3])}

    @staticmethod
    def _apply_uniforms(prog, values):
        """Write ``values`` (:meth:`_frame_uniforms`) into ``prog``, skipping what it already holds.

        Each program remembers what was last written to it (``prog.extra``), so a frame costs
        only the uniforms that changed (the matrices, mostly) instead of every uniform of every
        draw; uniforms the GLSL compiler dropped are skipped.
        """
        cache = prog.extra
        if cache is None:
            cache = prog.extra = {}
        for name, value in values.items():
            entry = cache.get(name)
            if entry is None:
                entry = cache[name] = [prog.get(name, None), None]
            uniform = entry[0]
            if uniform is None or entry[1] == value:
                continue
            if isinstance(value, bytes):
                uniform.write(value)
            else:
                uniform.value = value
            entry[1] = value

    def _sh_coefficients(self):
        if self.ambient_sh is None:
            if getattr(self, "_default_sh", None) is None:
                from animator.render.lighting import sh_irradiance, studio_environment
                self._default_sh = sh_irradiance(studio_environment())
            return self._default_sh
        sh = np.asarray(self.ambient_sh, dtype=np.float64)
        if sh.shape != (9, 3):
            raise ValueError(f"ambient_sh must be (9, 3), got {sh.shape}")
        return sh

    def _detail_texture(self):
        import moderngl
        if self._detail_tex is None:
            from animator.render.detail_maps import skin_detail_map
            arr = skin_detail_map()
            self._detail_tex = self.ctx.texture((arr.shape[1], arr.shape[0]), 4, np.ascontiguousarray(arr).tobytes())
            self._detail_tex.build_mipmaps()
            self._detail_tex.filter = (moderngl.LINEAR_MIPMAP_NEAREST, moderngl.LINEAR)
            self._detail_tex.repeat_x = self._detail_tex.repeat_y = True
        return self._detail_tex

    def _light_key(self, light_dir):
        ld = np.asarray(self.light_dir if light_dir is None else light_dir, dtype=np.float64)
        return tuple(np.round(ld / max(np.linalg.norm(ld), 1e-12), 12))

    def _world_vertices(self, cam):
        """The current vertices where the light sees them: world space, ``model @ v``."""
        m = cam.model
        return self._vertices_now @ m[:3, :3].T + m[:3, 3]

    def _shadow_map_current(self, cam, light_dir) -> bool:
        """Whether the shadow map drawn last still holds for this frame (see ``Quality.shadow_reuse_texels``)."""
        tol = float(getattr(self.quality, "shadow_reuse_texels", 0.0))
        state = self._shadow_state
        if tol <= 0.0 or state is None or self._shadow_tex is None:
            return False
        size, light, world, _ = state
        if size != int(self.quality.shadow_size) or light != self._light_key(light_dir):
            return False
        d = self._world_vertices(cam) - world
        texel = 2.0 * self._radius / size       # the light's orthographic box is 2 radii across
        return float(np.max(np.einsum("ij,ij->i", d, d))) <= (tol * texel) ** 2

    def _render_shadow_map(self, cam, light_dir):
        """Depth of the head seen from the key light (the pose of ``cam``) into the shadow map."""
        import moderngl
        from animator.render.lighting import light_view_projection
        size = int(self.quality.shadow_size)
        if self._shadow_tex is None or self._shadow_tex.size != (size, size):
            for obj in (self._shadow_fbo, self._shadow_tex):
                if obj is not None:
                    obj.release()
            self._shadow_tex = self.ctx.depth_texture((size, size))
            self._shadow_tex.compare_func = "<="
            self._shadow_tex.filter = (moderngl.LINEAR, moderngl.LINEAR)
            self._shadow_tex.repeat_x = self._shadow_tex.repeat_y = False
            self._shadow_fbo = self.ctx.framebuffer(depth_attachment=self._shadow_tex)
        if self._shadow_prog is None:
            self._shadow_prog = self.ctx.program(vertex_shader=self._shadow_sources[0],
                                                 fragment_shader=self._shadow_sources[1])
        if self._shadow_vao is None:
            self._shadow_vao = self.ctx.vertex_array(self._shadow_prog, [(self._vbo, "3f 12x 4x", "in_position")],
                                                     index_buffer=self._ibo, index_element_size=4)
        ld = np.asarray(self.light_dir if light_dir is None else light_dir, dtype=np.float64)
        # the head's bounding sphere in world space: the model matrix turns it about the centre
        self._light_vp = light_view_projection(ld, self._center, self._radius)
        self._shadow_state = (size, self._light_key(light_dir), self._world_vertices(cam), self._light_vp)
        self.shadow_maps_drawn += 1
        self._shadow_prog["u_light_mvp"].write(_gl_matrix(self._light_vp @ cam.model))
        self._shadow_fbo.use()
        self._shadow_fbo.viewport = (0, 0, size, size)
        self._shadow_fbo.clear(depth=1.0)
        self.ctx.enable(moderngl.DEPTH_TEST)
        # closed parts with their back faces (seen from the light) culled, as in the main pass;
        # lashes cast no useful shadow (they are drawn as sparse strands)
        for kind, first, count, closed in self._groups:
            if kind == 3:
                continue
            (self.ctx.enable if closed else self.ctx.disable)(moderngl.CULL_FACE)
            self._shadow_vao.render(moderngl.TRIANGLES, vertices=3 * count, first=3 * first)
        self.ctx.disable(moderngl.CULL_FACE)

    @_gl
    def render_to(self, framebuffer, viewport=None, mode: str | None = None, yaw: float = 0.0,
                  pitch: float = 0.0, roll: float = 0.0, zoom: float = 1.0, light_dir=None,
                  background=None, clear: bool = True) -> CameraMatrices:
        """Draw into ``framebuffer`` (e.g. a QOpenGLWidget's detected default framebuffer).

        Parameters
        ----------
        framebuffer : moderngl.Framebuffer
        viewport : (x, y, width, height), optional
            Defaults to the framebuffer's own viewport / size.
        mode, yaw, pitch, roll, zoom, light_dir, background
            As for :meth:`render`.
        clear : bool
            Clear colour and depth first.

        Returns
        -------
        CameraMatrices used for the frame.
        """
        import moderngl
        if self._vbo is None:
            raise MeshError("render before set_mesh")
        mode = mode or self.mode
        if viewport is None:
            viewport = (0, 0) + tuple(framebuffer.size)
        w, h = int(viewport[2]), int(viewport[3])
        cam = self.camera(yaw, pitch, roll, zoom, w, h)
        self._light_vp = None
        if self.look == "realistic" and self.quality.shadows:
            if self._shadow_map_current(cam, light_dir):
                self._light_vp = self._shadow_state[3]
            else:
                self._render_shadow_map(cam, light_dir)
        framebuffer.use()
        framebuffer.viewport = tuple(int(x) for x in viewport)
        if clear:
            bg = np.asarray(self.background if background is None else background, dtype=float)
            framebuffer.clear(float(bg[0]), float(bg[1]), float(bg[2]), 1.0, depth=1.0)
        self.ctx.enable(moderngl.DEPTH_TEST)
        cull = self.cull_back_faces
        if cull not in ("auto", True, False):
            raise ValueError(f"cull_back_faces must be 'auto', True or False, got {cull!r}")
        # (material kind, first face, face count, closed) of each draw: see set_mesh for the order
        materials = self._features(mode)[4][1] == 1
        values, textures = self._frame_uniforms(cam, light_dir, background)
        detail_bound = False
        for unit, tex in textures.items():
            tex.use(unit)
        for kind, first, count, closed in self._groups:
            prog, vao = self._vertex_array(mode, kind if materials else 0)
            self._apply_uniforms(prog, values)
            if not detail_bound and prog.get("u_detail", None) is not None:
                self._detail_texture().use(4)
                detail_bound = True
            culled = closed if cull == "auto" else bool(cull)
            (self.ctx.enable if culled else self.ctx.disable)(moderngl.CULL_FACE)
            lash = materials and kind == 3
            if lash:   # sparse strands: blended over what is behind, no depth written
                self.ctx.enable(moderngl.BLEND)
                self.ctx.blend_func = moderngl.SRC_ALPHA, moderngl.ONE_MINUS_SRC_ALPHA
                framebuffer.depth_mask = False
            vao.render(moderngl.TRIANGLES, vertices=3 * count, first=3 * first)
            if lash:
                self.ctx.disable(moderngl.BLEND)
                framebuffer.depth_mask = True
        self.ctx.disable(moderngl.CULL_FACE)
        self.last_camera = cam
        return cam

    def _release_framebuffers(self):
        """Release the offscreen framebuffers and their attachments (textures, renderbuffers)."""
        self._submitted = None       # a submitted frame goes with its framebuffer
        for obj in (self._fbo, self._resolve_fbo):
            if obj is not None:
                for att in list(obj.color_attachments) + [obj.depth_attachment]:
                    if att is not None:
                        att.release()
                obj.release()

    def _offscreen(self):
        if self._fbo is not None and self._fbo_key == (self.width, self.height, self.samples):
            return
        self._fbo_key = (self.width, self.height, self.samples)
        self._release_framebuffers()
        size = (self.width, self.height)
        samples = self.samples if self.samples > 1 and self.ctx.max_samples >= self.samples else 0
        self._fbo = self.ctx.framebuffer(color_attachments=[self.ctx.renderbuffer(size, 4, samples=samples)],
                                         depth_attachment=self.ctx.depth_renderbuffer(size, samples=samples))
        self._resolve_fbo = None
        if samples:
            self._resolve_fbo = self.ctx.framebuffer(color_attachments=[self.ctx.renderbuffer(size, 4)])

    def set_quality(self, quality=None):
        """Use a quality preset (:mod:`animator.render.quality`): name, :class:`~animator.render.quality.Quality` or None (default).

        Sets :attr:`quality`.  The preset's ``view_scale`` and ``samples`` are for interactive
        views (:class:`animator.ui.head_view.HeadView` applies them); :meth:`render` keeps the
        size and ``samples`` it was given.
        """
        from animator.render.quality import quality_preset
        q = quality_preset(quality)
        self.quality = q
        return q

    @_gl
    def gl_info(self) -> dict:
        """``GL_RENDERER``, ``GL_VERSION`` and ``GL_VENDOR`` of the context (e.g. ``llvmpipe``)."""
        info = self.ctx.info
        return {k: info.get(k, "") for k in ("GL_RENDERER", "GL_VERSION", "GL_VENDOR")}

    @_gl
    def render(self, mode: str | None = None, yaw: float = 0.0, pitch: float = 0.0, roll: float = 0.0,
               zoom: float = 1.0, light_dir=None, background=None, readback: bool = True):
        """Render offscreen and read the image back.

        Parameters
        ----------
        mode : {"skin", "lambert"}, optional
            Defaults to :attr:`mode`.
        yaw, pitch, roll : float
            Head rotation in degrees about the framing centre.
        zoom : float
            > 1 brings the camera closer.
        light_dir : (3,) array_like, optional
            World direction towards the light; defaults to :attr:`light_dir`.
        background : (3,) sRGB in [0, 1], optional
        readback : bool
            False: only draw and wait for the GPU (:func:`gl_finish_releasing_gil`), return None.

        Returns
        -------
        numpy.ndarray, (height, width, 3) uint8 RGB, row 0 at the top (None without readback).
        """
        if not readback:
            self._offscreen()
            self.render_to(self._fbo, (0, 0, self.width, self.height), mode, yaw, pitch, roll, zoom,
                           light_dir, background)
            gl_finish_releasing_gil(self.ctx)
            return None
        self.submit(mode, yaw, pitch, roll, zoom, light_dir, background)
        return self.fetch()

    def render_layer(self, **kwargs):
        """The head as a layer to composite: ``(colour, coverage)``.

        Two renders, over black and over white: where they differ the background shows through
        (anti-aliased edges, the faded neck, :attr:`neck_fade`), so the coverage is exact where a
        key colour would leave a fringe of mixed pixels. Put the layer over an image with
        :func:`over_background`.

        Parameters
        ----------
        **kwargs
            Pose, light and ``mode``, as for :meth:`render` (``background`` is not allowed).

        Returns
        -------
        colour : (height, width, 3) float32
            The render over black (premultiplied by the coverage), 0-255.
        coverage : (height, width, 1) float32
            How much of each pixel the head covers, in [0, 1].
        """
        if "background" in kwargs:
            raise ValueError("render_layer renders over black and white itself; composite with over_background")
        black = self.render(background=(0, 0, 0), **kwargs).astype(np.float32)
        white = self.render(background=(1, 1, 1), **kwargs).astype(np.float32)
        coverage = 1.0 - np.clip((white - black).mean(axis=2, keepdims=True) / 255.0, 0.0, 1.0)
        return black, coverage

    @_gl
    def submit(self, mode: str | None = None, yaw: float = 0.0, pitch: float = 0.0, roll: float = 0.0,
               zoom: float = 1.0, light_dir=None, background=None) -> CameraMatrices:
        """Draw a frame offscreen and start the GPU on it without waiting for it.

        :meth:`fetch` reads the image back (waiting only if it is not finished yet); in between
        the caller's thread is free, and a software rasteriser draws on its own threads
        meanwhile.  :meth:`render` is ``submit`` followed by ``fetch``.  Arguments as for
        :meth:`render`.

        Returns
        -------
        CameraMatrices of the frame.
        """
        self._offscreen()
        cam = self.render_to(self._fbo, (0, 0, self.width, self.height), mode, yaw, pitch, roll, zoom,
                             light_dir, background)
        src = self._fbo
        if self._resolve_fbo is not None:
            self.ctx.copy_framebuffer(self._resolve_fbo, self._fbo)
            src = self._resolve_fbo
        gl_flush(self.ctx)
        self._submitted = (src, self.width, self.height)
        return cam

    @_gl
    def fetch(self):
        """The image of the last :meth:`submit`, or None when there is none (or it was already fetched).

        Returns
        -------
        numpy.ndarray, (height, width, 3) uint8 RGB, row 0 at the top, at the size it was drawn.
        """
        if self._submitted is None:
            return None
        src, w, h = self._submitted
        self._submitted = None
        gl_finish_releasing_gil(self.ctx)
        raw = src.read(components=3, alignment=1)
        img = np.frombuffer(raw, dtype=np.uint8).reshape(h, w, 3)
        return np.ascontiguousarray(img[::-1])

    @_gl
    def render_side_by_side(self, label: bool = True, **kwargs) -> np.ndarray:
        """The paper's Fig. 8 comparison: pre-integrated skin (left) | Lambert + Phong (right).

        Parameters
        ----------
        label : bool
            Write the shading names into the images.
        **kwargs
            Pose, light and background, as for :meth:`render` (``mode`` is not allowed).

        Returns
        -------
        numpy.ndarray, (height, 2 * width, 3) uint8
        """
        kwargs.pop("mode", None)
        skin = self.render(mode="skin", **kwargs)
        lambert = self.render(mode="lambert", **kwargs)
        if label:
            import cv2
            scale = max(self.height / 480.0, 0.4) * 0.7
            for img, text in ((skin, "pre-integrated skin"), (lambert, "Lambert + Phong")):
                cv2.putText(img, text, (10, int(30 * scale / 0.7)), cv2.FONT_HERSHEY_SIMPLEX, scale,
                            (235, 235, 235), max(1, int(round(2 * scale))), cv2.LINE_AA)
        return np.concatenate([skin, lambert], axis=1)

    def release(self):
        """Free the GL objects (and the context when this renderer created it)."""
        if self._manage_current and not self._gl_depth:
            _release_qt_context()
            with self.ctx:
                self._release_objects()
        else:
            self._release_objects()
        if self._owns_ctx:
            self.ctx.release()

    def _release_mesh(self):
        """Release the mesh buffers and the vertex arrays that bind them."""
        for obj in list(self._vaos.values()) + [self._vbo, self._uvbo, self._ibo]:
            if obj is not None:
                obj.release()
        if getattr(self, "_shadow_vao", None) is not None:
            self._shadow_vao.release()
        self._shadow_vao = None
        self._vaos = {}
        self._vbo = self._uvbo = self._ibo = None

    def _release_objects(self):
        self._release_mesh()
        for obj in [self._diffuse_tex, self._beckmann_tex, self._albedo_tex, self._shadow_fbo, self._shadow_tex,
                    self._shadow_prog, self._detail_tex, self._normal_tex, self._rough_tex] + list(self._programs.values()):
            if obj is not None:
                obj.release()
        self._programs = {}
        self._release_framebuffers()
        self._fbo = self._resolve_fbo = None
