"""Basic-action weights from a fitted 2-D shape (paper Eq. 1), exact and vectorised.

The paper solves ``min_b || s' - (s0 + sum_i b_i s_i) ||^2`` with ``0 <= b <= 1`` after removing the
similarity transform of the observed shape ``s'``. We remove the similarity *jointly* with the
weights: the observation is mapped into the database frame by an unknown similarity ``T`` and

    min_{T, b}  || T(s') - s0 - S b ||^2,     0 <= b_i <= 1.

``T(s') = a s' + t`` is linear in (a, t) (complex notation), so for fixed ``b`` the best ``T`` is a
projection onto the 4-D span ``Q`` of {s', i s', 1, i}; what is left is a 6-variable convex
box-constrained quadratic ``min_b || (I - P_Q)(s0 + S b) ||^2`` whose 6x6 Hessian costs one small
complex matrix product per frame. It is solved *exactly* by a primal active-set method
(:func:`solve_box_qp`), vectorised over frames. Without noise the true weights are recovered to
machine precision, which a Procrustes-then-solve pipeline cannot do (aligning ``s0 + S b`` to ``s0``
shrinks and shifts it whenever the deltas have a similarity component).
``alignment="procrustes"`` keeps that classic two-step variant for comparison.

The joint solve weighs the landmarks (:func:`default_point_weights`): the jaw contour counts
:data:`JAW_WEIGHT` (0.3) of the other points. The jaw is the least reliable part of a fitted
shape (on LFPW test our jaw error is 0.055 eye distances against 0.018 for the eyes, dlib's 0.041
against 0.019), perspective moves it against the face, and only "mouth opened" moves it much, yet
with equal weights its 17 points steer the similarity that every weight is read through. On 400
frames of the rig's own shapes with the landmark errors of real fits added (ours or dlib's on
LFPW test), the six weights' error against the true ones falls from 0.136 to 0.112 (ours) and
from 0.096 to 0.083 (dlib's); on perspective renders with 1-2 px noise from 0.186 to 0.127;
noise-free shapes are still solved exactly. ``point_weights=None`` gives the paper's equal weights.

:class:`PoseAwareSolver` goes further when the head rig is known: it estimates the out-of-plane head
pose from the rig's 3-D landmarks and solves with the deltas seen from that pose. Without a camera
it alternates a scaled-orthographic pose fit and the joint solve (the eos approach); with a
pinhole camera (focal length) it runs Gauss-Newton on the pixel reprojection error over pose and
weights together, each step an exact 12-variable bounded least-squares solve. Yaw, pitch and
perspective then stop leaking into the weights (measured in ``benchmarks/weights.py``).

After the bounded solve come, in this order: neutral calibration (in shape space), optional
temporal smoothing (One-Euro or exponential), per-channel gain, clamp, and normalisation:
``normal = max(0, 1 - sum(b))`` and the seven weights are divided by their sum, so they are
non-negative and sum to 1. The six post-processed action weights (not the normalised ones) drive
the head, ``M' = M0 + sum_i b_i M_i``.
"""

import math
from dataclasses import dataclass

import numpy as np

from aam.errors import ModelError
from aam.procrustes import similarity_align

from animator.rig.actions import ACTIONS, EXPRESSIVE_ACTIONS
from animator.rig.rotation import axis_angle_matrix
from animator.solve.boxqp import solve_box_qp, solve_box_qp_one
from animator.solve.filters import ExponentialFilter, OneEuroFilter

N_ACTIONS = len(EXPRESSIVE_ACTIONS)

#: Weight of the jaw contour's points in the joint solve, relative to the others (see the module
#: docstring; on the rig frames with real fitting errors 0.1-0.3 did equally well, 0 and 1 worse).
JAW_WEIGHT = 0.3


