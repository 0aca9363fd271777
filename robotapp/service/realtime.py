"""Real-time scheduling for the loop thread.

SCHED_FIFO is asked for the calling thread only (Linux applies sched_setscheduler(0, ...) to
the calling thread), so call it from the loop thread after the HAL and the recorder have
started their worker threads: those stay at normal priority and cannot starve the loop or
the rest of the machine. An unprivileged process may do this up to RLIMIT_RTPRIO
(LimitRTPRIO= in robotapp.service) or with CAP_SYS_NICE. When it is not permitted the robot
still runs, at normal priority, and says so in one log line.
"""
from __future__ import annotations

import logging
import os
import resource

log = logging.getLogger("robotapp.service")


def setup_realtime(priority: int) -> bool:
    """Put the calling thread on SCHED_FIFO at `priority` (1..99). True when it runs there."""
    if priority <= 0:
        return False
    if not hasattr(os, "sched_setscheduler"):
        log.warning("real-time scheduling not available on this platform; the loop runs at normal priority")
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError) as exc:
        soft, _hard = resource.getrlimit(resource.RLIMIT_RTPRIO)
        log.warning("real-time scheduling not permitted: SCHED_FIFO priority %d refused (%s; "
                    "RLIMIT_RTPRIO is %s and CAP_SYS_NICE is not held); the loop runs at "
                    "normal priority and may miss deadlines under load. Under systemd, "
                    "LimitRTPRIO= in robotapp.service permits it.", priority,
                    exc.strerror or exc, soft)
        return False
    log.info("loop thread runs with SCHED_FIFO priority %d", priority)
    return True
