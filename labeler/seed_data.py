"""Seed data: labelled folders a project's model also learns from, so assistance is good from image 1.

A new project knows nothing of faces until its first verified images: the first placements are
the detector + mean shape, and a model trained on 30 images still needs about a third of the
points dragged on in-the-wild photos. A lab rarely starts from nothing: it has earlier labelled
sets, or a public one in the same markup (300-W's LFPW/HELEN for the 68 iBUG points). A project
names such folders as its *seed data* (``project.json`` ``settings["seed_data"]``); the project
model is then trained on the seed faces plus the project's verified ones, from the first image
on, and keeps learning as the project grows. The seed folders are read, never written.

Functions here do no Qt; :class:`labeler.project.Project` stores the setting and the Label tab and
``benchmarks.labelling_effort`` train with :func:`load_seed_items`.
"""

import os

from aam.dataset import find_labelled_images
from aam.errors import ModelError, ProjectError, WorkbenchError

#: the key in a project's settings
SETTING = "seed_data"


def check_seed_folder(folder, template):
    """The labelled faces of ``folder`` that fit ``template`` (listed, not read), or a ProjectError.

    Parameters
    ----------
    folder : str
        Images with same-stem ``.pts``/``.asf`` annotations (group photos: ``name_1.pts`` ...).
    template : aam.templates.Template

    Returns
    -------
    list of aam.dataset.LabelledImage

    Raises
    ------
    ProjectError
        Not a folder, no annotated image in it, or its first annotation does not have the
        template's point count (the message names the folder).
    """
    try:
        items = find_labelled_images(folder)
    except ModelError as e:
        raise ProjectError(f"seed data {folder}: {e}") from None
    try:  # another markup (e.g. 58 IMM points for a 68-point project) shows in the first file
        items[0].load_shape(template.n_points)
    except WorkbenchError as e:
        raise ProjectError(f"seed data {folder}: its annotations do not fit the project's "
                           f"{template.n_points}-point template ({e})") from None
    return items


def load_seed_items(folders, template, log=None):
    """Read the annotations of every face of the seed ``folders``.

    A file that cannot be read, or whose point count is not the template's, is reported through
    ``log`` and left out: one bad file in a large public set must not stop the project's
    training. Images are not read here (training streams them from their paths).

    Parameters
    ----------
    folders : sequence of str
    template : aam.templates.Template
    log : callable, optional
        ``log(message)`` for each file left out.

    Returns
    -------
    (list of str, list of (N, 2) ndarray)
        Image paths and their shapes (0-based pixels), in folder then file order.

    Raises
    ------
    ProjectError
        A folder is missing or holds no annotated image.
    """
    paths, shapes = [], []
    for folder in folders:
        for item in check_seed_folder(folder, template):
            try:
                shape = item.load_shape(template.n_points)
            except WorkbenchError as e:
                if log is not None:
                    log(f"seed data: {item.annotation_path} left out ({e})")
                continue
            paths.append(item.image_path)
            shapes.append(shape)
    return paths, shapes


def seed_folders(project):
    """The seed folders of ``project`` (absolute paths; relative ones are relative to the project folder)."""
    return [os.path.normpath(os.path.join(project.folder, f)) for f in project.settings.get(SETTING, [])]


def set_seed_folders(project, folders):
    """Make ``folders`` the seed data of ``project`` and save its manifest (atomically).

    Each folder is checked first (it exists and holds annotated images); folders inside the
    project are stored relative to it so the project can move.

    Raises
    ------
    ProjectError
        A folder is not usable (nothing is changed then), or the project is read-only.
    """
    stored = []
    for f in folders:
        full = os.path.abspath(os.fspath(f))
        check_seed_folder(full, project.template)
        inside = os.path.commonpath([full, project.folder]) == project.folder
        stored.append(os.path.relpath(full, project.folder) if inside else full)
    old = project.settings.get(SETTING)
    project.settings[SETTING] = stored
    try:
        project.save_manifest()
    except WorkbenchError:
        if old is None:
            project.settings.pop(SETTING, None)
        else:
            project.settings[SETTING] = old
        raise
