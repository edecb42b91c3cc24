"""The animator's Qt widgets: Animate tab, live preview dock, head view. The only animator modules that import PySide6."""