def default_point_weights(db):
    """``(N,)`` landmark weights of the joint solve for ``db``'s template, or None (all equal).

    The jaw group of a built-in template (the database's ``template`` name, or the built-in
    template with its point count when it names none) gets :data:`JAW_WEIGHT`; a custom or
    unknown template, or one without a ``jaw`` group, keeps equal weights.
    """
    from aam.templates import BUILTIN_TEMPLATES, template_for_point_count

    name = getattr(db, "template", None)
    t = template_for_point_count(db.n_points) if name is None else BUILTIN_TEMPLATES.get(str(name).lower())
    if t is None or t.n_points != db.n_points or "jaw" not in t.groups:
        return None
    w = np.ones(db.n_points)
    w[list(t.groups["jaw"])] = JAW_WEIGHT
    return w


def _check_point_weights(w, n):
    a = np.asarray(w, dtype=np.float64)
    if a.shape != (n,) or not np.all(np.isfinite(a)) or np.any(a < 0) or np.count_nonzero(a) < 2:
        raise ModelError(f"point_weights must be {n} finite, non-negative numbers, at least two of them "
                         f"positive; got an array of shape {np.shape(w)}")
    return a


def _centred(X, wn, sw):
    """``X (..., N, 2)`` minus its centroid over the points, weighted by ``wn`` (summing to 1) and
    scaled by ``sw`` (the square roots of the weights, ``(N, 1)``); plain centring when ``wn`` is None."""
    if wn is None:
        return X - X.mean(axis=-2, keepdims=True)
    return (X - np.einsum("n,...nj->...j", wn, X)[..., None, :]) * sw


def _joint_problem(Y, s0, S, ridge=1e-12, point_weights=None):
    """Hessians and gradients of ``min_b ||(I - P_Q(Y))(s0 + S b)||^2`` for a batch.

    Y : (K, N, 2) observations; s0 : (N, 2) or (K, N, 2); S : (6, N, 2) or (K, 6, N, 2).
    ``point_weights`` (N,) weighs each point's squared residual (the translation then follows the
    weighted centroids); None weighs them equally.
    Returns H (K, 6, 6), g (K, 6), c (K,) with objective ``b^T H b + 2 g^T b + c``.
    Real arithmetic on flattened (x..., y...) vectors: numpy's complex matmul has no BLAS path
    for conjugated operands and is ~1000x slower here.
    """
    K, N = Y.shape[0], Y.shape[1]
    wn = sw = None
    if point_weights is not None:
        w = np.asarray(point_weights, dtype=np.float64)
        wn, sw = w / w.sum(), np.sqrt(w)[:, None]
    Yc = _centred(Y, wn, sw)
    q1 = np.concatenate([Yc[..., 0], Yc[..., 1]], axis=-1)           # (K, 2N)
    nz = np.sqrt(np.einsum("ki,ki->k", q1, q1))
    if np.any(nz <= 1e-300):
        raise ModelError("cannot solve weights for a shape whose points all coincide")
    q1 /= nz[:, None]
    q2 = np.concatenate([-q1[:, N:], q1[:, :N]], axis=-1)             # i * q1
    s0c = _centred(s0, wn, sw)
    Sc = _centred(S, wn, sw)
    s0f = np.concatenate([s0c[..., 0], s0c[..., 1]], axis=-1)        # (2N,) or (K, 2N)
    Sf = np.concatenate([Sc[..., 0], Sc[..., 1]], axis=-1)           # (6, 2N) or (K, 6, 2N)
    if Sf.ndim == 2:
        U1, U2 = q1 @ Sf.T, q2 @ Sf.T                                # (K, 6)
        H0 = Sf @ Sf.T
        g0 = Sf @ s0f if s0f.ndim == 1 else s0f @ Sf.T
    else:
        U1 = (Sf @ q1[..., None])[..., 0]
        U2 = (Sf @ q2[..., None])[..., 0]
        H0 = Sf @ np.swapaxes(Sf, 1, 2)
        g0 = (Sf @ (s0f[..., None] if s0f.ndim == 2 else s0f))[..., 0] if s0f.ndim == 2 else Sf @ s0f
    if s0f.ndim == 1:
        p1, p2 = q1 @ s0f, q2 @ s0f
        ss = s0f @ s0f
    else:
        p1, p2 = np.einsum("kn,kn->k", q1, s0f), np.einsum("kn,kn->k", q2, s0f)
        ss = np.einsum("kn,kn->k", s0f, s0f)
    H = H0 - U1[:, :, None] * U1[:, None, :] - U2[:, :, None] * U2[:, None, :]
    g = g0 - U1 * p1[:, None] - U2 * p2[:, None]
    c = ss - p1 ** 2 - p2 ** 2
    # a vanishing ridge keeps H invertible if two deltas coincide; relative to its scale it is
    # far below the 1e-9 recovery the tests ask for
    n = H.shape[-1]
    tr = np.einsum("kii->k", H)
    H[:, range(n), range(n)] += ridge * np.maximum(tr, 1e-300)[:, None] / n
    return H, g, c


