"""The weight solver a command's settings ask for: one home for settings -> solver.

The ``animate`` command, its cluster tasks (:mod:`labeler.batch`) and the benchmarks that measure
"what ``animate`` gives" all build their solver here, so they cannot drift apart.
"""

import sys

from aam.errors import ModelError


def make_solver(width, height, *, db=None, model_path=None, smoothing="none", alpha=0.5, pose_aware=False,
                focal=None, need_head=False, progress=None, equal_point_weights=False):
    """The basic-action weight solver for frames of ``width`` x ``height``, and the head rig if loaded.

    Parameters
    ----------
    width, height : int
        Frame size (the pose-aware solver's camera).
    db : str, optional
        An expression database file, or ``"project"`` for the one beside ``model_path``
        (:func:`~animator.solve.project_db.database_path_for_model`); default: the one derived
        from the default head's rig.
    model_path : str, optional
        The ``.aam`` file, for ``db="project"``.
    smoothing : {"none", "exponential", "one_euro"}
    alpha : float
        Exponential smoothing factor.
    pose_aware : bool
        :class:`~animator.solve.solver.PoseAwareSolver` with the head rig and a pinhole camera of
        focal length ``focal`` (default: the frame width); otherwise the paper's 2-D
        :class:`~animator.solve.solver.WeightSolver`.
    focal : float, optional
    need_head : bool
        Load the default head even when the solver does not need it (to render it).
    progress : callable, optional
        ``progress(done, total, message)`` while the head is built (default: to stderr).
    equal_point_weights : bool
        The 2-D solver weighs every landmark equally (the paper's solve) instead of the jaw
        contour at :data:`animator.solve.solver.JAW_WEIGHT`; no effect on the pose-aware solver.

    Returns
    -------
    (solver, head or None)

    Raises
    ------
    ModelError
        ``db="project"`` without a model path, or a missing/malformed database file (the message
        names it).
    """
    from animator.solve.expression_db import ExpressionDatabase
    from animator.solve.solver import PoseAwareSolver, WeightSolver

    smoothing = None if smoothing in (None, "none") else smoothing
    head = None
    if pose_aware or need_head or not db:
        from animator.rig.head import default_head

        report = progress or (lambda d, t, m: print(f"[head {d}/{t}] {m}", file=sys.stderr))
        head = default_head(progress=report)
    if pose_aware:
        from animator.solve.projection import Camera

        cam = Camera(width=width, height=height, focal=focal or float(width))
        return PoseAwareSolver(head, camera=cam, smoothing=smoothing, alpha=alpha), head
    if db:  # a database file, or the performer's beside the model (FacePipeline checks its point count)
        from animator.solve.project_db import choose_database, database_path_for_model

        if db == "project":
            if model_path is None:
                raise ModelError("the 'project' expression database needs the model file it lies beside")
            db = database_path_for_model(model_path)
        database = choose_database("project", db_path=db)[0]
    else:
        database = ExpressionDatabase.from_head(head)
    return WeightSolver(database, smoothing=smoothing, alpha=alpha,
                        point_weights=None if equal_point_weights else "auto"), head
