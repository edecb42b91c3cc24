"""Frame sources: what a user names as input (webcam index, video file, image folder or file, list
of paths, frames in memory) turned into one iterator of :class:`Frame` objects.

:func:`open_source` turns what a user typed into a :class:`FrameSource`: a webcam index
(``0`` or ``"0"``, :class:`CameraSource`), a video file (:class:`VideoSource`), a folder of
images or one image (:class:`FolderSource`), or any iterable of RGB frames
(:class:`GeneratorSource`). A camera that cannot be opened or a file that cannot be decoded
raises :class:`SourceError` (an :class:`aam.errors.ImageLoadError`) naming it. The command line,
the live pipeline, its worker process and the GUI all read frames through here.
"""

import math
import os
import time
from dataclasses import dataclass

import numpy as np

from aam.errors import ImageLoadError


class SourceError(ImageLoadError):
    """A frame source cannot be opened or read: missing camera, missing or undecodable video, empty folder."""


@dataclass
class Frame:
    """One frame of a source.

    Attributes
    ----------
    index : int
        Position in the source (0-based, counting from the start of this run).
    name : str
        File name or ``frame_000123``.
    image : (H, W, 3) uint8 RGB
    t_capture : float
        ``time.perf_counter()`` when reading began (latency is measured from here).
    decode_ms : float
        Time spent reading/decoding it.
    cut : bool
        The picture jumps here (a looping source started again): tracking starts afresh.
    """

    index: int
    name: str
    image: np.ndarray
    t_capture: float
    decode_ms: float = 0.0
    cut: bool = False


class FrameSource:
    """Base class: ``open()``, ``read() -> Frame or None`` (end), ``close()``; a context manager.

    Attributes
    ----------
    live : bool
        Frames arrive in real time (a camera): drop old frames rather than queue them.
    continuous : bool
        Consecutive frames show the same face (video, camera), so tracking from the previous
        fit makes sense; False for a folder of unrelated photos.
    fps : float or None
        Nominal frame rate (for smoothing filters), None when unknown.
    description : str
    """

    live = False
    continuous = True
    fps = None
    description = "frames"

    def __init__(self):
        self._index = 0
        self._opened = False
        self._cut = False

    def open(self):
        """Open the source; raises :class:`SourceError` when it cannot be used."""
        self._opened = True
        self._index = 0
        return self

    def _next_image(self):
        """``(name, rgb)`` or None at the end; subclasses implement."""
        raise NotImplementedError

    def read(self):
        """The next :class:`Frame`, or None at the end."""
        if not self._opened:
            self.open()
        t0 = time.perf_counter()
        item = self._next_image()
        if item is None:
            return None
        name, img = item
        fr = Frame(self._index, name, img, t0, (time.perf_counter() - t0) * 1e3, cut=self._cut)
        self._cut = False
        self._index += 1
        return fr

    def close(self):
        """Release the device or file (safe to call twice)."""
        self._opened = False

    def __enter__(self):
        if not self._opened:
            self.open()
        return self

    def __exit__(self, *exc):
        self.close()

    def __iter__(self):
        with self:
            while True:
                fr = self.read()
                if fr is None:
                    return
                yield fr

    def __repr__(self):
        return f"{type(self).__name__}({self.description})"


