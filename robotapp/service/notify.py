"""The sd_notify protocol, without libsystemd: newline-separated KEY=VALUE datagrams sent to
the AF_UNIX socket named by $NOTIFY_SOCKET (a path, or an abstract name written with a
leading '@').

`Notifier` is the protocol; `ServiceNotifier` ties it to an App: READY=1 after the first
tick (the robot is sensing and commanding), STATUS= with mode and speed every few seconds,
WATCHDOG=1 from the loop at half of $WATCHDOG_USEC, STOPPING=1 when the loop ends. Outside
systemd ($NOTIFY_SOCKET unset) every call is a no-op.
"""
from __future__ import annotations

import logging
import os
import socket
import time
from typing import Callable, Mapping

log = logging.getLogger("robotapp.service")


def socket_address(name: str) -> str | bytes:
    """$NOTIFY_SOCKET -> a socket address: '@name' is the abstract socket b'\\0name'."""
    if name.startswith("@"):
        return b"\0" + name[1:].encode()
    return name


def watchdog_interval_ns(env: Mapping[str, str], pid: int) -> int | None:
    """The watchdog period systemd asked for, or None when there is none for this process
    ($WATCHDOG_PID, when set, must name us: a child must not kick for its parent)."""
    usec = env.get("WATCHDOG_USEC")
    if not usec:
        return None
    wpid = env.get("WATCHDOG_PID")
    if wpid and wpid.isdigit() and int(wpid) != pid:
        return None
    try:
        value = int(usec)
    except ValueError:
        log.warning("ignoring WATCHDOG_USEC=%r: not an integer", usec)
        return None
    return value * 1000 if value > 0 else None


class Notifier:
    def __init__(self, env: Mapping[str, str] | None = None, *,
                 wall_ns: Callable[[], int] = time.monotonic_ns):
        env = os.environ if env is None else env
        self.address = socket_address(env["NOTIFY_SOCKET"]) if env.get("NOTIFY_SOCKET") else None
        self.watchdog_ns = watchdog_interval_ns(env, os.getpid())
        self.wall_ns = wall_ns
        self._last_kick_ns: int | None = None
        self._sock: socket.socket | None = None
        self.sent = 0
        self._warned = False

    @property
    def enabled(self) -> bool:
        return self.address is not None

    def notify(self, **fields: str) -> bool:
        """Send one datagram of KEY=VALUE lines (keys upper-cased). False when not under
        systemd or when the send failed (logged once: a notify failure must not stop the robot)."""
        if self.address is None:
            return False
        payload = "\n".join(f"{k.upper()}={v}" for k, v in fields.items()).encode()
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.sendto(payload, self.address)
        except OSError as exc:
            if not self._warned:
                log.warning("sd_notify to %r failed: %s", self.address, exc)
                self._warned = True
            return False
        self.sent += 1
        return True

    def ready(self, status: str | None = None) -> bool:
        fields = {"READY": "1", "MAINPID": str(os.getpid())}
        if status:
            fields["STATUS"] = status
        return self.notify(**fields)

    def status(self, text: str) -> bool:
        return self.notify(STATUS=text.replace("\n", " "))

    def stopping(self, status: str | None = None) -> bool:
        fields = {"STOPPING": "1"}
        if status:
            fields["STATUS"] = status
        return self.notify(**fields)

    def watchdog_kick(self) -> None:
        """Called after every tick: sends WATCHDOG=1 when half the watchdog period has passed
        on the wall clock (never the HAL clock, which is virtual in the sim)."""
        if self.watchdog_ns is None or self.address is None:
            return
        now = self.wall_ns()
        if self._last_kick_ns is None or now - self._last_kick_ns >= self.watchdog_ns // 2:
            self._last_kick_ns = now
            self.notify(WATCHDOG="1")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def status_text(robot) -> str:
    cmd = robot.command
    return (f"{robot.mode.value}, v {cmd.v_mps:.2f} m/s, omega {cmd.omega_rps:.2f} rad/s, "
            f"{robot.ticks} ticks")


class ServiceNotifier:
    """Connects a Notifier to an App. Build it before the App (its watchdog_kick goes to the
    loop), then `attach(app)`."""

    def __init__(self, notifier: Notifier | None = None, *, status_every_s: float = 5.0,
                 wall_ns: Callable[[], int] = time.monotonic_ns):
        self.notifier = notifier or Notifier()
        self.status_every_ns = int(status_every_s * 1e9)
        self.wall_ns = wall_ns
        self._ready = False
        self._last_status_ns = 0
        self._last_mode = None

    @property
    def watchdog_kick(self):
        return self.notifier.watchdog_kick if self.notifier.watchdog_ns else None

    def attach(self, app) -> None:
        if not self.notifier.enabled:
            return
        app.after_tick.append(self._after_tick)
        app.on_stopping.append(self._on_stopping)

    def _after_tick(self, robot) -> None:
        now = self.wall_ns()
        if not self._ready:
            self._ready = True
            self._last_status_ns = now
            self._last_mode = robot.mode
            self.notifier.ready(status_text(robot))
            log.info("told systemd: ready")
            return
        # A change of mode is news at once; otherwise every status_every_s.
        if robot.mode != self._last_mode or now - self._last_status_ns >= self.status_every_ns:
            self._last_status_ns = now
            self._last_mode = robot.mode
            self.notifier.status(status_text(robot))

    def _on_stopping(self, reason: str) -> None:
        self.notifier.stopping(f"stopping ({reason})")
