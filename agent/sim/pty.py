"""A pseudo-terminal pair that looks like a serial device to the agent.

The simulator owns the master end (raw mode, so no echo or CR/LF translation corrupts bytes);
the agent opens `path` with pyserial exactly as it would open /dev/ttyUSB0. `unplug()` closes
both ends: the agent's next read or write fails the way a pulled USB adapter does.
"""
from __future__ import annotations

import errno
import os
import select
import threading
import tty


class PtyDevice:
    def __init__(self) -> None:
        self._master_fd, self._slave_fd = os.openpty()
        tty.setraw(self._master_fd)
        tty.setraw(self._slave_fd)
        # Non-blocking: select() says "writable" when any room is left, and a blocking write
        # of more than that would hang (holding the lock unplug() needs) once nobody reads.
        os.set_blocking(self._master_fd, False)
        self.path = os.ttyname(self._slave_fd)
        self._lock = threading.Lock()
        # Held from the closed check to the end of the read: a descriptor closed under a
        # reader is a number the next pty made in this process takes, and the reader would
        # take that device's bytes (a command half-read by a dead station's thread).
        self._read_lock = threading.Lock()
        self.closed = False

    def read(self, max_bytes: int = 4096, timeout_s: float = 0.05) -> bytes:
        """Bytes the agent wrote, or b"" on time-out. Raises EOFError once unplugged."""
        with self._read_lock:
            if self.closed:
                raise EOFError("pty unplugged")
            ready, _, _ = select.select([self._master_fd], [], [], timeout_s)
            if not ready:
                return b""
            try:
                return os.read(self._master_fd, max_bytes)
            except BlockingIOError:
                return b""
            except OSError as exc:
                # Linux answers EIO on the master once no client holds the slave open; the
                # slave is kept open by us, so EIO here means we were closed underneath.
                if exc.errno == errno.EIO:
                    raise EOFError("pty closed") from exc
                raise

    def write(self, data: bytes, timeout_s: float = 1.0) -> int:
        """Write what the port takes; what it cannot take within timeout_s is dropped.
        Returns the number of bytes dropped."""
        with self._lock:
            if self.closed:
                raise EOFError("pty unplugged")
            view = memoryview(data)
            while view:
                _, ready, _ = select.select([], [self._master_fd], [], timeout_s)
                if not ready:
                    # Nobody is draining the port: drop, as a UART with a full FIFO would.
                    return len(view)
                try:
                    written = os.write(self._master_fd, view)
                except BlockingIOError:
                    continue  # the room select() saw is gone: wait for more
                view = view[written:]
            return 0

    def unplug(self) -> None:
        """Close both ends, once any read under way has returned (at most its timeout)."""
        with self._lock, self._read_lock:
            if self.closed:
                return
            self.closed = True
            for fd in (self._master_fd, self._slave_fd):
                try:
                    os.close(fd)
                except OSError:
                    pass

    close = unplug
