"""The sd_notify protocol against a real AF_UNIX datagram socket, as systemd would listen."""
from __future__ import annotations

import logging
import os
import socket
import threading
import uuid

import pytest

from robotapp.service import Notifier, ServiceNotifier, setup_realtime
from robotapp.service.notify import socket_address, watchdog_interval_ns


@pytest.fixture
def abstract_socket():
    name = f"@robotapp-test-{uuid.uuid4().hex}"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(socket_address(name))
    s.settimeout(5)
    yield name, s
    s.close()


def _fields(datagram: bytes) -> dict:
    return dict(line.split("=", 1) for line in datagram.decode().split("\n"))


def test_abstract_socket_name_and_messages(abstract_socket):
    name, sock = abstract_socket
    n = Notifier({"NOTIFY_SOCKET": name})
    assert n.enabled and n.address.startswith(b"\0")
    assert n.ready("idle")
    assert _fields(sock.recv(4096)) == {"READY": "1", "MAINPID": str(os.getpid()), "STATUS": "idle"}
    n.status("guiding\nat 1 m/s")                          # one line: systemd reads STATUS to the newline
    assert _fields(sock.recv(4096)) == {"STATUS": "guiding at 1 m/s"}
    n.stopping("bye")
    assert _fields(sock.recv(4096)) == {"STOPPING": "1", "STATUS": "bye"}
    n.close()


def test_path_socket(tmp_path):
    path = str(tmp_path / "notify")
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(path)
    s.settimeout(5)
    try:
        assert Notifier({"NOTIFY_SOCKET": path}).status("x")
        assert s.recv(100) == b"STATUS=x"
    finally:
        s.close()


def test_without_systemd_everything_is_a_no_op():
    n = Notifier({})
    assert not n.enabled and not n.ready() and not n.status("x")
    n.watchdog_kick()
    assert n.sent == 0


def test_watchdog_kicks_at_half_the_period_on_the_wall_clock(abstract_socket):
    name, sock = abstract_socket
    now = [0]
    n = Notifier({"NOTIFY_SOCKET": name, "WATCHDOG_USEC": "2000000"}, wall_ns=lambda: now[0])
    assert n.watchdog_ns == 2_000_000_000
    kicks = 0
    for _ in range(100):                      # 100 ticks 50 ms apart: 5 s of wall time
        n.watchdog_kick()
        now[0] += 50_000_000
    sock.setblocking(False)
    try:
        while True:
            assert sock.recv(100) == b"WATCHDOG=1"
            kicks += 1
    except BlockingIOError:
        pass
    assert kicks == 5                         # at t = 0, 1, 2, 3, 4 s


def test_watchdog_belongs_to_the_pid_systemd_named():
    assert watchdog_interval_ns({"WATCHDOG_USEC": "100"}, 42) == 100_000
    assert watchdog_interval_ns({"WATCHDOG_USEC": "100", "WATCHDOG_PID": "42"}, 42) == 100_000
    assert watchdog_interval_ns({"WATCHDOG_USEC": "100", "WATCHDOG_PID": "43"}, 42) is None
    assert watchdog_interval_ns({"WATCHDOG_USEC": "0"}, 42) is None
    assert watchdog_interval_ns({}, 42) is None


def test_service_notifier_on_an_app(abstract_socket):
    from hal.board import build_hal
    from robotapp.app import App
    from robotapp.config import load_board

    name, sock = abstract_socket
    svc = ServiceNotifier(Notifier({"NOTIFY_SOCKET": name, "WATCHDOG_USEC": "1000000"}))
    config = load_board("mock")
    hal = build_hal(config.devices, config.path)
    app = App(hal, config, watchdog_kick=svc.watchdog_kick)
    svc.attach(app)
    app.run(3)
    got = [_fields(sock.recv(4096)) for _ in range(3)]
    assert got[0]["READY"] == "1" and got[0]["STATUS"].startswith("idle")   # after the first tick
    assert got[1] == {"WATCHDOG": "1"}                      # then the loop kicks
    assert got[2]["STOPPING"] == "1" and "3 ticks" in got[2]["STATUS"]


def test_realtime_refused_is_one_clear_log_line(monkeypatch, caplog):
    def refuse(*_):
        raise PermissionError(1, "Operation not permitted")
    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    with caplog.at_level(logging.WARNING, logger="robotapp.service"):
        assert setup_realtime(10) is False
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 1 and "real-time scheduling not permitted" in lines[0] and "LimitRTPRIO" in lines[0]


def test_realtime_applies_to_the_calling_thread_only():
    result = {}

    def worker():
        ok = setup_realtime(5)
        result["ok"] = ok
        result["policy"] = os.sched_getscheduler(0)

    t = threading.Thread(target=worker)
    t.start()
    t.join()
    # Permitted or not here, the answer must be true to the thread's real policy.
    assert (result["policy"] == os.SCHED_FIFO) == result["ok"]
    assert os.sched_getscheduler(0) == os.SCHED_OTHER        # this thread is untouched
    assert setup_realtime(0) is False
