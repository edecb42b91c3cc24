"""The trained Active Appearance Model and its multi-scale fitting entry point."""

import time
from dataclasses import dataclass, field

import numpy as np

from .appearance_model import AppearanceModel
from .canvas import extract_canvas, level_matrix
from .errors import ModelError
from .features import feature_function
from .fitting.base import FitResult
from .fitting.lucas_kanade import FITTERS

#: Iteration cap of the AAM refinement after the cascade (``'cascade+accurate'``), finest level only.
#: On LFPW one Wiberg iteration after the cascade gives all the gain (0.0356 -> 0.0348 mean NME;
#: two give 0.0348 too, three 0.0351). Keeping the cascade's detail (:func:`keep_detail`): 0.0354 ->
#: 0.0338 with one, 0.0339 with two, 0.0343 with three.
REFINE_MAX_ITERS = 1

#: Iteration cap per level of the plain AAM fitters when ``max_iters`` is not given.
DEFAULT_MAX_ITERS = 20
from .imageio import to_gray
from .procrustes import apply_affine, compose_affine, invert_affine, similarity_matrix
from .shape_model import ShapeModel
from .warp import PiecewiseAffineWarp


def keep_detail(level_fitter, start):
    """A function that puts the part of ``start`` outside the level's shape subspace back.

    The AAM fitters keep the shape as parameters of the level's shape model (similarity + modes),
    so a refinement from a start the model cannot represent exactly (the cascade's, which regresses
    every point freely) first projects the start onto the model and loses that remainder. On LFPW
    test (shared starts, the 4-stage cascade) the one Wiberg iteration after the cascade lowered
    the correlation of the fitted eyelid openings with the annotation from 0.69 to 0.55; keeping
    the remainder keeps 0.71 and lowers the best fitter's mean NME (``benchmarks.cascade``:
    0.0346 -> 0.0338).

    Parameters
    ----------
    level_fitter : aam.fitting.lucas_kanade._LevelFitter
        The fitter about to run (its ``params`` / ``shape`` are the subspace).
    start : (N, 2) array
        The start shape in the level's canvas coordinates.

    Returns
    -------
    callable
        ``detail(fitted) -> (N, 2)``: ``fitted`` plus the remainder, turned and scaled by the
        similarity that took the start's projection to ``fitted``.
    """
    start = np.asarray(start, dtype=np.float64)
    projected = level_fitter.shape(level_fitter.params(start))
    rest = start - projected

    def detail(fitted):
        fitted = np.asarray(fitted, dtype=np.float64)
        T = similarity_matrix(projected, fitted)
        return fitted + rest @ T[:, :2].T

    return detail


@dataclass(eq=False)
class AAMLevel:
    """One pyramid level: shape model, warp and appearance model in that level's frame.

    Attributes
    ----------
    scale : float
        Size of this level relative to the reference frame (e.g. 0.5, 1.0).
    frame_size : (width, height)
        The canvas size at this level.
    shape_model : ShapeModel
        Mean in this level's canvas coordinates.
    appearance : AppearanceModel
        Over ``warp.n_pixels * n_channels`` values, pixel-major.
    triangles : (T, 3) int array
    """

    scale: float
    frame_size: tuple
    shape_model: ShapeModel
    appearance: AppearanceModel
    triangles: np.ndarray
    n_channels: int

    def __post_init__(self):
        self.warp = PiecewiseAffineWarp(self.shape_model.mean, self.frame_size, self.triangles)
        self._fitters = {}

    def fitter(self, name):
        """The (cached) fitter object of kind ``'fast'`` or ``'accurate'`` for this level."""
        if name not in self._fitters:
            self._fitters[name] = FITTERS[name](self)
        return self._fitters[name]

    def appearance_image(self, vector):
        """An appearance vector laid out as a ``(H, W, C)`` frame image (zero outside the mask)."""
        return self.warp.to_image(np.asarray(vector).reshape(self.warp.n_pixels, self.n_channels))


