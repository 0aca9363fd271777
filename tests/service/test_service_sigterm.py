"""`robotapp run` as systemd runs it: wall clock, $NOTIFY_SOCKET, watchdog, then SIGTERM."""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import uuid
from pathlib import Path

from hal.replay import format as fmt
from hal.replay.reader import load
from robotapp.service.notify import socket_address

ROOT = Path(__file__).resolve().parents[2]


def wall_clock_board(tmp_path) -> Path:
    text = (ROOT / "boards/mock.toml").read_text()
    assert '[clock]\ndriver = "virtual"' in text
    board = tmp_path / "board.toml"
    board.write_text(text.replace('[clock]\ndriver = "virtual"', '[clock]\ndriver = "monotonic"'))
    return board


def _recv_until(sock, key: str) -> list[dict]:
    got = []
    while True:
        fields = dict(line.split("=", 1) for line in sock.recv(4096).decode().split("\n"))
        got.append(fields)
        if key in fields:
            return got


def test_sigterm_stops_the_robot_safely_and_says_so(tmp_path):
    name = f"@robotapp-test-{uuid.uuid4().hex}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(socket_address(name))
    sock.settimeout(60)          # a wait for the process, not a timing check
    record = tmp_path / "walk.mcap"
    env = dict(os.environ, NOTIFY_SOCKET=name, WATCHDOG_USEC="200000")
    proc = subprocess.Popen([sys.executable, "-m", "robotapp", "run", "--board", str(wall_clock_board(tmp_path)),
                             "--record", str(record)], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        ready = _recv_until(sock, "READY")[-1]
        assert ready["MAINPID"] == str(proc.pid) and ready["STATUS"].startswith("idle")
        _recv_until(sock, "WATCHDOG")                      # the loop is kicking
        proc.send_signal(signal.SIGTERM)
        stopping = _recv_until(sock, "STOPPING")[-1]
        assert "SIGTERM" in stopping["STATUS"]
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        sock.close()
    assert proc.returncode == 0, err.decode()
    assert b"loop ended (SIGTERM)" in err
    # The safe state was commanded: the last drive command of the walk is a stop, after the
    # last tick, and the haptic motor was switched off.
    rec = load(record)
    assert rec.clean
    outputs = rec.outputs(fmt.OUTPUT_TOPICS)
    drive = [p for t, _, p in outputs if t == fmt.DRIVE_TOPIC]
    haptic = [p for t, _, p in outputs if t == fmt.HAPTIC_TOPIC]
    assert drive[-1] == {"action": "stop"} and haptic[-1] == {"action": "off"}
    assert outputs[-2:] == [(fmt.DRIVE_TOPIC, rec.tick_times()[-1], {"action": "stop"}),
                            (fmt.HAPTIC_TOPIC, rec.tick_times()[-1], {"action": "off"})]
