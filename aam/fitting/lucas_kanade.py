"""Inverse-compositional Lucas-Kanade fitters for AAMs (Matthews & Baker 2004; Papandreou & Maragos 2008).

Both work in the reference frame of one pyramid level (:class:`aam.model.AAMLevel`), on a canvas
whose features are already computed. The shape is kept as parameters ``p`` of the level's shape
model (similarity + modes), so the positions of the frame pixels in the canvas are
``x0 + J @ p`` - one small matrix product instead of a barycentric blend per iteration.

* :class:`ProjectOutInverseCompositional` - the fast one. Steepest-descent images of the mean
  appearance are projected out of the appearance subspace once, with their Hessian and its inverse,
  so an iteration costs one warp plus one ``(n_params x D)`` product.
* :class:`WibergInverseCompositional` - the accurate one. Each iteration takes the appearance that
  best explains the current warped image, rebuilds the steepest-descent images from the gradient
  of *that* appearance and projects them out (the Wiberg form of simultaneous IC). The projection
  ``U.T @ SD`` is linear in the appearance parameters, so its pieces are precomputed once per level
  (a small ``(m + 1, m, n_params)`` tensor) and each iteration only contracts it.
"""

import numpy as np

from .base import converged


class _LevelFitter:
    """Precomputations shared by both algorithms for one level."""

    def __init__(self, level):
        self.level = level
        warp = level.warp
        sm = level.shape_model
        self.mean = sm.mean
        self.basis = sm.basis  # (2N, n_p) orthonormal
        C = level.n_channels
        P = warp.n_pixels
        # Warp Jacobian: each pixel moves with the barycentric blend of its triangle's vertices.
        self.Jx = np.asarray(warp.matrix @ self.basis[0::2])  # (P, n_p)
        self.Jy = np.asarray(warp.matrix @ self.basis[1::2])
        self.x0 = warp.source_points(self.mean).astype(np.float32)  # (P, 2) pixel positions at p = 0
        self.J = np.ascontiguousarray(np.stack([self.Jx, self.Jy], axis=1).reshape(2 * P, -1), dtype=np.float32)
        am = level.appearance
        self.A0 = am.mean  # (P*C,)
        self.Ut = np.ascontiguousarray(am.components)  # (m, P*C)
        self.P, self.C = P, C
        gx, gy = warp.gradient(am.mean.reshape(P, C))
        self.gA0x = gx.astype(np.float32).reshape(-1)
        self.gA0y = gy.astype(np.float32).reshape(-1)
        self.Jx32 = self.Jx.astype(np.float32)
        self.Jy32 = self.Jy.astype(np.float32)

    def steepest_descent(self, gx, gy):
        """``(P*C, n_p)`` steepest-descent images from template gradients ``(P*C,)``."""
        P, C = self.P, self.C
        sd = gx.reshape(P, C)[:, :, None] * self.Jx32[:, None, :] + gy.reshape(P, C)[:, :, None] * self.Jy32[:, None, :]
        return sd.reshape(P * C, -1)

    def params(self, shape):
        """Model parameters of the closest model shape."""
        return self.basis.T @ (np.asarray(shape, dtype=np.float64) - self.mean).reshape(-1)

    def shape(self, p):
        """Shape of parameters ``p``."""
        return self.mean + (self.basis @ p).reshape(-1, 2)

    def sample(self, features, p):
        """Warped feature vector ``(P*C,)`` for parameters ``p``."""
        src = self.x0 + (self.J @ p.astype(np.float32)).reshape(-1, 2)
        return self.level.warp.warp(features, source=src).reshape(-1)

    def compose(self, p, dp):
        """Inverse composition ``W(x; p) <- W(x; p) o W(x; dp)^-1``, projected back onto the model."""
        d = (self.basis @ dp).reshape(-1, 2)
        new = self.level.warp.compose(self.shape(p), self.mean - d)
        return self.params(new)


class ProjectOutInverseCompositional(_LevelFitter):
    """Fast project-out inverse-compositional fitter for one level."""

    name = "project-out IC"

    def __init__(self, level):
        super().__init__(level)
        sd = self.steepest_descent(self.gA0x, self.gA0y)
        sd -= self.Ut.T @ (self.Ut @ sd)
        H = (sd.T @ sd).astype(np.float64)
        self.H = H
        self.H_inv = np.linalg.inv(H + 1e-9 * np.trace(H) / len(H) * np.eye(len(H)))
        self.R = (self.H_inv @ sd.T.astype(np.float64)).astype(np.float32)  # (n_p, P*C)
        self.RU = np.ascontiguousarray(np.vstack([self.R, self.Ut]))  # step and appearance in one product

    #: Frames with more values than this guard with the plain residual (see :meth:`run`).
    PROJECTED_GUARD_MAX_VALUES = 10_000

    def run(self, features, shape, max_iters, tol, record):
        """Iterate from ``shape`` (canvas coordinates); return ``(shape, n_iters, converged, None)``.

        Project-out steps come from the *mean* appearance's gradients, so they can overshoot on a
        face far from the mean. Each iteration therefore checks a cost: when it rises, the fitter
        goes back to the best parameters and stops. On small frames the cost is the projected-out
        residual (one product ``[R; U.T] @ e`` gives step and cost together); on large frames that
        product would double the iteration's price, so the plain residual ``|e|^2`` guards instead
        (measured on LFPW: 0.062 vs 0.061 mean NME, at half the time per iteration).
        """
        p = self.params(shape)
        D = self.P * self.C
        n_p = len(p)
        projected = D <= self.PROJECTED_GUARD_MAX_VALUES
        best_p, best_cost = p, np.inf
        for it in range(max_iters):
            e = self.sample(features, p) - self.A0
            if projected:
                y = self.RU @ e
                c = y[n_p:]
                cost = float(max(e @ e - c @ c, 0.0)) / D
                step = y[:n_p]
            else:
                cost = float(e @ e) / D
                step = self.R @ e
            if record is not None:
                record(self.shape(p), cost)
            if cost > best_cost * (1.0 + 1e-4):
                return self.shape(best_p), it + 1, True, None
            best_p, best_cost = p, cost
            new = self.compose(p, step.astype(np.float64))
            done = converged(self.shape(p), self.shape(new), tol)
            p = new
            if done:
                return self.shape(p), it + 1, True, None
        return self.shape(p), max_iters, False, None


