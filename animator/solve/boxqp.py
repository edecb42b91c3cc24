"""An exact, vectorised active-set solver for small box-constrained quadratic programmes
(the bounded least squares of paper Eq. 1)."""

import numpy as np

from aam.errors import ModelError


def solve_box_qp(H, g, lo=0.0, hi=1.0, max_iter=100):
    """Exact minimiser of ``0.5 x^T H x + g^T x`` subject to ``lo <= x <= hi``.

    A primal active-set method (Nocedal & Wright, Alg. 16.3) specialised to bounds and run on all
    problems of a batch at once: each step solves the equality problem with the working set held
    at its bounds, then either steps to the first blocking bound or, at a feasible stationary
    point, frees the bound with the most negative multiplier. It ends at a KKT point, which is the
    unique minimiser for positive definite ``H``.

    Parameters
    ----------
    H : (n, n) or (K, n, n) array
        Symmetric positive definite Hessians.
    g : (n,) or (K, n) array
    lo, hi : float or (n,) array
        Bounds (``lo <= hi``).
    max_iter : int

    Returns
    -------
    x : (n,) or (K, n) float64

    Examples
    --------
    >>> solve_box_qp(np.eye(2), np.array([-2.0, 0.5]))
    array([1., 0.])
    """
    H = np.asarray(H, dtype=np.float64)
    g = np.asarray(g, dtype=np.float64)
    single = g.ndim == 1
    if single:
        H, g = H[None], g[None]
    if H.ndim == 2:
        H = np.broadcast_to(H, (len(g),) + H.shape)
    K, n = g.shape
    lo = np.broadcast_to(np.asarray(lo, dtype=np.float64), (n,))
    hi = np.broadcast_to(np.asarray(hi, dtype=np.float64), (n,))
    if K == 1:  # live use: one frame; the per-problem version does far fewer numpy calls
        x = solve_box_qp_one(H[0], g[0], lo, hi, max_iter)
        return x if single else x[None]
    eye = np.eye(n)
    x = np.clip(np.linalg.solve(H, -g[..., None])[..., 0], lo, hi)
    fixed = (x <= lo) | (x >= hi)
    active = np.ones(K, dtype=bool)
    scale = 1.0 + np.abs(g).max(axis=1) + np.abs(H).max(axis=(1, 2))
    for _ in range(max_iter):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        fs, xs = fixed[idx], x[idx]
        # rows of fixed variables become "x_j = bound": one batched solve gives every subproblem
        A = np.where(fs[:, :, None], eye, H[idx])
        rhs = np.where(fs, xs, -g[idx])
        xn = np.linalg.solve(A, rhs[..., None])[..., 0]
        viol = ~fs & ((xn < lo) | (xn > hi))
        feas = ~viol.any(axis=1)
        if feas.any():
            fi = idx[feas]
            xf = xn[feas]
            xf = np.where(fixed[fi], x[fi], xf)  # keep bounds exact
            x[fi] = xf
            grad = np.einsum("kij,kj->ki", H[fi], xf) + g[fi]
            lam = np.where(xf <= lo, grad, -grad)
            lam = np.where(fixed[fi], lam, np.inf)
            j = lam.argmin(axis=1)
            worst = lam[np.arange(len(fi)), j]
            done = worst >= -1e-12 * scale[fi]
            active[fi[done]] = False
            fixed[fi[~done], j[~done]] = False
        if not feas.all():
            vi = idx[~feas]
            x0, x1, vv = xs[~feas], xn[~feas], viol[~feas]
            d = x1 - x0
            with np.errstate(divide="ignore", invalid="ignore"):
                t = np.where(x1 < lo, (lo - x0) / d, (hi - x0) / d)
            t = np.where(vv, t, np.inf)
            j = t.argmin(axis=1)
            r = np.arange(len(vi))
            alpha = np.clip(t[r, j], 0.0, 1.0)
            xnew = x0 + alpha[:, None] * d
            xnew[r, j] = np.where(x1[r, j] < lo[j], lo[j], hi[j])
            xnew = np.where(fixed[vi], x0, xnew)
            x[vi] = np.clip(xnew, lo, hi)
            fixed[vi, j] = True
    else:
        raise ModelError("box-constrained solve did not converge (is the Hessian positive definite?)")
    return x[0] if single else x


def solve_box_qp_one(H, g, lo, hi, max_iter):
    """:func:`solve_box_qp` for one problem, solving only the free block each step."""
    n = len(g)
    x = np.linalg.solve(H, -g)
    fixed = (x <= lo) | (x >= hi)
    if not fixed.any():  # interior minimum: nothing to do
        return x
    x = np.minimum(np.maximum(x, lo), hi)
    tol = -1e-12 * (1.0 + np.abs(g).max() + np.abs(H).max())
    for _ in range(max_iter):
        free = np.flatnonzero(~fixed)
        xn = x.copy()
        if free.size:
            Hf = H[free]
            rhs = -g[free] - Hf[:, fixed] @ x[fixed]
            xn[free] = np.linalg.solve(Hf[:, free], rhs)
        lo_v, hi_v = xn < lo, xn > hi
        viol = (lo_v | hi_v) & ~fixed
        if not viol.any():
            x = xn
            if free.size == n:
                return x
            grad = H @ x + g
            lam = np.where(x <= lo, grad, -grad)
            lam[~fixed] = np.inf
            j = int(lam.argmin())
            if lam[j] >= tol:
                return x
            fixed[j] = False
        else:
            d = xn - x
            with np.errstate(divide="ignore", invalid="ignore"):
                t = np.where(lo_v, (lo - x) / d, (hi - x) / d)
            t[~viol] = np.inf
            j = int(t.argmin())
            x = np.clip(x + min(max(t[j], 0.0), 1.0) * d, lo, hi)
            x[j] = lo[j] if lo_v[j] else hi[j]
            fixed[j] = True
    raise ModelError("box-constrained solve did not converge (is the Hessian positive definite?)")


# ------------------------------------------------------------------ the joint similarity + weights solve