def _as_batch(shapes, n_points):
    Y = np.asarray(shapes, dtype=np.float64)
    single = Y.ndim == 2
    if single:
        Y = Y[None]
    if Y.ndim != 3 or Y.shape[1:] != (n_points, 2):
        raise ModelError(f"expected ({n_points}, 2) shapes, got {np.asarray(shapes).shape}")
    if not np.isfinite(Y).all():
        raise ModelError("shape has non-finite coordinates")
    if np.any(np.ptp(Y, axis=1).max(axis=-1) <= 1e-300):
        raise ModelError("cannot solve weights for a shape whose points all coincide")
    return Y, single


# ------------------------------------------------------------------ post-processing

def normalise_weights(actions):
    """Seven weights summing to 1 from six action weights ``b`` in [0, 1].

    ``normal = max(0, 1 - sum(b))``, then all seven are divided by their sum. A neutral face
    gives (1, 0, ..., 0); one action at 0.3 gives normal 0.7; saturated faces share the total.

    Parameters
    ----------
    actions : (6,) or (K, 6) array

    Returns
    -------
    (7,) or (K, 7) float64, :data:`animator.rig.actions.ACTIONS` order
    """
    b = np.asarray(actions, dtype=np.float64)
    if b.ndim == 1:  # one frame: fewer numpy calls (this runs every frame of the live loop)
        b = np.maximum(b, 0.0)
        t = float(b.sum())
        w = np.empty(len(b) + 1)
        w[0] = max(0.0, 1.0 - t)
        w[1:] = b
        w /= max(w[0] + t, 1e-300)
        return w
    b = np.clip(b, 0.0, None)
    normal = np.clip(1.0 - b.sum(axis=-1, keepdims=True), 0.0, None)
    w = np.concatenate([normal, b], axis=-1)
    return w / np.maximum(w.sum(axis=-1, keepdims=True), 1e-300)


@dataclass
class WeightResult:
    """Weights for one frame.

    Attributes
    ----------
    actions : (6,) float64
        Post-processed action weights (calibrated, smoothed, gain, clamp); drive the head.
    weights : (7,) float64
        ``normalise_weights(actions)``: 'normal' first, non-negative, sum 1.
    raw : (6,) float64
        The bounded least-squares solution before smoothing, gain and clamp.
    residual : float
        RMS point error of the fit in the database frame (s0 has unit RMS radius), each point
        weighted by the solver's point weights.
    """

    actions: np.ndarray
    weights: np.ndarray
    raw: np.ndarray
    residual: float

    def as_dict(self):
        """``{action_id: weight}`` of the seven normalised weights."""
        return dict(zip(ACTIONS, map(float, self.weights)))


