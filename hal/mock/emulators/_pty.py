"""The pseudo-terminal end of the serial emulators (Dynamixel bus, NMEA GPS)."""
from __future__ import annotations

import os


def close_pty(stop, thread, fds) -> None:
    """Stop the emulator's thread, then close both ends of its pty (either may be gone)."""
    stop.set()
    thread.join(timeout=1.0)
    for fd in fds:
        try:
            os.close(fd)
        except OSError:
            pass
