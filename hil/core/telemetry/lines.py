"""Reading a child process's stdout line by line with a timeout, without sleeping.

``select`` on a pipe combined with a buffered ``readline`` misses lines: two lines
written at once end up in Python's buffer while ``select`` waits on the (now empty)
pipe. This reader keeps its own buffer and only selects when it holds no full line.
"""

from __future__ import annotations

import os
import select
import time


class LineReader:
    """Lines of the file descriptor ``fd`` (a pipe), each with a timeout."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self._buf = b""
        self.eof = False

    def readline(self, timeout_s: float) -> str | None:
        """The next line without its newline; None on timeout; "" once at end of file."""
        deadline = time.monotonic() + timeout_s
        while b"\n" not in self._buf:
            if self.eof:
                rest, self._buf = self._buf, b""
                return rest.decode()
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            ready, _, _ = select.select([self.fd], [], [], left)
            if not ready:
                return None
            chunk = os.read(self.fd, 65536)
            if not chunk:
                self.eof = True
            self._buf += chunk
        line, self._buf = self._buf.split(b"\n", 1)
        return line.decode()
