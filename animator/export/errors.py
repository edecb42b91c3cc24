"""The error raised for export and streaming problems a user can cause."""

from aam.errors import WorkbenchError


class ExportError(WorkbenchError):
    """An export file, channel-mapping file or stream address is unusable.

    The message names the file, address or setting and says what is wrong. Like every
    :class:`~aam.errors.WorkbenchError` it is also a ``ValueError``.
    """
