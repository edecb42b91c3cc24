"""What every fitter returns, and the convergence test they share."""

from dataclasses import dataclass, field

import numpy as np


@dataclass
class FitResult:
    """Outcome of fitting an AAM to one image.

    Attributes
    ----------
    shape : (N, 2) ndarray
        Final shape, 0-based image pixels.
    initial_shape : (N, 2) ndarray
    shapes : list of (N, 2) ndarray
        The shape after each iteration (image pixels), first the start shape.
    costs : list of float
        The fitter's guard cost per iteration, per pixel and channel: the projected-out residual
        (accurate fitter; fast fitter on small frames) or the plain residual (fast fitter, large frames).
    n_iters : int
        Iterations run over all scales; a cascade counts one per stage it applied (the part stages
        once per pass).
    converged : bool
        True when the last scale stopped by the convergence test, not the iteration cap.
    fitter : str
    appearance_params : ndarray or None
        Appearance parameters at the end (accurate fitter only).
    """

    shape: np.ndarray
    initial_shape: np.ndarray
    shapes: list = field(default_factory=list)
    costs: list = field(default_factory=list)
    n_iters: int = 0
    converged: bool = False
    fitter: str = ""
    appearance_params: np.ndarray = None

    @property
    def final_cost(self):
        """The last cost (NaN when none was recorded)."""
        return self.costs[-1] if self.costs else float("nan")


def converged(old_shape, new_shape, tol):
    """Convergence test: no landmark moved more than ``tol`` pixels (in the fitting frame)."""
    return float(np.max(np.abs(np.asarray(new_shape) - np.asarray(old_shape)))) < tol
