"""A wake-up descriptor for ``select()``: an epoll set over a bus descriptor and a
timerfd on CLOCK_MONOTONIC, so a loop selecting on a :class:`hil.core.faults.bus.FaultyBus`
wakes when a frame it holds back falls due (Linux only). See docs/design.md §5."""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import logging
import os
import select
from typing import Any

log = logging.getLogger(__name__)


# -- a wake-up descriptor for select() -----------------------------------------------
class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


_CLOCK_MONOTONIC = 1
_TFD_TIMER_ABSTIME = 1


class Waker:
    """An epoll descriptor over the inner bus's descriptor and a timerfd, so select()
    on the wrapper wakes when a held frame falls due (Linux only)."""

    _libc: Any = None

    def __init__(self, inner_fd: int) -> None:
        if Waker._libc is None:
            name = ctypes.util.find_library("c")
            libc = ctypes.CDLL(name, use_errno=True)
            libc.timerfd_create.argtypes = [ctypes.c_int, ctypes.c_int]
            libc.timerfd_settime.argtypes = [
                ctypes.c_int,
                ctypes.c_int,
                ctypes.POINTER(_Itimerspec),
                ctypes.c_void_p,
            ]
            Waker._libc = libc
        fd = self._libc.timerfd_create(_CLOCK_MONOTONIC, os.O_NONBLOCK | os.O_CLOEXEC)
        if fd < 0:
            e = ctypes.get_errno()
            raise OSError(e, f"timerfd_create: {os.strerror(e)}")
        self.timer_fd = fd
        self.epoll = select.epoll()
        self.epoll.register(inner_fd, select.EPOLLIN)
        self.epoll.register(fd, select.EPOLLIN)
        self._armed: int | None = None
        self._spec = _Itimerspec()

    def fileno(self) -> int:
        return self.epoll.fileno()

    def arm(self, at_ns: int | None) -> None:
        """Readable from ``at_ns`` (CLOCK_MONOTONIC); never if None. 0 = at once."""
        if at_ns == self._armed:
            return
        self._armed = at_ns
        value = self._spec.it_value
        if at_ns is None:
            value.tv_sec, value.tv_nsec = 0, 0  # disarms (and clears expirations)
        else:
            at = max(at_ns, 1)  # a zero it_value would disarm
            value.tv_sec, value.tv_nsec = divmod(at, 1_000_000_000)
        flags = 0 if at_ns is None else _TFD_TIMER_ABSTIME
        if self._libc.timerfd_settime(self.timer_fd, flags, ctypes.byref(self._spec), None) < 0:
            e = ctypes.get_errno()
            raise OSError(e, f"timerfd_settime: {os.strerror(e)}")

    def close(self) -> None:
        self.epoll.close()
        try:
            os.close(self.timer_fd)
        except OSError as exc:
            if exc.errno != errno.EBADF:
                raise
