"""Points follow the dragged point: a placement corrected by the shape model while the user drags.

When the user drags a misplaced point, its neighbours are usually off in the same way (a jaw
contour placed too wide, a mouth too low). :class:`DragFollow` moves every point the user has not
placed yet by the expected correction given the drags so far: the placement's error is modelled
as a Gaussian over the ``2N`` coordinates, and the unplaced points move by its conditional mean

    e_U = C_UF C_FF^-1 e_F,

where ``F`` are the points the user placed (the one being dragged with its displacement, the
earlier ones with displacement zero: they stay put) and ``U`` the rest. Because the conditional
mean interpolates, re-conditioning after each drag gives the same shape as conditioning on all
drags at once.

The covariance ``C`` is, in the image frame of the shape on screen:

* the project model's shape modes (their variance times :attr:`DragFollow.mode_scale`),
* a similarity error (translation, scale and rotation; placements are often just shifted),
* a small independent error per point,
* blended (:attr:`DragFollow.learned_weight`) with the covariance of this project's own past
  corrections (placed shape -> verified shape, in the template's reference frame), once there are
  :attr:`DragFollow.min_corrections` of them: the assistant learns how its placements tend to be
  wrong on these photos.

The constants (:attr:`DragFollow.mode_scale` ... :attr:`DragFollow.learned_weight`) were chosen on
a small grid over 100 LFPW train faces (images 61-160) placed by a project model of the first 60:
a user who always drags the worst point drags 37.6 % of the points without following, 23.0 % with
the shape-model covariance and 19.0 % with the learned corrections blended in. Those faces are
part of ``benchmarks.labelling_effort --data lfpw/trainset --limit 200``; its LFPW test and IMM
runs are data the constants never saw.
"""

import numpy as np

from aam.procrustes import similarity_matrix
from aam.shape_model import similarity_basis


