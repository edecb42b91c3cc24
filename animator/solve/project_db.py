"""The performer's own expression database: where it lives beside a model and how it drives the head.

The paper (§3.3) builds "the corresponding expression database according to each basic action"
from the performer's labelled expression images. Here that database is an ordinary
:class:`animator.solve.expression_db.ExpressionDatabase` (versioned, validated JSON), stored
**beside the model** it was trained with: ``face.aam`` -> ``face.expressions.json``
(:func:`database_path_for_model`). The ``.aam`` file itself is untouched.

It is made from tagged shapes (:func:`database_from_tagged`: a labelling project's verified,
tagged images, see :func:`labeler.expressions.train_project_database`, or a guided capture,
:class:`animator.live.capture.ExpressionCapture`) and needs at least one example of every basic
action; a missing one raises :class:`MissingActionsError` naming it.

Solving (:func:`performer_solver`): the 2-D :class:`~animator.solve.solver.WeightSolver` on the
performer's database gives the six action weights in
:data:`animator.rig.actions.EXPRESSIVE_ACTIONS` order. Each database delta ``s_i`` is the
performer's *full* action ``i`` (the mean of the images tagged with it), so weight ``b_i = 1``
means "as far as this performer goes", which is the head rig's blendshape ``M_i`` at 1: the
head is driven by ``M0 + sum_i b_i M_i`` with the same ``b`` (the seven normalised weights stay
the basic actions). The mapping is checked, not assumed: the head's blendshapes must be the
same actions in the same order, and the database's point count the model's.

:data:`DB_CHOICES` names the two solving choices the Animate tab, the live dock and the
``animate`` command offer: ``"project"`` (this database) and ``"rig"`` (derived from the head's
rig, :meth:`ExpressionDatabase.from_head`).
"""

from __future__ import annotations

import os

import numpy as np

from aam.errors import ModelError, file_error
from animator.rig.actions import ACTION_LABELS, ACTIONS, EXPRESSIVE_ACTIONS
from animator.solve.expression_db import ExpressionDatabase

#: suffix that replaces ``.aam`` for the model's expression database
DB_SUFFIX = ".expressions.json"

#: the solving choices: the performer's database beside the model, or the head rig's
DB_CHOICES = ("project", "rig")


class MissingActionsError(ModelError):
    """Not every basic action has an example (tagged image or captured frame).

    Attributes
    ----------
    missing : tuple of str
        The action ids without enough examples, in :data:`ACTIONS` order.
    counts : dict
        ``{action_id: examples found}`` for all seven actions.
    """

    def __init__(self, message, missing=(), counts=None):
        super().__init__(message)
        self.missing = tuple(missing)
        self.counts = dict(counts or {})


def database_path_for_model(model_path):
    """Where the expression database of a model file lives: ``face.aam`` -> ``face.expressions.json``.

    Examples
    --------
    >>> database_path_for_model("/p/model.aam")
    '/p/model.expressions.json'
    >>> database_path_for_model("/p/face")
    '/p/face.expressions.json'
    """
    p = os.fspath(model_path)
    stem = p[:-4] if p.lower().endswith(".aam") else p
    return stem + DB_SUFFIX


def load_database_for_model(model_path, model=None):
    """The database stored beside ``model_path``, validated (and checked against ``model``).

    Raises
    ------
    ModelError
        There is none (the message names the expected file), it is malformed, or its point
        count differs from ``model``'s.
    """
    path = database_path_for_model(model_path)
    if not os.path.isfile(path):
        raise file_error(ModelError, path, "no expression database beside the model (train one in the Train "
                                           "tab or capture one in the live dock)")
    db = ExpressionDatabase.load(path)
    if model is not None:
        check_database(db, model, path)
    return db


def check_database(db, model=None, path=None, head=None):
    """Raise :class:`ModelError` (naming ``path``) when ``db`` cannot drive ``model``'s shapes or ``head``.

    The database's point count must be the model's; the head's blendshapes must be the six
    expressive basic actions in the weight order (so ``b_i`` of the database drives ``M_i``).
    """
    if model is not None and db.n_points != model.n_points:
        raise file_error(ModelError, path, f"the expression database has {db.n_points} points, "
                                           f"the model {model.n_points}")
    if model is not None and db.template and getattr(model.template, "name", None) \
            and db.template != model.template.name:
        raise file_error(ModelError, path, f"the expression database is for template {db.template!r}, "
                                           f"the model uses {model.template.name!r}")
    if head is not None and tuple(head.actions) != tuple(EXPRESSIVE_ACTIONS):
        raise ModelError(f"head {head.name!r} has blendshapes {', '.join(head.actions)}; the expression "
                         f"database drives {', '.join(EXPRESSIVE_ACTIONS)}")


