"""A labelling project's expression database (no Qt): trained from its verified, tagged images.

The Label tab tags an image with one of the seven basic actions (paper §3.1); this module turns
the project's verified images that carry a tag into the performer's
:class:`animator.solve.expression_db.ExpressionDatabase` (paper §3.3) and stores it beside the
project's model: ``<project>/model.aam`` -> ``<project>/model.expressions.json``
(:func:`animator.solve.project_db.database_path_for_model`), or beside any exported ``.aam``.
The Train tab (:mod:`labeler.ui_expressions`), the benchmarks and scripts call the same function.

Examples
--------
>>> db = train_project_database(project)                      # doctest: +SKIP
>>> path = save_project_database(project, db)                 # doctest: +SKIP
"""

from __future__ import annotations

import os

from animator.rig.actions import ACTIONS
from animator.solve.project_db import (MissingActionsError, database_from_tagged,  # noqa: F401 (re-export)
                                       database_path_for_model)

#: the model file name of a project (the Train tab's default export name)
PROJECT_MODEL_NAME = "model.aam"


def project_model_path(project):
    """``<project folder>/model.aam``: the project's own model file (it may not exist yet)."""
    return os.path.join(project.folder, PROJECT_MODEL_NAME)


def project_database_path(project, model_path=None):
    """Where the project's expression database is stored: beside ``model_path`` (default the project's model)."""
    return database_path_for_model(model_path if model_path is not None else project_model_path(project))


def tag_counts(project):
    """``{action_id: verified, fully labelled images tagged with it}`` over the seven actions."""
    counts = {a: 0 for a in ACTIONS}
    for _, _, a in project.tagged_items():
        counts[a] += 1
    return counts


def train_project_database(project, min_per_action=1):
    """The performer's expression database from ``project``'s verified, tagged images.

    Parameters
    ----------
    project : labeler.project.Project
    min_per_action : int
        Tagged images each basic action needs (at least one).

    Returns
    -------
    ExpressionDatabase
        Mean GPA-aligned shape per action, its template the project's, ``counts`` the images used.

    Raises
    ------
    MissingActionsError
        Some action has too few verified tagged images; the message names each with its count
        and the project folder. Nothing in the project is changed.
    """
    items = project.tagged_items()
    try:
        return database_from_tagged([(s, a) for _, s, a in items], template=project.template.name,
                                    min_per_action=min_per_action,
                                    source=f"project {os.path.basename(project.folder)}: {len(items)} tagged images")
    except MissingActionsError as e:
        raise MissingActionsError(f"{project.folder}: {e}. Tag verified images with these actions in the "
                                  "Label tab, then train again.", e.missing, e.counts) from None


def save_project_database(project, db, model_path=None):
    """Write ``db`` atomically beside the project's model (or ``model_path``); returns the path.

    Raises
    ------
    labeler.project.ProjectReadOnlyError
        The project was opened read-only.
    labeler.project.ProjectSaveError
        The file cannot be written (the message names it and the cause; the previous file stays).
    """
    from labeler.project import ProjectReadOnlyError, save_error

    path = project_database_path(project, model_path)
    if getattr(project, "read_only", False) and model_path is None:
        raise ProjectReadOnlyError(f"{path}: not saved: the project is {project.read_only_reason}")
    try:
        db.save(path)
    except OSError as e:
        raise save_error(path, e) from None
    return path
