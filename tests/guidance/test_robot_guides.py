"""The robot on the mock board: perception runs on every new frame, guidance drives only
while the supervisor allows it."""
from tests.guidance.bumped import MS, bumped_mock_app, mock_app


def test_mock_robot_guides_after_go_and_stops_on_grip_release():
    app, hal, t0 = mock_app()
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


def test_after_a_bump_go_turns_the_robot_around_before_it_walks_on():
    """A contact it did not see coming (a bare wall, glass): when the user says go, walking
    straight on would hit it again, so the robot turns back the way it came, and says so."""
    import math
    app, hal, t0 = bumped_mock_app()
    app.run(77, close_hal=False)          # to just after the second go (2.53 s)
    robot = app.robot
    events = [(e["kind"], e.get("causes")) for e in robot.events]
    assert any(k == "cleared" and "bump" in c for k, c in events), events
    # the mock's gyro does not turn with the wheels, so the test stops at the decision: a
    # turn on the spot, half a circle from where it faces
    g = robot.guidance
    heading = robot.perception.pose_now(robot.now_ns)[2]
    assert g._spin and abs(abs(math.remainder(g.goal_heading_rad - heading, 2 * math.pi)) - math.pi) < 0.2
    assert "turning around" in [m.text for m in robot.interaction._queue] + hal.speech_out.texts()
    hal.close()
