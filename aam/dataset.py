"""Labelled image folders: pair every image with its ``.pts``/``.asf`` annotation.

:func:`find_labelled_images` only lists pairs (cheap); :func:`load_labelled` reads them. Training
and evaluation stream images one at a time so memory stays bounded. An image with several
annotated faces (a group photo, 300-W convention ``name_1.pts``, ``name_2.pts``) gives one item
per face.
"""

import os
from dataclasses import dataclass

import numpy as np

from .errors import ImageLoadError, LandmarkFileError, ModelError, file_error
from .imageio import is_image_file, load_image
from .landmarks import read_asf, read_pts
from .templates import template_for_point_count


@dataclass
class LabelledImage:
    """An image file and one annotation file of it (not yet read).

    Attributes
    ----------
    image_path, annotation_path : str
    face : int
        Which face of the image the annotation is (1-based; 1 for a single-face image).
    n_faces : int
        How many annotated faces the image has.
    """

    image_path: str
    annotation_path: str
    face: int = 1
    n_faces: int = 1

    def load(self, n_points=None):
        """Read ``(image RGB uint8, shape (N, 2) 0-based)``."""
        image = load_image(self.image_path)
        return image, self.load_shape(n_points, image.shape[1], image.shape[0])

    def load_shape(self, n_points=None, width=None, height=None):
        """Read the shape; ``.asf`` needs the image size (read from the image when not given)."""
        if self.annotation_path.lower().endswith(".asf"):
            asf = read_asf(self.annotation_path, n_points)
            if width is None:
                width, height = _image_size(self.image_path)
            return asf.to_pixels(width, height)
        return read_pts(self.annotation_path, n_points)


def _image_size(path):
    """``(width, height)`` from the image header, or :class:`ImageLoadError` naming the file."""
    from PIL import Image

    from .imageio import DECODERS

    try:
        with Image.open(path, formats=DECODERS) as im:
            return im.size
    except FileNotFoundError:
        raise file_error(ImageLoadError, path, "no such image file") from None
    except Exception as e:  # noqa: BLE001 - any decoder failure on a user's file is that file's problem
        raise file_error(ImageLoadError, path, f"cannot read the image header ({e})") from None


#: the most faces looked for per image (``name_1`` ... ``name_64``), as a labelling project allows
MAX_FACES = 64


def find_labelled_images(folder):
    """List the annotated faces of the images in ``folder``, sorted by image name, faces in order.

    An image ``name.jpg`` with ``name.pts`` (or ``.asf``) is one face; without it, ``name_1.pts``,
    ``name_2.pts`` ... (the 300-W convention for group photos, numbered from 1 without gaps) are
    its faces, one item each. An annotation that belongs to an image of its own stem
    (``name_1.pts`` beside ``name_1.jpg``, as in HELEN) is that image's, never a face of ``name``.

    Raises
    ------
    ModelError
        The folder does not exist or holds no annotated image.
    """
    folder = os.fspath(folder)
    if not os.path.isdir(folder):
        raise ModelError(f"{folder}: not a folder")
    names = sorted(os.listdir(folder))
    stems = {}
    for n in names:
        stem, ext = os.path.splitext(n)
        if ext.lower() in (".pts", ".asf"):
            stems.setdefault(stem, os.path.join(folder, n))
    images = [n for n in names if is_image_file(n)]
    image_stems = {os.path.splitext(n)[0] for n in images}
    out = []
    for n in images:
        stem = os.path.splitext(n)[0]
        path = os.path.join(folder, n)
        if stem in stems:
            out.append(LabelledImage(path, stems[stem]))
            continue
        faces = []
        for k in range(1, MAX_FACES + 1):
            s = f"{stem}_{k}"
            if s not in stems or s in image_stems:
                break
            faces.append(stems[s])
        out.extend(LabelledImage(path, a, face=k, n_faces=len(faces)) for k, a in enumerate(faces, start=1))
    if not out:
        raise ModelError(f"{folder}: no image with a same-named .pts or .asf annotation")
    return out


def guess_template(items):
    """The built-in template matching the first annotation's point count, or raise."""
    try:
        n = len(items[0].load_shape())
    except LandmarkFileError:
        raise
    t = template_for_point_count(n)
    if t is None:
        raise ModelError(f"{items[0].annotation_path}: {n} points match no built-in template; pass a template file")
    return t


def load_labelled(items, n_points=None, gray=False):
    """Read all ``items`` into lists ``(images, shapes)``.

    Parameters
    ----------
    gray : bool
        Return float32 gray images in [0, 1] instead of RGB uint8 (a third of the memory).
    """
    from .imageio import to_gray

    images, shapes = [], []
    for it in items:
        im, s = it.load(n_points)
        images.append(to_gray(im, np.float32) if gray else im)
        shapes.append(s)
    return images, shapes
