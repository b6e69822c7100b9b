"""The shared-memory ring between two processes: no frame torn, lost or repeated.

The writer is a child process writing as fast as it can into a small ring (so it wraps
thousands of times and is full most of the time); this process reads and checks every
sequence number. A write position published non-atomically shows up here as repeated
frames (it did: struct.pack_into zeroes its target before writing).
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

from hil.core.telemetry.ring import FRAME, ShmRing

WRITER = textwrap.dedent(
    """
    import sys
    from hil.core.telemetry.ring import FRAME, ShmRing
    ring = ShmRing(sys.argv[1])
    n = int(sys.argv[2])
    s = 0
    while s < n:
        payload = bytes([s % 251]) * (s % 97)
        if ring.write(FRAME.pack(len(payload), 1, s, s) + payload):
            s += 1
    ring.mark_closed()
    """
)


def test_frames_cross_processes_intact(tmp_path):
    path = os.path.join(tmp_path, "ring")
    n = 60_000
    ring = ShmRing(path, 4096, create=True)
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    child = subprocess.Popen(
        [sys.executable, "-c", WRITER, path, str(n)], env={**os.environ, "PYTHONPATH": root}
    )
    expected = 0
    buf = b""
    try:
        while True:
            closed = ring.closed  # read before the data: nothing can follow "closed"
            buf += ring.read()
            off = 0
            while off + FRAME.size <= len(buf):
                size, _tid, t_ns, seq = FRAME.unpack_from(buf, off)
                payload = buf[off + FRAME.size : off + FRAME.size + size]
                assert (seq, t_ns) == (expected, expected)
                assert payload == bytes([seq % 251]) * (seq % 97)
                expected += 1
                off += FRAME.size + size
            buf = buf[off:]
            if closed and ring.used() == 0:
                break
            if child.poll() not in (None, 0):
                raise AssertionError(f"writer failed with {child.returncode}")
    finally:
        child.wait(30)
        ring.unlink()
    assert expected == n and buf == b""
