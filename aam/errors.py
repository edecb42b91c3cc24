"""One exception family per kind of input, so callers can report *what* was wrong with *which* file.

Every error derives from both :class:`WorkbenchError` and :class:`ValueError`; the GUI catches
:class:`WorkbenchError` and shows its message, scripts can catch ``ValueError``.
"""


class WorkbenchError(ValueError):
    """Base class of every error the workbench raises about user input or user files."""


class LandmarkFileError(WorkbenchError):
    """A ``.pts``, ``.asf`` or COCO keypoints file is malformed or does not match its template."""


class TemplateError(WorkbenchError):
    """A landmark template (built in or from a file) is inconsistent."""


class ImageLoadError(WorkbenchError):
    """An image cannot be read: missing, unreadable, truncated, too large or unsupported."""


class AAMFileError(WorkbenchError):
    """A ``.aam`` model file is malformed, truncated, tampered with or from a future version."""


class ProjectError(WorkbenchError):
    """A labelling project manifest is malformed, or a path escapes the project folder."""


class ModelError(WorkbenchError):
    """A model cannot be trained or used with the given data (too few images, wrong point count)."""


class MeshError(WorkbenchError):
    """A head mesh or blendshape target file is malformed."""


class ClusterError(WorkbenchError):
    """A distributed run cannot start or go on: Dask is not installed, the scheduler cannot be
    reached, or a ``--workers``/``--scheduler`` setting is invalid."""


def file_error(cls, path, problem):
    """Build an error of class ``cls`` whose message names the file and the problem.

    Parameters
    ----------
    cls : type
        A :class:`WorkbenchError` subclass.
    path : str or os.PathLike or None
        The offending file; omitted from the message when ``None``.
    problem : str
        What is wrong, in words a user understands.
    """
    return cls(f"{path}: {problem}" if path is not None else problem)


class TextureMapError(WorkbenchError):
    """A surface map (albedo, normal or roughness image of a head) is unreadable or has the wrong size or format."""
