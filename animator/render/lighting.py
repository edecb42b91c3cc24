"""Light for the head renderer: SH ambient, the key light's shadow-map camera.

* :func:`sh_irradiance` projects an environment (a function of direction) onto the 9 real
  spherical harmonics up to order 2 and convolves it with the clamped cosine (Ramamoorthi &
  Hanrahan 2001), giving the coefficients ``skin.frag``'s ``ambient_light`` evaluates: the
  ambient *radiance* a white Lambertian surface with normal ``n`` reflects.
* :func:`studio_environment` is the default environment: a soft sky above, a darker warm floor
  below and a little fill from the camera side.
* :func:`light_view_projection` is the orthographic world -> clip matrix of the shadow map for
  a directional light, fitted to the head's bounding sphere.
"""

from __future__ import annotations

import math

import numpy as np

#: real SH basis constants, in the order the shader uses: 1, y, z, x, xy, yz, 3z^2 - 1, xz, x^2 - y^2
_SH_C = np.array([0.282095, 0.488603, 0.488603, 0.488603, 1.092548, 1.092548, 0.315392, 1.092548, 0.546274])
#: clamped-cosine convolution per band (A0 = pi, A1 = 2 pi / 3, A2 = pi / 4)
_SH_A = np.array([math.pi] + [2 * math.pi / 3] * 3 + [math.pi / 4] * 5)


def _sh_basis_polys(d):
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    return np.stack([np.ones_like(x), y, z, x, x * y, y * z, 3 * z * z - 1, x * z, x * x - y * y], axis=1)


def sphere_directions(n=4096, seed=0):
    """``n`` unit vectors spread evenly over the sphere (a Fibonacci lattice)."""
    k = np.arange(n) + 0.5
    phi = math.pi * (3.0 - math.sqrt(5.0)) * k
    y = 1.0 - 2.0 * k / n
    r = np.sqrt(np.maximum(1.0 - y * y, 0.0))
    return np.stack([r * np.cos(phi), y, r * np.sin(phi)], axis=1)


def sh_irradiance(environment, n=4096):
    """9 RGB coefficients (9, 3) of the cosine-convolved environment, as ``skin.frag`` uses them.

    Parameters
    ----------
    environment : callable
        ``environment(dirs (N, 3)) -> (N, 3)`` linear radiance arriving from each world direction.
    n : int
        Integration directions.

    Returns
    -------
    numpy.ndarray (9, 3)
        ``c`` such that ``sum_i c_i P_i(n)`` (``P`` the shader's polynomials) is the reflected
        radiance of a white Lambertian surface, i.e. irradiance / pi.
    """
    d = sphere_directions(n)
    radiance = np.asarray(environment(d), dtype=np.float64).reshape(n, 3)
    Y = _sh_basis_polys(d) * _SH_C                       # (n, 9) orthonormal basis values
    L = Y.T @ radiance * (4.0 * math.pi / n)              # projection
    return (_SH_A / math.pi * _SH_C)[:, None] * L


def evaluate_sh(coeffs, normals):
    """The shader's ``ambient_light``: (N, 3) from (9, 3) coefficients and unit normals (N, 3)."""
    return np.maximum(_sh_basis_polys(np.asarray(normals, dtype=np.float64).reshape(-1, 3)) @ coeffs, 0.0)


def studio_environment(sky=(0.55, 0.60, 0.72), floor=(0.175, 0.15, 0.125), fill=(0.275, 0.25, 0.21)):
    """A default environment: sky above, floor below, a soft fill from the viewer's side (+z).

    Its brightness sets the lighting ratio: with the renderer's default key light (1.25) the lit
    side of the face is about three times as bright as the side in shadow ((key + fill) : fill
    of about 3 : 1, a usual portrait ratio).  An environment 2.5 times darker (the first
    default) gave 5-6 : 1, a dramatic low-key light under which a side key left half the face
    too dark to read: dlib's face detector missed 7 of 80 ``benchmarks.realism`` renders with
    it and 1 of 80 with this one (same scenes).
    """
    sky, floor, fill = (np.asarray(c, dtype=np.float64) for c in (sky, floor, fill))

    def env(d):
        up = 0.5 + 0.5 * d[:, 1:2]
        front = np.maximum(d[:, 2:3], 0.0) ** 2
        return floor + (sky - floor) * up ** 1.5 + fill * front
    return env


def low_key_environment():
    """The first default environment, 2.5 times darker than :func:`studio_environment`.

    A lighting ratio of about 5-6 : 1: too dark on the shadow side for everyday viewing, but
    where the pre-integrated skin's red scattering across the terminator shows most, so the
    paper's Fig. 8 comparison (pre-integrated skin against Lambert + Phong) is lit with it.
    """
    return studio_environment(sky=(0.22, 0.24, 0.29), floor=(0.07, 0.06, 0.05), fill=(0.11, 0.10, 0.085))


def light_view_projection(light_dir, center, radius):
    """Orthographic world -> clip matrix (4, 4) of a directional light's shadow map.

    Parameters
    ----------
    light_dir : (3,) world direction *towards* the light
    center : (3,) centre of the bounding sphere to cover
    radius : float
    """
    L = np.asarray(light_dir, dtype=np.float64)
    L = L / max(np.linalg.norm(L), 1e-12)
    c = np.asarray(center, dtype=np.float64)
    up = np.array([0.0, 1.0, 0.0]) if abs(L[1]) < 0.95 else np.array([0.0, 0.0, 1.0])
    f = -L                                              # the light looks along -L
    s = np.cross(f, up)
    s /= np.linalg.norm(s)
    u = np.cross(s, f)
    eye = c + L * 2.0 * radius
    view = np.eye(4)
    view[0, :3], view[1, :3], view[2, :3] = s, u, -f
    view[:3, 3] = -view[:3, :3] @ eye
    near, far = 0.5 * radius, 3.5 * radius
    proj = np.eye(4)
    proj[0, 0] = proj[1, 1] = 1.0 / radius
    proj[2, 2] = -2.0 / (far - near)
    proj[2, 3] = -(far + near) / (far - near)
    return proj @ view
