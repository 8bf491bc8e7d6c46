"""PtyDevice: a device thread still reading when its pty is unplugged never reads another's."""
from __future__ import annotations

import os
import threading

from agent.sim.pty import PtyDevice

# Each round unplugs a pty under a busy reader and makes a new one, which most often takes the
# freed descriptor numbers. Before the read lock, 3 of 3 runs of this many rounds had a round
# whose old reader stole the new pty's bytes.
ROUNDS = 300
MESSAGE = b"LIST WIMULIB\r"


def _read_until_unplugged(pty: PtyDevice, stolen: list[bytes]) -> None:
    try:
        while True:
            data = pty.read(timeout_s=0.0005)
            if data:
                stolen.append(data)
    except EOFError:
        return


def test_a_reader_of_an_unplugged_pty_never_reads_the_next_ptys_bytes():
    for _ in range(ROUNDS):
        old = PtyDevice()
        stolen: list[bytes] = []
        reader = threading.Thread(target=_read_until_unplugged, args=(old, stolen))
        reader.start()
        old.unplug()
        new = PtyDevice()
        try:
            agent_fd = os.open(new.path, os.O_RDWR | os.O_NOCTTY)
            try:
                os.write(agent_fd, MESSAGE)
                reader.join(timeout=5.0)
                received = b""
                while len(received) < len(MESSAGE) and (data := new.read(timeout_s=1.0)):
                    received += data
            finally:
                os.close(agent_fd)
        finally:
            new.unplug()
        assert not reader.is_alive()
        assert stolen == []
        assert received == MESSAGE