class _CaptureSource(FrameSource):
    """Shared code of camera and video file sources (``cv2.VideoCapture``)."""

    def __init__(self):
        super().__init__()
        self._cap = None
        self._first = None

    def _capture(self):
        raise NotImplementedError

    def _fail(self, problem):
        raise SourceError(f"{self.description}: {problem}")

    def open(self):
        import cv2

        self.close()
        cap = self._capture()
        if cap is None or not cap.isOpened():
            if cap is not None:
                cap.release()
            self._fail(self._open_problem)
        ok, bgr = cap.read()
        if not ok or bgr is None or bgr.size == 0:
            cap.release()
            self._fail(self._read_problem)
        self._cap = cap
        self._first = bgr
        fps = cap.get(cv2.CAP_PROP_FPS)
        self.fps = float(fps) if fps and math.isfinite(fps) and 1.0 <= fps <= 1000.0 else None
        return super().open()

    def _grab(self):
        if self._first is not None:
            bgr, self._first = self._first, None
            return bgr
        ok, bgr = self._cap.read()
        return bgr if ok and bgr is not None and bgr.size else None

    def _next_image(self):
        import cv2

        bgr = self._grab()
        if bgr is None:
            return None
        if bgr.ndim == 2:
            rgb = cv2.cvtColor(bgr, cv2.COLOR_GRAY2RGB)
        else:
            rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        return f"frame_{self._index:06d}", rgb

    def close(self):
        if self._cap is not None:
            self._cap.release()
        self._cap = None
        self._first = None
        super().close()


class CameraSource(_CaptureSource):
    """A webcam by index (``cv2.VideoCapture(index)``).

    Parameters
    ----------
    index : int
        0 for the first camera.
    width, height : int, optional
        Requested capture size (the driver may choose another).
    """

    live = True
    _open_problem = "cannot be opened (no camera with this index, no permission, or in use by another program)"
    _read_problem = "opened but delivers no frames"

    def __init__(self, index=0, width=None, height=None):
        super().__init__()
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or index < 0:
            raise SourceError(f"camera index must be a non-negative integer, got {index!r}")
        self.index = int(index)
        self.width, self.height = width, height
        self.description = f"camera {self.index}"

    def _capture(self):
        import cv2

        cap = cv2.VideoCapture(self.index)
        if cap.isOpened():
            if self.width:
                cap.set(cv2.CAP_PROP_FRAME_WIDTH, int(self.width))
            if self.height:
                cap.set(cv2.CAP_PROP_FRAME_HEIGHT, int(self.height))
        return cap


class VideoSource(_CaptureSource):
    """A video file.

    Parameters
    ----------
    path : str
    loop : bool
        Start again at the end (a looping preview, or a soak test).
    """

    _open_problem = "cannot be opened as a video (unknown format or not a video)"
    _read_problem = "no frame can be decoded (empty, truncated or unsupported codec)"

    def __init__(self, path, loop=False):
        super().__init__()
        self.path = os.fspath(path)
        self.loop = bool(loop)
        self.description = self.path

    def _capture(self):
        import cv2

        if not os.path.exists(self.path):
            self._fail("no such file")
        if os.path.isdir(self.path):
            self._fail("is a folder, not a video (choose the folder source for images)")
        if os.path.getsize(self.path) == 0:
            self._fail("the file is empty")
        return cv2.VideoCapture(self.path)

    def _grab(self):
        bgr = super()._grab()
        if bgr is None and self.loop and self._cap is not None:
            import cv2

            self._cut = True
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, bgr = self._cap.read()
            if not ok:  # some containers cannot seek: reopen
                self._cap.release()
                self._cap = cv2.VideoCapture(self.path)
                ok, bgr = self._cap.read()
            bgr = bgr if ok else None
        return bgr


