"""Application start-up: OpenGL surface format, QApplication, QSettings, the main window.

``labeler.cli`` calls :func:`run_gui` for ``aam-workbench gui [PROJECT]``.
"""

import os
import sys

ORG = "aam-workbench"
APP = "AAM Workbench"


def configure_surface_format():
    """Default OpenGL format: 3.3 core, 24-bit depth (must happen before the QApplication exists)."""
    from PySide6.QtGui import QSurfaceFormat

    fmt = QSurfaceFormat()
    fmt.setVersion(3, 3)
    fmt.setProfile(QSurfaceFormat.CoreProfile)
    fmt.setDepthBufferSize(24)
    fmt.setSamples(4)
    QSurfaceFormat.setDefaultFormat(fmt)


def ensure_platform():
    """Fall back to the offscreen platform when no display exists (xcb would abort the process)."""
    if sys.platform.startswith("linux") and not os.environ.get("QT_QPA_PLATFORM"):
        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            os.environ["QT_QPA_PLATFORM"] = "offscreen"


def get_app(argv=None):
    """The QApplication (created once, with the surface format set first)."""
    from PySide6.QtWidgets import QApplication

    app = QApplication.instance()
    if app is None:
        ensure_platform()
        configure_surface_format()
        app = QApplication(list(argv) if argv is not None else [sys.argv[0]])
        app.setOrganizationName(ORG)
        app.setApplicationName(APP)
    return app


def make_settings(path=None):
    """QSettings for the workbench (an INI file at ``path`` when given, e.g. in tests)."""
    from PySide6.QtCore import QSettings

    if path is not None:
        return QSettings(os.fspath(path), QSettings.IniFormat)
    return QSettings(ORG, "workbench")


def install_excepthook(window):
    """Show exceptions that escape a slot as a message instead of aborting the application."""
    import traceback

    def hook(etype, value, tb):
        traceback.print_exception(etype, value, tb)
        try:
            window.show_error("Unexpected error", f"{etype.__name__}: {value}")
        except Exception:  # noqa: BLE001
            pass

    sys.excepthook = hook


def run_gui(project_path=None, argv=None, settings=None):
    """Start the workbench GUI and return the exit code.

    Parameters
    ----------
    project_path : str, optional
        Project folder to open (else the last project, if it still exists).
    argv : list of str, optional
        Qt command-line arguments.
    settings : QSettings, optional
    """
    app = get_app(argv)
    from .main_window import MainWindow

    settings = settings if settings is not None else make_settings()
    win = MainWindow(settings)
    install_excepthook(win)
    win.show()
    path = project_path or settings.value("last_project")
    if path and os.path.isfile(os.path.join(os.fspath(path), "project.json")):
        win.open_project(path)
    elif project_path:
        win.show_error("Cannot open the project", f"{project_path}: not a labelling project (no project.json)")
    return app.exec()
