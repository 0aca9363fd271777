"""The robot on the mock board: perception runs on every new frame, guidance drives only
while the supervisor allows it."""
from hal.board import build_hal
from robotapp.app import App
from robotapp.config import load_board

MS = 1_000_000


def test_mock_robot_guides_after_go_and_stops_on_grip_release():
    config = load_board("mock")
    hal = build_hal(config.devices, config.path)
    app = App(hal, config)
    t0 = hal.clock.now_ns()
    hal.speech_in.say(t0 + 100 * MS, "go")
    hal.cane.set_state(t0 + 4000 * MS, grip=False)
    app.run(180, close_hal=False)
    robot = app.robot
    assert robot.last_percept is not None and robot.last_percept.frame_seq > 100
    moving = [(t, c) for t, c in hal.drive.commands if c != (0.0, 0.0)]
    assert moving and all(t0 + 100 * MS <= t for t, _ in moving)       # not before "go"
    late = [c for t, c in hal.drive.commands if t > t0 + 4600 * MS]
    assert late and all(c == (0.0, 0.0) for c in late)
    hal.close()