def database_from_tagged(tagged, template=None, min_per_action=1, source="tagged shapes"):
    """:meth:`ExpressionDatabase.from_tagged` with a :class:`MissingActionsError` naming what is missing.

    Parameters
    ----------
    tagged : iterable of ((N, 2) array, action id)
    template : str, optional
        Template name stored in the database.
    min_per_action : int
        Examples each of the seven actions needs (at least 1).
    source : str
        Where the shapes came from (stored in the file).

    Raises
    ------
    MissingActionsError
        Some action has fewer than ``min_per_action`` examples; the message lists each with
        its count, in words ("Smile (0)").
    ModelError
        Unknown action ids or inconsistent point counts.
    """
    tagged = [(np.asarray(s, dtype=np.float64), a) for s, a in tagged]
    for _, a in tagged:
        if a not in ACTIONS:
            raise ModelError(f"unknown basic action {a!r}; expected one of {', '.join(ACTIONS)}")
    counts = {a: 0 for a in ACTIONS}
    for _, a in tagged:
        counts[a] += 1
    need = max(1, int(min_per_action))
    missing = [a for a in ACTIONS if counts[a] < need]
    if missing:
        what = ", ".join(f"{ACTION_LABELS[a]} ({counts[a]})" for a in missing)
        raise MissingActionsError(
            f"the expression database needs at least {need} example{'s' if need > 1 else ''} of every basic "
            f"action; too few for: {what}", missing, counts)
    return ExpressionDatabase.from_tagged(tagged, template=template, min_per_action=need, source=source)


def with_neutral(db, shapes):
    """A copy of ``db`` whose neutral is the user's own (one ``(N, 2)`` shape or several, averaged).

    The shapes are similarity-aligned to ``db.s0`` and their mean replaces it; the action deltas
    stay, so the result solves exactly as :meth:`WeightSolver.calibrate_neutral
    <animator.solve.solver.WeightSolver.calibrate_neutral>` on ``db`` does, and can be saved.
    """
    from aam.procrustes import similarity_align

    Y = np.asarray(shapes, dtype=np.float64)
    Y = Y[None] if Y.ndim == 2 else Y
    if Y.ndim != 3 or Y.shape[1:] != (db.n_points, 2) or not np.isfinite(Y).all():
        raise ModelError(f"neutral shapes must be finite ({db.n_points}, 2) arrays, got {np.asarray(shapes).shape}")
    aligned, _ = similarity_align(Y, db.s0[None])
    s0 = aligned.mean(axis=0)
    means = np.concatenate([s0[None], s0[None] + db.deltas])
    return ExpressionDatabase(means, counts=db.counts, source=db.source + " + own neutral", template=db.template)


def performer_solver(db, model=None, head=None, neutral=None, path=None, **solver_kwargs):
    """The :class:`~animator.solve.solver.WeightSolver` that maps ``db`` onto ``head``'s blendshapes.

    Parameters
    ----------
    db : ExpressionDatabase
        The performer's database (or a rig's).
    model : aam.model.AAM, optional
        Checked: same point count (and template name, when both know it).
    head : animator.rig.head.HeadMesh, optional
        Checked: its blendshapes are the six expressive actions in weight order.
    neutral : (N, 2) or (K, N, 2) array, optional
        The user's neutral face (:meth:`WeightSolver.calibrate_neutral`).
    path : str, optional
        Named in error messages.
    **solver_kwargs
        :class:`WeightSolver` settings (``smoothing``, ``gains``, ``clamp`` ...).

    Returns
    -------
    animator.solve.solver.WeightSolver
    """
    from animator.solve.solver import WeightSolver

    check_database(db, model, path, head)
    solver = WeightSolver(db, **solver_kwargs)
    if neutral is not None:
        solver.calibrate_neutral(np.asarray(neutral, dtype=np.float64))
    return solver


def choose_database(choice, model_path=None, head=None, db_path=None, model=None):
    """The database a ``"project"`` / ``"rig"`` choice means, and its file (None for the rig).

    Parameters
    ----------
    choice : {"project", "rig"}
    model_path : str, optional
        ``"project"`` without ``db_path`` reads the database beside this model file.
    head : HeadMesh, optional
        ``"rig"`` derives the database from it (default: the default head).
    db_path : str, optional
        An explicit database file for ``"project"``.
    model : aam.model.AAM, optional
        Checked against the database.

    Returns
    -------
    (ExpressionDatabase, str or None)

    Raises
    ------
    ModelError
        Unknown choice, ``"project"`` with neither a model path nor a database file, or a
        missing/malformed/mismatched database file.
    """
    if choice not in DB_CHOICES:
        raise ModelError(f"unknown expression database choice {choice!r}; use one of {', '.join(DB_CHOICES)}")
    if choice == "rig":
        if head is None:
            from animator.rig.head import default_head
            head = default_head()
        return ExpressionDatabase.from_head(head), None
    if db_path is None:
        if model_path is None:
            raise ModelError("the project expression database is stored beside a saved model: save or load "
                             "the .aam first, or choose a database file")
        db_path = database_path_for_model(model_path)
    if not os.path.isfile(db_path):
        raise file_error(ModelError, db_path, "no expression database here (train one in the Train tab or "
                                              "capture one in the live dock)")
    db = ExpressionDatabase.load(db_path)
    check_database(db, model, db_path, head)
    return db, os.fspath(db_path)