class WibergInverseCompositional(_LevelFitter):
    """Accurate Wiberg inverse-compositional fitter for one level."""

    name = "Wiberg IC"

    def __init__(self, level):
        super().__init__(level)
        Ut = self.Ut
        m = Ut.shape[0]
        P, C = self.P, self.C
        modes = Ut.reshape(m, P, C).transpose(1, 0, 2)  # (P, m, C)
        gx, gy = level.warp.gradient(modes)
        # Gradients of each appearance mode, (P*C, m) (only for the precomputation below: an
        # iteration takes the gradient of the current appearance instead, see run()).
        gUx = np.ascontiguousarray(gx.transpose(0, 2, 1).reshape(P * C, m), dtype=np.float32)
        gUy = np.ascontiguousarray(gy.transpose(0, 2, 1).reshape(P * C, m), dtype=np.float32)
        # G(c) = U.T @ SD(c) = G0 + sum_k c_k G_k, each (m, n_p).
        n_p = self.basis.shape[1]
        self.G0 = Ut @ self.steepest_descent(self.gA0x, self.gA0y)
        T = np.empty((m, m, n_p), dtype=np.float32)
        for k in range(m):
            T[k] = Ut @ self.steepest_descent(gUx[:, k], gUy[:, k])
        self.Gk = T.reshape(m, m * n_p)
        self.Jxy = np.ascontiguousarray(np.vstack([self.Jx, self.Jy]), dtype=np.float32)  # (2P, n_p)

    def _sd_products(self, c, e):
        """``(SD.T @ SD, SD.T @ e)`` for the steepest-descent images of appearance ``A0 + U c``.

        The gradient is linear, so the gradient of the current appearance equals
        ``gA0 + sum_k c_k grad(U_k)``; taking it directly reads the ``(m, P*C)`` modes once instead
        of two precomputed mode-gradient matrices of the same size (the iteration is memory-bound),
        and the products are formed per pixel from the Jacobian without building the
        ``(P*C, n_p)`` steepest-descent images.
        """
        P, C = self.P, self.C
        a = (self.A0 + c @ self.Ut).reshape(P, C)
        gx, gy = self.level.warp.gradient(a, dtype=np.float32)  # (P, C)
        ev = e.reshape(P, C)
        # per pixel, the 2x2 structure [[wxx, wxy], [wxy, wyy]] summed over channels
        wxx = np.einsum("pc,pc->p", gx, gx)[:, None]
        wxy = np.einsum("pc,pc->p", gx, gy)[:, None]
        wyy = np.einsum("pc,pc->p", gy, gy)[:, None]
        Jx, Jy = self.Jx32, self.Jy32
        B = np.vstack([wxx * Jx + wxy * Jy, wxy * Jx + wyy * Jy])
        H = (self.Jxy.T @ B).astype(np.float64)
        g = np.concatenate([np.einsum("pc,pc->p", gx, ev), np.einsum("pc,pc->p", gy, ev)])
        return H, (self.Jxy.T @ g).astype(np.float64)

    def run(self, features, shape, max_iters, tol, record):
        """Iterate from ``shape`` (canvas coordinates); return ``(shape, n_iters, converged, c)``."""
        p = self.params(shape)
        Ut = self.Ut
        D = self.P * self.C
        n_p = len(p)
        m = Ut.shape[0]
        best = (np.inf, p, np.zeros(m, dtype=np.float32))
        reg = None
        for it in range(max_iters):
            e = self.sample(features, p) - self.A0
            c = Ut @ e  # best appearance for the current warp; e - U c is the projected-out residual r
            cost = float(max(e @ e - c @ c, 0.0)) / D
            if record is not None:
                record(self.shape(p), cost)
            if cost > best[0] * (1.0 + 1e-4):  # a rising cost means the linearisation failed: keep the best
                return self.shape(best[1]), it + 1, True, best[2]
            best = (cost, p, c)
            H_sd, b_sd = self._sd_products(c, e)
            G = self.G0 + (c @ self.Gk).reshape(m, n_p)
            H = H_sd - (G.T @ G).astype(np.float64)
            if reg is None:
                reg = 1e-6 * np.trace(H) / n_p * np.eye(n_p)
            # sd.T @ r = sd.T @ e - (U.T @ sd).T @ c, without forming r
            dp = np.linalg.solve(H + reg, b_sd - (G.T @ c).astype(np.float64))
            new = self.compose(p, dp)
            done = converged(self.shape(p), self.shape(new), tol)
            p = new
            if done:
                return self.shape(p), it + 1, True, c
        return self.shape(p), max_iters, False, c


FITTERS = {"fast": ProjectOutInverseCompositional, "accurate": WibergInverseCompositional}