class DragFollow:
    """The conditional correction of the unplaced points of a shape (see the module docstring).

    Parameters
    ----------
    shape_model : aam.shape_model.ShapeModel
        The project model's shape model (any pyramid level: the modes are mapped onto the shape
        on screen by the similarity between the model's mean and that shape).
    template : aam.templates.Template
        Gives the normalising distance (the per-point and similarity terms are in its units) and
        the reference frame corrections are stored in.
    corrections : (K, 2N) array_like, optional
        Past corrections in the template's reference frame (:meth:`correction_vector_for`).

    Attributes
    ----------
    mode_scale : float
        Placement errors along the shape modes are smaller than the shapes' own variation.
    translation_sd, scale_sd, point_sd : float
        Standard deviations of the similarity error (translation in normalising distances, scale
        and rotation as fractions) and of the independent per-point error (normalising distances).
    learned_weight : float
        Share of the learned correction covariance in the blend (its total variance matched to
        the model's).
    min_corrections : int
        Fewer corrections than this are not used (their covariance would be mostly noise).
    """

    mode_scale = 0.3
    translation_sd = 0.05
    scale_sd = 0.02
    point_sd = 0.02
    learned_weight = 0.3
    min_corrections = 10

    def __init__(self, shape_model, template, corrections=None):
        self.shape_model = shape_model
        self.template = template
        n = shape_model.n_points
        if template.n_points != n:
            raise ValueError(f"the shape model has {n} points, the template {template.name!r} "
                             f"{template.n_points}")
        self.corrections = (np.zeros((0, 2 * n)) if corrections is None
                            else np.asarray(corrections, dtype=np.float64).reshape(-1, 2 * n))

    @property
    def n_points(self):
        """Number of points of a shape."""
        return self.shape_model.n_points

    @staticmethod
    def correction_vector_for(template, placed, verified):
        """``verified - placed`` in ``template``'s reference frame (flattened ``(2N,)``), or
        ``None`` when either has missing points or their shapes differ."""
        placed, verified = np.asarray(placed, np.float64), np.asarray(verified, np.float64)
        if placed.shape != verified.shape or not (np.all(np.isfinite(placed)) and np.all(np.isfinite(verified))):
            return None
        A = similarity_matrix(placed, template.mean_shape)[:, :2]
        return ((verified - placed) @ A.T).reshape(-1)

    def covariance(self, points):
        """The ``(2N, 2N)`` covariance of the placement error of the shape ``points`` (image frame)."""
        p = np.asarray(points, dtype=np.float64)
        n = len(p)
        sm = self.shape_model
        A = similarity_matrix(sm.mean, p)[:, :2]  # model frame -> image frame (scale and rotation)
        modes = np.einsum("kni,ji->knj", sm.components.reshape(len(sm.components), n, 2), A)
        modes = modes.reshape(len(sm.components), 2 * n).T
        C = (modes * (self.mode_scale * sm.eigenvalues)) @ modes.T
        d = float(self.template.normalising_distance(p))
        S = similarity_basis(p)
        spread = np.linalg.norm(p - p.mean(axis=0))  # a unit scale change moves the points this far
        var = np.array([(self.scale_sd * spread) ** 2] * 2 + [(self.translation_sd * d) ** 2 * n] * 2)
        C += (S * var) @ S.T
        C[np.diag_indices(2 * n)] += (self.point_sd * d) ** 2
        if len(self.corrections) >= self.min_corrections:
            E = self.corrections
            B = np.kron(np.eye(n), similarity_matrix(self.template.mean_shape, p)[:, :2])
            learned = B @ (E.T @ E / len(E)) @ B.T
            scale = np.trace(C) / max(np.trace(learned), 1e-12)
            C = (1.0 - self.learned_weight) * C + self.learned_weight * scale * learned
        return C

    def gain(self, points, fixed, cov=None):
        """The matrix taking the displacements of the ``fixed`` points to those of the others.

        Parameters
        ----------
        points : (N, 2) array_like
            The shape on screen when the drag starts (points with NaN coordinates take no part).
        fixed : (N,) bool array_like
            Points placed by the user (pinned, locked, or being dragged).
        cov : (2N, 2N) ndarray, optional
            :meth:`covariance` of ``points``, when the caller already has it.

        Returns
        -------
        free : (M,) int ndarray
            Indices of the points that follow.
        fixed_idx : (F,) int ndarray
            Indices of the fixed points, in the order of the displacement rows.
        K : (2M, 2F) ndarray
            ``displacement[free].ravel() = K @ displacement[fixed_idx].ravel()``.
        """
        p = np.asarray(points, dtype=np.float64)
        fixed = np.asarray(fixed, bool)
        finite = np.all(np.isfinite(p), axis=1)
        fixed_idx = np.flatnonzero(fixed & finite)
        free = np.flatnonzero(~fixed & finite)
        if not len(fixed_idx) or not len(free) or not np.all(finite):
            # the covariance needs the whole shape (its similarity to the model's mean)
            return free[:0], fixed_idx, np.zeros((0, 2 * len(fixed_idx)))
        C = self.covariance(p) if cov is None else cov
        fi = np.column_stack([2 * fixed_idx, 2 * fixed_idx + 1]).reshape(-1)
        ui = np.column_stack([2 * free, 2 * free + 1]).reshape(-1)
        K = np.linalg.solve(C[np.ix_(fi, fi)], C[np.ix_(fi, ui)]).T  # C_UF C_FF^-1 (C symmetric)
        return free, fixed_idx, K

    def follow(self, points, fixed, displacement, cov=None):
        """The shape after the ``fixed`` points moved by ``displacement`` and the others followed.

        Parameters
        ----------
        points : (N, 2) array_like
        fixed : (N,) bool array_like
        displacement : (N, 2) array_like
            Of the fixed points (rows of the others are ignored; zero for points that stay).
        cov : (2N, 2N) ndarray, optional
            :meth:`covariance` of ``points``, when the caller already has it.

        Returns
        -------
        (N, 2) ndarray
        """
        p = np.asarray(points, dtype=np.float64)
        disp = np.asarray(displacement, dtype=np.float64)
        free, fixed_idx, K = self.gain(p, fixed, cov)
        out = p.copy()
        out[fixed_idx] += disp[fixed_idx]
        if len(free):
            out[free] += (K @ disp[fixed_idx].reshape(-1)).reshape(-1, 2)
        return out


def drags_to_correct(placed, truth, threshold, follow=None, order="worst"):
    """How many points a user drags to bring ``placed`` within ``threshold`` of ``truth``.

    Without ``follow`` every point farther than ``threshold`` is dragged. With it the user drags
    one point at a time onto the truth (``order='worst'``: the farthest; ``'index'``: the first in
    template order) and the others follow (:meth:`DragFollow.follow`), until every point is within
    ``threshold``.

    Parameters
    ----------
    placed, truth : (N, 2) array_like
    threshold : float
        In image pixels.
    follow : DragFollow, optional
    order : {'worst', 'index'}

    Returns
    -------
    dragged : (N,) bool ndarray
        The points the user dragged.
    verified : (N, 2) ndarray
        The shape the user accepts (dragged points on the truth, the others where they ended up).
    """
    placed, truth = np.asarray(placed, np.float64), np.asarray(truth, np.float64)
    if order not in ("worst", "index"):
        raise ValueError(f"order must be 'worst' or 'index', got {order!r}")
    far = np.linalg.norm(placed - truth, axis=1) > threshold
    if follow is None:
        verified = placed.copy()
        verified[far] = truth[far]
        return far, verified
    dragged = np.zeros(len(placed), bool)
    cur = placed.copy()
    # every drag is conditioned on the same placement: its covariance is computed once
    cov = follow.covariance(placed) if np.all(np.isfinite(placed)) else None
    while True:
        err = np.linalg.norm(cur - truth, axis=1)
        err[dragged] = 0.0
        bad = np.flatnonzero(err > threshold)
        if not len(bad):
            return dragged, cur
        dragged[bad[np.argmax(err[bad])] if order == "worst" else bad[0]] = True
        cur = follow.follow(placed, dragged, truth - placed, cov)