class _PostProcessing:
    """Smoothing, gain, clamp and normalisation shared by the solvers."""

    last_pose = None  # solvers without a camera solve no head pose (PoseAwareSolver overrides)

    def _init_post(self, smoothing, gains, clamp, **filter_args):
        self.gains = np.ones(N_ACTIONS) if gains is None else np.broadcast_to(
            np.asarray(gains, dtype=np.float64), (N_ACTIONS,)).copy()
        c = np.asarray((0.0, 1.0) if clamp is None else clamp, dtype=np.float64)
        self.clamp = np.broadcast_to(c, (N_ACTIONS, 2)).copy() if c.shape == (2,) else c.reshape(N_ACTIONS, 2).copy()
        if smoothing in (None, "none"):
            self.filter = None
        elif smoothing == "exponential":
            self.filter = ExponentialFilter(filter_args.get("alpha", 0.5))
        elif smoothing in ("one_euro", "one-euro"):
            self.filter = OneEuroFilter(filter_args.get("min_cutoff", 1.0), filter_args.get("beta", 0.5),
                                        filter_args.get("d_cutoff", 1.0))
        else:
            raise ValueError(f"unknown smoothing {smoothing!r}; use None, 'exponential' or 'one_euro'")

    def reset(self):
        """Forget the smoothing history (e.g. at a cut or a new video)."""
        if self.filter is not None:
            self.filter.reset()

    def _post(self, raw, dt):
        b = raw if self.filter is None else self.filter(raw, dt)
        return np.minimum(np.maximum(b * self.gains, self.clamp[:, 0]), self.clamp[:, 1])

    def solve(self, shape, dt=None):
        """Weights of one frame (updates the smoothing state).

        Parameters
        ----------
        shape : (N, 2) array
            The fitted landmarks in pixels.
        dt : float, optional
            Seconds since the previous frame (One-Euro filter; default 1/30).

        Returns
        -------
        WeightResult
        """
        raw, res = self.solve_raw(shape, return_residual=True)
        b = self._post(raw, dt)
        return WeightResult(actions=b, weights=normalise_weights(b), raw=raw, residual=float(res))

    def solve_batch(self, shapes, fps=30.0, smooth=True):
        """Weights of many frames: ``(actions (K, 6), weights (K, 7), raw (K, 6))``.

        The bounded solve is vectorised over frames; smoothing (when configured and ``smooth``)
        then runs through the frames in order at ``fps``.
        """
        raw = self.solve_raw(shapes)
        raw = raw[None] if raw.ndim == 1 else raw
        if self.filter is not None and smooth:
            out = np.empty_like(raw)
            for k, r in enumerate(raw):
                out[k] = self._post(r, 1.0 / fps)
        else:
            out = np.clip(raw * self.gains, self.clamp[:, 0], self.clamp[:, 1])
        return out, normalise_weights(out), raw


