"""Temporal smoothing of per-frame weights: exponential and One-Euro filters."""

import math

import numpy as np


class ExponentialFilter:
    """``y = alpha x + (1 - alpha) y_prev`` per channel (``alpha`` 1 = no smoothing)."""

    def __init__(self, alpha=0.5):
        if not 0.0 < alpha <= 1.0:
            raise ValueError("alpha must be in (0, 1]")
        self.alpha = float(alpha)
        self.reset()

    def reset(self):
        """Forget the history."""
        self._y = None

    def __call__(self, x, dt=None):
        x = np.asarray(x, dtype=np.float64)
        self._y = x.copy() if self._y is None else self.alpha * x + (1 - self.alpha) * self._y
        return self._y.copy()


class OneEuroFilter:
    """One-Euro filter (Casiez, Roussel & Vogel, CHI 2012) per channel.

    Low ``min_cutoff`` (Hz) removes jitter at rest, ``beta`` raises the cutoff with speed so fast
    motion lags little. ``dt`` is the frame interval in seconds.
    """

    def __init__(self, min_cutoff=1.0, beta=0.5, d_cutoff=1.0):
        self.min_cutoff, self.beta, self.d_cutoff = float(min_cutoff), float(beta), float(d_cutoff)
        self.reset()

    def reset(self):
        """Forget the history."""
        self._x = self._dx = None

    @staticmethod
    def _alpha(cutoff, dt):
        tau = 1.0 / (2 * math.pi * cutoff)
        return 1.0 / (1.0 + tau / dt)

    def __call__(self, x, dt=1 / 30):
        x = np.asarray(x, dtype=np.float64)
        if dt is None or dt <= 0:
            dt = 1 / 30
        if self._x is None:
            self._x, self._dx = x.copy(), np.zeros_like(x)
            return x.copy()
        dx = (x - self._x) / dt
        a_d = self._alpha(self.d_cutoff, dt)
        self._dx = a_d * dx + (1 - a_d) * self._dx
        cutoff = self.min_cutoff + self.beta * np.abs(self._dx)
        a = 1.0 / (1.0 + 1.0 / (2 * math.pi * cutoff * dt))
        self._x = a * x + (1 - a) * self._x
        return self._x.copy()