@dataclass(eq=False)
class AAM:
    """A multi-scale Active Appearance Model.

    Attributes
    ----------
    template : aam.templates.Template
    features : str
        Name of the dense feature (see :mod:`aam.features`).
    reference_shape : (N, 2) ndarray
        The mean shape in scale-1 canvas coordinates (its bounding-box diagonal is ``diagonal``).
    frame_size : (width, height)
        Scale-1 canvas size.
    levels : list of AAMLevel
        Coarse to fine.
    provenance : dict
        How the model was made (images, software version, date...).
    cascade : aam.fitting.cascade.CascadedRegression or None
        The learned cascaded fitter, when the model was trained with ``cascade_stages``.
    """

    template: object
    features: str
    reference_shape: np.ndarray
    frame_size: tuple
    levels: list
    diagonal: float = 150.0
    provenance: dict = field(default_factory=dict)
    cascade: object = None

    @property
    def n_points(self):
        """Number of landmarks."""
        return len(self.reference_shape)

    @property
    def scales(self):
        """Pyramid scales, coarse to fine."""
        return tuple(lv.scale for lv in self.levels)

    @property
    def fitters(self):
        """Names of the fitters this model can run, for :meth:`fit`.

        ``'fast'`` (project-out IC) and ``'accurate'`` (Wiberg IC) always; with a cascade also
        ``'cascade'`` (the learned regressor alone) and ``'cascade+fast'`` / ``'cascade+accurate'``
        (the cascade, then that AAM fitter at the finest level, then the cascade's part stages
        when it has some).
        """
        names = ["fast", "accurate"]
        if self.cascade is not None:
            names += ["cascade", "cascade+fast", "cascade+accurate"]
        return tuple(names)

    @property
    def best_fitter(self):
        """The most accurate fitter this model has (what placement and the Train tab should use).

        ``'cascade+accurate'`` when the model carries a cascade (on LFPW it beats both the cascade
        alone and Wiberg alone, see ``benchmarks.cascade``; its part stages, the eyes and brows and then the mouth at
        twice the resolution by default, run after the Wiberg step), else ``'accurate'``.
        """
        return "cascade+accurate" if self.cascade is not None else "accurate"

    @property
    def fast_fitter(self):
        """The fastest fitter worth using: ``'cascade'`` when there is one, else ``'fast'``."""
        return "cascade" if self.cascade is not None else "fast"

    def canvas_matrix(self, shape):
        """Similarity taking image coordinates to scale-1 canvas coordinates, aligning ``shape`` to the reference."""
        return similarity_matrix(shape, self.reference_shape)

    def level_canvases(self, image, matrix, only=None):
        """Feature canvases (one per level, coarse to fine) of ``image`` for the image->canvas ``matrix``.

        The finest canvas is cut from the image; each coarser one from the next finer canvas, so
        the expensive anti-aliased resampling of a large image happens once. ``only`` lists the
        levels whose features are wanted (the others are ``None``; their canvases are still cut
        when a coarser wanted level needs them).
        """
        gray = image if (image.ndim == 2 and image.dtype == np.float32) else to_gray(image, np.float32)
        feat, _ = feature_function(self.features)
        out = [None] * len(self.levels)
        src, src_M = gray, np.hstack([np.eye(2), np.zeros((2, 1))])
        want = set(range(len(self.levels)) if only is None else only)
        order = sorted(range(len(self.levels)), key=lambda i: -self.levels[i].scale)
        if want:
            order = order[:max(order.index(k) for k in want) + 1]
        else:
            order = []
        for k in order:
            lv = self.levels[k]
            M = compose_affine(level_matrix(lv.scale), matrix)
            canvas = extract_canvas(src, compose_affine(M, invert_affine(src_M)), lv.frame_size)
            if k in want:
                out[k] = (feat(canvas), M)
            src, src_M = canvas, M
        return out

    def fit(self, image, initial_shape, fitter="fast", max_iters=None, tol=0.01, record_costs=True,
            cascade_stages=None):
        """Fit the model to ``image`` starting from ``initial_shape``.

        Parameters
        ----------
        image : ndarray
            RGB uint8 ``(H, W, 3)``, grey uint8 ``(H, W)`` or grey float32 in [0, 1].
        initial_shape : (N, 2) array
            Start shape in image pixels (from a detector, a previous frame, a perturbed truth...).
        fitter : str
            One of :attr:`fitters`: ``'fast'`` (project-out IC), ``'accurate'`` (Wiberg IC),
            ``'cascade'`` (learned cascade alone), ``'cascade:k'`` (its first k stages alone),
            ``'cascade+fast'`` or ``'cascade+accurate'`` (the cascade, then that AAM fitter at the
            finest level, then the cascade's part stages if it has any: see
            :attr:`~aam.fitting.cascade.CascadedRegression.n_main`); ``'best'`` runs
            :attr:`best_fitter` (the most accurate one the model has), ``'quickest'``
            :attr:`fast_fitter`.
        max_iters : int or sequence of int, optional
            Iteration cap per level of the AAM fitter (default 20; after a cascade, 1 at the
            finest level only). A sequence gives one cap per level; the cascade always runs all
            its stages.
        tol : float
            Convergence: stop a level when no point moves more than ``tol`` pixels at that level.
        record_costs : bool
            Keep the per-iteration shapes and costs in the result. The fast fitter's cost needs an
            extra product per iteration, as much as the update itself; per-frame tracking turns it off.
            The cascade alone records one cost, the projected-out AAM residual of its result at the
            finest level, so results of different fitters and starts can be compared.
        cascade_stages : int, optional
            Run only the first stages of the cascade (faster, less accurate; default all).

        Returns
        -------
        FitResult
        """
        use_cascade, aam_fitter, named_stages = self._parse_fitter(fitter)
        if named_stages is not None:
            if cascade_stages is not None and int(cascade_stages) != named_stages:
                raise ModelError(f"fitter {fitter!r} runs {named_stages} cascade stages, cascade_stages says {cascade_stages}")
            cascade_stages = named_stages
        s0 = np.asarray(initial_shape, dtype=np.float64)
        if s0.shape != (self.n_points, 2) or not np.all(np.isfinite(s0)):
            raise ModelError(f"initial shape must be {self.n_points} finite (x, y) points, got {s0.shape}")
        img = np.asarray(image)
        if img.ndim not in (2, 3) or img.shape[0] < 2 or img.shape[1] < 2:
            raise ModelError(f"cannot fit an image of shape {img.shape}")
        n_lv = len(self.levels)
        if max_iters is None:
            iters = ([0] * (n_lv - 1) + [REFINE_MAX_ITERS]) if use_cascade else [DEFAULT_MAX_ITERS] * n_lv
        elif np.isscalar(max_iters):
            iters = ([0] * (n_lv - 1) + [int(max_iters)]) if use_cascade else [int(max_iters)] * n_lv
        else:
            iters = [int(v) for v in max_iters]
            if len(iters) != n_lv:
                raise ModelError(f"max_iters needs one value per level ({n_lv}), got {len(iters)}")
        gray = img if (img.ndim == 2 and img.dtype == np.float32) else to_gray(img, np.float32)
        result = FitResult(shape=s0, initial_shape=s0.copy(), shapes=[], costs=[], fitter=fitter)
        start = s0
        if use_cascade:
            if record_costs:
                result.shapes.append(s0.copy())
                result.costs.append(float("nan"))
            stage_shapes = []
            if cascade_stages is not None and not 1 <= int(cascade_stages) <= len(self.cascade):
                raise ModelError(f"cascade_stages must be 1 to {len(self.cascade)}, got {cascade_stages}")
            n_run = len(self.cascade) if cascade_stages is None else int(cascade_stages)
            # With an AAM refinement the part stages (the trailing ones that move some landmarks at a
            # finer scale) run after it, on the refined shape; alone, the stages run in order.
            n_before = n_run if aam_fitter is None else min(n_run, self.cascade.n_main)
            start = self.cascade.run(gray, s0, n_stages=n_before,
                                     record=stage_shapes.append if record_costs else None)
            if record_costs:
                result.shapes.extend(stage_shapes[:-1])
                result.costs.extend([float("nan")] * (len(stage_shapes) - 1))
            if aam_fitter is None:
                result.shape = start
                if record_costs:
                    result.shapes.append(start)
                    result.costs.append(self.residual_cost(gray, start))
                result.n_iters = len(self.cascade.schedule(n_run))  # stage applications, passes included
                result.converged = True
                return result
        M1 = self.canvas_matrix(start)
        todo = [k for k in range(n_lv) if iters[k] > 0]
        canvases = self.level_canvases(gray, M1, only=todo)
        shape_c = apply_affine(M1, start)  # scale-1 canvas coordinates
        total, conv, c = 0, False, None
        for k in todo:
            lv = self.levels[k]
            feats, M = canvases[k]
            Minv = invert_affine(M)
            s_l = apply_affine(level_matrix(lv.scale), shape_c)

            def record(shape, cost, _Minv=Minv):
                result.shapes.append(apply_affine(_Minv, shape))
                result.costs.append(cost)

            lf = lv.fitter(aam_fitter)
            # After the cascade, the AAM refines within its shape subspace; what of the cascade's
            # shape that subspace cannot hold (eyelid openings, mouth corners: small-variance
            # detail the shape modes truncate) is carried over, see :func:`keep_detail`.
            detail = keep_detail(lf, s_l) if use_cascade else None
            s_l, n, conv, c_l = lf.run(feats, s_l, iters[k], tol, record if record_costs else None)
            if detail is not None:
                s_l = detail(s_l)
            c = c_l if c_l is not None else c
            total += n
            shape_c = apply_affine(invert_affine(level_matrix(lv.scale)), s_l)
        result.shape = apply_affine(invert_affine(M1), shape_c)
        if use_cascade and n_run > n_before:
            # the part stages, last; the cost stays the AAM's last (what callers compare starts by:
            # the part stages move a few points by a pixel or two)
            result.shape = self.cascade.run(gray, result.shape, n_stages=n_run, first=n_before)
        result.shapes.append(result.shape)
        result.n_iters = total + (len(self.cascade.schedule(n_run)) if use_cascade else 0)
        result.converged = conv
        result.appearance_params = None if c is None else np.asarray(c)
        return result

    def resolve_fitter(self, fitter):
        """The fitter a name stands for: ``'best'`` is :attr:`best_fitter`, ``'quickest'``
        :attr:`fast_fitter`, any other name itself (checked by :meth:`fit`)."""
        return {"best": self.best_fitter, "quickest": self.fast_fitter}.get(fitter, fitter)

    def check_fitter(self, fitter):
        """Raise :class:`~aam.errors.ModelError` (naming the choices) unless :meth:`fit` can run ``fitter``.

        Besides :attr:`fitters`, ``'best'`` and ``'quickest'``, a model with a cascade of K stages
        runs ``'cascade:k'`` (its first k <= K stages alone: the fast configuration, e.g.
        ``'cascade:3'`` of the default four).
        """
        self._parse_fitter(fitter)

    def _parse_fitter(self, fitter):
        """``(use_cascade, aam_fitter_or_None, cascade_stages_or_None)`` for a fitter name, or a
        ModelError naming the choices."""
        fitter = self.resolve_fitter(fitter)
        name, _, stages = str(fitter).partition(":")
        if stages and name == "cascade" and self.cascade is not None:
            if not stages.isdigit() or not 1 <= int(stages) <= len(self.cascade):
                raise ModelError(f"fitter {fitter!r}: this model's cascade has {len(self.cascade)} stages; "
                                 f"'cascade:k' runs the first k, 1 <= k <= {len(self.cascade)}")
            return True, None, int(stages)
        if fitter not in self.fitters:
            extra = "" if self.cascade is not None else " (cascade fitters need a model trained with cascade_stages)"
            more = f", cascade:1 to cascade:{len(self.cascade)}" if self.cascade is not None else ""
            raise ModelError(f"unknown fitter {fitter!r}; this model has {', '.join(self.fitters)}{more}{extra}")
        if fitter in FITTERS:
            return False, fitter, None
        head, _, tail = fitter.partition("+")
        return True, (tail or None), None

    def residual_cost(self, gray, shape):
        """Projected-out AAM residual of ``shape`` (image pixels) at the finest level, per value.

        The cost the accurate fitter minimises; lower is a better fit. Lets callers compare the
        results of different starts or fitters (e.g. the cascade's, which has no cost of its own).
        """
        k = int(np.argmax([lv.scale for lv in self.levels]))
        lv = self.levels[k]
        M1 = self.canvas_matrix(shape)
        feats, M = self.level_canvases(gray, M1, only=[k])[k]
        f = lv.fitter("fast")
        p = f.params(apply_affine(M, shape))
        e = f.sample(feats, p) - f.A0
        cvec = f.Ut @ e
        return float(max(e @ e - cvec @ cvec, 0.0)) / len(e)

    def fit_timed(self, image, initial_shape, **kw):
        """``(FitResult, milliseconds)``."""
        t = time.perf_counter()
        r = self.fit(image, initial_shape, **kw)
        return r, (time.perf_counter() - t) * 1000.0