class WeightSolver(_PostProcessing):
    """Paper Eq. 1 on an :class:`~animator.solve.expression_db.ExpressionDatabase`.

    Parameters
    ----------
    db : ExpressionDatabase
    alignment : {"joint", "procrustes"}
        "joint" (default, exact) removes the similarity together with the weights; "procrustes"
        first aligns the shape to ``s0``, then solves.
    point_weights : "auto", (N,) array or None
        Weight of each landmark's squared residual in the joint solve: ``"auto"``
        (:func:`default_point_weights`: the jaw at :data:`JAW_WEIGHT`), an array, or None for
        equal weights (the paper's). The "procrustes" alignment weighs them equally ("auto" then
        means None; an array raises ValueError).
    lower, upper : float
        Bounds of the least-squares weights (0 and 1 as in the paper).
    smoothing : None, "exponential" or "one_euro"
    gains : float or (6,) array
        Per-channel multipliers applied after smoothing.
    clamp : (2,) or (6, 2) array
        Output range per channel after the gain (default [0, 1]).
    **filter_args
        ``alpha`` (exponential), ``min_cutoff``, ``beta``, ``d_cutoff`` (One-Euro).

    Examples
    --------
    >>> solver = WeightSolver(db)                    # doctest: +SKIP
    >>> solver.solve(fitted_shape).as_dict()          # doctest: +SKIP
    """

    def __init__(self, db, alignment="joint", lower=0.0, upper=1.0, smoothing=None, gains=None,
                 clamp=None, point_weights="auto", **filter_args):
        if alignment not in ("joint", "procrustes"):
            raise ValueError("alignment must be 'joint' or 'procrustes'")
        self.db = db
        if isinstance(point_weights, str):
            if point_weights != "auto":
                raise ValueError(f"point_weights must be 'auto', an array or None, got {point_weights!r}")
            point_weights = None if alignment == "procrustes" else default_point_weights(db)
        elif point_weights is not None and alignment == "procrustes":
            raise ValueError("point_weights apply to the joint alignment; the 'procrustes' alignment weighs "
                             "every point equally")
        #: (N,) landmark weights of the joint solve, or None (equal)
        self.point_weights = None if point_weights is None else _check_point_weights(point_weights, db.n_points)
        w = self.point_weights
        self._wn = None if w is None else w / w.sum()
        self._sw = None if w is None else np.sqrt(w)[:, None]
        # the residual is the point-weighted RMS error: the squared errors' sum over the weights' sum
        self._weight_sum = float(db.n_points if w is None else w.sum())
        self.alignment = alignment
        self.lower, self.upper = float(lower), float(upper)
        self._lo, self._hi = np.full(N_ACTIONS, self.lower), np.full(N_ACTIONS, self.upper)
        self._S = db.deltas                       # (6, N, 2)
        self._set_s0(db.s0)
        self._init_post(smoothing, gains, clamp, **filter_args)

    def _set_s0(self, s0):
        self._s0_raw = np.asarray(s0, dtype=np.float64) - np.mean(s0, axis=0)
        # the joint solve's terms, centred and scaled by the point weights
        self._s0 = _centred(np.asarray(s0, dtype=np.float64), self._wn, self._sw)
        Sc = _centred(self._S, self._wn, self._sw)
        self._Sf = np.concatenate([Sc[..., 0], Sc[..., 1]], axis=-1)  # (6, 2N)
        self._H0 = self._Sf @ self._Sf.T
        self._H0 = self._H0 + 1e-12 * np.trace(self._H0) / N_ACTIONS * np.eye(N_ACTIONS)
        # single-frame fast path: every projection the joint problem needs in one (14, N) product
        self._proj = np.vstack([Sc[..., 0], Sc[..., 1], self._s0[:, 0], self._s0[:, 1]])
        s0f = np.concatenate([self._s0[:, 0], self._s0[:, 1]])
        self._g0 = self._Sf @ s0f
        self._ss = float(s0f @ s0f)

    def _joint_one(self, y):
        yc = _centred(y, self._wn, self._sw)
        n = math.sqrt(float(np.einsum("ij,ij->", yc, yc)))
        if n <= 1e-300:
            raise ModelError("cannot solve weights for a shape whose points all coincide")
        W = self._proj @ yc                                  # (14, 2)
        k = N_ACTIONS
        U1 = (W[:k, 0] + W[k:2 * k, 1]) / n
        U2 = (W[k:2 * k, 0] - W[:k, 1]) / n
        p1 = (W[2 * k, 0] + W[2 * k + 1, 1]) / n
        p2 = (W[2 * k + 1, 0] - W[2 * k, 1]) / n
        H = self._H0 - np.outer(U1, U1) - np.outer(U2, U2)
        g = self._g0 - U1 * p1 - U2 * p2
        return H, g, self._ss - p1 * p1 - p2 * p2

    @property
    def calibrated(self):
        """Whether a neutral frame replaced the database's ``s0``."""
        return not np.allclose(self._s0_raw, self.db.s0 - self.db.s0.mean(axis=0))

    def calibrate_neutral(self, shapes):
        """Use the user's neutral face: one ``(N, 2)`` shape or several ``(K, N, 2)`` (averaged).

        The shape(s) are aligned to the database ``s0`` by a similarity and their mean replaces
        ``s0``, so the user's own proportions no longer read as expressions.
        """
        Y, _ = _as_batch(shapes, self.db.n_points)
        aligned, _ = similarity_align(Y, self.db.s0[None])
        self._set_s0(aligned.mean(axis=0))

    def clear_calibration(self):
        """Go back to the database's ``s0``."""
        self._set_s0(self.db.s0)

    def solve_raw(self, shapes, return_residual=False):
        """Bounded least-squares weights of one ``(N, 2)`` or many ``(K, N, 2)`` shapes.

        Returns ``(6,)`` or ``(K, 6)`` (plus the RMS residual when asked); no smoothing.
        """
        Y, single = _as_batch(shapes, self.db.n_points)
        if single and self.alignment == "joint":
            H, g, c = self._joint_one(Y[0])
            b = solve_box_qp_one(H, g, self._lo, self._hi, 100)
            if not return_residual:
                return b
            return b, math.sqrt(max(c + 2 * float(g @ b) + float(b @ H @ b), 0.0) / self._weight_sum)
        if self.alignment == "joint":
            H, g, c = _joint_problem(Y, self._s0_raw, self._S, point_weights=self.point_weights)
        else:
            aligned, _ = similarity_align(Y, self._s0_raw[None])
            r = aligned - aligned.mean(axis=1, keepdims=True) - self._s0_raw
            r = np.concatenate([r[..., 0], r[..., 1]], axis=-1)
            H = np.broadcast_to(self._H0, (len(Y), N_ACTIONS, N_ACTIONS))
            g = -(r @ self._Sf.T)
            c = np.einsum("kn,kn->k", r, r)
        b = solve_box_qp(H, g, self.lower, self.upper)
        if not return_residual:
            return b[0] if single else b
        res = np.sqrt(np.maximum(c + 2 * np.sum(g * b, -1) + np.einsum("ki,kij,kj->k", b, H, b), 0)
                      / self._weight_sum)
        return (b[0], res[0]) if single else (b, res)


