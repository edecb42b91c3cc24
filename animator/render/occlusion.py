"""Per-vertex ambient occlusion of a mesh, from depth maps rendered along many directions.

:func:`vertex_occlusion` renders the mesh's depth orthographically from ``n_directions``
directions spread over the sphere (the shadow-map shaders, on a headless context), and for each
vertex counts the directions from which it is visible, weighted by the cosine to its normal:
``1`` for a vertex open to the whole hemisphere above it, near ``0`` deep in a nostril or the
mouth.  The renderer multiplies the ambient light by it (eye sockets, nostrils, the corners of
the mouth and the teeth behind the lips darken as they do under diffuse light).

It is computed once for the neutral mesh (the expressions move the vertices a few millimetres)
and cached under the user cache (``materials/``) by the mesh's bytes.
"""

from __future__ import annotations

import hashlib
import os

import numpy as np

_VERSION = 1


def _compute(vertices, faces, normals, n_directions, size, ctx):
    import moderngl

    from animator.render.lighting import light_view_projection, sphere_directions
    from animator.render.renderer import create_headless_context
    from shaders import load_shader

    own = ctx is None
    if own:
        ctx = create_headless_context(detach=False)
    try:
        prog = ctx.program(vertex_shader=load_shader("shadow.vert"), fragment_shader=load_shader("shadow.frag"))
        vbo = ctx.buffer(np.ascontiguousarray(vertices, dtype="f4").tobytes())
        ibo = ctx.buffer(np.ascontiguousarray(faces, dtype="u4").tobytes())
        vao = ctx.vertex_array(prog, [(vbo, "3f", "in_position")], index_buffer=ibo, index_element_size=4)
        depth = ctx.depth_texture((size, size))
        fbo = ctx.framebuffer(depth_attachment=depth)
        lo, hi = vertices.min(axis=0), vertices.max(axis=0)
        centre, radius = (lo + hi) / 2, float(np.linalg.norm(hi - lo)) / 2
        hom = np.c_[vertices, np.ones(len(vertices))]
        texel = 2.0 * radius / size
        seen = np.zeros(len(vertices))
        weight = np.zeros(len(vertices))
        for d in sphere_directions(n_directions):
            cos = normals @ d
            facing = cos > 0.0
            if not facing.any():
                continue
            vp = light_view_projection(d, centre, radius)
            prog["u_light_mvp"].write(np.ascontiguousarray(vp.T, dtype="f4").tobytes())
            fbo.use()
            fbo.viewport = (0, 0, size, size)
            fbo.clear(depth=1.0)
            ctx.enable(moderngl.DEPTH_TEST)
            vao.render(moderngl.TRIANGLES)
            zmap = np.frombuffer(depth.read(), dtype="f4").reshape(size, size)
            # look up a little off the surface, along the normal, so a vertex does not hide itself
            off = np.c_[vertices + normals * 1.5 * texel, np.ones(len(vertices))] @ vp.T
            ndc = off[:, :3] / off[:, 3:]
            px = np.clip(((ndc[:, 0] + 1) * 0.5 * size).astype(int), 0, size - 1)
            py = np.clip(((ndc[:, 1] + 1) * 0.5 * size).astype(int), 0, size - 1)
            z = (ndc[:, 2] + 1) * 0.5
            visible = z <= zmap[py, px] + 1.0 / size
            seen += np.where(facing, cos * visible, 0.0)
            weight += np.where(facing, cos, 0.0)
        del hom
        for obj in (vao, fbo, depth, ibo, vbo, prog):
            obj.release()
    finally:
        if own:
            ctx.release()
    return np.clip(seen / np.maximum(weight, 1e-9), 0.0, 1.0)


def vertex_occlusion(vertices, faces, normals, n_directions=64, size=256, ctx=None, cache=True):
    """Ambient visibility per vertex in [0, 1] (see the module docstring).

    Parameters
    ----------
    vertices : (V, 3) array_like
    faces : (F, 3) int array_like
    normals : (V, 3) array_like
        Unit vertex normals.
    n_directions : int
        Depth maps rendered (directions over the whole sphere).
    size : int
        Their resolution.
    ctx : moderngl.Context, optional
        A current context to use; a headless one is made (and released) otherwise.
    cache : bool
        Keep the result in the user cache.

    Returns
    -------
    numpy.ndarray (V,) float64
    """
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    n = np.asarray(normals, dtype=np.float64)
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    path = None
    if cache:
        from animator.cache import user_cache_dir
        key = hashlib.sha256(v.tobytes() + f.tobytes() + f"{_VERSION}-{n_directions}-{size}".encode()).hexdigest()[:16]
        path = os.path.join(user_cache_dir("materials"), f"occlusion-{key}.npy")
        if os.path.exists(path):
            try:
                ao = np.load(path, allow_pickle=False)
                if ao.shape == (len(v),):
                    return ao
            except (OSError, ValueError):
                pass  # recomputed below
    ao = _compute(v, f, n, int(n_directions), int(size), ctx)
    if path is not None:
        tmp = path + ".part.npy"
        np.save(tmp, ao)
        os.replace(tmp, path)
    return ao
