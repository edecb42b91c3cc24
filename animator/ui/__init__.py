"""The animator's Qt widgets: Animate tab, live preview dock, head view, and garbage collection kept on the GUI thread (gui_gc). The only animator modules that import PySide6."""