class PoseAwareSolver(_PostProcessing):
    """Weights with the out-of-plane head pose taken from the head rig.

    Without a camera (weak perspective), each frame alternates ``iterations`` times: fit a
    scaled-orthographic camera (a 2x3 projection with orthonormal rows, by least squares and SVD)
    from the rig's current 3-D landmarks ``X0 + sum b_i D_i`` to the observed points, then solve
    the joint similarity + bounded weights problem with the rig's deltas seen through that camera.

    With a pinhole ``camera`` (:class:`animator.solve.projection.Camera`; a webcam's focal length is
    about its image width), it minimises the pixel reprojection error over the rigid pose
    (rotation, translation) and the weights together by Gauss-Newton: each step linearises the
    perspective projection and solves the 12-variable problem exactly with
    :func:`solve_box_qp` (pose free, weights in [lower, upper]). At a webcam's working distance
    perspective changes the 2-D shape by more pixels than a raised eyebrow does, so this is what
    makes the weights pose-independent. The weak-perspective fit starts it.

    All frames of a batch run together.

    Parameters
    ----------
    head : animator.rig.head.HeadMesh
        Must have landmark vertices matching the observed points.
    camera : animator.solve.projection.Camera, optional
    iterations : int
        Alternations (weak perspective) or Gauss-Newton steps (perspective).
    Other parameters as :class:`WeightSolver`.
    """

    def __init__(self, head, camera=None, iterations=None, lower=0.0, upper=1.0, smoothing=None, gains=None,
                 clamp=None, **filter_args):
        self.head = head
        self.camera = camera
        self.X0 = head.landmark_points()           # (N, 3)
        self.D = head.landmark_deltas()            # (6, N, 3)
        self._Dflat = self.D.reshape(N_ACTIONS, -1)
        self._Dpts = self.D.reshape(-1, 3)
        self.iterations = int(iterations if iterations is not None else 4)
        self.warm_iterations = 2
        self.warm_tolerance = 0.05
        self.warm_step_tolerance = 1e-2
        self._prev = None
        self._last_pose = None  # (R, t, b) batches of the last perspective solve
        self.lower, self.upper = float(lower), float(upper)
        self._init_post(smoothing, gains, clamp, **filter_args)

    @property
    def n_points(self):
        """Landmarks per shape."""
        return len(self.X0)

    def _weak(self, Y, iterations):
        K, N = len(Y), self.n_points
        b = np.zeros((K, N_ACTIONS))
        Xh = np.empty((K, N, 4))
        Xh[..., 3] = 1.0
        # image y points down while head y points up: flip once so the camera fit is a rotation
        Yf = Y * np.array([1.0, -1.0])
        for _ in range(iterations):
            X = self.X0 + (b @ self._Dflat).reshape(K, N, 3)
            Xh[..., :3] = X
            XhT = np.swapaxes(Xh, 1, 2)
            A = np.linalg.solve(XhT @ Xh, XhT @ Yf)     # (K, 4, 2) affine camera

            M = np.swapaxes(A[:, :3, :], 1, 2)          # (K, 2, 3)
            U, sv, Vt = np.linalg.svd(M, full_matrices=False)
            R2 = U @ Vt                                  # nearest orthonormal rows
            P = R2 * np.array([1.0, -1.0])[None, :, None]  # back to y down
            PT = np.swapaxes(P, 1, 2)
            s0 = self.X0 @ PT
            S = (self._Dpts @ PT).reshape(K, N_ACTIONS, N, 2)
            H, g, c = _joint_problem(Y, s0, S)
            b = solve_box_qp(H, g, self.lower, self.upper)
        res = np.sqrt(np.maximum(c + 2 * np.sum(g * b, -1) + np.einsum("ki,kij,kj->k", b, H, b), 0) / N)
        rad = np.sqrt(np.mean(np.sum((s0 - s0.mean(1, keepdims=True)) ** 2, -1), -1))
        return b, res / rad, R2, sv.mean(axis=1), A[:, 3, :] * np.array([1.0, -1.0])

    def _perspective(self, Y, iterations, start=None):
        cam = self.camera
        f = float(cam.focal)
        cx, cy = cam.centre
        K, N = len(Y), self.n_points
        if start is not None:  # warm start (previous frame of a video): (R, t, b) batches
            R, t, b = (a.copy() for a in start)
        else:
            # start: weak-perspective pose with b = 0 refined by two alternations
            b, _, R2, scale, origin = self._weak(Y, 2)
            r3 = np.cross(R2[:, 0], R2[:, 1])
            R = np.stack([R2[:, 0], R2[:, 1], r3], axis=1)
            depth = f / np.maximum(scale, 1e-12)
            z_face = (self.X0 @ np.swapaxes(R, 1, 2))[..., 2].mean(axis=1)  # face in front of the origin
            depth = depth + z_face
            t = np.stack([(origin[:, 0] - cx) * depth / f, -(origin[:, 1] - cy) * depth / f, -depth], axis=1)
        lo = np.r_[np.full(6, -np.inf), np.full(N_ACTIONS, self.lower)]
        hi = np.r_[np.full(6, np.inf), np.full(N_ACTIONS, self.upper)]
        yf = Y.reshape(K, 2 * N)
        for _ in range(iterations):
            X = self.X0 + (b @ self._Dflat).reshape(K, N, 3)        # (K, N, 3) head coords
            RT = np.swapaxes(R, 1, 2)
            RX = X @ RT
            P = RX + t[:, None, :]
            d = -P[..., 2]
            if np.any(d <= 1e-9):
                raise ModelError("pose estimate put the head behind the camera")
            u = cx + f * P[..., 0] / d
            v = cy - f * P[..., 1] / d
            # the Jacobian of (u, v) w.r.t. the camera point P is [[al, 0, bx], [0, -al, by]];
            # applied to a vector q it gives (al qx + bx qz, -al qy + by qz). Written out
            # element-wise: batched 2x3 matmuls are slow in numpy.
            al = f / d
            bx = f * P[..., 0] / d ** 2
            by = -f * P[..., 1] / d ** 2
            A = np.empty((K, N, 2, 12))
            px, py, pz = RX[..., 0], RX[..., 1], RX[..., 2]
            # rotation increment w: P += w x RX, columns e_j x RX
            A[..., 0, 0], A[..., 1, 0] = bx * py, -al * (-pz) + by * py      # e_x x p = (0, -pz, py)
            A[..., 0, 1], A[..., 1, 1] = al * pz - bx * px, -by * px           # e_y x p = (pz, 0, -px)
            A[..., 0, 2], A[..., 1, 2] = -al * py, -al * px                   # e_z x p = (-py, px, 0)
            # translation
            A[..., 0, 3], A[..., 1, 3] = al, 0.0
            A[..., 0, 4], A[..., 1, 4] = 0.0, -al
            A[..., 0, 5], A[..., 1, 5] = bx, by
            # weights: the rotated deltas R D_a
            RD = (self._Dpts @ RT).reshape(K, N_ACTIONS, N, 3)
            A[..., 0, 6:] = np.moveaxis(al[:, None] * RD[..., 0] + bx[:, None] * RD[..., 2], 1, -1)
            A[..., 1, 6:] = np.moveaxis(-al[:, None] * RD[..., 1] + by[:, None] * RD[..., 2], 1, -1)
            A = A.reshape(K, 2 * N, 12)
            rhs = yf - np.stack([u, v], axis=-1).reshape(K, 2 * N) + (A[..., 6:] @ b[..., None])[..., 0]
            AT = np.swapaxes(A, 1, 2)
            H = AT @ A
            g = -(AT @ rhs[..., None])[..., 0]
            z = solve_box_qp(H, g, lo, hi)
            # how far this step moved: pose increments (radians, head units) and the weights
            # (z holds the new weights themselves); all ~1 at full scale
            step = np.maximum(np.abs(z[:, :6]).max(axis=1), np.abs(z[:, 6:] - b).max(axis=1))
            R = axis_angle_matrix(z[:, :3]) @ R
            t = t + z[:, 3:6]
            b = z[:, 6:]
        X = self.X0 + (b @ self._Dflat).reshape(K, N, 3)
        P = X @ np.swapaxes(R, 1, 2) + t[:, None, :]
        d = -P[..., 2]
        proj = np.stack([cx + f * P[..., 0] / d, cy - f * P[..., 1] / d], axis=-1)
        rms = np.sqrt(np.mean(np.sum((proj - Y) ** 2, -1), -1))
        rad = np.sqrt(np.mean(np.sum((Y - Y.mean(1, keepdims=True)) ** 2, -1), -1))
        self._last_pose = (R, t, b)
        self._last_step = step if iterations else np.zeros(K)
        return b, rms / rad, R

    def solve(self, shape, dt=None):
        """Weights of one video frame (see :meth:`WeightSolver.solve`).

        With a camera, the previous frame's pose and weights start the Gauss-Newton solve
        (``warm_iterations`` steps instead of the full start). A result that is poor (relative
        residual above ``warm_tolerance``) or not yet converged (the last Gauss-Newton step still
        moved a weight, an angle in radians or the translation by more than
        ``warm_step_tolerance``, as after a jump to an unrelated pose) is redone from scratch. :meth:`reset` forgets the previous frame.
        """
        if self.camera is None or self._prev is None:
            r = super().solve(shape, dt)
        else:
            Y, _ = _as_batch(shape, self.n_points)
            raw, res, _ = self._perspective(Y, self.warm_iterations, start=self._prev)
            converged = self._last_step[0] <= self.warm_step_tolerance
            if not (np.isfinite(res[0]) and res[0] <= self.warm_tolerance and converged):
                raw, res, _ = self._perspective(Y, self.iterations)
            b = self._post(raw[0], dt)
            r = WeightResult(actions=b, weights=normalise_weights(b), raw=raw[0], residual=float(res[0]))
        self._prev = self._last_pose if self.camera is not None else None
        return r

    @property
    def last_pose(self):
        """``(R, t)`` of the last solved shape (the first of a batch), or None.

        ``R`` is the (3, 3) head rotation and ``t`` the (3,) translation in camera space (head
        units); only a solver with a pinhole ``camera`` solves a pose.
        """
        if self.camera is None or self._last_pose is None:
            return None
        R, t, _ = self._last_pose
        return np.array(R[0]), np.array(t[0])

    def reset(self):
        """Forget the smoothing history and the previous frame's pose."""
        super().reset()
        self._prev = None

    def solve_raw(self, shapes, return_residual=False, return_pose=False):
        """Bounded weights of one or many shapes.

        Returns ``(6,)`` or ``(K, 6)``; with ``return_residual`` also the RMS point error relative
        to the shape's RMS radius; with ``return_pose`` also the rotation ((2, 3) rows of the
        scaled-orthographic camera, or the full (3, 3) head rotation with a camera).
        """
        Y, single = _as_batch(shapes, self.n_points)
        if self.camera is None:
            b, res, R = self._weak(Y, self.iterations)[:3]
        else:
            b, res, R = self._perspective(Y, self.iterations)
        out = [b[0] if single else b]
        if return_residual:
            out.append(res[0] if single else res)
        if return_pose:
            out.append(R[0] if single else R)
        return out[0] if len(out) == 1 else tuple(out)
