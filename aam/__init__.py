"""Active Appearance Models: landmarks, templates, training, fitting, detection, model files.

This package never imports Qt. Shapes are ``(N, 2)`` float64 arrays of 0-based (x, y) pixels.
"""

__version__ = "0.1.0"
