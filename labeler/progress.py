"""A text progress bar for the command line, with the ``progress(done, total, message)`` signature."""

import sys
import time


class TextProgress:
    """Draws ``[#####-----] 50% message`` on stderr, at most ten times a second."""

    def __init__(self, stream=None, width=30, label=""):
        self.stream = stream or sys.stderr
        self.width = width
        self.label = label
        self._last = 0.0
        self._tty = hasattr(self.stream, "isatty") and self.stream.isatty()

    def __call__(self, done, total, message=""):
        now = time.monotonic()
        final = total and done >= total
        if not final and now - self._last < (0.1 if self._tty else 2.0):
            return
        self._last = now
        frac = done / total if total else 0.0
        n = int(round(frac * self.width))
        line = f"{self.label}[{'#' * n}{'-' * (self.width - n)}] {frac * 100:5.1f}% {message}"[:120]
        if self._tty:
            self.stream.write("\r" + line.ljust(120) + ("\n" if final else ""))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()
