"""OpenGL rendering of the head: the moderngl renderer and the skin lookup tables (no Qt)."""
