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
from .imageio import to_gray
from .procrustes import apply_affine, compose_affine, invert_affine, similarity_matrix
from .shape_model import ShapeModel
from .warp import PiecewiseAffineWarp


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
    """

    template: object
    features: str
    reference_shape: np.ndarray
    frame_size: tuple
    levels: list
    diagonal: float = 150.0
    provenance: dict = field(default_factory=dict)

    @property
    def n_points(self):
        """Number of landmarks."""
        return len(self.reference_shape)

    @property
    def scales(self):
        """Pyramid scales, coarse to fine."""
        return tuple(lv.scale for lv in self.levels)

    def canvas_matrix(self, shape):
        """Similarity taking image coordinates to scale-1 canvas coordinates, aligning ``shape`` to the reference."""
        return similarity_matrix(shape, self.reference_shape)

    def level_canvases(self, image, matrix):
        """Feature canvases (one per level, coarse to fine) of ``image`` for the image->canvas ``matrix``.

        The finest canvas is cut from the image; each coarser one from the next finer canvas, so
        the expensive anti-aliased resampling of a large image happens once.
        """
        gray = image if (image.ndim == 2 and image.dtype == np.float32) else to_gray(image, np.float32)
        feat, _ = feature_function(self.features)
        out = [None] * len(self.levels)
        src, src_M = gray, np.hstack([np.eye(2), np.zeros((2, 1))])
        for k in sorted(range(len(self.levels)), key=lambda i: -self.levels[i].scale):
            lv = self.levels[k]
            M = compose_affine(level_matrix(lv.scale), matrix)
            canvas = extract_canvas(src, compose_affine(M, invert_affine(src_M)), lv.frame_size)
            out[k] = (feat(canvas), M)
            src, src_M = canvas, M
        return out

    def fit(self, image, initial_shape, fitter="fast", max_iters=20, tol=0.01, record_costs=True):
        """Fit the model to ``image`` starting from ``initial_shape``.

        Parameters
        ----------
        image : ndarray
            RGB uint8 ``(H, W, 3)``, grey uint8 ``(H, W)`` or grey float32 in [0, 1].
        initial_shape : (N, 2) array
            Start shape in image pixels (from a detector, a previous frame, a perturbed truth...).
        fitter : {'fast', 'accurate'}
            Project-out IC (fast) or Wiberg IC (accurate).
        max_iters : int or sequence of int
            Iteration cap per level.
        tol : float
            Convergence: stop a level when no point moves more than ``tol`` pixels at that level.
        record_costs : bool
            Keep the per-iteration shapes and costs in the result. The fast fitter's cost needs an
            extra product per iteration, as much as the update itself; per-frame tracking turns it off.

        Returns
        -------
        FitResult
        """
        if fitter not in FITTERS:
            raise ModelError(f"unknown fitter {fitter!r}; use 'fast' or 'accurate'")
        s0 = np.asarray(initial_shape, dtype=np.float64)
        if s0.shape != (self.n_points, 2) or not np.all(np.isfinite(s0)):
            raise ModelError(f"initial shape must be {self.n_points} finite (x, y) points, got {s0.shape}")
        img = np.asarray(image)
        if img.ndim not in (2, 3) or img.shape[0] < 2 or img.shape[1] < 2:
            raise ModelError(f"cannot fit an image of shape {img.shape}")
        iters = [max_iters] * len(self.levels) if np.isscalar(max_iters) else list(max_iters)
        M1 = self.canvas_matrix(s0)
        canvases = self.level_canvases(img, M1)
        result = FitResult(shape=s0, initial_shape=s0.copy(), shapes=[], costs=[], fitter=fitter)
        shape_c = apply_affine(M1, s0)  # scale-1 canvas coordinates
        total, conv, c = 0, False, None
        for k, (lv, (feats, M)) in enumerate(zip(self.levels, canvases)):
            Minv = invert_affine(M)
            s_l = apply_affine(level_matrix(lv.scale), shape_c)

            def record(shape, cost, _Minv=Minv):
                result.shapes.append(apply_affine(_Minv, shape))
                result.costs.append(cost)

            s_l, n, conv, c_l = lv.fitter(fitter).run(feats, s_l, iters[k], tol, record if record_costs else None)
            c = c_l if c_l is not None else c
            total += n
            shape_c = apply_affine(invert_affine(level_matrix(lv.scale)), s_l)
        result.shape = apply_affine(invert_affine(M1), shape_c)
        result.shapes.append(result.shape)
        result.n_iters = total
        result.converged = conv
        result.appearance_params = None if c is None else np.asarray(c)
        return result

    def fit_timed(self, image, initial_shape, **kw):
        """``(FitResult, milliseconds)``."""
        t = time.perf_counter()
        r = self.fit(image, initial_shape, **kw)
        return r, (time.perf_counter() - t) * 1000.0
