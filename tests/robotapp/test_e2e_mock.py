"""End to end: the whole app on the mock board for N ticks, judged by the mock histories."""
from __future__ import annotations

from hal.board import build_hal
from hal.errors import DeviceDisconnected
from robotapp.app import App
from robotapp.cli import main
from robotapp.config import load_board

MS = 1_000_000


def make_app(board="mock"):
    config = load_board(board)
    hal = build_hal(config.devices, config.path)
    return App(hal, config), hal


def test_cli_run_mock_300_ticks(capsys):
    assert main(["run", "--board", "boards/mock.toml", "--ticks", "300"]) == 0
    out = capsys.readouterr().out
    assert "300 ticks" in out and "overruns" in out


def test_stale_camera_commands_zero_motion_and_tells_the_user():
    app, hal = make_app()
    t0 = hal.clock.now_ns()
    hal.speech_in.say(t0 + 100 * MS, "go")
    hal.camera.hold(t0 + 2000 * MS, t0 + 4000 * MS)
    app.run(200, close_hal=False)
    stale_window = [(t, cmd) for t, cmd in hal.drive.commands if t0 + 2300 * MS <= t < t0 + 4000 * MS]
    assert stale_window, "the robot must keep commanding during the stale window"
    assert all(cmd == (0.0, 0.0) for _, cmd in stale_window)
    assert any("camera" in text for text in hal.speech_out.texts())
    assert any(e["kind"] == "haptic" and e["pattern"] == "fault" for e in app.robot.events)
    pulses = [lvl for t, lvl in hal.haptic.levels if t >= t0 + 2000 * MS]
    assert 1.0 in pulses and 0.0 in pulses      # the fault pattern reached the motor
    kinds = [e for e in app.robot.events if e["kind"] == "safety"]
    assert any("camera-stale" in e["causes"] for e in kinds)
    hal.close()


def test_device_error_is_a_fault_not_a_crash():
    app, hal = make_app()
    t0 = hal.clock.now_ns()
    hal.gyro.inject_fault(t0 + 500 * MS, t0 + 900 * MS, DeviceDisconnected("gyro", "unplugged"))
    app.run(60, close_hal=False)
    assert any("gyro-error" in e.get("causes", []) for e in app.robot.events)
    assert app.robot.mode.value == "fault"   # latched until the user says go
    hal.close()


def test_safe_state_on_exit_and_reverse_close():
    app, hal = make_app()
    order = []
    for role, dev in hal.devices():
        orig = dev.close
        dev.close = (lambda r=role, o=orig: (order.append(r), o()))
    app.run(10)
    assert hal.drive.commands.last()[1] == (0.0, 0.0)
    assert hal.haptic.levels.last(default=(0, 0.0))[1] == 0.0
    roles = [r for r, _ in hal.devices()]
    assert order == list(reversed(roles))


def test_exception_in_a_tick_stops_safely_and_exits_nonzero(monkeypatch, caplog):
    import robotapp.robot as robot_mod
    calls = {"n": 0}
    real_decide = robot_mod.GuideRobot.decide

    def failing_decide(self, snap, a):
        calls["n"] += 1
        if calls["n"] == 20:
            raise RuntimeError("bug in a stage")
        return real_decide(self, snap, a)

    monkeypatch.setattr(robot_mod.GuideRobot, "decide", failing_decide)
    closed = []
    import hal.mock.devices as mock_devices
    real_close = mock_devices.MockDrive.close
    monkeypatch.setattr(mock_devices.MockDrive, "close",
                        lambda self: (closed.append(self.commands.last()[1]), real_close(self)))
    assert main(["run", "--board", "boards/mock.toml", "--ticks", "100"]) == 1
    assert closed == [(0.0, 0.0)]       # the drive was stopped before it was closed
    assert "bug in a stage" in caplog.text and "Traceback" in caplog.text
