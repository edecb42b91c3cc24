"""Head pose and camera: rotate a head by yaw/pitch/roll, place it in front of a camera, project.

Head coordinates are right-handed with +y up, +z out of the face and +x toward the subject's left
(:mod:`animator.rig.head`). The camera sits at the origin looking down -z (the OpenGL convention); the
image has x to the right and **y down**, in pixels, origin at the top-left corner, like every
shape in the workbench.

Angle conventions (degrees) are :mod:`animator.rig.rotation`'s, shared with the renderer:
``yaw > 0`` turns the nose toward the image's right (the subject looks to their left);
``pitch > 0`` tips the nose down; ``roll > 0`` turns the face counter-clockwise as the camera
sees it. :class:`Camera` is the one pinhole model: the renderer derives its OpenGL projection
from one (:func:`animator.render.renderer.gl_projection`).
"""

from dataclasses import dataclass, field

import numpy as np

from animator.rig.rotation import angles_from_rotation, rotation_matrix  # noqa: F401  (re-exported)


@dataclass
class Camera:
    """A pinhole camera at the origin looking down -z.

    Attributes
    ----------
    width, height : int
        Image size in pixels; the principal point is the image centre unless ``principal`` is set.
    focal : float
        Focal length in pixels (a 640-px webcam with a 60 degree field of view has about 550).
    perspective : bool
        Full perspective; ``False`` gives weak perspective (one depth for the whole head, the depth
        of the head's origin).
    principal : tuple or None
    """

    width: int = 640
    height: int = 480
    focal: float = 800.0
    perspective: bool = True
    principal: tuple = None

    @property
    def centre(self):
        """Principal point ``(cx, cy)`` in pixels (0-based, so the image centre is (W-1)/2)."""
        if self.principal is not None:
            return tuple(map(float, self.principal))
        return ((self.width - 1) / 2.0, (self.height - 1) / 2.0)

    def matrix(self):
        """OpenCV-style 3x3 intrinsic matrix (for ``cv2.solvePnP`` with y-down pixels)."""
        cx, cy = self.centre
        return np.array([[self.focal, 0, cx], [0, self.focal, cy], [0, 0, 1.0]])


@dataclass
class Pose:
    """Where the head is: rotation angles (degrees) and the head origin in camera coordinates.

    ``translation`` is in head units; the default puts the head 60 units (cm) in front of the
    camera on its axis.
    """

    yaw: float = 0.0
    pitch: float = 0.0
    roll: float = 0.0
    translation: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -60.0]))

    @property
    def rotation(self):
        """The 3x3 rotation of :func:`animator.rig.rotation.rotation_matrix`."""
        return rotation_matrix(self.yaw, self.pitch, self.roll)


def to_camera(points, pose):
    """Head-coordinate points ``(..., 3)`` to camera coordinates ``R @ p + t``."""
    p = np.asarray(points, dtype=np.float64)
    return p @ pose.rotation.T + np.asarray(pose.translation, dtype=np.float64)


def project(points, pose, camera):
    """Project head-coordinate points to pixels.

    Parameters
    ----------
    points : (..., 3) array
    pose : Pose
    camera : Camera

    Returns
    -------
    (..., 2) float64
        ``(x, y)`` pixels, y down.

    Raises
    ------
    ValueError
        A point is at or behind the camera (perspective only).
    """
    pc = to_camera(points, pose)
    if camera.perspective:
        depth = -pc[..., 2]
        if np.any(depth <= 1e-9):
            raise ValueError("a point lies at or behind the camera; move the head further away (pose.translation z < 0)")
    else:
        depth = -float(np.asarray(pose.translation, dtype=np.float64)[2])
        if depth <= 1e-9:
            raise ValueError("the head origin lies at or behind the camera")
    cx, cy = camera.centre
    out = np.empty(pc.shape[:-1] + (2,))
    out[..., 0] = cx + camera.focal * pc[..., 0] / depth
    out[..., 1] = cy - camera.focal * pc[..., 1] / depth  # image y points down
    return out


def landmarks_2d(head, weights=None, pose=None, camera=None):
    """The head's 68 landmark vertices, blended with ``weights``, projected to ``(68, 2)`` pixels.

    Parameters
    ----------
    head : animator.rig.head.HeadMesh
        Must have ``landmarks``.
    weights : array_like, optional
        6 action weights (or 7 with 'normal' first); neutral when omitted.
    pose : Pose, optional
        Defaults to a frontal head 60 cm away.
    camera : Camera, optional
        Defaults to ``Camera()`` (640x480, focal 800 px).
    """
    pose = pose or Pose()
    camera = camera or Camera()
    return project(head.landmark_points(weights), pose, camera)


def distance_for_face_size(head, size_px, focal):
    """Camera distance (head units) at which the eye-to-chin height of the head is ``size_px``.

    Eye-to-chin is the vertical distance from the mean of the eye landmarks (36-47) to the chin
    (landmark 8), measured on the neutral frontal head.
    """
    p = head.landmark_points()
    h = abs(p[36:48, 1].mean() - p[8, 1])
    z_face = p[:, 2].mean()  # the face is in front of the origin; its depth sets its image size
    return focal * h / float(size_px) + z_face