class FolderSource(FrameSource):
    """Images of a folder (sorted by name), one image file, or a list of image paths.

    Unreadable images are skipped and listed in :attr:`skipped` (``(path, message)``), so one
    bad photo does not end a batch; a folder without images raises :class:`SourceError`.

    Parameters
    ----------
    path : str or sequence of str
    loop : bool
    """

    continuous = False

    def __init__(self, path, loop=False, fps=None):
        super().__init__()
        from aam.imageio import is_image_file

        self.loop = bool(loop)
        self.fps = fps
        self.skipped = []
        if isinstance(path, (list, tuple)):
            self.paths = [os.fspath(p) for p in path]
            self.description = f"{len(self.paths)} images"
        else:
            p = os.fspath(path)
            self.description = p
            if os.path.isdir(p):
                self.paths = [os.path.join(p, n) for n in sorted(os.listdir(p)) if is_image_file(n)]
            elif os.path.isfile(p):
                if not is_image_file(p):
                    raise SourceError(f"{p}: not an image file")
                self.paths = [p]
            else:
                raise SourceError(f"{p}: no such file or folder")
        if not self.paths:
            raise SourceError(f"{self.description}: no images (.png, .jpg, ...) in this folder")
        self._pos = 0

    def open(self):
        self._pos = 0
        self.skipped = []
        return super().open()

    def _next_image(self):
        from aam.imageio import load_image

        n = len(self.paths)
        misses = 0
        while True:
            if self._pos >= n:
                if not self.loop or misses >= n:
                    return None
                self._pos = 0
                self._cut = True
            p = self.paths[self._pos]
            self._pos += 1
            try:
                return os.path.basename(p), load_image(p)
            except ImageLoadError as e:
                misses += 1
                if len(self.skipped) < 1000:
                    self.skipped.append((p, str(e)))
                if misses >= n:
                    if self._index == 0:
                        raise SourceError(f"{self.description}: none of the {n} images can be read ({e})") from e
                    return None


class GeneratorSource(FrameSource):
    """Frames from memory: an iterable (or a zero-argument callable returning one) of RGB uint8
    images or ``(name, image)`` pairs.

    Parameters
    ----------
    frames : iterable or callable
    fps : float, optional
    live : bool
        Treat as real-time (drop frames when behind).
    continuous : bool
        Consecutive frames show the same face.
    """

    def __init__(self, frames, fps=None, live=False, continuous=True, description="frames in memory"):
        super().__init__()
        self._frames = frames
        self._it = None
        self.fps = fps
        self.live = bool(live)
        self.continuous = bool(continuous)
        self.description = description

    def open(self):
        src = self._frames() if callable(self._frames) else self._frames
        self._it = iter(src)
        return super().open()

    def _next_image(self):
        try:
            item = next(self._it)
        except StopIteration:
            return None
        if isinstance(item, tuple) and len(item) == 2:
            name, img = item
        else:
            name, img = f"frame_{self._index:06d}", item
        img = np.asarray(img)
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=2)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise SourceError(f"{self.description}: frame {self._index} is not an (H, W, 3) uint8 image "
                              f"(got {img.shape} {img.dtype})")
        return str(name), img

    def close(self):
        self._it = None
        super().close()


def open_source(spec, loop=False):
    """A :class:`FrameSource` for ``spec``.

    Parameters
    ----------
    spec : int, str, sequence of paths, iterable of frames or FrameSource
        A camera index (``0`` or ``"0"``), a folder or image file, a video file, a list of image
        paths, an iterable/callable of frames, or a source (returned as is).
    loop : bool
        Loop video files and folders.

    Raises
    ------
    SourceError
        The path does not exist (cameras and videos are opened later, by :meth:`FrameSource.open`).
    """
    if isinstance(spec, FrameSource):
        return spec
    if isinstance(spec, (int, np.integer)) and not isinstance(spec, bool):
        return CameraSource(int(spec))
    if isinstance(spec, (str, os.PathLike)):
        s = os.fspath(spec).strip()
        if s.isdigit():
            return CameraSource(int(s))
        from aam.imageio import is_image_file

        if os.path.isdir(s) or (os.path.isfile(s) and is_image_file(s)):
            return FolderSource(s, loop=loop)
        if not os.path.exists(s):
            raise SourceError(f"{s}: no such file, folder or camera index")
        return VideoSource(s, loop=loop)
    if isinstance(spec, (list, tuple)) and spec and all(isinstance(p, (str, os.PathLike)) for p in spec):
        return FolderSource(list(spec), loop=loop)
    if callable(spec) or hasattr(spec, "__iter__"):
        return GeneratorSource(spec)
    raise SourceError(f"cannot use {type(spec).__name__} as a frame source")
