"""Head rotations: the one yaw/pitch/roll convention of the renderer, the camera model and the solvers.

Axes are the head's (and, for a frontal head, the camera's): right-handed, **+x to the image
right** (the subject's left), **+y up**, **+z out of the face towards the camera**. All three angles
are right-handed rotations (counter-clockwise when the axis points at the viewer), composed as

    R = Rz(roll) @ Rx(pitch) @ Ry(yaw)        (applied to column vectors: R @ p)

so, in the image (y down):

* ``yaw > 0`` turns the nose (+z) towards +x: **to the image right** (the subject looks to
  their left);
* ``pitch > 0`` turns the nose towards -y: **down** in the image (the head nods forward);
* ``roll > 0`` turns the face **counter-clockwise** on screen.

:func:`animator.render.renderer.camera_matrices` (the GPU's model matrix) and
:func:`animator.solve.projection.project` (numpy pinhole) both call :func:`rotation_matrix`, so the
same angles give the same pixels in both. The in-plane 2-D roll of a face box is a different
idea and lives in :func:`aam.detection.rotation_matrix`.
"""

import numpy as np


def rotation_matrix(yaw=0.0, pitch=0.0, roll=0.0, degrees=True):
    """The head rotation ``R = Rz(roll) @ Rx(pitch) @ Ry(yaw)`` (applied as ``R @ p``).

    Parameters
    ----------
    yaw, pitch, roll : float
        Angles; see the module docstring for their signs.
    degrees : bool
        Angles in degrees (default) or radians.

    Returns
    -------
    (3, 3) float64
        A proper rotation (orthonormal, determinant +1).

    Examples
    --------
    >>> nose = np.array([0.0, 0.0, 1.0])
    >>> np.round(rotation_matrix(yaw=90) @ nose, 12)       # to the image right (+x)
    array([1., 0., 0.])
    >>> np.round(rotation_matrix(pitch=90) @ nose, 12)     # down (-y)
    array([ 0., -1.,  0.])
    """
    if degrees:
        yaw, pitch, roll = np.radians([yaw, pitch, roll])
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    Ry = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])    # +z -> +x for yaw > 0
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]])    # +z -> -y for pitch > 0
    Rz = np.array([[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]])    # +x -> +y for roll > 0
    return Rz @ Rx @ Ry


def angles_from_rotation(R):
    """Inverse of :func:`rotation_matrix`: ``(yaw, pitch, roll)`` in degrees.

    Parameters
    ----------
    R : (3, 3) array_like
        A rotation; pitch is taken in [-90, 90] degrees.
    """
    R = np.asarray(R, dtype=np.float64)
    # R = Rz Rx Ry: its last row is (-cos(p) sin(y), sin(p), cos(p) cos(y))
    pitch = np.arcsin(np.clip(R[2, 1], -1.0, 1.0))
    yaw = np.arctan2(-R[2, 0], R[2, 2])
    roll = np.arctan2(-R[0, 1], R[1, 1])
    return tuple(float(np.degrees(a)) for a in (yaw, pitch, roll))


def axis_angle_matrix(w):
    """Rotation matrices ``exp([w]x)`` of rotation vectors (Rodrigues' formula).

    Parameters
    ----------
    w : (3,) or (K, 3) array_like
        Axis times angle in radians (right-handed).

    Returns
    -------
    (3, 3) or (K, 3, 3) float64
    """
    w = np.asarray(w, dtype=np.float64)
    single = w.ndim == 1
    w = w.reshape(-1, 3)
    th = np.linalg.norm(w, axis=1)
    k = w / np.maximum(th, 1e-300)[:, None]
    Kx = np.zeros((len(w), 3, 3))
    Kx[:, 0, 1], Kx[:, 0, 2], Kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    Kx[:, 1, 0], Kx[:, 2, 0], Kx[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    s, c = np.sin(th)[:, None, None], (1 - np.cos(th))[:, None, None]
    R = np.eye(3) + s * Kx + c * (Kx @ Kx)
    return R[0] if single else R
